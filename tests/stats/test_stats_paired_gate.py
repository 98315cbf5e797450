"""The paired CI gate: exact one-sided McNemar, Holm, Tango's bound, exact power, checked by simulation.

The simulations are small and vectorised (a few thousand gate runs each, well under a second) and
use the decision rule itself: exact one-sided McNemar p-values per cell, Holm over the cells.
"""

import re

import numpy as np
import pytest
from scipy import stats as st

from m3l_eval.stats import (holm_adjust, mcnemar_drop_pvalue, paired_discordance, paired_drop_for_power,
                            paired_drop_upper_bound, paired_gate_cells, paired_gate_power, paired_trials_for_power)

ALPHA = 0.05


def _pvalues(lost, gained):
    """Exact one-sided McNemar p-values of arrays of counts (the rule of mcnemar_drop_pvalue)."""
    nd = lost + gained
    p = st.binom.sf(lost - 1, nd, 0.5)
    return np.where(nd == 0, 1.0, p)


def _holm_rejects(p, alpha=ALPHA):
    """Holm over the last axis, vectorised: which cells of each simulated run are rejected."""
    m = p.shape[-1]
    order = np.argsort(p, axis=-1, kind="stable")
    sorted_p = np.take_along_axis(p, order, axis=-1)
    adjusted_sorted = np.maximum.accumulate(np.minimum(1.0, (m - np.arange(m)) * sorted_p), axis=-1)
    adjusted = np.empty_like(p)
    np.put_along_axis(adjusted, order, adjusted_sorted, axis=-1)
    return adjusted <= alpha


def _draw_pairs(rng, sims, n, p_lost, p_gained):
    """(lost, gained) per simulated cell: each of n pairs is lost, gained or concordant."""
    draws = rng.multinomial(n, [p_lost, p_gained, 1.0 - p_lost - p_gained], size=sims)
    return draws[..., 0], draws[..., 1]


@pytest.mark.parametrize("lost, gained", [(0, 0), (1, 0), (5, 0), (7, 0), (7, 2), (3, 3), (0, 6), (12, 4), (40, 31)])
def test_mcnemar_drop_pvalue_against_binomtest(lost, gained):
    expected = 1.0 if lost + gained == 0 else st.binomtest(lost, lost + gained, 0.5, alternative="greater").pvalue
    assert mcnemar_drop_pvalue(lost, gained) == pytest.approx(expected, rel=1e-12, abs=1e-15)
    assert _pvalues(np.array(lost), np.array(gained)) == pytest.approx(expected, rel=1e-12, abs=1e-15)


def test_holm_over_cells_and_verdicts():
    # Raw p-values 1/128, 1/32, 0.75 (one lost, one gained), 1: Holm multiplies by 4, 3, 2, 1 in order.
    verdicts = paired_gate_cells([7, 5, 1, 0], [0, 0, 1, 0], [60, 60, 60, 60], margin=0.10, alpha=ALPHA)
    raw = [v.pvalue for v in verdicts]
    assert raw == pytest.approx([1 / 128, 1 / 32, 0.75, 1.0])
    assert [v.adjusted_pvalue for v in verdicts] == pytest.approx([4 / 128, 3 / 32, 1.0, 1.0])
    assert [v.adjusted_pvalue for v in verdicts] == pytest.approx(list(holm_adjust(raw)))
    assert [v.verdict for v in verdicts] == ["fail", "inconclusive", "pass", "pass"]
    assert verdicts[0].drop == pytest.approx(7 / 60) and verdicts[2].drop == 0.0
    # The same counts alone: no Holm factor, 1/32 <= 0.05 fails.
    assert paired_gate_cells([5], [0], [60])[0].verdict == "fail"


def test_tango_upper_bound():
    z2 = st.norm.isf(ALPHA) ** 2
    for n in (6, 30, 80):  # nothing discordant: the closed form z^2 / (n + z^2)
        assert paired_drop_upper_bound(0, 0, n, ALPHA) == pytest.approx(z2 / (n + z2), rel=1e-6)
    assert paired_drop_upper_bound(10, 0, 10) == 1.0
    bounds = [paired_drop_upper_bound(b, 2, 80) for b in range(0, 12)]
    assert all(np.diff(bounds) > 0) and all(u > (b - 2) / 80 for b, u in zip(range(12), bounds))
    # Coverage of the one-sided 95 % bound, simulated (Tango's score interval is close to nominal).
    rng = np.random.default_rng(3)
    for n, p_lost, p_gained in ((80, 0.15, 0.0), (80, 0.12, 0.04), (30, 0.2, 0.1)):
        lost, gained = _draw_pairs(rng, 600, n, p_lost, p_gained)
        covered = np.mean([paired_drop_upper_bound(b, c, n) >= p_lost - p_gained for b, c in zip(lost, gained)])
        assert covered >= 0.92, (n, p_lost, p_gained, covered)


