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
