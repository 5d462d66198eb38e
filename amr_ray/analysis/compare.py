"""Which paired comparisons the report and the dashboard show, over trials/ rows: pure.

Input: trials/ rows as a DataFrame (`Results.trials()`); output: `stats.PairedComparison`s
with `labels` saying what was compared, Holm-corrected over the family they are shown in.

Measures (the `ga.fitness` names): `score` = the learning score (sum of raw returns over the
learning episodes, the paper's fitness), `eval_final` = the last noise-free evaluation's mean
return, `eval_auc` = the mean over all evaluation points (area under the evaluation curve).

- In a GA run ("in-run"): AMR member j vs baseline member j of the same population and
  generation (same trial seed; `pair_trials` owns the pairing), pooled over all generations
  and in the last generation with pairs. These are not selection-biased: every AMR member
  of a generation is an offspring whose own trial nobody selected (its parents were chosen
  on earlier generations' trials, on other seeds), run once on a fresh trial seed against
  the baseline on that seed, and the scopes are fixed (all, last), never "the best". They
  estimate the effect of the GA's population at that point, not of the best genome it found
  (that is `amr-ray evaluate`'s job); the report's "best generation" and "AMR best" are the
  selection-biased figures.
- In an `amr-ray evaluate` run ("held-out"): per source genome, on fresh seeds, pairs by seed:
  AMR - baseline, shift - baseline, AMR - shift (shaping beyond the constant shift), AMR -
  random (the evolved genome vs a random draw), AMR - best shift (of a sweep, on the
  confirmation seeds only), AMR - affine and affine - baseline (r' = (1 + k) r + c fitted to
  the genome), AMR - realised offset and realised offset - baseline (its per-episode offset
  replayed), AMR - <input> frozen (what that AMR input's variation carries), and once for
  the run random - baseline and best shift - baseline.
  A contrast with no rows (a control the run did not have, or an affine genome's affine
  control, which is the genome itself: `heldout_pairs`) is left out.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import pandas as pd

from amr_ray.analysis.evaluation import FREEZE_ARMS
from amr_ray.analysis.stats import MIN_N, PairedComparison, paired_comparison, with_holm
from amr_ray.evolution.genetics import FITNESS_FIELDS, GENOME_SIZES
from amr_ray.learner.features import FEATURE_LABELS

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
    ("amr", "bestshift"),
    ("amr", "affine"),
    ("affine", "baseline"),
    ("amr", "realised"),
    ("realised", "baseline"),
    *(("amr", arm) for arm in FREEZE_ARMS),
)
RUN_CONTRASTS: tuple[tuple[str, str], ...] = (("random", "baseline"), ("bestshift", "baseline"))
ARM_LABELS = {
    "amr": "AMR",
    "baseline": "baseline",
    "random": "random genome",
    "shift": "shift",
    "sweep": "shift sweep",
    "bestshift": "best shift",
    "affine": "affine",
    "realised": "realised offset",
    **{arm: f"{label} frozen" for arm, label in zip(FREEZE_ARMS, FEATURE_LABELS, strict=True)},
}
IN_RUN_NOTE = (
    "not selection-biased: each pair is an unselected offspring, run once on a fresh trial "
    "seed, against the baseline on that seed; they measure the GA's population, not the best "
    "genome it found (for that: amr-ray evaluate)"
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
    return bool(trials.arm.isin([a for a in ARM_LABELS if a not in ("amr", "baseline")]).any())


# -- pairing: the one place that says which two trials form a pair ------------------------
# A pair is two trials on the same trial seed (same env seeds, same network initialisation)
# of the same population and generation. The population is part of the key because trial
# seeds depend only on the GA seed and the generation: two populations of a study with the
# same GA seed (e.g. Reacher and Ant, seed 1) have the same seeds, and must never pair.
# In a GA run baseline j is the control of AMR member j, so the member is part of the key
# too; in a held-out run the arms are laid out differently (AMR member k*N + s, baseline
# member s), so there the seed alone names the pair within the population.
IN_RUN_KEY: tuple[str, ...] = ("population", "generation", "member", "seed")
HELDOUT_KEY: tuple[str, ...] = ("population", "generation", "seed")


def pair_trials(
    trials: pd.DataFrame,
    arm: str,
    against: str,
    *,
    key: Sequence[str] = IN_RUN_KEY,
    column: str | None = None,
    genome: str | None = None,
    suffixes: tuple[str, str] = ("_x", "_y"),
) -> pd.DataFrame:
    """The ok trials of `arm` joined with the ok trials of `against` on `key`: one row per
    pair, every other column of both sides suffixed with `suffixes`, sorted by `key`.

    `column`: keep only pairs with a value in that column on both sides. `genome`: only the
    `arm` / `against` rows of that source genome (`source_trial_id`) where the arm has one
    (amr, shift and the per-genome controls). Should a key repeat on one side (never in a
    store the writer wrote), the first row wins, so every trial is in at most one pair.
    """
    t = _ok(trials)
    if "population" not in t.columns:  # rows of one population that do not name it
        t = t.assign(population="")

    def side(a: str) -> pd.DataFrame:
        s = t[t.arm == a]
        if genome is not None and "source_trial_id" in s and s.source_trial_id.notna().any():
            s = s[s.source_trial_id.astype(str) == genome]
        if column is not None:
            s = s[s[column].notna()]
        return s.drop_duplicates(list(key))

    p = side(arm).merge(side(against), on=list(key), suffixes=suffixes)
    return p.sort_values(list(key)).reset_index(drop=True)


# -- in-run ----------------------------------------------------------------------------------
def in_run_pairs(
    trials: pd.DataFrame, measure: str, generations: tuple[int, int] | None = None
) -> pd.DataFrame:
    """AMR j vs baseline j of the same population, generation and seed (`pair_trials`),
    both ok, both with a value: columns IN_RUN_KEY, amr, baseline, episodes (per_episode)."""
    col = MEASURE_COLUMNS[measure]
    cols = [*IN_RUN_KEY, "amr", "baseline", "episodes"]
    if col not in trials.columns:
        return pd.DataFrame(columns=cols)
    t = trials if generations is None else trials[trials.generation.between(*generations)]
    p = pair_trials(t, "amr", "baseline", column=col, suffixes=("_amr", "_baseline"))
    p = p.rename(columns={f"{col}_amr": "amr", f"{col}_baseline": "baseline"})
    return p.assign(episodes=per_episode(p, measure, ("_amr", "_baseline")))[cols]


def per_episode(pairs: pd.DataFrame, measure: str, suffixes: tuple[str, str]) -> float | None:
    """The divisor that turns `measure` into per-episode units for these pairs: 1 for the
    evaluation measures (already mean returns per episode); for the learning score (a sum
    over the learning episodes) the trials' episode count, when every trial of every pair
    ran the same number (else None: a mean of sums over different lengths has no unit)."""
    if measure != "score":
        return 1.0
    cols = [f"episodes{s}" for s in suffixes]
    if pairs.empty or any(c not in pairs.columns for c in cols):
        return None
    counts = pd.unique(pairs[cols].to_numpy().ravel())
    if len(counts) != 1 or pd.isna(counts[0]) or counts[0] <= 0:
        return None
    return float(counts[0])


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
                    episodes=_divisor(p),
                    rng=np.random.default_rng([seed, i, j]),
                    min_n=min_n,
                    n_resamples=n_resamples,
                    labels={
                        "scope": scope,
                        "arm": "amr",
                        "against": "baseline",
                        "first_generation": int(p.generation.min()),
                        "last_generation": int(p.generation.max()),
                        "selection_biased": False,
                    },
                )
            )
    return with_holm(out)


def _divisor(pairs: pd.DataFrame) -> float | None:
    e = pairs.episodes.iloc[0] if len(pairs) else None
    return None if e is None or pd.isna(e) else float(e)


# -- held-out --------------------------------------------------------------------------------
def genome_ids(trials: pd.DataFrame) -> list[str]:
    """The source genomes of a held-out run (source_trial_id of its AMR rows), by member."""
    if "source_trial_id" not in trials.columns:
        return []
    a = trials[(trials.arm == "amr") & trials.source_trial_id.notna()]
    return list(dict.fromkeys(a.sort_values("member").source_trial_id.astype(str)))


def is_affine_genome(trials: pd.DataFrame, genome: str | None) -> bool:
    """Whether the source genome `genome` of a held-out run is an affine one (amr.kind
    affine: 2 genes (c, k), not the AMR network's), read off its AMR rows."""
    if genome is None or "genome" not in trials.columns:
        return False
    rows = trials[(trials.arm == "amr") & (trials.source_trial_id.astype(str) == genome)]
    return bool(len(rows)) and len(rows.genome.iloc[0]) == GENOME_SIZES["affine"]


def heldout_pairs(
    trials: pd.DataFrame, measure: str, arm: str, against: str, genome: str | None
) -> pd.DataFrame:
    """(seed, x, y, episodes): `arm` vs `against` on the same seed of the same population
    (`pair_trials` with HELDOUT_KEY); an arm whose rows name a source genome (amr, shift,
    affine, realised, freeze_*: source_trial_id) only that genome's rows; `per_episode`.

    None (no rows) for the affine control of an affine genome: its affine fit is the genome
    itself, run on the same seeds, i.e. the same trials (identical scores in docs/data), so
    AMR - affine would be 0 by construction and affine - baseline AMR - baseline again."""
    col = MEASURE_COLUMNS[measure]
    cols = ["seed", "x", "y", "episodes"]
    if col not in trials.columns:
        return pd.DataFrame(columns=cols)
    if "affine" in (arm, against) and is_affine_genome(trials, genome):
        return pd.DataFrame(columns=cols)
    p = pair_trials(trials, arm, against, key=HELDOUT_KEY, column=col, genome=genome)
    p = p.rename(columns={f"{col}_x": "x", f"{col}_y": "y"})
    return p.assign(episodes=per_episode(p, measure, ("_x", "_y")))[cols]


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
                episodes=_divisor(p),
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


def freezing_families(comparisons: Sequence[PairedComparison]) -> list[dict[str, Any]]:
    """Per genome and measure, AMR - (that genome with input i frozen at its running mean)
    for every input frozen, with the t-test's p Holm-corrected over those inputs only: the
    family of "which input carries the effect" (docs/results.md §7.3), apart from the whole
    table's Holm. JSON-ready; [] without freeze arms."""
    from amr_ray.analysis.stats import holm_adjust

    groups: dict[tuple[Any, str], list[PairedComparison]] = {}
    for c in comparisons:
        if c.labels.get("arm") == "amr" and c.labels.get("against") in FREEZE_ARMS:
            groups.setdefault((c.labels.get("genome"), c.measure), []).append(c)
    out = []
    for (genome, measure), comps in groups.items():
        adjusted = holm_adjust([c.p_t for c in comps])
        out.append({
            "genome": genome,
            "genome_rank": comps[0].labels.get("genome_rank"),
            "measure": measure,
            "inputs": [
                {"arm": c.labels["against"], "label": ARM_LABELS[c.labels["against"]],
                 "n": c.n, "mean_diff": c.mean_diff, "ci_low": c.ci_low, "ci_high": c.ci_high,
                 "too_small": c.too_small, "p_t": c.p_t, "p_holm_inputs": p}
                for c, p in zip(comps, adjusted, strict=True)
            ],
        })  # fmt: skip
    return out


def sweep_summary(trials: pd.DataFrame, measure: str = "score") -> dict[str, Any] | None:
    """The shift sweep of a held-out run: per value its selection-seed trials (n, ok, mean
    of `measure` over the ok ones) and the value confirmed (the bestshift rows'); None
    without a sweep. The values are the reward_shift of the 'sweep' rows."""
    col = MEASURE_COLUMNS[measure]
    if "reward_shift" not in trials.columns or col not in trials.columns:
        return None
    sweep = trials[trials.arm == "sweep"]
    if sweep.empty:
        return None
    values = []
    for c, g in sweep.groupby("reward_shift", sort=True):
        ok = g[(g.status == "ok") & g[col].notna()][col].to_numpy(float)
        values.append(
            {
                "shift": float(c),
                "n": len(g),
                "ok": int(ok.size),
                "mean": float(ok.mean()) if ok.size else None,
            }
        )
    chosen = trials[trials.arm == "bestshift"].reward_shift.dropna().unique()
    return {
        "measure": measure,
        "selection_seeds": int(sweep.seed.nunique()),
        "values": values,
        "chosen": float(chosen[0]) if len(chosen) else None,
    }


def by_labels(comparisons: Sequence[PairedComparison], **labels: Any) -> list[PairedComparison]:
    """The comparisons whose labels (and measure) match all of `labels`."""

    def match(c: PairedComparison) -> bool:
        return all(
            (c.measure if k == "measure" else c.labels.get(k)) == v for k, v in labels.items()
        )

    return [c for c in comparisons if match(c)]


# -- several held-out runs of one source, pooled ---------------------------------------------
# The families of the analysis plan (docs/results.md): the primary one is AMR - baseline on
# one measure, Holm over the top-K genomes only; the shift contrasts are a secondary family.
POOLED_PRIMARY: tuple[tuple[str, str], ...] = (("amr", "baseline"),)
POOLED_SECONDARY: tuple[tuple[str, str], ...] = (("amr", "shift"), ("shift", "baseline"))


def pooled_heldout_comparisons(
    trials: pd.DataFrame,
    measure: str = "score",
    *,
    seed: int = 0,
    min_n: int = MIN_N,
    n_resamples: int = 9_999,
) -> tuple[list[PairedComparison], list[PairedComparison]]:
    """(primary, secondary) over the trials of several `amr-ray evaluate` runs of one source,
    read together (the caller checks that their seeds are disjoint). Pairs stay within each
    run (`pair_trials`: the population, i.e. the evaluate run, is part of the key); a genome
    is its source trial id, the same in every run. Each family is Holm-corrected on its own.
    Every comparison's bootstrap is seeded with `seed` alone, as the script this replaces
    did (docs/pooled_heldout.py, behind docs/results.md §3b), so its numbers reproduce."""
    genomes = genome_ids(trials)

    def family(contrasts: tuple[tuple[str, str], ...]) -> list[PairedComparison]:
        out = []
        for genome in genomes:
            for arm, against in contrasts:
                # by seed across the runs (disjoint): the bootstrap sees the pairs in the
                # order that script gave them, so the intervals reproduce too
                p = heldout_pairs(trials, measure, arm, against, genome)
                p = p.sort_values("seed", kind="stable")
                if p.empty:
                    continue
                out.append(
                    paired_comparison(
                        p.x.to_numpy(float),
                        p.y.to_numpy(float),
                        measure=measure,
                        episodes=_divisor(p),
                        rng=np.random.default_rng(seed),
                        min_n=min_n,
                        n_resamples=n_resamples,
                        labels={
                            "genome": genome,
                            "genome_rank": genomes.index(genome),
                            "arm": arm,
                            "against": against,
                            "contrast": f"{ARM_LABELS[arm]} - {ARM_LABELS[against]}",
                            "selection_biased": False,
                        },
                    )
                )
        return with_holm(out)

    return family(POOLED_PRIMARY), family(POOLED_SECONDARY)
