"""Analysis tables over the episodes of a results store: pure pandas plus :mod:`m3l_eval.stats`.

Every function takes the episodes DataFrame of :meth:`ResultsStore.episodes` (one row per episode)
and returns a DataFrame, one row per cell, comparison or curve. No statistic is computed here that
:mod:`m3l_eval.stats` provides; this module only groups episodes and calls it.

Units and conventions (the report's README repeats them):

* A *cell* is one condition of a protocol for one (task, method): the clean cell (``cell == '{}'``)
  or a perturbed one. Episodes run deterministically and stochastically are never pooled
  (``deterministic`` is part of every grouping key).
* A *seed* is one trained policy (one ``policy_digest``); its training seed is in the store. The
  per-seed success rate is the fraction of that policy's episodes in the cell that succeeded.
* ``rate`` pools every episode of the cell (all seeds) with Wilson, Clopper-Pearson and Jeffreys
  intervals; the seed-level estimate is the mean of per-seed rates with a Student-t interval on
  those rates (the pooled episodes' Wilson interval when every seed has the same rate), defined
  only with two or more seeds.
* The *estimate* a curve or a figure plots is the seed mean with its seed-level interval, or the
  pooled rate with its Wilson interval (about these policies, not the training method): one kind
  for every method of a figure (:mod:`m3l_eval.report.intervals`); ``interval_kind`` names it and
  ``interval`` the exact form of each cell's. Within a report, every table and figure of one
  (protocol, task) uses the same kind.
* Paired clean-vs-perturbed comparisons match episodes on (policy, episode seed); the family for
  Holm / Benjamini-Hochberg is all perturbed cells of one (protocol, task, method, mode).
* Between-method comparisons: the family is all cells of one (protocol, task, mode, method pair).
"""

from __future__ import annotations

import itertools
import json
import sys
from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from m3l_eval.perturb import Factor, FactorError, cell_applies, factor_meaning, level_text
from m3l_eval.report.intervals import KINDS, POOLED, SEED, one_kind
from m3l_eval.stats import (
    benjamini_hochberg_adjust,
    breaking_severity,
    clopper_pearson_interval,
    fisher_exact_test,
    holm_adjust,
    jeffreys_interval,
    mann_whitney_u_test,
    mcnemar_exact_test,
    newcombe_difference_interval,
    newcombe_paired_difference_interval,
    normalized_auc,
    normalized_auc_relative_to_clean,
    paired_counts,
    seed_mean_interval,
    seed_mean_std,
    welch_t_test,
    wilson_interval,
    worst_cell,
)

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

CLEAN = "{}"
MODE = "deterministic"
# Figures draw the seed-level interval when every series in them has at least this many seeds, else
# the pooled Wilson interval for all (m3l_eval.report.intervals). The seed-mean t interval does not
# under-cover with few seeds (simulated 95 % coverage 0.945-1.0 with 3 seeds at rates 0.6-0.95, 10-50
# episodes a seed; m3l_eval.stats.seeds); with 2 its t_1 quantile (12.7) makes it span most of [0, 1]
# (mean width 0.7-0.9 at rate 0.6), which is what two training runs can say about a method: two seeds
# that score 34/50 and 0/50 are not the 0.34 [0.25, 0.44] their pooled episodes give.
BAND_MIN_SEEDS = 2
CELL_KEYS = ["protocol", "task", "method", MODE, "cell"]
METHOD_ORDER = ["m3l", "m3l-vision", "vision-mae", "touch-mae", "e2e", "qi2023", "privileged", "expert", "random"]


def method_sort_key(method: str):
    return (METHOD_ORDER.index(method), "") if method in METHOD_ORDER else (len(METHOD_ORDER), method)


def sorted_methods(methods) -> list[str]:
    return sorted(set(methods), key=method_sort_key)


def series_label(method: str, deterministic) -> str:
    """A method as figures, tables and the console name it (sampled-action episodes are marked)."""
    return method if bool(deterministic) else f"{method} (stochastic)"


# ---- levels and conditions -----------------------------------------------------------------------

def condition_label(cell: str) -> str:
    """'clean' or 'axis=level' (several axes joined by '; ')."""
    levels = json.loads(cell)
    if not levels:
        return "clean"
    return "; ".join(f"{axis}={level_text(value)}" for axis, value in levels.items())


# ---- axes, from the protocol text the store keeps with each run --------------------------------------

