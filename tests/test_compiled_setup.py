"""The compiled setup (numba, the ``fast`` extra) builds exactly what the numpy setup builds."""

import numpy as np
import pytest
import scipy.sparse as sp
from hypothesis import given, settings
from hypothesis import strategies as st

from meshsmooth_cli import driver, grids, preload
from meshsmooth_cli.cells import HEXAHEDRON, QUAD
from meshsmooth_cli.smoothers import METHODS
from meshsmooth_cli.topology import boundary_nodes, laplacian_edges, mean_edge_length, unique_edges

pytest.importorskip("numba")


def _scrambled(kind, seed):
    """A grid with nodes and elements in random order, one collapsed element and unused nodes."""
    rng = np.random.default_rng(seed)
    points, elements = grids.rectangle(13, 9, (1.0, 1.0)) if kind is QUAD else grids.box(6, 5, 4)
    elements = rng.permutation(len(points))[elements][rng.permutation(len(elements))]
    elements[3, 1] = elements[3, 0]
    return elements, len(points) + 2


def _build(method, elements, kind, n_points, threshold, monkeypatch):
    monkeypatch.setattr(preload, "COMPILED_MIN_FREE", threshold)
    matrix = METHODS[method](elements, kind, n_points)
    matrix.sort_indices()
    return matrix


@pytest.mark.parametrize("seed", range(3))
@pytest.mark.parametrize("kind", [QUAD, HEXAHEDRON], ids=lambda k: k.name)
@pytest.mark.parametrize("method", sorted(METHODS))
def test_compiled_matrices_equal_the_numpy_ones(method, kind, seed, monkeypatch):
    elements, n_points = _scrambled(kind, seed)
    numpy_built = _build(method, elements, kind, n_points, 10**18, monkeypatch)
    compiled = _build(method, elements, kind, n_points, 0, monkeypatch)
    for name in ("indptr", "indices", "data"):
        np.testing.assert_array_equal(getattr(compiled, name), getattr(numpy_built, name))


def _random_table(data, kind):
    """A table of 1-12 elements of random nodes from a pool of 2-14 (stars of every shape, nodes
    twice in an element, facets in one, two or many elements): (pool size, table)."""
    n_points = data.draw(st.integers(2, 14))
    rows = data.draw(st.integers(1, 12))
    per = 4 if kind is QUAD else 8
    table = data.draw(st.lists(st.integers(0, n_points - 1), min_size=rows * per, max_size=rows * per))
    return n_points, np.array(table, dtype=np.int64).reshape(rows, per)


@settings(max_examples=60, deadline=None)
@given(st.data())
def test_compiled_boundary_equals_the_numpy_one_on_random_tables(data):
    """Tables of random nodes from a small pool (facets in one, two or many elements, nodes twice
    in a facet, facets with the same nodes in another order): the same mask as the numpy sort."""
    kind = data.draw(st.sampled_from([QUAD, HEXAHEDRON]))
    n_points, elements = _random_table(data, kind)
    local = kind.edges if kind.dim == 2 else kind.faces
    from meshsmooth_cli import setup_kernels

    corners = setup_kernels.Corners.of(elements, n_points)
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(preload, "COMPILED_MIN_FREE", 10**18)
        expected = boundary_nodes(elements, kind, n_points)
    np.testing.assert_array_equal(setup_kernels.unshared_facet_nodes(corners, local), expected)


@settings(max_examples=60, deadline=None)
@given(st.data())
def test_sweep_rows_are_the_matrix_rows_on_random_tables(data):
    """Random tables (stars of every shape, nodes twice in an element, rows with more entries
    than a ball's star and with fewer) and random rows: the matrix's rows, whichever way their
    room was found."""
    from meshsmooth_cli import setup_kernels
    from meshsmooth_cli.smoothers import COUPLINGS

    kind = data.draw(st.sampled_from([QUAD, HEXAHEDRON]))
    method = data.draw(st.sampled_from(sorted(METHODS)))
    n_points, elements = _random_table(data, kind)
    free = np.flatnonzero(data.draw(st.lists(st.booleans(), min_size=n_points, max_size=n_points)))
    corners = setup_kernels.Corners.of(elements, n_points)
    expected = _matrix_rows(METHODS[method](elements, kind, n_points, corners), free)
    _assert_same_rows(setup_kernels.sweep_rows(corners, *COUPLINGS[method](kind), free), expected)


