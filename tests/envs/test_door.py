"""Behaviour of m3l_eval/Door-v0: API, expert, latch, touch, factors, bad options."""

import math

import gymnasium as gym
import numpy as np
import pytest

from m3l_eval.envs import door as door_task
from m3l_eval.envs import door_scene as scene
from m3l_eval.envs.experts import DoorExpert, run_expert_episodes
from m3l_eval.envs.options import OptionError


@pytest.fixture
def door_env():
    env = gym.make("m3l_eval/Door-v0")
    yield env
    env.close()


def _track(env, handle, steps, hinge_lead=0.0):
    """Hold the lever at `handle` rad while leading the door's hinge by `hinge_lead` (a pull)."""
    u = env.unwrapped
    max_hinge, info, obs = u.hinge_angle(), {}, None
    for _ in range(steps):
        goal = u.grasp_pose(u.hinge_angle() + hinge_lead, handle)
        action = np.clip(0.5 * (goal - u.gripper_pose()) / door_task.ACTION_SCALE, -1, 1).astype(np.float32)
        obs, _, terminated, _, info = env.step(action)
        max_hinge = max(max_hinge, info["hinge"])
        if terminated:
            break
    return obs, info, max_hinge


def test_spaces_dtypes_and_state_key(door_env):
    obs, info = door_env.reset(seed=0)
    assert obs["image"].shape == (64, 64, 3) and obs["image"].dtype == np.uint8
    assert obs["tactile"].shape == (6, 32, 32) and obs["tactile"].dtype == np.float32
    assert door_env.action_space.shape == (6,)
    assert door_env.spec.max_episode_steps == 300
    assert info["is_success"] is False and info["distance"] < 2e-3
    _, _, _, _, info = door_env.step(door_env.action_space.sample())
    assert "is_success" in info
    env = gym.make("m3l_eval/Door-v0", obs_keys=("state", "tactile"))
    obs, _ = env.reset(seed=0)
    assert set(obs) == {"state", "tactile"} and obs["state"].shape == (door_task.STATE_SIZE,)
    assert env.observation_space.contains(obs)
    env.close()


@pytest.mark.parametrize("placement", ["in_domain", "generalization"])
def test_expert_opens_the_door_at_least_90_percent(placement):
    episodes = run_expert_episodes("door", range(50), options={"placement": placement})
    assert len({round(e.factors["door_rotation"], 6) for e in episodes}) == 50  # the seeds vary the door
    assert np.mean([e.success for e in episodes]) >= 0.9


def test_reward_and_success_follow_handle_and_hinge(door_env):
    door_env.reset(seed=3)
    expert = DoorExpert(door_env)
    rewards, infos = [], []
    for _ in range(300):
        _, reward, terminated, truncated, info = door_env.step(expert())
        rewards.append(reward)
        infos.append(info)
        if terminated or truncated:
            break

    def shaped(i):
        return min(max(0.25 * i["handle"] / (math.pi / 2), 0), 0.25) + min(max(0.5 * i["hinge"] / 0.3, 0), 0.5)

    assert terminated and infos[-1]["is_success"] and infos[-1]["hinge"] > 0.3 and infos[-1]["distance"] < 0.1
    assert rewards[0] == pytest.approx(shaped(infos[0]))
    assert rewards[-1] == pytest.approx(shaped(infos[-1]) + door_task.SUCCESS_BONUS)
    assert not any(i["is_success"] for i in infos[:-1])
    assert max(i["handle"] for i in infos) > door_task.LATCH_RELEASE  # it had to turn the handle


def test_losing_the_handle_ends_the_episode(door_env):
    door_env.reset(seed=0)
    twist_and_pull = np.array([-1, 0, 0, 1, 0, 0], dtype=np.float32)  # twisting slips the pinch
    for _ in range(300):
        _, reward, terminated, truncated, info = door_env.step(twist_and_pull)
        if terminated or truncated:
            break
    assert terminated and not truncated
    assert info["distance"] > door_task.GRASP_DISTANCE and not info["is_success"] and reward == 0.0


# ---- the latch ----------------------------------------------------------------------------------

@pytest.mark.parametrize("handle", [0.0, 0.35])
def test_latch_holds_the_door_until_the_handle_is_turned(door_env, handle):
    door_env.reset(seed=1)
    _, info, max_hinge = _track(door_env, handle, 150, hinge_lead=0.1)  # pull the door along its arc
    assert max_hinge < 0.05
    assert info["handle"] < door_task.LATCH_RELEASE


def test_the_same_pull_opens_the_door_once_the_handle_is_turned(door_env):
    door_env.reset(seed=1)
    _track(door_env, door_task.LATCH_RELEASE + 0.3, 20)
    _, info, max_hinge = _track(door_env, door_task.LATCH_RELEASE + 0.3, 150, hinge_lead=0.1)
    assert max_hinge > 0.3


# ---- touch --------------------------------------------------------------------------------------

def test_tactile_shows_the_levers_imprint_and_nothing_elsewhere(door_env):
    obs, _ = door_env.reset(seed=0)
    tactile = obs["tactile"]
    # Rows run along the fingers; the bar is 20 mm deep (rows 6..25 of the 1 mm grid), columns run
    # along the lever, which crosses the whole pad.
    rows = np.abs(np.arange(32) - 15.5)
    half_depth_mm = scene.LEVER_HALF[0] * 1000
    under, clear = rows < half_depth_mm - 1, rows > half_depth_mm + 1
    for normal in (tactile[2], tactile[5]):  # left pad, right pad
        assert np.all(normal[under] > 0), "the lever must press on every taxel it covers"
    assert np.all(tactile[:, clear] == 0), "taxels the lever does not cover must read zero"


