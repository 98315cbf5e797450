"""Training end to end on small settings: it learns, checkpoints round-trip, resume continues."""

import csv
import json
from datetime import datetime, timedelta, timezone
from dataclasses import replace

import numpy as np
import pytest
import torch
from safetensors.torch import save_file

from m3l_eval.cli import main
from m3l_eval.evaluate import load_policy
from m3l_eval.train.checkpoint import CheckpointError, load_agent, obs_to_torch, read_metadata
from m3l_eval.train.ppo import paths_for, train
from m3l_eval.train.presets import preset

SMALL = dict(n_envs=2, rollout=256, batch_size=64, epochs=2, dim=32, depth=1, heads=2, mlp_dim=64, decoder_dim=32,
             decoder_depth=1, decoder_heads=2, decoder_mlp_dim=64, stem_widths=(8, 16, 16), grid=4, frame_stack=2,
             eval_episodes=2, eval_every=512, checkpoint_every=256)


def _curve(out):
    with open(paths_for(out)["curve"]) as handle:
        return list(csv.DictReader(handle))


@pytest.fixture
def default_sigint():
    """Python's own Ctrl-C handler for the test, even where the runner was started with SIGINT
    ignored (a background job): training leaves an ignored SIGINT ignored."""
    import signal

    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    yield
    signal.signal(signal.SIGINT, previous)


@pytest.fixture(scope="module")
def m3l_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("m3l") / "insertion-m3l-s0.safetensors"
    cfg = replace(preset("cpu", "insertion"), **SMALL, total_steps=512)
    train("insertion", "m3l", 0, cfg, out, progress=False, log=lambda *_: None)
    return out


def test_short_training_improves_return_on_an_easy_task(tmp_path):
    import toy_reach  # noqa: F401  (registers the test-only task)

    out = tmp_path / "reach.safetensors"
    cfg = replace(preset("cpu", "insertion"), n_envs=1, rollout=500, batch_size=100, epochs=4, lr=1e-3,
                  log_std_init=0.0, total_steps=4000, eval_every=4000, eval_episodes=10, checkpoint_every=4000,
                  frame_stack=1)
    train("toy_reach", "privileged", 0, cfg, out, progress=False, log=lambda *_: None)
    rows = _curve(out)
    first, last = float(rows[0]["eval_mean_return"]), float(rows[-1]["eval_mean_return"])
    # A still policy scores about -38 (mean start distance 0.77 for 50 steps); reaching scores above -15.
    assert first < -25 and last > -15, (first, last)


def test_a_finished_run_leaves_its_files_and_no_lock(m3l_run):
    from m3l_eval.train.run_files import lock_path, paths_for

    assert all(p.is_file() for p in paths_for(m3l_run).values()) and not lock_path(m3l_run).exists()


def test_checkpoint_round_trips_bit_for_bit(m3l_run):
    meta = read_metadata(m3l_run)
    assert (meta["task"], meta["method"], meta["training_seed"], meta["env_steps"]) == ("insertion", "m3l", 0, 512)
    assert meta["obs_spec"]["keys"] == ["image", "tactile"] and meta["obs_spec"]["frame_stack"] == 2
    assert meta["versions"]["torch"] and meta["train_config"]["rollout"] == 256
    agent, _ = load_agent(m3l_run)
    again, _ = load_agent(m3l_run)
    a, b = agent.state_dict(), again.state_dict()
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    assert any(k.startswith("extractor.mae.decoder") for k in a)  # the decoder ships (reconstruction figures)
    policy = load_policy(str(m3l_run))
    obs = {"image": np.random.default_rng(0).random((3, 2, 64, 64, 3), dtype=np.float32),
           "tactile": np.zeros((3, 2, 6, 32, 32), np.float32)}
    assert np.array_equal(policy.act(obs), load_policy(str(m3l_run)).act(obs))
    assert policy.info.method == "m3l" and len(policy.info.digest) == 64


