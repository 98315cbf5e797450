"""A model card's numbers come from the sweeps' episode path and the reports' per-cell summary: the card
of a checkpoint equals a sweep of the card's seeds, episode for episode."""

from dataclasses import replace

import pytest

from m3l_eval.evaluate import parse_protocol
from m3l_eval.evaluate.sweep import run_sweep
from m3l_eval.models import get_method
from m3l_eval.report.analysis import cell_table
from m3l_eval.store import ResultsStore
from m3l_eval.train.checkpoint import save_checkpoint
from m3l_eval.train.model_card import CARD_FIRST_SEED, curve_data_line, evaluate_in_domain
from m3l_eval.train.ppo import model_spec
from m3l_eval.train.presets import preset


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory):
    """An untrained privileged insertion policy (state only: no rendering, quick episodes)."""
    cfg = replace(preset("cpu", "insertion", "privileged"), n_envs=1, rollout=64, batch_size=32, total_steps=64)
    spec = replace(model_spec("privileged", cfg, 3, 0, 23), hidden=(16, 16))  # small: quick to build and load
    path = tmp_path_factory.mktemp("card") / "insertion-privileged-s3.safetensors"
    obs_spec = {"keys": ["state"], "frame_stack": cfg.frame_stack, "shapes": {"state": [cfg.frame_stack, 23]},
                "action_dim": 3}
    return save_checkpoint(path, get_method("privileged").build(spec), task="insertion", method="privileged",
                           training_seed=3, env_steps=64, train_config={**cfg.to_dict(), "preset": "cpu"},
                           model_spec=spec, obs_spec=obs_spec)


def test_the_card_is_the_summary_of_a_sweep_of_its_seeds(checkpoint, tmp_path):
    # The random reference's bound given: the card runs only the checkpoint (state only, no rendering).
    card = evaluate_in_domain(checkpoint, episodes=2, batch=2, deterministic=False, random_high=0.5)
    protocol = parse_protocol({"name": "anything", "task": "insertion", "episodes": 2, "first_seed": CARD_FIRST_SEED})
    with ResultsStore(tmp_path / "s.sqlite") as store:
        run_sweep(protocol, [str(checkpoint)], store, deterministic=False, batch_size=2, log=lambda _: None)
        mine = cell_table(store.episodes(), by_policy=True).iloc[0]
    assert (card.success, card.episodes) == (mine["successes"], mine["episodes"]) and card.episodes == 2
    assert (card.low, card.high) == (mine["wilson_low"], mine["wilson_high"])
    assert card.mean_return == mine["mean_return"]  # the same episodes, bit for bit
    assert card.random_high == 0.5


def test_an_insertion_card_reads_the_policy_against_a_blind_floor_with_its_own_std(checkpoint, monkeypatch):
    from m3l_eval.train import model_card

    asked = []

    def floor(task, episodes, std):  # the card's seeds and the policy's std reach the floor; it fails nothing
        asked.append((task, episodes, list(std)))
        return episodes, episodes

    monkeypatch.setitem(model_card.BLIND_FLOORS, "insertion", floor)
    card = model_card.write_model_card(checkpoint, episodes=3).read_text()
    assert asked == [("insertion", 3, [1.0, 1.0, 1.0])]  # log_std_init 0: std 1 in each action dimension
    assert "| blind policy, same seeds, mean action | 100.0% (3/3;" in card
    assert "| blind policy, same seeds, sampled with this policy's std (1.00, 1.00, 1.00) | 100.0% (3/3;" in card
    assert card.count("**Not clearly above the blind floor**") == 2  # nothing clears a floor that always succeeds


def test_the_blind_floor_takes_a_std_per_action_dimension():
    from m3l_eval.envs.insertion_oracles import run_oracle

    # One std per dimension draws what the same number for all does (the card passes the policy's own).
    blind = "blind Gaussian policy"
    assert run_oracle(blind, "insertion_v1", 3, 0, std=[0.3, 0.3, 0.3]) == run_oracle(blind, "insertion_v1", 3, 0, std=0.3)


def test_the_card_gives_the_evaluation_gaps_its_curve_has_not_eval_every_alone(tmp_path):
    """With 32,768-step updates and eval_every 50,000, training evaluates every 65,536 steps and once more
    at its last step: the card says so, read from the curve, instead of "every 50,000 steps"."""
    curve = tmp_path / "hand_egg-m3l-s0.curve.csv"
    rows = ["env_steps,train_success_rate,eval_success_rate"]
    for step in range(32_768, 229_377, 32_768):
        evaluated = step in (65_536, 131_072, 196_608, 229_376)
        rows.append(f"{step},0.0,{'0.1' if evaluated else ''}")
    curve.write_text("\n".join(rows) + "\n")
    line = curve_data_line(curve, {"eval_every": 50_000, "eval_episodes": 20})
    assert "evaluations of 20 fixed seeds" in line and "50,000 steps or more after the evaluation before it" in line
    assert "mostly every 65,536 steps here (2 of 3 gaps; 32,768-65,536 in all)" in line
    curve.write_text("env_steps,eval_success_rate\n65536,0.1\n131072,0.2\n")
    assert "every 65,536 steps here;" in curve_data_line(curve, {"eval_every": 50_000, "eval_episodes": 20})
    curve.write_text("not a curve")
    assert "here" not in curve_data_line(curve, {"eval_every": 50_000, "eval_episodes": 20})