def _assert_same_matrix(got, expected):
    for name in ("indptr", "indices", "data"):
        np.testing.assert_array_equal(getattr(got, name), getattr(expected, name))


@settings(max_examples=60, deadline=None)
@given(st.data())
def test_matrices_with_room_from_the_stars_are_the_counted_ones_on_random_tables(data):
    """Random tables and a random ``ball`` mask (rows whose room comes from ``star_sizes``, the
    stars of every shape: short, long or exact): the matrix of the counted rows, bit for bit."""
    from meshsmooth_cli import setup_kernels
    from meshsmooth_cli.smoothers import COUPLINGS

    kind = data.draw(st.sampled_from([QUAD, HEXAHEDRON]))
    method = data.draw(st.sampled_from(sorted(METHODS)))
    n_points, elements = _random_table(data, kind)
    ball = np.array(data.draw(st.lists(st.booleans(), min_size=n_points, max_size=n_points)))
    corners = setup_kernels.Corners.of(elements, n_points)
    couplings = COUPLINGS[method](kind)
    _assert_same_matrix(setup_kernels.coupling_matrix(corners, *couplings, ball),
                        setup_kernels.coupling_matrix(corners, *couplings))


@pytest.mark.parametrize("kind", [QUAD, HEXAHEDRON], ids=lambda k: k.name)
@pytest.mark.parametrize("method", sorted(METHODS))
def test_the_free_nodes_stars_spare_the_matrix_a_count_and_a_wrong_ball_costs_one(method, kind,
                                                                                  monkeypatch):
    """With the free nodes as the ball, only the other rows are counted and the matrix is the
    counted one; with every node as the ball the boundary rows outgrow their stars and every row
    is counted again: the same matrix still."""
    from meshsmooth_cli import setup_kernels
    from meshsmooth_cli.smoothers import COUPLINGS

    points, elements = grids.rectangle(12, 9, (1.0, 1.0)) if kind is QUAD else grids.box(6, 5, 4)
    corners = setup_kernels.Corners.of(elements, len(points))
    free = ~boundary_nodes(elements, kind, len(points))
    counted = []
    count_rows = setup_kernels._count_rows
    monkeypatch.setattr(setup_kernels, "_count_rows",
                        lambda c, t, lap, rows, sizes: counted.append(len(rows))
                        or count_rows(c, t, lap, rows, sizes))
    couplings = COUPLINGS[method](kind)
    expected = setup_kernels.coupling_matrix(corners, *couplings)
    assert counted == [len(points)]
    counted.clear()
    _assert_same_matrix(setup_kernels.coupling_matrix(corners, *couplings, free), expected)
    assert counted == [int((~free).sum())]
    counted.clear()
    _assert_same_matrix(setup_kernels.coupling_matrix(corners, *couplings, np.ones_like(free)),
                        expected)
    assert counted == [0, len(points)]


@pytest.mark.parametrize("seed", range(3))
@pytest.mark.parametrize("kind", [QUAD, HEXAHEDRON], ids=lambda k: k.name)
def test_compiled_boundary_equals_the_numpy_one(kind, seed, monkeypatch):
    elements, n_points = _scrambled(kind, seed)
    elements = np.concatenate([elements, elements[:2]])  # facets of three or four elements
    monkeypatch.setattr(preload, "COMPILED_MIN_FREE", 10**18)
    expected = boundary_nodes(elements, kind, n_points)
    monkeypatch.setattr(preload, "COMPILED_MIN_FREE", 0)
    np.testing.assert_array_equal(boundary_nodes(elements, kind, n_points), expected)
    assert expected.any() and not expected.all()


