"""A training run's config from the values a command gives: the preset, `--set KEY=VALUE` overrides
typed by TrainConfig's fields, and the rules of a resume (the run keeps its saved config, its model's
values may not change, and it must be the same task, method and seed). Every check runs before any
worker starts; unusable values raise ConfigError, whose message says how to mend them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace
from pathlib import Path

from m3l_eval.envs import UnknownTaskError, get_task
from m3l_eval.models import UnknownMethodError, get_method
from m3l_eval.train import MAX_TRAIN_SEED
from m3l_eval.train.checkpoint import check_fits_task, load_agent
from m3l_eval.train.ppo import read_train_state
from m3l_eval.train.presets import MODEL_KEYS, PRESETS, TrainConfig, preset
from m3l_eval.train.run_files import paths_for, run_files_in_the_way
from m3l_eval.train.run_lock import trainer_of


class ConfigError(ValueError):
    """A training run's values are unusable; the message says how to mend them."""


@dataclass(frozen=True)
class RunSetup:
    """What a training run starts from, every check passed."""

    task: str  # the registry's name
    cfg: TrainConfig
    out: Path
    preset_name: str  # a resumed run's own ("custom": made without a preset)
    note: str | None  # a resume's values that differ from today's preset, to say before it starts


def prepare_run(task: str, method: str, seed: int, *, preset_name: str = "cpu", steps: int | None = None,
                out=None, resume: bool = False, sets=(), device: str = "auto", encoder=None) -> RunSetup:
    """The checked config and checkpoint path of a run of `method` on `task` (the `train` command's
    values; `sets`: its `--set KEY=VALUE` pairs). ConfigError for unusable values; CheckpointError
    for a run at `out` to resume that does not load."""
    try:
        task = get_task(task).name
        get_method(method)
    except (UnknownTaskError, UnknownMethodError) as err:
        raise ConfigError(str(err)) from None
    if preset_name not in PRESETS:
        raise ConfigError(f"unknown preset {preset_name!r}; available: {', '.join(PRESETS)}")
    if steps is not None and steps < 1:
        raise ConfigError(f"--steps must be positive, got {steps}")
    if device not in ("auto", "cpu") and not device.startswith("cuda"):
        raise ConfigError(f"--device must be auto, cpu or cuda[:N], got {device!r}")
    if not 0 <= seed < MAX_TRAIN_SEED:
        raise ConfigError(f"--seed must lie in [0, 2**32), got {seed}")
    out = _checked_out(Path(out or f"policies/{task}-{method}-s{seed}.safetensors"), resume)
    overrides = parse_overrides(sets)
    try:
        cfg = preset(preset_name, task, method, total_steps=steps, **overrides)
    except (TypeError, ValueError) as err:
        raise ConfigError(f"training config: {err}; mend the --set values") from None
    note = None
    if resume and out.is_file():
        cfg, preset_name, note = resumed_config(out, cfg, steps, overrides, task, method, seed)
    check_fits_method(cfg, method)
    if method == "frozen" and not encoder:
        raise ConfigError("--method frozen needs --encoder PATH (a local frozen-encoder file; nothing is downloaded)")
    return RunSetup(task, cfg, out, preset_name, note)


def _checked_out(out: Path, resume: bool) -> Path:
    if out.suffix != ".safetensors":
        raise ConfigError(f"--out must end in .safetensors (checkpoints are safetensors files), got {out}")
    if out.is_dir():
        raise ConfigError(f"--out {out} is a directory; give a checkpoint file path, e.g. {out / 'run.safetensors'}")
    in_the_way = trainer_of(out) or run_files_in_the_way(out, resume)  # a live run's files are not in the way
    if in_the_way:
        raise ConfigError(in_the_way)
    return out


def check_fits_method(cfg: TrainConfig, method: str) -> None:
    """The config's own consistency, then the values `method` has no use for (refused, not ignored)."""
    if cfg.problem():
        raise ConfigError(f"training config: {cfg.problem()}; mend the --set values")
    spec = get_method(method)
    if cfg.readout not in spec.readouts:
        raise ConfigError(f"--method {method} offers readout {', '.join(spec.readouts)} only, "
                          f"got readout={cfg.readout}; drop the --set readout value")
    if cfg.stem_norm and not spec.token_stems:
        raise ConfigError(f"stem_norm normalises the MAE encoder's stem tokens, which --method {method} does not "
                          "have; drop --set stem_norm (the MAE methods and e2e take it)")
    if not cfg.ppo_trains_encoder and not spec.mae_loss:
        raise ConfigError(f"ppo_trains_encoder=false leaves --method {method}'s encoder untrained "
                          "(no reconstruction loss); use it with an MAE method (m3l, m3l-vision, vision-mae, touch-mae)")


