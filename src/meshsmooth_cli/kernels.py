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
import numba.extending
import numpy as np

from . import formulas, hex_metrics, hex_validity, quad_metrics
from .parallel import over_blocks, threads
from .preload import watch_compiles

watch_compiles()  # a first run compiles the kernels: the CLI may say so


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


@numba.njit(cache=True, nogil=True)
def matrix_sweep(indptr, indices, data, rows, x):  # pragma: no cover - compiled
    """One sweep of the rows ``rows`` of the CSR matrix ``A`` (float64, the diagonal in it) over
    ``x`` (n, d) in place, in that order; returns the largest node move. The same arithmetic as
    the sweeps over ``A``'s renumbered rows (the entries negated, then scaled by ``1 / A_ii``),
    so in the same order the same result."""
    d = x.shape[1]
    acc = np.empty(d)
    largest = 0.0
    for p in rows:
        acc[:] = 0.0
        diagonal = 0.0
        for k in range(indptr[p], indptr[p + 1]):
            j = indices[k]
            if j == p:
                diagonal += data[k]
                continue
            c = -data[k]
            for a in range(d):
                acc[a] += c * x[j, a]
        scale = 1.0 / diagonal
        move = 0.0
        for a in range(d):
            v = acc[a] * scale
            move += (v - x[p, a]) ** 2
            x[p, a] = v
        largest = max(largest, move)
    return np.sqrt(largest)


# --- the quality formulas, compiled ----------------------------------------------------------------
# The formulas of formulas.py, hex_metrics.py and hex_validity.py are plain Python functions; numba
# compiles a call to one from compiled code once it is registered. ``select`` gets a scalar body
# (numba's np.where of scalars returns an array). The element loops live in hex_metrics.py and
# quad_metrics.py, so their on-disk caches are keyed to those files; numba does not see edits of
# formulas.py or hex_validity.py alone: after one, delete __pycache__/hex_metrics.fill*.nb* and
# __pycache__/quad_metrics.fill*.nb* (``fill`` and ``fill_score``; tests/test_compiled_metrics.py
# fails on a stale report kernel).
# A fresh install has fresh files.


@numba.extending.overload(formulas.select)
def _select_scalar(condition, if_true, if_false):  # pragma: no cover - compiled
    return lambda condition, if_true, if_false: if_true if condition else if_false


@numba.extending.overload(formulas.every)
def _every_scalar(condition):  # pragma: no cover - compiled
    return lambda condition: condition


for _formula in (*formulas.FORMULAS, *hex_metrics.FORMULAS, *hex_validity.FORMULAS,
                 *quad_metrics.FORMULAS):
    if _formula not in (formulas.select, formulas.every):
        numba.extending.register_jitable(error_model="numpy")(_formula)

_fill_hex = numba.njit(cache=True, nogil=True, error_model="numpy")(hex_metrics.fill)
_fill_quad = numba.njit(cache=True, nogil=True, error_model="numpy")(quad_metrics.fill)
_score_hex = numba.njit(cache=True, nogil=True, error_model="numpy")(hex_metrics.fill_score)
_score_quad = numba.njit(cache=True, nogil=True, error_model="numpy")(quad_metrics.fill_score)


def score_compiled(points: np.ndarray, elements: np.ndarray, normal: np.ndarray | None) -> np.ndarray:
    """(2, n): every element's inverted flag (0 or 1) and scaled Jacobian, the report's values
    (``quality.inverted_and_scaled_jacobian``); quads are inverted against ``normal``. One thread:
    0.06 s for 1M quads, 0.19 s for 1M hexes here."""
    out = np.empty((2, len(elements)))
    points = np.ascontiguousarray(points, dtype=np.float64)
    elements = np.ascontiguousarray(elements)
    if normal is None:
        _score_hex(points, elements, out)
    else:
        _score_quad(points, elements, np.ascontiguousarray(normal, dtype=np.float64), out)
    return out


