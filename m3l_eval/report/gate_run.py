"""``m3l-eval regress`` as one call: the baseline, protocol and policies resolved and checked, the gate
run (:func:`m3l_eval.report.gate.run_gate`), then either a new baseline written (``--update``) or each
cell tested against the baseline. Unusable input raises GateInputError, before the protocol runs
wherever it can be known then; the lines the command prints go to `out`, in order.
"""

from __future__ import annotations

import shlex
import sys
from dataclasses import dataclass
from typing import Callable

from m3l_eval.evaluate import PolicyLoadError, ProtocolError, expand_policy_args, load_protocol
from m3l_eval.evaluate.protocol import Protocol, find_protocol
from m3l_eval.report import gate
from m3l_eval.report.folders import OutputError, check_output_file
from m3l_eval.report.gate import GateInputError, GateRun

EXIT_OK, EXIT_REGRESSED = 0, 1


def _stderr(line: str) -> None:
    print(line, file=sys.stderr)


@dataclass(frozen=True)
class GateInputs:
    """What a gate run tests, from the command's values and the baseline's."""

    baseline: dict | None  # None: --update with no readable baseline yet
    protocol_arg: str  # as given (or as the baseline names it): a path, or a shipped protocol's file name
    protocol: Protocol
    refs_arg: list[str]  # the --policy values (or the baseline's refs)
    refs: list[str]  # expanded (globs)
    margin: float
    alpha: float


def regress(baseline_path, *, out: Callable[[str], None], protocol=None, policies=None, update: bool = False,
            margin=None, alpha=None, store_path=None, workers: int | None = None, batch_size: int = 8,
            allow_provenance_change: bool = False, log: Callable[[str], None] = _stderr) -> int:
    """Run the gate of the baseline at `baseline_path` (the command's flags as keywords, None where not
    given). Returns the exit status: 0 every cell passed (or, with `update`, the baseline was written),
    1 a cell regressed."""
    inputs = gate_inputs(baseline_path, protocol=protocol, policies=policies, update=update, margin=margin,
                         alpha=alpha)
    command = shlex.join(["m3l-eval", "regress", "--baseline", str(baseline_path), "--protocol",
                          str(inputs.protocol_arg), *(["--update"] if update else []),
                          *[x for ref in inputs.refs_arg for x in ("--policy", ref)]])
    run = gate.run_gate(inputs.protocol, inputs.refs, protocol_arg=str(inputs.protocol_arg), store_path=store_path,
                        workers=workers, batch_size=batch_size, command=command, refuse_inapplicable=update,
                        allow_provenance_change=allow_provenance_change, log=log)
    if update:
        return write_new_baseline(baseline_path, inputs, run, command, out)
    return check_against_baseline(baseline_path, inputs, run, out)


def gate_inputs(baseline_path, *, protocol=None, policies=None, update: bool = False, margin=None,
                alpha=None) -> GateInputs:
    """The baseline (absent or unreadable: only with `update`), and the protocol, policies, margin and
    alpha: those given, else the baseline's. A protocol changed since a baseline it is tested against
    is refused."""
    baseline = None
    try:
        baseline = gate.load_baseline(baseline_path)
    except GateInputError:
        if not update:
            raise
    if not update:
        for flag, value in (("policy", policies), ("margin", margin), ("alpha", alpha)):
            if value is not None:
                raise GateInputError(f"--{flag} only applies with --update (the baseline fixes it for a check)")
    else:  # the file --update writes, checked before the protocol runs
        try:
            check_output_file(baseline_path, "--baseline")
        except OutputError as err:
            raise GateInputError(str(err)) from None
    known = baseline or {}
    protocol_arg = protocol or known.get("protocol")
    if protocol_arg is None:
        raise GateInputError("no protocol: pass --protocol PATH (the baseline names none)")
    refs_arg = policies or [p["ref"] for p in known.get("policies", [])]
    if not refs_arg:
        raise GateInputError("no policies: pass --policy REF with --update (e.g. --policy expert)")
    margin = margin if margin is not None else known.get("margin", gate.DEFAULT_MARGIN)
    alpha = alpha if alpha is not None else known.get("alpha", gate.DEFAULT_ALPHA)
    try:
        gate.check_margin_alpha(margin, alpha)
        loaded = load_protocol(find_protocol(protocol_arg))
        refs = expand_policy_args(refs_arg)
    except (ProtocolError, PolicyLoadError) as err:
        raise GateInputError(str(err)) from None
    if baseline is not None and not update and loaded.digest != baseline["protocol_digest"]:
        raise GateInputError(f"protocol {protocol_arg} changed since the baseline was written (digest "
                             f"{loaded.digest[:12]} vs {baseline['protocol_digest'][:12]}); rerun with --update to "
                             f"accept")
    return GateInputs(baseline, protocol_arg, loaded, refs_arg, refs, margin, alpha)


