"""The one driver of the linear smoothers: Gauss-Seidel sweeps, the tolerance test, exact solves.

A smoother is the matrix ``A`` of a quadratic energy (see ``smoothers/``). A node's update is its
exact local minimiser, ``p* = (W x)_p`` with ``W = I - diag(A)^-1 A``. Simultaneous (Jacobi) updates
diverge for the parallelogram energy, so the free nodes are split into colour classes that share no
coupling in ``A`` and one class is updated at a time: exactly Gauss-Seidel, one sparse product per
class, always convergent because the energy is convex.

On meshes with at least ``preload.COMPILED_MIN_FREE`` free nodes and numba installed (the ``fast``
extra), the sweep is a compiled kernel instead (``kernels.py``): plain Gauss-Seidel in a node order
renumbered by reverse Cuthill-McKee for memory locality, over the free rows of ``-A`` stored once
as int8/int32 CSR. Both orders are Gauss-Seidel on the same energy and converge to the same
minimiser; their intermediate sweeps differ. Below the threshold the numpy sweep costs
milliseconds, and numba's import and first-call latency would cost more.
"""

from __future__ import annotations

import importlib.util
import os
from collections.abc import Callable
from dataclasses import dataclass
from functools import cached_property, partial
from typing import TYPE_CHECKING

import numpy as np
import scipy.sparse as sp

from . import preload
from .preload import compiled_available
from .topology import colour_classes

if TYPE_CHECKING:
    from .setup_kernels import Corners

# Relative weight of the pull toward the current positions that keeps A_II invertible on odd meshes;
# the direct solves take it out again by iterative refinement with their factor (``_refined``), at
# most REFINE_STEPS back-substitutions, until a step is below REFINE_TOLERANCE of the coordinates
TIKHONOV = 1e-10
REFINE_STEPS = 30
REFINE_TOLERANCE = 1e-14

Progress = Callable[[int, float], None]
# A hook on every class update: (coords, class nodes, proposed positions) -> the positions to take
# (the move guard of guard.py); it may change ``coords`` of the class nodes only.
Limit = Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray]

# the file's node order is kept for the sweep when its coupled nodes lie at most this many times as
# far apart (mean index distance, over this many sampled matrix entries) as in RCM order
LOCAL_ENOUGH = 1.5
LOCALITY_SAMPLE = 1 << 16
# 3D systems from which the exact solve runs iteratively (AMG or compiled PCG; see exact_solver)
ITERATIVE_MIN_FREE = 20_000
ITERATIVE_TOLERANCE = 1e-13  # relative residual; the solution then agrees with PARDISO's to 1e-11
ITERATIVE_MAX_STEPS = 50_000
# PARDISO solves a 3D system only if its analysis expects at most this share of the memory available
# (else the compiled PCG: 15-22x slower, in little memory)
PARDISO_MEMORY_SHARE = 0.8
AMG_MAX_STEPS = 1_000  # the Laplacian took 52 at 475k free nodes
AMG_OPTIONS: dict = {"smooth": None}
EXACT_SOLVERS = ("amg", "pcg", "pardiso", "splu")


class SingularSystemError(RuntimeError):
    """The exact solve failed even with the regularisation."""


@dataclass(frozen=True)
class CompiledRows:
    """The free rows of ``-A`` without their diagonal, renumbered, for the compiled sweep."""

    order: np.ndarray  # node renumbering, new -> old: free nodes first (RCM order), then the rest
    indptr: np.ndarray  # int64, one row per free node
    indices: np.ndarray  # int32 columns in the new numbering
    coef: np.ndarray  # int8 when every entry is a small integer, else float64
    scale: np.ndarray  # 1 / diag(A) of the free rows


