"""The CI gate's statistics around baseline files: calibrated false alarms, caught drops, power."""

import json

import numpy as np
import pytest

from m3l_eval.report.gate import (GateInputError, cell_verdicts, gate_table, load_baseline, make_baseline,
                                  power_lines, power_summary, write_baseline)
from m3l_eval.stats import gate_power

CELLS = ["{}", '{"vision_noise":0.2}', '{"constant_vision":"initial"}', '{"pegs":"heldout"}']
POLICIES = [{"ref": "expert", "task": "insertion", "method": "expert", "training_seed": 0, "digest": "d"}]


def _baseline(rates, n=30, margin=0.10, alpha=0.05, with_power=False):
    counts = {("expert", c): (int(round(r * n)), n) for c, r in zip(CELLS, rates)}
    return make_baseline(counts, POLICIES, protocol_path="protocols/ci.toml", protocol_name="ci",
                         protocol_digest="abc", margin=margin, alpha=alpha, with_power=with_power)


def _any_fail(baseline, k, n=30):
    verdicts = cell_verdicts(baseline, {("expert", c): (int(ki), n) for c, ki in zip(CELLS, k)})
    return any(v.verdict == "fail" for v in verdicts)


@pytest.mark.parametrize("rates", [(0.9, 0.8, 0.7, 0.5), (1.0, 1.0, 1.0, 1.0), (0.6, 0.6, 0.6, 0.6)])
def test_unchanged_policies_raise_a_false_alarm_at_most_at_alpha(rates):
    """The baseline rate is the true rate; each run draws fresh binomial counts."""
    baseline = _baseline(rates)
    p0 = np.array([c["rate"] for c in baseline["cells"]])
    rng = np.random.default_rng(0)
    sims = 2000
    alarms = sum(_any_fail(baseline, rng.binomial(30, p0)) for _ in range(sims))
    assert alarms / sims <= 0.05 + 3 * np.sqrt(0.05 * 0.95 / sims)


def test_false_alarms_stay_below_alpha_when_the_baseline_itself_was_estimated():
    """The realistic case: the baseline rate came from 30 episodes too (margin 0.10 absorbs it)."""
    rng = np.random.default_rng(1)
    true = np.array([0.9, 0.8, 0.7, 0.5])
    sims, alarms = 1500, 0
    for _ in range(sims):
        baseline = _baseline(rng.binomial(30, true) / 30)
        alarms += _any_fail(baseline, rng.binomial(30, true))
    assert alarms / sims <= 0.05


def test_a_large_drop_fails_and_a_small_one_does_not():
    baseline = _baseline((0.9, 0.9, 0.9, 0.9))
    table = gate_table(baseline, {("expert", CELLS[0]): (9, 30), ("expert", CELLS[1]): (30, 30),
                                  ("expert", CELLS[2]): (25, 30), ("expert", CELLS[3]): (30, 30)})
    # 30/30: one-sided 95 % lower bound 0.905 >= 0.8 passes; 25/30 neither passes nor fails.
    assert list(table["verdict"]) == ["fail", "pass", "inconclusive", "pass"]
    # Holm over 4 cells: the failing cell's adjusted p-value is 4 x its raw p-value.
    assert table.loc[0, "holm_pvalue"] == pytest.approx(min(1, 4 * table.loc[0, "pvalue"]))
    # Simulated: a true drop of 0.6 in one cell is caught essentially always.
    rng = np.random.default_rng(2)
    caught = np.mean([_any_fail(baseline, [rng.binomial(30, 0.3), 27, 27, 27]) for _ in range(300)])
    assert caught > 0.99


def test_power_statement_is_gate_power_per_cell():
    baseline = _baseline((1.0, 0.9, 0.8, 0.7), with_power=True)
    assert baseline["power"] == power_summary(baseline)
    summary = power_summary(baseline)
    for cell in summary["cells"]:
        for drop, power in zip(summary["drops"], cell["power"]):
            assert power == pytest.approx(gate_power(30, cell["baseline_rate"], drop, 0.1, 0.05, 4))
        d = cell["drop_for_80pct_power"]
        assert gate_power(30, cell["baseline_rate"], d, 0.1, 0.05, 4) >= 0.8
        assert gate_power(30, cell["baseline_rate"], round(d - 0.01, 2), 0.1, 0.05, 4) < 0.8
    text = "\n".join(power_lines(baseline))
    assert "Holm over 4 cells" in text and "0.30" in text


