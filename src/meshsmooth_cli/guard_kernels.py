"""The guarded sweep and the max-min ascent pass, compiled (numba, the optional ``fast`` extra).

``guard.py`` and ``shape.py`` move one colour class at a time with element arrays; on large meshes
that costs seconds (250k quads: 0.4 s a guarded sweep) in temporaries and per-class overhead. Here
the same moves run node by node in a given ``order`` of free nodes: a node's proposal, its trial
steps 1, 1/2, ..., 1/2^halvings and the measures of its elements are scalars in registers. Nodes
of one colour class share no element, so a class moved at once equals its nodes moved one after
another: with ``order`` the concatenated classes, the guarded sweep gives the numpy path's
coordinates, stored measures and counts (``tests/test_guard_kernels.py``). Any other order (e.g. the
file's, better for memory locality) is still Gauss-Seidel under the same guard, on a different
path.

The element measure is ``Guard``'s with the same arithmetic in the same order (bit for bit): the
in-plane signed quad scaled Jacobian (``signed_jacobian._quad_plane_measure``) and
Verdict's hex scaled Jacobian (``signed_jacobian.hex_parts``, 0 where degenerate).
``Guard.compiled_measure`` says whether a guard is one of these; others stay in numpy.

The ascent's soft minimum shifts its exponentials by the node's own smallest measure instead of the
class's (``shape._softmin_gradient``): the same gradient mathematically. numba's ``exp`` and ``log``
(the C library's) differ from numpy's by an ulp on some arguments, so the soft-minimum differences
agree to about 1e-16, not bit for bit; slopes under ``shape.FLAT`` count as none in both paths, so
directions agree to 1e-7 or better and, on the test meshes, coordinates to 1e-9 after 10 passes
with identical guard counts.

numba caches the kernels by this file: the module-level tables and ``DBL_MIN`` from other modules
are compiled in as constants (a change there needs ``__pycache__/guard_kernels.*.nb*`` deleted);
the ascent's tunable constants are passed as arguments.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np

from .driver import Operator, Progress, SmoothResult, _with_columns, reached
from .guard import Guard
from .parallel import pool
from .parallel import threads as available_threads
from .preload import watch_compiles
from .quad_metrics import DBL_MIN
from .shape import FLAT, SOFTMIN_WIDTH
from .signed_jacobian import _AXIS_NODES, _CORNERS

watch_compiles()  # a first run compiles the kernels: the CLI may say so

_QUAD_ENDS, _QUAD_CORNERS = (np.ascontiguousarray(a, dtype=np.int64) for a in _CORNERS["quad"])
_HEX_ENDS, _HEX_CORNERS = (np.ascontiguousarray(a, dtype=np.int64) for a in _CORNERS["hexahedron"])
_AXIS_PLUS = np.array([plus for plus, _ in _AXIS_NODES], dtype=np.int64)
_AXIS_MINUS = np.array([minus for _, minus in _AXIS_NODES], dtype=np.int64)
QUAD_LENGTH_MIN = DBL_MIN**2  # the quad measure's degenerate squared length product
PROPOSED, SHORTENED, REJECTED = range(3)  # the slots of the kernels' counts
THREAD_MIN_NODES = 5_000  # nodes of a class per thread at least: below, one thread takes the class


@numba.njit(cache=True, nogil=True, error_model="numpy")
def quad_measure(x, nodes, sign):  # pragma: no cover - compiled
    """``_quad_plane_measure`` of one quad (its 4 nodes ``nodes``) at 2D ``x``; ``sign`` the plane's."""
    best = np.inf
    degenerate = False
    for q in range(4):
        c = nodes[_QUAD_CORNERS[2 * q]]
        u = nodes[_QUAD_ENDS[2 * q]]
        v = nodes[_QUAD_ENDS[2 * q + 1]]
        a0 = x[u, 0] - x[c, 0]
        a1 = x[u, 1] - x[c, 1]
        b0 = x[v, 0] - x[c, 0]
        b1 = x[v, 1] - x[c, 1]
        area = sign * (a0 * b1 - a1 * b0)
        lengths = (a0 * a0 + a1 * a1) * (b0 * b0 + b1 * b1)
        if lengths < QUAD_LENGTH_MIN:
            degenerate = True
            continue
        value = area / np.sqrt(lengths)
        if value < best:
            best = value
    return 0.0 if degenerate else best


