"""Reads for the held-out evaluation views (report and dashboard): read only.

- `evaluation_curves(res)`: per arm (and source genome) and evaluation point, the mean over
  trials of each trial's point mean, with its standard error;
- `heldout_runs_of(runs, run_id)`: the `amr-ray evaluate` runs, among `runs`, of a source run.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import pandas as pd

from amr_ray.results.query import Results, RunInfo

CURVE_COLUMNS = ["generation", "arm", "genome", "after_episode", "mean", "se", "n"]


def evaluation_curves(res: Results) -> pd.DataFrame:
    """Mean evaluation return per (generation, arm, genome, after_episode) over ok trials.

    A trial's point value is the mean over its evaluation episodes at that point; `genome`
    is the source trial id in an evaluate run (None elsewhere); `se` is the standard error
    over trials (None for one trial).
    """
    pts = res.evaluations()
    if pts.empty:
        return pd.DataFrame(columns=CURVE_COLUMNS)
    trials = res.trials(statuses=["ok"])
    keep = ["trial_id"] + (["source_trial_id"] if "source_trial_id" in trials.columns else [])
    per_trial = (
        pts.groupby(["trial_id", "generation", "arm", "eval_index"], as_index=False)
        .agg(after_episode=("after_episode", "max"), value=("return", "mean"))
        .merge(trials[keep], on="trial_id")
    )
    if "source_trial_id" not in per_trial.columns:
        per_trial["source_trial_id"] = None
    # the arms of one source genome (amr, shift, ...) name it; the shared arms do not
    per_trial["genome"] = per_trial.source_trial_id.where(per_trial.source_trial_id.notna(), None)
    rows: list[dict[str, Any]] = []
    keys = ["generation", "arm", "genome", "eval_index"]
    for k, g in per_trial.groupby(keys, dropna=False, sort=True):
        v = g.value.to_numpy(float)
        rows.append(
            {
                "generation": int(k[0]),
                "arm": k[1],
                "genome": None if pd.isna(k[2]) else str(k[2]),
                "after_episode": int(g.after_episode.max()),
                "mean": float(v.mean()),
                "se": float(v.std(ddof=1) / np.sqrt(v.size)) if v.size > 1 else None,
                "n": int(v.size),
            }
        )
    return pd.DataFrame(rows, columns=CURVE_COLUMNS)


def source_of(info: RunInfo) -> dict[str, Any] | None:
    """The `source` block of an evaluate run's manifest (name, run_id, results), or None."""
    evaluate = (info.manifest.get("config") or {}).get("evaluate")
    return (evaluate.get("source") or {}) if isinstance(evaluate, dict) else None


def heldout_runs_of(runs: Sequence[RunInfo], run_id: str | None) -> list[RunInfo]:
    """The evaluate runs among `runs` whose source is the run `run_id`."""
    if not run_id:
        return []
    return [r for r in runs if (source_of(r) or {}).get("run_id") == run_id]
