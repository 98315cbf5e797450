"""Policies built by Python code the user names, run through the same protocols as any checkpoint.

`--policy package.module:factory` imports `package.module` and calls `factory()`; options follow a
third colon, `package.module:factory:gain=0.5,name=left`, and are passed as keyword arguments (each
value read as a Python literal when it is one -- `0.5`, `3`, `true`, `none`, `[1, 2]` -- else as the
text itself). An installed package can register a short name in the `m3l_eval.policies` entry-point
group (pyproject: `[project.entry-points."m3l_eval.policies"] my-policy = "my_pkg.policies:make"`),
used as `--policy my-policy` or `--policy my-policy:gain=0.5`. A module not installed is looked up
in the current directory too (after everything installed, so it never shadows a package).

This runs the user's own code, by their explicit choice on the command line; nothing read from a
checkpoint file ever names code to import.

The factory returns a policy (`m3l_eval.evaluate.policies`): an object with `act(obs, active,
deterministic, rngs)`, and optionally `info` (a `PolicyInfo`) and `bind(envs)`. One without `info`
reads image and touch stacked over one frame, runs on the protocol's (or `--task`'s) task, and is
grouped as method `--method` (default: the entry point's name, or `module:factory`) and training
seed `--seed` (default 0). Its results are keyed by the reference itself (`python:` plus the
canonical reference): give the policy an `info.digest` that changes with its weights (a file hash,
a version) so that a changed policy is not taken for the one already stored.
"""

from __future__ import annotations

import ast
import importlib
import os
import re
import sys

import numpy as np

from m3l_eval.evaluate.policies import OBSERVATION_MODES, Policy, PolicyInfo, PolicyRunError

ENTRY_POINT_GROUP = "m3l_eval.policies"
_DOTTED = re.compile(r"[A-Za-z_][A-Za-z0-9_]*(\.[A-Za-z_][A-Za-z0-9_]*)*\Z")
_OPTION_START = re.compile(r",(?=\s*[A-Za-z_][A-Za-z0-9_]*\s*=)")


def _load_error(message: str):
    from m3l_eval.evaluate.loading import PolicyLoadError

    return PolicyLoadError(message)


def _one_line(err: BaseException) -> str:
    text = " ".join(str(err).split())
    return f"{type(err).__name__}: {text}" if text else type(err).__name__


def installed_entry_points() -> dict:
    """Name -> EntryPoint of the `m3l_eval.policies` group (the first of a name wins)."""
    from importlib.metadata import entry_points

    found: dict = {}
    for point in entry_points(group=ENTRY_POINT_GROUP):
        found.setdefault(point.name, point)
    return found


def looks_like_python_reference(ref: str) -> bool:
    head, sep, rest = ref.partition(":")
    if head in installed_entry_points():
        return True
    return bool(sep) and bool(_DOTTED.match(head)) and bool(_DOTTED.match(rest.partition(":")[0]))


def parse_options(text: str, ref: str) -> dict:
    """`a=1,b=text,c=[1, 2]` -> keyword arguments (Python literals where they parse, else strings)."""
    kwargs: dict = {}
    if not text.strip():
        return kwargs
    for item in _OPTION_START.split(text):
        key, sep, value = item.partition("=")
        key = key.strip()
        if not sep or not key.isidentifier():
            raise _load_error(f"--policy {ref!r}: option {item!r} is not NAME=VALUE; write options as "
                              f"FACTORY:NAME=VALUE,NAME=VALUE (e.g. my_pkg.policies:make:gain=0.5,frames=4)")
        if key in kwargs:
            raise _load_error(f"--policy {ref!r}: option {key!r} is given twice; give it once")
        kwargs[key] = _literal(value.strip())
    return kwargs


def _literal(text: str):
    lowered = text.lower()
    if lowered in ("true", "false"):
        return lowered == "true"
    if lowered in ("none", "null"):
        return None
    try:
        return ast.literal_eval(text)  # literals only: never evaluates code
    except (ValueError, SyntaxError, MemoryError, RecursionError):
        return text


