"""Figures of a report (matplotlib, Agg): each function takes the table that backs it and returns the
Figure; the writer saves PNG, PDF and that table as CSV beside it, so a figure can be checked
against its numbers.

Every figure is laid out at the width it is pasted at, a paper's column (3.3 in) or page (7 in), with
8 pt text and 7 pt ticks at that size (:data:`STYLE`), one legend for the whole figure, and, where
colour carries a value, a colourbar. Lines and markers are not clipped at the axes, and the top and
right spines are left out, so a curve at 100 % stays visible; methods differ in colour, marker and
dash, so two curves on top of each other both show.
"""

from __future__ import annotations

import json

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402
from matplotlib.lines import Line2D  # noqa: E402
from matplotlib.patches import Patch  # noqa: E402
from matplotlib.ticker import PercentFormatter  # noqa: E402

from m3l_eval.report.analysis import CLEAN, METHOD_ORDER, MODE, series_label, sorted_methods  # noqa: E402
from m3l_eval.report.intervals import NONE, POOLED, SEED  # noqa: E402

COLUMN_WIDTH, PAGE_WIDTH = 3.3, 7.0  # inches
STYLE = {
    "font.size": 8, "axes.titlesize": 8, "axes.labelsize": 8, "xtick.labelsize": 7, "ytick.labelsize": 7,
    "legend.fontsize": 7, "figure.titlesize": 8, "axes.linewidth": 0.6, "xtick.major.width": 0.6,
    "ytick.major.width": 0.6, "lines.linewidth": 1.4, "lines.markersize": 4, "axes.spines.top": False,
    "axes.spines.right": False, "legend.frameon": False, "figure.dpi": 100,
}
MIN_FONT_PT = 6.5  # no text smaller than this at the pasted size
MAX_EXAMPLE_ROWS, MAX_EXAMPLE_COLUMNS = 6, 7

_PALETTE = plt.get_cmap("tab10").colors
_MARKERS = ("o", "s", "^", "D", "v", "P", "X", "h", "*")
_DASHES = ("-", "--", "-.", ":")


def style():
    """The figures' rc settings, for drawing and for saving."""
    return plt.rc_context(STYLE)


def _styled(draw):
    """Run a figure function under :data:`STYLE`."""
    def wrapped(*args, **kwargs):
        with style():
            return draw(*args, **kwargs)
    wrapped.__name__, wrapped.__doc__ = draw.__name__, draw.__doc__
    return wrapped


def _method_index(method: str) -> int:
    return METHOD_ORDER.index(method) if method in METHOD_ORDER else len(METHOD_ORDER) + sum(map(ord, method))


def method_colour(method: str):
    return _PALETTE[_method_index(method) % len(_PALETTE)]


def method_style(method: str) -> dict:
    """Colour, marker and dash of a method, the same in every figure."""
    i = _method_index(method)
    return {"color": method_colour(method), "marker": _MARKERS[i % len(_MARKERS)], "linestyle": _DASHES[i % len(_DASHES)]}


def _series(frame: pd.DataFrame):
    """(method, mode, rows) in the canonical method order."""
    for method in sorted_methods(frame["method"]):
        for mode, rows in frame[frame["method"] == method].groupby(MODE, sort=False):
            yield method, mode, rows


def interval_legend(kind: str, level: float, mark: str) -> str:
    """The legend entry that names the interval a figure draws."""
    pct = f"{level:.0%}"
    if kind == SEED:
        return f"{mark}: {pct} t interval over training seeds"
    if kind == POOLED:
        return f"{mark}: {pct} Wilson, episodes pooled"
    return ""


def _kind(frame: pd.DataFrame) -> str:
    kinds = set(frame["interval_kind"]) if "interval_kind" in frame else set()
    if len(kinds) > 1:
        raise ValueError(f"one figure, one interval kind: got {sorted(kinds)}")
    return kinds.pop() if kinds else NONE


def _figure_legend(fig, handles: list, labels: list[str], where: str = "upper") -> None:
    """The figure's one legend, outside the axes (above by default), in as many columns as fit the
    figure's width (measured: a legend wider than the figure would widen the saved image)."""
    if not handles:
        return
    width = fig.get_figwidth() * fig.dpi
    for ncol in range(min(len(handles), 4), 0, -1):
        legend = fig.legend(handles, labels, loc=f"outside {where} center", ncol=ncol, handlelength=2.4,
                            columnspacing=1.2)
        fig.draw_without_rendering()
        if ncol == 1 or legend.get_window_extent().width <= width:
            return
        legend.remove()


