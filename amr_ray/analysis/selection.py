"""What the GA selected on, per generation (SPEC §3b): pure, no Ray, no I/O.

Under `ga.fitness: augmented` the GA selects on the sum of the stored rewards r' = r + beta*A,
a score that contains the AMR's own output. The paper's curves (AMR below the baseline at
first, above it within 10 generations, then growing) are what such a GA draws if its score
was summed after Algorithm 1's in-place `r <- r + A`: the AMR agents' mean *augmented* score
against the baselines' mean *raw* score. This table puts that curve beside the raw one.
"""

from __future__ import annotations

import pandas as pd

COLUMNS = ["generation", "amr_augmented_mean", "amr_raw_mean", "baseline_raw_mean", "n_amr"]


def selected_score_curve(trials: pd.DataFrame) -> pd.DataFrame:
    """Per generation: the ok AMR agents' mean augmented and raw score, the ok baselines'
    mean raw score (a baseline's augmented score is its raw score: A = 0)."""
    if trials.empty or "augmented_fitness" not in trials.columns:
        return pd.DataFrame(columns=COLUMNS)
    ok = trials[trials.status == "ok"]
    amr = ok[ok.arm == "amr"].groupby("generation")
    base = ok[ok.arm == "baseline"].groupby("generation").fitness.mean()
    out = pd.DataFrame(
        {
            "amr_augmented_mean": amr.augmented_fitness.mean(),
            "amr_raw_mean": amr.fitness.mean(),
            "baseline_raw_mean": base,
            "n_amr": amr.size(),
        }
    )
    out = out.reset_index().rename(columns={"index": "generation"})
    out["n_amr"] = out["n_amr"].fillna(0).astype(int)
    return out[COLUMNS].sort_values("generation").reset_index(drop=True)
