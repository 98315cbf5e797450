"""A test-only task and policy for the CI gate's command-line tests: fast, no rendering.

`GateToy`: a point starts in [-1, 1]^2 and must end within 0.1 of the origin in 30 steps. A
`.gatepolicy` file holds one word: `good` steers to the origin (always succeeds), `bad` stands
still (almost never succeeds), `half` steers only on even episode seeds. The toy policy reads the
state only, so its protocol varies a scene factor on the physics (`toy_offset`: the start moves
by the level in x), which a gate cell may guard; vision noise could not act on it.
"""

from pathlib import Path

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from m3l_eval.envs import TASKS, TaskSpec, register_task
from m3l_eval.evaluate.loading import POLICY_LOADERS
from m3l_eval.evaluate.policies import Policy, PolicyInfo
from m3l_eval.perturb.base import FACTORS, Factor, as_number, register_factor


class GateToyEnv(gym.Env):
    def __init__(self, obs_keys=("state",)):
        self.obs_keys = tuple(obs_keys)
        self.observation_space = spaces.Dict({"state": spaces.Box(-np.inf, np.inf, (3,), np.float32)})
        self.action_space = spaces.Box(-1.0, 1.0, (2,), np.float32)

    def _obs(self):
        return {"state": np.array([*self.pos, self.seed_parity], dtype=np.float32)}

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.pos = self.np_random.uniform(-1, 1, 2)
        offset = float((options or {}).get("offset", 0.0))
        self.pos[0] += offset
        self.seed_parity = float((seed or 0) % 2)
        return self._obs(), {"is_success": False, "factors": {"offset": offset}}

    def step(self, action):
        self.pos = np.clip(self.pos + 0.1 * np.clip(action, -1, 1), -2, 2)
        d = float(np.linalg.norm(self.pos))
        return self._obs(), -d, False, False, {"is_success": d < 0.1}


if "gate_toy" not in TASKS:
    register_task(TaskSpec(name="gate_toy", env_id="m3l_eval_tests/GateToy-v0", entry_point=f"{__name__}:GateToyEnv",
                           max_episode_steps=30, description="test-only: reach the origin", reset_roles={}))


if "toy_offset" not in FACTORS:
    @register_factor("toy_offset")
    class ToyOffset(Factor):
        """Test-only scene factor: moves the toy's start by the level in x (physics, not rendering)."""

        kind = "scene"
        tasks = ("gate_toy",)
        default_level = 0.0

        def check_level(self, level):
            return as_number(level, "toy_offset")

        def option_targets(self, level):
            return frozenset({"toy offset"})

        def reset_options(self, level, task):
            return {} if self.is_default(level) else {"offset": self.check_level(level)}


class ToyPolicy(Policy):
    def __init__(self, path: Path):
        self.skill = path.read_text().strip()
        self.info = PolicyInfo(task="gate_toy", method=f"toy-{self.skill}", training_seed=0,
                               digest=f"toy:{self.skill}", obs_keys=("state",), source=str(path))

    def act(self, obs, active, deterministic, rngs):
        state = obs["state"][:, -1]
        steer = np.clip(-10.0 * state[:, :2], -1, 1)
        if self.skill == "good":
            return steer.astype(np.float32)
        if self.skill == "half":
            return (steer * (state[:, 2:3] == 0)).astype(np.float32)
        return np.zeros_like(steer, dtype=np.float32)


POLICY_LOADERS[".gatepolicy"] = ToyPolicy

TOY_PROTOCOL = """name = "toygate"
task = "gate_toy"
episodes = {episodes}
first_seed = 0

[axes.offset]
factor = "toy_offset"
levels = [0.1]
"""

TOY_VISION_PROTOCOL = """name = "toyvision"
task = "gate_toy"
episodes = {episodes}
first_seed = 0

[axes.noise]
factor = "gaussian_noise"
modality = "vision"
levels = [0.1]
"""


def write_policy(path, skill: str) -> str:
    Path(path).write_text(skill)
    return str(path)
