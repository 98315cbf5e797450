"""Figures of a report (matplotlib, Agg): each function takes the table that backs it and returns the
Figure; the writer saves PNG, PDF and that table as CSV beside it, so a figure can be checked
against its numbers.
"""

from __future__ import annotations

import json

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402

from m3l_eval.report.analysis import CLEAN, METHOD_ORDER, MODE, sorted_methods  # noqa: E402

_PALETTE = plt.get_cmap("tab10").colors


def method_colour(method: str):
    if method in METHOD_ORDER:
        return _PALETTE[METHOD_ORDER.index(method) % len(_PALETTE)]
    return _PALETTE[(len(METHOD_ORDER) + sum(map(ord, method))) % len(_PALETTE)]


def series_label(method: str, deterministic) -> str:
    return method if bool(deterministic) else f"{method} (stochastic)"


def _series(frame: pd.DataFrame):
    """(method, mode, rows) in the canonical method order."""
    for method in sorted_methods(frame["method"]):
        for mode, rows in frame[frame["method"] == method].groupby(MODE, sort=False):
            yield method, mode, rows


def x_label(unit: str, x: str) -> str:
    if x == "variance":
        return unit.replace("sigma", "variance (sigma^2)")
    return unit


def plot_curves(points: pd.DataFrame, x: str = "x", title: str = "") -> plt.Figure:
    """Success vs severity, one panel per axis, one line per method with its interval band.

    ``points`` is :func:`m3l_eval.report.analysis.curve_points` for one (protocol, task); ``x`` is
    ``"x"`` (the protocol's severity: sigma for noise) or ``"variance"`` (noise only). Each line is
    the cell estimate (seed mean or pooled, see its ``interval`` column), the band its interval.
    """
    axes_names = list(dict.fromkeys(points["axis"]))
    fig, axs = plt.subplots(1, len(axes_names), figsize=(4.2 * len(axes_names), 3.4), squeeze=False)
    for ax, axis in zip(axs[0], axes_names):
        data = curve_line_data(points[points["axis"] == axis], x)
        for method, mode, rows in _series(data):
            colour = method_colour(method)
            ax.plot(rows[x], rows["estimate"], marker="o", ms=3.5, color=colour, label=series_label(method, mode))
            ax.fill_between(rows[x], rows["low"], rows["high"], color=colour, alpha=0.18, linewidth=0)
        ticks = data.drop_duplicates(x).sort_values(x)
        # Tick labels name the plotted quantity: variances on a variance axis (the levels are sigmas).
        labels = ticks["variance_tick"] if x == "variance" else ticks["tick"]
        if x == "variance" or (labels != ticks[x].map(lambda v: f"{v:g}")).any():
            ax.set_xticks(ticks[x], spaced_tick_labels(ticks[x].to_numpy(float), list(labels)),
                          rotation=30, fontsize=7)
        ax.set_xlabel(x_label(data["unit"].iloc[0], x), fontsize=8)
        ax.set_ylabel("success rate")
        ax.set_ylim(-0.02, 1.02)
        ax.set_title(axis, fontsize=10)
        ax.grid(alpha=0.3)
    bands = sorted(set(points["interval"]))
    axs[0][-1].legend(fontsize=7, loc="lower left")
    fig.suptitle(f"{title}  (bands: {'; '.join(bands)})" if title else f"bands: {'; '.join(bands)}", fontsize=9)
    fig.tight_layout()
    return fig


def spaced_tick_labels(positions, labels, min_gap: float = 0.07) -> list[str]:
    """The labels with those blanked that would print over a neighbour: a label is kept only when it
    lies at least ``min_gap`` of the axis' range from the last one kept. The first and the last
    (clean and the strongest level) are always kept; every tick keeps its grid line and marker."""
    positions = np.asarray(positions, float)
    span = float(positions.max() - positions.min()) if len(positions) else 0.0
    if span <= 0:
        return list(labels)
    gap = min_gap * span
    kept = [0]
    for i in range(1, len(positions)):
        if positions[i] - positions[kept[-1]] >= gap:
            kept.append(i)
    last = len(positions) - 1
    if kept[-1] != last:
        while len(kept) > 1 and positions[last] - positions[kept[-1]] < gap:
            kept.pop()
        kept.append(last)
    return [text if i in kept else "" for i, text in enumerate(labels)]


def curve_line_data(points: pd.DataFrame, x: str = "x") -> pd.DataFrame:
    """The rows one panel of :func:`plot_curves` draws, in drawing order (each side's copy of the
    clean point dropped, sorted by x)."""
    data = points.drop_duplicates(["method", MODE, "cell"])
    return data.sort_values(["method", MODE, x], kind="stable").reset_index(drop=True)


