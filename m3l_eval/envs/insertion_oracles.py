"""Scripted oracles for insertion: constant absolute targets that know the hole (or, for the middle of its
range, do not), a Gaussian policy around one, and the expert. They ask what the task demands of a
policy without pixels, and compare the task's versions with each other and with the authors'
environment on the same seeds (`tools/insertion_oracles.py` prints them; tests pin them on v1).

- straight down at once over the true hole;
- down first over the middle of the hole's range (60 steps), then x, y to the hole with z kept low:
  does a peg pressed down early still slide to the hole?
- held high for 40 steps over the hole, then down (align first, then down);
- the same with the hole known to N(0, 3 mm) per axis;
- a Gaussian policy (std 0.3 in action units) whose mean goes straight down over the true hole;
- the same Gaussian policy blind: its mean goes straight down over the middle of the range, so it
  ignores the observation, and any success is the noise's search (the floor a policy that does not
  see the hole reaches; its std can be chosen);
- the scripted expert.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np

from m3l_eval.envs.experts import InsertionExpert
from m3l_eval.envs.registry import get_task

MIDDLE_XY = (0.025, 0.025)  # the middle of the hole offset's range U[0, 0.05]
DOWN_FIRST_STEPS = 60  # down-then-align: steps pressed down over the middle before moving to the hole
ALIGN_STEPS = 40  # align-then-down: steps held high, time for the gripper to get over the hole
HIGH_Z = 0.12  # gripper z with the peg's tip above every holder
HOLE_ERROR_M = 3e-3  # the noisy oracle's error per axis
GAUSS_STD = 0.3  # the Gaussian policy's std per action dimension

ORACLES = ("straight down", "down, then align", "align, then down", "align to hole +- 3 mm, then down",
           "Gaussian policy over the hole", "blind Gaussian policy", "expert")


def _target(oracle: str, t: int, hole: np.ndarray, error: np.ndarray, low_z: float) -> np.ndarray:
    if oracle == "straight down":
        return np.array([hole[0], hole[1], low_z])
    if oracle == "down, then align":
        xy = MIDDLE_XY if t < DOWN_FIRST_STEPS else hole
        return np.array([xy[0], xy[1], low_z])
    if oracle == "align, then down":
        return np.array([hole[0], hole[1], HIGH_Z if t < ALIGN_STEPS else low_z])
    if oracle == "align to hole +- 3 mm, then down":
        return np.array([hole[0] + error[0], hole[1] + error[1], HIGH_Z if t < ALIGN_STEPS else low_z])
    raise ValueError(f"unknown oracle {oracle!r}; available: {ORACLES}")


def run_oracle(oracle: str, task: str = "insertion_v1", episodes: int = 30, first_seed: int = 0,
               std=GAUSS_STD) -> list[bool]:
    """Per episode (seeds first_seed, first_seed + 1, ...): did the oracle insert the peg? `std`: the
    Gaussian policies' action noise, one number or one per action dimension."""
    env = gym.make(get_task(task).env_id, obs_keys=("state",))
    u = env.unwrapped
    rng = np.random.default_rng(0)  # the noisy and Gaussian oracles' draws, the same for every version
    outcomes = []
    for episode in range(episodes):
        _, info = env.reset(seed=first_seed + episode)
        hole = np.asarray(info["factors"]["hole_offset"])
        error = rng.normal(0.0, HOLE_ERROR_M, 2)
        expert = InsertionExpert(env)
        for t in range(env.spec.max_episode_steps):
            if oracle == "expert":
                action = expert()
            elif oracle in ("Gaussian policy over the hole", "blind Gaussian policy"):
                xy = hole if oracle == "Gaussian policy over the hole" else MIDDLE_XY
                mean = u.action_for_target(np.array([xy[0], xy[1], u.workspace_low[2]]))
                action = mean + rng.normal(0.0, np.asarray(std, dtype=float), 3).astype(np.float32)
            else:
                action = u.action_for_target(_target(oracle, t, hole, error, u.workspace_low[2]))
            _, _, terminated, truncated, info = env.step(action)
            if terminated or truncated:
                break
        outcomes.append(bool(info["is_success"]))
    env.close()
    return outcomes
