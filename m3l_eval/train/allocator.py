"""Keep freed memory in the process during training, so the update does not page-fault its way
through every minibatch.

glibc serves each allocation above 32 MiB (a minibatch of stacked images as floats: 100 MB on the egg)
with a fresh `mmap` and hands it back on free, so every minibatch touches new pages: measured on the
egg's 512-row update, `uint8 -> float` of the images took 96 ms into a new tensor and 15 ms into one
already touched, and the whole minibatch ran ~15 % faster with the setting below (same process, same
inputs). Same computation, same numbers: only where the memory comes from changes. PyTorch's CPU
tuning guide gets the same effect by preloading jemalloc or tcmalloc; this needs nothing installed.
`M3L_KEEP_FREED_MEMORY=0` leaves the allocator alone.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import os
import sys

_M_TRIM_THRESHOLD, _M_MMAP_MAX = -1, -4  # glibc's mallopt parameters (malloc.h)
_NEVER_TRIM = 2 ** 31 - 1  # bytes of free memory at the heap's top before glibc returns it (an int)


def keep_freed_memory() -> bool:
    """Serve large allocations from the heap and keep what is freed there, in this process (glibc
    only; elsewhere, or with M3L_KEEP_FREED_MEMORY=0, nothing changes). Returns whether it applied.
    Later allocations only: call it before the rollout buffers and the model's first update."""
    if os.environ.get("M3L_KEEP_FREED_MEMORY", "1") == "0" or not sys.platform.startswith("linux"):
        return False
    name = ctypes.util.find_library("c")
    if name is None:
        return False
    try:
        libc = ctypes.CDLL(name)
        mallopt = libc.mallopt
    except (OSError, AttributeError):  # not glibc (musl has no mallopt)
        return False
    mallopt.argtypes, mallopt.restype = (ctypes.c_int, ctypes.c_int), ctypes.c_int
    return bool(mallopt(_M_MMAP_MAX, 0)) and bool(mallopt(_M_TRIM_THRESHOLD, _NEVER_TRIM))