@pytest.mark.parametrize("seed", range(3))
def test_one_pass_quad_boundary_and_length_equal_the_two_passes(seed):
    """Quads whose edges are used by one, two, three and four of them, a collapsed edge and
    unused nodes: the same mask as the facet kernel's (and numpy's), the same mean length."""
    from meshsmooth_cli import setup_kernels

    elements, n_points = _scrambled(QUAD, seed)
    elements = np.concatenate([elements, elements[:2], elements[:1]])
    elements[5, 2] = elements[5, 1]
    points = np.random.default_rng(seed).normal(size=(n_points, 3))
    corners = setup_kernels.Corners.of(elements, n_points)
    mask, length = setup_kernels.quad_boundary_and_length(points, corners)
    np.testing.assert_array_equal(mask, setup_kernels.unshared_facet_nodes(corners, QUAD.edges))
    np.testing.assert_array_equal(mask, boundary_nodes(elements, QUAD, n_points))
    assert length == pytest.approx(mean_edge_length(points, unique_edges(elements, QUAD)), rel=1e-13)
    assert mask.any() and not mask.all()


@pytest.mark.parametrize("kind", [QUAD, HEXAHEDRON], ids=lambda k: k.name)
def test_compiled_edges_equal_the_numpy_ones(kind, monkeypatch):
    elements, n_points = _scrambled(kind, 0)
    monkeypatch.setattr(preload, "COMPILED_MIN_FREE", 10**18)
    expected = unique_edges(elements, kind)
    assert np.array_equal(laplacian_edges(METHODS["laplace"](elements, kind, n_points)), expected)
    monkeypatch.setattr(preload, "COMPILED_MIN_FREE", 0)
    assert np.array_equal(unique_edges(elements, kind), expected)
    assert np.array_equal(laplacian_edges(METHODS["laplace"](elements, kind, n_points)), expected)


def test_sweep_order_keeps_a_local_file_order_and_reorders_a_scrambled_one():
    points, quads = grids.rectangle(40, 30, (1.0, 1.0))
    matrix = METHODS["parallelogram"](quads, QUAD, len(points))
    assert np.array_equal(driver.sweep_order(matrix), np.arange(len(points)))
    scramble = np.random.default_rng(0).permutation(len(points))
    order = driver.sweep_order(matrix[scramble][:, scramble].tocsr())
    assert not np.array_equal(order, np.arange(len(points)))
    assert np.array_equal(np.sort(order), np.arange(len(points)))


@pytest.mark.parametrize("kind", [QUAD, HEXAHEDRON], ids=lambda k: k.name)
def test_compiled_length_scale_is_the_mean_of_the_distinct_edges(kind):
    from meshsmooth_cli import setup_kernels

    elements, _ = _scrambled(kind, 1)
    points = np.random.default_rng(2).normal(size=(elements.max() + 1, 3))
    expected = mean_edge_length(points, unique_edges(elements, kind))
    corners = setup_kernels.Corners.of(elements, len(points))
    got = setup_kernels.mean_edge_length(points, corners, kind.edges)
    assert got == pytest.approx(expected, rel=1e-13)


@pytest.mark.parametrize("kind", [QUAD, HEXAHEDRON], ids=lambda k: k.name)
def test_compiled_reverse_cuthill_mckee_is_as_local_as_scipys(kind):
    from scipy.sparse.csgraph import reverse_cuthill_mckee

    from meshsmooth_cli import setup_kernels

    elements, n_points = _scrambled(kind, 2)
    for method in sorted(METHODS):
        # two components, and the unused nodes' empty rows
        matrix = sp.block_diag([METHODS[method](elements, kind, n_points)] * 2, format="csr")
        order = setup_kernels.reverse_cuthill_mckee(matrix)
        assert np.array_equal(np.sort(order), np.arange(matrix.shape[0]))
        scipys = _spread(matrix, reverse_cuthill_mckee(matrix, symmetric_mode=True))
        assert _spread(matrix, order) <= 1.1 * scipys < 0.5 * _spread(matrix, np.arange(matrix.shape[0]))


