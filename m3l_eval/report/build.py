"""The report folder: README.md, index.html (figures embedded), CSV and LaTeX tables, PNG/PDF figures.

    out/
      README.md, index.html      the same content; index.html embeds every figure (base64 PNG)
      report.json                settings, inputs, the list of files and of skipped figures
      tables/*.csv               full-precision tables (cells, paired, methods, curves, curve_points)
      tables/*_<protocol>_<task>.tex   booktabs tables, significance marked after correction
      figures/<name>.png|.pdf|.csv     each figure and the numbers it draws

:func:`write_report` takes the store's frames (episodes, runs, policies), so the sweep commands,
``m3l-eval report`` and tests share it.
"""

from __future__ import annotations

import base64
import json
import re
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import pandas as pd

from m3l_eval.report import plots
from m3l_eval.report.analysis import BAND_MIN_SEEDS, CLEAN, MODE, Analysis, analyse, method_sort_key, sorted_methods
from m3l_eval.report.folders import StoreRef, claim_folder, prune_earlier_files, store_record
from m3l_eval.report.intervals import KINDS, NONE, interval_caption
from m3l_eval.report.learning import shown_path
from m3l_eval.report.render import (fmt_ci, fmt_num, fmt_p, fmt_prop, fmt_rate, html_page, html_table, latex_table,
                                    mark, markdown_table)

MAX_EXAMPLE_CELLS = 36
PNG_DPI = 200  # 1,400 px across at page width


@dataclass
class Figure:
    name: str
    caption: str
    section: str  # "protocol/task" or "learning" / "reconstructions"


@dataclass
class ReportResult:
    out: Path
    files: list[Path] = field(default_factory=list)
    figures: list[Figure] = field(default_factory=list)
    skipped: list[str] = field(default_factory=list)
    analysis: Analysis | None = None


def slug(*parts) -> str:
    text = "_".join(str(p) for p in parts if p not in (None, ""))
    return re.sub(r"[^A-Za-z0-9._-]+", "-", text).strip("-") or "figure"


class SelectionError(ValueError):
    """A report asked for protocols or tasks its store holds no episodes of."""


def select_episodes(episodes: pd.DataFrame, where: str, protocols=None, tasks=None) -> pd.DataFrame:
    """The episodes of these protocols (names) and tasks (names or Gymnasium ids), all when None;
    SelectionError, listing what the store (`where`) holds, for any it has no episodes of."""
    if episodes.empty:
        raise SelectionError(f"{where} holds no episodes; run a sweep into it first")
    if protocols:
        unknown = sorted(set(protocols) - set(episodes["protocol"]))
        if unknown:
            raise SelectionError(f"{where} has no episodes of protocol(s) {', '.join(unknown)}; it holds: "
                                 f"{', '.join(sorted(episodes['protocol'].unique()))}")
        episodes = episodes[episodes["protocol"].isin(protocols)]
    if tasks:
        from m3l_eval.envs import UnknownTaskError, get_task

        try:
            tasks = [get_task(t).name for t in tasks]
        except UnknownTaskError as err:
            raise SelectionError(str(err)) from None
        missing = sorted(set(tasks) - set(episodes["task"]))
        if missing:
            raise SelectionError(f"{where} has no episodes of task(s) {', '.join(missing)}"
                                 f"{' in the chosen protocol(s)' if protocols else ''}; it holds: "
                                 f"{', '.join(sorted(episodes['task'].unique()))}")
        episodes = episodes[episodes["task"].isin(tasks)]
    return episodes


def read_store_frames(store) -> tuple[pd.DataFrame, pd.DataFrame, pd.DataFrame]:
    """(episodes, runs, policies) of a :class:`m3l_eval.store.ResultsStore`."""
    policies = pd.read_sql_query("SELECT * FROM policies", store.db)
    return store.episodes(), store.runs(), policies


