"""Training throughput of the `cpu` preset: env steps per second including the PPO+MAE updates.

Run: pytest tests/benchmarks/test_train_speed.py --benchmark-only --benchmark-columns=mean,rounds
Steps/s = 8192 / mean: two rollouts of 4,096 steps and their updates, no evaluations; the start
of the 8 env worker processes (~5 s) is inside the timing, as in any run.
"""

import itertools
from dataclasses import replace

import pytest

from m3l_eval.train.ppo import train
from m3l_eval.train.presets import preset

_runs = itertools.count()


@pytest.mark.parametrize("method", ["m3l", "e2e", "privileged"])
def test_train_cpu_preset(benchmark, tmp_path, method):
    cfg = replace(preset("cpu", "insertion", method), total_steps=8192, eval_every=10**9, checkpoint_every=10**9,
                  eval_episodes=0)

    def run():
        train("insertion", method, 0, cfg, tmp_path / f"{method}-{next(_runs)}.safetensors", progress=False,
              log=lambda *_: None)

    benchmark.pedantic(run, rounds=1, iterations=1)


# The egg from pixels (issue #24): the `cpu` preset's model with its own PPO, and with the PPO values
# the egg's state policy learned with (the paper's Table 1: batch 512, 10 epochs, lr 1e-4; its rollout
# of 32,768 is cut to 8,192 here, which leaves the cost per env step unchanged). Steps/s = 8192 / mean.
_EGG_PPO = {"cpu": {}, "paper-ppo": dict(rollout=8192, batch_size=512, epochs=10, lr=1e-4)}


@pytest.mark.parametrize("ppo", list(_EGG_PPO))
def test_train_egg_from_pixels(benchmark, tmp_path, ppo):
    cfg = replace(preset("cpu", "hand_egg", "m3l"), total_steps=8192, eval_every=10**9, checkpoint_every=10**9,
                  eval_episodes=0, **_EGG_PPO[ppo])

    def run():
        train("hand_egg", "m3l", 0, cfg, tmp_path / f"egg-{ppo}-{next(_runs)}.safetensors", progress=False,
              log=lambda *_: None)

    benchmark.pedantic(run, rounds=1, iterations=1)
