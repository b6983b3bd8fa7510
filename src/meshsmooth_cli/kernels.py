"""The compiled Gauss-Seidel sweeps (numba, the optional ``fast`` extra).

One sweep visits the free rows in storage order and moves each node to ``(C x)_i * scale_i`` at once,
so later rows see the new positions: plain Gauss-Seidel, no colouring needed. ``C`` holds the
off-diagonal entries of ``-A`` (small integers for both shipped smoothers, stored as int8: with int32
columns a third of the memory traffic of a float64 CSR), ``scale`` is ``1 / diag(A)``. The kernels are
compiled on first use and cached on disk (``cache=True``), so only the first run on a machine pays for
the compilation. ``driver.py`` imports this module only for meshes large enough to gain from it.
"""

from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor

import numba
import numba.extending
import numpy as np
import scipy.sparse as sp

from . import formulas, hex_metrics, hex_validity, quad_metrics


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
def off_diagonal_rows(indptr, indices, data, rows):  # pragma: no cover - compiled
    """For the rows ``rows`` of the CSR matrix (indptr, indices, data) without their diagonal: the
    new indptr and whether every value is an integer in [-127, 127] (so int8 holds it exactly)."""
    out_ptr = np.zeros(len(rows) + 1, dtype=np.int64)
    small = True
    for i in range(len(rows)):
        size = 0
        for m in range(indptr[rows[i]], indptr[rows[i] + 1]):
            if indices[m] != rows[i]:
                v = data[m]
                small = small and abs(v) <= 127 and v == np.floor(v)
                size += 1
        out_ptr[i + 1] = out_ptr[i] + size
    return out_ptr, small


@numba.njit(cache=True, nogil=True)
def fill_renumbered_rows(indptr, indices, data, rows, new_index, columns,
                         coef):  # pragma: no cover - compiled
    """Write those rows, negated, with columns renumbered by ``new_index``, into ``columns`` and
    ``coef`` (sized by ``off_diagonal_rows``; ``coef`` int8 or float64)."""
    k = 0
    for i in range(len(rows)):
        for m in range(indptr[rows[i]], indptr[rows[i] + 1]):
            if indices[m] != rows[i]:
                columns[k] = new_index[indices[m]]
                coef[k] = -data[m]
                k += 1


def renumbered_rows(indptr, indices, data, rows, new_index):
    """The rows ``rows`` of the CSR matrix without their diagonal, negated, columns renumbered by
    ``new_index``: (indptr, int32 columns, coefficients: int8 when every one is a small integer, else
    float64). Sized first, then written once: no scratch arrays to copy, no float64 pass to cast."""
    out_ptr, small = off_diagonal_rows(indptr, indices, data, rows)
    columns = np.empty(out_ptr[-1], dtype=np.int32)
    coef = np.empty(out_ptr[-1], dtype=np.int8 if small else np.float64)
    fill_renumbered_rows(indptr, indices, data, rows, new_index, columns, coef)
    return out_ptr, columns, coef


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


for _formula in (*formulas.FORMULAS, *hex_metrics.FORMULAS, *hex_validity.FORMULAS,
                 *quad_metrics.FORMULAS):
    if _formula is not formulas.select:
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
    bounds = np.linspace(0, len(elements), _threads() + 1).astype(int)

    def block(start: int, stop: int) -> None:
        _fill_hex(points, elements[start:stop], out[:, start:stop], np.empty((8, 3)), np.empty(27))

    with ThreadPoolExecutor(len(bounds) - 1) as pool:
        list(pool.map(block, bounds[:-1], bounds[1:]))
    return dict(zip(hex_metrics.VALUES, out, strict=True))


def quad_metrics_compiled(points: np.ndarray, elements: np.ndarray) -> dict[str, np.ndarray]:
    """``quad_metrics.all_metrics`` of ``points[elements]`` in one compiled pass, as
    ``hex_metrics_compiled``."""
    out = np.empty((len(quad_metrics.VALUES), len(elements)))
    points = np.ascontiguousarray(points, dtype=np.float64)
    elements = np.ascontiguousarray(elements)
    bounds = np.linspace(0, len(elements), _threads() + 1).astype(int)

    def block(start: int, stop: int) -> None:
        _fill_quad(points, elements[start:stop], out[:, start:stop], np.empty((4, 3)))

    with ThreadPoolExecutor(len(bounds) - 1) as pool:
        list(pool.map(block, bounds[:-1], bounds[1:]))
    return dict(zip(quad_metrics.VALUES, out, strict=True))


def _threads() -> int:
    return max(1, len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1)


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


