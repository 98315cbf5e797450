"""The rollout storage hands the update exactly what the rollout put, laid out so the image stem reads
it without a copy; the allocator setting applies where it can and can be turned off."""

import numpy as np
import pytest
import torch
from gymnasium import spaces

from m3l_eval.models.tokens import image_channels_first
from m3l_eval.train.allocator import keep_freed_memory
from m3l_eval.train.checkpoint import obs_to_torch
from m3l_eval.train.rollout_storage import RolloutStorage

SPACE = spaces.Dict({"image": spaces.Box(0, 255, (4, 16, 16, 3), np.uint8),
                     "tactile": spaces.Box(-1.0, 1.0, (4, 6, 8, 8), np.float32),
                     "state": spaces.Box(-np.inf, np.inf, (5,), np.float32)})
STEPS, ENVS = 3, 2


def _filled():
    rng = np.random.default_rng(0)
    storage = RolloutStorage(STEPS, ENVS, SPACE, list(SPACE.spaces))
    put = []
    for step in range(STEPS):
        obs = {"image": rng.integers(0, 256, (ENVS, 4, 16, 16, 3), dtype=np.uint8),
               "tactile": rng.uniform(-1, 1, (ENVS, 4, 6, 8, 8)).astype(np.float32),
               "state": rng.normal(size=(ENVS, 5)).astype(np.float32)}
        storage.put(step, obs)
        put.append(obs)
    return storage, put


def test_a_minibatch_holds_what_each_step_put_in_the_rows_asked():
    storage, put = _filled()
    rows = np.array([5, 0, 3, 2])  # row = step * n_envs + env, in any order
    batch = storage.minibatch(rows)
    for key in SPACE.spaces:
        expected = np.stack([put[r // ENVS][key][r % ENVS] for r in rows])
        assert batch[key].shape == (4, *SPACE[key].shape)
        # floats are kept as float16, as before: equal to the put values at that precision
        np.testing.assert_array_equal(batch[key], expected.astype(batch[key].dtype))


def test_an_image_minibatch_reaches_the_stems_layout_without_a_copy():
    storage, _ = _filled()
    image = obs_to_torch(storage.minibatch(np.array([4, 1])), ["image"])["image"]
    stem_input = image_channels_first(image)
    assert stem_input.is_contiguous(memory_format=torch.channels_last)
    assert stem_input.data_ptr() == image.data_ptr()  # the same memory: nothing was copied


@pytest.mark.skipif(not __import__("sys").platform.startswith("linux"), reason="glibc's mallopt")
def test_the_allocator_setting_applies_on_linux_and_can_be_turned_off(monkeypatch):
    assert keep_freed_memory() is True
    monkeypatch.setenv("M3L_KEEP_FREED_MEMORY", "0")
    assert keep_freed_memory() is False
