"""`m3l-eval figures` on a simulated store holding the data of every appendix figure but Fig. 13."""

import re

import pandas as pd
import pytest

from m3l_eval.report.build import read_store_frames
from m3l_eval.report.paper import write_paper_figures
from m3l_eval.store import ResultsStore
from simstore import fill_store

CAMERA = """name = "camera_pose"
task = "hand_egg"
episodes = 10

[axes.azimuth]
factor = "camera_pose"
axis = "azimuth"
levels = [0.0, 20.0]
"""
CAMERA_CELLS = {"{}": ("clean", "0"), '{"azimuth":20.0}': ("azimuth", "20.0")}
PEN = """name = "pen_colour"
task = "hand_pen"
episodes = 10

[axes.colour]
factor = "object_colour"
levels = ["train", "red"]

[axes.constant_vision]
factor = "constant_vision"
levels = ["off", "initial"]
"""
PEN_CELLS = {"{}": ("clean", "0"), '{"colour":"red"}': ("colour", '"red"'),
             '{"constant_vision":"initial"}': ("constant_vision", '"initial"')}
NOISE = """name = "noise"
task = "insertion"
episodes = 10

[axes.vision]
factor = "gaussian_noise"
modality = "vision"
levels = [0.0, 0.2]
"""
NOISE_CELLS = {"{}": ("clean", "0"), '{"vision":0.2}': ("vision", "0.2")}
METHODS = ("m3l", "m3l-vision", "vision-mae")


@pytest.fixture(scope="module")
def paper(tmp_path_factory):
    root = tmp_path_factory.mktemp("paper")
    store = root / "s.sqlite"
    fill_store(store, {m: {"{}": 0.9, '{"azimuth":20.0}': 0.5} for m in METHODS}, episodes=10, protocol="camera_pose",
               task="hand_egg", protocol_text=CAMERA, cells=CAMERA_CELLS, first_seed=0,
               seeds_per_method={m: 2 for m in METHODS})
    curves = {}
    for method, task in (("m3l", "insertion"), ("vision-mae", "insertion"), ("m3l", "door"), ("touch-mae", "door")):
        source = f"policies/{task}-{method}-s0.safetensors"
        (root / "policies").mkdir(exist_ok=True)
        pd.DataFrame({"env_steps": [0, 100], "eval_success_rate": [0.0, 0.5 if method == "m3l" else 0.3]}).to_csv(
            root / "policies" / f"{task}-{method}-s0.curve.csv", index=False)
        curves[(method, task)] = source
    for task in ("insertion", "door"):
        methods = [m for m, t in curves if t == task]
        fill_store(store, {m: {"{}": 0.8, '{"vision":0.2}': 0.4} for m in methods + ["e2e"]},
                   episodes=10, protocol="noise", task=task, protocol_text=NOISE, cells=NOISE_CELLS, first_seed=0,
                   sources={(m, 0): curves[(m, task)] for m in methods})
    # Fig. 15 compares methods with 3 and 2 training seeds (m3l 3): one interval kind for all of them.
    fill_store(store, {"m3l": {"{}": 0.9, '{"colour":"red"}': 0.6, '{"constant_vision":"initial"}': 0.1}},
               episodes=10, protocol="pen_colour", task="hand_pen", protocol_text=PEN, cells=PEN_CELLS, first_seed=0,
               seeds_per_method={"m3l": 3}, rng=9, seed_sd=0.2)
    fill_store(store, {m: {"{}": 0.9, '{"colour":"red"}': 0.5, '{"constant_vision":"initial"}': 0.2}
                       for m in ("m3l-vision", "vision-mae")}, episodes=10, protocol="pen_colour", task="hand_pen",
               protocol_text=PEN, cells=PEN_CELLS, first_seed=0, seeds_per_method={"m3l-vision": 2, "vision-mae": 2},
               rng=10, seed_sd=0.2)
    with ResultsStore(store) as s:
        episodes, runs, policies = read_store_frames(s)
    lines = []
    result = write_paper_figures(root / "paper", episodes, runs, policies, curve_dirs=(root,), render=True,
                                 command="m3l-eval figures --store s.sqlite", log=lines.append)
    return root / "paper", result, lines