@dataclass(frozen=True)
class AxisInfo:
    """What the report knows of one protocol axis (from the protocol text stored with its runs); what
    its levels mean (severity, unit, ticks) is its factor's (`m3l_eval.perturb.factor_meaning`)."""

    name: str
    factor: str
    params: dict = field(default_factory=dict)
    levels: tuple = ()  # canonical levels in the protocol's order
    meaning: Factor = field(default=None, compare=False, repr=False)

    def __post_init__(self):
        if self.meaning is None:
            object.__setattr__(self, "meaning", factor_meaning(self.factor, self.params))

    @property
    def default(self):
        """The clean level."""
        return self.meaning.default_level

    @property
    def numeric(self) -> bool:
        """Whether the levels map to a numeric severity (a robustness curve)."""
        return self.meaning.numeric_axis(self.levels)

    @property
    def unit(self) -> str:
        """What the severity x is, for axis labels."""
        return self.meaning.unit

    def tick(self, level) -> str:
        """A level as a short tick label: 0.05, heldout; a 'both' noise table as vision/tactile sigma."""
        return self.meaning.tick(level)

    @property
    def title(self) -> str:
        """What the ticks of :meth:`tick` are, for a panel or axis title."""
        return self.meaning.axis_title(self.name)

    def severity(self, level) -> float | None:
        """Numeric severity of a level (noise: sigma, vision sigma for 'both'), else None."""
        return self.meaning.severity(level)


def parse_protocol_text(text: str) -> dict:
    try:
        return tomllib.loads(text)
    except (tomllib.TOMLDecodeError, TypeError):
        try:
            return json.loads(text)
        except (TypeError, ValueError):
            return {}


def axes_from_protocol_text(text: str) -> dict[str, AxisInfo]:
    raw = parse_protocol_text(text)
    axes = {}
    for name, spec in (raw.get("axes") or {}).items():
        if not isinstance(spec, dict) or "factor" not in spec:
            continue
        params = {k: v for k, v in spec.items() if k not in ("factor", "levels")}
        axes[name] = AxisInfo(name, str(spec["factor"]), params, tuple(spec.get("levels") or ()))
    return axes


def protocol_axes(runs: pd.DataFrame | None) -> dict[str, dict[str, AxisInfo]]:
    """protocol name -> axis name -> AxisInfo, from the latest run of each protocol."""
    out: dict[str, dict[str, AxisInfo]] = {}
    if runs is None or runs.empty:
        return out
    for name, group in runs.sort_values("run_id").groupby("protocol"):
        out[name] = axes_from_protocol_text(group.iloc[-1]["protocol_text"])
    return out


def protocol_warnings(episodes: pd.DataFrame, runs: pd.DataFrame | None) -> list[str]:
    """Things a reader must know: protocols whose text changed under one name, ambiguous seeds."""
    notes = []
    if runs is not None and not runs.empty and "run_id" in episodes:
        used = runs[runs["run_id"].isin(episodes["run_id"].unique())]
        for name, group in used.groupby("protocol"):
            if group["protocol_digest"].nunique() > 1:
                notes.append(f"protocol {name!r}: episodes come from {group['protocol_digest'].nunique()} different "
                             f"versions of its file (digests differ); cells may mix conditions")
    dup = episodes.groupby(["task", "method", "training_seed"])["policy_digest"].nunique()
    for (task, method, seed), count in dup[dup > 1].items():
        notes.append(f"{task}/{method}: training seed {seed} has {count} different checkpoints; each counts as a "
                     f"separate seed")
    return notes


def drop_inapplicable(episodes: pd.DataFrame, axes: dict[str, dict[str, AxisInfo]]) -> tuple[pd.DataFrame, list[str]]:
    """The episodes without those of cells that could not change what their policy reads (vision
    noise on a touch-only policy, a colour for a policy without images), and one note per dropped
    (protocol, task, method, axes). Sweeps no longer run such cells; older stores hold them, and
    they are the clean episodes under a perturbed label, which would draw a perfectly robust curve.
    Cells whose axes the protocol text does not explain are kept."""
    if episodes.empty or "realized" not in episodes:
        return episodes, []
    # What a policy reads is the policy's, so one stored row per (protocol, cell, policy) tells it.
    verdicts: dict[tuple, bool] = {}
    drop: list[pd.Index] = []
    dropped: dict[tuple, int] = {}
    for (protocol, cell, _), group in episodes.groupby(["protocol", "cell", "policy_digest"], sort=False):
        info = axes.get(protocol, {})
        levels = json.loads(cell)
        if not levels or any(a not in info for a in levels):
            continue
        first = group.iloc[0]
        observes = tuple(json.loads(first["realized"]).get("policy_observes") or ())
        key = (protocol, cell, observes)
        if key not in verdicts:
            try:
                verdicts[key] = cell_applies([(info[a].factor, info[a].params, lv) for a, lv in levels.items()],
                                             observes)
            except FactorError:  # a factor this version does not know: keep what cannot be judged
                verdicts[key] = True
        if not verdicts[key]:
            drop.append(group.index)
            label = (protocol, first["task"], first["method"], "+".join(levels), ", ".join(observes))
            dropped[label] = dropped.get(label, 0) + len(group)
    notes = [f"{protocol}/{task}/{method}: {n} episodes of axes {names} left out: they perturb only what this "
             f"policy does not read (it reads {observes}), so they are its clean episodes under a perturbed label"
             for (protocol, task, method, names, observes), n in sorted(dropped.items())]
    return (episodes.drop(index=drop[0].append(drop[1:])) if drop else episodes), notes


