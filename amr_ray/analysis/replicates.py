"""GA replicates as the unit of inference (issue 16): pure, no Ray, no I/O.

"Evolving an AMR helps" is a claim about the GA, so its evidence is R independent GA runs
(replicates) of one protocol, each with its own held-out evaluation. Per replicate r the
held-out stage gives, on each of its fresh seeds s, the AMR agents' scores (one per top-K
genome) and the control's score on the same seed. From those:

- the seed-level difference d_rs = mean over the K genomes of (AMR_ks - control_s);
- the replicate's gain g_r = mean over its seeds of d_rs (and in % of |mean control_r|);
- across replicates: the interquartile mean IQM(g_1..g_R) (`stats.iqm`), with rliable's
  stratified bootstrap CI (strata = replicates: each replicate's seeds are resampled within
  that replicate, g_r recomputed, then the IQM; percentile interval), and P(gain > 0) = the
  share of bootstrap IQMs above 0, beside the plain count of replicates whose gain is > 0.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from amr_ray.analysis.stats import CI_LEVEL, MIN_N, bca_ci, iqm, stratified_bootstrap

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class ReplicateHeldout:
    """One replicate's held-out scores: amr[k][s] for genome k on seed s; control[s] for a
    control the genomes share (plain DDPG, the best shift), or control[k][s] for one each
    genome has its own of (its mean-A shift, realised offset, affine fit)."""

    name: str
    amr: Sequence[Sequence[float]]
    control: Sequence[float] | Sequence[Sequence[float]]
    genomes: Sequence[str] = ()  # the K genomes' names (source trial ids), where known

    def arrays(self) -> tuple[FloatArray, FloatArray]:
        """amr as K x S and the control as K x S (a shared one repeated per genome)."""
        a = np.asarray(self.amr, dtype=np.float64)
        c = np.asarray(self.control, dtype=np.float64)
        if a.ndim != 2 or a.shape[1] == 0 or c.ndim not in (1, 2) or c.shape[-1] != a.shape[1]:
            raise ValueError(f"{self.name}: amr must be K x S with S = the control's seeds > 0")
        if c.ndim == 2 and c.shape[0] != a.shape[0]:
            raise ValueError(f"{self.name}: a per-genome control needs one row per genome")
        return a, np.broadcast_to(c, a.shape)

    @property
    def n_seeds(self) -> int:
        return int(np.shape(self.control)[-1])

    def seed_differences(self) -> FloatArray:
        a, c = self.arrays()
        return (a - c).mean(axis=0)


@dataclass(frozen=True)
class AcrossReplicates:
    gains: dict[str, float]  # g_r by replicate
    gains_pct: dict[str, float | None]  # g_r in % of |mean control_r|
    iqm: float
    ci_low: float
    ci_high: float
    p_gain_positive: float  # share of bootstrap IQMs > 0
    positive: int  # replicates with g_r > 0
    n_replicates: int

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def across_replicates(
    replicates: Sequence[ReplicateHeldout],
    rng: np.random.Generator,
    *,
    level: float = CI_LEVEL,
    n_resamples: int = 2_000,
) -> AcrossReplicates:
    """The study-level summary of the held-out gains of R replicates (module docstring)."""
    if not replicates:
        raise ValueError("across_replicates: no replicate")
    diffs = [r.seed_differences() for r in replicates]
    gains = np.array([d.mean() for d in diffs])
    # one group whose strata are the replicates: their seeds resampled within each
    _, iqms = stratified_bootstrap(
        [diffs], lambda strata: iqm([t.mean() for t in strata]), rng, n_resamples=n_resamples
    )
    alpha = (1.0 - level) / 2.0
    lo, hi = np.percentile(iqms, [100 * alpha, 100 * (1 - alpha)])
    pct: dict[str, float | None] = {}
    for r, g in zip(replicates, gains, strict=True):
        ref = float(np.mean(r.control))
        pct[r.name] = None if ref == 0 else 100.0 * float(g) / abs(ref)
    return AcrossReplicates(
        gains={r.name: float(g) for r, g in zip(replicates, gains, strict=True)},
        gains_pct=pct,
        iqm=iqm(gains),
        ci_low=float(lo),
        ci_high=float(hi),
        p_gain_positive=float(np.mean(iqms > 0)),
        positive=int((gains > 0).sum()),
        n_replicates=len(replicates),
    )


# -- from an evaluate run's trials/ rows ----------------------------------------------------
# The controls a replicate's gain is taken against: plain DDPG, and the best constant shift
# of a sweep (chosen on selection seeds, confirmed on the evaluation seeds).
REPLICATE_CONTROLS: tuple[str, ...] = ("baseline", "bestshift")
# ... and, secondary (docs/results.md §7.0), each genome's own controls fitted to its source
# trial: the constant shift of its mean beta*A, its realised per-episode offset, its affine
# fit (1 + k) r + c. A replicate's gain against one is the mean over seeds of the mean over
# its genomes of (AMR_k - control_k).
PER_GENOME_CONTROLS: tuple[str, ...] = ("shift", "realised", "affine")


def heldout_replicate(
    name: str, trials: Any, against: str, measure: str = "score"
) -> ReplicateHeldout | None:
    """One replicate's held-out scores from its evaluate run's trials/ rows: per source
    genome (`compare.genome_ids`), its AMR trials paired by seed with `against` through the
    one pairing function (`compare.heldout_pairs`); kept are the seeds on which every genome
    has a pair (a failed trial drops its seed from the replicate, not just one genome's
    pair, so that d_rs is a mean over the same K genomes on every seed). Against a
    per-genome control each genome is paired with its own (control K x S). None when no
    seed is left (or the run has no such control)."""
    from amr_ray.analysis.compare import genome_ids, heldout_pairs

    genomes = genome_ids(trials)
    if not genomes:
        return None
    per = [heldout_pairs(trials, measure, "amr", against, g).set_index("seed") for g in genomes]
    common = sorted(set.intersection(*(set(p.index) for p in per)))
    if not common:
        return None
    controls = [p.loc[common, "y"].to_numpy(float).tolist() for p in per]
    shared = all(c == controls[0] for c in controls)  # the same trial paired with every genome
    return ReplicateHeldout(
        name=name,
        amr=[p.loc[common, "x"].to_numpy(float).tolist() for p in per],
        control=controls[0] if shared else controls,
        genomes=tuple(genomes),
    )


def _mean_ci(d: FloatArray, rng: np.random.Generator, level: float) -> dict[str, Any]:
    """The mean of paired differences with its BCa CI (`stats.bca_ci`), none below MIN_N
    (the report's rule for a paired CI)."""
    small = d.size < MIN_N
    lo, hi = (None, None) if small else bca_ci(d, rng, level=level)
    return {"diff": float(d.mean()), "n": int(d.size), "ci_low": lo, "ci_high": hi}


def replicate_summary(
    by_replicate: dict[str, Any],
    *,
    against: str,
    measure: str,
    rng: np.random.Generator,
    level: float = CI_LEVEL,
    n_resamples: int = 2_000,
) -> dict[str, Any] | None:
    """Per replicate (name -> its evaluate run's trials) the held-out gain over `against`,
    and across them `across_replicates`; None when no replicate has such pairs. A replicate
    without pairs is listed (seeds 0) and left out of the across-replicates figures."""
    reps: list[ReplicateHeldout] = []
    missing: list[str] = []
    for name, trials in by_replicate.items():
        r = heldout_replicate(name, trials, against, measure)
        if r is None:
            missing.append(name)
        else:
            reps.append(r)
    if not reps:
        return None
    a = across_replicates(reps, rng, level=level, n_resamples=n_resamples)
    rows = []
    for r in reps:  # after the across-replicates bootstrap: its draws stay what they were
        amr, control = r.arrays()
        gain = _mean_ci(r.seed_differences(), rng, level)
        rows.append(
            {
                "replicate": r.name,
                "genomes": len(r.amr),
                "seeds": r.n_seeds,
                "gain": a.gains[r.name],
                "gain_pct": a.gains_pct[r.name],
                "control_mean": float(np.mean(r.control)),
                "ci_low": gain["ci_low"],
                "ci_high": gain["ci_high"],
                # per genome: AMR_k - control on the replicate's seeds (the forest's rows)
                "per_genome": [
                    {"genome": str(name), **_mean_ci(amr[k] - control[k], rng, level)}
                    for k, name in enumerate(r.genomes or [f"#{k}" for k in range(len(amr))])
                ],
            }
        )
    return {
        "measure": measure,
        "against": against,
        "level": level,
        "replicates": rows,
        "without_pairs": missing,
        **{k: v for k, v in a.to_dict().items() if k not in ("gains", "gains_pct")},
    }


# -- two searches against each other: the AMR's replicates vs the affine search's -----------
@dataclass(frozen=True)
class SearchContrast:
    """IQM of the held-out gains of search X's replicates minus search Y's (e.g. the AMR's
    25 weights vs the compute-matched (c, k) search, each against its own replicates'
    control), with a stratified bootstrap CI (every replicate's seeds resampled within it,
    in both searches), P(difference > 0) (share of bootstrap differences above 0) and
    rliable's P(X > Y) over the replicate gains (Mann-Whitney U / nm)."""

    iqm_x: float
    iqm_y: float
    diff: float
    ci_low: float
    ci_high: float
    p_diff_positive: float
    prob_x_beats_y: float
    n_x: int
    n_y: int

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def contrast_searches(
    x: Sequence[ReplicateHeldout],
    y: Sequence[ReplicateHeldout],
    rng: np.random.Generator,
    *,
    level: float = CI_LEVEL,
    n_resamples: int = 2_000,
) -> SearchContrast:
    """`SearchContrast` of the replicates of two searches (module docstring's gains)."""
    from amr_ray.analysis.stats import probability_of_improvement

    if not x or not y:
        raise ValueError("contrast_searches: each search needs a replicate")
    dx = [r.seed_differences() for r in x]
    dy = [r.seed_differences() for r in y]

    def iqm_of(strata: Sequence[FloatArray]) -> float:
        return iqm([t.mean() for t in strata])

    point, boot = stratified_bootstrap(
        [dx, dy], lambda a, b: iqm_of(a) - iqm_of(b), rng, n_resamples=n_resamples
    )
    alpha = (1.0 - level) / 2.0
    lo, hi = np.percentile(boot, [100 * alpha, 100 * (1 - alpha)])
    gx = np.array([d.mean() for d in dx])
    gy = np.array([d.mean() for d in dy])
    return SearchContrast(
        iqm_x=iqm(gx),
        iqm_y=iqm(gy),
        diff=point,
        ci_low=float(lo),
        ci_high=float(hi),
        p_diff_positive=float(np.mean(boot > 0)),
        prob_x_beats_y=probability_of_improvement(gx, gy),
        n_x=len(x),
        n_y=len(y),
    )
