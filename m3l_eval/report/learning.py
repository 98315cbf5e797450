"""Learning curves: the `<stem>.curve.csv` written beside each checkpoint, found from the store's
`policies.source` (paths as they were given to the sweep).

Runs of one method are averaged as training seeds only when they were trained alike: each curve row
carries a ``variant``, the hyper-parameters in which its run differs from the other runs of its task
and method (empty when they all agree), read from the checkpoint's metadata."""

from __future__ import annotations

import json
from pathlib import Path

import pandas as pd

from m3l_eval.train.run_files import paths_for

CURVE_COLUMNS = ["env_steps", "eval_success_rate", "eval_ci_low", "eval_ci_high"]
# Train-config entries that say how long a run goes and how often it is evaluated or saved, not how it
# learns: runs that differ only in these are seeds of one configuration.
BOOKKEEPING = frozenset({"total_steps", "checkpoint_every", "eval_every", "eval_episodes", "preset"})
UNKNOWN_CONFIG = "hyper-parameters unread"


def curve_path_for(source: str) -> Path:
    """The learning curve beside a checkpoint, as training names it; a run's best-evaluated
    checkpoint shares its run's curve."""
    return paths_for(Path(source))["curve"]


def _locate(source: str, base_dirs) -> Path | None:
    candidate = curve_path_for(source)
    if candidate.is_absolute():
        return candidate if candidate.is_file() else None
    for base in base_dirs:
        path = Path(base) / candidate
        if path.is_file():
            return path
    return None


def shown_path(path: Path) -> str:
    """A file's path for a figure's data (a curve, a checkpoint): relative to the working directory
    where it lies under it, so a committed figure does not carry the path of the machine that drew it."""
    try:
        return str(path.resolve().relative_to(Path.cwd().resolve()))
    except ValueError:
        return str(path)


def learning_curves(policies: pd.DataFrame, base_dirs=(".",)) -> tuple[pd.DataFrame, list[str]]:
    """All learning-curve rows of the store's checkpoint policies, and a note per checkpoint without
    a readable curve CSV. Built-in policies (expert, random) have none and are not mentioned."""
    frames, missing, configs = [], [], {}
    for row in policies.itertuples():
        source = str(row.source)
        if not source.endswith(".safetensors"):
            continue
        path = _locate(source, base_dirs)
        if path is None:
            missing.append(f"{source}: no learning curve {curve_path_for(source).name} beside it")
            continue
        try:
            curve = pd.read_csv(path)
        except (OSError, ValueError, pd.errors.ParserError) as err:
            missing.append(f"{path}: unreadable learning curve ({err})")
            continue
        if not set(CURVE_COLUMNS[:2]) <= set(curve.columns):
            missing.append(f"{path}: no columns {CURVE_COLUMNS[:2]}")
            continue
        for column in CURVE_COLUMNS[2:]:
            if column not in curve:
                curve[column] = float("nan")
        curve = curve.assign(task=row.task, method=row.method, training_seed=int(row.training_seed),
                             policy_digest=row.policy_digest, source=source, curve_csv=shown_path(path))
        frames.append(curve)
        configs[source] = _read_hyperparameters(path.with_name(Path(source).name))
    columns = ["task", "method", "training_seed", "variant", "policy_digest", "source", "curve_csv", *CURVE_COLUMNS]
    if not frames:
        return pd.DataFrame(columns=columns), missing
    frame = pd.concat(frames, ignore_index=True)
    frame["variant"] = variants(frame, configs)
    for column in CURVE_COLUMNS:
        frame[column] = pd.to_numeric(frame[column], errors="coerce")
    return frame[columns + [c for c in frame.columns if c not in columns]], missing


def hyperparameters(train_config: dict) -> dict:
    """A train config without its bookkeeping entries: the values that decide how a run learns. A
    field the config lacks takes today's default: it was saved before the field existed, when the
    code did what that default does (so a new option does not split old runs from new ones)."""
    from dataclasses import fields

    from m3l_eval.train.presets import TrainConfig

    filled = {f.name: f.default for f in fields(TrainConfig) if f.name not in train_config}
    return {k: v for k, v in {**filled, **train_config}.items() if k not in BOOKKEEPING}


def _read_hyperparameters(checkpoint: Path) -> dict | None:
    """The checkpoint's hyperparameters(); None when its metadata cannot be read."""
    from m3l_eval.train.checkpoint import CheckpointError, read_metadata

    try:
        return hyperparameters(read_metadata(checkpoint)["train_config"])
    except (CheckpointError, KeyError, TypeError, ValueError):
        return None


def _format(value) -> str:
    return f"{value:g}" if isinstance(value, float) else json.dumps(value) if isinstance(value, (list, dict)) \
        else str(value)


def variants(frame: pd.DataFrame, configs: dict) -> pd.Series:
    """Per row, the hyper-parameters (``key=value, ...``) in which its run differs from the other runs
    of its task and method; "" where they all agree (or none of their configs could be read), and
    UNKNOWN_CONFIG for a run whose config was not readable beside runs whose configs were."""
    labels = {}
    for _, rows in frame.groupby(["task", "method"], sort=False):
        sources = list(dict.fromkeys(rows["source"]))
        known = {s: configs.get(s) for s in sources if configs.get(s) is not None}
        if len(known) < len(sources) and known:
            labels.update({s: UNKNOWN_CONFIG for s in sources if s not in known})
        keys = sorted({k for c in known.values() for k in c})
        differing = [k for k in keys if len({json.dumps(c.get(k), sort_keys=True) for c in known.values()}) > 1]
        for s, config in known.items():
            labels[s] = ", ".join(f"{k}={_format(config.get(k))}" for k in differing)
        labels.update({s: "" for s in sources if s not in labels})
    return frame["source"].map(labels)
