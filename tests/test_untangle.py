"""Untangling (the corner barrier) and the auto chain on tangled Gmsh meshes (tests/data/tangled)."""

from __future__ import annotations

import json
from pathlib import Path

import meshio
import numpy as np
import pytest

from meshsmooth_cli import grids, hex_metrics, meshfile, quality
from meshsmooth_cli.auto import MORE_SHAPE, SCORE_TIE
from meshsmooth_cli.cells import HEXAHEDRON, QUAD
from meshsmooth_cli.smoothing import free_nodes, smooth_mesh
from meshsmooth_cli.untangle import barrier

from .conftest import perturbed_box, perturbed_grid

DATA = Path(__file__).resolve().parent / "data" / "tangled"
CASES = sorted(p.name for p in DATA.glob("*.msh"))


def _quality(points, elements, kind):
    orientation = quality.quad_orientation(points, elements) if kind is QUAD else None
    m = quality.element_metrics(points, elements, kind, orientation)
    return int(m["inverted"].sum()), float(m["scaled_jacobian"].min())


@pytest.mark.parametrize("kind", [QUAD, HEXAHEDRON])
@pytest.mark.parametrize("eps", [1.0, 1e-3])
def test_barrier_gradient_matches_finite_differences(kind, eps):
    if kind is QUAD:
        points, elements = grids.rectangle(4, 4)
    else:
        points, elements = grids.box(3, 3, 4)
    rng = np.random.default_rng(5)
    local = points[:, : kind.dim] + rng.uniform(-0.15, 0.15, (len(points), kind.dim))
    free = np.flatnonzero(free_nodes(elements, kind, np.zeros(len(points), bool))[0])
    energy = barrier(local, elements, kind, free)
    x = np.ascontiguousarray(local[free].T)  # the barrier takes coordinates component first
    _, grad = energy.energy(x, eps)
    numeric = np.zeros_like(x)
    for i, k in np.ndindex(*x.shape):
        step = np.zeros_like(x)
        step[i, k] = 1e-6
        numeric[i, k] = (energy.energy(x + step, eps, False)[0]
                         - energy.energy(x - step, eps, False)[0]) / 2e-6
    np.testing.assert_allclose(grad, numeric, rtol=1e-5, atol=1e-6 * np.abs(grad).max())


@pytest.mark.parametrize("name", CASES)
def test_tangled_cases_are_tangled(name):
    em = meshfile.load(DATA / name)
    assert _quality(em.points, em.elements, em.kind)[0] > 0 or name.startswith("lshape")


@pytest.mark.parametrize("name", CASES)
def test_untangle_repairs_every_case_and_keeps_the_boundary(name):
    em = meshfile.load(DATA / name)
    result = smooth_mesh(em.points, em.elements, em.kind, em.constrained, "untangle")
    assert _quality(result.points, em.elements, em.kind)[0] == 0
    assert result.converged
    free = free_nodes(em.elements, em.kind, em.constrained)[0]
    assert np.array_equal(result.points[~free], em.points[~free])


def test_untangle_goes_on_while_a_slow_mesh_keeps_untangling(monkeypatch):
    """A concave TFI patch with a tall, narrow bump in one side, 15% of its free nodes moved by up
    to 0.9 edge lengths (issue 4's recipe; 600 quads, 28 inverted): the barrier raises its worst
    corner slowly, and after 40 rounds of the whole mesh 11 quads stayed inverted (exit 0,
    ``converged`` false), though the unperturbed mesh is valid. Rounds go on while the worst
    corner keeps rising; without them the same run stays tangled."""
    from meshsmooth_cli import untangle_parts

    em = meshfile.load(DATA / "bump_tfi_quads.vtu")  # not a Gmsh case: CASES takes *.msh
    assert _quality(em.points, em.elements, em.kind)[0] == 28
    result = smooth_mesh(em.points, em.elements, em.kind, em.constrained, "untangle")
    assert result.converged and _quality(result.points, em.elements, em.kind)[0] == 0
    free = free_nodes(em.elements, em.kind, em.constrained)[0]
    assert np.array_equal(result.points[~free], em.points[~free])
    monkeypatch.setattr(untangle_parts, "MORE_ROUNDS", 0)
    stuck = smooth_mesh(em.points, em.elements, em.kind, em.constrained, "untangle")
    assert not stuck.converged and _quality(stuck.points, em.elements, em.kind)[0] > 0


@pytest.mark.parametrize("name", CASES)
def test_auto_reaches_zero_inverted_and_raises_the_minimum(name):
    em = meshfile.load(DATA / name)
    inverted, min_sj = _quality(em.points, em.elements, em.kind)
    result = smooth_mesh(em.points, em.elements, em.kind, em.constrained)  # auto is the default
    after_inverted, after_min = _quality(result.points, em.elements, em.kind)
    assert after_inverted == 0 and after_min > max(min_sj, 0.0)
    chain, candidates = result.details["chain"], result.details["auto"]["candidates"]
    assert chain[-1] in ("max-min", *candidates) and (chain[0] == "untangle") == (inverted > 0)
    # no candidate had a higher minimum, but by rounding (SCORE_TIE: then the worst 1% decide)
    assert after_min >= max(c["min_scaled_jacobian"] for c in candidates.values()) - SCORE_TIE
    assert (chain[-1] == "max-min") == result.details["auto"]["max-min"]["kept"]
    assert result.details.get("untangled", 0) == inverted
    assert set(result.details["guard"]) == {"parallelogram", "laplace", "max-min"}
    assert MORE_SHAPE in candidates  # on small meshes whichever candidate leads
    if em.kind is QUAD:
        assert np.array_equal(result.points[:, 2], em.points[:, 2])


