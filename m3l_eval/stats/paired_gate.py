"""The paired CI regression gate: the same episode seeds before and after a change.

A baseline keeps each episode's outcome; the gate reruns the same seeds, so every cell gives n
pairs (baseline episode, current episode) from the same initial state. Per cell, in the notation
of :mod:`.paired` with A = the baseline and B = now::

                    now success   now failure
    before success       a          lost
    before failure     gained         d

Only the discordant pairs carry information about a change: ``drop = (lost - gained) / n`` is the
fall of the success rate on these seeds.

Rule, per cell, at level ``alpha`` (default 0.05):

1. Regression test. H0: P(lost) <= P(gained) (no drop) against H1: P(lost) > P(gained). Exact
   one-sided McNemar test: given the ``lost + gained`` discordant pairs, ``lost`` is at most
   Binomial(lost + gained, 1/2) under H0, so ``p = P(X >= lost)`` (1 when nothing is discordant).
   The p-values of all cells are Holm-adjusted (family-wise error rate <= alpha over the cells).
   No margin: an unchanged deterministic policy replays its episodes exactly (no discordant pair,
   p = 1), and a change that reshuffles outcomes without moving the rate gives symmetric
   discordance, which the test holds at alpha.
2. Verdict: ``"fail"`` when the Holm-adjusted p-value is <= alpha; ``"pass"`` when the one-sided
   (1 - alpha) upper confidence bound of the drop (Tango's score interval, recommended for paired
   differences by Fagerland et al. 2014) is <= ``margin``, i.e. the rate is shown not to have fallen
   by ``margin`` or more; ``"inconclusive"`` otherwise. As in :mod:`.gate`, "pass" is not adjusted
   for multiplicity (an intersection-union claim: every cell passed).

Power (:func:`paired_gate_power`) is exact: the number of discordant pairs is Binomial(n, psi) and,
given it, ``lost`` is Binomial(n_d, P(lost) / psi), with psi = P(lost) + P(gained). What a drop d
from a baseline rate p implies for the discordance depends on how the current outcomes go with the
baseline's (:func:`paired_discordance`): ``"losses"`` (the change only loses episodes: P(lost) = d,
P(gained) = 0, the least discordance a drop of d can have; a deterministic policy whose change
breaks some initial states) or ``"independent"`` (the current outcome of a seed independent of the
baseline's: P(lost) = p (1 - p + d), P(gained) = (1 - p)(p - d); no help from pairing beyond the
test's). They coincide at p = 1. The power of one regressed cell among m is computed at Holm's
first step (alpha / m), a lower bound (Holm rejects at least what Bonferroni does).

References:
  Q. McNemar (1947). Psychometrika 12:153-157.
  T. Tango (1998). Equivalence test and confidence interval for the difference in proportions
  for the paired-sample design. Statistics in Medicine 17:891-908.
  M. W. Fagerland, S. Lydersen & P. Laake (2014). Statistics in Medicine 33:2850-2875.
  S. Holm (1979). Scandinavian Journal of Statistics 6:65-70.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from scipy import optimize as _opt
from scipy import stats as _st

from ._common import as_count, check_level, check_probability
from .multiplicity import holm_adjust

__all__ = [
    "PairedCellVerdict",
    "mcnemar_drop_pvalue",
    "paired_discordance",
    "paired_drop_for_power",
    "paired_drop_upper_bound",
    "paired_gate_cells",
    "paired_gate_power",
    "paired_trials_for_power",
]

MODELS = ("independent", "losses")


@dataclass(frozen=True)
class PairedCellVerdict:
    """The paired gate's result for one cell.

    Attributes:
      trials: n, the pairs (episode seeds) of the cell.
      lost: pairs that succeeded in the baseline and fail now.
      gained: pairs that failed in the baseline and succeed now.
      drop: (lost - gained) / n, the fall of the success rate on these seeds.
      pvalue: exact one-sided McNemar p-value P(X >= lost | X ~ Binomial(lost + gained, 1/2)).
      adjusted_pvalue: Holm-adjusted over all cells of the call.
      drop_upper_bound: one-sided (1 - alpha) upper confidence bound of the drop (Tango).
      margin: the drop a "pass" must rule out.
      verdict: "fail", "pass" or "inconclusive" (see the module docstring).
    """

    trials: int
    lost: int
    gained: int
    drop: float
    pvalue: float
    adjusted_pvalue: float
    drop_upper_bound: float
    margin: float
    verdict: str


def _check_pair_counts(lost, gained, trials=None) -> tuple[int, int, int | None]:
    b = as_count(lost, "lost")
    c = as_count(gained, "gained")
    if b < 0 or c < 0:
        raise ValueError(f"discordant counts must be >= 0, got lost={b}, gained={c}")
    n = None
    if trials is not None:
        n = as_count(trials, "trials")
        if n < 1 or b + c > n:
            raise ValueError(f"trials must be >= 1 and >= lost + gained, got trials={n}, lost={b}, gained={c}")
    return b, c, n


def _check_alpha(alpha) -> float:
    alpha = check_level(alpha, "alpha")
    if alpha >= 0.5:
        raise ValueError(f"alpha must be < 0.5 for the gate's verdicts to be exclusive, got {alpha}")
    return alpha


def mcnemar_drop_pvalue(lost: int, gained: int) -> float:
    """Exact one-sided McNemar p-value for a drop: ``P(X >= lost)``, X ~ Binomial(lost + gained, 1/2).

    Tests H0: P(lost) <= P(gained) against a drop; 1.0 when no pair is discordant. The concordant
    pairs carry no information about the difference. No multiplicity correction (see
    :func:`paired_gate_cells`).
    """
    b, c, _ = _check_pair_counts(lost, gained)
    if b + c == 0:
        return 1.0
    return float(_st.binom.sf(b - 1, b + c, 0.5))


def _tango_statistic(lost: int, gained: int, n: int, delta: float) -> float:
    """Tango's score statistic for H0: P(lost) - P(gained) = delta (Tango 1998, eq. 4)."""
    b, c = lost, gained
    big_a = 2.0 * n
    big_b = -b - c + (2.0 * n - b + c) * delta
    big_c = -c * delta * (1.0 - delta)
    p01 = (np.sqrt(max(0.0, big_b * big_b - 4.0 * big_a * big_c)) - big_b) / (2.0 * big_a)
    var = n * (2.0 * p01 + delta * (1.0 - delta))
    num = b - c - n * delta
    if var <= 0.0:
        return 0.0 if num == 0 else float(np.sign(num) * np.inf)
    return float(num / np.sqrt(var))


