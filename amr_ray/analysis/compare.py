"""Which paired comparisons the report and the dashboard show, over trials/ rows: pure.

Input: trials/ rows as a DataFrame (`Results.trials()`); output: `stats.PairedComparison`s
with `labels` saying what was compared, Holm-corrected over the family they are shown in.

Measures (the `ga.fitness` names): `score` = the learning score (sum of raw returns over the
learning episodes, the paper's fitness), `eval_final` = the last noise-free evaluation's mean
return, `eval_auc` = the mean over all evaluation points (area under the evaluation curve).

- In a GA run ("in-run"): AMR member j vs baseline member j of the same generation (same trial
  seed), pooled over all generations and in the last generation with pairs. These are
  selection-biased: the GA picked those genomes on the same kind of noisy runs, and the best
  generation is a maximum over noisy generation means.
- In an `amr-ray evaluate` run ("held-out"): per source genome, on fresh seeds, pairs by seed:
  AMR - baseline, shift - baseline, AMR - shift (shaping beyond the constant shift), AMR -
  random (the evolved genome vs a random draw), and once for the run random - baseline.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import pandas as pd

from amr_ray.analysis.stats import MIN_N, PairedComparison, paired_comparison, with_holm
from amr_ray.evolution.genetics import FITNESS_FIELDS

# ga.fitness name -> trials/ column. Comparisons are on raw returns only, whatever the GA
# selected on: the augmented score contains the AMR's own output (SPEC §3b).
MEASURE_COLUMNS: dict[str, str] = {m: c for m, c in FITNESS_FIELDS.items() if m != "augmented"}
MEASURE_LABELS: dict[str, str] = {
    "score": "learning score",
    "eval_final": "final evaluation",
    "eval_auc": "evaluation AUC",
}
# (arm, against) per source genome, then once per run
GENOME_CONTRASTS: tuple[tuple[str, str], ...] = (
    ("amr", "baseline"),
    ("shift", "baseline"),
    ("amr", "shift"),
    ("amr", "random"),
)
RUN_CONTRASTS: tuple[tuple[str, str], ...] = (("random", "baseline"),)
ARM_LABELS = {"amr": "AMR", "baseline": "baseline", "random": "random genome", "shift": "shift"}
SELECTION_BIAS_NOTE = (
    "selection-biased: the GA selected these genomes on the same noisy runs, and the "
    "'best generation' is a maximum over noisy generation means"
)


def available_measures(trials: pd.DataFrame) -> list[str]:
    """The measures with at least one value in these rows, in MEASURE_COLUMNS order."""
    return [
        m for m, c in MEASURE_COLUMNS.items() if c in trials.columns and trials[c].notna().any()
    ]


def _ok(trials: pd.DataFrame) -> pd.DataFrame:
    return trials[trials.status == "ok"]


def is_heldout(trials: pd.DataFrame, manifest: dict[str, Any] | None = None) -> bool:
    """An `amr-ray evaluate` run: its manifest says so, or its rows name a source run or
    carry a control arm."""
    if manifest and isinstance(manifest.get("config"), dict) and manifest["config"].get("evaluate"):
        return True
    if "source_run_id" in trials.columns and trials.source_run_id.notna().any():
        return True
    return bool(trials.arm.isin(["random", "shift"]).any())


# -- in-run ----------------------------------------------------------------------------------
def in_run_pairs(
    trials: pd.DataFrame, measure: str, generations: tuple[int, int] | None = None
) -> pd.DataFrame:
    """AMR j vs baseline j of the same generation and seed, both ok, both with a value."""
    col = MEASURE_COLUMNS[measure]
    cols = ["generation", "member", "seed", "amr", "baseline"]
    if col not in trials.columns:
        return pd.DataFrame(columns=cols)
    t = _ok(trials)
    if generations is not None:
        t = t[t.generation.between(*generations)]
    key = ["generation", "member", "seed"]
    a = t[t.arm == "amr"][[*key, col]].rename(columns={col: "amr"})
    b = t[t.arm == "baseline"][[*key, col]].rename(columns={col: "baseline"})
    p = a.merge(b, on=key).dropna(subset=["amr", "baseline"])
    return p.sort_values(key).reset_index(drop=True)[cols]


def in_run_comparisons(
    trials: pd.DataFrame, *, seed: int = 0, min_n: int = MIN_N, n_resamples: int = 9_999
) -> list[PairedComparison]:
    """Per measure: all generations pooled, and the last generation with pairs. One Holm
    family: everything returned."""
    out = []
    for i, measure in enumerate(available_measures(trials)):
        pooled = in_run_pairs(trials, measure)
        if pooled.empty:
            continue
        last = int(pooled.generation.max())
        scopes = [
            ("all generations", pooled),
            (f"generation {last}", pooled[pooled.generation == last]),
        ]
        for j, (scope, p) in enumerate(scopes):
            out.append(
                paired_comparison(
                    p.amr.to_numpy(float),
                    p.baseline.to_numpy(float),
                    measure=measure,
                    rng=np.random.default_rng([seed, i, j]),
                    min_n=min_n,
                    n_resamples=n_resamples,
                    labels={
                        "scope": scope,
                        "arm": "amr",
                        "against": "baseline",
                        "first_generation": int(p.generation.min()),
                        "last_generation": int(p.generation.max()),
                        "selection_biased": True,
                    },
                )
            )
    return with_holm(out)


# -- held-out --------------------------------------------------------------------------------
def genome_ids(trials: pd.DataFrame) -> list[str]:
    """The source genomes of a held-out run (source_trial_id of its AMR rows), by member."""
    if "source_trial_id" not in trials.columns:
        return []
    a = trials[(trials.arm == "amr") & trials.source_trial_id.notna()]
    return list(dict.fromkeys(a.sort_values("member").source_trial_id.astype(str)))


def heldout_pairs(
    trials: pd.DataFrame, measure: str, arm: str, against: str, genome: str | None
) -> pd.DataFrame:
    """(seed, x, y): `arm` (of `genome`, for amr and shift) vs `against` on the same seed."""
    col = MEASURE_COLUMNS[measure]
    if col not in trials.columns:
        return pd.DataFrame(columns=["seed", "x", "y"])
    t = _ok(trials)

    def side(a: str, name: str) -> pd.DataFrame:
        s = t[t.arm == a]
        if a in ("amr", "shift") and genome is not None:
            s = s[s.source_trial_id.astype(str) == genome]
        s = s[["seed", col]].dropna().drop_duplicates("seed")
        return s.rename(columns={col: name})

    p = side(arm, "x").merge(side(against, "y"), on="seed")
    return p.sort_values("seed").reset_index(drop=True)


def heldout_comparisons(
    trials: pd.DataFrame, *, seed: int = 0, min_n: int = MIN_N, n_resamples: int = 9_999
) -> list[PairedComparison]:
    """Per genome x measure x contrast (GENOME_CONTRASTS), then per measure RUN_CONTRASTS.
    One Holm family: everything returned."""
    out: list[PairedComparison] = []
    genomes = genome_ids(trials)
    work: list[tuple[str | None, str, str, str]] = [
        (g, m, a, b)
        for g in genomes
        for m in available_measures(trials)
        for a, b in GENOME_CONTRASTS
    ]
    work += [(None, m, a, b) for m in available_measures(trials) for a, b in RUN_CONTRASTS]
    for i, (genome, measure, arm, against) in enumerate(work):
        p = heldout_pairs(trials, measure, arm, against, genome)
        if p.empty:
            continue
        out.append(
            paired_comparison(
                p.x.to_numpy(float),
                p.y.to_numpy(float),
                measure=measure,
                rng=np.random.default_rng([seed, i]),
                min_n=min_n,
                n_resamples=n_resamples,
                labels={
                    "genome": genome,
                    "genome_rank": None if genome is None else genomes.index(genome),
                    "arm": arm,
                    "against": against,
                    "contrast": f"{ARM_LABELS[arm]} - {ARM_LABELS[against]}",
                    "selection_biased": False,
                },
            )
        )
    return with_holm(out)


def by_labels(comparisons: Sequence[PairedComparison], **labels: Any) -> list[PairedComparison]:
    """The comparisons whose labels (and measure) match all of `labels`."""

    def match(c: PairedComparison) -> bool:
        return all(
            (c.measure if k == "measure" else c.labels.get(k)) == v for k, v in labels.items()
        )

    return [c for c in comparisons if match(c)]
