"""Keep the station's resident memory bounded: few malloc arenas, freed heap handed back.

A session's fit reads its whole recording and builds large temporary arrays on the
session's own thread; readers, routers and fits of eight devices run on threads of their
own. glibc gives each concurrently allocating thread an arena of its own (up to 8 per
core) and keeps what those threads freed inside their arenas, fragmented by the small
long-lived objects between the big temporaries, so a station that calibrates all day
grows although nothing is leaked (benchmarks/bench_soak.py measured ~258 MB/h with 8
devices at 400 Hz). So, when the station serves:

- :func:`limit_arenas` caps the arenas (``mallopt(M_ARENA_MAX)``, default
  :data:`ARENA_MAX`; a ``MALLOC_ARENA_MAX`` set in the environment wins, as it already
  did when the process started);
- :func:`release_free_memory` (``malloc_trim``) returns free pages when a session ends.

Elsewhere (musl, macOS) these are no-ops. :func:`arena_count` reads glibc's own report
(``malloc_info``), for tests and diagnostics.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import functools
import logging
import os
import re
import tempfile
from pathlib import Path

log = logging.getLogger(__name__)

#: arenas the station allows (glibc's default is 8 per core): two keep the API and the
#: session threads from contending on one lock, and the heap from splitting 16 ways
ARENA_MAX = 2
_M_ARENA_MAX = -8  # glibc malloc.h: mallopt parameter numbers
ENV = "MALLOC_ARENA_MAX"  # read by glibc itself at start-up (tunable glibc.malloc.arena_max)


@functools.cache
def _libc():  # the C library, or None where it cannot be loaded
    name = ctypes.util.find_library("c")
    if name is None:
        return None
    try:
        return ctypes.CDLL(name)
    except OSError:
        return None


def _function(name: str):  # a libc function, or None where there is none (not glibc)
    libc = _libc()
    return getattr(libc, name, None) if libc is not None else None


def limit_arenas(n: int | None = None) -> int | None:
    """Cap glibc's malloc arenas at ``n`` (default: ``$MALLOC_ARENA_MAX``, else ARENA_MAX).

    Call it before the threads start: arenas that exist stay, new threads share the
    capped set. Returns the cap in force, or None where the C library has no mallopt.
    """
    if n is None:
        env = os.environ.get(ENV, "").strip()
        n = int(env) if env.isdigit() and int(env) > 0 else ARENA_MAX
    mallopt = _function("mallopt")
    if mallopt is None:
        return None
    mallopt.argtypes = (ctypes.c_int, ctypes.c_int)
    if mallopt(_M_ARENA_MAX, int(n)) != 1:  # 1 = success
        log.debug("mallopt(M_ARENA_MAX, %d) refused", n)
        return None
    return int(n)


def arena_count() -> int | None:
    """Malloc arenas in this process (main + per-thread), from ``malloc_info``; None when
    the C library cannot tell."""
    libc = _libc()
    info = _function("malloc_info")
    if info is None or not hasattr(libc, "fopen"):
        return None
    libc.fopen.restype = ctypes.c_void_p
    libc.fopen.argtypes = (ctypes.c_char_p, ctypes.c_char_p)
    libc.fclose.argtypes = (ctypes.c_void_p,)
    info.argtypes = (ctypes.c_int, ctypes.c_void_p)
    with tempfile.NamedTemporaryFile(suffix=".xml") as tmp:
        fp = libc.fopen(tmp.name.encode(), b"w")
        if not fp:
            return None
        try:
            info(0, fp)
        finally:
            libc.fclose(fp)
        text = Path(tmp.name).read_text(encoding="utf-8", errors="replace")
    return len(re.findall(r'<heap nr="\d+">', text)) or None


def release_free_memory() -> bool:
    """Return freed heap pages to the OS; True when the C library could do it."""
    trim = _function("malloc_trim")
    if trim is None:
        return False
    try:
        trim(0)
    except Exception:  # never let housekeeping end a session
        log.debug("malloc_trim failed", exc_info=True)
        return False
    return True
