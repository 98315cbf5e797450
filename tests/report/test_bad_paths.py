"""Bad output paths, foreign or unusable store files and damaged baselines: one line, exit 2, checked
before any work, and nothing that is already there changed (the audit's B3, B4, B11-B15)."""

import json
import os
import shutil
import sqlite3
import subprocess
import sys
from pathlib import Path

import pytest

from m3l_eval.cli import main
from m3l_eval.report.folders import OutputError, check_output_folder
from m3l_eval.report.gate import GateInputError, load_baseline, write_baseline
from m3l_eval.store import ResultsStore, StoreError
from gate_toy import TOY_PROTOCOL, write_policy  # noqa: F401  (registers the toy task and policy loader)
from simstore import fill_store

RATES = {"m3l": {"{}": 0.9, '{"vision":0.1}': 0.8, '{"vision":0.2}': 0.6, '{"vision":0.4}': 0.2,
                 '{"pegs":"heldout"}': 0.7}}
REPO = Path(__file__).resolve().parents[2]
REPORT = ["--no-examples", "--no-reconstructions"]


def _one_line_error(capsys, fragment):
    captured = capsys.readouterr()
    err = captured.err.strip()
    assert fragment in err, err
    assert len(err.splitlines()) == 1 and "Traceback" not in captured.err


@pytest.fixture(scope="module")
def sim_store(tmp_path_factory):
    path = tmp_path_factory.mktemp("store") / "s.sqlite"
    fill_store(path, RATES, episodes=4, rng=1)
    return path


def _tree(folder: Path) -> dict:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


# ---- B3: a folder that holds someone else's files is not written over -----------------------------

def test_report_and_figures_refuse_a_folder_of_foreign_files_and_leave_it_as_it_was(sim_store, tmp_path, capsys):
    project = tmp_path / "project"
    project.mkdir()
    (project / "README.md").write_text("# my project\nprecious\n")
    before = _tree(project)
    assert main(["report", "--store", str(sim_store), "--out", str(project), *REPORT]) == 2
    _one_line_error(capsys, "holds files m3l-eval did not write there (no report.json")
    assert main(["figures", "--store", str(sim_store), "--out", str(project), "--no-render"]) == 2
    _one_line_error(capsys, "holds files m3l-eval did not write there (no figures.json or README.md of earlier paper "
                            "figures")
    assert _tree(project) == before


def test_a_sweeps_out_is_checked_before_the_sweep_runs(tmp_path, capsys):
    protocol = tmp_path / "p.toml"
    protocol.write_text('name = "x"\ntask = "insertion"\nepisodes = 1\n')
    (tmp_path / "project").mkdir()
    (tmp_path / "project" / "index.html").write_text("<p>mine</p>")
    (tmp_path / "afile").write_text("a file")
    store = tmp_path / "s.sqlite"
    for out, fragment in (("project", "holds files m3l-eval did not write"), ("afile", "is a file, not a folder")):
        assert main(["run", str(protocol), "--policy", "expert", "--workers", "1", "--quiet", "--store", str(store),
                     "--out", str(tmp_path / out)]) == 2
        _one_line_error(capsys, fragment)
        assert not store.exists()  # refused before anything ran
    assert (tmp_path / "project" / "index.html").read_text() == "<p>mine</p>"


def test_a_report_or_figures_folder_this_tool_wrote_is_written_again(sim_store, tmp_path, capsys):
    out, paper = tmp_path / "r", tmp_path / "paper"
    for _ in range(2):
        assert main(["report", "--store", str(sim_store), "--out", str(out), *REPORT]) == 0
        assert main(["figures", "--store", str(sim_store), "--out", str(paper), "--no-render"]) == 0
    assert main(["report", "--store", str(sim_store), "--out", str(tmp_path / "empty"), *REPORT]) == 0


