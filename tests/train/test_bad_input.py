"""Bad input to training and checkpoints (the CLI audit's B1, B2, B5-B9, B13): one line, exit 2, and
nothing already stored lost. Checkpoints here are built, not trained, so every test is quick; the
CLI's training loop is replaced by a recorder wherever a test only checks what happens before it."""

import dataclasses
import json
import os
from dataclasses import replace

import pytest
import torch
from safetensors import safe_open
from safetensors.torch import load_file, save_file

import m3l_eval.train.checkpoint as checkpoint
from m3l_eval.cli import main
from m3l_eval.models import get_method
from m3l_eval.train.checkpoint import CheckpointError, load_agent, read_metadata, save_checkpoint
from m3l_eval.train.policy import load_checkpoint_policy
from m3l_eval.train.ppo import model_spec, train
from m3l_eval.train.presets import preset
from m3l_eval.train.run_files import paths_for

TINY = dict(n_envs=1, rollout=64, batch_size=32, epochs=1, eval_episodes=0, total_steps=64, checkpoint_every=64)


def _make_checkpoint(path, task="insertion", method="privileged", seed=0, action_dim=3, state_size=23):
    """A checkpoint as training writes one, of an untrained agent: insertion's privileged policy."""
    cfg = replace(preset("cpu", task, method), **TINY)
    spec = model_spec(method, cfg, action_dim, 0, state_size)
    agent = get_method(method).build(spec)
    obs_spec = {"keys": ["state"], "frame_stack": cfg.frame_stack, "shapes": {"state": [cfg.frame_stack, state_size]},
                "action_dim": action_dim}
    return save_checkpoint(path, agent, task=task, method=method, training_seed=seed, env_steps=64,
                           train_config={**cfg.to_dict(), "preset": "cpu"}, model_spec=spec, obs_spec=obs_spec)


def _rewrite(src, dst, metadata=None, tensors=None):
    """A copy of checkpoint `src` at `dst` with some metadata strings and tensors replaced."""
    with safe_open(str(src), framework="pt") as handle:
        meta = dict(handle.metadata())
    weights = load_file(str(src))
    meta.update(metadata or {})
    weights.update(tensors or {})
    save_file(weights, str(dst), metadata=meta)
    return dst


def _json(src, key, change):
    with safe_open(str(src), framework="pt") as handle:
        value = json.loads(handle.metadata()[key])
    change(value)
    return {key: json.dumps(value)}


def _one_line(capsys):
    captured = capsys.readouterr()
    err = captured.err.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in captured.err, captured.err
    return err


@pytest.fixture
def good(tmp_path):
    return _make_checkpoint(tmp_path / "good" / "insertion-privileged-s0.safetensors")


@pytest.fixture
def no_training(monkeypatch):
    """The CLI's call into the training loop, recorded instead of run."""
    import m3l_eval.train.ppo as ppo

    calls = []
    monkeypatch.setattr(ppo, "train", lambda task, method, seed, cfg, out, **kw: calls.append(cfg) or out)
    return calls


def _del(key):
    return lambda d: d.pop(key)


DAMAGED = {  # name -> (how the metadata or weights are changed, what the one line says)
    "bad_json": (lambda g: {"train_config": "{not json"}, "train_config is not valid JSON"),
    "bad_seed": (lambda g: {"training_seed": "abc"}, "training_seed 'abc' is not a non-negative integer"),
    "negative_steps": (lambda g: {"env_steps": "-5"}, "env_steps '-5' is not a non-negative integer"),
    "unknown_field": (lambda g: _json(g, "model_spec", lambda d: d.update(bogus=1)),
                      "model_spec has unknown field(s) bogus"),
    "missing_field": (lambda g: _json(g, "model_spec", _del("state_size")), "model_spec lacks state_size"),
    "zero_heads": (lambda g: _json(g, "model_spec", lambda d: d.update(heads=0)), "heads must be an integer"),
    "unknown_method": (lambda g: {"method": "nosuch"}, "checkpoint of method 'nosuch'"),
    "spec_method": (lambda g: _json(g, "model_spec", lambda d: d.update(method="e2e")),
                    "model_spec names method 'e2e'"),
    "obs_no_keys": (lambda g: _json(g, "obs_spec", _del("keys")), "obs_spec keys must be"),
    "obs_not_object": (lambda g: {"obs_spec": "[1, 2]"}, "obs_spec is not a JSON object"),
    "obs_frame_stack": (lambda g: _json(g, "obs_spec", lambda d: d.update(frame_stack=0)), "obs_spec frame_stack"),
}
WRONG_WEIGHTS = {  # metadata that reads, weights that do not fit it
    "wrong_shape": (lambda g: _json(g, "model_spec", lambda d: d.update(state_size=24)),
                    "weights do not match the privileged model"),
    "nan_weights": (lambda g: {}, "weights hold NaN or infinite values"),
    "other_task": (lambda g: {"task": "door"}, "outputs 3 action values, but task 'door' takes [6]"),
}


