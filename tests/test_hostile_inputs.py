"""The catalogue of hostile inputs and faults: one section per kind, each case one clear line and
exit status 2 (or a clean resume, for faults), with nothing stored lost.

A new defect of a kind belongs in its kind's section, so the next one like it is caught here.
"""

import json
import sqlite3
import textwrap
from pathlib import Path

import pytest

from m3l_eval.cli import main
from m3l_eval.evaluate import ProtocolError, parse_protocol
from m3l_eval.store import ResultsStore


def one_line_exit_2(capsys, argv, *fragments):
    """Run the CLI; assert exit 2, one stderr line with each fragment, no traceback. Returns the line."""
    assert main(argv) == 2
    captured = capsys.readouterr()
    err = captured.err.strip()
    assert "Traceback" not in captured.err
    assert len(err.splitlines()) == 1, err[:2000]
    for fragment in fragments:
        assert fragment in err, err[:2000]
    return err


def write_protocol(tmp_path, body: str, name: str = "p.toml"):
    path = tmp_path / name
    path.write_text(textwrap.dedent(body))
    return path


CLEAN = {"name": "h", "task": "insertion", "episodes": 2,
         "axes": {"v": {"factor": "gaussian_noise", "modality": "vision", "levels": [0.1]}}}


# ---- sizes: episode counts ------------------------------------------------------------------------

@pytest.mark.parametrize("episodes", [10 ** 8, 10 ** 12, 2 ** 62])
def test_a_huge_episode_count_in_a_protocol_is_refused_at_load(episodes):
    with pytest.raises(ProtocolError, match="at most 1,000,000"):
        parse_protocol({**CLEAN, "episodes": episodes})


def test_a_huge_episode_count_on_the_command_line_is_one_line(capsys, tmp_path):
    path = write_protocol(tmp_path, """
        name = "h"
        task = "insertion"
        episodes = 2
    """)
    store = tmp_path / "s.sqlite"
    one_line_exit_2(capsys, ["run", str(path), "--policy", "random", "--episodes", str(10 ** 12),
                             "--store", str(store)], "--episodes must be at most 1,000,000")
    assert not store.exists()  # refused before the store is made


def test_a_huge_episode_count_in_a_protocol_file_is_one_line(capsys, tmp_path):
    path = write_protocol(tmp_path, """
        name = "h"
        task = "insertion"
        episodes = 1000000000000
    """)
    one_line_exit_2(capsys, ["run", str(path), "--policy", "random", "--store", str(tmp_path / "s.sqlite")],
                    "`episodes` is 1000000000000", "at most 1,000,000")


@pytest.mark.parametrize("command", [["expert"], ["card", "nothing.safetensors"]])
def test_a_huge_episode_count_for_expert_and_card_is_one_line(capsys, command):
    one_line_exit_2(capsys, [*command, "--episodes", str(10 ** 12)], "--episodes must be at most")


def test_with_episodes_refuses_a_huge_count_before_building_seeds():
    protocol = parse_protocol(CLEAN)
    with pytest.raises(ProtocolError, match="at most 1,000,000"):
        protocol.with_episodes(10 ** 12)
    assert len(protocol.with_episodes(1_000_000).seeds) == 1_000_000


# ---- values that pass a type check but break mid-sweep --------------------------------------------

@pytest.mark.parametrize("level", [1e300, 1e7, {"vision": 1e300}])
def test_an_overflowing_sigma_is_refused_at_load(level):
    axes = {"v": {"factor": "gaussian_noise", "modality": "both" if isinstance(level, dict) else "vision",
                  "levels": [level]}}
    with pytest.raises(ProtocolError, match="gaussian_noise sigma"):
        parse_protocol({**CLEAN, "axes": axes})


def test_a_large_but_finite_sigma_still_loads_and_describes():
    protocol = parse_protocol({**CLEAN, "axes": {"v": {"factor": "gaussian_noise", "modality": "vision",
                                                     "levels": [1e6]}}})
    cell = protocol.cells[-1]
    assert protocol.describe(cell)["v"]["variance_vision"] == 1e12