@numba.njit(cache=True, nogil=True)
def measure_scratch():  # pragma: no cover - compiled
    """``hex_measure``'s scratch: the 8 corner matrices and the principal axes (edge, component),
    and the hex's node coordinates (quads need none)."""
    return np.empty((9, 3, 3)), np.empty((8, 3))


@numba.njit(cache=True, nogil=True, error_model="numpy")
def hex_measure(x, nodes, scratch):  # pragma: no cover - compiled
    """``hex_parts(...)[0]`` of one hex at 3D ``x``; ``scratch`` from ``measure_scratch``. The nodes
    are read once, the corner matrices made from them (1.2-1.3x faster than from ``x`` by node
    index; the same values)."""
    m, xs = scratch
    for v in range(8):
        node = nodes[v]
        xs[v, 0], xs[v, 1], xs[v, 2] = x[node, 0], x[node, 1], x[node, 2]
    for q in range(8):
        for j in range(3):
            u = _HEX_ENDS[3 * q + j]
            c = _HEX_CORNERS[3 * q + j]
            for k in range(3):
                m[q, j, k] = xs[u, k] - xs[c, k]
    for j in range(3):  # Verdict's summation order
        for k in range(3):
            axis = xs[_AXIS_PLUS[j, 0], k]
            for t in range(1, 4):
                axis += xs[_AXIS_PLUS[j, t], k]
            for t in range(4):
                axis -= xs[_AXIS_MINUS[j, t], k]
            m[8, j, k] = axis
    best = np.inf
    degenerate = False
    for q in range(9):
        a0, a1, a2 = m[q, 0, 0], m[q, 0, 1], m[q, 0, 2]
        b0, b1, b2 = m[q, 1, 0], m[q, 1, 1], m[q, 1, 2]
        c0, c1, c2 = m[q, 2, 0], m[q, 2, 1], m[q, 2, 2]
        det = a0 * (b1 * c2 - b2 * c1) + a1 * (b2 * c0 - b0 * c2) + a2 * (b0 * c1 - b1 * c0)
        sa = a0 * a0 + a1 * a1 + a2 * a2
        sb = b0 * b0 + b1 * b1 + b2 * b2
        sc = c0 * c0 + c1 * c1 + c2 * c2
        if sa <= DBL_MIN or sb <= DBL_MIN or sc <= DBL_MIN:
            degenerate = True
            continue
        value = det / np.sqrt(sa * sb * sc)
        if value < best:
            best = value
    return 0.0 if degenerate else best


@numba.njit(cache=True, nogil=True, error_model="numpy")
def element_measure(x, elements, e, is_hex, sign, scratch):  # pragma: no cover - compiled
    if is_hex:
        return hex_measure(x, elements[e], scratch)
    return quad_measure(x, elements[e], sign)


@numba.njit(cache=True, nogil=True, error_model="numpy")
def measure_all(x, elements, which, is_hex, sign):  # pragma: no cover - compiled
    """The measures of elements ``which`` at ``x``."""
    out = np.empty(len(which))
    scratch = measure_scratch()
    for k in range(len(which)):
        out[k] = element_measure(x, elements, which[k], is_hex, sign, scratch)
    return out


