"""The C allocator's thresholds for a process that describes many images.

A SIFT pass allocates its scale space (tens of MB for a VGA frame, its first octave upsampled)
and frees it when the image is done. glibc gives such memory back to the kernel — large
blocks are mapped and unmapped one by one, and a thread arena's free top is trimmed as soon as
it passes a threshold of a few MB — so the next image faults every page in again: a build's
extraction spent ~17 % of its CPU in the kernel doing that (docs/benchmarks.md). Fixed
thresholds keep freed blocks in the process for reuse.

The values are those glibc's own adaptive thresholds climb towards in a long-running process
(its mapping threshold stops at 32 MiB), so they are left in place afterwards: putting back
glibc's start-up defaults, the only ones ``mallopt`` can set, would disable the adaptation for
good (measured: queries on the 10k map 1.8x slower).
"""

from __future__ import annotations

import ctypes
import functools

#: ``mallopt`` parameters (malloc.h).
M_TRIM_THRESHOLD = -1
M_MMAP_THRESHOLD = -3
#: Blocks up to this size come from the heap and are reused, not mapped for each image.
MMAP_THRESHOLD_BYTES = 32 * 2**20
#: At most this much free memory is kept at the top of each arena.
TRIM_THRESHOLD_BYTES = 128 * 2**20


def _glibc() -> ctypes.CDLL | None:
    """The process's own symbols if its C library is glibc (``mallopt`` and glibc's version
    call are there), else None."""
    try:
        symbols = ctypes.CDLL(None)
    except (OSError, TypeError):  # no process-wide symbol table (Windows)
        return None
    glibc = hasattr(symbols, "mallopt") and hasattr(symbols, "gnu_get_libc_version")
    return symbols if glibc else None


@functools.cache  # once per process (two threads racing here set the same values twice)
def retain_freed_memory() -> bool:
    """Set the thresholds in this process; later calls do nothing. True when they are set;
    False where the C library is not glibc (the allocator is left as it is)."""
    libc = _glibc()
    return libc is not None and all(
        libc.mallopt(parameter, value) == 1
        for parameter, value in (
            (M_MMAP_THRESHOLD, MMAP_THRESHOLD_BYTES),
            (M_TRIM_THRESHOLD, TRIM_THRESHOLD_BYTES),
        )
    )