# ---- per cell ---------------------------------------------------------------------------------------

def checkpoints(episodes: pd.DataFrame) -> list[tuple[int | None, str, pd.DataFrame]]:
    """(training seed, policy digest, episodes) per checkpoint, in training-seed order (then digest):
    the order every per-seed list is printed in, so a reader can tell which seed had which value."""
    parts = []
    for digest, g in episodes.groupby("policy_digest", sort=True):
        seed = g["training_seed"].iloc[0] if "training_seed" in g else None
        seed = None if seed is None or pd.isna(seed) else int(seed)  # a built-in policy (the expert) has none
        parts.append(((seed is None, seed or 0, digest), seed, digest, g))
    return [(seed, digest, g) for _, seed, digest, g in sorted(parts, key=lambda part: part[0])]


def cell_table(episodes: pd.DataFrame, level: float = 0.95, band_min_seeds: int = BAND_MIN_SEEDS,
               by_policy: bool = False) -> pd.DataFrame:
    """One row per (protocol, task, method, mode, cell), or per (..., cell, policy_digest) with
    ``by_policy`` (the CI gate and a model card judge one checkpoint, not a method).

    Columns: pooled ``successes``/``episodes``/``rate`` with ``wilson_*``, ``cp_*`` (Clopper-Pearson),
    ``jeffreys_*`` bounds; ``seeds``, ``seed_mean``, ``seed_std``, ``seed_sem`` over per-seed rates and
    ``seed_low``/``seed_high`` with ``seed_interval`` naming them (:func:`m3l_eval.stats.seed_mean_interval`:
    Student t on the per-seed rates, or the pooled Wilson interval when every seed has the same rate;
    NaN and '' with one seed), ``seed_rates`` (JSON list, one rate per checkpoint); ``estimate``/
    ``low``/``high``/``interval``/``interval_kind``: this cell's own choice, the seed mean with its
    interval when it has at least ``band_min_seeds`` seeds, else the pooled rate with its Wilson
    interval. :func:`analyse` and the figures then give every cell they show together one kind
    (:mod:`m3l_eval.report.intervals`).

    This is the one per-cell summary: the console table of a sweep, the report, the paper figures
    and the model cards all read it. Seeds are checkpoints (``policy_digest``), and episodes of the
    mean action and of sampled actions are never pooled.
    """
    keys = CELL_KEYS + ["policy_digest"] * by_policy
    rows = []
    for key, group in episodes.groupby(keys, sort=False):
        k, n = int(group["success"].sum()), len(group)
        wil = wilson_interval(k, n, level)
        cp = clopper_pearson_interval(k, n, level)
        jef = jeffreys_interval(k, n, level)
        parts = checkpoints(group)
        per_seed = [g["success"].to_numpy(dtype=bool) for _, _, g in parts]
        summary = seed_mean_std(per_seed)
        if summary.n_seeds >= 2:
            seed_iv = seed_mean_interval(per_seed, level)
            seed_low, seed_high, seed_interval = seed_iv.low, seed_iv.high, seed_iv.method
        else:
            seed_low = seed_high = float("nan")
            seed_interval = ""
        if summary.n_seeds >= max(2, band_min_seeds):
            estimate, low, high, interval, kind = summary.mean, seed_low, seed_high, seed_interval, SEED
        else:
            estimate, low, high, interval, kind = k / n, wil.low, wil.high, KINDS[POOLED], POOLED
        first = group.iloc[0]
        rows.append({
            **dict(zip(keys, key)), "factor": first["factor"], "level": first["level"],
            "condition": condition_label(key[len(CELL_KEYS) - 1]),
            "episodes": n, "successes": k, "rate": k / n,
            "wilson_low": wil.low, "wilson_high": wil.high, "cp_low": cp.low, "cp_high": cp.high,
            "jeffreys_low": jef.low, "jeffreys_high": jef.high,
            "seeds": summary.n_seeds, "training_seeds": ",".join("-" if seed is None else str(seed) for seed, _, _ in parts),
            "seed_mean": summary.mean, "seed_std": summary.std, "seed_sem": summary.sem,
            "seed_low": seed_low, "seed_high": seed_high, "seed_interval": seed_interval,
            "seed_rates": json.dumps([round(float(s.mean()), 9) for s in per_seed]),
            "estimate": estimate, "low": low, "high": high, "interval": interval, "interval_kind": kind,
            "mean_return": float(group["episode_return"].mean()), "mean_length": float(group["length"].mean()),
        })
    columns = [*keys, "factor", "level", "condition", "episodes", "successes", "rate", "wilson_low", "wilson_high",
               "cp_low", "cp_high", "jeffreys_low", "jeffreys_high", "seeds", "training_seeds", "seed_mean",
               "seed_std", "seed_sem", "seed_low", "seed_high", "seed_interval", "seed_rates", "estimate", "low",
               "high", "interval", "interval_kind", "mean_return", "mean_length"]
    table = pd.DataFrame(rows, columns=columns)
    return _sort_cells(table)


