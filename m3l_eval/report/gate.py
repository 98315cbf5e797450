"""The CI regression gate (``m3l-eval regress``): baseline files, the run, verdicts, power.

A baseline (JSON) names the protocol (path and digest), the policies (refs as given to ``--policy``,
with the digest they had), the margin and alpha, the simulator it was made with, and per (policy,
cell) the success count and, since version 2, every episode's outcome (seed, success, return,
steps), one episode per line so that a changed outcome is one changed line in a diff.

``m3l-eval regress`` reruns the protocol on the same policies and the same episode seeds, so every
baseline episode is paired with the one that replays it from the same initial state, and tests each
cell with :func:`m3l_eval.stats.paired_gate_cells`: exact one-sided McNemar on the discordant pairs
(lost: success before, failure now; gained: the reverse), Holm over all cells; "pass" when the
paired drop's upper bound is within the margin. It counts the episodes that replayed identically
(same success, same steps, same return to the last bit): an unchanged deterministic policy replays
all of them, so a change in behaviour that moved no success still shows. A version-1 baseline (no
episodes) is still read and tested unpaired (:func:`m3l_eval.stats.gate_cells`, exact binomial
against the baseline rate minus the margin).

Power (:func:`power_summary`) is stated per cell from the baseline's own numbers, exactly (see
:mod:`m3l_eval.stats.paired_gate`), for one regressed cell among all the baseline's cells.

A gate cell exists to fail when what its factor perturbs is mishandled, so ``--update`` refuses a
cell whose factor cannot act on its policy (:func:`inapplicable_cells`: vision noise or constant
vision on the scripted expert or a state policy, which read no image), in one line.
"""

from __future__ import annotations

import json
import math
import struct
import sys
import tempfile
import time
from dataclasses import dataclass, field
from importlib import metadata
from pathlib import Path
from typing import Callable

import numpy as np
import pandas as pd

from m3l_eval.report.analysis import condition_label
from m3l_eval.stats import (gate_cells, gate_power, paired_drop_for_power, paired_gate_cells, paired_gate_power,
                            paired_trials_for_power)

FORMAT, VERSION = "m3l-eval-gate-baseline", 2
READABLE_VERSIONS = (1, 2)  # 1: counts only (unpaired test); 2: per-episode outcomes (paired test)
DEFAULT_MARGIN, DEFAULT_ALPHA = 0.10, 0.05
POWER_DROPS = (0.1, 0.2, 0.3)  # the unpaired (version 1) statement
PAIRED_DROPS = (0.10, 0.15, 0.20, 0.30)
AIM_DROP, AIM_POWER = 0.15, 0.8  # a drop of 0.15 in one cell caught with at least 80 % power
EPISODE_FIELDS = ("return", "seed", "steps", "success")


class GateInputError(ValueError):
    """A baseline file or gate argument is unusable; the message says how to mend it."""


# ---- baseline files ------------------------------------------------------------------------------------