def _percent_axis(ax) -> None:
    ax.set_ylim(-0.02, 1.0)
    ax.set_yticks([0, 0.25, 0.5, 0.75, 1.0])
    ax.yaxis.set_major_formatter(PercentFormatter(1.0, decimals=0))
    ax.grid(axis="y", alpha=0.3, lw=0.5)


def x_label(unit: str, x: str) -> str:
    if x == "variance":
        return unit.replace("σ", "variance σ²")
    return unit


# ---- robustness curves ---------------------------------------------------------------------------------

def _sqrt(values):
    return np.sqrt(np.clip(values, 0, None))


def _square(values):
    return np.square(values)


@_styled
def plot_curves(points: pd.DataFrame, x: str = "x", level: float = 0.95) -> plt.Figure:
    """Success vs severity, one panel per axis, one line per method with its interval band.

    ``points`` is :func:`m3l_eval.report.analysis.curve_points` for one figure (one interval kind);
    ``x`` is ``"x"`` (the protocol's severity: σ for noise) or ``"variance"`` (noise only), drawn on a
    square-root scale so that every level is as far from its neighbours as its σ is: on a linear
    variance axis the low levels crowd at 0. Each line is the cell estimate, the band its interval.
    """
    kind = _kind(points)
    axes_names = list(dict.fromkeys(points["axis"]))
    width = COLUMN_WIDTH if len(axes_names) == 1 else PAGE_WIDTH
    fig, axs = plt.subplots(1, len(axes_names), figsize=(width, 2.4), squeeze=False, sharey=True,
                            layout="constrained")
    handles: dict[str, object] = {}
    # A series keeps its look in every panel, whichever series a panel lacks.
    order = {series_label(m, d): i for i, (m, d, _) in enumerate(_series(points))}
    for ax, axis in zip(axs[0], axes_names):
        data = curve_line_data(points[points["axis"] == axis], x)
        for method, mode, rows in _series(data):
            i = order[series_label(method, mode)]
            st = method_style(method)
            # Later series are drawn thinner on top, so a line hidden under another still shows.
            line, = ax.plot(rows[x], rows["estimate"], lw=max(1.0, 2.4 - 0.6 * i), ms=4.5 - 0.5 * min(i, 2),
                            clip_on=False, zorder=3 + i, label=series_label(method, mode),
                            markerfacecolor="white" if i % 2 else st["color"], **st)
            ax.fill_between(rows[x], rows["low"], rows["high"], color=st["color"], alpha=0.15, linewidth=0)
            handles.setdefault(line.get_label(), line)
        if x == "variance":
            ax.set_xscale("function", functions=(_sqrt, _square))
        ticks = data.drop_duplicates(x).sort_values(x)
        labels = ticks["variance_tick"] if x == "variance" else ticks["tick"]
        ax.set_xticks(ticks[x].to_numpy(float), list(labels))
        ax.set_xlabel(x_label(data["unit"].iloc[0], x))
        ax.set_title(axis)
        ax.grid(axis="x", alpha=0.2, lw=0.5)
        _percent_axis(ax)
    axs[0][0].set_ylabel("success rate")
    labels = list(handles)
    legend = list(handles.values())
    if kind != NONE:
        legend.append(Patch(facecolor="0.5", alpha=0.3, linewidth=0))
        labels.append(interval_legend(kind, level, "band"))
    _figure_legend(fig, legend, labels)
    thin_tick_labels(fig)
    return fig


def thin_tick_labels(fig, pad_pt: float = 2.0) -> None:
    """Blank the x tick labels that would print over a neighbour (measured on the laid-out figure):
    a label is kept when it clears the last one kept by ``pad_pt``; the first and the last (clean and
    the strongest level) always stay, and every tick keeps its mark and grid line."""
    fig.draw_without_rendering()
    renderer = fig.canvas.get_renderer()
    pad = pad_pt * fig.dpi / 72.0
    for ax in fig.axes:
        labels = [t for t in ax.get_xticklabels() if t.get_text()]
        if len(labels) < 3:
            continue
        boxes = [t.get_window_extent(renderer) for t in labels]
        kept = [0]
        for i in range(1, len(labels)):
            if boxes[i].x0 >= boxes[kept[-1]].x1 + pad:
                kept.append(i)
        last = len(labels) - 1
        if kept[-1] != last:
            while len(kept) > 1 and boxes[last].x0 < boxes[kept[-1]].x1 + pad:
                kept.pop()
            kept.append(last)
        for i, label in enumerate(labels):
            if i not in kept:
                label.set_visible(False)


