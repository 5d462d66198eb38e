#!/usr/bin/env bash
# The main job: the smoke experiment on an embedded local Ray (2 CPUs), then its report.
set -euo pipefail
cd "$(dirname "$0")/.."
. scripts/setup.sh
amr-ray run tune_configs/smoke.yaml --local "$@"
amr-ray report results/smoke/results --out results/smoke/report