def load_baseline(path) -> dict:
    path = Path(path)
    if path.is_dir():
        raise GateInputError(f"the baseline {path} is a folder; give the baseline's JSON file")
    if not path.is_file():
        raise GateInputError(f"no baseline file {path}; create one with --update (and --policy, --protocol)")
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as err:
        raise GateInputError(f"cannot read the baseline {path} ({err.strerror}); make it readable") from None
    except ValueError as err:
        raise GateInputError(f"{path}: not a JSON baseline ({err}); recreate it with --update") from None
    try:
        data = json.loads(text, parse_constant=_no_constant)
    except (ValueError, RecursionError) as err:
        raise GateInputError(f"{path}: not a JSON baseline ({err}); recreate it with --update") from None
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        raise GateInputError(f"{path}: not an m3l-eval gate baseline (format {data.get('format') if isinstance(data, dict) else None!r})")
    if data.get("version") not in READABLE_VERSIONS or isinstance(data.get("version"), bool):
        raise GateInputError(f"{path}: baseline version {data.get('version')!r}, this m3l-eval reads versions "
                             f"{', '.join(map(str, READABLE_VERSIONS))}; recreate it with --update")
    for key in ("protocol", "protocol_digest", "policies", "cells", "margin", "alpha"):
        if key not in data:
            raise GateInputError(f"{path}: baseline lacks {key!r}; recreate it with --update")
    if not isinstance(data["protocol"], str) or not data["protocol"].strip():
        raise GateInputError(f"{path}: baseline protocol must be the protocol file's path (a string), got "
                             f"{data['protocol']!r}; recreate it with --update")
    if not isinstance(data["protocol_digest"], str):
        raise GateInputError(f"{path}: baseline protocol_digest must be a string, got {data['protocol_digest']!r}; "
                             f"recreate it with --update")
    for key in ("cells", "policies"):
        if not isinstance(data[key], list) or not data[key]:
            raise GateInputError(f"{path}: baseline {key} must be a non-empty list, got {_short(data[key])}; "
                                 f"recreate it with --update")
    for i, entry in enumerate(data["policies"]):
        if not isinstance(entry, dict) or not isinstance(entry.get("ref"), str) or not entry["ref"].strip():
            raise GateInputError(f"{path}: policies[{i}] must be an object with a string 'ref' (the --policy it "
                                 f"was run with), got {_short(entry)}; recreate it with --update")
        if entry.get("digest") is not None and not isinstance(entry["digest"], str):
            raise GateInputError(f"{path}: policies[{i}].digest must be a string, got {_short(entry['digest'])}; "
                                 f"recreate it with --update")
    seen = set()
    for i, cell in enumerate(data["cells"]):
        ok = (isinstance(cell, dict) and _is_count(cell.get("successes")) and _is_count(cell.get("trials"))
              and 0 <= cell["successes"] <= cell["trials"] and cell["trials"] >= 1
              and isinstance(cell.get("policy"), str) and isinstance(cell.get("cell"), str))
        if not ok:
            raise GateInputError(f"{path}: cells[{i}] needs policy, cell, successes <= trials (whole numbers, "
                                 f"trials >= 1), got {_short(cell)}; recreate it with --update")
        try:
            levels = json.loads(cell["cell"])
        except ValueError:
            levels = None
        if not isinstance(levels, dict):
            raise GateInputError(f"{path}: cells[{i}].cell must be a cell key (a JSON object of axis levels, '{{}}' "
                                 f"for clean), got {_short(cell['cell'])}; recreate it with --update")
        if (cell["policy"], cell["cell"]) in seen:
            raise GateInputError(f"{path}: cells[{i}] repeats {cell['policy']} {condition_label(cell['cell'])}; "
                                 f"recreate it with --update")
        seen.add((cell["policy"], cell["cell"]))
        if data["version"] >= 2:
            _check_episodes(path, i, cell)
    check_margin_alpha(data["margin"], data["alpha"], where=str(path))
    return data


def _no_constant(name):
    raise ValueError(f"{name} is not a JSON number")


def _check_episodes(path, i: int, cell: dict) -> None:
    episodes = cell.get("episodes")
    if not isinstance(episodes, list) or not episodes:
        raise GateInputError(f"{path}: cells[{i}] has no episodes list (a version-2 baseline keeps every episode's "
                             f"outcome); recreate it with --update")
    seeds = set()
    for j, ep in enumerate(episodes):
        ok = (isinstance(ep, dict) and set(ep) == set(EPISODE_FIELDS) and _is_count(ep["seed"])
              and isinstance(ep["success"], bool) and _is_number(ep["return"]) and math.isfinite(ep["return"])
              and _is_count(ep["steps"]) and ep["steps"] >= 0)
        if not ok:
            raise GateInputError(f"{path}: cells[{i}].episodes[{j}] must be {{\"return\": number, \"seed\": whole "
                                 f"number, \"steps\": whole number, \"success\": true/false}}, got {_short(ep)}; "
                                 f"recreate it with --update")
        if ep["seed"] in seeds:
            raise GateInputError(f"{path}: cells[{i}] lists episode seed {ep['seed']} twice; recreate it with --update")
        seeds.add(ep["seed"])
    wins = sum(ep["success"] for ep in episodes)
    if len(episodes) != cell["trials"] or wins != cell["successes"]:
        raise GateInputError(f"{path}: cells[{i}] counts {cell['successes']}/{cell['trials']} but its episodes hold "
                             f"{wins}/{len(episodes)}; recreate it with --update")


def _is_count(value) -> bool:
    """A whole number of episodes: an int (JSON 3, not 3.0, 1.7 or true)."""
    return isinstance(value, int) and not isinstance(value, bool)


def _short(value, width: int = 60) -> str:
    text = json.dumps(value, default=str) if not isinstance(value, str) else repr(value)
    return text if len(text) <= width else text[: width - 3] + "..."


def _is_number(value) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def check_margin_alpha(margin, alpha, where: str = "") -> None:
    prefix = f"{where}: " if where else ""
    mend = "; recreate it with --update" if where else ""
    if not _is_number(margin) or not 0.0 <= float(margin) <= 1.0:
        raise GateInputError(f"{prefix}margin must be a number in [0, 1], got {margin!r}{mend}")
    if not _is_number(alpha) or not 0.0 < float(alpha) < 0.5:
        raise GateInputError(f"{prefix}alpha must be a number in (0, 0.5), got {alpha!r}{mend}")


