"""The training config's rules called directly (m3l_eval.train.config): `--set` values typed by the
TrainConfig fields, the resume rules, and ConfigError with the line the CLI prints."""

from dataclasses import replace

import pytest

from m3l_eval.models import get_method
from m3l_eval.train.checkpoint import save_checkpoint
from m3l_eval.train.config import ConfigError, parse_overrides, prepare_run, resumed_config
from m3l_eval.train.ppo import model_spec
from m3l_eval.train.presets import preset

TINY = dict(n_envs=1, rollout=64, batch_size=32, epochs=1, eval_episodes=0, total_steps=64, checkpoint_every=64)


def _checkpoint(path, seed=0):
    """An untrained insertion privileged agent saved as training saves one."""
    cfg = replace(preset("cpu", "insertion", "privileged"), **TINY)
    spec = model_spec("privileged", cfg, 3, 0, 23)
    agent = get_method("privileged").build(spec)
    obs_spec = {"keys": ["state"], "frame_stack": cfg.frame_stack, "shapes": {"state": [cfg.frame_stack, 23]},
                "action_dim": 3}
    save_checkpoint(path, agent, task="insertion", method="privileged", training_seed=seed, env_steps=64,
                    train_config={**cfg.to_dict(), "preset": "cpu"}, model_spec=spec, obs_spec=obs_spec)
    return path, cfg


def test_set_values_take_the_type_of_their_field():
    values = parse_overrides(["batch_size=256", "lr=1e-3", "stem_widths=(8,16,16)", "mae_batch_size=None",
                              "norm_reward=FALSE", "readout=flatten"])
    assert values == {"batch_size": 256, "lr": 1e-3, "stem_widths": (8, 16, 16), "mae_batch_size": None,
                      "norm_reward": False, "readout": "flatten"}
    assert parse_overrides([]) == {}


@pytest.mark.parametrize("pair, message", [
    ("batch=3", "--set 'batch=3': expected KEY=VALUE with KEY one of "),
    ("lr", "expected KEY=VALUE"),
    ("total_steps=9", "(total steps: --steps)"),
    ("lr=fast", "--set 'lr=fast': lr takes a value like 0.0001"),
    ("norm_reward=yes", "norm_reward takes a value like True"),
    ("lr=inf", "--set 'lr=inf': lr must be a finite number, got inf"),
])
def test_a_bad_set_value_is_a_config_error(pair, message):
    with pytest.raises(ConfigError) as info:
        parse_overrides([pair])
    assert message in str(info.value)


def test_prepare_run_checks_the_values_in_the_commands_order(tmp_path):
    out = tmp_path / "run.safetensors"
    setup = prepare_run("insertion", "privileged", 3, out=out, sets=["lr=2e-3"], steps=128)
    assert (setup.task, setup.out, setup.preset_name, setup.note) == ("insertion", out, "cpu", None)
    assert (setup.cfg.lr, setup.cfg.total_steps) == (2e-3, 128)
    for kwargs, message in [
        (dict(task="juggling"), "unknown task 'juggling'"),
        (dict(preset_name="gpu"), "unknown preset 'gpu'; available: paper, cpu"),
        (dict(seed=2 ** 32), "--seed must lie in [0, 2**32), got 4294967296"),
        (dict(out=tmp_path / "run.pt"), "--out must end in .safetensors"),
        (dict(sets=["batch_size=99999"]), "training config: batch_size 99999 exceeds the rollout"),
        (dict(method="privileged", sets=["readout=flatten"]), "--method privileged offers readout mean only"),
        (dict(method="frozen"), "--method frozen needs --encoder PATH"),
    ]:
        values = {"task": "insertion", "method": "m3l", "seed": 0, "out": out, **kwargs}
        with pytest.raises(ConfigError) as info:
            prepare_run(values.pop("task"), values.pop("method"), values.pop("seed"), **values)
        assert message in str(info.value), (kwargs, str(info.value))


def test_a_resumed_run_keeps_its_config_and_its_model(tmp_path):
    out, saved = _checkpoint(tmp_path / "run.safetensors", seed=2)
    today = preset("cpu", "insertion", "privileged")
    cfg, preset_name, note = resumed_config(out, today, 256, {"lr": 5e-4}, "insertion", "privileged", 2)
    assert (cfg.rollout, cfg.total_steps, cfg.lr, preset_name) == (saved.rollout, 256, 5e-4, "cpu")
    assert note.startswith("resuming with the run's own config, not today's preset: ") and "rollout 64" in note
    with pytest.raises(ConfigError, match=r"--set dim: a resumed run keeps its saved model \(dim "):
        resumed_config(out, today, None, {"dim": saved.dim * 2}, "insertion", "privileged", 2)
    with pytest.raises(ConfigError, match="holds a run on task 'insertion', not 'door'"):
        resumed_config(out, today, None, {}, "door", "privileged", 2)
    with pytest.raises(ConfigError, match="holds privileged seed 2, not privileged seed 3"):
        resumed_config(out, today, None, {}, "insertion", "privileged", 3)
    # Through prepare_run: --resume picks the saved run up, the same rules apply.
    setup = prepare_run("insertion", "privileged", 2, out=out, resume=True)
    assert (setup.cfg.rollout, setup.preset_name) == (saved.rollout, "cpu") and setup.note
