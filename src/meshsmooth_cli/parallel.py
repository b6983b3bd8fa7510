"""How many threads the compiled kernels split their work over (numba kernels release the GIL),
one pool of them that every compiled kernel shares, and the even split of a range over it."""

from __future__ import annotations

import os
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from functools import cache

import numpy as np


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


def over_blocks(run: Callable[[int, int], object], n: int, blocks: int) -> list:
    """``run(start, stop)`` over ``blocks`` even ranges of ``range(n)``, in the shared pool's
    threads (sequentially for one block or one core); results in range order."""
    bounds = np.linspace(0, n, max(1, blocks) + 1).astype(np.int64)
    if len(bounds) == 2 or threads() == 1:
        return [run(a, b) for a, b in zip(bounds[:-1], bounds[1:], strict=True)]
    return list(pool(min(threads(), len(bounds) - 1)).map(run, bounds[:-1], bounds[1:]))
