"""From elements to smoothed coordinates: free nodes, the chosen smoother, sweeps or an exact solve.

Pure functions over arrays; the CLI reads and writes the files around them.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace
from functools import partial
from typing import TYPE_CHECKING

import numpy as np
import scipy.sparse as sp

from . import auto, quality
from .cells import QUAD, ElementKind
from .driver import Operator, Progress, SmoothResult, prepare, prepare_sweeps, run_sweeps, solve_exact
from .guard import Guard, GuardedMoves
from .numbering import Numbering, local_numbering
from .preload import compiled_wanted
from .smoothers import COUPLINGS, METHODS
from .topology import compiled_corners, free_nodes, laplacian_edges, mean_edge_length, unique_edges
from .untangle import frame
from .untangle_parts import untangle

if TYPE_CHECKING:
    from .setup_kernels import Corners

DEFAULT_METHOD = "auto"
# every -m choice: the linear smoothers, the barrier untangler, and the measured chain of auto
ALL_METHODS = ("auto", *sorted(METHODS), "untangle")
# guarded moves toward an exact solution (or an untangled mesh): passes at most, and the tolerance
# (in mean edge lengths) below which a pass counts as not moving
APPROACH_PASSES = 200
APPROACH_TOL = 1e-9


@dataclass(frozen=True)
class Outcome:
    """What smoothing a mesh gave: new coordinates and how the run went."""

    points: np.ndarray
    method: str
    sweeps: int
    converged: bool
    max_move: float
    n_free: int
    n_fixed: int
    length_scale: float
    setup_seconds: float  # of the time spent, how much went to topology and operators
    details: dict = field(default_factory=dict)  # method-specific facts for the report


@dataclass(frozen=True)
class Setup:
    """Everything a smoother needs that depends only on the topology and the input mesh."""

    free: np.ndarray  # bool mask of the nodes that may move
    n_fixed: int  # nodes of the elements that stay (boundary or shared with other cell types)
    length_scale: float  # mean edge length of the input mesh
    operator: Operator | None  # None for ``auto``
    moves: GuardedMoves  # how guarded moves run on this mesh


def setup(
    points: np.ndarray,
    elements: np.ndarray,
    kind: ElementKind,
    constrained: np.ndarray,
    method: str | None,
    sweep_rows: bool = True,
    guarded: bool = True,
    local: bool = False,
    corners: Corners | None = None,
    sweeps_only: bool = False,
    exact: bool = False,
) -> Setup:
    """Topology, free nodes and the prepared operator of ``method`` (a linear smoother); None
    prepares no operator (``auto`` makes its candidates' when their sweeps run, so no matrix is
    held during its barrier stage, the peak of its memory). ``sweep_rows`` False skips the
    compiled sweep's rows (guarded sweeps run their own kernel). On large meshes with numba every
    step starts from one table of the nodes' element corners (``setup_kernels.Corners``), kept
    for the guards if ``guarded`` (else freed: 80 bytes per hex, made again when a guard needs it).
    ``local``: the node order is local already (``numbering.py``), and the compiled sweep keeps
    it; ``corners``: the table, if made already; ``sweeps_only``: only unguarded sweeps will run
    (``driver.prepare``; with the table in a local numbering their rows are written from it,
    without the matrix: ``driver.prepare_sweeps``); ``exact``: an exact solve will run, whose
    compiled rows are made only if it needs them (``driver.prepare``'s ``rows_later``)."""
    if corners is None:
        corners = compiled_corners(elements, len(points))
    boundary = scale = None
    if corners is not None and kind is QUAD:  # a quad's facets are its edges: one pass for both
        from .setup_kernels import quad_boundary_and_length

        boundary, scale = quad_boundary_and_length(points, corners)
    free, n_fixed = free_nodes(elements, kind, constrained, corners, boundary)
    free_idx = np.flatnonzero(free)
    # only unguarded compiled sweeps will run: their rows straight from the corners, no matrix
    operator = (prepare_sweeps(corners, COUPLINGS[method](kind), free_idx, points)
                if method and sweeps_only and sweep_rows and local and corners is not None else None)
    matrix = (METHODS[method](elements, kind, len(points), corners, free)
              if method and operator is None else None)
    if scale is None:
        scale = _length_scale(points, elements, kind, matrix if method == "laplace" else None,
                              corners)
    if matrix is not None:
        operator = prepare(matrix, free_idx, points, compiled=None if sweep_rows else False,
                           local=local, sweeps_only=sweeps_only, rows_later=exact)
    return Setup(free, n_fixed, scale, operator,
                 GuardedMoves.plan(elements, kind, len(points), free_idx, corners if guarded else None))


def _length_scale(points: np.ndarray, elements: np.ndarray, kind: ElementKind,
                  laplacian: sp.csr_matrix | None, corners: Corners | None) -> float:
    """Mean length of the distinct edges: from the nodes' ``corners`` (the compiled setup's; no
    edge list), else over the edges of ``laplacian`` (if given) or of the elements."""
    if corners is not None:
        from .setup_kernels import mean_edge_length as compiled_mean_edge_length

        return compiled_mean_edge_length(points, corners, kind.edges)
    edges = unique_edges(elements, kind) if laplacian is None else laplacian_edges(laplacian)
    return mean_edge_length(points, edges)


def smooth(
    prepared: Setup,
    points: np.ndarray,
    sweeps: int,
    tolerance: float | None = None,
    exact: bool = False,
    progress: Progress | None = None,
    guard: Guard | None = None,
) -> SmoothResult:
    """Smooth ``points`` (a new array is returned): ``sweeps`` Gauss-Seidel sweeps, stopping early
    once the largest move of a sweep is below ``tolerance`` times the mean edge length, or with
    ``exact`` the converged result of one sparse solve. With a ``guard`` (built on ``points`` and
    the operator's columns) every move is guarded, and an exact solution is a target that guarded
    moves approach."""
    op = prepared.operator
    if exact:
        result = solve_exact(op, points, progress)
        if guard is None:
            return result
        return replace(approach(prepared, guard, points, result.points), solver=result.solver)
    absolute = None if tolerance is None else tolerance * prepared.length_scale
    if guard is None:
        return run_sweeps(op, points, sweeps, absolute, progress)
    return prepared.moves.sweeps(guard, op, points, sweeps, absolute, progress)


def approach(prepared: Setup, guard: Guard, points: np.ndarray, target: np.ndarray) -> SmoothResult:
    """Guarded moves from ``points`` toward ``target``; ``converged`` if every node reached it."""
    op = prepared.operator
    coords = points[:, op.columns].copy()
    goal = target[:, op.columns]
    passes, last_move = prepared.moves.approach(guard, op, coords, goal, APPROACH_PASSES,
                                                APPROACH_TOL * prepared.length_scale)
    out = points.copy()
    out[:, op.columns] = coords
    gap = float(np.linalg.norm(coords - goal, axis=1).max(initial=0.0))
    # max_move is a move (the last pass's largest), as for sweeps: it was the gap, 30 edge
    # lengths where no node had moved 2 from the input
    return SmoothResult(out, passes, gap <= APPROACH_TOL * prepared.length_scale, float(last_move),
                        gap=gap)


def smooth_mesh(
    points: np.ndarray,
    elements: np.ndarray,
    kind: ElementKind,
    constrained: np.ndarray,
    method: str = DEFAULT_METHOD,
    sweeps: int = 10,
    tolerance: float | None = None,
    exact: bool = False,
    progress: Progress | None = None,
    guard: bool = False,
    keep_min: bool = True,
    mirrored: np.ndarray | None = None,
) -> Outcome:
    """The whole job on arrays: set up ``method`` for this mesh and smooth ``points``.

    ``guard`` keeps only moves that invert nothing (and, with ``keep_min``, do not lower the
    smallest scaled Jacobian around the node). ``auto`` always guards; ``untangle`` with ``guard``
    approaches the untangled mesh by guarded moves. The linear smoothers run in a local numbering
    of the mesh where their setup is compiled (``numbering.py``); the points come back in the
    file's order. ``mirrored`` marks elements inside-out as a whole (a mirrored node order): they
    are smoothed as their mirror images, not untangled by folding the mesh around them."""
    start = time.perf_counter()
    n_mirrored = 0 if mirrored is None else int(np.count_nonzero(mirrored))
    if n_mirrored:
        elements = elements.copy()
        elements[mirrored] = elements[mirrored][:, kind.mirror]
    numbering, corners = (local_numbering(elements, kind, len(points)) if method in METHODS
                          else (Numbering(local=False), None))
    points, elements, constrained = numbering.mesh(points, elements, constrained)
    # the operator of the linear smoother; ``untangle --guard`` approaches by the Laplacian's
    # classes; unguarded ``untangle`` needs none (it would be held through the barrier, its peak),
    # and ``auto`` makes its candidates' own
    linear = method if method in METHODS else "laplace" if method == "untangle" and guard else None
    # guarded sweeps and untangling never run the compiled unguarded sweep; exact solves may
    rows = exact or not (guard or method == "untangle")
    # guards right after the setup keep its corner table; ``auto`` guards after its barrier stage,
    # its peak of memory, so it makes the table there (``GuardedMoves.corner_table``)
    guarded = guard and method != "auto"
    sweeps_only = method in METHODS and not (exact or guard)
    prepared = setup(points, elements, kind, constrained, linear, rows, guarded, numbering.local,
                     corners, sweeps_only, exact)
    del corners  # the setup keeps it for guards only
    setup_seconds = time.perf_counter() - start
    # the plane the guard and the untangler measure inversion against (auto finds its own)
    orientation = _orientation(points, elements, kind) if guarded or method == "untangle" else None
    normal = None if orientation is None else orientation.normal
    checker = prepared.moves.guard(points, kind, normal, prepared.operator.columns,
                                   keep_min=keep_min) if guarded else None
    details: dict = {}
    if method == "auto":
        free_idx = np.flatnonzero(prepared.free)

        def operator(name: str) -> Operator:  # its moves are guarded: no compiled sweep rows
            corners = prepared.moves.corner_table() if compiled_wanted(len(points)) else None
            matrix = METHODS[name](elements, kind, len(points), corners, prepared.free)
            return prepare(matrix, free_idx, points, compiled=False)

        operators = {name: partial(operator, name) for name in auto.SWEEP_CANDIDATES}
        new, details = auto.run(points, elements, kind, prepared.free, operators, sweeps,
                                prepared.moves, prepared.length_scale)
        # converged: no element left inverted, as for untangle (it was true with 7 of 124 left)
        untangled = details["auto"]["result"]["inverted"] == 0
        result = SmoothResult(new, min(sweeps, auto.CANDIDATE_SWEEPS), untangled,
                              _largest_move(points, new))
    elif method == "untangle":
        new, run = untangle(points, elements, kind, prepared.free, orientation,
                            prepared.moves.compiled, prepared.length_scale)
        details = {"untangle": {"rounds": run.rounds, "evaluations": run.evaluations,
                                "moved_nodes": run.moved}}
        if checker is None:
            result = SmoothResult(new, run.rounds, run.min_det > 0, _largest_move(points, new))
        else:  # as unguarded: max_move the largest displacement (not the last pass's move),
            # sweeps the rounds, converged no element left inverted (it was the target reached)
            if run.compiled and not prepared.moves.compiled:  # a hard untangling loaded numba
                prepared = replace(prepared, moves=prepared.moves.compiled_route())
                checker = prepared.moves.guard(points, kind, normal, prepared.operator.columns,
                                               keep_min=keep_min)
            result = approach(prepared, checker, points, new)
            details["untangle"]["guarded_passes"] = result.sweeps
            flags, _ = quality.inverted_and_scaled_jacobian(result.points, elements, kind,
                                                            orientation)
            result = replace(result, sweeps=run.rounds, converged=not flags.any(),
                             max_move=_largest_move(points, result.points))
    else:
        result = smooth(prepared, points, sweeps, tolerance, exact, progress, checker)
    if checker is not None:
        details["guard"] = checker.stats.as_dict()
    if result.solver is not None:
        details["exact_solver"] = result.solver
    if result.gap is not None:
        details["target_gap"] = result.gap
    if n_mirrored:
        details["mirrored"] = n_mirrored
    new_points = _in_plane(points, result.points, elements, kind, prepared.free)
    return Outcome(numbering.restore(new_points), method, result.sweeps, result.converged, result.max_move,
                   int(prepared.free.sum()), prepared.n_fixed, prepared.length_scale,
                   setup_seconds, details)


def _orientation(points: np.ndarray, elements: np.ndarray, kind: ElementKind
                 ) -> quality.Orientation | None:
    """The quad mesh's orientation, whose normal the guard measures inversion against (None for
    hexes)."""
    return quality.quad_orientation(points, elements) if kind is QUAD else None


def _in_plane(points: np.ndarray, new: np.ndarray, elements: np.ndarray, kind: ElementKind,
              free: np.ndarray) -> np.ndarray:
    """``new`` with its free nodes put back into the plane of a quad mesh in a tilted plane
    (every coordinate varies), where an exact solve of an ill-conditioned system leaves them off
    it: 1e-7 of the extent on a tangled gear (-m parallelogram --exact), 100x the planarity the
    reader asks for, so meshsmooth refused its own output. Other meshes: ``new`` itself."""
    if kind is not QUAD or points.shape[1] != 3 or not all(np.ptp(c) > 0 for c in points.T):
        return new
    moved = np.flatnonzero(free & (new != points).any(axis=1))  # the others stay bit for bit
    normal = quality.quad_orientation(points, elements).normal
    if not len(moved) or normal is None:
        return new
    where = frame(points, elements, kind, normal)
    out = new.copy()
    out[moved] = where.place(points, where.local(new), moved)[moved]
    return out


def _largest_move(before: np.ndarray, after: np.ndarray) -> float:
    return float(np.linalg.norm(after - before, axis=1).max(initial=0.0))