class _Writer:
    def __init__(self, out: Path, log: Callable[[str], None], figures: str = "figures"):
        self.out = out
        self.figures_dir = figures
        self.result = ReportResult(out)
        self.log = log
        (out / figures).mkdir(parents=True, exist_ok=True)

    def file(self, relative: str, text: str) -> Path:
        path = self.out / relative
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text, encoding="utf-8")
        self.result.files.append(path)
        return path

    def csv(self, relative: str, frame: pd.DataFrame) -> Path:
        path = self.out / relative
        path.parent.mkdir(parents=True, exist_ok=True)
        frame.to_csv(path, index=False)
        self.result.files.append(path)
        return path

    def figure(self, fig, name: str, data: pd.DataFrame, caption: str, section: str, kind: str | None = None) -> None:
        """Save ``fig`` as PNG and PDF with ``data`` as its CSV; the CSV always names the interval kind
        the figure draws (its ``interval_kind`` column, or ``kind`` for data without one)."""
        if "interval_kind" not in data:
            data = data.assign(interval_kind=kind or NONE)
        with plots.style():
            for ext in ("png", "pdf"):
                path = self.out / self.figures_dir / f"{name}.{ext}"
                # No creation date in the PDF: the same data redraws to the same bytes, so a committed
                # report changes only where its numbers do.
                fig.savefig(path, dpi=PNG_DPI if ext == "png" else None, bbox_inches="tight", pad_inches=0.03,
                            metadata={"CreationDate": None} if ext == "pdf" else None)
                self.result.files.append(path)
        plots.plt.close(fig)
        self.csv(f"{self.figures_dir}/{name}.csv", data)
        self.result.figures.append(Figure(name, caption, section))

    def relative_files(self) -> list[str]:
        return sorted(str(p.relative_to(self.out)) for p in self.result.files)

    def skip(self, message: str) -> None:
        self.result.skipped.append(message)
        self.log(f"skipped: {message}")


# ---- display tables ---------------------------------------------------------------------------------

def _label(method, deterministic) -> str:
    return plots.series_label(method, deterministic)


def left_out_note(a: Analysis, protocol: str, task: str, drawn: dict[str, set], what: str = "panel") -> str:
    """' Not drawn: ...' naming each method of (protocol, task) that a figure's panels leave out, and
    why; ``drawn`` maps each panel's axes ('vision', 'colour+camera') to the methods it draws."""
    present = set(a.cells.loc[(a.cells["protocol"] == protocol) & (a.cells["task"] == task), "method"])
    notes = []
    for panel, methods in drawn.items():
        for method in sorted_methods(present - set(methods)):
            reason = a.why_absent(protocol, task, method, [p for p in panel.split("+") if p])
            notes.append(f"{method} in the {panel} {what} ({reason})")
    return (" Not drawn: " + "; ".join(notes) + ".") if notes else ""


def cells_display(cells: pd.DataFrame, level: float) -> pd.DataFrame:
    pct = f"{level:.0%}"
    return pd.DataFrame({
        "method": [_label(m, d) for m, d in zip(cells["method"], cells[MODE])],
        "condition": cells["condition"],
        "n": cells["episodes"], "seeds": cells["seeds"],
        "success": [f"{fmt_rate(r)} ({k}/{n})" for r, k, n in zip(cells["rate"], cells["successes"], cells["episodes"])],
        f"Wilson {pct}": [fmt_ci(lo, hi) for lo, hi in zip(cells["wilson_low"], cells["wilson_high"])],
        f"Clopper-Pearson {pct}": [fmt_ci(lo, hi) for lo, hi in zip(cells["cp_low"], cells["cp_high"])],
        f"Jeffreys {pct}": [fmt_ci(lo, hi) for lo, hi in zip(cells["jeffreys_low"], cells["jeffreys_high"])],
        "seed mean ± sd": [f"{fmt_rate(m)} ± {fmt_rate(s)}" if k > 1 else "-"
                           for m, s, k in zip(cells["seed_mean"], cells["seed_std"], cells["seeds"])],
        # Cells whose seeds all have the same rate show the pooled Wilson interval (a t interval would have no width).
        f"seed mean {pct} (t over seeds)": [fmt_ci(lo, hi) + (" (Wilson)" if "Wilson" in how else "")
                                            for lo, hi, how in zip(cells["seed_low"], cells["seed_high"],
                                                                   cells["seed_interval"])],
    })


