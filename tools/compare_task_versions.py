"""Learning curves of the same configuration and seed on two versions of a task, in one figure.

One panel per method; in each, one group per checkpoint's task (v0 against v1): the mean-action
evaluations (solid, with their interval) and the training episodes' success (sampled, dashed), as
the model cards draw them. Only the checkpoints' curve CSVs are read.

    python tools/compare_task_versions.py policies/insertion-m3l-s8.safetensors \
        training/insertion_v1-m3l-s8.safetensors policies/insertion-e2e-s4.safetensors \
        training/insertion_v1-e2e-s4.safetensors --out docs/figures/insertion_v0_v1_curves.png
"""

from __future__ import annotations

import argparse
from pathlib import Path

import pandas as pd

from m3l_eval.report import plots
from m3l_eval.report.learning import curve_path_for
from m3l_eval.train.checkpoint import read_metadata


def curve_rows(checkpoint: Path) -> pd.DataFrame:
    meta = read_metadata(checkpoint)
    rows = pd.read_csv(curve_path_for(str(checkpoint)))
    return rows.assign(task=meta["task"], method=meta["method"], training_seed=meta["training_seed"],
                       variant=f"task {meta['task']}", source=str(checkpoint))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("checkpoints", nargs="+", type=Path)
    parser.add_argument("--out", required=True, type=Path, help="PNG (a CSV of the drawn rows is written beside it)")
    parser.add_argument("--max-steps", type=int, default=None, help="draw steps up to this count only")
    args = parser.parse_args()
    rows = pd.concat([curve_rows(c) for c in args.checkpoints], ignore_index=True)
    if args.max_steps:
        rows = rows[rows["env_steps"] <= args.max_steps]
    # Figures carry no title (their captions do): this one is the same configuration and seed on each task
    # version; solid: mean-action evaluations, dashed: training episodes, sampled.
    fig = plots.plot_learning_curves(rows, panels="method")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=120, bbox_inches="tight")
    rows.to_csv(args.out.with_suffix(".csv"), index=False)
    print(f"wrote {args.out} and {args.out.with_suffix('.csv')}")


if __name__ == "__main__":
    main()