def write_new_baseline(baseline_path, inputs: GateInputs, run: GateRun, command: str,
                       out: Callable[[str], None]) -> int:
    """``--update``: the baseline made from `run`, written, and its cells and power said."""
    protocol, margin, alpha = inputs.protocol, inputs.margin, inputs.alpha
    try:
        new = gate.make_baseline(run.outcomes, run.policies, protocol_path=str(inputs.protocol_arg),
                                 protocol_name=protocol.name, protocol_digest=protocol.digest, margin=float(margin),
                                 alpha=float(alpha), command=command, environment=gate.environment(),
                                 counts=run.counts)
        gate.write_baseline(baseline_path, new)
    except OSError as err:
        raise GateInputError(f"cannot write the baseline {baseline_path} ({err.strerror or err}); give a --baseline "
                             f"you can write") from None
    for cell in new["cells"]:
        out(f"{cell['policy']}  {cell['task']}  {cell['condition']}: {cell['successes']}/{cell['trials']} "
            f"({cell['rate']:.0%})")
    out("\n".join(gate.power_lines(new)))
    out(f"wrote baseline {baseline_path} ({len(new['cells'])} cells, {sum(c['trials'] for c in new['cells'])} "
        f"episodes, margin {margin:g}, alpha {alpha:g}; the run took {run.seconds:.0f} s)")
    return EXIT_OK


def check_against_baseline(baseline_path, inputs: GateInputs, run: GateRun, out: Callable[[str], None]) -> int:
    """Each baseline cell's verdict on `run`, with what changed since the baseline, the power and the result."""
    baseline = inputs.baseline
    for entry in baseline["policies"]:
        now = run.digest_of_ref.get(entry["ref"])
        if now is not None and entry.get("digest") not in (None, now):
            out(f"note: {entry['ref']} changed since the baseline (digest {str(entry['digest'])[:12]} -> {now[:12]})")
    for line in gate.environment_notes(baseline):
        out(line)
    table = gate.gate_table(baseline, run.outcomes)
    out(gate.gate_header(baseline, inputs.protocol.name, str(inputs.protocol_arg), str(baseline_path), len(table)))
    out(gate.format_gate_table(table))
    if gate.is_paired(baseline):
        out(gate.identical_line(table))
    out("\n".join(gate.power_lines(baseline)))
    failed = table[table["verdict"] == "fail"]
    tally = table["verdict"].value_counts()
    summary = ", ".join(f"{tally.get(v, 0)} {v}" for v in ("pass", "inconclusive", "fail"))
    out(f"ran {int(table['trials'].sum())} episodes in {run.seconds:.0f} s")
    if len(failed):
        out(f"result: FAIL ({summary}): regressed: "
            + "; ".join(f"{r.policy} {r.condition}" for r in failed.itertuples()))
        return EXIT_REGRESSED
    out(f"result: ok ({summary})")
    return EXIT_OK
