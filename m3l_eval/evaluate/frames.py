"""Observation plumbing between the env and the policy: units, perturbations, frame stacking."""

from __future__ import annotations

from collections import deque

import numpy as np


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