def test_an_overflowing_sigma_in_a_file_is_one_line_and_stores_nothing(capsys, tmp_path):
    path = write_protocol(tmp_path, """
        name = "h"
        task = "insertion"
        episodes = 1
        [axes.v]
        factor = "gaussian_noise"
        modality = "tactile"
        levels = [1e300]
    """)
    store = tmp_path / "s.sqlite"
    one_line_exit_2(capsys, ["run", str(path), "--policy", "random", "--store", str(store)],
                    "axes.v", "gaussian_noise sigma")
    assert not store.exists()


@pytest.mark.parametrize("axes", [
    {"e": {"factor": "camera_pose", "axis": "elevation", "levels": [140.0]}},
    {"e": {"factor": "camera_pose", "axis": "elevation", "levels": [-50.0]}},  # insertion's view is at -45
    {"e": {"factor": "camera_pose", "levels": [{"elevation": 200.0, "azimuth": 5.0}]}},
])
def test_a_camera_past_the_pole_is_refused_at_load(axes):
    with pytest.raises(ProtocolError, match="elevation"):
        parse_protocol({**CLEAN, "axes": axes})


def test_a_camera_within_range_still_loads():
    parse_protocol({**CLEAN, "axes": {"e": {"factor": "camera_pose", "axis": "elevation", "levels": [-40.0, 60.0]}}})


def test_a_camera_past_the_pole_without_a_task_is_refused_when_planned(capsys, tmp_path):
    path = write_protocol(tmp_path, """
        name = "h"
        episodes = 1
        [axes.e]
        factor = "camera_pose"
        axis = "elevation"
        levels = [10.0, 170.0]
    """)
    one_line_exit_2(capsys, ["run", str(path), "--policy", "expert", "--task", "door",
                             "--store", str(tmp_path / "s.sqlite")],
                    "axes.e", "elevation")


# ---- resources: worker counts ---------------------------------------------------------------------

def test_too_many_workers_is_one_line_before_the_store_is_made(capsys, tmp_path):
    from m3l_eval.evaluate.executors import max_local_workers

    path = write_protocol(tmp_path, """
        name = "h"
        task = "insertion"
        episodes = 1
    """)
    store = tmp_path / "s.sqlite"
    one_line_exit_2(capsys, ["run", str(path), "--policy", "random", "--workers", str(max_local_workers() + 1),
                             "--store", str(store)], "--workers", f"at most {max_local_workers()}")
    assert not store.exists()


def test_too_many_workers_for_the_gate_is_one_line(capsys, tmp_path):
    one_line_exit_2(capsys, ["regress", "--baseline", str(tmp_path / "none.json"), "--workers", "1000000"],
                    "--workers 1000000", "per core")


def test_make_executor_refuses_too_many_local_workers_but_not_a_cluster_count():
    from m3l_eval.evaluate.executors import ExecutorError, check_workers, make_executor, max_local_workers

    with pytest.raises(ExecutorError, match="per core"):
        make_executor("local", max_local_workers() + 1)
    check_workers(max_local_workers())
    check_workers(10 * max_local_workers(), "ray")  # a cluster's cores are not this machine's


# ---- sizes: many cells ----------------------------------------------------------------------------

def test_a_protocol_of_many_cells_plans_every_cell_once_in_order(tmp_path):
    """The planner was quadratic (a list-membership test per cell): 20k cells took over a minute.
    Its time is benchmarked in tests/benchmarks/test_plan_speed.py; here, that the plan is right."""
    from m3l_eval.evaluate import plan_sweep

    n = 20_000
    protocol = parse_protocol({"name": "many", "task": "insertion", "episodes": 3, "axes": {
        "v": {"factor": "gaussian_noise", "modality": "vision", "levels": [i * 1e-6 for i in range(1, n + 1)]}}})
    with ResultsStore(tmp_path / "s.sqlite") as store:
        plan = plan_sweep(protocol, ["random"], store, batch_size=2, log=lambda line: None)
    keys = [cell.key for cell in protocol.cells]
    assert len(set(keys)) == len(keys) == n + 1
    assert list(plan.cells.values()) == [tuple(keys)]
    assert len(plan.chunks) == 2 * (n + 1) and plan.total_episodes == 3 * (n + 1) and plan.skipped_episodes == 0
    assert [c.cell.key for c in plan.chunks[::2]] == keys
    assert [c.seeds for c in plan.chunks[:2]] == [tuple(protocol.seeds[:2]), tuple(protocol.seeds[2:])]