def _sort_cells(table: pd.DataFrame) -> pd.DataFrame:
    if table.empty:
        return table.reset_index(drop=True)
    order = table.assign(_m=table["method"].map(method_sort_key), _c=table["cell"] != CLEAN)
    order = order.sort_values(["protocol", "task", "_m", MODE, "_c"], kind="stable")  # cells in sweep order
    return order.drop(columns=["_m", "_c"]).reset_index(drop=True)


# ---- paired: clean vs perturbed on the same episode seeds --------------------------------------------

def _adjust(frame: pd.DataFrame, column: str, family: list[str], alpha: float) -> pd.DataFrame:
    """Add <column>_holm / _bh and sig flags, adjusting within each family; NaN p-values stay NaN."""
    holm = pd.Series(np.nan, index=frame.index)
    bh = pd.Series(np.nan, index=frame.index)
    for _, group in frame.groupby(family, sort=False):
        p = group[column]
        ok = p.notna()
        if ok.any():
            holm.loc[p[ok].index] = holm_adjust(p[ok].to_numpy())
            bh.loc[p[ok].index] = benjamini_hochberg_adjust(p[ok].to_numpy())
    frame[f"{column}_holm"] = holm
    frame[f"{column}_bh"] = bh
    frame[f"{column}_family_size"] = frame.groupby(family, sort=False)[column].transform(lambda s: int(s.notna().sum()))
    frame[f"sig_{column}_holm"] = holm <= alpha
    frame[f"sig_{column}_bh"] = bh <= alpha
    return frame


PAIRED_COLUMNS = ["protocol", "task", "method", MODE, "cell", "factor", "level", "condition", "pairs", "both",
                  "only_clean", "only_perturbed", "neither", "clean_rate", "perturbed_rate", "drop", "drop_low",
                  "drop_high", "mcnemar_p"]


def paired_table(episodes: pd.DataFrame, level: float = 0.95, alpha: float = 0.05) -> pd.DataFrame:
    """Clean vs each perturbed cell on the same (policy, episode seed) pairs.

    ``drop`` = clean rate - perturbed rate over the pairs, with Newcombe's paired interval
    (method 10); ``mcnemar_p`` the two-sided exact McNemar p-value; ``mcnemar_p_holm`` and
    ``mcnemar_p_bh`` adjusted over the perturbed cells of the same (protocol, task, method, mode).
    """
    rows = []
    for key, group in episodes.groupby(["protocol", "task", "method", MODE], sort=False):
        clean = group[group["cell"] == CLEAN].set_index(["policy_digest", "episode_seed"])["success"]
        if clean.empty:
            continue
        for cell, perturbed in group[group["cell"] != CLEAN].groupby("cell", sort=False):
            pert = perturbed.set_index(["policy_digest", "episode_seed"])["success"]
            joined = pd.concat([clean.rename("a"), pert.rename("b")], axis=1, join="inner")
            if joined.empty:
                continue
            counts = paired_counts(joined["a"].to_numpy(bool), joined["b"].to_numpy(bool))
            diff = newcombe_paired_difference_interval(counts.both, counts.only_a, counts.only_b, counts.neither,
                                                       level)
            test = mcnemar_exact_test(counts.only_a, counts.only_b)
            first = perturbed.iloc[0]
            rows.append({
                **dict(zip(["protocol", "task", "method", MODE], key)), "cell": cell, "factor": first["factor"],
                "level": first["level"], "condition": condition_label(cell), "pairs": counts.n,
                "both": counts.both, "only_clean": counts.only_a, "only_perturbed": counts.only_b,
                "neither": counts.neither, "clean_rate": counts.rate_a, "perturbed_rate": counts.rate_b,
                "drop": diff.estimate, "drop_low": diff.low, "drop_high": diff.high, "mcnemar_p": test.pvalue,
            })
    table = pd.DataFrame(rows, columns=PAIRED_COLUMNS)
    table = _adjust(table, "mcnemar_p", ["protocol", "task", "method", MODE], alpha)
    return _sort_cells(table) if not table.empty else table


# ---- between methods ----------------------------------------------------------------------------------

METHOD_COLUMNS = ["protocol", "task", MODE, "cell", "factor", "level", "condition", "method_a", "method_b",
                  "episodes_a", "successes_a", "rate_a", "episodes_b", "successes_b", "rate_b", "diff", "diff_low",
                  "diff_high", "fisher_p", "seeds_a", "seeds_b", "seed_mean_a", "seed_mean_b", "welch_t",
                  "welch_df", "welch_p", "mannwhitney_u", "mannwhitney_p"]


