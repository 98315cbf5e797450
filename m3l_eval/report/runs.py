"""`m3l-eval runs`: where training runs stand, one row per checkpoint, from its metadata and the
learning-curve CSV beside it (no tensors are loaded, so it is quick on runs still training); and,
with ``--by-steps``, runs side by side at matched env steps (one curve column averaged in bins), to
compare runs that learn at different speeds of wall clock at the same budget.

A live run appends curve rows after each update but writes its checkpoint only every K steps; rows
past the checkpoint's step are left out, so each row describes the file that `--resume` would
continue from.
"""

from __future__ import annotations

import math
from pathlib import Path

import pandas as pd

from m3l_eval.report.learning import curve_path_for, hyperparameters, variants

COLUMNS = ["run", "task", "method", "seed", "env steps", "training now", "wall time", "steps/s", "to go", "last evaluation",
           "best evaluation", "training episodes", "entropy", "differs in"]


def _numeric(curve: pd.DataFrame, column: str) -> pd.Series:
    return pd.to_numeric(curve[column], errors="coerce") if column in curve else pd.Series(dtype=float)


def _evaluation(rate: float, episodes: float, step: float) -> str:
    k = round(rate * episodes) if episodes == episodes else None  # NaN episodes: an older curve
    return (f"{k}/{int(episodes)}" if k is not None else f"{rate:.0%}") + f" at {int(step):,}"


def _hours_minutes(seconds: float) -> str:
    return f"{int(seconds // 3600)}:{int(seconds % 3600 // 60):02d}"


def _time_to_go(curve: pd.DataFrame | None, env_steps: int, total_steps, window: int) -> str:
    """Training time left to the run's budget at the pace of its last ``window`` updates (the curve's
    wall time counts training only, so the gap between two sessions is not in it): the pace of now, on a
    shared machine, rather than the run's average. "done" at its budget; "" when the curve cannot tell."""
    if not isinstance(total_steps, (int, float)) or total_steps <= 0:
        return ""
    if env_steps >= total_steps:
        return "done"
    if curve is None:
        return ""
    steps, wall = _numeric(curve, "env_steps"), _numeric(curve, "wall_time_s").reindex(curve.index)
    timed = pd.DataFrame({"steps": steps, "wall": wall}).dropna().tail(window + 1)
    if len(timed) < 2:
        return ""
    done_steps, took = timed["steps"].iloc[-1] - timed["steps"].iloc[0], timed["wall"].iloc[-1] - timed["wall"].iloc[0]
    if done_steps <= 0 or took <= 0:
        return ""
    return _hours_minutes((total_steps - env_steps) * took / done_steps)


def _curve_summary(curve: pd.DataFrame | None, env_steps: int, window: int, total_steps=None) -> dict:
    out = {"last evaluation": "", "best evaluation": "", "training episodes": "", "entropy": ""}
    if curve is not None and "env_steps" in curve:
        curve = curve[pd.to_numeric(curve["env_steps"], errors="coerce") <= env_steps]
    else:
        curve = None
    out["to go"] = _time_to_go(curve, env_steps, total_steps, window)
    if curve is None:
        return out
    rate, episodes = _numeric(curve, "eval_success_rate"), _numeric(curve, "eval_episodes")
    evals = curve.assign(rate=rate, episodes=episodes.reindex(curve.index)).dropna(subset=["rate"])
    if not evals.empty:
        # Ranked as training picks its best checkpoint (`<run>.best.safetensors`): success, then return.
        ret = _numeric(evals, "eval_mean_return").reindex(evals.index).fillna(float("-inf"))
        best_at = max(range(len(evals)), key=lambda i: (evals["rate"].iloc[i], ret.iloc[i], -i))
        last, best = evals.iloc[-1], evals.iloc[best_at]
        out["last evaluation"] = _evaluation(last["rate"], last["episodes"], last["env_steps"])
        out["best evaluation"] = _evaluation(best["rate"], best["episodes"], best["env_steps"])
    train = _numeric(curve, "train_success_rate").dropna().tail(window)
    if not train.empty:
        out["training episodes"] = f"{train.mean():.0%}"
    entropy = _numeric(curve, "entropy").dropna()
    if not entropy.empty:
        out["entropy"] = f"{entropy.iloc[-1]:.2f}"
    return out


def _run_name(path: Path, with_folder: bool = False) -> str:
    name = path.name.removesuffix(".safetensors")
    return f"{path.parent.as_posix()}/{name}" if with_folder else name


def _read_run(path: Path) -> tuple[dict, pd.DataFrame | None]:
    """A checkpoint's metadata and its curve (None when absent or unreadable). Raises CheckpointError
    for a file that is not a policy checkpoint."""
    from m3l_eval.train.checkpoint import read_metadata

    meta = read_metadata(path)
    curve_file = curve_path_for(str(path))
    try:
        curve = pd.read_csv(curve_file) if curve_file.is_file() else None
    except (OSError, ValueError, pd.errors.ParserError):
        curve = None
    return meta, curve


