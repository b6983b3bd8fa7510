"""How many threads the compiled kernels split their work over (numba kernels release the GIL),
one pool of them that every compiled kernel shares, and the even split of a range over it."""

from __future__ import annotations

import os
import re
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from functools import cache
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    import numpy as np

THREADS_VARIABLE = "MESHSMOOTH_THREADS"  # a positive integer overrides the count (results do not change)
MAX_THREADS = 256  # at most this many whatever the variable says (1e20 was an internal error)


@cache
def threads() -> int:
    """The cores this process may run on: ``MESHSMOOTH_THREADS`` if set, else the CPUs of its
    affinity mask, at most its container's CPU quota (a CI container often sees every core of
    the host but may use two: that many threads would only wait for each other)."""
    wanted = threads_setting()
    if wanted is not None:
        return min(wanted, MAX_THREADS)
    count = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1
    return max(1, min(count, cpu_quota() or count))


def threads_setting() -> int | None:
    """``MESHSMOOTH_THREADS`` as a count (None if unset or empty); ValueError unless a positive
    integer (0, -1 and "abc" were ignored without a word)."""
    wanted = os.environ.get(THREADS_VARIABLE, "")
    if not wanted.strip():
        return None
    digits = wanted.strip()
    if not re.fullmatch(r"[0-9]+", digits) or not digits.strip("0"):  # ASCII: "²" is isdigit()
        raise ValueError(f"{THREADS_VARIABLE} must be a positive whole number, not {wanted!r}")
    return int(digits) if len(digits) <= 12 else MAX_THREADS  # int() refuses 4,300 digits


def cpu_quota(root: str = "/sys/fs/cgroup") -> int | None:
    """The CPUs a cgroup quota allows (v2 ``cpu.max``, v1 ``cpu.cfs_quota_us``), rounded up; None
    without a quota."""
    for quota_file, period_file in (("cpu.max", None), ("cpu/cpu.cfs_quota_us", "cpu/cpu.cfs_period_us")):
        try:
            with open(f"{root}/{quota_file}") as f:
                fields = f.read().split()
            if period_file is not None:
                with open(f"{root}/{period_file}") as f:
                    fields.append(f.read().strip())
        except OSError:
            continue
        if len(fields) == 2 and fields[0].isdigit() and fields[1].isdigit() and int(fields[1]) > 0:
            return max(1, -(-int(fields[0]) // int(fields[1])))
    return None


@cache
def pool(workers: int) -> ThreadPoolExecutor:
    """A pool of ``workers`` threads, made once (making one costs about 0.3 ms, and a setup runs
    about seven parallel passes). Its tasks must not wait for other tasks of the same pool."""
    return ThreadPoolExecutor(workers, thread_name_prefix="meshsmooth")


def over_blocks(run: Callable[[int, int], object], n: int, blocks: int) -> list:
    """``run(start, stop)`` over ``blocks`` even ranges of ``range(n)``, in the shared pool's
    threads (sequentially for one block or one core); results in range order."""
    bounds = block_bounds(n, blocks)
    if len(bounds) == 2 or threads() == 1:
        return [run(a, b) for a, b in zip(bounds[:-1], bounds[1:], strict=True)]
    return list(pool(min(threads(), len(bounds) - 1)).map(run, bounds[:-1], bounds[1:]))


def block_bounds(n: int, blocks: int) -> np.ndarray:
    """The bounds of ``over_blocks``'s ranges: ``blocks`` even ranges of ``range(n)``."""
    import numpy as np  # here: the CLI reads the thread count before anything imports numpy

    return np.linspace(0, n, max(1, blocks) + 1).astype(np.int64)
