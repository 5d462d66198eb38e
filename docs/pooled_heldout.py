"""Post hoc: several held-out evaluations of the same genomes pooled (docs/results.md §3b).

    python docs/pooled_heldout.py EVAL_RESULTS [EVAL_RESULTS ...]

Pairs, on trial seed, each genome's AMR trials with the baseline trials (and with its own
shift control) over all the given `amr-ray evaluate` stores, and prints the paired
comparison of amr_ray.analysis.stats for the learning score, Holm-corrected within each of
the two families printed (AMR - baseline over the genomes; AMR - shift and shift - baseline
over the genomes). The stores must be evaluations of the same genomes on disjoint seeds.
"""

from __future__ import annotations

import sys

import duckdb
import numpy as np

from amr_ray.analysis.stats import PairedComparison, paired_comparison, with_holm


def rows(stores: list[str]) -> list[tuple[str, str | None, int, float]]:
    out: list[tuple[str, str | None, int, float]] = []
    for r in stores:
        out += duckdb.sql(
            f"SELECT arm, source_trial_id, seed, fitness FROM read_parquet('{r}/trials/**/"
            "*.parquet', union_by_name=true) WHERE status = 'ok'"
        ).fetchall()
    return out


def pair(x: dict[int, float], y: dict[int, float]) -> PairedComparison:
    seeds = sorted(set(x) & set(y))
    return paired_comparison(np.array([x[s] for s in seeds]), np.array([y[s] for s in seeds]))


def show(label: str, c: PairedComparison) -> None:
    print(
        f"  {label:<28} n {c.n:>3}  {c.mean_diff:+10.1f} [{c.ci_low:+.1f}, {c.ci_high:+.1f}]"
        f"  {c.pct:+6.1f}%  t p {c.p_t:.2g}  Holm {c.p_holm:.2g}  wins {c.wins}/{c.n}"
    )


def main(stores: list[str]) -> int:
    data = rows(stores)
    base = {s: f for arm, _, s, f in data if arm == "baseline"}
    genomes = sorted({src for arm, src, _, _ in data if arm == "amr" and src})
    amr = {g: {s: f for arm, src, s, f in data if arm == "amr" and src == g} for g in genomes}
    shift = {g: {s: f for arm, src, s, f in data if arm == "shift" and src == g} for g in genomes}
    print("AMR - baseline, learning score (Holm over the genomes)")
    for g, c in zip(genomes, with_holm([pair(amr[g], base) for g in genomes]), strict=True):
        show(g, c)
    print("AMR - shift and shift - baseline (Holm over these rows)")
    labels = [f"{g} {w}" for g in genomes for w in ("AMR - shift", "shift - baseline")]
    cs = [c for g in genomes for c in (pair(amr[g], shift[g]), pair(shift[g], base))]
    for label, c in zip(labels, with_holm(cs), strict=True):
        show(label, c)
    return 0


if __name__ == "__main__":
    if len(sys.argv) < 2:
        print(__doc__.strip().splitlines()[2].strip(), file=sys.stderr)
        sys.exit(2)
    sys.exit(main(sys.argv[1:]))
