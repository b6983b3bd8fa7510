"""The compiled Gauss-Seidel sweeps (numba, the optional ``fast`` extra).

One sweep visits the free rows in storage order and moves each node to ``(C x)_i * scale_i`` at once,
so later rows see the new positions: plain Gauss-Seidel, no colouring needed. ``C`` holds the
off-diagonal entries of ``-A`` (small integers for both shipped smoothers, stored as int8: with int32
columns a third of the memory traffic of a float64 CSR), ``scale`` is ``1 / diag(A)``. The kernels are
compiled on first use and cached on disk (``cache=True``), so only the first run on a machine pays for
the compilation. ``driver.py`` imports this module only for meshes large enough to gain from it.
"""

from __future__ import annotations

import numba
import numpy as np


@numba.njit(cache=True, nogil=True)
def sweep2(indptr, indices, coef, scale, x):  # pragma: no cover - compiled
    """One sweep over ``(n, 2)`` coordinates ``x`` (in place); returns the largest node move."""
    largest = 0.0
    for i in range(len(scale)):
        a0 = 0.0
        a1 = 0.0
        for k in range(indptr[i], indptr[i + 1]):
            j = indices[k]
            c = coef[k]
            a0 += c * x[j, 0]
            a1 += c * x[j, 1]
        v0 = a0 * scale[i]
        v1 = a1 * scale[i]
        move = (v0 - x[i, 0]) ** 2 + (v1 - x[i, 1]) ** 2
        x[i, 0] = v0
        x[i, 1] = v1
        largest = max(largest, move)
    return np.sqrt(largest)


@numba.njit(cache=True, nogil=True)
def sweep3(indptr, indices, coef, scale, x):  # pragma: no cover - compiled
    """One sweep over ``(n, 3)`` coordinates ``x`` (in place); returns the largest node move."""
    largest = 0.0
    for i in range(len(scale)):
        a0 = 0.0
        a1 = 0.0
        a2 = 0.0
        for k in range(indptr[i], indptr[i + 1]):
            j = indices[k]
            c = coef[k]
            a0 += c * x[j, 0]
            a1 += c * x[j, 1]
            a2 += c * x[j, 2]
        v0 = a0 * scale[i]
        v1 = a1 * scale[i]
        v2 = a2 * scale[i]
        move = (v0 - x[i, 0]) ** 2 + (v1 - x[i, 1]) ** 2 + (v2 - x[i, 2]) ** 2
        x[i, 0] = v0
        x[i, 1] = v1
        x[i, 2] = v2
        largest = max(largest, move)
    return np.sqrt(largest)


SWEEPS = {2: sweep2, 3: sweep3}
