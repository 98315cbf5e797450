"""What a resumed sweep compares with the episodes it adds to: simulator, task assets, built-ins.

A store keys an episode by policy, task, protocol, cell and seed, so a sweep resumed after MuJoCo
was upgraded, a task's code or assets changed (`task_asset_digest`, over m3l_eval/envs) or a
built-in policy's code changed would mix episodes of two simulations under one label and skip the
seeds already stored. Each run records these in its provenance; before resuming onto stored
episodes a sweep compares them with this installation's and refuses, in one line, unless asked to
mix them (`allow_provenance_change`). Runs that recorded none of a field (older stores) are not
judged on it, except that built-in policies fall back to the m3l-eval version.

A checkpoint records the MuJoCo it was trained with: when it differs from the installed one the
policy may behave otherwise than its model card says, and one line names it (nothing is refused).
"""

from __future__ import annotations

import hashlib
import inspect
import json
from functools import lru_cache
from importlib import metadata
from pathlib import Path
from typing import Callable

from m3l_eval.evaluate.protocol import ProtocolError


class ProvenanceMismatchError(ProtocolError):
    """Stored episodes were made with another simulator, task assets or built-in policy version."""


def _version(package: str) -> str | None:
    try:
        return metadata.version(package)
    except metadata.PackageNotFoundError:
        return None


@lru_cache(maxsize=1)
def builtin_policy_version() -> str:
    """sha256 over the code of the built-in policies (`expert`, `random`) and the scripted experts:
    it changes when what a built-in does can change (the tasks themselves are the asset digest's)."""
    from m3l_eval.envs import experts
    from m3l_eval.evaluate.policies import BUILTINS

    h = hashlib.sha256()
    h.update(Path(inspect.getsourcefile(experts)).read_bytes())
    for name in sorted(BUILTINS):
        h.update(name.encode())
        h.update(inspect.getsource(BUILTINS[name]).encode())
    return h.hexdigest()


def current_fields(builtin: bool) -> dict:
    """This installation's values of what is compared: MuJoCo, the task-asset digest and, for a
    built-in policy, its version (and the m3l-eval version, the older stores' stand-in)."""
    from m3l_eval.store.provenance import task_asset_digest

    out = {"mujoco": _version("mujoco"), "task_asset_digest": task_asset_digest()}
    if builtin:
        out["builtin_policy_version"] = builtin_policy_version()
        out["m3l-eval"] = _version("m3l-eval")
    return out


def _stored_fields(provenance: dict, builtin: bool) -> dict:
    versions = provenance.get("versions") if isinstance(provenance.get("versions"), dict) else {}
    out = {"mujoco": versions.get("mujoco"), "task_asset_digest": provenance.get("task_asset_digest")}
    if builtin:
        out["builtin_policy_version"] = provenance.get("builtin_policy_version")
        out["m3l-eval"] = versions.get("m3l-eval")
    return out


def _differences(stored: dict, now: dict) -> list[str]:
    what = []
    if stored.get("mujoco") and now.get("mujoco") and stored["mujoco"] != now["mujoco"]:
        what.append(f"MuJoCo {stored['mujoco']} (installed: {now['mujoco']})")
    if stored.get("task_asset_digest") and stored["task_asset_digest"] != now.get("task_asset_digest"):
        what.append(f"other task code or assets (task-asset digest {stored['task_asset_digest'][:12]}, now "
                    f"{str(now.get('task_asset_digest'))[:12]})")
    if "builtin_policy_version" in now:
        if stored.get("builtin_policy_version"):
            if stored["builtin_policy_version"] != now["builtin_policy_version"]:
                what.append(f"another built-in policy version ({stored['builtin_policy_version'][:12]}, now "
                            f"{now['builtin_policy_version'][:12]})")
        elif stored.get("m3l-eval") and stored["m3l-eval"] != now.get("m3l-eval"):
            what.append(f"the built-in policies of m3l-eval {stored['m3l-eval']} (installed: {now.get('m3l-eval')})")
    return what


def check_resume_provenance(store, protocol: str, policy_digest: str, task: str, deterministic: bool, ref: str,
                            builtin: bool, allow: bool = False) -> list[str]:
    """Compare the runs that stored this policy's episodes of `protocol` on `task` with this
    installation. Returns what differs (one phrase each); raises ProvenanceMismatchError, one line,
    when something does and `allow` is False."""
    runs = store.episode_runs(protocol, policy_digest, task, deterministic)
    if not runs:
        return []
    now = current_fields(builtin)
    found: dict[str, int] = {}
    for _, text, count in runs:
        try:
            provenance = json.loads(text) if text else {}
        except ValueError:
            provenance = {}
        if not isinstance(provenance, dict):
            provenance = {}
        for phrase in _differences(_stored_fields(provenance, builtin), now):
            found[phrase] = found.get(phrase, 0) + count
    if found and not allow:
        episodes = max(found.values())
        raise ProvenanceMismatchError(
            f"{store.path} holds {episodes} episode{'s' if episodes != 1 else ''} of protocol {protocol!r} for {ref} "
            f"on {task} made with {'; '.join(found)}: resuming would mix two simulations under one label; give a new "
            f"--store to keep them apart")
    return list(found)


def note_checkpoint_versions(ref: str, log: Callable[[str], None]) -> None:
    """One line when the checkpoint `ref` was trained with another MuJoCo than the installed one."""
    path = Path(ref)
    if path.suffix != ".safetensors" or not path.is_file():
        return
    try:
        from m3l_eval.train.checkpoint import read_metadata

        recorded = read_metadata(path).get("versions", {}).get("mujoco")
    except Exception:  # noqa: BLE001  (loading already judged the file; a note must not fail a sweep)
        return
    installed = _version("mujoco")
    if recorded and installed and recorded != installed:
        log(f"{ref}: trained with MuJoCo {recorded}, MuJoCo {installed} is installed: it may not act as its model "
            f"card says (check it with m3l-eval card)")
