"""amr_ray.analysis.stats against values computed independently: hand computations, closed
forms, published reference output (R's `t.test` on Student's sleep data) and statsmodels."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.special import ndtr, ndtri
from scipy.stats import mannwhitneyu
from statsmodels.stats.multitest import multipletests

from amr_ray.analysis import stats

# Student's (1908) sleep data (Cushny & Peebles), R's `sleep` data set: extra hours of sleep
# with drug 1 and drug 2 on the same ten patients.
SLEEP_1 = [0.7, -1.6, -0.2, -1.2, -0.1, 3.4, 3.7, 0.8, 0.0, 2.0]
SLEEP_2 = [1.9, 0.8, 1.1, 0.1, -0.1, 4.4, 5.5, 1.6, 4.6, 3.4]


def test_paired_t_matches_published_and_closed_form() -> None:
    # R: t.test(extra ~ group, data = sleep, paired = TRUE):
    #   t = -4.0621, df = 9, p-value = 0.002833, 95% CI -2.4598858 -0.7001142, mean diff -1.58
    assert stats.paired_t_pvalue(SLEEP_1, SLEEP_2) == pytest.approx(0.002833, abs=5e-7)
    # d = 1..5: t = 3 / (sqrt(2.5) / sqrt(5)) = sqrt(18), df = 4; Student's t CDF with 4 df in
    # closed form: F(t) = 1/2 + (3/4) (x - x^3/3), x = t / sqrt(t^2 + 4)
    t = math.sqrt(18.0)
    x = t / math.sqrt(t * t + 4)
    p = 2 * (1 - (0.5 + 0.75 * (x - x**3 / 3)))
    assert stats.paired_t_pvalue([1, 2, 3, 4, 5], [0, 0, 0, 0, 0]) == pytest.approx(p, rel=1e-9)
    assert p == pytest.approx(0.0132356, abs=1e-7)
    # undefined: one pair, or no spread in the differences
    assert stats.paired_t_pvalue([1.0], [0.0]) is None
    assert stats.paired_t_pvalue([2, 3, 4], [1, 2, 3]) is None


def test_wilcoxon_exact_small_n_by_hand() -> None:
    # all n differences positive: W- = 0, P = 2 / 2^n two-sided (exact null distribution)
    assert stats.wilcoxon_pvalue([1, 2, 3, 4, 5], [0] * 5) == pytest.approx(2 / 32)
    assert stats.wilcoxon_pvalue([1, 2, 3, 4, 5, 6], [0] * 6) == pytest.approx(2 / 64)
    # one negative difference of rank 2: W- = 2; subsets of {1..6} with rank sum <= 2 are
    # {}, {1}, {2}: P = 2 * 3 / 64
    assert stats.wilcoxon_pvalue([1, -2, 3, 4, 5, 6], [0] * 6) == pytest.approx(6 / 64)
    # zero differences are dropped (zero_method="wilcox"): the same as n = 5 above
    assert stats.wilcoxon_pvalue([7, 1, 2, 3, 4, 5], [7, 0, 0, 0, 0, 0]) == pytest.approx(2 / 32)
    assert stats.wilcoxon_pvalue([1, 2, 3], [1, 2, 3]) is None


def _bca_by_hand(x: np.ndarray, level: float, b: int, rng: np.random.Generator) -> tuple:
    """Efron & Tibshirani (1993) eq. 14.9-14.15, written out independently of scipy."""
    n = x.size
    theta = x.mean()
    boot = x[rng.integers(0, n, size=(b, n))].mean(axis=1)
    z0 = ndtri(np.mean(boot < theta))
    jack = np.array([np.delete(x, i).mean() for i in range(n)])
    dj = jack.mean() - jack
    a = (dj**3).sum() / (6 * (dj**2).sum() ** 1.5)
    out = []
    for q in ((1 - level) / 2, 1 - (1 - level) / 2):
        z = ndtri(q)
        alpha = ndtr(z0 + (z0 + z) / (1 - a * (z0 + z)))
        out.append(np.quantile(boot, alpha))
    return tuple(out)


def test_bca_ci_agrees_with_hand_bca_and_is_deterministic() -> None:
    x = np.random.default_rng(11).lognormal(0.0, 1.0, 30)  # skewed: BCa != percentile
    lo, hi = stats.bca_ci(x, np.random.default_rng(1), n_resamples=40_000)
    h_lo, h_hi = _bca_by_hand(x, 0.95, 40_000, np.random.default_rng(2))
    width = h_hi - h_lo
    assert lo == pytest.approx(h_lo, abs=0.03 * width)
    assert hi == pytest.approx(h_hi, abs=0.03 * width)
    # BCa shifts a right-skewed mean's interval right of the plain percentile interval
    boot = x[np.random.default_rng(3).integers(0, 30, (40_000, 30))].mean(axis=1)
    p_lo, p_hi = np.quantile(boot, [0.025, 0.975])
    assert lo > p_lo and hi > p_hi
    again = stats.bca_ci(x, np.random.default_rng(1), n_resamples=40_000)
    assert again == (lo, hi)
    assert stats.bca_ci([2.5, 2.5, 2.5], np.random.default_rng(0)) == (2.5, 2.5)
    with pytest.raises(ValueError):
        stats.bca_ci([1.0], np.random.default_rng(0))


def test_bca_large_sample_close_to_t_interval() -> None:
    x = np.random.default_rng(5).normal(3.0, 2.0, 400)
    lo, hi = stats.bca_ci(x, np.random.default_rng(0))
    se = x.std(ddof=1) / math.sqrt(x.size)
    t_half = 1.9659 * se  # t_{0.975, 399}
    assert lo == pytest.approx(x.mean() - t_half, abs=0.1 * t_half)
    assert hi == pytest.approx(x.mean() + t_half, abs=0.1 * t_half)


def test_iqm_by_hand() -> None:
    assert stats.iqm([8, 1, 7, 2, 6, 3, 5, 4]) == pytest.approx(4.5)  # mean of 3, 4, 5, 6
    assert stats.iqm(range(1, 11)) == pytest.approx(5.5)  # cuts 2 per side: mean of 3..8
    assert stats.iqm([1, 2, 3, 1000]) == pytest.approx(2.5)  # robust to the outlier
    with pytest.raises(ValueError):
        stats.iqm([])


def test_iqm_ci_stratified() -> None:
    # one stratum: the percentile interval of the IQM over plain bootstrap resamples
    x = np.random.default_rng(8).normal(0.0, 1.0, 40)
    point, lo, hi = stats.iqm_ci([x], np.random.default_rng(0), n_resamples=4_000)
    assert point == pytest.approx(stats.iqm(x)) and lo < point < hi
    rng = np.random.default_rng(1)
    by_hand = [stats.iqm(x[rng.integers(0, 40, 40)]) for _ in range(4_000)]
    h_lo, h_hi = np.percentile(by_hand, [2.5, 97.5])
    assert lo == pytest.approx(h_lo, abs=0.1 * (h_hi - h_lo))
    assert hi == pytest.approx(h_hi, abs=0.1 * (h_hi - h_lo))
    # strata keep their run counts: 4 runs of 0 and 4 of 10, IQM of the 8 is always 5
    assert stats.iqm_ci([[0.0] * 4, [10.0] * 4], np.random.default_rng(0)) == (5.0, 5.0, 5.0)


def test_probability_of_improvement_by_hand() -> None:
    # pairs (x, y): 1 beats 0; 2 ties 2 twice (1/2 each) and beats 0; 3 beats all three
    assert stats.probability_of_improvement([1, 2, 3], [2, 2, 0]) == pytest.approx(6 / 9)
    assert stats.probability_of_improvement([5, 6], [1, 2]) == 1.0
    # = the Mann-Whitney U statistic over n*m (rliable computes it with scipy's)
    rng = np.random.default_rng(0)
    x, y = rng.integers(0, 6, 13).astype(float), rng.integers(0, 6, 9).astype(float)
    u = mannwhitneyu(x, y).statistic
    assert stats.probability_of_improvement(x, y) == pytest.approx(u / (13 * 9))
    # two tasks: the mean of the per-task values
    both = stats.probability_of_improvement([[1, 2, 3], [0, 0]], [[2, 2, 0], [1, 1]])
    assert both == pytest.approx((6 / 9 + 0.0) / 2)


def test_stratified_bootstrap_resamples_within_strata() -> None:
    # two strata of three runs: a stratified resample keeps three runs of each, so the pooled
    # mean is always exactly (0 + 10) / 2; a plain bootstrap of the six would vary
    group = [[0.0, 0.0, 0.0], [10.0, 10.0, 10.0]]

    def pooled_mean(g: list[np.ndarray]) -> float:
        return float(np.concatenate(g).mean())

    point, lo, hi = stats.stratified_bootstrap_ci([group], pooled_mean, np.random.default_rng(0))
    assert (point, lo, hi) == (5.0, 5.0, 5.0)
    # independent per group: P(X > Y) of two overlapping samples has a real interval
    x = np.random.default_rng(1).normal(1.0, 1.0, 20)
    y = np.random.default_rng(2).normal(0.0, 1.0, 20)
    got = stats.stratified_bootstrap_ci(
        [[x], [y]], stats.probability_of_improvement, np.random.default_rng(3)
    )
    assert got[0] == pytest.approx(stats.probability_of_improvement(x, y))
    assert 0.0 < got[1] < got[0] < got[2] <= 1.0
    again = stats.stratified_bootstrap_ci(
        [[x], [y]], stats.probability_of_improvement, np.random.default_rng(3)
    )
    assert again == got


def test_holm_by_hand_and_against_statsmodels() -> None:
    # sorted: 0.005*4 = 0.02, 0.01*3 = 0.03, 0.03*2 = 0.06, 0.04*1 = 0.04 -> max so far 0.06
    assert stats.holm([0.01, 0.04, 0.03, 0.005]) == pytest.approx([0.03, 0.06, 0.06, 0.02])
    assert stats.holm([0.5, 0.9]) == pytest.approx([1.0, 1.0])  # capped at 1
    assert stats.holm([]) == []
    rng = np.random.default_rng(0)
    for m in (1, 2, 5, 17, 60):
        p = rng.uniform(0, 1, m) ** 3
        p[: m // 3] = p[0]  # ties
        _, expected, _, _ = multipletests(p, method="holm")
        assert stats.holm(list(p)) == pytest.approx(list(expected), abs=1e-12)
    assert stats.holm_adjust([0.01, None, 0.04]) == pytest.approx([0.02, None, 0.04])
    with pytest.raises(ValueError):
        stats.holm([0.1, float("nan")])


def test_paired_comparison_fields() -> None:
    rng = np.random.default_rng(4)
    base = rng.normal(-100.0, 5.0, 12)
    amr = base + rng.normal(10.0, 2.0, 12)
    amr[3] = float("nan")  # a diverged agent: that pair is left out
    c = stats.paired_comparison(amr, base, measure="eval_final", seed=0)
    x, y = np.delete(amr, 3), np.delete(base, 3)
    d = x - y
    assert c.n == 11 and c.measure == "eval_final" and not c.too_small and c.note is None
    assert c.mean_diff == pytest.approx(d.mean())
    assert c.pct == pytest.approx(d.mean() / abs(y.mean()) * 100)  # vs |baseline|
    assert c.pct > 0  # higher (less negative) is better on Reacher
    assert c.ci_low < c.mean_diff < c.ci_high and c.ci_level == 0.95
    assert (c.ci_low, c.ci_high) == stats.bca_ci(d, np.random.default_rng(0))
    assert c.p_t == pytest.approx(stats.paired_t_pvalue(x, y))
    assert c.p_wilcoxon == pytest.approx(2 / 2**11)  # every difference positive
    assert c.prob_improvement == pytest.approx(stats.probability_of_improvement(x, y))
    assert c.prob_ci_low <= c.prob_improvement <= c.prob_ci_high
    assert c.iqm_amr == pytest.approx(stats.iqm(x)) and c.wins == 11
    assert c.iqm_amr_ci[0] <= c.iqm_amr <= c.iqm_amr_ci[1]
    assert c.iqm_baseline_ci[0] <= c.iqm_baseline <= c.iqm_baseline_ci[1]
    assert stats.paired_comparison(amr, base, measure="eval_final", seed=0) == c
    d_json = c.to_dict()
    assert d_json["too_small"] is False and d_json["labels"] == {}


def test_paired_comparison_n_too_small() -> None:
    c = stats.paired_comparison([1.0, 2.0, 4.0, 3.0], [0.0, 0.5, 1.0, 3.5])
    assert c.n == 4 and c.too_small and c.note == "n too small"
    assert c.ci_low is None and c.ci_high is None
    assert c.prob_ci_low is None and c.prob_ci_high is None
    assert c.iqm_amr_ci is None and c.iqm_baseline_ci is None
    assert c.mean_diff == pytest.approx(1.25) and c.wins == 3
    assert c.p_t is not None  # the tests still run; only the interval is withheld
    five = stats.paired_comparison([1.0, 2.0, 4.0, 3.0, 5.0], [0.0, 0.5, 1.0, 3.5, 4.0])
    assert not five.too_small and five.ci_low is not None
    empty = stats.paired_comparison([], [])
    assert empty.n == 0 and empty.mean_diff is None and empty.too_small
    with pytest.raises(ValueError):
        stats.paired_comparison([1.0, 2.0], [1.0])


def test_with_holm_over_a_family() -> None:
    rng = np.random.default_rng(9)
    base = rng.normal(0, 1, 8)
    fam = [
        stats.paired_comparison(base + 2.0 + rng.normal(0, 0.5, 8), base),
        stats.paired_comparison(base + rng.normal(0, 0.5, 8), base),
        stats.paired_comparison(base[:3] + 1, base[:3] + 1),  # no spread: p None
    ]
    out = stats.with_holm(fam)
    p = [c.p_t for c in fam[:2]]
    _, expected, _, _ = multipletests(p, method="holm")
    assert [c.p_holm for c in out[:2]] == pytest.approx(list(expected))
    assert out[2].p_holm is None and out[0].p_holm >= fam[0].p_t


# -- one test per contrast; effects in per-episode units and d_z (issue 15) ------------------
def test_d_z_by_hand() -> None:
    # d = 2, 4, 3, 7: mean 4, sample variance ((-2)^2 + 0 + (-1)^2 + 3^2) / 3 = 14/3
    amr, base = [3.0, 5.0, 4.0, 10.0], [1.0, 1.0, 1.0, 3.0]
    assert stats.d_z(amr, base) == pytest.approx(4.0 / math.sqrt(14.0 / 3.0), rel=1e-12)
    assert stats.d_z([1.0, 2.0, 3.0], [0.0, 1.0, 2.0]) is None  # no spread: undefined
    assert stats.d_z([1.0], [0.0]) is None
    c = stats.paired_comparison(amr, base, episodes=200)
    assert c.d_z == pytest.approx(4.0 / math.sqrt(14.0 / 3.0), rel=1e-12)
    assert c.per_episode_diff == pytest.approx(4.0 / 200) and c.episodes == 200
    assert c.too_small and c.per_episode_ci_low is None  # 4 pairs: no interval, scaled or not
    with pytest.raises(ValueError, match="episodes"):
        stats.paired_comparison(amr, base, episodes=0)


def test_per_episode_interval_is_the_interval_over_episodes() -> None:
    rng = np.random.default_rng(2)
    base = rng.normal(-1000.0, 30.0, 9)
    amr = base + rng.normal(5.0, 10.0, 9)
    c = stats.paired_comparison(amr, base, seed=3, episodes=50)
    assert c.per_episode_diff == pytest.approx(c.mean_diff / 50)
    assert (c.per_episode_ci_low, c.per_episode_ci_high) == pytest.approx(
        (c.ci_low / 50, c.ci_high / 50)
    )
    assert stats.paired_comparison(amr, base, seed=3).per_episode_diff is None


def test_primary_test_is_the_paired_t_test_and_holm_uses_only_it() -> None:
    from scipy.stats import ttest_rel

    rng = np.random.default_rng(11)
    base = rng.normal(0.0, 1.0, (3, 12))
    amr = base + np.array([[0.8], [0.1], [0.0]]) + rng.normal(0.0, 0.5, (3, 12))
    # the third: eleven small gains and one big loss. Wilcoxon p = 0.034, t p = 0.91: the
    # contrast's answer is the t-test's, not whichever is significant
    amr[2] = base[2] + np.array([1.0, 1.2, 1.4, 1.6, 1.8, 2.0, 2.2, 2.4, 2.6, 2.8, 3.0, -25.0])
    fam = stats.with_holm([stats.paired_comparison(a, b) for a, b in zip(amr, base, strict=True)])
    pt = [float(ttest_rel(a, b).pvalue) for a, b in zip(amr, base, strict=True)]
    assert [c.p_t for c in fam] == pytest.approx(pt, rel=1e-12)
    assert all(c.test == stats.PRIMARY_TEST == "paired t-test" for c in fam)
    _, expected, _, _ = multipletests(pt, method="holm")
    assert [c.p_holm for c in fam] == pytest.approx(list(expected), rel=1e-12)
    assert fam[2].p_wilcoxon < 0.05 < fam[2].p_holm  # Wilcoxon does not rescue it
    # the Wilcoxon p is shown as it is, uncorrected, and is no field Holm fills in
    assert [c.p_wilcoxon for c in fam] == pytest.approx(
        [stats.wilcoxon_pvalue(a, b) for a, b in zip(amr, base, strict=True)]
    )
    assert "p_wilcoxon_holm" not in fam[0].to_dict()