def is_paired(baseline: dict) -> bool:
    """Whether the baseline keeps its episodes (version 2), so the gate can pair them."""
    return int(baseline.get("version", 1)) >= 2


# ---- episodes of a run -----------------------------------------------------------------------------------

def outcomes_by_cell(episodes: pd.DataFrame, digest_of_ref: dict[str, str]) -> dict[tuple[str, str], list[dict]]:
    """(policy ref, cell) -> that cell's episodes as baseline entries, sorted by seed."""
    out = {}
    for ref, digest in digest_of_ref.items():
        mine = episodes[episodes["policy_digest"] == digest]
        for cell, group in mine.groupby("cell", sort=False):
            group = group.sort_values("episode_seed")
            out[(ref, cell)] = [{"return": float(r), "seed": int(s), "steps": int(n), "success": bool(k)}
                                for s, k, r, n in zip(group["episode_seed"], group["success"],
                                                      group["episode_return"], group["length"])]
    return out


def counts_by_cell(episodes: pd.DataFrame, digest_of_ref: dict[str, str]) -> dict[tuple[str, str], tuple[int, int]]:
    """(policy ref, cell) -> (successes, episodes), read from the per-cell summary every report reads
    (:func:`m3l_eval.report.analysis.cell_table`, one row per checkpoint and cell)."""
    from m3l_eval.report.analysis import cell_table

    cells = cell_table(episodes[episodes["policy_digest"].isin(set(digest_of_ref.values()))], by_policy=True)
    by_digest = {(r.policy_digest, r.cell): (int(r.successes), int(r.episodes)) for r in cells.itertuples()}
    return {(ref, cell): counts for ref, digest in digest_of_ref.items()
            for (d, cell), counts in by_digest.items() if d == digest}


def _counts(value) -> tuple[int, int]:
    if isinstance(value, tuple):
        return value
    return sum(ep["success"] for ep in value), len(value)


def environment() -> dict:
    """What a replay depends on beyond the policies and the protocol (recorded in a baseline)."""
    from m3l_eval.store.provenance import task_asset_digest

    def version(package):
        try:
            return metadata.version(package)
        except metadata.PackageNotFoundError:
            return None

    return {"m3l-eval": version("m3l-eval"), "mujoco": version("mujoco"), "numpy": version("numpy"),
            "torch": version("torch"), "task_asset_digest": task_asset_digest()}


def environment_notes(baseline: dict, now: dict | None = None) -> list[str]:
    """One note per recorded part of the environment that differs now (replays may then differ)."""
    then = baseline.get("environment")
    if not isinstance(then, dict):
        return []
    now = now or environment()
    notes = []
    for key, value in then.items():
        if key in now and value is not None and now[key] != value:
            shown = (lambda v: str(v)[:12]) if key == "task_asset_digest" else str  # noqa: E731
            notes.append(f"note: {key} {shown(value)} when the baseline was made, {shown(now[key])} now: episodes "
                         f"may not replay identically")
    return notes


# ---- baselines ---------------------------------------------------------------------------------------------

def make_baseline(outcomes: dict, policies: list[dict], *, protocol_path: str, protocol_name: str,
                  protocol_digest: str, margin: float, alpha: float, command: str = "", with_power: bool = True,
                  environment: dict | None = None, counts: dict | None = None) -> dict:
    """A baseline dict from one run. ``outcomes`` maps (ref, cell) to that cell's episodes (the
    entries of :func:`outcomes_by_cell`: a version-2, paired baseline) or to (successes, trials)
    (a version-1, unpaired one); ``counts`` (:func:`counts_by_cell`), when given, are the cells'
    successes and trials."""
    check_margin_alpha(margin, alpha)
    values = list(outcomes.values())
    paired = bool(values) and all(isinstance(v, list) for v in values)
    if not paired and not all(isinstance(v, tuple) for v in values):
        raise ValueError("give every cell's episodes, or every cell's (successes, trials)")
    task_of = {p["ref"]: p["task"] for p in policies}
    cells = []
    for (ref, cell), value in outcomes.items():
        k, n = counts[(ref, cell)] if counts else _counts(value)
        entry = {"policy": ref, "task": task_of.get(ref), "cell": cell, "condition": condition_label(cell),
                 "successes": k, "trials": n, "rate": k / n}
        if paired:
            entry["episodes"] = sorted(value, key=lambda ep: ep["seed"])
        cells.append(entry)
    baseline = {"format": FORMAT, "version": 2 if paired else 1, "protocol": protocol_path,
                "protocol_name": protocol_name, "protocol_digest": protocol_digest, "margin": float(margin),
                "alpha": float(alpha), "deterministic": True, "policies": policies,
                "created": time.strftime("%Y-%m-%dT%H:%M:%S"), "command": command}
    if paired:
        baseline["test"] = "paired: exact one-sided McNemar per cell, Holm over cells"
    if environment is not None:
        baseline["environment"] = environment
    if with_power:
        baseline["power"] = None  # placed before the cells, filled below
    baseline["cells"] = cells
    if with_power:
        baseline["power"] = power_summary(baseline)
    return baseline