def test_loading_refuses_files_that_are_not_checkpoints(tmp_path, m3l_run):
    junk = tmp_path / "junk.safetensors"
    junk.write_bytes(b"\x80\x04not a checkpoint")
    with pytest.raises(CheckpointError, match="not a policy checkpoint"):
        read_metadata(junk)
    plain = tmp_path / "plain.safetensors"
    save_file({"w": torch.zeros(2)}, str(plain), metadata={"format": "something-else"})
    with pytest.raises(CheckpointError, match="not an m3l-eval policy checkpoint"):
        read_metadata(plain)
    cut = tmp_path / "cut.safetensors"  # the right tag, but metadata lost (hand-edited, another writer)
    save_file({"w": torch.zeros(2)}, str(cut), metadata={"format": "m3l-eval-policy", "format_version": "1"})
    with pytest.raises(CheckpointError, match="metadata lacks task, method, .*; the file is damaged"):
        read_metadata(cut)
    with pytest.raises(CheckpointError, match="for task 'insertion', not 'door'"):
        load_agent(m3l_run, expect_task="door")


def test_cli_rejects_a_wrong_task_checkpoint(tmp_path, capsys, m3l_run):
    protocol = tmp_path / "p.toml"
    protocol.write_text('name = "x"\ntask = "door"\nepisodes = 1\n')
    assert main(["run", str(protocol), "--policy", str(m3l_run), "--store", str(tmp_path / "s.sqlite")]) == 2
    err = capsys.readouterr().err
    assert "protocol is for task 'door', but the policy is for 'insertion'" in err and len(err.strip().splitlines()) == 1


def test_resume_continues_at_the_saved_step(tmp_path):
    out = tmp_path / "run.safetensors"
    cfg = replace(preset("cpu", "insertion"), **SMALL, total_steps=512)
    cfg = replace(cfg, eval_every=10**9, eval_episodes=1)
    train("insertion", "e2e", 1, cfg, out, progress=False, log=lambda *_: None)
    weights_before = load_agent(out)[0].state_dict()
    logs = []
    train("insertion", "e2e", 1, replace(cfg, total_steps=1024), out, resume=True, progress=False, log=logs.append)
    assert any("resuming" in line and "step 512" in line for line in logs)
    meta = read_metadata(out)
    assert meta["env_steps"] == 1024
    after = load_agent(out)[0].state_dict()
    assert any(not torch.equal(weights_before[k], after[k]) for k in after)  # training went on
    steps = [int(r["env_steps"]) for r in _curve(out)]
    assert steps == sorted(steps) and steps[-1] == 1024 and steps.count(0) == 1  # one curve, appended


def test_a_resume_after_a_kill_drops_the_curve_rows_its_checkpoint_does_not_hold(tmp_path):
    """SIGKILL after some updates were logged but before the next checkpoint: the resume redoes those
    updates, so the curve keeps one row per step and its wall time never goes backwards."""
    out = tmp_path / "run.safetensors"
    cfg = replace(preset("cpu", "insertion"), **SMALL, total_steps=512)
    cfg = replace(cfg, eval_every=10**9, eval_episodes=1)
    train("insertion", "e2e", 1, cfg, out, progress=False, log=lambda *_: None)
    curve = paths_for(out)["curve"]
    rows = _curve(out)
    lost = dict(rows[-1], env_steps="768", wall_time_s="99999")  # logged by an update the kill lost
    with open(curve, "a", newline="") as handle:
        csv.DictWriter(handle, fieldnames=list(rows[0])).writerow(lost)
    train("insertion", "e2e", 1, replace(cfg, total_steps=1024), out, resume=True, progress=False,
          log=lambda *_: None)
    after = _curve(out)
    steps = [int(r["env_steps"]) for r in after]
    walls = [float(r["wall_time_s"]) for r in after]
    assert steps == sorted(set(steps)) and steps[-1] == 1024, steps  # no step twice
    assert walls == sorted(walls) and max(walls) < 99999


def test_resume_keeps_the_window_of_recent_training_episodes(tmp_path):
    # The curve's training-episode success is over the last 100 episodes; a resume used to start that
    # window empty, so the first rows after it stood on a handful of episodes (a spike or a dip).
    out = tmp_path / "run.safetensors"
    cfg = replace(preset("cpu", "insertion"), **SMALL, total_steps=768)
    cfg = replace(cfg, eval_every=10**9, eval_episodes=1)
    train("insertion", "privileged", 3, cfg, out, progress=False, log=lambda *_: None)
    before = _curve(out)[-1]
    assert int(before["train_episodes"]) == 2  # 2 envs x 384 steps: one 300-step episode each
    train("insertion", "privileged", 3, replace(cfg, total_steps=1024), out, resume=True, progress=False,
          log=lambda *_: None)
    after = _curve(out)[-1]
    assert int(after["env_steps"]) == 1024
    # 2 x 128 more steps end no episode: the window is the saved one, not an empty one.
    assert (after["train_episodes"], after["train_success_rate"]) == (before["train_episodes"],
                                                                     before["train_success_rate"])


