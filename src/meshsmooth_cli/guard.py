"""Guarded node moves: a move is kept only if it inverts no element around the node and (by default)
does not lower the smallest scaled Jacobian around it; otherwise it is halved, and dropped at last.

The guard works on one colour class at a time. Its classes come from ``element_pattern``: no two
nodes of a class share an element, so every element around a class moves with exactly one node, and
all the class's trial positions are checked at once with element arrays (no per-node loops).

The element measure is the scaled Jacobian *signed against the mesh*: for planar quads the corner
cross products along the mesh's own normal (``quality.quad_orientation``), not Verdict's per-element
normal, under which a flipped quad looks valid; for hexes Verdict's hex scaled Jacobian (already
signed). An element is valid when its measure is positive.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp

from . import quality
from .cells import QUAD, ElementKind

# A rejected move is halved this many times before it is dropped.
HALVINGS = 4


def signed_scaled_jacobian(xyz: np.ndarray, kind: ElementKind, normal: np.ndarray | None) -> np.ndarray:
    """Per element, the scaled Jacobian measured against the mesh orientation (see module doc);
    range [-1, 1], 0 for an element with a zero-length edge."""
    if kind is not QUAD:
        return quality.hex_scaled_jacobian(xyz)
    c = QUAD.corners
    areas = quality.quad_corner_jacobians(xyz, normal)
    lengths = (np.linalg.norm(xyz[:, c[:, 1]] - xyz[:, c[:, 0]], axis=2)
               * np.linalg.norm(xyz[:, c[:, 2]] - xyz[:, c[:, 0]], axis=2))
    degenerate = (lengths < quality.DBL_MIN).any(axis=1)
    values = np.min(areas / np.where(degenerate[:, None], 1.0, lengths), axis=1)
    return np.where(degenerate, 0.0, values)


def incidence(elements: np.ndarray, n_points: int) -> sp.csr_matrix:
    """Node-by-element incidence (1 where the node belongs to the element)."""
    rows = elements.ravel()
    cols = np.repeat(np.arange(len(elements)), elements.shape[1])
    return sp.csr_matrix((np.ones(len(rows)), (rows, cols)), shape=(n_points, len(elements)))


def element_pattern(elements: np.ndarray, n_points: int) -> sp.csr_matrix:
    """Nodes coupled when they share an element: colour classes of it move disjoint elements."""
    inc = incidence(elements, n_points)
    return (inc @ inc.T).tocsr()


@dataclass
class GuardStats:
    """How the guard treated the moves it saw."""

    proposed: int = 0  # node moves of non-zero length
    shortened: int = 0  # kept after halving
    rejected: int = 0  # dropped: even the shortest trial would invert or lower the local minimum

    def as_dict(self) -> dict[str, int]:
        return {"proposed": self.proposed, "shortened": self.shortened, "rejected": self.rejected}


@dataclass
class Guard:
    """The guard of one mesh during one run: geometry, incidence, the current element measures.

    ``coords`` passed to ``limit`` hold the columns ``columns`` of the points (the driver's varying
    coordinates); ``base`` supplies the others.
    """

    base: np.ndarray  # (n, 3) points: the coordinates outside ``columns``
    elements: np.ndarray
    kind: ElementKind
    normal: np.ndarray | None
    columns: np.ndarray
    keep_min: bool = True  # also refuse moves that lower the smallest measure around the node
    halvings: int = HALVINGS
    stats: GuardStats = field(default_factory=GuardStats)

    def __post_init__(self) -> None:
        self.incidence = incidence(self.elements, len(self.base))
        self.measure = self.measure_elements(self.base[:, self.columns], np.arange(len(self.elements)))

    def measure_elements(self, coords: np.ndarray, which: np.ndarray) -> np.ndarray:
        """The signed scaled Jacobian of elements ``which`` at ``coords``."""
        nodes = self.elements[which]
        xyz = self.base[nodes]
        xyz[..., self.columns] = coords[nodes]
        return signed_scaled_jacobian(xyz, self.kind, self.normal)

    def reset(self, coords: np.ndarray) -> None:
        """Re-measure every element at ``coords`` (after an unguarded change)."""
        self.measure = self.measure_elements(coords, np.arange(len(self.elements)))

    def limit(self, coords: np.ndarray, nodes: np.ndarray, proposed: np.ndarray) -> np.ndarray:
        """The positions the guard allows for ``nodes`` (one element-independent class) when they
        are proposed ``proposed``; ``coords`` holds the current positions and is left with the
        allowed ones."""
        old = coords[nodes].copy()
        step = proposed - old
        moving = np.flatnonzero(np.any(step != 0, axis=1))
        self.stats.proposed += len(moving)
        if len(moving) == 0:
            return old
        rows = self.incidence[nodes[moving]]
        owner = np.repeat(np.arange(len(moving)), np.diff(rows.indptr))
        around = rows.indices
        before = self.measure[around]
        floor = group_min(before, owner, len(moving))
        t = np.ones(len(moving))
        pending = np.ones(len(moving), dtype=bool)
        for halving in range(self.halvings + 1):
            coords[nodes[moving[pending]]] = old[moving[pending]] + t[pending, None] * step[moving[pending]]
            entries = pending[owner]
            after = self.measure_elements(coords, around[entries])
            bad = (before[entries] > 0) & (after <= 0)
            if self.keep_min:
                bad |= after < floor[owner[entries]]
            failed = np.zeros(len(moving), dtype=bool)
            failed[owner[entries][bad]] = True
            passed = pending & ~failed
            self.measure[around[passed[owner]]] = after[passed[owner[entries]]]
            self.stats.shortened += int(passed.sum()) if halving else 0
            pending &= failed
            if not pending.any():
                break
            t[pending] *= 0.5
        self.stats.rejected += int(pending.sum())
        coords[nodes[moving[pending]]] = old[moving[pending]]
        return coords[nodes].copy()

    def approach(self, classes: Iterable[np.ndarray], coords: np.ndarray, target: np.ndarray,
                 passes: int, tolerance: float) -> tuple[int, float]:
        """Move ``coords`` toward ``target`` (e.g. an exact solve) by guarded steps, class by class,
        until every node is within ``tolerance`` of it or a pass moves no node by ``tolerance``.
        Returns the passes made and the largest move of the last one."""
        classes = list(classes)
        done, largest = 0, 0.0
        while done < passes:
            done += 1
            largest = 0.0
            for nodes in classes:
                start = coords[nodes].copy()
                coords[nodes] = self.limit(coords, nodes, target[nodes])
                largest = max(largest, float(np.linalg.norm(coords[nodes] - start, axis=1).max(initial=0)))
            if largest < tolerance:
                break
        return done, largest


def group_min(values: np.ndarray, owner: np.ndarray, n_groups: int) -> np.ndarray:
    """Minimum of ``values`` per owner; owners are sorted and every group is non-empty."""
    starts = np.searchsorted(owner, np.arange(n_groups))
    return np.minimum.reduceat(values, starts)
