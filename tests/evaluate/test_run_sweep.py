"""The one entry point of every sweep (`m3l_eval.evaluate.sweep.run_sweep`), called directly: what it
stores, what it hands back, its hooks, and that a refused sweep creates no store."""

import sqlite3

import pytest

from m3l_eval.evaluate import PolicyLoadError, ProtocolError
from m3l_eval.evaluate.sweep import run_sweep
from m3l_eval.store import ResultsStore

AXES = {"pegs": {"factor": "object_set", "levels": ["heldout"]},
        "vision": {"factor": "gaussian_noise", "modality": "vision", "levels": [0.3]}}


class Bar:
    def __init__(self, total):
        self.total, self.done = total, 0

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False

    def update(self, n):
        self.done += n


def test_a_sweep_by_path_opens_the_store_runs_and_hands_back_the_plans_episodes(make_protocol, tmp_path):
    protocol = make_protocol(AXES, episodes=3)
    path, seen, bars, notes = tmp_path / "s.sqlite", [], [], []

    def progress(todo):
        bars.append(Bar(todo))
        return bars[-1]

    run = run_sweep(protocol, ["expert"], path, batch_size=2, log=notes.append, progress=progress,
                    on_plan=lambda plan, store: seen.append((plan.total_episodes, store.path)))
    try:
        assert seen == [(9, run.store.path)] and run.written == 9 and bars[0].total == bars[0].done == 9
        assert sorted(run.episodes["cell"].unique()) == ['{"pegs":"heldout"}', '{"vision":0.3}', "{}"]
        assert len(run.episodes) == 9 and run.episodes["deterministic"].all()
    finally:
        run.close()
    with pytest.raises(sqlite3.ProgrammingError):  # opened from a path: closed by close()
        run.store.db.execute("SELECT 1")
    # Again on the same store: nothing to run, the same episodes handed back.
    with ResultsStore(path) as store:
        again = run_sweep(protocol, ["expert"], store, batch_size=2, log=notes.append)
        assert again.written == 0 and again.plan.skipped_episodes == 9 and len(again.episodes) == 9
        stochastic = run_sweep(protocol, ["expert"], store, deterministic=False, batch_size=2, log=notes.append)
        assert stochastic.written == 9 and len(stochastic.episodes) == 9  # this mode's episodes only
        assert not stochastic.episodes["deterministic"].any()
        again.close()
        store.db.execute("SELECT 1")  # a store given open is the caller's: still open


def test_a_refused_sweep_creates_no_store_and_a_refused_plan_stores_nothing(make_protocol, tmp_path):
    protocol = make_protocol(AXES, episodes=2)
    with pytest.raises(PolicyLoadError):
        run_sweep(protocol, ["expert", str(tmp_path / "absent.safetensors")], tmp_path / "a.sqlite")
    assert not (tmp_path / "a.sqlite").exists()

    def refuse(plan, store):
        raise ProtocolError("refused")

    with pytest.raises(ProtocolError, match="refused"):
        run_sweep(protocol, ["expert"], tmp_path / "b.sqlite", on_plan=refuse, log=lambda line: None)
    with ResultsStore(tmp_path / "b.sqlite") as store:
        assert store.episodes().empty