def method_table(episodes: pd.DataFrame, level: float = 0.95, alpha: float = 0.05) -> pd.DataFrame:
    """Every pair of methods in every cell: pooled (Fisher, Newcombe) and over seeds (Welch, Mann-Whitney).

    ``diff`` = pooled rate of ``method_a`` - that of ``method_b`` with Newcombe's interval for
    independent proportions; ``fisher_p`` two-sided. ``welch_p`` and ``mannwhitney_p`` compare the
    per-seed rates (NaN when a method has fewer than 2 seeds for Welch, or when Welch is undefined).
    Each p-value gets Holm and BH adjustments over the cells of one (protocol, task, mode, pair).
    """
    rows = []
    for key, group in episodes.groupby(["protocol", "task", MODE, "cell"], sort=False):
        methods = sorted_methods(group["method"].unique())
        by_method = {m: group[group["method"] == m] for m in methods}
        for a, b in itertools.combinations(methods, 2):
            ga, gb = by_method[a], by_method[b]
            ka, na, kb, nb = int(ga["success"].sum()), len(ga), int(gb["success"].sum()), len(gb)
            diff = newcombe_difference_interval(ka, na, kb, nb, level)
            fisher = fisher_exact_test(ka, na, kb, nb)
            ra = ga.groupby("policy_digest")["success"].mean().to_numpy(float)
            rb = gb.groupby("policy_digest")["success"].mean().to_numpy(float)
            if ra.size >= 2 and rb.size >= 2:
                welch = welch_t_test(ra, rb)
                welch_t, welch_df, welch_p = welch.statistic, welch.df, welch.pvalue
            else:
                welch_t = welch_df = welch_p = float("nan")
            mwu = mann_whitney_u_test(ra, rb)
            first = ga.iloc[0]
            rows.append({
                **dict(zip(["protocol", "task", MODE, "cell"], key)), "factor": first["factor"], "level": first["level"],
                "condition": condition_label(key[-1]), "method_a": a, "method_b": b,
                "episodes_a": na, "successes_a": ka, "rate_a": ka / na, "episodes_b": nb, "successes_b": kb,
                "rate_b": kb / nb, "diff": diff.estimate, "diff_low": diff.low, "diff_high": diff.high,
                "fisher_p": fisher.pvalue, "seeds_a": ra.size, "seeds_b": rb.size, "seed_mean_a": float(ra.mean()),
                "seed_mean_b": float(rb.mean()), "welch_t": welch_t, "welch_df": welch_df, "welch_p": welch_p,
                "mannwhitney_u": mwu.statistic, "mannwhitney_p": mwu.pvalue,
            })
    table = pd.DataFrame(rows, columns=METHOD_COLUMNS)
    family = ["protocol", "task", MODE, "method_a", "method_b"]
    for column in ("fisher_p", "welch_p", "mannwhitney_p"):
        table = _adjust(table, column, family, alpha)
    if not table.empty:
        table = table.assign(_c=table["cell"] != CLEAN).sort_values(["protocol", "task", "_c"], kind="stable")
        table = table.drop(columns="_c").reset_index(drop=True)
    return table


# ---- robustness curves --------------------------------------------------------------------------------

CURVE_POINT_COLUMNS = ["protocol", "task", "method", MODE, "axis", "side", "unit", "x", "distance", "variance",
                       "tick", "variance_tick", "cell", "is_clean", "episodes", "seeds", "rate", "estimate", "low", "high", "interval",
                       "interval_kind", "wilson_low", "wilson_high", "seed_mean", "seed_low", "seed_high",
                       "seed_interval"]


def curve_points(cells: pd.DataFrame, axes: dict[str, dict[str, AxisInfo]]) -> pd.DataFrame:
    """The points of every robustness curve: per (protocol, task, method, mode, numeric axis), the
    clean cell at the axis's default severity and each single-axis cell of that axis.

    ``x`` is the severity (noise: sigma in the policy's units; ``variance`` = sigma^2 beside it),
    ``side`` splits axes with levels on both sides of the clean one ('-' and '+', each starting at
    clean), ``distance`` = |x - x_clean|. ``estimate``/``low``/``high`` come from :func:`cell_table`.
    """
    rows = []
    for (protocol, task, method, mode), group in cells.groupby(["protocol", "task", "method", MODE], sort=False):
        clean = group[group["cell"] == CLEAN]
        for axis_name, info in axes.get(protocol, {}).items():
            if not info.numeric:
                continue
            single = group[group["factor"] == axis_name]
            if single.empty:
                continue
            x_clean = info.severity(info.default)
            points = []
            for row in single.itertuples():
                level = json.loads(row.level)
                points.append((info.severity(level), level, row))
            if any(x is None for x, _, _ in points) or x_clean is None:
                continue
            if not clean.empty:
                points.append((x_clean, info.default, clean.iloc[0]))
            xs = [x for x, _, _ in points]
            if len(set(xs)) != len(xs):  # e.g. a 'both' table whose vision sigma repeats: no numeric axis
                continue
            below = [p for p in points if p[0] < x_clean]
            above = [p for p in points if p[0] > x_clean]
            sides = [("+", above), ("-", below)] if below and above else [("", below or above)]
            clean_point = [p for p in points if p[0] == x_clean]
            for side, members in sides:
                for x, level, row in sorted(clean_point + members, key=lambda p: abs(p[0] - x_clean)):
                    rows.append(_curve_row(protocol, task, method, mode, info, side, x, x_clean, level, row))
    return pd.DataFrame(rows, columns=CURVE_POINT_COLUMNS)