def test_train_cli_guards_its_inputs(tmp_path, capsys, m3l_run):
    assert main(["train", "--task", "insertion", "--method", "m3l", "--out", str(m3l_run)]) == 2
    assert "exists; pass --resume" in capsys.readouterr().err
    assert main(["train", "--task", "levitation", "--method", "m3l"]) == 2
    assert "unknown task" in capsys.readouterr().err
    assert main(["train", "--task", "insertion", "--method", "m3l", "--preset", "tpu"]) == 2
    assert "unknown preset" in capsys.readouterr().err


def test_a_checkpoint_sampling_its_actions_replays_each_episode_from_its_seed(m3l_run):
    # Insertion's policies are measured sampling (as the paper's curves were): an episode's noise comes
    # from its own seed, not from which other episodes share its batch, and sampling really differs
    # from the mean action.
    from m3l_eval.evaluate.episodes import run_episodes
    from m3l_eval.evaluate.protocol import parse_protocol

    protocol = parse_protocol({"name": "replay", "task": "insertion", "episodes": 2, "first_seed": 40})
    policy = load_policy(str(m3l_run))
    cell = protocol.cells[0]
    batched = run_episodes(policy, "insertion", protocol, cell, [40, 41], deterministic=False)
    again = run_episodes(load_policy(str(m3l_run)), "insertion", protocol, cell, [40, 41], deterministic=False)
    alone = run_episodes(policy, "insertion", protocol, cell, [41], deterministic=False)
    mean = run_episodes(policy, "insertion", protocol, cell, [41], deterministic=True)
    assert [r.episode_return for r in again] == [r.episode_return for r in batched]  # bit for bit
    # Another batch size: the same noise and episode; the network's float sums may differ in the last bits.
    assert (alone[0].success, alone[0].length) == (batched[1].success, batched[1].length)
    assert alone[0].episode_return == pytest.approx(batched[1].episode_return, rel=1e-6)
    assert abs(alone[0].episode_return - mean[0].episode_return) > 1e-3


def test_model_card_reports_the_in_domain_rate_with_its_interval(m3l_run):
    from m3l_eval.train.model_card import update_policy_index, write_model_card

    card = write_model_card(m3l_run, episodes=2).read_text()
    assert "| in-domain success |" in card and "95 % Wilson" in card and "random policy" in card
    assert "Falls short" in card  # 512 steps of training do not beat random on insertion
    assert "| in-domain success, sampled actions |" in card
    index = update_policy_index(m3l_run.parent).read_text()
    assert m3l_run.name in index and "| insertion | m3l | 0 |" in index
    deterministic = next(l for l in card.splitlines() if l.startswith("| in-domain success |")).split("|")[2]
    sampled = next(l for l in card.splitlines() if l.startswith("| in-domain success, sampled")).split("|")[2]
    row = next(l for l in index.splitlines() if l.startswith(f"| [{m3l_run.name}]"))
    # the index shows the mean-action rate with its interval, then the sampled rate
    assert row.split("|")[8].strip() == deterministic.strip()
    rate, interval = sampled.strip().split(";")[0] + ")", sampled[sampled.index("["): sampled.index("]") + 1]
    assert row.split("|")[9].strip() == f"{rate} {interval}"


def test_resume_from_the_weights_alone_when_the_training_state_is_gone(tmp_path):
    out = tmp_path / "run.safetensors"
    cfg = replace(preset("cpu", "insertion"), **SMALL, total_steps=256)
    cfg = replace(cfg, eval_every=10**9, eval_episodes=1)
    train("insertion", "privileged", 2, cfg, out, progress=False, log=lambda *_: None)
    paths_for(out)["state"].unlink()
    logs = []
    train("insertion", "privileged", 2, replace(cfg, total_steps=512), out, resume=True, progress=False,
          log=logs.append)
    assert any("from its weights" in line and "step 256" in line for line in logs)
    assert read_metadata(out)["env_steps"] == 512
    with pytest.raises(CheckpointError, match="holds privileged seed 2"):
        train("insertion", "privileged", 3, replace(cfg, total_steps=768), out, resume=True, progress=False)


