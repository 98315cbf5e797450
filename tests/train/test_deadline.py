"""--stop-by's times: what each form means, and one clear line for a bad or past one."""

from datetime import datetime, timedelta, timezone

import pytest

from m3l_eval.cli import main
from m3l_eval.train.checkpoint import read_metadata
from m3l_eval.train.deadline import MARGIN, Deadline, StopByError, parse_stop_by

NOW = datetime(2026, 12, 24, 3, 0, 0, tzinfo=timezone.utc)


def test_stop_by_reads_durations_clock_times_and_iso_date_times():
    assert parse_stop_by("2h30m", NOW) == NOW + timedelta(hours=2, minutes=30)
    assert parse_stop_by("90m", NOW) == NOW + timedelta(minutes=90)
    assert parse_stop_by("45s", NOW) == NOW + timedelta(seconds=45)
    assert parse_stop_by("04:20", NOW) == NOW.replace(hour=4, minute=20)
    assert parse_stop_by("02:59", NOW) == NOW.replace(hour=2, minute=59) + timedelta(days=1)  # its next occurrence
    assert parse_stop_by("2026-12-24T05:00+00:00", NOW) == NOW.replace(hour=5)
    assert parse_stop_by("2026-12-24T06:00+01:00", NOW) == NOW.replace(hour=5)


@pytest.mark.parametrize("text, words", [("soon", "is not a time"), ("25:00", "is not a clock time"),
                                         ("2026-12-24T02:00+00:00", "already past"), ("0m", "already past")])
def test_stop_by_rejects_what_is_not_a_later_time(text, words):
    with pytest.raises(StopByError, match=words):
        parse_stop_by(text, NOW)


def test_a_deadline_allows_a_cycle_only_if_the_longest_recent_one_with_its_margin_fits():
    now = {"t": 0.0}
    deadline = Deadline(datetime.fromtimestamp(100.0, tz=timezone.utc), clock=lambda: now["t"])
    assert deadline.allows_another()  # nothing measured yet
    deadline.learn_cycles([10.0, 50.0, 60.0])  # cycles of 40 s and 10 s
    now["t"] = 100.0 - MARGIN * 40.0 - 1.0
    assert deadline.allows_another()
    now["t"] += 2.0
    assert not deadline.allows_another()


def test_train_cli_rejects_a_bad_stop_by_with_one_line(tmp_path, capsys):
    out = tmp_path / "run.safetensors"
    code = main(["train", "--task", "insertion", "--method", "e2e", "--out", str(out), "--stop-by", "teatime"])
    err = capsys.readouterr().err
    assert code == 2 and "--stop-by 'teatime' is not a time" in err and len(err.strip().splitlines()) == 1
    assert not out.exists()


def test_a_run_stopped_by_its_deadline_says_where_it_stands_and_resumes(tmp_path, capsys):
    """Through the CLI: a budget far beyond what 15 seconds allow (start-up included) ends saved, short of it, exit 0."""
    out = tmp_path / "run.safetensors"
    argv = ["train", "--task", "insertion", "--method", "privileged", "--out", str(out), "--steps", "1000000",
            "--set", "n_envs=1", "--set", "rollout=64", "--set", "batch_size=32", "--set", "epochs=1",
            "--set", "eval_episodes=0", "--stop-by", "15s"]
    assert main(argv) == 0
    printed = capsys.readouterr()
    steps = read_metadata(out)["env_steps"]
    assert 64 <= steps < 1_000_000 and steps % 64 == 0
    assert f"at step {steps:,} of 1,000,000: continue with --resume" in printed.out
    assert "stopped before --stop-by" in printed.out + printed.err
