"""A store refuses to resume onto episodes made with another MuJoCo, other task code or assets, or
another built-in policy version, unless asked; a checkpoint trained with another MuJoCo is named."""

import json
from pathlib import Path

import pytest

from m3l_eval.cli import main
from m3l_eval.evaluate import execute_sweep, plan_sweep
from m3l_eval.evaluate import resume_checks
from m3l_eval.evaluate.executors import LocalExecutor
from m3l_eval.evaluate.resume_checks import ProvenanceMismatchError, builtin_policy_version
from m3l_eval.store import ResultsStore

ROOT = Path(__file__).resolve().parents[2]


def _swept_store(tmp_path, make_protocol):
    protocol = make_protocol({}, episodes=2, name="prov")
    path = tmp_path / "s.sqlite"
    with ResultsStore(path) as store:
        plan = plan_sweep(protocol, ["random"], store, batch_size=2)
        with LocalExecutor(1) as executor:
            execute_sweep(plan, store, executor)
    return protocol, path


def _set_provenance(path, edit):
    with ResultsStore(path) as store:
        for run_id, text in store.db.execute("SELECT run_id, provenance FROM runs").fetchall():
            prov = json.loads(text)
            edit(prov)
            with store.db:
                store.db.execute("UPDATE runs SET provenance = ? WHERE run_id = ?", (json.dumps(prov), run_id))


@pytest.mark.parametrize("edit, fragment", [
    (lambda p: p["versions"].update(mujoco="0.0.1"), "MuJoCo 0.0.1 (installed: "),
    (lambda p: p.update(task_asset_digest="f" * 64), "other task code or assets (task-asset digest ffffffffffff"),
    (lambda p: p.update(builtin_policy_version="e" * 64), "another built-in policy version (eeeeeeeeeeee"),
    (lambda p: (p.pop("builtin_policy_version"), p["versions"].update({"m3l-eval": "0.0.9"})),
     "the built-in policies of m3l-eval 0.0.9"),
])
def test_resuming_onto_episodes_of_another_simulation_is_refused_unless_asked(tmp_path, make_protocol, edit,
                                                                               fragment):
    protocol, path = _swept_store(tmp_path, make_protocol)
    with ResultsStore(path) as store:  # unchanged: it resumes (nothing left to run)
        plan = plan_sweep(protocol, ["random"], store, batch_size=2)
        assert plan.chunks == [] and plan.skipped_episodes == 2
        assert json.loads(store.runs()["provenance"][0])["builtin_policy_version"] == builtin_policy_version()
    _set_provenance(path, edit)
    with ResultsStore(path) as store:
        with pytest.raises(ProvenanceMismatchError) as err:
            plan_sweep(protocol, ["random"], store, batch_size=2)
        message = str(err.value)
        assert fragment in message and "\n" not in message and "2 episodes of protocol 'prov' for random" in message
        assert message.endswith("give a new --store to keep them apart")
        assert store.count() == 2
        plan = plan_sweep(protocol, ["random"], store, batch_size=2, allow_provenance_change=True)
        assert plan.chunks == [] and plan.skipped_episodes == 2
        # A fresh protocol name in the same store has nothing stored to mix with.
        assert plan_sweep(make_protocol({}, episodes=2, name="other"), ["random"], store).chunks


def test_older_runs_that_recorded_nothing_are_not_judged(tmp_path, make_protocol):
    protocol, path = _swept_store(tmp_path, make_protocol)
    _set_provenance(path, lambda p: p.clear())
    with ResultsStore(path) as store:
        assert plan_sweep(protocol, ["random"], store, batch_size=2).skipped_episodes == 2


def test_the_sweep_command_refuses_in_one_line_and_keeps_the_store(tmp_path, capsys):
    protocol = tmp_path / "p.toml"
    protocol.write_text('name = "prov"\ntask = "insertion_v1"\nepisodes = 1\nfirst_seed = 5\n')
    store = tmp_path / "s.sqlite"
    argv = ["run", str(protocol), "--policy", "random", "--workers", "1", "--quiet", "--store", str(store)]
    assert main(argv) == 0
    _set_provenance(store, lambda p: p["versions"].update(mujoco="0.0.1"))
    capsys.readouterr()
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert "MuJoCo 0.0.1" in err and len(err.splitlines()) == 1 and "Traceback" not in err
    assert err.endswith("--allow-provenance-change to mix them on purpose")
    with ResultsStore(store, readonly=True) as kept:
        assert kept.count() == 1
    assert main([*argv, "--allow-provenance-change"]) == 0  # asked for: it resumes (nothing left to run)
    with ResultsStore(store, readonly=True) as kept:
        assert kept.count() == 1


def test_regress_into_a_kept_store_needs_the_flag_to_mix(tmp_path, capsys):
    protocol = tmp_path / "mini.toml"
    protocol.write_text('name = "mini"\ntask = "insertion_v1"\nepisodes = 1\nfirst_seed = 90000\n')
    store = tmp_path / "gate.sqlite"
    common = ["regress", "--baseline", str(tmp_path / "b.json"), "--workers", "1", "--store", str(store)]
    assert main([*common, "--update", "--protocol", str(protocol), "--policy", "expert"]) == 0
    _set_provenance(store, lambda p: p.update(task_asset_digest="0" * 64))
    capsys.readouterr()
    assert main(common) == 2
    err = capsys.readouterr().err.strip()
    assert "task-asset digest 000000000000" in err and err.endswith("--allow-provenance-change to resume onto them "
                                                                   "anyway") and len(err.splitlines()) == 1
    assert main([*common, "--allow-provenance-change"]) == 0


def test_a_checkpoint_trained_with_another_mujoco_is_named_in_one_line(tmp_path, monkeypatch):
    checkpoint = ROOT / "policies" / "door-m3l-s0.safetensors"
    if not checkpoint.is_file():
        pytest.skip("needs the shipped door M3L checkpoint")
    from m3l_eval.train.checkpoint import read_metadata

    recorded = read_metadata(checkpoint)["versions"]["mujoco"]
    lines = []
    monkeypatch.setattr(resume_checks, "_version", lambda package: "9.9.9" if package == "mujoco" else None)
    resume_checks.note_checkpoint_versions(str(checkpoint), lines.append)
    assert lines == [f"{checkpoint}: trained with MuJoCo {recorded}, MuJoCo 9.9.9 is installed: it may not act as its "
                     f"model card says (check it with m3l-eval card)"]
    monkeypatch.setattr(resume_checks, "_version", lambda package: recorded)
    resume_checks.note_checkpoint_versions(str(checkpoint), lines.append)
    resume_checks.note_checkpoint_versions("expert", lines.append)
    assert len(lines) == 1


def test_the_task_asset_digest_follows_task_code_and_not_the_experts_or_oracles(tmp_path):
    """An edit to a task's code or assets changes the digest (so a resume onto older episodes is
    refused); an edit to the scripted experts (the built-in policies' version) or the oracles does not."""
    import shutil

    from m3l_eval.store.provenance import folder_digest, task_asset_digest

    envs = tmp_path / "envs"
    shutil.copytree(ROOT / "m3l_eval" / "envs", envs, ignore=shutil.ignore_patterns("__pycache__"))
    before = folder_digest(envs)
    assert before == task_asset_digest()
    for name in ("experts.py", "insertion_oracles.py"):
        (envs / name).write_text((envs / name).read_text() + "\n# an edit\n")
    assert folder_digest(envs) == before
    (envs / "insertion_scene.py").write_text((envs / "insertion_scene.py").read_text() + "\n# an edit\n")
    assert folder_digest(envs) != before
