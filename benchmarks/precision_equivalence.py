"""Does the float32 learner learn what the float64 one does? Paired seeds, same configs.

    python benchmarks/precision_equivalence.py                 # 10 seeds, Reacher + HalfCheetah
    python benchmarks/precision_equivalence.py --seeds 20 --json

For each env and seed it runs one AMR agent (a genome drawn from the seed, as a GA's
generation 0 draws them) at agent.precision float64 and at float32, with everything else
equal: the same seed gives both the same initial weights (rounded to float32) and the same
random stream, so the pair differs only by rounding, which then grows along the run as any
perturbation does. It prints, per env, the mean learning score (the paper's fitness: the
sum of the raw learning returns) of each precision, the paired difference float32 - float64
with its Student-t 95% CI over the seeds (`analysis.stats.t_mean_ci`), the CI's width, and
the seed-to-seed SD of the float64 scores to read that width against. Same for the final
noise-free evaluation's mean return (`eval_final`).

Settings: Reacher-v5 at the paper's (config defaults) but `--reacher-episodes` (100) episodes
instead of 200; HalfCheetah-v5 at the paper's but `--cheetah-episodes` (10) episodes instead
of 200 (reduced: 10,000 steps, 9,000 updates each). One process, one run at a time; figures
only, never assertions.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time

import numpy as np

from amr_ray.analysis.stats import t_mean_ci
from amr_ray.config import AgentConfig, AMRConfig
from amr_ray.learner.ddpg import AgentRun

PRECISIONS = ("float64", "float32")


def one_run(env: str, episodes: int, precision: str, seed: int) -> dict[str, float]:
    cfg = AgentConfig(episodes=episodes, precision=precision)
    genome = np.random.default_rng([seed, 25]).uniform(-1.0, 1.0, 25)  # ga.init_range 1
    run = AgentRun(env, cfg, AMRConfig(), genome, seed)
    t0 = time.perf_counter()
    for _ in run:
        pass
    res = run.result()
    run.close()
    return {
        "score": res.fitness,
        "eval_final": res.eval_final,
        "status": res.status,
        "wall_s": time.perf_counter() - t0,
    }


def summarise(rows: list[dict], measure: str) -> dict[str, float | int | None]:
    by = {p: [r[p][measure] for r in rows] for p in PRECISIONS}
    diffs = [a - b for a, b in zip(by["float32"], by["float64"], strict=True)]
    mean, low, high, n = t_mean_ci(diffs)
    return {
        "n": n,
        "float64_mean": statistics.fmean(by["float64"]),
        "float32_mean": statistics.fmean(by["float32"]),
        "float64_sd": statistics.stdev(by["float64"]) if n > 1 else None,
        "diff_mean": mean,
        "ci_low": low,
        "ci_high": high,
        "ci_width": None if low is None else high - low,
        "ci_has_0": None if low is None else low <= 0.0 <= high,
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seeds", type=int, default=10)
    p.add_argument("--reacher-episodes", type=int, default=100)
    p.add_argument("--cheetah-episodes", type=int, default=10)
    p.add_argument("--json", action="store_true")
    p.add_argument("--table", metavar="JSON", help="print the table of an earlier --json output")
    args = p.parse_args(argv)
    if args.table:
        with open(args.table) as f:
            print_table(json.load(f))
        return 0
    envs = {"Reacher-v5": args.reacher_episodes, "HalfCheetah-v5": args.cheetah_episodes}
    out: dict[str, dict] = {}
    for env, episodes in envs.items():
        rows = []
        for seed in range(args.seeds):
            rows.append({prec: one_run(env, episodes, prec, seed) for prec in PRECISIONS})
            print(
                f"{env} seed {seed}: "
                + "  ".join(f"{k} {v['score']:.2f}" for k, v in rows[-1].items()),
                file=sys.stderr,
            )
        out[env] = {
            "episodes": episodes,
            "seeds": args.seeds,
            "score": summarise(rows, "score"),
            "eval_final": summarise(rows, "eval_final"),
            "failed": sum(r[q]["status"] != "ok" for r in rows for q in PRECISIONS),
            "wall_s": {q: sum(r[q]["wall_s"] for r in rows) for q in PRECISIONS},
            "runs": rows,
        }
    if args.json:
        print(json.dumps(out, indent=1))
    else:
        print_table(out)
    return 0


def print_table(out: dict[str, dict]) -> None:
    head = (
        f"{'env':<15} {'episodes':>8} {'measure':<10} {'n':>3} {'float64':>10} {'float32':>10}"
        f" {'f32-f64':>9} {'95% CI of f32-f64':>22} {'width':>8} {'f64 SD':>8} {'has 0':>6}"
    )
    print(head)
    for env, o in out.items():
        for measure in ("score", "eval_final"):
            s = o[measure]
            ci = f"[{s['ci_low']:.2f}, {s['ci_high']:.2f}]"
            has_0 = "yes" if s["ci_has_0"] else "NO"
            print(
                f"{env:<15} {o['episodes']:>8} {measure:<10} {s['n']:>3}"
                f" {s['float64_mean']:>10.2f} {s['float32_mean']:>10.2f} {s['diff_mean']:>9.2f}"
                f" {ci:>22} {s['ci_width']:>8.2f} {s['float64_sd']:>8.2f} {has_0:>6}"
            )
    for env, o in out.items():
        w = o["wall_s"]
        print(
            f"{env}: {o['failed']} failed runs; learner wall time float64 {w['float64']:.1f} s,"
            f" float32 {w['float32']:.1f} s (this machine, its load at the time)"
        )


if __name__ == "__main__":
    sys.exit(main())
