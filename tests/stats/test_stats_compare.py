"""Two-method comparisons: Welch, Mann-Whitney, Fisher, Newcombe difference."""

import itertools
import math

import numpy as np
import pytest
from scipy import stats

from m3l_eval.stats import (
    fisher_exact_test,
    mann_whitney_u_test,
    newcombe_difference_interval,
    welch_difference_interval,
    welch_t_test,
)


def test_welch_against_scipy():
    rng = np.random.default_rng(0)
    for na, nb in [(3, 3), (5, 8), (10, 4)]:
        a = rng.uniform(0.4, 0.9, size=na)
        b = rng.uniform(0.3, 0.8, size=nb)
        got = welch_t_test(a, b)
        ref = stats.ttest_ind(a, b, equal_var=False)
        assert got.statistic == pytest.approx(ref.statistic, rel=1e-10)
        assert got.pvalue == pytest.approx(ref.pvalue, rel=1e-9)
        assert got.df == pytest.approx(ref.df, rel=1e-10)


def test_welch_worked_formula():
    a, b = [0.8, 0.9, 0.7, 0.85], [0.6, 0.7, 0.75, 0.65, 0.6]
    va, vb = np.var(a, ddof=1) / 4, np.var(b, ddof=1) / 5
    t = (np.mean(a) - np.mean(b)) / math.sqrt(va + vb)
    df = (va + vb) ** 2 / (va ** 2 / 3 + vb ** 2 / 4)
    got = welch_t_test(a, b)
    assert got.statistic == pytest.approx(t) and got.df == pytest.approx(df)
    assert got.pvalue == pytest.approx(2 * stats.t.sf(abs(t), df))


def test_welch_degenerate_and_validation():
    res = welch_t_test([1.0, 1.0, 1.0], [1.0, 1.0])
    assert math.isnan(res.pvalue) and math.isnan(res.statistic)
    with pytest.raises(ValueError, match="at least 2"):
        welch_t_test([0.5], [0.4, 0.6])
    with pytest.raises(ValueError, match="NaN"):
        welch_t_test([0.5, np.nan], [0.4, 0.6])


def test_welch_difference_interval_against_scipy_and_its_test():
    rng = np.random.default_rng(1)
    for na, nb in [(3, 3), (3, 2), (6, 9)]:
        a = rng.normal(0.2, 0.1, size=na)
        b = rng.normal(0.05, 0.2, size=nb)
        got = welch_difference_interval(a, b, 0.9)
        ref = stats.ttest_ind(a, b, equal_var=False).confidence_interval(0.9)
        assert got.estimate == pytest.approx(np.mean(a) - np.mean(b))
        assert (got.low, got.high) == pytest.approx((ref.low, ref.high), rel=1e-9)
        # The interval inverts the test: it excludes 0 exactly when the test rejects at 1 - level.
        assert (got.low > 0 or got.high < 0) == (welch_t_test(a, b).pvalue < 0.1)


def test_welch_difference_interval_covers_at_its_level():
    rng = np.random.default_rng(2)
    a = rng.normal(0.3, 0.1, size=(4000, 3))
    b = rng.normal(0.1, 0.25, size=(4000, 3))
    covered = [iv.low <= 0.2 <= iv.high for iv in map(welch_difference_interval, a, b)]
    assert 0.93 <= np.mean(covered) <= 0.97


def test_welch_difference_interval_degenerate():
    got = welch_difference_interval([0.5, 0.5], [0.2, 0.2])
    assert got.estimate == pytest.approx(0.3) and math.isnan(got.low) and math.isnan(got.high)
    with pytest.raises(ValueError, match="at least 2"):
        welch_difference_interval([0.5], [0.4, 0.6])


def _u_bruteforce(a, b):
    return sum((x > y) + 0.5 * (x == y) for x in a for y in b)


def _exact_rank_sum_pvalue(a, b):
    # Independent: enumerate every split of the pooled midranks.
    pooled = np.concatenate([a, b])
    ranks = stats.rankdata(pooled)
    n = len(a)
    w_obs = ranks[:n].sum()
    ws = np.array([ranks[list(c)].sum()
                   for c in itertools.combinations(range(len(pooled)), n)])
    le = np.mean(ws <= w_obs + 1e-9)
    ge = np.mean(ws >= w_obs - 1e-9)
    return min(1.0, 2 * min(le, ge))


def test_mann_whitney_no_ties_matches_scipy_exact():
    rng = np.random.default_rng(1)
    for na, nb in [(3, 4), (5, 5), (6, 3)]:
        a, b = rng.normal(0.5, 1, na), rng.normal(0, 1, nb)
        got = mann_whitney_u_test(a, b)
        ref = stats.mannwhitneyu(a, b, alternative="two-sided", method="exact")
        assert got.statistic == pytest.approx(ref.statistic)
        assert got.pvalue == pytest.approx(ref.pvalue, rel=1e-10)
        assert "exact" in got.method