def _damaged(good, tmp_path, name):
    change, message = {**DAMAGED, **WRONG_WEIGHTS}[name]
    tensors = None
    if name == "nan_weights":
        tensors = {"actor_logstd": torch.full((3,), float("nan"))}
    folder = tmp_path / name
    folder.mkdir()
    return _rewrite(good, folder / "insertion-privileged-s0.safetensors", change(good), tensors), message


@pytest.mark.parametrize("name", sorted(DAMAGED))
def test_damaged_metadata_is_one_line_in_every_command_that_reads_checkpoints(good, tmp_path, capsys, no_training,
                                                                               name):
    bad, message = _damaged(good, tmp_path, name)
    with pytest.raises(CheckpointError, match=message.replace("(", r"\(").replace(")", r"\)")):
        read_metadata(bad)
    protocol = tmp_path / "p.toml"
    protocol.write_text('name = "p"\nepisodes = 1\n')
    commands = [["runs", str(bad)], ["card", str(bad), "--episodes", "1"],
                ["run", str(protocol), "--policy", str(bad), "--workers", "1", "--quiet",
                 "--store", str(tmp_path / "s.sqlite")],
                ["figures", "--store", str(tmp_path / "none.sqlite"), "--curves", str(bad)],
                ["train", "--task", "insertion", "--method", "privileged", "--out", str(bad), "--resume"]]
    before = bad.read_bytes()
    for argv in commands:
        assert main(argv) == 2, argv
        err = _one_line(capsys)
        assert str(bad) in err and message in err, (argv, err)
    assert bad.read_bytes() == before and not no_training


@pytest.mark.parametrize("name", sorted(WRONG_WEIGHTS))
def test_weights_that_do_not_fit_their_metadata_are_one_line(good, tmp_path, capsys, no_training, name):
    bad, message = _damaged(good, tmp_path, name)
    with pytest.raises(CheckpointError, match=message.replace("[", r"\[").replace("]", r"\]")):
        load_checkpoint_policy(bad)
    protocol = tmp_path / "p.toml"
    protocol.write_text('name = "p"\nepisodes = 1\n')
    for argv in (["card", str(bad), "--episodes", "1"],
                 ["run", str(protocol), "--policy", str(bad), "--workers", "1", "--quiet",
                  "--store", str(tmp_path / "s.sqlite")],
                 ["train", "--task", read_metadata(bad)["task"], "--method", "privileged", "--out", str(bad),
                  "--resume"]):
        assert main(argv) == 2, argv
        err = _one_line(capsys)
        assert str(bad) in err and message in err, (argv, err)
    assert not no_training


def test_model_sizes_the_weights_do_not_have_are_refused_before_the_model_is_built(good, tmp_path, monkeypatch):
    # The model is laid out on the meta device to compare shapes, so a header claiming huge layers
    # allocates nothing: the real build is never reached.
    bad = _rewrite(good, tmp_path / "huge.safetensors", _json(good, "model_spec", lambda d: d.update(hidden=[4096] * 2)))
    built = []
    real = get_method("privileged").build

    def recording(spec):
        built.append(torch.empty(0).device.type)  # the device new tensors go to while building
        return real(spec)

    stand_in = dataclasses.replace(get_method("privileged"), build=recording)
    monkeypatch.setattr(checkpoint, "get_method", lambda name: stand_in)
    with pytest.raises(CheckpointError, match=r"weights do not match .* e\.g\. actor_mean\.0\.weight: \[256, 256\] in the "
                                              r"file, \[4096, 256\] in the model"):
        load_agent(bad)
    assert built == ["meta"]


