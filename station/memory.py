"""Give freed heap back to the operating system.

A session's fit reads its whole recording and builds large temporary arrays on the
session's own thread. glibc keeps what those threads freed in per-thread arenas
instead of returning it, so a station that calibrates all day grows in resident memory
(about 4-5 MB per 400 Hz session measured by benchmarks/bench_soak.py) although
nothing is leaked: ``malloc_trim`` hands the free pages back. Elsewhere (musl,
macOS) this is a no-op.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import functools
import logging

log = logging.getLogger(__name__)


@functools.cache
def _malloc_trim():  # the libc function, or None where there is none
    name = ctypes.util.find_library("c")
    if name is None:
        return None
    try:
        return ctypes.CDLL(name).malloc_trim
    except (OSError, AttributeError):
        return None


def release_free_memory() -> bool:
    """Return freed heap pages to the OS; True when the C library could do it."""
    trim = _malloc_trim()
    if trim is None:
        return False
    try:
        trim(0)
    except Exception:  # never let housekeeping end a session
        log.debug("malloc_trim failed", exc_info=True)
        return False
    return True
