"""Analysis tables against independent computations (scipy, closed forms, hand counts) on
simulated stores whose true rates are known."""

import json

import numpy as np
import pandas as pd
import pytest
from scipy import stats

from m3l_eval.report.analysis import (BAND_MIN_SEEDS, analyse, axes_from_protocol_text, cell_table,
                                      curve_summary_table, method_table, paired_table, protocol_axes)
from m3l_eval.stats import wilson_interval
from m3l_eval.store import ResultsStore
from simstore import NOISE_CELLS, fill_store

RATES = {
    "m3l": {"{}": 0.9, '{"vision":0.1}': 0.85, '{"vision":0.2}': 0.7, '{"vision":0.4}': 0.3, '{"pegs":"heldout"}': 0.6},
    "e2e": {"{}": 0.8, '{"vision":0.1}': 0.5, '{"vision":0.2}': 0.3, '{"vision":0.4}': 0.1, '{"pegs":"heldout"}': 0.4},
}


@pytest.fixture(scope="module")
def store_frames(tmp_path_factory):
    path = tmp_path_factory.mktemp("analysis") / "s.sqlite"
    truth = fill_store(path, RATES, seeds_per_method={"m3l": 4, "e2e": 3}, episodes=30, rng=3, seed_sd=0.08)
    with ResultsStore(path) as store:
        return store.episodes(), store.runs(), truth


def _holm(p):
    p = np.asarray(p, float)
    order = np.argsort(p)
    m = len(p)
    adj = np.empty(m)
    running = 0.0
    for rank, i in enumerate(order):
        running = max(running, min(1.0, (m - rank) * p[i]))
        adj[i] = running
    return adj


def _bh(p):
    p = np.asarray(p, float)
    m = len(p)
    order = np.argsort(p)
    adj = np.empty(m)
    running = 1.0
    for rank in range(m - 1, -1, -1):
        i = order[rank]
        running = min(running, p[i] * m / (rank + 1))
        adj[i] = min(1.0, running)
    return adj


def test_cell_table_matches_scipy_intervals_and_per_seed_numbers(store_frames):
    episodes, _, _ = store_frames
    cells = cell_table(episodes, band_min_seeds=2)
    assert len(cells) == 2 * len(NOISE_CELLS)
    for row in cells.itertuples():
        group = episodes[(episodes["method"] == row.method) & (episodes["cell"] == row.cell)]
        k, n = int(group["success"].sum()), len(group)
        assert (row.successes, row.episodes) == (k, n)
        wilson = stats.binomtest(k, n).proportion_ci(0.95, method="wilson")
        exact = stats.binomtest(k, n).proportion_ci(0.95, method="exact")
        assert row.wilson_low == pytest.approx(wilson.low, abs=1e-9)
        assert row.wilson_high == pytest.approx(wilson.high, abs=1e-9)
        assert row.cp_low == pytest.approx(exact.low, abs=1e-9)
        assert row.cp_high == pytest.approx(exact.high, abs=1e-9)
        jl = 0.0 if k == 0 else stats.beta.ppf(0.025, k + 0.5, n - k + 0.5)
        jh = 1.0 if k == n else stats.beta.ppf(0.975, k + 0.5, n - k + 0.5)
        assert (row.jeffreys_low, row.jeffreys_high) == pytest.approx((jl, jh), abs=1e-9)
        per_seed = group.groupby("policy_digest")["success"].mean()
        assert row.seeds == len(per_seed) == (4 if row.method == "m3l" else 3)
        assert row.seed_mean == pytest.approx(per_seed.mean())
        assert row.seed_std == pytest.approx(per_seed.std(ddof=1))
        # seed_rates and training_seeds line up: each listed rate is that training seed's own.
        own = group.groupby("training_seed")["success"].mean()
        listed = dict(zip(map(int, row.training_seeds.split(",")), json.loads(row.seed_rates)))
        assert list(listed) == sorted(listed) and listed == pytest.approx(own.to_dict())
        # The seed interval: Student t on the per-seed rates (scipy), clipped to [0, 1], or the pooled
        # Wilson interval when every seed has the same rate.
        if per_seed.nunique() > 1:
            t = stats.t.interval(0.95, len(per_seed) - 1, loc=per_seed.mean(), scale=stats.sem(per_seed))
            assert (row.seed_low, row.seed_high) == pytest.approx((max(0, t[0]), min(1, t[1])), abs=1e-12)
            assert row.seed_interval == "seed mean, Student t"
        else:
            assert (row.seed_low, row.seed_high) == pytest.approx((wilson.low, wilson.high), abs=1e-9)
        # With band_min_seeds=2 the plotted estimate is the seed mean with its interval.
        assert row.estimate == pytest.approx(row.seed_mean)
        assert row.seed_low <= row.seed_mean <= row.seed_high
        assert (row.low, row.high, row.interval) == (row.seed_low, row.seed_high, row.seed_interval)
    assert "seed mean, Student t" in set(cells["interval"])


