"""The claims' tests (m3l_eval.report.claims) on stores and curves whose truth is known."""

import re

import numpy as np
import pandas as pd
import pytest

from m3l_eval.report import claims
from m3l_eval.report.analysis import analyse
from m3l_eval.report.build import read_store_frames
from m3l_eval.report.paper import _camera_pose_panels
from m3l_eval.store import ResultsStore
from simstore import fill_store

CLEAN = "{}"
NOISY = ('{"vision":0.1}', '{"vision":0.2}', '{"vision":0.4}')


def _noise_tests(tmp_path, m3l_noisy, e2e_noisy, seeds=3, episodes=40):
    store = tmp_path / "s.sqlite"
    rates = {"m3l": {CLEAN: 0.9, **dict(zip(NOISY, m3l_noisy)), '{"pegs":"heldout"}': 0.5},
             "e2e": {CLEAN: 0.9, **dict(zip(NOISY, e2e_noisy)), '{"pegs":"heldout"}': 0.5}}
    fill_store(store, rates, seeds_per_method={"m3l": seeds, "e2e": seeds}, episodes=episodes, seed_sd=0.03, rng=3)
    with ResultsStore(store) as s:
        episodes_frame, runs, _ = read_store_frames(s)
    a = analyse(episodes_frame, runs)
    panels = [("simnoise", "insertion", None)]
    return claims.noise_claims(episodes_frame, a.points, panels)


def test_claim_a_holds_when_e2e_degrades_and_m3l_does_not(tmp_path):
    (test,) = _noise_tests(tmp_path, (0.9, 0.9, 0.9), (0.6, 0.4, 0.2))
    assert test.claim == "a" and test.subject == "vision, mean action" and test.seeds_m3l == 3
    assert test.verdict == claims.HOLDS
    # The effect is e2e's degradation minus m3l's: about (0.3 + 0.5 + 0.7) / 3 = 0.5.
    assert test.low < 0.5 < test.high and test.effect > 0.3
    assert test.p_holm <= 0.05


def test_claim_a_is_opposite_when_m3l_degrades_more(tmp_path):
    (test,) = _noise_tests(tmp_path, (0.6, 0.4, 0.2), (0.9, 0.85, 0.9))
    assert test.verdict == claims.OPPOSITE and test.effect < 0 and test.high < 0


def test_claim_a_is_not_shown_when_both_degrade_alike(tmp_path):
    (test,) = _noise_tests(tmp_path, (0.7, 0.6, 0.5), (0.7, 0.6, 0.5))
    assert test.verdict == claims.NOT_SHOWN and test.low < 0 < test.high


def test_claim_a_with_one_seed_a_method_is_not_tested_and_bounds_these_policies(tmp_path):
    (test,) = _noise_tests(tmp_path, (0.9, 0.9, 0.9), (0.6, 0.4, 0.2), seeds=1, episodes=200)
    assert test.verdict == claims.NOT_TESTED and np.isnan(test.p) and "bootstrap" in test.interval
    assert test.low < 0.5 < test.high and test.high - test.low < 0.2


def test_degradation_pairs_episodes_by_seed():
    # The noisy cell ran only seeds 1 and 2: the drop is read on those, where clean succeeded once of twice.
    frame = pd.DataFrame({"policy_digest": "p", "cell": [CLEAN] * 4 + [NOISY[0]] * 2,
                          "episode_seed": [0, 1, 2, 3, 1, 2], "success": [1, 1, 0, 1, 0, 0]})
    assert claims.degradation_per_policy(frame, [NOISY[0]])["p"] == pytest.approx(0.5)
    # A policy missing one of the cells has no degradation (it would be read on fewer levels than the others).
    assert claims.degradation_per_policy(frame, [NOISY[0], NOISY[1]]).empty