def paired_drop_upper_bound(lost: int, gained: int, trials: int, alpha: float = 0.05) -> float:
    """One-sided (1 - alpha) upper confidence bound of the paired drop ``P(lost) - P(gained)``.

    Inverts Tango's score test: the largest delta with ``T(delta) >= -z_{1-alpha}``. With no
    discordant pair it is ``z^2 / (n + z^2)`` (0.083 for n = 30, 0.037 for n = 70 at alpha 0.05),
    so episodes that replay identically do show the rate held.

    Reference: Tango (1998); Fagerland, Lydersen & Laake (2014), sec. 4.
    """
    b, c, n = _check_pair_counts(lost, gained, trials)
    alpha = _check_alpha(alpha)
    if b == n:
        return 1.0
    z = float(_st.norm.isf(alpha))
    estimate = (b - c) / n
    f = lambda d: _tango_statistic(b, c, n, d) + z  # noqa: E731  (decreasing in d; > 0 at the estimate)
    high = 1.0 - 1e-12
    if f(high) >= 0:
        return 1.0
    return float(_opt.brentq(f, estimate, high, xtol=1e-12))


def paired_gate_cells(lost_per_cell, gained_per_cell, trials_per_cell, margin: float = 0.10,
                      alpha: float = 0.05) -> list[PairedCellVerdict]:
    """The paired gate over cells: exact one-sided McNemar tests, Holm over cells, verdicts.

    Args:
      lost_per_cell: per cell, the pairs that succeeded in the baseline and fail now.
      gained_per_cell: per cell, the pairs that failed in the baseline and succeed now.
      trials_per_cell: per cell, the pairs (episode seeds) n.
      margin: the drop a "pass" must rule out (its upper bound must be <= margin).
      alpha: family-wise error rate for "fail" and one-sided level for "pass".

    Returns:
      One :class:`PairedCellVerdict` per cell, in the input order (rule: module docstring).
    """
    alpha = _check_alpha(alpha)
    margin = float(margin)
    if not 0.0 <= margin <= 1.0:
        raise ValueError(f"margin must be in [0, 1], got {margin}")
    lost = np.atleast_1d(lost_per_cell)
    gained = np.atleast_1d(gained_per_cell)
    trials = np.atleast_1d(trials_per_cell)
    lost, gained, trials = np.broadcast_arrays(lost, gained, trials)
    if lost.ndim != 1:
        raise ValueError("give cells as 1-D sequences")
    counts = [_check_pair_counts(b, c, n) for b, c, n in zip(lost.tolist(), gained.tolist(), trials.tolist())]
    pvalues = np.array([mcnemar_drop_pvalue(b, c) for b, c, _ in counts])
    adjusted = holm_adjust(pvalues) if pvalues.size else pvalues
    out = []
    for (b, c, n), p, adj in zip(counts, pvalues, adjusted):
        upper = paired_drop_upper_bound(b, c, n, alpha)
        verdict = "fail" if adj <= alpha else "pass" if upper <= margin else "inconclusive"
        out.append(PairedCellVerdict(trials=n, lost=b, gained=c, drop=(b - c) / n, pvalue=float(p),
                                     adjusted_pvalue=float(adj), drop_upper_bound=upper, margin=margin,
                                     verdict=verdict))
    return out


