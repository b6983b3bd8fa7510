"""Guarded node moves: a move is kept only if it inverts no element around the node and (by default)
does not lower the smallest scaled Jacobian around it; otherwise it is halved, and dropped at last.

In numpy the guard works on one colour class at a time. Its classes come from ``element_classes``:
no two nodes of a class share an element, so every element around a class moves with exactly one
node, and all the class's trial positions are checked at once with element arrays (no per-node
loops). ``GuardedMoves`` chooses between that and the compiled route (``guard_kernels.py``).

The element measure is the scaled Jacobian *signed against the mesh* (``signed_jacobian.py``): for
planar quads the corner cross products along the mesh's own normal (``quality.quad_orientation``),
not Verdict's per-element normal, under which a flipped quad looks valid; for hexes Verdict's hex
scaled Jacobian (already signed). An element is valid when its measure is positive.
"""

from __future__ import annotations

import sys
from collections.abc import Iterable
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING

import numpy as np
import scipy.sparse as sp

from .cells import HEXAHEDRON, QUAD, ElementKind
from .driver import Operator, Progress, SmoothResult, reached, run_sweeps
from .preload import compiled_available
from .signed_jacobian import quad_plane_scaled_jacobian, signed_scaled_jacobian

if TYPE_CHECKING:
    from .setup_kernels import Corners

# A rejected move is halved this many times before it is dropped.
HALVINGS = 4
# Shorter steps tried in the first batch after a failed whole step (most pass by then).
FIRST_RETRY = 2
# Moving nodes up to which all the trial steps are measured in one evaluation (``Guard.limit``), by
# element kind. numpy ``auto``'s ascent stage (best of three), staged against all at once up to
# these: 416 -> 306 ms on 1,873 quads, 494 -> 324 on the pinched 2,028-quad patch; 1,352 -> 1,309
# on 5,768 hexes, and 1,525 with 256 (a hex costs about 7x a quad to measure).
ALL_TRIALS_MAX = {"quad": 256, "hexahedron": 16}
# Iterated greedy passes of the colouring (each about as cheap as a guarded sweep step).
RECOLOUR = 2
# Elements from which the guarded moves run compiled (numba installed), node by node in the file's
# order, by element kind: numba's import and first calls (about 1-1.3 s and 100 MB in a fresh
# process, see the README) then cost less than the numpy moves save; with numba loaded already,
# any mesh. Per element, numpy `auto` costs about twice as much on hexes as on quads (0.39-0.41 ms on
# 4,913-5,768 hexes, 0.22-0.25 ms on about 2,000 quads), so hexes pay for numba sooner. Whole fresh
# `smooth` runs, medians of five, numpy against compiled (measured outside the repository, on
# tangled meshes of ``benchmarks/cases.py`` at in-between sizes): 3.51 / 3.63 s on 3,375 hexes,
# 4.32 / 3.69 s on 3,605, 4.80 / 4.00 s on 4,913. The two routes make the same kind of moves
# under the same guard, in a different order (numpy: colour class by class), so their meshes
# differ slightly.
COMPILED_MIN_ELEMENTS = {"quad": 5_000, "hexahedron": 3_500}
# Elements from which the compiled moves go colour class by class (greedy colouring in the file's
# order), each class split over the cores: the order then does not depend on the number of threads.
THREADED_MIN_ELEMENTS = 100_000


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
    owner = np.repeat(np.arange(len(nodes)), counts)
    around = _rows(inc, nodes, counts)
    # the nodes of every (node, element) pair, element node first: reductions over the long axis
    pair_nodes = np.ascontiguousarray(elements[around].T)
    bits = np.zeros(n_points, dtype=np.int64)  # 1 << colour of every coloured node
    colour = np.full(len(nodes), -1)
    waiting = np.zeros(n_points, dtype=bool)
    waiting[nodes] = True
    pending = np.arange(len(nodes))  # the uncoloured, by position in ``nodes``
    while len(pending):
        entries = np.flatnonzero(colour[owner] < 0)  # only the elements of uncoloured nodes
        element_nodes = pair_nodes[:, entries]
        first = np.cumsum(counts[pending]) - counts[pending]
        live = np.where(waiting, priority, 0)[element_nodes].max(axis=0)
        winners = priority[nodes[pending]] == np.maximum.reduceat(live, first)
        if not _take_lowest(pending[winners], winners, nodes, element_nodes, first, bits, colour):
            from .topology import colour_classes  # over 63 colours: independent sets instead

            return colour_classes(element_pattern(elements, n_points), nodes, seed)
        waiting[nodes[pending[winners]]] = False
        pending = pending[~winners]
    for _ in range(RECOLOUR):
        order = [np.flatnonzero(colour == c) for c in range(colour.max(), -1, -1)]
        bits[nodes] = 0
        for members in order:
            mask = np.zeros(len(nodes), dtype=bool)
            mask[members] = True
            entries = np.flatnonzero(mask[owner])
            member_first = np.cumsum(counts[members]) - counts[members]
            _take_lowest(members, slice(None), nodes, pair_nodes[:, entries], member_first, bits,
                         colour)
    return [nodes[colour == c] for c in range(colour.max() + 1)]