def visible_tick_labels(ax) -> list:
    return [t for t in ax.get_xticklabels() if t.get_text() and t.get_visible()]


def curve_line_data(points: pd.DataFrame, x: str = "x") -> pd.DataFrame:
    """The rows one panel of :func:`plot_curves` draws, in drawing order (each side's copy of the
    clean point dropped, sorted by x)."""
    data = points.drop_duplicates(["method", MODE, "cell"])
    return data.sort_values(["method", MODE, x], kind="stable").reset_index(drop=True)


# ---- heatmap ------------------------------------------------------------------------------------------------

@_styled
def plot_heatmap(heat: pd.DataFrame) -> plt.Figure:
    """Success per level, one panel per protocol axis (stacked): rows the methods, columns 'clean' then
    the axis's levels in the protocol's order, each column under its own level's tick label (the
    data's ``column`` and ``tick``); one colourbar for the figure."""
    panels = list(dict.fromkeys(heat["axis"]))
    series = [series_label(m, d) for m, d, _ in _series(heat)]
    widest = int(heat["column"].max()) + 1
    width = COLUMN_WIDTH if widest <= 4 else PAGE_WIDTH
    height = sum(0.55 + 0.2 * len(series) for _ in panels) + 0.3
    fig, axs = plt.subplots(len(panels), 1, figsize=(width, height), squeeze=False, layout="constrained")
    image = None
    for ax, panel in zip(axs[:, 0], panels):
        data = heat[heat["axis"] == panel]
        columns = data.drop_duplicates("column").sort_values("column")
        ncol = int(columns["column"].max()) + 1
        ticks = [""] * ncol
        for c in columns.itertuples():
            ticks[int(c.column)] = c.tick
        grid = np.full((len(series), ncol), np.nan)
        for r in data.itertuples():
            row, col = series.index(r.series), int(r.column)
            grid[row, col] = r.estimate
            ax.text(col, row, f"{r.estimate:.0%}", ha="center", va="center", fontsize=7,
                    color="white" if r.estimate < 0.5 else "black")
        image = ax.imshow(np.ma.masked_invalid(grid), vmin=0, vmax=1, cmap="viridis", aspect="auto")
        ax.set_yticks(range(len(series)), series)
        long = max(len(t) for t in ticks) * ncol > 60
        ax.set_xticks(range(ncol), ticks, rotation=25 if long else 0, ha="right" if long else "center")
        ax.tick_params(length=0)
        for spine in ax.spines.values():
            spine.set_visible(False)
        ax.set_title(str(columns["title"].iloc[0]) if "title" in columns else panel, loc="left")
    if image is not None:
        fig.colorbar(image, ax=axs[:, 0].tolist(), label="success rate", shrink=min(1.0, 2.0 / max(height, 1)),
                     format=PercentFormatter(1.0, decimals=0))
    return fig


# ---- bars ------------------------------------------------------------------------------------------------------

