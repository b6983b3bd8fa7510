"""How many threads the compiled kernels split their work over (numba kernels release the GIL),
and one pool of them that the setup's kernels share."""

from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor
from functools import cache


def threads() -> int:
    """The cores this process may run on."""
    if hasattr(os, "sched_getaffinity"):
        return max(1, len(os.sched_getaffinity(0)))
    return max(1, os.cpu_count() or 1)


@cache
def pool(workers: int) -> ThreadPoolExecutor:
    """A pool of ``workers`` threads, made once (making one costs about 0.3 ms, and a setup runs
    about seven parallel passes). Its tasks must not wait for other tasks of the same pool."""
    return ThreadPoolExecutor(workers, thread_name_prefix="meshsmooth")
