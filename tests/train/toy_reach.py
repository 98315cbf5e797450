"""A toy task for training tests: move a point to the origin. PPO learns it in seconds."""

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from m3l_eval.envs import TASKS, TaskSpec, register_task


class ToyReachEnv(gym.Env):
    def __init__(self, obs_keys=("state",)):
        self.obs_keys = tuple(obs_keys)
        full = {"state": spaces.Box(-np.inf, np.inf, (2,), np.float32),
                "image": spaces.Box(0, 255, (64, 64, 3), np.uint8),
                "tactile": spaces.Box(-np.inf, np.inf, (6, 32, 32), np.float32)}
        self.observation_space = spaces.Dict({k: full[k] for k in self.obs_keys})
        self.action_space = spaces.Box(-1.0, 1.0, (2,), np.float32)

    def _obs(self):
        out = {"state": self.pos.astype(np.float32), "image": np.zeros((64, 64, 3), np.uint8),
               "tactile": np.zeros((6, 32, 32), np.float32)}
        return {k: out[k] for k in self.obs_keys}

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.pos = self.np_random.uniform(-1, 1, 2)
        return self._obs(), {"is_success": False, "factors": {}}

    def step(self, action):
        self.pos = np.clip(self.pos + 0.1 * np.clip(action, -1, 1), -2, 2)
        d = float(np.linalg.norm(self.pos))
        return self._obs(), -d, False, False, {"is_success": d < 0.1}


if "toy_reach" not in TASKS:
    register_task(TaskSpec(name="toy_reach", env_id="m3l_eval_tests/ToyReach-v0",
                           entry_point=f"{__name__}:ToyReachEnv", max_episode_steps=50,
                           description="test-only: reach the origin", reset_roles={}))