def draw_bars(ax, data: pd.DataFrame, conditions: list[str] | None = None) -> dict:
    """Grouped bars on ``ax``: one group per condition, one bar per method, interval whiskers, and a dot
    per training seed where a cell has several. Returns the legend handles by label."""
    if conditions is None:
        conditions = ["clean"] * bool((data["cell"] == CLEAN).any()) + \
            [c for c in dict.fromkeys(data.loc[data["cell"] != CLEAN, "condition"])]
    series = list(_series(data))
    width = 0.8 / max(1, len(series))
    handles = {}
    for i, (method, mode, rows) in enumerate(series):
        rows = rows.drop_duplicates("condition").set_index("condition").reindex(conditions)
        xs = np.arange(len(conditions)) + (i - (len(series) - 1) / 2) * width
        est = rows["estimate"].to_numpy(float)
        err = np.vstack([est - rows["low"].to_numpy(float), rows["high"].to_numpy(float) - est])
        # An edge in the bar's colour: a bar at 0 % shows as a line on the axis, not as a missing bar.
        bars = ax.bar(xs, est, width * 0.92, color=method_colour(method), edgecolor=method_colour(method),
                      linewidth=1.0, label=series_label(method, mode), yerr=np.nan_to_num(err), capsize=1.5,
                      error_kw={"elinewidth": 0.7, "capthick": 0.7})
        handles.setdefault(series_label(method, mode), bars)
        if "seed_rates" in rows:
            for x, seeds, n in zip(xs, rows["seed_rates"], rows["seeds"]):
                if isinstance(seeds, str) and n > 1:
                    rates = json.loads(seeds)
                    ax.plot(np.full(len(rates), x), rates, ls="none", marker="o", ms=2.2, mfc="white", mec="black",
                            mew=0.5, zorder=4, clip_on=False)
    # Conditions of one axis read as its levels, the axis named once below them.
    perturbed = [c for c in conditions if c != "clean"]
    prefixes = {c.split("=", 1)[0] for c in perturbed if "=" in c and ";" not in c}
    labels = conditions
    if perturbed and len(prefixes) == 1 and all("=" in c and ";" not in c for c in perturbed):
        labels = [c if c == "clean" else c.split("=", 1)[1] for c in conditions]
        ax.set_xlabel(prefixes.pop())
    crowded = sum(len(t) for t in labels) > 40 * (ax.get_position().width * ax.figure.get_figwidth() / 3.0)
    ax.set_xticks(range(len(conditions)), labels, rotation=30 if crowded else 0, ha="right" if crowded else "center")
    _percent_axis(ax)
    ax.set_ylabel("success rate")
    return handles


def _bar_legend(fig, handles: dict, data: pd.DataFrame, level: float, by: str | None = None) -> None:
    """The bars' legend with the whiskers' interval; ``by``: a column whose groups (panel columns
    that compare nothing across them) may each draw their own kind, then named one entry each."""
    labels, items = list(handles), list(handles.values())
    groups = ([("", data)] if by is None or data["interval_kind"].nunique() <= 1 else
              [(f"{name}: ", group) for name, group in data.groupby(by, sort=False)])
    for prefix, group in groups:
        kind = _kind(group)
        if kind != NONE:
            items.append(Line2D([], [], color="black", lw=0.7, marker="_", ms=6))
            labels.append(prefix + interval_legend(kind, level, "whiskers"))
    if (data.get("seeds", pd.Series(dtype=int)) > 1).any():
        items.append(Line2D([], [], ls="none", marker="o", ms=2.2, mfc="white", mec="black", mew=0.5))
        labels.append("dots: each training seed")
    _figure_legend(fig, items, labels)


@_styled
def plot_generalization(gen: pd.DataFrame, level: float = 0.95) -> plt.Figure:
    """Grouped bars: one group per condition (clean first), one bar per method, interval whiskers."""
    n_bars = gen["condition"].nunique() * gen.groupby(["method", MODE]).ngroups
    fig, ax = plt.subplots(figsize=(COLUMN_WIDTH if n_bars <= 10 else PAGE_WIDTH, 2.4), layout="constrained")
    _bar_legend(fig, draw_bars(ax, gen), gen, level)
    return fig


@_styled
def plot_bar_panels(data: pd.DataFrame, rows: list[str], cols: list[str], level: float = 0.95) -> plt.Figure:
    """A grid of :func:`draw_bars` panels: ``data`` has columns panel_row, panel_col plus the bar columns;
    each panel column may draw its own interval kind (the legend then names each)."""
    width = COLUMN_WIDTH if len(cols) == 1 else PAGE_WIDTH
    fig, axs = plt.subplots(len(rows), len(cols), figsize=(width, 0.4 + 1.9 * len(rows)), squeeze=False,
                            layout="constrained")
    handles = {}
    for i, r in enumerate(rows):
        for j, c in enumerate(cols):
            ax = axs[i][j]
            panel = data[(data["panel_row"] == r) & (data["panel_col"] == c)]
            if panel.empty:
                ax.text(0.5, 0.5, "no data", ha="center", va="center", transform=ax.transAxes)
                ax.set_xticks([])
                ax.set_yticks([])
            else:
                for label, handle in draw_bars(ax, panel).items():
                    handles.setdefault(label, handle)
            ax.set_title(f"{c}: {r}" if len(rows) > 1 or len(cols) > 1 else c)
    _bar_legend(fig, handles, data, level, by="panel_col")
    return fig


