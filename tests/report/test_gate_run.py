"""`m3l-eval regress` as a library call (m3l_eval.report.gate_run.regress): the lines it says, its
exit status, and GateInputError for what the CLI reports as its one line."""

import json

import pytest

from m3l_eval.report.gate import GateInputError, load_baseline
from m3l_eval.report.gate_run import gate_inputs, regress

PROTOCOL = """name = "gate-run"
task = "insertion_v1"
episodes = 2
first_seed = 90000

[axes.pegs]
factor = "object_set"
levels = ["heldout"]
"""


@pytest.fixture
def protocol(tmp_path):
    path = tmp_path / "gate.toml"
    path.write_text(PROTOCOL)
    return path


def test_update_writes_a_baseline_and_a_rerun_passes_it(tmp_path, protocol):
    baseline, lines, notes = tmp_path / "b.json", [], []
    status = regress(baseline, out=lines.append, log=notes.append, protocol=str(protocol), policies=["expert"],
                     update=True, workers=1)
    assert status == 0 and lines[-1].startswith(f"wrote baseline {baseline} (2 cells, 4 episodes, margin 0.1, alpha 0.05")
    assert lines[0].startswith("expert  insertion_v1  clean: ") and lines[1].startswith("expert  insertion_v1  ")
    written = load_baseline(baseline)
    assert written["command"] == (f"m3l-eval regress --baseline {baseline} --protocol {protocol} --update "
                                  "--policy expert")
    lines.clear()
    assert regress(baseline, out=lines.append, log=notes.append, workers=1) == 0
    assert lines[0].startswith(f"gate: protocol gate-run ({protocol}), baseline {baseline}: paired per episode seed")
    assert "replayed identically (same success, steps and return to the last bit): 4 of 4 episodes" in lines
    assert lines[-2].startswith("ran 4 episodes in ")
    assert lines[-1].startswith("result: ok (") and lines[-1].endswith(" 0 fail)")


def test_bad_gate_input_is_a_gate_input_error_before_anything_runs(tmp_path, protocol):
    missing = tmp_path / "none.json"
    with pytest.raises(GateInputError, match="no baseline file .*; create one with --update"):
        gate_inputs(missing)
    with pytest.raises(GateInputError, match=r"^no protocol: pass --protocol PATH \(the baseline names none\)$"):
        gate_inputs(missing, update=True, policies=["expert"])
    with pytest.raises(GateInputError, match=r"^no policies: pass --policy REF with --update"):
        gate_inputs(missing, update=True, protocol=str(protocol))
    inputs = gate_inputs(missing, update=True, protocol=str(protocol), policies=["expert"], margin=0.2)
    assert (inputs.baseline, inputs.protocol.name, inputs.refs, inputs.margin, inputs.alpha) == (
        None, "gate-run", ["expert"], 0.2, 0.05)
    with pytest.raises(GateInputError, match="margin must be a number in"):
        gate_inputs(missing, update=True, protocol=str(protocol), policies=["expert"], margin=1.5)


def test_a_check_refuses_update_only_flags_and_a_changed_protocol(tmp_path, protocol):
    baseline = tmp_path / "b.json"
    regress(baseline, out=lambda line: None, log=lambda line: None, protocol=str(protocol), policies=["expert"],
            update=True, workers=1)
    with pytest.raises(GateInputError, match=r"^--alpha only applies with --update"):
        gate_inputs(baseline, alpha=0.01)
    protocol.write_text(PROTOCOL.replace("episodes = 2", "episodes = 3"))
    with pytest.raises(GateInputError, match=f"protocol {protocol} changed since the baseline was written"):
        gate_inputs(baseline)
    assert json.loads(baseline.read_text())["protocol"] == str(protocol)
