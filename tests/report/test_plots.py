"""Figures draw the right data, where their labels say, readable at the width they are pasted at: read
back the matplotlib artists and compare with the tables."""

import json

import matplotlib

matplotlib.use("Agg")

import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402
import pytest  # noqa: E402
from matplotlib.collections import PolyCollection  # noqa: E402
from matplotlib.image import AxesImage  # noqa: E402
from matplotlib.patches import Rectangle  # noqa: E402

from m3l_eval.report import plots  # noqa: E402
from m3l_eval.report.analysis import analyse  # noqa: E402
from m3l_eval.store import ResultsStore  # noqa: E402
from simstore import fill_store  # noqa: E402

RATES = {
    "m3l": {"{}": 0.95, '{"vision":0.1}': 0.9, '{"vision":0.2}': 0.6, '{"vision":0.4}': 0.2, '{"pegs":"heldout"}': 0.7},
    "e2e": {"{}": 0.9, '{"vision":0.1}': 0.4, '{"vision":0.2}': 0.2, '{"vision":0.4}': 0.05, '{"pegs":"heldout"}': 0.3},
}
# A 'both' axis whose levels do not list the clean one (as protocols/noise.toml's does not): its first
# level must not land in the clean column.
BOTH_TOML = """name = "simboth"
task = "insertion"
episodes = 20

[axes.vision]
factor = "gaussian_noise"
modality = "vision"
levels = [0.0, 0.1, 0.3]

[axes.both]
factor = "gaussian_noise"
modality = "both"
levels = [{ vision = 0.05, tactile = 0.1 }, { vision = 0.1, tactile = 0.25 }, { vision = 0.3, tactile = 1.0 }]
"""
BOTH_CELLS = {
    "{}": ("clean", "0"),
    '{"vision":0.1}': ("vision", "0.1"),
    '{"vision":0.3}': ("vision", "0.3"),
    '{"both":{"tactile":0.1,"vision":0.05}}': ("both", '{"tactile": 0.1, "vision": 0.05}'),
    '{"both":{"tactile":0.25,"vision":0.1}}': ("both", '{"tactile": 0.25, "vision": 0.1}'),
    '{"both":{"tactile":1.0,"vision":0.3}}': ("both", '{"tactile": 1.0, "vision": 0.3}'),
}
BOTH_RATES = dict(zip(BOTH_CELLS, [0.95, 0.8, 0.5, 0.9, 0.7, 0.1]))


@pytest.fixture(scope="module")
def analysis(tmp_path_factory):
    path = tmp_path_factory.mktemp("plots") / "s.sqlite"
    fill_store(path, RATES, seeds_per_method={"m3l": 2, "e2e": 1}, episodes=30, rng=7)
    with ResultsStore(path) as store:
        return analyse(store.episodes(), store.runs())


@pytest.fixture(scope="module")
def both(tmp_path_factory):
    path = tmp_path_factory.mktemp("both") / "s.sqlite"
    fill_store(path, {"m3l": BOTH_RATES, "e2e": {c: r * 0.8 for c, r in BOTH_RATES.items()}}, episodes=20, rng=2,
               protocol="simboth", protocol_text=BOTH_TOML, cells=BOTH_CELLS)
    with ResultsStore(path) as store:
        return analyse(store.episodes(), store.runs())


def _band_range(ax, colour):
    """(x, low, high) of the fill_between band of one colour, from its polygon's vertices."""
    for coll in ax.collections:
        if isinstance(coll, PolyCollection) and np.allclose(coll.get_facecolor()[0][:3], colour):
            v = coll.get_paths()[0].vertices
            xs = np.unique(v[:, 0])
            lows = [v[v[:, 0] == x, 1].min() for x in xs]
            highs = [v[v[:, 0] == x, 1].max() for x in xs]
            return xs, np.array(lows), np.array(highs)
    raise AssertionError("no band of that colour")


def _texts(fig):
    return [t for t in fig.findobj(matplotlib.text.Text) if t.get_visible() and t.get_text().strip()]


