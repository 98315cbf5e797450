"""Where a rollout's observations wait for its update, laid out for the update's reads.

Stacked images, (F, H, W, 3) per observation, are kept frame-inside-pixel: (H, W, F, 3) in memory.
That is the channels-last layout the image stems convolve (`tokens.image_channels_first`), so a
minibatch reaches the first convolution without a copy. The minibatch is handed out with its
logical shape (B, F, H, W, 3) as a strided view; its values are the same either way. Why: the
copy into that layout was a fifth of an egg update (a 512-row minibatch, measured: 0.5 of 2.1 s).
"""

from __future__ import annotations

import numpy as np
from gymnasium import spaces


def storage_dtype(dtype):
    """uint8 stays uint8; float32 observations are kept as float16 (half the memory of a rollout)."""
    return np.uint8 if dtype == np.uint8 else (np.float16 if dtype == np.float32 else dtype)


def _is_stacked_image(box: spaces.Box) -> bool:
    return box.dtype == np.uint8 and len(box.shape) == 4 and box.shape[-1] == 3


class RolloutStorage:
    """Observations of `num_steps` x `n_envs` steps, per key of `keys`."""

    def __init__(self, num_steps: int, n_envs: int, space: spaces.Dict, keys):
        self.keys = list(keys)
        self._memory, self._logical = {}, {}
        for key in self.keys:
            box = space[key]
            dtype = storage_dtype(box.dtype)
            if _is_stacked_image(box):
                f, h, w, c = box.shape
                memory = np.zeros((num_steps * n_envs, h, w, f, c), dtype=dtype)
                self._logical[key] = (0, 3, 1, 2, 4)  # (B, H, W, F, 3) memory -> (B, F, H, W, 3)
            else:
                memory = np.zeros((num_steps * n_envs, *box.shape), dtype=dtype)
                self._logical[key] = tuple(range(memory.ndim))
            self._memory[key] = memory
        self.n_envs = n_envs

    def put(self, step: int, obs: dict[str, np.ndarray]) -> None:
        """Store the `n_envs` observations of rollout step `step` (rows step * n_envs ...)."""
        rows = slice(step * self.n_envs, (step + 1) * self.n_envs)
        for key in self.keys:
            self._memory[key][rows].transpose(self._logical[key])[...] = obs[key]

    def minibatch(self, idx: np.ndarray) -> dict[str, np.ndarray]:
        """The observations of flat rows `idx` (row = step * n_envs + env), logical shapes."""
        return {key: self._memory[key][idx].transpose(self._logical[key]) for key in self.keys}