# ---- names: control characters and sizes ----------------------------------------------------------

@pytest.mark.parametrize("raw", [
    {**CLEAN, "name": "noise\x1b[2J"},  # a screen clear
    {**CLEAN, "name": "noise\n| forged | row |"},  # a forged table line
    {**CLEAN, "axes": {"v\x1b]0;title\x07": CLEAN["axes"]["v"]}},
    {**CLEAN, "name": "n" * 5000},
    {**CLEAN, "axes": {"v" * 5000: CLEAN["axes"]["v"]}},
])
def test_a_name_with_control_characters_or_too_long_is_refused_at_load(raw):
    with pytest.raises(ProtocolError) as info:
        parse_protocol(raw)
    message = str(info.value)
    assert message.isprintable() and len(message) < 400
    assert "control characters" in message or "characters long" in message


def test_a_control_character_in_a_protocol_file_name_is_one_escaped_line(capsys, tmp_path):
    path = write_protocol(tmp_path, r'''
        name = "clean\u001b[2J\r\nfake line"
        task = "insertion"
        episodes = 1
    ''')
    err = one_line_exit_2(capsys, ["run", str(path), "--policy", "random", "--store", str(tmp_path / "s.sqlite")],
                          "control characters")
    assert "\x1b" not in err and "\r" not in err


def test_a_huge_quoted_name_gives_a_short_line_with_its_mend(capsys, tmp_path):
    path = write_protocol(tmp_path, f'''
        name = "h"
        task = "{"x" * 2_000_000}\\u001b[2J"
        episodes = 1
    ''')
    err = one_line_exit_2(capsys, ["run", str(path), "--policy", "random", "--store", str(tmp_path / "s.sqlite")],
                          "unknown task", "characters cut", "available:")
    assert len(err) < 1200 and "\x1b" not in err


@pytest.mark.parametrize("key", ["task", "method"])
def test_a_huge_name_inside_a_checkpoint_gives_a_short_escaped_line(capsys, tmp_path, key):
    """A checkpoint's metadata is the file author's text: a 2 MB task or method name with a screen
    clear in it reaches the terminal as one short, escaped line, and the file is left as it was."""
    from safetensors import safe_open
    from safetensors.torch import load_file, save_file

    shipped = Path(__file__).resolve().parents[1] / "policies" / "insertion_v1-privileged-s0.safetensors"
    with safe_open(str(shipped), framework="pt") as handle:
        metadata = dict(handle.metadata())
    metadata[key] = "x" * 2_000_000 + "\x1b[2J"
    bad = tmp_path / "huge-name.safetensors"
    save_file(load_file(str(shipped)), str(bad), metadata=metadata)
    before = bad.read_bytes()
    err = one_line_exit_2(capsys, ["card", str(bad), "--episodes", "1"], str(bad)[:40], "characters cut")
    assert len(err) < 1200 and "\x1b" not in err
    assert bad.read_bytes() == before


def test_one_line_escapes_control_characters_and_keeps_both_ends():
    from m3l_eval.cli import one_line

    assert one_line("a\nb\x1b[2Jc\x00") == "a\\nb\\x1b[2Jc\\x00"
    long = "start " + "y" * 10_000 + " mend"
    out = one_line(long, limit=100)
    assert out.startswith("start ") and out.endswith(" mend") and len(out) < 200
    assert one_line("ünïcode is fine") == "ünïcode is fine"


# ---- stores: damaged files and full disks ---------------------------------------------------------

