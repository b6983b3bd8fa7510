"""Regenerate the small files real tools wrote (``pip install gmsh vtk``): ``python make_data.py``.

The tests read these committed files; they never need Gmsh or VTK themselves.
"""

from __future__ import annotations

from pathlib import Path

import gmsh
import numpy as np
import vtk
from vtk.util.numpy_support import numpy_to_vtk

HERE = Path(__file__).resolve().parent


def gmsh_files() -> None:
    gmsh.initialize()
    gmsh.option.setNumber("General.Verbosity", 0)
    gmsh.model.add("plate")
    surface = gmsh.model.occ.addRectangle(0, 0, 0, 2, 1)
    gmsh.model.occ.synchronize()
    for _, curve in gmsh.model.getEntities(1):
        gmsh.model.mesh.setTransfiniteCurve(curve, 5)
    gmsh.model.mesh.setTransfiniteSurface(surface)
    gmsh.model.mesh.setRecombine(2, surface)
    gmsh.model.mesh.generate(2)
    curves = [c for _, c in gmsh.model.getEntities(1)]
    gmsh.model.addPhysicalGroup(1, curves[:1], 11, "bottom")
    gmsh.model.addPhysicalGroup(1, curves[:2], 12, "bottom_and_right")  # curve 1 in two groups
    gmsh.model.addPhysicalGroup(2, [surface], 1, "plate")
    for version, tag in ((2.2, "22"), (4.1, "41")):
        for binary in (0, 1):
            gmsh.option.setNumber("Mesh.MshFileVersion", version)
            gmsh.option.setNumber("Mesh.Binary", binary)
            name = f"gmsh{tag}_{'bin' if binary else 'ascii'}"
            gmsh.write(str(HERE / f"{name}_groups.msh"))
            gmsh.option.setNumber("Mesh.SaveAll", 1)
            gmsh.write(str(HERE / f"{name}_saveall.msh"))
            gmsh.option.setNumber("Mesh.SaveAll", 0)
            if not (binary and version == 2.2):
                gmsh.option.setNumber("Mesh.SaveParametric", 1)
                gmsh.write(str(HERE / f"{name}_parametric.msh"))
                gmsh.option.setNumber("Mesh.SaveParametric", 0)
    gmsh.finalize()


def _grid() -> vtk.vtkUnstructuredGrid:
    """2 x 1 quads, integer point and cell data (int32, as VTK 9 writes it), and a wedge."""
    xyz = np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0], [0, 1, 0], [1, 1, 0], [2, 1, 0],
                    [0, 0, 1], [1, 0, 1], [0, 1, 1]], float)
    grid = vtk.vtkUnstructuredGrid()
    points = vtk.vtkPoints()
    for p in xyz:
        points.InsertNextPoint(*p)
    grid.SetPoints(points)
    grid.InsertNextCell(9, 4, [0, 1, 4, 3])
    grid.InsertNextCell(9, 4, [1, 2, 5, 4])
    grid.InsertNextCell(13, 6, [0, 1, 3, 6, 7, 8])  # positive in VTK (and Gmsh)
    ids = numpy_to_vtk(np.arange(9, dtype=np.int32))
    ids.SetName("node_id")
    grid.GetPointData().AddArray(ids)
    material = numpy_to_vtk(np.array([3, 4, 5], dtype=np.int32))
    material.SetName("material")
    grid.GetCellData().AddArray(material)
    return grid


def vtk_files() -> None:
    grid = _grid()
    legacy = vtk.vtkUnstructuredGridWriter()
    legacy.SetInputData(grid)
    for kind in ("Binary", "ASCII"):
        getattr(legacy, f"SetFileTypeTo{kind}")()
        legacy.SetFileName(str(HERE / f"vtk51_{kind.lower()}.vtk"))
        legacy.Write()
    compressors = {"zlib": vtk.vtkZLibDataCompressor, "lzma": vtk.vtkLZMADataCompressor,
                   "lz4": vtk.vtkLZ4DataCompressor, "none": None}
    for name, compressor in compressors.items():
        for mode in ("Appended", "Binary", "Ascii", "Raw"):
            writer = vtk.vtkXMLUnstructuredGridWriter()
            writer.SetInputData(grid)
            if compressor is None:
                writer.SetCompressorTypeToNone()
            else:
                writer.SetCompressor(compressor())
            if mode == "Raw":
                writer.SetDataModeToAppended()
                writer.EncodeAppendedDataOff()
            else:
                getattr(writer, f"SetDataModeTo{mode}")()
            writer.SetFileName(str(HERE / f"vtu_{name}_{mode.lower()}.vtu"))
            writer.Write()


if __name__ == "__main__":
    gmsh_files()
    vtk_files()