def test_seed_rates_follow_the_training_seeds_not_the_digests(store_frames):
    episodes, _, _ = store_frames
    # Seeds numbered against the digests' order (s0's checkpoint now trains with seed 13, s3's with 10).
    renumbered = episodes.assign(training_seed=13 - episodes["training_seed"])
    for row in cell_table(renumbered).itertuples():
        group = renumbered[(renumbered["method"] == row.method) & (renumbered["cell"] == row.cell)]
        own = group.groupby("training_seed")["success"].mean()
        seeds = list(map(int, row.training_seeds.split(",")))
        assert seeds == sorted(own.index) and json.loads(row.seed_rates) == pytest.approx(own.tolist())


def test_cells_whose_seeds_all_agree_show_the_pooled_wilson_interval(tmp_path):
    # Every seed succeeds on every clean episode: a t interval would have zero width.
    path = tmp_path / "sure.sqlite"
    fill_store(path, {"m3l": {**RATES["m3l"], "{}": 1.0}}, seeds_per_method={"m3l": 3}, episodes=20, rng=4)
    with ResultsStore(path) as store:
        cells = cell_table(store.episodes())
    clean = cells[cells["cell"] == "{}"].iloc[0]
    ref = wilson_interval(60, 60)
    assert (clean.seed_mean, clean.seed_low, clean.seed_high) == (1.0, ref.low, ref.high)
    assert (clean.low, clean.high) == (ref.low, ref.high) and "Wilson" in clean.interval
    assert clean.interval == clean.seed_interval and clean.seed_interval.startswith("seed mean")
    # The report's table marks it.
    from m3l_eval.report.build import cells_display

    shown = cells_display(cells, 0.95)["seed mean 95% (t over seeds)"]
    assert [text.endswith("(Wilson)") for text in shown] == ["Wilson" in how for how in cells["seed_interval"]]
    assert shown[cells["cell"] == "{}"].iloc[0].endswith("(Wilson)")


def test_figures_use_the_seed_interval_from_band_min_seeds(store_frames):
    episodes, _, _ = store_frames
    assert BAND_MIN_SEEDS == 2
    cells = cell_table(episodes)  # 4 and 3 seeds: the default plots the seed mean with its t interval
    assert np.allclose(cells["estimate"], cells["seed_mean"]) and np.allclose(cells["low"], cells["seed_low"])
    assert set(cells["interval"]) == {"seed mean, Student t"} and set(cells["interval_kind"]) == {"seed"}
    cells = cell_table(episodes, band_min_seeds=4)
    e2e = cells[cells["method"] == "e2e"]
    assert set(e2e["interval"]) == {"pooled episodes, Wilson"} and np.allclose(e2e["high"], e2e["wilson_high"])
    assert e2e["seed_low"].notna().all()  # the table still shows the seed interval beside it


def test_one_protocol_and_task_gets_one_interval_kind_for_every_method(store_frames):
    """m3l has 4 seeds, e2e 3: from 4 seeds on, e2e cannot have the seed interval, so neither has."""
    episodes, runs, _ = store_frames
    for min_seeds, kind in ((2, "seed"), (4, "pooled")):
        a = analyse(episodes, runs, band_min_seeds=min_seeds)
        for frame in (a.cells, a.points, a.heatmap, a.generalization):
            assert set(frame["interval_kind"]) == {kind}, (min_seeds, frame.columns)
        if kind == "pooled":
            assert np.allclose(a.cells["estimate"], a.cells["rate"]) and np.allclose(a.cells["low"], a.cells["wilson_low"])
        assert set(a.curves["interval_kind"]) == {kind}


def test_curve_summary_names_every_interval_on_the_curve(store_frames):
    episodes, runs, _ = store_frames
    points = analyse(episodes, runs).points
    curve = points[points["method"] == "e2e"].copy()
    # One cell with fewer seeds than the others plots its pooled rate with Wilson: the curve mixes two.
    curve.loc[curve["is_clean"], "interval"] = "pooled episodes, Wilson"
    row = curve_summary_table(curve).iloc[0]
    assert row.interval == "pooled episodes, Wilson; seed mean, Student t"