# ---- learning curves ----------------------------------------------------------------------------------------

# Runs of one method with different hyper-parameters share the method's colour; markers tell them apart.
LEARNING_MARKERS = ("o", "s", "^", "D", "v", "P")
LEARNING_BAND = "evaluation episodes, Wilson"


def learning_band_kind(curves: pd.DataFrame, panels: str | None = None) -> str:
    """The one band a learning-curve figure draws: each run's evaluation Wilson interval when every
    group (method, variant) in it is a single training seed, else none (thin lines show the seeds: a
    band on the one-seed groups only would set a per-run interval beside runs drawn without one)."""
    variant = curves["variant"].fillna("").astype(str) if "variant" in curves else pd.Series("", index=curves.index)
    keys = ([panels] if panels else []) + ["method"]
    seeds = curves.assign(variant=variant).groupby(keys + ["variant"])["training_seed"].nunique()
    has_ci = "eval_ci_low" in curves and pd.to_numeric(curves["eval_ci_low"], errors="coerce").notna().any()
    return LEARNING_BAND if has_ci and (seeds == 1).all() else NONE


@_styled
def plot_learning_curves(curves: pd.DataFrame, panels: str | None = None) -> plt.Figure:
    """Evaluation success vs env steps: one thin line per training seed, the mean over seeds thick
    (on the steps all seeds share); when every group is a single seed, its evaluation's interval as
    a band (:func:`learning_band_kind`). Dashed: the training episodes' success (sampled actions),
    when the curve CSV has it.

    ``curves``: rows of the checkpoints' curve CSVs with columns task, method, training_seed,
    env_steps, eval_success_rate, eval_ci_low, eval_ci_high, and optionally ``variant`` (the
    hyper-parameters in which a run differs from the method's other runs): runs of one method but
    different variants are drawn as separate groups, never averaged as seeds. ``panels`` names a
    column to split panels by (e.g. "task").
    """
    keys = list(dict.fromkeys(curves[panels])) if panels else [None]
    band = learning_band_kind(curves, panels) != NONE
    fig, axs = plt.subplots(1, len(keys), figsize=(COLUMN_WIDTH if len(keys) == 1 else PAGE_WIDTH, 2.6),
                            squeeze=False, sharey=True, layout="constrained")
    handles = {}
    for ax, key in zip(axs[0], keys):
        data = curves if key is None else curves[curves[panels] == key]
        data = data.assign(variant=data["variant"].fillna("").astype(str)) if "variant" in data \
            else data.assign(variant="")
        order = 0
        for method in sorted_methods(data["method"]):
            for index, variant in enumerate(sorted(set(data.loc[data["method"] == method, "variant"]))):
                rows = data[(data["method"] == method) & (data["variant"] == variant)]
                marker = LEARNING_MARKERS[index % len(LEARNING_MARKERS)] if variant else method_style(method)["marker"]
                drawn = _draw_learning_group(ax, rows, method, f"{method} ({variant})" if variant else method,
                                             marker=marker, band=band, order=order)
                order += 1
                for line in drawn:
                    handles.setdefault(line.get_label(), line)
        ax.set_xlabel("env steps")
        ax.ticklabel_format(axis="x", style="sci", scilimits=(0, 0), useMathText=True)
        _percent_axis(ax)
        if key is not None:
            ax.set_title(str(key))
    axs[0][0].set_ylabel("success rate")
    # One legend entry a group; its dashed training line shares its colour, so one key names them all
    # (an entry each made a one-column figure's legend taller than its plot).
    labels = [label for label, line in handles.items() if line.get_linestyle() != "--"]
    items = [handles[label] for label in labels]
    if len(labels) < len(handles):
        items.append(Line2D([], [], color="0.35", lw=1.0, ls="--"))
        labels.append("dashed: training episodes (sampled), same colours")
    if band:
        items.append(Patch(facecolor="0.5", alpha=0.3, linewidth=0))
        labels.append("band: 95% Wilson on each evaluation's episodes")
    _figure_legend(fig, items, labels, where="lower")
    return fig


