"""Behaviour of m3l_eval/Insertion-v0: API, expert, touch, factors, bad options."""

import gymnasium as gym
import numpy as np
import pytest

from m3l_eval.envs import insertion as ins
from m3l_eval.envs.experts import InsertionExpert, run_expert_episodes
from m3l_eval.envs.options import OptionError
from m3l_eval.envs.pegs import HELDOUT_PEGS, PEG_SHAPES, TRAIN_PEGS


def test_spaces_and_dtypes(insertion_env):
    obs, info = insertion_env.reset(seed=0)
    assert obs["image"].shape == (64, 64, 3) and obs["image"].dtype == np.uint8
    assert obs["tactile"].shape == (6, 32, 32) and obs["tactile"].dtype == np.float32
    assert insertion_env.action_space.shape == (3,)
    assert info["is_success"] is False
    _, _, _, _, info = insertion_env.step(insertion_env.action_space.sample())
    assert "is_success" in info


@pytest.mark.parametrize("peg_set", ["train", "heldout"])
def test_expert_inserts_at_least_90_percent(peg_set):
    episodes = run_expert_episodes("insertion", range(50), options={"peg": peg_set})
    pegs = {e.factors["peg"] for e in episodes}
    assert pegs <= set(TRAIN_PEGS if peg_set == "train" else HELDOUT_PEGS)
    assert len(pegs) >= 3  # the seeds really vary the peg
    assert np.mean([e.success for e in episodes]) >= 0.9


def test_reward_and_success_follow_the_distance(insertion_env):
    env = insertion_env
    env.reset(seed=3, options={"peg": "square"})
    expert = InsertionExpert(env)
    rewards, infos = [], []
    for _ in range(300):
        _, reward, terminated, truncated, info = env.step(expert())
        rewards.append(reward)
        infos.append(info)
        if terminated or truncated:
            break
    assert terminated and infos[-1]["is_success"] and infos[-1]["distance"] < ins.SUCCESS_DISTANCE
    d = infos[0]["distance"]
    assert rewards[0] == pytest.approx(-np.log(100 * d + 1))
    assert rewards[-1] == pytest.approx(-np.log(100 * infos[-1]["distance"] + 1) + ins.SUCCESS_BONUS)
    assert not any(i["is_success"] for i in infos[:-1])


# ---- touch --------------------------------------------------------------------------------------

def test_tactile_shows_the_held_pegs_imprint_and_nothing_elsewhere(insertion_env):
    obs, _ = insertion_env.reset(seed=0, options={"peg": "square"})
    normal_right, normal_left = obs["tactile"][2], obs["tactile"][5]
    half_x_mm = PEG_SHAPES["square"].half_extent[0] * 1000  # 9 mm: columns 7..24 of the 1 mm grid
    columns = np.arange(32) - 15.5
    inside = np.abs(columns) < half_x_mm
    for normal in (normal_right, normal_left):
        assert np.all(normal[:, inside] > 0), "the peg's face must press on every taxel it covers"
        assert np.all(obs["tactile"][:, :, ~inside] == 0), "taxels the peg does not cover must read zero"
    # A narrower peg leaves a narrower imprint.
    obs_v, _ = insertion_env.reset(seed=0, options={"peg": "vertical"})
    assert (obs_v["tactile"][2] > 0).sum() < (normal_right > 0).sum()


def test_tactile_is_zero_when_the_pads_touch_nothing(insertion_env):
    env = insertion_env.unwrapped
    env.reset(seed=0)
    env.data.ctrl[env._finger_act] = 0.0  # stop squeezing
    env.data.qpos[env._finger_qpos] = env.data.qpos[env.model.joint("finger_right").qposadr[0]] = 0.03
    pos = env._peg_qpos[env.peg]
    env.data.qpos[pos: pos + 3] = (0.5, 0.5, 0.0)  # the peg far away on the table
    obs, *_ = env.step(np.zeros(3))
    assert np.all(obs["tactile"] == 0)


def _hold_still(env, steps):
    hold = InsertionExpert.to_action(env.unwrapped.data.ctrl[env.unwrapped._grip_act])
    for _ in range(steps):
        obs, *_ = env.step(hold)
    return obs["tactile"]


@pytest.mark.parametrize("contact", ["wall_rim", "floor"])
def test_tactile_changes_when_the_peg_touches_the_holder(insertion_env, contact):
    env = insertion_env
    env.reset(seed=5, options={"peg": "square", "holder": "holder3"})  # holder3's floor is its plinth
    still = _hold_still(env, 40)
    still_again = _hold_still(env, 1)
    u = env.unwrapped
    expert = InsertionExpert(env)
    if contact == "wall_rim":
        # Come down 5 mm off the hole's axis (more than the 1.5 mm clearance): the tip lands on a wall.
        offset = np.array([PEG_SHAPES["square"].half_extent[0] + 0.005, 0.0])
        for _ in range(120):
            goal = u.gripper_position()
            goal[:2] += (u.target[:2] + offset) - u.peg_position()[:2]
            goal[2] = u.gripper_position()[2] - 0.03 if np.linalg.norm(
                u.target[:2] + offset - u.peg_position()[:2]) < 1e-3 else u.gripper_position()[2]
            env.step(InsertionExpert.to_action(goal))
        assert u.peg_position()[2] > u.target[2] + 0.01  # resting on the rim, not in the hole
    else:
        for _ in range(300):
            _, _, terminated, _, _ = env.step(expert())
            if terminated:
                break
        assert terminated
    # Success comes within 4 mm of the floor: keep pushing until the peg bears on the holder.
    push = InsertionExpert.to_action(u.gripper_position() - [0, 0, 0.01])
    for _ in range(15):
        pressed = env.step(push)[0]["tactile"]
    resting_noise = np.abs(still_again - still).sum()
    change = np.abs(pressed - still).sum()
    assert change > 50 * max(resting_noise, 1e-2)
    # Pushed up by the holder, the peg loads the pads the other way: their vertical shear flips sign.
    assert still[1].sum() < 0 < pressed[1].sum()