def test_an_unreadable_checkpoint_or_a_directory_is_named_as_such(good, tmp_path, capsys, monkeypatch):
    folder = tmp_path / "dir.safetensors"
    folder.mkdir()
    assert main(["runs", str(folder)]) == 2
    assert "is a directory" in _one_line(capsys)
    if os.geteuid() != 0:
        good.chmod(0)
    else:  # root reads any file: stand in for the permission check
        real_open = open

        def refusing(path, *args, **kwargs):
            if str(path) == str(good):
                raise PermissionError(13, "Permission denied", str(path))
            return real_open(path, *args, **kwargs)

        monkeypatch.setattr(checkpoint, "open", refusing, raising=False)
    try:
        for argv in (["runs", str(good)], ["card", str(good), "--episodes", "1"]):
            assert main(argv) == 2
            err = _one_line(capsys)
            assert f"{good}: cannot read the checkpoint (Permission denied)" in err, err
            assert "No such file" not in err
    finally:
        good.chmod(0o644)


def test_card_never_overwrites_a_readme_it_did_not_write(good, tmp_path, capsys):
    folder = good.parent
    (folder / "zz.safetensors").write_bytes(b"not a checkpoint")
    readme = folder / "README.md"
    readme.write_text("# my notes\n\nhand-written, precious\n")
    before = readme.read_bytes()
    assert main(["card", str(good), "--episodes", "1"]) == 0
    captured = capsys.readouterr()
    assert readme.read_bytes() == before
    assert (folder / "insertion-privileged-s0.md").is_file()  # the card itself is written
    assert "index: left" in captured.err and "did not write it" in captured.err
    assert len(captured.err.strip().splitlines()) == 1 and "Traceback" not in captured.err

    readme.unlink()  # no README: the index is written, with its marker, and the damaged file is skipped
    assert main(["card", str(good), "--episodes", "1"]) == 0
    captured = capsys.readouterr()
    lines = readme.read_text().splitlines()
    assert lines[0].startswith("<!-- generated by m3l-eval card") and lines[1] == "# Shipped policies"
    assert any(line.startswith("| [insertion-privileged-s0.safetensors]") for line in lines)
    assert "index: skipped zz.safetensors (not a policy checkpoint" in captured.err
    assert "Traceback" not in captured.err


def test_the_committed_policies_index_is_recognised_as_generated(tmp_path):
    from pathlib import Path

    from m3l_eval.train.model_card import is_generated_index, update_policy_index

    shipped = Path(__file__).resolve().parents[2] / "policies" / "README.md"
    assert is_generated_index(shipped)  # written before the marker: known by its title and table header
    legacy = tmp_path / "README.md"
    legacy.write_text(shipped.read_text())
    _make_checkpoint(tmp_path / "insertion-privileged-s0.safetensors")
    assert update_policy_index(tmp_path) == legacy
    regenerated = legacy.read_text()
    assert regenerated.splitlines()[0].startswith("<!-- generated by m3l-eval card")
    assert is_generated_index(legacy) and "| insertion | privileged | 0 |" in regenerated
    training = Path(__file__).resolve().parents[2] / "training" / "README.md"
    if training.is_file():
        assert not is_generated_index(training)  # hand-written: never the index


@pytest.mark.parametrize("present", ["best", "curve", "state", "best+curve"])
@pytest.mark.parametrize("resume", [False, True])
def test_train_refuses_where_files_of_a_run_lie_without_its_checkpoint(tmp_path, capsys, no_training, good,
                                                                       present, resume):
    out = tmp_path / "run.safetensors"
    paths = paths_for(out)
    contents = {"best": good.read_bytes(), "curve": b"env_steps,eval_success_rate\n0,0.5\n", "state": b"state"}
    for part in present.split("+"):
        paths[part].write_bytes(contents[part])
    before = {p: p.read_bytes() for p in paths.values() if p.exists()}
    argv = ["train", "--task", "insertion", "--method", "privileged", "--out", str(out)] + (["--resume"] if resume else [])
    assert main(argv) == 2
    err = _one_line(capsys)
    assert "give another --out" in err and paths[present.split("+")[0]].name in err
    assert {p: p.read_bytes() for p in paths.values() if p.exists()} == before and not no_training
    # The training loop refuses too, without deleting the best file or truncating the curve.
    cfg = replace(preset("cpu", "insertion", "privileged"), **TINY)
    with pytest.raises(CheckpointError, match="give another --out"):
        train("insertion", "privileged", 0, cfg, out, resume=resume, progress=False, log=lambda *_: None)
    assert {p: p.read_bytes() for p in paths.values() if p.exists()} == before