@dataclass(frozen=True)
class Operator:
    """A smoother prepared for one mesh: its energy matrix, free nodes and sweep data.

    ``classes`` (built on first use) splits the free nodes into sets with no coupling in ``A``,
    each with its rows of ``W``: updating one set at a time is a Gauss-Seidel sweep, which the numpy
    path runs and a caller can use to update independent nodes together.
    """

    matrix: sp.csr_matrix | None  # None where only the compiled sweep runs (``prepare``)
    free: np.ndarray  # indices of the nodes that move
    columns: np.ndarray  # coordinate columns that vary (a planar mesh keeps z exactly)
    compiled: CompiledRows | None = None  # set when sweeps run in the compiled kernel
    colours: tuple[np.ndarray, ...] | None = None  # classes made by the caller (e.g. the guard's)
    # the compiled route without its rows (``prepare``'s ``rows_later``): a sweep reads the matrix
    # (its free rows in their order, as the rows of a local numbering), the PCG makes the rows
    rows_later: bool = False

    @cached_property
    def classes(self) -> tuple[tuple[np.ndarray, sp.csr_matrix], ...]:
        """(nodes, their rows of W = I - D^-1 A) for every colour class of the free nodes."""
        matrix, free = self.matrix, self.free
        inv_diag = sp.diags(1.0 / matrix.diagonal()[free])
        # rows of W: zero diagonal, so a class never reads its own members
        w_rows = (sp.identity(matrix.shape[0], format="csr")[free] - inv_diag @ matrix[free]).tocsr()
        w_rows.eliminate_zeros()
        position = np.full(matrix.shape[0], -1)
        position[free] = np.arange(len(free))
        colours = colour_classes(matrix, free) if self.colours is None else self.colours
        return tuple((nodes, w_rows[position[nodes]]) for nodes in colours)


@dataclass(frozen=True)
class SmoothResult:
    points: np.ndarray
    sweeps: int
    converged: bool
    max_move: float  # largest node move of the last sweep (for --exact: of one more sweep)
    solver: str | None = None  # which of EXACT_SOLVERS made an exact solve
    gap: float | None = None  # guarded moves toward a target: the largest distance left to it


def prepare(
    matrix: sp.csr_matrix, free: np.ndarray, points: np.ndarray, compiled: bool | None = None,
    colours: tuple[np.ndarray, ...] | None = None, local: bool = False, sweeps_only: bool = False,
    rows_later: bool = False,
) -> Operator:
    """Prepare the sweeps of ``A`` over the nodes ``free`` once. ``colours`` gives the classes
    (each a subset of ``free`` independent in ``A``, e.g. sharing no element, as the numpy move
    guard needs); ``compiled`` chooses the sweep (None: the compiled kernel when numba is
    installed, the mesh is large enough and no colours ask for classes); ``local``: the nodes'
    order is local already (``numbering.py``), and the compiled sweep keeps it. ``sweeps_only``:
    nothing but unguarded sweeps will run, so where the compiled sweep's rows are made the matrix
    is not kept (on 1M grid hexes the parallelogram matrix is 235 MB, its rows 111 MB).
    ``rows_later``: an exact solve, whose one sweep (``solve_exact``'s residual) can read the
    matrix: in a local numbering the compiled rows are made only if its PCG needs them (35-50 ms
    and 50 MB on 512k Gmsh hexes, parallelogram)."""
    diag = matrix.diagonal()
    free = free[diag[free] > 0]
    columns = varying_columns(points, np.diff(matrix.indptr) > 0)  # nodes with a row (A is symmetric)
    if compiled is None:
        compiled = colours is None and _compiled_sweep_wanted(len(free))
    compiled = compiled and len(columns) in (2, 3)
    later = bool(compiled and rows_later and local)
    rows = _compiled_rows(matrix, free, diag, local) if compiled and not later else None
    if colours is not None:  # drop what the diagonal test removed from ``free``
        kept = np.zeros(matrix.shape[0], dtype=bool)
        kept[free] = True
        colours = tuple(c for c in (c[kept[c]] for c in colours) if len(c))
    return Operator(None if sweeps_only and rows is not None else matrix, free, columns, rows,
                    colours, later)


def prepare_sweeps(corners: Corners, couplings: tuple[np.ndarray, np.ndarray, bool],
                   free: np.ndarray, points: np.ndarray) -> Operator | None:
    """``prepare`` for unguarded sweeps alone in a local numbering (``sweeps_only``, ``local``),
    without the matrix: the compiled sweep's rows written from the corner table
    (``setup_kernels.sweep_rows``: the same rows, each in its own order). None where the sweep
    would not be the compiled one; the caller then builds the matrix for ``prepare``. ``columns``
    come from the nodes of the elements (``prepare``: those with a matrix row, the same but at a
    node of a fully collapsed element)."""
    from .setup_kernels import sweep_rows

    columns = varying_columns(points, np.diff(corners.ptr) > 0)
    if len(columns) not in (2, 3) or not _compiled_sweep_wanted(len(free)):
        return None
    order, indptr, indices, coef, diagonal = sweep_rows(corners, *couplings, free)
    if not _compiled_sweep_wanted(len(diagonal)):  # fewer rows with a positive diagonal
        return None
    rows = CompiledRows(order, indptr, indices, coef, 1.0 / diagonal)
    return Operator(None, order[: len(diagonal)], columns, rows)