def _curve_row(protocol, task, method, mode, info: AxisInfo, side, x, x_clean, level, row) -> dict:
    get = (lambda k: getattr(row, k)) if not isinstance(row, pd.Series) else (lambda k: row[k])
    variance = info.meaning.variance(level)
    variance = float("nan") if variance is None else variance
    tick, variance_tick = info.meaning.curve_ticks(level, x)
    return {"protocol": protocol, "task": task, "method": method, MODE: mode, "axis": info.name, "side": side,
            "unit": info.unit, "x": x, "distance": abs(x - x_clean), "variance": variance, "tick": tick,
            "variance_tick": variance_tick, "cell": get("cell"), "is_clean": get("cell") == CLEAN, "episodes": get("episodes"),
            "seeds": get("seeds"), "rate": get("rate"), "estimate": get("estimate"), "low": get("low"),
            "high": get("high"), "interval": get("interval"), "interval_kind": get("interval_kind"),
            # Both kinds' numbers, so a figure drawing some of these curves can give them one kind of its own.
            **{k: get(k) for k in ("wilson_low", "wilson_high", "seed_mean", "seed_low", "seed_high", "seed_interval")}}


CURVE_SUMMARY_COLUMNS = ["protocol", "task", "method", MODE, "axis", "side", "unit", "levels", "clean_rate",
                         "clean_low", "clean_high", "rates", "normalized_auc", "auc_relative_to_clean",
                         "break_threshold", "breaking_severity", "breaking_variance", "worst_x", "worst_rate",
                         "worst_low", "worst_high", "interval", "interval_kind"]


def curve_summary_table(points: pd.DataFrame, break_threshold: float = 0.5) -> pd.DataFrame:
    """Per curve: normalised AUC over |x - x_clean|, the breaking severity (first level whose upper
    interval bound is below ``break_threshold``; a per-level one-sided bound at (1 + level) / 2, not
    adjusted across the curve's levels, see :func:`m3l_eval.stats.breaking_severity`) and the worst
    cell, beside the clean and per-level rates. ``interval`` names every kind of interval on the
    curve. Curves without their clean point are skipped (the summaries start at clean)."""
    rows = []
    keys = ["protocol", "task", "method", MODE, "axis", "side"]
    for key, curve in points.groupby(keys, sort=False):
        curve = curve.sort_values("distance")
        if not curve["is_clean"].iloc[0] or len(curve) < 2:
            continue
        d = curve["distance"].to_numpy(float)
        est = curve["estimate"].to_numpy(float)
        low = curve["low"].to_numpy(float)
        high = curve["high"].to_numpy(float)
        auc = normalized_auc(d, est)
        rel = normalized_auc_relative_to_clean(d, est) if est[0] > 0 else float("nan")
        brk = breaking_severity(d, high, break_threshold)
        x = curve["x"].to_numpy(float)
        brk_x = None if brk is None else float(x[np.flatnonzero(d == brk)[0]])
        worst = worst_cell(d, est, low, high)
        rows.append({
            **dict(zip(keys, key)), "unit": curve["unit"].iloc[0], "levels": len(curve),
            "clean_rate": est[0], "clean_low": low[0], "clean_high": high[0],
            "rates": "; ".join(f"{t}: {r:.2f}" for t, r in zip(curve["tick"], est)),
            "normalized_auc": auc, "auc_relative_to_clean": rel, "break_threshold": break_threshold,
            "breaking_severity": brk_x if brk_x is not None else float("nan"),
            "breaking_variance": brk_x ** 2 if brk_x is not None and curve["variance"].notna().all() else float("nan"),
            "worst_x": float(x[worst.index]), "worst_rate": worst.rate, "worst_low": worst.low,
            # A curve whose cells differ in seed count mixes seed means and pooled rates: name every kind.
            "worst_high": worst.high, "interval": "; ".join(sorted(set(curve["interval"]))),
            "interval_kind": "; ".join(sorted(set(curve["interval_kind"]))),
        })
    return pd.DataFrame(rows, columns=CURVE_SUMMARY_COLUMNS)


