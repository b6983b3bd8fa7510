"""The compiled guarded sweep and ascent pass (guard_kernels.py) against the numpy guard and ascent."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from meshsmooth_cli import meshfile, quality
from meshsmooth_cli.cells import HEXAHEDRON, QUAD
from meshsmooth_cli.driver import prepare, run_sweeps
from meshsmooth_cli.guard import Guard, GuardedMoves, element_classes
from meshsmooth_cli.shape import raise_minimum
from meshsmooth_cli.signed_jacobian import hex_parts, quad_plane_scaled_jacobian
from meshsmooth_cli.smoothers import METHODS
from meshsmooth_cli.smoothing import free_nodes

from .conftest import perturbed_box, perturbed_grid

pytest.importorskip("numba")
from meshsmooth_cli import guard_kernels  # noqa: E402  (needs numba)

TANGLED = Path(__file__).resolve().parent / "data" / "tangled"


def _case(name: str):
    """(points, elements, kind, free node indices) of a named test mesh."""
    if name == "quad grid":
        points, elements, kind = *perturbed_grid(14, 11, amount=0.45, seed=4), QUAD
        constrained = np.zeros(len(points), bool)
    elif name == "hex box":
        points, elements, kind = *perturbed_box(6, amount=0.4, seed=2), HEXAHEDRON
        constrained = np.zeros(len(points), bool)
    else:
        em = meshfile.load(TANGLED / name)
        points, elements, kind, constrained = em.points, em.elements, em.kind, em.constrained
    return points, elements, kind, np.flatnonzero(free_nodes(elements, kind, constrained)[0])


def _guards(points, elements, kind, columns, **kw):
    normal = quality.quad_orientation(points, elements).normal if kind is QUAD else None
    return [Guard(points, elements, kind, normal, columns, **kw) for _ in range(2)]


def _mean_edge(points, elements, kind):
    pairs = elements[:, kind.edges].reshape(-1, 2)
    return float(np.linalg.norm(points[pairs[:, 1]] - points[pairs[:, 0]], axis=1).mean())


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_compiled_quad_measure_is_the_numpy_one_bit_for_bit(sign):
    rng = np.random.default_rng(1)
    xy = rng.uniform(-1, 1, (600, 2))
    quads = np.array([rng.choice(600, 4, replace=False) for _ in range(2000)])
    quads[:50, 2] = quads[:50, 1]  # zero-length edges: measure 0
    xy[quads[50:60, 1]] = xy[quads[50:60, 0]] + 1e-17  # nearly collapsed corners
    expected = quad_plane_scaled_jacobian(xy[quads], sign)
    got = guard_kernels.measure_all(xy, quads, np.arange(len(quads)), False, sign)
    np.testing.assert_array_equal(got, expected)
    assert (got[:50] == 0).all() and (got > 0).any() and (got < 0).any()


def test_compiled_hex_measure_is_the_numpy_one_bit_for_bit():
    rng = np.random.default_rng(2)
    points, hexes = perturbed_box(9, amount=0.45, seed=3)  # valid, inverted and tangled hexes
    wild = rng.uniform(0, 3, (800, 3))
    random_hexes = np.array([rng.choice(800, 8, replace=False) for _ in range(700)]) + len(points)
    xyz = np.concatenate([points, wild])
    elements = np.concatenate([hexes, random_hexes])
    elements[:20, 5] = elements[:20, 4]  # a collapsed edge: measure 0
    expected = hex_parts(xyz[elements])[0]
    got = guard_kernels.measure_all(xyz, elements, np.arange(len(elements)), True, 1.0)
    np.testing.assert_array_equal(got, expected)
    assert (got[:20] == 0).all() and (got > 0).any() and (got < 0).any()


SWEEP_CASES = ["quad grid", "hex box", "gear_quads.msh", "tfi_patch_quads.msh", "plate_hole_hexes.msh"]


@pytest.mark.parametrize("keep_min", [True, False])
@pytest.mark.parametrize("method", ["laplace", "parallelogram"])
@pytest.mark.parametrize("name", SWEEP_CASES)
def test_guarded_sweeps_in_class_order_equal_the_numpy_path(name, method, keep_min):
    points, elements, kind, free = _case(name)
    colours = tuple(element_classes(elements, len(points), free))
    op = prepare(METHODS[method](elements, kind, len(points)), free, points, colours=colours)
    numpy_guard, compiled_guard = _guards(points, elements, kind, op.columns, keep_min=keep_min)
    assert compiled_guard.compiled_measure
    expected = run_sweeps(op, points, 3, limit=numpy_guard.limit)
    got = guard_kernels.guarded_sweeps(compiled_guard, op, points, 3, guard_kernels.class_order(op))
    np.testing.assert_array_equal(got.points, expected.points)  # the same arithmetic, bit for bit
    assert compiled_guard.stats == numpy_guard.stats
    if keep_min:  # the guard had work
        assert numpy_guard.stats.shortened + numpy_guard.stats.rejected > 0
    np.testing.assert_allclose(compiled_guard.measure, numpy_guard.measure, rtol=0, atol=1e-12)
    assert got.max_move == pytest.approx(expected.max_move, abs=1e-12) and got.max_move > 0
    assert got.sweeps == expected.sweeps == 3


@pytest.mark.parametrize("name", SWEEP_CASES)
def test_guarded_approach_in_class_order_equals_the_numpy_path(name):
    """``--exact --guard``'s approach toward the exact minimiser: node by node compiled in the
    classes' order, the numpy path's coordinates, counts and passes bit for bit."""
    from meshsmooth_cli.driver import solve_exact

    points, elements, kind, free = _case(name)
    classes = tuple(element_classes(elements, len(points), free))
    op = prepare(METHODS["parallelogram"](elements, kind, len(points)), free, points, colours=classes)
    goal = solve_exact(op, points).points[:, op.columns]
    numpy_guard, compiled_guard = _guards(points, elements, kind, op.columns)
    expected, got = (np.ascontiguousarray(points[:, op.columns]) for _ in range(2))
    done = numpy_guard.approach(classes, expected, goal, 30, 1e-12)
    assert guard_kernels.approach(compiled_guard, got, goal, np.concatenate(classes), 30,
                                  1e-12) == done
    np.testing.assert_array_equal(got, expected)
    assert compiled_guard.stats == numpy_guard.stats and numpy_guard.stats.proposed > 0
    assert not np.array_equal(got, points[:, op.columns])


@pytest.mark.parametrize("name", ["quad grid", "hex box", "gear_quads.msh", "plate_hole_hexes.msh"])
def test_ascent_passes_in_class_order_equal_the_numpy_path(name):
    points, elements, kind, free = _case(name)
    classes = element_classes(elements, len(points), free)
    d = kind.dim
    coords = np.ascontiguousarray(points[:, :d])
    base = np.zeros((len(points), 3))
    base[:, :d] = coords
    normal = np.array([0.0, 0.0, 1.0]) if kind is QUAD else None
    numpy_guard, compiled_guard = (Guard(base, elements, kind, normal, np.arange(d), halvings=6)
                                   for _ in range(2))
    h = np.full(len(points), _mean_edge(points, elements, kind))
    expected, got = coords.copy(), coords.copy()
    passes = raise_minimum(numpy_guard, expected, classes, h, passes=6)
    assert raise_minimum(compiled_guard, got, classes, h, passes=6,
                         order=np.concatenate(classes)) == passes
    assert compiled_guard.stats == numpy_guard.stats and numpy_guard.stats.proposed > 0
    # equal to rounding: the soft minimum's exp and log round differently in numba and numpy,
    # and a weak slope turns that into a larger difference in direction
    np.testing.assert_allclose(got, expected, rtol=0, atol=1e-7 * h[0])
    np.testing.assert_allclose(compiled_guard.measure, numpy_guard.measure, rtol=0, atol=1e-7)
    assert compiled_guard.measure.min() > guard_kernels.measure_all(
        coords, elements, np.arange(len(elements)), kind is HEXAHEDRON, 1.0).min()


def test_compiled_measure_only_for_planar_quads_and_full_hexes():
    points, quads = perturbed_grid(5, 4)
    tilted = points @ np.array([[1, 0, 0], [0, 0.6, 0.8], [0, -0.8, 0.6]])
    normal = quality.quad_orientation(tilted, quads).normal
    assert not Guard(tilted, quads, QUAD, normal, np.arange(3)).compiled_measure
    assert not Guard(tilted, quads, QUAD, None, np.arange(3)).compiled_measure  # curved surface
    assert Guard(points, quads, QUAD, np.array([0, 0, -1.0]), np.arange(2)).plane_sign == -1.0
    box, hexes = perturbed_box(3)
    assert not Guard(box, hexes, HEXAHEDRON, None, np.arange(2)).compiled_measure
    op = prepare(METHODS["laplace"](quads, QUAD, len(tilted)), np.arange(len(tilted)), tilted)
    with pytest.raises(ValueError, match="compiled"):
        guard_kernels.guarded_sweeps(Guard(tilted, quads, QUAD, normal, op.columns), op, tilted, 1,
                                     op.free)


@settings(max_examples=30, deadline=None)
@given(kind_name=st.sampled_from(["quad", "hex"]), amount=st.floats(0.05, 0.25),
       seed=st.integers(0, 2**16), method=st.sampled_from(["laplace", "parallelogram"]),
       keep_min=st.booleans(), sweeps=st.integers(1, 5))
def test_compiled_guarded_sweeps_in_file_order_keep_a_valid_mesh_valid(
        kind_name, amount, seed, method, keep_min, sweeps):
    if kind_name == "quad":
        points, elements, kind = *perturbed_grid(7, 6, amount=amount, seed=seed), QUAD
    else:
        points, elements, kind = *perturbed_box(4, amount=amount, seed=seed), HEXAHEDRON
    free = np.flatnonzero(free_nodes(elements, kind, np.zeros(len(points), bool))[0])
    op = prepare(METHODS[method](elements, kind, len(points)), free, points, compiled=False)
    guard, _ = _guards(points, elements, kind, op.columns, keep_min=keep_min)
    before = guard.measure.copy()
    assert before.min() > 0
    result = guard_kernels.guarded_sweeps(guard, op, points, sweeps, free)
    fixed = np.setdiff1d(np.arange(len(points)), free)
    assert np.array_equal(result.points[fixed], points[fixed])
    if kind is QUAD:
        assert np.array_equal(result.points[:, 2], points[:, 2])
    fresh = guard.measure_elements(result.points[:, op.columns], np.arange(len(elements)))
    np.testing.assert_array_equal(guard.measure, fresh)  # the stored measures stay current
    assert fresh.min() > 0
    if keep_min:
        assert fresh.min() >= before.min()
    assert guard.stats.proposed > 0 and not np.array_equal(result.points, points)


def test_the_guard_keeps_the_minimum_next_to_a_collapsed_element():
    """A collapsed element measures 0, and it was the floor of every node around it: a move that
    lowered the other elements' minimum there passed, in numpy and compiled."""
    from meshsmooth_cli.grids import rectangle

    points, quads = rectangle(3, 3, (2.0, 2.0))  # 2 x 2 unit quads, node 4 in the middle
    points[1] = points[0]  # quad 0 collapsed: a zero-length edge
    columns = np.arange(2)
    toward_corner = np.array([1.45, 1.45])  # squeezes quad 3, inverts nothing
    for keep_min, allowed in ((True, False), (False, True)):
        numpy_guard, compiled_guard = _guards(points, quads, QUAD, columns, keep_min=keep_min)
        floor = numpy_guard.measure[1:].min()
        assert numpy_guard.measure[0] == 0 and floor > 0.7
        coords = points[:, :2].copy()
        moved = numpy_guard.limit(coords, np.array([4]), toward_corner[None])
        assert np.array_equal(moved[0], toward_corner) == allowed
        x = points[:, :2].copy()
        counts = np.zeros(3, dtype=np.int64)
        guard_kernels.guarded_move(4, toward_corner, x, quads, compiled_guard.incidence_ptr,
                                   compiled_guard.incidence_elements, compiled_guard.measure, False,
                                   compiled_guard.plane_sign, keep_min, compiled_guard.halvings,
                                   counts, np.empty(2), np.empty(4), guard_kernels.measure_scratch())
        assert np.array_equal(x[4], toward_corner) == allowed
        if not allowed:  # shortened: the other quads stay at or above their smallest measure
            after = compiled_guard.measure_elements(x, np.arange(1, 4))
            assert after.min() >= floor and x[4, 0] < 1.45


