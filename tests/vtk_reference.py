"""The reference: VTK's ``vtkMeshQuality`` (Verdict) on element arrays, for the comparison tests.

Only imported when VTK is installed (a test extra); every element gets its own nodes, so the cell
order of the grid is the order of ``xyz``.
"""

from __future__ import annotations

import numpy as np
from vtkmodules.util.numpy_support import numpy_to_vtk, numpy_to_vtkIdTypeArray, vtk_to_numpy
from vtkmodules.vtkCommonCore import vtkPoints
from vtkmodules.vtkCommonDataModel import VTK_HEXAHEDRON, VTK_QUAD, vtkCellArray, vtkUnstructuredGrid
from vtkmodules.vtkFiltersVerdict import vtkMeshQuality

# our metric name -> the name of vtkMeshQuality's measure
QUAD_MEASURES = {
    "scaled_jacobian": "ScaledJacobian", "jacobian": "Jacobian", "skew": "Skew", "taper": "Taper",
    "aspect_ratio": "AspectRatio", "condition": "Condition", "min_angle": "MinAngle",
    "max_angle": "MaxAngle", "warpage": "Warpage", "area": "Area",
}
HEX_MEASURES = {
    "scaled_jacobian": "ScaledJacobian", "jacobian": "Jacobian", "skew": "Skew", "taper": "Taper",
    "condition": "Condition", "shape": "Shape", "volume": "Volume",
}


def vtk_quality(xyz: np.ndarray, measure: str) -> np.ndarray:
    """vtkMeshQuality's value of ``measure`` for every element of ``xyz`` (n, 4 or 8, 3)."""
    n, n_nodes, _ = xyz.shape
    grid = vtkUnstructuredGrid()
    points = vtkPoints()
    points.SetData(numpy_to_vtk(np.ascontiguousarray(xyz.reshape(-1, 3), dtype=np.float64), deep=True))
    grid.SetPoints(points)
    connectivity = np.arange(n * n_nodes, dtype=np.int64)
    offsets = np.arange(0, n * n_nodes + 1, n_nodes, dtype=np.int64)
    cells = vtkCellArray()
    cells.SetData(numpy_to_vtkIdTypeArray(offsets, deep=True),
                  numpy_to_vtkIdTypeArray(connectivity, deep=True))
    grid.SetCells(VTK_QUAD if n_nodes == 4 else VTK_HEXAHEDRON, cells)
    quality = vtkMeshQuality()
    quality.SetInputData(grid)
    if n_nodes == 4:
        getattr(quality, f"SetQuadQualityMeasureTo{QUAD_MEASURES[measure]}")()
    else:
        getattr(quality, f"SetHexQualityMeasureTo{HEX_MEASURES[measure]}")()
    quality.Update()
    return vtk_to_numpy(quality.GetOutput().GetCellData().GetArray("Quality")).astype(np.float64)
