"""Scripted experts: read the simulator state, act like a perfect policy. Upper references for
reports and fixtures for tests (a policy that ignores vision, so vision factors cannot move it)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from m3l_eval.envs import door as door_task
from m3l_eval.envs import insertion as ins


class InsertionExpert:
    """Lift clear of the holder, align the peg (not the gripper) over the hole, then push it down.

    Aligning the peg's measured position compensates for wherever it sits in the grasp.
    """

    align_tolerance = 0.8e-3  # start descending when the peg is this close above the hole axis
    push_depth = 0.01  # command the gripper this far below the inserted pose, for a firm push

    def __init__(self, env):
        self.env = env.unwrapped

    def __call__(self, observation=None) -> np.ndarray:
        env = self.env
        peg, grip, target = env.peg_position(), env.gripper_position(), env.target
        holder = env.holder_styles[env.holder]
        error_xy = target[:2] - peg[:2]
        goal = grip.copy()
        goal[:2] = grip[:2] + error_xy
        clear_height = holder.base_height + holder.wall_height + 0.012  # peg tip above the walls
        if np.linalg.norm(error_xy) > self.align_tolerance and peg[2] > target[2] + 0.004:
            inside = peg[2] < holder.base_height + holder.wall_height
            if not inside:
                goal[2] = grip[2] + max(clear_height - peg[2], 0.0)
            else:
                # Already in the hole: keep pushing while re-centring; the walls guide the peg.
                goal[2] = grip[2] - (peg[2] - target[2]) - self.push_depth
        else:
            goal[2] = grip[2] - (peg[2] - target[2]) - self.push_depth
        return env.action_for_target(goal)

    @staticmethod
    def to_action(gripper_target: np.ndarray, env=None) -> np.ndarray:
        """The action for a gripper target: in `env`'s workspace (any version), or v0's."""
        if env is not None:
            return env.unwrapped.action_for_target(gripper_target)
        return ins.action_for_target(gripper_target)


class DoorExpert:
    """Press the lever down past the latch's release, then pull the door open along its arc.

    Stateless: the phase follows from the joint angles. The goal is the hand pose that holds the
    lever as designed at the wanted (hinge, handle) angles, led a little ahead of the door; the
    action moves the servo targets by a fraction of the hand's measured error (an integrating
    controller, so the lever spring's load leaves no lasting offset).
    """

    turn_to = door_task.LATCH_RELEASE + 0.3  # rad of lever turn to hold while pulling
    pull_when = door_task.LATCH_RELEASE + 0.15  # start pulling once the lever is this far down
    turn_lead = 0.25  # rad the lever goal leads its measured angle
    pull_lead = 0.1  # rad the hinge goal leads its measured angle
    gain = 0.5

    def __init__(self, env):
        self.env = env.unwrapped

    def __call__(self, observation=None) -> np.ndarray:
        env = self.env
        hinge, handle = env.hinge_angle(), env.handle_angle()
        if handle < self.pull_when and hinge < 0.02:
            goal = env.grasp_pose(hinge, min(handle + self.turn_lead, self.turn_to))
        else:
            goal = env.grasp_pose(hinge + self.pull_lead, self.turn_to)
        step = self.gain * (goal - env.gripper_pose()) / door_task.ACTION_SCALE
        return np.clip(step, -1.0, 1.0).astype(np.float32)


EXPERTS = {"insertion": InsertionExpert, "insertion_v1": InsertionExpert, "door": DoorExpert}


def scripted_observations(env, task: str, steps: int):
    """Yield the observations of up to `steps` steps of `task`'s expert on the freshly reset `env`
    (zero actions for a task without one), stopping when the episode ends: frames for figures."""
    expert = EXPERTS[task](env) if task in EXPERTS else None
    for _ in range(steps):
        action = expert() if expert is not None else np.zeros(env.action_space.shape, np.float32)
        obs, _, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            return
        yield obs


@dataclass(frozen=True)
class ExpertEpisode:
    seed: int
    success: bool
    length: int
    episode_return: float
    factors: dict


def run_expert_episodes(task: str, seeds, options: dict | None = None) -> list[ExpertEpisode]:
    """Run the task's scripted expert once per seed, with the same reset options every episode."""
    import gymnasium as gym

    from m3l_eval.envs.registry import get_task

    spec = get_task(task)
    if spec.name not in EXPERTS:
        raise KeyError(f"task {spec.name!r} has no scripted expert; available: {sorted(EXPERTS)}")
    env = gym.make(spec.env_id)
    expert = EXPERTS[spec.name](env)
    episodes = []
    try:
        for seed in seeds:
            _, info = env.reset(seed=int(seed), options=options)
            factors, total, length, done = info["factors"], 0.0, 0, False
            while not done:
                _, reward, terminated, truncated, info = env.step(expert())
                total += reward
                length += 1
                done = terminated or truncated
            episodes.append(ExpertEpisode(int(seed), bool(info["is_success"]), length, total, factors))
    finally:
        env.close()
    return episodes
