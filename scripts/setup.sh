#!/usr/bin/env bash
# Create (or reuse) the project's virtualenv and install amr-ray with its dev, export and sb3
# extras at the versions of requirements.lock (scripts/lock.sh writes it). Everything comes
# from the project's own files; torch is the CPU build, pinned exactly (also in the lock), so
# pip never swaps in another torch or a CUDA build.
set -euo pipefail
cd "$(dirname "$0")/.."
VENV="${AMR_VENV:-.venv}"
if [ ! -x "$VENV/bin/python" ]; then
    python3 -m venv "$VENV"
fi
# shellcheck disable=SC1091
. "$VENV/bin/activate"
stamp="$VENV/.amr-ray-installed"
if [ ! -f "$stamp" ] || [ pyproject.toml -nt "$stamp" ] || [ requirements.lock -nt "$stamp" ]; then
    python -m pip install --quiet --upgrade pip
    python -m pip install --quiet -r requirements.lock -e ".[dev,export,sb3]" "torch==2.13.0"
    touch "$stamp"
fi