def test_one_seed_cells_use_the_pooled_rate_and_wilson(tmp_path):
    path = tmp_path / "one.sqlite"
    fill_store(path, {"m3l": RATES["m3l"]}, episodes=25, rng=1)
    with ResultsStore(path) as store:
        cells = cell_table(store.episodes())
    assert (cells["seeds"] == 1).all()
    assert cells["seed_low"].isna().all() and cells["seed_std"].isna().all() and (cells["seed_interval"] == "").all()
    assert np.allclose(cells["estimate"], cells["rate"])
    assert np.allclose(cells["low"], cells["wilson_low"]) and np.allclose(cells["high"], cells["wilson_high"])


def test_paired_table_counts_pairs_and_matches_exact_mcnemar_and_adjustments(store_frames):
    episodes, _, _ = store_frames
    paired = paired_table(episodes)
    assert len(paired) == 2 * (len(NOISE_CELLS) - 1)
    for method, family in paired.groupby("method"):
        for row in family.itertuples():
            clean = episodes[(episodes["method"] == method) & (episodes["cell"] == "{}")]
            pert = episodes[(episodes["method"] == method) & (episodes["cell"] == row.cell)]
            joined = clean.merge(pert, on=["policy_digest", "episode_seed"], suffixes=("_c", "_p"))
            b = int((joined["success_c"] & ~joined["success_p"]).sum())
            c = int((~joined["success_c"] & joined["success_p"]).sum())
            assert (row.pairs, row.only_clean, row.only_perturbed) == (len(joined), b, c)
            assert row.drop == pytest.approx((b - c) / len(joined))
            expected = 1.0 if b + c == 0 else stats.binomtest(b, b + c, 0.5).pvalue
            assert row.mcnemar_p == pytest.approx(expected, rel=1e-9)
            assert row.drop_low <= row.drop <= row.drop_high
        assert np.allclose(family["mcnemar_p_holm"], _holm(family["mcnemar_p"]))
        assert np.allclose(family["mcnemar_p_bh"], _bh(family["mcnemar_p"]))
        assert (family["mcnemar_p_family_size"] == len(NOISE_CELLS) - 1).all()
        assert (family["sig_mcnemar_p_holm"] == (family["mcnemar_p_holm"] <= 0.05)).all()


def test_pairs_are_matched_on_policy_and_episode_seed(store_frames):
    episodes, _, _ = store_frames
    # Drop half the perturbed episodes of one cell: only the remaining seeds are paired.
    cell = '{"vision":0.2}'
    keep = ~((episodes["cell"] == cell) & (episodes["episode_seed"] % 2 == 1))
    paired = paired_table(episodes[keep])
    row = paired[(paired["method"] == "m3l") & (paired["cell"] == cell)].iloc[0]
    assert row.pairs == 4 * 15


def test_method_table_matches_scipy_tests(store_frames):
    episodes, _, _ = store_frames
    table = method_table(episodes)
    assert len(table) == len(NOISE_CELLS) and set(zip(table["method_a"], table["method_b"])) == {("m3l", "e2e")}
    for row in table.itertuples():
        a = episodes[(episodes["method"] == "m3l") & (episodes["cell"] == row.cell)]
        b = episodes[(episodes["method"] == "e2e") & (episodes["cell"] == row.cell)]
        ka, kb = int(a["success"].sum()), int(b["success"].sum())
        fisher = stats.fisher_exact([[ka, len(a) - ka], [kb, len(b) - kb]])
        assert row.fisher_p == pytest.approx(min(1.0, fisher.pvalue), rel=1e-9)
        ra = a.groupby("policy_digest")["success"].mean().to_numpy()
        rb = b.groupby("policy_digest")["success"].mean().to_numpy()
        welch = stats.ttest_ind(ra, rb, equal_var=False)
        assert row.welch_p == pytest.approx(welch.pvalue, rel=1e-9)
        assert row.seeds_a == 4 and row.seeds_b == 3
        # Newcombe's hybrid score interval from scipy's Wilson bounds.
        wa = stats.binomtest(ka, len(a)).proportion_ci(0.95, method="wilson")
        wb = stats.binomtest(kb, len(b)).proportion_ci(0.95, method="wilson")
        pa, pb = ka / len(a), kb / len(b)
        assert row.diff_low == pytest.approx(max(-1, pa - pb - np.hypot(pa - wa.low, wb.high - pb)), abs=1e-9)
        assert row.diff_high == pytest.approx(min(1, pa - pb + np.hypot(wa.high - pa, pb - wb.low)), abs=1e-9)
        if len(set(ra) | set(rb)) == len(ra) + len(rb):  # no ties: scipy's exact test is the same test
            mwu = stats.mannwhitneyu(ra, rb, method="exact")
            assert row.mannwhitney_p == pytest.approx(mwu.pvalue, rel=1e-9)
    assert np.allclose(table["fisher_p_holm"], _holm(table["fisher_p"]))


