"""The one driver of the linear smoothers: Gauss-Seidel sweeps, the tolerance test, exact solves.

A smoother is the matrix ``A`` of a quadratic energy (see ``smoothers/``). A node's update is its
exact local minimiser, ``p* = (W x)_p`` with ``W = I - diag(A)^-1 A``. Simultaneous (Jacobi) updates
diverge for the parallelogram energy, so the free nodes are split into colour classes that share no
coupling in ``A`` and one class is updated at a time: exactly Gauss-Seidel, one sparse product per
class, always convergent because the energy is convex.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from .topology import colour_classes

# Relative weight of the pull toward the current positions that keeps A_II invertible on odd meshes.
TIKHONOV = 1e-10

Progress = Callable[[int, float], None]
# A hook on every class update: (coords, class nodes, proposed positions) -> the positions to take
# (the move guard of guard.py); it may change ``coords`` of the class nodes only.
Limit = Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray]


class SingularSystemError(RuntimeError):
    """The exact solve failed even with the regularisation."""


@dataclass(frozen=True)
class Operator:
    """A smoother prepared for one mesh: its energy matrix, free nodes and Gauss-Seidel classes."""

    matrix: sp.csr_matrix
    free: np.ndarray  # indices of the nodes that move
    classes: tuple[tuple[np.ndarray, sp.csr_matrix], ...]  # (nodes, their rows of W)
    columns: np.ndarray  # coordinate columns that vary (a planar mesh keeps z exactly)


@dataclass(frozen=True)
class SmoothResult:
    points: np.ndarray
    sweeps: int
    converged: bool
    max_move: float  # largest node move of the last sweep (for --exact: of one more sweep)


def prepare(matrix: sp.csr_matrix, free: np.ndarray, points: np.ndarray,
            pattern: sp.csr_matrix | None = None) -> Operator:
    """Build the update operator ``W`` once and colour the free nodes by the coupling of ``A``
    (or by a wider ``pattern``, e.g. nodes sharing an element, which the move guard needs)."""
    diag = matrix.diagonal()
    free = free[diag[free] > 0]
    inv_diag = sp.diags(1.0 / diag[free])
    rows = matrix[free]
    # rows of W = I - D^-1 A: zero diagonal, so a class never reads its own members
    w_rows = (sp.identity(matrix.shape[0], format="csr")[free] - inv_diag @ rows).tocsr()
    w_rows.eliminate_zeros()
    position = np.full(matrix.shape[0], -1)
    position[free] = np.arange(len(free))
    coupling = matrix if pattern is None else pattern
    classes = tuple((nodes, w_rows[position[nodes]]) for nodes in colour_classes(coupling, free))
    used = np.unique(matrix.indices)
    varying = np.ptp(points[used], axis=0) > 0 if len(used) else np.zeros(3, dtype=bool)
    return Operator(matrix, free, classes, np.flatnonzero(varying))


def sweep(op: Operator, coords: np.ndarray, limit: Limit | None = None) -> float:
    """One Gauss-Seidel sweep over ``coords`` (modified in place); returns the largest move."""
    largest = 0.0
    for nodes, w in op.classes:
        new = w @ coords
        if limit is not None:
            new = limit(coords, nodes, new)
        move = np.sqrt(((new - coords[nodes]) ** 2).sum(axis=1)).max(initial=0.0)
        largest = max(largest, float(move))
        coords[nodes] = new
    return largest


def run_sweeps(
    op: Operator,
    points: np.ndarray,
    max_sweeps: int,
    tolerance: float | None = None,
    progress: Progress | None = None,
    limit: Limit | None = None,
) -> SmoothResult:
    """Sweep up to ``max_sweeps`` times; stop early once a sweep moves no node by ``tolerance``
    or more (an absolute length). ``limit`` filters every class update (the move guard)."""
    coords = points[:, op.columns].copy()
    move, done, converged = 0.0, 0, False
    for done in range(1, max_sweeps + 1):
        move = sweep(op, coords, limit)
        if progress is not None:
            progress(done, move)
        if tolerance is not None and move < tolerance:
            converged = True
            break
    return SmoothResult(_with_columns(points, op.columns, coords), done, converged, move)


def solve_exact(op: Operator, points: np.ndarray, progress: Progress | None = None) -> SmoothResult:
    """The converged result in one sparse solve: ``A_II x_I = -A_IB x_B``, the same factorisation
    for every coordinate, with a tiny pull toward the current positions against singular A_II."""
    coords = points[:, op.columns].copy()
    free = op.free
    a_rows = op.matrix[free]
    a_ii = a_rows[:, free].tocsc()
    fixed_part = coords.copy()
    fixed_part[free] = 0.0
    eps = TIKHONOV * float(a_ii.diagonal().mean()) if len(free) else 0.0
    rhs = -(a_rows @ fixed_part) + eps * coords[free]
    if len(free):
        system = (a_ii + eps * sp.identity(len(free), format="csc")).tocsc()
        try:
            lu = spla.splu(
                system,
                permc_spec="MMD_AT_PLUS_A",
                diag_pivot_thresh=0.0,
                options={"SymmetricMode": True},
            )
        except RuntimeError as exc:  # scipy reports an exactly singular factor this way
            raise SingularSystemError(str(exc)) from exc
        solution = lu.solve(np.asarray(rhs))
        if not np.all(np.isfinite(solution)):
            raise SingularSystemError("the exact solve produced non-finite coordinates")
        coords[free] = solution
    if progress is not None:
        progress(1, 0.0)
    residual_move = sweep(op, coords.copy()) if len(free) else 0.0
    return SmoothResult(_with_columns(points, op.columns, coords), 0, True, residual_move)


def _with_columns(points: np.ndarray, columns: np.ndarray, coords: np.ndarray) -> np.ndarray:
    out = points.copy()
    out[:, columns] = coords
    return out