def paired_display(paired: pd.DataFrame, level: float) -> pd.DataFrame:
    return pd.DataFrame({
        "method": [_label(m, d) for m, d in zip(paired["method"], paired[MODE])],
        "condition": paired["condition"], "pairs": paired["pairs"],
        "clean": [fmt_rate(v) for v in paired["clean_rate"]],
        "perturbed": [fmt_rate(v) for v in paired["perturbed_rate"]],
        "broke / fixed": [f"{b} / {c}" for b, c in zip(paired["only_clean"], paired["only_perturbed"])],
        "drop": [f"{fmt_rate(d)}{mark(h, b)}" for d, h, b in
                 zip(paired["drop"], paired["sig_mcnemar_p_holm"], paired["sig_mcnemar_p_bh"])],
        f"drop {level:.0%} (Newcombe)": [fmt_ci(lo, hi) for lo, hi in zip(paired["drop_low"], paired["drop_high"])],
        "McNemar p": [fmt_p(p) for p in paired["mcnemar_p"]],
        "Holm p": [fmt_p(p) for p in paired["mcnemar_p_holm"]],
        "BH p": [fmt_p(p) for p in paired["mcnemar_p_bh"]],
    })


def methods_display(methods: pd.DataFrame, level: float) -> pd.DataFrame:
    return pd.DataFrame({
        "condition": methods["condition"],
        "A - B": [f"{a} - {b}" + ("" if d else " (stochastic)") for a, b, d in
                  zip(methods["method_a"], methods["method_b"], methods[MODE])],
        "A": [f"{fmt_rate(r)} ({n})" for r, n in zip(methods["rate_a"], methods["episodes_a"])],
        "B": [f"{fmt_rate(r)} ({n})" for r, n in zip(methods["rate_b"], methods["episodes_b"])],
        "diff": [f"{fmt_rate(d)}{mark(h, b)}" for d, h, b in
                 zip(methods["diff"], methods["sig_fisher_p_holm"], methods["sig_fisher_p_bh"])],
        f"diff {level:.0%} (Newcombe)": [fmt_ci(lo, hi) for lo, hi in zip(methods["diff_low"], methods["diff_high"])],
        "Fisher p": [fmt_p(p) for p in methods["fisher_p"]],
        "Fisher Holm p": [fmt_p(p) for p in methods["fisher_p_holm"]],
        "seeds A/B": [f"{a}/{b}" for a, b in zip(methods["seeds_a"], methods["seeds_b"])],
        "Welch p (seeds)": [f"{fmt_p(p)}{mark(h, b)}" for p, h, b in
                            zip(methods["welch_p"], methods["sig_welch_p_holm"], methods["sig_welch_p_bh"])],
        "Welch Holm p": [fmt_p(p) for p in methods["welch_p_holm"]],
        "Mann-Whitney p": [f"{fmt_p(p)}{mark(h, b)}" for p, h, b in
                           zip(methods["mannwhitney_p"], methods["sig_mannwhitney_p_holm"],
                               methods["sig_mannwhitney_p_bh"])],
    })