def test_train_with_a_checkpoint_there_needs_resume(good, capsys, no_training):
    assert main(["train", "--task", "insertion", "--method", "privileged", "--out", str(good)]) == 2
    assert "exists; pass --resume" in _one_line(capsys)
    folder = good.parent / "dir.safetensors"
    folder.mkdir()
    assert main(["train", "--task", "insertion", "--method", "privileged", "--out", str(folder)]) == 2
    assert "is a directory" in _one_line(capsys)
    assert not no_training


@pytest.mark.parametrize("pair, fragment", [
    ("lr=nan", "lr must be a finite number"), ("lr=inf", "lr must be a finite number"),
    ("lr=-1e-3", "lr must be positive"), ("gamma=nan", "gamma must be a finite number"),
    ("gamma=2", "gamma must lie in (0, 1]"), ("gamma=0", "gamma must lie in (0, 1]"),
    ("gae_lambda=5", "gae_lambda must lie in [0, 1]"), ("clip=-0.2", "clip must be positive"),
    ("max_grad_norm=0", "max_grad_norm must be positive"), ("vf_coef=-1", "vf_coef must be at least 0"),
    ("tactile_weight=-10", "tactile_weight must be a finite number of at least 0"),
    ("log_std_init=nan", "log_std_init must be a finite number"),
    ("heads=0", "heads must be an integer of at least 1"), ("decoder_heads=0", "decoder_heads must be"),
    ("depth=-1", "depth must be an integer of at least 1"), ("decoder_depth=0", "decoder_depth must be"),
    ("mlp_dim=0", "mlp_dim must be"), ("decoder_dim=0", "decoder_dim must be"), ("dim=-64", "dim must be"),
    ("stem_widths=1,2", "stem_widths must be three integers"), ("stem_widths=0,8,8", "stem_widths must be three"),
    ("batch_size=0", "batch_size must be at least 1"), ("mae_batch_size=0", "mae_batch_size 0 must lie in"),
    ("n_envs=0", "n_envs must be at least 1"), ("eval_every=0", "eval_every must be at least 1"),
    ("checkpoint_every=-1", "checkpoint_every must be at least 1"), ("eval_episodes=-1", "eval_episodes must be"),
])
def test_train_set_refuses_impossible_values_before_anything_starts(tmp_path, capsys, no_training, pair, fragment):
    out = tmp_path / "run.safetensors"
    assert main(["train", "--task", "door", "--method", "m3l", "--out", str(out), "--set", pair]) == 2
    err = _one_line(capsys)
    assert fragment in err and pair.split("=")[0] in err, err
    assert not no_training and not list(tmp_path.iterdir())


@pytest.mark.parametrize("pair", ["dim=128", "heads=4", "stem_widths=8,8,8", "frame_stack=2",
                                  "readout=flatten", "feature_norm=true", "stem_norm=true", "log_std_init=-1"])
def test_resume_refuses_a_set_that_changes_the_saved_model(good, capsys, no_training, pair):
    argv = ["train", "--task", "insertion", "--method", "privileged", "--out", str(good), "--resume", "--set", pair]
    assert main(argv) == 2
    err = _one_line(capsys)
    key = pair.split("=")[0]
    assert f"--set {key}" in err and "cannot change on --resume" in err and "--resume may change: " in err
    assert "lr" in err.split("--resume may change: ")[1]
    assert not no_training


def test_resume_may_change_a_training_value(good, capsys, no_training):
    assert main(["train", "--task", "insertion", "--method", "privileged", "--out", str(good), "--resume",
                 "--set", "lr=5e-4", "--set", "mask_ratio=0.9", "--set", "dim=64"]) == 0  # dim 64: the saved value
    assert no_training[-1].lr == 5e-4


def test_the_training_loop_refuses_a_resume_whose_model_differs(tmp_path):
    out = tmp_path / "run.safetensors"
    cfg = replace(preset("cpu", "insertion", "privileged"), **TINY)
    train("insertion", "privileged", 0, cfg, out, progress=False, log=lambda *_: None)
    before = out.read_bytes()
    with pytest.raises(CheckpointError, match="does not fit this config's"):
        train("insertion", "privileged", 0, replace(cfg, frame_stack=2, total_steps=128), out, resume=True,
              progress=False, log=lambda *_: None)
    assert out.read_bytes() == before


