"""What does insertion ask of a policy? Checks that need no pixels, on either version of the task.

Constant absolute targets that know the hole (or, for the middle, do not), on the same episode seeds
for every oracle and version:
- straight down at once over the true hole;
- down first over the middle of the hole's range (60 steps), then x, y to the hole, z kept low: does
  a peg pressed down early still slide to the hole? (the reference's 11/30, v0's 0/30);
- held high for 40 steps over the hole, then down (align first, then down);
- the same with the hole known to N(0, 3 mm) per axis;
- a Gaussian policy (std 0.3 in action units) whose mean goes straight down over the true hole;
- the same policy blind, over the middle of the hole's range (what a policy that ignores its
  observation reaches by its noise alone);
- the scripted expert.
Optionally, the blind policy at other noise levels, and the shipped privileged policy told the hole
with a per-episode Gaussian error.

    python tools/insertion_oracles.py [--task insertion_v1] [--episodes 30] [--first-seed 0] [--sigmas 0 2 4]
    python tools/insertion_oracles.py --task insertion_v1 --episodes 100 --first-seed 2000000 \
        --blind-stds 0 0.2 0.3 0.4 0.5 0.7     # the blind floor on the model cards' seeds

Measured (30 episodes, seeds 0-29; docs/design-notes.md, "Insertion-v1"): the authors' Insertion-v0
9 / 11 / 30 / 10 / 13 of 30 on the first five; this project's v0 0 / 0 / 30 / 25 / 13; v1 30 / 23 /
30 / 28 / 29, and the expert 30/30 on both versions.
"""

from __future__ import annotations

import argparse

import gymnasium as gym
import numpy as np

import m3l_eval.envs  # noqa: F401  (registers the tasks)
from m3l_eval.envs import get_task
from m3l_eval.envs.insertion_oracles import ORACLES, run_oracle


def privileged_with_hole_error(policy_path: str, task: str, sigma_mm: float, episodes: int, first_seed: int) -> int:
    import torch

    from m3l_eval.train.checkpoint import load_agent

    agent, _ = load_agent(policy_path, expect_task=task)
    env = gym.make(get_task(task).env_id, obs_keys=("state",))
    rng, wins = np.random.default_rng(0), 0
    for ep in range(episodes):
        obs, info = env.reset(seed=first_seed + ep)
        error = rng.normal(0.0, sigma_mm / 1000.0, 2)
        for _ in range(env.spec.max_episode_steps):
            state = obs["state"].copy()
            state[-3:-1] += error  # the state ends with the hole's target position (x, y, z)
            with torch.no_grad():
                action = agent.act_mean({"state": torch.as_tensor(state[None, None])}).numpy()[0]
            obs, _, terminated, truncated, info = env.step(action)
            if terminated or truncated:
                break
        wins += bool(info["is_success"])
    env.close()
    return wins


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--task", action="append", help="insertion task(s) (default: insertion and insertion_v1)")
    parser.add_argument("--episodes", type=int, default=30)
    parser.add_argument("--first-seed", type=int, default=0)
    parser.add_argument("--sigmas", type=float, nargs="*", default=[], help="privileged policy's hole error (mm)")
    parser.add_argument("--policy", default="policies/insertion_v1-privileged-s0.safetensors")
    parser.add_argument("--blind-stds", type=float, nargs="*", default=[],
                        help="the blind Gaussian policy at these action stds only (skips the other oracles)")
    args = parser.parse_args()
    tasks = args.task or ["insertion", "insertion_v1"]
    print(f"episode seeds {args.first_seed}-{args.first_seed + args.episodes - 1}, successes of {args.episodes}:")
    print(f"  {'oracle':36s}" + "".join(f"{t:>14s}" for t in tasks))
    if args.blind_stds:
        for std in args.blind_stds:
            wins = [sum(run_oracle("blind Gaussian policy", t, args.episodes, args.first_seed, std=std)) for t in tasks]
            print(f"  {f'blind Gaussian policy, std {std:g}':36s}" + "".join(f"{w:>14d}" for w in wins), flush=True)
        return
    for oracle in ORACLES:
        wins = [sum(run_oracle(oracle, t, args.episodes, args.first_seed)) for t in tasks]
        print(f"  {oracle:36s}" + "".join(f"{w:>14d}" for w in wins), flush=True)
    for sigma in args.sigmas:
        for t in tasks[-1:]:
            wins = privileged_with_hole_error(args.policy, t, sigma, args.episodes, args.first_seed)
            print(f"  privileged told the hole +- {sigma:g} mm ({t}): {wins}/{args.episodes}", flush=True)


if __name__ == "__main__":
    main()