# --- setup: the energy matrices straight from the element table ------------------------------------
# Per node, the element corners it occupies (a counting sort of the element table, no key sort), then
# per node a row built in a scratch array: no COO triplets, no sort of millions of keys.


@numba.njit(cache=True, nogil=True)
def node_corners(elements, n_points):  # pragma: no cover - compiled
    """CSR of the element corners every node occupies, in element order: (indptr, element, corner)."""
    n_elements, per = elements.shape
    ptr = np.zeros(n_points + 1, dtype=np.int64)
    for e in range(n_elements):
        for k in range(per):
            ptr[elements[e, k] + 1] += 1
    for p in range(n_points):
        ptr[p + 1] += ptr[p]
    fill = ptr[:-1].copy()
    owner = np.empty(ptr[-1], dtype=np.int64)
    corner = np.empty(ptr[-1], dtype=np.int8)
    for e in range(n_elements):
        for k in range(per):
            p = elements[e, k]
            owner[fill[p]] = e
            corner[fill[p]] = k
            fill[p] += 1
    return ptr, owner, corner


@numba.njit(cache=True, nogil=True)
def assemble(elements, n_points, stencil_ptr, stencil_local, stencil_weight,
             laplacian):  # pragma: no cover - compiled
    """CSR (indptr, sorted int32 columns, float64 values) of a node-coupling matrix.

    Corner ``k`` of an element couples its node to node ``stencil_local[s]`` of the element with
    weight ``stencil_weight[s]`` for ``s`` in ``stencil_ptr[k]:stencil_ptr[k+1]``. Weights add up,
    zero sums are dropped; with ``laplacian`` each distinct neighbour gets -1 once and the diagonal
    their number (the graph Laplacian of the coupling; self-couplings drop out). Two passes (row
    sizes, then rows) so the arrays are allocated once at their size: memory traffic is the cost."""
    ptr, owner, corner = node_corners(elements, n_points)
    mark = np.full(n_points, -1, dtype=np.int64)  # the row that last met a column
    indptr = np.zeros(n_points + 1, dtype=np.int64)
    for p in range(n_points):
        size = 1 if laplacian and ptr[p + 1] > ptr[p] else 0
        mark[p] = p if laplacian else -1
        for c in range(ptr[p], ptr[p + 1]):
            e = owner[c]
            k = corner[c]
            for s in range(stencil_ptr[k], stencil_ptr[k + 1]):
                q = elements[e, stencil_local[s]]
                if mark[q] != p:
                    mark[q] = p
                    size += 1
        indptr[p + 1] = indptr[p] + size
    columns = np.empty(indptr[-1], dtype=np.int32)
    values = np.empty(indptr[-1], dtype=np.float64)
    slot = np.empty(n_points, dtype=np.int64)  # position of a column in the current row
    mark[:] = -1
    count = 0
    for p in range(n_points):
        start = count
        if laplacian and ptr[p + 1] > ptr[p]:
            columns[count] = p
            values[count] = 0.0
            slot[p] = count
            mark[p] = p
            count += 1
        for c in range(ptr[p], ptr[p + 1]):
            e = owner[c]
            k = corner[c]
            for s in range(stencil_ptr[k], stencil_ptr[k + 1]):
                q = elements[e, stencil_local[s]]
                if laplacian and q == p:
                    continue
                if mark[q] != p:
                    mark[q] = p
                    slot[q] = count
                    columns[count] = q
                    values[count] = 0.0
                    count += 1
                    if laplacian:
                        values[count - 1] = -1.0
                        values[slot[p]] += 1.0
                if not laplacian:
                    values[slot[q]] += stencil_weight[s]
        # sort the row by column (insertion sort: rows hold at most a few dozen entries), drop zeros
        for a in range(start + 1, count):
            col = columns[a]
            val = values[a]
            b = a - 1
            while b >= start and columns[b] > col:
                columns[b + 1] = columns[b]
                values[b + 1] = values[b]
                b -= 1
            columns[b + 1] = col
            values[b + 1] = val
        kept = start
        for a in range(start, count):
            if values[a] != 0.0:
                columns[kept] = columns[a]
                values[kept] = values[a]
                kept += 1
        count = kept
        indptr[p + 1] = count
    if count == len(columns):
        return indptr, columns, values
    return indptr, columns[:count].copy(), values[:count].copy()