def varying_columns(points: np.ndarray, used: np.ndarray) -> np.ndarray:
    """The coordinate columns that vary over the ``used`` nodes (a planar mesh keeps z exactly)."""
    # column by column, each selected by the mask: 3x faster than gathering the (n, 3) rows
    varying = (np.array([np.ptp(c[used]) > 0 for c in points.T]) if used.any()
               else np.zeros(points.shape[1], dtype=bool))
    return np.flatnonzero(varying)


def _compiled_sweep_wanted(n_free: int) -> bool:
    return compiled_available() and n_free >= preload.COMPILED_MIN_FREE


def sweep_order(matrix: sp.csr_matrix) -> np.ndarray:
    """The node order of the compiled sweep: the file's own when it is about as local as reverse
    Cuthill-McKee's (mean index distance of coupled nodes at most ``LOCAL_ENOUGH`` times RCM's),
    else RCM's. Reading the matrix rows in file order costs a third to a fifth of reading them in
    RCM order, and on grids the sweep then runs at the same speed."""
    from .setup_kernels import reverse_cuthill_mckee  # scipy's algorithm, compiled

    rcm = reverse_cuthill_mckee(matrix)
    if matrix.nnz == 0:
        return rcm
    entries = np.linspace(0, matrix.nnz - 1, min(matrix.nnz, LOCALITY_SAMPLE)).astype(np.int64)
    rows = np.searchsorted(matrix.indptr, entries, side="right") - 1
    cols = matrix.indices[entries]
    position = np.empty(len(rcm), dtype=np.int64)
    position[rcm] = np.arange(len(rcm))
    file_distance = np.abs(rows - cols).mean()
    rcm_distance = np.abs(position[rows] - position[cols]).mean()
    return np.arange(len(rcm)) if file_distance <= LOCAL_ENOUGH * rcm_distance else rcm


def _compiled_rows(matrix: sp.csr_matrix, free: np.ndarray, diag: np.ndarray,
                   local: bool) -> CompiledRows:
    from .setup_kernels import renumbered_rows

    n = matrix.shape[0]
    is_free = np.zeros(n, dtype=bool)
    is_free[free] = True
    if local:  # the free nodes in their order, then the others
        order = np.concatenate([np.flatnonzero(is_free), np.flatnonzero(~is_free)])
    else:
        base = sweep_order(matrix)
        order = np.concatenate([base[is_free[base]], base[~is_free[base]]]).astype(np.int64)
    new_index = np.empty(n, dtype=np.int32)
    new_index[order] = np.arange(n, dtype=np.int32)
    rows = order[: len(free)]
    indptr, columns, coef = renumbered_rows(matrix.indptr, matrix.indices, matrix.data, rows, new_index)
    scale = 1.0 / diag[rows]
    return CompiledRows(order, indptr, columns, coef, scale)


def sweep(op: Operator, coords: np.ndarray, limit: Limit | None = None) -> float:
    """One Gauss-Seidel sweep over ``coords`` (modified in place); returns the largest move."""
    if op.compiled is not None and limit is None:
        renumbered = coords[op.compiled.order]
        move = _compiled_sweep(op.compiled, renumbered)
        coords[op.compiled.order] = renumbered
        return move
    if op.rows_later and limit is None:
        from .kernels import matrix_sweep

        return float(matrix_sweep(op.matrix.indptr, op.matrix.indices, op.matrix.data, op.free,
                                  coords))
    return colour_sweep(op, coords, limit)


def compiled_rows(op: Operator) -> CompiledRows | None:
    """The compiled sweep's rows of ``op``: its own, or made now where it has them later."""
    if op.compiled is None and op.rows_later:
        return _compiled_rows(op.matrix, op.free, op.matrix.diagonal(), True)
    return op.compiled