def _readable(fig, max_width=plots.PAGE_WIDTH):
    """Laid out to be pasted: at most page width, no text under MIN_FONT_PT, one legend."""
    assert fig.get_figwidth() <= max_width + 1e-9
    assert min(t.get_fontsize() for t in _texts(fig)) >= plots.MIN_FONT_PT
    assert len(fig.legends) + sum(ax.get_legend() is not None for ax in fig.axes) <= 1


def _overlapping_tick_labels(fig):
    fig.draw_without_rendering()
    renderer = fig.canvas.get_renderer()
    clashes = []
    for ax in fig.axes:
        boxes = [(t.get_text(), t.get_window_extent(renderer)) for t in plots.visible_tick_labels(ax)]
        clashes += [(a, b) for (a, box_a), (b, box_b) in zip(boxes, boxes[1:]) if box_a.x1 > box_b.x0]
    return clashes


@pytest.mark.parametrize("x", ["x", "variance"])
def test_curve_lines_and_bands_are_the_cell_estimates_and_intervals(analysis, x):
    fig = plots.plot_curves(analysis.points, x=x)
    ax = fig.axes[0]
    lines = {line.get_label(): line for line in ax.get_lines()}
    assert set(lines) == {"m3l", "e2e"}
    # m3l has 2 seeds, e2e one: one kind for both, the pooled episodes' Wilson interval.
    assert set(analysis.points["interval_kind"]) == {"pooled"}
    for method, line in lines.items():
        pts = analysis.points[analysis.points["method"] == method].sort_values("x")
        cells = analysis.cells[analysis.cells["method"] == method].set_index("cell")
        assert np.allclose(line.get_xdata(), pts[x])
        assert np.allclose(line.get_ydata(), cells.loc[pts["cell"], "rate"])
        bx, lo, hi = _band_range(ax, plots.method_colour(method))
        assert np.allclose(bx, np.sort(pts[x].unique()))
        assert np.allclose(lo, cells.loc[pts["cell"], "wilson_low"])
        assert np.allclose(hi, cells.loc[pts["cell"], "wilson_high"])
        assert not line.get_clip_on()  # a line at 100 % is drawn over the axes' edge, not under it
    legend = [t.get_text() for t in fig.legends[0].get_texts()]
    assert "band: 95% Wilson, episodes pooled" in legend
    assert ("variance σ²" in ax.get_xlabel()) == (x == "variance") and "σ" in ax.get_xlabel()
    assert not ax.spines["top"].get_visible() and ax.get_ylim()[1] >= 1.0
    ticks = [(float(t.get_position()[0]), t.get_text()) for t in ax.get_xticklabels()]
    levels = np.sort(analysis.points[x].unique())
    assert np.allclose([p for p, _ in ticks], levels)  # every level has its tick
    if x == "variance":  # the tick labels are the variances at their positions, not the levels' sigmas
        assert all(abs(float(text) - pos) < 1e-3 * max(pos, 1e-3) for pos, text in ticks)
        # On the square-root scale the levels lie as far apart as their sigmas: none crowds at 0.
        positions = ax.transData.transform(np.c_[levels, np.zeros_like(levels)])[:, 0]
        assert np.allclose(np.diff(positions) / np.ptp(positions), np.diff(np.sqrt(levels)) / np.ptp(np.sqrt(levels)))
    assert not _overlapping_tick_labels(fig)
    _readable(fig, plots.COLUMN_WIDTH)
    plots.plt.close(fig)


def test_noise_axes_keep_their_tick_labels_apart_at_page_width(both):
    fig = plots.plot_curves(both.points, x="variance")
    assert [ax.get_title() for ax in fig.axes] == ["vision", "both"]
    assert not _overlapping_tick_labels(fig)
    assert plots.visible_tick_labels(fig.axes[1])[-1].get_text() == "0.09/1"  # the strongest level keeps its label
    _readable(fig)
    plots.plt.close(fig)


