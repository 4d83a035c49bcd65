"""Large arrays go back to the operating system when they are freed (glibc only).

glibc's malloc serves a block from its heap unless it is larger than the mmap threshold,
and that threshold rises (up to 32 MiB) each time a block mapped on its own is freed.
After the first large temporaries of a step, the per-particle arrays of a run at 10^6
particles (8 and 16 MB) therefore come from the heap, whose freed holes are not returned:
the run's resident memory grew by 0.25 GiB that way (benchmarks/peak_memory.py). A fixed
threshold of ``MMAP_THRESHOLD`` bytes keeps every block above it mapped on its own and
unmapped when freed. Below it nothing changes: at 14,000 particles the largest pair array
is 1.6 MB and stays on the heap as before, and the heap keeps up to ``TRIM_THRESHOLD``
bytes of free memory at its top for the next step's temporaries. The user's own
``MALLOC_MMAP_THRESHOLD_`` (glibc's environment variable) wins; elsewhere than glibc
this does nothing.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import os

#: blocks above this many bytes are mapped on their own (and unmapped when freed)
MMAP_THRESHOLD = 4 * 2**20
#: free memory at the top of the heap kept for the next allocations, bytes (a fixed mmap
#: threshold also fixes the trim threshold, at 128 KiB by default: every freed temporary
#: of a step at 14,000 particles would then be given back and faulted in again, which
#: made the PPE coefficients five times slower)
TRIM_THRESHOLD = 32 * 2**20
#: glibc's mallopt parameter numbers
_M_TRIM_THRESHOLD = -1
_M_MMAP_THRESHOLD = -3

_done: bool | None = None


def release_large_blocks(threshold: int = MMAP_THRESHOLD) -> bool:
    """Fix glibc's mmap threshold at ``threshold`` bytes (once per process); returns
    whether the allocator took it (False off glibc, or when the user set
    ``MALLOC_MMAP_THRESHOLD_``)."""
    global _done
    if _done is not None:
        return _done
    _done = False
    if "MALLOC_MMAP_THRESHOLD_" in os.environ:
        return _done
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        mallopt = libc.mallopt
    except (OSError, AttributeError):  # not glibc
        return _done
    mallopt.argtypes = [ctypes.c_int, ctypes.c_int]
    mallopt.restype = ctypes.c_int
    _done = bool(mallopt(_M_MMAP_THRESHOLD, int(threshold))
                 and mallopt(_M_TRIM_THRESHOLD, max(TRIM_THRESHOLD, 2 * int(threshold))))
    return _done
