"""The terminal table a sweep prints: the per-cell summary of :func:`m3l_eval.report.analysis.cell_table`
(the same rows as the report's ``tables/cells.csv``), one line per cell, conditions and levels named
as the report names them."""

from __future__ import annotations

import pandas as pd

from m3l_eval.report.analysis import cell_table, order_cells, protocol_axes, series_label


def sweep_cells(episodes: pd.DataFrame, runs: pd.DataFrame | None, level: float = 0.95) -> pd.DataFrame:
    """The per-cell summary of a sweep's episodes, in the protocol's cell order."""
    return order_cells(cell_table(episodes, level), protocol_axes(runs), ["protocol", "task", "method", "deterministic"])


def format_cell_table(cells: pd.DataFrame, level: float = 0.95) -> str:
    """A plain-text table for the terminal: the pooled rate with its Wilson interval and, from two
    seeds on, the seed mean with its Student t interval over the seeds."""
    if cells.empty:
        return "(no episodes)"
    pct = f"{level:.0%}"
    columns = ["task", "method", "condition", "success", f"{pct} Wilson (pooled)", "n", "seeds",
               "seed mean ± sd", f"{pct} t over seeds"]
    body = []
    for row in cells.itertuples():
        several = row.seeds > 1
        body.append([
            row.task, series_label(row.method, row.deterministic), row.condition,
            f"{row.rate:.1%} ({row.successes}/{row.episodes})", f"[{row.wilson_low:.1%}, {row.wilson_high:.1%}]",
            str(row.episodes), str(row.seeds),
            f"{row.seed_mean:.1%} ± {row.seed_std:.1%}" if several else "-",
            (f"[{row.seed_low:.1%}, {row.seed_high:.1%}]" + (" (Wilson)" if "Wilson" in row.seed_interval else ""))
            if several else "-",
        ])
    widths = [max(len(c), *(len(r[i]) for r in body)) for i, c in enumerate(columns)]
    numeric = {3, 5, 6}

    def line(cells_):
        return "  ".join(c.rjust(w) if i in numeric else c.ljust(w) for i, (c, w) in enumerate(zip(cells_, widths)))

    return "\n".join([line(columns), "  ".join("-" * w for w in widths), *(line(r) for r in body)])
