"""A corpus of broken and odd mesh files, each with the answer meshsmooth documents for it.

``build(directory)`` writes every file and returns the cases; ``python tests/corpus.py DIR`` writes
them for a look. The README's table "Odd inputs" lists the same decisions.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass
from pathlib import Path

import meshio
import numpy as np

DATA = Path(__file__).resolve().parent / "data"


@dataclass(frozen=True)
class Case:
    name: str  # file name in the corpus directory
    code: int  # exit code of `meshsmooth quality FILE --json`
    fragment: str = ""  # in the error (code 2) or a warning (code 0), when given
    inverted: int | None = None  # expected inverted count, when given
    args: tuple[str, ...] = ()


def _grid(nx=4, ny=3):
    x, y = np.meshgrid(np.arange(nx, dtype=float), np.arange(ny, dtype=float))
    points = np.column_stack([x.ravel(), y.ravel(), np.zeros(nx * ny)])
    i = np.arange(nx - 1)[None, :] + nx * np.arange(ny - 1)[:, None]
    quads = np.column_stack([i.ravel(), i.ravel() + 1, i.ravel() + nx + 1, i.ravel() + nx])
    return points, quads


def _cube():
    points = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0],
                       [0, 0, 1], [1, 0, 1], [1, 1, 1], [0, 1, 1]], float)
    return points, np.array([[0, 1, 2, 3, 4, 5, 6, 7]])


def _write(directory: Path, name: str, mesh: meshio.Mesh, fmt: str, **kw) -> bytes:
    path = directory / name
    meshio.write(path, mesh, file_format=fmt, **kw)
    return path.read_bytes()


SIX_NODES = "1, 0., 0.\n2, 1., 0.\n3, 2., 0.\n4, 0., 1.\n5, 1., 1.\n6, 2., 1.\n"  # two quads side by side

INP_QUADS = """*Heading
quads of several Abaqus types
*Node
{nodes}*Element, type={t1}, elset=LEFT
1, 1, 2, 5, 4
*element, type={t2}
2, 2, 3, 6, 5
*Nset, nset=BOTTOM, generate
1, 3, 1
"""

INP_PARTS = """*Heading
** Abaqus/CAE style: a part, an instance, an assembly-level set
*Part, name=PLATE
*Node
""" + SIX_NODES + """*Element, type=CPS4R
1, 1, 2, 5, 4
2, 2, 3, 6, 5
*Elset, elset=ALL, generate
1, 2, 1
*End Part
*Part, name=PIN
*Node
1, 5., 5.
2, 6., 5.
3, 6., 6.
4, 5., 6.
*Element, type=CPE4
1, 1, 2, 3, 4
*End Part
*Assembly, name=Assembly
*Instance, name=PLATE-1, part=PLATE
*End Instance
*Instance, name=PIN-1, part=PIN
  10., 0., 0.
