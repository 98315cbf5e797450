"""`m3l-eval figures`: the appendix figures of the M3L paper, each from the data it needs.

A figure whose data is absent is skipped with a line saying what is missing; one drawn from part
of its data (e.g. a comparison method without episodes) says what it lacks in its caption, and a
method the store holds that a figure leaves out is named in its caption with the reason. Every
figure draws one interval kind for all the methods it compares (:mod:`m3l_eval.report.intervals`;
Fig. 15 one per task, since its panels compare methods within a task), named in its legend and caption and
in its CSV's ``interval_kind`` column. The folder's figures.json records the
store the figures were drawn from (:mod:`m3l_eval.report.folders`).

* Fig. 10: insertion learning curves, M3L vs the baselines (checkpoints' curve CSVs).
* Fig. 11: learning curves, M3L vs touch-mae, insertion and door.
* Fig. 12: (a) success vs Gaussian-noise variance, M3L vs e2e, one panel per modality; (b, c)
  example noisy images and tactile readings at increasing variance (renders the task).
* Fig. 13: MAE reconstructions (original, masked, reconstruction) for image and touch (an M3L checkpoint).
* Fig. 15: egg (camera pose) and pen (colour), in-domain (clean cell) and generalization (each
  held-out condition): m3l, m3l-vision, vision-mae.
* Constant vision: M3L (and any other method) with a constant image vs clean, paired drop and Holm p.

The README ends with the paper's claims that the same data can test (:mod:`m3l_eval.report.claims`),
each with its test, interval and verdict, and their numbers in claims.csv.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import pandas as pd

from m3l_eval.perturb import factor_meaning
from m3l_eval.report import claims, plots
from m3l_eval.report.analysis import BAND_MIN_SEEDS, CLEAN, MODE, analyse, sorted_methods
from m3l_eval.report.build import _find_file, _Writer, learning_band_text, write_example_figures
from m3l_eval.report.folders import (PAPER_MARKER, PAPER_TITLE, StoreRef, claim_folder, prune_earlier_files,
                                     store_record)
from m3l_eval.report.intervals import interval_caption, one_kind
from m3l_eval.report.learning import shown_path
from m3l_eval.report.render import fmt_p, fmt_rate

FIG10_BASELINES = ("vision-mae", "e2e", "qi2023", "touch-mae", "m3l-vision", "privileged")
FIG15_METHODS = ("m3l", "m3l-vision", "vision-mae")


@dataclass
class PaperResult:
    out: Path
    made: list[str] = field(default_factory=list)
    skipped: list[str] = field(default_factory=list)


def _runs_drawn(rows: pd.DataFrame) -> str:
    """Which runs a learning-curve figure draws, how far each got, and the hyper-parameters in which
    it differs from its method's other runs, so a curve that stops early (a run still training) or a
    second configuration reads as such."""
    variants = rows["variant"].fillna("") if "variant" in rows else pd.Series("", index=rows.index)
    last = rows.assign(variant=variants).groupby(["source", "variant"])["env_steps"].max()
    return " Runs drawn (last logged env step): " + "; ".join(
        f"{Path(source).name} ({int(steps):,}{', ' + variant if variant else ''})"
        for (source, variant), steps in sorted(last.items())) + "."


def _missing_methods(present, wanted, why: str = "no data") -> str:
    absent = [m for m in wanted if m not in set(present)]
    return f" Not drawn: {', '.join(absent)} ({why})." if absent else ""


def _left_out(present, drawn, why: str) -> str:
    """' Left out: ...' for the methods the store has for a figure's task that the figure does not draw."""
    others = sorted_methods(set(present) - set(drawn))
    return f" Left out: {', '.join(others)} ({why})." if others else ""


