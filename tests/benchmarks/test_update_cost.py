"""Cost of one m3l minibatch update (PPO + MAE loss, backward, Adam step) on one core, per model size:
what a `--set` of the model's width or token grid costs before a run is started with it.

Run: pytest tests/benchmarks/test_update_cost.py --benchmark-only --benchmark-columns=mean,stddev,rounds
Per sample = mean / 128 (the `cpu` preset's batch, its MAE loss on 32 of the rows). Compare the
variants as ratios from one run. On a machine with a CUDA GPU, `-k gpu` times the `paper` and `cpu`
presets' updates there (skipped elsewhere).
"""

from dataclasses import replace

import pytest
import torch

from m3l_eval.models import get_method
from m3l_eval.train.ppo import model_spec
from m3l_eval.train.presets import preset

VARIANTS = {"cpu": {}, "dim128": {"dim": 128, "heads": 4, "mlp_dim": 256}, "grid8": {"grid": 8}}


def _update(cfg, device: str = "cpu"):
    """One minibatch update of a fresh cpu-or-paper-sized m3l agent on random inputs, as a callable."""
    agent = get_method("m3l").build(model_spec("m3l", cfg, action_dim=3, n_tactile=2, state_size=0)).to(device)
    optimizer = torch.optim.Adam(agent.parameters(), lr=cfg.lr)
    g = torch.Generator().manual_seed(0)
    obs = {"image": torch.rand(cfg.batch_size, 4, 64, 64, 3, generator=g).to(device),
           "tactile": torch.randn(cfg.batch_size, 4, 6, 32, 32, generator=g).to(device)}
    actions = torch.randn(cfg.batch_size, 3, generator=g).to(device)

    def update():
        log_prob, entropy, value, mae_loss, _ = agent.evaluate_actions(obs, actions, cfg.mae_batch_size)
        loss = -log_prob.mean() + cfg.vf_coef * value.pow(2).mean() + mae_loss
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        if device == "cuda":
            torch.cuda.synchronize()  # time the work, not its launch
    return update


@pytest.mark.parametrize("variant", list(VARIANTS))
def test_m3l_minibatch_update(benchmark, variant):
    torch.set_num_threads(1)
    benchmark.pedantic(_update(replace(preset("cpu", "insertion", "m3l"), **VARIANTS[variant])),
                       rounds=5, iterations=1, warmup_rounds=1)


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA GPU")
@pytest.mark.parametrize("preset_name", ["paper", "cpu"])
def test_m3l_minibatch_update_on_gpu(benchmark, preset_name):
    """The same update on a GPU at each preset's own batch (paper: 512 rows, the MAE on all of them),
    to size a GPU run: per sample = mean / batch_size."""
    benchmark.pedantic(_update(preset(preset_name, "insertion", "m3l"), "cuda"), rounds=10, iterations=1,
                       warmup_rounds=2)