def test_learning_area_is_the_mean_of_the_curve_up_to_the_budget():
    assert claims.learning_area([0, 100], [0.0, 1.0], 100) == pytest.approx(0.5)
    # Cut at 50: the curve rises to 0.5 there, so its mean over [0, 50] is 0.25.
    assert claims.learning_area([0, 100, 200], [0.0, 1.0, 1.0], 50) == pytest.approx(0.25)
    assert claims.learning_area([0, 100, 200], [0.0, 1.0, 1.0], 200) == pytest.approx(0.75)


def _curve(method, seed, last, height, variant=""):
    steps = np.linspace(4096, last, 12)
    return pd.DataFrame({"task": "insertion_v1", "method": method, "training_seed": seed, "variant": variant,
                         "curve_csv": f"{method}-s{seed}.curve.csv", "env_steps": steps,
                         "train_success_rate": height * steps / last})


def test_claim_e_tests_m3l_against_each_finished_baseline():
    curves = pd.concat([_curve("m3l", s, 851_968, h) for s, h in ((0, 0.90), (1, 0.85), (2, 0.95))]
                       + [_curve("qi2023", s, 851_968, h) for s, h in ((0, 0.30), (1, 0.35))]
                       + [_curve("vision-mae", 0, 300_000, 0.9), _curve("vision-mae", 1, 851_968, 0.5)]
                       + [_curve("touch-mae", 0, 851_968, 0.2, "lr=0.001"), _curve("touch-mae", 1, 851_968, 0.2, "lr=0.0003")])
    tests, budget, left_out = claims.learning_claims(curves, "insertion_v1")
    assert budget == 851_968
    assert left_out == ["vision-mae s0 (still training: 300,000 of 851,968 steps)"]
    by = {t.subject: t for t in tests}
    assert by["qi2023"].verdict == claims.HOLDS and by["qi2023"].effect == pytest.approx((0.9 - 0.325) / 2, rel=0.05)
    assert "Mann-Whitney p = 0.2" in by["qi2023"].note  # 3 seeds against 2: the smallest exact p it can give
    assert by["vision-mae"].verdict == claims.NOT_TESTED  # one finished run
    assert by["touch-mae"].verdict == claims.NOT_TESTED and "hyper-parameters" in by["touch-mae"].note


def test_claims_markdown_names_every_test():
    curves = pd.concat([_curve("m3l", s, 100_000, 0.9 - 0.01 * s) for s in range(3)]
                       + [_curve("qi2023", s, 100_000, 0.1 + 0.1 * s) for s in range(2)])
    tests, budget, left_out = claims.learning_claims(curves, "insertion_v1")
    text = "\n".join(claims.claims_markdown(tests, budget, left_out, 0.05))
    assert "## Claims" in text and "(e) insertion_v1, qi2023" in text and "first 100,000 env steps" in text
    # each side's per-seed values under its own name, in points like the effect
    assert "m3l 3 seeds (" in text and "qi2023 2 seeds (" in text and "other" not in text
    assert claims.claims_frame(tests).columns.tolist() == claims.COLUMNS


def test_each_seeds_value_is_printed_with_its_seed_in_seed_order(tmp_path):
    # Curves listed out of seed order, heights unlike their seeds' order: the text must follow the seeds.
    curves = pd.concat([_curve("m3l", s, 100_000, h) for s, h in ((10, 0.5), (8, 0.9), (9, 0.7))]
                       + [_curve("qi2023", s, 100_000, h) for s, h in ((1, 0.2), (0, 0.4))])
    tests, _, _ = claims.learning_claims(curves, "insertion_v1")
    (test,) = tests
    assert re.fullmatch(r"s8 \+\d+\.\d, s9 \+\d+\.\d, s10 \+\d+\.\d", test.values_m3l), test.values_m3l
    assert [float(v.split()[1]) for v in test.values_m3l.split(", ")] == sorted(
        [float(v.split()[1]) for v in test.values_m3l.split(", ")], reverse=True)  # 0.9, 0.7, 0.5
    assert test.values_other.startswith("s0 ") and ", s1 " in test.values_other
    (noise,) = _noise_tests(tmp_path, (0.9, 0.9, 0.9), (0.6, 0.4, 0.2))
    assert [v.split()[0] for v in noise.values_m3l.split(", ")] == sorted(
        [v.split()[0] for v in noise.values_m3l.split(", ")], key=lambda s: int(s[1:]))


