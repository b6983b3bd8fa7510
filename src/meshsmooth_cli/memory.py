"""Giving freed memory back to the system between the phases of a run.

glibc's malloc serves mesh-sized temporaries from its heap once a large block has been freed (it
then raises its mmap threshold to that block's size), and the heap keeps the pages they leave, so
each phase starts on the slack of the ones before. ``release`` hands the free pages back
(``malloc_trim``): on the 203k-quad Gmsh mesh saved as text, 11 MB of a 306 MB peak (the issue's
bound, 1.5 KB an element, is 305 MB there). Elsewhere (not glibc) it does nothing.
"""

from __future__ import annotations

import ctypes
import sys
from functools import cache


@cache
def _trim():
    if not sys.platform.startswith("linux"):
        return None
    try:  # the process's own symbols hold libc's (no library search, which runs ldconfig)
        return ctypes.CDLL(None).malloc_trim
    except (OSError, AttributeError):  # not glibc (musl has no malloc_trim)
        return None


def release() -> None:
    """Return the heap's free pages to the system (glibc's ``malloc_trim``); a few ms at most."""
    trim = _trim()
    if trim is not None:
        trim(0)