def test_heatmap_cells_sit_under_their_own_labels(both):
    heat = both.heatmap
    fig = plots.plot_heatmap(heat)
    panels = [ax for ax in fig.axes if any(isinstance(a, AxesImage) for a in ax.get_children())]
    assert [ax.get_title(loc="left") for ax in panels] == ["noise σ, vision", "noise σ, vision / tactile"]
    expected = {"vision": ["clean", "0.1", "0.3"], "both": ["clean", "0.05/0.1", "0.1/0.25", "0.3/1"]}
    cells = both.cells.set_index(["method", "cell"])
    for ax, axis in zip(panels, ["vision", "both"]):
        grid = next(a for a in ax.get_children() if isinstance(a, AxesImage)).get_array()
        columns = [t.get_text() for t in ax.get_xticklabels()]
        rows = [t.get_text() for t in ax.get_yticklabels()]
        assert columns == expected[axis] and rows == ["m3l", "e2e"]
        numbers = {(round(t.get_position()[1]), round(t.get_position()[0])): t.get_text() for t in ax.texts}
        for method in rows:
            for tick in columns:
                level = None if tick == "clean" else (float(tick) if axis == "vision" else
                                                      dict(zip(("vision", "tactile"), map(float, tick.split("/")))))
                key = "{}" if level is None else json.dumps({axis: level}, sort_keys=True, separators=(",", ":"))
                value = cells.loc[(method, key), "estimate"]
                r, c = rows.index(method), columns.index(tick)
                assert grid[r, c] == pytest.approx(value), (axis, method, tick)
                assert numbers[(r, c)] == f"{value:.0%}"
        assert int(np.ma.count(grid)) == len(rows) * len(columns)  # no empty column, none shifted
    assert len([ax for ax in fig.axes if ax not in panels]) == 1  # one colourbar for the figure
    _readable(fig)
    plots.plt.close(fig)


def test_generalization_bars_are_the_estimates(analysis):
    gen = analysis.generalization
    fig = plots.plot_generalization(gen)
    ax = fig.axes[0]
    bars = [p for p in ax.patches if isinstance(p, Rectangle)]
    heights = sorted(round(b.get_height(), 9) for b in bars)
    assert heights == sorted(round(v, 9) for v in gen["estimate"])
    assert [t.get_text() for t in ax.get_xticklabels()] == ["clean", "heldout"] and ax.get_xlabel() == "pegs"
    # A dot per training seed where a cell has two (m3l), none where it has one (e2e).
    dots = [line for line in ax.get_lines() if line.get_marker() == "o"]
    assert sorted(len(d.get_ydata()) for d in dots) == [2, 2]
    _readable(fig, plots.COLUMN_WIDTH)
    plots.plt.close(fig)


def _learning_rows():
    rows = []
    for seed, offset in ((0, 0.0), (1, 0.1)):
        for step, rate in zip([0, 100, 200], [0.1, 0.5, 0.8]):
            rows.append({"task": "insertion", "method": "m3l", "training_seed": seed, "env_steps": step,
                         "eval_success_rate": rate + offset, "eval_ci_low": rate - 0.1, "eval_ci_high": rate + 0.1})
    rows.append({"task": "insertion", "method": "e2e", "training_seed": 0, "env_steps": 0, "eval_success_rate": 0.2,
                 "eval_ci_low": 0.1, "eval_ci_high": 0.3})
    rows.append({"task": "insertion", "method": "e2e", "training_seed": 0, "env_steps": 200, "eval_success_rate": 0.4,
                 "eval_ci_low": 0.3, "eval_ci_high": 0.5})
    # A row per update between evaluations: training success only (as `m3l-eval train` writes them).
    rows.append({"task": "insertion", "method": "e2e", "training_seed": 0, "env_steps": 100,
                 "eval_success_rate": np.nan, "eval_ci_low": np.nan, "eval_ci_high": np.nan})
    for row, train in zip(rows[-3:], [0.05, 0.6, 0.25]):
        row["train_success_rate"] = train
    return pd.DataFrame(rows)


