"""Regenerate the small files real tools wrote (``pip install gmsh vtk``): ``python make_data.py``.

The tests read these committed files; only tests/test_gmsh_rewrite.py (and the Gmsh comparisons)
need Gmsh, to read results back.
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


def _renumber(rng: np.random.Generator) -> None:
    """Sparse node and element tags in shuffled order (Gmsh keeps them when writing)."""
    nodes = gmsh.model.mesh.getNodes()[0]
    gmsh.model.mesh.renumberNodes(list(nodes), list(1000 + 7 * rng.permutation(len(nodes))))
    elements = np.concatenate(gmsh.model.mesh.getElements()[1])
    gmsh.model.mesh.renumberElements(list(elements), list(500 + 3 * rng.permutation(len(elements))))


def _perturb(rng: np.random.Generator, dim: int, tag: int, amount: float) -> None:
    inner, xyz, _ = gmsh.model.mesh.getNodes(dim, tag, includeBoundary=False)
    for node, p in zip(inner, xyz.reshape(-1, 3), strict=True):
        step = rng.uniform(-amount, amount, 3) * (np.arange(3) < dim)
        gmsh.model.mesh.setNode(int(node), list(p + step), [])


def _write_with_node_data(path: Path) -> None:
    """The mesh, then a $NodeData view of x (Gmsh appends it to the file)."""
    gmsh.write(str(path))
    nodes, xyz, _ = gmsh.model.mesh.getNodes()
    view = gmsh.view.add("x")
    gmsh.view.addModelData(view, 0, gmsh.model.getCurrent(), "NodeData", list(nodes),
                           [[x] for x in xyz[::3]])
    gmsh.option.setNumber("PostProcessing.SaveMesh", 0)
    gmsh.view.write(view, str(path), append=True)
    gmsh.view.remove(view)


_NODES_OF_TYPE = {1: 2, 2: 3, 3: 4, 4: 4, 5: 8, 15: 1}  # msh 2 element types used here


def _retag_22(path: Path, rng: np.random.Generator) -> None:
    """Gmsh's msh 2 writer numbers nodes and elements 1..n: give them sparse shuffled tags in
    $Nodes/$ParametricNodes, $Elements, $Periodic and $NodeData, as other tools may write."""
    data = path.read_bytes()
    binary = data.split(b"\n")[1].split()[1] == b"1"
    n_nodes = int(data.split(b"odes\n", 1)[1].split(b"\n", 1)[0])
    node_map = np.r_[0, 1000 + 7 * rng.permutation(n_nodes)]
    n_elements = int(data.split(b"$Elements\n", 1)[1].split(b"\n", 1)[0])
    element_map = np.r_[0, 500 + 3 * rng.permutation(n_elements)]
    out, rest = [], data
    while rest:
        head, _, rest = rest.partition(b"\n")
        name = head.strip()[1:].decode()
        end = rest.index(f"$End{name}\n".encode())
        body, rest = rest[:end], rest[end:]
        if name in ("Nodes", "ParametricNodes", "Elements", "NodeData"):
            body = _retag_section(name, body, binary, node_map, element_map)
        elif name == "Periodic":
            lines = body.split(b"\n")
            body = b"\n".join(b" ".join(str(node_map[int(v)]).encode() for v in line.split())
                               if len(line.split()) == 2 else line for line in lines)
        tail, _, rest = rest.partition(b"\n")
        out.append(head + b"\n" + body + tail + b"\n")
    path.write_bytes(b"".join(out))


def _retag_section(name, body, binary, node_map, element_map) -> bytes:
    if not binary:
        lines = body.split(b"\n")
        start = 9 if name == "NodeData" else 1  # NodeData: its tags, then "node value" rows
        for i, line in enumerate(lines[start:], start):
            v = line.split()
            if name == "Elements" and v:
                first = 3 + int(v[2])
                v = [str(element_map[int(v[0])]).encode(), *v[1:first],
                     *(str(node_map[int(t)]).encode() for t in v[first:])]
            elif v:
                v[0] = str(node_map[int(v[0])]).encode()
            lines[i] = b" ".join(v)
        return b"\n".join(lines)
    head_lines = 9 if name == "NodeData" else 1
    parts = body.split(b"\n", head_lines)
    ints = np.frombuffer(parts[-1], dtype=np.uint8).copy()
    if name == "Elements":
        words, k = ints[: len(ints) // 4 * 4].view(np.int32), 0
        while k + 3 <= len(words):
            kind, count, n_tags = (int(w) for w in words[k:k + 3])
            width = 1 + n_tags + _NODES_OF_TYPE[kind]
            rows = words[k + 3:k + 3 + count * width].reshape(count, width)
            rows[:, 0] = element_map[rows[:, 0]]
            rows[:, 1 + n_tags:] = node_map[rows[:, 1 + n_tags:]]
            k += 3 + count * width
    else:  # records of an int tag and doubles
        width = 28 if name in ("Nodes", "ParametricNodes") else 12
        count = len(ints) // width
        records = ints[: count * width].reshape(count, width)
        tags = records[:, :4].copy().view(np.int32).ravel()
        records[:, :4] = node_map[tags].astype(np.int32).view(np.uint8).reshape(count, 4)
    return b"\n".join(parts[:-1] + [ints.tobytes()])


def gmsh_renumbered_files() -> None:
    """Perturbed meshes with sparse shuffled node and element tags, periodic curves, a triangle
    region next to the quads, a $NodeData section; and a hex box."""
    gmsh.initialize()
    gmsh.option.setNumber("General.Verbosity", 0)
    rng = np.random.default_rng(5)
    gmsh.model.add("mixed")
    quads = gmsh.model.occ.addRectangle(0, 0, 0, 2, 1)
    triangles = gmsh.model.occ.addRectangle(2, 0, 0, 1, 1)
    gmsh.model.occ.fragment([(2, quads)], [(2, triangles)])
    gmsh.model.occ.synchronize()
    for _, curve in gmsh.model.getEntities(1):
        gmsh.model.mesh.setTransfiniteCurve(curve, 5)
    left, right = (gmsh.model.getEntitiesInBoundingBox(x - 0.1, -0.1, -0.1, x + 0.1, 1.1, 0.1, 1)[0][1]
                   for x in (0, 3))
    gmsh.model.mesh.setPeriodic(1, [right], [left], [1, 0, 0, 3, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1])
    gmsh.model.mesh.setTransfiniteSurface(quads)
    gmsh.model.mesh.setRecombine(2, quads)
    gmsh.model.mesh.generate(2)
    gmsh.model.addPhysicalGroup(2, [quads], 1, "quads")
    gmsh.model.addPhysicalGroup(2, [triangles], 2, "triangles")
    gmsh.model.addPhysicalGroup(1, [c for _, c in gmsh.model.getEntities(1)], 3, "curves")
    _perturb(rng, 2, quads, 0.1)
    _renumber(rng)
    for version, tag in ((2.2, "22"), (4.1, "41")):
        for binary in (0, 1):
            gmsh.option.setNumber("Mesh.MshFileVersion", version)
            gmsh.option.setNumber("Mesh.Binary", binary)
            name = f"gmsh{tag}_{'bin' if binary else 'ascii'}_renumbered"
            _write_with_node_data(HERE / f"{name}.msh")
            if not (binary and version == 2.2):
                gmsh.option.setNumber("Mesh.SaveParametric", 1)
                _write_with_node_data(HERE / f"{name}_parametric.msh")
                gmsh.option.setNumber("Mesh.SaveParametric", 0)
            if version == 2.2:
                for suffix in ("", "_parametric")[: 2 - binary]:
                    _retag_22(HERE / f"{name}{suffix}.msh", rng)
    gmsh.model.add("box")
    box = gmsh.model.occ.addBox(0, 0, 0, 1, 1, 1)
    gmsh.model.occ.synchronize()
    for _, curve in gmsh.model.getEntities(1):
        gmsh.model.mesh.setTransfiniteCurve(curve, 4)
    for _, surface in gmsh.model.getEntities(2):
        gmsh.model.mesh.setTransfiniteSurface(surface)
        gmsh.model.mesh.setRecombine(2, surface)
    gmsh.model.mesh.setTransfiniteVolume(box)
    gmsh.model.mesh.generate(3)
    gmsh.model.addPhysicalGroup(3, [box], 1, "box")
    gmsh.model.addPhysicalGroup(2, [s for _, s in gmsh.model.getEntities(2)], 2, "faces")
    _perturb(rng, 3, box, 0.08)
    _renumber(rng)
    gmsh.option.setNumber("Mesh.MshFileVersion", 4.1)
    gmsh.option.setNumber("Mesh.Binary", 1)
    gmsh.option.setNumber("Mesh.SaveParametric", 1)
    gmsh.write(str(HERE / "gmsh41_bin_hex_renumbered_parametric.msh"))
    gmsh.option.setNumber("Mesh.SaveParametric", 0)
    gmsh.option.setNumber("Mesh.MshFileVersion", 2.2)
    gmsh.option.setNumber("Mesh.Binary", 0)
    gmsh.write(str(HERE / "gmsh22_ascii_hex_renumbered.msh"))
    _retag_22(HERE / "gmsh22_ascii_hex_renumbered.msh", rng)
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
    gmsh_renumbered_files()
    vtk_files()
