"""Turn a `--policy` argument into a Policy.

A reference is, in this order:
  a built-in name (`expert`, `random`, optionally `NAME:TASK`);
  a file: a checkpoint of this toolkit (`.safetensors`; formats register a loader for their
    suffix), or a stable-baselines3 model (`.zip`, see `m3l_eval.evaluate.sb3`);
  a name registered by an installed package in the `m3l_eval.policies` entry-point group, or
    `package.module:factory`, either with options `:NAME=VALUE,...` (see `m3l_eval.evaluate.external`).
Loading a file never runs code from it: checkpoints hold tensors and JSON, and an SB3 zip is rebuilt
from its plain fields unless `PolicyOptions.trust_pickle` (`--trust-pickle`) says to unpickle it. A
Python reference runs the code it names, by the user's choice.

`PolicyOptions` travel with every chunk to the workers, so each loads the policy the same way:
`method` and `training_seed` label the policies whose files record none (SB3 zips record a seed only
when one was given to the algorithm; a Python policy without `info` records neither).

Dependency direction: `m3l_eval.train` imports `m3l_eval.evaluate` (PPO's periodic evaluation runs
the episode runner, the model card runs a sweep), never the other way at import. The loaders of the
toolkit's own file formats are registered here, once, at import, so every error that lists the
formats lists them all; the checkpoint loader imports `m3l_eval.train.policy` (training owns the
checkpoint format it writes) only when a checkpoint is loaded, so importing evaluation never
imports training, torch or the models.
"""

from __future__ import annotations

import glob
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

from m3l_eval.evaluate.policies import BUILTINS, Policy


class PolicyLoadError(ValueError):
    """A --policy argument names nothing loadable; the message says what to pass instead."""


@dataclass(frozen=True)
class PolicyOptions:
    """How to load policies beyond their reference; the same for every policy of one command."""

    trust_pickle: bool = False  # SB3 zips: load with SB3's own loader, which unpickles (runs code from the file)
    method: str | None = None  # method label for policies that record none
    training_seed: int | None = None  # training seed for policies that record none


POLICY_LOADERS: dict[str, Callable[[Path], Policy]] = {}


def register_policy_loader(suffix: str, loader: Callable[[Path], Policy]) -> None:
    POLICY_LOADERS[suffix] = loader


def _load_checkpoint(path: Path) -> Policy:
    """A checkpoint of this toolkit; training, which writes the format, reads it (imported here, on use)."""
    from m3l_eval.train.policy import load_checkpoint_file

    return load_checkpoint_file(path)


register_policy_loader(".safetensors", _load_checkpoint)


def _builtin(ref: str) -> tuple[str, str | None] | None:
    name, _, task = ref.partition(":")
    return (name, task or None) if name in BUILTINS else None


def is_builtin(ref: str) -> bool:
    return _builtin(ref) is not None


def load_policy(ref: str, *, task: str | None = None, options: PolicyOptions | None = None) -> Policy:
    """The policy `ref` names. `task`: the task it will run on, for formats that do not record one
    (SB3 zips need it to rebuild their spaces); the others ignore it."""
    options = options or PolicyOptions()
    builtin = _builtin(ref)
    if builtin is not None:
        name, builtin_task = builtin
        return BUILTINS[name](builtin_task)
    path = Path(ref)
    if path.is_file():
        return _load_file(path, task, options)
    from m3l_eval.evaluate.external import installed_entry_points, load_python_policy, looks_like_python_reference

    if looks_like_python_reference(ref):
        return load_python_policy(ref, options)
    names = sorted(installed_entry_points())
    raise PolicyLoadError(
        f"no policy {ref!r}: give a checkpoint file (.safetensors, or a stable-baselines3 .zip; globs allowed), "
        f"a built-in ({', '.join(sorted(BUILTINS))}, optionally NAME:TASK), package.module:factory[:NAME=VALUE,...], "
        f"or an installed policy name ({', '.join(names) if names else 'none installed in group m3l_eval.policies'})")


def _load_file(path: Path, task: str | None, options: PolicyOptions) -> Policy:
    if path.suffix == ".zip":
        from m3l_eval.evaluate.sb3 import load_sb3_policy

        return load_sb3_policy(path, task, options)
    loader = POLICY_LOADERS.get(path.suffix)
    if loader is None:
        known = ", ".join(sorted({*POLICY_LOADERS, ".zip"}))
        raise PolicyLoadError(f"{path}: no loader for '{path.suffix}' files (policy files: {known})")
    return loader(path)


def _python_reference(arg: str) -> bool:
    if Path(arg).exists():
        return False
    from m3l_eval.evaluate.external import looks_like_python_reference

    return looks_like_python_reference(arg)


def expand_policy_args(args: list[str]) -> list[str]:
    """Expand globs; keep built-in names and Python references; refuse a pattern that matches nothing."""
    refs: list[str] = []
    for arg in args:
        if _builtin(arg) is not None or _python_reference(arg):
            refs.append(arg)
            continue
        matches = sorted(glob.glob(arg)) if glob.has_magic(arg) else [arg]
        if not matches:
            raise PolicyLoadError(f"--policy {arg!r} matches no file")
        refs.extend(matches)
    seen, unique = set(), []
    for ref in refs:
        if ref not in seen:
            seen.add(ref)
            unique.append(ref)
    return unique