def test_claims_markdown_says_why_a_one_run_baseline_is_not_tested():
    curves = pd.concat([_curve("m3l", s, 100_000, 0.9) for s in range(2)] + [_curve("qi2023", 0, 100_000, 0.5)])
    tests, budget, left_out = claims.learning_claims(curves, "insertion_v1")
    text = "\n".join(claims.claims_markdown(tests, budget, left_out, 0.05))
    assert "(e) insertion_v1, qi2023: not tested.**" in text
    assert "(no interval); no test: needs at least 2 finished runs a method." in text


def test_claims_markdown_says_when_claim_e_cannot_be_tested_yet(tmp_path):
    noise = _noise_tests(tmp_path, (0.9, 0.9, 0.9), (0.6, 0.4, 0.2))
    learning, budget, left_out = claims.learning_claims(pd.concat([_curve("m3l", s, 100_000, 0.9) for s in range(2)]),
                                                        "insertion_v1")
    assert learning == []
    text = "\n".join(claims.claims_markdown(noise + learning, budget, left_out, 0.05, "insertion_v1"))
    assert "(a) insertion, vision, mean action: holds." in text
    assert "(e) insertion_v1: not tested yet.** No finished learning curves of qi2023, vision-mae, touch-mae" in text
    # In the claims' order, each waiting claim where its tests would stand.
    assert text.index("(a) insertion,") < text.index("(d) hand_egg: not tested yet") < text.index("(e) insertion_v1:")
    assert "No claim can be tested" in "\n".join(claims.claims_markdown([], None, [], 0.05, "insertion_v1"))


# ---- (d): camera pose on the egg --------------------------------------------------------------------------

CAMERA_TOML = """name = "simcamera"
description = "simulated"
task = "hand_egg"
episodes = {episodes}
first_seed = 40000

[axes.azimuth]
factor = "camera_pose"
axis = "azimuth"
levels = [0.0, -20.0, 20.0]

[axes.colour]
factor = "object_colour"
levels = ["train", "heldout"]
"""
POSES = ('{"azimuth":-20.0}', '{"azimuth":20.0}')
CAMERA_CELLS = {CLEAN: ("clean", "0"), POSES[0]: ("azimuth", "-20.0"), POSES[1]: ("azimuth", "20.0"),
                '{"colour":"heldout"}': ("colour", '"heldout"')}


def _camera_tests(tmp_path, vision_held, mae_held, seeds=3, episodes=40, clean=0.8, success_return=0.0):
    store = tmp_path / "camera.sqlite"
    colour = '{"colour":"heldout"}'
    rates = {"m3l-vision": {CLEAN: clean, **dict(zip(POSES, vision_held)), colour: 0.0},
             "vision-mae": {CLEAN: clean, **dict(zip(POSES, mae_held)), colour: 0.0}}
    fill_store(store, rates, seeds_per_method={m: seeds for m in rates}, episodes=episodes, seed_sd=0.02, rng=5,
               protocol_text=CAMERA_TOML.format(episodes=episodes), protocol="simcamera", task="hand_egg",
               cells=CAMERA_CELLS, first_seed=40000, success_return=success_return)
    with ResultsStore(store) as s:
        episodes_frame, runs, _ = read_store_frames(s)
    panels = _camera_pose_panels(analyse(episodes_frame, runs))
    # The colour cell moves no camera, so it is not one of (d)'s poses (it would drag both drops to 0.8).
    assert panels == [("simcamera", "hand_egg", sorted(POSES))]
    return claims.camera_claims(episodes_frame, panels)


