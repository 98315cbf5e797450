"""`m3l-eval figures`: the appendix figures of the M3L paper, each from the data it needs.

A figure whose data is absent is skipped with a line saying what is missing; one drawn from part
of its data (e.g. a comparison method without episodes) says what it lacks in its caption.

* Fig. 10: insertion learning curves, M3L vs the baselines (checkpoints' curve CSVs).
* Fig. 11: learning curves, M3L vs touch-mae, insertion and door.
* Fig. 12: (a) success vs Gaussian-noise variance, M3L vs e2e, one panel per modality; (b, c)
  example noisy images and tactile readings at increasing variance (renders the task).
* Fig. 13: MAE reconstructions (original, masked, reconstruction) for image and touch (an M3L checkpoint).
* Fig. 15: egg (camera pose) and pen (colour), in-domain (clean cell) and generalization (each
  held-out condition): m3l, m3l-vision, vision-mae.
* Constant vision: M3L (and any other method) with a constant image vs clean, paired drop and Holm p.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import pandas as pd

from m3l_eval.report import plots
from m3l_eval.report.analysis import CLEAN, MODE, analyse
from m3l_eval.report.build import _find_file, _Writer
from m3l_eval.report.folders import PAPER_TITLE
from m3l_eval.report.learning import shown_path
from m3l_eval.report.render import fmt_p, fmt_rate

FIG10_BASELINES = ("vision-mae", "e2e", "qi2023", "touch-mae", "m3l-vision", "privileged")
FIG15_METHODS = ("m3l", "m3l-vision", "vision-mae")
GENERALIZATION_FACTORS = ("camera_pose", "object_colour", "object_set", "door_placement")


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


def _missing_methods(present, wanted) -> str:
    absent = [m for m in wanted if m not in set(present)]
    return f" (no data for {', '.join(absent)})" if absent else ""


def _claim_paper_folder(out: Path) -> None:
    """Mark the folder as paper figures' (their README's title line) before drawing, so a run killed
    half-way leaves a folder the same command may draw into again; the full README replaces it."""
    from m3l_eval.report.folders import is_paper_folder

    out.mkdir(parents=True, exist_ok=True)
    if not is_paper_folder(out):
        (out / "README.md").write_text(f"{PAPER_TITLE}\n\n(being drawn)\n", encoding="utf-8")


def write_paper_figures(out, episodes: pd.DataFrame, runs: pd.DataFrame | None, policies: pd.DataFrame | None, *,
                        curve_dirs=(".",), level: float = 0.95, alpha: float = 0.05, render: bool = True,
                        command: str = "", log: Callable[[str], None] = print) -> PaperResult:
    out = Path(out)
    _claim_paper_folder(out)
    writer = _Writer(out, log, figures=".")
    result = PaperResult(out)
    policies = policies if policies is not None else pd.DataFrame(columns=["policy_digest", "source", "task", "method",
                                                                             "training_seed"])
    a = analyse(episodes, runs, level=level, alpha=alpha) if not episodes.empty else None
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
        rows = rows[rows["method"].isin(("m3l",) + FIG10_BASELINES)]
        fig = plots.plot_learning_curves(rows, title="Fig. 10: tactile insertion, M3L vs baselines")
        writer.figure(fig, "fig10_insertion_learning_curves", rows, "Fig. 10: insertion learning curves"
                      + _missing_methods(rows["method"], FIG10_BASELINES) + "." + _runs_drawn(rows), "paper")
        made("fig10")

    # Fig. 11
    rows = curves[curves["task"].isin((insertion, "door")) & curves["method"].isin(("m3l", "touch-mae"))]
    tasks = [t for t in (insertion, "door") if {"m3l", "touch-mae"} <= set(rows.loc[rows["task"] == t, "method"])]
    if not tasks:
        skip("fig11", "needs learning curves of m3l and touch-mae on insertion or door; found "
                      f"{sorted(set(zip(rows['task'], rows['method']))) or 'none'}")
    else:
        rows = rows[rows["task"].isin(tasks)]
        fig = plots.plot_learning_curves(rows, title="Fig. 11: M3L vs touch-only MAE", panels="task")
        writer.figure(fig, "fig11_m3l_vs_touch_learning_curves", rows,
                      f"Fig. 11: learning curves, M3L vs touch-mae ({', '.join(tasks)})." + _runs_drawn(rows), "paper")
        made("fig11")

    # Fig. 12
    _fig12(writer, a, runs, render, made, skip)

    # Fig. 13
    _fig13(writer, policies, curve_dirs, render, made, skip)

    # Fig. 15
    _fig15(writer, a, made, skip)

    # Constant vision
    _constant_vision(writer, a, made, skip)

    lines = [PAPER_TITLE, ""]
    if command:
        lines += ["Made with:", "", f"    {command}", ""]
    lines += ["Each figure is saved as PNG and PDF with the CSV of the numbers it draws.", ""]
    for f in writer.result.figures:
        lines += [f"## {f.name}", "", f"![{f.name}]({f.name}.png)", "", f.caption, ""]
    if result.skipped:
        lines += ["## Not made (data missing)", ""] + [f"- {s}" for s in result.skipped] + [""]
    (out / "README.md").write_text("\n".join(lines), encoding="utf-8")
    return result


INSERTION_TASKS = ("insertion_v1", "insertion")  # the paper's central task, newest version first


def _insertion_task(curves) -> str:
    """The insertion version the learning-curve figures draw: the newest with m3l curves (v0 when none has)."""
    for task in INSERTION_TASKS:
        if "m3l" in set(curves.loc[curves["task"] == task, "method"]):
            return task
    return INSERTION_TASKS[-1]


def _insertion_first(task: str) -> tuple:
    """Sort key: insertion's versions first (newest first), then the other tasks by name."""
    return (INSERTION_TASKS.index(task) if task in INSERTION_TASKS else len(INSERTION_TASKS), task)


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
        _fig12_task(writer, protocol, task, points, runs, render, made, skip)


