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
        cmd = [sys.executable, "-m", "amr_ray", "run", str(ROOT / "tune_configs" / "smoke.yaml"),
               "--local", "--storage", d, "--set", f"ray.reuse_actors={str(reuse).lower()}"]  # fmt: skip
        for s in extra:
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
    print(f"{'reuse_actors':>12} {'trials':>6} {'run wall s':>10} {'learner s/trial':>15} "
          f"{'in-trial ovh s':>14} {'slot ovh s':>10}")  # fmt: skip
    for r in rows:
        print(f"{r['reuse_actors']!s:>12} {r['trials']:>6} {r['run_wall_s']:>10.1f} "
              f"{r['learner_s_per_trial']:>15.3f} {r['in_trial_overhead_s']:>14.3f} "
              f"{r['slot_overhead_s']:>10.3f}")  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