def colour_sweep(op: Operator, coords: np.ndarray, limit: Limit | None = None) -> float:
    """One sweep one colour class at a time, a sparse product each (numpy, any mesh); ``limit``
    filters every class update (the move guard)."""
    largest = 0.0
    for nodes, w in op.classes:
        new = w @ coords
        old = coords[nodes]  # a copy: ``limit`` moves ``coords`` itself
        if limit is not None:
            new = limit(coords, nodes, new)
        move = np.sqrt(((new - old) ** 2).sum(axis=1)).max(initial=0.0)
        largest = max(largest, float(move))
        coords[nodes] = new
    return largest


def _compiled_sweep(rows: CompiledRows, renumbered: np.ndarray) -> float:
    from .kernels import SWEEPS

    kernel = SWEEPS[renumbered.shape[1]]
    return float(kernel(rows.indptr, rows.indices, rows.coef, rows.scale, renumbered))


def run_sweeps(
    op: Operator,
    points: np.ndarray,
    max_sweeps: int,
    tolerance: float | None = None,
    progress: Progress | None = None,
    limit: Limit | None = None,
) -> SmoothResult:
    """Sweep up to ``max_sweeps`` times; stop early once a sweep moves no node by ``tolerance``
    or more (an absolute length). ``limit`` filters every class update (the move guard), which
    runs the colour-class sweep."""
    coords = points[:, op.columns]
    rows = compiled_rows(op) if limit is None else None
    # the compiled kernel sweeps renumbered coordinates: renumber once, map back at the end
    coords = np.ascontiguousarray(coords[rows.order] if rows is not None else coords)
    move, done, converged = 0.0, 0, False
    for done in range(1, max_sweeps + 1):
        move = _compiled_sweep(rows, coords) if rows is not None else colour_sweep(op, coords, limit)
        if progress is not None:
            progress(done, move)
        if reached(move, tolerance):
            converged = True
            break
    if rows is not None:
        renumbered, coords = coords, np.empty_like(coords)
        coords[rows.order] = renumbered
    return SmoothResult(_with_columns(points, op.columns, coords), done, converged, move)


def reached(move: float, tolerance: float | None) -> bool:
    """Whether a sweep of largest move ``move`` ends a run to ``tolerance`` (an absolute length):
    below it, or no move at all (a fixed point, also where the tolerance is 0: a mesh whose
    edges have no length)."""
    return tolerance is not None and (move < tolerance or move == 0)


def solve_exact(
    op: Operator, points: np.ndarray, progress: Progress | None = None, solver: str | None = None,
    residual: bool = True,
) -> SmoothResult:
    """The converged result in one solve of ``A_II x_I = -A_IB x_B`` for every coordinate (one
    factorisation or one AMG hierarchy for all), with a tiny pull toward the current positions
    against singular A_II.
    ``solver`` forces one of ``EXACT_SOLVERS`` (None: ``exact_solver``'s choice); ``residual``
    False skips the sweep that measures ``max_move`` (0 then)."""
    coords = points[:, op.columns].copy()
    if len(op.free):
        system, rhs, pull, eps = _interior_system(op, coords)
        chosen = solver or exact_solver(op, system)
        if chosen == "pardiso":
            # PARDISO reads the upper triangle only: the full matrix would add to its peak
            upper, system = sp.triu(system, format="csr"), None
            # unless forced, PARDISO when its factor fits in memory, else the compiled PCG
            can_fall_back = solver is None and _pcg_possible(op)
            budget = PARDISO_MEMORY_SHARE * available_memory() if can_fall_back else None
            try:
                solution = _pardiso_solve(upper, rhs, budget, pull, eps)
            except PardisoTooLarge:
                chosen = "pcg"
            upper = None
        if chosen == "pcg":
            system = None  # the compiled PCG reads the operator's own rows
            solution = _unpulled(lambda shift, b: _pcg_solve(op, eps + shift, b), rhs, pull, eps)
        elif chosen == "splu":
            solution = _splu_solve(system, rhs, pull, eps)
        elif chosen == "amg":
            solution = _unpulled(partial(_amg_solve, system), rhs, pull, eps)
        if not np.all(np.isfinite(solution)):
            raise SingularSystemError("the exact solve produced non-finite coordinates")
        coords[op.free] = solution
    if progress is not None:
        progress(1, 0.0)
    residual_move = sweep(op, coords.copy()) if len(op.free) and residual else 0.0
    return SmoothResult(_with_columns(points, op.columns, coords), 0, True, residual_move,
                        chosen if len(op.free) else None)