def curves_display(curves: pd.DataFrame) -> pd.DataFrame:
    return pd.DataFrame({
        "method": [_label(m, d) for m, d in zip(curves["method"], curves[MODE])],
        "axis": [f"{a}{' ' + s if s else ''}" for a, s in zip(curves["axis"], curves["side"])],
        "severity": curves["unit"],
        "interval": [KINDS.get(k, k) for k in curves["interval_kind"]],
        "clean": [f"{fmt_rate(r)} {fmt_ci(lo, hi)}" for r, lo, hi in
                  zip(curves["clean_rate"], curves["clean_low"], curves["clean_high"])],
        "rate per level": curves["rates"],
        "nAUC": [fmt_prop(v) for v in curves["normalized_auc"]],
        "nAUC / clean": [fmt_prop(v) for v in curves["auc_relative_to_clean"]],
        "breaks at": [_breaks_at(b, t, hi) for b, t, hi in
                      zip(curves["breaking_severity"], curves["break_threshold"], curves["clean_high"])],
        "worst": [f"{fmt_num(x)}: {fmt_rate(r)} {fmt_ci(lo, hi)}" for x, r, lo, hi in
                  zip(curves["worst_x"], curves["worst_rate"], curves["worst_low"], curves["worst_high"])],
    })


def _breaks_at(severity: float, threshold: float, clean_high: float) -> str:
    # A curve already confidently below the threshold when clean has no level at which it breaks;
    # "breaks at 0" would read as fragility to the mildest perturbation.
    if clean_high < threshold:
        return f"below at clean (<{threshold:g})"
    return ("-" if pd.isna(severity) else fmt_num(severity)) + f" (<{threshold:g})"


def _latex_frame(frame: pd.DataFrame) -> pd.DataFrame:
    """The display frame with percentages as proportions (LaTeX-friendly, same numbers)."""
    def convert(value):
        text = str(value)
        return re.sub(r"(-?\d+(?:\.\d+)?)%", lambda m: f"{float(m.group(1)) / 100:.3f}", text)
    return frame.apply(lambda col: col.map(convert))


# ---- the report -----------------------------------------------------------------------------------