@numba.njit(cache=True, nogil=True, error_model="numpy")
def guarded_move(i, proposal, x, elements, inc_ptr, inc_elements, measure, is_hex, sign, keep_min,
                 halvings, counts, start, after, scratch):  # pragma: no cover - compiled
    """``Guard.limit`` for node ``i`` alone: move it toward ``proposal`` by the longest of the
    steps 1, 1/2, ..., 1/2^halvings that inverts no element around it (and with ``keep_min``
    lowers none below their smallest measure before, or a collapsed one, measured 0, below 0),
    updating ``measure`` and ``counts``.
    ``start`` and ``after`` are scratch (d,) and (elements around a node,), ``scratch``
    ``measure_scratch``'s. Returns the squared length of the move taken."""
    d = x.shape[1]
    moving = False
    for k in range(d):
        start[k] = x[i, k]
        if proposal[k] - start[k] != 0:
            moving = True
    if not moving:
        return 0.0
    counts[PROPOSED] += 1
    first, last = inc_ptr[i], inc_ptr[i + 1]
    floor = np.inf  # over the elements that measure: a collapsed one's 0 would lower nothing
    for s in range(first, last):
        if measure[inc_elements[s]] != 0:
            floor = min(floor, measure[inc_elements[s]])
    fraction = 1.0
    for trial in range(halvings + 1):
        for k in range(d):  # the whole step is the proposal itself, as in the numpy path
            x[i, k] = proposal[k] if trial == 0 else start[k] + fraction * (proposal[k] - start[k])
        ok = True
        for s in range(first, last):
            e = inc_elements[s]
            value = element_measure(x, elements, e, is_hex, sign, scratch)
            if (measure[e] > 0 and value <= 0) or (keep_min and value < (floor if measure[e] != 0 else 0.0)):
                ok = False
                break
            after[s - first] = value
        if ok:
            for s in range(first, last):
                measure[inc_elements[s]] = after[s - first]
            if trial > 0:
                counts[SHORTENED] += 1
            moved = 0.0
            for k in range(d):
                moved += (x[i, k] - start[k]) ** 2
            return moved
        fraction *= 0.5
    for k in range(d):
        x[i, k] = start[k]
    counts[REJECTED] += 1
    return 0.0


@numba.njit(cache=True, nogil=True, error_model="numpy")
def guarded_sweep(indptr, indices, data, inv_diag, order, x, elements, inc_ptr, inc_elements, measure,
                  is_hex, sign, keep_min, halvings, counts):  # pragma: no cover - compiled
    """One guarded Gauss-Seidel sweep over the nodes ``order`` of ``x`` (in place): each proposes
    ``(W x)_i``, ``W = I - D^-1 A`` (A in CSR, sorted rows; the coefficients of ``Operator.classes``,
    summed in the same order), and ``guarded_move`` takes what passes. Returns the largest move."""
    d = x.shape[1]
    proposal = np.empty(d)
    start = np.empty(d)
    after = np.empty(_widest(inc_ptr))
    scratch = measure_scratch()
    largest = 0.0
    for i in order:
        for k in range(d):
            proposal[k] = 0.0
        for s in range(indptr[i], indptr[i + 1]):
            j = indices[s]
            c = 1.0 - inv_diag[i] * data[s] if j == i else -(inv_diag[i] * data[s])
            if c != 0:  # W holds no zeros (and its diagonal only where 1 / a_ii * a_ii != 1)
                for k in range(d):
                    proposal[k] += c * x[j, k]
        moved = guarded_move(i, proposal, x, elements, inc_ptr, inc_elements, measure, is_hex, sign,
                             keep_min, halvings, counts, start, after, scratch)
        largest = max(largest, moved)
    return np.sqrt(largest)