def _interior_system(op: Operator, coords: np.ndarray
                     ) -> tuple[sp.csr_matrix, np.ndarray, np.ndarray, float]:
    """``A_II + eps I``, its right-hand sides, the pull toward ``coords`` in them (what the solves
    take out again) and ``eps``; the row and column slices of ``A`` die here, so they do not add
    to the peak memory of the solve."""
    free = op.free
    a_rows = op.matrix[free]
    fixed_part = coords.copy()
    fixed_part[free] = 0.0
    a_ii = a_rows[:, free].tocsr()
    eps = TIKHONOV * float(a_ii.diagonal().mean())
    pull = eps * coords[free]
    rhs = np.asarray(-(a_rows @ fixed_part) + pull)
    del a_rows, fixed_part
    a_ii.setdiag(a_ii.diagonal() + eps)  # in place: every free node has its diagonal entry
    return a_ii, rhs, pull, eps


def exact_solver(op: Operator, a_ii: sp.csr_matrix) -> str:
    """Which of ``EXACT_SOLVERS`` solves ``A_II``: for a 3D system of at least
    ``ITERATIVE_MIN_FREE`` free nodes, CG preconditioned by aggregation AMG (pyamg, the ``amg``
    extra) when ``A_II`` is an M-matrix (no positive off-diagonal entry: the Laplacian), else
    PARDISO when installed, else the compiled PCG (with numba); 2D and small systems take PARDISO
    or SuperLU (PARDISO from ``preload.COMPILED_MIN_FREE`` free nodes: 3x faster than SuperLU on a
    200k-node 2D system; SuperLU with a symmetric minimum degree ordering and no pivoting, as
    default SuperLU options took over 100x longer). Measured on 475k free nodes (493k hexes, 2
    cores): the Laplacian by AMG-CG in 20 s (52 steps a column) against PARDISO's 44 s, and a whole ``smooth
    --exact`` run peaked at 1.3 KB per element against PARDISO's 5.9 KB. The parallelogram matrix
    has positive couplings and a near-kernel of per-sheet functions (any f(x) + g(y) + h(z) on a
    grid) that aggregation cannot represent: AMG-CG took 150-320 steps at 91k free nodes, 40-50x
    PARDISO, so it stays with PARDISO (32 s, 9 KB per element: its factor); PARDISO out of core
    took 300 s and still peaked at 0.9 GB. SuperLU's fill in 3D: 212 s and 6.9 GB at 91k."""
    large_3d = len(op.columns) == 3 and len(op.free) >= ITERATIVE_MIN_FREE
    if large_3d and amg_available() and _m_matrix(a_ii):
        return "amg"
    if large_3d and (op.compiled is not None or op.rows_later) and not pardiso_available():
        return "pcg"
    return "pardiso" if pardiso_available() and len(op.free) >= preload.COMPILED_MIN_FREE else "splu"


def _m_matrix(a: sp.csr_matrix) -> bool:
    """Whether only diagonal entries of ``a`` (positive diagonal) are positive."""
    return int(np.count_nonzero(a.data > 0)) <= a.shape[0]


def _pcg_solve(op: Operator, eps: float, rhs: np.ndarray) -> np.ndarray:
    """``(A_II + eps I) x = rhs`` (rows in ``op.free`` order) by conjugate gradients on all
    columns at once, preconditioned by a symmetric Gauss-Seidel sweep pair, in the compiled
    rows' renumbering, to a relative residual of ``ITERATIVE_TOLERANCE`` per column."""
    from .kernels import free_product, symmetric_gauss_seidel

    rows, n = compiled_rows(op), len(op.free)
    position = np.empty(op.matrix.shape[0], dtype=np.int64)
    position[op.free] = np.arange(n)
    renumbered = position[rows.order[:n]]
    b = np.ascontiguousarray(rhs[renumbered])
    x, r, z, q = np.zeros_like(b), b.copy(), np.empty_like(b), np.empty_like(b)
    target = ITERATIVE_TOLERANCE * np.sqrt((b * b).sum(axis=0))
    symmetric_gauss_seidel(rows.indptr, rows.indices, rows.coef, rows.scale, r, z)
    p, rz = z.copy(), (r * z).sum(axis=0)
    for _ in range(ITERATIVE_MAX_STEPS):
        if (np.sqrt((r * r).sum(axis=0)) <= target).all():
            solution = np.empty_like(x)
            solution[renumbered] = x
            return solution
        free_product(rows.indptr, rows.indices, rows.coef, rows.scale, eps, p, q)
        step = rz / np.where(rz == 0, 1.0, (p * q).sum(axis=0))
        x += step * p
        r -= step * q
        symmetric_gauss_seidel(rows.indptr, rows.indices, rows.coef, rows.scale, r, z)
        rz, previous = (r * z).sum(axis=0), rz
        p = z + (rz / np.where(previous == 0, 1.0, previous)) * p
    raise SingularSystemError(f"conjugate gradients did not converge in {ITERATIVE_MAX_STEPS} steps")


