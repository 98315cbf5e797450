"""Policies from outside the toolkit: stable-baselines3 zips (rebuilt without unpickling), Python
callables named on the command line or by an entry point, and the README's own example."""

import base64
import io
import json
import pickle
import re
import shutil
import sqlite3
import subprocess
import sys
import zipfile
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import m3l_eval  # noqa: F401  (registers the tasks)
from m3l_eval.cli import main
from m3l_eval.evaluate.loading import PolicyOptions, load_policy
from m3l_eval.evaluate.frames import to_policy_units

TINY = dict(net_arch=[16], features_extractor_kwargs=dict(cnn_output_dim=16))
PROTOCOL = """name = "tiny"
task = "door"
episodes = 2
first_seed = 300
[axes.vision]
factor = "gaussian_noise"
modality = "vision"
levels = [0.0, 0.1]
"""
NOISE_CELL = '{"vision":0.1}'


def _one_line_exit_2(capsys, argv, fragment):
    assert main(argv) == 2
    captured = capsys.readouterr()
    err = captured.err.strip()
    assert fragment in err, err
    assert len(err.splitlines()) == 1 and "Traceback" not in captured.err
    return err


def _episodes(store):
    with sqlite3.connect(store) as db:
        return db.execute("SELECT method, training_seed, cell, episode_seed, episode_return FROM episodes "
                          "ORDER BY cell, episode_seed").fetchall()


@pytest.fixture
def protocol(tmp_path):
    path = tmp_path / "tiny.toml"
    path.write_text(PROTOCOL)
    return path


# ---- stable-baselines3 ------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def ppo_zip(tmp_path_factory):
    """A tiny PPO trained here on Door-v0 (256 steps), saved as SB3 saves it."""
    pytest.importorskip("stable_baselines3")
    import torch
    from stable_baselines3 import PPO

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        model = PPO("MultiInputPolicy", gym.make("m3l_eval/Door-v0"), n_steps=128, batch_size=64, n_epochs=1,
                    policy_kwargs=TINY, seed=7, device="cpu")
        model.learn(256)
    finally:
        torch.set_num_threads(threads)
    path = tmp_path_factory.mktemp("sb3") / "ppo_door.zip"
    model.save(path)
    return path


def _sb3_returns(model, seeds):
    """SB3's own loop: predict(deterministic=True) on the env's observations, one episode per seed."""
    import torch

    env = gym.make("m3l_eval/Door-v0")
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # as the toolkit runs a chunk
    returns = []
    try:
        for seed in seeds:
            obs, _ = env.reset(seed=seed)
            total, done = 0.0, False
            while not done:
                action, _ = model.predict(obs, deterministic=True)
                obs, reward, terminated, truncated, _ = env.step(action)
                total += reward
                done = terminated or truncated
            returns.append(total)
    finally:
        torch.set_num_threads(threads)
        env.close()
    return returns


def test_sb3_ppo_through_a_protocol_returns_what_sb3_predict_returns(ppo_zip, protocol, tmp_path, capsys):
    from stable_baselines3 import PPO

    store = tmp_path / "store.sqlite"
    assert main(["run", str(protocol), "--policy", str(ppo_zip), "--workers", "2", "--batch-size", "1",
                 "--store", str(store), "--quiet"]) == 0
    assert "sb3-ppo" in capsys.readouterr().out
    rows = _episodes(store)
    assert {(m, s) for m, s, *_ in rows} == {("sb3-ppo", 7)}  # the method by default, the seed PPO was given
    clean = {seed: ret for _, _, cell, seed, ret in rows if cell == "{}"}
    noisy = {seed: ret for _, _, cell, seed, ret in rows if cell == NOISE_CELL}
    assert sorted(clean) == sorted(noisy) == [300, 301]  # paired seeds
    expected = _sb3_returns(PPO.load(ppo_zip, device="cpu"), [300, 301])
    assert [clean[300], clean[301]] == expected  # exactly: same observations, same network, same actions
    # Relabelling what the store holds is refused in one line; nothing stored is lost.
    _one_line_exit_2(capsys, ["run", str(protocol), "--policy", str(ppo_zip), "--method", "mine", "--store",
                              str(store), "--quiet"], "holds this policy as method 'sb3-ppo'")
    assert _episodes(store) == rows