@numba.njit(cache=True, nogil=True, error_model="numpy")
def approach_pass(order, x, target, elements, inc_ptr, inc_elements, measure, is_hex, sign,
                  keep_min, halvings, counts):  # pragma: no cover - compiled
    """One pass of ``Guard.approach`` over the nodes ``order`` of ``x`` (in place): each moves
    toward its row of ``target`` by ``guarded_move``. Returns the largest move."""
    start = np.empty(x.shape[1])
    after = np.empty(_widest(inc_ptr))
    scratch = measure_scratch()
    largest = 0.0
    for i in order:
        moved = guarded_move(i, target[i], x, elements, inc_ptr, inc_elements, measure, is_hex,
                             sign, keep_min, halvings, counts, start, after, scratch)
        largest = max(largest, moved)
    return np.sqrt(largest)


@numba.njit(cache=True, nogil=True, error_model="numpy")
def ascent_pass(order, x, h, step, threshold, width, flat, elements, inc_ptr, inc_elements, measure,
                is_hex, sign, keep_min, halvings, counts):  # pragma: no cover - compiled
    """One pass of ``shape.raise_minimum`` over the nodes ``order``: each whose smallest measure
    around is at most ``threshold`` steps ``step[i]`` along the central-difference gradient of the
    soft minimum (temperature ``width``) of its measures (displacement 1e-3 h[i]; differences
    at most ``flat`` are no slope), guarded; ``step`` then grows by 1.5
    after a whole step, else shrinks to what was taken (a quarter if nothing), within
    [1e-4, 0.5] h."""
    d = x.shape[1]
    old = np.empty(d)
    gradient = np.empty(d)
    proposal = np.empty(d)
    start = np.empty(d)
    after = np.empty(_widest(inc_ptr))
    scratch = measure_scratch()
    for i in order:
        first, last = inc_ptr[i], inc_ptr[i + 1]
        local = np.inf
        for s in range(first, last):
            local = min(local, measure[inc_elements[s]])
        if not local <= threshold:
            continue
        delta = 1e-3 * h[i]
        for k in range(d):
            old[k] = x[i, k]
        for k in range(d):
            soft_plus = 0.0
            for side in range(2):
                x[i, k] = old[k] + (delta if side == 0 else -delta)
                total = 0.0
                for s in range(first, last):
                    value = element_measure(x, elements, inc_elements[s], is_hex, sign, scratch)
                    total += np.exp(-(value - local) / width)
                soft = -width * np.log(total)
                if side == 0:
                    soft_plus = soft
                else:
                    gradient[k] = soft_plus - soft
            x[i, k] = old[k]
        level = True
        for k in range(d):
            level = level and abs(gradient[k]) <= flat
        if level:  # rounding noise: the worst corners around do not depend on this node
            continue
        norm = 0.0
        for k in range(d):
            gradient[k] /= 2.0 * delta
            norm += gradient[k] * gradient[k]
        norm = np.sqrt(norm)
        if not norm > 0:
            continue
        for k in range(d):
            proposal[k] = old[k] + step[i] * (gradient[k] / norm)
        moved = np.sqrt(guarded_move(i, proposal, x, elements, inc_ptr, inc_elements, measure, is_hex,
                                     sign, keep_min, halvings, counts, start, after, scratch)) / step[i]
        factor = 1.5 if moved > 0.99 else (moved if moved > 0 else 0.25)
        step[i] = min(max(factor * step[i], 1e-4 * h[i]), 0.5 * h[i])


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _widest(indptr):  # pragma: no cover - compiled
    widest = 0
    for i in range(len(indptr) - 1):
        widest = max(widest, indptr[i + 1] - indptr[i])
    return widest


@numba.njit(cache=True, nogil=True)
def greedy_colours(order, elements, inc_ptr, inc_elements, n_points):  # pragma: no cover - compiled
    """Greedy colouring of the nodes ``order`` (in that order) so that no two nodes sharing an
    element have one colour: each takes the smallest colour no node of its elements has."""
    colour = np.full(n_points, -1, dtype=np.int64)
    stamp = np.full(_widest(inc_ptr) * elements.shape[1] + 1, -1, dtype=np.int64)
    for position in range(len(order)):
        i = order[position]
        for s in range(inc_ptr[i], inc_ptr[i + 1]):
            e = inc_elements[s]
            for k in range(elements.shape[1]):
                c = colour[elements[e, k]]
                if c >= 0:
                    stamp[c] = position
        c = 0
        while stamp[c] == position:
            c += 1
        colour[i] = c
    return colour