def write_baseline(path, baseline: dict) -> Path:
    """Write atomically (a .tmp beside it, renamed over the file); on failure no .tmp is left.
    Two-space indents; each episode on a line of its own with sorted keys, floats as Python's
    shortest round-trip repr, so a rerun that changed one episode changes one line."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    try:
        tmp.write_text(dumps_baseline(baseline) + "\n", encoding="utf-8")
        tmp.replace(path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return path


def dumps_baseline(baseline: dict) -> str:
    return _dumps(baseline, 0)


def _dumps(value, level: int, key: str | None = None) -> str:
    pad, inner = "  " * level, "  " * (level + 1)
    if isinstance(value, dict):
        if not value:
            return "{}"
        items = [f"{inner}{json.dumps(k)}: {_dumps(v, level + 1, k)}" for k, v in value.items()]
        return "{\n" + ",\n".join(items) + "\n" + pad + "}"
    if isinstance(value, list):
        if not value:
            return "[]"
        if key == "episodes" or all(not isinstance(v, (dict, list)) for v in value):
            if key != "episodes":
                return json.dumps(value, allow_nan=False)
            lines = [inner + json.dumps(v, sort_keys=True, allow_nan=False) for v in value]
            return "[\n" + ",\n".join(lines) + "\n" + pad + "]"
        return "[\n" + ",\n".join(inner + _dumps(v, level + 1) for v in value) + "\n" + pad + "]"
    return json.dumps(value, allow_nan=False)


# ---- verdicts ---------------------------------------------------------------------------------------------

def _missing_cells(baseline: dict, outcomes: dict) -> None:
    missing = [f"{c['policy']} {condition_label(c['cell'])}" for c in baseline["cells"]
               if (c["policy"], c["cell"]) not in outcomes]
    if missing:
        raise GateInputError(f"the run produced no episodes for baseline cell(s) {', '.join(missing[:3])}; the "
                             f"protocol or policies differ from the baseline's, rerun with --update")


def cell_verdicts(baseline: dict, counts: dict) -> list:
    """Unpaired (version-1 baselines): :func:`m3l_eval.stats.gate_cells` on the baseline's cells (in its
    order) with the current counts; the baseline rate of a cell is its successes / trials. A baseline
    cell the run did not produce is an input error (the protocol or the policies changed)."""
    _missing_cells(baseline, counts)
    cells = baseline["cells"]
    current = [_counts(counts[(c["policy"], c["cell"])]) for c in cells]
    k = np.array([kn[0] for kn in current])
    n = np.array([kn[1] for kn in current])
    p0 = np.array([c["successes"] / c["trials"] for c in cells])
    return gate_cells(k, n, p0, baseline["margin"], baseline["alpha"])


def _same_bits(a: float, b: float) -> bool:
    return struct.pack("<d", float(a)) == struct.pack("<d", float(b))


@dataclass(frozen=True)
class Pairing:
    """One cell's baseline episodes paired with the run's by seed."""

    lost: int
    gained: int
    identical: int
    successes: int
    trials: int


def pair_cell(baseline_episodes: list[dict], current: list[dict], where: str) -> Pairing:
    """Pair by episode seed; every baseline seed must have been rerun."""
    now = {ep["seed"]: ep for ep in current}
    missing = [ep["seed"] for ep in baseline_episodes if ep["seed"] not in now]
    if missing:
        raise GateInputError(f"the run has no episode of seed(s) {', '.join(map(str, missing[:3]))} of baseline cell "
                             f"{where}; the protocol's seeds differ from the baseline's, rerun with --update")
    lost = gained = identical = wins = 0
    for before in baseline_episodes:
        after = now[before["seed"]]
        lost += before["success"] and not after["success"]
        gained += after["success"] and not before["success"]
        wins += after["success"]
        identical += (before["success"] == after["success"] and before["steps"] == after["steps"]
                      and _same_bits(before["return"], after["return"]))
    return Pairing(int(lost), int(gained), int(identical), int(wins), len(baseline_episodes))


def paired_verdicts(baseline: dict, outcomes: dict) -> tuple[list[Pairing], list]:
    """Version-2 baselines: each cell's pairing and :func:`m3l_eval.stats.paired_gate_cells` verdict."""
    _missing_cells(baseline, outcomes)
    pairs = []
    for c in baseline["cells"]:
        current = outcomes[(c["policy"], c["cell"])]
        if not isinstance(current, list):
            raise GateInputError("a paired baseline needs the run's episodes, not counts")
        pairs.append(pair_cell(c["episodes"], current, f"{c['policy']} {condition_label(c['cell'])}"))
    verdicts = paired_gate_cells([p.lost for p in pairs], [p.gained for p in pairs], [p.trials for p in pairs],
                                 baseline["margin"], baseline["alpha"])
    return pairs, verdicts


