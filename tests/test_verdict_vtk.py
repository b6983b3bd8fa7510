"""Every Verdict metric against VTK's vtkMeshQuality (ParaView's numbers) on real meshes.

VTK is in the test extra; without it these tests are skipped (the metrics are still pinned by
the hand-computed elements of test_metrics.py).
"""

from __future__ import annotations

import numpy as np
import pytest

from meshsmooth_cli import hex_metrics, quad_metrics

from .conftest import sample_elements, with_degenerate

pytest.importorskip("vtkmodules.vtkFiltersVerdict")
from .vtk_reference import HEX_MEASURES, QUAD_MEASURES, vtk_quality  # noqa: E402

SAMPLE_FILES = ["spike_tfi.msh", "notch_tfi.inp", "plate_hole_quads.msh", "plate_hole_hexes.vtu"]


@pytest.mark.parametrize("name", SAMPLE_FILES)
def test_every_metric_equals_vtk_mesh_quality(name):
    xyz = with_degenerate(sample_elements(name), seed=len(name))
    ours, measures = ((quad_metrics.METRICS, QUAD_MEASURES) if xyz.shape[1] == 4
                      else (hex_metrics.METRICS, HEX_MEASURES))
    assert set(ours) == set(measures)
    for metric in measures:
        mine, reference = ours[metric](xyz), vtk_quality(xyz, metric)
        np.testing.assert_allclose(mine, reference, rtol=1e-6, atol=1e-12, err_msg=metric)


@pytest.mark.parametrize("scale", [1e-3, 1.0, 1e3])
def test_corners_closed_by_rounding_equal_vtk(scale):
    """A quad whose node 2 is the computed midpoint of nodes 1 and 3 (a hanging node) has a corner
    normal of about 1e-17: meshsmooth gave warpage -1 and a finite condition where VTK takes the
    corner as zero (relative to the quad's size): 2.2e-15 and 1e30."""
    rng = np.random.default_rng(5)
    xyz = rng.uniform(0, 1, (40, 4, 3)) * [1, 1, 0]
    xyz[:, 2] = 0.5 * (xyz[:, 1] + xyz[:, 3])
    sliver = xyz[:10].copy()
    sliver[:, 2] = xyz[:10, 2] + rng.uniform(-1, 1, (10, 3)) * [1e-16, 1e-16, 0]
    xyz = np.concatenate([xyz, sliver]) * scale
    for metric in ("warpage", "condition"):
        reference = vtk_quality(xyz, metric)
        np.testing.assert_allclose(quad_metrics.METRICS[metric](xyz), reference, rtol=1e-6,
                                   atol=1e-12, err_msg=metric)
        compiled = quad_metrics.all_metrics(xyz)[metric]
        np.testing.assert_allclose(compiled, reference, rtol=1e-6, atol=1e-12, err_msg=metric)


@pytest.mark.parametrize("name", ["plate_hole_quads.msh", "plate_hole_hexes.vtu"])
def test_metrics_far_from_the_origin_equal_vtk(name):
    """Verdict's axes summed absolute coordinates: 1 cm elements at UTM coordinates (5e6 m) had a
    skew 4e-5 (relative) off VTK's, whose values do not depend on where the mesh lies."""
    from meshsmooth_cli import quality
    from meshsmooth_cli.cells import HEXAHEDRON, QUAD

    xyz = sample_elements(name)
    xyz = (xyz - xyz.min(axis=(0, 1))) * 0.01 / np.ptp(xyz[..., 0]) + [5.0e5, 5.4e6, 0.0]
    kind, measures = (QUAD, QUAD_MEASURES) if xyz.shape[1] == 4 else (HEXAHEDRON, HEX_MEASURES)
    points, elements = xyz.reshape(-1, 3), np.arange(xyz.shape[0] * xyz.shape[1]).reshape(xyz.shape[:2])
    orientation = quality.quad_orientation(points, elements) if kind is QUAD else None
    ours = quality.element_metrics(points, elements, kind, orientation)
    for metric in measures:
        np.testing.assert_allclose(ours[metric], vtk_quality(xyz, metric), rtol=1e-6, atol=1e-12,
                                   err_msg=metric)