@pytest.mark.parametrize("compiled", [False, True])
def test_auto_ascent_starts_its_steps_again_after_a_stall(compiled, monkeypatch):
    """On a pinched TFI patch the ascent stalls while its steps are small (they shrink wherever
    the guard cuts them): started again from the first step, it climbs on. An audit found such
    random patches where auto stayed 0.001-0.075 below Gmsh's ``UntangleMeshGeometry``."""
    from meshsmooth_cli import auto, guard

    monkeypatch.setattr(guard, "COMPILED_MIN_ELEMENTS", {"quad": 0, "hexahedron": 0})
    monkeypatch.setattr(guard, "compiled_available", lambda: compiled)
    monkeypatch.setattr(auto, "RESTORE_PASSES", 0)  # the restarts alone
    em = meshfile.load(DATA / "tfi_pinched_quads.msh")
    result = smooth_mesh(em.points, em.elements, em.kind, em.constrained, "auto")
    monkeypatch.setattr(auto, "RESTARTS", 0)
    once = smooth_mesh(em.points, em.elements, em.kind, em.constrained, "auto")
    ascents = [r.details["auto"]["max-min"] for r in (result, once)]
    assert all(a["kept"] for a in ascents) and ascents[0]["passes"] > ascents[1]["passes"]
    assert _quality(result.points, em.elements, em.kind)[1] > \
        _quality(once.points, em.elements, em.kind)[1] + 1e-3


@pytest.mark.parametrize("compiled", [False, True])
def test_auto_gives_back_what_its_candidates_took_from_elements_no_move_raises(compiled,
                                                                             monkeypatch):
    """An O-grid cylinder of 256 hexes, 6 of them inverted (``benchmarks/cases.py``'s
    ``held_cylinder``: perturbed with its blocks' shared faces held): its worst valid
    hexes are at 1/sqrt(2), as unperturbed, and no move raises them. The candidates' sweeps and
    barrier move every free node and pulled them 3e-5 below, which the ascent alone does not give
    back (on such cylinders Gmsh's ``Relocate3D`` kept them). Their nodes go back toward the
    input's positions, guarded, and the ascent goes on."""
    from meshsmooth_cli import auto, guard

    monkeypatch.setattr(guard, "COMPILED_MIN_ELEMENTS", {"quad": 0, "hexahedron": 0})
    monkeypatch.setattr(guard, "compiled_available", lambda: compiled)
    em = meshfile.load(DATA / "ogrid_cylinder_hexes.vtu")
    assert _quality(em.points, em.elements, em.kind)[0] == 6
    result = smooth_mesh(em.points, em.elements, em.kind, em.constrained, "auto")
    inverted, worst = _quality(result.points, em.elements, em.kind)
    assert inverted == 0 and worst >= np.sqrt(0.5) - 1e-12
    monkeypatch.setattr(auto, "RESTORE_PASSES", 0)
    unrestored = smooth_mesh(em.points, em.elements, em.kind, em.constrained, "auto")
    assert _quality(unrestored.points, em.elements, em.kind)[1] < np.sqrt(0.5) - 1e-6


@pytest.mark.parametrize("kind", [QUAD, HEXAHEDRON])
def test_auto_keeps_the_input_when_it_cannot_improve(kind):
    from meshsmooth_cli import shape

    # squares or cubes: scaled Jacobian 1 everywhere
    points, cells = grids.rectangle(6, 5, (5.0, 4.0)) if kind is QUAD else grids.box(4, 3, 3)
    result = smooth_mesh(points, cells, kind, np.zeros(len(points), bool), "auto")
    assert result.details["chain"][-1] == "kept input" and result.details["auto"]["improved"] is False
    assert np.array_equal(result.points, points) and result.converged
    # the ascent's first steps raised nothing, so it did not start them again
    assert result.details["auto"]["max-min"]["passes"] == shape.PATIENCE


def test_auto_is_not_converged_while_elements_stay_inverted():
    """A fold with no free node (a bow-tie in a strip of boundary quads) stays: ``converged`` was
    true, as it was with 7 of 124 inverted quads left on a graded mesh; it now says whether no
    element is left inverted, as untangle's does."""
    points, quads = grids.rectangle(6, 2, (5.0, 1.0))
    quads[2] = quads[2][[0, 2, 1, 3]]
    result = smooth_mesh(points, quads, QUAD, np.zeros(len(points), bool), "auto")
    assert result.details["auto"]["result"]["inverted"] == 1 and not result.converged


@pytest.mark.parametrize("compiled", [False, True])
def test_auto_improves_a_mesh_whose_worst_element_cannot_move(compiled, monkeypatch):
    """The worst quad's nodes are all held fixed, so no candidate changes the minimum: the
    elements that can move decide, and auto returns their improvement instead of the input."""
    from meshsmooth_cli import guard

    monkeypatch.setattr(guard, "COMPILED_MIN_ELEMENTS", {"quad": 0, "hexahedron": 0})
    monkeypatch.setattr(guard, "compiled_available", lambda: compiled)
    points, quads = perturbed_grid(20, 20, amount=0.35, seed=1)
    before = quality.element_metrics(points, quads, QUAD, quality.quad_orientation(points, quads))
    sj = before["scaled_jacobian"]
    constrained = np.zeros(len(points), bool)
    constrained[quads[sj.argmin()]] = True
    result = smooth_mesh(points, quads, QUAD, constrained, "auto")
    after = quality.element_metrics(result.points, quads, QUAD,
                                    quality.quad_orientation(result.points, quads))
    new_sj = after["scaled_jacobian"]
    others = np.ones(len(quads), bool)
    others[sj.argmin()] = False
    assert result.details["auto"]["improved"] and result.details["chain"][-1] == "max-min"
    assert new_sj.min() == sj.min() and not after["inverted"].any()
    assert new_sj[others].min() > sj[others].min() + 0.3
    final = result.details["auto"]["max-min"]
    assert final["movable_min_scaled_jacobian"] == new_sj[others].min()
    assert np.array_equal(result.points[constrained], points[constrained])


