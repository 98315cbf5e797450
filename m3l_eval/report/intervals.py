"""Which interval a figure draws: one kind for every method in it, and the words that name it.

A figure that compares methods trained with several seeds draws the seed-level interval: the mean
of the seeds' own success rates with a Student t interval on them (each seed's episodes enter only
through its rate, so the interval counts the spread between training runs). It needs at least two
seeds in every series of the figure; when one series has fewer than ``min_seeds``, every series of
that figure gets the Wilson interval on its pooled episodes instead (an interval about these
trained policies that ignores between-seed variation), and the caption names the series that
forced it. A figure never mixes the two (a 3-seed t interval beside a 2-seed pooled Wilson one
reads as a difference between methods when it is a difference between interval kinds).

Reads the columns of :func:`m3l_eval.report.analysis.cell_table` (``seed_*``, ``wilson_*``).
"""

from __future__ import annotations

import pandas as pd

SEED, POOLED, NONE = "seed", "pooled", "none"
KINDS = {SEED: "seed mean, Student t over training seeds", POOLED: "pooled episodes, Wilson",
         NONE: "no interval drawn"}
# The two seed-level forms `m3l_eval.stats.seed_mean_interval` returns: both are the SEED kind.
SEED_FORMS = ("seed mean, Student t", "seed mean, pooled Wilson (all seeds equal)")


def choose_kind(cells: pd.DataFrame, min_seeds: int) -> str:
    """SEED when every row has at least ``max(2, min_seeds)`` seeds, else POOLED."""
    if cells.empty:
        return POOLED
    return SEED if (cells["seeds"] >= max(2, min_seeds)).all() else POOLED


def apply_kind(cells: pd.DataFrame, kind: str) -> pd.DataFrame:
    """``cells`` with ``estimate``/``low``/``high``/``interval`` taken from one kind for every row and
    ``interval_kind`` naming it (``interval`` keeps the exact form of each row's interval)."""
    if kind == SEED:
        return cells.assign(estimate=cells["seed_mean"], low=cells["seed_low"], high=cells["seed_high"],
                            interval=cells["seed_interval"], interval_kind=SEED)
    return cells.assign(estimate=cells["rate"], low=cells["wilson_low"], high=cells["wilson_high"],
                        interval=KINDS[POOLED], interval_kind=POOLED)


def one_kind(cells: pd.DataFrame, min_seeds: int) -> pd.DataFrame:
    """``cells`` with the one interval kind its rows allow (see the module docstring)."""
    return apply_kind(cells, choose_kind(cells, min_seeds))


def _series_seeds(cells: pd.DataFrame) -> list[tuple[str, int, int]]:
    """(series label, fewest and most seeds of its cells), in the order the series first appear."""
    from m3l_eval.report.analysis import MODE, series_label

    out: dict[str, tuple[int, int]] = {}
    for row in cells.itertuples():
        label = series_label(row.method, getattr(row, MODE))
        low, high = out.get(label, (row.seeds, row.seeds))
        out[label] = (min(low, row.seeds), max(high, row.seeds))
    return [(label, low, high) for label, (low, high) in out.items()]


def _counts_text(series: list[tuple[str, int, int]]) -> str:
    return ", ".join(f"{label} {low if low == high else f'{low}-{high}'} seed{'s' if high != 1 else ''}"
                     for label, low, high in series)


def interval_caption(cells: pd.DataFrame, level: float, min_seeds: int, mark: str = "interval") -> str:
    """One sentence naming the interval ``cells`` (one figure's rows, after :func:`one_kind`) carry:
    its kind, how seeds and episodes enter it, and why when it is not the seed-level one. ``mark``
    is what draws it ("bands", "whiskers")."""
    pct = f"{level:.0%}"
    kind = cells["interval_kind"].iloc[0] if "interval_kind" in cells and len(cells) else choose_kind(cells, min_seeds)
    series = _series_seeds(cells)
    episodes = sorted(set((cells["episodes"] // cells["seeds"].clip(lower=1)).astype(int)))
    per_seed = f"{episodes[0]}" if len(episodes) == 1 else f"{episodes[0]}-{episodes[-1]}"
    if kind == SEED:
        text = (f"{mark}: {pct} seed-level interval, the mean of each training seed's own success rate with a Student "
                f"t interval on those rates ({_counts_text(series)}; each seed's ~{per_seed} episodes per cell enter "
                f"only through its rate)")
        if any(low == 2 for _, low, _ in series):
            text += "; with 2 seeds its t quantile (12.7) makes it span most of [0, 1]"
        if "interval" in cells and (cells["interval"] == SEED_FORMS[1]).any():
            text += "; where every seed scored the same, the pooled episodes' Wilson interval"
        return text
    fewer = [label for label, low, _ in series if low < max(2, min_seeds)]
    return (f"{mark}: {pct} Wilson interval on each cell's episodes pooled over the seeds ({_counts_text(series)}): "
            f"about these trained policies, blind to the spread between training runs; every method gets it because "
            f"a seed-level interval needs at least {max(2, min_seeds)} seeds in every series and "
            f"{', '.join(fewer)} {'has' if len(fewer) == 1 else 'have'} fewer")