def coupling_matrix(elements: np.ndarray, n_points: int, pairs: np.ndarray, weights: np.ndarray,
                    laplacian: bool) -> sp.csr_matrix:
    """The matrix of ``assemble`` for local ``pairs`` (corner, coupled corner) with ``weights``;
    repeated pairs are summed first (a hex corner's 12 face entries are 7 distinct ones)."""
    stencil_ptr, local, summed = _stencil(pairs, weights, elements.shape[1])
    indptr, columns, values = assemble(np.ascontiguousarray(elements), n_points, stencil_ptr, local,
                                       summed, laplacian)
    matrix = sp.csr_matrix((values, columns, indptr), shape=(n_points, n_points))
    matrix.has_sorted_indices = True
    return matrix


@numba.njit(cache=True, nogil=True)
def unshared_facet_nodes(elements, local, n_points):  # pragma: no cover - compiled
    """Mask of the nodes on facets (``local``: the facets' corners, one row each) not shared by
    exactly two elements. Facets are bucketed by their smallest node (a counting sort) and compared
    within their bucket: linear time, no sort of keys."""
    n_elements = elements.shape[0]
    n_facets, width = local.shape
    keys = np.empty((n_elements * n_facets, width), dtype=elements.dtype)
    for e in range(n_elements):
        for f in range(n_facets):
            r = e * n_facets + f
            for i in range(width):  # insertion sort of the facet's nodes
                v = elements[e, local[f, i]]
                j = i - 1
                while j >= 0 and keys[r, j] > v:
                    keys[r, j + 1] = keys[r, j]
                    j -= 1
                keys[r, j + 1] = v
    ptr = np.zeros(n_points + 1, dtype=np.int64)
    for r in range(len(keys)):
        ptr[keys[r, 0] + 1] += 1
    for p in range(n_points):
        ptr[p + 1] += ptr[p]
    fill = ptr[:-1].copy()
    members = np.empty(len(keys), dtype=np.int64)
    for r in range(len(keys)):
        members[fill[keys[r, 0]]] = r
        fill[keys[r, 0]] += 1
    mask = np.zeros(n_points, dtype=np.bool_)
    for p in range(n_points):
        for a in range(ptr[p], ptr[p + 1]):
            ra = members[a]
            count = 0
            for b in range(ptr[p], ptr[p + 1]):
                rb = members[b]
                same = True
                for i in range(1, width):
                    if keys[ra, i] != keys[rb, i]:
                        same = False
                        break
                if same:
                    count += 1
            if count != 2:
                for i in range(width):
                    mask[keys[ra, i]] = True
    return mask


@numba.njit(cache=True, nogil=True)
def edge_length_sum(elements, points, stencil_ptr, stencil_local):  # pragma: no cover - compiled
    """(sum of the lengths, number) of the distinct edges ``p < q`` the stencil couples (no edge
    list: each node visits its own neighbours above it once)."""
    n_points = len(points)
    ptr, owner, corner = node_corners(elements, n_points)
    mark = np.full(n_points, -1, dtype=np.int64)
    total = 0.0
    count = 0
    for p in range(n_points):
        for c in range(ptr[p], ptr[p + 1]):
            e = owner[c]
            k = corner[c]
            for s in range(stencil_ptr[k], stencil_ptr[k + 1]):
                q = elements[e, stencil_local[s]]
                if q > p and mark[q] != p:
                    mark[q] = p
                    length = 0.0
                    for d in range(points.shape[1]):
                        length += (points[q, d] - points[p, d]) ** 2
                    total += np.sqrt(length)
                    count += 1
    return total, count


def _stencil(pairs: np.ndarray, weights: np.ndarray, per: int) -> tuple[np.ndarray, ...]:
    """Local couplings grouped by corner, repeated pairs summed, zero sums left out:
    (pointer per corner, coupled corners, weights)."""
    keys, where = np.unique(pairs[:, 0] * per + pairs[:, 1], return_inverse=True)
    summed = np.bincount(where.ravel(), weights=weights.astype(np.float64), minlength=len(keys))
    keys, summed = keys[summed != 0], summed[summed != 0]
    stencil_ptr = np.zeros(per + 1, dtype=np.int64)
    np.cumsum(np.bincount(keys // per, minlength=per), out=stencil_ptr[1:])
    return stencil_ptr, (keys % per).astype(np.int64), summed


def mean_edge_length(points: np.ndarray, elements: np.ndarray, edges: np.ndarray) -> float:
    """Mean length of the distinct element edges (``edges``: the local pairs of one element)."""
    pairs = np.concatenate([edges, edges[:, ::-1]])
    stencil_ptr, local, _ = _stencil(pairs, np.ones(len(pairs)), elements.shape[1])
    total, count = edge_length_sum(np.ascontiguousarray(elements), np.ascontiguousarray(points),
                                   stencil_ptr, local)
    return total / count if count else 0.0
