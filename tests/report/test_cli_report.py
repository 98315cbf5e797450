"""The report, figures, regress and plan commands end to end: outputs, exit codes 0 / 1 / 2."""

import io
import json
import re

import pandas as pd
import pytest

from m3l_eval.cli import main
from m3l_eval.stats import episodes_per_condition_independent, episodes_per_condition_paired, seed_episode_plans
from m3l_eval.report.plan import seed_target_se
from gate_toy import TOY_PROTOCOL, write_policy  # noqa: F401  (registers the toy task and policy loader)
from simstore import fill_store

RATES = {
    "m3l": {"{}": 0.95, '{"vision":0.1}': 0.9, '{"vision":0.2}': 0.6, '{"vision":0.4}': 0.2, '{"pegs":"heldout"}': 0.7},
    "e2e": {"{}": 0.9, '{"vision":0.1}': 0.4, '{"vision":0.2}': 0.2, '{"vision":0.4}': 0.05, '{"pegs":"heldout"}': 0.3},
}


def _one_line_error(capsys, fragment):
    err = capsys.readouterr().err.strip()
    assert fragment in err, err
    assert len(err.splitlines()) == 1 and "Traceback" not in err


@pytest.fixture
def sim_store(tmp_path):
    path = tmp_path / "s.sqlite"
    fill_store(path, RATES, seeds_per_method={"m3l": 2, "e2e": 2}, episodes=15, rng=5)
    return path


def test_report_command_writes_the_folder(sim_store, tmp_path, capsys):
    out = tmp_path / "reports" / "sim"
    assert main(["report", "--store", str(sim_store), "--out", str(out), "--no-examples",
                 "--noise-x", "variance"]) == 0
    assert "wrote report" in capsys.readouterr().out
    assert (out / "README.md").is_file() and (out / "index.html").is_file()
    assert (out / "figures" / "curves_simnoise_insertion.pdf").is_file()
    assert (out / "tables" / "methods_simnoise_insertion.tex").is_file()
    assert json.loads((out / "report.json").read_text())["noise_x"] == "variance"


def test_report_task_keeps_only_that_tasks_episodes(sim_store, tmp_path):
    fill_store(sim_store, {"m3l": RATES["m3l"]}, episodes=15, rng=6, task="door")
    out = tmp_path / "door"
    assert main(["report", "--store", str(sim_store), "--out", str(out), "--task", "m3l_eval/Door-v0", "--no-examples"]) == 0
    assert set(pd.read_csv(out / "tables" / "cells.csv")["task"]) == {"door"}
    assert not list((out / "figures").glob("*insertion*"))


@pytest.mark.parametrize("argv, fragment", [
    (["--store", "{tmp}/nothing.sqlite"], "no results store at"),
    (["--store", "{store}", "--task", "door"], "has no episodes of task(s) door; it holds: insertion"),
    (["--store", "{store}", "--task", "nope"], "unknown task 'nope'"),
    (["--store", "{store}", "--protocol", "noise"], "has no episodes of protocol(s) noise; it holds: simnoise"),
    (["--store", "{store}", "--level", "1.5"], "--level must be strictly between 0 and 1"),
    (["--store", "{store}", "--alpha", "0"], "--alpha must be strictly between 0 and 1"),
    (["--store", "{notstore}"], "not an m3l-eval results store"),
])
def test_report_bad_input_is_one_line_and_exit_2(sim_store, tmp_path, capsys, argv, fragment):
    (tmp_path / "junk.sqlite").write_text("not sqlite at all")
    argv = [a.format(tmp=tmp_path, store=sim_store, notstore=tmp_path / "junk.sqlite") for a in argv]
    assert main(["report", *argv, "--out", str(tmp_path / "r")]) == 2
    _one_line_error(capsys, fragment)


def test_figures_makes_what_the_data_allows_and_says_what_is_missing(sim_store, tmp_path, capsys):
    out = tmp_path / "paper"
    assert main(["figures", "--store", str(sim_store), "--out", str(out), "--no-render"]) == 0
    printed = capsys.readouterr().out
    assert "made fig12a" in printed
    for fig in ("fig10", "fig11", "fig13", "fig15", "constant_vision"):
        assert re.search(rf"skipped {fig}: .*needs", printed), fig
    assert (out / "fig12a_noise_insertion.png").is_file() and (out / "fig12a_noise_insertion.pdf").is_file()
    readme = (out / "README.md").read_text()
    assert "m3l-eval figures --store" in readme and "fig10: needs learning curves" in readme
    drawn = (out / "fig12a_noise_insertion.csv").read_text()
    assert "variance" in drawn