def test_welch_needs_two_seeds_per_method_and_stays_out_of_the_adjustment(tmp_path):
    path = tmp_path / "w.sqlite"
    fill_store(path, RATES, seeds_per_method={"m3l": 3, "e2e": 1}, episodes=20, rng=2)
    with ResultsStore(path) as store:
        table = method_table(store.episodes())
    assert table["welch_p"].isna().all() and table["welch_p_holm"].isna().all()
    assert not table["sig_welch_p_holm"].any()
    assert table["fisher_p_holm"].notna().all()


def test_curve_summaries_match_a_hand_computation(store_frames):
    episodes, runs, _ = store_frames
    a = analyse(episodes, runs, break_threshold=0.5)
    points = a.points[(a.points["method"] == "e2e")]
    assert list(points["x"]) == [0.0, 0.1, 0.2, 0.4]
    assert points["is_clean"].tolist() == [True, False, False, False]
    assert np.allclose(points["variance"], points["x"] ** 2)
    cells = a.cells.set_index(["method", "cell"])
    for p in points.itertuples():
        assert p.estimate == cells.loc[("e2e", p.cell), "estimate"]
        assert p.high == cells.loc[("e2e", p.cell), "high"]
    row = a.curves[a.curves["method"] == "e2e"].iloc[0]
    x, r, hi = points["x"].to_numpy(), points["estimate"].to_numpy(), points["high"].to_numpy()
    auc = sum((x[i + 1] - x[i]) * (r[i] + r[i + 1]) / 2 for i in range(3)) / 0.4
    assert row.normalized_auc == pytest.approx(auc)
    assert row.auc_relative_to_clean == pytest.approx(auc / r[0])
    below = [xi for xi, h in zip(x, hi) if h < 0.5]
    assert (row.breaking_severity == below[0]) if below else np.isnan(row.breaking_severity)
    assert row.worst_x == x[np.argmin(r)] and row.worst_rate == r.min()
    assert row.clean_rate == r[0]
    # The categorical axis is not a curve; it feeds the generalization bars with the clean cell.
    assert set(a.generalization["cell"]) == {"{}", '{"pegs":"heldout"}'}


def test_estimates_recover_the_simulated_truth(tmp_path):
    path = tmp_path / "big.sqlite"
    truth = fill_store(path, RATES, seeds_per_method={"m3l": 2, "e2e": 2}, episodes=400, rng=11)
    with ResultsStore(path) as store:
        cells = cell_table(store.episodes())
    for row in cells.itertuples():
        true = np.mean([truth[(row.method, s, row.cell)] for s in range(2)])
        se = np.sqrt(true * (1 - true) / row.episodes)
        assert abs(row.rate - true) < 4 * se + 1e-9, (row.method, row.cell)


AZIMUTH_TOML = """name = "cam"
task = "hand_egg"
episodes = 20

[axes.azimuth]
factor = "camera_pose"
axis = "azimuth"
levels = [0.0, -20.0, -10.0, 10.0, 20.0]
"""


def test_two_sided_axes_make_one_curve_per_side_from_clean(tmp_path):
    cells = {"{}": ("clean", "0"), '{"azimuth":-20.0}': ("azimuth", "-20.0"), '{"azimuth":-10.0}': ("azimuth", "-10.0"),
             '{"azimuth":10.0}': ("azimuth", "10.0"), '{"azimuth":20.0}': ("azimuth", "20.0")}
    rates = {"m3l": {"{}": 0.9, '{"azimuth":-20.0}': 0.2, '{"azimuth":-10.0}': 0.6, '{"azimuth":10.0}': 0.8,
                     '{"azimuth":20.0}': 0.7}}
    path = tmp_path / "cam.sqlite"
    fill_store(path, rates, episodes=20, protocol_text=AZIMUTH_TOML, protocol="cam", task="hand_egg", cells=cells)
    with ResultsStore(path) as store:
        a = analyse(store.episodes(), store.runs())
    assert set(a.curves["side"]) == {"-", "+"}
    minus = a.points[a.points["side"] == "-"].sort_values("distance")
    assert list(minus["x"]) == [0.0, -10.0, -20.0] and list(minus["distance"]) == [0.0, 10.0, 20.0]
    plus = a.curves[a.curves["side"] == "+"].iloc[0]
    assert plus.worst_x == 20.0