def test_cli_resume_keeps_the_runs_own_config_when_the_preset_changed(m3l_run, monkeypatch, capsys):
    import m3l_eval.train.ppo as ppo

    seen = {}
    monkeypatch.setattr(ppo, "train", lambda task, method, seed, cfg, out, **kw: seen.update(cfg=cfg, **kw) or out)
    assert main(["train", "--task", "insertion", "--method", "m3l", "--out", str(m3l_run), "--resume",
                 "--steps", "2048"]) == 0
    cfg = seen["cfg"]
    assert (cfg.rollout, cfg.batch_size, cfg.dim, cfg.total_steps) == (256, 64, 32, 2048)  # saved, not today's cpu preset
    assert seen["preset_name"] == "custom"  # the saved run's (the fixture called train() with no preset)
    captured = capsys.readouterr()
    assert "resuming with the run's own config" in captured.err
    assert f"best evaluation: {paths_for(m3l_run)['best']} (" in captured.out  # where the run's best weights are
    assert main(["train", "--task", "insertion", "--method", "m3l", "--out", str(m3l_run), "--resume",
                 "--set", "lr=1e-3"]) == 0
    assert seen["cfg"].lr == 1e-3 and seen["cfg"].rollout == 256  # an explicit --set still applies on resume


def test_train_set_overrides_one_value_and_rejects_bad_ones(tmp_path, monkeypatch, capsys):
    import m3l_eval.train.ppo as ppo

    seen = {}
    monkeypatch.setattr(ppo, "train", lambda task, method, seed, cfg, out, **kw: seen.update(cfg=cfg) or out)
    out = str(tmp_path / "run.safetensors")
    assert main(["train", "--task", "door", "--method", "m3l", "--out", out, "--set", "batch_size=256",
                 "--set", "lr=1e-3", "--set", "stem_widths=8,16,16", "--set", "mae_batch_size=none"]) == 0
    cfg = seen["cfg"]
    assert (cfg.batch_size, cfg.lr, cfg.stem_widths, cfg.mae_batch_size) == (256, 1e-3, (8, 16, 16), None)
    assert cfg.rollout == preset("cpu", "door", "m3l").rollout  # the rest stays the preset's
    for bad, message in [("batch=3", "expected KEY=VALUE"), ("lr=fast", "lr takes a value like"),
                         ("total_steps=9", "--steps"), ("batch_size=99999", "exceeds the rollout"),
                         ("readout=max", "readout must be mean or flatten")]:
        assert main(["train", "--task", "door", "--method", "m3l", "--out", out, "--set", bad]) == 2
        err = capsys.readouterr().err
        assert message in err and len(err.strip().splitlines()) == 1, err
    assert main(["train", "--task", "door", "--method", "e2e", "--out", out, "--set", "readout=flatten"]) == 0
    assert seen["cfg"].readout == "flatten"
    # A method with no token grid has no flatten readout: refused, not silently ignored.
    assert main(["train", "--task", "door", "--method", "privileged", "--out", out, "--set", "readout=flatten"]) == 2
    assert "offers readout mean only" in capsys.readouterr().err
    assert main(["train", "--task", "door", "--method", "e2e", "--out", out, "--set", "ppo_trains_encoder=false"]) == 2
    assert "leaves --method e2e's encoder untrained" in capsys.readouterr().err
    assert main(["train", "--task", "door", "--method", "m3l", "--out", out, "--set", "ppo_trains_encoder=false"]) == 0
    assert seen["cfg"].ppo_trains_encoder is False


def test_model_card_command_reproduces_the_runs_config(m3l_run):
    from m3l_eval.train.model_card import _train_command

    command = _train_command(read_metadata(m3l_run))
    assert command.startswith("m3l-eval train --task insertion --method m3l --seed 0 --preset cpu --steps 512")
    assert "--set rollout=256" in command and "--set stem_widths=8,16,16" in command
    assert "--set lr=" not in command  # unchanged values are left to the preset


def _raise_keyboard_interrupt():
    raise KeyboardInterrupt


