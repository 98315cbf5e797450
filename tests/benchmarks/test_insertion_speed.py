"""Insertion speed, v0 and v1 side by side, one env on one core: steps/s with image + touch at
64x64, and reset time. v1's explicit peg-holder pairs must cost no more than v0's dynamic contacts.

Run: pytest tests/benchmarks --benchmark-only --benchmark-columns=mean,stddev,ops,rounds
"""

import gymnasium as gym
import pytest
from speed import bench_resets, bench_steps


@pytest.fixture(scope="module", params=["m3l_eval/Insertion-v0", "m3l_eval/Insertion-v1"])
def env(request):
    env = gym.make(request.param)
    for peg in ("train", "heldout"):  # settle every grasp once, as a long run would have
        for seed in range(40):
            env.reset(seed=seed, options={"peg": peg})
    yield env
    env.close()


def test_step_image_and_touch(benchmark, env):
    bench_steps(benchmark, env)


def test_reset(benchmark, env):
    bench_resets(benchmark, env)
