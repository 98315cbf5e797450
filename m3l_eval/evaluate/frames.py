"""Observation plumbing between the env and the policy: units, perturbations, frame stacking.

`FrameStack` is the toolkit's one frame stacker: the episode runner stacks the policy's (perturbed)
observations with it, and training stacks the env's with it through `FrameStackEnv`, a gymnasium
wrapper that replaces gymnasium's `FrameStackObservation` with the same observations bit for bit
(same values, dtypes, key order and space), including the first frames after a (same-step auto)reset.
"""

from __future__ import annotations

from collections import deque

import gymnasium as gym
import numpy as np
from gymnasium.vector.utils import batch_space


def to_policy_units(obs: dict[str, np.ndarray], keys) -> dict[str, np.ndarray]:
    """The env's observation in the units the policy sees: image float32 in [0, 1]."""
    out = {}
    for key in keys:
        value = obs[key]
        out[key] = value.astype(np.float32) / 255.0 if key == "image" else np.asarray(value, dtype=np.float32)
    return out


def to_env_units(batch: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """A batch of one-frame stacks (B, 1, ...) back in the env's own units, without the frame axis:
    image uint8 in 0-255 (a perturbed frame rounded; a clean one is the env's frame bit for bit)."""
    out = {}
    for key, value in batch.items():
        frame = value[:, -1]
        out[key] = np.clip(np.rint(frame * 255.0), 0, 255).astype(np.uint8) if key == "image" else frame
    return out


class FrameStack:
    """The last `n` observations per key, stacked on a new leading axis; reset repeats the first."""

    def __init__(self, n: int):
        self.n = n
        self.frames: dict[str, deque] = {}

    def reset(self, obs: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        self.frames = {k: deque([v] * self.n, maxlen=self.n) for k, v in obs.items()}
        return self.stacked()

    def push(self, obs: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        for k, v in obs.items():
            self.frames[k].append(v)
        return self.stacked()

    def stacked(self) -> dict[str, np.ndarray]:
        return {k: np.stack(list(frames)) for k, frames in self.frames.items()}


class FrameStackEnv(gym.Wrapper):
    """An env whose observations are the last `n` frames per key (`FrameStack`), with a leading frame
    axis even for one frame; reset repeats the first. Each frame is cast to its space's dtype, in the
    space's key order, as gymnasium's `FrameStackObservation` does."""

    def __init__(self, env: gym.Env, n: int):
        if not isinstance(env.observation_space, gym.spaces.Dict):
            raise TypeError(f"FrameStackEnv stacks dict observations, not {env.observation_space}")
        if n < 1:
            raise ValueError(f"frame stack must be >= 1, got {n}")
        super().__init__(env)
        self.observation_space = batch_space(env.observation_space, n=n)
        self.stack = FrameStack(n)

    def _observation(self, stacked: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        spaces = self.env.observation_space.spaces
        return {k: stacked[k].astype(space.dtype, copy=False) for k, space in spaces.items()}

    def reset(self, *, seed=None, options=None):
        obs, info = self.env.reset(seed=seed, options=options)
        return self._observation(self.stack.reset(obs)), info

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        return self._observation(self.stack.push(obs)), reward, terminated, truncated, info
