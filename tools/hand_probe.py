"""How close does an in-hand rotation policy get to its target? (issue #24: a policy at 0 % success)

Runs a hand checkpoint (the state policy or a pixel one) with its mean action on N in-domain resets,
beside two references on the same seeds, zero action and uniform random actions, and prints each
one's rotation error (the task's success measure, the reference's arccos(2 w^2 - 1), in rad) at the
start, its smallest over the episode and at the end, and how many episodes ever came within 0.1 rad
(success), 0.2, 0.3 and 0.5 rad. A policy that learns should first move these minima down.

    python tools/hand_probe.py training/hand_egg-privileged-s0.safetensors [--episodes 30] [--first-seed 2000000]
"""

from __future__ import annotations

import argparse

import gymnasium as gym
import numpy as np

import m3l_eval.envs  # noqa: F401  (registers the tasks)
from m3l_eval.envs import get_task
from m3l_eval.evaluate import load_policy
from m3l_eval.evaluate.frames import FrameStack, to_policy_units

THRESHOLDS = (0.1, 0.2, 0.3, 0.5)


def errors_of(task: str, seeds, act, obs_keys=("state",)) -> np.ndarray:
    """(episodes, steps + 1) rotation errors; `act(obs, t, rng) -> action` (obs in the env's units;
    an `act` with a `reset(obs)` is told each episode's first observation)."""
    env = gym.make(get_task(task).env_id, obs_keys=obs_keys)
    rows = []
    for seed in seeds:
        obs, info = env.reset(seed=int(seed))
        rng = np.random.default_rng(int(seed))
        errors = [info["rotation_error"]]
        if hasattr(act, "reset"):
            act.reset(obs)
        for t in range(env.spec.max_episode_steps):
            obs, _, terminated, truncated, info = env.step(act(obs, t, rng))
            errors.append(info["rotation_error"])
            if terminated or truncated:
                break
        rows.append(errors + [errors[-1]] * (env.spec.max_episode_steps + 1 - len(errors)))
    env.close()
    return np.asarray(rows, dtype=float)


class CheckpointActor:
    """The checkpoint's mean action, fed its own frame stack (as the episode runner feeds it)."""

    def __init__(self, path: str):
        self.policy = load_policy(path)
        self.obs_keys = tuple(self.policy.info.obs_keys)
        self.stack = FrameStack(self.policy.info.frame_stack)

    def reset(self, obs):
        self.policy.bind([None])
        self.last = self.stack.reset(to_policy_units(obs, self.obs_keys))

    def __call__(self, obs, t, rng):
        if t > 0:
            self.last = self.stack.push(to_policy_units(obs, self.obs_keys))
        batch = {k: v[None] for k, v in self.last.items()}
        return self.policy.act(batch, np.array([0]), True, [rng])[0]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("checkpoint")
    parser.add_argument("--episodes", type=int, default=30)
    parser.add_argument("--first-seed", type=int, default=2_000_000)
    args = parser.parse_args()
    actor = CheckpointActor(args.checkpoint)
    task = actor.policy.info.task
    seeds = range(args.first_seed, args.first_seed + args.episodes)
    probe_env = gym.make(get_task(task).env_id, obs_keys=("state",))
    space = probe_env.action_space
    probe_env.close()

    def zero_act(obs, t, rng):
        return np.zeros(space.shape, dtype=np.float32)

    def random_act(obs, t, rng):
        return rng.uniform(space.low, space.high).astype(np.float32)

    print(f"{task}, {args.episodes} episodes from seed {args.first_seed}; rotation error in rad")
    print("| policy | start (median) | smallest in the episode: median, best | end (median) | "
          + " | ".join(f"ever < {t}" for t in THRESHOLDS) + " |")
    print("|---|---|---|---|" + "---|" * len(THRESHOLDS))
    for name, act, keys in (("checkpoint, mean action", actor, actor.obs_keys), ("zero action", zero_act, ("state",)),
                            ("random", random_act, ("state",))):
        err = errors_of(task, seeds, act, keys)
        smallest = err[:, 1:].min(1)
        ever = " | ".join(f"{int((smallest < t).sum())}/{len(err)}" for t in THRESHOLDS)
        print(f"| {name} | {np.median(err[:, 0]):.2f} | {np.median(smallest):.2f}, {smallest.min():.2f} | "
              f"{np.median(err[:, -1]):.2f} | {ever} |")


if __name__ == "__main__":
    main()