def write_paper_figures(out, episodes: pd.DataFrame, runs: pd.DataFrame | None, policies: pd.DataFrame | None, *,
                        curve_dirs=(".",), level: float = 0.95, alpha: float = 0.05, render: bool = True,
                        band_min_seeds: int = BAND_MIN_SEEDS, store: StoreRef | None = None, command: str = "",
                        log: Callable[[str], None] = print) -> PaperResult:
    out = Path(out)
    # Marked before drawing, so a run killed half-way leaves a folder the same command may draw into again.
    earlier = claim_folder(out, "figures", store)
    writer = _Writer(out, log, figures=".")
    result = PaperResult(out)
    policies = policies if policies is not None else pd.DataFrame(columns=["policy_digest", "source", "task", "method",
                                                                             "training_seed"])
    a = analyse(episodes, runs, level=level, alpha=alpha, band_min_seeds=band_min_seeds) if not episodes.empty else None
    from m3l_eval.report.learning import learning_curves

    curves, _ = learning_curves(policies, curve_dirs)

    def made(name):  # a figure drawn per task (Fig. 12) is named once
        if name not in result.made:
            result.made.append(name)
        log(f"made {name}")

    def skip(name, why):
        result.skipped.append(f"{name}: {why}")
        log(f"skipped {name}: {why}")

    # Fig. 10
    insertion = _insertion_task(curves)
    rows = curves[curves["task"] == insertion]
    if "m3l" not in set(rows["method"]) or not set(rows["method"]) & set(FIG10_BASELINES):
        skip("fig10", "needs learning curves (curve CSVs beside checkpoints in the store) of insertion m3l and at "
                      f"least one baseline of {', '.join(FIG10_BASELINES)}; found "
                      f"{sorted(set(rows['method'])) or 'none'}")
    else:
        present = set(rows["method"])
        rows = rows[rows["method"].isin(("m3l",) + FIG10_BASELINES)]
        fig = plots.plot_learning_curves(rows)
        kind = plots.learning_band_kind(rows)
        writer.figure(fig, "fig10_insertion_learning_curves", rows,
                      f"Fig. 10: {insertion} learning curves, M3L vs baselines; evaluation success (mean action) and, "
                      f"dashed, the training episodes' (sampled); {learning_band_text(kind)}."
                      + _missing_methods(rows["method"], FIG10_BASELINES, "no learning curves among the store's "
                                                                          "checkpoints or --curves")
                      + _left_out(present, rows["method"], "not a baseline of Fig. 10") + _runs_drawn(rows), "paper",
                      kind=kind)
        made("fig10")

    # Fig. 11
    rows = curves[curves["task"].isin((insertion, "door")) & curves["method"].isin(("m3l", "touch-mae"))]
    tasks = [t for t in (insertion, "door") if {"m3l", "touch-mae"} <= set(rows.loc[rows["task"] == t, "method"])]
    if not tasks:
        skip("fig11", "needs learning curves of m3l and touch-mae on insertion or door; found "
                      f"{sorted(set(zip(rows['task'], rows['method']))) or 'none'}")
    else:
        rows = rows[rows["task"].isin(tasks)]
        fig = plots.plot_learning_curves(rows, panels="task")
        kind = plots.learning_band_kind(rows, "task")
        writer.figure(fig, "fig11_m3l_vs_touch_learning_curves", rows,
                      f"Fig. 11: learning curves, M3L vs the touch-only MAE ({', '.join(tasks)}); "
                      f"{learning_band_text(kind)}."
                      + _left_out(set(curves.loc[curves["task"].isin(tasks), "method"]), {"m3l", "touch-mae"},
                                  "Fig. 11 compares M3L with touch-mae")
                      + _runs_drawn(rows), "paper", kind=kind)
        made("fig11")

    # Fig. 12
    _fig12(writer, a, runs, render, made, skip)

    # Fig. 13
    _fig13(writer, policies, curve_dirs, render, made, skip)

    # Fig. 15
    _fig15(writer, a, made, skip)

    # Constant vision
    _constant_vision(writer, a, made, skip)

    # The claims, tested on the same cells and curves the figures draw
    noise_tests = claims.noise_claims(episodes, a.points, _noise_panels(a)[0], level=level, alpha=alpha) if a else []
    camera_tests = claims.camera_claims(episodes, _camera_pose_panels(a), level=level, alpha=alpha)
    learning_tests, budget, unfinished = claims.learning_claims(curves, insertion, level=level, alpha=alpha)
    tests = noise_tests + camera_tests + learning_tests
    if tests:
        writer.csv("claims.csv", claims.claims_frame(tests))

    lines = [PAPER_TITLE, ""]
    if command:
        lines += ["Made with:", "", f"    {command}", ""]
    lines += ["Each figure is saved as PNG and PDF, laid out at a paper's column (3.3 in) or page (7 in) width, with "
              "the CSV of the numbers it draws (its interval_kind column names the interval). Intervals are at "
              f"{level:.0%}; a figure gives the methods it compares the same kind of interval, said in its caption "
              "(Fig. 15 one per task).", ""]
    for f in writer.result.figures:
        lines += [f"## {f.name}", "", f"![{f.name}]({f.name}.png)", "", f.caption, ""]
    lines += claims.claims_markdown(tests, budget, unfinished, alpha, insertion)
    if result.skipped:
        lines += ["## Not made (data missing)", ""] + [f"- {s}" for s in result.skipped] + [""]
    writer.file("README.md", "\n".join(lines))
    files = writer.relative_files() + [PAPER_MARKER]
    marker = {"kind": "paper figures", "figures": result.made, "complete": True,
              "store": store_record(store), "files": sorted(set(files))}
    (out / PAPER_MARKER).write_text(json.dumps(marker, indent=2), encoding="utf-8")
    for name in prune_earlier_files(out, earlier, marker["files"]):
        log(f"removed {name} (an earlier drawing's; this one does not make it)")
    return result