# ---- heatmap and generalization data ------------------------------------------------------------------

HEATMAP_COLUMNS = ["protocol", "task", "method", MODE, "series", "axis", "column", "tick", "title", "cell", "estimate",
                   "low", "high", "interval", "interval_kind", "episodes", "seeds"]


def heatmap_data(cells: pd.DataFrame, axes: dict[str, dict[str, AxisInfo]]) -> pd.DataFrame:
    """The cells of a heatmap per (protocol, task): one panel (``axis``) per protocol axis, its rows the
    series (method, mode), its columns 'clean' (column 0) then the axis's perturbed levels in the
    protocol's order, each column named by ``tick`` (the level as its tick label says it). The clean
    cell is in every panel. Cells of several axes (grid designs) make a panel of their own, one column
    per cell in protocol order; cells whose axes the protocol text does not explain come last."""
    rows = []
    for (protocol, task), group in cells.groupby(["protocol", "task"], sort=False):
        info = axes.get(protocol, {})
        panels: dict[str, dict[str, tuple[int, str]]] = {}  # panel -> cell -> (column, tick)
        for axis, spec in info.items():
            perturbed = [v for v in spec.levels if json.dumps(v, sort_keys=True) != json.dumps(spec.default, sort_keys=True)]
            panels[axis] = {CLEAN: (0, "clean")}
            for i, level in enumerate(perturbed, start=1):
                panels[axis][json.dumps({axis: level}, sort_keys=True, separators=(",", ":"))] = (i, spec.tick(level))
        others = [c for c in dict.fromkeys(group["cell"]) if c != CLEAN and not any(c in p for p in panels.values())]
        for cell in sorted(others, key=lambda c: cell_order(info, c)):
            levels = json.loads(cell)
            panel = panels.setdefault("+".join(levels), {CLEAN: (0, "clean")})
            ticks = [info[a].tick(v) if a in info else level_text(v) for a, v in levels.items()]
            panel[cell] = (len(panel), "; ".join(ticks) if len(levels) > 1 else ticks[0])
        by_cell = {}
        for r in group.itertuples():
            by_cell.setdefault(_canonical(r.cell), []).append(r)
        for axis, members in panels.items():
            if not any(_canonical(c) in by_cell for c in members if c != CLEAN):
                continue  # an axis no series ran (all its cells left out)
            title = info[axis].title if axis in info else axis
            for cell, (column, tick) in members.items():
                for r in by_cell.get(_canonical(cell), []):
                    rows.append({"protocol": protocol, "task": task, "method": r.method, MODE: r.deterministic,
                                 "series": series_label(r.method, r.deterministic), "axis": axis, "column": column,
                                 "tick": tick, "title": title, "cell": r.cell, "estimate": r.estimate, "low": r.low,
                                 "high": r.high, "interval": r.interval, "interval_kind": r.interval_kind,
                                 "episodes": r.episodes, "seeds": r.seeds})
    return pd.DataFrame(rows, columns=HEATMAP_COLUMNS)


def _canonical(cell: str) -> str:
    """A cell key in one spelling (the store's and the protocol's JSON may differ in spacing)."""
    return json.dumps(json.loads(cell), sort_keys=True, separators=(",", ":"))


def generalization_data(cells: pd.DataFrame, points: pd.DataFrame) -> pd.DataFrame:
    """The cells no robustness curve draws (categorical levels: object sets, colours, placements,
    constant vision, multi-axis cells) plus the clean cell, per (protocol, task): bars per method."""
    on_curves = set(zip(points["protocol"], points["task"], points["method"], points[MODE], points["cell"]))
    keep = []
    for (protocol, task), group in cells.groupby(["protocol", "task"], sort=False):
        categorical = group[[(r.protocol, r.task, r.method, r.deterministic, r.cell) not in on_curves or r.cell == CLEAN
                             for r in group.itertuples()]]
        if (categorical["cell"] != CLEAN).any():
            keep.append(categorical)
    columns = ["protocol", "task", "method", MODE, "cell", "condition", "episodes", "seeds", "seed_rates", "rate",
               "estimate", "low", "high", "interval", "interval_kind"]
    if not keep:
        return pd.DataFrame(columns=columns)
    return pd.concat(keep)[columns].reset_index(drop=True)


# ---- everything for one report --------------------------------------------------------------------------