def test_compiled_guarded_sweeps_that_move_nothing_have_converged_even_at_tolerance_0():
    """The numpy loop stopped at a sweep moving nothing; the compiled one ran every sweep."""
    from meshsmooth_cli.grids import rectangle

    points, elements = rectangle(6, 5, (5.0, 4.0))  # at (or a rounding from) its fixed point
    free = np.flatnonzero(free_nodes(elements, QUAD, np.zeros(len(points), bool))[0])
    op = prepare(METHODS["laplace"](elements, QUAD, len(points)), free, points, compiled=False)
    guard, _ = _guards(points, elements, QUAD, op.columns, keep_min=True)
    result = guard_kernels.guarded_sweeps(guard, op, points, 7, free, tolerance=0.0)
    assert result.converged and result.sweeps < 7 and result.max_move == 0


@pytest.mark.parametrize("name", ["quad grid", "hex box", "gear_quads.msh", "plate_hole_hexes.msh"])
def test_greedy_colour_classes_share_no_element_and_cover_the_free_nodes(name):
    points, elements, kind, free = _case(name)
    guard = _guards(points, elements, kind, np.arange(kind.dim))[0]
    batches = guard_kernels.Batches.colour(guard, free, len(points))
    assert sorted(batches.nodes.tolist()) == free.tolist()
    assert batches.bounds[0] == 0 and batches.bounds[-1] == len(free)
    class_of = np.full(len(points), -1)
    for k in range(len(batches.bounds) - 1):
        members = batches.nodes[batches.bounds[k] : batches.bounds[k + 1]]
        assert len(members) and (np.diff(members) > 0).all()  # each class in the file's order
        class_of[members] = k
    for element in elements:  # no two free nodes of one element in one class
        classes = class_of[element][class_of[element] >= 0]
        assert len(classes) == len(set(classes.tolist()))


