"""Untangling by parts: the barrier (``untangle.py``) on the tangled part of a mesh first.

A mesh from a generator is usually tangled in places. Minimising the barrier over the whole mesh
costs as much for a hundred inverted elements as for a hundred thousand, so ``auto``'s first stage
and ``-m untangle`` move the nodes of the inverted elements first, on the sub-mesh of their
elements alone, and move more only where that is not enough.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import quality
from .cells import QUAD, ElementKind
from .memory import release
from .preload import compiled_available
from .untangle import (
    INNER_ITERATIONS,
    MORE_ROUNDS,
    ROUNDS,
    UntangleResult,
    barrier,
    frame,
    minimise,
    reference_sizes,
)

# ``untangle_parts`` moves the free nodes of the inverted elements first; where ``REGION_ROUNDS``
# continuation rounds leave corners inverted, it moves the nodes of their elements and of one ring
# more around them, then two (``UNTANGLE_RINGS``), while a part has at most ``REGION_MAX_SHARE``
# of the elements; then it moves every free node. Measured on the quad target cases (15% of the
# nodes perturbed): their inverted quads hold under a tenth of the nodes, which untangle in 2 ms
# instead of 20-30 ms for the whole mesh; a 203k-quad Gmsh mesh perturbed so
# (benchmarks/perturb.py) took 3.6-4.3 s for a whole ``auto`` run instead of 13.9-15.8 s, and
# ended at min scaled Jacobian 0.851 instead of 0.752. The perturbed hex cases' inverted hexes
# touch 60% of the hexes, and parts that large took more continuation rounds than the whole mesh.
UNTANGLE_RINGS = 2
REGION_MAX_SHARE = 0.5
REGION_ROUNDS = 4  # continuation rounds on a part before it grows
# L-BFGS iterations of the barrier's first round from a valid mesh (shape improvement only: auto's
# ascent finishes it, and ``untangle`` runs it once the parts are untangled): on a 200k-quad Gmsh
# mesh 200 took 9.7 s, 30 took 1.8 s, and auto's final mesh was the same (min scaled Jacobian
# 0.8452), as on 250k-quad and 125k-hex perturbed grids
SHAPE_ITERATIONS = 30
# Quads from which, where the parts did not untangle, the whole mesh's rounds run compiled (numba
# installed) on either route, and the rest of the run with them (``auto``'s moves, ``untangle
# --guard``'s approach): those rounds are many (8-24 on pinched TFI patches; 2 where the parts
# untangle or the first part is too large). Fresh ``smooth`` runs on such patches, with this and
# without it (three each, in turn): 1.57-2.11 s against 2.58-3.35 at 3,072 quads, 2.44-2.69
# against 4.59-6.11 at 4,941; at 2,028 loading numba after the parts gained nothing (best of four:
# 1.57-1.88 s against 1.65-1.84; numba from the start 1.45-1.64), at 999 numba from the start
# neither. Where the parts untangle, numpy stays 0.2-0.3 s faster at 1,000-4,300 quads. Not
# measured on hexes: they keep their route.
HARD_COMPILED_MIN_QUADS = 2_500


def tangled(inverted: np.ndarray, scaled_jacobian: np.ndarray) -> np.ndarray:
    """Per element, whether the report counts it ``inverted`` or its scaled Jacobian is not
    positive (a degenerate corner): the seeds of ``untangle_parts``."""
    return inverted | (scaled_jacobian <= 0)


def barrier_stage(local, elements, kind, free_idx, compiled, iterations=INNER_ITERATIONS,
                  sizes=None):
    """The barrier minimisation of the whole mesh from ``local`` (its energy's arrays are freed on
    return); ``iterations`` bounds the first round's L-BFGS iterations, ``sizes`` gives the
    elements' reference sizes (None: from ``local``)."""
    energy = barrier(local, elements, kind, free_idx, compiled, sizes)
    return minimise(energy, local, ROUNDS, iterations=iterations, more_rounds=MORE_ROUNDS)


@dataclass(frozen=True)
class Untangled(UntangleResult):
    moved: int = 0  # free nodes the barrier could move
    compiled: bool = False  # the whole mesh's rounds ran compiled (``HARD_COMPILED_MIN_QUADS``)