# --- the Python side ---------------------------------------------------------------------------------


@dataclass(frozen=True)
class Batches:
    """Free nodes in colour classes, one class after another (no two nodes of a class share an
    element): the nodes of a class move independently, so each class is split over threads, and
    the result does not depend on the number of threads."""

    nodes: np.ndarray
    bounds: np.ndarray  # class k is nodes[bounds[k]:bounds[k + 1]]

    @classmethod
    def colour(cls, guard: Guard, order: np.ndarray, n_points: int) -> Batches:
        """The greedy colour classes of the nodes ``order``, each in that order."""
        order = np.ascontiguousarray(order, dtype=np.int64)
        colours = greedy_colours(order, np.ascontiguousarray(guard.elements), guard.incidence_ptr,
                                 guard.incidence_elements, n_points)[order]
        by_class = np.argsort(colours, kind="stable")
        bounds = np.searchsorted(colours[by_class], np.arange(colours.max(initial=-1) + 2))
        return cls(order[by_class], bounds.astype(np.int64))

    def within(self, mask: np.ndarray) -> Batches:
        """The classes restricted to the nodes where ``mask`` holds."""
        keep = mask[self.nodes]
        sizes = np.diff(np.concatenate([[0], np.cumsum(keep)])[self.bounds])
        return Batches(self.nodes[keep], np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64))