def test_a_damaged_training_state_is_one_line_on_resume(good, capsys, no_training):
    state = paths_for(good)["state"]
    state.write_bytes(b"garbage")
    assert main(["train", "--task", "insertion", "--method", "privileged", "--out", str(good), "--resume"]) == 2
    err = _one_line(capsys)
    assert f"{state}: training state is damaged" in err and "move it away" in err
    assert state.read_bytes() == b"garbage" and not no_training


@pytest.mark.parametrize("seed", ["-1", str(2 ** 32)])
def test_train_refuses_a_seed_out_of_range(tmp_path, capsys, no_training, seed):
    assert main(["train", "--task", "door", "--method", "privileged", "--seed", seed,
                 "--out", str(tmp_path / "x.safetensors")]) == 2
    assert "--seed must lie in [0, 2**32)" in _one_line(capsys)
    assert not no_training


def test_resume_of_another_task_method_or_seed_is_one_line_before_anything_starts(good, capsys, no_training):
    for argv, fragment in ((["--task", "door", "--method", "privileged"], "holds a run on task 'insertion'"),
                           (["--task", "insertion", "--method", "e2e"], "holds privileged seed 0, not e2e seed 0"),
                           (["--task", "insertion", "--method", "privileged", "--seed", "3"], "not privileged seed 3")):
        assert main(["train", *argv, "--out", str(good), "--resume"]) == 2
        assert fragment in _one_line(capsys)
    assert not no_training


@pytest.mark.parametrize("method", ["qi2023", "privileged"])
def test_stem_norm_is_refused_by_methods_without_token_stems(tmp_path, capsys, no_training, method):
    out = tmp_path / "run.safetensors"
    assert main(["train", "--task", "door", "--method", method, "--out", str(out), "--set", "stem_norm=true"]) == 2
    err = _one_line(capsys)
    assert "stem_norm" in err and method in err and not list(tmp_path.iterdir())


def _hold_in_another_process(out):
    """A process that holds the run at `out` as training does, until killed."""
    import subprocess
    import sys

    code = ("import sys, time\nfrom m3l_eval.train.run_lock import training_lock\n"
            f"with training_lock({str(out)!r}):\n    print('held', flush=True)\n    time.sleep(600)\n")
    holder = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    assert holder.stdout.readline().strip() == "held"
    return holder


@pytest.mark.skipif(not __import__("sys").platform.startswith("linux"), reason="flock")
def test_a_run_another_process_trains_is_refused_and_freed_when_that_process_dies(good, tmp_path, capsys):
    from m3l_eval.train.run_lock import trainer_of, training_lock

    paths = paths_for(good)
    paths["curve"].write_text("env_steps,eval_success_rate\n64,0.5\n")
    before = {p: p.read_bytes() for p in paths.values() if p.exists()}
    holder = _hold_in_another_process(good)
    try:
        argv = ["train", "--task", "insertion", "--method", "privileged", "--out", str(good), "--resume"]
        assert main(argv) == 2
        err = _one_line(capsys)
        assert f"is being trained now by process {holder.pid}" in err and "give another --out" in err
        # The training loop holds the lock itself, so a second one that got past the CLI's check is refused too.
        cfg = replace(preset("cpu", "insertion", "privileged"), **TINY)
        with pytest.raises(CheckpointError, match="is being trained now"):
            train("insertion", "privileged", 0, cfg, good, resume=True, progress=False, log=lambda *_: None)
        assert {p: p.read_bytes() for p in paths.values() if p.exists()} == before
    finally:
        holder.kill()  # SIGKILL: no clean-up runs, the lock file stays behind
        holder.wait()
    assert trainer_of(good) is None  # the kernel dropped the dead process's lock
    with training_lock(good):
        assert trainer_of(good) is not None
    assert trainer_of(good) is None


def test_train_into_a_folder_that_cannot_be_made_is_one_line(tmp_path, capsys):
    blocker = tmp_path / "not-a-folder"
    blocker.write_text("a file where the run's folder would go")
    out = blocker / "run.safetensors"
    assert main(["train", "--task", "insertion", "--method", "privileged", "--out", str(out), "--steps", "64"]) == 2
    assert f"cannot write {blocker / 'run.lock'}" in _one_line(capsys)
    assert blocker.read_text() == "a file where the run's folder would go"