def plot_heatmap(heat: pd.DataFrame, title: str = "") -> plt.Figure:
    """Factor x level heatmap, one panel per method: rows axes, columns the protocol's level order."""
    series = list(_series(heat))
    fig, axs = plt.subplots(1, len(series), figsize=(max(3.5, 1.0 + 1.1 * (heat["column"].max() + 1)) * len(series),
                                                    0.9 + 0.55 * heat["axis"].nunique()), squeeze=False)
    rows_order = ["clean"] + [a for a in dict.fromkeys(heat["axis"]) if a != "clean"]
    ncol = int(heat["column"].max()) + 1
    image = None
    for ax, (method, mode, data) in zip(axs[0], series):
        grid = np.full((len(rows_order), ncol), np.nan)
        for r in data.itertuples():
            grid[rows_order.index(r.axis), int(r.column)] = r.estimate
            ax.text(int(r.column), rows_order.index(r.axis), f"{r.level}\n{r.estimate:.0%}", ha="center",
                    va="center", fontsize=6.5, color="white" if r.estimate < 0.45 else "black")
        image = ax.imshow(np.ma.masked_invalid(grid), vmin=0, vmax=1, cmap="viridis", aspect="auto")
        ax.set_yticks(range(len(rows_order)), rows_order, fontsize=8)
        ax.set_xticks(range(ncol), [f"level {i}" if i else "" for i in range(ncol)], fontsize=6)
        ax.set_title(series_label(method, mode), fontsize=9)
    if image is not None:
        fig.colorbar(image, ax=axs[0].tolist(), fraction=0.03, label="success rate")
    fig.suptitle(title, fontsize=9)
    return fig


def draw_bars(ax, data: pd.DataFrame, conditions: list[str] | None = None) -> None:
    """Grouped bars on ``ax``: one group per condition, one bar per method, interval whiskers."""
    if conditions is None:
        conditions = ["clean"] * bool((data["cell"] == CLEAN).any()) + \
            [c for c in dict.fromkeys(data.loc[data["cell"] != CLEAN, "condition"])]
    series = list(_series(data))
    width = 0.8 / max(1, len(series))
    for i, (method, mode, rows) in enumerate(series):
        rows = rows.drop_duplicates("condition").set_index("condition").reindex(conditions)
        xs = np.arange(len(conditions)) + (i - (len(series) - 1) / 2) * width
        est = rows["estimate"].to_numpy(float)
        err = np.vstack([est - rows["low"].to_numpy(float), rows["high"].to_numpy(float) - est])
        ax.bar(xs, est, width, color=method_colour(method), label=series_label(method, mode),
               yerr=np.nan_to_num(err), capsize=2, error_kw={"elinewidth": 0.8})
    ax.set_xticks(range(len(conditions)), conditions, rotation=25, ha="right", fontsize=7)
    ax.set_ylim(0, 1.05)
    ax.set_ylabel("success rate")
    ax.grid(axis="y", alpha=0.3)


def plot_generalization(gen: pd.DataFrame, title: str = "") -> plt.Figure:
    """Grouped bars: one group per condition (clean first), one bar per method, interval whiskers."""
    n_conditions = gen["condition"].nunique()
    n_series = gen.groupby(["method", MODE]).ngroups
    fig, ax = plt.subplots(figsize=(max(4.5, 0.9 * n_conditions * max(1, n_series) ** 0.5 + 1.5), 3.4))
    draw_bars(ax, gen)
    ax.legend(fontsize=7)
    bands = "; ".join(sorted(set(gen["interval"])))
    ax.set_title(f"{title}  (whiskers: {bands})", fontsize=8)
    fig.tight_layout()
    return fig


def plot_bar_panels(data: pd.DataFrame, rows: list[str], cols: list[str], title: str = "") -> plt.Figure:
    """A grid of :func:`draw_bars` panels: ``data`` has columns panel_row, panel_col plus the bar columns."""
    fig, axs = plt.subplots(len(rows), len(cols), figsize=(4.4 * len(cols), 3.0 * len(rows)), squeeze=False)
    for i, r in enumerate(rows):
        for j, c in enumerate(cols):
            ax = axs[i][j]
            panel = data[(data["panel_row"] == r) & (data["panel_col"] == c)]
            if panel.empty:
                ax.text(0.5, 0.5, "no data", ha="center", va="center", transform=ax.transAxes)
                ax.set_xticks([])
                ax.set_yticks([])
            else:
                draw_bars(ax, panel)
                ax.legend(fontsize=6)
            ax.set_title(f"{c}: {r}", fontsize=9)
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    return fig


