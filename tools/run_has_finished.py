#!/usr/bin/env python
"""Exit 0 when the training checkpoint named has run its whole budget (env steps >= its configured
total steps), 1 when it has not or cannot be read. The campaign scripts' test of a finished run."""

import sys

from m3l_eval.train.checkpoint import CheckpointError, read_metadata

try:
    meta = read_metadata(sys.argv[1])
except (CheckpointError, OSError, IndexError):
    sys.exit(1)
sys.exit(0 if meta["env_steps"] >= meta["train_config"]["total_steps"] else 1)