def test_a_folder_drawn_from_one_store_is_refused_to_another_and_left_as_it_was(sim_store, tmp_path, capsys):
    other = tmp_path / "other.sqlite"
    fill_store(other, RATES, episodes=4, rng=2)
    out, paper = tmp_path / "r", tmp_path / "paper"
    assert main(["report", "--store", str(sim_store), "--out", str(out), *REPORT]) == 0
    assert main(["figures", "--store", str(sim_store), "--out", str(paper), "--no-render"]) == 0
    assert json.loads((paper / "figures.json").read_text())["store"]["path"] == str(sim_store)
    before = (_tree(out), _tree(paper))
    assert main(["report", "--store", str(other), "--out", str(out), *REPORT]) == 2
    _one_line_error(capsys, f"holds report drawn from another store ({sim_store}), not {other}")
    assert main(["figures", "--store", str(other), "--out", str(paper), "--no-render"]) == 2
    _one_line_error(capsys, f"holds paper figures drawn from another store ({sim_store}), not {other}")
    protocol = tmp_path / "p.toml"
    protocol.write_text('name = "x"\ntask = "insertion"\nepisodes = 1\n')
    assert main(["run", str(protocol), "--policy", "expert", "--workers", "1", "--quiet", "--store", str(other),
                 "--out", str(out)]) == 2  # a sweep's report too, before the sweep runs
    _one_line_error(capsys, "drawn from another store")
    assert (_tree(out), _tree(paper)) == before
    # The same store under another path (a copy) is the same store: its identity is its first run's.
    copy = tmp_path / "moved.sqlite"
    shutil.copy(sim_store, copy)
    assert main(["report", "--store", str(copy), "--out", str(out), *REPORT]) == 0


def test_a_redraw_removes_what_the_earlier_drawing_made_and_this_one_does_not(sim_store, tmp_path):
    out = tmp_path / "r"
    assert main(["report", "--store", str(sim_store), "--out", str(out), *REPORT]) == 0
    stale = out / "figures" / "heatmap_gone_insertion.png"
    stale.write_bytes(b"an earlier drawing's figure")
    mine = out / "notes.txt"
    mine.write_text("kept: no drawing wrote it")
    meta = json.loads((out / "report.json").read_text())
    meta["files"].append("figures/heatmap_gone_insertion.png")
    (out / "report.json").write_text(json.dumps(meta))
    assert main(["report", "--store", str(sim_store), "--out", str(out), *REPORT]) == 0
    assert not stale.exists() and mine.read_text() == "kept: no drawing wrote it"


def test_the_figures_default_output_is_not_a_committed_folder():
    from m3l_eval.cli import build_parser

    default = build_parser().parse_args(["figures", "--store", "s.sqlite"]).out
    assert not Path(default).parts[0] == "reports"
    tracked = subprocess.run(["git", "ls-files", default], cwd=REPO, capture_output=True, text=True).stdout
    assert tracked == ""


@pytest.mark.parametrize("folder, kind", [("paper", "figures"), ("door", "report"), ("insertion", "report")])
def test_the_committed_report_folders_can_be_regenerated(tmp_path, folder, kind):
    source = REPO / "reports" / folder
    if not source.is_dir():
        pytest.skip("no committed reports in this checkout")
    copy = tmp_path / folder
    copy.mkdir()
    for item in source.iterdir():  # the top level is what the check reads (a copy: reports/ stays as it is)
        if item.is_file() and not item.name.startswith("store.sqlite"):
            shutil.copy(item, copy / item.name)
    assert check_output_folder(copy, kind) == copy
    with pytest.raises(OutputError, match="did not write"):
        check_output_folder(copy, "report" if kind == "figures" else "figures")


# ---- B12: output paths checked before the work ----------------------------------------------------

def test_output_paths_that_are_files_or_folders_are_refused_up_front(sim_store, tmp_path, capsys):
    afile = tmp_path / "afile"
    afile.write_text("a file")
    assert main(["report", "--store", str(sim_store), "--out", str(afile), *REPORT]) == 2
    _one_line_error(capsys, "is a file, not a folder")
    assert main(["figures", "--store", str(sim_store), "--out", str(afile / "sub"), "--no-render"]) == 2
    _one_line_error(capsys, "is a file, not a folder")
    protocol = tmp_path / "p.toml"
    protocol.write_text('name = "x"\ntask = "insertion"\nepisodes = 1\n')
    assert main(["run", str(protocol), "--policy", "expert", "--workers", "1", "--quiet",
                 "--store", str(afile / "s.sqlite")]) == 2
    _one_line_error(capsys, "afile is a file, not a folder")
    assert afile.read_text() == "a file"


def test_regress_update_refuses_a_folder_baseline_before_running_and_leaves_no_tmp(tmp_path, capsys):
    protocol = tmp_path / "toy.toml"
    protocol.write_text(TOY_PROTOCOL.format(episodes=2))
    policy = write_policy(tmp_path / "a.gatepolicy", "good")
    folder = tmp_path / "ci.json"
    folder.mkdir()
    assert main(["regress", "--baseline", str(folder), "--update", "--protocol", str(protocol), "--policy", policy,
                 "--workers", "1"]) == 2
    _one_line_error(capsys, "is a folder; give a file path")
    with pytest.raises(OSError):  # the library's own write, should it be reached: no .tmp left behind
        write_baseline(folder, {"format": "x"})
    assert list(tmp_path.glob("*.tmp")) == []


