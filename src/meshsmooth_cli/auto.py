"""``-m auto``: untangle when needed, smooth, raise the minimum scaled Jacobian, keep the best.

The chain, each step measured:
1. if any element is inverted, the barrier untangler on the tangled part (``untangle_parts.py``): the
   free nodes of the inverted elements, then around the elements still inverted with one ring of
   elements more each time, and at last the whole mesh;
2. candidates from there: the barrier's shape round of the whole mesh (from the valid input,
   which it cannot fold, or from the untangled mesh; its first round ``SHAPE_ITERATIONS`` L-BFGS
   iterations), guarded parallelogram sweeps, guarded Laplacian sweeps and, on meshes of at most
   ``EXACT_MAX_FREE`` free nodes, the exact parallelogram minimiser (``EXACT``: as it is, so it
   loses wherever it inverts an element); on meshes of at most ``MORE_SHAPE_MAX_ELEMENTS``, the
   shape round continued (``MORE_SHAPE``); the best ``Score`` wins;
3. the guarded max-min ascent (``shape.py``) on the winner, kept if it scores no worse (a safety
   net: the guard's measure differs from the report's, which gives a collapsed hex 1e30; when the
   guard took a collapsed element's 0 for the local minimum, the ascent lowered the report's
   minimum next to collapsed hexes from 0.92 to 0.64);
4. the result is returned only if it has no more inverted elements and no lower minimum scaled
   Jacobian than the input (as the report measures them) and a better ``Score``; otherwise the
   best candidate that has, or, where none has, the input's coordinates, and the details say so.

Scores compare the inverted count, the minimum scaled Jacobian, then the minimum over the elements
with a free node, the mean of the worst 1%, and the mean: the worst elements first. The worst element
often has no free node (a boundary corner, nodes shared with other cell types), or no move raises
it; the minimum then stays, and the elements that can change decide. Minima and low means within
``SCORE_TIE`` of each other rank equal (a move next to the worst element shifts its value by an
ulp or so), but what is returned never has a minimum below the input's, exactly: of the scores
that keep that, the best ranked wins.

``guard.GuardedMoves`` decides where the guarded moves and the barrier run: compiled (numba) on
large meshes or once numba is loaded, else in numpy.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass

import numpy as np

from . import quality
from .cells import QUAD, ElementKind
from .driver import Operator, SingularSystemError, solve_exact
from .guard import GuardedMoves
from .shape import RESTARTS, raise_minimum
from .untangle import frame
from .untangle_parts import SHAPE_ITERATIONS, barrier_stage, tangled, untangle_parts

SWEEP_CANDIDATES = ("parallelogram", "laplace")
# The exact parallelogram minimiser is a candidate up to this many free nodes (by dimension): it
# restores a perturbed structured or boundary-layer mesh that sweeps barely change (a graded
# 40x30-quad boundary layer with its interior nodes moved along the wall: min scaled Jacobian 1.0
# instead of 0.33), and on unstructured meshes it usually inverts elements and loses. Measured
# with SuperLU (PARDISO is faster): 2D 22k free nodes 0.15 s and 27 MB, 100k 1.0 s and 146 MB;
# 3D 2.7k 0.1 s, 6.9k 0.4 s and 46 MB, 22k 5.5 s and 285 MB.
EXACT = "exact parallelogram"
EXACT_MAX_FREE = {2: 50_000, 3: 8_000}
# guarded sweeps of each candidate at most: more rarely changes which one wins, and costs time
CANDIDATE_SWEEPS = 3
LOW_SHARE = 0.01  # the worst elements whose mean scores compare after the minima
# On meshes of up to MORE_SHAPE_MAX_ELEMENTS the shape round goes on for this many more
# first-round L-BFGS iterations (by dimension), as a candidate of its own whichever candidate
# leads: after untangling, a curved TFI patch of 3,850 quads ended at 0.45 from SHAPE_ITERATIONS
# alone, 0.611 with 40 more (Gmsh: 0.597); on random spline-sided TFI patches (1,131 quads) 40
# more left the ascent at 0.38-0.41, 300 more at 0.43-0.44 (Gmsh: 0.424), and where a sweep led
# (0.0604 against the round's 0.0597) the ascent from there ended lower than from the round
# continued. On an audit's 35 hex runs 300 gave the minima of 40, in 1.24x the time. On a tangled
# 203k-quad Gmsh mesh 70 more cost 6.7 s (a 5 s run before) and scored lower (0.598 against
# 0.644), hence the limit.
MORE_SHAPE = "shape continued"
MORE_SHAPE_ITERATIONS = {2: 300, 3: 40}
MORE_SHAPE_MAX_ELEMENTS = 50_000
# On meshes of up to this many elements the ascent starts its steps again after a stall
# (shape.RESTARTS), and then restores: on a 512k-hex Gmsh mesh the restarts took the ascent from
# 6.1 s to 10.9 s (the whole run from 17 s to 21 s) and left its minimum as it was; on 203k quads
# 0.6 s to 2.1 s for 0.845 to 0.860.
POLISH_MAX_ELEMENTS = 50_000
# Restoring: the nodes of the elements the ascent leaves worse than in the input go back toward
# their input positions, guarded, for at most this many passes, and the ascent goes on. The
# sweeps and the barrier move every free node, and the ascent only nears a maximum: on O-grid
# cylinders whose worst hexes are at 1/sqrt(2) in the input (their free nodes unperturbed) auto
# ended 1e-6 to 3e-5 below, where Gmsh's Relocate3D, which leaves them, kept them; on an audit's
# 231 runs restoring raised the final minimum on 119-120 and lowered none by more than 3e-16.
RESTORE_PASSES = 3
# Scaled Jacobians closer than this rank equal in a score's minima and low mean: rounding, not a
# better mesh. Compared exactly, the ascent on a 512k-hex Gmsh mesh, which raised the mean of the
# worst 1% from 0.782 to 0.841, was dropped for a minimum 1 ulp under its start's (and equal to
# the input's).
SCORE_TIE = 1e-9


@dataclass(frozen=True)
class Score:
    """What ``auto`` compares: the report's inverted count and scaled Jacobian (its minimum, its
    minimum over the elements with a free node, the mean of its lowest ``LOW_SHARE``, its mean)."""

    inverted: int
    min_sj: float
    movable_min_sj: float
    low_mean_sj: float
    mean_sj: float

    def outranks(self, other: Score) -> bool:
        """Fewer inverted elements, else a higher minimum, minimum over the movable elements, low
        mean or mean, the first that differs deciding (the first three by more than
        ``SCORE_TIE``)."""
        if self.inverted != other.inverted:
            return self.inverted < other.inverted
        for mine, theirs in ((self.min_sj, other.min_sj),
                             (self.movable_min_sj, other.movable_min_sj),
                             (self.low_mean_sj, other.low_mean_sj)):
            if abs(mine - theirs) > SCORE_TIE:
                return mine > theirs
        return self.mean_sj > other.mean_sj

    def as_dict(self) -> dict:
        return {"inverted": self.inverted, "min_scaled_jacobian": self.min_sj,
                "movable_min_scaled_jacobian": self.movable_min_sj,
                "low_mean_scaled_jacobian": self.low_mean_sj, "mean_scaled_jacobian": self.mean_sj}


def score(points: np.ndarray, elements: np.ndarray, kind: ElementKind,
          orientation: quality.Orientation | None, movable: np.ndarray, compiled: bool = False,
          unit: float | None = None) -> Score:
    """The report's ``inverted`` count and ``scaled_jacobian``, without the report's other metrics;
    ``movable``: per element, whether it has a free node; ``compiled``: measured by numba;
    ``unit``: the mesh's ``quality.measuring_unit`` if known."""
    flags, sj = quality.inverted_and_scaled_jacobian(points, elements, kind, orientation, compiled,
                                                     unit)
    return _score_of(flags, sj, movable)


