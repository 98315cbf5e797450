"""Sweeps end to end: pairing, executors agree bit for bit, kill-and-resume, the store, bad input."""

import json
import os
import signal
import sqlite3
import subprocess
import sys
import time

import numpy as np
import pytest

from m3l_eval.cli import main
from m3l_eval.evaluate import execute_sweep, plan_sweep
from m3l_eval.evaluate.episodes import Chunk
from m3l_eval.evaluate.executors import LocalExecutor
from m3l_eval.store import ResultsStore

AXES = {
    "vision": {"factor": "gaussian_noise", "modality": "vision", "levels": [0.3]},
    "constant": {"factor": "constant_vision", "levels": ["black"]},
}


def _sweep(protocol, refs, store_path, executor, batch_size=2):
    with ResultsStore(store_path) as store:
        plan = plan_sweep(protocol, refs, store, batch_size=batch_size)
        try:
            execute_sweep(plan, store, executor)
        finally:
            executor.close()
        frame = store.episodes()
    return frame.sort_values(["method", "cell", "episode_seed"]).reset_index(drop=True)


def _outcomes(frame):
    return frame[["method", "cell", "episode_seed", "success", "episode_return", "length"]]


def test_expert_ignores_vision_so_vision_factors_leave_it_unchanged(make_protocol, tmp_path):
    frame = _sweep(make_protocol(AXES, episodes=4), ["expert"], tmp_path / "s.sqlite", LocalExecutor(1))
    by_cell = {cell: group.sort_values("episode_seed") for cell, group in frame.groupby("cell")}
    clean = by_cell.pop("{}")
    assert clean["success"].all()
    for cell, group in by_cell.items():
        assert np.array_equal(group["episode_return"].to_numpy(), clean["episode_return"].to_numpy()), cell
        assert np.array_equal(group["length"].to_numpy(), clean["length"].to_numpy()), cell


def test_cells_are_paired_on_the_same_initial_states(make_protocol, tmp_path):
    axes = {**AXES, "pegs": {"factor": "object_set", "levels": ["heldout"]}}
    frame = _sweep(make_protocol(axes, episodes=3), ["random"], tmp_path / "s.sqlite", LocalExecutor(1))
    starts = frame.assign(start=frame["realized"].map(lambda r: json.dumps(
        [json.loads(r)["task"]["hole_offset"], json.loads(r)["task"]["start_xy"]])))
    assert (starts.groupby("episode_seed")["start"].nunique() == 1).all()
    assert starts["start"].nunique() == 3


def test_one_and_two_workers_give_identical_results(make_protocol, tmp_path):
    protocol = make_protocol(AXES, episodes=4)
    one = _sweep(protocol, ["random", "expert"], tmp_path / "one.sqlite", LocalExecutor(1))
    two = _sweep(protocol, ["random", "expert"], tmp_path / "two.sqlite", LocalExecutor(2))
    assert len(one) == 2 * 3 * 4
    assert _outcomes(one).equals(_outcomes(two))
    assert one["realized"].equals(two["realized"])


def test_ray_executor_matches_local(make_protocol, tmp_path):
    ray = pytest.importorskip("ray")
    from m3l_eval.evaluate.executors import RayExecutor

    protocol = make_protocol(AXES, episodes=2)
    local = _sweep(protocol, ["random"], tmp_path / "local.sqlite", LocalExecutor(1))
    try:
        remote = _sweep(protocol, ["random"], tmp_path / "ray.sqlite", RayExecutor(workers=2))
    finally:
        ray.shutdown()
    assert _outcomes(local).equals(_outcomes(remote))


def test_a_rerun_skips_what_is_stored_and_duplicates_nothing(make_protocol, tmp_path):
    protocol = make_protocol(AXES, episodes=2)
    store_path = tmp_path / "s.sqlite"
    first = _sweep(protocol, ["random"], store_path, LocalExecutor(1))
    before = store_path.read_bytes()
    with ResultsStore(store_path) as store:
        plan = plan_sweep(protocol, ["random"], store, batch_size=2)
        assert plan.chunks == [] and plan.skipped_episodes == len(first)
        assert execute_sweep(plan, store, LocalExecutor(1)) == 0
        assert store.count() == len(first)
        assert len(store.runs()) == 1  # a run that stores nothing records no provenance row
    assert store_path.read_bytes() == before  # a committed store re-swept is left as it was


