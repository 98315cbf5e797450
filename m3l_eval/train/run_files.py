"""The files of one training run, named from its checkpoint path: the one place that knows them.

`<stem>.safetensors` (the last weights), `<stem>.best.safetensors` (the best-evaluated weights),
`<stem>.train-state.safetensors` (what --resume needs besides the weights) and `<stem>.curve.csv`
(the learning curve). Given the best file, the same run's files. Pathlib only, so the report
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