def pardiso_available() -> bool:
    """Whether pypardiso (Intel MKL PARDISO, the ``pardiso`` extra) is installed."""
    return importlib.util.find_spec("pypardiso") is not None


def _splu_solve(system: sp.spmatrix, rhs: np.ndarray, pull: np.ndarray, eps: float) -> np.ndarray:
    import scipy.sparse.linalg as spla  # 0.1-0.2 s to import, which a run of sweeps does not need

    try:
        lu = spla.splu(system.tocsc(), permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0,
                       options={"SymmetricMode": True})
    except RuntimeError as exc:  # scipy reports an exactly singular factor this way
        raise SingularSystemError(str(exc)) from exc
    return _refined(lu.solve, lambda x: system @ x, rhs, pull, eps)


def _unpulled(solve: Callable[[float, np.ndarray], np.ndarray], rhs: np.ndarray, pull: np.ndarray,
              eps: float) -> np.ndarray:
    """An iterative solve (``solve(shift, rhs)`` of the system with ``shift`` added to its
    diagonal) of ``A_II x = rhs - pull``, without the pull: conjugate gradients need none where
    the system is consistent, and a refinement would cost whole solves. The pulled system is
    the fallback where that does not converge."""
    try:
        return solve(-eps, rhs - pull)
    except SingularSystemError:
        return solve(0.0, rhs)


def _refined(solve: Callable[[np.ndarray], np.ndarray], product: Callable[[np.ndarray], np.ndarray],
             rhs: np.ndarray, pull: np.ndarray, eps: float) -> np.ndarray:
    """The solution of ``A_II x = rhs - pull`` from the factor of ``A_II + eps I`` (``solve``;
    ``product`` multiplies by that matrix): its solution, corrected by iterative refinement
    until a step moves no coordinate by ``REFINE_TOLERANCE`` of the largest or stops shrinking
    (5-7 steps on 200k quads, each a back-substitution of the factor). The pull alone
    dragged the slow modes toward the input: on a 450 x 450 grid the parallelogram solution was
    3 edge lengths off (the smallest eigenvalue below 1e-8 of the diagonal). A mode of a
    singular A_II (what the pull is for) keeps the pull's value: its residual has no part there."""
    x = solve(rhs)
    target, previous = rhs - pull, np.inf
    for _ in range(REFINE_STEPS):
        step = solve(target - (product(x) - eps * x))
        x += step
        size = np.abs(step).max(initial=0.0)
        # done, or down to the rounding the conditioning leaves (a step no smaller than half the last)
        if size <= REFINE_TOLERANCE * np.abs(x).max(initial=0.0) or size > 0.5 * previous:
            break
        previous = size
    return x


class PardisoTooLarge(RuntimeError):
    """PARDISO's analysis expects a peak memory over the budget (bytes, in ``args[0]``)."""


def _pcg_possible(op: Operator) -> bool:
    """Whether the compiled PCG can take this system instead (a 3D system with compiled rows)."""
    return (op.compiled is not None or op.rows_later) and len(op.columns) == 3


def available_memory() -> float:
    """Bytes of memory available to this process now: Linux's MemAvailable (else the free pages),
    capped by the room left under a container's memory limit (cgroup v2 or v1) if there is one."""
    available = _meminfo_available()
    for limit, usage in (("memory.max", "memory.current"),
                         ("memory/memory.limit_in_bytes", "memory/memory.usage_in_bytes")):
        try:
            with open(f"/sys/fs/cgroup/{limit}") as a, open(f"/sys/fs/cgroup/{usage}") as b:
                cap, used = a.read().strip(), b.read().strip()
        except OSError:
            continue
        if cap.isdigit() and used.isdigit():
            available = min(available, max(float(cap) - float(used), 0.0))
    return available