def gate_table(baseline: dict, outcomes: dict) -> pd.DataFrame:
    """One row per baseline cell with its current outcome, p-values and verdict: paired for a
    version-2 baseline (``outcomes``: episodes per cell), unpaired for version 1 (episodes or counts)."""
    if not is_paired(baseline):
        return _unpaired_table(baseline, outcomes)
    pairs, verdicts = paired_verdicts(baseline, outcomes)
    power = {(c["policy"], c["cell"]): c for c in power_summary(baseline)["cells"]}
    rows = []
    for c, pair, v in zip(baseline["cells"], pairs, verdicts):
        aim = power[(c["policy"], c["cell"])]
        rows.append({"policy": c["policy"], "task": c.get("task"), "cell": c["cell"],
                     "condition": condition_label(c["cell"]), "baseline_successes": c["successes"],
                     "baseline_trials": c["trials"], "baseline_rate": c["successes"] / c["trials"],
                     "successes": pair.successes, "trials": pair.trials, "rate": pair.successes / pair.trials,
                     "lost": pair.lost, "gained": pair.gained, "identical": pair.identical, "drop": v.drop,
                     "drop_upper_bound": v.drop_upper_bound, "pvalue": v.pvalue, "holm_pvalue": v.adjusted_pvalue,
                     "power_at_aim": aim["power_at_aim"], "verdict": v.verdict})
    return pd.DataFrame(rows)


def _unpaired_table(baseline: dict, outcomes: dict) -> pd.DataFrame:
    cells = baseline["cells"]
    verdicts = cell_verdicts(baseline, outcomes)
    rows = []
    for c, v in zip(cells, verdicts):
        rows.append({"policy": c["policy"], "task": c.get("task"), "cell": c["cell"],
                     "condition": condition_label(c["cell"]), "baseline_successes": c["successes"],
                     "baseline_trials": c["trials"], "baseline_rate": v.baseline_rate, "successes": v.successes,
                     "trials": v.trials, "rate": v.successes / v.trials, "threshold": v.threshold,
                     "pvalue": v.pvalue, "holm_pvalue": v.adjusted_pvalue, "lower_bound": v.lower_bound,
                     "verdict": v.verdict})
    return pd.DataFrame(rows)


def format_gate_table(table: pd.DataFrame) -> str:
    paired = "lost" in table.columns
    if paired:
        columns = ["policy", "task", "condition", "baseline", "now", "lost", "gained", "identical", "p", "Holm p",
                   "drop <=", f"power@{AIM_DROP:g}", "verdict"]
        body = [[r.policy, str(r.task), r.condition,
                 f"{r.baseline_successes}/{r.baseline_trials} ({r.baseline_rate:.0%})",
                 f"{r.successes}/{r.trials} ({r.rate:.0%})", str(r.lost), str(r.gained), f"{r.identical}/{r.trials}",
                 f"{r.pvalue:.3g}", f"{r.holm_pvalue:.3g}", f"{r.drop_upper_bound:.1%}",
                 "-" if r.power_at_aim is None or pd.isna(r.power_at_aim) else f"{r.power_at_aim:.2f}",
                 r.verdict.upper() if r.verdict == "fail" else r.verdict] for r in table.itertuples()]
    else:
        columns = ["policy", "task", "condition", "baseline", "now", "threshold", "p", "Holm p", "lower bound",
                   "verdict"]
        body = [[r.policy, str(r.task), r.condition,
                 f"{r.baseline_successes}/{r.baseline_trials} ({r.baseline_rate:.0%})",
                 f"{r.successes}/{r.trials} ({r.rate:.0%})", f"{r.threshold:.0%}", f"{r.pvalue:.3g}",
                 f"{r.holm_pvalue:.3g}", f"{r.lower_bound:.1%}",
                 r.verdict.upper() if r.verdict == "fail" else r.verdict] for r in table.itertuples()]
    widths = [max(len(c), *(len(row[i]) for row in body)) for i, c in enumerate(columns)]
    line = lambda cells: "  ".join(c.ljust(w) for c, w in zip(cells, widths))  # noqa: E731
    return "\n".join([line(columns), "  ".join("-" * w for w in widths), *(line(r) for r in body)])