def test_baseline_round_trips_and_bad_files_are_refused(tmp_path):
    baseline = _baseline((1.0, 0.9, 0.8, 0.7), with_power=True)
    path = write_baseline(tmp_path / "b.json", baseline)
    loaded = load_baseline(path)
    assert loaded["cells"] == baseline["cells"] and loaded["margin"] == 0.1 and loaded["alpha"] == 0.05
    (tmp_path / "bad.json").write_text("{not json")
    (tmp_path / "other.json").write_text(json.dumps({"format": "something"}))
    broken = dict(baseline, cells=[dict(baseline["cells"][0], successes=40)])
    (tmp_path / "broken.json").write_text(json.dumps(broken))
    for name, fragment in (("missing.json", "no baseline file"), ("bad.json", "not a JSON baseline"),
                           ("other.json", "not an m3l-eval gate baseline"), ("broken.json", "successes <= trials")):
        with pytest.raises(GateInputError, match=fragment):
            load_baseline(tmp_path / name)
    with pytest.raises(GateInputError, match="no episodes for baseline cell"):
        gate_table(baseline, {("expert", CELLS[0]): (30, 30)})


# ---- version 2: per-episode outcomes and the paired test ---------------------------------------------

from m3l_eval.report.gate import (check_cells_act, dumps_baseline, identical_line, inapplicable_cells,  # noqa: E402
                                  pair_cell)
from m3l_eval.stats import paired_gate_power  # noqa: E402


def _episodes(successes, seed0=90000, ret=-12.345678901234567):
    return [{"return": ret + i / 3, "seed": seed0 + i, "steps": 23 + i, "success": bool(s)}
            for i, s in enumerate(successes)]


def _paired_baseline(per_cell, margin=0.10, alpha=0.05):
    outcomes = {("expert", c): _episodes(s) for c, s in zip(CELLS, per_cell)}
    return make_baseline(outcomes, POLICIES, protocol_path="protocols/ci.toml", protocol_name="ci",
                         protocol_digest="abc", margin=margin, alpha=alpha, environment={"mujoco": "4.1.0"})


def _rerun(baseline, change=None):
    """The baseline's episodes as a rerun would give them; change(cell index, episodes) edits a copy."""
    out = {}
    for i, c in enumerate(baseline["cells"]):
        eps = [dict(e) for e in c["episodes"]]
        if change:
            change(i, eps)
        out[(c["policy"], c["cell"])] = eps
    return out


def test_a_paired_baseline_keeps_every_episode_one_per_line_and_round_trips_bit_for_bit(tmp_path):
    baseline = _paired_baseline([[1] * 20, [1] * 19 + [0], [1] * 20, [0, 1] * 10])
    assert baseline["version"] == 2 and baseline["cells"][3]["successes"] == 10
    path = write_baseline(tmp_path / "b.json", baseline)
    text = path.read_text()
    lines = text.splitlines()
    episode_lines = [line.strip().rstrip(",") for line in lines if line.strip().startswith('{"return"')]
    assert len(episode_lines) == 80  # one line per episode, keys sorted
    assert all(list(json.loads(line)) == ["return", "seed", "steps", "success"] for line in episode_lines)
    loaded = load_baseline(path)
    assert loaded["cells"] == baseline["cells"]  # floats come back to the last bit (shortest repr)
    assert loaded["cells"][0]["episodes"][1]["return"] == -12.345678901234567 + 1 / 3
    write_baseline(tmp_path / "again.json", loaded)
    assert (tmp_path / "again.json").read_text() == text  # stable: rewriting changes nothing
    # One changed episode is one changed line.
    loaded["cells"][1]["episodes"][5]["steps"] += 1
    changed = dumps_baseline(loaded).splitlines()
    assert sum(a != b for a, b in zip(changed, lines)) == 1


def test_unchanged_episodes_pass_and_count_as_identical():
    baseline = _paired_baseline([[1] * 80, [1] * 80, [1] * 78 + [0, 0], [1] * 80])
    table = gate_table(baseline, _rerun(baseline))
    assert list(table["verdict"]) == ["pass"] * 4 and list(table["lost"]) == [0] * 4
    assert list(table["identical"]) == [80] * 4 and list(table["pvalue"]) == [1.0] * 4
    assert "320 of 320 episodes" in identical_line(table)


def test_a_changed_return_in_the_last_bit_is_seen_though_success_is_not():
    baseline = _paired_baseline([[1] * 80] * 4)

    def nudge(i, eps):
        if i == 2:
            eps[7]["return"] = float(np.nextafter(eps[7]["return"], 0.0))

    table = gate_table(baseline, _rerun(baseline, nudge))
    assert list(table["verdict"]) == ["pass"] * 4 and list(table["identical"]) == [80, 80, 79, 80]
    assert "319 of 320 episodes; changed in expert constant_vision=initial (1)" in identical_line(table)