def test_learning_curve_lines_are_the_csv_values():
    curves = _learning_rows()
    fig = plots.plot_learning_curves(curves)
    lines = {line.get_label(): line for line in fig.axes[0].get_lines() if not line.get_label().startswith("_")}
    assert np.allclose(lines["m3l (mean of 2 seeds)"].get_ydata(), [0.15, 0.55, 0.85])
    assert np.allclose(lines["e2e"].get_ydata(), [0.2, 0.4]) and np.allclose(lines["e2e"].get_xdata(), [0, 200])
    training = lines["e2e, training episodes (sampled)"]
    assert np.allclose(training.get_xdata(), [0, 100, 200]) and np.allclose(training.get_ydata(), [0.05, 0.25, 0.6])
    assert "m3l, training episodes (sampled)" not in lines  # no training column for m3l: no dashed line
    # m3l draws its two seeds as lines: no method gets a band, not even one-seed e2e (one kind per figure).
    assert plots.learning_band_kind(curves) == "none"
    assert not [c for c in fig.axes[0].collections if isinstance(c, PolyCollection)]
    _readable(fig, plots.COLUMN_WIDTH)
    plots.plt.close(fig)
    one_seed = curves[curves["training_seed"] == 0]
    assert plots.learning_band_kind(one_seed) == plots.LEARNING_BAND
    fig = plots.plot_learning_curves(one_seed)
    _, lo, hi = _band_range(fig.axes[0], plots.method_colour("e2e"))
    assert np.allclose(lo, [0.1, 0.3]) and np.allclose(hi, [0.3, 0.5])
    plots.plt.close(fig)


def test_seeds_on_shifted_evaluation_schedules_are_averaged_at_every_step_not_only_shared_ones():
    # A resumed run can evaluate on other steps than its sibling; the mean must not skip from the last
    # shared step to the end (it did: a straight line over half the run).
    rows = [{"task": "insertion", "method": "m3l", "training_seed": seed, "env_steps": step, "eval_success_rate": rate,
             "eval_ci_low": np.nan, "eval_ci_high": np.nan}
            for seed, points in ((0, [(0, 0.0), (100, 0.4), (200, 0.8), (300, 0.6)]),
                                 (1, [(0, 0.2), (150, 0.5), (250, 0.9)]))
            for step, rate in points]
    rows.append({"task": "insertion", "method": "m3l", "training_seed": 1, "env_steps": 200,
                 "eval_success_rate": np.nan, "eval_ci_low": np.nan, "eval_ci_high": np.nan})  # a training row
    mean = plots.mean_learning_curve(pd.DataFrame(rows))
    # Every step either seed evaluated, up to the last step both reach (250); each seed interpolated.
    assert mean["env_steps"].tolist() == [0, 100, 150, 200, 250]
    seed0 = np.interp([0, 100, 150, 200, 250], [0, 100, 200, 300], [0.0, 0.4, 0.8, 0.6])
    seed1 = np.interp([0, 100, 150, 200, 250], [0, 150, 250], [0.2, 0.5, 0.9])
    assert np.allclose(mean["eval_success_rate"], (seed0 + seed1) / 2)
    assert np.isclose(mean["eval_success_rate"].iloc[2], (0.6 + 0.5) / 2)


def test_runs_of_one_method_with_different_hyperparameters_are_not_averaged_as_seeds():
    rows = [{"task": "insertion", "method": "m3l", "training_seed": seed, "variant": variant, "env_steps": step,
             "eval_success_rate": rate, "eval_ci_low": np.nan, "eval_ci_high": np.nan}
            for seed, variant, rates in ((0, "lr=0.001", [0.0, 0.6]), (1, "lr=0.001", [0.2, 0.8]),
                                         (2, "lr=0.0003", [0.0, 0.1]))
            for step, rate in zip([0, 100], rates)]
    fig = plots.plot_learning_curves(pd.DataFrame(rows))
    labels = {line.get_label(): line for line in fig.axes[0].get_lines() if not line.get_label().startswith("_")}
    assert set(labels) == {"m3l (lr=0.001) (mean of 2 seeds)", "m3l (lr=0.0003)"}
    assert np.allclose(labels["m3l (lr=0.001) (mean of 2 seeds)"].get_ydata(), [0.1, 0.7])  # not (0.6+0.8+0.1)/3
    assert np.allclose(labels["m3l (lr=0.0003)"].get_ydata(), [0.0, 0.1])
    plots.plt.close(fig)