def _insertion_versions() -> tuple[str, ...]:
    """The paper's central task, its versions newest first (from the task registry)."""
    from m3l_eval.envs import task_versions

    return task_versions("insertion")


def _insertion_task(curves) -> str:
    """The insertion version the learning-curve figures draw: the newest with m3l curves (the oldest when none has)."""
    versions = _insertion_versions()
    for task in versions:
        if "m3l" in set(curves.loc[curves["task"] == task, "method"]):
            return task
    return versions[-1]


def _insertion_first(task: str) -> tuple:
    """Sort key: insertion's versions first (newest first), then the other tasks by name."""
    versions = _insertion_versions()
    return (versions.index(task) if task in versions else len(versions), task)


def _noise_panels(a, methods=("m3l", "e2e")) -> tuple[list, list | None]:
    """Per task whose Gaussian-noise cells hold m3l and a baseline: (protocol, task, points), the
    paper's insertion panel first; a task with several noise protocols gives the one named "noise",
    else its largest. With no such task: ([], the (protocol, method) pairs found)."""
    if a is None or a.points.empty:
        return [], None
    noise = a.points[a.points["variance"].notna()]
    best = {}
    for (protocol, task), group in noise.groupby(["protocol", "task"]):
        present = set(group["method"])
        if "m3l" in present and present & set(methods[1:]):
            score = (protocol == "noise", len(group))
            if task not in best or score > best[task][0]:
                best[task] = (score, protocol, group)
    if not best:
        return [], sorted(set(zip(noise["protocol"], noise["method"])))
    tasks = sorted(best, key=_insertion_first)
    return [(best[t][1], t, best[t][2]) for t in tasks], None


def _fig12(writer, a, runs, render, made, skip):
    panels, found = _noise_panels(a)
    if not panels:
        skip("fig12", "needs Gaussian-noise sweep episodes (e.g. `m3l-eval noise`) of m3l and e2e on one task; found "
                      f"{found or 'none'}")
        return
    for protocol, task, points in panels:
        _fig12_task(writer, a, protocol, task, points, runs, render, made, skip)


FIG12_METHODS = ("m3l", "e2e")