def _draw_learning_group(ax, rows: pd.DataFrame, method: str, label: str, marker: str | None, band: bool,
                         order: int = 0) -> list:
    """One method's runs of one configuration: seeds thin and their mean thick, or one seed (with its
    band when the figure draws bands). Returns the lines to name in the legend. Groups drawn later
    (``order``) are thinner and on top, so two that coincide both show."""
    colour = method_colour(method)
    lw = max(1.0, 2.2 - 0.5 * order)
    style_ = {"marker": marker, "markersize": 3.0, "markevery": 0.1, "zorder": 3 + order} if marker else {}
    seeds = list(dict.fromkeys(rows["training_seed"]))
    named = []
    for seed in seeds:
        one = rows[rows["training_seed"] == seed].sort_values("env_steps")
        one = one[pd.to_numeric(one["eval_success_rate"], errors="coerce").notna()]  # rows of evaluations
        if len(seeds) == 1:
            named += ax.plot(one["env_steps"], one["eval_success_rate"], color=colour, lw=lw, label=label,
                             clip_on=False, **style_)
            if band and one["eval_ci_low"].notna().all():
                ax.fill_between(one["env_steps"], one["eval_ci_low"], one["eval_ci_high"], color=colour,
                                alpha=0.15, linewidth=0)
        else:
            ax.plot(one["env_steps"], one["eval_success_rate"], color=colour, lw=0.6, alpha=0.45, clip_on=False)
    if len(seeds) > 1:
        mean = mean_learning_curve(rows)
        named += ax.plot(mean["env_steps"], mean["eval_success_rate"], color=colour, lw=lw, clip_on=False,
                         label=f"{label} (mean of {len(seeds)} seeds)", **style_)
    # Between evaluations (few episodes, mean action), the training episodes' success with sampled
    # actions shows how fast each method learns: dashed, mean over seeds.
    train = (rows.assign(train_success_rate=pd.to_numeric(rows["train_success_rate"], errors="coerce"))
             .dropna(subset=["train_success_rate"]) if "train_success_rate" in rows else rows.iloc[:0])
    if not train.empty:
        per_seed = train.pivot_table(index="env_steps", columns="training_seed", values="train_success_rate").dropna()
        named += ax.plot(per_seed.index, per_seed.mean(axis=1), color=colour, lw=1.0, ls="--", clip_on=False,
                         label=f"{label}, training episodes (sampled)")
    return named


def mean_learning_curve(rows: pd.DataFrame) -> pd.DataFrame:
    """Mean evaluation success over seeds, at every env step any seed evaluated within the span all of
    them cover. Seeds need not share a schedule (a resumed run's evaluations can fall on other steps), so
    each seed's curve is read between its own evaluations by linear interpolation; at a step a seed
    evaluated, its own value is used."""
    evals = rows.assign(eval_success_rate=pd.to_numeric(rows["eval_success_rate"], errors="coerce"))
    evals = evals.dropna(subset=["eval_success_rate"]).sort_values("env_steps")
    curves = [(one["env_steps"].to_numpy(float), one["eval_success_rate"].to_numpy(float))
              for _, one in evals.groupby("training_seed")]
    if not curves:
        return pd.DataFrame({"env_steps": [], "eval_success_rate": []})
    first, last = max(x[0] for x, _ in curves), min(x[-1] for x, _ in curves)
    steps = np.unique(np.concatenate([x for x, _ in curves]))
    steps = steps[(steps >= first) & (steps <= last)]
    mean = np.mean([np.interp(steps, x, y) for x, y in curves], axis=0)
    return pd.DataFrame({"env_steps": steps.astype(np.int64), "eval_success_rate": mean})


# ---- observations ---------------------------------------------------------------------------------

PRESSURE_CMAP = "magma"