def _plan_numbers(text):
    return [int(x) for x in re.findall(r": (\d+) (?:episodes|episode seeds) per condition", text)]


def test_plan_prints_the_planning_functions_numbers(capsys):
    assert main(["plan", "--effect", "0.10", "--power", "0.8", "--baseline-rate", "0.7"]) == 0
    assert _plan_numbers(capsys.readouterr().out) == [episodes_per_condition_independent(0.7, 0.10, 0.05, 0.8)]
    assert main(["plan", "--effect", "0.15", "--power", "0.9", "--baseline-rate", "0.8", "--alpha", "0.01",
                 "--paired", "--discordance", "0.25", "--between-seed-sd", "0.1"]) == 0
    out = capsys.readouterr().out
    assert _plan_numbers(out) == [episodes_per_condition_independent(0.8, 0.15, 0.01, 0.9),
                                  episodes_per_condition_paired(0.8, 0.15, 0.25, 0.01, 0.9)]
    target = seed_target_se(0.15, 0.01, 0.9)
    for plan in seed_episode_plans(target, 0.1, 0.65, (10, 20, 50, 100, 200)):
        assert re.search(rf"\s{plan.episodes_per_seed}\s+{plan.n_seeds}\s+{plan.standard_error:.4f}\s+"
                         rf"{plan.total_episodes}\b", out), plan


@pytest.mark.parametrize("argv, fragment", [
    (["--effect", "0.8", "--baseline-rate", "0.7"], "larger than baseline_rate"),
    (["--effect", "0.1", "--paired"], "--paired needs --discordance"),
    (["--effect", "0.1", "--discordance", "0.2"], "add --paired"),
    (["--effect", "0.2", "--paired", "--discordance", "0.1"], "must be >= effect"),
    (["--effect", "0.1", "--power", "1.2"], "power must be strictly between 0 and 1"),
])
def test_plan_bad_input_is_one_line_and_exit_2(capsys, argv, fragment):
    assert main(["plan", *argv]) == 2
    _one_line_error(capsys, fragment)


# ---- the regression gate on a fast test-only task ----------------------------------------------------

@pytest.fixture
def toy(tmp_path):
    protocol = tmp_path / "toy.toml"
    protocol.write_text(TOY_PROTOCOL.format(episodes=12))
    policy = write_policy(tmp_path / "a.gatepolicy", "good")
    return {"protocol": str(protocol), "policy": policy, "baseline": str(tmp_path / "baselines" / "toy.json")}


def _regress(toy, *extra):
    return main(["regress", "--baseline", toy["baseline"], "--workers", "1", *extra])


def test_update_round_trips_and_an_unchanged_policy_passes(toy, capsys):
    assert _regress(toy, "--update", "--protocol", toy["protocol"], "--policy", toy["policy"], "--margin", "0.25") == 0
    printed = capsys.readouterr().out
    assert "wrote baseline" in printed and "power (paired exact McNemar" in printed
    baseline = json.loads(open(toy["baseline"]).read())
    assert baseline["format"] == "m3l-eval-gate-baseline" and baseline["version"] == 2
    assert baseline["margin"] == 0.25 and baseline["alpha"] == 0.05
    assert [p["ref"] for p in baseline["policies"]] == [toy["policy"]]
    assert {c["condition"]: (c["successes"], c["trials"]) for c in baseline["cells"]} == {"clean": (12, 12),
                                                                                          "offset=0.1": (12, 12)}
    assert len(baseline["protocol_digest"]) == 64 and baseline["power"]["n_cells"] == 2
    assert _regress(toy) == 0
    out = capsys.readouterr().out
    assert "result: ok (2 pass, 0 inconclusive, 0 fail)" in out and "Holm over 2 cells" in out
    assert "replayed identically (same success, steps and return to the last bit): 24 of 24 episodes" in out
    # --update again rewrites the file from the same run: identical cells.
    assert _regress(toy, "--update") == 0
    assert json.loads(open(toy["baseline"]).read())["cells"] == baseline["cells"]


def test_a_regressed_policy_fails_with_exit_1(toy, capsys):
    assert _regress(toy, "--update", "--protocol", toy["protocol"], "--policy", toy["policy"]) == 0
    write_policy(toy["policy"], "bad")  # the same ref now holds a policy that never reaches the goal
    capsys.readouterr()
    assert _regress(toy) == 1
    out = capsys.readouterr().out
    assert "result: FAIL" in out and "regressed:" in out and re.search(r"clean .*FAIL", out)
    assert "changed since the baseline" in out