def test_mann_whitney_with_ties_is_exact_permutation():
    # Success rates over few episodes tie often; the normal approximation
    # would be used by scipy's default here.
    a = [0.8, 0.9, 0.7, 0.85]
    b = [0.6, 0.7, 0.75, 0.65, 0.6]
    got = mann_whitney_u_test(a, b)
    assert got.statistic == _u_bruteforce(a, b) == 18.5
    assert got.pvalue == pytest.approx(_exact_rank_sum_pvalue(np.array(a), np.array(b)))
    ref = stats.mannwhitneyu(a, b, method=stats.PermutationMethod(n_resamples=np.inf))
    assert got.pvalue == pytest.approx(ref.pvalue, rel=1e-10)
    rng = np.random.default_rng(2)
    for _ in range(10):
        a = rng.integers(0, 5, size=5) / 4
        b = rng.integers(0, 5, size=6) / 4
        assert mann_whitney_u_test(a, b).pvalue == pytest.approx(_exact_rank_sum_pvalue(a, b))


def test_mann_whitney_large_uses_normal_approximation():
    rng = np.random.default_rng(3)
    a = np.round(rng.uniform(size=14), 1)
    b = np.round(rng.uniform(size=13), 1)
    got = mann_whitney_u_test(a, b)
    ref = stats.mannwhitneyu(a, b, alternative="two-sided", method="asymptotic")
    assert got.statistic == _u_bruteforce(a, b)
    assert got.pvalue == pytest.approx(ref.pvalue, rel=1e-10)
    assert "normal" in got.method
    tied = mann_whitney_u_test([0.5] * 12, [0.5] * 12)
    assert tied.pvalue == 1.0 and tied.statistic == 72


def _fisher_reference(ka, na, kb, nb):
    # Independent: hypergeometric enumeration, sum of tables no more likely.
    k = ka + kb
    support = np.arange(max(0, k - nb), min(na, k) + 1)
    pmf = stats.hypergeom.pmf(support, na + nb, k, na)
    obs = stats.hypergeom.pmf(ka, na + nb, k, na)
    return min(1.0, pmf[pmf <= obs * (1 + 1e-7)].sum())


@pytest.mark.parametrize("ka,na,kb,nb", [(45, 50, 35, 50), (3, 10, 9, 10), (0, 20, 0, 20),
                                         (20, 20, 14, 20), (7, 34, 1, 34)])
def test_fisher_against_enumeration_and_scipy(ka, na, kb, nb):
    got = fisher_exact_test(ka, na, kb, nb)
    assert got.pvalue == pytest.approx(_fisher_reference(ka, na, kb, nb), rel=1e-9)
    ref = stats.fisher_exact([[ka, na - ka], [kb, nb - kb]])
    assert got.pvalue == pytest.approx(ref.pvalue, rel=1e-12)


def test_fisher_validation():
    with pytest.raises(ValueError, match="successes_a must be between 0 and trials_a"):
        fisher_exact_test(11, 10, 3, 10)


# Newcombe (1998a), "Interval estimation for the difference between independent
# proportions: comparison of eleven methods", Stat Med 17:873-890, Table II,
# method 10, 95 %; and the Perondi et al. (2004) data in Fagerland, Lydersen &
# Laake (2017), ch. 4.
PUBLISHED_DIFF = [
    ((56, 70, 48, 80), (0.0524, 0.3339)),
    ((9, 10, 3, 10), (0.1705, 0.8090)),
    ((6, 7, 2, 7), (0.0582, 0.8062)),
    ((5, 56, 0, 29), (-0.0381, 0.1926)),
    ((0, 10, 0, 20), (-0.1611, 0.2775)),
    ((0, 10, 0, 10), (-0.2775, 0.2775)),
    ((10, 10, 0, 20), (0.6791, 1.0000)),
    ((10, 10, 0, 10), (0.6075, 1.0000)),
    ((7, 34, 1, 34), (0.0189, 0.3404)),
]


@pytest.mark.parametrize("counts,expected", PUBLISHED_DIFF)
def test_newcombe_difference_published(counts, expected):
    iv = newcombe_difference_interval(*counts)
    ka, na, kb, nb = counts
    assert iv.estimate == pytest.approx(ka / na - kb / nb)
    assert (iv.low, iv.high) == pytest.approx(expected, abs=5e-5)


def test_newcombe_difference_antisymmetry_and_coverage():
    iv = newcombe_difference_interval(30, 40, 22, 45)
    sw = newcombe_difference_interval(22, 45, 30, 40)
    assert (sw.low, sw.high) == pytest.approx((-iv.high, -iv.low), abs=1e-12)
    rng = np.random.default_rng(4)
    p1, p2, n = 0.7, 0.5, 40
    k1 = rng.binomial(n, p1, 3000)
    k2 = rng.binomial(n, p2, 3000)
    cov = np.mean([(p1 - p2) in newcombe_difference_interval(a, n, b, n) for a, b in zip(k1, k2)])
    assert 0.93 <= cov <= 0.975, cov