def plot_learning_curves(curves: pd.DataFrame, title: str = "", panels: str | None = None) -> plt.Figure:
    """Evaluation success vs env steps: one thin line per training seed, the mean over seeds thick
    (on the steps all seeds share); a single seed gets its evaluation's interval as a band. Dashed:
    the training episodes' success (sampled actions), when the curve CSV has it.

    ``curves``: rows of the checkpoints' curve CSVs with columns task, method, training_seed,
    env_steps, eval_success_rate, eval_ci_low, eval_ci_high, and optionally ``variant`` (the
    hyper-parameters in which a run differs from the method's other runs): runs of one method but
    different variants are drawn as separate groups, never averaged as seeds. ``panels`` names a
    column to split panels by (e.g. "task").
    """
    keys = list(dict.fromkeys(curves[panels])) if panels else [None]
    fig, axs = plt.subplots(1, len(keys), figsize=(4.6 * len(keys), 3.4), squeeze=False)
    for ax, key in zip(axs[0], keys):
        data = curves if key is None else curves[curves[panels] == key]
        data = data.assign(variant=data["variant"].fillna("").astype(str)) if "variant" in data \
            else data.assign(variant="")
        for method in sorted_methods(data["method"]):
            for index, variant in enumerate(sorted(set(data.loc[data["method"] == method, "variant"]))):
                rows = data[(data["method"] == method) & (data["variant"] == variant)]
                _draw_learning_group(ax, rows, method, f"{method} ({variant})" if variant else method,
                                     marker=LEARNING_MARKERS[index % len(LEARNING_MARKERS)] if variant else None)
        ax.set_xlabel("env steps")
        ax.set_ylabel("success rate")
        ax.set_ylim(-0.02, 1.02)
        ax.grid(alpha=0.3)
        if key is not None:
            ax.set_title(str(key), fontsize=10)
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    for ax in axs[0]:
        # Many groups would hide the curves: their legend goes beside the axes, placed after the
        # layout so the axes keep their size (the saved figure's tight bounding box takes it in).
        if len(ax.get_legend_handles_labels()[1]) > 6:
            ax.legend(fontsize=6.5, loc="upper left", bbox_to_anchor=(1.02, 1.0), borderaxespad=0.0)
        else:
            ax.legend(fontsize=7)
    return fig


# Runs of one method with different hyper-parameters share the method's colour; markers tell them apart.
LEARNING_MARKERS = ("o", "s", "^", "D", "v", "P")


