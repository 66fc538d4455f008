"""Keep freed host memory inside the process (glibc's allocator on Linux) for training.

A training step at 640x256 and batch 16 allocates and frees several GB of activations. glibc
serves every block above its mmap threshold (128 KiB to 32 MiB, adaptive) with a fresh
``mmap`` and unmaps it on ``free``, so each step faults all those pages in again and has the
kernel zero them: measured 0.5 to 1 million minor page faults and 1 to 3.5 s of kernel time
per step on this project's 2-core machine, a third of the step for the radar variants.
Serving large blocks from the heap instead (``M_MMAP_MAX`` 0) and never trimming it
(``M_TRIM_THRESHOLD``) lets the next step reuse the same pages: after one warm-up step the
faults drop to zero. The cost is that the process keeps its peak host memory until it
exits, which a training process does anyway. This is the same remedy as running PyTorch on
the CPU under jemalloc or tcmalloc, without a library to preload.

The setting is process-wide and cannot be undone by the program; loader worker processes
are not affected. Where the C library is not glibc nothing is changed.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import platform

_M_TRIM_THRESHOLD = -1  # glibc malloc.h
_M_MMAP_MAX = -4
_TRIM_NEVER = 2**31 - 1  # the largest value mallopt takes (an int)


def _glibc() -> ctypes.CDLL | None:
    """The C library where it is glibc on Linux, else None."""
    if platform.system() != "Linux" or platform.libc_ver()[0] != "glibc":
        return None
    name = ctypes.util.find_library("c")
    return ctypes.CDLL(name) if name is not None else None


def retain_freed_memory() -> bool:
    """Make glibc keep freed blocks for reuse instead of returning them to the kernel.

    Returns True where it took effect (glibc), False where nothing was changed.
    """
    libc = _glibc()
    if libc is None:
        return False
    return bool(libc.mallopt(_M_MMAP_MAX, 0)) and bool(libc.mallopt(_M_TRIM_THRESHOLD, _TRIM_NEVER))


def release_freed_memory() -> bool:
    """Return the heap's free pages to the kernel now (glibc's ``malloc_trim(0)``).

    A stage that builds large tables from many small pieces (a long drive's radar scans) leaves
    freed blocks below the mmap threshold in the heap, which glibc keeps; the resident set then
    stays at the stage's peak for the rest of the run. Returns True where it took effect (glibc
    released something or had nothing to release), False where nothing was done. Harmless, and
    a no-op in a process that called :func:`retain_freed_memory` (the trim threshold is never).
    """
    libc = _glibc()
    if libc is None:
        return False
    libc.malloc_trim(0)
    return True


__all__ = ["release_freed_memory", "retain_freed_memory"]