def _import(module: str, ref: str):
    here = os.getcwd()
    if here not in sys.path and "" not in sys.path:
        sys.path.append(here)  # last: a local file never shadows an installed package
    try:
        return importlib.import_module(module)
    except ModuleNotFoundError as err:
        if err.name and (module == err.name or module.startswith(err.name + ".")):
            raise _load_error(f"--policy {ref!r}: no module {module!r} (neither installed nor in {here}); "
                              f"install its package, or run m3l-eval from the folder that holds "
                              f"{module.split('.')[0]}.py") from None
        raise _load_error(f"--policy {ref!r}: importing {module!r} failed ({_one_line(err)}); "
                          f"install what it needs") from None
    except Exception as err:  # the user's module raised while it was imported
        raise _load_error(f"--policy {ref!r}: importing {module!r} raised {_one_line(err)}; mend that module") from None


def _attribute(module, path: str, ref: str):
    target = module
    for part in path.split("."):
        if not hasattr(target, part):
            callables = sorted(n for n in dir(module) if not n.startswith("_") and callable(getattr(module, n, None)))
            shown = ", ".join(callables[:12]) + (", ..." if len(callables) > 12 else "")
            raise _load_error(f"--policy {ref!r}: module {module.__name__!r} has no {path!r}; "
                              f"its callables: {shown or 'none'}")
        target = getattr(target, part)
    return target


def _resolve(ref: str):
    """(factory, options text, default method label, canonical reference, distribution) of a reference."""
    head, _, rest = ref.partition(":")
    point = installed_entry_points().get(head)
    if point is not None:
        try:
            factory = point.load()
        except Exception as err:
            raise _load_error(f"--policy {ref!r}: the entry point {head!r} of group {ENTRY_POINT_GROUP!r} "
                              f"({point.value}) does not load ({_one_line(err)}); reinstall its package") from None
        dist = getattr(point, "dist", None)
        version = f"{dist.name}=={dist.version}" if dist is not None else None
        return factory, rest, head, f"entry-point:{head}", version
    factory_path, _, options = rest.partition(":")
    factory = _attribute(_import(head, ref), factory_path, ref)
    return factory, options, f"{head}:{factory_path}", f"{head}:{factory_path}", None


def load_python_policy(ref: str, options) -> Policy:
    """Build the policy `ref` names (see the module docstring); one-line PolicyLoadError otherwise."""
    factory, option_text, label, canonical, version = _resolve(ref)
    kwargs = parse_options(option_text, ref)
    if not callable(factory):
        raise _load_error(f"--policy {ref!r}: {label} is a {type(factory).__name__}, not a callable; "
                          f"name a function or class that returns a policy")
    try:
        made = factory(**kwargs)
    except Exception as err:  # the user's factory refused its options, or failed
        raise _load_error(f"--policy {ref!r}: {label}({', '.join(f'{k}={v!r}' for k, v in kwargs.items())}) "
                          f"raised {_one_line(err)}; mend the options or the factory") from None
    if not callable(getattr(made, "act", None)):
        raise _load_error(f"--policy {ref!r}: {label} returned a {type(made).__name__}, which has no "
                          f"act(obs, active, deterministic, rngs) method; return a policy (see the README, "
                          f"'Evaluate your own policy')")
    canonical = canonical + "".join(f":{k}={kwargs[k]!r}" for k in sorted(kwargs))
    info = _info(made, ref, label, canonical, version, options)
    return ExternalPolicy(made, info, ref)