# ---- factors ------------------------------------------------------------------------------------

def test_default_factors_leave_the_observation_identical(insertion_env):
    clean, _ = insertion_env.reset(seed=11)
    explicit, info = insertion_env.reset(seed=11, options={
        "camera": {"azimuth": 0.0, "elevation": 0.0, "distance": 1.0, "lookat": [0, 0, 0]},
        "peg_rgba": list(ins.scene.PEG_RGBA), "peg": "train", "holder": "any"})
    assert np.array_equal(clean["image"], explicit["image"])
    assert np.array_equal(clean["tactile"], explicit["tactile"])
    assert info["factors"]["camera"] == {"azimuth": 0.0, "elevation": 0.0, "distance": 1.0, "lookat": [0.0, 0.0, 0.0]}


def test_colour_factor_recolours_the_peg(insertion_env):
    clean, _ = insertion_env.reset(seed=4)
    blue, info = insertion_env.reset(seed=4, options={"peg_rgba": [0.1, 0.3, 0.9, 1.0]})
    changed = np.any(blue["image"] != clean["image"], axis=-1)
    assert 5 <= changed.sum() < 0.2 * changed.size  # the peg's pixels, not the whole scene
    assert blue["image"][changed][:, 2].mean() > clean["image"][changed][:, 2].mean()
    assert info["factors"]["peg_rgba"] == [0.1, 0.3, 0.9, 1.0]


def test_peg_and_holder_factors_change_the_scene_but_not_the_episode_draws(insertion_env):
    env = insertion_env.unwrapped
    obs_a, info_a = env.reset(seed=2, options={"peg": "square", "holder": "holder1"})
    obs_b, info_b = env.reset(seed=2, options={"peg": "hexagon", "holder": "holder1"})
    obs_c, info_c = env.reset(seed=2, options={"peg": "hexagon", "holder": "holder2"})
    assert (info_a["factors"]["peg"], info_b["factors"]["peg"]) == ("square", "hexagon")
    # Common random numbers: the hole offset and start do not depend on the options.
    assert info_a["factors"]["hole_offset"] == info_b["factors"]["hole_offset"] == info_c["factors"]["hole_offset"]
    assert info_a["factors"]["start_xy"] == info_c["factors"]["start_xy"]
    assert not np.array_equal(obs_a["tactile"], obs_b["tactile"])  # another peg in the hand
    assert not np.array_equal(obs_b["image"], obs_c["image"])  # another holder on the table
    active = [g for g in range(env.model.ngeom) if env.model.geom_group[g] == 0 and env.model.geom_contype[g]]
    names = {env.model.geom(g).name for g in active}
    assert "peg_hexagon" in names and "peg_square" not in names
    assert any(n.startswith("holder_hexagon_holder2") for n in names)
    assert not any(n.startswith("holder_hexagon_holder1") for n in names if n.startswith("holder_"))


def test_peg_sets_draw_only_from_their_set(insertion_env):
    seen = {insertion_env.reset(seed=s, options={"peg": "heldout"})[1]["factors"]["peg"] for s in range(30)}
    assert seen == set(HELDOUT_PEGS)


@pytest.mark.parametrize("options, message", [
    ({"peg": "dodecahedron"}, "unknown peg"),
    ({"holder": "holder9"}, "unknown holder"),
    ({"camera": {"distance": -1.0}}, "distance"),
    ({"camera": {"zoom": 2}}, "unknown camera key"),
    ({"camera": {"lookat": [1, 2]}}, "lookat"),
    ({"peg_rgba": [1.0, 0.0, 0.0]}, "peg_rgba"),
    ({"peg_rgba": [2.0, 0.0, 0.0, 1.0]}, "[0, 1]"),
    ({"pegs": "train"}, "unknown reset option"),
])
def test_bad_reset_options_raise_a_clear_error(insertion_env, options, message):
    with pytest.raises(OptionError, match=None) as err:
        insertion_env.reset(seed=0, options=options)
    assert message in str(err.value)
    assert "\n" not in str(err.value)


def _straight_descent(env, offset):
    """Align the peg over the hole axis + `offset`, then push straight down without correcting."""
    u = env.unwrapped
    hold_xy = None
    for k in range(250):
        grip, peg = u.gripper_position(), u.peg_position()
        goal = grip.copy()
        if hold_xy is None:
            error = u.target[:2] + offset - peg[:2]
            goal[:2] = grip[:2] + error
            goal[2] = grip[2] + max(0.045 - peg[2], 0.0)
            if np.linalg.norm(error) < 0.3e-3 and k > 20:
                hold_xy = goal[:2].copy()
        else:
            goal[:2] = hold_xy
            goal[2] = grip[2] - 0.02
        _, _, terminated, _, info = env.step(InsertionExpert.to_action(goal))
        if terminated:
            return True
    return False


@pytest.mark.parametrize("offset_mm, goes_in", [(2.0, True), (6.0, False)])
def test_the_chamfer_guides_a_slightly_misaligned_peg_and_only_that(insertion_env, offset_mm, goes_in):
    for direction in ((1.0, 0.0), (0.0, 1.0)):
        insertion_env.reset(seed=3, options={"peg": "square", "holder": "holder1"})
        assert _straight_descent(insertion_env, np.array(direction) * offset_mm / 1000) == goes_in