# ---- B4, B15: a file that is refused as a store is not changed ------------------------------------

def _sqlite(path, *statements):
    db = sqlite3.connect(path)
    for statement in statements:
        db.execute(statement)
    db.commit()
    db.close()


FOREIGN = {
    "foreign": (["CREATE TABLE users (id)"], "an SQLite file but not an m3l-eval results store"),
    "lookalike": (["CREATE TABLE meta (key, value)", "CREATE TABLE episodes (a, b)",
                   "INSERT INTO meta VALUES ('schema_version', '1')"], "no runs table"),
    "no_version": (["CREATE TABLE meta (key, value)", "CREATE TABLE episodes (a)"], "has no store schema_version"),
    "version_2": (["CREATE TABLE meta (key, value)", "CREATE TABLE episodes (a)",
                   "INSERT INTO meta VALUES ('schema_version', '2')"], "has store schema 2, this m3l-eval reads"),
    "version_word": (["CREATE TABLE meta (key, value)", "CREATE TABLE episodes (a)",
                      "INSERT INTO meta VALUES ('schema_version', 'one')"], "schema_version of 'one', not a number"),
}


@pytest.mark.parametrize("name", sorted(FOREIGN))
def test_a_file_refused_as_a_store_is_left_byte_for_byte_as_it_was(tmp_path, capsys, name):
    statements, fragment = FOREIGN[name]
    path = tmp_path / f"{name}.sqlite"
    _sqlite(path, *statements)
    before = path.read_bytes()
    with pytest.raises(StoreError, match=fragment):
        ResultsStore(path)  # as a sweep opens it
    assert path.read_bytes() == before  # no WAL switch (header bytes 18-19), no table added
    with pytest.raises(StoreError, match=fragment):
        ResultsStore(path, readonly=True)  # as report and figures open it
    assert main(["report", "--store", str(path), "--out", str(tmp_path / "r")]) == 2
    _one_line_error(capsys, fragment)
    assert path.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == [path.name]


# ---- B11: read-only, locked, unreadable ------------------------------------------------------------

@pytest.fixture
def read_only_store(sim_store, tmp_path):
    path = tmp_path / "ro.sqlite"
    shutil.copy(sim_store, path)
    if os.geteuid() == 0:  # root writes through file modes; the immutable flag stops it
        if shutil.which("chattr") is None or subprocess.run(["chattr", "+i", str(path)]).returncode != 0:
            pytest.skip("running as root without chattr +i: cannot make a read-only file")
        yield path
        subprocess.run(["chattr", "-i", str(path)])
    else:
        path.chmod(0o444)
        yield path
        path.chmod(0o644)


def test_report_reads_a_read_only_store_and_a_sweep_says_it_is_read_only(read_only_store, tmp_path, capsys):
    before = read_only_store.read_bytes()
    assert main(["report", "--store", str(read_only_store), "--out", str(tmp_path / "r"), *REPORT]) == 0
    assert "wrote report" in capsys.readouterr().out
    protocol = tmp_path / "p.toml"
    protocol.write_text('name = "x"\ntask = "insertion"\nepisodes = 1\n')
    assert main(["run", str(protocol), "--policy", "expert", "--workers", "1", "--quiet",
                 "--store", str(read_only_store)]) == 2
    _one_line_error(capsys, "is read-only; make it writable")
    assert read_only_store.read_bytes() == before


def test_a_locked_store_is_called_locked_and_can_still_be_read(sim_store, tmp_path):
    path = tmp_path / "s.sqlite"
    shutil.copy(sim_store, path)
    ResultsStore(path).close()  # a store as sweeps leave it: WAL, so readers pass a writer
    holder = sqlite3.connect(path, isolation_level=None)
    holder.execute("BEGIN IMMEDIATE")
    try:
        with pytest.raises(StoreError, match="is locked by another process"):
            ResultsStore(path, timeout=0.1)
        with ResultsStore(path, readonly=True, timeout=0.1) as store:
            assert store.count() > 0
    finally:
        holder.execute("ROLLBACK")
        holder.close()


UNPRIVILEGED = """
import json, sys
from m3l_eval.cli import main
codes = [main(argv) for argv in json.loads(sys.argv[1])]
print(json.dumps(codes))
"""


