"""The episode runner: one worker runs a chunk of episodes as a batch, one policy call per step.

A chunk is one policy, one task, one cell and a fixed run of episode seeds. Chunk boundaries are
fixed by the protocol's seed list and the batch size (an episode's batch is its position in that
list, so `--episodes` can change it), never by the number of workers, so every episode sees the
same batch whichever executor runs it, and results match bit for bit. A chunk runs on one torch
thread in a worker and in the parent alike, so the thread count cannot change a float sum either.
"""

from __future__ import annotations

import functools
import os
from dataclasses import dataclass

import gymnasium as gym
import numpy as np

from m3l_eval.envs import get_task
from m3l_eval.evaluate.frames import FrameStack, to_env_units, to_policy_units
from m3l_eval.evaluate.loading import PolicyOptions, load_policy
from m3l_eval.evaluate.protocol import Cell, Protocol
from m3l_eval.perturb.base import episode_rng
from m3l_eval.signals import check_signals
from m3l_eval.torch_threads import torch_threads


@dataclass(frozen=True)
class Chunk:
    policy_ref: str
    task: str
    protocol: Protocol
    cell: Cell
    seeds: tuple[int, ...]
    deterministic: bool = True
    options: PolicyOptions = PolicyOptions()  # how the policy is loaded (trust, labels): as in the parent


@dataclass(frozen=True)
class EpisodeResult:
    seed: int
    success: bool
    episode_return: float
    length: int
    realized: dict  # the task's echo of its reset options, each observation factor's description, and
    # the observation keys the policy reads (empty for built-ins, which read the simulator)


@functools.lru_cache(maxsize=8)
def _cached_policy(ref: str, task: str, options: PolicyOptions, stamp):
    return load_policy(ref, task=task, options=options)


def _policy(ref: str, task: str, options: PolicyOptions = PolicyOptions()):
    """A worker's policy, loaded once per file version: a checkpoint rewritten at the same path
    (a resumed training run) is loaded anew, never run with its old weights under its new digest."""
    try:
        stat = os.stat(ref)
        stamp = (stat.st_mtime_ns, stat.st_size, stat.st_ino)
    except OSError:
        stamp = None  # a built-in policy name or a Python reference
    return _cached_policy(ref, task, options, stamp)


_ENV_POOL: dict[tuple[str, tuple[str, ...]], list] = {}


def _envs(env_id: str, obs_keys: tuple[str, ...], n: int) -> list:
    """Environments reused across the chunks a worker runs (grasps stay settled, renderers open)."""
    pool = _ENV_POOL.setdefault((env_id, obs_keys), [])
    while len(pool) < n:
        pool.append(gym.make(env_id, obs_keys=obs_keys))
    return pool[:n]


def run_chunk(chunk: Chunk) -> list[EpisodeResult]:
    with torch_threads(1):  # one thread, as in a worker process
        return run_episodes(_policy(chunk.policy_ref, chunk.task, chunk.options), chunk.task, chunk.protocol,
                            chunk.cell, chunk.seeds, chunk.deterministic)


def run_episodes(policy, task: str, protocol: Protocol, cell: Cell, seeds, deterministic: bool = True
                 ) -> list[EpisodeResult]:
    """Run one batch of episodes (one per seed) of `policy` in `cell`, one policy call per step."""
    spec = get_task(task)
    obs_keys = tuple(policy.info.obs_keys) or ("image", "tactile")
    envs = _envs(spec.env_id, obs_keys, len(seeds))
    options = protocol.reset_options(cell, spec.name)
    # In the protocol's fixed order (ablations, then noise), whatever the design listed first.
    observation_axes = [(factor, level) for _, factor, level in protocol.observation_factors(cell)]
    described = protocol.describe(cell)

    n = len(envs)
    raw = policy.info.observations == "raw"  # the env's own arrays (one frame), else the toolkit's stacks
    stacks = [FrameStack(policy.info.frame_stack) for _ in range(n)]
    perturbations, policy_obs, realized = [], [], []
    for env, seed, stack in zip(envs, seeds, stacks):
        obs, info = env.reset(seed=int(seed), options=options)
        per_episode = [p for p in (f.perturbation(level, seed) for f, level in observation_axes) if p is not None]
        seen = to_policy_units(obs, obs_keys)
        for p in per_episode:
            seen = p.first(seen)
        perturbations.append(per_episode)
        policy_obs.append(stack.reset(seen))
        # What the policy reads, so a report can tell a factor on an unobserved modality from robustness.
        realized.append({"task": info.get("factors", {}), "observation": described,
                         "policy_observes": list(policy.info.obs_keys)})
    policy.bind(envs)
    rngs = [episode_rng(seed, "policy") for seed in seeds]

    returns = np.zeros(n)
    lengths = np.zeros(n, dtype=int)
    success = np.zeros(n, dtype=bool)
    active = list(range(n))
    while active:
        check_signals()  # Ctrl-C stops a long evaluation even when another thread caught it
        batch = {k: np.stack([policy_obs[i][k] for i in active]) for k in policy.info.obs_keys}
        if raw:
            batch = to_env_units(batch)
        actions = policy.act(batch, np.array(active), deterministic, rngs)
        still = []
        for row, i in enumerate(active):
            obs, reward, terminated, truncated, info = envs[i].step(actions[row])
            returns[i] += reward
            lengths[i] += 1
            if terminated or truncated:
                success[i] = bool(info.get("is_success", False))  # success as of the episode's last step
                continue
            seen = to_policy_units(obs, obs_keys)
            for p in perturbations[i]:
                seen = p.apply(seen)
            policy_obs[i] = stacks[i].push(seen)
            still.append(i)
        active = still
    return [EpisodeResult(int(s), bool(success[i]), float(returns[i]), int(lengths[i]), realized[i])
            for i, s in enumerate(seeds)]
