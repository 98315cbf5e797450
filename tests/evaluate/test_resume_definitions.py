"""A resume reuses stored episodes only for a protocol defined as they were: an axis changed under
the same name is refused, while more seeds, more levels, new axes or new comments resume."""

import json
import shutil
from pathlib import Path

import pytest

from m3l_eval.cli import _warn_mixed_definitions, main
from m3l_eval.evaluate import execute_sweep, load_protocol, plan_sweep
from m3l_eval.evaluate.definitions import OBSERVATION_ORDER, conflicts_among, definition_conflict
from m3l_eval.evaluate.executors import LocalExecutor
from m3l_eval.evaluate.protocol import ProtocolError
from m3l_eval.store import ResultsStore

ROOT = Path(__file__).resolve().parents[2]
TEXT = ('# {comment}\nname = "edited"\ntask = "insertion"\nepisodes = {episodes}\nfirst_seed = 70\n'
        '[axes.cam]\nfactor = "camera_pose"\naxis = "{axis}"\nlevels = [{levels}]\n')


def _write(path, comment="first", episodes=1, axis="azimuth", levels="10.0"):
    path.write_text(TEXT.format(comment=comment, episodes=episodes, axis=axis, levels=levels))
    return load_protocol(path)


def _run(protocol, store_path):
    with ResultsStore(store_path) as store:
        execute_sweep(plan_sweep(protocol, ["random"], store, batch_size=2), store, LocalExecutor(1))


def test_an_axis_changed_under_the_same_name_is_refused_and_an_extended_one_resumes(tmp_path):
    path, store_path = tmp_path / "p.toml", tmp_path / "s.sqlite"
    _run(_write(path), store_path)
    with ResultsStore(store_path) as store:
        with pytest.raises(ProtocolError, match="the protocol 'edited' in this store was defined differently "
                                                r"\(axis 'cam' is .*elevation.*azimuth.*\); rename it or use a new store"):
            plan_sweep(_write(path, axis="elevation"), ["random"], store)
        # New comment, more episodes, one more level: the stored episodes still mean the same.
        plan = plan_sweep(_write(path, comment="second", episodes=2, levels="10.0, 20.0"), ["random"], store,
                          batch_size=1)
        assert plan.total_episodes == 3 * 2 and plan.skipped_episodes == 2


def test_a_plan_is_checked_again_when_it_runs(tmp_path):
    store_path = tmp_path / "s.sqlite"
    with ResultsStore(store_path) as store:
        plan = plan_sweep(_write(tmp_path / "a.toml"), ["random"], store)
    _run(_write(tmp_path / "b.toml", axis="elevation"), store_path)  # another sweep, same name, meanwhile
    with ResultsStore(store_path) as store, pytest.raises(ProtocolError, match="defined differently"):
        execute_sweep(plan, store, LocalExecutor(1))


def test_the_cli_refuses_a_redefined_protocol_in_one_line(tmp_path, capsys):
    path, store = tmp_path / "p.toml", str(tmp_path / "s.sqlite")
    _write(path)
    assert main(["run", str(path), "--policy", "random", "--store", store, "--workers", "1", "--quiet"]) == 0
    _write(path, levels="20.0")  # a level dropped, one added: the summary shows only this file's cells
    capsys.readouterr()
    assert main(["run", str(path), "--policy", "random", "--store", store, "--workers", "1", "--quiet"]) == 0
    out = capsys.readouterr().out
    assert "cam=20 " in out and "cam=10 " not in out
    _write(path, axis="distance", levels="0.9")
    assert main(["run", str(path), "--policy", "random", "--store", store, "--workers", "1", "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert "defined differently" in err and "rename it or use a new store" in err and len(err.splitlines()) == 1


def test_the_committed_paper_store_resumes_its_unchanged_protocols(tmp_path):
    store_path = tmp_path / "paper.sqlite"
    shutil.copy(ROOT / "reports/paper/store.sqlite", store_path)  # a copy: the committed file is never opened
    protocol = load_protocol(ROOT / "protocols/noise.toml").with_episodes(30)
    policy = str(ROOT / "policies/door-touch-mae-s0.safetensors")
    lines = []
    with ResultsStore(store_path) as store:
        # Its episodes were made with the MuJoCo and task code of their day: resuming onto them must be
        # asked for (tests/evaluate/test_resume_provenance.py); the definitions still match.
        plan = plan_sweep(protocol, [policy], store, log=lines.append, allow_provenance_change=True)
    # Everything it stored applies (clean, tactile, both) and is reused; the vision cells are left out.
    assert plan.chunks == [] and plan.total_episodes == plan.skipped_episodes == 30 * 11
    lines = [line for line in lines if "trained with MuJoCo" not in line]
    assert len(lines) == 1 and "skipping 5 of 16 cells" in lines[0]


def _fake_run(store, text, provenance):
    run_id = store.start_run("mixed", "digest", text, provenance)
    store.add_policy("p", "p", "insertion", "random", 0, 0, {})
    store.add_episodes([{"run_id": run_id, "policy_digest": "p", "task": "insertion", "method": "random",
                         "training_seed": 0, "protocol": "mixed", "cell": f"{{\"r\":{run_id}}}", "factor": "a",
                         "level": "1", "episode_seed": 0, "deterministic": True, "success": True,
                         "episode_return": 0.0, "length": 1, "realized": {}}])


def test_a_report_of_a_store_that_mixes_definitions_warns_in_one_line(tmp_path, capsys):
    vision = {"name": "mixed", "axes": {"a": {"factor": "gaussian_noise", "modality": "vision", "levels": [0.1]}}}
    both = json.loads(json.dumps(vision))
    both["axes"]["a"]["modality"] = "both"
    with ResultsStore(tmp_path / "s.sqlite") as store:
        _fake_run(store, json.dumps(vision), {})
        _fake_run(store, json.dumps(both), {})
        assert "modality" in conflicts_among(store.protocol_runs("mixed"))
        _warn_mixed_definitions(store, store.episodes(), "s.sqlite")
    err = capsys.readouterr().err.strip()
    assert "warning: protocol 'mixed' in s.sqlite was run under different definitions" in err
    assert len(err.splitlines()) == 1


def test_a_combined_cell_run_before_the_fixed_order_counts_as_another_definition():
    raw = {"name": "g", "episodes": 1, "design": "grid", "axes": {
        "noise": {"factor": "gaussian_noise", "modality": "vision", "levels": [0.2]},
        "cv": {"factor": "constant_vision", "levels": ["initial"]}}}
    legacy = [(1, json.dumps(raw), "{}")]  # the grid applied noise first, then held the frame
    assert "another order" in definition_conflict(raw, legacy)
    assert definition_conflict(raw, [(1, json.dumps(raw), json.dumps({"observation_order": OBSERVATION_ORDER}))]) is None
    raw["axes"] = dict(reversed(list(raw["axes"].items())))  # declared in the fixed order: same episodes
    assert definition_conflict(raw, [(1, json.dumps(raw), "{}")]) is None
