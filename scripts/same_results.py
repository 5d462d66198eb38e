"""Whether two results stores hold the same results: every table's files, and in each file
every column but the ones that differ between any two runs (times, ids, process, memory).

    python scripts/same_results.py OLD/results NEW/results

Used to show that a refactor changes no result (issue 17's bar): run the same config and
seed on the old and the new commit, then compare. Prints one line per table and exits 1 on
any difference.
"""

from __future__ import annotations

import glob
import json
import os
import sys
from pathlib import Path

import pyarrow.parquet as pq

TABLES = ("trials", "episodes", "evaluations", "agents", "generations")
# differ between two runs of one config and seed by nature, not by result
VOLATILE = ("_at", "run_id", "trial_id", "worker_pid", "node", "peak_rss_mb", "seconds")
SECONDS = "_s"  # a column ending so is a duration (wall_s, learner_s)
MANIFEST_VOLATILE = ("run_id", "created_at")


def _files(root: str, table: str) -> dict[str, object]:
    paths = sorted(glob.glob(os.path.join(root, table, "**", "*.parquet"), recursive=True))
    return {os.path.relpath(p, os.path.join(root, table)): pq.read_table(p) for p in paths}


def compare(old: str, new: str) -> list[str]:
    problems = []
    for table in TABLES:
        a, b = _files(old, table), _files(new, table)
        if a.keys() != b.keys():
            problems.append(f"{table}: files differ: {sorted(set(a) ^ set(b))[:5]}")
            continue
        cols: set[str] = set()
        for name, x in a.items():
            y = b[name]
            if x.schema.names != y.schema.names:
                problems.append(f"{table}/{name}: columns {x.schema.names} vs {y.schema.names}")
                continue
            for c in x.schema.names:
                volatile = c.endswith(SECONDS) or any(v in c for v in VOLATILE)
                if not volatile and not x[c].equals(y[c]):
                    cols.add(c)
        if cols:
            problems.append(f"{table}: columns with other values: {sorted(cols)}")
        print(f"{table}: {len(a)} files, " + (f"differ in {sorted(cols)}" if cols else "same"))
    ma, mb = (json.loads(Path(r, "run.json").read_text()) for r in (old, new))
    for m in (ma, mb):
        for k in MANIFEST_VOLATILE:
            m.pop(k, None)
        cfg = m.get("config", {})
        cfg.pop("storage", None)
        # an evaluate run names its source run by id and path: those of the other store
        ev = cfg.get("evaluate") or {}
        for part, keys in (("source", ("run_id", "results")), ("spec", ("source_run_id",))):
            for k in keys:
                (ev.get(part) or {}).pop(k, None)
    same = ma == mb
    print("run.json: " + ("same (but the run ids, time and paths)" if same else "differs"))
    if not same:
        problems.append("run.json differs")
    return problems


if __name__ == "__main__":
    if len(sys.argv) != 3:
        sys.exit(__doc__)
    sys.exit(1 if compare(sys.argv[1], sys.argv[2]) else 0)