def _spread(matrix, order):
    """Mean index distance of the coupled nodes in ``order``."""
    position = np.empty(len(order), dtype=np.int64)
    position[order] = np.arange(len(order))
    coo = matrix.tocoo()
    return np.abs(position[coo.row] - position[coo.col]).mean()


@pytest.mark.parametrize("kind", [QUAD, HEXAHEDRON], ids=lambda k: k.name)
def test_compiled_setup_is_the_same_on_any_number_of_threads(kind, monkeypatch):
    from meshsmooth_cli import setup_kernels

    elements, n_points = _scrambled(kind, 0)
    points = np.random.default_rng(3).normal(size=(n_points, 3))
    monkeypatch.setattr(setup_kernels, "SUM_BLOCK_NODES", 7)  # the length sum in many blocks
    local = kind.edges if kind.dim == 2 else kind.faces

    def everything():
        corners = setup_kernels.Corners.of(elements, n_points)
        matrices = [METHODS[m](elements, kind, n_points, corners) for m in sorted(METHODS)]
        rows = np.flatnonzero(np.diff(matrices[1].indptr))[::-1].copy()
        renumbered = setup_kernels.renumbered_rows(matrices[1].indptr, matrices[1].indices,
                                                   matrices[1].data, rows,
                                                   np.arange(n_points, dtype=np.int32)[::-1].copy())
        lengths = [setup_kernels.mean_edge_length(points, corners, kind.edges)]
        masks = [setup_kernels.unshared_facet_nodes(corners, local)]
        if kind is QUAD:
            mask, length = setup_kernels.quad_boundary_and_length(points, corners)
            masks.append(mask)
            lengths.append(length)
        return ([a for m in matrices for a in (m.indptr, m.indices, m.data)], renumbered,
                masks, lengths)

    results = {}
    for count in (1, 2, 3):
        monkeypatch.setattr(setup_kernels, "threads", lambda c=count: c)
        results[count] = everything()
    for count in (2, 3):
        (arrays, renumbered, masks, lengths), expected = results[count], results[1]
        for got, want in zip([*arrays, *renumbered, *masks], [*expected[0], *expected[1], *expected[2]],
                             strict=True):
            np.testing.assert_array_equal(got, want)
        assert lengths == expected[3]


@pytest.mark.parametrize("guarded", [True, False])
def test_setup_keeps_the_corner_table_for_guards_only(guarded, monkeypatch):
    from meshsmooth_cli import smoothing
    from meshsmooth_cli.setup_kernels import Corners

    monkeypatch.setattr(preload, "COMPILED_MIN_FREE", 0)
    monkeypatch.setattr(preload, "COMPILED_SETUP_MIN", 0)
    points, quads = grids.rectangle(9, 7, (1.0, 1.0))
    prepared = smoothing.setup(points, quads, QUAD, np.zeros(len(points), bool), "laplace",
                               guarded=guarded)
    assert isinstance(prepared.moves.corners, Corners) if guarded else prepared.moves.corners is None
    kept = prepared.moves.corners
    guard = prepared.moves.guard(points, QUAD, np.array([0.0, 0.0, 1.0]), prepared.operator.columns)
    assert guard.incidence_ptr[-1] == quads.size  # made either way
    if guarded:
        assert guard.incidence_ptr is kept.ptr and guard.incidence_elements is kept.owner


@pytest.mark.parametrize("method", ["auto", "laplace"])
def test_a_run_makes_the_corner_table_once_per_stage(method, monkeypatch):
    """``auto`` makes it for the setup and once more after its barrier stage (for both candidates'
    matrices and every guard); a guarded linear run once."""
    from meshsmooth_cli import setup_kernels
    from meshsmooth_cli.smoothing import smooth_mesh

    monkeypatch.setattr(preload, "COMPILED_MIN_FREE", 0)
    monkeypatch.setattr(preload, "COMPILED_SETUP_MIN", 0)
    made = []
    real = setup_kernels.Corners.of.__func__
    monkeypatch.setattr(setup_kernels.Corners, "of",
                        classmethod(lambda cls, *args: made.append(1) or real(cls, *args)))
    points, quads = grids.rectangle(12, 9, (1.0, 1.0))
    points[40, :2] += 0.02
    smooth_mesh(points, quads, QUAD, np.zeros(len(points), bool), method, sweeps=2, guard=True)
    assert len(made) == (2 if method == "auto" else 1)