def _each(order, run) -> float:
    """``run(nodes)`` over ``order``: at once for an array (sequential), or class by class for
    ``Batches``, each large class split over the cores (the kernels release the GIL). Returns
    the largest of the runs' results."""
    if not isinstance(order, Batches):
        return run(np.ascontiguousarray(order, dtype=np.int64))
    threads = available_threads()
    largest = 0.0
    for k in range(len(order.bounds) - 1):
        members = order.nodes[order.bounds[k] : order.bounds[k + 1]]
        if len(members) < 2 * THREAD_MIN_NODES:
            largest = max(largest, run(members))
            continue
        parts = np.array_split(members, max(1, min(threads, len(members) // THREAD_MIN_NODES)))
        largest = max(largest, *pool(threads).map(run, parts))
    return largest



def _geometry(guard: Guard) -> tuple:
    """The kernels' arguments describing ``guard``'s mesh and rules (its ``measure`` is updated in
    place by the kernels)."""
    if not guard.compiled_measure:
        raise ValueError("this guard's measure has no compiled form (see Guard.compiled_measure)")
    guard.measure = np.ascontiguousarray(guard.measure, dtype=np.float64)
    is_hex = guard.plane_sign is None
    return (np.ascontiguousarray(guard.elements), guard.incidence_ptr, guard.incidence_elements,
            guard.measure, is_hex, 1.0 if is_hex else guard.plane_sign, guard.keep_min, guard.halvings)


def _count(guard: Guard, counts: np.ndarray) -> None:
    guard.stats.proposed += int(counts[PROPOSED])
    guard.stats.shortened += int(counts[SHORTENED])
    guard.stats.rejected += int(counts[REJECTED])


def measure_elements(guard: Guard, coords: np.ndarray, which: np.ndarray) -> np.ndarray:
    """``guard.measure_elements(coords, which)``, compiled."""
    elements, *_, is_hex, sign, _, _ = _geometry(guard)
    return measure_all(np.ascontiguousarray(coords, dtype=np.float64), elements,
                       np.ascontiguousarray(which, dtype=np.int64), is_hex, sign)


def class_order(op: Operator) -> np.ndarray:
    """The operator's colour classes one after another: the order in which the compiled sweep
    reproduces the numpy path."""
    return np.concatenate([nodes for nodes, _ in op.classes]) if len(op.free) else op.free


def guarded_sweeps(guard: Guard, op: Operator, points: np.ndarray, max_sweeps: int,
                   order: np.ndarray | Batches, tolerance: float | None = None,
                   progress: Progress | None = None) -> SmoothResult:
    """``driver.run_sweeps(op, points, max_sweeps, tolerance, progress, guard.limit)`` with the sweeps
    in the compiled kernel, node by node in ``order`` (free nodes of ``op``), or for ``Batches``
    class by class over the cores: safe because the smoothers' matrices couple only nodes that
    share an element, which never share a class. ``guard`` must be built on ``op.columns``; its
    stats and measures are updated as the numpy path does."""
    if not np.array_equal(guard.columns, op.columns):
        raise ValueError("the guard must measure the operator's columns")
    geometry = _geometry(guard)
    matrix = op.matrix if op.matrix.has_sorted_indices else op.matrix.sorted_indices()
    inv_diag = np.zeros(matrix.shape[0])
    inv_diag[op.free] = 1.0 / matrix.diagonal()[op.free]
    coords = np.ascontiguousarray(points[:, op.columns], dtype=np.float64)
    tallies: list[np.ndarray] = []

    def run(nodes: np.ndarray) -> float:
        counts = np.zeros(3, dtype=np.int64)
        tallies.append(counts)
        return float(guarded_sweep(matrix.indptr, matrix.indices, matrix.data, inv_diag, nodes, coords,
                                   *geometry, counts))

    move, done, converged = 0.0, 0, False
    for done in range(1, max_sweeps + 1):
        move = _each(order, run)
        if progress is not None:
            progress(done, move)
        if reached(move, tolerance):
            converged = True
            break
    _count(guard, sum(tallies, np.zeros(3, dtype=np.int64)))
    return SmoothResult(_with_columns(points, op.columns, coords), done, converged, move)


def approach(guard: Guard, coords: np.ndarray, target: np.ndarray, order: np.ndarray | Batches,
             passes: int, tolerance: float) -> tuple[int, float]:
    """``Guard.approach`` compiled, node by node in ``order`` (or class by class for
    ``Batches``): ``coords`` (the guard's columns) moves toward ``target`` in place. Returns
    the passes made and the largest move of the last one."""
    geometry = _geometry(guard)
    work = np.ascontiguousarray(coords, dtype=np.float64)
    goal = np.ascontiguousarray(target, dtype=np.float64)
    tallies: list[np.ndarray] = []

    def run(nodes: np.ndarray) -> float:
        counts = np.zeros(3, dtype=np.int64)
        tallies.append(counts)
        return float(approach_pass(nodes, work, goal, *geometry, counts))

    done, largest = 0, 0.0
    while done < passes:
        done += 1
        largest = _each(order, run)
        if reached(largest, tolerance):
            break
    _count(guard, sum(tallies, np.zeros(3, dtype=np.int64)))
    if work is not coords:
        coords[:] = work
    return done, largest


def ascent(guard: Guard, coords: np.ndarray, order: np.ndarray, h: np.ndarray, step: np.ndarray,
           threshold: float) -> None:
    """One pass of the max-min ascent over the nodes ``order`` (``coords``, ``step`` and the guard's
    measures and stats updated in place; ``coords`` float64 C-contiguous, all of the guard's
    columns)."""
    geometry = _geometry(guard)
    tallies: list[np.ndarray] = []

    def run(nodes: np.ndarray) -> float:
        counts = np.zeros(3, dtype=np.int64)
        tallies.append(counts)
        ascent_pass(nodes, coords, h, step, threshold, SOFTMIN_WIDTH, FLAT, *geometry, counts)
        return 0.0

    _each(order, run)
    _count(guard, sum(tallies, np.zeros(3, dtype=np.int64)))
