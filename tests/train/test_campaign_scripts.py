"""The training campaigns' scripts (tools/*_runs.sh) run the configuration their design notes fixed:
each listed command parses as `m3l-eval train` and resolves to the values of that rule."""

import shlex
from datetime import datetime, timedelta
import subprocess
from pathlib import Path

from m3l_eval.cli import build_parser
from m3l_eval.train.config import prepare_run
from m3l_eval.train.presets import MODEL_KEYS, preset

ROOT = Path(__file__).resolve().parents[2]


def _runs(script: str, tmp_path) -> list:
    """(method, seed, resolved config, checkpoint path) of each command the script lists."""
    listed = subprocess.run([str(ROOT / "tools" / script), "list"], capture_output=True, text=True, check=True)
    runs = []
    for line in listed.stdout.splitlines():
        words = shlex.split(line)
        assert words[:2] == ["m3l-eval", "train"] and "--resume" in words, line
        args = build_parser().parse_args(words[1:])
        # Resolved as a fresh run would be (the real checkpoint may be mid-run): the path only names it.
        run = prepare_run(args.task, args.method, args.seed, preset_name=args.preset, steps=args.steps,
                          out=tmp_path / Path(args.out).name, sets=args.set)
        runs.append((args.method, args.seed, run.cfg, args.out))
    return runs


def test_the_egg_pixel_runs_take_the_session_16_rule(tmp_path):
    runs = _runs("hand_egg_runs.sh", tmp_path)
    assert [(m, s) for m, s, _, _ in runs] == [("m3l-vision", 0), ("vision-mae", 0), ("m3l", 0), ("m3l-vision", 1),
                                               ("vision-mae", 1)]
    for method, seed, cfg, out in runs:
        # The state policy's PPO values (the paper's Table 1) and budget, the `cpu` preset's model.
        assert (cfg.n_envs, cfg.rollout, cfg.batch_size, cfg.epochs, cfg.lr) == (8, 32768, 512, 10, 1e-4)
        assert cfg.total_steps == 6_029_312
        model = preset("cpu", "hand_egg", method)
        assert all(getattr(cfg, k) == getattr(model, k) for k in MODEL_KEYS)
        assert out == f"training/hand_egg-{method}-s{seed}.safetensors"


def test_the_insertion_v1_runs_share_one_configuration_and_budget(tmp_path):
    runs = _runs("insertion_v1_runs.sh", tmp_path)  # session 13's: the cpu preset with lr 1e-3, 851,968 steps
    assert len(runs) == 12 and len({(m, s) for m, s, _, _ in runs}) == 12
    for method, _, cfg, _ in runs:
        assert cfg == preset("cpu", "insertion_v1", method, total_steps=851_968, lr=1e-3)


def test_each_egg_lane_starts_on_its_own_run_and_skips_one_another_process_trains(tmp_path):
    import os
    import sys

    from m3l_eval.train.run_lock import training_lock

    fake = tmp_path / "bin" / "m3l-eval"  # records the run it is asked to train instead of training it
    fake.parent.mkdir()
    fake.write_text('#!/bin/sh\necho "trained $*" >> "$M3L_EGG_RUNS_DIR/asked"\n')
    fake.chmod(0o755)
    env = {**os.environ, "PATH": f"{fake.parent}:{Path(sys.executable).parent}:{os.environ['PATH']}",
           "M3L_EGG_RUNS_DIR": str(tmp_path)}
    with training_lock(tmp_path / "hand_egg-m3l-s0.safetensors"):  # as if lane 1 trained m3l 0 now
        done = subprocess.run([str(ROOT / "tools" / "hand_egg_runs.sh"), "lane", "2"], env=env, capture_output=True,
                              text=True, check=True)
    asked = [line.split(" --method ")[1].split(" --preset")[0] for line in (tmp_path / "asked").read_text().splitlines()]
    # lane 2: its own first, then the rest of the queue from the top
    assert asked == ["vision-mae --seed 0", "m3l-vision --seed 1", "vision-mae --seed 1", "m3l-vision --seed 0"]
    assert "skipped, another process trains it" in done.stdout and "hand_egg-m3l-s0" in done.stdout
    assert done.stdout.count("not finished, left alone") == 4  # each run it trained goes to the finish step