def test_renumbered_rows_refuse_a_row_without_its_diagonal():
    from meshsmooth_cli import setup_kernels

    matrix = sp.csr_matrix(np.array([[2.0, -1.0, 0.0], [-1.0, 0.0, -1.0], [0.0, -1.0, 2.0]]))
    matrix.eliminate_zeros()  # row 1 has no diagonal entry
    with pytest.raises(ValueError, match="diagonal"):
        setup_kernels.renumbered_rows(matrix.indptr, matrix.indices, matrix.data,
                                      np.arange(3, dtype=np.int64), np.arange(3, dtype=np.int32))


@pytest.mark.parametrize("scale", [1.0, 0.5, 200.0])
def test_renumbered_rows_are_the_negated_off_diagonal_rows_in_int8_only_when_exact(scale):
    from meshsmooth_cli import setup_kernels

    elements, n_points = _scrambled(HEXAHEDRON, 1)
    matrix = METHODS["parallelogram"](elements, HEXAHEDRON, n_points) * scale
    rows = np.flatnonzero(matrix.diagonal() > 0)[::-1].copy()
    new_index = np.random.default_rng(4).permutation(n_points).astype(np.int32)
    indptr, columns, coef = setup_kernels.renumbered_rows(matrix.indptr, matrix.indices, matrix.data,
                                                          rows, new_index)
    assert coef.dtype == (np.int8 if scale == 1.0 else np.float64)  # 0.5 and 200 do not fit int8
    off = (matrix - sp.diags(matrix.diagonal())).tocsr()
    off.eliminate_zeros()
    for i, row in enumerate(rows):
        got = dict(zip(columns[indptr[i]:indptr[i + 1]], coef[indptr[i]:indptr[i + 1]], strict=True))
        start, stop = off.indptr[row], off.indptr[row + 1]
        assert got == dict(zip(new_index[off.indices[start:stop]], -off.data[start:stop], strict=True))


@pytest.mark.parametrize("threshold", [0, 10**18], ids=["compiled", "numpy"])
def test_a_sweeps_only_setup_keeps_the_compiled_rows_not_the_matrix(threshold, monkeypatch):
    """Only unguarded sweeps will run: the compiled sweep needs its rows alone, so the matrix
    goes; the numpy sweep keeps it (its classes are made from it). The sweeps are the same."""
    from meshsmooth_cli.smoothing import setup, smooth

    monkeypatch.setattr(preload, "COMPILED_MIN_FREE", threshold)
    points, quads = grids.rectangle(30, 20, (3.0, 2.0))
    points[:, :2] += np.random.default_rng(0).uniform(-0.02, 0.02, (len(points), 2))
    constrained = np.zeros(len(points), dtype=bool)
    lean = setup(points, quads, QUAD, constrained, "parallelogram", sweeps_only=True)
    full = setup(points, quads, QUAD, constrained, "parallelogram")
    assert (lean.operator.matrix is None) == (threshold == 0) and full.operator.matrix is not None
    assert (lean.operator.compiled is not None) == (threshold == 0)
    np.testing.assert_array_equal(smooth(lean, points, 4).points, smooth(full, points, 4).points)


