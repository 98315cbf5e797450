"""Checkpoints: one safetensors file per policy, tensors plus JSON metadata. Nothing is unpickled.

Metadata (all strings, in the safetensors header): format, format_version, task, method,
training_seed, env_steps, wall_time_s, train_config, model_spec, obs_spec, versions, created, and
for a checkpoint picked by its evaluations (the run's `<stem>.best.safetensors`) `selection`: the
evaluation that picked it (success rate, mean return, episodes, first seed, step).
The file's sha256 is the policy digest the results store groups episodes by.
"""

from __future__ import annotations

import functools
import hashlib
import json
import math
import os
import re
import stat
import time
from dataclasses import asdict, fields
from pathlib import Path

import numpy as np
import torch
from safetensors import SafetensorError
from safetensors.torch import load_file, save_file

from m3l_eval.models import METHODS, Agent, ModelSpec, UnknownMethodError, get_method

FORMAT = "m3l-eval-policy"
FORMAT_VERSION = "1"


class CheckpointError(ValueError):
    """A file is not a policy checkpoint this version can load, or not for the expected task."""


def file_digest(path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _atomic_save(tensors: dict, metadata: dict, path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    save_file(tensors, str(tmp), metadata=metadata)
    os.replace(tmp, path)  # a kill mid-write never leaves a half-written checkpoint


def save_checkpoint(path, agent: Agent, *, task: str, method: str, training_seed: int, env_steps: int,
                    train_config: dict, model_spec: ModelSpec, obs_spec: dict, wall_time_s: float = 0.0,
                    selection: dict | None = None) -> Path:
    from m3l_eval.store.provenance import PACKAGES, _version

    tensors = {k: v.detach().cpu().contiguous() for k, v in agent.state_dict().items()}
    metadata = {
        "format": FORMAT, "format_version": FORMAT_VERSION, "task": task, "method": method,
        "training_seed": str(int(training_seed)), "env_steps": str(int(env_steps)),
        "wall_time_s": f"{wall_time_s:.1f}",
        "train_config": json.dumps(train_config, sort_keys=True),
        "model_spec": json.dumps(asdict(model_spec), sort_keys=True),
        "obs_spec": json.dumps(obs_spec, sort_keys=True),
        "versions": json.dumps({p: _version(p) for p in PACKAGES}, sort_keys=True),
        "created": time.strftime("%Y-%m-%dT%H:%M:%S"),
    }
    if selection is not None:
        metadata["selection"] = json.dumps(selection, sort_keys=True)
    path = Path(path)
    _atomic_save(tensors, metadata, path)
    return path


def _damaged(path, what: str) -> CheckpointError:
    return CheckpointError(f"{path}: checkpoint metadata {what}; the file is damaged or was not written by "
                           "m3l-eval (use an intact copy)")


def _open_readable(path: Path) -> None:
    """Refuse, in one sentence, a path that is missing, a directory, or cannot be read."""
    try:
        mode = path.stat().st_mode
    except (FileNotFoundError, NotADirectoryError):
        raise CheckpointError(f"{path}: no such checkpoint file") from None
    except OSError as err:
        raise CheckpointError(f"{path}: cannot read the checkpoint ({err.strerror}); check the path's "
                              "permissions") from None
    if stat.S_ISDIR(mode):
        raise CheckpointError(f"{path}: is a directory, not a checkpoint file; give a .safetensors file")
    if not stat.S_ISREG(mode):
        raise CheckpointError(f"{path}: not a regular file, so not a checkpoint; give a .safetensors file")
    try:
        with open(path, "rb"):
            pass
    except OSError as err:
        raise CheckpointError(f"{path}: cannot read the checkpoint ({err.strerror}); check its permissions") from None


def _count(path, raw: dict, key: str) -> int:
    """A non-negative integer that the store's INTEGER columns hold."""
    text = raw[key]
    if not re.fullmatch(r"[0-9]{1,19}", text) or int(text) >= 2 ** 63:
        raise _damaged(path, f"{key} {text[:40]!r} is not a non-negative integer")
    return int(text)


def _is_int(value) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _is_number(value) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


# Fields of ModelSpec that the first checkpoints were written without: they take ModelSpec's defaults.
_SPEC_ADDED_LATER = {"readout", "ppo_trains_encoder", "feature_norm", "stem_norm"}


def _check_model_spec(path, spec: dict, method: str) -> None:
    from m3l_eval.models.agent import READOUTS
    from m3l_eval.train.presets import architecture_problem

    known = {f.name for f in fields(ModelSpec)}
    unknown = sorted(set(spec) - known)
    if unknown:
        raise _damaged(path, f"model_spec has unknown field(s) {', '.join(map(str, unknown))}")
    missing = sorted(known - _SPEC_ADDED_LATER - set(spec))
    if missing:
        raise _damaged(path, f"model_spec lacks {', '.join(missing)}")
    if spec["method"] != method:
        raise _damaged(path, f"model_spec names method {spec['method']!r}, the checkpoint {method!r}")
    problem = architecture_problem(spec)
    if problem:
        raise _damaged(path, f"model_spec: {problem}")
    for key, least in (("action_dim", 1), ("n_tactile", 0), ("state_size", 0)):
        if not _is_int(spec[key]) or spec[key] < least:
            raise _damaged(path, f"model_spec: {key} must be an integer of at least {least}, got {spec[key]!r}")
    hidden = spec["hidden"]
    if not isinstance(hidden, list) or not all(_is_int(h) and h >= 1 for h in hidden):
        raise _damaged(path, f"model_spec: hidden must be a list of layer widths of at least 1, got {hidden!r}")
    if not _is_number(spec["log_std_init"]):
        raise _damaged(path, f"model_spec: log_std_init must be a finite number, got {spec['log_std_init']!r}")
    if spec.get("readout", "mean") not in READOUTS:
        raise _damaged(path, f"model_spec: readout must be {' or '.join(READOUTS)}, got {spec.get('readout')!r}")
    for key in ("ppo_trains_encoder", "feature_norm", "stem_norm"):
        if not isinstance(spec.get(key, True), bool):
            raise _damaged(path, f"model_spec: {key} must be true or false, got {spec[key]!r}")
    if spec["encoder"] is not None and not isinstance(spec["encoder"], dict):
        raise _damaged(path, f"model_spec: encoder must be an object or null, got {spec['encoder']!r}")


def _check_obs_spec(path, obs: dict, spec: dict) -> None:
    keys = obs.get("keys")
    wanted = get_method(spec["method"]).obs_keys
    if not isinstance(keys, list) or not all(isinstance(k, str) for k in keys) or sorted(keys) != sorted(wanted):
        raise _damaged(path, f"obs_spec keys must be the {spec['method']} method's {list(wanted)}, got {keys!r}")
    for key in ("frame_stack", "action_dim"):  # where a hand-made file leaves them out: the model's own
        value = obs.setdefault(key, spec[key])
        if value != spec[key] or not _is_int(value):
            raise _damaged(path, f"obs_spec {key} {value!r} differs from the model's {spec[key]}")
    shapes = obs.get("shapes")
    if shapes is not None and not (isinstance(shapes, dict) and set(shapes) == set(keys) and all(
            isinstance(v, list) and v and all(_is_int(n) and n >= 1 for n in v) for v in shapes.values())):
        raise _damaged(path, f"obs_spec shapes must give a list of sizes for each of {keys}, got {shapes!r}")


def _check_train_config(path, cfg: dict) -> None:
    from m3l_eval.train.presets import TrainConfig

    defaults = TrainConfig()
    for f in fields(TrainConfig):
        if f.name not in cfg:
            continue  # a value added since the run: TrainConfig's default
        value, default = cfg[f.name], getattr(defaults, f.name)
        if f.name == "mae_batch_size":
            ok = value is None or _is_int(value)
        elif isinstance(default, bool):
            ok = isinstance(value, bool)
        elif isinstance(default, tuple):
            ok = isinstance(value, list) and all(_is_int(v) for v in value)
        elif isinstance(default, float):
            ok = _is_number(value)
        elif isinstance(default, int):
            ok = _is_int(value)
        else:
            ok = isinstance(value, type(default))
        if not ok:
            raise _damaged(path, f"train_config {f.name} {value!r} is not a value of its kind (like {default!r})")


def _check_selection(path, selection: dict) -> None:
    for key, check in (("eval_success_rate", lambda v: _is_number(v) and 0 <= v <= 1),
                       ("eval_mean_return", _is_number), ("eval_episodes", lambda v: _is_int(v) and v >= 1),
                       ("env_steps", lambda v: _is_int(v) and v >= 0), ("first_seed", lambda v: _is_int(v) and v >= 0)):
        if not check(selection.get(key)):
            raise _damaged(path, f"selection {key} {selection.get(key)!r} is missing or out of range")


def read_metadata(path) -> dict:
    """A checkpoint's metadata, parsed and checked: CheckpointError (one sentence naming the file
    and what is wrong) for anything that is not an intact m3l-eval policy checkpoint."""
    path = Path(path)
    _open_readable(path)
    try:
        from safetensors import safe_open

        with safe_open(str(path), framework="pt") as handle:
            raw = handle.metadata() or {}
    except (SafetensorError, OSError, ValueError) as err:
        raise CheckpointError(f"{path}: not a policy checkpoint (not a safetensors file: {err})") from None
    if raw.get("format") != FORMAT:
        raise CheckpointError(f"{path}: not an m3l-eval policy checkpoint (format {raw.get('format')!r})")
    if raw.get("format_version") != FORMAT_VERSION:
        raise CheckpointError(f"{path}: checkpoint format version {raw.get('format_version')}, "
                              f"this m3l-eval reads {FORMAT_VERSION}")
    missing = [k for k in ("task", "method", "training_seed", "env_steps", "train_config", "model_spec",
                           "obs_spec", "versions") if k not in raw]
    if missing:
        raise CheckpointError(f"{path}: checkpoint metadata lacks {', '.join(missing)}; the file is damaged")
    meta = dict(raw)
    for key in ("train_config", "model_spec", "obs_spec", "versions", "selection"):
        if key in raw:  # `selection` only in a checkpoint picked by its evaluations
            try:
                meta[key] = json.loads(raw[key])
            except (ValueError, RecursionError):
                raise _damaged(path, f"{key} is not valid JSON") from None
            if not isinstance(meta[key], dict):
                raise _damaged(path, f"{key} is not a JSON object")
    if not raw["task"]:
        raise _damaged(path, "names no task")
    from m3l_eval.envs import UnknownTaskError, get_task  # here, not at import: envs pull in MuJoCo

    try:
        get_task(raw["task"])
    except UnknownTaskError as err:
        raise CheckpointError(f"{path}: checkpoint of a task this m3l-eval does not have ({err})") from None
    try:
        get_method(raw["method"])
    except UnknownMethodError:
        raise CheckpointError(f"{path}: checkpoint of method {raw['method']!r}, which this m3l-eval does not "
                              f"have (methods: {', '.join(METHODS)}); the file is damaged or from another m3l-eval version") from None
    meta["training_seed"] = _count(path, raw, "training_seed")
    meta["env_steps"] = _count(path, raw, "env_steps")
    try:
        meta["wall_time_s"] = float(raw.get("wall_time_s", 0.0))
    except ValueError:
        meta["wall_time_s"] = math.nan
    if not 0 <= meta["wall_time_s"] < math.inf:
        raise _damaged(path, f"wall_time_s {raw.get('wall_time_s')!r} is not a duration in seconds")
    _check_model_spec(path, meta["model_spec"], raw["method"])
    _check_obs_spec(path, meta["obs_spec"], meta["model_spec"])
    _check_train_config(path, meta["train_config"])
    if "selection" in meta:
        _check_selection(path, meta["selection"])
    return meta


def model_spec_from(meta: dict) -> ModelSpec:
    """The ModelSpec of metadata that `read_metadata` checked."""
    spec = dict(meta["model_spec"])
    spec["stem_widths"] = tuple(spec["stem_widths"])
    spec["hidden"] = tuple(spec["hidden"])
    return ModelSpec(**spec)  # `encoder` (the frozen method's ViT config) stays a plain dict


_BUILD_ERRORS = (TypeError, ValueError, KeyError, IndexError, ZeroDivisionError, RuntimeError, AttributeError)


def _check_tensor_shapes(path, spec: ModelSpec) -> None:
    """The file's tensors (names and shapes, read from its header) are those of the model its metadata
    describes. The model is laid out on the meta device, so a crafted size allocates nothing."""
    from safetensors import safe_open

    try:
        with torch.device("meta"):
            expected = {k: tuple(v.shape) for k, v in get_method(spec.method).build(spec).state_dict().items()}
    except _BUILD_ERRORS as err:
        raise _damaged(path, f"model_spec describes no {spec.method} model this m3l-eval can build ({err})") from None
    try:
        with safe_open(str(path), framework="pt") as handle:
            found = {k: tuple(handle.get_slice(k).get_shape()) for k in handle.keys()}
    except (SafetensorError, OSError, ValueError) as err:
        raise CheckpointError(f"{path}: not a policy checkpoint (not a safetensors file: {err})") from None
    missing, unexpected = sorted(set(expected) - set(found)), sorted(set(found) - set(expected))
    if missing or unexpected:
        raise CheckpointError(f"{path}: weights do not match the {spec.method} model its metadata describes "
                              f"(missing {missing[:3]}, unexpected {unexpected[:3]}); the file is damaged")
    wrong = [k for k in expected if expected[k] != found[k]]
    if wrong:
        k = wrong[0]
        raise CheckpointError(f"{path}: weights do not match the {spec.method} model its metadata describes "
                              f"({len(wrong)} tensor(s) of another shape, e.g. {k}: {list(found[k])} in the file, "
                              f"{list(expected[k])} in the model); the file is damaged")


def load_agent(path, expect_task: str | None = None, device: str = "cpu") -> tuple[Agent, dict]:
    """The agent a checkpoint holds, and its metadata. CheckpointError, naming the file, for any file
    that is not an intact checkpoint (metadata, tensor names and shapes, finite weights)."""
    meta = read_metadata(path)
    if expect_task is not None and meta["task"] != expect_task:
        raise CheckpointError(f"{path}: checkpoint is for task {meta['task']!r}, not {expect_task!r}")
    spec = model_spec_from(meta)
    _check_tensor_shapes(path, spec)
    try:
        agent = get_method(spec.method).build(spec)
    except _BUILD_ERRORS as err:
        raise _damaged(path, f"model_spec describes no {spec.method} model this m3l-eval can build ({err})") from None
    try:
        tensors = load_file(str(path), device=device)
    except (SafetensorError, OSError, ValueError) as err:
        raise CheckpointError(f"{path}: cannot read the weights ({err}); the file is damaged") from None
    for name, tensor in tensors.items():
        if tensor.is_floating_point() and not bool(torch.isfinite(tensor).all()):
            raise CheckpointError(f"{path}: weights hold NaN or infinite values ({name}); the run diverged or "
                                  "the file is damaged")
    try:
        agent.load_state_dict(tensors, strict=True)
    except RuntimeError as err:
        first = str(err).strip().splitlines()[-1].strip()[:200]
        raise CheckpointError(f"{path}: weights do not match the {spec.method} model its metadata describes "
                              f"({first}); the file is damaged") from None
    agent.to(device).eval()
    return agent, meta


@functools.lru_cache(maxsize=None)
def _task_spaces(env_id: str, obs_keys: tuple[str, ...]) -> tuple[tuple[int, ...], dict]:
    import gymnasium as gym

    env = gym.make(env_id, obs_keys=obs_keys)
    try:
        return tuple(env.action_space.shape), {k: tuple(env.observation_space[k].shape) for k in obs_keys}
    finally:
        env.close()


def check_fits_task(path, meta: dict) -> None:
    """The checkpoint's task exists here, and its actions and observations have that task's sizes
    (metadata naming another task than its weights were trained on fails here, not mid-episode)."""
    from m3l_eval.envs import UnknownTaskError, get_task

    try:
        task = get_task(meta["task"])
    except UnknownTaskError as err:
        raise CheckpointError(f"{path}: checkpoint of a task this m3l-eval does not have ({err})") from None
    obs = meta["obs_spec"]
    action_shape, shapes = _task_spaces(task.env_id, tuple(obs["keys"]))
    if action_shape != (obs["action_dim"],):
        raise CheckpointError(f"{path}: its policy outputs {obs['action_dim']} action values, but task "
                              f"{task.name!r} takes {list(action_shape)}; the metadata names the wrong task or "
                              "the file is damaged")
    for key, shape in (obs.get("shapes") or {}).items():
        if tuple(shape) != (obs["frame_stack"], *shapes[key]):
            raise CheckpointError(f"{path}: its policy reads {key} of shape {shape}, but task {task.name!r} gives "
                                  f"{[obs['frame_stack'], *shapes[key]]}; the metadata names the wrong task or "
                                  "the file is damaged")


def obs_to_torch(obs: dict[str, np.ndarray], keys, device="cpu") -> dict[str, torch.Tensor]:
    """Batches of stacked observations -> float tensors; uint8 images are scaled to [0, 1]."""
    out = {}
    for key in keys:
        value = torch.as_tensor(obs[key], device=device)
        out[key] = value.float().div_(255.0) if value.dtype == torch.uint8 else value.float()
    return out