def _untrained(kind, tmp_path):
    from stable_baselines3 import A2C, PPO, SAC, TD3
    from stable_baselines3.common.vec_env import DummyVecEnv, VecFrameStack

    def door(keys=("image", "tactile")):
        env = gym.make("m3l_eval/Door-v0", obs_keys=keys)
        if kind == "ppo-cnn":  # a Box observation: the image alone, for CnnPolicy
            env = gym.wrappers.TransformObservation(env, lambda o: o["image"], env.observation_space["image"])
        return env

    off_policy = dict(buffer_size=50, learning_starts=10, policy_kwargs=dict(TINY), device="cpu")
    venv = DummyVecEnv([lambda: door(("image",) if kind == "ppo-cnn" else ("image", "tactile"))])
    if kind == "ppo-stack":
        venv = VecFrameStack(venv, 3)
    model = {
        "ppo-stack": lambda: PPO("MultiInputPolicy", venv, n_steps=16, batch_size=16, policy_kwargs=dict(TINY),
                                  device="cpu"),
        "ppo-cnn": lambda: PPO("CnnPolicy", venv, n_steps=16, batch_size=16, device="cpu",
                               policy_kwargs=dict(net_arch=[16], features_extractor_kwargs=dict(features_dim=16))),
        "a2c-sde": lambda: A2C("MultiInputPolicy", venv, use_sde=True, policy_kwargs=dict(TINY), device="cpu"),
        "sac": lambda: SAC("MultiInputPolicy", venv, **off_policy),
        "td3": lambda: TD3("MultiInputPolicy", venv, **off_policy),
    }[kind]()
    path = tmp_path / f"{kind}.zip"
    model.save(path)
    return model, venv, path


@pytest.mark.parametrize("kind", ["ppo-stack", "ppo-cnn", "a2c-sde", "sac", "td3"])
def test_sb3_models_load_without_unpickling_and_act_as_predict(kind, tmp_path, monkeypatch):
    """Each algorithm, Dict and Box observations, VecFrameStack: the safe rebuild acts bit for bit as
    SB3's predict on SB3's own vectorised observations, never decoding a pickled field."""
    pytest.importorskip("stable_baselines3")
    import cloudpickle

    model, venv, path = _untrained(kind, tmp_path)

    def refuse(*args, **kwargs):
        raise AssertionError("unpickled a field of the zip")

    monkeypatch.setattr(cloudpickle, "loads", refuse)
    monkeypatch.setattr(pickle, "loads", refuse)
    policy = load_policy(str(path), task="door")
    monkeypatch.undo()
    algo = kind.split("-")[0]
    assert policy.info.method == f"sb3-{algo}" and policy.info.extra["n_stack"] == (3 if kind == "ppo-stack" else 1)
    keys = policy.info.obs_keys
    env = gym.make("m3l_eval/Door-v0", obs_keys=keys)
    obs, _ = env.reset(seed=11)
    venv.seed(11)
    sb3_obs = venv.reset()
    policy.bind([env])
    for _ in range(12):
        expected, _ = model.predict(sb3_obs, deterministic=True)
        batch = {k: v[None, None] for k, v in to_policy_units(obs, keys).items()}
        action = policy.act(batch, np.array([0]), True, None)
        assert np.array_equal(action, expected)
        obs, *_ = env.step(action[0])
        sb3_obs, *_ = venv.step(expected)
    sampled = [policy.act(batch, np.array([0]), False, [np.random.default_rng(3)]) for _ in range(2)]
    assert sampled[0].shape == (1, 6) and np.all(np.abs(sampled[0]) <= 1.0)
    if algo != "td3":  # TD3 has no stochastic policy
        assert not np.array_equal(sampled[0], action)


class _Payload:
    """Unpickling it creates `marker`: proof that a loader ran code from the file."""

    def __init__(self, marker):
        self.marker = str(marker)

    def __reduce__(self):
        return (open, (self.marker, "w"))


def _rewrite(src, dst, data=None, weights=None):
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dst, "w") as zout:
        for item in zin.infolist():
            content = zin.read(item.filename)
            if item.filename == "data" and data is not None:
                content = json.dumps(data(json.loads(content))).encode()
            if item.filename == "policy.pth" and weights is not None:
                content = weights
            zout.writestr(item, content)
    return dst


def _serialized(obj):
    return {":type:": "<class 'collections.deque'>", ":serialized:": base64.b64encode(pickle.dumps(obj)).decode()}


