"""What every task keeps, whatever its scene: Gymnasium's checker passes; the same seed and actions
replay bit for bit, even after another episode with other factors; the camera factor changes the
image and nothing else. Task-specific behaviour lives in test_insertion.py, test_door.py and
test_hand.py."""

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from rollouts import rollout

# Each task's id, and factors for the episode played before a replay: every kind the task has, so
# that none of them may leak into the next episode.
TASKS = {
    "insertion": ("m3l_eval/Insertion-v0", {"peg": "hexagon", "peg_rgba": [0.1, 0.3, 0.9, 1.0],
                                            "camera": {"azimuth": 15}}),
    "insertion_v1": ("m3l_eval/Insertion-v1", {"peg": "hexagon", "peg_rgba": [0.1, 0.3, 0.9, 1.0],
                                                  "camera": {"azimuth": 15}}),
    "door": ("m3l_eval/Door-v0", {"placement": "generalization", "door_rgba": [0, 0, 1, 1],
                                  "handle_rgba": [1, 0, 0, 1], "camera": {"azimuth": 15}}),
    "cube": ("m3l_eval/HandCube-v0", {"object_colour": "heldout:red", "camera": {"azimuth": 30}, "initial_yaw": 1.0}),
    "egg": ("m3l_eval/HandEgg-v0", {"object_colour": "heldout:red", "camera": {"azimuth": 30}, "initial_yaw": 1.0}),
    "pen": ("m3l_eval/HandPen-v0", {"object_colour": "heldout:red", "camera": {"azimuth": 30}, "initial_yaw": 1.0}),
}
CAMERAS = [{"azimuth": 20}, {"elevation": -10}, {"distance": 1.2}, {"lookat": [0.02, 0, 0]}]


@pytest.fixture(scope="module", params=list(TASKS))
def task_env(request):
    env = gym.make(TASKS[request.param][0])
    yield env
    env.close()


@pytest.mark.parametrize("task", list(TASKS))
def test_check_env_passes(task):
    env = gym.make(TASKS[task][0], render_mode="rgb_array")
    check_env(env.unwrapped, skip_render_check=False)
    env.close()


@pytest.mark.parametrize("task", list(TASKS))
def test_same_seed_and_actions_replay_bit_for_bit(task):
    env_id, other_factors = TASKS[task]
    env_a, env_b = gym.make(env_id), gym.make(env_id)
    actions = np.random.default_rng(0).uniform(-1, 1, size=(30, *env_a.action_space.shape)).astype(np.float32)
    rollout(env_a, 99, actions[:10], options=other_factors)  # env_a plays another episode first
    run_a, run_b = rollout(env_a, 7, actions), rollout(env_b, 7, actions)
    for oa, ob in zip(run_a, run_b):
        assert np.array_equal(oa["image"], ob["image"])
        assert np.array_equal(oa["tactile"], ob["tactile"])
    assert any(np.any(o["tactile"]) for o in run_a)  # touch was really compared
    other = rollout(env_b, 8, actions[:1])
    assert not np.array_equal(other[0]["image"], run_a[0]["image"])  # another seed, another episode
    env_a.close()
    env_b.close()


@pytest.mark.parametrize("camera", CAMERAS)
def test_camera_factor_changes_the_image_only(task_env, camera):
    clean, _ = task_env.reset(seed=4)
    moved, info = task_env.reset(seed=4, options={"camera": camera})
    assert np.abs(moved["image"].astype(int) - clean["image"]).mean() > 1.0
    assert np.array_equal(moved["tactile"], clean["tactile"])
    key = next(iter(camera))
    assert info["factors"]["camera"][key] == pytest.approx(camera[key])