def gate_header(baseline: dict, protocol_name: str, protocol_arg: str, baseline_path: str, n_cells: int) -> str:
    if is_paired(baseline):
        return (f"gate: protocol {protocol_name} ({protocol_arg}), baseline {baseline_path}: paired per episode seed, "
                f"exact one-sided McNemar per cell (lost vs gained episodes), Holm over {n_cells} cells, alpha "
                f"{baseline['alpha']:g}; pass = the drop's {1 - baseline['alpha']:.0%} upper bound is within "
                f"{baseline['margin']:g}")
    return (f"gate: protocol {protocol_name} ({protocol_arg}), baseline {baseline_path}: one-sided exact binomial test "
            f"per cell against baseline rate - {baseline['margin']:g}, Holm over {n_cells} cells, alpha "
            f"{baseline['alpha']:g} (a version-1 baseline without episodes: unpaired; --update makes a paired one)")


def identical_line(table: pd.DataFrame) -> str:
    same, total = int(table["identical"].sum()), int(table["trials"].sum())
    changed = table[table["identical"] < table["trials"]]
    text = f"replayed identically (same success, steps and return to the last bit): {same} of {total} episodes"
    if len(changed):
        text += "; changed in " + ", ".join(f"{r.policy} {r.condition} ({r.trials - r.identical})"
                                            for r in changed.head(4).itertuples())
        if len(changed) > 4:
            text += f" and {len(changed) - 4} more cells"
    return text


# ---- power -------------------------------------------------------------------------------------------------

def power_summary(baseline: dict, drops=None) -> dict:
    """Per cell, the probability that the gate fails it if its true rate fell by each drop, for one
    regressed cell among all the baseline's (Holm's first step; exact). Paired (version 2): under
    the "losses" model (the change only loses episodes: the discordance a drop implies at the
    least) and the "independent" one (current outcomes independent of the baseline's), with the
    drop caught at 80 % power and the episodes a drop of 0.15 needs. Unpaired (version 1): the
    exact binomial gate's power and the drop caught at 80 %."""
    if not is_paired(baseline):
        return _unpaired_power_summary(baseline, drops or POWER_DROPS)
    drops = tuple(drops or PAIRED_DROPS)
    cells = baseline["cells"]
    m = len(cells)
    alpha = float(baseline["alpha"])
    out = {"test": "paired exact McNemar, Holm's first step", "drops": list(drops), "n_cells": m, "alpha": alpha,
           "aim": {"drop": AIM_DROP, "power": AIM_POWER}, "cells": []}
    cache: dict = {}
    for c in cells:
        n, p0 = c["trials"], c["successes"] / c["trials"]
        key = (n, p0)
        if key not in cache:
            entry = {"trials": n, "baseline_rate": p0}
            for model, suffix in (("losses", ""), ("independent", "_independent")):
                # Rounded: the file diffs by what changed, not by the last bits of a sum.
                entry["power" + suffix] = [round(paired_gate_power(n, p0, d, alpha, m, model), 4) if d <= p0 else None
                                           for d in drops]
                entry["power_at_aim" + suffix] = (round(paired_gate_power(n, p0, AIM_DROP, alpha, m, model), 4)
                                                  if AIM_DROP <= p0 else None)
                entry["drop_for_80pct_power" + suffix] = paired_drop_for_power(n, p0, alpha, m, AIM_POWER, model)
                entry["trials_for_aim" + suffix] = (paired_trials_for_power(p0, AIM_DROP, alpha, m, AIM_POWER, model,
                                                                            max_trials=1000)
                                                    if AIM_DROP <= p0 else None)
            cache[key] = entry
        out["cells"].append({"policy": c["policy"], "cell": c["cell"], **cache[key]})
    return out


