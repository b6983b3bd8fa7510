"""The local numbering the linear smoothers run in: the same mesh, the same results, the file's
order back."""

from __future__ import annotations

import numpy as np
import pytest

from meshsmooth_cli import numbering, preload
from meshsmooth_cli.cells import HEXAHEDRON, QUAD
from meshsmooth_cli.smoothing import smooth_mesh

from .conftest import perturbed_box, perturbed_grid

pytest.importorskip("numba")


@pytest.fixture
def compiled_setup(monkeypatch):
    monkeypatch.setattr(preload, "COMPILED_MIN_FREE", 0)
    monkeypatch.setattr(preload, "COMPILED_SETUP_MIN", 0)


def _scrambled(kind, seed=0):
    """A perturbed grid with its nodes and elements in random order, two unused nodes (one off
    the mesh's plane) and a constrained interior node."""
    rng = np.random.default_rng(seed)
    points, elements = perturbed_grid(17, 13, seed=seed) if kind is QUAD else perturbed_box(8, seed=seed)
    perm = rng.permutation(len(points))
    inverse = np.empty_like(perm)
    inverse[perm] = np.arange(len(perm))
    points = np.concatenate([points[perm], [[50.0, 50.0, 3.0], [-7.0, 2.0, 0.0]]])
    elements = inverse[elements][rng.permutation(len(elements))]
    constrained = np.zeros(len(points), dtype=bool)
    constrained[elements[len(elements) // 2, 2]] = True
    return points, elements, constrained


@pytest.mark.parametrize("kind", [QUAD, HEXAHEDRON], ids=lambda k: k.name)
def test_a_scrambled_mesh_is_renumbered_into_the_same_mesh(kind, compiled_setup):
    points, elements, constrained = _scrambled(kind)
    order, _ = numbering.local_numbering(elements, kind, len(points))
    assert order.nodes is not None
    new_points, new_elements, new_constrained = order.mesh(points, elements, constrained)
    # in the file's numbering the new table holds the file's rows, each once, corner for corner
    back = order.nodes[new_elements]
    np.testing.assert_array_equal(back[np.lexsort(back.T[::-1])],
                                  elements[np.lexsort(elements.T[::-1])])
    np.testing.assert_array_equal(new_points[new_elements], points[back])
    np.testing.assert_array_equal(new_constrained, constrained[order.nodes])
    np.testing.assert_array_equal(order.restore(new_points), points)
    # the unused nodes come last; coupled nodes lie closer than in the scrambled order
    assert set(order.nodes[-2:]) == {len(points) - 2, len(points) - 1}
    spread = np.abs(new_elements[:, 0] - new_elements[:, 1]).mean()
    assert spread < 0.5 * np.abs(elements[:, 0] - elements[:, 1]).mean()


def test_a_local_file_numbering_is_kept_with_its_corner_table(compiled_setup):
    points, quads = perturbed_grid(17, 13)
    order, corners = numbering.local_numbering(quads, QUAD, len(points))
    assert order.nodes is None and order.local and corners is not None
    assert order.mesh(points, quads, np.zeros(len(points), bool))[0] is points
    assert numbering.local_numbering(quads[:0], QUAD, len(points))[0].nodes is None


@pytest.mark.parametrize("kind", [QUAD, HEXAHEDRON], ids=lambda k: k.name)
def test_the_search_on_32_bit_tables_numbers_as_on_64_bit_ones(kind):
    from meshsmooth_cli import setup_kernels

    points, elements, _ = _scrambled(kind)
    narrow = setup_kernels.breadth_first(elements, len(points))
    wide = setup_kernels.Corners.of(elements, len(points))
    assert wide.owner.dtype == np.int64
    assert setup_kernels.Corners.of(setup_kernels.narrowed(elements, len(points)),
                                    len(points)).owner.dtype == np.int32  # what the search reads
    expected = setup_kernels._breadth_first(wide.elements, wide.ptr, wide.owner)
    for got, want in zip((narrow.nodes, narrow.place, narrow.table), expected, strict=True):
        np.testing.assert_array_equal(got, want)
    assert narrow.table.dtype == np.int64  # the setup's kernels see the file's integer type


def test_a_file_numbering_as_local_as_the_search_is_kept_and_its_setup_makes_the_table(
        compiled_setup, monkeypatch):
    """The file's order fails the quick test but the breadth-first one is no more local: the
    file's numbering stays, with no corner table (the search's was of 32-bit copies), and the
    setup makes its own: the same rows as from a table made beforehand."""
    from meshsmooth_cli import setup_kernels, smoothing

    points, elements, constrained = _scrambled(HEXAHEDRON)
    spreads = iter([1e9, 1e9])  # the file's, then the search's
    monkeypatch.setattr(numbering, "_spread", lambda *args: next(spreads))
    order, corners = numbering.local_numbering(elements, HEXAHEDRON, len(points))
    assert order == numbering.Numbering() and corners is None
    made = smoothing.setup(points, elements, HEXAHEDRON, constrained, "laplace", local=True,
                           sweeps_only=True)
    given = smoothing.setup(points, elements, HEXAHEDRON, constrained, "laplace", local=True,
                            sweeps_only=True,
                            corners=setup_kernels.Corners.of(elements, len(points)))
    for a, b in zip((made.operator.compiled.indptr, made.operator.compiled.indices),
                    (given.operator.compiled.indptr, given.operator.compiled.indices), strict=True):
        np.testing.assert_array_equal(a, b)


def test_no_numbering_where_the_setup_runs_in_numpy(monkeypatch):
    monkeypatch.setattr(preload, "COMPILED_MIN_FREE", 10**18)
    points, elements, _ = _scrambled(QUAD)
    order, corners = numbering.local_numbering(elements, QUAD, len(points))
    assert order == numbering.Numbering(local=False) and corners is None
    assert order.restore(points) is points


@pytest.mark.parametrize("kind", [QUAD, HEXAHEDRON], ids=lambda k: k.name)
@pytest.mark.parametrize("method", ["laplace", "parallelogram"])
def test_smoothing_in_the_local_numbering_gives_the_files_result(kind, method, compiled_setup,
                                                                 monkeypatch):
    """The exact minimiser is unique: renumbered or not, the same points in the file's order;
    fixed, constrained and unused nodes keep their coordinates bit for bit."""
    points, elements, constrained = _scrambled(kind)
    renumbered = smooth_mesh(points, elements, kind, constrained, method, exact=True)
    monkeypatch.setattr(numbering, "LOCAL_ENOUGH", np.inf)  # the file's scrambled order kept
    kept = smooth_mesh(points, elements, kind, constrained, method, exact=True)
    np.testing.assert_allclose(renumbered.points, kept.points, rtol=0, atol=1e-9)
    moved = np.linalg.norm(renumbered.points - points, axis=1) > 0
    assert moved.sum() == renumbered.n_free > 0
    assert not moved[constrained].any() and not moved[-2:].any()
    assert renumbered.length_scale == pytest.approx(kept.length_scale, rel=1e-12)
    for guard in (False, True):  # guarded moves run in the numbering too
        sweeps = smooth_mesh(points, elements, kind, constrained, method, sweeps=3, guard=guard)
        np.testing.assert_array_equal(sweeps.points[~moved], points[~moved])
        assert np.linalg.norm(sweeps.points - points, axis=1).max() > 0
