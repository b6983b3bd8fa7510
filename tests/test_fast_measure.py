"""The fast kernels behind guard and auto: the same values as the report, classes the guard can use."""

from __future__ import annotations

import numpy as np
import pytest

from meshsmooth_cli import guard as guard_module
from meshsmooth_cli import quality
from meshsmooth_cli.cells import HEXAHEDRON, QUAD
from meshsmooth_cli.guard import Guard, element_classes, incidence
from meshsmooth_cli.signed_jacobian import (
    hex_parts,
    quad_plane_scaled_jacobian,
    signed_scaled_jacobian,
)
from meshsmooth_cli.smoothing import free_nodes
from meshsmooth_cli.topology import colour_classes

from .conftest import perturbed_box, perturbed_grid


def _hexes():
    """A perturbed box (about 2,000 hexes: several blocks of the kernel), some folded, one with
    a collapsed edge."""
    points, hexes = perturbed_box(14, amount=0.45, seed=3)
    points[hexes[7, 1]] = points[hexes[7, 0]]
    return points[hexes]


def test_hex_kernel_gives_the_report_values():
    """To rounding: the report measures each hex in units of its box diagonal, as VTK 9.7 does
    (its guards then hold at any size), the guard's kernel in the file's units (faster)."""
    xyz = _hexes()
    values, corners, degenerate = hex_parts(xyz)
    sj = np.where(degenerate, quality.quad_metrics.DBL_MAX, quality.quad_metrics.clamp(values))
    np.testing.assert_allclose(sj, quality.hex_scaled_jacobian(xyz), rtol=1e-12, atol=1e-15)
    assert np.array_equal(corners.T, quality.hex_corner_jacobians(xyz))
    assert (sj < 0).any() and sj[7] == quality.quad_metrics.DBL_MAX  # folded ones, Verdict's guard
    signed = signed_scaled_jacobian(xyz, HEXAHEDRON, None)
    assert signed[7] == 0.0  # the guard does not take a collapsed hex for a perfect one
    assert np.array_equal(np.delete(signed, 7), np.delete(sj, 7))


def test_quad_kernels_match_the_corner_definition():
    points, quads = perturbed_grid(30, 40, amount=0.6, seed=2)
    xyz = points[quads]
    normal = quality.quad_orientation(xyz).normal
    c = QUAD.corners
    lengths = (np.linalg.norm(xyz[:, c[:, 1]] - xyz[:, c[:, 0]], axis=2)
               * np.linalg.norm(xyz[:, c[:, 2]] - xyz[:, c[:, 0]], axis=2))
    expected = (quality.quad_corner_jacobians(xyz, normal) / lengths).min(axis=1)
    assert (expected < 0).any()
    np.testing.assert_allclose(signed_scaled_jacobian(xyz, QUAD, normal), expected, atol=1e-14)
    np.testing.assert_allclose(quad_plane_scaled_jacobian(xyz[..., :2], 1.0), expected, atol=1e-14)
    np.testing.assert_allclose(quad_plane_scaled_jacobian(xyz[..., 1::-1], -1.0), expected, atol=1e-14)


@pytest.mark.parametrize("kind", [QUAD, HEXAHEDRON])
def test_element_classes_share_no_element_and_cover_the_free_nodes(kind):
    points, elements = perturbed_grid(25, 21) if kind is QUAD else perturbed_box(9)
    free = np.flatnonzero(free_nodes(elements, kind, np.zeros(len(points), bool))[0])
    classes = element_classes(elements, len(points), free)
    assert np.array_equal(np.sort(np.concatenate(classes)), free)
    inc = incidence(elements, len(points))
    for nodes in classes:  # every element holds at most one node of a class
        assert inc[nodes].sum(axis=0).max() <= 1
    pattern = (inc @ inc.T).tocsr()
    assert len(classes) <= len(colour_classes(pattern, free))  # never more than independent sets


