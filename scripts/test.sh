#!/usr/bin/env bash
# The tests: lint, then unit + end-to-end tests (real Ray, a real 2-node cluster, a real
# browser). Installs Debian's chromium for the browser test when it is missing.
set -euo pipefail
cd "$(dirname "$0")/.."
. scripts/setup.sh
if ! command -v chromium >/dev/null 2>&1; then
    if [ "$(id -u)" = 0 ]; then
        apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium >/dev/null
    else
        echo "test.sh: chromium is missing (apt-get install chromium); the browser test will fail" >&2
    fi
fi
bash scripts/render-deps.sh  # MuJoCo offscreen rendering (EGL / OSMesa) for the video tests
ruff check .
ruff format --check .
python -m pytest "$@"
