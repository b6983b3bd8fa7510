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

from . import hex_metrics, quality
from .cells import HEXAHEDRON, QUAD, ElementKind

# A rejected move is halved this many times before it is dropped.
HALVINGS = 4
# Elements per block of the measure (see ``_chunked``).
CHUNK = 512
# Iterated greedy passes of the colouring (each about as cheap as a guarded sweep step).
RECOLOUR = 2


def _edge_table(kind: ElementKind) -> np.ndarray:
    """Node weights (+1, -1, 0) of the edge vectors the scaled Jacobian uses, (dim * k, n_nodes):
    row ``j * k + q`` gives edge ``j`` of matrix ``q``. Quads: the two edges of each corner; hexes:
    the centre's principal axes, then the three edges of each corner (Verdict's matrices, taken
    from ``hex_metrics`` applied to the identity)."""
    identity = np.eye(kind.n_nodes)[None]  # one "element" whose node i has coordinates e_i
    if kind is QUAD:
        c = kind.corners
        matrices = np.stack([identity[0, c[:, k]] - identity[0, c[:, 0]] for k in (1, 2)], axis=1)
    else:
        matrices = np.concatenate([hex_metrics.principal_axes(identity),
                                   hex_metrics.corner_matrices(identity)[0]], axis=0)
    return np.ascontiguousarray(matrices.transpose(1, 0, 2).reshape(-1, kind.n_nodes))


_TABLES = {QUAD.name: _edge_table(QUAD), HEXAHEDRON.name: _edge_table(HEXAHEDRON)}


def _edge_vectors(xyz: np.ndarray, kind: ElementKind) -> np.ndarray:
    """The edge vectors of every element, (dim, k, d, m) with the element index last (long
    contiguous rows for the arithmetic): one small matrix product instead of many gathers."""
    m, n_nodes, d = xyz.shape
    nodes_first = np.ascontiguousarray(xyz.transpose(1, 2, 0)).reshape(n_nodes, d * m)
    return (_TABLES[kind.name] @ nodes_first).reshape(kind.dim, -1, d, m)


def _chunked(function, xyz: np.ndarray, *args) -> np.ndarray:
    """``function`` over chunks of ``CHUNK`` elements: on large blocks its temporaries cost more in
    fresh memory than in arithmetic (measured 10x slower per element from about 1,500 hexes)."""
    if len(xyz) <= CHUNK:
        return function(xyz, *args)
    return np.concatenate([function(xyz[s : s + CHUNK], *args) for s in range(0, len(xyz), CHUNK)])


def signed_scaled_jacobian(xyz: np.ndarray, kind: ElementKind, normal: np.ndarray | None) -> np.ndarray:
    """Per element, the scaled Jacobian measured against the mesh orientation (see module doc);
    range [-1, 1], 0 for an element with a zero-length edge (or, for a hex, centre axis)."""
    if kind is not QUAD:
        return _chunked(_hex_measure, xyz)
    if normal is None:  # a curved quad surface: each element's own normal
        return _quad_own_normal(xyz)
    return _chunked(_quad_measure, xyz, normal)


def quad_plane_scaled_jacobian(xy: np.ndarray, sign: float) -> np.ndarray:
    """The signed scaled Jacobian of quads given by two in-plane coordinates (m, 4, 2); ``sign``
    is +1 when the mesh normal is the cross product of the two coordinate axes, -1 if opposite."""
    return _chunked(_quad_measure, xy, sign)


def _quad_measure(xyz: np.ndarray, normal) -> np.ndarray:
    a, b = _edge_vectors(xyz, QUAD)  # (4 corners, d, m) each
    if xyz.shape[2] == 2:  # ``normal`` is the sign of the in-plane cross product
        area = normal * (a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0])
    else:
        area = (normal[0] * (a[:, 1] * b[:, 2] - a[:, 2] * b[:, 1])
                + normal[1] * (a[:, 2] * b[:, 0] - a[:, 0] * b[:, 2])
                + normal[2] * (a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]))
    lengths = (a * a).sum(axis=1) * (b * b).sum(axis=1)  # squared products, (4, m)
    degenerate = (lengths < quality.DBL_MIN ** 2).any(axis=0)
    values = np.min(area / np.sqrt(lengths + degenerate), axis=0)
    return np.where(degenerate, 0.0, values)