def test_collinear_quads_off_the_xy_plane_equal_vtk():
    """A segment traversed twice (nodes a b a b) off the z = 0 plane rounds every corner cosine
    past 1: meshsmooth gave min_angle 1e30 and max_angle -1e30, VTK 360 radians (in degrees) and
    0, as Verdict starts its scan there."""
    rotation = np.linalg.qr(np.random.default_rng(2).normal(size=(3, 3)))[0]
    segments = [([1, 0, 1], [0, 2, 0]), ([2, 1, 1], [1, 0, 2])]
    xyz = np.array([[a, b, a, b] for a, b in segments]
                   + [[[0, 0, 0], [1, 0, 0], [0, 0, 0], [2, 0, 0]] @ rotation.T], dtype=float)
    for metric in ("min_angle", "max_angle"):
        reference = vtk_quality(xyz, metric)
        np.testing.assert_allclose(quad_metrics.METRICS[metric](xyz), reference, rtol=1e-6, err_msg=metric)
        np.testing.assert_allclose(quad_metrics.all_metrics(xyz)[metric], reference, rtol=1e-6,
                                   err_msg=metric)


def _box(a: float, t: float, turn: float = 0.0) -> np.ndarray:
    """An a x a x t hex, turned about z."""
    c, s = np.cos(turn), np.sin(turn)
    base = np.array([[0, 0], [a, 0], [a, a], [0, a]]) @ np.array([[c, s], [-s, c]])
    return np.array([[*xy, z] for z in (0.0, t) for xy in base])


def test_guards_of_thin_and_flat_elements_equal_vtk():
    """VTK 9.7's Verdict measures a hex (and a quad's scaled Jacobian) in units of its box
    diagonal before its guards; plain Verdict's absolute ones gave a 1 x 1 x 5e-8 hex scaled
    Jacobian 1 (VTK 1e30), a hex with a flat corner turned by rounding condition 1e16 (VTK 1e30)
    and a quad with an edge of 2.5e-15 scaled Jacobian 0.707 (VTK 0)."""
    from meshsmooth_cli import quality
    from meshsmooth_cli.cells import HEXAHEDRON

    hexes = [_box(1, 5e-8), _box(1000, 5e-5), _box(1, 5e-15), _box(1000, 1e-12), _box(1e-3, 1e-17),
             _box(1, 5e-8, 0.7), _box(1, 1e-6), _box(1, 1.0, 0.3)]
    flat = _box(1, 1.0)
    flat[4] = flat[0] + [0.0, 1.0, 0.0]  # corner 0's three edges in one plane
    rotation = np.linalg.qr(np.random.default_rng(4).normal(size=(3, 3)))[0]
    xyz = np.array(hexes + [flat, flat @ rotation.T])
    points, elements = xyz.reshape(-1, 3), np.arange(8 * len(xyz)).reshape(-1, 8)
    ours = quality.element_metrics(points, elements, HEXAHEDRON, None)
    for metric in HEX_MEASURES:
        # the skew and taper of the thin turned hex are rounding (an axis 1e-7 long): 1e-16 / 3e-11
        atol = 1e-8 if metric in ("skew", "taper") else 1e-12
        np.testing.assert_allclose(hex_metrics.METRICS[metric](xyz), vtk_quality(xyz, metric),
                                   rtol=1e-6, atol=atol, err_msg=metric)
        np.testing.assert_allclose(ours[metric], vtk_quality(xyz, metric), rtol=1e-6, atol=atol,
                                   err_msg=metric)
    quads = np.array([[[0, 0, 0], [e, 0, 0], [1, 1, 0], [0, 1, 0]] for e in (2.5e-15, 3e-15, 3.2e-15, 1e-3)])
    np.testing.assert_allclose(quad_metrics.METRICS["scaled_jacobian"](quads),
                               vtk_quality(quads, "scaled_jacobian"), rtol=1e-6, atol=1e-12)
    np.testing.assert_allclose(quad_metrics.all_metrics(quads)["scaled_jacobian"],
                               vtk_quality(quads, "scaled_jacobian"), rtol=1e-6, atol=1e-12)