def _fig12_task(writer, a, protocol, task, points, runs, render, made, skip):
    """Fig. 12a (success vs noise variance) and 12b/c (the noisy observations) of one task."""
    present = set(points["method"])
    points = one_kind(points[points["method"].isin(FIG12_METHODS)], a.band_min_seeds)
    fig = plots.plot_curves(points, x="variance", level=a.level)
    drawn = {axis: set(rows["method"]) for axis, rows in points.groupby("axis", sort=False)}
    gaps = [f"{m} in the {axis} panel ({a.why_absent(protocol, task, m, [axis])})"
            for axis, methods in drawn.items() for m in sorted_methods(set(points["method"]) - methods)]
    writer.figure(fig, f"fig12a_noise_{task}", points,
                  f"Fig. 12a: success vs Gaussian noise variance σ² (policy units; image σ nominal, before clipping) "
                  f"on {task}, protocol {protocol}, M3L vs end-to-end; square-root variance axis, so each level sits "
                  f"as far out as its σ; {interval_caption(points, a.level, a.band_min_seeds, 'bands')}."
                  + _missing_methods(points["method"], FIG12_METHODS, "no noise episodes in this store")
                  + (f" Not drawn: {'; '.join(gaps)}." if gaps else "")
                  + _left_out(present, FIG12_METHODS, f"Fig. 12 compares M3L with end-to-end; every method's curves "
                                                      f"are in the report of protocol {protocol}"), "paper")
    made("fig12a")
    if not render:
        skip("fig12b/c", "rendering disabled (--no-render)")
        return
    run = None if runs is None or runs.empty else runs[runs["protocol"] == protocol].sort_values("run_id")
    if run is None or run.empty:
        skip("fig12b/c", f"the store has no protocol text for {protocol!r}")
        return
    try:
        from m3l_eval.report.examples import observation_examples

        cells = [CLEAN] + [c for c in points["cell"].drop_duplicates() if c != CLEAN]
        examples = observation_examples(run.iloc[-1]["protocol_text"], protocol, task, cells)
        ticks = {r.cell: f"σ² {r.variance_tick}" for r in points.itertuples()}
        for e in examples:
            e["tick"] = "clean" if e["cell"] == CLEAN else ticks.get(e["cell"], e["tick"])
        write_example_figures(
            writer, examples, f"fig12bc_noise_examples_{task}", "paper",
            lambda part: f"Fig. 12b/c: what the policy sees on {task} at the sweep's noise levels (σ² per panel; "
                         f"a 'both' level gives vision/tactile): each row is one observation under one axis's "
                         f"levels, the clean one first; touch as shear arrows coloured by normal pressure{part}")
        made("fig12b/c")
    except Exception as err:  # rendering needs the task and a GL context
        skip("fig12b/c", f"could not render: {type(err).__name__}: {err}")


def _fig13(writer, policies, curve_dirs, render, made, skip):
    candidates = policies[(policies["method"] == "m3l") & policies["source"].astype(str).str.endswith(".safetensors")]
    if candidates.empty:
        skip("fig13", "needs an m3l checkpoint among the store's policies")
        return
    if not render:
        skip("fig13", "rendering disabled (--no-render)")
        return
    candidates = candidates.assign(_ins=candidates["task"].map(_insertion_first)).sort_values(["_ins", "training_seed"])
    for row in candidates.itertuples():
        path = _find_file(row.source, curve_dirs)
        if path is None:
            continue
        try:
            from m3l_eval.report.reconstructions import mae_reconstruction_panels

            panels, meta = mae_reconstruction_panels(path)
        except Exception as err:
            skip("fig13", f"{row.source}: {type(err).__name__}: {err}")
            return
        fig = plots.plot_reconstructions(panels)
        data = pd.DataFrame([{"modality": p["modality"], "visible_token_fraction": p["visible_fraction"],
                              "checkpoint": shown_path(path)} for p in panels])
        writer.figure(fig, "fig13_reconstructions", data,
                      f"Fig. 13: MAE reconstructions of {meta['task']} (m3l, training seed {meta['training_seed']}, "
                      f"{shown_path(path)}): original, masked (conv-feature tokens masked; the masked patches greyed / "
                      f"zeroed) and reconstructed image and touch, the last stacked frame; touch as shear arrows "
                      f"coloured by normal pressure", "paper")
        made("fig13")
        return
    skip("fig13", f"no m3l checkpoint file found ({', '.join(candidates['source'].astype(str))})")