def hex_metrics_compiled(points: np.ndarray, elements: np.ndarray) -> dict[str, np.ndarray]:
    """``hex_metrics.all_metrics`` of ``points[elements]`` in one compiled pass over the elements
    (no (n, 8, 3) copy of the coordinates), split over the cores: the kernel releases the GIL."""
    out = np.empty((len(hex_metrics.VALUES), len(elements)))
    points = np.ascontiguousarray(points, dtype=np.float64)
    elements = np.ascontiguousarray(elements)

    def block(start: int, stop: int) -> None:
        _fill_hex(points, elements[start:stop], out[:, start:stop], np.empty((8, 3)), np.empty(27),
                  np.empty((8, 3)))

    over_blocks(block, len(elements), threads())
    return hex_metrics.finish(dict(zip(hex_metrics.VALUES, out, strict=True)))


def quad_metrics_compiled(points: np.ndarray, elements: np.ndarray) -> dict[str, np.ndarray]:
    """``quad_metrics.all_metrics`` of ``points[elements]`` in one compiled pass, as
    ``hex_metrics_compiled``."""
    out = np.empty((len(quad_metrics.ROWS), len(elements)))
    points = np.ascontiguousarray(points, dtype=np.float64)
    elements = np.ascontiguousarray(elements)

    def block(start: int, stop: int) -> None:
        _fill_quad(points, elements[start:stop], out[:, start:stop], np.empty((4, 3)))

    over_blocks(block, len(elements), threads())
    return quad_metrics.finish(dict(zip(quad_metrics.ROWS, out, strict=True)))


@numba.njit(cache=True, nogil=True)
def histogram_counts(values, edges):  # pragma: no cover - compiled
    """``np.histogram(np.clip(v, edges[0], edges[-1]), bins=edges)`` of the values ``v`` that are
    not NaN, in one pass: bin ``i`` holds ``edges[i] <= v < edges[i + 1]``, the last bin its
    right edge too. The bin is guessed from evenly spaced edges (the report's), then moved until
    the edges hold it, so the counts follow the edges exactly whatever their spacing."""
    k = len(edges) - 1
    counts = np.zeros(k, dtype=np.int64)
    span = edges[k] - edges[0]
    scale = k / span if span > 0 else 0.0
    for v in values:
        if np.isnan(v):
            continue
        i = int(min(max((v - edges[0]) * scale, 0.0), k - 1.0))
        while i > 0 and v < edges[i]:
            i -= 1
        while i < k - 1 and v >= edges[i + 1]:
            i += 1
        counts[i] += 1
    return counts


# --- the exact solve's kernels: A_II products and the symmetric Gauss-Seidel preconditioner -------
# Over the compiled rows (free nodes first, renumbered): ``A_II x = x / scale - C x`` with only the
# columns of free nodes (j < n) kept.


@numba.njit(cache=True, nogil=True)
def free_product(indptr, indices, coef, scale, eps, x, out):  # pragma: no cover - compiled
    """``out = (A_II + eps I) x`` for a block ``x`` of shape (n_free, k)."""
    n, k = x.shape
    for i in range(n):
        for c in range(k):
            out[i, c] = x[i, c] / scale[i] + eps * x[i, c]
        for m in range(indptr[i], indptr[i + 1]):
            j = indices[m]
            if j < n:
                for c in range(k):
                    out[i, c] -= coef[m] * x[j, c]


@numba.njit(cache=True, nogil=True)
def symmetric_gauss_seidel(indptr, indices, coef, scale, r, z):  # pragma: no cover - compiled
    """``z = M^-1 r`` for ``M = (D - L) D^-1 (D - U)``: a forward then a backward Gauss-Seidel
    sweep on ``A_II z = r`` from zero (a symmetric positive definite preconditioner)."""
    n, k = r.shape
    for i in range(n):
        for c in range(k):
            z[i, c] = r[i, c]
        for m in range(indptr[i], indptr[i + 1]):
            j = indices[m]
            if j < i:
                for c in range(k):
                    z[i, c] += coef[m] * z[j, c]
        for c in range(k):
            z[i, c] *= scale[i]
    for i in range(n - 1, -1, -1):
        for m in range(indptr[i], indptr[i + 1]):
            j = indices[m]
            if i < j < n:
                for c in range(k):
                    z[i, c] += scale[i] * coef[m] * z[j, c]
