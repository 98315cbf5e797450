"""The command line: version, help, the task listing, the expert run, and one-line usage errors."""

import subprocess
import sys

import pytest

from m3l_eval import __version__
from m3l_eval.cli import main


def test_version_and_help(capsys):
    with pytest.raises(SystemExit) as exit_info:
        main(["--version"])
    assert exit_info.value.code == 0
    assert __version__ in capsys.readouterr().out
    with pytest.raises(SystemExit):
        main(["--help"])
    out = capsys.readouterr().out
    assert "envs" in out and "expert" in out


def test_envs_lists_each_task_with_spaces_and_factors(capsys):
    assert main(["envs"]) == 0
    out = capsys.readouterr().out
    assert "m3l_eval/Insertion-v0" in out
    assert "Box(-1.0, 1.0, (3,), float32)" in out
    assert "(6, 32, 32)" in out and "(64, 64, 3)" in out
    for factor in ("peg:", "holder:", "camera:", "peg_rgba:"):
        assert factor in out


def test_expert_reports_a_success_rate_with_an_interval(capsys):
    assert main(["expert", "--episodes", "3", "--pegs", "square"]) == 0
    out = capsys.readouterr().out
    assert "3/3 successes" in out and "Wilson" in out


@pytest.mark.parametrize("argv, fragment", [
    (["expert", "--task", "juggling"], "unknown task 'juggling'"),
    (["expert", "--episodes", "0"], "--episodes must be at least 1"),
    (["expert", "--episodes", "2", "--pegs", "octagon"], "unknown peg 'octagon'"),
    (["expert", "--episodes", "two"], "invalid int value"),
    (["frobnicate"], "invalid choice"),
])
def test_bad_input_is_one_line_and_exit_2(capsys, argv, fragment):
    assert main(argv) == 2
    captured = capsys.readouterr()
    err = captured.err.strip()
    assert fragment in err
    assert len(err.splitlines()) == 1 and "Traceback" not in captured.err


def test_console_script_runs_headless():
    out = subprocess.run([sys.executable, "-m", "m3l_eval.cli", "--version"], capture_output=True, text=True)
    assert out.returncode == 0 and __version__ in out.stdout


@pytest.mark.parametrize("seed", ["-1", "-5", str(2 ** 63)])
def test_expert_refuses_a_seed_out_of_range_in_one_line(capsys, seed):
    # Found by the audit (B8): a negative seed gave gymnasium's traceback.
    assert main(["expert", "--task", "insertion", "--episodes", "1", "--seed", seed]) == 2
    captured = capsys.readouterr()
    err = captured.err.strip()
    assert "--seed must lie in [0, 2**63 - episodes]" in err and seed in err
    assert len(err.splitlines()) == 1 and "Traceback" not in captured.err


def test_sweep_commands_hand_sigterm_back_as_they_found_it(tmp_path, capsys):
    # Sweeps stop on SIGTERM like on Ctrl-C while they run (audit B10, tests/evaluate/test_interrupts.py);
    # afterwards, here after a refused --out, the caller's handler is back.
    import signal

    def mine(signum, frame):
        pass

    previous = signal.signal(signal.SIGTERM, mine)
    try:
        (tmp_path / "afile").write_text("")
        assert main(["noise", "--policy", "expert", "--out", str(tmp_path / "afile")]) == 2
        assert "is a file, not a folder" in capsys.readouterr().err
        assert signal.getsignal(signal.SIGTERM) is mine
    finally:
        signal.signal(signal.SIGTERM, previous)


def test_train_help_lists_the_method_registry(capsys, monkeypatch):
    from m3l_eval.models import METHODS

    monkeypatch.setitem(METHODS, "toy-method", METHODS["e2e"])  # a method registered later is listed too
    monkeypatch.setenv("COLUMNS", "400")  # one line: no wrap inside a hyphenated name
    with pytest.raises(SystemExit):
        main(["train", "--help"])
    out = " ".join(capsys.readouterr().out.split())
    assert ", ".join(METHODS) in out and "toy-method" in out
