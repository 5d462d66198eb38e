"""The across-replicates summary against the per-genome controls of a held-out stage
(shift, realised offset, affine: each genome has its own), which `amr-ray report`'s
summary leaves out (it covers plain DDPG and the best shift, controls shared by a
replicate's genomes). docs/results.md §7.2's secondary measures.

    python scripts/replicates_per_genome_controls.py EVAL_RESULTS [EVAL_RESULTS ...]

Per replicate (one evaluate run each) and seed: the mean over its genomes of
(AMR_g - control_g) on that seed, kept where every genome has both; then
`analysis.replicates.across_replicates` (IQM over replicates, stratified bootstrap over
seeds within replicates, P(gain > 0)), by passing those differences as the AMR side
against a zero control, which gives `seed_differences` exactly them.
"""

from __future__ import annotations

import sys

import numpy as np

from amr_ray.analysis.compare import genome_ids, heldout_pairs
from amr_ray.analysis.replicates import ReplicateHeldout, across_replicates
from amr_ray.results.query import Results, list_runs

CONTROLS = ("shift", "realised", "affine")
MEASURES = ("score", "eval_final")


def _replicate(name: str, trials, against: str, measure: str) -> ReplicateHeldout | None:
    per = [
        heldout_pairs(trials, measure, "amr", against, g).set_index("seed")
        for g in genome_ids(trials)
    ]
    if not per or any(p.empty for p in per):
        return None
    seeds = sorted(set.intersection(*(set(p.index) for p in per)))
    diffs = [(p.loc[seeds, "x"] - p.loc[seeds, "y"]).to_numpy(float).tolist() for p in per]
    return ReplicateHeldout(name=name, amr=diffs, control=[0.0] * len(seeds))


def main(paths: list[str]) -> int:
    trials = {}
    for path in paths:
        info = list_runs(path)[0]
        res = Results.open(info.uri)
        try:
            trials[info.name] = res.trials()
        finally:
            res.close()
    for i, measure in enumerate(MEASURES):
        for j, against in enumerate(CONTROLS):
            reps = [r for n, t in trials.items() if (r := _replicate(n, t, against, measure))]
            if not reps:
                continue
            a = across_replicates(reps, np.random.default_rng([0, i, j]))
            per = ", ".join(f"{n} {g:+.2f}" for n, g in a.gains.items())
            print(
                f"{measure}, AMR - {against} (per genome): per replicate {per}; IQM over"
                f" {a.n_replicates} {a.iqm:+.2f} [95% CI {a.ci_low:+.2f}, {a.ci_high:+.2f}],"
                f" P(gain > 0) {a.p_gain_positive:.2f}, gain > 0 in {a.positive}/{a.n_replicates}"
            )
    return 0


if __name__ == "__main__":
    if len(sys.argv) < 2:
        sys.exit(__doc__)
    sys.exit(main(sys.argv[1:]))
