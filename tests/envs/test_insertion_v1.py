"""m3l_eval/Insertion-v1: a peg pressed down beside the hole still slides toward it (as in the authors'
environment), the grasp stays firm, and v0 is left as it was.

The oracle thresholds are the authors' Insertion-v0 on the same 30 seeds (straight down 9/30, down then
align 11/30, align then down 30/30; docs/design-notes.md, "Insertion-v1"), and 90 % for the expert.
"""

import gymnasium as gym
import numpy as np
import pytest

from m3l_eval.envs import get_task
from m3l_eval.envs import insertion_scene as scene
from m3l_eval.envs.insertion_oracles import run_oracle

EPISODES = 30


@pytest.mark.parametrize("oracle, at_least", [
    ("straight down", 9),
    ("down, then align", 11),
    ("align, then down", 29),
    ("expert", 27),
])
def test_v1_oracles_reach_the_reference_rates(oracle, at_least):
    assert sum(run_oracle(oracle, "insertion_v1", EPISODES)) >= at_least


def test_a_policy_blind_to_the_hole_stays_well_below_one_that_sees_it():
    # The same Gaussian noise around a mean that ignores the observation (the middle of the hole's
    # range) and around one over the true hole: if the task ever stopped needing the hole's position
    # (a wider hole, a stronger slide), the two would meet. Seeds 0-19: 8 blind, 20 over the hole.
    blind = sum(run_oracle("blind Gaussian policy", "insertion_v1", 20))
    sees = sum(run_oracle("Gaussian policy over the hole", "insertion_v1", 20))
    assert blind <= sees - 6, (blind, sees)


def test_on_v0_a_peg_pressed_down_early_stays_stuck():
    # What v1 changes: the same oracle on v0 (and v0 is unchanged by v1's arrival).
    assert sum(run_oracle("down, then align", "insertion", 10)) <= 1


def _press_beside_the_hole(task: str, seed: int, offset=(0.03, 0.0), steps: int = 100):
    """Hold the peg high over a point of the holder 30 mm off the hole, press it down there for
    `steps` steps, then pull it over the hole with z kept low. Returns (mm the peg crept up the pads
    while pressed, mm the peg then moved toward the hole)."""
    env = gym.make(get_task(task).env_id, obs_keys=("state",))
    u = env.unwrapped
    _, info = env.reset(seed=seed, options={"holder": "holder1"})
    hole = np.asarray(info["factors"]["hole_offset"])
    spot = hole + np.asarray(offset)
    grip_to_peg = u.gripper_position()[2] - u.peg_position()[2]
    for _ in range(60):
        env.step(u.action_for_target(np.array([spot[0], spot[1], 0.12])))
    for _ in range(steps):
        env.step(u.action_for_target(np.array([spot[0], spot[1], u.workspace_low[2]])))
    crept = (grip_to_peg - (u.gripper_position()[2] - u.peg_position()[2])) * 1e3
    before = np.linalg.norm(u.peg_position()[:2] - hole)
    for _ in range(60):
        env.step(u.action_for_target(np.array([hole[0], hole[1], u.workspace_low[2]])))
    moved = (before - np.linalg.norm(u.peg_position()[:2] - hole)) * 1e3
    env.close()
    return crept, moved


def test_a_pressed_peg_slides_on_v1_and_not_on_v0_while_the_grasp_holds():
    v1 = [_press_beside_the_hole("insertion_v1", seed) for seed in range(4)]
    v0 = [_press_beside_the_hole("insertion", seed) for seed in range(4)]
    assert np.median([m for _, m in v1]) > 15.0  # of the 30 mm to the hole
    assert np.median([m for _, m in v0]) < 8.0
    # The holder is slippery per contact pair, not by softening friction everywhere: the peg creeps
    # up the pads no more than on v0 (v0's hard cones were chosen for this: 0.6 mm).
    assert np.median([c for c, _ in v1]) < 1.0


def test_v1_builds_a_broad_block_and_slippery_pairs_and_v0_has_neither():
    v0, v1 = scene.build_model(dynamics=scene.V0), scene.build_model(dynamics=scene.V1)
    assert v0.npair == 0 and v0.nexclude == 0
    assert v1.npair > 0 and v1.nexclude == 9 * 3  # every peg against its own three holders
    assert np.allclose(v1.pair_friction[:, 0], 0.3)
    assert np.allclose(v1.pair_solreffriction, scene.V1.holder_friction[1])
    assert v0.opt.impratio == v1.opt.impratio == 10.0  # the grasp keeps its hard friction cones
    wall = v1.geom("holder_square_holder1_wall0").id
    assert v1.geom_size[wall][1] * 2 == pytest.approx(scene.V1.holder_wall_thickness)


def test_both_versions_are_registered_and_v1_is_the_default_name():
    assert get_task("insertion").env_id == "m3l_eval/Insertion-v0"
    assert get_task("insertion_v1").env_id == "m3l_eval/Insertion-v1"
    assert get_task("m3l_eval/Insertion-v1").name == "insertion_v1"
    env = gym.make("m3l_eval/Insertion-v1")
    assert env.unwrapped.workspace_low[2] == scene.V1.workspace_floor
    env.close()