def _unpaired_power_summary(baseline: dict, drops) -> dict:
    cells = baseline["cells"]
    m = len(cells)
    margin, alpha = float(baseline["margin"]), float(baseline["alpha"])
    out = {"drops": list(drops), "n_cells": m, "cells": []}
    for c in cells:
        p0 = c["successes"] / c["trials"]
        powers = [gate_power(c["trials"], p0, d, margin, alpha, m) if d <= p0 else None for d in drops]
        detectable = None
        for d in np.arange(0.01, p0 + 1e-9, 0.01):
            if gate_power(c["trials"], p0, float(d), margin, alpha, m) >= 0.8:
                detectable = round(float(d), 2)
                break
        out["cells"].append({"policy": c["policy"], "cell": c["cell"], "trials": c["trials"], "baseline_rate": p0,
                             "power": powers, "drop_for_80pct_power": detectable})
    return out


def power_lines(baseline: dict, drops=None) -> list[str]:
    """The power statement, in words: per cell for a paired baseline, as ranges for an unpaired one."""
    if not is_paired(baseline):
        return _unpaired_power_lines(baseline, drops or POWER_DROPS)
    summary = power_summary(baseline, drops)
    m = summary["n_cells"]
    lines = [f"power (paired exact McNemar, alpha {baseline['alpha']:g}, Holm over {m} cell{'s' if m != 1 else ''}; "
             f"exact, from each cell's baseline rate): probability that the gate fails a cell whose success rate fell "
             f"by {AIM_DROP:g}, if the change only loses episodes / if its outcomes are independent of the baseline's"]
    met = 0
    for c, cell in zip(summary["cells"], baseline["cells"]):
        head = (f"  {c['policy']}  {cell.get('task')}  {condition_label(c['cell'])}: {c['trials']} episodes at "
                f"{c['baseline_rate']:.0%}: ")
        if c["power_at_aim"] is None:
            lines.append(head + f"a rate below {AIM_DROP:g} cannot drop by {AIM_DROP:g}")
            continue
        met += c["power_at_aim"] >= AIM_POWER
        text = head + f"{c['power_at_aim']:.2f} / {c['power_at_aim_independent']:.2f}"
        detect = c["drop_for_80pct_power"]
        text += f"; 80% power from a drop of {detect:.2f}" if detect is not None else "; 80% power at no drop"
        if c["power_at_aim"] < AIM_POWER and c["trials_for_aim"]:
            text += f" (needs {c['trials_for_aim']} episodes for 80% at {AIM_DROP:g})"
        elif c["power_at_aim_independent"] < AIM_POWER and c["trials_for_aim_independent"]:
            text += f" ({c['trials_for_aim_independent']} episodes would give 80% even if independent)"
        lines.append(text)
    able = sum(c["power_at_aim"] is not None for c in summary["cells"])
    lines.append(f"  aim ({AIM_POWER:.0%} power for a drop of {AIM_DROP:g} in one cell, if the change only loses "
                 f"episodes): met by {met} of {able} cells")
    return lines


def _unpaired_power_lines(baseline: dict, drops) -> list[str]:
    summary = _unpaired_power_summary(baseline, drops)
    m = summary["n_cells"]
    lines = [f"power (exact binomial; margin {baseline['margin']:g}, alpha {baseline['alpha']:g}, Holm over {m} "
             f"cell{'s' if m != 1 else ''}): probability that the gate fails a cell whose true rate fell by"]
    span = lambda lo, hi, f: f(lo) if abs(hi - lo) < 0.005 else f"{f(lo)}-{f(hi)}"  # noqa: E731
    for i, d in enumerate(drops):
        values = [c["power"][i] for c in summary["cells"] if c["power"][i] is not None]
        if values:
            lines.append(f"  {d:.2f}: {span(min(values), max(values), lambda v: f'{v:.2f}')}")
    detect = [c["drop_for_80pct_power"] for c in summary["cells"]]
    trials = [c["trials"] for c in summary["cells"]]
    if all(d is not None for d in detect):
        lines.append(f"  80% power from a drop of {span(min(detect), max(detect), lambda v: f'{v:.2f}')} "
                     f"(with {span(min(trials), max(trials), str)} episodes per cell)")
    else:
        lines.append("  some cells cannot reach 80% power at any drop with their episode count; add episodes")
    return lines


# ---- which cells can guard what --------------------------------------------------------------------------

def inapplicable_cells(protocol, obs_keys: tuple[str, ...]) -> list:
    """The protocol's cells whose factors cannot change what a policy reading `obs_keys` does (the
    strict reading of :func:`m3l_eval.perturb.cell_applies`: a policy that reads no image gets no
    reference exemption), e.g. vision noise on the scripted expert."""
    from m3l_eval.perturb import cell_applies

    def axes(cell):
        return [(protocol.axes[a].factor.name, protocol.axes[a].factor.params, level) for a, level in cell.levels]

    return [cell for cell in protocol.cells if not cell_applies(axes(cell), obs_keys, references=False)]