def _store_with_episodes(path, n=3000):
    with ResultsStore(path) as store:
        run = store.start_run("h", "d", "t", {})
        store.add_episodes([dict(run_id=run, policy_digest="p", task="insertion", method="random", training_seed=0,
                                 protocol="h", cell="{}", factor="clean", level="0", episode_seed=i,
                                 deterministic=True, success=i % 2 == 0, episode_return=0.0, length=10, realized={})
                            for i in range(n)])


def _damage(path):
    """Overwrite the second half of the file (the episodes' pages), keeping the header and schema."""
    data = bytearray(path.read_bytes())
    half = len(data) // 2
    data[half: len(data) - 4096] = bytes((i * 151 + 7) % 256 for i in range(len(data) - 4096 - half))
    path.write_bytes(bytes(data))


@pytest.mark.parametrize("argv", [
    ["report", "--out", "{tmp}/rep"],
    ["figures", "--out", "{tmp}/fig"],
    ["run", "{tmp}/p.toml", "--policy", "random", "--episodes", "1"],
])
def test_a_damaged_store_is_one_line_and_left_as_it_was(capsys, tmp_path, argv):
    write_protocol(tmp_path, """
        name = "h"
        task = "insertion"
        episodes = 1
    """)
    store = tmp_path / "s.sqlite"
    _store_with_episodes(store)
    _damage(store)
    before = store.read_bytes()
    one_line_exit_2(capsys, [a.format(tmp=tmp_path) for a in argv] + ["--store", str(store)],
                    "is damaged", "malformed", "restore it from a copy")
    assert store.read_bytes() == before


def test_a_store_fault_reading_is_a_store_error_naming_the_file(tmp_path):
    from m3l_eval.store import StoreError

    store = tmp_path / "s.sqlite"
    _store_with_episodes(store)
    _damage(store)
    with ResultsStore(store, readonly=True) as opened:
        with pytest.raises(StoreError, match=f"{store}.*is damaged"):
            opened.episodes()


class _DiskFillsAfter:
    """A connection whose disk fills after `chunks` chunks are written (SQLite's own error text)."""

    def __init__(self, db, chunks):
        self._db, self._left = db, chunks

    def __getattr__(self, name):
        return getattr(self._db, name)

    def __enter__(self):
        return self._db.__enter__()

    def __exit__(self, *exc):
        return self._db.__exit__(*exc)

    def executemany(self, *args):
        if self._left == 0:
            raise sqlite3.OperationalError("database or disk is full")
        self._left -= 1
        return self._db.executemany(*args)


def test_a_full_disk_mid_sweep_is_one_line_and_the_rerun_resumes(capsys, tmp_path, monkeypatch):
    path = write_protocol(tmp_path, """
        name = "h"
        task = "insertion"
        episodes = 3
    """)
    store = tmp_path / "s.sqlite"
    argv = ["run", str(path), "--policy", "random", "--batch-size", "1", "--workers", "1", "--quiet",
            "--store", str(store)]
    start_run = ResultsStore.start_run

    def start_then_fill(self, *args, **kwargs):
        run_id = start_run(self, *args, **kwargs)
        self.db = _DiskFillsAfter(self.db, chunks=1)
        return run_id

    monkeypatch.setattr(ResultsStore, "start_run", start_then_fill)
    one_line_exit_2(capsys, argv, "the disk is full", "rerun the same command")
    with ResultsStore(store, readonly=True) as opened:
        assert opened.count() == 1  # the chunk finished before the disk filled is kept
    monkeypatch.setattr(ResultsStore, "start_run", start_run)
    assert main(argv) == 0
    assert "resuming: 1 of 3 episodes" in capsys.readouterr().out
    with ResultsStore(store, readonly=True) as opened:
        frame = opened.episodes()
    assert sorted(frame["episode_seed"]) == [0, 1, 2]  # none lost, none twice


# ---- policies: one bad among good ones -----------------------------------------------------------