def test_a_pickle_payload_runs_only_with_the_trust_flag(ppo_zip, tmp_path, capsys):
    import torch

    marker = tmp_path / "ran"
    in_data = _rewrite(ppo_zip, tmp_path / "data.zip", data=lambda d: {**d, "ep_info_buffer": _serialized(_Payload(marker))})
    safe = load_policy(str(in_data), task="door")  # rebuilt from the plain fields: the payload is never decoded
    assert not marker.exists()
    trusted = load_policy(str(in_data), task="door", options=PolicyOptions(trust_pickle=True))
    assert marker.exists()  # the payload was live: SB3's own loader ran it, as the flag says
    assert safe.info.digest == trusted.info.digest and safe.info.method == trusted.info.method
    marker.unlink()

    buffer = io.BytesIO()
    torch.save({"weight": _Payload(marker)}, buffer)
    in_weights = _rewrite(ppo_zip, tmp_path / "weights.zip", weights=buffer.getvalue())
    for trust in ([], ["--trust-pickle"]):  # policy.pth is read with weights_only=True even when trusted
        _one_line_exit_2(capsys, ["noise", "--policy", str(in_weights), "--task", "door", "--store",
                                  str(tmp_path / "s.sqlite"), *trust], "holds more than tensors")
        assert not marker.exists()


@pytest.mark.parametrize("edit, fragment", [
    (lambda d: {**d, "policy_kwargs": {":type:": "<class 'dict'>", ":serialized:": "gASVAAAAAA==", "net_arch": [16],
                                       "features_extractor_class": "<class 'my_lab.nets.Extractor'>"}},
     "policy_kwargs['features_extractor_class'] is <class 'my_lab.nets.Extractor'>"),
    (lambda d: {**d, "policy_class": {**d["policy_class"], "__module__": "my_lab.policies"}},
     "is not one of stable-baselines3's own"),
])
def test_what_only_unpickling_could_rebuild_is_refused_naming_the_flag(ppo_zip, tmp_path, capsys, edit, fragment):
    path = _rewrite(ppo_zip, tmp_path / "custom.zip", data=edit)
    err = _one_line_exit_2(capsys, ["noise", "--policy", str(path), "--task", "door", "--store",
                                    str(tmp_path / "s.sqlite")], fragment)
    assert "--trust-pickle" in err


def test_bad_sb3_files_are_one_line_exit_2(ppo_zip, tmp_path, capsys):
    store = ["--store", str(tmp_path / "s.sqlite")]
    (tmp_path / "text.zip").write_text("not a zip")
    with zipfile.ZipFile(tmp_path / "other.zip", "w") as z:
        z.writestr("notes.txt", "hello")
    _one_line_exit_2(capsys, ["noise", "--policy", str(tmp_path / "text.zip"), "--task", "door", *store],
                     "cannot read it as a stable-baselines3 zip")
    _one_line_exit_2(capsys, ["noise", "--policy", str(tmp_path / "other.zip"), "--task", "door", *store],
                     "not a stable-baselines3 model")
    _one_line_exit_2(capsys, ["noise", "--policy", str(ppo_zip), *store], "pass --task")
    _one_line_exit_2(capsys, ["noise", "--policy", str(ppo_zip), "--task", "insertion", *store],
                     "its actions have shape (6,), the task's (3,)")
    _one_line_exit_2(capsys, ["noise", "--policy", str(ppo_zip), "--task", "door", "--seed", "-1", *store],
                     "--seed (the training seed) must lie in")


# ---- Python policies: entry points and module:factory ----------------------------------------------

POLICY_MODULE = '''
import numpy as np


class Still:
    """Holds still whatever it sees, so its return cannot depend on observation noise."""

    def __init__(self, value=0.0):
        self.value = value

    def act(self, obs, active, deterministic, rngs):
        assert obs["image"].shape[1:] == (1, 64, 64, 3) and obs["image"].dtype == np.float32
        return np.full((len(active), 6), self.value, dtype=np.float32)


class Broken(Still):
    def act(self, obs, active, deterministic, rngs):
        raise ValueError("boom")


def make(value=0.0):
    return Still(value)
'''


@pytest.fixture
def installed(tmp_path, monkeypatch):
    """A package installed (on sys.path, with its dist-info) that registers two entry points."""
    site = tmp_path / "site"
    (site / "m3l_test_policies").mkdir(parents=True)
    (site / "m3l_test_policies" / "__init__.py").write_text(POLICY_MODULE)
    info = site / "m3l_test_policies-0.1.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: m3l-test-policies\nVersion: 0.1\n")
    (info / "entry_points.txt").write_text("[m3l_eval.policies]\ntest-still = m3l_test_policies:make\n"
                                           "test-broken = m3l_test_policies:Broken\n")
    monkeypatch.syspath_prepend(str(site))
    return site