def draw_tactile(ax, sensor: np.ndarray, step: int = 2, vmax: float | None = None, scale: float | None = None):
    """One tactile sensor (3, H, W: shear x, shear y, normal) as shear arrows coloured by pressure.

    Drawn as the sensor image is laid out (row 0 = the top of the pad): shear x points along the
    columns (right), shear y along the pad's "up", i.e. towards row 0, so it is drawn upwards."""
    sensor = np.asarray(sensor, dtype=float)
    h, w = sensor.shape[1:]
    ys, xs = np.mgrid[0:h:step, 0:w:step]
    sx, sy, normal = (sensor[c, ::step, ::step] for c in range(3))
    vmax = vmax if vmax is not None else max(1e-6, float(np.abs(sensor[2]).max()))
    ax.imshow(sensor[2], cmap="Greys", vmin=0, vmax=vmax, alpha=0.45, origin="upper")
    quiver = ax.quiver(xs, ys, sx, -sy, normal, cmap=PRESSURE_CMAP, clim=(0, vmax), angles="xy",
                       scale=scale if scale is not None else max(1e-6, float(np.hypot(sx, sy).max())) * w / step,
                       width=0.008)
    ax.set_xlim(-0.5, w - 0.5)
    ax.set_ylim(h - 0.5, -0.5)
    ax.set_xticks([])
    ax.set_yticks([])
    return quiver