def test_auto_scores_compare_the_worst_elements_first():
    """Minimum, minimum over the elements with a free node, mean of the worst 1%, mean: a mesh
    whose minima stay (no move raises them) is better for a higher low end even at a lower mean,
    minima an ulp apart rank equal, and nothing replaces the input with a lower minimum (by an ulp
    either) or more inverted elements."""
    from meshsmooth_cli.auto import _score_of, better

    sj = np.linspace(0.2, 1.0, 1000)
    movable = np.ones(1000, bool)
    movable[0] = False  # the worst element cannot move
    flags = np.zeros(1000, bool)
    start = _score_of(flags, sj, movable)
    raised_low = sj.copy()
    raised_low[1:10] += 0.05  # the worst 1% (10 elements) but the pinned one
    raised_low[500:] -= 0.02  # a lower mean
    assert better(_score_of(flags, raised_low, movable), start)
    assert not better(start, _score_of(flags, raised_low, movable))
    higher_mean = sj.copy()
    higher_mean[1] -= 1e-4  # the worst movable element a little lower, the rest much better
    higher_mean[100:] = 1.0
    assert not better(_score_of(flags, higher_mean, movable), start)
    lower_min = raised_low.copy()
    lower_min[0] -= 1e-9
    assert not better(_score_of(flags, lower_min, movable), start)
    ulp_lower = raised_low.copy()
    ulp_lower[0] = np.nextafter(sj[0], 0.0)  # the pinned minimum an ulp lower: rounding
    assert _score_of(flags, ulp_lower, movable).outranks(start)  # the worst 1% decide
    assert not start.outranks(_score_of(flags, ulp_lower, movable))
    assert not better(_score_of(flags, ulp_lower, movable), start)  # but never below the input's
    below = raised_low.copy()
    below[0] -= 1e-6  # no rounding: the minimum decides
    assert start.outranks(_score_of(flags, below, movable))
    flags[5] = True
    assert not better(_score_of(flags, raised_low, movable), start)
    assert not better(start, start)


@pytest.mark.parametrize("method", ["untangle", "auto"])
@pytest.mark.parametrize("name", ["gear_quads.msh", "box_hexes.msh"])
def test_untangling_does_not_depend_on_the_unit_of_length(method, name):
    """The barrier and the ascent work in units of the mesh's edge length: a mesh in kilometres
    or micrometres untangles as in metres (the L-BFGS first step was 0.01 in the file's unit, so
    a mesh scaled by 1e6 stayed tangled), and scaled by a power of two exactly alike."""
    em = meshfile.load(DATA / name)
    reference = smooth_mesh(em.points, em.elements, em.kind, em.constrained, method)
    for scale in (1e-5, 1e6):
        result = smooth_mesh(em.points * scale, em.elements, em.kind, em.constrained, method)
        assert _quality(result.points, em.elements, em.kind)[0] == 0
    scaled = smooth_mesh(em.points * 2.0**20, em.elements, em.kind, em.constrained, method)
    assert np.array_equal(scaled.points, reference.points * 2.0**20)


def _boundary_layer(seed: int = 0):
    """A graded boundary-layer grid (first row 0.31e-3 high, growth 1.25) with its interior nodes
    moved along the wall by up to a fifth of a column: the grid itself minimises the
    parallelogram energy (every quad a rectangle)."""
    nx, ny = 41, 31
    y = np.concatenate([[0.0], np.cumsum(1e-3 * 1.25 ** np.arange(ny - 1))])
    x = np.linspace(0.0, 4.0, nx)
    grid = np.column_stack([np.tile(x, ny), np.repeat(y / y[-1], nx), np.zeros(nx * ny)])
    i = (np.arange(nx - 1)[None, :] + nx * np.arange(ny - 1)[:, None]).ravel()
    quads = np.column_stack([i, i + 1, i + nx + 1, i + nx])
    column, row = np.arange(nx * ny) % nx, np.arange(nx * ny) // nx
    interior = (column > 0) & (column < nx - 1) & (row > 0) & (row < ny - 1)
    moved = grid.copy()
    rng = np.random.default_rng(seed)
    moved[interior, 0] += rng.uniform(-0.2, 0.2, int(interior.sum())) * (x[1] - x[0])
    return grid, moved, quads


def test_auto_restores_a_boundary_layer_by_the_exact_parallelogram_minimiser():
    """Sweeps barely mend thin skewed quads (and Laplacian ones spread the layer's rows); the
    exact minimiser is the grid itself, so ``auto`` returns it: every quad a rectangle again."""
    grid, moved, quads = _boundary_layer()
    assert _quality(moved, quads, QUAD)[1] < 0.05
    result = smooth_mesh(moved, quads, QUAD, np.zeros(len(grid), bool), "auto")
    assert result.details["chain"][:1] == ["exact parallelogram"]
    np.testing.assert_allclose(result.points, grid, rtol=0, atol=1e-7)  # the solve's pull: 1e-9
    candidates = result.details["auto"]["candidates"]
    assert candidates["exact parallelogram"]["min_scaled_jacobian"] > 0.999
    assert max(candidates[n]["min_scaled_jacobian"] for n in ("parallelogram", "laplace")) < 0.2