def parse_overrides(pairs) -> dict:
    """`KEY=VALUE` texts -> TrainConfig values of the field's type (`none` for mae_batch_size)."""
    known = [f.name for f in fields(TrainConfig) if f.name != "total_steps"]
    defaults = TrainConfig()
    out = {}
    for pair in pairs:
        key, sep, text = pair.partition("=")
        if not sep or key not in known:
            raise ConfigError(f"--set {pair!r}: expected KEY=VALUE with KEY one of "
                              f"{', '.join(known)} (total steps: --steps)")
        try:
            out[key] = _typed(key, text, getattr(defaults, key))
        except ValueError:
            raise ConfigError(f"--set {pair!r}: {key} takes a value like {getattr(defaults, key)!r}") from None
        if isinstance(out[key], float) and not math.isfinite(out[key]):
            raise ConfigError(f"--set {pair!r}: {key} must be a finite number, got {text}")
    return out


def _typed(key: str, text: str, default):
    """`text` as a value of `default`'s type; ValueError when it is none."""
    if text.lower() == "none" and key == "mae_batch_size":
        return None
    if isinstance(default, bool):
        if text.lower() not in ("true", "false"):
            raise ValueError(text)
        return text.lower() == "true"
    if isinstance(default, tuple):
        return tuple(int(x) for x in text.strip("()[]").split(","))
    if isinstance(default, float):
        return float(text)
    if isinstance(default, str):
        return text
    return int(text)


def resumed_config(out: Path, current: TrainConfig, steps: int | None, overrides: dict, task: str, method: str,
                   seed: int) -> tuple[TrainConfig, str, str | None]:
    """A resumed run keeps the hyper-parameters it started with, whatever the preset says today;
    `steps` may extend it and `overrides` change a value on purpose, except one of the saved model's
    (MODEL_KEYS: its sizes, readout, feature norm, initial log-std). Checks the whole checkpoint, its
    training state, and that the run is this task's, method's and seed's. Returns the config, its
    preset and a note of the values that differ from `current` (today's preset)."""
    meta = load_agent(out)[1]  # the weights too, and the training state: CheckpointError before any worker starts
    check_fits_task(out, meta)
    if paths_for(out)["state"].is_file():
        read_train_state(paths_for(out)["state"])
    if meta["task"] != task:
        raise ConfigError(f"{out}: holds a run on task {meta['task']!r}, not {task!r}; resume it with --task "
                          f"{meta['task']}, or pick another --out")
    if (meta["method"], meta["training_seed"]) != (method, seed):
        raise ConfigError(f"{out}: holds {meta['method']} seed {meta['training_seed']}, not {method} seed {seed}; "
                          "resume it with those, or pick another --out")
    saved = meta["train_config"]
    try:
        cfg = TrainConfig.from_dict(saved)
    except (TypeError, ValueError) as err:
        raise ConfigError(f"{out}: its saved train_config does not load ({err}); the file is damaged") from None
    for key, value in overrides.items():
        if key in MODEL_KEYS and value != getattr(cfg, key):
            may = ", ".join(k for k in cfg.to_dict() if k not in MODEL_KEYS and k != "total_steps")
            raise ConfigError(f"--set {key}: a resumed run keeps its saved model ({key} {getattr(cfg, key)!r}), so "
                              f"{key} cannot change on --resume; start a new run with another --out "
                              f"(--resume may change: {may}; and --steps)")
    cfg = replace(cfg, total_steps=steps if steps is not None else cfg.total_steps, **overrides)
    changed = [f"{k} {v} (preset now {getattr(current, k)})" for k, v in cfg.to_dict().items()
               if k != "total_steps" and v != getattr(current, k)]
    note = f"resuming with the run's own config, not today's preset: {', '.join(changed)}" if changed else None
    return cfg, saved.get("preset", "custom"), note
