"""Statistics for "does the evolved AMR beat plain DDPG?": pure, no Ray, no I/O.

Everything random takes an explicit `np.random.Generator`; nothing here reads or writes a
file. The tests and estimators come from well-kept libraries wherever one exists:

- paired t-test: `scipy.stats.ttest_rel` (two-sided);
- Wilcoxon signed-rank test: `scipy.stats.wilcoxon` (two-sided, zero differences dropped
  (`zero_method="wilcox"`), `method="auto"`: the exact distribution for small n);
- 95% CI of the mean paired difference: BCa bootstrap, `scipy.stats.bootstrap(...,
  method="BCa")` (Efron & Tibshirani 1993, ch. 14);
- interquartile mean (IQM): `scipy.stats.trim_mean(x, 0.25)`, exactly rliable's
  `metrics.aggregate_iqm`;
- probability of improvement P(X > Y): rliable's definition (Agarwal et al., "Deep RL at the
  Edge of the Statistical Precipice", NeurIPS 2021, §4.3, `metrics.probability_of_improvement`):
  per task the Mann-Whitney U statistic of X vs Y over n*m, i.e. the fraction of all (x, y)
  pairs with x > y, ties counting one half, averaged over tasks (the tests check it against
  `scipy.stats.mannwhitneyu`);
- confidence intervals of IQM and P(X > Y): rliable's stratified bootstrap
  (`library.StratifiedBootstrap` / `get_interval_estimates`: runs resampled with replacement
  within each task, independently per task and per algorithm; percentile interval).

Why not rliable itself: rliable 1.2.0 (the current release) requires `arch < 8`, and
arch 7.2.0 does not import under pandas 3 (`TypeError: deprecate_kwarg() missing 1 required
positional argument` at `import arch`), which our `pandas>=2.2` resolves to. The stratified
bootstrap is a dozen lines, written here after rliable's definitions above.

Holm's step-down correction (Holm 1979) is implemented here (`holm`), a few documented lines;
the tests check it against `statsmodels.stats.multitest.multipletests(method="holm")`.

One test per contrast, chosen before the data (`PRIMARY_TEST`): the paired t-test. Its p is
the one Holm corrects (`p_holm`) and the one a conclusion rests on. The Wilcoxon signed-rank
p is a robustness column, uncorrected and never a second chance: where the two disagree the
t-test's answer stands, and the disagreement is itself worth reporting.

Effect sizes beside the raw mean difference: the same difference per learning episode
(`per_episode_*`: a learning score is a sum over `episodes` episodes; percentages of a
near-zero baseline mean little) and the standardised paired effect d_z = mean(d) / sd(d)
(Cohen 1988, §2.3.5; sd with n - 1), unitless.

Paired design: AMR agent i and baseline agent i share a trial seed (same env seeds, same
network initialisation), so the unit of analysis is the difference d_i = amr_i - baseline_i.
Below `MIN_N` pairs (default 5) no confidence interval is given ("n too small"): a bootstrap
of 2-4 differences is little more than their range.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass, field, replace
from typing import Any

import numpy as np
import numpy.typing as npt
from scipy import stats as sps

__all__ = [
    "CI_LEVEL",
    "MIN_N",
    "N_RESAMPLES",
    "PRIMARY_TEST",
    "ROBUSTNESS_TEST",
    "TOO_SMALL",
    "PairedComparison",
    "bca_ci",
    "d_z",
    "holm",
    "holm_adjust",
    "iqm",
    "iqm_ci",
    "paired_comparison",
    "paired_t_pvalue",
    "pct_vs",
    "probability_of_improvement",
    "stratified_bootstrap_ci",
    "t_mean_ci",
    "wilcoxon_pvalue",
    "with_holm",
]

MIN_N = 5  # fewest pairs for which a confidence interval is given
CI_LEVEL = 0.95
N_RESAMPLES = 9_999  # scipy.stats.bootstrap's default
TOO_SMALL = "n too small"
PRIMARY_TEST = "paired t-test"  # the p that Holm corrects
ROBUSTNESS_TEST = "Wilcoxon signed-rank"  # shown beside it, uncorrected

ArrayLike = npt.ArrayLike
FloatArray = npt.NDArray[np.float64]


def _finite_pairs(a: ArrayLike, b: ArrayLike) -> tuple[FloatArray, FloatArray]:
    x = np.asarray(a, dtype=np.float64).ravel()
    y = np.asarray(b, dtype=np.float64).ravel()
    if x.shape != y.shape:
        raise ValueError(f"paired samples differ in length: {x.size} vs {y.size}")
    ok = np.isfinite(x) & np.isfinite(y)
    return x[ok], y[ok]


def _no_spread(d: FloatArray) -> bool:
    """All values equal up to rounding (relative 1e-9): tests and BCa are undefined there."""
    return d.size == 0 or float(np.ptp(d)) <= 1e-9 * max(1.0, float(np.abs(d).max()))


def _none_if_nan(x: Any) -> float | None:
    v = float(x)
    return v if math.isfinite(v) else None


# -- tests -----------------------------------------------------------------------------------
def paired_t_pvalue(amr: ArrayLike, baseline: ArrayLike) -> float | None:
    """Two-sided p of the paired t-test (`scipy.stats.ttest_rel`); None for fewer than 2
    pairs or differences without spread (the t statistic is then undefined)."""
    x, y = _finite_pairs(amr, baseline)
    d = x - y
    if d.size < 2 or _no_spread(d):
        return None
    return _none_if_nan(sps.ttest_rel(x, y).pvalue)


def wilcoxon_pvalue(amr: ArrayLike, baseline: ArrayLike) -> float | None:
    """Two-sided p of the Wilcoxon signed-rank test (`scipy.stats.wilcoxon`, zero differences
    dropped, exact for small n); None when no difference is non-zero."""
    x, y = _finite_pairs(amr, baseline)
    d = x - y
    if np.count_nonzero(d) == 0:
        return None
    return _none_if_nan(sps.wilcoxon(x, y, zero_method="wilcox", method="auto").pvalue)


def d_z(amr: ArrayLike, baseline: ArrayLike) -> float | None:
    """Standardised paired effect: mean(d) / sd(d), d = amr - baseline, sd with n - 1;
    None for fewer than 2 pairs or differences without spread."""
    x, y = _finite_pairs(amr, baseline)
    d = x - y
    if d.size < 2 or _no_spread(d):
        return None
    return _none_if_nan(d.mean() / d.std(ddof=1))


def t_mean_ci(
    values: Sequence[float | None], level: float = CI_LEVEL
) -> tuple[float | None, float | None, float | None, int]:
    """(mean, low, high, n) of the finite values, with the Student-t CI of the mean
    (n - 1 degrees of freedom); low/high None for n < 2. For a handful of independent
    replicates (GA seeds), where a bootstrap would only see their range."""
    x = np.asarray([v for v in values if v is not None and math.isfinite(v)], dtype=np.float64)
    n = int(x.size)
    if n == 0:
        return None, None, None, 0
    m = float(x.mean())
    if n < 2:
        return m, None, None, n
    half = float(sps.t.ppf(0.5 + level / 2, n - 1) * x.std(ddof=1) / math.sqrt(n))
    return m, m - half, m + half, n


def bca_ci(
    values: ArrayLike,
    rng: np.random.Generator,
    *,
    level: float = CI_LEVEL,
    n_resamples: int = N_RESAMPLES,
    statistic: Callable[..., Any] = np.mean,
) -> tuple[float, float]:
    """BCa bootstrap CI of `statistic` (default the mean) via `scipy.stats.bootstrap`.

    Values without spread (up to rounding) have the degenerate interval [v, v] (BCa's
    acceleration is 0/0 there). Needs at least 2 values.
    """
    x = np.asarray(values, dtype=np.float64).ravel()
    if x.size < 2:
        raise ValueError("bca_ci: needs at least 2 values")
    if _no_spread(x):
        v = float(statistic(x))
        return v, v
    res = sps.bootstrap(
        (x,),
        statistic,
        n_resamples=n_resamples,
        confidence_level=level,
        method="BCa",
        vectorized=statistic is np.mean,
        rng=rng,
    )
    return float(res.confidence_interval.low), float(res.confidence_interval.high)


# -- rliable's aggregates --------------------------------------------------------------------
def iqm(values: ArrayLike) -> float:
    """Interquartile mean: the mean of the middle 50% (`scipy.stats.trim_mean(x, 0.25)`, as
    rliable's `aggregate_iqm`)."""
    x = np.asarray(values, dtype=np.float64).ravel()
    if x.size == 0:
        raise ValueError("iqm: no values")
    return float(sps.trim_mean(x, proportiontocut=0.25, axis=None))


def iqm_ci(
    strata: Sequence[ArrayLike],
    rng: np.random.Generator,
    *,
    level: float = CI_LEVEL,
    n_resamples: int = 2_000,
) -> tuple[float, float, float]:
    """IQM over all runs of all strata (tasks) with rliable's stratified-bootstrap percentile
    CI: (point, low, high). Each resample redraws every stratum's runs within that stratum
    (vectorised: `scipy.stats.trim_mean` along the resample axis)."""
    data = [np.asarray(t, dtype=np.float64).ravel() for t in strata]
    if not data or any(t.size == 0 for t in data):
        raise ValueError("iqm_ci: every stratum needs runs")
    point = iqm(np.concatenate(data))
    boot = np.concatenate(
        [t[rng.integers(0, t.size, size=(n_resamples, t.size))] for t in data], axis=1
    )
    values = sps.trim_mean(boot, proportiontocut=0.25, axis=1)
    alpha = (1.0 - level) / 2.0
    lo, hi = np.percentile(values, [100 * alpha, 100 * (1 - alpha)])
    return point, float(lo), float(hi)


def probability_of_improvement(
    x: ArrayLike | Sequence[ArrayLike], y: ArrayLike | Sequence[ArrayLike]
) -> float:
    """P(X > Y) after rliable: per task, the Mann-Whitney U of X vs Y over n*m (the share of
    all (x, y) pairs with x > y, ties one half); the mean over tasks.

    `x`, `y`: one sample each (one task), or equal-length sequences of samples (tasks).
    """
    xs, ys = _tasks(x), _tasks(y)
    if len(xs) != len(ys):
        raise ValueError("probability_of_improvement: x and y have different task counts")
    per_task = []
    for a, b in zip(xs, ys, strict=True):
        if a.size == 0 or b.size == 0:
            raise ValueError("probability_of_improvement: empty sample")
        # = scipy.stats.mannwhitneyu(a, b).statistic / (n m), without its per-call overhead
        # (this runs thousands of times inside a bootstrap); the tests check the equality
        greater = (a[:, None] > b[None, :]).sum()
        ties = (a[:, None] == b[None, :]).sum()
        per_task.append(float(greater + 0.5 * ties) / (a.size * b.size))
    return float(np.mean(per_task))


def _tasks(v: ArrayLike | Sequence[ArrayLike]) -> list[FloatArray]:
    if isinstance(v, np.ndarray) and v.ndim <= 1:
        return [v.astype(np.float64)]
    if isinstance(v, Sequence) and v and not np.isscalar(v[0]):
        return [np.asarray(t, dtype=np.float64).ravel() for t in v]
    return [np.asarray(v, dtype=np.float64).ravel()]


def stratified_bootstrap_ci(
    samples: Sequence[Sequence[ArrayLike]],
    statistic: Callable[..., float],
    rng: np.random.Generator,
    *,
    level: float = CI_LEVEL,
    n_resamples: int = 2_000,
) -> tuple[float, float, float]:
    """rliable's stratified bootstrap: (point estimate, low, high), percentile interval.

    `samples[k][t]` is the sample (runs) of group k (an algorithm) on stratum t (a task);
    each resample draws, for every group and stratum independently, as many runs with
    replacement from that stratum's runs. `statistic(*groups)` gets, per group, the list of
    its strata's (resampled) arrays, e.g. `lambda a, b: probability_of_improvement(a, b)`.
    """
    data = [[np.asarray(t, dtype=np.float64).ravel() for t in group] for group in samples]
    if not data or any(not g or any(t.size == 0 for t in g) for g in data):
        raise ValueError("stratified_bootstrap_ci: every group needs non-empty strata")
    point = float(statistic(*data))
    boot = np.empty(n_resamples, dtype=np.float64)
    for i in range(n_resamples):
        resampled = [[t[rng.integers(0, t.size, size=t.size)] for t in g] for g in data]
        boot[i] = statistic(*resampled)
    alpha = (1.0 - level) / 2.0
    lo, hi = np.percentile(boot, [100 * alpha, 100 * (1 - alpha)])
    return point, float(lo), float(hi)


# -- multiple comparisons --------------------------------------------------------------------
def holm(pvalues: Sequence[float]) -> list[float]:
    """Holm's step-down adjusted p-values (Holm 1979), in the input order.

    Sort p ascending: p_(1) <= ... <= p_(m); adjusted p_(i) = max_{j <= i} min(1, (m-j+1) p_(j)).
    Rejecting where the adjusted p <= alpha controls the family-wise error rate at alpha.
    """
    p = np.asarray(pvalues, dtype=np.float64)
    if p.ndim != 1 or np.any(~np.isfinite(p)) or np.any((p < 0) | (p > 1)):
        raise ValueError("holm: p-values must be finite numbers in [0, 1]")
    m = p.size
    if m == 0:
        return []
    order = np.argsort(p, kind="stable")
    scaled = np.minimum(1.0, (m - np.arange(m)) * p[order])
    adjusted = np.maximum.accumulate(scaled)
    out = np.empty(m, dtype=np.float64)
    out[order] = adjusted
    return [float(v) for v in out]


def holm_adjust(pvalues: Sequence[float | None]) -> list[float | None]:
    """`holm` over the p-values that exist; None stays None (not part of the family)."""
    idx = [i for i, p in enumerate(pvalues) if p is not None]
    adjusted = holm([float(pvalues[i]) for i in idx])  # type: ignore[arg-type]
    out: list[float | None] = [None] * len(pvalues)
    for i, a in zip(idx, adjusted, strict=True):
        out[i] = a
    return out


# -- the paired comparison -------------------------------------------------------------------
def pct_vs(diff: float | None, reference: float | None) -> float | None:
    """diff / |reference| * 100 (Reacher's negative scores read right); None if undefined."""
    if diff is None or reference is None or reference == 0 or not math.isfinite(reference):
        return None
    return diff / abs(reference) * 100.0


@dataclass(frozen=True)
class PairedComparison:
    """AMR (or another arm) vs baseline on one measure, over same-seed pairs."""

    measure: str
    n: int  # pairs with a finite value on both sides
    mean_amr: float | None
    mean_baseline: float | None
    mean_diff: float | None  # mean of amr_i - baseline_i
    pct: float | None  # mean_diff / |mean_baseline| * 100
    ci_low: float | None  # BCa bootstrap; None when n < min_n
    ci_high: float | None
    ci_level: float
    p_t: float | None  # PRIMARY_TEST: paired t-test, two-sided, uncorrected
    p_wilcoxon: float | None  # ROBUSTNESS_TEST, two-sided, uncorrected (never Holm'd)
    prob_improvement: float | None  # P(AMR > baseline), rliable's definition
    prob_ci_low: float | None  # stratified bootstrap (percentile); None when n < min_n
    prob_ci_high: float | None
    iqm_amr: float | None
    iqm_baseline: float | None
    wins: int  # pairs with amr_i > baseline_i
    min_n: int
    note: str | None = None  # TOO_SMALL below min_n
    # stratified-bootstrap percentile CIs of the IQMs (None when n < min_n)
    iqm_amr_ci: tuple[float, float] | None = None
    iqm_baseline_ci: tuple[float, float] | None = None
    p_holm: float | None = None  # p_t, Holm-corrected over the family it was reported in
    labels: dict[str, Any] = field(default_factory=dict)  # e.g. genome, arm, generation
    d_z: float | None = None  # mean_diff / sd of the differences (n - 1)
    episodes: float | None = None  # the divisor of the per-episode figures; None: not given
    per_episode_diff: float | None = None  # mean_diff / episodes
    per_episode_ci_low: float | None = None  # the CI / episodes (None when n < min_n)
    per_episode_ci_high: float | None = None
    test: str = PRIMARY_TEST

    @property
    def too_small(self) -> bool:
        return self.note == TOO_SMALL

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["too_small"] = self.too_small
        return d


def paired_comparison(
    amr: ArrayLike,
    baseline: ArrayLike,
    *,
    measure: str = "score",
    rng: np.random.Generator | None = None,
    seed: int = 0,
    min_n: int = MIN_N,
    level: float = CI_LEVEL,
    n_resamples: int = N_RESAMPLES,
    prob_resamples: int = 2_000,
    labels: Mapping[str, Any] | None = None,
    episodes: float | None = None,
) -> PairedComparison:
    """Compare `amr[i]` with `baseline[i]` (same seed i). Non-finite pairs are left out.

    Randomness (the bootstraps) comes from `rng`, or `np.random.default_rng(seed)`.
    `episodes`: each value is a sum over that many episodes (a learning score; 1 for a
    per-episode mean such as an evaluation return): the per-episode figures divide by it.
    """
    if episodes is not None and not (math.isfinite(episodes) and episodes > 0):
        raise ValueError(f"paired_comparison: episodes must be > 0, got {episodes}")
    if min_n < 2:
        raise ValueError("paired_comparison: min_n must be >= 2")
    rng = np.random.default_rng(seed) if rng is None else rng
    x, y = _finite_pairs(amr, baseline)
    n = int(x.size)
    d = x - y
    too_small = n < min_n
    mean_diff = float(d.mean()) if n else None
    mean_base = float(y.mean()) if n else None
    ci = (None, None) if too_small else bca_ci(d, rng, level=level, n_resamples=n_resamples)
    prob = probability_of_improvement(x, y) if n else None
    prob_ci: tuple[float | None, float | None] = (None, None)
    if not too_small:
        _, lo, hi = stratified_bootstrap_ci(
            [[x], [y]],
            probability_of_improvement,
            rng,
            level=level,
            n_resamples=prob_resamples,
        )
        prob_ci = (lo, hi)
    iqm_cis: list[tuple[float, float] | None] = [None, None]
    if not too_small:
        for i, v in enumerate((x, y)):
            _, lo, hi = iqm_ci([v], rng, level=level, n_resamples=prob_resamples)
            iqm_cis[i] = (lo, hi)
    return PairedComparison(
        measure=measure,
        n=n,
        mean_amr=float(x.mean()) if n else None,
        mean_baseline=mean_base,
        mean_diff=mean_diff,
        pct=pct_vs(mean_diff, mean_base),
        ci_low=ci[0],
        ci_high=ci[1],
        ci_level=level,
        p_t=paired_t_pvalue(x, y),
        p_wilcoxon=wilcoxon_pvalue(x, y),
        prob_improvement=prob,
        prob_ci_low=prob_ci[0],
        prob_ci_high=prob_ci[1],
        iqm_amr=iqm(x) if n else None,
        iqm_baseline=iqm(y) if n else None,
        wins=int((d > 0).sum()),
        min_n=min_n,
        note=TOO_SMALL if too_small else None,
        iqm_amr_ci=iqm_cis[0],
        iqm_baseline_ci=iqm_cis[1],
        labels=dict(labels or {}),
        d_z=d_z(x, y),
        episodes=episodes,
        per_episode_diff=_per(mean_diff, episodes),
        per_episode_ci_low=_per(ci[0], episodes),
        per_episode_ci_high=_per(ci[1], episodes),
    )


def _per(value: float | None, episodes: float | None) -> float | None:
    return None if value is None or episodes is None else value / episodes


def with_holm(comparisons: Sequence[PairedComparison]) -> list[PairedComparison]:
    """The same comparisons with `p_holm` filled in: Holm over this family (every comparison
    passed, in one call) of the primary test's p (`p_t`) only."""
    pt = holm_adjust([c.p_t for c in comparisons])
    return [replace(c, p_holm=a) for c, a in zip(comparisons, pt, strict=True)]