def test_half_the_episodes_lost_is_caught(toy, capsys):
    assert _regress(toy, "--update", "--protocol", toy["protocol"], "--policy", toy["policy"]) == 0
    write_policy(toy["policy"], "half")
    assert _regress(toy) == 1


def test_regress_bad_input_is_one_line_and_exit_2(toy, tmp_path, capsys):
    assert _regress(toy) == 2
    _one_line_error(capsys, "no baseline file")
    assert _regress(toy, "--update", "--protocol", toy["protocol"]) == 2
    _one_line_error(capsys, "no policies: pass --policy")
    assert _regress(toy, "--update", "--protocol", toy["protocol"], "--policy", toy["policy"]) == 0
    capsys.readouterr()
    assert _regress(toy, "--policy", toy["policy"]) == 2
    _one_line_error(capsys, "--policy only applies with --update")
    changed = tmp_path / "toy.toml"
    changed.write_text(TOY_PROTOCOL.format(episodes=13))
    assert _regress(toy) == 2
    _one_line_error(capsys, "changed since the baseline was written")
    open(toy["baseline"], "w").write("{broken")
    assert _regress(toy) == 2
    _one_line_error(capsys, "not a JSON baseline")
    assert _regress(toy, "--update", "--protocol", str(tmp_path / "nope.toml"), "--policy", toy["policy"]) == 2
    _one_line_error(capsys, "no such protocol file")


def test_regress_on_the_real_insertion_expert(tmp_path, capsys):
    protocol = tmp_path / "mini.toml"
    protocol.write_text('name = "mini"\ntask = "insertion_v1"\nepisodes = 3\nfirst_seed = 90000\n\n'
                        '[axes.pegs]\nfactor = "object_set"\nlevels = ["heldout"]\n')
    baseline = tmp_path / "ci.json"
    common = ["regress", "--baseline", str(baseline), "--workers", "1"]
    assert main([*common, "--update", "--protocol", str(protocol), "--policy", "expert"]) == 0
    assert main(common) == 0
    out = capsys.readouterr().out
    assert "result: ok" in out and "6 of 6 episodes" in out  # the scripted expert replays bit for bit


def test_update_refuses_a_cell_whose_factor_cannot_act_on_its_policy(tmp_path, capsys):
    """Vision noise on the scripted expert (which reads the simulator, no image) could never fail."""
    protocol = tmp_path / "mini.toml"
    protocol.write_text('name = "mini"\ntask = "insertion_v1"\nepisodes = 2\nfirst_seed = 90000\n\n'
                        '[axes.vision_noise]\nfactor = "gaussian_noise"\nmodality = "vision"\nlevels = [0.2]\n'
                        '[axes.pegs]\nfactor = "object_set"\nlevels = ["heldout"]\n')
    baseline = tmp_path / "ci.json"
    assert main(["regress", "--baseline", str(baseline), "--workers", "1", "--update", "--protocol", str(protocol),
                 "--policy", "expert"]) == 2
    _one_line_error(capsys, "expert reads no image and no touch (only the simulator state), so vision_noise=0.2 "
                            "cannot act on it")
    assert not baseline.exists()


