"""Regenerate the shipped sample meshes: ``python sample_meshes/make_samples.py``.

The TFI grids need only meshsmooth itself; the unstructured meshes need the gmsh Python package
(``pip install gmsh``). Perturbations use a fixed seed, so the files come out the same every time.
"""

from __future__ import annotations

from pathlib import Path

import meshio
import numpy as np

from meshsmooth_cli import grids
from meshsmooth_cli.cells import HEXAHEDRON, QUAD
from meshsmooth_cli.smoothing import free_nodes

HERE = Path(__file__).resolve().parent


def perturb(points, elements, kind, fraction: float, seed: int) -> np.ndarray:
    """Move the free nodes randomly by up to ``fraction`` of the mean edge length."""
    rng = np.random.default_rng(seed)
    free, _ = free_nodes(elements, kind, np.zeros(len(points), dtype=bool))
    edges = points[elements[:, kind.edges[:, 1]]] - points[elements[:, kind.edges[:, 0]]]
    h = np.linalg.norm(edges, axis=-1).mean()
    out = points.copy()
    step = rng.uniform(-1.0, 1.0, (int(free.sum()), 3)) * fraction * h
    if kind is QUAD:
        step[:, 2] = 0.0
    out[free] += step
    return out


def tfi_samples() -> None:
    """The paper's experiment: TFI grids of non-convex domains where Laplacian folds."""
    points, quads = grids.spike_domain()
    mesh = meshio.Mesh(points, [("quad", quads)])
    meshio.write(HERE / "spike_tfi.msh", mesh, file_format="gmsh22", binary=False)
    meshio.write(HERE / "spike_tfi.vtk", mesh, binary=False)
    notch = grids.tfi(grids.spike_bottom(0.5, 0.5, centre=0.5, length=2.0),
                      grids.line((2, 0), (2, 1)), grids.line((0, 1), (2, 1)),
                      grids.line((0, 0), (0, 1)), 31, 16)
    meshio.write(HERE / "notch_tfi.inp", meshio.Mesh(notch, [("quad", grids.quad_connectivity(31, 16))]))


def gmsh_samples() -> None:
    """Unstructured quads (plate with a hole) and hexes (extruded plate), perturbed."""
    import gmsh

    gmsh.initialize(["-noenv"])
    gmsh.option.setNumber("General.Terminal", 0)
    gmsh.model.add("plate")
    occ = gmsh.model.occ
    plate = occ.addRectangle(0, 0, 0, 2, 1)
    hole = occ.addDisk(0.7, 0.5, 0, 0.25, 0.25)
    occ.cut([(2, plate)], [(2, hole)])
    occ.synchronize()
    gmsh.option.setNumber("Mesh.MeshSizeMax", 0.08)
    gmsh.option.setNumber("Mesh.RecombineAll", 1)
    gmsh.option.setNumber("Mesh.Algorithm", 8)
    gmsh.option.setNumber("Mesh.RecombinationAlgorithm", 2)
    gmsh.model.mesh.generate(2)
    gmsh.model.addPhysicalGroup(2, [s for _, s in gmsh.model.getEntities(2)], name="plate")
    gmsh.model.addPhysicalGroup(1, [c for _, c in gmsh.model.getEntities(1)], name="walls")
    _write_perturbed(gmsh, "plate_hole_quads.msh", QUAD, 0.3, seed=1)

    gmsh.model.remove()
    gmsh.model.add("plate3d")
    plate = occ.addRectangle(0, 0, 0, 2, 1)
    hole = occ.addDisk(0.7, 0.5, 0, 0.25, 0.25)
    occ.cut([(2, plate)], [(2, hole)])
    occ.synchronize()
    gmsh.option.setNumber("Mesh.MeshSizeMax", 0.12)
    occ.extrude([(2, 1)], 0, 0, 0.5, numElements=[5], recombine=True)
    occ.synchronize()
    gmsh.model.mesh.generate(3)
    gmsh.model.addPhysicalGroup(3, [v for _, v in gmsh.model.getEntities(3)], name="solid")
    gmsh.model.addPhysicalGroup(2, [s for _, s in gmsh.model.getEntities(2)], name="skin")
    _write_perturbed(gmsh, "plate_hole_hexes.msh", HEXAHEDRON, 0.25, seed=2)
    gmsh.finalize()


def _write_perturbed(gmsh, name: str, kind, fraction: float, seed: int) -> None:
    tmp = HERE / f".{name}"
    gmsh.option.setNumber("Mesh.MshFileVersion", 4.1)
    gmsh.write(str(tmp))
    mesh = meshio.read(tmp)
    tmp.unlink()
    elements = np.concatenate([b.data for b in mesh.cells if b.type == kind.name])
    mesh.points = perturb(mesh.points, elements, kind, fraction, seed)
    meshio.write(HERE / name, mesh, file_format="gmsh", binary=False)
    if kind is HEXAHEDRON:
        hexes = meshio.Mesh(mesh.points, [("hexahedron", elements)])
        meshio.write(HERE / name.replace(".msh", ".vtu"), hexes, binary=True, compression=None)


if __name__ == "__main__":
    tfi_samples()
    gmsh_samples()