def _stop_at_vector_step(monkeypatch, n: int, send) -> dict:
    """Training's vector envs call ``send`` (a Ctrl-C or a SIGTERM) at their n-th step, counted over
    every vector env the test makes, once. Returns the count (``["steps"]``), live."""
    import m3l_eval.train.ppo as ppo

    real = ppo.make_vec_env
    calls = {"steps": 0}

    def interrupting(*args, **kwargs):
        envs = real(*args, **kwargs)
        step = envs.step

        def counted(action):
            calls["steps"] += 1
            if calls["steps"] == n:
                send()
            return step(action)

        envs.step = counted
        return envs

    monkeypatch.setattr(ppo, "make_vec_env", interrupting)
    return calls


@pytest.mark.parametrize("stop", ["ctrl-c", "sigterm"])
def test_a_stop_between_updates_saves_the_last_finished_update(tmp_path, monkeypatch, stop):
    """Ctrl-C, or SIGTERM (`kill PID`, which stops a run the same way), in a rollout."""
    import signal

    send = _raise_keyboard_interrupt if stop == "ctrl-c" else lambda: signal.raise_signal(signal.SIGTERM)
    _stop_at_vector_step(monkeypatch, 128 + 5, send)  # 5 steps into the second rollout (2 envs x 128 steps each)
    out = tmp_path / "run.safetensors"
    cfg = replace(preset("cpu", "insertion"), **SMALL, total_steps=2048)
    cfg = replace(cfg, eval_every=10**9, eval_episodes=0, checkpoint_every=10**9)
    logs = []
    before = signal.getsignal(signal.SIGTERM)  # not always SIG_DFL: ray.init, run by other tests, sets one
    with pytest.raises(KeyboardInterrupt):
        train("insertion", "e2e", 0, cfg, out, progress=False, log=logs.append)
    assert read_metadata(out)["env_steps"] == 256  # the first update's weights, not the half rollout after it
    assert any("interrupted: saved" in line and "step 256" in line for line in logs)
    assert signal.getsignal(signal.SIGTERM) is before  # back to what it was


def test_a_stopped_and_resumed_run_evaluates_on_the_schedule_of_one_that_never_stopped(tmp_path, monkeypatch):
    # The resume used to restart the schedule from the last multiple of eval_every, so every resumed run
    # of the campaign evaluated on other steps than its siblings, and a stop just before a due
    # evaluation left a gap of twice eval_every.
    _stop_at_vector_step(monkeypatch, 5 * 128 + 5, _raise_keyboard_interrupt)  # the checkpoint holds 1,280
    out = tmp_path / "run.safetensors"
    # Updates every 256 steps; evaluations at 0, then the first update 600 or more steps after the last.
    cfg = replace(preset("cpu", "insertion"), **SMALL, total_steps=2048)
    cfg = replace(cfg, eval_every=600, eval_episodes=1, checkpoint_every=10**9)
    with pytest.raises(KeyboardInterrupt):
        train("insertion", "e2e", 0, cfg, out, progress=False, log=lambda *_: None)
    assert read_metadata(out)["env_steps"] == 1280
    train("insertion", "e2e", 0, cfg, out, resume=True, progress=False, log=lambda *_: None)
    evaluated = [int(row["env_steps"]) for row in _curve(out) if row["eval_success_rate"]]
    assert evaluated == [0, 768, 1536, 2048]  # as without the stop (the old rule gave 0, 768, 2048)


def test_an_interrupt_during_an_update_is_held_until_the_update_ends_then_saved(tmp_path, monkeypatch,
                                                                                 default_sigint):
    import signal

    import torch

    real = torch.nn.utils.clip_grad_norm_
    calls = {"n": 0}

    def interrupting(*args, **kwargs):
        calls["n"] += 1
        if calls["n"] == 4 + 1:  # the second update's first minibatch (256 / 64 = 4 per update, 1 epoch)
            signal.raise_signal(signal.SIGINT)
        return real(*args, **kwargs)

    monkeypatch.setattr(torch.nn.utils, "clip_grad_norm_", interrupting)
    out = tmp_path / "run.safetensors"
    cfg = replace(preset("cpu", "insertion"), **SMALL, total_steps=2048)
    cfg = replace(cfg, eval_every=10**9, eval_episodes=0, checkpoint_every=10**9, epochs=1)
    logs = []
    with pytest.raises(KeyboardInterrupt):
        train("insertion", "e2e", 0, cfg, out, progress=False, log=logs.append)
    assert calls["n"] == 8  # the second update ran all its 4 minibatches after the interrupt
    assert read_metadata(out)["env_steps"] == 512  # and its weights were saved
    assert [int(row["env_steps"]) for row in _curve(out)] == [256, 512]  # with the update's curve row
    assert any("finishing this update" in line for line in logs)
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler  # Ctrl-C is back to normal