def _fig12_task(writer, protocol, task, points, runs, render, made, skip):
    """Fig. 12a (success vs noise variance) and 12b/c (the noisy observations) of one task."""
    points = points[points["method"].isin(("m3l", "e2e"))]
    fig = plots.plot_curves(points, x="variance", title=f"Fig. 12a: {task}, noise robustness")
    writer.figure(fig, f"fig12a_noise_{task}", points,
                  f"Fig. 12a: success vs Gaussian noise variance (sigma^2, policy units) on {task}, protocol "
                  f"{protocol}; bands = interval of each cell" + _missing_methods(points["method"], ("m3l", "e2e")),
                  "paper")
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

        cells = [CLEAN] + [c for c in points.sort_values(["axis", "x"])["cell"].drop_duplicates() if c != CLEAN]
        examples = observation_examples(run.iloc[-1]["protocol_text"], protocol, task, cells)
        labels = {r.cell: f"{r.axis}: sigma {r.tick}, variance {r.variance:.3g}" for r in points.itertuples()}
        for e in examples:
            e["label"] = "clean" if e["cell"] == CLEAN else labels.get(e["cell"], e["label"])
        fig = plots.plot_observation_examples(examples, title=f"Fig. 12b/c: {task} under increasing noise")
        writer.figure(fig, f"fig12bc_noise_examples_{task}", plots.observation_example_table(examples),
                      "Fig. 12b/c: noisy images and tactile readings (shear arrows coloured by pressure) at the sweep's "
                      "levels (labels give sigma; variance = sigma^2)", "paper")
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
        fig = plots.plot_reconstructions(panels, title=f"Fig. 13: MAE reconstructions, {meta['task']} (m3l seed "
                                                       f"{meta['training_seed']})")
        data = pd.DataFrame([{"modality": p["modality"], "visible_token_fraction": p["visible_fraction"],
                              "checkpoint": shown_path(path)} for p in panels])
        writer.figure(fig, "fig13_reconstructions", data,
                      "Fig. 13: original, masked (conv-feature tokens masked; the masked patches greyed / zeroed) and "
                      "reconstructed image and touch", "paper")
        made("fig13")
        return
    skip("fig13", f"no m3l checkpoint file found ({', '.join(candidates['source'].astype(str))})")