def test_a_lane_with_a_deadline_hands_it_to_its_run_and_stops_when_the_run_returns_short(tmp_path):
    """--stop-by is resolved once, when the lane starts (a clock time read again later could mean
    tomorrow), and passed to the run; a run that returns short of its budget stops the lane."""
    env = _fake_m3l_eval(tmp_path)
    done = subprocess.run([str(ROOT / "tools" / "hand_egg_runs.sh"), "lane", "1", "--stop-by", "3h"], env=env,
                          capture_output=True, text=True, check=True)
    asked = (tmp_path / "asked").read_text().splitlines()
    assert len(asked) == 1 and "--method m3l-vision --seed 0" in asked[0]
    stop_by = asked[0].split("--stop-by ")[1]
    assert datetime.fromisoformat(stop_by) - datetime.now().astimezone() > timedelta(hours=2, minutes=59)
    assert "stopped short of its budget" in done.stdout and "not finished, left alone" not in done.stdout
    bad = subprocess.run([str(ROOT / "tools" / "hand_egg_runs.sh"), "lane", "1", "--stop-by", "soon"], env=env,
                         capture_output=True, text=True)
    assert bad.returncode == 2 and "is not a time" in bad.stderr
    assert (tmp_path / "asked").read_text().splitlines() == asked  # nothing started

def _fake_m3l_eval(tmp_path):
    """A stand-in m3l-eval on PATH that records each command it is given; `card` writes the card file
    as the real one would, so a rerun can tell a carded policy."""
    import os
    import sys

    fake = tmp_path / "bin" / "m3l-eval"
    fake.parent.mkdir()
    fake.write_text('#!/bin/sh\necho "$*" >> "$M3L_EGG_RUNS_DIR/asked"\n'
                    'if [ "$1" = card ]; then touch "${2%.safetensors}.md"; fi\n')
    fake.chmod(0o755)
    return {**os.environ, "PATH": f"{fake.parent}:{Path(sys.executable).parent}:{os.environ['PATH']}",
            "M3L_EGG_RUNS_DIR": str(tmp_path), "M3L_EGG_POLICIES_DIR": str(tmp_path / "policies"),
            "M3L_EGG_STORE": str(tmp_path / "store.sqlite")}


def _egg_checkpoint(path, env_steps, total_steps):
    from dataclasses import replace

    from m3l_eval.models import get_method
    from m3l_eval.train.checkpoint import save_checkpoint
    from m3l_eval.train.ppo import model_spec

    cfg = replace(preset("cpu", "hand_egg", "privileged"), total_steps=total_steps)
    spec = replace(model_spec("privileged", cfg, 20, 0, 61), hidden=(8, 8))  # the file's metadata is what counts
    save_checkpoint(path, get_method("privileged").build(spec), task="hand_egg", method="privileged", training_seed=0,
                    env_steps=env_steps, train_config=cfg.to_dict(), model_spec=spec, obs_spec={"keys": ["state"]})
    path.with_name(path.name.replace(".safetensors", ".curve.csv")).write_text("env_steps\n0\n")


def test_a_finished_egg_run_ships_is_carded_once_and_swept_and_an_unfinished_one_is_left_alone(tmp_path):
    env = _fake_m3l_eval(tmp_path)
    done, live = tmp_path / "hand_egg-m3l-vision-s0.safetensors", tmp_path / "hand_egg-vision-mae-s0.safetensors"
    _egg_checkpoint(done, env_steps=512, total_steps=512)
    _egg_checkpoint(live, env_steps=256, total_steps=512)
    finish = [str(ROOT / "tools" / "hand_egg_finish.sh"), str(done), str(live), str(tmp_path / "absent.safetensors")]
    out = subprocess.run(finish, env=env, capture_output=True, text=True, check=True).stdout
    shipped = tmp_path / "policies" / done.name
    assert shipped.read_bytes() == done.read_bytes() and shipped.with_name(done.name.replace(".safetensors", ".curve.csv")).is_file()
    assert not (tmp_path / "policies" / live.name).exists() and out.count("not finished, left alone") == 2
    store = tmp_path / "store.sqlite"
    assert (tmp_path / "asked").read_text().splitlines() == [
        f"card {shipped}", f"camera-pose --policy {shipped} --store {store} --workers 1 --quiet"]
    subprocess.run(finish, env=env, capture_output=True, text=True, check=True)  # again: swept on, not carded again
    assert (tmp_path / "asked").read_text().splitlines()[2:] == [
        f"camera-pose --policy {shipped} --store {store} --workers 1 --quiet"]