def test_each_figure_with_data_is_made_and_fig13_says_what_it_lacks(paper):
    out, result, lines = paper
    assert set(result.made) == {"fig10", "fig11", "fig12a", "fig12b/c", "fig15", "constant_vision"}
    # The store names m3l checkpoints, but their files are not there (only their curve CSVs).
    assert result.skipped == ["fig13: no m3l checkpoint file found (policies/insertion-m3l-s0.safetensors, "
                              "policies/door-m3l-s0.safetensors)"]
    # Fig. 12 is drawn for every task with noise sweeps of m3l and e2e, the paper's insertion first.
    for name in ("fig10_insertion_learning_curves", "fig11_m3l_vs_touch_learning_curves", "fig12a_noise_insertion",
                 "fig12bc_noise_examples_insertion", "fig12a_noise_door", "fig12bc_noise_examples_door",
                 "fig15_egg_pen", "constant_vision_check_hand_pen"):
        for ext in ("png", "pdf", "csv"):
            assert (out / f"{name}.{ext}").is_file(), (name, ext)
    assert any(line.startswith("skipped fig13: no m3l checkpoint file found") for line in lines)
    readme = (out / "README.md").read_text()
    assert "m3l-eval figures --store s.sqlite" in readme and "fig13" in readme
    assert readme.index("fig12a_noise_insertion") < readme.index("fig12a_noise_door")


def test_figures_draw_the_right_rows(paper):
    out, _, _ = paper
    fig10 = pd.read_csv(out / "fig10_insertion_learning_curves.csv")
    assert set(fig10["method"]) == {"m3l", "vision-mae"} and set(fig10["task"]) == {"insertion"}
    fig11 = pd.read_csv(out / "fig11_m3l_vs_touch_learning_curves.csv")
    assert set(zip(fig11["task"], fig11["method"])) == {("door", "m3l"), ("door", "touch-mae")}
    fig12 = pd.read_csv(out / "fig12a_noise_insertion.csv")
    assert set(fig12["method"]) == {"m3l", "e2e"} and set(fig12["task"]) == {"insertion"}
    assert sorted(fig12["variance"].unique()) == pytest.approx([0.0, 0.04])
    door = pd.read_csv(out / "fig12a_noise_door.csv")
    assert set(door["method"]) == {"m3l", "e2e"} and set(door["task"]) == {"door"}  # touch-mae is not in Fig. 12
    fig15 = pd.read_csv(out / "fig15_egg_pen.csv")
    by_row = fig15.groupby("panel_row")["condition"].apply(set).to_dict()
    # Constant vision is a modality ablation, not a generalization condition: it is left out of Fig. 15.
    assert by_row == {"in-domain": {"clean"}, "generalization": {"azimuth=20", "colour=red"}}
    assert set(fig15["method"]) == set(METHODS)
    cv = pd.read_csv(out / "constant_vision_check_hand_pen.csv")
    assert set(cv["condition"]) == {"clean", "constant_vision=initial"} and set(cv["task"]) == {"hand_pen"}
    paired = pd.read_csv(out / "constant_vision_check_hand_pen_paired.csv")
    # One row per method and condition; the drops pool each method's seeds' pairs.
    assert len(paired) == 3 and (paired["drop"] > 0.3).all()


CAPTION_WORDS = {"seed": "seed-level interval", "pooled": "Wilson interval on each cell's episodes pooled",
                 "none": "", "evaluation episodes, Wilson": "Wilson interval on each evaluation's episodes"}


