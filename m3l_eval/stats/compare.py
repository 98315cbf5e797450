"""Comparisons between two methods evaluated on independent runs.

Two levels of comparison, with different assumptions:

* Over training seeds (the unit is a training run): Welch's t-test and the
  Mann-Whitney U test on per-seed success rates. These answer "does method A
  train better policies than method B", and their sample size is the number of
  seeds.
* Over pooled episodes (the unit is an episode): Fisher's exact test and
  Newcombe's hybrid score interval for the difference of pooled success rates.
  Pooling treats all episodes as independent with one success probability per
  method, which ignores between-seed variation; it answers a question about the
  particular trained policies, not about the training methods.

References:
  B. L. Welch (1947). The generalization of "Student's" problem when several
  different population variances are involved. Biometrika 34:28-35.
  H. B. Mann & D. R. Whitney (1947). On a test of whether one of two random
  variables is stochastically larger than the other. Ann. Math. Stat. 18:50-60.
  R. A. Fisher (1935). The logic of inductive inference. JRSS 98:39-82.
  R. G. Newcombe (1998). Interval estimation for the difference between
  independent proportions: comparison of eleven methods. Statistics in Medicine
  17:873-890.
"""

from __future__ import annotations

import math

import numpy as np
from scipy import stats as _st

from ._common import Interval, TestResult, check_level, check_successes_trials
from .intervals import _wilson_bounds

__all__ = [
    "fisher_exact_test",
    "mann_whitney_u_test",
    "newcombe_difference_interval",
    "welch_difference_interval",
    "welch_t_test",
]

# Largest number of group assignments enumerated for the exact Mann-Whitney test.
_MWU_MAX_ENUMERATION = 200_000


def _as_sample(x, name: str, min_size: int) -> np.ndarray:
    arr = np.asarray(x, dtype=float)
    if arr.ndim != 1:
        raise ValueError(f"{name} must be 1-D (one value per seed), got shape {arr.shape}")
    if arr.size < min_size:
        raise ValueError(f"{name} needs at least {min_size} values, got {arr.size}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} contains NaN or infinite values")
    return arr


def _welch_se2_df(a: np.ndarray, b: np.ndarray) -> tuple[float, float]:
    """The squared standard error of mean(a) - mean(b) and its Welch-Satterthwaite df (NaN when 0)."""
    va = a.var(ddof=1) / a.size
    vb = b.var(ddof=1) / b.size
    se2 = float(va + vb)
    if se2 == 0.0:
        return 0.0, float("nan")
    return se2, float(se2 ** 2 / (va ** 2 / (a.size - 1) + vb ** 2 / (b.size - 1)))


def welch_t_test(success_rate_per_seed_a, success_rate_per_seed_b) -> TestResult:
    """Welch's unequal-variance t-test of equal mean per-seed success rates, two-sided.

    ``t = (mean_a - mean_b) / sqrt(s_a^2/n_a + s_b^2/n_b)`` with the
    Welch-Satterthwaite degrees of freedom; p = 2 P(T_df >= |t|). Assumes
    seeds are independent and per-seed rates roughly normal (a modest demand
    for means of many episodes, a strong one with 3 seeds). Needs at least 2
    seeds per method. When both samples have zero variance the test is
    undefined and statistic, df and p-value are NaN.

    Reference: Welch (1947).
    """
    a = _as_sample(success_rate_per_seed_a, "success_rate_per_seed_a", 2)
    b = _as_sample(success_rate_per_seed_b, "success_rate_per_seed_b", 2)
    se2, df = _welch_se2_df(a, b)
    if se2 == 0.0:
        nan = float("nan")
        return TestResult(statistic=nan, pvalue=nan, method="Welch t-test (two-sided)", df=nan)
    t = (a.mean() - b.mean()) / math.sqrt(se2)
    p = float(min(1.0, 2.0 * _st.t.sf(abs(t), df)))
    return TestResult(statistic=float(t), pvalue=p, method="Welch t-test (two-sided)",
                      df=float(df))


def welch_difference_interval(values_per_seed_a, values_per_seed_b, level: float = 0.95) -> Interval:
    """Welch's interval for mean(a) - mean(b), the interval that inverts :func:`welch_t_test`.

    ``d +/- t_{df, (1 + level)/2} sqrt(s_a^2/n_a + s_b^2/n_b)`` with the Welch-Satterthwaite df. The
    values are any per-seed statistic (a success rate, a mean drop, an area under a learning curve),
    so the bounds are not clipped. When both samples have zero variance the interval is undefined:
    estimate as usual, bounds NaN. Needs at least 2 seeds per method.
    """
    level = check_level(level)
    a = _as_sample(values_per_seed_a, "values_per_seed_a", 2)
    b = _as_sample(values_per_seed_b, "values_per_seed_b", 2)
    se2, df = _welch_se2_df(a, b)
    estimate = float(a.mean() - b.mean())
    method = "Welch t interval"
    if se2 == 0.0:
        return Interval(estimate, float("nan"), float("nan"), level, method)
    half = float(_st.t.ppf((1 + level) / 2, df)) * math.sqrt(se2)
    return Interval(estimate, estimate - half, estimate + half, level, method)