def test_sigkill_mid_sweep_then_resume_loses_and_duplicates_nothing(tmp_path):
    store_path = tmp_path / "s.sqlite"
    protocol = tmp_path / "p.toml"
    protocol.write_text('name = "killme"\ntask = "insertion"\nepisodes = 6\nfirst_seed = 40\n'
                        '[axes.vision]\nfactor = "gaussian_noise"\nmodality = "vision"\nlevels = [0.2]\n')
    def sweep_into(path):
        return [sys.executable, "-m", "m3l_eval.cli", "run", str(protocol), "--policy", "random",
                "--store", str(path), "--workers", "1", "--batch-size", "2", "--quiet"]

    command = sweep_into(store_path)
    proc = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 120
    stored = 0
    while time.time() < deadline and proc.poll() is None:
        time.sleep(0.2)
        if store_path.exists():
            try:
                with sqlite3.connect(store_path, timeout=1) as db:
                    stored = db.execute("SELECT COUNT(*) FROM episodes").fetchone()[0]
            except sqlite3.OperationalError:
                continue
            if stored >= 2:
                break
    assert proc.poll() is None, "the sweep finished before it could be killed; make it longer"
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    assert 2 <= stored < 12
    assert subprocess.run(command, capture_output=True).returncode == 0
    with ResultsStore(store_path) as store:
        frame = store.episodes()
    assert len(frame) == 12
    assert not frame.duplicated(["cell", "episode_seed"]).any()
    # The resumed store holds exactly what an uninterrupted run gives.
    clean_path = tmp_path / "clean.sqlite"
    assert subprocess.run(sweep_into(clean_path), capture_output=True).returncode == 0
    with ResultsStore(clean_path) as store:
        reference = store.episodes()
    key = ["cell", "episode_seed"]
    assert _outcomes(frame.sort_values(key).reset_index(drop=True).assign(method="")).equals(
        _outcomes(reference.sort_values(key).reset_index(drop=True).assign(method="")))


def test_store_exports_and_keeps_provenance(make_protocol, tmp_path):
    pytest.importorskip("pyarrow")
    store_path = tmp_path / "s.sqlite"
    _sweep(make_protocol(AXES, episodes=1), ["expert"], store_path, LocalExecutor(1))
    with ResultsStore(store_path) as store:
        csv, parquet = store.export(tmp_path / "e.csv"), store.export(tmp_path / "e.parquet")
        run = store.runs().iloc[0]
    import pandas as pd

    assert len(pd.read_csv(csv)) == len(pd.read_parquet(parquet)) == 3
    prov = json.loads(run["provenance"])
    assert prov["versions"]["mujoco"] and prov["task_asset_digest"] and run["protocol_digest"]
    assert 'name": "test"' in run["protocol_text"] or "test" in run["protocol_text"]


BAD_PROTOCOLS = [
    ('name = "x"\nepisodes = 2\n[axes.a]\nfactor = "blur"\nlevels = [1]\n', "unknown factor 'blur'"),
    ('name = "x"\nepisodes = 2\n[axes.a]\nfactor = "gaussian_noise"\nmodality = "vision"\nlevels = [-0.1]\n',
     "must be >= 0.0"),
    ('name = "x"\nepisodes = 2\n[axes.a]\nfactor = "gaussian_noise"\nmodality = "vision"\nlevels = []\n',
     "non-empty list"),
    ('name = "x"\ntask = "juggling"\nepisodes = 2\n', "unknown task 'juggling'"),
    ('name = "x"\nepisodes = 2\ncolour = "red"\n', "unknown key(s) ['colour']"),
    ('name = "x"\nepisodes = 0\n', "`episodes` must be a positive integer"),
    ('name = "x"\nepisodes = 2\n[axes.a]\nfactor = "door_placement"\nlevels = ["generalization"]\n',
     "door_placement"),
    ('name = [1\n', "not valid TOML"),
    ('name = "x"\ntask = "insertion"\nepisodes = 2\n[axes.a]\nfactor = "object_set"\nlevels = ["held_out"]\n',
     "got 'held_out'"),
    ('name = "x"\nepisodes = 2\n[axes.a]\nfactor = "object_colour"\nlevels = ["blu"]\n', "has no colour 'blu'"),
    ('name = "x"\nepisodes = 2\ndesign = "grid"\n[axes.a]\nfactor = "camera_pose"\naxis = "azimuth"\nlevels = [5.0]\n'
     '[axes.b]\nfactor = "camera_pose"\naxis = "azimuth"\nlevels = [10.0]\n', "both set the camera azimuth"),
]


