"""Keep freed memory for reuse: glibc returns large blocks to the kernel, and every pyramid scale pays again.

Each scale of a full-HD frame allocates feature maps of tens to hundreds of MB. glibc serves blocks above
its mmap threshold (a few MB at most, raised dynamically only up to 32 MB) straight from the kernel and
unmaps them on free, so the next scale faults in every page again, zeroed: on a 2-core machine that was
9 s of kernel time per 1080p frame, 35 % of detection (benchmarks/speed). Raising the mmap and trim
thresholds keeps those blocks in the heap for the next allocation. It is process-wide and costs resident
memory equal to the peak of one frame (about 1.4 GB for the shipped model on 1080p), which the process
reaches anyway. No-op where the C library is not glibc.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import logging
import sys

log = logging.getLogger(__name__)

_M_TRIM_THRESHOLD = -1
_M_MMAP_THRESHOLD = -3
_LARGE = 1 << 30
_done = False


def keep_freed_memory() -> bool:
    """Raise glibc's mmap and trim thresholds once per process; True when they were set."""
    global _done
    if _done:
        return True
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        mallopt = libc.mallopt
    except (OSError, AttributeError):  # musl and others: no mallopt
        return False
    _done = bool(mallopt(_M_MMAP_THRESHOLD, _LARGE)) and bool(mallopt(_M_TRIM_THRESHOLD, 2 * _LARGE))
    log.debug("glibc mmap/trim thresholds raised: %s", _done)
    return _done