def test_auto_tries_the_exact_minimiser_only_where_it_is_cheap_and_survives_its_failure(monkeypatch):
    from meshsmooth_cli import auto
    from meshsmooth_cli.driver import SingularSystemError

    _, moved, quads = _boundary_layer()
    fixed = np.zeros(len(moved), bool)
    monkeypatch.setitem(auto.EXACT_MAX_FREE, 2, 100)
    result = smooth_mesh(moved, quads, QUAD, fixed, "auto")
    assert "exact parallelogram" not in result.details["auto"]["candidates"]
    monkeypatch.setitem(auto.EXACT_MAX_FREE, 2, 10**6)

    def fail(*args, **kwargs):
        raise SingularSystemError("singular")

    monkeypatch.setattr(auto, "solve_exact", fail)
    result = smooth_mesh(moved, quads, QUAD, fixed, "auto")
    assert "exact parallelogram" not in result.details["auto"]["candidates"]
    assert result.details["auto"]["improved"] and _quality(result.points, quads, QUAD)[0] == 0


def test_auto_and_untangle_keep_a_tilted_planar_mesh_in_its_plane():
    em = meshfile.load(DATA / "plate_hole_quads.msh")
    rotation = np.linalg.qr(np.random.default_rng(2).normal(size=(3, 3)))[0]
    tilted = em.points @ rotation.T
    normal = rotation[:, 2]
    for method in ("untangle", "auto"):
        result = smooth_mesh(tilted, em.elements, em.kind, em.constrained, method)
        offsets = (result.points - tilted[0]) @ normal
        assert np.abs(offsets).max() < 1e-9
        assert _quality(result.points, em.elements, em.kind)[0] == 0


def test_auto_never_worsens_an_untanglable_mesh():
    """A quad whose nodes are all fixed and inverted cannot be repaired: auto keeps the input."""
    points = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]], float)  # a bow-tie
    result = smooth_mesh(points, np.array([[0, 1, 2, 3]]), QUAD, np.zeros(4, bool), "auto")
    assert np.array_equal(result.points, points) and result.details["chain"][-1] == "kept input"


@pytest.mark.parametrize("name", CASES)
def test_auto_meets_its_guarantees_compiled_and_in_numpy(name, monkeypatch):
    """The compiled route (node by node in the file's order, or on large meshes colour class by
    class over the cores) and the numpy route (class by class) make the same kind of guarded moves
    in different orders: all repair every case, keep the boundary and end within a few hundredths
    of each other's minimum scaled Jacobian."""
    from meshsmooth_cli import guard, guard_kernels

    em = meshfile.load(DATA / name)
    free, _ = free_nodes(em.elements, em.kind, em.constrained)
    minimum = {}
    monkeypatch.setattr(guard, "COMPILED_MIN_ELEMENTS", {"quad": 0, "hexahedron": 0})
    monkeypatch.setattr(guard_kernels, "THREAD_MIN_NODES", 1)
    orders = []
    compiled_sweeps = guard_kernels.guarded_sweeps
    monkeypatch.setattr(guard_kernels, "guarded_sweeps",
                        lambda *a, **k: orders.append(type(a[4])) or compiled_sweeps(*a, **k))
    for route, compiled, threaded_from in (("numpy", False, 0), ("file order", True, 10**9),
                                           ("classes", True, 0)):
        monkeypatch.setattr(guard, "compiled_available", lambda c=compiled: c)
        monkeypatch.setattr(guard, "THREADED_MIN_ELEMENTS", threaded_from)
        orders.clear()
        result = smooth_mesh(em.points, em.elements, em.kind, em.constrained)
        expected = {"numpy": [], "file order": [np.ndarray] * 2, "classes": [guard_kernels.Batches] * 2}
        assert orders == expected[route]  # the route ran: both candidates' sweeps
        inverted, minimum[route] = _quality(result.points, em.elements, em.kind)
        chain = result.details["chain"]
        assert inverted == 0 and (chain[-1] == "max-min") == result.details["auto"]["max-min"]["kept"]
        assert chain[-1] == "max-min" or chain[-1] in result.details["auto"]["candidates"]
        assert np.array_equal(result.points[~free], em.points[~free])
    # the orders tip different candidates ahead and the ascent into different local optima: the
    # small gear ends at 0.717-0.722 compiled and 0.770 in numpy (0.746 before the restoring)
    assert max(minimum.values()) - min(minimum.values()) < 0.06


def _untangle_inputs(name):
    """A tangled case's working-frame coordinates, free nodes and inverted elements, as auto's."""
    from meshsmooth_cli.untangle import frame

    em = meshfile.load(DATA / name)
    orientation = quality.quad_orientation(em.points, em.elements) if em.kind is QUAD else None
    flags, sj = quality.inverted_and_scaled_jacobian(em.points, em.elements, em.kind, orientation)
    where = frame(em.points, em.elements, em.kind, orientation.normal if orientation else None)
    free = np.flatnonzero(free_nodes(em.elements, em.kind, em.constrained)[0])
    return em, where, free, flags | (sj <= 0)


# the small L-shape arrives untangled (test_tangled_cases_are_tangled)
@pytest.mark.parametrize("name", [n for n in CASES if "quads" in n and not n.startswith("lshape")])
def test_auto_untangles_by_moving_only_the_inverted_elements_nodes(name):
    """The inverted quads' free nodes alone untangle each quad case; no other node moves."""
    from meshsmooth_cli.untangle_parts import untangle_parts

    em, where, free, seeds = _untangle_inputs(name)
    local = where.local(em.points)
    result = untangle_parts(local, em.elements, em.kind, free, False, seeds)
    region = np.intersect1d(np.unique(em.elements[seeds]), free)
    assert result.moved == len(region) < len(free) and result.min_det > 0
    still = np.setdiff1d(np.arange(len(local)), region)
    assert np.array_equal(result.local[still], local[still])
    untangled = where.place(em.points, result.local, free)
    assert _quality(untangled, em.elements, em.kind)[0] == 0