@pytest.mark.parametrize("text, fragment", BAD_PROTOCOLS)
def test_bad_protocol_files_give_one_line_and_exit_2(tmp_path, capsys, text, fragment):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    store_path = tmp_path / "s.sqlite"
    code = main(["run", str(path), "--policy", "expert", "--task", "insertion", "--store", str(store_path),
                 "--episodes", "1", "--quiet"])
    err = capsys.readouterr().err.strip()
    assert code == 2, err
    assert fragment in err and len(err.splitlines()) == 1


def test_wrong_task_for_the_policy_and_a_bad_store_exit_2_without_losing_data(tmp_path, capsys, make_protocol):
    path = tmp_path / "p.toml"
    path.write_text('name = "x"\ntask = "insertion"\nepisodes = 1\n')
    assert main(["run", str(path), "--policy", "expert", "--task", "door", "--store", str(tmp_path / "a.sqlite")]) == 2
    assert "door" in capsys.readouterr().err
    not_a_store = tmp_path / "notes.sqlite"
    not_a_store.write_text("my precious notes")
    assert main(["run", str(path), "--policy", "expert", "--store", str(not_a_store), "--quiet"]) == 2
    assert "not an m3l-eval results store" in capsys.readouterr().err
    assert not_a_store.read_text() == "my precious notes"
    assert main(["run", str(path), "--policy", "nothing/here*.pt", "--store", str(tmp_path / "b.sqlite")]) == 2
    assert "matches no file" in capsys.readouterr().err


def test_an_expert_for_a_task_without_one_is_refused_up_front(tmp_path, capsys):
    path = tmp_path / "p.toml"
    path.write_text('name = "x"\ntask = "hand_egg"\nepisodes = 1\n')
    assert main(["run", str(path), "--policy", "expert", "--store", str(tmp_path / "s.sqlite")]) == 2
    assert "has no scripted expert" in capsys.readouterr().err


def test_a_policy_file_rewritten_in_place_is_loaded_anew(recorder_loader, make_protocol, tmp_path):
    from m3l_eval.evaluate.episodes import Chunk, run_chunk

    path = tmp_path / "p.recorder"
    path.write_text("first")
    protocol = make_protocol({}, episodes=1)
    chunk = Chunk(str(path), "insertion", protocol, protocol.cells[0], protocol.seeds)
    run_chunk(chunk)
    run_chunk(chunk)
    assert len(recorder_loader) == 1  # cached while the file is unchanged
    path.write_text("second, retrained")
    run_chunk(chunk)
    assert len(recorder_loader) == 2


def test_a_chunk_runs_on_one_torch_thread_in_the_parent_too(recorder_loader, make_protocol, tmp_path):
    import torch

    path = tmp_path / "p.recorder"
    path.write_text("")
    protocol = make_protocol({}, episodes=1)
    before = torch.get_num_threads()
    torch.set_num_threads(2)  # as a many-core parent would have it; workers run on one thread
    try:
        list(LocalExecutor(1).map([Chunk(str(path), "insertion", protocol, protocol.cells[0], protocol.seeds)]))
        assert set(recorder_loader[-1].threads) == {1}
        assert torch.get_num_threads() == 2  # the caller's count is given back
    finally:
        torch.set_num_threads(before)