def _hex_measure(xyz: np.ndarray) -> np.ndarray:
    """Verdict's hex scaled Jacobian (signed by construction), except 0 instead of DBL_MAX for a
    zero-length edge or axis: the guard must not take a collapsed hex for a perfect one."""
    e = _edge_vectors(xyz, HEXAHEDRON)  # (3 edges, 9 matrices, 3, m)
    a, b, c = e
    det = (a[:, 0] * (b[:, 1] * c[:, 2] - b[:, 2] * c[:, 1])
           + a[:, 1] * (b[:, 2] * c[:, 0] - b[:, 0] * c[:, 2])
           + a[:, 2] * (b[:, 0] * c[:, 1] - b[:, 1] * c[:, 0]))
    squares = (e * e).sum(axis=2)  # (3, 9, m)
    degenerate = (squares <= quality.DBL_MIN).any(axis=(0, 1))
    values = np.min(det / np.sqrt(squares[0] * squares[1] * squares[2] + degenerate), axis=0)
    return np.where(degenerate, 0.0, values)


def _quad_own_normal(xyz: np.ndarray) -> np.ndarray:
    c = QUAD.corners
    areas = quality.quad_corner_jacobians(xyz, None)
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


def element_classes(elements: np.ndarray, n_points: int, nodes: np.ndarray,
                    seed: int = 0) -> list[np.ndarray]:
    """Split ``nodes`` into classes of which no two members share an element (the guard's and
    the max-min ascent's colour classes): greedy colouring in the manner of Jones and Plassmann,
    vectorised over the elements instead of a node-by-node pattern. Every round, each uncoloured
    node whose random priority beats every uncoloured node of its elements takes the smallest
    colour no node of its elements has (a 64-bit mask per element), then ``RECOLOUR`` passes of
    iterated greedy (Culberson) recolour class by class, which never adds a class and often
    removes some."""
    if len(nodes) == 0:
        return []
    rng = np.random.default_rng(seed)
    priority = np.zeros(n_points, dtype=np.int64)
    priority[nodes] = rng.permutation(len(nodes)) + 1
    inc = incidence(elements, n_points)
    counts = inc.indptr[nodes + 1] - inc.indptr[nodes]
    around = _rows(inc, nodes, counts)
    first = np.cumsum(counts) - counts
    bits = np.zeros(n_points, dtype=np.int64)  # 1 << colour of every coloured node
    colour = np.full(len(nodes), -1)
    pending = np.ones(len(nodes), dtype=bool)
    waiting = np.zeros(n_points, dtype=bool)
    waiting[nodes] = True
    while pending.any():
        live = np.where(waiting[elements], priority[elements], 0).max(axis=1)
        winners = pending & (priority[nodes] == np.maximum.reduceat(live[around], first))
        if not _take_lowest(winners, nodes, elements, around, first, bits, colour):
            from .topology import colour_classes  # over 63 colours: independent sets instead

            return colour_classes(element_pattern(elements, n_points), nodes, seed)
        pending &= ~winners
        waiting[nodes[winners]] = False
    for _ in range(RECOLOUR):
        order = [np.flatnonzero(colour == c) for c in range(colour.max(), -1, -1)]
        bits[nodes] = 0
        colour[:] = -1
        for members in order:
            chosen = np.zeros(len(nodes), dtype=bool)
            chosen[members] = True
            _take_lowest(chosen, nodes, elements, around, first, bits, colour)
    return [nodes[colour == c] for c in range(colour.max() + 1)]


def _rows(inc: sp.csr_matrix, nodes: np.ndarray, counts: np.ndarray) -> np.ndarray:
    """The concatenated CSR rows ``nodes`` of ``inc`` (their elements)."""
    owner = np.repeat(np.arange(len(nodes)), counts)
    first = np.cumsum(counts) - counts
    return inc.indices[np.arange(len(owner)) + (inc.indptr[nodes] - first)[owner]]