def test_a_stop_between_a_finished_rollout_and_its_update_keeps_the_rollout(tmp_path, monkeypatch):
    """A SIGTERM while a complete rollout's returns are computed (seen on an egg lane: the rollout's
    ~3 minutes were lost) is held like one in the update: the update runs, then the run saves."""
    import signal

    from m3l_eval.models.agent import Agent

    calls = _stop_at_vector_step(monkeypatch, 10**9, lambda: None)  # only its count of vector steps
    calls["sent"] = False
    real_value = Agent.get_value

    def value_then_stop(self, obs):
        if calls["steps"] == 256 and not calls["sent"]:  # the second rollout's bootstrap value
            calls["sent"] = True
            signal.raise_signal(signal.SIGTERM)
        return real_value(self, obs)

    monkeypatch.setattr(Agent, "get_value", value_then_stop)
    out = tmp_path / "run.safetensors"
    cfg = replace(preset("cpu", "insertion"), **SMALL, total_steps=2048)
    cfg = replace(cfg, eval_every=10**9, eval_episodes=0, checkpoint_every=10**9)
    logs = []
    with pytest.raises(KeyboardInterrupt):
        train("insertion", "e2e", 0, cfg, out, progress=False, log=logs.append)
    assert calls["sent"] and calls["steps"] == 256
    assert read_metadata(out)["env_steps"] == 512  # the second rollout, updated and saved
    assert any("finishing this update" in line for line in logs)


def test_a_signal_the_launcher_ignores_stays_ignored_through_an_update():
    """A job started with `&` from a script inherits SIGINT as ignored; holding an update must not
    catch it for a while and then leave it ignored again (the "lost Ctrl-C" of sessions 4-5)."""
    import signal

    from m3l_eval.train.interrupts import HeldInterrupt

    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    term_before = signal.signal(signal.SIGTERM, signal.SIG_DFL)
    try:
        held = HeldInterrupt(log=lambda *_: None)
        held.hold()
        assert signal.getsignal(signal.SIGINT) == signal.SIG_IGN
        assert signal.getsignal(signal.SIGTERM) == held._handle  # SIGTERM, not ignored, is held
        assert held.release() is False
        assert signal.getsignal(signal.SIGINT) == signal.SIG_IGN
        assert signal.getsignal(signal.SIGTERM) is signal.SIG_DFL
    finally:
        signal.signal(signal.SIGINT, previous)
        signal.signal(signal.SIGTERM, term_before)


def test_feature_statistics_are_those_of_the_last_rollout_and_travel_with_the_checkpoint(tmp_path):
    """feature_norm: after each update the heads read features standardised by that update's
    rollout (every one of its observations counted); the statistics are saved with the weights, so
    the loaded policy acts as the trained one, and a resume goes on from them."""
    out = tmp_path / "fn.safetensors"
    cfg = replace(preset("cpu", "insertion"), **{**SMALL, "eval_episodes": 0}, total_steps=256, feature_norm=True)
    train("insertion", "e2e", 3, cfg, out, progress=False, log=lambda *_: None)
    agent, meta = load_agent(out)
    assert meta["model_spec"]["feature_norm"] is True and meta["train_config"]["feature_norm"] is True
    norm = agent.feature_norm
    first_mean = norm.mean.clone()
    assert int(norm.count) == cfg.rollout  # 128 steps per env: no episode ended, so no bootstrap pass
    assert not torch.allclose(norm.mean, torch.zeros_like(norm.mean))
    assert float(norm.var.max()) < 0.5  # raw features vary far less than the heads' init expects
    rng = np.random.default_rng(0)
    obs = {"image": rng.integers(0, 255, (3, 2, 64, 64, 3), dtype=np.uint8),
           "tactile": rng.normal(size=(3, 2, 6, 32, 32)).astype(np.float32)}
    acted = load_policy(str(out)).act(obs)
    with torch.no_grad():
        assert np.allclose(acted, agent.act_mean(obs_to_torch(obs, ["image", "tactile"])).clamp(-1, 1).numpy())
        norm.mean.zero_()  # the same weights without the statistics act otherwise
        norm.var.fill_(1.0)
        assert not np.allclose(acted, agent.act_mean(obs_to_torch(obs, ["image", "tactile"])).clamp(-1, 1).numpy())
    logs = []
    train("insertion", "e2e", 3, replace(cfg, total_steps=512), out, resume=True, progress=False, log=logs.append)
    resumed = load_agent(out)[0].feature_norm
    assert any("resuming" in line and "step 256" in line for line in logs)
    assert int(resumed.count) == cfg.rollout and not torch.equal(resumed.mean, first_mean)  # the second rollout's