def _axis_meaning(axes: dict, name: str):
    """The factor of a cell's axis; an axis the stored protocol text does not define is read as the
    factor of its own name (the shipped protocols name such axes after their factors)."""
    return axes[name].meaning if name in axes else factor_meaning(name)


def _is_generalization(factor) -> bool:
    """Fig. 15's held-out conditions: a scene factor (camera pose, object colour or set, placement)."""
    return factor.kind == "scene"


def _camera_pose_panels(a, task: str = "hand_egg") -> list[tuple[str, str, list[str]]]:
    """Claim (d)'s cells: per protocol with held-out camera poses of ``task``, (protocol, task, those
    cells), each cell a pose only (a cell that also moves another factor is not a camera-pose cell)."""
    if a is None or a.cells.empty:
        return []
    out = []
    for protocol, group in a.cells[a.cells["task"] == task].groupby("protocol", sort=True):
        axes = a.axes.get(protocol, {})
        held = sorted({c for c in group["cell"] if c != CLEAN
                       and all(k in axes and axes[k].factor == "camera_pose" for k in json.loads(c))})
        if held:
            out.append((protocol, task, held))
    return out


def _holds_vision_constant(factor) -> bool:
    """The constant-vision check's conditions: a factor that replaces the image and nothing else."""
    return factor.replaces() == frozenset({"image"})


def _fig15(writer, a, made, skip):
    if a is None:
        skip("fig15", "the store has no episodes")
        return
    hand = a.cells[a.cells["task"].isin(("hand_egg", "hand_pen"))]
    cells = hand[hand["method"].isin(FIG15_METHODS)]
    rows = []
    for r in cells.itertuples():
        axes = a.axes.get(r.protocol, {})
        levels = json.loads(r.cell)
        if r.cell == CLEAN:
            row_name = "in-domain"
        elif all(k in axes and _is_generalization(axes[k].meaning) for k in levels):
            row_name = "generalization"
        else:
            continue
        rows.append(r.Index)
    data = cells.loc[rows]
    if data.empty or "m3l" not in set(data["method"]) or (data["cell"] == CLEAN).all():
        skip("fig15", "needs hand_egg / hand_pen episodes of m3l (and m3l-vision, vision-mae) in a clean cell and in "
                      "camera-pose or colour cells (`m3l-eval camera-pose`, `m3l-eval pen-colour`)")
        return
    # One interval kind per task: a panel compares methods within its task only, so one-seed egg
    # policies must not force the pooled interval onto the pen's seed-level ones.
    data = pd.concat([one_kind(group, a.band_min_seeds) for _, group in data.groupby("task", sort=True)])
    data = data.assign(panel_row=["in-domain" if c == CLEAN else "generalization" for c in data["cell"]],
                       panel_col=data["task"].map({"hand_egg": "egg", "hand_pen": "pen"}))
    data = data[["panel_row", "panel_col", "protocol", "task", "method", MODE, "cell", "condition", "episodes", "seeds",
                 "seed_rates", "estimate", "low", "high", "interval", "interval_kind"]]
    cols = [c for c in ("egg", "pen") if c in set(data["panel_col"])]
    fig = plots.plot_bar_panels(data, ["in-domain", "generalization"], cols, level=a.level)
    absent_tasks = [name for task, name in (("hand_egg", "egg"), ("hand_pen", "pen")) if name not in cols]
    writer.figure(fig, "fig15_egg_pen", data,
                  "Fig. 15: success in the training condition (top) and each held-out camera pose / object colour "
                  f"(bottom); {_fig15_intervals(data, cols, a)}."
                  + _missing_methods(data["method"], FIG15_METHODS, "no hand episodes in this store")
                  + (f" No {' or '.join(absent_tasks)} panels: no episodes of "
                     f"{' or '.join('hand_' + t for t in absent_tasks)} in this store." if absent_tasks else "")
                  + _left_out(hand["method"], FIG15_METHODS, "Fig. 15 compares m3l, m3l-vision and vision-mae"),
                  "paper")
    made("fig15")