def _score_of(flags: np.ndarray, sj: np.ndarray, movable: np.ndarray) -> Score:
    if len(sj) == 0:
        return Score(int(flags.sum()), 1.0, 1.0, 1.0, 1.0)
    low = max(int(LOW_SHARE * len(sj)), 1)
    return Score(int(flags.sum()), float(sj.min()), float(sj.min(where=movable, initial=1.0)),
                 float(np.partition(sj, low - 1)[:low].mean()), float(sj.mean()))


def better(result: Score, start: Score) -> bool:
    """Whether ``result`` may replace ``start``: no more inverted elements, no lower minimum (not
    by an ulp), and a better score."""
    return (result.inverted <= start.inverted and result.min_sj >= start.min_sj
            and result.outranks(start))


def run(points: np.ndarray, elements: np.ndarray, kind: ElementKind, free: np.ndarray,
        operators: Mapping[str, Callable[[], Operator]], sweeps: int, moves: GuardedMoves,
        length: float = 1.0) -> tuple[np.ndarray, dict]:
    """The auto chain on ``points``; ``operators`` maps the sweep candidates to functions making
    their prepared driver operators (made when needed: a hex parallelogram matrix is 300 bytes
    per node, not to be held during the barrier stage), ``moves`` says how the guarded moves run,
    ``length`` is the mean edge length (the barrier's and the ascent's unit). Returns the new
    points and the report details."""
    orientation = quality.quad_orientation(points, elements) if kind is QUAD else None
    normal = orientation.normal if orientation is not None else None
    unit = quality.measuring_unit(points, elements, kind)  # one for all the run's scores
    scoring = moves.compiled  # every score of the run on one route, the input's
    flags, sj = quality.inverted_and_scaled_jacobian(points, elements, kind, orientation, scoring,
                                                     unit)
    movable = free[elements].any(axis=1)
    start = _score_of(flags, sj, movable)
    free_idx = np.flatnonzero(free)
    where = frame(points, elements, kind, normal, length)
    chain: list[str] = []
    details: dict = {"auto": {"input": start.as_dict()}}
    seconds: dict[str, float] = {}
    clock = time.perf_counter()
    # the barrier untangles a tangled mesh and improves the shape of a valid one, never folding it
    seeds = tangled(flags, sj) if start.inverted else None
    del flags, sj
    if start.inverted:
        result = untangle_parts(where.local(points), elements, kind, free_idx, moves.compiled,
                                 seeds)
        if result.compiled:  # a hard untangling loaded numba: the rest of the run goes compiled
            moves = moves.compiled_route()
    else:
        result = barrier_stage(where.local(points), elements, kind, free_idx, moves.compiled,
                                SHAPE_ITERATIONS)
    del seeds
    shaped = where.place(points, result.local, free_idx)
    start_sweeps = points
    if start.inverted:
        untangled = score(shaped, elements, kind, orientation, movable, scoring, unit)
        chain.append("untangle")
        details["untangled"] = start.inverted - untangled.inverted
        details["auto"]["untangle"] = untangled.as_dict() | {"rounds": result.rounds,
                                                             "moved_nodes": result.moved}
        start_sweeps = shaped
        seconds["untangle"], clock = _lap(clock)
        # the untangler moved the tangled parts only: the shape round of the whole mesh from
        # there, as from a valid input (a curved TFI patch: 0.541 after the ascent, not 0.455;
        # the round on the moved nodes and two rings around them alone reached 0.452)
        result = barrier_stage(where.local(shaped), elements, kind, free_idx, moves.compiled,
                               SHAPE_ITERATIONS)
        shaped = where.place(points, result.local, free_idx)
    del result
    scores: dict[str, Score] = {}
    rejections = {}
    # only the best candidate so far is kept, and the best of those that may replace the input
    best = safe = best_points = safe_points = None

    def consider(label: str, candidate: np.ndarray) -> None:
        nonlocal best, best_points, safe, safe_points
        scores[label] = score(candidate, elements, kind, orientation, movable, scoring, unit)
        if best is None or scores[label].outranks(scores[best]):
            best, best_points = label, candidate
        if better(scores[label], start) and (safe is None or scores[label].outranks(scores[safe])):
            safe, safe_points = label, candidate

    consider("shape", shaped)
    seconds["shape"], clock = _lap(clock)
    if len(elements) <= MORE_SHAPE_MAX_ELEMENTS:  # the round, continued, is worth a candidate
        result = barrier_stage(where.local(shaped), elements, kind, free_idx, moves.compiled,
                               MORE_SHAPE_ITERATIONS[kind.dim])
        consider(MORE_SHAPE, where.place(points, result.local, free_idx))
        del result
        seconds[MORE_SHAPE], clock = _lap(clock)

    for name in SWEEP_CANDIDATES:
        op = operators[name]()  # freed after its candidates
        candidate, rejections[name] = _sweep_candidate(op, moves, start_sweeps, kind, normal,
                                                       min(sweeps, CANDIDATE_SWEEPS))
        consider(name, candidate)
        del candidate
        seconds[name], clock = _lap(clock)
        if name == "parallelogram" and len(op.free) <= EXACT_MAX_FREE[kind.dim]:
            candidate = _exact_candidate(op, start_sweeps)
            if candidate is not None:
                consider(EXACT, candidate)
            del candidate
            seconds[EXACT], clock = _lap(clock)
        del op
    del shaped, start_sweeps
    details["auto"]["candidates"] = {n: s.as_dict() for n, s in scores.items()}
    details["guard"] = rejections
    current, ascent, guard = _ascend(best_points, points, elements, kind, normal, free_idx, where,
                                     moves)
    seconds["max-min"], clock = _lap(clock)
    details["guard"]["max-min"] = guard.stats.as_dict()
    final = score(current, elements, kind, orientation, movable, scoring, unit)
    # kept if it ranks no lower than its start (the guard's measure may differ from the score's)
    # and may replace the input
    gained = not scores[best].outranks(final) and better(final, start)
    details["auto"]["max-min"] = final.as_dict() | {"passes": ascent, "kept": gained}
    improved = gained or safe is not None
    if gained:
        chain += [best, "max-min"]
    elif improved:
        chain.append(safe)
        current, final = safe_points, scores[safe]
    else:
        chain += [best, "kept input"]
        current = points.copy()  # a new array, as every smoother returns
        if "untangled" in details:  # nothing of the untangling reaches the result
            details["untangled"] = 0
    del best_points, safe_points
    details["chain"] = chain
    details["auto"]["seconds"] = seconds
    details["auto"]["improved"] = improved
    details["auto"]["result"] = (final if improved else start).as_dict()
    return current, details