def test_the_best_evaluated_weights_are_kept_beside_the_last_and_survive_a_resume(tmp_path, monkeypatch):
    import m3l_eval.train.ppo as ppo
    from m3l_eval.train.model_card import write_model_card

    scripted = iter([(0.0, -5.0), (0.5, 1.0), (0.25, 3.0),  # first run: evaluations at 0, 256, 512
                     (0.5, 0.5),                             # resumed: a tie in success, lower return
                     (0.5, 2.0)])                            # a tie in success, higher return: replaces it
    evaluated = []

    def scripted_evaluation(agent, info, task, episodes, device):
        rate, ret = next(scripted)
        evaluated.append({k: v.detach().clone() for k, v in agent.state_dict().items()})
        return {"eval_success_rate": rate, "eval_ci_low": 0.0, "eval_ci_high": 1.0, "eval_episodes": 4,
                "eval_mean_return": ret}

    monkeypatch.setattr(ppo, "evaluate_agent", scripted_evaluation)
    out = tmp_path / "run.safetensors"
    cfg = replace(preset("cpu", "insertion"), **{**SMALL, "eval_every": 256}, total_steps=512)
    train("insertion", "privileged", 0, cfg, out, progress=False, log=lambda *_: None)
    best = paths_for(out)["best"]
    meta = read_metadata(best)
    assert meta["env_steps"] == 256 and meta["selection"]["eval_success_rate"] == 0.5
    kept = load_agent(best)[0].state_dict()
    assert all(torch.equal(kept[k], evaluated[1][k]) for k in kept)  # the weights that were evaluated
    last = load_agent(out)[0].state_dict()
    assert any(not torch.equal(kept[k], last[k]) for k in kept)
    assert paths_for(best)["curve"] == paths_for(out)["curve"]  # the best file shares its run's curve

    before = best.read_bytes()
    train("insertion", "privileged", 0, replace(cfg, total_steps=768), out, resume=True, progress=False,
          log=lambda *_: None)
    assert best.read_bytes() == before  # the resumed run remembers the best it had, and 0.5 at return 0.5 is not better
    train("insertion", "privileged", 0, replace(cfg, total_steps=1024), out, resume=True, progress=False,
          log=lambda *_: None)
    assert read_metadata(best)["env_steps"] == 1024

    card = write_model_card(best, episodes=2).read_text()
    assert "| selected | the run's best evaluation, 2/4 (mean return 2.0) at step 1,024" in card
    assert "Learning curve" in card  # drawn from the run's curve
    from m3l_eval.train.model_card import update_policy_index

    index = update_policy_index(tmp_path).read_text().splitlines()
    kept = {line.split("|")[1].strip(): line.split("|")[7].strip() for line in index if line.startswith("| [run.")}
    assert kept == {"[run.best.safetensors](run.best.md)": "best evaluation", "[run.safetensors](run.md)": "last"}

    # Started afresh at the same path: refused, so the old run's best file can neither pass for the new
    # run's nor be lost, and its curve is not overwritten.
    kept_best, kept_curve = best.read_bytes(), paths_for(out)["curve"].read_bytes()
    with pytest.raises(CheckpointError, match="exists; pass --resume"):
        train("insertion", "privileged", 0, replace(cfg, total_steps=256, eval_episodes=0), out, progress=False,
              log=lambda *_: None)
    assert best.read_bytes() == kept_best and paths_for(out)["curve"].read_bytes() == kept_curve