@dataclass
class Analysis:
    cells: pd.DataFrame
    paired: pd.DataFrame
    methods: pd.DataFrame
    points: pd.DataFrame
    curves: pd.DataFrame
    heatmap: pd.DataFrame
    generalization: pd.DataFrame
    axes: dict
    warnings: list
    level: float
    alpha: float
    break_threshold: float
    band_min_seeds: int = BAND_MIN_SEEDS
    reads: dict = field(default_factory=dict)  # (task, method) -> the observation keys its policies read

    def why_absent(self, protocol: str, task: str, method: str, axes: list[str]) -> str:
        """Why ``method`` has no cells of these ``axes`` of (protocol, task), for a caption."""
        info = self.axes.get(protocol, {})
        reads = self.reads.get((task, method))
        if reads and axes and all(a in info for a in axes):
            try:
                acts = any(cell_applies([(info[a].factor, info[a].params, level)], reads)
                           for a in axes for level in info[a].levels)
            except FactorError:
                acts = True
            if not acts:
                return (f"it reads only {' and '.join(reads)}, which {' and '.join(axes)} "
                        f"{'does' if len(axes) == 1 else 'do'} not perturb")
        return f"no episodes of {' and '.join(axes) or 'these cells'} in this store"


def policy_reads(episodes: pd.DataFrame) -> dict[tuple[str, str], tuple[str, ...]]:
    """(task, method) -> the observation keys its policies read, as each episode recorded them (the
    union over the method's checkpoints; empty for the built-ins, which read the simulator)."""
    out: dict[tuple[str, str], set] = {}
    if episodes.empty or "realized" not in episodes:
        return {}
    for (task, method, _), group in episodes.groupby(["task", "method", "policy_digest"], sort=False):
        try:
            keys = json.loads(group["realized"].iloc[0]).get("policy_observes") or ()
        except (TypeError, ValueError, AttributeError):
            keys = ()
        out.setdefault((task, method), set()).update(keys)
    order = ("image", "tactile", "state")
    return {k: tuple(sorted(v, key=lambda x: (order.index(x) if x in order else len(order), x))) for k, v in out.items()}


def cell_order(axes: dict[str, AxisInfo], cell: str) -> tuple:
    """Sort key putting cells in the protocol's order: clean, then each axis in turn, its levels in
    the order the protocol lists them; cells the protocol text does not explain come last."""
    levels = json.loads(cell)
    if not levels:
        return (0,)
    names = list(axes)
    key = []
    for axis, level in levels.items():
        if axis not in axes:
            return (2, cell)
        listed = [json.dumps(v, sort_keys=True) for v in axes[axis].levels]
        text = json.dumps(level, sort_keys=True)
        key += [names.index(axis), listed.index(text) if text in listed else len(listed)]
    return (1, *key)


def order_cells(frame: pd.DataFrame, axes: dict[str, dict[str, AxisInfo]], keys: list[str]) -> pd.DataFrame:
    """``frame`` sorted by ``keys`` (method keys in the canonical method order), then protocol cell order."""
    if frame.empty:
        return frame
    sort = frame.assign(**{f"_k{i}": frame[k].map(method_sort_key) if k.startswith("method") else frame[k]
                           for i, k in enumerate(keys)})
    sort["_cell"] = [cell_order(axes.get(p, {}), c) for p, c in zip(frame["protocol"], frame["cell"])]
    sort = sort.sort_values([f"_k{i}" for i in range(len(keys))] + ["_cell"], kind="stable")
    return sort.drop(columns=[f"_k{i}" for i in range(len(keys))] + ["_cell"]).reset_index(drop=True)


def analyse(episodes: pd.DataFrame, runs: pd.DataFrame | None = None, *, level: float = 0.95, alpha: float = 0.05,
            break_threshold: float = 0.5, band_min_seeds: int = BAND_MIN_SEEDS) -> Analysis:
    """All tables of a report from the episodes (and the runs, for the protocols' axes)."""
    if not 0 < alpha < 1 or not 0 < level < 1:
        raise ValueError("level and alpha must lie strictly between 0 and 1")
    axes = protocol_axes(runs)
    episodes, inapplicable = drop_inapplicable(episodes, axes)
    cells = cell_table(episodes, level, band_min_seeds)
    # One interval kind for every table and figure of a (protocol, task): its curves, heatmap and bars
    # compare its methods, so no method may get another kind than the others.
    if not cells.empty:
        cells = pd.concat([one_kind(group, band_min_seeds) for _, group in cells.groupby(["protocol", "task"], sort=False)])
    cells = order_cells(cells, axes, ["protocol", "task", "method", MODE])
    points = curve_points(cells, axes)
    paired = order_cells(paired_table(episodes, level, alpha), axes, ["protocol", "task", "method", MODE])
    methods = order_cells(method_table(episodes, level, alpha), axes, ["protocol", "task", MODE, "method_a", "method_b"])
    return Analysis(
        band_min_seeds=band_min_seeds, reads=policy_reads(episodes),
        cells=cells, paired=paired, methods=methods,
        points=points, curves=curve_summary_table(points, break_threshold), heatmap=heatmap_data(cells, axes),
        generalization=generalization_data(cells, points), axes=axes,
        warnings=protocol_warnings(episodes, runs) + inapplicable, level=level, alpha=alpha, break_threshold=break_threshold)