def _take_lowest(chosen, nodes, elements, around, first, bits, colour) -> bool:
    """Give the ``chosen`` nodes (an independent set) the lowest colour no node of their elements
    has; False if that needs more colours than the mask holds."""
    used = np.bitwise_or.reduce(bits[elements], axis=1)
    mask = np.bitwise_or.reduceat(used[around], first)[chosen]
    lowest = ~mask & (mask + 1)
    if (lowest <= 0).any() or (lowest >= 1 << 62).any():
        return False
    colour[chosen] = np.log2(lowest).round().astype(np.int64)
    bits[nodes[chosen]] = lowest
    return True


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
        inc = incidence(self.elements, len(self.base))
        self.incidence_ptr, self.incidence_elements = inc.indptr, inc.indices
        self._plane_sign = _plane_sign(self.kind, self.normal, self.columns)
        self.measure = self.measure_elements(self.base[:, self.columns], np.arange(len(self.elements)))

    def around(self, nodes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The elements around ``nodes``: (owner, element) pairs, owner the position in ``nodes``
        (sorted, every node owns at least one element). Direct CSR gathers: scipy's row slicing
        costs more than the arithmetic on a colour class."""
        starts = self.incidence_ptr[nodes]
        counts = self.incidence_ptr[nodes + 1] - starts
        owner = np.repeat(np.arange(len(nodes)), counts)
        first = np.cumsum(counts) - counts
        return owner, self.incidence_elements[np.arange(len(owner)) + (starts - first)[owner]]

    def measure_elements(self, coords: np.ndarray, which: np.ndarray) -> np.ndarray:
        """The signed scaled Jacobian of elements ``which`` at ``coords``."""
        nodes = self.elements[which]
        if self._plane_sign is not None:  # a planar quad mesh in a coordinate plane
            return quad_plane_scaled_jacobian(coords[nodes], self._plane_sign)
        if len(self.columns) == self.base.shape[1]:
            return signed_scaled_jacobian(coords[nodes], self.kind, self.normal)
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
        old = coords[nodes]
        step = proposed - old
        moving = np.flatnonzero(np.any(step != 0, axis=1))
        self.stats.proposed += len(moving)
        if len(moving) == 0:
            return old
        movers, start, step = nodes[moving], old[moving], step[moving]
        owner, around = self.around(movers)
        before = self.measure[around]
        floor = group_min(before, owner, len(moving))
        t = 1.0
        trial = np.arange(len(moving))  # the movers still looking for an allowed step
        for halving in range(self.halvings + 1):
            coords[movers[trial]] = start[trial] + t * step[trial]
            after = self.measure_elements(coords, around)
            bad = after < floor[owner] if self.keep_min else np.zeros(len(after), dtype=bool)
            bad |= (before > 0) & (after <= 0)
            failed = np.zeros(len(trial), dtype=bool)
            failed[owner[bad]] = True
            ok = ~failed[owner]
            self.measure[around[ok]] = after[ok]
            if halving:
                self.stats.shortened += int(len(trial) - failed.sum())
            if not failed.any():
                break
            # only the failed movers and their elements go on, at half the step
            keep = failed[owner]
            renumber = np.cumsum(failed) - 1
            trial, owner, around, before = trial[failed], renumber[owner[keep]], around[keep], before[keep]
            floor = floor[failed]
            t *= 0.5
        else:
            self.stats.rejected += len(trial)
            coords[movers[trial]] = start[trial]
        return coords[nodes]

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


def _plane_sign(kind: ElementKind, normal: np.ndarray | None, columns: np.ndarray) -> float | None:
    """For quads in a coordinate plane varying in two ``columns`` with the normal along the third
    axis: +1 or -1, the sign of the normal along the columns' cross product. None otherwise."""
    if kind is not QUAD or normal is None or len(columns) != 2:
        return None
    axes = np.eye(3)
    sign = float(normal @ np.cross(axes[columns[0]], axes[columns[1]]))
    return sign if abs(sign) == 1.0 else None


def group_min(values: np.ndarray, owner: np.ndarray, n_groups: int) -> np.ndarray:
    """Minimum of ``values`` per owner; owners are sorted and every group is non-empty."""
    starts = np.searchsorted(owner, np.arange(n_groups))
    return np.minimum.reduceat(values, starts)