def _rows(inc: sp.csr_matrix, nodes: np.ndarray, counts: np.ndarray) -> np.ndarray:
    """The concatenated CSR rows ``nodes`` of ``inc`` (their elements)."""
    owner = np.repeat(np.arange(len(nodes)), counts)
    first = np.cumsum(counts) - counts
    return inc.indices[np.arange(len(owner)) + (inc.indptr[nodes] - first)[owner]]


def _take_lowest(chosen, select, nodes, element_nodes, starts, bits, colour) -> bool:
    """Give the ``chosen`` nodes (positions in ``nodes``, an independent set) the lowest colour no
    node of their elements has. ``element_nodes`` (n_nodes, k) holds the elements of a run of
    nodes, each node's columns from its entry of ``starts`` on; ``select`` picks the chosen among
    that run.
    False if that needs more colours than the mask holds."""
    used = np.bitwise_or.reduce(bits[element_nodes], axis=0)
    mask = np.bitwise_or.reduceat(used, starts)[select]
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
    # the node-element incidence as CSR (pointer, elements); made here unless the caller has it
    incidence_ptr: np.ndarray | None = field(default=None, repr=False)
    incidence_elements: np.ndarray | None = field(default=None, repr=False)
    compiled: bool = False  # measure the elements in the compiled kernel where it applies

    def __post_init__(self) -> None:
        if self.incidence_ptr is None:
            inc = incidence(self.elements, len(self.base))
            self.incidence_ptr, self.incidence_elements = inc.indptr, inc.indices
        self._plane_sign = _plane_sign(self.kind, self.normal, self.columns)
        self.measure = np.empty(0)  # the kernels' arguments include it
        self.measure = self.measured(self.base[:, self.columns])

    def measured(self, coords: np.ndarray) -> np.ndarray:
        """Every element's measure at ``coords`` (the guard's columns), compiled where the
        guard's moves measure compiled."""
        every = np.arange(len(self.elements))
        if self.compiled and self.compiled_measure:
            from .guard_kernels import measure_elements

            return measure_elements(self, coords, every)
        return self.measure_elements(coords, every)

    @property
    def plane_sign(self) -> float | None:
        """For a planar quad mesh measured in two coordinates: the sign of the mesh normal along
        their cross product; None otherwise."""
        return self._plane_sign

    @property
    def compiled_measure(self) -> bool:
        """Whether ``guard_kernels.py`` has this guard's measure: planar quads in two coordinates,
        or hexes measured in all three (quads with a 3D or per-element normal stay in numpy)."""
        return self._plane_sign is not None or (
            self.kind is HEXAHEDRON and len(self.columns) == 3 == self.base.shape[1])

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
        return self._measure(self._geometry(coords, self.elements[which]))

    def _geometry(self, coords: np.ndarray, nodes: np.ndarray) -> np.ndarray:
        """The node coordinates ``_measure`` takes for element nodes ``nodes`` (m, n_nodes):
        ``coords`` alone when they hold every coordinate that matters, else merged into ``base``."""
        if self._plane_sign is not None or len(self.columns) == self.base.shape[1]:
            return coords[nodes]
        xyz = self.base[nodes]
        xyz[..., self.columns] = coords[nodes]
        return xyz

    def _measure(self, xyz: np.ndarray) -> np.ndarray:
        if self._plane_sign is not None:  # a planar quad mesh in a coordinate plane
            return quad_plane_scaled_jacobian(xyz, self._plane_sign)
        return signed_scaled_jacobian(xyz, self.kind, self.normal)

    def reset(self, coords: np.ndarray) -> None:
        """Re-measure every element at ``coords`` (after an unguarded change)."""
        self.measure = self.measured(coords)

    def limit(self, coords: np.ndarray, nodes: np.ndarray, proposed: np.ndarray) -> np.ndarray:
        """The positions the guard allows for ``nodes`` (one element-independent class) when they
        are proposed ``proposed``; ``coords`` holds the current positions and is left with the
        allowed ones.

        Each node takes the longest of the steps 1, 1/2, ..., 1/2^halvings that passes. Up to
        ``ALL_TRIALS_MAX`` moving nodes, all those steps are measured in one evaluation: per
        evaluation overhead then outweighs the arithmetic. More, and the whole step is tried for all
        nodes at once, then the next ``FIRST_RETRY`` shorter steps of the nodes that failed in one
        evaluation, then all the others of those still failing (most nodes pass whole)."""
        old = coords[nodes]
        moving = np.flatnonzero(np.any(proposed != old, axis=1))
        self.stats.proposed += len(moving)
        if len(moving) == 0:
            return old
        movers, start, target = nodes[moving], old[moving], proposed[moving]
        owner, around = self.around(movers)
        before = self.measure[around]
        floor = group_min(np.where(before != 0, before, np.inf), owner, len(moving))
        fractions = 0.5 ** np.arange(self.halvings + 1)
        if len(moving) <= ALL_TRIALS_MAX[self.kind.name]:
            failed, stages = np.ones(len(moving), dtype=bool), [fractions]
        else:
            failed = self._whole_steps(coords, movers, start, target, owner, around, before, floor)
            stages = [fractions[1 : 1 + FIRST_RETRY], fractions[1 + FIRST_RETRY :]]
        for group in stages:
            if len(group) and failed.any():
                failed = self._trials(coords, movers, start, target, owner, around, before, floor,
                                      failed, group)
        self.stats.rejected += int(failed.sum())
        return coords[nodes]

    def _whole_steps(self, coords, movers, start, target, owner, around, before, floor):
        """The whole steps of all ``movers`` at once, measured in place (no trial copies: the
        cheap first stage of a large class). Returns the movers that fail, left at ``start``."""
        coords[movers] = target
        after = self.measure_elements(coords, around)
        failed = self._failed(after[None], before, floor[owner], owner, len(movers))[0]
        keep = ~failed[owner]
        self.measure[around[keep]] = after[keep]
        coords[movers[failed]] = start[failed]
        return failed

    def _trials(self, coords, movers, start, target, owner, around, before, floor, failed,
                fractions):
        """The ``fractions`` of the steps toward ``target`` of the ``failed`` movers (at ``start``)
        in one evaluation; each takes the longest that passes. Returns the movers that still fail."""
        retry = np.flatnonzero(failed)
        entries = np.flatnonzero(failed[owner])
        local_owner = np.cumsum(failed)[owner[entries]] - 1
        step = target[retry] - start[retry]
        trials = start[retry] + fractions[:, None, None] * step  # (k, retry, d)
        trials[fractions == 1] = target[retry]  # the whole step exactly where it was proposed
        values = self.measure_moved(coords, movers[retry], local_owner, around[entries], trials)
        passes = ~self._failed(values, before[entries], floor[owner[entries]], local_owner,
                               len(retry))  # (k, retry)
        taken = np.where(passes.any(axis=0), np.argmax(passes, axis=0), -1)
        good = taken >= 0
        self.stats.shortened += int((fractions[taken[good]] < 1).sum())
        coords[movers[retry[good]]] = trials[taken[good], np.flatnonzero(good)]
        chosen = taken[local_owner]
        use = chosen >= 0
        self.measure[around[entries[use]]] = values[chosen[use], np.flatnonzero(use)]
        still = failed.copy()
        still[retry[good]] = False
        return still

    def measure_moved(self, coords: np.ndarray, nodes: np.ndarray, owner: np.ndarray,
                      around: np.ndarray, positions: np.ndarray) -> np.ndarray:
        """The measures (k, len(around)) of elements ``around`` (of node ``nodes[owner]`` each,
        no element shared by two of ``nodes``) with the nodes at each of ``positions`` (k,
        len(nodes), d) in turn and everything else at ``coords``: one evaluation for all k."""
        element_nodes = self.elements[around]
        xyz = self._geometry(coords, element_nodes)
        slot = np.argmax(element_nodes == nodes[owner][:, None], axis=1)
        rows = np.arange(len(around))[:, None]
        axes = np.arange(xyz.shape[2]) if xyz.shape[2] == coords.shape[1] else self.columns
        trials = np.repeat(xyz[None], len(positions), axis=0)
        trials[:, rows, slot[:, None], axes[None, :]] = positions[:, owner]
        return self._measure(trials.reshape(-1, *xyz.shape[1:])).reshape(len(positions), -1)

    def _failed(self, after, before, floor, owner, n_owners) -> np.ndarray:
        """Per owner and trial (``after``: (k, elements), one row per trial): does any of its
        elements become inverted (or, with ``keep_min``, fall below the owner's smallest measure
        before the move, ``floor``: of the elements that measure; a collapsed element's 0 made the
        rule vacuous around it, which now may not fall below 0)? (k, n_owners)."""
        bad = (before > 0) & (after <= 0)
        if self.keep_min:
            bad |= after < np.where(before != 0, floor, 0.0)
        failed = np.zeros((len(after), n_owners), dtype=bool)
        trial, entry = np.nonzero(bad)
        failed[trial, owner[entry]] = True
        return failed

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
            if reached(largest, tolerance):
                break
        return done, largest