def _fig15_intervals(data: pd.DataFrame, cols: list[str], a) -> str:
    """The caption's interval sentence: one for the figure when its tasks draw the same kind, else one
    per task column."""
    if data["interval_kind"].nunique() == 1:
        return interval_caption(data, a.level, a.band_min_seeds, "whiskers")
    return "; ".join(f"{col} {interval_caption(data[data['panel_col'] == col], a.level, a.band_min_seeds, 'whiskers')}"
                     for col in cols)


def _constant_vision(writer, a, made, skip):
    """The constant-vision check, one figure per (protocol, task) that has constant-vision cells, so each
    draws the interval its own seeds allow (one-seed door policies beside three-seed pen ones would
    force the pooled interval on both)."""
    if a is None:
        skip("constant_vision", "the store has no episodes")
        return
    selected = []
    for r in a.cells.itertuples():
        axes = a.axes.get(r.protocol, {})
        levels = json.loads(r.cell)
        is_cv = bool(levels) and all(_holds_vision_constant(_axis_meaning(axes, k)) for k in levels)
        if is_cv or r.cell == CLEAN:
            selected.append(r.Index)
    cells = a.cells.loc[selected]
    has_cv = cells[cells["cell"] != CLEAN]
    if has_cv.empty or "m3l" not in set(has_cv["method"]):
        skip("constant_vision", "needs m3l episodes with a constant_vision cell (`m3l-eval constant-vision` or "
                                "`m3l-eval pen-colour`)")
        return
    for protocol, task in sorted(set(zip(has_cv["protocol"], has_cv["task"])), key=lambda k: _insertion_first(k[1])):
        _constant_vision_task(writer, a, protocol, task, cells[(cells["protocol"] == protocol) & (cells["task"] == task)])
    made("constant_vision")


def _constant_vision_task(writer, a, protocol, task, cells):
    cv_cells = cells[cells["cell"] != CLEAN]
    ran = set(cv_cells["method"])
    cv_axes = [k for k, v in a.axes.get(protocol, {}).items() if _holds_vision_constant(v.meaning)]
    # Methods of this task the store holds without constant-vision cells (e.g. touch-only on the door).
    gaps = sorted_methods(set(a.cells.loc[a.cells["task"] == task, "method"]) - ran)
    data = one_kind(cells[cells["method"].isin(ran)], a.band_min_seeds)
    data = data.assign(panel_row="constant vision", panel_col=f"{task} ({protocol})")
    fig = plots.plot_bar_panels(data, ["constant vision"], [f"{task} ({protocol})"], level=a.level)
    paired = a.paired[(a.paired["protocol"] == protocol) & (a.paired["task"] == task)
                      & a.paired["cell"].isin(cv_cells["cell"])]
    table = paired[["protocol", "task", "method", "condition", "clean_rate", "perturbed_rate", "drop", "drop_low",
                    "drop_high", "mcnemar_p", "mcnemar_p_holm"]]
    not_drawn = "; ".join(f"{m} ({a.why_absent(protocol, task, m, cv_axes)})" for m in gaps)
    name = f"constant_vision_check_{task}"
    writer.figure(fig, name, data, f"Constant vision on {task} ({protocol}): success with the policy's image held "
                  f"constant vs clean; {interval_caption(data, a.level, a.band_min_seeds, 'whiskers')}."
                  + (f" Not drawn: {not_drawn}." if not_drawn else "")
                  + " Paired drops (clean - constant, over each policy's same episode seeds; Newcombe's paired "
                  f"{a.level:.0%} interval, exact McNemar, Holm over each method's cells): " + "; ".join(
                      f"{r.method} {r.condition}: {fmt_rate(r.drop)} [{fmt_rate(r.drop_low)}, "
                      f"{fmt_rate(r.drop_high)}], Holm p {fmt_p(r.mcnemar_p_holm)}" for r in table.itertuples()), "paper")
    writer.csv(f"{name}_paired.csv", table.assign(interval_kind="paired episodes, Newcombe"))