def untangle_parts(local, elements, kind, free_idx, compiled, seeds) -> Untangled:
    """The barrier on the elements around the free nodes of the elements ``seeds`` (bool per
    element, e.g. ``tangled``); while some corners stay inverted, again around their
    elements with one ring of elements more each time; then on the whole mesh (see
    ``UNTANGLE_RINGS``). Elements beyond the moved nodes keep their corners, and each part's
    reference sizes are the whole mesh's.
    Inverted elements without a free node are left as they are: no move can mend them."""
    sizes = reference_sizes(local, elements, kind)
    free = np.zeros(len(local), dtype=bool)
    free[free_idx] = True
    tangled = seeds & free[elements].any(axis=1)
    if not tangled.any():  # a part with nothing to move: only its corners are measured
        result, _ = _untangle_part(local, elements[seeds], kind, np.zeros_like(free), sizes[seeds],
                                   compiled, REGION_ROUNDS)
        return Untangled(**vars(result), moved=0)
    rounds = 0
    moved = np.zeros(len(local), dtype=bool)
    for rings in range(UNTANGLE_RINGS + 1):
        part = np.zeros(len(local), dtype=bool)
        part[elements[tangled].ravel()] = True
        for _ in range(rings):
            part[elements[part[elements].any(axis=1)].ravel()] = True
        part &= free
        touching = np.flatnonzero(part[elements].any(axis=1))  # the elements the part moves
        if len(touching) > REGION_MAX_SHARE * len(elements):
            break
        moved |= part
        result, corners = _untangle_part(local, elements[touching], kind, part, sizes[touching],
                                         compiled, REGION_ROUNDS)
        local, rounds = result.local, rounds + result.rounds
        if result.min_det > 0:
            return Untangled(**vars(result) | {"rounds": rounds}, moved=int(moved.sum()))
        tangled = np.zeros(len(elements), dtype=bool)
        tangled[touching[corners.reshape(len(touching), -1).min(axis=1) <= 0]] = True
    del free, tangled, moved
    compiled = compiled or (kind is QUAD and rounds > 0 and len(elements) >= HARD_COMPILED_MIN_QUADS
                            and compiled_available())
    result = barrier_stage(local, elements, kind, free_idx, compiled, sizes=sizes)
    return Untangled(**vars(result) | {"rounds": rounds + result.rounds}, moved=len(free_idx),
                     compiled=compiled)


def _untangle_part(local, part_elements, kind, movable, sizes, compiled, rounds):
    """The barrier minimisation (at most ``rounds`` continuation rounds) of the elements
    ``part_elements`` moving the nodes ``movable`` (bool per node), on the sub-mesh of their nodes
    alone (no arrays of the whole mesh's size per evaluation). Returns the result on the whole
    ``local`` and the part's corner determinants."""
    nodes = np.unique(part_elements)
    sub = np.searchsorted(nodes, part_elements)
    sub_free = np.flatnonzero(movable[nodes])
    energy = barrier(local[nodes], sub, kind, sub_free, compiled, sizes)
    result = minimise(energy, local[nodes], rounds)
    corners = energy.determinants(np.ascontiguousarray(result.local[sub_free, :kind.dim].T))
    out = local.copy()
    out[nodes] = result.local
    return UntangleResult(out, result.rounds, result.evaluations, result.min_det), corners


def untangle(points: np.ndarray, elements: np.ndarray, kind: ElementKind, free: np.ndarray,
             orientation: quality.Orientation | None, compiled: bool = False, length: float = 1.0
             ) -> tuple[np.ndarray, Untangled]:
    """``-m untangle``: new points with the free nodes (bool mask ``free``) moved by the barrier
    (``compiled``: the compiled energy, which needs numba; ``length``: the mean edge length). A
    tangled mesh untangles by parts (``untangle_parts``); once they are valid, the whole mesh
    improves its shape from there (``SHAPE_ITERATIONS`` in the first round; from a valid mesh the
    barrier cannot fold it). A valid input improves over the whole mesh."""
    where = frame(points, elements, kind, None if orientation is None else orientation.normal, length)
    local = where.local(points)
    free_idx = np.flatnonzero(free)
    seeds = tangled(*quality.inverted_and_scaled_jacobian(points, elements, kind, orientation,
                                                          compiled))
    if not seeds.any():
        result = barrier_stage(local, elements, kind, free_idx, compiled)
        return where.place(points, result.local, free_idx), Untangled(**vars(result),
                                                                    moved=len(free_idx))
    result = untangle_parts(local, elements, kind, free_idx, compiled, seeds)
    # not held through the shape round, the peak of memory; the heap's free pages go back too
    # (6 MB of a 320 MB peak on the 15%-perturbed 203k-quad Gmsh mesh)
    del local, seeds
    release()
    if result.min_det > 0 and result.moved < len(free_idx):
        shaped = barrier_stage(result.local, elements, kind, free_idx, compiled, SHAPE_ITERATIONS)
        result = Untangled(**vars(shaped) | {"rounds": result.rounds + shaped.rounds,
                                             "evaluations": result.evaluations + shaped.evaluations},
                           moved=len(free_idx))
    return where.place(points, result.local, free_idx), result