*End Instance
*Nset, nset=FIXED, instance=PLATE-1
1, 4
*End Assembly
*Material, name=STEEL
*Elastic
210000., 0.3
"""

INP_HEX_TET = """*Node
1, 0., 0., 0.
2, 1., 0., 0.
3, 1., 1., 0.
4, 0., 1., 0.
5, 0., 0., 1.
6, 1., 0., 1.
7, 1., 1., 1.
8, 0., 1., 1.
9, 0.5, 0.5, -1.
*Element, type=c3d8r
1, 1, 2, 3, 4, 5, 6, 7, 8
*Element, type=C3D4H
2, 1, 3, 2, 9
*Element, type=SPRING2
3, 1, 9
"""


def build(directory: Path) -> list[Case]:
    d = Path(directory)
    cases: list[Case] = []

    def add(name: str, content: bytes, *answer, **kw) -> None:
        (d / name).write_bytes(content)
        cases.append(Case(name, *answer, **kw))

    points, quads = _grid()
    plain = meshio.Mesh(points, [("quad", quads)])
    ascii41 = _write(d, "base41.msh", plain, "gmsh", binary=False)
    ascii22 = _write(d, "base22.msh", plain, "gmsh22", binary=False)
    vtk_ascii = _write(d, "base.vtk", plain, "vtk", binary=False)
    vtu = _write(d, "base.vtu", plain, "vtu")
    cases += [Case("base41.msh", 0), Case("base22.msh", 0), Case("base.vtk", 0), Case("base.vtu", 0)]

    # unreadable: empty, random, truncated at several points
    add("empty.msh", b"", 2, "empty")
    add("blank.vtu", b"\n \n", 2, "empty")
    add("random.msh", np.random.default_rng(1).bytes(4000), 2, "cannot read")
    add("random.vtu", np.random.default_rng(2).bytes(4000), 2, "cannot read")
    for fraction in (0.2, 0.5, 0.8, 0.97):
        for stem, content in (("t41", ascii41), ("t22", ascii22), ("tvtk", vtk_ascii), ("tvtu", vtu)):
            suffix = ".vtk" if stem == "tvtk" else ".vtu" if stem == "tvtu" else ".msh"
            add(f"{stem}_{int(fraction * 100)}{suffix}", content[: int(len(content) * fraction)], 2)
    # points only: meshio failed in its own words ("Required section CELLS not found", "need at
    # least one array to concatenate")
    only_points = meshio.Mesh(points, [("quad", np.zeros((0, 4), dtype=int))])
    add("points_only.vtu", _bytes(d, only_points, "vtu"), 2, "no cells at all")
    add("points_only.vtk", b"# vtk DataFile Version 4.2\nx\nASCII\nDATASET UNSTRUCTURED_GRID\n"
        b"POINTS 2 double\n0 0 0\n1 0 0\n", 2, "no cells at all")
    # raw appended .vtu cut inside its data (what VTK writes unencoded): an internal error
    for name in ("vtu_none_raw.vtu", "vtu_zlib_raw.vtu"):
        raw = (DATA / name).read_bytes()
        start = raw.index(b"<AppendedData")
        for fraction in (0.3, 0.9):
            cut = raw[: start + int((len(raw) - start) * fraction)]
            add(f"cut{int(fraction * 100)}_{name}", cut, 2, "cut short")
    # bad indices and coordinates
    add("index_high.vtu", _bytes(d, meshio.Mesh(points, [("quad", quads + [[0, 0, 0, 90]])]), "vtu"),
        2, "outside")
    add("index_negative.vtk", _legacy42(points, quads, last=-1), 2, "outside")
    add("index_wraps.vtk", _legacy42(points, quads, last=2**32 + 1), 2, "outside")
    add("legacy42.vtk", _legacy42(points, quads, last=int(quads[-1, -1])), 0)
    add("no_version.msh", b"$MeshFormat\n$EndMeshFormat\n" + ascii22.split(b"$EndMeshFormat\n", 1)[1], 2,
        "$MeshFormat")
    add("tag_missing.msh", ascii22.replace(b" 1 2 6 5\n", b" 1 2 6 99\n", 1), 2, "does not exist")
    add("tag_zero.msh", ascii22.replace(b" 1 2 6 5\n", b" 1 2 6 0\n", 1), 2, "tag 0")
    add("tag_gap.msh", ascii22.replace(b"\n7 2.0", b"\n70 2.0"), 2, "outside")
    nan = points.copy()
    nan[5, 0] = np.nan
    add("nan.vtu", _bytes(d, meshio.Mesh(nan, [("quad", quads)]), "vtu"), 2, "NaN")
    inf = points.copy()
    inf[2, 1] = np.inf
    add("inf.vtk", _bytes(d, meshio.Mesh(inf, [("quad", quads)]), "vtk", binary=False), 2, "NaN")
    # products of lengths overflow (every quad was counted inverted at 1e100) or underflow
    for scale, code in ((1e100, 2), (1e-100, 2)):
        add(f"scaled{scale:.0e}.vtu", _bytes(d, meshio.Mesh(points * scale, [("quad", quads)]),
                                             "vtu"), code, "rescale the mesh")
    add("one_point.vtu", _bytes(d, meshio.Mesh(points * 0, [("quad", quads)]), "vtu"), 2,
        "every node lies at one point")
    # wrong or missing extension, case of the extension, line endings, byte-order marks
    add("really_vtu.msh", vtu, 0, "holds vtu data, not gmsh")  # .msh: not "ansys"
    add("noextension", ascii41, 0)
    add("gmsh_as_data.dat", ascii41, 0, args=("--format", "msh"))
    add("UPPER.VTU", vtu, 0)
    add("Mixed.Msh", ascii22, 0)
    add("crlf41.msh", ascii41.replace(b"\n", b"\r\n"), 0)
    add("crlf22.msh", ascii22.replace(b"\n", b"\r\n"), 0)
    binary41 = _write(d, "base41b.msh", plain, "gmsh", binary=True)
    head, end, data = binary41.partition(b"$EndMeshFormat")
    add("crlf_header41b.msh", head.replace(b"\n", b"\r\n") + end + data, 0)  # the data as it is
    comments = b"$Comments\nwritten by hand\n" + b"x" * 400 + b"\n$EndComments\n"  # meshio skips them
    add("comments22.msh", comments + ascii22, 0)
    add("comments41b.msh", comments + binary41, 0)
    add("crlf.vtk", vtk_ascii.replace(b"\n", b"\r\n"), 0)
    add("crlf.inp", INP_QUADS.format(nodes=SIX_NODES, t1="CPS4", t2="CPS4").replace("\n", "\r\n").encode(), 0)
    add("bom41.msh", b"\xef\xbb\xbf" + ascii41, 0)
    add("bom.vtk", b"\xef\xbb\xbf" + vtk_ascii, 0)
    add("bom.vtu", b"\xef\xbb\xbf" + vtu, 0)
    add("bom.inp", b"\xef\xbb\xbf" + INP_QUADS.format(nodes=SIX_NODES, t1="CPS4", t2="CPS4").encode(), 0)
    # what real tools wrote (tests/data/make_data.py)
    for path in sorted(DATA.glob("*.*")):
        if path.suffix in (".msh", ".vtk", ".vtu"):
            lz4 = "lz4" in path.name
            answer = (2, "LZ4") if lz4 else (0, "")
            add(path.name, path.read_bytes(), *answer, inverted=None if lz4 else 0)
    # Abaqus
    add("cpe4_cax4r.inp", INP_QUADS.format(nodes=SIX_NODES, t1="CPE4", t2="CAX4R").encode(), 0, inverted=0)
    # a keyword line ending in a comma goes on on the next line (it was read as a data line)
    continued = INP_QUADS.format(nodes=SIX_NODES, t1="CPS4", t2="CPS4").replace(
        "*Element, type=CPS4, elset=LEFT", "*Element,\n type=CPS4,\n elset=LEFT").replace(
        "*Nset, nset=BOTTOM, generate", "*Nset, nset=BOTTOM,\n generate")
    add("continued_keywords.inp", continued.encode(), 0, inverted=0)
    add("cps4r_lower.inp", INP_QUADS.format(nodes=SIX_NODES, t1="cps4r", t2="s4r").encode(), 0)
    add("parts.inp", INP_PARTS.encode(), 0, inverted=0)
    add("hex_tet_spring.inp", INP_HEX_TET.encode(), 0, "SPRING2", inverted=0)
    cps4 = INP_QUADS.format(nodes=SIX_NODES, t1="CPS4", t2="CPS4")
    # data in another file (*Node, input=...) was skipped: "element 1 refers to node 1"
    add("node_input.inp", cps4.replace("*Node", "*Node, input=nodes.inp").encode(), 2,
        "input=nodes.inp is not supported")
    add("no_content.inp", b"*Heading\njust a heading\n*Material, name=X\n", 2, "no *Node")
    add("undefined_node.inp", cps4.replace("2, 2, 3, 6, 5", "2, 2, 3, 6, 50").encode(), 2, "node 50")
    add("wrong_count.inp", cps4.replace("1, 1, 2, 5, 4", "1, 1, 2, 5").encode(), 2, "nodes per element")
    # a set named in another set's data must be defined before it (it was silently empty), and a
    # generate range must run forward by a positive step (9, 1 and a step of 0 were empty or 1)
    add("undefined_set.inp", (cps4 + "*Nset, nset=BOTH\nBOTTOM, NOSUCH\n").encode(), 2,
        "the set NOSUCH, which is not defined")
    add("nameless_set.inp", (cps4 + "*Elset\n1, 2\n").encode(), 2, "without elset=NAME")
    add("backward_generate.inp", cps4.replace("1, 3, 1\n", "3, 1\n").encode(), 2, "start <= end")
    add("zero_step_generate.inp", cps4.replace("1, 3, 1\n", "1, 3, 0\n").encode(), 2,
        "positive increment")
    # element and node oddities
    quad9 = meshio.Mesh(np.random.default_rng(0).random((9, 3)), [("quad9", np.arange(9)[None])])
    add("quad9.vtu", _bytes(d, quad9, "vtu"), 2, "second-order")
    hex20 = meshio.Mesh(np.random.default_rng(0).random((20, 3)), [("hexahedron20", np.arange(20)[None])])
    add("hex20.msh", _bytes(d, hex20, "gmsh22", binary=False), 2, "second-order")
    # beside linear elements: the second-order ones were neither smoothed nor measured (an
    # inverted quad9 passed check)
    add("quads_and_quad9.vtu", _bytes(d, meshio.Mesh(np.vstack([points, points[:9] + [0, 0, 1]]), [
        ("quad", quads), ("quad9", len(points) + np.arange(9)[None])]), "vtu"), 2, "second-order")
    tri = meshio.Mesh(points, [("triangle", quads[:, :3])])
    add("triangles.vtu", _bytes(d, tri, "vtu"), 2, "no quadrilateral")
    dup = np.vstack([points, points[:2]])
    add("duplicate_nodes.vtu", _bytes(d, meshio.Mesh(dup, [("quad", quads)]), "vtu"), 0,
        "repeat the coordinates")
    extra = np.vstack([points, [[9.0, 9.0, 0.0]]])
    add("unused_node.vtu", _bytes(d, meshio.Mesh(extra, [("quad", quads)]), "vtu"), 0,
        "belong to no element")
    collapsed = quads.copy()
    collapsed[0, 3] = collapsed[0, 0]
    add("collapsed.vtu", _bytes(d, meshio.Mesh(points, [("quad", collapsed)]), "vtu"), 0, "collapsed",
        inverted=1)
    twice = meshio.Mesh(points, [("quad", quads), ("quad", quads[:2])])
    add("repeated_quads.vtu", _bytes(d, twice, "vtu"), 0, "repeat another", inverted=0)
    turned = meshio.Mesh(points, [("quad", quads), ("quad", np.roll(quads[:2], 1, axis=1))])
    add("turned_repeat.vtu", _bytes(d, turned, "vtu"), 0, "repeat another", inverted=0)
    # on the same nodes but no repeat: a mirror image and a bow-tie (they were dropped as repeats,
    # and check passed)
    for name, copy in (("mirrored_copy.vtu", quads[:1, ::-1]), ("bowtie_copy.vtu", quads[:1, [0, 2, 1, 3]])):
        add(name, _bytes(d, meshio.Mesh(points, [("quad", quads), ("quad", copy)]), "vtu"), 0,
            inverted=1)
    cube_points, cube = _cube()
    add("mirrored_hex_copy.vtu", _bytes(d, meshio.Mesh(cube_points, [("hexahedron", np.vstack(
        [cube, cube[:, [4, 5, 6, 7, 0, 1, 2, 3]]]))]), "vtu"), 0, inverted=1)
    flat = points.copy()
    flat[5] = flat[4]  # zero-area elements around a merged corner
    add("zero_area.vtu", _bytes(d, meshio.Mesh(flat, [("quad", quads)]), "vtu"), 0, "repeat the coordinates",
        inverted=2)
    add("clockwise.vtu", _bytes(d, meshio.Mesh(points, [("quad", quads[:, ::-1])]), "vtu"), 0, inverted=0)
    bowtie = quads.copy()
    bowtie[0] = bowtie[0, [0, 1, 3, 2]]
    add("bowtie.vtu", _bytes(d, meshio.Mesh(points, [("quad", bowtie)]), "vtu"), 0, inverted=1)
    polydata = (b"# vtk DataFile Version 3.0\nquads\nASCII\nDATASET POLYDATA\nPOINTS 4 float\n"
                b"0 0 0 1 0 0 1 1 0 0 1 0\nPOLYGONS 1 5\n4 0 1 2 3\n")
    add("polydata.vtk", polydata, 2, "not POLYDATA")  # meshio's reason, not its closing line
    grid = " ".join(f"{x} {y} 0" for y in range(3) for x in range(3))
    add("pixels.vtk", (f"# vtk DataFile Version 3.0\npixels\nASCII\nDATASET UNSTRUCTURED_GRID\n"
                       f"POINTS 9 float\n{grid}\nCELLS 4 20\n"
                       + "\n".join(f"4 {a} {a + 1} {a + 3} {a + 4}" for a in (0, 1, 3, 4))
                       + "\nCELL_TYPES 4\n8\n8\n8\n8\n").encode(), 0,
        "pixel or voxel cell(s) read as quads", inverted=0)
    voxel_points = " ".join(f"{x} {y} {z}" for z in range(2) for y in range(2) for x in range(2))
    add("voxel.vtu", (
        '<?xml version="1.0"?>\n<VTKFile type="UnstructuredGrid" version="0.1">\n<UnstructuredGrid>'
        '<Piece NumberOfPoints="8" NumberOfCells="1"><Points><DataArray type="Float64" '
        f'NumberOfComponents="3" format="ascii">{voxel_points}</DataArray></Points><Cells>'
        '<DataArray type="Int64" Name="connectivity" format="ascii">0 1 2 3 4 5 6 7</DataArray>'
        '<DataArray type="Int64" Name="offsets" format="ascii">8</DataArray>'
        '<DataArray type="UInt8" Name="types" format="ascii">11</DataArray></Cells></Piece>'
        '</UnstructuredGrid></VTKFile>\n').encode(), 0, "pixel or voxel cell(s) read as quads",
        inverted=0)  # VTK_PIXEL and VTK_VOXEL: nodes in x, y, z order (meshio failed on both)
    add("polygon_quads.vtu", _bytes(d, meshio.Mesh(points, [("polygon", quads)]), "vtu"), 0,
        "four-node polygon(s) read as quads", inverted=0)  # VTK_POLYGON cells of four nodes
    # cells of VTK types meshio does not read (a poly-line, type 4; an empty cell, type 0): they
    # were dropped from the output without a word and their nodes moved
    for name, extra_type, fragment in (("poly_line.vtu", 4, "VTK type 4"),
                                       ("empty_cell.vtu", 0, "empty cells")):
        add(name, _ascii_vtu(points, [*quads.tolist(), [0, 1]], [9] * len(quads) + [extra_type]), 2,
            fragment)
    # VTK's legacy writer stores vtkIdType arrays (vtkOriginalPointIds) as 4-byte integers
    ids = b"".join(np.arange(len(points), dtype=">i4").tobytes() for _ in [0])
    add("vtkidtype.vtk", _bytes(d, plain, "vtk", binary=True) + f"POINT_DATA {len(points)}\nFIELD "
        f"FieldData 1\nvtkOriginalPointIds 1 {len(points)} vtkIdType\n".encode() + ids + b"\n", 0)
    cube_points, cube = _cube()
    mirrored = meshio.Mesh(cube_points, [("hexahedron", cube[:, [4, 5, 6, 7, 0, 1, 2, 3]])])
    add("inside_out_hex.vtu", _bytes(d, mirrored, "vtu"), 0, "the hexahedra are inside-out",
        inverted=1)
    grid = np.stack(np.meshgrid(*[np.arange(4.0)] * 3, indexing="ij"), -1).reshape(-1, 3)
    index = np.arange(64).reshape(4, 4, 4)
    corner = index[:-1, :-1, :-1].ravel()
    boxes = np.stack([corner + o for o in (0, 16, 20, 4, 1, 17, 21, 5)], axis=1)  # x, y, then z
    grid[21] += 0.95  # an interior node: the mirrored hexes around it fold back in places
    tangled = meshio.Mesh(grid, [("hexahedron", boxes[:, [4, 5, 6, 7, 0, 1, 2, 3]])])
    add("inside_out_tangled_hexes.vtu", _bytes(d, tangled, "vtu"), 0, "inside-out (26 wholly",
        inverted=27)
    return cases


def _ascii_vtu(points, cells: list, types: list) -> bytes:
    """An ASCII ``.vtu`` by hand, with any VTK cell types."""
    def array(name, values, kind="Int64"):
        text = " ".join(map(str, values))
        return f'<DataArray type="{kind}" Name="{name}" format="ascii">{text}</DataArray>'

    coords = " ".join(repr(float(x)) for x in np.ravel(points))
    return ('<?xml version="1.0"?>\n<VTKFile type="UnstructuredGrid" version="0.1">\n'
            f'<UnstructuredGrid><Piece NumberOfPoints="{len(points)}" NumberOfCells="{len(cells)}">'
            f'<Points><DataArray type="Float64" NumberOfComponents="3" format="ascii">{coords}'
            '</DataArray></Points><Cells>' + array("connectivity", [n for c in cells for n in c])
            + array("offsets", np.cumsum([len(c) for c in cells]).tolist())
            + array("types", types, "UInt8") + '</Cells></Piece></UnstructuredGrid></VTKFile>\n').encode()


def _legacy42(points, quads, last: int) -> bytes:
    """A legacy VTK 4.2 ASCII file by hand (meshio writes 5.1); the last node id is ``last``."""
    cells = quads.copy().astype(object)
    cells[-1, -1] = last
    rows = "\n".join("4 " + " ".join(str(v) for v in row) for row in cells)
    xyz = "\n".join(" ".join(repr(float(v)) for v in p) for p in points)
    return (f"# vtk DataFile Version 4.2\nhand made\nASCII\nDATASET UNSTRUCTURED_GRID\n"
            f"POINTS {len(points)} double\n{xyz}\nCELLS {len(quads)} {5 * len(quads)}\n{rows}\n"
            f"CELL_TYPES {len(quads)}\n" + "9\n" * len(quads)).encode()


def _bytes(directory: Path, mesh: meshio.Mesh, fmt: str, **kw) -> bytes:
    path = directory / f".scratch.{fmt}"
    meshio.write(path, mesh, file_format=fmt, **kw)
    data = path.read_bytes()
    path.unlink()
    return data


if __name__ == "__main__":
    target = Path(sys.argv[1] if len(sys.argv) > 1 else "corpus")
    target.mkdir(exist_ok=True)
    for case in build(target):
        print(f"{case.name:32} exit {case.code}  {case.fragment}")
