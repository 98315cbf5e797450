"""What a run was made of: package versions, git commit, task and asset digests."""

from __future__ import annotations

import functools
import hashlib
import platform
import subprocess
from importlib import metadata
from pathlib import Path

import m3l_eval

PACKAGES = ("m3l-eval", "mujoco", "gymnasium", "numpy", "scipy", "torch", "ray")


def _version(package: str) -> str | None:
    try:
        return metadata.version(package)
    except metadata.PackageNotFoundError:
        return None


def git_commit() -> str | None:
    root = Path(m3l_eval.__file__).resolve().parent.parent
    try:
        out = subprocess.run(["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True, text=True, timeout=5)
        dirty = subprocess.run(["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no"],
                               capture_output=True, text=True, timeout=5)
    except (OSError, subprocess.SubprocessError):
        return None
    if out.returncode != 0:
        return None
    return out.stdout.strip() + ("-dirty" if dirty.stdout.strip() else "")


# Files under m3l_eval/envs that do not define what a task is: the scripted experts are policies (their
# code is the built-in policies' version, evaluate/resume_checks.py), the oracles are diagnostics.
NOT_TASK_CODE = frozenset({"experts.py", "insertion_oracles.py"})


@functools.lru_cache(maxsize=1)
def task_asset_digest() -> str:
    """sha256 over the task code and assets (m3l_eval/envs, less NOT_TASK_CODE): a change to any task
    changes it. Read once per process (every run's provenance and every resume check asks for it; the
    files do not change under a running process)."""
    return folder_digest(Path(m3l_eval.__file__).resolve().parent / "envs")


def folder_digest(envs: Path) -> str:
    h = hashlib.sha256()
    for path in sorted(p for p in envs.rglob("*") if p.is_file() and p.suffix in (".py", ".xml", ".png", ".stl", ".obj")
                       and p.relative_to(envs).as_posix() not in NOT_TASK_CODE):
        h.update(str(path.relative_to(envs)).encode())
        h.update(path.read_bytes())
    return h.hexdigest()


def provenance(**extra) -> dict:
    return {
        "versions": {p: _version(p) for p in PACKAGES},
        "python": platform.python_version(),
        "platform": platform.platform(),
        "git_commit": git_commit(),
        "task_asset_digest": task_asset_digest(),
        **extra,
    }