def sensors_of(tactile: np.ndarray) -> list[np.ndarray]:
    """(C, H, W) with C = 3 per sensor -> one (3, H, W) array per sensor."""
    c = tactile.shape[0]
    return [tactile[3 * s: 3 * s + 3] for s in range(c // 3)]


def _pressure_colourbar(fig, axes: list, vmax: float) -> None:
    mappable = plt.cm.ScalarMappable(norm=plt.Normalize(0, vmax), cmap=PRESSURE_CMAP)
    fig.colorbar(mappable, ax=axes, label="normal pressure\n(policy units)", shrink=0.5, aspect=18, pad=0.02)


def _bare(ax) -> None:
    """A picture panel: no ticks, no spines (a row label may still go on the y axis)."""
    ax.set_xticks([])
    ax.set_yticks([])
    for spine in ax.spines.values():
        spine.set_visible(False)


def example_rows(examples: list[dict], max_columns: int = MAX_EXAMPLE_COLUMNS) -> list[dict]:
    """The rows of an examples grid: per group of conditions (one protocol axis, or one combination
    of axes), a row per observation it perturbs (the image; each touch sensor; both for a factor on
    the physics), its panels the clean observation then the group's conditions in order; a group with
    more conditions than ``max_columns`` continues on the next row.

    ``examples``: dicts with ``cell``, ``group`` (the axes' name), ``group_title``, ``tick`` (the
    condition's short label), ``acts_on`` (observation keys), ``image`` and/or ``tactile``."""
    clean = next((e for e in examples if e["cell"] == CLEAN), None)
    groups: dict[str, list[dict]] = {}
    for e in examples:
        if e["cell"] != CLEAN:
            groups.setdefault(e["group"], []).append(e)
    rows = []
    for group, members in groups.items():
        acts = set().union(*(set(e.get("acts_on") or ()) for e in members)) or {"image", "tactile"}
        per_row = max_columns - (clean is not None)
        for start in range(0, len(members), per_row):
            panels = ([clean] if clean is not None else []) + members[start: start + per_row]
            title = members[0].get("group_title", group)
            if "image" in acts and panels[0].get("image") is not None:
                rows.append({"group": group, "label": f"{title}\nimage", "modality": "image", "sensor": None,
                             "panels": panels})
            if "tactile" in acts and panels[0].get("tactile") is not None:
                n = len(sensors_of(panels[0]["tactile"]))
                for s in range(n):
                    rows.append({"group": group, "label": f"{title}\ntouch{f' {s}' if n > 1 else ''}",
                                 "modality": "tactile", "sensor": s, "panels": panels})
    return rows


def split_example_rows(rows: list[dict], max_rows: int = MAX_EXAMPLE_ROWS) -> list[list[dict]]:
    """Rows into figures of at most ``max_rows``, a group's rows kept together where they fit."""
    figures, current = [], []
    for group in dict.fromkeys(r["group"] for r in rows):
        members = [r for r in rows if r["group"] == group]
        while members:
            if len(current) + len(members) > max_rows and current:
                figures.append(current)
                current = []
            take = members[:max_rows]
            current += take
            members = members[max_rows:]
    if current:
        figures.append(current)
    return figures


@_styled
def plot_observation_examples(rows: list[dict]) -> plt.Figure:
    """An examples grid (:func:`example_rows`, at most ~6 rows): each row one observation under one
    group's conditions, the clean observation first; images as seen, touch as shear arrows coloured
    by normal pressure, with the pressure's colourbar."""
    ncol = max(len(r["panels"]) for r in rows)
    width = PAGE_WIDTH if ncol > 2 else COLUMN_WIDTH
    size = min(1.05, (width - 1.5) / ncol)  # room for the row labels and the colourbar
    fig, axs = plt.subplots(len(rows), ncol, figsize=(width, 0.35 + (size + 0.2) * len(rows)), squeeze=False,
                            layout="constrained")
    tactile = [s for r in rows if r["modality"] == "tactile" for e in r["panels"]
               for s in [sensors_of(e["tactile"])[r["sensor"]]]]
    vmax = max([float(np.abs(s[2]).max()) for s in tactile] + [1e-6])
    touch_axes = []
    for r, ax_row in zip(rows, axs):
        for c, ax in enumerate(ax_row):
            _bare(ax)
            if c >= len(r["panels"]):
                ax.axis("off")
                continue
            example = r["panels"][c]
            if r["modality"] == "image":
                ax.imshow(np.clip(example["image"], 0, 1))
            else:
                draw_tactile(ax, sensors_of(example["tactile"])[r["sensor"]], vmax=vmax)
                touch_axes.append(ax)
            ax.set_title(example.get("tick", example.get("label", "")), fontsize=7, pad=2)
        ax_row[0].set_ylabel(r["label"], fontsize=7)
    if touch_axes:
        _pressure_colourbar(fig, axs.ravel().tolist(), vmax)
    return fig


def observation_example_table(examples: list[dict]) -> pd.DataFrame:
    """The numbers behind an examples figure: per condition, image and per-sensor summary values."""
    rows = []
    for e in examples:
        row = {"label": e["label"], "cell": e.get("cell", ""), "interval_kind": NONE}
        if e.get("image") is not None:
            row.update(image_mean=float(np.mean(e["image"])), image_std=float(np.std(e["image"])))
        if e.get("tactile") is not None:
            for s, sensor in enumerate(sensors_of(e["tactile"])):
                row[f"touch{s}_normal_max"] = float(sensor[2].max())
                row[f"touch{s}_shear_mean"] = float(np.hypot(sensor[0], sensor[1]).mean())
        rows.append(row)
    return pd.DataFrame(rows)


@_styled
def plot_reconstructions(panels: list[dict], max_columns: int = 6) -> plt.Figure:
    """MAE reconstructions: three rows (original, masked, reconstruction); the columns hold each
    modality's examples side by side (as many as ``max_columns`` allows, at least one each).
    ``panels``: dicts with ``modality`` ('image' or 'tactileN'), ``original``, ``masked``,
    ``reconstruction`` lists (one array per example: (H, W, 3) images or (3, H, W) sensors)."""
    per = max(1, max_columns // len(panels))
    columns = [(p, i) for p in panels for i in range(min(per, len(p["original"])))]
    width = PAGE_WIDTH if len(columns) > 2 else COLUMN_WIDTH
    size = min(1.05, (width - 1.4) / len(columns))
    fig, axs = plt.subplots(3, len(columns), figsize=(width, 0.4 + 3 * (size + 0.15)), squeeze=False,
                            layout="constrained")
    vmax = max([float(np.abs(p["original"][i][2]).max()) for p, i in columns if p["modality"] != "image"] + [1e-6])
    touch = False
    for c, (panel, i) in enumerate(columns):
        for r, kind in enumerate(("original", "masked", "reconstruction")):
            ax = axs[r][c]
            _bare(ax)
            value = panel[kind][i]
            if panel["modality"] == "image":
                ax.imshow(np.clip(value, 0, 1))
            else:
                draw_tactile(ax, value, vmax=vmax)
                touch = True
            if c == 0:
                ax.set_ylabel(kind, fontsize=7)
        name = "image" if panel["modality"] == "image" else panel["modality"].replace("tactile", "touch ")
        axs[0][c].set_title(f"{name}, ex. {i + 1}", fontsize=7, pad=2)
    if touch:
        _pressure_colourbar(fig, axs.ravel().tolist(), vmax)
    return fig


def level_json(level) -> str:
    return json.dumps(level, sort_keys=True)