def test_an_entry_point_policy_runs_through_a_protocol_with_paired_seeds(installed, protocol, tmp_path, capsys):
    store = tmp_path / "store.sqlite"
    assert main(["run", str(protocol), "--policy", "test-still:value=0.0", "--workers", "1", "--store", str(store),
                 "--quiet", "--seed", "4"]) == 0
    rows = _episodes(store)
    assert {(m, s) for m, s, *_ in rows} == {("test-still", 4)}
    clean = {seed: ret for _, _, cell, seed, ret in rows if cell == "{}"}
    noisy = {seed: ret for _, _, cell, seed, ret in rows if cell == NOISE_CELL}
    assert sorted(clean) == sorted(noisy) == [300, 301]
    assert clean == noisy  # same seeds, same initial states; this policy ignores what the noise changes
    with sqlite3.connect(store) as db:
        digest, source = db.execute("SELECT policy_digest, source FROM policies").fetchone()
    assert digest.startswith("python:entry-point:test-still:value=0.0@m3l-test-policies==0.1")
    assert source == "test-still:value=0.0"
    _one_line_exit_2(capsys, ["run", str(protocol), "--policy", "test-broken", "--workers", "1", "--store",
                              str(store), "--quiet"], "its act() raised ValueError: boom")
    assert _episodes(store) == rows  # nothing stored is lost


@pytest.mark.parametrize("ref, fragment", [
    ("no_such_module_m3l:make", "no module 'no_such_module_m3l'"),
    ("json:no_such_factory", "module 'json' has no 'no_such_factory'"),
    ("builtins:dict", "which has no act(obs, active, deterministic, rngs) method"),
    ("builtins:int:base", "is not NAME=VALUE"),
    ("builtins:int:base=99", "raised TypeError"),
    ("no-such-policy-name", "no policy 'no-such-policy-name'"),
    ("missing.zip", "no policy 'missing.zip'"),
])
def test_bad_python_references_are_one_line_exit_2(ref, fragment, tmp_path, capsys):
    _one_line_exit_2(capsys, ["noise", "--policy", ref, "--task", "door", "--store", str(tmp_path / "s.sqlite")],
                     fragment)


class _FirstFrames:
    """Asks for raw observations and keeps the first image each episode shows it."""

    def __init__(self):
        from m3l_eval.evaluate.policies import PolicyInfo

        self.info = PolicyInfo(task="door", method="raw", training_seed=0, digest="test:raw", obs_keys=("image",),
                               observations="raw")
        self.first = []

    def bind(self, envs):
        self.steps = 0

    def act(self, obs, active, deterministic, rngs):
        if self.steps == 0:
            self.first.append(obs["image"].copy())
        self.steps += 1
        return np.zeros((len(active), 6), dtype=np.float32)


def test_raw_observations_are_the_envs_own_frames(protocol):
    from m3l_eval.evaluate import load_protocol
    from m3l_eval.evaluate.episodes import run_episodes
    from m3l_eval.evaluate.external import ExternalPolicy

    tiny = load_protocol(protocol)
    inner = _FirstFrames()
    policy = ExternalPolicy(inner, inner.info, "test")
    for cell in tiny.cells:  # clean, then vision noise 0.1
        run_episodes(policy, "door", tiny, cell, [300])
    env = gym.make("m3l_eval/Door-v0", obs_keys=("image",))
    frame = env.reset(seed=300)[0]["image"]
    clean, noisy = inner.first
    assert clean.dtype == noisy.dtype == np.uint8 and clean.shape == (1, 64, 64, 3)
    assert np.array_equal(clean[0], frame)  # bit for bit the env's frame
    assert 5 < np.abs(noisy[0].astype(int) - frame).mean() < 40  # noise of sigma 0.1 (x 255), rounded to uint8


def test_the_readme_example_works_as_written(tmp_path):
    """The README's policy file and its noise command, in a fresh folder, as a console script."""
    readme = (Path(__file__).resolve().parents[2] / "README.md").read_text()
    section = readme[readme.index("## Evaluate your own policy"):]
    (tmp_path / "my_policy.py").write_text(re.search(r"```python\n(.*?)```", section, re.S).group(1))
    command = re.search(r"```bash\n(m3l-eval noise --policy my_policy.*?)\n```", section, re.S).group(1).split()
    command[command.index("--episodes") + 1] = "1"  # the command as written, over one episode per cell
    script = shutil.which("m3l-eval", path=str(Path(sys.executable).parent)) or "m3l-eval"
    done = subprocess.run([script, *command[1:], "--quiet"], cwd=tmp_path, capture_output=True, text=True,
                          timeout=600)
    assert done.returncode == 0, done.stderr
    assert "my-push" in done.stdout and (tmp_path / "reports" / "my-push" / "README.md").is_file()
    rows = _episodes(tmp_path / "results" / "mine.sqlite")
    assert {m for m, *_ in rows} == {"my-push"} and len({c for _, _, c, _, _ in rows}) == 16
