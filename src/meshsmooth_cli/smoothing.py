"""From elements to smoothed coordinates: free nodes, the chosen smoother, sweeps or an exact solve.

Pure functions over arrays; the CLI reads and writes the files around them.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from .cells import ElementKind
from .driver import Operator, Progress, SmoothResult, prepare, run_sweeps, solve_exact
from .smoothers import METHODS
from .topology import boundary_nodes, mean_edge_length, unique_edges

DEFAULT_METHOD = "parallelogram"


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
    operator: Operator


def free_nodes(
    elements: np.ndarray, kind: ElementKind, constrained: np.ndarray
) -> tuple[np.ndarray, int]:
    """Nodes of the elements that are neither on the boundary nor used by other cell types."""
    n_points = len(constrained)
    in_elements = np.zeros(n_points, dtype=bool)
    in_elements[elements.ravel()] = True
    fixed = in_elements & (boundary_nodes(elements, kind, n_points) | constrained)
    return in_elements & ~fixed, int(fixed.sum())


def setup(
    points: np.ndarray,
    elements: np.ndarray,
    kind: ElementKind,
    constrained: np.ndarray,
    method: str,
) -> Setup:
    """Topology, free nodes and the prepared operator of ``method``."""
    free, n_fixed = free_nodes(elements, kind, constrained)
    matrix = METHODS[method](elements, kind, len(points))
    scale = mean_edge_length(points, unique_edges(elements, kind))
    return Setup(free, n_fixed, scale, prepare(matrix, np.flatnonzero(free), points))


def smooth(
    prepared: Setup,
    points: np.ndarray,
    sweeps: int,
    tolerance: float | None = None,
    exact: bool = False,
    progress: Progress | None = None,
) -> SmoothResult:
    """Smooth ``points`` (a new array is returned): ``sweeps`` Gauss-Seidel sweeps, stopping early
    once the largest move of a sweep is below ``tolerance`` times the mean edge length, or with
    ``exact`` the converged result of one sparse solve."""
    if exact:
        return solve_exact(prepared.operator, points, progress)
    absolute = None if tolerance is None else tolerance * prepared.length_scale
    return run_sweeps(prepared.operator, points, sweeps, absolute, progress)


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
) -> Outcome:
    """The whole job on arrays: set up ``method`` for this mesh and smooth ``points``."""
    start = time.perf_counter()
    prepared = setup(points, elements, kind, constrained, method)
    setup_seconds = time.perf_counter() - start
    result = smooth(prepared, points, sweeps, tolerance, exact, progress)
    return Outcome(result.points, method, result.sweeps, result.converged, result.max_move,
                   int(prepared.free.sum()), prepared.n_fixed, prepared.length_scale,
                   setup_seconds)