def test_auto_untangle_grows_its_part_ring_by_ring_then_takes_the_whole_mesh(monkeypatch):
    """Where a part stays tangled (here: no continuation round is allowed on parts), the
    untangler moves the nodes around the still tangled elements with one ring of elements more,
    then two, and then every free node; a part over ``REGION_MAX_SHARE`` of the elements goes
    straight to the whole mesh."""
    from meshsmooth_cli import untangle_parts

    em, where, free, seeds = _untangle_inputs("gear_quads.msh")
    local = where.local(em.points)
    sizes = []
    minimise = untangle_parts.minimise
    monkeypatch.setattr(untangle_parts, "minimise",
                        lambda energy, *a, **k: sizes.append(len(energy.free)) or minimise(energy, *a, **k))
    monkeypatch.setattr(untangle_parts, "REGION_ROUNDS", 0)
    monkeypatch.setattr(untangle_parts, "REGION_MAX_SHARE", 1.0)
    result = untangle_parts.untangle_parts(local, em.elements, em.kind, free, False, seeds)
    expected, nodes = [], np.zeros(len(local), bool)
    nodes[em.elements[seeds].ravel()] = True  # nothing moved, so the same elements stay tangled
    for _ in range(untangle_parts.UNTANGLE_RINGS + 1):
        expected.append(np.count_nonzero(nodes[free]))
        nodes[em.elements[nodes[em.elements].any(axis=1)].ravel()] = True
    assert sizes == [*expected, len(free)] and expected == sorted(set(expected))
    assert result.moved == len(free) and result.min_det > 0
    sizes.clear()
    monkeypatch.setattr(untangle_parts, "REGION_MAX_SHARE", 0.0)
    assert untangle_parts.untangle_parts(local, em.elements, em.kind, free, False, seeds).moved == len(free)
    assert sizes == [len(free)]


@pytest.mark.parametrize(("case", "region_share", "numba", "at_least", "expected"), [
    ("tfi_pinched_quads.msh", 0.5, True, 266, True),  # parts ran, stayed tangled: compiled
    ("tfi_pinched_quads.msh", 0.5, True, 267, False),  # fewer quads than the bound
    ("tfi_pinched_quads.msh", 0.5, False, 266, False),  # no numba
    ("tfi_pinched_quads.msh", 0.0, True, 0, False),  # the first part too large: no part ran
    ("gear_quads.msh", 0.5, True, 0, False),  # the parts untangle it
])
def test_a_hard_untangling_runs_the_whole_mesh_compiled(case, region_share, numba, at_least,
                                                        expected, monkeypatch):
    """Where the parts ran and stayed tangled (one continuation round a part leaves the small
    pinched patch tangled, not the gear), the whole mesh's rounds run on the compiled barrier
    from ``HARD_COMPILED_MIN_QUADS`` quads with numba installed, and the result says so."""
    from meshsmooth_cli import untangle_parts
    from meshsmooth_cli.barrier_kernels import CompiledBarrier

    em, where, free, seeds = _untangle_inputs(case)
    compiled_energies = []
    minimise = untangle_parts.minimise
    monkeypatch.setattr(untangle_parts, "minimise", lambda energy, *a, **k: compiled_energies.append(
        isinstance(energy, CompiledBarrier)) or minimise(energy, *a, **k))
    monkeypatch.setattr(untangle_parts, "REGION_ROUNDS", 1)
    monkeypatch.setattr(untangle_parts, "REGION_MAX_SHARE", region_share)
    monkeypatch.setattr(untangle_parts, "HARD_COMPILED_MIN_QUADS", at_least)
    monkeypatch.setattr(untangle_parts, "compiled_available", lambda: numba)
    result = untangle_parts.untangle_parts(where.local(em.points), em.elements, em.kind, free,
                                           False, seeds)
    assert result.min_det > 0 and result.compiled == expected
    assert compiled_energies[-1] == expected and not any(compiled_energies[:-1])


def test_a_run_goes_on_compiled_after_a_hard_untangling(monkeypatch):
    """A run planned in numpy whose untangling went compiled makes its candidates' and the
    ascent's guarded moves compiled too (and ``untangle --guard`` its approach), and still meets
    its guarantees."""
    from meshsmooth_cli import auto, untangle_parts
    from meshsmooth_cli.guard import GuardedMoves

    em = meshfile.load(DATA / "tfi_pinched_quads.msh")
    monkeypatch.setattr(untangle_parts, "REGION_ROUNDS", 1)
    monkeypatch.setattr(GuardedMoves, "plan", classmethod(
        lambda cls, elements, kind, n_points, free, corners=None: cls(elements, n_points, free,
                                                                       False, corners=corners)))
    routes = []
    ascend = auto._ascend
    monkeypatch.setattr(auto, "_ascend", lambda *a: routes.append(a[-1].compiled) or ascend(*a))
    approaches, sweeps = [], []
    approach, sweep = GuardedMoves.approach, GuardedMoves.sweeps
    monkeypatch.setattr(GuardedMoves, "approach",
                        lambda self, *a: approaches.append(self.compiled) or approach(self, *a))
    monkeypatch.setattr(GuardedMoves, "sweeps",
                        lambda self, *a, **k: sweeps.append(self.compiled) or sweep(self, *a, **k))
    inverted = _quality(em.points, em.elements, em.kind)[0]
    fixed = ~free_nodes(em.elements, em.kind, em.constrained)[0]
    for at_least, compiled in ((len(em.elements), True), (len(em.elements) + 1, False)):
        monkeypatch.setattr(untangle_parts, "HARD_COMPILED_MIN_QUADS", at_least)
        sweeps.clear()
        result = smooth_mesh(em.points, em.elements, em.kind, em.constrained, "auto")
        assert routes[-1] == compiled and sweeps and set(sweeps) == {compiled}  # the candidates'
        assert result.details["auto"]["result"]["inverted"] == 0
        np.testing.assert_array_equal(result.points[fixed], em.points[fixed])
        # ``untangle --guard`` approaches the untangled mesh on the same route
        guarded = smooth_mesh(em.points, em.elements, em.kind, em.constrained, "untangle",
                              guard=True)
        assert approaches[-1] == compiled
        assert _quality(guarded.points, em.elements, em.kind)[0] <= inverted
        np.testing.assert_array_equal(guarded.points[fixed], em.points[fixed])