def _draw_learning_group(ax, rows: pd.DataFrame, method: str, label: str, marker: str | None) -> None:
    """One method's runs of one configuration: seeds thin and their mean thick, or one seed with its band."""
    colour = method_colour(method)
    style = {"marker": marker, "markersize": 3.5} if marker else {}
    seeds = list(dict.fromkeys(rows["training_seed"]))
    for seed in seeds:
        one = rows[rows["training_seed"] == seed].sort_values("env_steps")
        one = one[pd.to_numeric(one["eval_success_rate"], errors="coerce").notna()]  # rows of evaluations
        if len(seeds) == 1:
            ax.plot(one["env_steps"], one["eval_success_rate"], color=colour, lw=1.8, label=label, **style)
            if one["eval_ci_low"].notna().all():
                ax.fill_between(one["env_steps"], one["eval_ci_low"], one["eval_ci_high"], color=colour,
                                alpha=0.18, linewidth=0)
        else:
            ax.plot(one["env_steps"], one["eval_success_rate"], color=colour, lw=0.7, alpha=0.45)
    if len(seeds) > 1:
        mean = mean_learning_curve(rows)
        ax.plot(mean["env_steps"], mean["eval_success_rate"], color=colour, lw=2.0,
                label=f"{label} (mean of {len(seeds)} seeds)", **style)
    # Between evaluations (few episodes, mean action), the training episodes' success with sampled
    # actions shows how fast each method learns: dashed, mean over seeds.
    train = (rows.assign(train_success_rate=pd.to_numeric(rows["train_success_rate"], errors="coerce"))
             .dropna(subset=["train_success_rate"]) if "train_success_rate" in rows else rows.iloc[:0])
    if not train.empty:
        per_seed = train.pivot_table(index="env_steps", columns="training_seed", values="train_success_rate").dropna()
        sparse = {**style, "markevery": max(1, len(per_seed) // 8)} if marker else {}
        ax.plot(per_seed.index, per_seed.mean(axis=1), color=colour, lw=1.2, ls="--",
                label=f"{label}, training episodes (sampled)", **sparse)


def mean_learning_curve(rows: pd.DataFrame) -> pd.DataFrame:
    """Mean evaluation success over seeds at the env steps every seed evaluated."""
    per_seed = rows.pivot_table(index="env_steps", columns="training_seed", values="eval_success_rate")
    common = per_seed.dropna()
    return pd.DataFrame({"env_steps": common.index.to_numpy(), "eval_success_rate": common.mean(axis=1).to_numpy()})


# ---- observations ---------------------------------------------------------------------------------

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
    quiver = ax.quiver(xs, ys, sx, -sy, normal, cmap="magma", clim=(0, vmax), angles="xy",
                       scale=scale if scale is not None else max(1e-6, float(np.hypot(sx, sy).max())) * w / step,
                       width=0.006)
    ax.set_xlim(-0.5, w - 0.5)
    ax.set_ylim(h - 0.5, -0.5)
    ax.set_xticks([])
    ax.set_yticks([])
    return quiver


def sensors_of(tactile: np.ndarray) -> list[np.ndarray]:
    """(C, H, W) with C = 3 per sensor -> one (3, H, W) array per sensor."""
    c = tactile.shape[0]
    return [tactile[3 * s: 3 * s + 3] for s in range(c // 3)]


def plot_observation_examples(examples: list[dict], title: str = "") -> plt.Figure:
    """Rows: conditions; columns: the image then each tactile sensor (arrows = shear, colour = normal).

    ``examples``: dicts with ``label``, ``image`` (H, W, 3 in [0, 1]) and/or ``tactile`` (C, 32, 32)
    in the units the policy sees, after the condition's perturbation.
    """
    n_sensors = max((len(sensors_of(e["tactile"])) for e in examples if e.get("tactile") is not None), default=0)
    cols = 1 + n_sensors
    fig, axs = plt.subplots(len(examples), cols, figsize=(1.9 * cols, 1.9 * len(examples)), squeeze=False)
    vmax = max([float(np.abs(e["tactile"][2::3]).max()) for e in examples if e.get("tactile") is not None] + [1e-6])
    for row, example in zip(axs, examples):
        if example.get("image") is not None:
            row[0].imshow(np.clip(example["image"], 0, 1))
        row[0].set_xticks([])
        row[0].set_yticks([])
        row[0].set_ylabel(example["label"], fontsize=7)
        if example.get("tactile") is not None:
            for s, sensor in enumerate(sensors_of(example["tactile"])):
                draw_tactile(row[1 + s], sensor, vmax=vmax)
        for ax in row[1 + (len(sensors_of(example["tactile"])) if example.get("tactile") is not None else 0):]:
            ax.axis("off")
    axs[0][0].set_title("image", fontsize=8)
    for s in range(n_sensors):
        axs[0][1 + s].set_title(f"touch {s} (shear, pressure)", fontsize=7)
    # tight_layout leaves no room for a suptitle: keep a fixed strip (in inches) above the column
    # titles, or on a tall grid the figure title prints over them.
    height = fig.get_figheight()
    fig.suptitle(title, fontsize=9, y=1 - 0.08 / height, va="top")
    fig.tight_layout(rect=(0, 0, 1, 1 - 0.3 / height))
    return fig


def observation_example_table(examples: list[dict]) -> pd.DataFrame:
    """The numbers behind an examples figure: per condition, image and per-sensor summary values."""
    rows = []
    for e in examples:
        row = {"label": e["label"], "cell": e.get("cell", "")}
        if e.get("image") is not None:
            row.update(image_mean=float(np.mean(e["image"])), image_std=float(np.std(e["image"])))
        if e.get("tactile") is not None:
            for s, sensor in enumerate(sensors_of(e["tactile"])):
                row[f"touch{s}_normal_max"] = float(sensor[2].max())
                row[f"touch{s}_shear_mean"] = float(np.hypot(sensor[0], sensor[1]).mean())
        rows.append(row)
    return pd.DataFrame(rows)


def plot_reconstructions(panels: list[dict], title: str = "") -> plt.Figure:
    """MAE reconstructions: per modality three rows (original, masked, reconstruction), one column per
    example. ``panels``: dicts with ``modality`` ('image' or 'tactileN'), ``original``, ``masked``,
    ``reconstruction`` lists (one array per example: (H, W, 3) images or (3, H, W) sensors)."""
    n_cols = max(len(p["original"]) for p in panels)
    fig, axs = plt.subplots(3 * len(panels), n_cols, figsize=(1.5 * n_cols, 1.5 * 3 * len(panels)), squeeze=False)
    for p_i, panel in enumerate(panels):
        for r_i, kind in enumerate(("original", "masked", "reconstruction")):
            for c_i in range(n_cols):
                ax = axs[3 * p_i + r_i][c_i]
                ax.set_xticks([])
                ax.set_yticks([])
                if c_i >= len(panel[kind]):
                    ax.axis("off")
                    continue
                value = panel[kind][c_i]
                if panel["modality"] == "image":
                    ax.imshow(np.clip(value, 0, 1))
                else:
                    vmax = max(1e-6, float(np.abs(panel["original"][c_i][2]).max()))
                    draw_tactile(ax, value, vmax=vmax)
                if c_i == 0:
                    ax.set_ylabel(f"{panel['modality']}\n{kind}", fontsize=7)
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    return fig


def level_json(level) -> str:
    return json.dumps(level, sort_keys=True)