def test_tactile_arrows_are_shear_and_their_colour_is_pressure():
    rng = np.random.default_rng(0)
    sensor = rng.normal(size=(3, 32, 32))
    sensor[2] = np.abs(sensor[2])
    fig, ax = plots.plt.subplots()
    quiver = plots.draw_tactile(ax, sensor, step=2)
    assert np.allclose(quiver.U, sensor[0, ::2, ::2].ravel())
    assert np.allclose(quiver.V, -sensor[1, ::2, ::2].ravel())  # image rows grow downwards
    assert np.allclose(quiver.get_array(), sensor[2, ::2, ::2].ravel())
    plots.plt.close(fig)


def _examples(groups, rng):
    """Examples as observation_examples gives them: clean, then each group's levels."""
    out = [{"label": "clean", "cell": "{}", "group": "clean", "tick": "clean", "acts_on": [],
            "image": rng.uniform(size=(8, 8, 3)), "tactile": rng.normal(size=(6, 32, 32))}]
    for group, (n, acts) in groups.items():
        out += [{"label": f"{group}={i}", "cell": json.dumps({group: i}), "group": group, "group_title": group,
                 "tick": str(i), "acts_on": acts, "image": rng.uniform(size=(8, 8, 3)),
                 "tactile": rng.normal(size=(6, 32, 32))} for i in range(1, n + 1)]
    return out


def test_example_grids_have_a_row_per_observation_an_axis_perturbs_and_at_most_six_rows():
    rng = np.random.default_rng(0)
    # The noise protocol: 5 levels each of vision (the image), tactile (two pads) and both (all three).
    examples = _examples({"vision": (5, ["image"]), "tactile": (5, ["tactile"]), "both": (5, ["image", "tactile"]),
                          "pegs": (9, [])}, rng)
    rows = plots.example_rows(examples)
    assert [(r["group"], r["modality"], r["sensor"]) for r in rows[:6]] == [
        ("vision", "image", None), ("tactile", "tactile", 0), ("tactile", "tactile", 1), ("both", "image", None),
        ("both", "tactile", 0), ("both", "tactile", 1)]
    assert all(r["panels"][0]["cell"] == "{}" and len(r["panels"]) <= plots.MAX_EXAMPLE_COLUMNS for r in rows)
    pegs = [r for r in rows if r["group"] == "pegs"]  # 9 levels on the physics: every observation, two rows each
    assert len(pegs) == 6 and sum(len(r["panels"]) - 1 for r in pegs if r["sensor"] is None) == 9
    figures = plots.split_example_rows(rows)
    assert [len(f) for f in figures] == [6, 6]  # a group's rows stay in one figure
    assert [list(dict.fromkeys(r["group"] for r in f)) for f in figures] == [["vision", "tactile", "both"], ["pegs"]]
    fig = plots.plot_observation_examples(figures[0])
    bars = [ax for ax in fig.axes if ax.get_label() == "<colorbar>"]
    assert len(bars) == 1 and "pressure" in bars[0].get_ylabel()  # colour carries a value: it has its scale
    pictures = [ax for ax in fig.axes if (ax.images or ax.collections) and ax not in bars]
    assert len(pictures) == 6 * 6 and fig.get_figwidth() <= plots.PAGE_WIDTH
    _readable(fig)
    plots.plt.close(fig)


def test_a_config_saved_before_an_option_existed_counts_as_its_default():
    """A run saved before `readout` existed ran with the mean readout: it is the same variant as a new
    run with readout=mean, and only a flatten run stands apart."""
    from m3l_eval.report.learning import hyperparameters, variants
    from m3l_eval.train.presets import PRESETS

    new = PRESETS["cpu"].to_dict()
    old = {k: v for k, v in new.items() if k != "readout"}
    flat = {**new, "readout": "flatten"}
    frame = pd.DataFrame({"task": "insertion", "method": "m3l", "source": ["old", "new", "flat"]})
    labels = variants(frame, {"old": hyperparameters(old), "new": hyperparameters(new), "flat": hyperparameters(flat)})
    assert list(labels) == ["readout=mean", "readout=mean", "readout=flatten"]
    frame2 = frame[frame["source"] != "flat"]
    assert list(variants(frame2, {"old": hyperparameters(old), "new": hyperparameters(new)})) == ["", ""]