def test_a_run_with_a_deadline_stops_saved_before_an_update_that_would_end_after_it(tmp_path, monkeypatch):
    """--stop-by: each vector step takes one second of the run's clock here, so a cycle (2 envs x 128
    steps) takes 128 s. With the deadline at 300 s the second cycle may start (128 + 1.1 x 128 < 300) and
    the third may not; the run returns, saved at step 512, and a resume goes on from there."""
    import m3l_eval.train.ppo as ppo
    from m3l_eval.train.deadline import Deadline

    clock = {"now": 0.0}
    real = ppo.make_vec_env

    def ticking(*args, **kwargs):
        envs = real(*args, **kwargs)
        step = envs.step

        def timed(action):
            clock["now"] += 1.0
            return step(action)

        envs.step = timed
        return envs

    monkeypatch.setattr(ppo, "make_vec_env", ticking)
    out = tmp_path / "run.safetensors"
    cfg = replace(preset("cpu", "insertion"), **SMALL, total_steps=2048)
    cfg = replace(cfg, eval_every=10**9, eval_episodes=0, checkpoint_every=10**9)
    at = datetime.fromtimestamp(300.0, tz=timezone.utc)
    logs = []
    train("insertion", "e2e", 0, cfg, out, progress=False, log=logs.append,
          deadline=Deadline(at, clock=lambda: clock["now"]))
    assert read_metadata(out)["env_steps"] == 512 and paths_for(out)["state"].is_file()
    assert [int(row["env_steps"]) for row in _curve(out)] == [256, 512]
    assert any("stopped before --stop-by" in line and "at step 512" in line for line in logs)
    # Resumed just short of a deadline, the run knows its cycles from its curve and starts none.
    logs.clear()
    train("insertion", "e2e", 0, cfg, out, resume=True, progress=False, log=logs.append,
          deadline=Deadline(at, clock=lambda: 300.0 - 1e-3))
    assert read_metadata(out)["env_steps"] == 512 and any("nothing trained" in line for line in logs)
    train("insertion", "e2e", 0, replace(cfg, total_steps=1024), out, resume=True, progress=False,
          log=lambda *_: None)
    assert read_metadata(out)["env_steps"] == 1024


def test_a_deadline_that_never_comes_changes_no_number(tmp_path):
    """--stop-by only decides when to stop: a run with a deadline far ahead trains the weights a run
    without one trains, bit for bit (the egg's runs take it up mid-run)."""
    from m3l_eval.train.deadline import Deadline

    cfg = replace(preset("cpu", "insertion"), **{**SMALL, "eval_episodes": 0}, total_steps=512)
    plain, timed = tmp_path / "plain.safetensors", tmp_path / "timed.safetensors"
    train("insertion", "e2e", 0, cfg, plain, progress=False, log=lambda *_: None)
    year_ahead = Deadline(datetime.now(timezone.utc) + timedelta(days=365))
    train("insertion", "e2e", 0, cfg, timed, progress=False, log=lambda *_: None, deadline=year_ahead)
    a, b = load_agent(plain)[0].state_dict(), load_agent(timed)[0].state_dict()
    assert read_metadata(timed)["env_steps"] == 512 and all(torch.equal(a[k], b[k]) for k in a)


def test_a_seed_trains_the_same_weights_whatever_thread_count_the_caller_left(tmp_path):
    """Orthogonal init gives other bits under another intra-op thread count: a run is built on one
    thread, so a seed's weights do not depend on the machine's cores or on a run before it in the
    process, and the caller's count comes back."""
    cfg = replace(preset("cpu", "insertion"), **{**SMALL, "eval_episodes": 0}, total_steps=256)
    before = torch.get_num_threads()
    weights = []
    try:
        for threads in (2, 1):
            torch.set_num_threads(threads)
            out = tmp_path / f"threads{threads}.safetensors"
            train("insertion", "e2e", 0, cfg, out, progress=False, log=lambda *_: None)
            assert torch.get_num_threads() == threads
            weights.append(load_agent(out)[0].state_dict())
    finally:
        torch.set_num_threads(before)
    assert all(torch.equal(weights[0][k], weights[1][k]) for k in weights[0])