def test_unreadable_and_unwritable_paths_are_one_line_each(sim_store, tmp_path):
    """Without the permission to override file modes (as root: setpriv drops it for the child)."""
    if os.geteuid() == 0:
        if shutil.which("setpriv") is None:
            pytest.skip("running as root without setpriv")
        prefix = ["setpriv", "--bounding-set", "-dac_override,-dac_read_search"]
    else:
        prefix = []
    unreadable_store, unreadable_protocol = tmp_path / "unread.sqlite", tmp_path / "unread.toml"
    shutil.copy(sim_store, unreadable_store)
    unreadable_protocol.write_text('name = "x"\ntask = "insertion"\nepisodes = 1\n')
    locked_up = tmp_path / "locked_up"
    locked_up.mkdir()
    shutil.copy(sim_store, locked_up / "s.sqlite")
    protocol = tmp_path / "p.toml"
    protocol.write_text('name = "x"\ntask = "insertion"\nepisodes = 1\n')
    cases = [
        (["report", "--store", str(unreadable_store), "--out", str(tmp_path / "r1"), *REPORT],
         "cannot read the results store"),
        (["run", str(unreadable_protocol), "--policy", "expert", "--workers", "1", "--quiet",
          "--store", str(tmp_path / "new.sqlite")], "cannot read the protocol file (Permission denied)"),
        (["report", "--store", str(locked_up / "s.sqlite"), "--out", str(tmp_path / "r2"), *REPORT], None),
        (["report", "--store", str(sim_store), "--out", str(locked_up / "r"), *REPORT], "is not writable"),
        (["run", str(protocol), "--policy", "expert", "--workers", "1", "--quiet",
          "--store", str(locked_up / "new.sqlite")], "is not writable"),
    ]
    unreadable_store.chmod(0)
    unreadable_protocol.chmod(0)
    (locked_up / "s.sqlite").chmod(0o444)
    locked_up.chmod(0o555)
    try:
        out = subprocess.run([*prefix, sys.executable, "-c", UNPRIVILEGED, json.dumps([argv for argv, _ in cases])],
                             capture_output=True, text=True, timeout=300)
    finally:
        locked_up.chmod(0o755)
    assert out.returncode == 0, out.stderr
    codes = json.loads(out.stdout.strip().splitlines()[-1])
    errors = [line for line in out.stderr.splitlines() if line.startswith("m3l-eval: ")]
    assert "Traceback" not in out.stderr, out.stderr
    assert codes == [2 if fragment else 0 for _, fragment in cases], out.stderr
    expected = [fragment for _, fragment in cases if fragment]
    assert len(errors) == len(expected), out.stderr
    for line, fragment in zip(errors, expected):
        assert fragment in line, line
    assert sorted(p.name for p in locked_up.iterdir()) == ["s.sqlite"]  # a read-only store opened read-only


# ---- B14: baseline files -----------------------------------------------------------------------------

def _good_baseline():
    return {"format": "m3l-eval-gate-baseline", "version": 1, "protocol": "toy.toml", "protocol_digest": "abc",
            "margin": 0.1, "alpha": 0.05, "policies": [{"ref": "expert", "task": "door", "digest": "d"}],
            "cells": [{"policy": "expert", "task": "door", "cell": "{}", "successes": 3, "trials": 4}]}


@pytest.mark.parametrize("change, fragment", [
    ({"policies": ["expert"]}, "policies[0] must be an object with a string 'ref'"),
    ({"policies": [{"task": "door"}]}, "policies[0] must be an object with a string 'ref'"),
    ({"policies": {"ref": "expert"}}, "baseline policies must be a non-empty list"),
    ({"protocol": 5}, "baseline protocol must be the protocol file's path (a string), got 5"),
    ({"cells": [{"policy": "expert", "cell": "{}", "successes": 1, "trials": 1.7}]}, "cells[0] needs"),
    ({"cells": [{"policy": "expert", "cell": "{}", "successes": True, "trials": 4}]}, "cells[0] needs"),
    ({"cells": ["{}"]}, "cells[0] needs"),
    ({"margin": True}, "margin must be a number in [0, 1], got True"),
    ({"alpha": False}, "alpha must be a number in (0, 0.5), got False"),
])
def test_malformed_baselines_are_refused_with_the_mend(tmp_path, change, fragment):
    path = tmp_path / "b.json"
    path.write_text(json.dumps({**_good_baseline(), **change}))
    with pytest.raises(GateInputError) as err:
        load_baseline(path)
    assert fragment in str(err.value) and str(err.value).endswith("recreate it with --update")


def test_regress_reports_a_malformed_baseline_in_one_line(tmp_path, capsys):
    assert load_baseline(write_baseline(tmp_path / "ok.json", _good_baseline()))["margin"] == 0.1
    path = tmp_path / "b.json"
    path.write_text(json.dumps({**_good_baseline(), "policies": ["expert"]}))
    assert main(["regress", "--baseline", str(path), "--workers", "1"]) == 2
    _one_line_error(capsys, "policies[0] must be an object")
