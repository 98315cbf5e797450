"""Training throughput of the `cpu` preset: env steps per second including the PPO+MAE updates.

Run: pytest tests/benchmarks/test_train_speed.py --benchmark-only --benchmark-columns=mean,rounds
Steps/s = 8192 / mean: 8,192 env steps and their updates (two rollouts of 4,096; egg-paper-ppo one
of 8,192), no evaluations; the start of the 8 env worker processes (~5 s) is inside the timing, as
in any run.
"""

import itertools
from dataclasses import replace

import pytest

from m3l_eval.train.ppo import train
from m3l_eval.train.presets import preset

_runs = itertools.count()


# The egg from pixels (issue #24): the `cpu` preset's model with its own PPO, and with the PPO values
# the egg's state policy learned with (the paper's Table 1: batch 512, 10 epochs, lr 1e-4; its rollout
# of 32,768 is cut to 8,192 here, which leaves the cost per env step unchanged).
_EGG_PAPER_PPO = dict(rollout=8192, batch_size=512, epochs=10, lr=1e-4)
CASES = {"m3l": ("insertion", "m3l", {}), "e2e": ("insertion", "e2e", {}), "privileged": ("insertion", "privileged", {}),
         "egg-cpu": ("hand_egg", "m3l", {}), "egg-paper-ppo": ("hand_egg", "m3l", _EGG_PAPER_PPO)}


@pytest.mark.parametrize("case", list(CASES))
def test_train_cpu_preset(benchmark, tmp_path, case):
    task, method, overrides = CASES[case]
    cfg = replace(preset("cpu", task, method), total_steps=8192, eval_every=10**9, checkpoint_every=10**9,
                  eval_episodes=0, **overrides)

    def run():
        train(task, method, 0, cfg, tmp_path / f"{case}-{next(_runs)}.safetensors", progress=False,
              log=lambda *_: None)

    benchmark.pedantic(run, rounds=1, iterations=1)
