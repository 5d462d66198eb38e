"""Reads for the held-out evaluation views (report and dashboard): read only.

- `evaluation_curves(res)`: per arm (and source genome) and evaluation point, the mean over
  trials of each trial's point mean, with its standard error;
- `heldout_runs_of(runs, run_id)`: the `amr-ray evaluate` runs, among `runs`, of a source run;
- `final_diagnostics(res)`: per arm (and source genome), the learning diagnostics of the
  trials' last evaluation point: critic over-estimate q0 - discounted return, saturation.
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


DIAGNOSTIC_COLUMNS = ["arm", "genome", "n", "q_bias", "q_bias_se", "saturation"]


def final_diagnostics(res: Results) -> pd.DataFrame:
    """Per (arm, genome) over ok trials: the mean of each trial's last evaluation point's mean
    q0 - discounted_return (`q_bias`, with its standard error over trials) and saturation.
    Empty for stores without the diagnostics."""
    pts = res.evaluations()
    if pts.empty or "q0" not in pts.columns or pts.q0.isna().all():
        return pd.DataFrame(columns=DIAGNOSTIC_COLUMNS)
    pts = pts[pts.q0.notna()].assign(q_bias=lambda d: d.q0 - d.discounted_return)
    last = pts[pts.eval_index == pts.groupby("trial_id").eval_index.transform("max")]
    per_trial = last.groupby(["trial_id", "arm"], as_index=False).agg(
        q_bias=("q_bias", "mean"), saturation=("saturation", "mean")
    )
    trials = res.trials(statuses=["ok"])
    if "source_trial_id" not in trials:
        trials = trials.assign(source_trial_id=None)
    src = trials[["trial_id", "source_trial_id"]].rename(columns={"source_trial_id": "genome"})
    per_trial = per_trial.merge(src, on="trial_id")  # ok trials only
    rows = []
    for (arm, genome), g in per_trial.groupby(["arm", "genome"], dropna=False, sort=True):
        q = g.q_bias.to_numpy(float)
        rows.append(
            {
                "arm": arm,
                "genome": None if pd.isna(genome) else str(genome),
                "n": int(q.size),
                "q_bias": float(q.mean()),
                "q_bias_se": float(q.std(ddof=1) / np.sqrt(q.size)) if q.size > 1 else None,
                "saturation": float(g.saturation.mean()),
            }
        )
    return pd.DataFrame(rows, columns=DIAGNOSTIC_COLUMNS)


def source_of(info: RunInfo) -> dict[str, Any] | None:
    """The `source` block of an evaluate run's plan (name, run_id, results), or None."""
    evaluate = info.evaluation
    return (evaluate.get("source") or {}) if evaluate is not None else None


def heldout_runs_of(runs: Sequence[RunInfo], run_id: str | None) -> list[RunInfo]:
    """The evaluate runs among `runs` whose source is the run `run_id`."""
    if not run_id:
        return []
    return [r for r in runs if (source_of(r) or {}).get("run_id") == run_id]