def _info(made, ref: str, label: str, canonical: str, version: str | None, options) -> PolicyInfo:
    from dataclasses import replace

    extra = {"reference": ref, **({"package": version} if version else {})}
    info = getattr(made, "info", None)
    if info is None:
        labels = {"method": "option" if options.method else "default",
                  "training_seed": "option" if options.training_seed is not None else "default"}
        return PolicyInfo(task=None, method=options.method or label,
                          training_seed=options.training_seed if options.training_seed is not None else 0,
                          digest=f"python:{canonical}" + (f"@{version}" if version else ""),
                          obs_keys=("image", "tactile"), frame_stack=1, source=ref,
                          extra={**extra, "labels": labels})
    if not isinstance(info, PolicyInfo):
        raise _load_error(f"--policy {ref!r}: the policy's info is a {type(info).__name__}, not a "
                          f"m3l_eval.evaluate.policies.PolicyInfo; build it with PolicyInfo(...)")
    problem = info_problem(info)
    if problem:
        raise _load_error(f"--policy {ref!r}: the policy's info: {problem}")
    return replace(info, source=info.source or ref, digest=info.digest or f"python:{canonical}",
                   extra={**extra, "labels": {"method": "policy", "training_seed": "policy"}, **info.extra})


def info_problem(info: PolicyInfo) -> str | None:
    """What is wrong with a policy's declared info, or None."""
    from m3l_eval.envs import UnknownTaskError, get_task
    from m3l_eval.envs.base import OBS_KEYS

    if info.task is not None:
        try:
            get_task(info.task)
        except UnknownTaskError as err:
            return f"task: {err}"
    if not isinstance(info.method, str) or not info.method.strip():
        return f"method must be a non-empty name, got {info.method!r}"
    if not isinstance(info.training_seed, (int, np.integer)) or isinstance(info.training_seed, bool) \
            or info.training_seed < 0:
        return f"training_seed must be a non-negative int, got {info.training_seed!r}"
    keys = tuple(info.obs_keys)
    if set(keys) - set(OBS_KEYS) or len(set(keys)) != len(keys):
        return f"obs_keys must be distinct keys of {OBS_KEYS} (or empty), got {keys}"
    if not isinstance(info.frame_stack, (int, np.integer)) or info.frame_stack < 1:
        return f"frame_stack must be an int >= 1, got {info.frame_stack!r}"
    if info.observations not in OBSERVATION_MODES:
        return f"observations must be one of {', '.join(OBSERVATION_MODES)}, got {info.observations!r}"
    if info.observations == "raw" and info.frame_stack != 1:
        return "raw observations come one frame at a time: use frame_stack=1, or observations='stacked'"
    if not isinstance(info.digest, str):
        return f"digest must be a string, got {type(info.digest).__name__}"
    return None


class ExternalPolicy(Policy):
    """A user's policy, with its failures turned into one-line errors and its actions checked."""

    def __init__(self, inner, info: PolicyInfo, ref: str):
        self.inner, self.info, self.ref = inner, info, ref
        self._shapes: list[tuple[int, ...]] = []

    def _call(self, what: str, method, *args):
        try:
            return method(*args)
        except PolicyRunError:
            raise
        except Exception as err:  # the user's code: one line that names it, the cause kept for debugging
            raise PolicyRunError(f"policy {self.ref!r}: its {what}() raised {_one_line(err)}") from err

    def bind(self, envs) -> None:
        self._shapes = [tuple(env.action_space.shape) for env in envs]
        bind = getattr(self.inner, "bind", None)
        if callable(bind):
            self._call("bind", bind, envs)

    def act(self, obs, active, deterministic, rngs):
        actions = self._call("act", self.inner.act, obs, active, deterministic, rngs)
        try:
            actions = np.asarray(actions)
        except (TypeError, ValueError) as err:
            raise PolicyRunError(f"policy {self.ref!r}: act() returned {type(actions).__name__}, not an array "
                                 f"({_one_line(err)})") from None
        shape = self._shapes[int(active[0])] if self._shapes else actions.shape[1:]
        if actions.shape != (len(active), *shape) or not np.issubdtype(actions.dtype, np.number):
            raise PolicyRunError(f"policy {self.ref!r}: act() returned {actions.dtype} actions of shape "
                                 f"{actions.shape} for {len(active)} episode(s); return numbers of shape "
                                 f"{(len(active), *shape)} (one row per row of obs)")
        if not np.all(np.isfinite(actions)):
            raise PolicyRunError(f"policy {self.ref!r}: act() returned non-finite actions (nan or inf); "
                                 f"return finite actions")
        return actions
