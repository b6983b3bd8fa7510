"""The move guard: guarded smoothing never inverts an element and never moves the boundary."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from meshsmooth_cli import grids, meshfile, quality
from meshsmooth_cli.cells import HEXAHEDRON, QUAD
from meshsmooth_cli.guard import signed_scaled_jacobian
from meshsmooth_cli.smoothing import free_nodes, smooth_mesh

from .conftest import SAMPLES, perturbed_box, perturbed_grid


def _inverted(points, elements, kind):
    orientation = quality.quad_orientation(points, elements) if kind is QUAD else None
    return int(quality.element_metrics(points, elements, kind, orientation)["inverted"].sum())


def _signed_min(points, elements, kind):
    normal = quality.quad_orientation(points, elements).normal if kind is QUAD else None
    return float(signed_scaled_jacobian(points[elements], kind, normal).min())


def test_signed_scaled_jacobian_sees_a_flipped_quad_that_verdict_does_not():
    square = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], float)
    flipped = square[::-1] + [3, 0, 0]  # clockwise in a counter-clockwise mesh
    xyz = np.array([square, square + [1.5, 0, 0], flipped])
    normal = quality.quad_orientation(xyz).normal
    np.testing.assert_allclose(signed_scaled_jacobian(xyz, QUAD, normal), [1, 1, -1])
    np.testing.assert_allclose(quality.quad_scaled_jacobian(xyz), [1, 1, 1])


@pytest.mark.parametrize("exact", [False, True])
def test_guarded_laplace_does_not_fold_the_paper_spike_grid(exact):
    points, quads = grids.spike_domain()
    constrained = np.zeros(len(points), bool)
    kw = {"exact": exact, "sweeps": 0 if exact else 10}
    plain = smooth_mesh(points, quads, QUAD, constrained, "laplace", **kw)
    assert _inverted(plain.points, quads, QUAD) >= 5  # the unguarded method folds it
    guarded = smooth_mesh(points, quads, QUAD, constrained, "laplace", guard=True, **kw)
    assert _inverted(guarded.points, quads, QUAD) == 0
    assert _signed_min(guarded.points, quads, QUAD) >= _signed_min(points, quads, QUAD)
    assert guarded.details["guard"]["rejected"] + guarded.details["guard"]["shortened"] > 0
    assert not np.array_equal(guarded.points, points)  # it still smooths


def test_guarded_exact_parallelogram_on_an_unstructured_mesh_adds_no_inversion(sweep_kernel):
    em = meshfile.load(SAMPLES / "plate_hole_quads.msh")
    before = _inverted(em.points, em.elements, em.kind)
    plain = smooth_mesh(em.points, em.elements, em.kind, em.constrained, "parallelogram", exact=True)
    assert _inverted(plain.points, em.elements, em.kind) > before  # the exact minimiser folds quads
    for keep_min in (True, False):
        guarded = smooth_mesh(em.points, em.elements, em.kind, em.constrained, "parallelogram",
                              exact=True, guard=True, keep_min=keep_min)
        assert _inverted(guarded.points, em.elements, em.kind) <= before
        assert guarded.sweeps > 1  # guarded passes toward the target
        # max_move is a move, not the distance left to the target (it was: twice any node's move)
        moved = np.linalg.norm(guarded.points - em.points, axis=1).max()
        gap = np.linalg.norm(guarded.points - plain.points, axis=1).max()
        assert guarded.max_move <= moved and gap == pytest.approx(guarded.details["target_gap"])


@pytest.mark.parametrize("method", ["laplace", "parallelogram"])
def test_strict_guard_never_lowers_the_minimum(method):
    points, hexes = perturbed_box(5, amount=0.35, seed=3)
    constrained = np.zeros(len(points), bool)
    result = smooth_mesh(points, hexes, HEXAHEDRON, constrained, method, sweeps=5, guard=True)
    assert _signed_min(result.points, hexes, HEXAHEDRON) >= _signed_min(points, hexes, HEXAHEDRON)
    assert result.details["guard"]["proposed"] > 0


def _random_case(kind_name: str, amount: float, seed: int):
    if kind_name == "quad":
        points, elements = perturbed_grid(6, 5, amount=amount, seed=seed)
        return points, elements, QUAD
    points, elements = perturbed_box(4, amount=amount, seed=seed)
    return points, elements, HEXAHEDRON


@settings(max_examples=25, deadline=None)
@given(kind_name=st.sampled_from(["quad", "hex"]), amount=st.floats(0.05, 0.6),
       seed=st.integers(0, 2**16), method=st.sampled_from(["laplace", "parallelogram", "untangle"]),
       exact=st.booleans(), keep_min=st.booleans(), sweeps=st.integers(1, 6))
def test_guarded_smoothing_never_adds_inversions_nor_moves_the_boundary(
        kind_name, amount, seed, method, exact, keep_min, sweeps):
    points, elements, kind = _random_case(kind_name, amount, seed)
    constrained = np.zeros(len(points), bool)
    free, _ = free_nodes(elements, kind, constrained)
    result = smooth_mesh(points, elements, kind, constrained, method, sweeps=sweeps,
                         exact=exact and method != "untangle", guard=True, keep_min=keep_min)
    assert _inverted(result.points, elements, kind) <= _inverted(points, elements, kind)
    assert np.array_equal(result.points[~free], points[~free])
    if kind is QUAD:
        assert np.array_equal(result.points[:, 2], points[:, 2])
    if keep_min:
        assert _signed_min(result.points, elements, kind) >= _signed_min(points, elements, kind)