def paired_discordance(baseline_rate: float, drop: float, model: str = "independent") -> tuple[float, float]:
    """(P(lost), P(gained)) per pair when the success rate falls from ``baseline_rate`` by ``drop``.

    ``"independent"``: the current outcome of a seed is independent of the baseline's,
    P(lost) = p (1 - p + d), P(gained) = (1 - p)(p - d). ``"losses"``: the change only loses
    episodes, P(lost) = d, P(gained) = 0. Both give P(lost) - P(gained) = d and agree at p = 1.
    """
    p = check_probability(baseline_rate, "baseline_rate")
    d = float(drop)
    if not (0.0 <= d <= p):
        raise ValueError(f"drop must lie in [0, baseline_rate], got drop={d}, baseline_rate={p}")
    if model == "independent":
        return p * (1.0 - p + d), (1.0 - p) * (p - d)
    if model == "losses":
        return d, 0.0
    raise ValueError(f"model must be one of {MODELS}, got {model!r}")


@lru_cache(maxsize=None)
def _critical_one(n_discordant: int, level: float) -> int:
    sf = _st.binom.sf(np.arange(n_discordant + 1) - 1, n_discordant, 0.5)  # P(X >= b), b = 0..n_d
    ok = np.nonzero(sf <= level)[0]
    return int(ok[0]) if ok.size else n_discordant + 1


def _critical_lost(n_discordant: np.ndarray, level: float) -> np.ndarray:
    """Per number of discordant pairs n_d, the least ``lost`` whose exact p-value is <= level
    (n_d + 1 where none is)."""
    return np.array([_critical_one(int(nd), float(level)) for nd in n_discordant.tolist()], dtype=int)


def paired_gate_power(trials: int, baseline_rate: float, drop: float, alpha: float = 0.05, n_cells: int = 1,
                      model: str = "independent") -> float:
    """Probability that the paired gate fails a cell of ``trials`` pairs whose rate fell by ``drop``.

    Exact: ``sum_nd Binomial(nd; n, psi) * P(Binomial(nd, q) >= b*(nd))`` with psi = P(lost) +
    P(gained), q = P(lost) / psi (from :func:`paired_discordance` under ``model``) and b*(nd) the
    least ``lost`` rejected at alpha / n_cells (Holm's first step: a lower bound for one regressed
    cell among n_cells). A drop of 0 is caught with probability <= alpha / n_cells.
    """
    n = as_count(trials, "trials")
    if n < 1:
        raise ValueError(f"trials must be >= 1, got {n}")
    alpha = _check_alpha(alpha)
    m = as_count(n_cells, "n_cells")
    if m < 1:
        raise ValueError(f"n_cells must be >= 1, got {m}")
    p_lost, p_gained = paired_discordance(baseline_rate, drop, model)
    psi = p_lost + p_gained
    if psi <= 0.0:
        return 0.0
    q = min(1.0, p_lost / psi)
    nds = np.arange(n + 1)
    crit = _critical_lost(nds, alpha / m)
    reject_given_nd = _st.binom.sf(crit - 1, nds, q)
    return float(np.clip(np.sum(_st.binom.pmf(nds, n, psi) * reject_given_nd), 0.0, 1.0))


def paired_drop_for_power(trials: int, baseline_rate: float, alpha: float = 0.05, n_cells: int = 1,
                          power: float = 0.8, model: str = "independent", step: float = 0.01) -> float | None:
    """The least drop (on a grid of ``step``, at most the baseline rate) that
    :func:`paired_gate_power` catches with at least ``power``; None if none is."""
    p = check_probability(baseline_rate, "baseline_rate")
    target = check_level(power, "power")
    for d in np.arange(step, p + 1e-9, step):
        d = round(float(min(d, p)), 10)
        if paired_gate_power(trials, p, d, alpha, n_cells, model) >= target:
            return round(d, 4)
    return None


def paired_trials_for_power(baseline_rate: float, drop: float, alpha: float = 0.05, n_cells: int = 1,
                            power: float = 0.8, model: str = "independent", max_trials: int = 2000) -> int | None:
    """The least number of pairs with :func:`paired_gate_power` >= ``power``; None up to ``max_trials``.

    Exact tests' power saw-tooths in n: a few counts just above the answer can fall slightly
    below the target, so plan a margin of a few episodes.
    """
    target = check_level(power, "power")
    paired_discordance(baseline_rate, drop, model)  # validates
    for n in range(1, as_count(max_trials, "max_trials") + 1):
        if paired_gate_power(n, baseline_rate, drop, alpha, n_cells, model) >= target:
            return n
    return None
