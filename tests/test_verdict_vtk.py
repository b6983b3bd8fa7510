"""Every Verdict metric against VTK's vtkMeshQuality (ParaView's numbers) on real meshes.

VTK is in the test extra; without it these tests are skipped (the metrics are still pinned by
the hand-computed elements of test_metrics.py).
"""

from __future__ import annotations

import numpy as np
import pytest

from meshsmooth_cli import hex_metrics, meshfile, quad_metrics

from .conftest import SAMPLES

pytest.importorskip("vtkmodules.vtkFiltersVerdict")
from .vtk_reference import HEX_MEASURES, QUAD_MEASURES, vtk_quality  # noqa: E402

SAMPLE_FILES = ["spike_tfi.msh", "notch_tfi.inp", "plate_hole_quads.msh", "plate_hole_hexes.vtu"]


def _elements(name: str) -> np.ndarray:
    em = meshfile.load(SAMPLES / name)
    return em.points[em.elements]


def _with_degenerate(xyz: np.ndarray, seed: int) -> np.ndarray:
    """The mesh's elements, perturbed copies, copies with two nodes merged (collapsed quads,
    zero-length edges, collapsed hexes) or flattened, and copies shrunk to 1e-8 .. 1e-20."""
    rng = np.random.default_rng(seed)
    scale = np.linalg.norm(xyz[:, 1] - xyz[:, 0], axis=1).mean()
    perturbed = xyz + rng.normal(scale=0.3 * scale, size=xyz.shape) * (xyz.std(axis=(0, 1)) > 0)
    merged = xyz[rng.choice(len(xyz), 200)].copy()
    n = xyz.shape[1]
    for element in merged:
        i, j = rng.choice(n, 2, replace=False)
        element[j] = element[i]
    collapsed = xyz[:50].copy()
    if n == 4:
        collapsed[:, 3] = collapsed[:, 2]  # Verdict's collapsed quad: the triangle metrics
    else:
        collapsed[:, 4:] = collapsed[:, :4]  # a flat hex
    tiny = [xyz[:20] * s for s in (1e-8, 3e-8, 1e-15, 1e-20)]  # Verdict's absolute thresholds
    return np.concatenate([xyz, perturbed, merged, collapsed, *tiny])


@pytest.mark.parametrize("name", SAMPLE_FILES)
def test_every_metric_equals_vtk_mesh_quality(name):
    xyz = _with_degenerate(_elements(name), seed=len(name))
    ours, measures = ((quad_metrics.METRICS, QUAD_MEASURES) if xyz.shape[1] == 4
                      else (hex_metrics.METRICS, HEX_MEASURES))
    assert set(ours) == set(measures)
    for metric in measures:
        mine, reference = ours[metric](xyz), vtk_quality(xyz, metric)
        np.testing.assert_allclose(mine, reference, rtol=1e-6, atol=1e-12, err_msg=metric)