def _meminfo_available() -> float:
    try:
        with open("/proc/meminfo") as info:
            for line in info:
                if line.startswith("MemAvailable:"):
                    return float(line.split()[1]) * 1024
    except OSError:
        pass
    try:
        return float(os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE"))
    except (ValueError, OSError, AttributeError):
        return float("inf")


def _pardiso_solve(upper: sp.csr_matrix, rhs: np.ndarray, budget: float | None, pull: np.ndarray,
                   eps: float) -> np.ndarray:
    """PARDISO on the SPD system given by its upper triangle (what PARDISO reads of a symmetric
    type): its analysis, then (if its estimate of the peak memory is within ``budget`` bytes) the
    factorisation and solve. Above the budget it raises ``PardisoTooLarge``: a 3D factor's fill
    grows faster than the mesh (4.6 GB for 493k hexes), and a factor that does not fit would
    crash or swap the run."""
    import pypardiso

    solver = pypardiso.PyPardisoSolver(mtype=2)  # real symmetric positive definite
    b = np.asfortranarray(rhs, dtype=np.float64)  # PARDISO takes the columns one after another
    try:
        solver.set_phase(11)  # analysis: the ordering and the memory estimates
        solver._call_pardiso(upper, b)
        # iparm 15-17 (1-based): analysis peak, permanent memory, factor and solve, in KB
        peak = 1024.0 * max(solver.iparm[14], solver.iparm[15] + solver.iparm[16])
        if budget is not None and peak > budget:
            raise PardisoTooLarge(peak)
        solver.set_phase(22)  # factorisation
        solver._call_pardiso(upper, b)

        def solve(right: np.ndarray) -> np.ndarray:
            solver.set_phase(33)  # a solve with the factor
            return solver._call_pardiso(upper, np.asfortranarray(right, dtype=np.float64))

        diagonal = upper.diagonal()[:, None]
        return _refined(solve, lambda x: upper @ x + upper.T @ x - diagonal * x, b, pull, eps)
    except pypardiso.pardiso_wrapper.PyPardisoError as exc:
        raise SingularSystemError(str(exc)) from exc
    finally:
        solver.free_memory(everything=True)


def amg_available() -> bool:
    """Whether pyamg (the ``amg`` extra) is installed."""
    return importlib.util.find_spec("pyamg") is not None


def _amg_solve(system: sp.csr_matrix, shift: float, rhs: np.ndarray) -> np.ndarray:
    """CG preconditioned by an aggregation V-cycle (pyamg; symmetric strength, symmetric
    Gauss-Seidel smoothing), one column at a time, to a relative residual of
    ``ITERATIVE_TOLERANCE`` per column; the hierarchy is built once for all columns. Unsmoothed
    aggregation (``AMG_OPTIONS``): smoothed aggregation took 15 steps instead of 52 and about
    the same time (22 vs 20 s at 475k free nodes) but twice the memory (+0.23 GB against +0.11 GB),
    which put a whole run at 1.6 KB per element instead of 1.3."""
    import pyamg

    system.setdiag(system.diagonal() + shift)  # in place (no copy at the peak); the hierarchy
    try:  # holds this matrix, so it is restored only after the solves
        hierarchy = pyamg.smoothed_aggregation_solver(system, **AMG_OPTIONS)
        solution = np.empty_like(rhs)
        for column in range(rhs.shape[1]):
            solution[:, column], info = hierarchy.solve(rhs[:, column], tol=ITERATIVE_TOLERANCE,
                                                        accel="cg", maxiter=AMG_MAX_STEPS,
                                                        return_info=True)
            if info != 0:
                raise SingularSystemError(f"AMG-preconditioned CG did not converge in "
                                          f"{AMG_MAX_STEPS} steps")
    finally:
        system.setdiag(system.diagonal() - shift)
    return solution


def _with_columns(points: np.ndarray, columns: np.ndarray, coords: np.ndarray) -> np.ndarray:
    out = points.copy()
    out[:, columns] = coords
    return out