@pytest.mark.parametrize("method", ["laplace", "parallelogram"])
@pytest.mark.parametrize("name", ["quad grid", "hex box", "gear_quads.msh", "plate_hole_hexes.msh"])
def test_classes_split_over_threads_move_as_one_thread_does(name, method, monkeypatch):
    """The members of a class share no element, so two threads give the mesh, the measures and the
    counts of one thread going through the classes in turn, bit for bit."""
    points, elements, kind, free = _case(name)
    op = prepare(METHODS[method](elements, kind, len(points)), free, points, compiled=False)
    threaded_guard, serial_guard = _guards(points, elements, kind, op.columns)
    batches = guard_kernels.Batches.colour(threaded_guard, op.free, len(points))
    monkeypatch.setattr(guard_kernels, "THREAD_MIN_NODES", 1)
    monkeypatch.setattr(guard_kernels, "available_threads", lambda: 2)
    threaded = guard_kernels.guarded_sweeps(threaded_guard, op, points, 3, batches)
    serial = guard_kernels.guarded_sweeps(serial_guard, op, points, 3, batches.nodes)
    np.testing.assert_array_equal(threaded.points, serial.points)
    np.testing.assert_array_equal(threaded_guard.measure, serial_guard.measure)
    assert threaded_guard.stats == serial_guard.stats and threaded.max_move == serial.max_move
    assert not np.array_equal(threaded.points, points)
    h = np.full(len(points), _mean_edge(points, elements, kind))
    coords = {}
    runs = (("threaded", threaded_guard, batches), ("serial", serial_guard, batches.nodes))
    for label, guard, order in runs:
        coords[label] = np.ascontiguousarray(threaded.points[:, op.columns])
        guard.reset(coords[label])
        raise_minimum(guard, coords[label], [], h, passes=3, order=order)
    np.testing.assert_array_equal(coords["threaded"], coords["serial"])
    assert threaded_guard.stats == serial_guard.stats


@pytest.mark.parametrize(("kind", "count", "compiled"), [
    (HEXAHEDRON, 3_499, False), (HEXAHEDRON, 3_500, True), (QUAD, 4_999, False), (QUAD, 5_000, True),
])
def test_a_fresh_process_takes_the_compiled_moves_from_fewer_hexes_than_quads(kind, count, compiled,
                                                                              monkeypatch):
    """Without numba loaded, the moves run compiled from ``COMPILED_MIN_ELEMENTS`` of the kind:
    a hex costs the numpy moves about twice what a quad does."""
    monkeypatch.delitem(sys.modules, "numba")
    elements = np.zeros((count, kind.n_nodes), dtype=np.int64)
    moves = GuardedMoves.plan(elements, kind, 1, np.zeros(0, dtype=np.int64))
    assert moves.compiled is compiled