def test_auto_untangle_leaves_inverted_elements_that_no_move_can_mend():
    """Inverted quads whose nodes are all fixed: nothing moves, and the stage says they stay
    inverted (it used to report an empty part as valid)."""
    from meshsmooth_cli.untangle_parts import untangle_parts

    points, quads = grids.rectangle(6, 6, (5.0, 5.0))
    points[14, :2] += [1.9, 1.9]  # folds the quads around node 14, which the test holds fixed
    local = points[:, :2].copy()
    flags, sj = quality.inverted_and_scaled_jacobian(points, quads, QUAD,
                                                     quality.Orientation(np.array([0.0, 0.0, 1.0]), "3d"))
    seeds = flags | (sj <= 0)
    assert seeds.any()
    held = np.unique(quads[seeds])
    free = np.setdiff1d(np.flatnonzero(free_nodes(quads, QUAD, np.zeros(len(points), bool))[0]), held)
    result = untangle_parts(local, quads, QUAD, free, False, seeds)
    assert (result.moved, result.rounds) == (0, 0) and result.min_det <= 0
    assert np.array_equal(result.local, local)


@pytest.mark.parametrize("name", ["gear_quads.msh", "plate_hole_hexes.msh"])
def test_auto_untangle_compiled_moves_the_same_part_as_numpy(name):
    """The compiled barrier on the same sub-meshes: the same nodes moved, every corner valid, and
    the coordinates within the two energies' rounding."""
    pytest.importorskip("numba")
    from meshsmooth_cli.untangle_parts import untangle_parts

    em, where, free, seeds = _untangle_inputs(name)
    local = where.local(em.points)
    numpy_result = untangle_parts(local, em.elements, em.kind, free, False, seeds)
    compiled = untangle_parts(local, em.elements, em.kind, free, True, seeds)
    assert compiled.moved == numpy_result.moved and compiled.min_det > 0 and numpy_result.min_det > 0
    size = np.ptp(local, axis=0).max()
    np.testing.assert_allclose(compiled.local, numpy_result.local, rtol=0, atol=1e-9 * size)


def test_untangle_repairs_the_tangled_part_then_shapes_the_whole_mesh():
    """``-m untangle`` on a perturbed grid folded at one node: the parts stage moves only nodes
    near the inverted quads (the others keep their coordinates bit for bit), then the barrier improves the
    whole mesh's shape from there, so the worst element ends better than the input's worst valid
    one, which the parts stage alone leaves as it was."""
    from meshsmooth_cli.untangle import frame
    from meshsmooth_cli.untangle_parts import tangled, untangle_parts

    points, quads = perturbed_grid(30, 30, amount=0.3, seed=3)
    points[465, :2] += 1.6  # folds the quads around node (15, 15)
    constrained = np.zeros(len(points), bool)
    inverted, _ = _quality(points, quads, QUAD)
    orientation = quality.quad_orientation(points, quads)
    seeds = tangled(*quality.inverted_and_scaled_jacobian(points, quads, QUAD, orientation))
    sj = quality.element_metrics(points, quads, QUAD, orientation)["scaled_jacobian"]
    worst_valid = sj[~seeds].min()
    assert inverted > 0 and 0 < worst_valid < 0.5
    free = np.flatnonzero(free_nodes(quads, QUAD, constrained)[0])
    where = frame(points, quads, QUAD, orientation.normal)
    part = untangle_parts(where.local(points), quads, QUAD, free, False, seeds)
    moved = np.linalg.norm(where.place(points, part.local, free) - points, axis=1) > 0
    near = np.zeros(len(points), bool)  # the seeds' nodes and two rings of elements around them
    near[quads[seeds].ravel()] = True
    for _ in range(2):
        near[quads[near[quads].any(axis=1)].ravel()] = True
    assert part.min_det > 0 and 0 < part.moved < len(free) // 4
    assert moved.any() and not moved[~near].any() and near.sum() < len(points) // 2
    result = smooth_mesh(points, quads, QUAD, constrained, "untangle")
    after, after_min = _quality(result.points, quads, QUAD)
    assert after == 0 and result.converged and after_min > worst_valid
    assert result.details["untangle"]["moved_nodes"] == result.n_free


@pytest.mark.parametrize("guard", [False, True])
def test_untangle_builds_an_operator_only_to_approach_with_the_guard(guard, monkeypatch):
    """Unguarded ``-m untangle`` makes no smoother matrix (it would be held through the barrier,
    the peak of its memory); with ``--guard`` the Laplacian's classes approach the result."""
    from meshsmooth_cli import smoothing

    built = []
    laplacian = smoothing.METHODS["laplace"]
    monkeypatch.setitem(smoothing.METHODS, "laplace",
                        lambda *args: built.append(1) or laplacian(*args))
    points, quads = perturbed_grid(12, 12, amount=0.3, seed=3)
    points[78, :2] += 1.6  # folds the quads around node (6, 6)
    assert _quality(points, quads, QUAD)[0] > 0
    result = smooth_mesh(points, quads, QUAD, np.zeros(len(points), bool), "untangle", guard=guard)
    assert _quality(result.points, quads, QUAD)[0] == 0
    assert len(built) == int(guard)