def _u_statistic(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """U of a against b: #(a_i > b_j) + 0.5 #(a_i = b_j); a (..., n), b (..., m)."""
    aa = a[..., :, None]
    bb = b[..., None, :]
    return (aa > bb).sum(axis=(-2, -1)) + 0.5 * (aa == bb).sum(axis=(-2, -1))


def mann_whitney_u_test(success_rate_per_seed_a, success_rate_per_seed_b) -> TestResult:
    """Mann-Whitney U test (Wilcoxon rank-sum), two-sided.

    The statistic is U of A against B: the number of (seed of A, seed of B)
    pairs where A's rate is larger, ties counting one half; ``U / (n_a n_b)``
    estimates P(A > B) + 0.5 P(A = B). The p-value is exact whenever the
    number of ways to split the pooled values into the two groups is at most
    200,000 (e.g. up to 10 seeds per method): the permutation distribution of U
    is enumerated, which is valid with ties (common for rates of few episodes),
    and p = min(1, 2 min(P(U <= u), P(U >= u))). Larger samples use the normal
    approximation with tie and continuity corrections (scipy). Assumes
    independent seeds; tests H0: both samples come from the same distribution.

    Reference: Mann & Whitney (1947); exact permutation p-value as in Hollander,
    Wolfe & Chicken (2014), Nonparametric Statistical Methods, sec. 4.1.
    """
    a = _as_sample(success_rate_per_seed_a, "success_rate_per_seed_a", 1)
    b = _as_sample(success_rate_per_seed_b, "success_rate_per_seed_b", 1)
    n, m = a.size, b.size
    u = float(_u_statistic(a, b))
    pooled_all = np.concatenate([a, b])
    if np.all(pooled_all == pooled_all[0]):
        # Every split gives the same U: no evidence of a difference.
        return TestResult(statistic=u, pvalue=1.0, method="Mann-Whitney U (two-sided, all tied)")
    if math.comb(n + m, n) <= _MWU_MAX_ENUMERATION:
        from itertools import combinations

        pooled = np.concatenate([a, b])
        groups = np.array(list(combinations(range(n + m), n)), dtype=np.int64)
        mask = np.zeros((groups.shape[0], n + m), dtype=bool)
        mask[np.arange(groups.shape[0])[:, None], groups] = True
        order = np.argsort(~mask, axis=1, kind="stable")  # A members first, then B
        perm = pooled[order]
        us = _u_statistic(perm[:, :n], perm[:, n:])
        # U takes values on a grid of 1/2; compare with a tolerance below that step.
        p_le = np.mean(us <= u + 1e-9)
        p_ge = np.mean(us >= u - 1e-9)
        p = float(min(1.0, 2.0 * min(p_le, p_ge)))
        method = "Mann-Whitney U (two-sided, exact permutation)"
    else:
        res = _st.mannwhitneyu(a, b, alternative="two-sided", method="asymptotic",
                               use_continuity=True)
        p = float(res.pvalue)
        method = "Mann-Whitney U (two-sided, normal approximation)"
    return TestResult(statistic=u, pvalue=p, method=method)


def fisher_exact_test(successes_a: int, trials_a: int, successes_b: int,
                      trials_b: int) -> TestResult:
    """Fisher's exact test of equal pooled success rates, two-sided.

    Conditions on the total number of successes; under H0 the successes of A
    follow a hypergeometric distribution, and the p-value sums the probabilities
    of all tables no more likely than the observed one (scipy's convention).
    The statistic is the sample odds ratio. Assumes all episodes independent
    (see the module docstring on pooling).

    Reference: Fisher (1935); ``scipy.stats.fisher_exact``.
    """
    ka, na = check_successes_trials(successes_a, trials_a, successes_name="successes_a",
                                    trials_name="trials_a")
    kb, nb = check_successes_trials(successes_b, trials_b, successes_name="successes_b",
                                    trials_name="trials_b")
    res = _st.fisher_exact([[ka, na - ka], [kb, nb - kb]], alternative="two-sided")
    return TestResult(statistic=float(res.statistic), pvalue=float(min(1.0, res.pvalue)),
                      method="Fisher exact (two-sided)")


def newcombe_difference_interval(successes_a: int, trials_a: int, successes_b: int,
                                 trials_b: int, level: float = 0.95) -> Interval:
    """Newcombe's hybrid score interval (method 10) for ``rate_a - rate_b``.

    With Wilson intervals (l1, u1) for rate_a = k_a/n_a and (l2, u2) for
    rate_b = k_b/n_b (no continuity correction), D = rate_a - rate_b::

        L = D - sqrt((rate_a - l1)^2 + (u2 - rate_b)^2)
        U = D + sqrt((u1 - rate_a)^2 + (rate_b - l2)^2)

    Assumes two independent binomial samples (pooled episodes).

    Reference: Newcombe (1998), "Interval estimation for the difference between
    independent proportions", method 10 (worked example 56/70 - 48/80:
    0.0524 to 0.3339).
    """
    level = check_level(level)
    ka, na = check_successes_trials(successes_a, trials_a, successes_name="successes_a",
                                    trials_name="trials_a")
    kb, nb = check_successes_trials(successes_b, trials_b, successes_name="successes_b",
                                    trials_name="trials_b")
    (l1, l2), (u1, u2) = _wilson_bounds(np.array([ka, kb]), np.array([na, nb]), level)
    p1, p2 = ka / na, kb / nb
    diff = p1 - p2
    low = diff - math.sqrt((p1 - l1) ** 2 + (u2 - p2) ** 2)
    high = diff + math.sqrt((u1 - p1) ** 2 + (p2 - l2) ** 2)
    return Interval(estimate=float(diff), low=float(max(-1.0, low)), high=float(min(1.0, high)),
                    level=level, method="Newcombe method 10 (independent)")