def write_report(out, episodes: pd.DataFrame, runs: pd.DataFrame | None = None, policies: pd.DataFrame | None = None,
                 *, title: str = "m3l-eval report", source: str = "", level: float = 0.95, alpha: float = 0.05,
                 break_threshold: float = 0.5, noise_x: str = "sigma", examples: bool = True,
                 reconstructions: bool = True, curve_dirs=(".",),
                 band_min_seeds: int = BAND_MIN_SEEDS, store: StoreRef | None = None,
                 extra_csv: dict[str, pd.DataFrame] | None = None,
                 log: Callable[[str], None] = print) -> ReportResult:
    """Write the report folder for ``episodes`` (a store's episodes frame, possibly filtered), drawn
    from ``store`` (recorded in its report.json; see :mod:`m3l_eval.report.folders`); ``extra_csv``:
    more tables to write at the folder's top (a sweep's success.csv)."""
    if episodes.empty:
        raise ValueError("no episodes to report on")
    if noise_x not in ("sigma", "variance"):
        raise ValueError(f"noise_x must be 'sigma' or 'variance', got {noise_x!r}")
    out = Path(out)
    # Marked as a report's before anything is written, so a write killed half-way leaves a folder the
    # same command may write again (the complete marker replaces this one at the end).
    earlier = claim_folder(out, "report", store)
    writer = _Writer(out, log)
    a = analyse(episodes, runs, level=level, alpha=alpha, break_threshold=break_threshold,
                band_min_seeds=band_min_seeds)
    writer.result.analysis = a
    for name, frame in (("cells", a.cells), ("paired", a.paired), ("methods", a.methods), ("curves", a.curves),
                        ("curve_points", a.points)):
        writer.csv(f"tables/{name}.csv", frame)

    md: list[str] = [f"# {title}", ""]
    body: list[str] = [f"<h1>{_h(title)}</h1>"]
    generated = time.strftime("%Y-%m-%d %H:%M:%S")
    intro = (f"Generated {generated} from {source or 'a results store'}: {len(episodes)} episodes, "
             f"{episodes['policy_digest'].nunique()} policies, protocols {', '.join(sorted(episodes['protocol'].unique()))}."
             f" Intervals at {level:.0%}; tests at alpha = {alpha:g}.")
    md += [intro, ""]
    body.append(f"<p>{_h(intro)}</p>")
    for note in a.warnings:
        md.append(f"> **Note:** {note}")
        body.append(f"<p class='note'>{_h(note)}</p>")
    how = HOW_TO_READ.format(level=f"{level:.0%}", alpha=alpha, threshold=break_threshold,
                             seeds=max(2, band_min_seeds))
    for name, frame in (extra_csv or {}).items():
        writer.csv(name, frame)
    md += ["", how, ""]
    body.append("<details><summary>How to read this report</summary><pre>" + _h(how) + "</pre></details>")

    runs_by_protocol = {} if runs is None or runs.empty else {
        name: group.sort_values("run_id").iloc[-1] for name, group in runs.groupby("protocol")}
    for (protocol, task), cells in a.cells.groupby(["protocol", "task"], sort=True):
        section = f"{protocol}/{task}"
        sel = lambda frame: frame[(frame["protocol"] == protocol) & (frame["task"] == task)]  # noqa: E731
        paired, methods, curves, points = sel(a.paired), sel(a.methods), sel(a.curves), sel(a.points)
        heat, gen = sel(a.heatmap), sel(a.generalization)
        stem = slug(protocol, task)
        md += [f"## Protocol `{protocol}`, task `{task}`", ""]
        body.append(f"<h2>Protocol <code>{_h(protocol)}</code>, task <code>{_h(task)}</code></h2>")
        tables = [
            ("Success per cell", cells_display(cells, level), "cells"),
            ("Clean vs perturbed, paired on episode seeds (drop = clean - perturbed)", paired_display(paired, level),
             "paired"),
            ("Between methods (diff = A - B, pooled episodes; Welch / Mann-Whitney on per-seed rates)",
             methods_display(methods, level), "methods"),
            ("Robustness curves (beside the absolute rates)", curves_display(curves), "curves"),
        ]
        for caption, frame, kind in tables:
            if frame.empty and kind != "cells":
                continue
            md += [f"### {caption}", "", markdown_table(frame), ""]
            body += [f"<h3>{_h(caption)}</h3>", html_table(frame)]
            writer.file(f"tables/{kind}_{stem}.tex",
                        latex_table(_latex_frame(frame), f"{caption}. Protocol {protocol}, task {task}. "
                                    + LATEX_NOTE.format(alpha=alpha), f"tab:{kind}-{stem}"))
        figures_before = len(writer.result.figures)
        _section_figures(writer, a, section, stem, points, heat, gen, noise_x, level)
        if examples:
            _examples_figures(writer, runs_by_protocol.get(protocol), protocol, task, cells, section, stem)
        md += _figure_markdown(writer.result.figures[figures_before:])
        body += _figure_html(out, writer.result.figures[figures_before:])

    if policies is not None and not policies.empty:
        used = policies[policies["policy_digest"].isin(episodes["policy_digest"].unique())]
        start = len(writer.result.figures)
        _learning_figures(writer, used, curve_dirs)
        if reconstructions:
            _reconstruction_figures(writer, used, curve_dirs)
        if len(writer.result.figures) > start:
            md += ["## Training and representations", ""] + _figure_markdown(writer.result.figures[start:])
            body += ["<h2>Training and representations</h2>"] + _figure_html(out, writer.result.figures[start:])
    if writer.result.skipped:
        md += ["## Not drawn", ""] + [f"- {s}" for s in writer.result.skipped] + [""]
        body += ["<h2>Not drawn</h2><ul>"] + [f"<li>{_h(s)}</li>" for s in writer.result.skipped] + ["</ul>"]
    files = "Files: `tables/` (CSV, full precision; LaTeX), `figures/` (PNG, PDF, and the CSV each figure draws)."
    md += ["", files, ""]
    body.append(f"<p>{_h(files)}</p>")
    writer.file("README.md", "\n".join(md))
    writer.file("index.html", html_page(title, body))
    meta = {"title": title, "source": source, "store": store_record(store), "generated": generated, "level": level,
            "alpha": alpha, "break_threshold": break_threshold, "noise_x": noise_x, "band_min_seeds": band_min_seeds,
            "episodes": int(len(episodes)), "figures": [f.name for f in writer.result.figures],
            "skipped": writer.result.skipped, "warnings": a.warnings, "complete": True}
    writer.file("report.json", json.dumps(meta, indent=2))
    meta["files"] = writer.relative_files()
    (out / "report.json").write_text(json.dumps(meta, indent=2), encoding="utf-8")
    for name in prune_earlier_files(out, earlier, meta["files"]):
        log(f"removed {name} (an earlier drawing's; this one does not make it)")
    return writer.result