def test_protocol_axes_come_from_the_stored_protocol_text(store_frames):
    _, runs, _ = store_frames
    axes = protocol_axes(runs)["simnoise"]
    assert axes["vision"].numeric and axes["vision"].default == 0.0 and axes["vision"].factor == "gaussian_noise"
    assert not axes["pegs"].numeric and axes["pegs"].default == "train"
    both = axes_from_protocol_text('[axes.both]\nfactor = "gaussian_noise"\nmodality = "both"\n'
                                   'levels = [{ vision = 0.05, tactile = 0.1 }]\n')["both"]
    assert both.severity({"vision": 0.05, "tactile": 0.1}) == 0.05


def test_modes_are_never_pooled(store_frames):
    episodes, _, _ = store_frames
    stochastic = episodes[episodes["method"] == "m3l"].assign(deterministic=False, success=False)
    cells = cell_table(pd.concat([episodes, stochastic]))
    clean = cells[(cells["method"] == "m3l") & (cells["cell"] == "{}")]
    assert len(clean) == 2 and set(clean["deterministic"]) == {True, False}
    assert clean.set_index("deterministic").loc[False, "rate"] == 0.0
    assert json.loads(clean.iloc[0]["cell"]) == {}


def test_tables_follow_the_protocols_cell_order_not_the_stores(tmp_path):
    shuffled = {k: NOISE_CELLS[k] for k in ['{"pegs":"heldout"}', '{"vision":0.4}', "{}", '{"vision":0.1}',
                                            '{"vision":0.2}']}
    fill_store(tmp_path / "s.sqlite", RATES, episodes=5, cells=shuffled)
    with ResultsStore(tmp_path / "s.sqlite") as store:
        a = analyse(store.episodes(), store.runs())
    expected = ["{}", '{"vision":0.1}', '{"vision":0.2}', '{"vision":0.4}', '{"pegs":"heldout"}']
    assert list(a.cells.loc[a.cells["method"] == "m3l", "cell"]) == expected
    assert list(a.cells["method"].drop_duplicates()) == ["m3l", "e2e"]
    assert list(a.paired.loc[a.paired["method"] == "e2e", "cell"]) == expected[1:]
    assert list(a.methods["cell"]) == expected


def test_cells_a_policy_cannot_see_are_left_out_with_a_note(store_frames):
    # An older store holds vision-noise episodes of a touch-only policy: its clean episodes under a
    # perturbed label. The report must not draw them as a perfectly robust curve.
    episodes, runs, _ = store_frames
    episodes = episodes.copy()
    touch_only = episodes["method"] == "e2e"
    episodes.loc[touch_only, "realized"] = json.dumps({"task": {}, "observation": {}, "policy_observes": ["tactile"]})
    a = analyse(episodes, runs)
    e2e_cells = set(a.cells.loc[a.cells["method"] == "e2e", "cell"])
    assert e2e_cells == {"{}", '{"pegs":"heldout"}'}  # a held-out peg changes the physics: it stays
    assert set(a.cells.loc[a.cells["method"] == "m3l", "cell"]) == set(RATES["m3l"])
    notes = [w for w in a.warnings if "e2e" in w and "left out" in w]
    assert len(notes) == 1 and "270 episodes of axes vision" in notes[0]  # 3 seeds x 3 levels x 30 and "reads tactile" in notes[0]


def test_insertion_versions_are_never_pooled_under_one_task(tmp_path):
    # The same method and training seed on v0 and on v1, one store: the cell table keeps two rows
    # per cell, one per task name, each with only its own episodes.
    path = tmp_path / "s.sqlite"
    cells = {"{}": NOISE_CELLS["{}"]}
    fill_store(path, {"m3l": {"{}": 0.0}}, episodes=20, rng=1, task="insertion", cells=cells)
    fill_store(path, {"m3l": {"{}": 1.0}}, episodes=20, rng=2, task="insertion_v1", cells=cells)
    with ResultsStore(path) as store:
        table = cell_table(store.episodes())
    by_task = table.set_index("task")
    assert set(by_task.index) == {"insertion", "insertion_v1"}
    assert by_task.loc["insertion", "successes"] == 0 and by_task.loc["insertion", "episodes"] == 20
    assert by_task.loc["insertion_v1", "successes"] == 20 and by_task.loc["insertion_v1", "episodes"] == 20