@pytest.mark.parametrize("kind", [QUAD, HEXAHEDRON], ids=lambda k: k.name)
@pytest.mark.parametrize("method", sorted(METHODS))
def test_an_exact_setup_makes_the_rows_only_where_the_solve_needs_them(method, kind, monkeypatch):
    """In a local numbering an exact solve's setup makes no compiled rows: its residual sweep
    reads the matrix (the same move, bit for bit, as the rows' sweep), and its PCG or any sweeps
    make the rows then (the same results as the setup that made them at once)."""
    from meshsmooth_cli.smoothing import setup

    monkeypatch.setattr(preload, "COMPILED_MIN_FREE", 0)
    monkeypatch.setattr(driver, "ITERATIVE_MIN_FREE", 0)
    points, elements = (grids.rectangle(20, 14, (2.0, 1.4)) if kind is QUAD
                        else grids.box(7, 6, 5))
    rng = np.random.default_rng(1)
    points[:, : kind.dim] += rng.uniform(-0.02, 0.02, (len(points), kind.dim))
    constrained = np.zeros(len(points), dtype=bool)
    later = setup(points, elements, kind, constrained, method, local=True, exact=True).operator
    now = setup(points, elements, kind, constrained, method, local=True).operator
    assert later.compiled is None and later.rows_later and now.compiled is not None
    for solver in ("splu", "pcg") if kind is HEXAHEDRON else ("splu",):
        a, b = (driver.solve_exact(op, points, solver=solver) for op in (later, now))
        np.testing.assert_array_equal(a.points, b.points)
        assert a.max_move == b.max_move > 0
    np.testing.assert_array_equal(driver.run_sweeps(later, points, 3).points,
                                  driver.run_sweeps(now, points, 3).points)


def _matrix_rows(matrix, free):
    """What ``driver.prepare`` makes of ``matrix`` for a local numbering: the free rows with a
    positive diagonal first, renumbered (``setup_kernels.renumbered_rows``), and their diagonal."""
    from meshsmooth_cli import setup_kernels

    rows = free[matrix.diagonal()[free] > 0]
    order = np.concatenate([rows, np.setdiff1d(np.arange(matrix.shape[0]), rows)])
    new_index = np.empty(len(order), dtype=np.int32)
    new_index[order] = np.arange(len(order), dtype=np.int32)
    return (order, *setup_kernels.renumbered_rows(matrix.indptr, matrix.indices, matrix.data, rows,
                                                  new_index), matrix.diagonal()[rows])


def _sorted_rows(indptr, columns, coef):
    """Rows with their entries sorted by column (``sweep_rows`` keeps each row's entries in the
    order they are first met; the matrix's are sorted)."""
    row = np.repeat(np.arange(len(indptr) - 1), np.diff(indptr))
    by_column = np.lexsort((columns, row))
    return columns[by_column], coef[by_column]


def _assert_same_rows(got, expected):
    """The same sweep rows, entries of a row in any order: (order, indptr, columns, coefficients,
    diagonal) as ``sweep_rows`` returns them."""
    for i in (0, 1, 4):
        np.testing.assert_array_equal(got[i], expected[i])
    for a, b in zip(_sorted_rows(*got[1:4]), _sorted_rows(*expected[1:4]), strict=True):
        np.testing.assert_array_equal(a, b)
    for a, b in zip(got, expected, strict=True):
        assert a.dtype == b.dtype


@pytest.mark.parametrize("seed", range(2))
@pytest.mark.parametrize("kind", [QUAD, HEXAHEDRON], ids=lambda k: k.name)
@pytest.mark.parametrize("method", sorted(METHODS))
def test_sweep_rows_from_the_corners_are_the_matrix_rows(method, kind, seed):
    """With a collapsed element, unused nodes and a node of no free row: the same order, rows
    (each in its own order), coefficients and diagonal as the matrix's, on 1, 2 and 3 threads;
    each row's entries in the order its node's corners first meet them."""
    from meshsmooth_cli import setup_kernels
    from meshsmooth_cli.smoothers import COUPLINGS

    elements, n_points = _scrambled(kind, seed)
    corners = setup_kernels.Corners.of(elements, n_points)
    free = np.flatnonzero(np.random.default_rng(seed).random(n_points) < 0.7)
    expected = _matrix_rows(METHODS[method](elements, kind, n_points, corners), free)
    assert (expected[-1] > 0).all() and len(expected[-1]) < len(free)  # unused nodes: no row
    for count in (1, 2, 3):
        with pytest.MonkeyPatch.context() as patch:
            patch.setattr(setup_kernels, "threads", lambda c=count: c)
            got = setup_kernels.sweep_rows(corners, *COUPLINGS[method](kind), free)
        _assert_same_rows(got, expected)
        order, indptr, columns = got[:3]
        for i in range(0, len(indptr) - 1, 5):
            row = list(columns[indptr[i]:indptr[i + 1]])
            met = _first_met(elements, corners, order[i], order, kind, method)
            assert row == [q for q in met if q in row]  # the entries kept, as first met


