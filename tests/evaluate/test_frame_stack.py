"""One frame stacker: training's vector env and the episode runner stack with `FrameStack`, and the
training path's observations are bit for bit those of gymnasium's `FrameStackObservation`, which it
replaced: after reset, on each step, at a same-step autoreset, and in the final observation."""

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.wrappers import FrameStackObservation

from m3l_eval.envs import get_task
from m3l_eval.evaluate.frames import FrameStack, to_policy_units
from m3l_eval.train.vec import final_observation, make_vec_env

EPISODE_STEPS = 4  # short episodes, so a few steps cross two autoresets


def _same(a: dict, b: dict):
    assert list(a) == list(b)
    for key in a:
        assert a[key].dtype == b[key].dtype and a[key].shape == b[key].shape, key
        assert np.array_equal(a[key], b[key]), key


@pytest.mark.parametrize("task,keys,n", [("insertion_v1", ("state",), 3), ("insertion_v1", ("state",), 1),
                                         ("door", ("image", "tactile"), 2)])
def test_training_and_evaluation_stack_the_same_frames(monkeypatch, task, keys, n):
    env_id = get_task(task).env_id
    make = gym.make
    monkeypatch.setattr(gym, "make", lambda *a, **kw: make(*a, max_episode_steps=EPISODE_STEPS, **kw))

    new = make_vec_env(env_id, keys, 1, n)
    mode = gym.vector.AutoresetMode.SAME_STEP
    old = gym.vector.SyncVectorEnv([lambda: FrameStackObservation(gym.make(env_id, obs_keys=keys), n)],
                                   autoreset_mode=mode)
    env = gym.make(env_id, obs_keys=keys)  # the episode runner's env and stacker
    stack = FrameStack(n)
    try:
        assert new.single_observation_space == old.single_observation_space
        obs_new, _ = new.reset(seed=7)
        obs_old, _ = old.reset(seed=7)
        obs, _ = env.reset(seed=7)
        stacked = stack.reset(to_policy_units(obs, keys))
        rng = np.random.default_rng(0)
        resets = 0
        for step in range(2 * EPISODE_STEPS + 2):
            _same(obs_new, obs_old)
            _same(to_policy_units({k: obs_new[k][0] for k in keys}, keys), stacked)
            action = rng.uniform(-1, 1, size=new.single_action_space.shape).astype(np.float32)
            obs_new, r_new, term_new, trunc_new, info_new = new.step(action[None])
            obs_old, r_old, term_old, trunc_old, info_old = old.step(action[None])
            obs, reward, terminated, truncated, _ = env.step(action)
            assert (r_new[0], term_new[0], trunc_new[0]) == (r_old[0], term_old[0], trunc_old[0])
            assert (r_new[0], term_new[0], trunc_new[0]) == (reward, terminated, truncated)
            stacked = stack.push(to_policy_units(obs, keys))
            if terminated or truncated:
                resets += 1
                final_new, final_old = final_observation(info_new, 0, keys), final_observation(info_old, 0, keys)
                _same(final_new, final_old)
                _same(to_policy_units(final_new, keys), stacked)
                obs, _ = env.reset()  # as the vector env's same-step autoreset does
                stacked = stack.reset(to_policy_units(obs, keys))
        assert resets == 2
    finally:
        new.close(), old.close(), env.close()
