"""Tune's overhead per trial, with and without actor reuse, side by side in one run.

Runs the smoke experiment (`amr-ray run tune_configs/smoke.yaml --local`) once with
`ray.reuse_actors=true` and once with `false`, each in a fresh process and results dir, and
reads the trials table it wrote. Per trial:

- learner_s: time inside the learner loop (what the trial is for);
- in-trial overhead: Tune's time_total_s (`wall_s`) minus learner_s: env creation, reports,
  checkpoints, restore;
- slot overhead: run wall time x CPUs / trials minus learner_s: everything Tune and Ray add
  per trial, actor start-up and scheduling included, as seen from the driver.

    python benchmarks/tune_overhead.py [--set ga.generations=5 ...]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import duckdb

ROOT = Path(__file__).resolve().parents[1]


def one(reuse: bool, extra: list[str]) -> dict[str, float]:
    with tempfile.TemporaryDirectory(prefix="amr-bench-") as d:
        smoke = str(ROOT / "tune_configs" / "smoke.yaml")
        cmd = [sys.executable, "-m", "amr_ray", "run", smoke, "--local", "--storage", d]
        for s in [f"ray.reuse_actors={str(reuse).lower()}", *extra]:
            cmd += ["--set", s]
        t0 = time.perf_counter()
        p = subprocess.run(cmd, capture_output=True, text=True, env={"RAY_TMPDIR": d, **_env()})
        wall = time.perf_counter() - t0
        if p.returncode != 0:
            raise SystemExit(f"run failed:\n{p.stdout}\n{p.stderr}")
        glob = f"{d}/smoke/results/trials/*/*.parquet"
        row = duckdb.sql(
            "SELECT count(*) n, avg(learner_s) learner, avg(wall_s - learner_s) in_trial "
            "FROM read_parquet($g, hive_partitioning = true, union_by_name = true)",
            params={"g": glob},
        ).fetchall()[0]
    n, learner, in_trial = row
    cpus = 2
    return {
        "reuse_actors": reuse,
        "trials": n,
        "run_wall_s": wall,
        "learner_s_per_trial": learner,
        "in_trial_overhead_s": in_trial,
        "slot_overhead_s": wall * cpus / n - learner,
    }


def _env() -> dict[str, str]:
    import os

    return {k: v for k, v in os.environ.items() if k != "RAY_ADDRESS"}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--set", dest="overrides", action="append", default=[])
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    rows = [one(True, args.overrides), one(False, args.overrides)]
    if args.json:
        print(json.dumps(rows))
        return 0
    head = (
        "reuse_actors",
        "trials",
        "run wall s",
        "learner s/trial",
        "in-trial ovh s",
        "slot ovh s",
    )
    print(" ".join(f"{h:>15}" for h in head))
    for r in rows:
        cells = (r["reuse_actors"], r["trials"], r["run_wall_s"], r["learner_s_per_trial"],
                 r["in_trial_overhead_s"], r["slot_overhead_s"])  # fmt: skip
        print(" ".join(f"{c:>15.3f}" if isinstance(c, float) else f"{c!s:>15}" for c in cells))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
