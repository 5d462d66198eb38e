#!/usr/bin/env bash
# Copy a results store's small tables into the repo (docs/data/), so that the figures of
# docs/results.md can be recomputed from the repo alone: `amr-ray report docs/data/NAME/results`.
# Kept: run.json, status.json, trials/, evaluations/, generations/; not episodes/ or agents/
# (per-episode rows and final actors: large, and no figure there needs them).
#   bash scripts/keep-tables.sh /work/runs/grid-reacher/results docs/data/grid-reacher/results
set -euo pipefail
src=${1:?usage: keep-tables.sh SRC_RESULTS DEST_RESULTS}
dest=${2:?usage: keep-tables.sh SRC_RESULTS DEST_RESULTS}
mkdir -p "$dest"
for f in run.json status.json; do
    [ -f "$src/$f" ] && cp "$src/$f" "$dest/$f"
done
for d in trials evaluations generations; do
    if [ -d "$src/$d" ]; then
        rm -rf "${dest:?}/$d"
        cp -r "$src/$d" "$dest/$d"
        find "$dest/$d" -name '.*' -delete  # no hidden temp files of a write in progress
    fi
done
du -sh "$dest"
