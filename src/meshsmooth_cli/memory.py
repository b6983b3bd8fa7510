"""Giving freed memory back to the system between the phases of a run.

glibc's malloc serves mesh-sized temporaries from its heap once a large block has been freed (it
then raises its mmap threshold to that block's size), and the heap keeps the pages they leave, so
each phase starts on the slack of the ones before. ``release`` hands the free pages back
(``malloc_trim``): on a 200k-quad Gmsh mesh that was about 10 MB of a 300 MB peak, against the
issue's bound of 1.5 KB an element (305 MB). Elsewhere (not glibc) it does nothing.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import sys
from functools import cache


@cache
def _trim():
    if not sys.platform.startswith("linux"):
        return None
    try:
        return ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6").malloc_trim
    except (OSError, AttributeError):  # not glibc (musl has no malloc_trim)
        return None


def release() -> None:
    """Return the heap's free pages to the system (glibc's ``malloc_trim``); a few ms at most."""
    trim = _trim()
    if trim is not None:
        trim(0)