HOW_TO_READ = """How to read this report:
- success: all episodes of a cell pooled (every training seed), with Wilson, Clopper-Pearson and Jeffreys {level}
  intervals. Pooling treats episodes as independent and ignores between-seed variation.
- seed mean ± sd: over trained policies (seeds), each seed's own success rate weighing the same; its {level}
  interval is Student's t on the per-seed rates (mean ± t(S-1) · sd / sqrt(S), S seeds, clipped to [0, 1]), an
  interval about the training method that counts between-seed variation. With 2-3 seeds it is valid but very
  wide. When every seed has the same rate it would have zero width, so the pooled episodes' Wilson interval is
  shown instead, marked "(Wilson)" (the cells CSV's seed_interval column says which).
- Figures and curve summaries of one protocol and task use one interval kind for every method: the seed mean
  with its t interval when every method there has >= {seeds} seeds, otherwise, for all of them, the pooled
  rate with its Wilson interval, an interval about these trained policies that ignores between-seed variation.
  Each figure's legend and caption name the kind, how seeds and episodes enter it, and why; its CSV's
  interval_kind column says it too. Bars carry a dot per training seed.
- paired: clean and perturbed episodes of the same policy on the same episode seed. drop = clean - perturbed,
  Newcombe's paired interval; exact McNemar test (two-sided). Holm (family-wise) and Benjamini-Hochberg (false
  discovery) adjustments across the perturbed cells of one protocol, task and method. * = Holm-adjusted
  p <= {alpha:g}; † = only the BH-adjusted p <= {alpha:g}. No mark on raw p-values.
- between methods: Fisher's exact test and Newcombe's interval on pooled episodes; Welch's t and Mann-Whitney on
  per-seed rates (Welch needs 2 seeds per method); all tests two-sided. Adjusted across the cells of one protocol,
  task and method pair.
- robustness curves: x is the protocol's severity (noise: sigma in the units the policy sees, variance = sigma^2);
  nAUC = area under success vs |x - x_clean| over the range, divided by its width; breaks at = the mildest level
  whose upper interval bound is below {threshold:g} ("below at clean" when the clean rate already is), a one-sided
  bound per level, not adjusted across the curve's levels (a long curve "breaks" by chance more often than any
  one level does); worst = the lowest level with its interval. Axes with levels on both sides of clean (e.g.
  camera azimuth) get one curve per side."""

LATEX_NOTE = ("Significance after correction: * Holm-adjusted p <= {alpha:g}; \u2020 only Benjamini-Hochberg-adjusted "
              "p <= {alpha:g}.")


def _h(text) -> str:
    import html

    return html.escape(str(text))


def _figure_markdown(figures: list[Figure]) -> list[str]:
    out = []
    for f in figures:
        out += [f"![{f.name}](figures/{f.name}.png)", "", f"*{f.caption}* "
                f"([PDF](figures/{f.name}.pdf), [data](figures/{f.name}.csv))", ""]
    return out