@dataclass
class GuardedMoves:
    """How the guarded moves of one run go: compiled (``guard_kernels.py``) when numba is
    installed, the mesh is large enough or numba is loaded (or a hard untangling loaded it:
    ``compiled_route``), and the guard's measure has a compiled
    form (``Guard.compiled_measure``: not for tilted or curved quad meshes), node by node in the
    file's order or, from ``THREADED_MIN_ELEMENTS``, colour class by class over the cores; else one
    colour class at a time in numpy. Classes are made on first use."""

    elements: np.ndarray
    n_points: int
    free: np.ndarray  # indices of the nodes that move
    compiled: bool
    corners: Corners | None = None  # the compiled setup's table: the guards' incidence
    _classes: list[np.ndarray] | None = None
    _incidence: tuple[np.ndarray, np.ndarray] | None = None
    _batches: object | None = None  # guard_kernels.Batches, made on first use

    @classmethod
    def plan(cls, elements: np.ndarray, kind: ElementKind, n_points: int, free: np.ndarray,
             corners: Corners | None = None) -> GuardedMoves:
        """``corners``: the compiled setup's ``setup_kernels.Corners``, if it made them."""
        loaded = "numba" in sys.modules
        wanted = loaded or len(elements) >= COMPILED_MIN_ELEMENTS[kind.name]
        return cls(elements, n_points, free, wanted and compiled_available(), corners=corners)

    def compiled_route(self) -> GuardedMoves:
        """These moves, compiled (numba installed): for the rest of a run that loaded numba."""
        if self.compiled:
            return self
        return GuardedMoves(self.elements, self.n_points, self.free, True, corners=self.corners)

    def guard(self, base: np.ndarray, kind: ElementKind, normal: np.ndarray | None,
              columns: np.ndarray, **options) -> Guard:
        """A ``Guard`` of this mesh, sharing one incidence with the run's other guards and, on the
        compiled route, measuring its elements compiled (1M hexes: 0.2 s instead of 2 s)."""
        if self._incidence is None:
            if self.compiled:
                corners = self.corner_table()  # the same CSR as ``incidence``: element order
                self._incidence = (corners.ptr, corners.owner)
            else:
                inc = incidence(self.elements, self.n_points)
                self._incidence = (inc.indptr, inc.indices)
        ptr, around = self._incidence
        return Guard(base, self.elements, kind, normal, columns, incidence_ptr=ptr,
                     incidence_elements=around, compiled=self.compiled, **options)

    def corner_table(self) -> Corners:
        """The compiled setup's corner table (needs numba), made here on first use if the setup
        did not keep one: the guards and ``auto``'s candidate matrices share it."""
        if self.corners is None:
            from .setup_kernels import Corners

            self.corners = Corners.of(self.elements, self.n_points)
        return self.corners

    def classes(self) -> list[np.ndarray]:
        if self._classes is None:
            self._classes = element_classes(self.elements, self.n_points, self.free)
        return self._classes

    def order(self, guard: Guard):
        """The compiled moves' node order for ``guard``: the free nodes in the file's order, or
        on large meshes their colour classes (``guard_kernels.Batches``); None: the numpy route."""
        if not (self.compiled and guard.compiled_measure):
            return None
        if len(self.elements) < THREADED_MIN_ELEMENTS:
            return self.free
        if self._batches is None:
            from .guard_kernels import Batches

            self._batches = Batches.colour(guard, self.free, self.n_points)
        return self._batches

    def sweeps(self, guard: Guard, op: Operator, points: np.ndarray, max_sweeps: int,
               tolerance: float | None = None, progress: Progress | None = None) -> SmoothResult:
        """``max_sweeps`` Gauss-Seidel sweeps of ``op`` under ``guard`` (built on ``op.columns``)."""
        order = self._order_within(guard, self._moved_by(op))
        if order is not None:
            from .guard_kernels import guarded_sweeps

            return guarded_sweeps(guard, op, points, max_sweeps, order, tolerance, progress)
        return run_sweeps(self.coloured(op), points, max_sweeps, tolerance, progress, guard.limit)

    def approach(self, guard: Guard, op: Operator, coords: np.ndarray, target: np.ndarray,
                 passes: int, tolerance: float) -> tuple[int, float]:
        """``guard.approach`` over the free nodes of ``op`` (``coords`` and ``target`` in the
        guard's columns; ``coords`` moves in place), compiled where the sweeps are."""
        return self.approach_nodes(guard, self._moved_by(op), coords, target, passes, tolerance)

    def approach_nodes(self, guard: Guard, moving: np.ndarray, coords: np.ndarray,
                       target: np.ndarray, passes: int, tolerance: float) -> tuple[int, float]:
        """``approach`` for the nodes ``moving`` (bool per point; only free nodes move)."""
        order = self._order_within(guard, moving)
        if order is not None:
            from .guard_kernels import approach

            return approach(guard, coords, target, order, passes, tolerance)
        return guard.approach(self._classes_within(moving), coords, target, passes, tolerance)

    def _moved_by(self, op: Operator) -> np.ndarray:
        """The nodes ``op`` moves, as a bool per point."""
        moving = np.zeros(self.n_points, dtype=bool)
        moving[op.free] = True
        return moving

    def _order_within(self, guard: Guard, moving: np.ndarray):
        """``order(guard)`` restricted to the nodes ``moving`` (None: the numpy route)."""
        order = self.order(guard)
        if order is None:
            return None
        return order[moving[order]] if isinstance(order, np.ndarray) else order.within(moving)

    def _classes_within(self, moving: np.ndarray) -> tuple[np.ndarray, ...]:
        """The classes restricted to the nodes ``moving`` (empty ones dropped)."""
        return tuple(c for c in (c[moving[c]] for c in self.classes()) if len(c))

    def coloured(self, op: Operator) -> Operator:
        """``op`` sweeping these classes (the numpy guard's batches), without compiled rows."""
        return replace(op, colours=self._classes_within(self._moved_by(op)), compiled=None)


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
