"""Torch's intra-op thread count for a block of work, then the caller's count back.

Some of torch's float results depend on the count, not only the speed: orthogonal init (a QR) draws
other bits under 1 and 2 threads. A block that must give the same numbers everywhere runs under a
count of its own, never the machine's default (its core count) or whatever the caller last set.
"""

from __future__ import annotations

import contextlib


@contextlib.contextmanager
def torch_threads(count: int):
    try:
        import torch
    except ImportError:  # pragma: no cover - torch is a dependency; a policy without it needs no threads
        yield
        return
    before = torch.get_num_threads()
    torch.set_num_threads(count)
    try:
        yield
    finally:
        torch.set_num_threads(before)
