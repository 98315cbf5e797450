"""What does insertion ask of a policy? Two checks that need no pixels.

1. How well must the hole be known? The shipped privileged policy, told the hole's position with a
   per-episode Gaussian error (sigma per axis, mm), on the same episode seeds for every sigma.
2. Does it matter *when* the peg goes down? Constant absolute targets that know the hole exactly:
   straight to the hole and down at once; the same, but held high until step 40 (align first,
   then down); and down at once over the middle of the hole's range (not knowing it).

    python tools/insertion_oracles.py [--episodes 40] [--sigmas 0 2 3 4 6]

Session 6 (40 episodes each): errors of 0/2/3/4/6 mm gave 40/37/34/27/20 successes; straight down
2/40, align then down 40/40, down over the middle of the range 0/40.
"""

from __future__ import annotations

import argparse

import gymnasium as gym
import numpy as np
import torch

import m3l_eval.envs  # noqa: F401  (registers the tasks)
from m3l_eval.envs.experts import InsertionExpert
from m3l_eval.train.checkpoint import load_agent

FIRST_SEED = 95_000  # outside training resets and the model cards' seeds
ALIGN_STEPS = 40  # steps held high before going down: time for the gripper to get over the hole
HIGH_Z, LOW_Z = 0.12, 0.02  # the peg's tip above every holder; the bottom of the workspace


def privileged_with_hole_error(policy_path: str, sigma_mm: float, episodes: int) -> int:
    agent, _ = load_agent(policy_path, expect_task="insertion")
    env = gym.make("m3l_eval/Insertion-v0", obs_keys=("state",))
    rng, wins = np.random.default_rng(0), 0
    for ep in range(episodes):
        obs, info = env.reset(seed=FIRST_SEED + ep)
        error = rng.normal(0.0, sigma_mm / 1000.0, 2)
        for _ in range(300):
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


def constant_targets(mode: str, episodes: int) -> int:
    env = gym.make("m3l_eval/Insertion-v0", obs_keys=("state",))
    wins = 0
    for ep in range(episodes):
        _, info = env.reset(seed=FIRST_SEED + ep)
        x, y = info["factors"]["hole_offset"] if mode != "middle, down at once" else (0.025, 0.025)
        for t in range(300):
            z = HIGH_Z if mode == "align, then down" and t < ALIGN_STEPS else LOW_Z
            _, _, terminated, truncated, info = env.step(InsertionExpert.to_action(np.array([x, y, z])))
            if terminated or truncated:
                break
        wins += bool(info["is_success"])
    env.close()
    return wins


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--episodes", type=int, default=40)
    parser.add_argument("--sigmas", type=float, nargs="*", default=[0, 2, 3, 4, 6])
    parser.add_argument("--policy", default="policies/insertion-privileged-s0.safetensors")
    args = parser.parse_args()
    torch.set_num_threads(1)
    print(f"privileged policy told the hole with an error (episode seeds {FIRST_SEED}+, {args.episodes} each):")
    for sigma in args.sigmas:
        print(f"  sigma {sigma:g} mm per axis: {privileged_with_hole_error(args.policy, sigma, args.episodes)}"
              f"/{args.episodes}", flush=True)
    print("constant targets:")
    for mode in ("straight down at once", "align, then down", "middle, down at once"):
        print(f"  {mode}: {constant_targets(mode, args.episodes)}/{args.episodes}", flush=True)


if __name__ == "__main__":
    main()