def _figure_html(out: Path, figures: list[Figure]) -> list[str]:
    blocks = []
    for f in figures:
        data = base64.b64encode((out / "figures" / f"{f.name}.png").read_bytes()).decode("ascii")
        blocks.append(f"<figure><img alt='{_h(f.name)}' src='data:image/png;base64,{data}'>"
                      f"<figcaption>{_h(f.caption)} (<a href='figures/{_h(f.name)}.pdf'>PDF</a>, "
                      f"<a href='figures/{_h(f.name)}.csv'>data</a>)</figcaption></figure>")
    return blocks


def _section_figures(writer: _Writer, a: Analysis, section, stem, points, heat, gen, noise_x, level) -> None:
    protocol, task = section.split("/", 1)
    min_seeds = a.band_min_seeds
    if not points.empty:
        noise = points[points["variance"].notna()]
        use_variance = noise_x == "variance" and len(noise) == len(points)
        x = "variance" if use_variance else "x"
        fig = plots.plot_curves(points, x=x, level=level)
        what = "noise variance σ² on a square-root scale (each level as far out as its σ)" if use_variance else (
            "noise σ in the units the policy sees" if not noise.empty else "the protocol's level")
        drawn = {axis: set(rows["method"]) for axis, rows in points.groupby("axis", sort=False)}
        writer.figure(fig, f"curves_{stem}", points,
                      f"Success vs severity on {task} ({protocol}); x = {what}; one line per method, the clean "
                      f"cell at the left of each panel; {interval_caption(points, level, min_seeds, 'bands')}."
                      + left_out_note(a, protocol, task, drawn), section)
    if not heat.empty:
        fig = plots.plot_heatmap(heat)
        values = "seed means" if heat["interval_kind"].iloc[0] == "seed" else "pooled success rates"
        drawn = {axis: set(rows.loc[rows["column"] > 0, "method"]) for axis, rows in heat.groupby("axis", sort=False)}
        writer.figure(fig, f"heatmap_{stem}", heat,
                      f"Success per level on {task} ({protocol}): one panel per axis, rows the methods, columns "
                      f"clean then the axis's levels in the protocol's order under their own tick labels; colour "
                      f"and number = the cell's {values} (its interval in the data and in the cells table)."
                      + left_out_note(a, protocol, task, drawn), section)
    if not gen.empty:
        fig = plots.plot_generalization(gen, level=level)
        drawn: dict[str, set] = {}
        for r in gen[gen["cell"] != CLEAN].itertuples():
            for axis in json.loads(r.cell):
                drawn.setdefault(axis, set()).add(r.method)
        writer.figure(fig, f"generalization_{stem}", gen,
                      f"Generalization: success per condition and method on {task} ({protocol}); "
                      f"{interval_caption(gen, level, min_seeds, 'whiskers')}."
                      + left_out_note(a, protocol, task, drawn, "bars"), section)


def _examples_figures(writer: _Writer, run, protocol, task, cells, section, stem) -> None:
    """What the policy sees in each cell: grids of at most ~6 rows (one row per observation a group of
    conditions perturbs), several figures when the protocol has more."""
    if run is None:
        writer.skip(f"example observations for {section}: the store has no run record with the protocol text")
        return
    keys = [CLEAN] + [c for c in dict.fromkeys(cells["cell"]) if c != CLEAN]
    if len(keys) > MAX_EXAMPLE_CELLS:
        writer.skip(f"example observations for {section}: {len(keys) - MAX_EXAMPLE_CELLS} of {len(keys)} cells left "
                    f"out of the figures")
        keys = keys[:MAX_EXAMPLE_CELLS]
    try:
        from m3l_eval.report.examples import observation_examples

        ex = observation_examples(run["protocol_text"], protocol, task, keys)
    except Exception as err:  # rendering needs the task and a GL context; the tables do not
        writer.skip(f"example observations for {section}: {type(err).__name__}: {err}")
        return
    write_example_figures(
        writer, ex, f"examples_{stem}", section,
        lambda part: f"Observations of {task} under the conditions of {protocol}{part}: first episode seed, after a "
                     "few expert steps; each row is one observation (the image, or a touch sensor as shear arrows "
                     "coloured by normal pressure, in policy units) under one axis's levels, the clean observation first")