def _reads(obs_keys) -> str:
    keys = [k for k in obs_keys]
    if not set(keys) & {"image", "tactile"}:
        return "reads no image and no touch (only the simulator state)"
    return f"reads only {' and '.join(keys)}"


def check_cells_act(protocol, protocol_arg: str, obs_keys_of_ref: dict[str, tuple[str, ...]]) -> None:
    """Refuse, in one line, a baseline with a cell whose factor cannot act on its policy."""
    parts = []
    for ref, keys in obs_keys_of_ref.items():
        bad = inapplicable_cells(protocol, tuple(keys))
        if bad:
            labels = [condition_label(cell.key) for cell in bad]
            parts.append(f"{ref} {_reads(keys)}, so {', '.join(labels[:4])}{' ...' if len(labels) > 4 else ''} "
                         f"cannot act on it")
    if parts:
        raise GateInputError(f"refused: {'; '.join(parts)}; such a cell could never fail for what it perturbs: remove "
                             f"its axes from {protocol_arg}, or gate it on a policy that reads what it perturbs")


# ---- the run -------------------------------------------------------------------------------------------------

@dataclass
class GateRun:
    """The episodes of one gate run and the policies they came from."""

    outcomes: dict  # (ref, cell) -> episodes (see outcomes_by_cell), for the pairing
    policies: list[dict]  # ref, task, method, training_seed, digest: as a baseline lists them
    digest_of_ref: dict
    seconds: float
    counts: dict = field(default_factory=dict)  # (ref, cell) -> (successes, episodes) (see counts_by_cell)


def _stderr(line: str) -> None:
    print(line, file=sys.stderr)


def run_gate(protocol, refs: list[str], *, protocol_arg: str, store_path=None, workers: int | None = None,
             batch_size: int = 8, command: str = "", refuse_inapplicable: bool = False,
             allow_provenance_change: bool = False, log: Callable[[str], None] = _stderr) -> GateRun:
    """Run `protocol` on `refs` (deterministic actions, the protocol's seeds) in `store_path` or a
    temporary store, by the sweep's own path (:func:`m3l_eval.evaluate.sweep.run_sweep`), and collect
    each cell's episodes. With `refuse_inapplicable` (``--update``), a cell whose factor cannot act on
    its policy is refused before anything runs."""
    from m3l_eval.envs import UnknownTaskError
    from m3l_eval.evaluate import PolicyLoadError, ProtocolError
    from m3l_eval.evaluate.executors import ExecutorError
    from m3l_eval.evaluate.policies import PolicyRunError
    from m3l_eval.evaluate.resume_checks import ProvenanceMismatchError
    from m3l_eval.evaluate.sweep import run_sweep
    from m3l_eval.store import StoreError

    notes: list[str] = []

    def accept(plan, store) -> None:  # the plan's notes are said only once no cell is refused
        if refuse_inapplicable:
            check_cells_act(protocol, protocol_arg, {ref: tuple(store.policy_metadata(p.digest).get("obs_keys") or ())
                                                     for ref, p in zip(refs, plan.policies)})
        for line in notes:
            log(line)

    started = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="m3l-gate-") as tmp:
        try:
            run = run_sweep(protocol, refs, Path(store_path) if store_path else Path(tmp) / "gate.sqlite",
                            deterministic=True, batch_size=batch_size, allow_provenance_change=allow_provenance_change,
                            workers=workers, log=notes.append, on_plan=accept, command=command)
        except ProvenanceMismatchError as err:
            raise GateInputError(f"{err}, or pass --allow-provenance-change to resume onto them anyway") from None
        except PolicyRunError as err:
            raise GateInputError(f"{err}; no baseline was written or tested") from None
        except (ProtocolError, PolicyLoadError, StoreError, ExecutorError, UnknownTaskError) as err:
            raise GateInputError(str(err)) from None
        run.close()
    episodes, plan = run.episodes, run.plan
    digest_of_ref = {ref: p.digest for ref, p in zip(refs, plan.policies)}
    policies = [{"ref": ref, "task": p.task, "method": p.method, "training_seed": p.training_seed, "digest": p.digest}
                for ref, p in zip(refs, plan.policies)]
    return GateRun(outcomes_by_cell(episodes, digest_of_ref), policies, digest_of_ref,
                   time.perf_counter() - started, counts_by_cell(episodes, digest_of_ref))