def _fig15(writer, a, made, skip):
    if a is None:
        skip("fig15", "the store has no episodes")
        return
    cells = a.cells[a.cells["task"].isin(("hand_egg", "hand_pen")) & a.cells["method"].isin(FIG15_METHODS)]
    rows = []
    for r in cells.itertuples():
        axes = a.axes.get(r.protocol, {})
        levels = json.loads(r.cell)
        if r.cell == CLEAN:
            row_name = "in-domain"
        elif all(axes.get(k) is not None and axes[k].factor in GENERALIZATION_FACTORS for k in levels):
            row_name = "generalization"
        else:
            continue
        rows.append({"panel_row": row_name, "panel_col": {"hand_egg": "egg", "hand_pen": "pen"}[r.task],
                     "protocol": r.protocol, "task": r.task, "method": r.method, MODE: r.deterministic,
                     "cell": r.cell, "condition": r.condition, "episodes": r.episodes, "seeds": r.seeds,
                     "estimate": r.estimate, "low": r.low, "high": r.high, "interval": r.interval})
    data = pd.DataFrame(rows)
    if data.empty or "m3l" not in set(data["method"]) or not (data["panel_row"] == "generalization").any():
        skip("fig15", "needs hand_egg / hand_pen episodes of m3l (and m3l-vision, vision-mae) in a clean cell and in "
                      "camera-pose or colour cells (`m3l-eval camera-pose`, `m3l-eval pen-colour`)")
        return
    cols = [c for c in ("egg", "pen") if c in set(data["panel_col"])]
    fig = plots.plot_bar_panels(data, ["in-domain", "generalization"], cols,
                                title="Fig. 15: in-domain (top) and generalization (bottom)")
    writer.figure(fig, "fig15_egg_pen", data,
                  "Fig. 15: success in the training condition (top) and each held-out camera pose / pen colour "
                  "(bottom); whiskers = interval" + _missing_methods(data["method"], FIG15_METHODS), "paper")
    made("fig15")


def _constant_vision(writer, a, made, skip):
    if a is None:
        skip("constant_vision", "the store has no episodes")
        return
    selected = []
    for r in a.cells.itertuples():
        axes = a.axes.get(r.protocol, {})
        levels = json.loads(r.cell)
        is_cv = bool(levels) and all((axes[k].factor if k in axes else k) == "constant_vision" for k in levels)
        if is_cv or r.cell == CLEAN:
            selected.append(r.Index)
    cells = a.cells.loc[selected]
    has_cv = cells[cells["cell"] != CLEAN]
    if has_cv.empty or "m3l" not in set(has_cv["method"]):
        skip("constant_vision", "needs m3l episodes with a constant_vision cell (`m3l-eval constant-vision` or "
                                "`m3l-eval pen-colour`)")
        return
    keys = set(zip(has_cv["protocol"], has_cv["task"]))
    cells = cells[[(p, t) in keys for p, t in zip(cells["protocol"], cells["task"])]]
    data = cells.assign(panel_row="constant vision", panel_col=cells["task"] + " (" + cells["protocol"] + ")")
    cols = list(dict.fromkeys(data["panel_col"]))
    fig = plots.plot_bar_panels(data, ["constant vision"], cols, title="Constant-vision check: clean vs a constant image")
    in_keys = pd.Series([(p, t) in keys for p, t in zip(a.paired["protocol"], a.paired["task"])], index=a.paired.index,
                        dtype=bool)
    paired = a.paired[a.paired["cell"].isin(has_cv["cell"]) & in_keys]
    table = paired[["protocol", "task", "method", "condition", "clean_rate", "perturbed_rate", "drop", "drop_low",
                    "drop_high", "mcnemar_p", "mcnemar_p_holm"]]
    writer.figure(fig, "constant_vision_check", data, "Constant vision: success with the policy's image held constant "
                  "vs clean. Paired drops: " + "; ".join(
                      f"{r.task}/{r.method} {r.condition}: {fmt_rate(r.drop)} [{fmt_rate(r.drop_low)}, "
                      f"{fmt_rate(r.drop_high)}], Holm p {fmt_p(r.mcnemar_p_holm)}" for r in table.itertuples()), "paper")
    writer.csv("constant_vision_check_paired.csv", table)
    made("constant_vision")