@pytest.mark.parametrize("method", ["auto", "untangle", "laplace"])
@pytest.mark.parametrize("kind", [QUAD, HEXAHEDRON], ids=lambda k: k.name)
def test_mirrored_elements_are_smoothed_as_their_mirror_images(kind, method):
    """A part of the mesh with its node order mirrored (as a mirrored part merged into a mesh
    has) is inside-out as a whole: untangling it folded the mesh (a half-mirrored 7x7x7 box came
    out with 118 truly inverted hexes from none). Given the mask, the run moves the nodes exactly
    as on the consistently numbered mesh."""
    if kind is QUAD:
        points, elements = perturbed_grid(14, 12, amount=0.3, seed=4)
    else:
        points, elements = perturbed_box(7, amount=0.15, seed=4)
    centres = points[elements].mean(axis=1)
    mirrored = centres[:, 0] < np.quantile(centres[:, 0], 0.35)  # a minority: the rest decides
    labelled = elements.copy()
    labelled[mirrored] = labelled[mirrored][:, kind.mirror]
    orientation = quality.quad_orientation(points, labelled) if kind is QUAD else None
    np.testing.assert_array_equal(quality.inside_out(points, labelled, kind, orientation), mirrored)
    fixed = np.zeros(len(points), bool)
    expected = smooth_mesh(points, elements, kind, fixed, method)
    got = smooth_mesh(points, labelled, kind, fixed, method, mirrored=mirrored)
    np.testing.assert_array_equal(got.points, expected.points)
    assert got.details["mirrored"] == int(mirrored.sum())
    assert _quality(got.points, elements, kind)[0] == 0


def test_a_mirrored_tangled_hex_mesh_is_mirrored_as_a_whole_and_untangled(tmp_path):
    """Every hex of a tangled box numbered the other way round: the tangled ones are not inside-out
    as a whole, but most hexes are, so the whole mesh counts as mirrored (else untangling the
    tangled ones in their order would fold them against the rest); it untangles as the box does."""
    import meshio

    em = meshfile.load(DATA / "box_hexes.msh")
    path = tmp_path / "mirrored.vtu"
    meshio.write(path, meshio.Mesh(em.points, [("hexahedron", em.elements[:, HEXAHEDRON.mirror])]))
    mirrored = meshfile.load(path)
    assert mirrored.mirrored is not None and mirrored.mirrored.all()
    wholly = int(quality.inside_out(mirrored.points, mirrored.elements, HEXAHEDRON, None).sum())
    assert 0 < wholly < len(em.elements)
    assert f"({wholly} wholly, the others tangled too)" in mirrored.warnings[-1]
    result = smooth_mesh(mirrored.points, mirrored.elements, HEXAHEDRON, mirrored.constrained,
                         "auto", mirrored=mirrored.mirrored)
    assert _quality(result.points, em.elements, HEXAHEDRON)[0] == 0
    assert _quality(result.points, mirrored.elements, HEXAHEDRON)[0] == len(em.elements)


def test_inside_out_hexes_are_those_with_every_corner_negative():
    """The first-corner shortcut of ``quality.inside_out`` changes no answer: on a tangled box
    with some hexes mirrored, it flags exactly the hexes whose eight corners are all negative,
    and hexes with a negative first corner but not all are among the tangled ones."""
    points, hexes = perturbed_box(8, amount=0.45, seed=3)
    mirrored = np.arange(len(hexes)) % 5 == 0
    hexes[mirrored] = hexes[mirrored][:, HEXAHEDRON.mirror]
    corners = quality.hex_corner_jacobians(points[hexes])
    expected = (corners < 0).all(axis=1)
    assert ((corners[:, 0] < 0) & ~expected).any() and expected.sum() > mirrored.sum() // 2
    np.testing.assert_array_equal(quality.inside_out(points, hexes, HEXAHEDRON, None), expected)
    first = hex_metrics.first_corner_jacobian(points[hexes[:, HEXAHEDRON.corners[0]]])
    np.testing.assert_array_equal(first, corners[:, 0])


@pytest.mark.parametrize("kind", [QUAD, HEXAHEDRON], ids=lambda k: k.name)
def test_a_fold_is_not_taken_for_a_mirrored_node_order(kind, run, tmp_path):
    """An element folded over wholly by its neighbours (every corner negative, its node order
    consistent with theirs) is tangled, not mirrored: before, every inside-out element counted as
    mirrored, and ``auto`` kept a perturbed star's 14 such folds folded."""
    if kind is QUAD:
        points, elements = grids.rectangle(6, 6, (5.0, 5.0))  # the middle quad's nodes are free
        centre, swap = 12, [1, 0, 3, 2]
    else:
        points, elements = grids.box(4, 4, 4, (3.0, 3.0, 3.0))  # the middle hex's too
        centre, swap = 13, [1, 0, 3, 2, 5, 4, 7, 6]
    mirrored = elements.copy()
    mirrored[centre] = mirrored[centre][kind.mirror]  # a mirrored node order on the grid
    orientation = quality.quad_orientation(points, mirrored) if kind is QUAD else None
    flagged, wholly = quality.mirrored(points, mirrored, kind, orientation)
    assert wholly == 1 and np.flatnonzero(flagged).tolist() == [centre]
    nodes = elements[centre]
    points[nodes] = points[nodes[swap]]  # the element folded over in place, its numbering kept
    orientation = quality.quad_orientation(points, elements) if kind is QUAD else None
    assert quality.inside_out(points, elements, kind, orientation)[centre]
    assert quality.mirrored(points, elements, kind, orientation) == (None, 0)
    path = tmp_path / "folded.vtu"
    meshio.write(path, meshio.Mesh(points, [(kind.name, elements)]))
    code, _, err = run("smooth", path, tmp_path / "out.vtu", "--report", tmp_path / "r.json")
    report = json.loads((tmp_path / "r.json").read_text())
    assert code == 0 and "inside-out" not in err and "mirrored" not in report
    assert report["before"]["inverted"] > 0 and report["after"]["inverted"] == 0


