"""Raising the smallest scaled Jacobian: guarded ascent of each node's worst surrounding element.

Per colour class of the guard (no two nodes share an element), every node whose surrounding
minimum is among the worst of the mesh proposes a step along the gradient of a soft minimum of the
scaled Jacobians around it (central differences, all nodes of the class at once); the guard keeps
the step only if that local minimum does not drop, halving it otherwise. The mesh's minimum scaled
Jacobian therefore never decreases, pass after pass; when it stalls, the steps start again
(``RESTARTS``). This is the max-min node relocation that Gmsh's ``Relocate2D``/``Relocate3D``
and Mesquite's shape improvers do, on element arrays.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from .guard import Guard, group_min

PASSES = 100
WORST_FRACTION = 0.05  # nodes whose local minimum is in this lowest fraction of elements move
SOFTMIN_WIDTH = 0.02  # temperature of the soft minimum (scaled Jacobian units)
STEP = 0.2  # first trial step, in local edge lengths
STALL = 1e-4  # a pass stalls when it raises the minimum and the mean of the worst 1% by less than this
# stop after this many stalled passes in a row: after a single one, the class-by-class (numpy)
# route stopped at min scaled Jacobian 0.670 on a 384-quad gear that node by node reached 0.740;
# after two it reached 0.711 (and 0.770 -> 0.791 on a plate with a hole)
PATIENCE = 2
# After a stall every node's step starts again from STEP, this many times at most: steps shrink
# where the guard cuts them, and the ascent stalled on random spline-sided TFI patches 0.001-0.075
# below Gmsh's UntangleMeshGeometry (0.381 against 0.425 on 1,131 quads); started again it climbs
# on. With 6 (and PASSES 100, not 40, which the restarts need) and auto.MORE_SHAPE_ITERATIONS,
# all 231 runs of that audit met Gmsh's minimum compiled, not 220, in 1.45x the time (before
# auto.py's restoring, which then took 1.15x more and raised 119 of their minima). Not after
# a first start that raised nothing: on a hex box that the exact minimiser had made all cubes,
# each restart's passes cost 70 ms and could not raise its 1.0.
RESTARTS = 6
# Central differences of the soft minimum (scaled Jacobian units, over 2e-3 edge lengths) at or
# below this are no slope: under 5e-7 per edge length of motion, and about 1e-16 is rounding. When the
# worst corners around a node do not depend on it, its differences are only rounding, which
# normalised would send it a whole step in a random direction (and numpy's and numba's exp and log
# round differently, so the two paths would part there).
FLAT = 1e-9


def raise_minimum(guard: Guard, coords: np.ndarray, classes: Sequence[np.ndarray], h: np.ndarray,
                  passes: int = PASSES, order=None, restarts: int = RESTARTS) -> int:
    """Move ``coords`` (in place) to raise the smallest element measure of ``guard``'s mesh;
    ``h`` is a length per node (its mean edge length); after a stall the steps start again at most
    ``restarts`` times. Returns the number of passes run. With
    ``order`` (free nodes, or ``guard_kernels.Batches``; ``guard.compiled_measure`` must hold)
    every pass runs compiled in that order (``guard_kernels.py``), instead of class by class in
    numpy."""
    step = STEP * h.copy()
    done, (threshold, last) = 0, _worst(guard.measure)
    if order is None:
        neighbourhoods = [guard.around(nodes) for nodes in classes]

        def one_pass(threshold: float) -> None:
            _class_pass(guard, coords, classes, neighbourhoods, h, step, threshold)
    else:
        from .guard_kernels import ascent

        coords_c = np.ascontiguousarray(coords, dtype=np.float64)

        def one_pass(threshold: float) -> None:
            ascent(guard, coords_c, order, h, step, threshold)
    stalled = started = 0
    first = last  # the low end at the start
    while done < passes:
        done += 1
        one_pass(threshold)
        threshold, current = _worst(guard.measure)
        stalled = stalled + 1 if np.all(current - last < STALL) else 0
        if stalled == PATIENCE:
            # where the first steps raised nothing (a mesh at its best, say), nor will restarts
            if started == restarts or np.all(last - first < STALL):
                break
            started, stalled = started + 1, 0
            step[:] = STEP * h
        last = np.maximum(last, current)  # the best low end so far
    if order is not None and coords_c is not coords:
        coords[:] = coords_c
    return done


def _class_pass(guard: Guard, coords: np.ndarray, classes: Sequence[np.ndarray], neighbourhoods: list,
                h: np.ndarray, step: np.ndarray, threshold: float) -> None:
    """One ascent pass, class by class (numpy): each node whose local minimum is at most
    ``threshold`` steps along its soft-minimum gradient, guarded; ``step`` adapts per node."""
    for nodes, (owner, around) in zip(classes, neighbourhoods, strict=True):
        local = group_min(guard.measure[around], owner, len(nodes))
        active = nodes[local <= threshold]
        if len(active) == 0:
            continue
        direction = _softmin_gradient(guard, coords, active, 1e-3 * h[active])
        norm = np.linalg.norm(direction, axis=1)
        ok = norm > 0
        active, direction = active[ok], direction[ok] / norm[ok, None]
        old = coords[active].copy()
        proposed = old + step[active, None] * direction
        new = guard.limit(coords, active, proposed)
        moved = np.linalg.norm(new - old, axis=1) / step[active]
        # grow steps that were taken whole, shrink the others (to what was taken, or a quarter)
        step[active] = np.where(moved > 0.99, 1.5, np.where(moved > 0, moved, 0.25)) * step[active]
        np.clip(step, 1e-4 * h, 0.5 * h, out=step)


def _worst(measure: np.ndarray) -> tuple[float, np.ndarray]:
    """The ``WORST_FRACTION`` quantile of the measures (the lower of the two values around it),
    and their low end: the minimum and the mean of the worst 1%. One partition for both."""
    n = len(measure)
    low, rank = max(n // 100, 1), int(WORST_FRACTION * (n - 1))
    part = np.partition(measure, sorted({low - 1, rank}))
    return float(part[rank]), np.array([part[:low].min(), part[:low].mean()])


def _softmin_gradient(guard: Guard, coords: np.ndarray, nodes: np.ndarray,
                      delta: np.ndarray) -> np.ndarray:
    """Central-difference gradient of ``-w log sum exp(-q / w)`` over the elements around each
    node, all 2 d displaced positions measured in one evaluation."""
    owner, around = guard.around(nodes)
    d = coords.shape[1]
    old = coords[nodes]
    shifts = np.zeros((2 * d, len(nodes), d))
    for k in range(d):
        shifts[2 * k, :, k], shifts[2 * k + 1, :, k] = delta, -delta
    values = guard.measure_moved(coords, nodes, owner, around, old + shifts)
    floor = float(guard.measure[around].min())  # a common shift keeps the exponentials in range
    weights = np.exp(-(values - floor) / SOFTMIN_WIDTH)  # (2 d, elements)
    soft = -SOFTMIN_WIDTH * np.log(np.stack([np.bincount(owner, w, len(nodes)) for w in weights]))
    difference = soft[0::2] - soft[1::2]  # (d, nodes)
    difference[:, np.abs(difference).max(axis=0) <= FLAT] = 0.0
    # a node whose edges have no length (all of a mesh's nodes at one point) has no slope
    slope = np.divide(difference, 2.0 * delta, out=np.zeros_like(difference), where=delta > 0)
    return slope.T
