"""The geometry behind the pictures: plane coordinates, the outline, stray nodes, hex cuts."""

from __future__ import annotations

import numpy as np
import pytest

from meshsmooth_cli import domain, grids


def test_plane_basis_keeps_the_users_coordinates():
    np.testing.assert_array_equal(domain.plane_basis(np.array([0.0, 0.0, -1.0])), np.eye(3)[:2])
    np.testing.assert_array_equal(domain.plane_basis(np.array([1.0, 0.0, 0.0])), np.eye(3)[[1, 2]])
    tilted = np.array([1.0, 2.0, 2.0]) / 3.0
    basis = domain.plane_basis(tilted)
    np.testing.assert_allclose(basis @ basis.T, np.eye(2), atol=1e-15)
    np.testing.assert_allclose(basis @ tilted, 0.0, atol=1e-15)


def test_outline_and_nodes_outside_a_domain_with_a_hole():
    # a 5 x 5 node grid of 4 x 4 unit quads without its two centre quads: an outer loop and a hole
    points, quads = grids.rectangle(5, 5, (4.0, 4.0))
    centre = points[quads].mean(axis=1)
    keep = ~((np.abs(centre[:, 0] - 2.0) < 1.0) & (np.abs(centre[:, 1] - 2.5) < 1.0))
    quads = quads[keep]
    edges = domain.outline(quads)
    assert len(edges) == 16 + 6  # outer square, hole of two unit squares
    xy = points[:, :2].copy()
    candidates = np.zeros(len(xy), dtype=bool)
    candidates[[6, 8]] = True
    xy[6] = [1.5, 1.5]  # still inside
    xy[8] = [2.2, 2.6]  # moved into the hole
    outside = domain.outside_nodes(xy, edges, candidates)
    assert outside.tolist() == [i == 8 for i in range(len(xy))]
    xy[6] = [-0.1, 1.0]  # left the outer boundary
    assert np.flatnonzero(domain.outside_nodes(xy, edges, candidates)).tolist() == [6, 8]


def _area(polygons: np.ndarray) -> np.ndarray:
    x, y = polygons[..., 0], polygons[..., 1]
    return 0.5 * np.abs((x * np.roll(y, -1, axis=1) - np.roll(x, -1, axis=1) * y).sum(axis=1))


@pytest.mark.parametrize("axis", [0, 1, 2])
def test_a_mid_plane_cut_of_a_box_is_its_cross_section(axis):
    size = np.array([3.0, 2.0, 4.0])
    points, hexes = grids.box(4, 3, 5, tuple(size))
    cut = domain.cut_hexes(points, hexes, axis, 0.37 * size[axis])
    others = [a for a in range(3) if a != axis]
    layers = {0: 3, 1: 2, 2: 4}[axis]
    assert len(cut.elements) == len(hexes) // layers  # one layer of elements is crossed
    np.testing.assert_allclose(_area(cut.polygons).sum(), size[others].prod())
    np.testing.assert_allclose(_area(cut.polygons), size[others].prod() / len(cut.elements))


def test_mid_plane_crosses_the_thinnest_direction_through_element_middles():
    points, hexes = grids.box(6, 5, 3, (5.0, 4.0, 1.0))
    axis, value = domain.mid_plane(points, hexes)
    assert axis == 2 and value in (0.25, 0.75)


def _brute_force_outside(xy, edges, candidates):
    a, b = xy[edges[:, 0]], xy[edges[:, 1]]
    out = np.zeros(len(xy), dtype=bool)
    for i in np.flatnonzero(candidates):
        p = xy[i]
        straddles = (a[:, 1] > p[1]) != (b[:, 1] > p[1])
        with np.errstate(divide="ignore", invalid="ignore"):
            x = a[:, 0] + (p[1] - a[:, 1]) * (b[:, 0] - a[:, 0]) / (b[:, 1] - a[:, 1])
        out[i] = np.count_nonzero(straddles & (p[0] < x)) % 2 == 0
    return out


@pytest.mark.parametrize("seed", range(5))
def test_outside_nodes_agrees_with_testing_every_edge(seed):
    rng = np.random.default_rng(seed)
    angles = np.sort(rng.uniform(0, 2 * np.pi, 40))
    radii = rng.uniform(0.3, 1.0, 40)
    loop = np.stack([radii * np.cos(angles), radii * np.sin(angles)], axis=1)  # a star polygon
    xy = np.concatenate([loop, rng.uniform(-1.1, 1.1, (500, 2))])
    xy[45] = xy[3] * [0.5, 1.0]  # a node at exactly a vertex's height
    edges = np.stack([np.arange(40), (np.arange(40) + 1) % 40], axis=1)
    candidates = np.arange(len(xy)) >= 40
    found = domain.outside_nodes(xy, edges, candidates)
    np.testing.assert_array_equal(found, _brute_force_outside(xy, edges, candidates))
    assert 0 < found.sum() < 500
