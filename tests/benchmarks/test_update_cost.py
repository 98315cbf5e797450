"""Cost of one m3l minibatch update (PPO + MAE loss, backward, Adam step) on one core, per model size:
what a `--set` of the model's width or token grid costs before a run is started with it.

Run: pytest tests/benchmarks/test_update_cost.py --benchmark-only --benchmark-columns=mean,stddev,rounds
Per sample = mean / 128 (the `cpu` preset's batch, its MAE loss on 32 of the rows). Compare the
variants as ratios from one run.
"""

from dataclasses import replace

import pytest
import torch

from m3l_eval.models import get_method
from m3l_eval.train.ppo import model_spec
from m3l_eval.train.presets import preset

VARIANTS = {"cpu": {}, "dim128": {"dim": 128, "heads": 4, "mlp_dim": 256}, "grid8": {"grid": 8}}


@pytest.mark.parametrize("variant", list(VARIANTS))
def test_m3l_minibatch_update(benchmark, variant):
    torch.set_num_threads(1)
    cfg = replace(preset("cpu", "insertion", "m3l"), **VARIANTS[variant])
    agent = get_method("m3l").build(model_spec("m3l", cfg, action_dim=3, n_tactile=2, state_size=0))
    optimizer = torch.optim.Adam(agent.parameters(), lr=cfg.lr)
    g = torch.Generator().manual_seed(0)
    obs = {"image": torch.rand(cfg.batch_size, 4, 64, 64, 3, generator=g),
           "tactile": torch.randn(cfg.batch_size, 4, 6, 32, 32, generator=g)}
    actions = torch.randn(cfg.batch_size, 3, generator=g)

    def update():
        log_prob, entropy, value, mae_loss, _ = agent.evaluate_actions(obs, actions, cfg.mae_batch_size)
        loss = -log_prob.mean() + cfg.vf_coef * value.pow(2).mean() + mae_loss
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()

    benchmark.pedantic(update, rounds=5, iterations=1, warmup_rounds=1)