def _first_met(elements, corners, node, order, kind, method):
    """The other nodes ``node``'s corners couple to, in the order they are first met (its corners
    in element order, each corner's couplings by coupled corner), in the sweep's numbering
    (``order``); those whose weights sum to 0 over the row too."""
    from meshsmooth_cli.smoothers import COUPLINGS

    pairs, weights, _ = COUPLINGS[method](kind)
    position = np.empty(len(order), dtype=np.int64)
    position[order] = np.arange(len(order))
    met = []
    for c in range(corners.ptr[node], corners.ptr[node + 1]):
        e, k = corners.owner[c], corners.corner[c]
        coupled = np.unique(pairs[(pairs[:, 0] == k) & (weights != 0), 1])
        for q in elements[e, coupled]:
            if q != node and position[q] not in met:
                met.append(position[q])
    return met


@pytest.mark.parametrize("kind", [QUAD, HEXAHEDRON], ids=lambda k: k.name)
@pytest.mark.parametrize("method", sorted(METHODS))
def test_sweep_rows_take_their_room_from_the_stars_and_count_where_it_is_short(method, kind,
                                                                              monkeypatch):
    """Interior nodes of a grid: each row's room is its star's count (``star_sizes``), no pass
    counts them, and the rows are the matrix's. With a boundary node among the rows (one more
    neighbour than a ball's) the room is short: the counting pass runs, and the rows are still
    the matrix's."""
    from meshsmooth_cli import setup_kernels
    from meshsmooth_cli.smoothers import COUPLINGS

    points, elements = grids.rectangle(9, 7, (8.0, 6.0)) if kind is QUAD else grids.box(5, 4, 4)
    corners = setup_kernels.Corners.of(elements, len(points))
    interior = np.flatnonzero(~setup_kernels.unshared_facet_nodes(
        corners, kind.edges if kind is QUAD else kind.faces))
    counted = []  # the passes with no room: those that only count
    real = setup_kernels._passes

    def passes(*args):
        room = args[5]
        if not room.any():
            counted.append(1)
        return real(*args)

    monkeypatch.setattr(setup_kernels, "_passes", passes)
    matrix = METHODS[method](elements, kind, len(points), corners)
    for free, counts in ((interior, False), (np.union1d(interior, [0]), True)):
        got = setup_kernels.sweep_rows(corners, *COUPLINGS[method](kind), free)
        assert bool(counted) == counts
        _assert_same_rows(got, _matrix_rows(matrix, free))
        if not counts:  # every room was the row's length
            room = setup_kernels.star_sizes(elements.shape[1], method == "laplace",
                                            np.diff(corners.ptr)[interior])
            np.testing.assert_array_equal(np.diff(got[1]), room)