def test_a_sweep_refused_for_its_second_policy_stores_nothing_of_the_first(capsys, tmp_path):
    path = write_protocol(tmp_path, """
        name = "other"
        task = "insertion"
        episodes = 1
    """)
    bad = tmp_path / "bad.safetensors"
    bad.write_bytes(b"not a checkpoint at all")
    store = tmp_path / "s.sqlite"
    _store_with_episodes(store, n=1)  # an existing store: it must come out as it went in
    one_line_exit_2(capsys, ["run", str(path), "--policy", "random", "--policy", str(bad), "--store", str(store)],
                    str(bad))
    db = sqlite3.connect(store)
    try:
        assert db.execute("SELECT COUNT(*) FROM policies").fetchone()[0] == 0
        assert db.execute("SELECT COUNT(*) FROM episodes").fetchone()[0] == 1
    finally:
        db.close()


@pytest.mark.parametrize("policies", [["random", "{bad}"], ["expert"]])  # a bad file; no expert for hand_pen
def test_a_sweep_refused_for_a_policy_creates_no_store_and_no_folder(capsys, tmp_path, policies):
    path = write_protocol(tmp_path, """
        name = "h"
        task = "hand_pen"
        episodes = 1
    """)
    bad = tmp_path / "bad.safetensors"
    bad.write_bytes(b"not a checkpoint at all")
    store = tmp_path / "new" / "folder" / "s.sqlite"
    argv = ["run", str(path), "--store", str(store)]
    for ref in policies:
        argv += ["--policy", ref.format(bad=bad)]
    one_line_exit_2(capsys, argv)
    assert not (tmp_path / "new").exists()


# ---- concurrency: two sweeps into one store ------------------------------------------------------

class _FakeExecutor:
    """Hands back made-up results chunk by chunk; `between()` runs before chunk `at` is handed back."""

    def __init__(self, between=None, at=0):
        self.between, self.at = between, at

    def describe(self):
        return {"backend": "fake"}

    def map(self, chunks):
        from m3l_eval.evaluate.episodes import EpisodeResult

        for i, chunk in enumerate(chunks):
            if i == self.at and self.between is not None:
                self.between()
            yield chunk, [EpisodeResult(seed, True, 1.0, 5, {}) for seed in chunk.seeds]


def _noise_protocol(modality):
    return parse_protocol({"name": "shared", "task": "insertion", "episodes": 2,
                           "axes": {"n": {"factor": "gaussian_noise", "modality": modality, "levels": [0.1]}}})


def test_two_sweeps_started_together_with_different_definitions_cannot_both_store(tmp_path):
    """The second sweep passes the check at its start (nothing is stored yet), then the first runs
    whole before the second's first chunk is written: that write is refused, nothing of it stored."""
    from m3l_eval.evaluate import execute_sweep, plan_sweep

    path = tmp_path / "s.sqlite"
    first, second = ResultsStore(path), ResultsStore(path)
    plan_a = plan_sweep(_noise_protocol("vision"), ["random"], first, batch_size=1, log=lambda line: None)
    plan_b = plan_sweep(_noise_protocol("tactile"), ["random"], second, batch_size=1, log=lambda line: None)
    meanwhile = _FakeExecutor(between=lambda: execute_sweep(plan_a, first, _FakeExecutor()))
    with pytest.raises(ProtocolError, match="defined differently by a sweep running beside this one"):
        execute_sweep(plan_b, second, meanwhile)
    frame = first.episodes("shared")
    assert len(frame) == plan_a.total_episodes and frame["run_id"].nunique() == 1  # only the first's episodes
    first.close(), second.close()


def test_two_sweeps_of_one_definition_share_a_store(tmp_path):
    from m3l_eval.evaluate import execute_sweep, plan_sweep

    path = tmp_path / "s.sqlite"
    first, second = ResultsStore(path), ResultsStore(path)
    plan_a = plan_sweep(_noise_protocol("vision"), ["random"], first, batch_size=1, log=lambda line: None)
    plan_b = plan_sweep(_noise_protocol("vision"), ["random"], second, batch_size=1, log=lambda line: None)
    execute_sweep(plan_a, first, _FakeExecutor(between=lambda: execute_sweep(plan_b, second, _FakeExecutor()), at=1))
    assert len(first.episodes("shared")) == plan_a.total_episodes  # unique keys: nothing twice
    first.close(), second.close()


