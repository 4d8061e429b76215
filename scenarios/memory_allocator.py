"""Keeping freed large blocks in the process: glibc's malloc tuned for many same-sized temporaries.

A refinement pass allocates several (B, K, Q) float tensors (8 MB each at 64 candidates) and frees
them again. glibc serves blocks above its mmap threshold (128 kB at first, raised only as such
blocks are freed) with fresh mmap calls and returns the top of the heap to the system beyond its
trim threshold, so the same 8 MB are page-faulted in again at every pass. Raising both thresholds
keeps those blocks in the heap for reuse. The values change no result, only where memory comes
from; the README's "Latency" gives the refiners' times before and after (the pick stages and
training measured no change). PyTorch's CPU tuning guide recommends a caching allocator (jemalloc or
tcmalloc through LD_PRELOAD) for the same reason; ``mallopt`` gets the same effect without a
preload or a new dependency.
"""
from __future__ import annotations

import ctypes
import ctypes.util
import sys

M_TRIM_THRESHOLD = -1
M_MMAP_THRESHOLD = -3
MMAP_THRESHOLD_BYTES = 64 << 20
"""Blocks up to this size come from the heap (glibc's own dynamic ceiling is 32 MB)."""
TRIM_THRESHOLD_BYTES = 256 << 20
"""Free memory kept at the top of the heap before it is returned to the system."""

_done = False


def keep_freed_blocks() -> bool:
    """Raise glibc's mmap and trim thresholds for this process (once); False where there is no glibc."""
    global _done
    if _done:
        return True
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        mallopt = libc.mallopt
    except (OSError, AttributeError):
        return False
    _done = bool(mallopt(M_MMAP_THRESHOLD, MMAP_THRESHOLD_BYTES)) and bool(mallopt(M_TRIM_THRESHOLD, TRIM_THRESHOLD_BYTES))
    return _done