def test_every_figure_draws_one_interval_kind_and_names_it(paper):
    out, result, _ = paper
    readme = (out / "README.md").read_text()
    captions = dict(re.findall(r"^## (\S+)\n\n!\[[^]]*\]\([^)]*\)\n\n(.*)$", readme, flags=re.M))
    for csv in sorted(set(out.glob("*.csv")) - {out / "claims.csv"}):  # the claims' tests are no figure
        kinds = set(pd.read_csv(csv)["interval_kind"])
        assert len(kinds) == 1, (csv.name, kinds)
        if csv.stem in captions:
            assert CAPTION_WORDS[kinds.pop()] in captions[csv.stem], csv.stem
    # Fig. 15: m3l (3 seeds) and the 2-seed methods all get the seed-level interval, never a pooled one.
    fig15 = pd.read_csv(out / "fig15_egg_pen.csv")
    assert set(fig15["interval_kind"]) == {"seed"} and set(fig15["seeds"]) == {2, 3}
    assert set(fig15["interval"]) <= {"seed mean, Student t", "seed mean, pooled Wilson (all seeds equal)"}
    assert "m3l 2-3 seeds, m3l-vision 2 seeds, vision-mae 2 seeds" in captions["fig15_egg_pen"]
    # Fig. 12a on the door: one seed a method, so the pooled interval, and the caption says why.
    assert "a seed-level interval needs at least 2 seeds" in captions["fig12a_noise_door"]


def test_a_method_left_out_of_a_figure_is_named_with_the_reason(paper):
    out, _, _ = paper
    readme = (out / "README.md").read_text()
    door = next(line for line in readme.splitlines() if line.startswith("Fig. 12a") and " door," in line)
    assert "Left out: touch-mae (Fig. 12 compares M3L with end-to-end" in door
    fig10 = next(line for line in readme.splitlines() if line.startswith("Fig. 10"))
    assert "Not drawn: e2e, qi2023, touch-mae, m3l-vision, privileged (no learning curves" in fig10


def test_the_readme_states_each_claim_with_its_test(paper):
    out, _, _ = paper
    text = (out / "README.md").read_text()
    claims = pd.read_csv(out / "claims.csv")
    # One training seed a method: claim (a) is named on each noise task but not tested at the method level.
    noise = claims[claims["claim"] == "a"]
    assert set(noise["task"]) == {"insertion", "door"} and set(noise["verdict"]) == {"not tested"}
    assert "## Claims" in text and "(a) insertion, vision, mean action: not tested." in text
    # Claim (d) reads the egg's camera-pose cells: two seeds a method, so a Welch test, on equal true rates.
    camera, on_return = claims[claims["claim"] == "d"].itertuples()  # on success, then the secondary on return
    assert camera.task == "hand_egg" and camera.method == "m3l-vision" and camera.verdict == "not shown"
    assert (camera.unit, on_return.unit) == ("points", "episode return") and "(secondary)" in on_return.subject
    assert "(d) hand_egg, camera pose, mean action: not shown.** m3l-vision loses less than vision-mae" in text
    assert text.index("## Claims") < text.index("## Not made") if "## Not made" in text else True


def test_fig15_draws_one_interval_kind_per_task_so_one_seed_eggs_leave_the_pens_seed_level(tmp_path):
    store = tmp_path / "s.sqlite"
    fill_store(store, {m: {"{}": 0.9, '{"azimuth":20.0}': 0.5} for m in METHODS}, episodes=10, protocol="camera_pose",
               task="hand_egg", protocol_text=CAMERA, cells=CAMERA_CELLS, first_seed=0)  # one seed a method
    fill_store(store, {m: {"{}": 0.9, '{"colour":"red"}': 0.5, '{"constant_vision":"initial"}': 0.2} for m in METHODS},
               episodes=10, protocol="pen_colour", task="hand_pen", protocol_text=PEN, cells=PEN_CELLS, first_seed=0,
               seeds_per_method={m: 2 for m in METHODS}, rng=4, seed_sd=0.2)
    with ResultsStore(store) as s:
        episodes, runs, policies = read_store_frames(s)
    out = tmp_path / "paper"
    write_paper_figures(out, episodes, runs, policies, render=False, log=lambda *_: None)
    fig15 = pd.read_csv(out / "fig15_egg_pen.csv")
    assert fig15.groupby("task")["interval_kind"].unique().map(list).to_dict() == {"hand_egg": ["pooled"],
                                                                                  "hand_pen": ["seed"]}
    readme = (out / "README.md").read_text()
    caption = re.search(r"^Fig\. 15: .*$", readme, flags=re.M).group(0)
    assert f"egg whiskers: 95% {CAPTION_WORDS['pooled'][:6]}" in caption and "pen whiskers: 95% seed-level" in caption