@pytest.mark.parametrize("halvings", [0, 3])
@pytest.mark.parametrize("all_trials_max", [0, 10**6])
def test_guard_takes_the_longest_allowed_halving(halvings, all_trials_max, monkeypatch):
    """The batched shorter steps give what one-at-a-time halving would: for every node the first
    of 1, 1/2, 1/4, ... that inverts nothing and keeps the local minimum; staged (whole steps
    first) and all trials at once alike."""
    monkeypatch.setattr(guard_module, "ALL_TRIALS_MAX", {"quad": all_trials_max})
    points, quads = perturbed_grid(12, 10, amount=0.3, seed=4)
    normal = quality.quad_orientation(points, quads).normal
    free = np.flatnonzero(free_nodes(quads, QUAD, np.zeros(len(points), bool))[0])
    nodes = element_classes(quads, len(points), free)[0]
    rng = np.random.default_rng(1)
    proposed = points[nodes, :2] + rng.uniform(-0.9, 0.9, (len(nodes), 2))
    guard = Guard(points, quads, QUAD, normal, np.array([0, 1]), halvings=halvings)
    coords = points[:, :2].copy()
    allowed = guard.limit(coords, nodes, proposed)
    reference = Guard(points, quads, QUAD, normal, np.array([0, 1]))
    for i, node in enumerate(nodes):
        owner = np.flatnonzero((quads == node).any(axis=1))
        before = reference.measure[owner]
        expected = points[node, :2]
        for t in 0.5 ** np.arange(halvings + 1):
            trial = points[:, :2].copy()
            trial[node] = points[node, :2] + t * (proposed[i] - points[node, :2])
            after = reference.measure_elements(trial, owner)
            if not ((before > 0) & (after <= 0)).any() and after.min() >= before.min():
                expected = trial[node]
                break
        np.testing.assert_array_equal(allowed[i], expected)
    assert guard.stats.rejected + guard.stats.shortened > 0
    np.testing.assert_allclose(guard.measure, reference.measure_elements(coords, np.arange(len(quads))))


def _perturbed(kind, quads_across: int, hexes_across: int):
    """A perturbed grid of quads or box of hexes (some elements inverted), and its orientation."""
    if kind is QUAD:
        points, elements = perturbed_grid(quads_across, amount=0.6, seed=4)
        return points, elements, quality.quad_orientation(points, elements)
    points, elements = perturbed_box(hexes_across, amount=0.45, seed=3)
    return points, elements, None


@pytest.mark.parametrize("compiled", [False, True])
@pytest.mark.parametrize("kind", [QUAD, HEXAHEDRON])
def test_auto_scores_with_the_report_values(kind, compiled, monkeypatch):
    """What ``auto`` compares is the report's ``inverted`` and ``scaled_jacobian``, on the numpy
    route and on the compiled pass."""
    monkeypatch.setattr(quality, "compiled_pass", lambda n: compiled)
    points, elements, orientation = _perturbed(kind, 30, 9)
    flags, sj = quality.inverted_and_scaled_jacobian(points, elements, kind, orientation)
    report = quality.element_metrics(points, elements, kind, orientation)
    assert flags.any() and np.array_equal(flags, report["inverted"])
    np.testing.assert_allclose(sj, report["scaled_jacobian"], rtol=1e-13, atol=1e-15)


@pytest.mark.parametrize("kind", [QUAD, HEXAHEDRON])
def test_auto_scores_compiled_on_its_compiled_route(kind, monkeypatch):
    """On numba's route ``auto`` scores its candidates by the compiled kernel on meshes of any
    size (below the report's size rule too), with the numpy route's values bit for bit."""
    from meshsmooth_cli import guard, kernels
    from meshsmooth_cli.smoothing import smooth_mesh

    points, elements, orientation = _perturbed(kind, 12, 5)
    assert not quality.compiled_pass(len(elements))
    numpy_values = quality.inverted_and_scaled_jacobian(points, elements, kind, orientation)
    compiled_values = quality.inverted_and_scaled_jacobian(points, elements, kind, orientation,
                                                           compiled=True)
    for a, b in zip(numpy_values, compiled_values, strict=True):
        np.testing.assert_array_equal(a, b)
    calls = []
    score_compiled = kernels.score_compiled
    monkeypatch.setattr(kernels, "score_compiled", lambda *a: calls.append(1) or score_compiled(*a))
    monkeypatch.setattr(guard, "compiled_available", lambda: True)
    smooth_mesh(points, elements, kind, np.zeros(len(points), bool), "auto")
    assert len(calls) >= 4  # the input, the shaped mesh, the candidates, the result