@pytest.mark.parametrize("model", ["losses", "independent"])
@pytest.mark.parametrize("n, rate, drop", [(80, 1.0, 0.15), (80, 0.9, 0.15), (60, 0.8, 0.2), (30, 1.0, 0.3)])
def test_exact_power_matches_a_simulation_of_the_gate(n, rate, drop, model):
    """One cell of four regressed, the other three replay identically (p = 1): Holm's first step is
    then exactly what decides, so the simulation must agree with paired_gate_power."""
    rng = np.random.default_rng(4)
    sims, m = 4000, 4
    p_lost, p_gained = paired_discordance(rate, drop, model)
    lost, gained = _draw_pairs(rng, sims, n, p_lost, p_gained)
    p = np.ones((sims, m))
    p[:, 0] = _pvalues(lost, gained)
    caught = _holm_rejects(p)[:, 0].mean()
    exact = paired_gate_power(n, rate, drop, ALPHA, m, model)
    assert abs(caught - exact) <= 4 * np.sqrt(exact * (1 - exact) / sims) + 1e-3, (caught, exact)


def test_the_shipped_episode_counts_catch_a_drop_of_015_with_80_percent_power():
    """80 episodes per cell, 4 cells (protocols/ci.toml and ci_door.toml): 0.97 when the change only
    loses episodes, whatever the baseline rate; simulated with the other cells' outcomes reshuffled
    at random (symmetric discordance) rather than replayed, the power still holds."""
    assert paired_gate_power(80, 1.0, 0.15, ALPHA, 4, "losses") >= 0.95
    assert paired_drop_for_power(80, 1.0, ALPHA, 4, model="losses") == 0.12
    assert paired_trials_for_power(1.0, 0.15, ALPHA, 4, model="losses") == 59
    rng = np.random.default_rng(5)
    sims = 4000
    lost, gained = _draw_pairs(rng, (sims, 4), 80, 0.05, 0.05)  # unchanged cells that reshuffle 10 % of seeds
    drop_lost, drop_gained = _draw_pairs(rng, sims, 80, 0.15, 0.0)
    lost[:, 0], gained[:, 0] = drop_lost, drop_gained
    caught = _holm_rejects(_pvalues(lost, gained))[:, 0].mean()
    assert caught >= 0.9


@pytest.mark.parametrize("scenario", ["mixed", "coin"])
def test_false_alarms_of_an_unchanged_nondeterministic_policy_at_most_alpha(scenario):
    """Per-seed success probabilities fixed, baseline and rerun drawn independently from them (an
    unchanged policy whose episodes do not replay exactly): the gate fails some cell in <= alpha."""
    rng = np.random.default_rng(6)
    sims, m, n = 4000, 4, 80
    if scenario == "mixed":  # most seeds always succeed, some are flaky, some always fail
        p_seed = rng.choice([1.0, 0.5, 0.2, 0.0], p=[0.6, 0.2, 0.1, 0.1], size=(m, n))
    else:
        p_seed = np.full((m, n), 0.5)
    before = rng.random((sims, m, n)) < p_seed
    after = rng.random((sims, m, n)) < p_seed
    lost = (before & ~after).sum(-1)
    gained = (~before & after).sum(-1)
    alarms = _holm_rejects(_pvalues(lost, gained)).any(-1).mean()
    assert alarms <= ALPHA + 3 * np.sqrt(ALPHA * (1 - ALPHA) / sims)
    # The library's rule on a few of the simulated runs is the vectorised one.
    for i in range(20):
        verdicts = paired_gate_cells(lost[i], gained[i], [n] * m)
        assert [v.verdict == "fail" for v in verdicts] == list(_holm_rejects(_pvalues(lost[i], gained[i])))


def test_power_statements():
    # No drop: caught at most at alpha / m; the models agree at rate 1 and "losses" is the stronger.
    assert paired_gate_power(80, 0.7, 0.0, ALPHA, 1) <= ALPHA
    assert paired_gate_power(80, 1.0, 0.15, ALPHA, 4, "independent") == pytest.approx(
        paired_gate_power(80, 1.0, 0.15, ALPHA, 4, "losses"))
    for rate in (0.95, 0.9, 0.7, 0.5):
        assert paired_gate_power(80, rate, 0.15, ALPHA, 4, "independent") < paired_gate_power(80, rate, 0.15, ALPHA, 4,
                                                                                               "losses")
    assert paired_discordance(0.9, 0.15, "independent") == pytest.approx((0.9 * 0.25, 0.1 * 0.75))
    assert paired_drop_for_power(6, 1.0, ALPHA, 2) == pytest.approx(0.97)  # six episodes: only a collapse
    assert paired_trials_for_power(0.9, 0.15, ALPHA, 4, model="independent") > 80


@pytest.mark.parametrize("call, fragment", [
    (lambda: mcnemar_drop_pvalue(-1, 0), "must be >= 0"),
    (lambda: paired_drop_upper_bound(5, 6, 10), "trials must be >= 1 and >= lost + gained"),
    (lambda: paired_gate_cells([1], [0], [10], alpha=0.5), "alpha must be < 0.5"),
    (lambda: paired_gate_power(80, 0.1, 0.15), "drop must lie in"),
    (lambda: paired_discordance(0.9, 0.1, "bogus"), "model must be one of"),
    (lambda: mcnemar_drop_pvalue(1.5, 0), "integer count"),
])
def test_bad_input_is_a_clear_value_error(call, fragment):
    with pytest.raises(ValueError, match=re.escape(fragment)):
        call()
