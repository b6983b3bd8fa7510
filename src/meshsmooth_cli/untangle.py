"""Untangling by a regularised barrier on the corner Jacobians, after Garanzha, Kaporin, Kudryavtseva,
Protais, Ray and Sokolov, "Foldover-free maps in 50 lines of code" (ACM TOG 2021).

Every element corner (a quad corner with its two edges, a hex corner with its three) has a Jacobian
``J`` (its edge vectors as columns, divided by the element's reference size ``h``) and the energy

    f(J) = (1 - theta) * tr(J^T J) / chi(det J)^(2/d) + theta * (det J^2 + 1) / chi(det J),
    chi(D) = (D + sqrt(eps^2 + D^2)) / 2,

which is finite for inverted corners while ``eps > 0`` and becomes a barrier as ``eps -> 0``. The
free coordinates minimise the sum by L-BFGS with an exact, vectorised gradient; between rounds
``eps`` shrinks with the smallest corner determinant (the paper's continuation), so inverted
corners are pushed out while valid ones can no longer fold. The first term measures shape (it is
smallest for square corners), the second size, so the result is also a shape-improved mesh.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from .cells import QUAD, ElementKind
from .quality import power_of_two_near

THETA = 1.0 / 128.0  # weight of the size term (the paper's choice)
ROUNDS = 40  # continuation rounds at most, but for a mesh still untangling (below)
# rounds more a whole mesh still tangled after ``ROUNDS`` may take while its worst corner keeps
# improving: better in each ``PROGRESS_WINDOW`` rounds than in all rounds before. Concave TFI
# patches 15% perturbed (600 quads, four seeds) kept 10-14 of 29-46 inverted quads after 40
# rounds of the whole mesh, their worst corner rising all along, and untangled in 77-84
MORE_ROUNDS = 160
PROGRESS_WINDOW = 10
INNER_ITERATIONS = 200  # L-BFGS iterations per round at most
CHECK_ITERATIONS = 3  # ... in a round after one that left the mesh valid
ENERGY_STALL = 1e-3  # stop once valid and a round lowers the energy by less than this fraction
EPS_FLOOR = 1e-10
LBFGS_RTOL = 1e-6  # an L-BFGS run stops when an iteration lowers the energy by less than this fraction
# an L-BFGS run's first step (no pairs yet) moves no coordinate by more than this, in the frame's
# unit (about an edge length)
FIRST_STEP = 0.1


@dataclass(frozen=True)
class Frame:
    """The coordinates the barrier works in: the mesh plane for quads (oriented so the mesh's
    normal is +z there), space for hexes, in units of about an edge length (``unit``, a power of
    two: dividing by it is exact), so that the untangler and the ascent behave alike on a mesh in
    micrometres or in kilometres. Fixed nodes are never written back."""

    axes: np.ndarray | None  # columns of ``points`` for an axis-aligned plane or space
    basis: np.ndarray | None  # (2, 3) orthonormal in-plane basis for a tilted plane
    origin: np.ndarray
    unit: float = 1.0

    def local(self, points: np.ndarray) -> np.ndarray:
        if self.axes is not None:
            return points[:, self.axes] / self.unit
        return ((points - self.origin) @ self.basis.T) / self.unit

    def place(self, points: np.ndarray, local: np.ndarray, free: np.ndarray) -> np.ndarray:
        out = points.copy()
        if self.axes is not None:
            out[np.ix_(free, self.axes)] = local[free] * self.unit
        else:
            out[free] = self.origin + (local[free] * self.unit) @ self.basis
        return out


def frame(points: np.ndarray, elements: np.ndarray, kind: ElementKind, normal: np.ndarray | None,
          length: float = 1.0) -> Frame:
    """The working frame: ``normal`` is the quad mesh's (``quality.quad_orientation``), ``length``
    the mesh's mean edge length (its unit is the nearest power of two). A tilted plane passes
    through an element's node (point 0 may be no node of the mesh, off its plane: free nodes were
    placed in a parallel plane)."""
    unit = power_of_two_near(length)
    if kind is not QUAD:
        return Frame(np.arange(3), None, np.zeros(3), unit)
    if normal is None:  # no orientation (zero total area): the plane of least extent
        axis = int(np.argmin(np.ptp(points, axis=0)))
        normal = np.eye(3)[axis]
    axis = int(np.argmax(np.abs(normal)))
    if np.isclose(abs(normal[axis]), 1.0, rtol=0, atol=1e-12):
        axes = np.array([(axis + 1) % 3, (axis + 2) % 3])
        return Frame(axes if normal[axis] > 0 else axes[::-1], None, np.zeros(3), unit)
    u = np.cross(normal, np.eye(3)[np.argmin(np.abs(normal))])
    u /= np.linalg.norm(u)
    origin = points[elements[0, 0] if len(elements) else 0].copy()
    return Frame(None, np.stack([u, np.cross(normal, u)]), origin, unit)


@dataclass(frozen=True)
class Barrier:
    """The corner energy of one mesh. ``edges`` maps the free coordinates to every corner's edge
    vectors divided by its element's reference size (one sparse product; ``scatter``, its
    transpose, sends the gradient back); ``offset`` holds the fixed nodes' part. Rows are edge
    major (edge k of corner i is row k * M + i), so each component of each edge is one contiguous
    array over the M corners and the arithmetic runs on long vectors."""

    edges: sp.csr_matrix  # (d * M, n_free)
    scatter: sp.csr_matrix  # edges.T
    offset: np.ndarray  # (d, d * M): component c of every row, applied to the fixed nodes
    free: np.ndarray  # indices of the free nodes
    dim: int

    def corner_edges(self, x: np.ndarray) -> np.ndarray:
        """(d, d, M): component c of edge k of corner i at [c, k, i], for free coordinates ``x``
        given component first, (d, n_free)."""
        d = self.dim
        out = np.empty_like(self.offset)
        for c in range(d):
            out[c] = self.edges @ x[c]
        out += self.offset
        return out.reshape(d, d, -1)

    def determinants(self, x: np.ndarray) -> np.ndarray:
        return _det_and_cofactors(self.corner_edges(x))[0]

    def two_loop(self, grad, s, y, rho, history) -> np.ndarray:
        """The L-BFGS direction (``directions``) for ``minimise``."""
        return directions(grad, s, y, rho, history)

    def energy(self, x: np.ndarray, eps: float, want_gradient: bool = True):
        """Total energy and its gradient with respect to the free coordinates ``x`` (d, n_free)."""
        e = self.corner_edges(x)
        d = self.dim
        det, cofactors = _det_and_cofactors(e)
        root = np.sqrt(eps * eps + det * det)
        inv_chi = 1.0 / _chi(det, root, eps)
        scale = inv_chi if d == 2 else np.square(np.cbrt(inv_chi))  # chi^(-2/d)
        shape = np.einsum("cki,cki->i", e, e)  # the trace of J^T J
        shape *= scale
        size = det * det
        size += 1.0
        size *= inv_chi
        total = float((1.0 - THETA) * shape.sum() + THETA * size.sum())
        if not want_gradient:
            return total, None
        dchi = 1.0 / (inv_chi * root)  # d chi / d det = chi / root
        d_det = ((1.0 - THETA) * (-2.0 / d) * shape * dchi + THETA * (2.0 * det - size * dchi)) * inv_chi
        cofactors *= d_det
        cofactors += ((2.0 * (1.0 - THETA)) * scale) * e  # d energy / d edges, (d, d, M)
        rows = cofactors.reshape(d, -1)
        return total, np.stack([self.scatter @ rows[c] for c in range(d)])


def barrier(points_local: np.ndarray, elements: np.ndarray, kind: ElementKind,
            free: np.ndarray, compiled: bool = False, sizes: np.ndarray | None = None):
    """The corner energy of ``elements``, their reference sizes ``sizes`` (by default from
    ``points_local``: ``reference_sizes``; a part of a mesh passes its share of the whole mesh's).
    With ``compiled`` (needs numba) a ``barrier_kernels.CompiledBarrier``: the same energy, computed
    per corner from the element table, several times faster and without the sparse matrices."""
    n_points, d = len(points_local), kind.dim
    h = reference_sizes(points_local, elements, kind) if sizes is None else sizes
    if compiled:
        from .barrier_kernels import compiled_barrier

        return compiled_barrier(points_local, elements, kind, free, h)
    corners = elements[:, kind.corners].reshape(-1, d + 1)
    rows = np.arange(len(corners) * d)  # edge major: row k * M + i
    inv_h = np.tile(np.repeat(1.0 / h, kind.n_nodes), d)
    matrix = sp.csr_matrix(
        (np.concatenate([inv_h, -inv_h]),
         (np.concatenate([rows, rows]),
          np.concatenate([corners[:, 1:].T.ravel(), np.tile(corners[:, 0], d)]))),
        shape=(len(rows), n_points))
    fixed = np.ones(n_points, dtype=bool)
    fixed[free] = False
    offset = np.ascontiguousarray((matrix[:, np.flatnonzero(fixed)] @ points_local[fixed][:, :d]).T)
    edges_free = matrix[:, free].tocsr()
    return Barrier(edges_free, edges_free.T.tocsr(), offset, free, d)


def reference_sizes(points_local: np.ndarray, elements: np.ndarray, kind: ElementKind) -> np.ndarray:
    """Each element's mean edge length, averaged once over the elements around its nodes to damp
    perturbations. One edge at a time, so no (elements, edges, d) arrays."""
    length = np.empty((len(elements), len(kind.edges)))
    for j, (a, b) in enumerate(kind.edges):
        diff = points_local[elements[:, b]] - points_local[elements[:, a]]
        diff *= diff
        np.sqrt(diff.sum(axis=1), out=length[:, j])
    h = length.mean(axis=1)
    del length
    nodes = elements.ravel()
    count = np.maximum(np.bincount(nodes, minlength=len(points_local)), 1.0)
    around = np.bincount(nodes, np.repeat(h, elements.shape[1]), len(points_local)) / count
    return np.maximum(around[elements].mean(axis=1), 1e-300)


@dataclass(frozen=True)
class UntangleResult:
    local: np.ndarray  # the node coordinates in the frame
    rounds: int
    evaluations: int
    min_det: float  # smallest normalised corner determinant at the end


def minimise(energy, local: np.ndarray, rounds: int = ROUNDS, eps: float | None = None,
             iterations: int = INNER_ITERATIONS, more_rounds: int = 0) -> UntangleResult:
    """Continuation on ``eps``: L-BFGS rounds until no corner is inverted and the energy stalls,
    at most ``rounds``, and up to ``more_rounds`` more while a tangled mesh's worst corner keeps
    improving (``PROGRESS_WINDOW``). ``energy``: a ``Barrier`` or a
    ``barrier_kernels.CompiledBarrier``.

    Without ``eps`` it starts from the smallest determinant when tangled, and at the floor when
    valid: the energy is then a barrier, so a valid mesh only improves its shape, never folds.
    ``iterations`` bounds the L-BFGS iterations of a round that starts tangled or is the first."""
    d = energy.dim
    x = np.ascontiguousarray(local[energy.free, :d].T)  # component first, as the barrier wants
    if x.shape[1] == 0:  # nothing may move
        return UntangleResult(local.copy(), 0, 0, float(energy.determinants(x).min(initial=np.inf)))
    min_det = float(energy.determinants(x).min())
    if eps is None:
        eps = EPS_FLOOR if min_det > 0 else _next_eps(min_det, 1.0, sigma=0.1)
    evaluations, done, limit, worst = 0, 0, rounds, []
    while done < limit:
        done += 1
        # once valid after a round, the next mostly confirms the stall: a few iterations tell
        budget = CHECK_ITERATIONS if done > 1 and min_det > 0 else iterations
        x, before, after, used = lbfgs(lambda y, eps=eps: energy.energy(y, eps), x, budget,
                                       two_loop=energy.two_loop)
        evaluations += used
        sigma = max(1.0 - after / before, 0.1) if before > 0 else 0.1
        min_det = float(energy.determinants(x).min())
        worst.append(min_det)
        if min_det > 0 and before - after <= ENERGY_STALL * abs(after):
            break
        eps = _next_eps(min_det, eps, sigma)
        if done == limit and min_det <= 0 and limit < rounds + more_rounds and _gaining(worst):
            limit = min(limit + PROGRESS_WINDOW, rounds + more_rounds)
    out = local.copy()
    out[energy.free, :d] = x.T
    return UntangleResult(out, done, evaluations, min_det)


def lbfgs(fun, x: np.ndarray, iterations: int, memory: int = 8, rtol: float | None = None,
          two_loop=None) -> tuple[np.ndarray, float, float, int]:
    """Limited-memory BFGS (two-loop recursion) with an Armijo backtracking line search; stops
    when an iteration lowers ``fun`` by less than ``rtol`` of its value. Returns (x, the first and
    the last value, evaluations). ``two_loop`` computes the search direction (``directions``, or
    the compiled ``barrier_kernels.directions``: the same recursion in one call).

    Hand-written because it is short, and scipy's L-BFGS-B spends most of the time in its own
    bookkeeping on these problems; backtracking also never accepts a non-finite energy. The pairs
    (s, y) live in ``memory + 1`` preallocated slots: a new pair is written to a slot outside the
    history, so a rejected one (s.y too small) overwrites nothing."""
    rtol = LBFGS_RTOL if rtol is None else rtol
    two_loop = directions if two_loop is None else two_loop
    value, grad = fun(x)
    first = value
    # the pairs in single precision: half the memory (on a 200k-quad mesh 58 -> 29 MB, auto's
    # peak), and a search direction only needs to be close; dot products still sum in double
    s = np.empty((memory + 1, *x.shape), dtype=np.float32)
    y = np.empty_like(s)
    rho = np.zeros(memory + 1)
    history: list[int] = []  # slots, oldest first
    evaluations = 1
    for _ in range(iterations):
        direction = two_loop(grad, s, y, rho, np.array(history, dtype=np.int64))
        slope = _dot(grad, direction)
        if slope >= 0:  # not a descent direction: restart from the gradient
            history.clear()
            direction, slope = -grad, -_dot(grad, grad)
        step = 1.0
        # one trial buffer per line search, and a rejected gradient dropped before the next
        # evaluation: these arrays are auto's peak of memory on large meshes
        trial = np.empty_like(x)
        for _ in range(40):
            np.multiply(direction, step, out=trial)
            trial += x
            new_value, new_grad = fun(trial)
            evaluations += 1
            if np.isfinite(new_value) and new_value <= value + 1e-4 * step * slope:
                break
            new_grad = None
            step *= 0.5
        else:
            break
        slot = min(set(range(memory + 1)) - set(history))
        np.subtract(trial, x, out=s[slot])
        np.subtract(new_grad, grad, out=y[slot])
        sy = _dot(s[slot], y[slot])
        if sy > 1e-300:
            rho[slot] = 1.0 / sy
            history.append(slot)
            del history[:-memory]
        decrease = value - new_value
        x, value, grad = trial, new_value, new_grad
        if decrease <= rtol * abs(value):
            break
    return x, first, value, evaluations


def directions(grad: np.ndarray, s: np.ndarray, y: np.ndarray, rho: np.ndarray,
               history: np.ndarray) -> np.ndarray:
    """The L-BFGS search direction ``-H grad`` from the pairs ``s[i], y[i]`` (``rho[i] = 1 / s.y``)
    of the slots ``history`` (oldest first); without pairs a gradient step of ``FIRST_STEP`` at most."""
    direction = -grad
    alphas = []
    for i in history[::-1]:
        a = rho[i] * _dot(s[i], direction)
        alphas.append(a)
        direction -= a * y[i]
    if len(history):
        last = history[-1]
        direction *= _dot(s[last], y[last]) / _dot(y[last], y[last])
    else:
        direction *= FIRST_STEP / max(float(np.abs(grad).max()), 1e-300)
    for i, a in zip(history, reversed(alphas), strict=True):
        b = rho[i] * _dot(y[i], direction)
        direction += (a - b) * s[i]
    return direction


def _gaining(worst: list[float]) -> bool:
    """Whether the worst corner after each round (``worst``) was better in the last
    ``PROGRESS_WINDOW`` rounds than in every round before them."""
    return len(worst) > PROGRESS_WINDOW and max(worst[-PROGRESS_WINDOW:]) > max(worst[:-PROGRESS_WINDOW])


def _dot(a: np.ndarray, b: np.ndarray) -> float:
    """Sum of the products in double precision, without BLAS (whose threads stall on a busy
    machine)."""
    return float(np.einsum("ij,ij->", a, b, dtype=np.float64))


def _chi(det: np.ndarray, root: np.ndarray, eps: float) -> np.ndarray:
    """``(D + sqrt(eps^2 + D^2)) / 2`` without the cancellation that makes it 0 for D << -eps."""
    negative = np.minimum(det, 0.0)
    return np.where(det >= 0, 0.5 * (det + root), eps * eps / (2.0 * (root - negative)))


def _next_eps(min_det: float, eps: float, sigma: float) -> float:
    """The paper's update: eps follows the worst corner, and vanishes once all are well valid."""
    mu = (1.0 - sigma) * 0.5 * (min_det + np.sqrt(eps * eps + min_det * min_det))
    if min_det < mu:
        return max(2.0 * np.sqrt(mu * (mu - min_det)), EPS_FLOOR)
    return EPS_FLOOR


def _det_and_cofactors(e: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Determinants (M,) of the corner matrices ``e`` (d, d, M) [component, edge, corner] and
    their derivatives with respect to each entry (the cofactors, same layout)."""
    cof = np.empty_like(e)
    if e.shape[0] == 2:
        a, b = e[:, 0], e[:, 1]
        cof[0, 0], cof[1, 0], cof[0, 1], cof[1, 1] = b[1], -b[0], -a[1], a[0]
    else:
        for k in range(3):  # d det / d edge_k = edge_{k+1} x edge_{k+2}
            u, v = e[:, (k + 1) % 3], e[:, (k + 2) % 3]
            cof[0, k] = u[1] * v[2] - u[2] * v[1]
            cof[1, k] = u[2] * v[0] - u[0] * v[2]
            cof[2, k] = u[0] * v[1] - u[1] * v[0]
    return (e[:, 0] * cof[:, 0]).sum(axis=0), cof