def test_lost_episodes_fail_the_cell_by_exact_mcnemar_with_holm():
    from scipy.stats import binomtest

    baseline = _paired_baseline([[1] * 40 + [0] * 40, [1] * 80, [1] * 80, [1] * 80])

    def lose(i, eps):
        if i == 0:  # 12 successes lost, 2 failures gained: a net drop of 10/80
            for e in eps[:12]:
                e["success"] = False
            for e in eps[40:42]:
                e["success"] = True
        if i == 1:  # 4 lost: not enough alone
            for e in eps[:4]:
                e["success"] = False

    table = gate_table(baseline, _rerun(baseline, lose))
    assert list(table["lost"]) == [12, 4, 0, 0] and list(table["gained"]) == [2, 0, 0, 0]
    assert table.loc[0, "pvalue"] == pytest.approx(binomtest(12, 14, 0.5, alternative="greater").pvalue)
    assert table.loc[1, "pvalue"] == pytest.approx(binomtest(4, 4, 0.5, alternative="greater").pvalue)
    assert table.loc[0, "holm_pvalue"] == pytest.approx(4 * table.loc[0, "pvalue"])
    assert table.loc[1, "holm_pvalue"] == pytest.approx(max(4 * table.loc[0, "pvalue"], 3 * table.loc[1, "pvalue"]))
    assert list(table["verdict"]) == ["fail", "inconclusive", "pass", "pass"]
    assert table.loc[0, "successes"] == 30 and table.loc[0, "identical"] == 66


def test_paired_power_is_stated_per_cell_from_the_baseline():
    baseline = _paired_baseline([[1] * 80, [1] * 72 + [0] * 8, [1] * 80, [1] * 80])
    summary = baseline["power"]
    assert summary["n_cells"] == 4 and summary["aim"] == {"drop": 0.15, "power": 0.8}
    for cell in summary["cells"]:
        p0 = cell["baseline_rate"]
        assert cell["power_at_aim"] == pytest.approx(paired_gate_power(80, p0, 0.15, 0.05, 4, "losses"), abs=1e-4)
        assert cell["power_at_aim_independent"] == pytest.approx(paired_gate_power(80, p0, 0.15, 0.05, 4), abs=1e-4)
        assert cell["power_at_aim"] >= 0.8 and cell["drop_for_80pct_power"] == 0.12
    assert summary["cells"][1]["power_at_aim_independent"] < 0.8  # 90 %: independent outcomes need more
    text = "\n".join(power_lines(baseline))
    assert "Holm over 4 cells" in text and "met by 4 of 4 cells" in text and "80 episodes at 90%: 0.97 / 0." in text


def test_a_rerun_missing_seeds_or_cells_is_an_input_error():
    baseline = _paired_baseline([[1] * 10] * 4)
    outcomes = _rerun(baseline, lambda i, eps: eps.pop() if i == 3 else None)
    with pytest.raises(GateInputError, match="no episode of seed.s. 90009 of baseline cell expert pegs=heldout"):
        gate_table(baseline, outcomes)
    with pytest.raises(GateInputError, match="no episodes for baseline cell"):
        gate_table(baseline, {("expert", CELLS[0]): baseline["cells"][0]["episodes"]})
    assert pair_cell(_episodes([1, 0]), _episodes([0, 1]), "x") == pair_cell(_episodes([1, 0]), _episodes([0, 1]), "x")


@pytest.mark.parametrize("edit, fragment", [
    (lambda c: c.pop("episodes"), "cells[0] has no episodes list"),
    (lambda c: c["episodes"][0].update(success=1), "cells[0].episodes[0] must be"),
    (lambda c: c["episodes"][0].update(seed="90000"), "cells[0].episodes[0] must be"),
    (lambda c: c["episodes"][0].pop("steps"), "cells[0].episodes[0] must be"),
    (lambda c: c["episodes"][1].update(seed=90000), "lists episode seed 90000 twice"),
    (lambda c: c.update(successes=c["successes"] - 1), "counts 9/10 but its episodes hold 10/10"),
    (lambda c: c.update(cell="vision"), "cells[0].cell must be a cell key"),
])
def test_bad_paired_baselines_are_refused_with_the_mend(tmp_path, edit, fragment):
    baseline = json.loads(dumps_baseline(_paired_baseline([[1] * 10] * 4)))
    edit(baseline["cells"][0])
    path = tmp_path / "b.json"
    path.write_text(json.dumps(baseline))
    with pytest.raises(GateInputError) as err:
        load_baseline(path)
    assert fragment in str(err.value) and str(err.value).endswith("recreate it with --update")