def write_example_figures(writer, examples: list[dict], name: str, section: str, caption) -> None:
    """Example observations as figures of at most plots.MAX_EXAMPLE_ROWS rows, each with the table of the
    cells it shows; `caption(part)` gets " (part i of n)" when there is more than one figure, else ""."""
    parts = plots.split_example_rows(plots.example_rows(examples))
    for i, rows in enumerate(parts, start=1):
        shown = list(dict.fromkeys(e["cell"] for r in rows for e in r["panels"]))
        several = len(parts) > 1
        writer.figure(plots.plot_observation_examples(rows), name + (f"_{i}" if several else ""),
                      plots.observation_example_table([e for e in examples if e["cell"] in shown]),
                      caption(f" (part {i} of {len(parts)})" if several else ""), section)


def _learning_figures(writer: _Writer, policies: pd.DataFrame, curve_dirs) -> None:
    from m3l_eval.report.learning import learning_curves

    curves, missing = learning_curves(policies, curve_dirs)
    for note in missing:
        writer.skip(f"learning curve: {note}")
    for task, rows in curves.groupby("task", sort=True):
        fig = plots.plot_learning_curves(rows)
        kind = plots.learning_band_kind(rows)
        writer.figure(fig, f"learning_curves_{slug(task)}", rows,
                      f"Learning curves on {task} from the checkpoints' curve CSVs; " + learning_band_text(kind)
                      + "; runs of one method with different hyper-parameters (named in the legend) are separate "
                        "groups", "learning", kind=kind)


def learning_band_text(kind: str) -> str:
    if kind == NONE:
        return ("no bands: methods with several seeds show each seed as a thin line, so no method gets a "
                "per-run interval the others lack, and their mean thick (each seed read between its own "
                "evaluations by linear interpolation where the seeds' schedules differ)")
    return "band = 95 % Wilson interval on each evaluation's episodes (every group is one training seed)"


def _reconstruction_figures(writer: _Writer, policies: pd.DataFrame, curve_dirs) -> None:
    from m3l_eval.report.reconstructions import MAE_METHODS

    mae = policies[policies["method"].isin(MAE_METHODS) & policies["source"].str.endswith(".safetensors")]
    for (task, method), rows in mae.groupby(["task", "method"], sort=True):
        row = rows.sort_values("training_seed").iloc[0]
        path = _find_file(row["source"], curve_dirs)
        if path is None:
            writer.skip(f"MAE reconstructions for {task}/{method}: checkpoint {row['source']} not found")
            continue
        try:
            from m3l_eval.report.reconstructions import mae_reconstruction_panels

            panels, _ = mae_reconstruction_panels(path)
        except Exception as err:
            writer.skip(f"MAE reconstructions for {task}/{method}: {type(err).__name__}: {err}")
            continue
        name = f"reconstruction_{slug(task, method)}_s{int(row['training_seed'])}"
        fig = plots.plot_reconstructions(panels)
        data = pd.DataFrame([{"modality": p["modality"], "examples": len(p["original"]),
                              "visible_token_fraction": p["visible_fraction"], "checkpoint": shown_path(path)} for p in panels])
        writer.figure(fig, name, data,
                      f"MAE reconstructions ({method}, {task}, seed {int(row['training_seed'])}): original, masked "
                      f"(masked tokens greyed/zeroed; the MAE masks conv features, not pixels), reconstruction; the "
                      f"last stacked frame", "reconstructions")


def _find_file(source: str, base_dirs) -> Path | None:
    path = Path(source)
    if path.is_absolute():
        return path if path.is_file() else None
    for base in base_dirs:
        if (Path(base) / path).is_file():
            return Path(base) / path
    return None


def sort_policies(policies: pd.DataFrame) -> pd.DataFrame:
    return policies.assign(_m=policies["method"].map(method_sort_key)).sort_values(["task", "_m"]).drop(columns="_m")
