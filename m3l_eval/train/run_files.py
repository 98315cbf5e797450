"""The files of one training run, named from its checkpoint path: the one place that knows them.

`<stem>.safetensors` (the last weights), `<stem>.best.safetensors` (the best-evaluated weights),
`<stem>.train-state.safetensors` (what --resume needs besides the weights) and `<stem>.curve.csv`
(the learning curve); `<stem>.lock` only while a process trains it (train/run_lock.py). Given the best
file, the same run's files. Pathlib only, so the report
package can use it without importing the training loop.
"""

from __future__ import annotations

from pathlib import Path

SUFFIX, BEST, STATE = ".safetensors", ".best.safetensors", ".train-state.safetensors"


def run_stem(path: Path) -> str:
    """The run's name: the file name without `.safetensors` and without a best file's `.best`."""
    stem = path.name[: -len(SUFFIX)] if path.name.endswith(SUFFIX) else path.name
    return stem[: -len(".best")] if stem.endswith(".best") else stem


def paths_for(out: Path) -> dict[str, Path]:
    """The files of the run whose checkpoint is `out`: its training state (for --resume), its learning
    curve, and its best-evaluated checkpoint. Given that best checkpoint, the same run's files."""
    out = Path(out)
    stem = run_stem(out)
    return {"checkpoint": out, "state": out.with_name(stem + STATE), "curve": out.with_name(stem + ".curve.csv"),
            "best": out.with_name(stem + BEST)}


def lock_path(out: Path) -> Path:
    """The lock a process holds while it trains the run at `out`; not a file of the run's results."""
    out = Path(out)
    return out.with_name(run_stem(out) + ".lock")


def run_files_in_the_way(out: Path, resume: bool) -> str | None:
    """Why training at `out` would overwrite or mix with files already there, as a sentence with the
    way out, or None. A fresh run may not start where any file of a run lies (its best checkpoint
    and curve exist before its first checkpoint does); a resume needs the checkpoint itself, and
    does not start afresh on top of another run's best file or curve."""
    out = Path(out)
    paths = paths_for(out)
    present = [p.name for p in paths.values() if p.exists() or p.is_symlink()]
    if not present:
        return None
    if paths["checkpoint"].exists():
        if resume:
            return None
        return f"{out} exists; pass --resume to continue that run, or give another --out for a new one"
    names, them, exist = ", ".join(present), *(("it", "exists") if len(present) == 1 else ("them", "exist"))
    if resume:
        return (f"nothing to resume at {out}: its checkpoint is missing, but {names} of a run there {exist} (is it still "
                f"training, or was its checkpoint moved?); give another --out, or move {them} away")
    return (f"{names} of a run at {out} {exist} (its checkpoint not yet: is it still training, or was the checkpoint "
            f"moved?) and a new run would overwrite {them}; give another --out, or move {them} away")