def test_claim_d_holds_when_vision_mae_loses_the_held_out_poses_and_m3l_vision_does_not(tmp_path):
    test, secondary = _camera_tests(tmp_path, (0.8, 0.75), (0.3, 0.2), success_return=100.0)
    assert test.claim == "d" and test.method == "m3l-vision" and test.baseline == "vision-mae"
    assert test.verdict == claims.HOLDS and test.seeds_m3l == 3 and test.seeds_other == 3
    # vision-mae's drop (0.5 + 0.6) / 2 minus m3l-vision's (0 + 0.05) / 2: about 0.525.
    assert test.low < 0.525 < test.high
    # Beside it, the level the drops sit on: each method's success over the held-out poses (true 77.5 % and 25 %).
    held = dict(re.findall(r"(m3l-vision|vision-mae) (\d+)%", test.note))
    assert abs(int(held["m3l-vision"]) - 77.5) < 8 and abs(int(held["vision-mae"]) - 25) < 8
    # The secondary reading on the return (here 100 a success, plus a latent under 1): the same drop, x 100.
    assert (secondary.claim, secondary.unit, secondary.verdict) == ("d", claims.RETURN, claims.HOLDS)
    assert "episode return (secondary)" in secondary.subject and "secondary reading" in secondary.note
    assert secondary.low < 52.5 < secondary.high and test.unit == claims.POINTS


def test_claim_d_with_one_seed_a_method_bounds_these_policies_and_is_not_tested(tmp_path):
    test, _ = _camera_tests(tmp_path, (0.8, 0.8), (0.8, 0.8), seeds=1, episodes=150)
    assert test.verdict == claims.NOT_TESTED and np.isnan(test.p) and "bootstrap" in test.interval
    assert test.low <= 0.0 <= test.high
    text = "\n".join(claims.claims_markdown([test], None, [], 0.05))
    assert "(d) hand_egg, camera pose, mean action: not tested.**" in text and "m3l-vision 1 seed (" in text


def test_claim_d_near_the_success_floor_is_not_testable_on_success_unless_its_test_shows_a_difference(tmp_path):
    # Both policies at 12 % in the training view and under the held-out poses: a drop in success could
    # hardly show from there, so the verdict says so instead of "not shown".
    test, secondary = _camera_tests(tmp_path / "same", (0.12, 0.12), (0.12, 0.12), clean=0.12, success_return=100.0)
    assert test.verdict == claims.AT_THE_FLOOR and secondary.verdict == claims.NOT_SHOWN
    assert re.search(r"success in the training view is m3l-vision \d+%, vision-mae \d+%: below 20%", test.note)
    text = "\n".join(claims.claims_markdown([test, secondary], None, [], 0.05))
    assert "(d) hand_egg, camera pose, mean action: not testable on success.**" in text
    # vision-mae loses all of its 12 % under the held-out poses, m3l-vision nothing: the test shows it even
    # at the floor, so that verdict stands; the return reading (100 a success) sees the same 12 points.
    test, secondary = _camera_tests(tmp_path / "apart", (0.12, 0.12), (0.0, 0.0), clean=0.12, success_return=100.0)
    assert test.verdict == claims.HOLDS and "could hardly show" in test.note
    assert secondary.verdict == claims.HOLDS and secondary.low < 12 < secondary.high
    line = next(t for t in claims.claims_markdown([test, secondary], None, [], 0.05) if "(secondary)" in t)
    assert "(mean drop over the held-out poses, episode return)" in line and re.search(r"effect \+1\d\.\d \[", line)


def test_claims_markdown_says_when_claim_d_cannot_be_tested_yet(tmp_path):
    noise = _noise_tests(tmp_path, (0.9, 0.9, 0.9), (0.6, 0.4, 0.2))
    text = "\n".join(claims.claims_markdown(noise, None, [], 0.05))
    assert "(d) hand_egg: not tested yet.** No camera-pose episodes of both m3l-vision and vision-mae" in text