def _sweep_candidate(op, moves, points, kind, normal, sweeps):
    """Guarded sweeps of one candidate: its points and guard counts."""
    guard = moves.guard(points, kind, normal, op.columns)
    return moves.sweeps(guard, op, points, sweeps).points, guard.stats.as_dict()


def _exact_candidate(op: Operator, points: np.ndarray) -> np.ndarray | None:
    """The exact minimiser of ``op`` with the fixed nodes of ``points``, unguarded (None if the
    solve fails)."""
    try:
        return solve_exact(op, points, residual=False).points
    except SingularSystemError:
        return None


def _ascend(points, given, elements, kind, normal, free_idx, where, moves):
    """The max-min ascent from ``points`` in the working frame (the mesh plane for quads, so
    nodes stay in it); on meshes of up to ``POLISH_MAX_ELEMENTS``, then the nodes of the
    elements it leaves worse than in the run's input ``given`` go back toward it, guarded, and
    the ascent goes on from there."""
    local = where.local(points)
    d = local.shape[1]
    base = np.zeros((len(points), 3))
    base[:, :d] = local
    guard = moves.guard(base, kind, np.array([0.0, 0.0, 1.0]) if kind is QUAD else None,
                        np.arange(d), halvings=6)
    coords = local.copy()
    h = _node_edge_lengths(local, elements, kind)
    order = moves.order(guard)
    classes = moves.classes() if order is None else []
    polish = len(elements) <= POLISH_MAX_ELEMENTS
    restarts = RESTARTS if polish else 0
    ascent = raise_minimum(guard, coords, classes, h, order=order, restarts=restarts)
    if polish and _restore(guard, coords, where.local(given), elements, moves):
        ascent += raise_minimum(guard, coords, classes, h, order=order, restarts=restarts)
    return where.place(points, coords, free_idx), ascent, guard