def _unique_names(paths: list[Path]) -> list[str]:
    """Run names; one run named from two folders (training/X and policies/X, as after shipping) is
    told apart by folder."""
    names = [_run_name(path) for path in paths]
    return [_run_name(path, with_folder=True) if names.count(name) > 1 else name for path, name in zip(paths, names)]


def run_table(checkpoints, window: int = 10) -> pd.DataFrame:
    """One row per checkpoint. ``training now``: "yes" while a process trains the run (its lock is
    held: `train/run_lock.py`). ``to go``: training time left to its budget at the pace of its last
    ``window`` updates. ``training episodes``: the mean of the last ``window`` logged
    training-episode success rates (sampled actions, each over the last 100 episodes); ``differs
    in``: the hyper-parameters in which a run differs from the other runs of its task and method.
    Raises CheckpointError for a file that is not a policy checkpoint."""
    from m3l_eval.train.run_lock import trainer_of

    rows, configs = [], {}
    for path in map(Path, checkpoints):
        meta, curve = _read_run(path)
        wall = float(meta["wall_time_s"])
        rows.append({"task": meta["task"], "method": meta["method"], "seed": meta["training_seed"],
                     "env steps": f"{meta['env_steps']:,}", "training now": "yes" if trainer_of(path) else "",
                     "wall time": _hours_minutes(wall),
                     "steps/s": f"{meta['env_steps'] / wall:.0f}" if wall > 0 else "",
                     **_curve_summary(curve, meta["env_steps"], window, meta["train_config"].get("total_steps")),
                     "source": str(path)})
        configs[str(path)] = hyperparameters(meta["train_config"])  # the metadata already read
    if not rows:
        return pd.DataFrame(columns=COLUMNS)
    frame = pd.DataFrame(rows)
    frame["run"] = _unique_names([Path(source) for source in frame["source"]])  # named once all are known
    frame["differs in"] = variants(frame, configs)
    return frame.sort_values(["task", "method", "seed", "run"])[COLUMNS].reset_index(drop=True)


def _four_digits(value: float) -> str:
    """Four significant digits and at least one decimal, so one column reads alike (-150.0, 27.96, 0.01250)."""
    if value == 0 or not math.isfinite(value):
        return f"{value:.1f}"
    return f"{value:.{max(1, 3 - math.floor(math.log10(abs(value))))}f}"


class UnknownColumn(ValueError):
    """``--column`` names no numeric column of any named run's curve."""


def matched_steps_table(checkpoints, bin_steps: int, column: str = "eval_mean_return") -> pd.DataFrame:
    """Runs side by side at matched env steps: one row per bin ``[k * bin_steps, (k + 1) * bin_steps)``
    of env steps, one column per run, each cell the mean of ``column`` over the run's curve rows in
    the bin with their count in brackets ("-163.8 (3)"); empty where the run logged none there. Rows
    past a checkpoint's step are left out, as in `run_table`. Raises CheckpointError for a file that
    is not a policy checkpoint and UnknownColumn when no curve has ``column``."""
    if bin_steps < 1:
        raise ValueError(f"bin_steps must be at least 1, got {bin_steps}")
    paths = list(map(Path, checkpoints))
    series, seen = [], set()
    for path in paths:
        meta, curve = _read_run(path)
        if curve is None or "env_steps" not in curve:
            series.append(pd.Series(dtype=float))
            continue
        seen.update(c for c in curve.columns if c != "env_steps" and pd.api.types.is_numeric_dtype(curve[c]))
        steps = pd.to_numeric(curve["env_steps"], errors="coerce")
        values = _numeric(curve, column)
        kept = (steps <= meta["env_steps"]) & values.notna() & steps.notna()
        series.append(values[kept].groupby((steps[kept] // bin_steps).astype(int)).agg(["mean", "count"]))
    if column not in seen:
        known = ", ".join(sorted(seen)) or "none (no curve CSV beside the named checkpoints)"
        raise UnknownColumn(f"--column {column!r}: not a numeric column of the runs' curves; they have: {known}")
    bins = sorted(set().union(*(set(s.index) for s in series)))
    table = pd.DataFrame({"env steps": [f"{b * bin_steps:,}-{(b + 1) * bin_steps:,}" for b in bins]})
    for name, stats in zip(_unique_names(paths), series):
        table[name] = [f"{_four_digits(stats.loc[b, 'mean'])} ({int(stats.loc[b, 'count'])})" if b in stats.index else ""
                       for b in bins]
    return table