def test_non_finite_returns_and_unknown_versions_are_refused(tmp_path):
    text = dumps_baseline(_paired_baseline([[1] * 10] * 4))
    (tmp_path / "nan.json").write_text(text.replace('"return": -12.345678901234567', '"return": NaN', 1))
    with pytest.raises(GateInputError, match="not a JSON baseline"):
        load_baseline(tmp_path / "nan.json")
    (tmp_path / "v9.json").write_text(text.replace('"version": 2', '"version": 9', 1))
    with pytest.raises(GateInputError, match="baseline version 9, this m3l-eval reads versions 1, 2"):
        load_baseline(tmp_path / "v9.json")


def test_a_version_1_baseline_still_loads_and_is_tested_unpaired(tmp_path):
    old = _baseline((1.0, 0.9, 0.8, 0.7), with_power=True)
    assert old["version"] == 1 and "episodes" not in old["cells"][0]
    loaded = load_baseline(write_baseline(tmp_path / "v1.json", old))
    episodes = {("expert", c): _episodes([1] * 30) for c in CELLS}  # a run gives episodes; counted for v1
    table = gate_table(loaded, episodes)
    assert "threshold" in table.columns and "lost" not in table.columns and list(table["verdict"]) == ["pass"] * 4


def test_cells_whose_factor_cannot_act_on_the_policy_are_refused_in_one_line():
    from m3l_eval.evaluate import parse_protocol

    protocol = parse_protocol({"name": "ci", "task": "insertion_v1", "episodes": 2, "axes": {
        "vision_noise": {"factor": "gaussian_noise", "modality": "vision", "levels": [0.2]},
        "tactile_noise": {"factor": "gaussian_noise", "modality": "tactile", "levels": [1.0]},
        "constant_vision": {"factor": "constant_vision", "levels": ["initial"]},
        "colour": {"factor": "object_colour", "levels": ["blue"]},
        "pegs": {"factor": "object_set", "levels": ["heldout"]}}})
    labels = lambda keys: [c.key for c in inapplicable_cells(protocol, keys)]  # noqa: E731
    assert labels(()) == labels(("state",)) == ['{"vision_noise":0.2}', '{"tactile_noise":1.0}',
                                                '{"constant_vision":"initial"}', '{"colour":"blue"}']
    assert labels(("tactile",)) == ['{"vision_noise":0.2}', '{"constant_vision":"initial"}', '{"colour":"blue"}']
    assert labels(("image", "tactile")) == []
    check_cells_act(protocol, "ci.toml", {"policies/door-m3l-s0.safetensors": ("image", "tactile")})
    with pytest.raises(GateInputError) as err:
        check_cells_act(protocol, "ci.toml", {"expert": (), "touch": ("tactile",)})
    message = str(err.value)
    assert "\n" not in message and message.startswith("refused: expert reads no image and no touch")
    assert "touch reads only tactile, so vision_noise=0.2, constant_vision=initial, colour=blue cannot act" in message


@pytest.mark.parametrize("name", ["ci.json", "ci-door.json", "ci-insertion.json"])
def test_the_shipped_baselines_are_paired_guard_what_their_policies_read_and_reach_the_aim(name):
    from pathlib import Path

    from m3l_eval.evaluate import load_policy, load_protocol

    root = Path(__file__).resolve().parents[2]
    baseline = load_baseline(root / "reports" / "baselines" / name)
    protocol = load_protocol(root / baseline["protocol"])
    assert baseline["version"] == 2 and baseline["protocol_digest"] == protocol.digest  # else: rerun --update
    for entry in baseline["policies"]:
        if entry["ref"] != "expert" and not (root / entry["ref"]).is_file():
            pytest.skip(f"{entry['ref']} is not in this checkout")
        check_cells_act(protocol, baseline["protocol"], {entry["ref"]: load_policy(str(root / entry["ref"])
                                                                                   if entry["ref"] != "expert"
                                                                                   else "expert").info.obs_keys})
    assert power_summary(baseline) == baseline["power"]
    for cell in baseline["power"]["cells"]:
        assert cell["power_at_aim"] >= 0.8, cell  # a drop of 0.15 in one cell, if the change only loses episodes
    if name == "ci.json":
        assert protocol.task == "insertion_v1"


def test_regress_refuses_a_bad_paired_baseline_in_one_line_with_exit_2(tmp_path, capsys):
    from m3l_eval.cli import main

    baseline = json.loads(dumps_baseline(_paired_baseline([[1] * 4] * 4)))
    baseline["cells"][2]["episodes"][3]["seed"] = baseline["cells"][2]["episodes"][0]["seed"]
    path = tmp_path / "b.json"
    path.write_text(json.dumps(baseline))
    before = path.read_bytes()
    assert main(["regress", "--baseline", str(path), "--workers", "1"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.endswith("cells[2] lists episode seed 90000 twice; recreate it with --update")
    assert len(err.splitlines()) == 1 and "Traceback" not in err and path.read_bytes() == before