def _restore(guard, coords, given, elements, moves) -> bool:
    """Guarded moves of the free nodes of the elements that ``coords`` leaves worse than
    ``given`` back toward their positions there (``RESTORE_PASSES``); whether any moved."""
    worse = guard.measure < guard.measured(given) - SCORE_TIE  # not by rounding
    moving = np.zeros(len(coords), dtype=bool)
    moving[elements[worse].ravel()] = True
    before = coords.copy()
    moves.approach_nodes(guard, moving, coords, given, RESTORE_PASSES, 0.0)
    return bool(np.any(coords != before))


def _node_edge_lengths(local: np.ndarray, elements: np.ndarray, kind: ElementKind) -> np.ndarray:
    """Per node, the mean length of the element edges at it (an edge counts once per element),
    one local edge at a time (no (elements, edges) arrays)."""
    total = np.zeros(len(local))
    count = np.zeros(len(local))
    for a, b in kind.edges:
        diff = local[elements[:, b]] - local[elements[:, a]]
        length = np.sqrt((diff * diff).sum(axis=1))
        for end in (elements[:, a], elements[:, b]):
            total += np.bincount(end, length, len(local))
            count += np.bincount(end, minlength=len(local))
    return total / np.maximum(count, 1)


def _lap(clock: float) -> tuple[float, float]:
    now = time.perf_counter()
    return now - clock, now
