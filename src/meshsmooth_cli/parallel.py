"""How many threads the compiled kernels split their work over (numba kernels release the GIL)."""

from __future__ import annotations

import os


def threads() -> int:
    """The cores this process may run on."""
    if hasattr(os, "sched_getaffinity"):
        return max(1, len(os.sched_getaffinity(0)))
    return max(1, os.cpu_count() or 1)