def test_tactile_is_zero_when_the_pads_touch_nothing(door_env):
    u = door_env.unwrapped
    door_env.reset(seed=0)
    u.data.ctrl[u._finger_act] = 0.0  # stop squeezing
    u.data.qpos[u._finger_qpos] = 0.03
    away = np.array([-0.06, 0, 0, 0, 0, 0])  # and back off 6 cm from the lever
    u.data.qpos[u._grip_qpos] += away
    u._target += away
    obs, *_ = door_env.step(np.zeros(6, dtype=np.float32))
    assert np.all(obs["tactile"] == 0)


def test_turning_the_handle_changes_the_touch(door_env):
    door_env.reset(seed=3)
    still = _track(door_env, 0.0, 30)[0]["tactile"]
    still_again = _track(door_env, 0.0, 1)[0]["tactile"]
    obs, info, _ = _track(door_env, 0.4, 40)
    assert info["handle"] > 0.3
    resting_noise = np.abs(still_again - still).sum()
    assert np.abs(obs["tactile"] - still).sum() > 50 * max(resting_noise, 1e-2)


# ---- factors ------------------------------------------------------------------------------------

def test_default_factors_leave_the_observation_identical(door_env):
    clean, _ = door_env.reset(seed=11)
    explicit, info = door_env.reset(seed=11, options={
        "placement": "in_domain", "camera": {"azimuth": 0.0, "elevation": 0.0, "distance": 1.0, "lookat": [0, 0, 0]},
        "door_rgba": list(scene.DOOR_RGBA), "handle_rgba": list(scene.HANDLE_RGBA)})
    assert np.array_equal(clean["image"], explicit["image"])
    assert np.array_equal(clean["tactile"], explicit["tactile"])
    assert info["factors"]["camera"] == {"azimuth": 0.0, "elevation": 0.0, "distance": 1.0, "lookat": [0.0, 0.0, 0.0]}
    assert info["factors"]["door_rgba"] == list(scene.DOOR_RGBA)


@pytest.mark.parametrize("option, rgba, channel, share", [
    ("door_rgba", [0.1, 0.3, 0.9, 1.0], 2, (0.1, 0.6)),  # the panel: a large part of the view
    ("handle_rgba", [0.9, 0.1, 0.1, 1.0], 0, (0.002, 0.05)),  # the lever: a few pixels
])
def test_colour_factors_recolour_their_part(door_env, option, rgba, channel, share):
    clean, _ = door_env.reset(seed=4)
    recoloured, info = door_env.reset(seed=4, options={option: rgba})
    changed = np.any(recoloured["image"] != clean["image"], axis=-1)
    assert share[0] * changed.size <= changed.sum() < share[1] * changed.size
    assert recoloured["image"][changed][:, channel].mean() > clean["image"][changed][:, channel].mean() + 20
    assert np.array_equal(recoloured["tactile"], clean["tactile"])
    assert info["factors"][option] == rgba


def test_placement_factor_moves_the_door_with_paired_draws(door_env):
    u = door_env.unwrapped
    rotations = set()
    for seed in range(5):
        obs_in, info_in = door_env.reset(seed=seed)
        f_in = info_in["factors"]
        assert f_in["placement"] == "in_domain" and (f_in["door_x"], f_in["door_y"]) == (0.07, 0.0)
        assert -math.pi / 2 - 0.25 <= f_in["door_rotation"] <= -math.pi / 2
        rotations.add(f_in["door_rotation"])
        handle_in = u.handle_position()
        obs_gen, info_gen = door_env.reset(seed=seed, options={"placement": "generalization"})
        f_gen = info_gen["factors"]
        assert 0.06 <= f_gen["door_x"] <= 0.10 and -0.01 <= f_gen["door_y"] <= 0.01
        assert f_gen["door_rotation"] == f_in["door_rotation"]  # common random numbers
        # The door really stands there, and the hand starts on its handle.
        frame = u.data.xpos[u.model.body(scene.NAMES.frame).id]
        assert np.allclose(frame, [f_gen["door_x"], f_gen["door_y"], 0.0])
        assert np.linalg.norm(u.handle_position()[:2] - handle_in[:2]) > 1e-3
        assert info_gen["distance"] < 2e-3
        assert not np.array_equal(obs_gen["image"], obs_in["image"])
    assert len(rotations) == 5


@pytest.mark.parametrize("options, message", [
    ({"placement": "far_away"}, "unknown placement"),
    ({"placement": 3}, "unknown placement"),
    ({"camera": {"distance": -1.0}}, "distance"),
    ({"camera": {"zoom": 2}}, "unknown camera key"),
    ({"door_rgba": [1.0, 0.0, 0.0]}, "door_rgba"),
    ({"handle_rgba": [2.0, 0.0, 0.0, 1.0]}, "[0, 1]"),
    ({"handle_rgba": "red"}, "handle_rgba"),
    ({"door_colour": [1, 0, 0, 1]}, "unknown reset option"),
])
def test_bad_reset_options_raise_a_clear_error(door_env, options, message):
    with pytest.raises(OptionError) as err:
        door_env.reset(seed=0, options=options)
    assert message in str(err.value)
    assert "\n" not in str(err.value)
