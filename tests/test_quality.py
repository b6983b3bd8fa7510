"""Quality metrics on hand-computable elements."""

from __future__ import annotations

import numpy as np
import pytest

from meshsmooth_cli import grids, quality
from meshsmooth_cli.cells import HEXAHEDRON, QUAD

SQUARE = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], float)
CUBE = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0],
                 [0, 0, 1], [1, 0, 1], [1, 1, 1], [0, 1, 1]], float)


def _quad_metrics(*quads):
    xyz = np.array(quads, float)
    elements = np.arange(xyz.shape[0] * 4).reshape(-1, 4)
    points = xyz.reshape(-1, 3)
    return quality.element_metrics(points, elements, QUAD, quality.quad_orientation(xyz))


def test_unit_square_and_rectangle():
    rect = SQUARE * [1, 7, 0]
    m = _quad_metrics(SQUARE, rect + [3, 0, 0])
    np.testing.assert_allclose(m["scaled_jacobian"], [1, 1])
    np.testing.assert_allclose(m["Q"], [0, 0], atol=1e-15)
    np.testing.assert_allclose(m["q"], [0, 0], atol=1e-15)
    assert not m["inverted"].any()


def test_trapezoid_parallelogram_measures():
    trapezoid = np.array([[0, 0, 0], [4, 0, 0], [3, 1, 0], [1, 1, 0]], float)
    m = _quad_metrics(trapezoid, SQUARE + [10, 0, 0])
    # v1 - v2 + v3 - v4 = (0,0) - (4,0) + (3,1) - (1,1) = (-2, 0); Q = 1, q = 2 / (half perimeter)
    half_perimeter = (4 + 2 + 2 * np.sqrt(2)) / 2
    np.testing.assert_allclose(m["Q"][0], 1.0)
    np.testing.assert_allclose(m["q"][0], 2 / half_perimeter)


def test_sheared_parallelogram_scaled_jacobian_is_sine_of_angle():
    sheared = np.array([[0, 0, 0], [1, 0, 0], [2, 1, 0], [1, 1, 0]], float)
    m = _quad_metrics(sheared, SQUARE + [5, 0, 0])
    np.testing.assert_allclose(m["scaled_jacobian"][0], np.sin(np.pi / 4))
    np.testing.assert_allclose(m["Q"][0], 0.0, atol=1e-15)


def test_inverted_chevron_is_counted():
    chevron = np.array([[0, 0, 0], [1, 1.5, 0], [2, 0, 0], [1, 3, 0]], float)  # reflex at node 1
    m = _quad_metrics(SQUARE, SQUARE + [2, 0, 0], chevron + [5, 0, 0])
    assert m["inverted"].tolist() == [False, False, True]
    assert m["scaled_jacobian"][2] < 0


def test_orientation_clockwise_mesh_is_not_inverted():
    clockwise = SQUARE[::-1]
    xyz = np.array([clockwise, clockwise + [1, 0, 0], SQUARE + [2, 0, 0]])
    orientation = quality.quad_orientation(xyz)
    assert orientation.sense == "mixed"
    all_cw = quality.quad_orientation(xyz[:2])
    assert all_cw.sense == "clockwise"
    m = _quad_metrics(clockwise, clockwise + [1, 0, 0])
    assert not m["inverted"].any()
    # in a mesh that is mostly clockwise, the one counter-clockwise quad is the inverted one
    m = _quad_metrics(clockwise, clockwise + [1, 0, 0], SQUARE + [2, 0, 0])
    assert m["inverted"].tolist() == [False, False, True]


def test_unit_cube_and_inverted_hex():
    xyz = np.array([CUBE, CUBE * [1, 1, -1]])  # mirrored: inside out
    jac = quality.hex_corner_jacobians(xyz)
    np.testing.assert_allclose(jac[0], np.ones(8))
    np.testing.assert_allclose(jac[1], -np.ones(8))
    assert quality.inverted(jac).tolist() == [False, True]
    np.testing.assert_allclose(quality.hex_scaled_jacobian(xyz), [1, -1])
    np.testing.assert_allclose(quality.parallelogram_measure(xyz, HEXAHEDRON), [0, 0], atol=1e-15)


def test_collapsed_elements_get_guarded_values():
    collapsed = np.array([[0, 0, 0], [1, 0, 0], [1, 0, 0], [0, 1, 0]], float)
    point = np.zeros((4, 3))
    assert quality.quad_scaled_jacobian(np.array([collapsed, point])).tolist() == [0.0, 0.0]
    assert quality.parallelogram_ratio(np.array([point]), QUAD).tolist() == [1.0]
    assert np.all(np.isfinite(quality.hex_scaled_jacobian(np.zeros((1, 8, 3)))))


@pytest.mark.parametrize("seed", range(3))
def test_q_lies_in_unit_interval(seed):
    xyz = np.random.default_rng(seed).normal(size=(500, 4, 3))
    q = quality.parallelogram_ratio(xyz, QUAD)
    assert q.min() >= 0 and q.max() <= 1


@pytest.mark.parametrize("tilt", [False, True])
def test_orientation_from_points_and_elements_is_that_of_the_corner_array(tilt):
    """``quad_orientation(points, elements)`` (gathered in chunks) and ``quad_orientation(xyz)``
    agree: normal and sense, for counter-clockwise, clockwise, mixed and curved meshes."""
    points, quads = grids.rectangle(30, 20, (3.0, 2.0))
    if tilt:
        points = points @ np.linalg.qr(np.random.default_rng(4).normal(size=(3, 3)))[0].T
    curved = points.copy()
    curved[:, 2] += 0.1 * np.sin(points[:, 0])
    mixed = quads.copy()
    mixed[::7] = mixed[::7, ::-1]
    cases = [(points, quads), (points, quads[:, ::-1]), (points, mixed), (curved, quads)]
    senses = []
    for p, q in cases:
        a, b = quality.quad_orientation(p, q), quality.quad_orientation(p[q])
        assert a.sense == b.sense and (a.normal is None) == (b.normal is None)
        if a.normal is not None:
            np.testing.assert_allclose(a.normal, b.normal, rtol=0, atol=1e-12)
        senses.append(a.sense)
    assert senses[2:] == ["mixed", "3d"] and senses[0] != senses[1]