@pytest.mark.parametrize("weight", [1.0, 0.5], ids=["int8", "float64"])
def test_sweep_rows_drop_zero_sums_and_keep_fractions(weight):
    """Couplings whose sums cancel over the two quads of an interior edge (those entries drop,
    and the rows close up) and, with 0.5, coefficients no int8 holds: still the matrix's rows."""
    from meshsmooth_cli import setup_kernels

    elements, n_points = _scrambled(QUAD, 2)
    pairs = np.array([[0, 1], [1, 0], [2, 3], [3, 2], [0, 0], [1, 1], [2, 2], [3, 3]])
    weights = weight * np.array([1.0, 1.0, -1.0, -1.0, 2.0, 2.0, 2.0, 2.0])
    corners = setup_kernels.Corners.of(elements, n_points)
    matrix = setup_kernels.coupling_matrix(corners, pairs, weights, laplacian=False)
    free = np.arange(n_points)
    expected = _matrix_rows(matrix, free)
    got = setup_kernels.sweep_rows(corners, pairs, weights, False, free)
    rows = got[0][: len(got[-1])]
    every = setup_kernels.coupling_matrix(corners, pairs, np.abs(weights), laplacian=False)[rows]
    assert got[1][-1] < every.nnz - len(rows)  # entries lost to zero sums (diagonals aside)
    assert got[3].dtype == (np.int8 if weight == 1.0 else np.float64)
    _assert_same_rows(got, expected)


@pytest.mark.parametrize("kind", [QUAD, HEXAHEDRON], ids=lambda k: k.name)
@pytest.mark.parametrize("method", sorted(METHODS))
def test_a_local_sweeps_only_setup_writes_the_rows_without_the_matrix(method, kind, monkeypatch):
    """In a local numbering with the compiled setup, unguarded sweeps get their rows from the
    corner table: no matrix is built, and the rows (each in its own order) and scale are the
    matrix route's, the sweeps theirs to rounding (the sums run in another order)."""
    from meshsmooth_cli import smoothing

    monkeypatch.setattr(preload, "COMPILED_MIN_FREE", 0)
    monkeypatch.setattr(preload, "COMPILED_SETUP_MIN", 0)
    points, elements = (grids.rectangle(30, 20, (3.0, 2.0)) if kind is QUAD
                        else grids.box(9, 8, 7))
    points = points + np.random.default_rng(1).uniform(-0.02, 0.02, points.shape)
    constrained = np.zeros(len(points), dtype=bool)
    built = []
    real = METHODS[method]
    monkeypatch.setitem(METHODS, method, lambda *args: built.append(1) or real(*args))
    lean = smoothing.setup(points, elements, kind, constrained, method, local=True, sweeps_only=True)
    assert not built and lean.operator.matrix is None
    full = smoothing.setup(points, elements, kind, constrained, method, local=True)
    assert built and full.operator.matrix is not None
    rows = [(c.order, c.indptr, c.indices, c.coef, c.scale)
            for c in (lean.operator.compiled, full.operator.compiled)]
    _assert_same_rows(*rows)
    np.testing.assert_array_equal(lean.operator.free, full.operator.free)
    np.testing.assert_array_equal(lean.operator.columns, full.operator.columns)
    assert lean.length_scale == full.length_scale
    np.testing.assert_allclose(smoothing.smooth(lean, points, 3).points,
                               smoothing.smooth(full, points, 3).points, rtol=0, atol=1e-13)


@pytest.mark.parametrize("count", [1, 2, 3, 7])
@pytest.mark.parametrize("kind", [QUAD, HEXAHEDRON], ids=lambda k: k.name)
def test_the_corner_table_lists_each_nodes_corners_in_element_order_on_any_threads(kind, count,
                                                                                   monkeypatch):
    """The counting sort over element blocks: for every node (unused ones too), its (element,
    corner) pairs in element order, as a stable sort of the flat table gives them."""
    from meshsmooth_cli import setup_kernels

    elements, n_points = _scrambled(kind, 0)
    monkeypatch.setattr(setup_kernels, "threads", lambda: count)
    corners = setup_kernels.Corners.of(elements, n_points)
    flat = elements.ravel()
    order = np.argsort(flat, kind="stable")
    np.testing.assert_array_equal(corners.ptr, np.concatenate([[0], np.cumsum(
        np.bincount(flat, minlength=n_points))]))
    np.testing.assert_array_equal(corners.owner, order // elements.shape[1])
    np.testing.assert_array_equal(corners.corner, order % elements.shape[1])
