"""The smoothers' mathematics, pinned as shared/docs/parallelogram-math.md states it."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp

from meshsmooth_cli import grids, preload, quality
from meshsmooth_cli.cells import HEXAHEDRON, QUAD
from meshsmooth_cli.smoothers import parallelogram
from meshsmooth_cli.smoothing import free_nodes, setup, smooth, smooth_mesh

from .conftest import perturbed_box, perturbed_grid

# every law below holds for both sweeps: the numpy colour-class sweep and the compiled kernel
pytestmark = pytest.mark.usefixtures("sweep_kernel")


def _one_free_quad_grid(seed: int):
    """A 3 x 3 node grid with random nodes: only the centre (node 4) is free."""
    rng = np.random.default_rng(seed)
    points, quads = grids.rectangle(3, 3, (2.0, 2.0))
    points[:, :2] += rng.uniform(-0.3, 0.3, (9, 2))
    return points, quads


def _energy(points, elements, kind):
    b = parallelogram.face_matrix(elements, kind, len(points))
    return float((np.asarray(b @ points) ** 2).sum())


@pytest.mark.parametrize("seed", range(5))
def test_quad_stencil_is_edges_half_minus_corners_quarter(seed):
    points, quads = _one_free_quad_grid(seed)
    prepared = setup(points, quads, QUAD, np.zeros(9, bool), "parallelogram")
    result = smooth(prepared, points, sweeps=1)
    edges, corners = [1, 3, 5, 7], [0, 2, 6, 8]
    expected = points[edges].sum(0) / 2 - points[corners].sum(0) / 4
    np.testing.assert_allclose(result.points[4], expected, atol=1e-12)
    # the paper's eq. (5) has the opposite sign: it is not the minimiser
    paper = points[corners].sum(0) / 4 - points[edges].sum(0) / 2
    assert np.linalg.norm(paper[:2] - expected[:2]) > 0.1
    # and the update is the exact minimiser of the squared functional
    e_star = _energy(result.points, quads, QUAD)
    for step in np.random.default_rng(seed).normal(size=(20, 2)) * 1e-3:
        moved = result.points.copy()
        moved[4, :2] += step
        assert _energy(moved, quads, QUAD) > e_star


@pytest.mark.parametrize("seed", range(3))
def test_hex_stencil_is_faces_third_minus_edge_diagonals_twelfth(seed):
    points, hexes = grids.box(3, 3, 3, (2.0, 2.0, 2.0))
    points += np.random.default_rng(seed).uniform(-0.3, 0.3, points.shape)
    centre = 13
    prepared = setup(points, hexes, HEXAHEDRON, np.zeros(27, bool), "parallelogram")
    assert np.flatnonzero(prepared.free).tolist() == [centre]
    result = smooth(prepared, points, sweeps=1)
    offsets = np.array(np.unravel_index(np.arange(27), (3, 3, 3))).T - 1  # (k, j, i) - centre
    distance = np.abs(offsets).sum(axis=1)
    face_nb, edge_diag, corners = (np.flatnonzero(distance == d) for d in (1, 2, 3))
    assert (len(face_nb), len(edge_diag), len(corners)) == (6, 12, 8)
    expected = points[face_nb].sum(0) / 3 - points[edge_diag].sum(0) / 12
    np.testing.assert_allclose(result.points[centre], expected, atol=1e-12)
    # the operator's own weights: 1/3 per face neighbour, -1/12 per edge diagonal, 0 per corner;
    # they sum to one (the paper's eq. (8) weights sum to 1.708, so it is not even translation-invariant)
    row = prepared.operator.matrix[centre].toarray().ravel()
    weights = -row / row[centre]
    np.testing.assert_allclose(weights[face_nb], 1 / 3, atol=1e-15)
    np.testing.assert_allclose(weights[edge_diag], -1 / 12, atol=1e-15)
    np.testing.assert_allclose(weights[corners], 0.0, atol=1e-15)
    assert weights[np.arange(27) != centre].sum() == pytest.approx(1.0, abs=1e-14)


def test_laplace_moves_to_neighbour_mean():
    points, quads = _one_free_quad_grid(7)
    prepared = setup(points, quads, QUAD, np.zeros(9, bool), "laplace")
    result = smooth(prepared, points, sweeps=1)
    np.testing.assert_allclose(result.points[4], points[[1, 3, 5, 7]].mean(0), atol=1e-14)


def _tfi_curved(nx=17, ny=11):
    bottom = lambda s: np.stack([2 * s, 0.2 * np.sin(np.pi * s)], axis=1)  # noqa: E731
    top = lambda s: np.stack([2 * s, 1 + 0.1 * np.sin(2 * np.pi * s)], axis=1)  # noqa: E731
    left = lambda t: np.stack([0.1 * np.sin(np.pi * t), t], axis=1)  # noqa: E731
    right = lambda t: np.stack([2 + 0.1 * t * (1 - t), t + 0.1 * np.sin(np.pi * t)], axis=1)  # noqa: E731
    return grids.tfi(bottom, right, top, left, nx, ny), grids.quad_connectivity(nx, ny)


def test_tfi_grid_is_a_fixed_point_of_parallelogram_smoothing():
    points, quads = _tfi_curved()
    prepared = setup(points, quads, QUAD, np.zeros(len(points), bool), "parallelogram")
    for result in (smooth(prepared, points, 50), smooth(prepared, points, 0, exact=True)):
        np.testing.assert_allclose(result.points, points, atol=1e-12)


def test_parallelogram_restores_tfi_from_a_perturbed_interior():
    points, quads = _tfi_curved()
    free, _ = free_nodes(quads, QUAD, np.zeros(len(points), bool))
    moved = points.copy()
    moved[free, :2] += np.random.default_rng(3).uniform(-0.02, 0.02, (int(free.sum()), 2))
    prepared = setup(moved, quads, QUAD, np.zeros(len(points), bool), "parallelogram")
    np.testing.assert_allclose(smooth(prepared, moved, 0, exact=True).points, points, atol=1e-10)


def test_paper_experiment_laplace_folds_spike_grid_parallelogram_does_not():
    points, quads = grids.spike_domain()
    orientation = quality.quad_orientation(points, quads)
    constrained = np.zeros(len(points), bool)

    def inverted_after(method, **kw):
        result = smooth(setup(points, quads, QUAD, constrained, method), points, **kw)
        metrics = quality.element_metrics(result.points, quads, QUAD, orientation)
        return int(metrics["inverted"].sum())

    assert inverted_after("laplace", sweeps=10) >= 5
    assert inverted_after("laplace", sweeps=0, exact=True) >= 5
    assert inverted_after("parallelogram", sweeps=10) == 0
    assert inverted_after("parallelogram", sweeps=0, exact=True) == 0


@pytest.mark.parametrize("method", ["laplace", "parallelogram"])
@pytest.mark.parametrize("exact", [False, True])
def test_affine_invariance(method, exact):
    points, hexes = perturbed_box(4)
    matrix = np.array([[1.2, 0.3, -0.1], [0.0, 0.8, 0.4], [0.2, -0.3, 1.5]])
    shift = np.array([3.0, -2.0, 7.0])
    mapped = points @ matrix.T + shift
    constrained = np.zeros(len(points), bool)
    a = smooth(setup(points, hexes, HEXAHEDRON, constrained, method), points, 5, exact=exact)
    b = smooth(setup(mapped, hexes, HEXAHEDRON, constrained, method), mapped, 5, exact=exact)
    np.testing.assert_allclose(b.points, a.points @ matrix.T + shift, atol=1e-9)


@pytest.mark.parametrize("method", ["laplace", "parallelogram"])
def test_boundary_and_constrained_nodes_do_not_move_bit_for_bit(method):
    points, quads = perturbed_grid(8, 8)
    points[:, 2] = 0.1  # z is kept exactly
    boundary = ~free_nodes(quads, QUAD, np.zeros(len(points), bool))[0]
    constrained = np.zeros(len(points), bool)
    constrained[[20, 29]] = True  # interior nodes shared with another cell type
    prepared = setup(points, quads, QUAD, constrained, method)
    for result in (smooth(prepared, points, 7), smooth(prepared, points, 0, exact=True)):
        still = boundary | constrained
        assert np.array_equal(result.points[still], points[still])
        assert np.array_equal(result.points[:, 2], points[:, 2])
        assert not np.array_equal(result.points[~still], points[~still])


@pytest.mark.parametrize("kind_case", ["quad", "hex"])
def test_checkerboard_perturbation_decays(kind_case):
    if kind_case == "quad":
        points, elements = grids.rectangle(12, 12, (11.0, 11.0))
        kind = QUAD
        ij = np.round(points[:, :2]).astype(int)
    else:
        points, elements = grids.box(7, 7, 7, (6.0, 6.0, 6.0))
        kind = HEXAHEDRON
        ij = np.round(points).astype(int)
    free, _ = free_nodes(elements, kind, np.zeros(len(points), bool))
    sign = np.where(ij.sum(axis=1) % 2 == 0, 1.0, -1.0)
    start = points.copy()
    start[free, 0] += 0.05 * sign[free]
    prepared = setup(start, elements, kind, np.zeros(len(points), bool), "parallelogram")
    error0 = np.abs(start - points).max()
    energy0 = _energy(start, elements, kind)
    current = start
    energy = energy0
    for _ in range(30):  # the energy never grows, sweep after sweep (Jacobi would triple it)
        current = smooth(prepared, current, 1).points
        assert _energy(current, elements, kind) <= energy + 1e-12
        energy = _energy(current, elements, kind)
    assert np.abs(current - points).max() < 2 * error0
    checkerboard = lambda p: abs(float(((p - points)[free, 0] * sign[free]).sum()))  # noqa: E731
    assert checkerboard(current) < 0.1 * checkerboard(start)
    assert _energy(current, elements, kind) < 0.1 * energy0


def test_jacobi_iteration_would_diverge():
    """The reason for Gauss-Seidel: simultaneous updates have spectral radius > 1."""
    points, quads = grids.rectangle(6, 6, (5.0, 5.0))
    prepared = setup(points, quads, QUAD, np.zeros(36, bool), "parallelogram")
    a = prepared.operator.matrix
    free = prepared.operator.free
    d = a.diagonal()[free]
    jacobi = sp.identity(len(free)) - sp.diags(1 / d) @ a[free][:, free]
    assert np.abs(np.linalg.eigvals(jacobi.toarray())).max() > 2.0


@pytest.mark.parametrize("method", ["laplace", "parallelogram"])
def test_exact_equals_sweeps_to_tolerance(method):
    points, quads = perturbed_grid(6, 5, amount=0.25, seed=4)
    prepared = setup(points, quads, QUAD, np.zeros(len(points), bool), method)
    exact = smooth(prepared, points, 0, exact=True)
    swept = smooth(prepared, points, sweeps=20000, tolerance=1e-13)
    assert swept.converged and 0 < swept.sweeps < 20000
    np.testing.assert_allclose(swept.points, exact.points, atol=1e-9)


def test_colour_classes_are_independent_and_cover_the_free_nodes():
    points, hexes = perturbed_box(5)
    prepared = setup(points, hexes, HEXAHEDRON, np.zeros(len(points), bool), "parallelogram")
    op = prepared.operator
    coupling = op.matrix.tocsr()
    seen = np.concatenate([nodes for nodes, _ in op.classes])
    assert sorted(seen.tolist()) == np.flatnonzero(prepared.free).tolist()
    for nodes, _ in op.classes:
        block = coupling[nodes][:, nodes].toarray()
        np.fill_diagonal(block, 0)
        assert not block.any()


@pytest.mark.parametrize("seed", range(6))
def test_connected_components_in_numpy_equal_scipys(seed, monkeypatch):
    """The numpy components (small graphs) number nodes as scipy's do (large graphs): random
    graphs with isolated nodes, repeated edges and loops, in any node order."""
    from scipy.sparse.csgraph import connected_components

    from meshsmooth_cli import topology

    rng = np.random.default_rng(seed)
    n = int(rng.integers(1, 400))
    a, b = rng.integers(0, n, (2, int(rng.integers(0, 2 * n))))
    expected = connected_components(sp.coo_matrix((np.ones(len(a)), (a, b)), shape=(n, n)),
                                    directed=False)[1]
    np.testing.assert_array_equal(topology.components(n, a, b), expected)
    monkeypatch.setattr(topology, "NUMPY_COMPONENTS_MAX", 0)  # scipy's own path
    np.testing.assert_array_equal(topology.components(n, a, b), expected)


@pytest.mark.parametrize("method", ["laplace", "parallelogram"])
def test_compiled_sweep_is_chosen_by_size_and_stores_integer_coefficients(method, monkeypatch):

    points, hexes = perturbed_box(5)
    constrained = np.zeros(len(points), bool)
    monkeypatch.setattr(preload, "COMPILED_MIN_FREE", 28)  # this box has 27 free nodes
    assert setup(points, hexes, HEXAHEDRON, constrained, method).operator.compiled is None
    monkeypatch.setattr(preload, "COMPILED_MIN_FREE", 27)
    rows = setup(points, hexes, HEXAHEDRON, constrained, method).operator.compiled
    assert rows is not None and rows.coef.dtype == np.int8
    free = np.flatnonzero(free_nodes(hexes, HEXAHEDRON, constrained)[0])
    assert sorted(rows.order[:27].tolist()) == free.tolist()  # free nodes first, renumbered
    assert sorted(rows.order.tolist()) == list(range(len(points)))


def test_3d_exact_solve_by_preconditioned_cg_equals_the_direct_solve(monkeypatch):
    pytest.importorskip("numba")
    from meshsmooth_cli import driver

    points, (prepared,) = _compiled_box_setups(monkeypatch, 9, 2, False, "parallelogram")
    monkeypatch.setattr(driver, "ITERATIVE_MIN_FREE", 10**18)
    assert _chosen_solver(prepared.operator) == "splu"
    direct = smooth(prepared, points, 0, exact=True)
    monkeypatch.setattr(driver, "ITERATIVE_MIN_FREE", 0)
    assert _chosen_solver(prepared.operator) == "pcg"  # with or without pyamg: not an M-matrix
    iterative = smooth(prepared, points, 0, exact=True)
    np.testing.assert_allclose(iterative.points, direct.points, rtol=0, atol=1e-11)
    assert iterative.max_move < 1e-9  # one more sweep barely moves a node of this 8-wide box
    fixed = ~prepared.free
    assert (iterative.points[fixed] == points[fixed]).all()


def _compiled_box_setups(monkeypatch, n: int, seed: int, pardiso: bool, *methods: str):
    """A perturbed n-wide box and its setups with compiled rows, PARDISO seen as installed or not."""
    from meshsmooth_cli import driver

    points, hexes = perturbed_box(n, amount=0.3, seed=seed)
    constrained = np.zeros(len(points), bool)
    monkeypatch.setattr(preload, "COMPILED_MIN_FREE", 0)
    monkeypatch.setattr(driver, "pardiso_available", lambda: pardiso)
    return points, [setup(points, hexes, HEXAHEDRON, constrained, m) for m in methods]


def _chosen_solver(op) -> str:
    from meshsmooth_cli import driver

    return driver.exact_solver(op, op.matrix[op.free][:, op.free].tocsr())


def test_3d_laplace_exact_solve_by_amg_equals_the_direct_solve(monkeypatch):
    pytest.importorskip("pyamg")
    from meshsmooth_cli import driver

    points, (laplace, parallelogram) = _compiled_box_setups(monkeypatch, 12, 3, False,
                                                            "laplace", "parallelogram")
    monkeypatch.setattr(driver, "ITERATIVE_MIN_FREE", 10**18)
    assert _chosen_solver(laplace.operator) == "splu"
    direct = smooth(laplace, points, 0, exact=True)
    monkeypatch.setattr(driver, "ITERATIVE_MIN_FREE", 0)
    # the Laplacian is an M-matrix: AMG, with or without PARDISO; the parallelogram matrix is
    # not: PARDISO where installed, else the compiled PCG
    assert _chosen_solver(laplace.operator) == "amg"
    assert _chosen_solver(parallelogram.operator) == "pcg"
    monkeypatch.setattr(driver, "pardiso_available", lambda: True)
    assert _chosen_solver(laplace.operator) == "amg"
    assert _chosen_solver(parallelogram.operator) == "pardiso"
    amg = smooth(laplace, points, 0, exact=True)
    np.testing.assert_allclose(amg.points, direct.points, rtol=0, atol=1e-11)
    assert not np.allclose(amg.points, points)  # the solve moved the free nodes
    fixed = ~laplace.free
    assert (amg.points[fixed] == points[fixed]).all()


def test_3d_exact_solve_leaves_pardiso_for_the_pcg_when_its_factor_would_not_fit(monkeypatch):
    """PARDISO's analysis estimates its peak memory; above the share of the available memory the
    3D solve runs in the compiled PCG instead (same solution), and the report says which ran."""
    pytest.importorskip("numba")
    from meshsmooth_cli import driver

    points, (prepared,) = _compiled_box_setups(monkeypatch, 9, 2, True, "parallelogram")
    monkeypatch.setattr(driver, "ITERATIVE_MIN_FREE", 0)
    budgets = []

    def pardiso(upper, rhs, budget=None, pull=None, eps=0.0):
        budgets.append(budget)
        if budget is not None and budget < 1e6:
            raise driver.PardisoTooLarge(1e6)
        full = upper + sp.triu(upper, 1).T  # PARDISO is given the upper triangle
        return driver._splu_solve(full, rhs, pull, eps)  # stands in for PARDISO (maybe not installed)

    monkeypatch.setattr(driver, "_pardiso_solve", pardiso)
    monkeypatch.setattr(driver, "available_memory", lambda: 1e12)
    fits = driver.solve_exact(prepared.operator, points)
    monkeypatch.setattr(driver, "available_memory", lambda: 1e3)
    too_large = driver.solve_exact(prepared.operator, points)
    assert budgets == [driver.PARDISO_MEMORY_SHARE * 1e12, driver.PARDISO_MEMORY_SHARE * 1e3]
    assert (fits.solver, too_large.solver) == ("pardiso", "pcg")
    np.testing.assert_allclose(too_large.points, fits.points, rtol=0, atol=1e-11)
    forced = driver.solve_exact(prepared.operator, points, solver="pardiso")
    assert forced.solver == "pardiso" and budgets[-1] is None  # a forced solver is not second-guessed


def test_a_sweep_that_moves_nothing_has_converged_even_at_zero_tolerance():
    """On a mesh of one point the tolerance (TOL times the mean edge length) is 0: -t ran all
    1000 sweeps and reported not converged, though no node moved."""
    points, quads = grids.rectangle(4, 4, (3.0, 3.0))
    points[:] = 0.0
    result = smooth_mesh(points, quads, QUAD, np.zeros(len(points), bool), "laplace", 1000, 1e-3)
    assert result.converged and result.sweeps == 1


@pytest.mark.parametrize("n", [100, 150])  # SuperLU; PARDISO where installed from 20,000 free nodes
def test_exact_solves_reach_the_exact_minimiser_of_a_large_grid(n):
    """The pull toward the input that keeps A_II invertible dragged the parallelogram operator's
    slow modes along: a perturbed 150 x 150 grid came back 6e-6 edge lengths off the uniform grid
    (3 edge lengths at 450 x 450), the Laplacian's 2e-9. Iterative refinement takes it out."""
    points, quads = grids.rectangle(n, n, (1.0, 1.0))
    uniform = points.copy()
    i, j = np.arange(n * n) % n, np.arange(n * n) // n
    inner = (i > 0) & (i < n - 1) & (j > 0) & (j < n - 1)
    points[inner, :2] += np.random.default_rng(0).uniform(-0.3, 0.3, (int(inner.sum()), 2)) / (n - 1)
    for method, limit in (("laplace", 1e-10), ("parallelogram", 1e-7)):
        result = smooth_mesh(points, quads, QUAD, np.zeros(len(points), bool), method, exact=True)
        assert np.abs(result.points - uniform).max() * (n - 1) < limit, method