def test_sweep_with_out_writes_the_report(tmp_path, capsys):
    protocol = tmp_path / "mini.toml"
    protocol.write_text('name = "mini"\ntask = "insertion"\nepisodes = 2\nfirst_seed = 7\n\n'
                        '[axes.vision]\nfactor = "gaussian_noise"\nmodality = "vision"\nlevels = [1.0]\n')
    out, store = tmp_path / "report", tmp_path / "s.sqlite"
    assert main(["run", str(protocol), "--policy", "expert", "--workers", "1", "--quiet", "--store",
                 str(store), "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "wrote report" in printed and f"episodes stored in {store}: 4 new, 0 already there" in printed
    for name in ("success.csv", "README.md", "index.html", "tables/cells.csv", "figures/curves_mini_insertion.png",
                 "figures/examples_mini_insertion.png"):
        assert (out / name).is_file(), name
    # The console, success.csv and the report read one per-cell summary, and name conditions alike.
    table = [line.split() for line in printed.splitlines() if line.startswith("insertion")]
    assert [row[2] for row in table] == ["clean", "vision=1"]  # not "clean 0", not "1.0"
    report = pd.read_csv(out / "tables" / "cells.csv")
    assert list(report["condition"]) == ["clean", "vision=1"]
    success = pd.read_csv(out / "success.csv")
    assert list(success["condition"]) == list(report["condition"])
    assert list(success["successes"]) == list(report["successes"]) and "seed_interval" in success


def test_the_sweep_table_counts_seeds_by_checkpoint_and_keeps_sampled_episodes_apart(tmp_path):
    """Two checkpoints with one training seed are two seeds; mean-action and sampled episodes are two rows."""
    from m3l_eval.report import format_cell_table, sweep_cells
    from m3l_eval.store import ResultsStore

    path = tmp_path / "s.sqlite"
    fill_store(path, {"m3l": RATES["m3l"]}, seeds_per_method={"m3l": 2}, episodes=6, rng=1)
    with ResultsStore(path) as store:
        episodes = store.episodes()
        store.db.execute("UPDATE episodes SET training_seed = 0")
        store.db.execute("UPDATE episodes SET deterministic = 0 WHERE episode_seed = 1000")
        store.db.commit()
        episodes, runs = store.episodes(), store.runs()
    cells = sweep_cells(episodes, runs)
    clean = cells[cells["cell"] == "{}"]
    assert sorted(clean["deterministic"]) == [False, True] and list(clean["seeds"]) == [2, 2]
    text = format_cell_table(cells)
    assert "m3l (stochastic)" in text and "t over seeds" in text


def _tiny_checkpoint(path, method, seed, successes, train_config=None):
    import pandas as pd

    from m3l_eval.models import ModelSpec, get_method
    from m3l_eval.train.checkpoint import save_checkpoint

    spec = ModelSpec(method=method, action_dim=3, n_tactile=2, frame_stack=1, dim=16, depth=1, heads=2, mlp_dim=16,
                     decoder_dim=16, decoder_depth=1, decoder_heads=2, decoder_mlp_dim=16, stem_widths=(4, 4, 4),
                     grid=4, state_size=23, mask_ratio=0.95, tactile_weight=10.0)
    save_checkpoint(path, get_method(method).build(spec), task="insertion", method=method, training_seed=seed,
                    env_steps=200, train_config=train_config or {}, model_spec=spec, obs_spec={"keys": ["image", "tactile"]})
    pd.DataFrame({"env_steps": [0, 100, 200], "eval_success_rate": successes}).to_csv(
        path.with_name(path.name.replace(".safetensors", ".curve.csv")), index=False)


def test_figures_draw_learning_curves_of_checkpoints_named_with_curves(sim_store, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    runs = tmp_path / "training"
    runs.mkdir()
    _tiny_checkpoint(runs / "insertion-m3l-s2.safetensors", "m3l", 2, [0.0, 0.1, 0.3])
    _tiny_checkpoint(runs / "insertion-e2e-s1.safetensors", "e2e", 1, [0.0, 0.05, 0.2])
    out = tmp_path / "paper"
    argv = ["figures", "--store", str(sim_store), "--out", str(out), "--no-render", "--curves",
            str(runs / "insertion-m3l-s2.safetensors"), str(runs / "insertion-e2e-s1.safetensors")]
    assert main(argv) == 0
    assert "made fig10" in capsys.readouterr().out
    drawn = (out / "fig10_insertion_learning_curves.csv").read_text()
    assert "insertion-m3l-s2.safetensors" in drawn and "insertion-e2e-s1.safetensors" in drawn
    curves = set(pd.read_csv(out / "fig10_insertion_learning_curves.csv")["curve_csv"])
    assert curves == {"training/insertion-m3l-s2.curve.csv", "training/insertion-e2e-s1.curve.csv"}  # not this machine's path
    readme = (out / "README.md").read_text()
    assert "--curves" in readme  # the command that redraws it names them
    assert "insertion-m3l-s2.safetensors (200)" in readme  # and the caption how far each run got


def test_figures_keep_runs_of_different_hyperparameters_apart(sim_store, tmp_path):
    runs = tmp_path / "training"
    runs.mkdir()
    base = {"lr": 3e-4, "batch_size": 128, "total_steps": 1_000_000, "preset": "cpu"}
    configs = {0: base, 1: {**base, "total_steps": 2_000_000}, 2: {**base, "lr": 1e-3}}  # steps: bookkeeping
    for seed, config in configs.items():
        _tiny_checkpoint(runs / f"insertion-m3l-s{seed}.safetensors", "m3l", seed, [0.0, 0.1, 0.3], config)
    _tiny_checkpoint(runs / "insertion-e2e-s0.safetensors", "e2e", 0, [0.0, 0.05, 0.2], base)
    out = tmp_path / "paper"
    assert main(["figures", "--store", str(sim_store), "--out", str(out), "--no-render", "--curves",
                 *map(str, sorted(runs.glob("*.safetensors")))]) == 0
    drawn = pd.read_csv(out / "fig10_insertion_learning_curves.csv", keep_default_na=False)
    variant = drawn.drop_duplicates("source").set_index("source")["variant"]
    assert variant[str(runs / "insertion-m3l-s0.safetensors")] == variant[str(runs / "insertion-m3l-s1.safetensors")] \
        == "lr=0.0003"
    assert variant[str(runs / "insertion-m3l-s2.safetensors")] == "lr=0.001"
    assert variant[str(runs / "insertion-e2e-s0.safetensors")] == ""  # the method's only run: nothing to tell apart
    assert "insertion-m3l-s2.safetensors (200, lr=0.001)" in (out / "README.md").read_text()


def test_runs_lists_where_each_run_stands_as_of_its_checkpoint(tmp_path, capsys):
    runs = tmp_path / "training"
    runs.mkdir()
    _tiny_checkpoint(runs / "insertion-m3l-s0.safetensors", "m3l", 0, [0.0, 0.1, 0.3], {"lr": 3e-4, "total_steps": 1000})
    _tiny_checkpoint(runs / "insertion-m3l-s1.safetensors", "m3l", 1, [0.0, 0.1, 0.3], {"lr": 1e-3, "total_steps": 200})
    # s0 at 200 of 1,000 steps; its last 2 updates took 150 s for 150 steps, so 800 steps take 800 s more
    # (its first, slower, update is outside the window).
    pd.DataFrame({"env_steps": [0, 50, 100, 200], "wall_time_s": [0.0, 400.0, 475.0, 550.0]}).to_csv(
        runs / "insertion-m3l-s0.curve.csv", index=False)
    # s1's curve as a live run leaves it: evaluations of 20 episodes, training rows between them,
    # and rows past the checkpoint's step (200), which --resume would not continue from.
    pd.DataFrame({"env_steps": [0, 100, 150, 200, 250, 300], "eval_success_rate": [0.0, 0.25, None, 0.1, None, 0.9],
                  "eval_episodes": [20, 20, None, 20, None, 20], "train_success_rate": [0.0, 0.1, 0.2, 0.3, 0.4, 0.5],
                  "entropy": [4.0, 3.5, 3.2, 3.0, 2.9, 2.8]}).to_csv(runs / "insertion-m3l-s1.curve.csv", index=False)
    (runs / "insertion-m3l-s1.train-state.safetensors").write_bytes(b"optimizer state")  # what a glob also catches
    best = runs / "insertion-m3l-s1.best.safetensors"  # and the run's best-evaluated checkpoint
    best.write_bytes((runs / "insertion-m3l-s1.safetensors").read_bytes())
    from m3l_eval.train.run_lock import training_lock

    with training_lock(runs / "insertion-m3l-s1.safetensors"):  # as while a process trains s1
        assert main(["runs", "--csv", "--window", "2", *map(str, sorted(runs.glob("*.safetensors")))]) == 0
    table = pd.read_csv(io.StringIO(capsys.readouterr().out), keep_default_na=False, dtype=str).set_index("run")
    assert len(table) == 2  # one row per run
    assert (table.loc["insertion-m3l-s1", "training now"], table.loc["insertion-m3l-s0", "training now"]) == ("yes", "")
    s1 = table.loc["insertion-m3l-s1"]
    assert (s1["last evaluation"], s1["best evaluation"]) == ("2/20 at 200", "5/20 at 100")  # not the 0.9 at 300
    assert s1["training episodes"] == "25%" and s1["entropy"] == "3.00"  # rows 150 and 200
    assert s1["differs in"] == "lr=0.001" and table.loc["insertion-m3l-s0", "differs in"] == "lr=0.0003"
    assert table.loc["insertion-m3l-s0", "training episodes"] == ""  # its curve has no training column
    assert (table.loc["insertion-m3l-s0", "to go"], s1["to go"]) == ("0:13", "done")  # s1 is at its budget
    assert main(["runs", "--csv", str(best)]) == 0  # named alone, the best file is listed, from its run's curve
    alone = pd.read_csv(io.StringIO(capsys.readouterr().out), keep_default_na=False, dtype=str)
    assert list(alone["run"]) == ["insertion-m3l-s1.best"] and alone["best evaluation"][0] == "5/20 at 100"
    shipped = tmp_path / "policies"  # the same run named from two folders (as after shipping it): one row each,
    shipped.mkdir()                   # told apart by folder
    (shipped / "insertion-m3l-s0.safetensors").write_bytes((runs / "insertion-m3l-s0.safetensors").read_bytes())
    assert main(["runs", "--csv", str(runs / "insertion-m3l-s0.safetensors"), str(shipped / "insertion-m3l-s0.safetensors")]) == 0
    twice = pd.read_csv(io.StringIO(capsys.readouterr().out), keep_default_na=False, dtype=str)
    assert sorted(twice["run"]) == [f"{shipped.as_posix()}/insertion-m3l-s0", f"{runs.as_posix()}/insertion-m3l-s0"]


def test_runs_by_steps_sets_runs_side_by_side_at_matched_env_steps(tmp_path, capsys):
    runs = tmp_path / "training"
    runs.mkdir()
    _tiny_checkpoint(runs / "insertion-m3l-s0.safetensors", "m3l", 0, [0.0, 0.1, 0.3])
    _tiny_checkpoint(runs / "insertion-e2e-s0.safetensors", "e2e", 0, [0.0, 0.0, 0.0])
    # m3l: evaluations at 0, 50, 100, 150, 200 and one past its checkpoint (200), with training rows between;
    # e2e: evaluations only up to 100, so its later bin is empty.
    pd.DataFrame({"env_steps": [0, 25, 50, 100, 150, 200, 250], "eval_mean_return": [-10, None, -8, -5, -3, -1, 99],
                  "entropy": [4.0, 3.9, 3.8, 3.7, 3.6, 3.5, 3.4]}).to_csv(runs / "insertion-m3l-s0.curve.csv", index=False)
    pd.DataFrame({"env_steps": [0, 100], "eval_mean_return": [-12.0, -6.0]}).to_csv(
        runs / "insertion-e2e-s0.curve.csv", index=False)
    named = [str(runs / "insertion-m3l-s0.safetensors"), str(runs / "insertion-e2e-s0.safetensors")]
    assert main(["runs", "--csv", "--by-steps", "100", *named]) == 0
    table = pd.read_csv(io.StringIO(capsys.readouterr().out), keep_default_na=False, dtype=str).set_index("env steps")
    assert list(table.columns) == ["insertion-m3l-s0", "insertion-e2e-s0"]  # in the order named
    assert table.loc["0-100"].tolist() == ["-9.000 (2)", "-12.00 (1)"]  # the training row (no return) not counted
    assert table.loc["100-200"].tolist() == ["-4.000 (2)", "-6.000 (1)"]
    assert table.loc["200-300"].tolist() == ["-1.000 (1)", ""]  # not the 99 past m3l's checkpoint
    assert main(["runs", "--csv", "--by-steps", "200", "--column", "entropy", named[0]]) == 0
    entropy = pd.read_csv(io.StringIO(capsys.readouterr().out), dtype=str)
    assert entropy["insertion-m3l-s0"].tolist() == ["3.800 (5)", "3.500 (1)"]  # every row with the column, to the checkpoint
    assert main(["runs", "--by-steps", "100", "--column", "returns", *named]) == 2
    _one_line_error(capsys, "--column 'returns'")
    assert main(["runs", "--by-steps", "0", *named]) == 2
    _one_line_error(capsys, "--by-steps")


def test_runs_refuses_a_file_that_is_no_checkpoint_in_one_line(tmp_path, capsys):
    junk = tmp_path / "junk.safetensors"
    junk.write_bytes(b"not a checkpoint")
    assert main(["runs", str(junk)]) == 2
    _one_line_error(capsys, "junk.safetensors")


def test_figures_curves_refuses_a_file_that_is_no_checkpoint_in_one_line(sim_store, tmp_path, capsys):
    junk = tmp_path / "junk.safetensors"
    junk.write_bytes(b"not a checkpoint")
    argv = ["figures", "--store", str(sim_store), "--out", str(tmp_path / "p"), "--no-render", "--curves", str(junk)]
    assert main(argv) == 2
    _one_line_error(capsys, "--curves:")
    assert not (tmp_path / "p").exists()
