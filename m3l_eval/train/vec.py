"""Vectorised training environments: worker processes, frame stacking, same-step autoreset."""

from __future__ import annotations

import os

import gymnasium as gym
import numpy as np

from m3l_eval.evaluate.frames import FrameStackEnv


def _make(env_id: str, obs_keys: tuple[str, ...], frame_stack: int):
    def thunk():
        os.environ.setdefault("OMP_NUM_THREADS", "1")
        import m3l_eval  # noqa: F401  (a spawned worker must register the tasks itself)

        env = gym.make(env_id, obs_keys=obs_keys)
        return FrameStackEnv(env, frame_stack)  # the evaluation's stacker; a leading frame axis even for 1 frame
    return thunk


def make_vec_env(env_id: str, obs_keys: tuple[str, ...], n_envs: int, frame_stack: int):
    fns = [_make(env_id, obs_keys, frame_stack) for _ in range(n_envs)]
    mode = gym.vector.AutoresetMode.SAME_STEP  # the step that ends an episode returns the next one's start
    if n_envs == 1:
        return gym.vector.SyncVectorEnv(fns, autoreset_mode=mode)
    return gym.vector.AsyncVectorEnv(fns, context="spawn", autoreset_mode=mode)


def final_observation(infos: dict, i: int, keys) -> dict | None:
    """The last observation of env i's finished episode, from a same-step autoreset's infos."""
    if "final_obs" not in infos or not infos.get("_final_obs", np.zeros(i + 1, bool))[i]:
        return None
    final = infos["final_obs"]
    if isinstance(final, dict):
        return {k: final[k][i] for k in keys}
    return {k: final[i][k] for k in keys}


def final_info(infos: dict, i: int, key: str, default=None):
    if "final_info" not in infos:
        return default
    info = infos["final_info"]
    if isinstance(info, dict):
        mask = info.get(f"_{key}")
        if key in info and (mask is None or mask[i]):
            return info[key][i]
        return default
    return info[i].get(key, default) if info[i] is not None else default
