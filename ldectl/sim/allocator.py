"""Keep freed tensor memory in the process: glibc's allocator settings for torch on the CPU.

Torch's CPU tensors come from ``malloc``. By default glibc serves every
block above a few hundred kilobytes with a fresh ``mmap`` and unmaps it on
``free``, and returns the top of the heap to the system once more than
twice that is free; so each megabyte-sized temporary of a network update
(a batch-512 update makes hundreds) is faulted in page by page again. Under
a hypervisor a fault costs microseconds, and a measured update spent a
quarter of its time in the kernel doing this. :func:`keep_freed_memory`
raises both thresholds (:data:`MMAP_THRESHOLD`, :data:`TRIM_THRESHOLD`), so
temporaries reuse memory the process already holds; the price is that the
process keeps its peak heap until it exits. It changes no result. Outside
glibc it does nothing.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import logging

logger = logging.getLogger(__name__)

MMAP_THRESHOLD = 32 * 2**20  # bytes: blocks below this come from the heap (glibc's largest allowed value on 64-bit)
TRIM_THRESHOLD = 2**30  # bytes of free heap top kept before any is returned to the system (ours)
_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD = -1, -3  # glibc's mallopt parameter numbers
_applied: bool | None = None


def keep_freed_memory() -> bool:
    """Set glibc's mmap and trim thresholds once per process; True when they are in force."""
    global _applied
    if _applied is not None:
        return _applied
    _applied = False
    name = ctypes.util.find_library("c")
    try:
        libc = ctypes.CDLL(name) if name else None
        mallopt = getattr(libc, "mallopt", None)
    except OSError:
        mallopt = None
    if mallopt is None:
        return False
    mallopt.argtypes, mallopt.restype = [ctypes.c_int, ctypes.c_int], ctypes.c_int
    _applied = bool(mallopt(_M_MMAP_THRESHOLD, MMAP_THRESHOLD)) and bool(mallopt(_M_TRIM_THRESHOLD, TRIM_THRESHOLD))
    if not _applied:
        logger.debug("mallopt refused the thresholds; the allocator keeps its defaults")
    return _applied