def test_a_store_another_process_is_creating_is_waited_for_not_refused(tmp_path):
    """Two sweeps making one new store at the same moment: the second finds the file with its schema
    not yet committed; it waits for the creator's write lock instead of refusing the file as foreign."""
    import threading
    import time

    from m3l_eval.store.sqlite import SCHEMA, SCHEMA_VERSION, _statements

    path = tmp_path / "s.sqlite"
    creator = sqlite3.connect(path, check_same_thread=False)
    creator.execute("PRAGMA journal_mode=WAL")
    creator.execute("BEGIN IMMEDIATE")  # as ResultsStore does: the file exists, its schema is not in yet

    def finish():
        time.sleep(0.5)
        for statement in _statements(SCHEMA):
            creator.execute(statement)
        creator.execute("INSERT OR IGNORE INTO meta VALUES ('schema_version', ?)", (str(SCHEMA_VERSION),))
        creator.commit()

    thread = threading.Thread(target=finish)
    thread.start()
    try:
        with ResultsStore(path, timeout=10) as store:
            assert store.count() == 0
    finally:
        thread.join()
        creator.close()


def test_an_empty_foreign_sqlite_file_is_still_refused_unchanged(tmp_path):
    from m3l_eval.store import StoreError

    path = tmp_path / "foreign.db"
    db = sqlite3.connect(path)
    db.execute("PRAGMA user_version = 7")  # a file with a header and no tables
    db.close()
    before = path.read_bytes()
    with pytest.raises(StoreError, match="not an m3l-eval results store"):
        ResultsStore(path)
    assert path.read_bytes() == before


# ---- frozen-encoder files -----------------------------------------------------------------------

@pytest.mark.parametrize("config", [None, "{not json", '{"img_size": 64}', '{"img_size": 64, "patch_size": 16, '
                                    '"embed_dim": -8, "depth": 1, "num_heads": 2, "mlp_ratio": 4.0, '
                                    '"mean": [0, 0, 0], "std": [1, 1, 1]}'])
def test_a_malformed_frozen_encoder_file_is_one_line(tmp_path, capsys, config):
    import torch
    from safetensors.torch import save_file

    from m3l_eval.models.frozen import FORMAT

    path = tmp_path / "enc.safetensors"
    meta = {"format": FORMAT, **({"config": config} if config is not None else {})}
    save_file({"w": torch.zeros(2)}, str(path), metadata=meta)
    before = path.read_bytes()
    out = tmp_path / "run" / "x.safetensors"
    assert main(["train", "--task", "door", "--method", "frozen", "--encoder", str(path), "--out", str(out)]) == 2
    captured = capsys.readouterr()
    err = captured.err.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in captured.err and str(path) in err, err
    assert path.read_bytes() == before and not out.exists()


# ---- report folders -----------------------------------------------------------------------------

def test_a_report_write_killed_half_way_leaves_a_folder_the_same_command_may_write_again(tmp_path, monkeypatch):
    import sys

    sys.path.insert(0, str(Path(__file__).parent / "report"))
    from simstore import NOISE_CELLS, fill_store

    from m3l_eval.report import build
    from m3l_eval.report.folders import check_output_folder, is_report_folder
    store = tmp_path / "s.sqlite"
    fill_store(store, {"m3l": {c: 0.5 for c in NOISE_CELLS}}, episodes=4)
    with ResultsStore(store) as s:
        episodes = s.episodes()
    out = tmp_path / "report"

    def killed(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(build, "html_page", killed)  # the kill lands after the tables and figures
    with pytest.raises(KeyboardInterrupt):
        build.write_report(out, episodes, examples=False, reconstructions=False, log=lambda *_: None)
    assert any(out.rglob("*.csv")) and is_report_folder(out)
    assert check_output_folder(out) == out  # the rerun is allowed in, not refused as someone else's folder
    monkeypatch.undo()
    build.write_report(out, episodes, examples=False, reconstructions=False, log=lambda *_: None)
    assert json.loads((out / "report.json").read_text())["complete"] is True
