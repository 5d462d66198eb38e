#!/usr/bin/env bash
# Create (or reuse) the project's virtualenv and install amr-ray with its dev extras.
# Everything comes from the project's own files; torch is pinned to the CPU build.
set -euo pipefail
cd "$(dirname "$0")/.."
VENV="${AMR_VENV:-.venv}"
if [ ! -x "$VENV/bin/python" ]; then
    python3 -m venv "$VENV"
fi
# shellcheck disable=SC1091
. "$VENV/bin/activate"
stamp="$VENV/.amr-ray-installed"
if [ ! -f "$stamp" ] || [ pyproject.toml -nt "$stamp" ]; then
    python -m pip install --quiet --upgrade pip
    python -m pip install --quiet -e ".[dev]"
    touch "$stamp"
fi
