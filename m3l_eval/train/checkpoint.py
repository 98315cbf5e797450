"""Checkpoints: one safetensors file per policy, tensors plus JSON metadata. Nothing is unpickled.

Metadata (all strings, in the safetensors header): format, format_version, task, method,
training_seed, env_steps, wall_time_s, train_config, model_spec, obs_spec, versions, created, and
for a checkpoint picked by its evaluations (the run's `<stem>.best.safetensors`) `selection`: the
evaluation that picked it (success rate, mean return, episodes, first seed, step).
The file's sha256 is the policy digest the results store groups episodes by.
"""

from __future__ import annotations

import hashlib
import json
import os
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np
import torch
from safetensors import SafetensorError
from safetensors.torch import load_file, save_file

from m3l_eval.models import Agent, ModelSpec, get_method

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


def read_metadata(path) -> dict:
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"{path}: no such checkpoint file")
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
            meta[key] = json.loads(raw[key])
    meta["training_seed"] = int(raw["training_seed"])
    meta["env_steps"] = int(raw["env_steps"])
    meta["wall_time_s"] = float(raw.get("wall_time_s", 0.0))
    return meta


def model_spec_from(meta: dict) -> ModelSpec:
    spec = dict(meta["model_spec"])
    spec["stem_widths"] = tuple(spec["stem_widths"])
    spec["hidden"] = tuple(spec["hidden"])
    return ModelSpec(**spec)  # `encoder` (the frozen method's ViT config) stays a plain dict


def load_agent(path, expect_task: str | None = None, device: str = "cpu") -> tuple[Agent, dict]:
    meta = read_metadata(path)
    if expect_task is not None and meta["task"] != expect_task:
        raise CheckpointError(f"{path}: checkpoint is for task {meta['task']!r}, not {expect_task!r}")
    spec = model_spec_from(meta)
    agent = get_method(spec.method).build(spec)
    tensors = load_file(str(path), device=device)
    missing, unexpected = agent.load_state_dict(tensors, strict=False)
    if missing or unexpected:
        raise CheckpointError(f"{path}: weights do not match the {spec.method} model "
                              f"(missing {sorted(missing)[:3]}, unexpected {sorted(unexpected)[:3]})")
    agent.to(device).eval()
    return agent, meta


def obs_to_torch(obs: dict[str, np.ndarray], keys, device="cpu") -> dict[str, torch.Tensor]:
    """Batches of stacked observations -> float tensors; uint8 images are scaled to [0, 1]."""
    out = {}
    for key in keys:
        value = torch.as_tensor(obs[key], device=device)
        out[key] = value.float().div_(255.0) if value.dtype == torch.uint8 else value.float()
    return out