@pytest.mark.parametrize("compiled", [False, True])
def test_auto_on_a_mesh_of_one_point_warns_nothing_and_keeps_it(compiled, monkeypatch):
    """Every node at one point: the ascent's numpy slope divided by a zero length (a
    RuntimeWarning on stderr, with -q too), and the report said elements were untangled though
    the input was kept."""
    import warnings

    from meshsmooth_cli import guard

    monkeypatch.setattr(guard, "compiled_available", lambda: compiled)
    points, quads = grids.rectangle(4, 4, (3.0, 3.0))
    points[:] = 0.0
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        result = smooth_mesh(points, quads, QUAD, np.zeros(len(points), bool), "auto")
    assert result.details["chain"][-1] == "kept input" and np.array_equal(result.points, points)
    assert result.details.get("untangled", 0) == 0


def test_a_mirrored_part_with_collapsed_quads_is_still_mirrored():
    """Collapsed quads (triangles stored as quads) have no sense: in a mirrored part they
    outvoted its one inside-out quad, so the part was untangled by folding it."""
    points, quads = grids.rectangle(6, 6, (5.0, 5.0))
    a, b, c, d = quads[13]
    part = np.array([quads[12][::-1], [c, c, b, a], [d, d, c, a]])  # quad 13 split, reversed
    elements = np.vstack([np.delete(quads, [12, 13], axis=0), part])
    orientation = quality.quad_orientation(points, elements)
    flagged, wholly = quality.mirrored(points, elements, QUAD, orientation)
    assert wholly == 1 and np.flatnonzero(flagged).tolist() == [23, 24, 25]


def test_auto_returns_no_less_than_its_best_candidate_next_to_collapsed_hexes():
    """Hexes with a node twice measure 0 in the guard's measure and 1e30 in the report's: the
    ascent, whose guard saw a local minimum of 0 around them, lowered the report's minimum from
    the exact candidate's 0.92 to 0.64, and auto returned that. Its result is now never below the
    best candidate."""
    points, hexes = grids.box(6, 6, 6, (1.0, 1.0, 1.0))
    at = {tuple(np.round(p * 5).astype(int)): k for k, p in enumerate(points)}
    a, b = at[2, 2, 2], at[2, 2, 3]  # an interior edge, collapsed onto a
    hexes = np.where(hexes == b, a, hexes)
    result = smooth_mesh(points, hexes, HEXAHEDRON, np.zeros(len(points), bool), "auto")
    candidates = result.details["auto"]["candidates"]
    best = max(s["min_scaled_jacobian"] for s in candidates.values())
    assert _quality(result.points, hexes, HEXAHEDRON)[1] >= best > 0.9
    # the guard leaves the collapsed hexes out of its local minimum: the ascent itself holds it
    assert result.details["auto"]["max-min"]["kept"]


@pytest.mark.parametrize("method, exact", [("parallelogram", True), ("untangle", False), ("auto", False)])
def test_a_mesh_in_a_tilted_plane_stays_in_it(method, exact):
    """The barrier's frame went through point 0, here no node of the quads and off their plane:
    untangle and auto put the free nodes in a parallel plane 3.5 extents away. An exact solve
    left them off the plane by its rounding (1e-7 of the extent on a larger tangled gear, where
    meshsmooth refused its own output as not planar): they are put back into it."""
    em = meshfile.load(DATA / "gear_quads.msh")
    rotation = (np.array([[1, 0, 0], [0, np.cos(0.7), -np.sin(0.7)], [0, np.sin(0.7), np.cos(0.7)]])
                @ np.array([[np.cos(0.3), 0, np.sin(0.3)], [0, 1, 0], [-np.sin(0.3), 0, np.cos(0.3)]]))
    tilted = em.points @ rotation.T + 0.5
    points = np.vstack([[5.0, -3.0, 7.0], tilted])  # a node of no element first
    constrained = np.concatenate([[False], em.constrained])
    result = smooth_mesh(points, em.elements + 1, QUAD, constrained, method, exact=exact)
    off_plane = np.abs((result.points[1:] - tilted[0]) @ (rotation @ [0.0, 0.0, 1.0]))
    assert off_plane.max() <= 1e-15 * np.ptp(tilted, axis=0).max()
    assert np.array_equal(result.points[0], points[0]) and not np.array_equal(result.points, points)


def test_nodes_that_did_not_move_in_a_tilted_plane_stay_bit_for_bit():
    """Putting moved nodes back into the plane re-projected every free node: a mesh auto kept
    as it was came out 1e-15 off its input."""
    from meshsmooth_cli.smoothing import _in_plane

    em = meshfile.load(DATA / "gear_quads.msh")
    rotation = np.linalg.qr(np.random.default_rng(1).normal(size=(3, 3)))[0]
    points = em.points @ rotation.T
    free = free_nodes(em.elements, em.kind, em.constrained)[0]
    assert np.array_equal(_in_plane(points, points.copy(), em.elements, em.kind, free), points)
    moved = points.copy()
    moved[np.flatnonzero(free)[0]] += 1e-3  # off the plane too
    back = _in_plane(points, moved, em.elements, em.kind, free)
    assert np.array_equal(np.delete(back, np.flatnonzero(free)[0], axis=0),
                          np.delete(points, np.flatnonzero(free)[0], axis=0))
