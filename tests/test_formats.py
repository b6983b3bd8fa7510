"""Every format round-trips, and everything but the free nodes' coordinates passes through."""

from __future__ import annotations

import json

import meshio
import numpy as np
import pytest

from meshsmooth_cli import meshfile
from meshsmooth_cli.cells import HEXAHEDRON, QUAD
from meshsmooth_cli.smoothing import free_nodes

from .conftest import SAMPLES, perturbed_box, perturbed_grid

FORMATS = [  # (suffix, meshio format, writer options)
    (".msh", "gmsh22", {"binary": False}),
    (".msh", "gmsh22", {"binary": True}),
    (".msh", "gmsh", {"binary": False}),
    (".msh", "gmsh", {"binary": True}),
    (".vtk", "vtk", {"binary": False}),
    (".vtk", "vtk", {"binary": True}),
    (".vtu", "vtu", {}),
    (".inp", "abaqus", {}),
]


def _quad_mesh_with_extras(fmt: str) -> meshio.Mesh:
    """Two quad blocks, boundary lines, and data of every kind the format can hold."""
    if fmt == "gmsh":  # msh 4.1 needs Gmsh's entity information: take a file Gmsh wrote
        return meshio.read(SAMPLES / "plate_hole_quads.msh")
    points, quads = perturbed_grid(7, 6)
    points[:, 2] = 0.25
    free, _ = free_nodes(quads, QUAD, np.zeros(len(points), bool))
    boundary_edges = np.array([[i, i + 1] for i in range(6)])  # the bottom side
    cells = [("quad", quads[:15]), ("quad", quads[15:]), ("line", boundary_edges)]
    mesh = meshio.Mesh(points, cells)
    if fmt.startswith("gmsh"):
        mesh.cell_data = {"gmsh:physical": [np.full(15, 1), np.full(15, 1), np.full(6, 2)],
                          "gmsh:geometrical": [np.full(15, 1), np.full(15, 2), np.full(6, 3)]}
        mesh.field_data = {"plate": np.array([1, 2]), "bottom": np.array([2, 1])}
    elif fmt in ("vtk", "vtu"):
        mesh.point_data = {"temperature": np.arange(len(points), dtype=float)}
        mesh.cell_data = {"material": [np.arange(15.0), np.arange(15.0), np.zeros(6)]}
    elif fmt == "abaqus":
        mesh.point_sets = {"CORNER": np.array([0, 6])}
        mesh.cell_sets = {"LEFT": [np.arange(5), np.array([], dtype=int), np.array([], dtype=int)]}
    return mesh


@pytest.mark.parametrize(("suffix", "fmt", "opts"), FORMATS)
def test_smooth_round_trip_keeps_everything_but_free_coordinates(run, tmp_path, suffix, fmt, opts):
    source = _quad_mesh_with_extras(fmt)
    inp = tmp_path / f"in{suffix}"
    out = tmp_path / f"out{suffix}"
    meshio.write(inp, source, file_format=fmt, **opts)
    before = meshio.read(inp)
    code, _, err = run("smooth", inp, out, "-n", "5", "-q")
    assert code == 0, err
    after = meshio.read(out)
    quads = np.concatenate([b.data for b in before.cells if b.type == "quad"])
    free, _ = free_nodes(quads, QUAD, np.zeros(len(before.points), bool))
    lines = np.concatenate([b.data for b in before.cells if b.type == "line"])
    free[lines.ravel()] = False  # nodes of the lines are held too
    assert np.array_equal(after.points[~free], before.points[~free])
    assert not np.allclose(after.points[free], before.points[free])
    assert np.array_equal(after.points[:, 2], before.points[:, 2])
    assert [b.type for b in after.cells] == [b.type for b in before.cells]
    for a, b in zip(after.cells, before.cells, strict=True):
        assert np.array_equal(a.data, b.data)
    assert set(after.cell_data) == set(before.cell_data)
    for key, blocks in before.cell_data.items():
        for a, b in zip(after.cell_data[key], blocks, strict=True):
            assert np.array_equal(a, b)
    for key, values in before.point_data.items():
        assert np.array_equal(after.point_data[key], values)
    for key, values in before.field_data.items():
        assert np.array_equal(after.field_data[key], values)
    for key, values in before.point_sets.items():
        assert np.array_equal(after.point_sets[key], values)
    assert set(after.cell_sets) == set(before.cell_sets)


def test_gmsh_output_keeps_the_input_version_and_encoding(run, tmp_path):
    inp, out = tmp_path / "in.msh", tmp_path / "out.msh"
    meshio.write(inp, _quad_mesh_with_extras("gmsh22"), file_format="gmsh22", binary=True)
    assert run("smooth", inp, out, "-q")[0] == 0
    assert meshfile.gmsh_version(out) == ("gmsh22", True)


@pytest.mark.parametrize("suffix", [".vtu", ".msh", ".vtk", ".inp"])
def test_hex_mesh_with_boundary_quads_and_prisms(run, tmp_path, suffix):
    """The quads of a hex mesh are boundary faces: they pass through, their nodes stay."""
    points, hexes = perturbed_box(4)
    skin = hexes[:3, :4]  # three bottom faces, as a quad block
    extra = np.array([[0, 1, 4, 16, 17, 20]])  # a prism sharing nodes with the hexes
    mesh = meshio.Mesh(points, [("quad", skin), ("hexahedron", hexes[:20]),
                                ("hexahedron", hexes[20:]), ("wedge", extra)])
    inp, out, rep = tmp_path / f"in{suffix}", tmp_path / f"out{suffix}", tmp_path / "r.json"
    meshio.write(inp, mesh)
    code, _, err = run("smooth", inp, out, "-q", "--report", rep)
    assert code == 0, err
    report = json.loads(rep.read_text())
    assert report["elements"] == {"hexahedron": len(hexes)}
    assert report["other_cells"] == {"quad": 3, "wedge": 1}
    after = meshio.read(out)
    free, _ = free_nodes(hexes, HEXAHEDRON, np.zeros(len(points), bool))
    assert report["nodes"]["free"] == int(free.sum())
    assert np.array_equal(after.points[~free], meshio.read(inp).points[~free])
    assert [b.type for b in after.cells] == [b.type for b in meshio.read(inp).cells]


def test_nodes_shared_with_triangles_are_fixed(run, tmp_path):
    points, quads = perturbed_grid(6, 6)
    # split the quads of one corner into triangles: the nodes they use must stay
    tri_quads = quads[[6, 7]]
    triangles = np.concatenate([tri_quads[:, [0, 1, 2]], tri_quads[:, [0, 2, 3]]])
    keep = np.delete(quads, [6, 7], axis=0)
    inp, out = tmp_path / "mixed.vtu", tmp_path / "out.vtu"
    meshio.write(inp, meshio.Mesh(points, [("quad", keep), ("triangle", triangles)]))
    assert run("smooth", inp, out, "-q")[0] == 0
    after = meshio.read(out).points
    shared = np.unique(triangles)
    assert np.array_equal(after[shared], points[shared])
    assert not np.array_equal(after, points)


@pytest.mark.parametrize("name", sorted(p.name for p in SAMPLES.glob("*.*") if p.suffix != ".py"))
def test_every_sample_mesh_smooths_and_converts(run, tmp_path, name):
    for suffix in (".vtu", ".msh"):
        code, _, err = run("smooth", SAMPLES / name, tmp_path / f"out{suffix}", "-q")
        assert code == 0, err
        assert len(meshio.read(tmp_path / f"out{suffix}").points) == len(
            meshio.read(SAMPLES / name).points)


def _two_piece_vtu(tmp_path, point_data_in=()):
    """A .vtu of two <Piece>s (two quad grids side by side, with cell data, and point data in the
    pieces ``point_data_in``), as VTK's writer makes with several pieces."""
    pieces = []
    for k in range(2):
        points, quads = perturbed_grid(4, amount=0.2, seed=k)
        points[:, 0] += 4.0 * k
        point_data = {"pid": np.arange(len(points))} if k in point_data_in else {}
        mesh = meshio.Mesh(points, [("quad", quads)], point_data=point_data,
                           cell_data={"mat": [np.full(len(quads), k + 1)]})
        meshio.write(tmp_path / f"piece{k}.vtu", mesh, binary=False)
        text = (tmp_path / f"piece{k}.vtu").read_text()
        pieces.append(text[text.index("<Piece") : text.index("</Piece>") + len("</Piece>")])
    first = (tmp_path / "piece0.vtu").read_text()
    (tmp_path / "two.vtu").write_text(first.replace(pieces[0], pieces[0] + "\n" + pieces[1]))
    return tmp_path / "two.vtu", len(quads)


def test_every_piece_of_a_vtu_is_read_and_written(run, tmp_path):
    """meshio kept the last <Piece>'s cells only: half the mesh was written, exit 0."""
    path, per_piece = _two_piece_vtu(tmp_path)
    assert run("smooth", path, tmp_path / "o.vtu", "-m", "laplace", "-q")[0] == 0
    out = meshio.read(tmp_path / "o.vtu")
    assert sum(len(b.data) for b in out.cells) == 2 * per_piece
    np.testing.assert_array_equal(np.concatenate(out.cell_data["mat"]),
                                  np.repeat([1, 2], per_piece))
    assert np.unique(out.cells[0].data).size == len(out.points)  # each piece its own nodes
    for only in ((0,), (1,)):  # meshio dropped the array, or failed on its bare name
        path, _ = _two_piece_vtu(tmp_path, point_data_in=only)
        code, _, err = run("smooth", path, tmp_path / "p.vtu", "-q")
        assert code == 2 and "different point data" in err and not (tmp_path / "p.vtu").exists()


def _vtk_quad_grid(vtk):
    """A VTK unstructured grid of 4x4 perturbed quads, and the quads."""
    from vtk.util import numpy_support

    points, quads = perturbed_grid(5, amount=0.2, seed=1)
    grid = vtk.vtkUnstructuredGrid()
    grid.SetPoints(vtk.vtkPoints())
    grid.GetPoints().SetData(numpy_support.numpy_to_vtk(points, deep=1))
    for quad in quads:
        grid.InsertNextCell(vtk.VTK_QUAD, 4, [int(i) for i in quad])
    return grid, quads


@pytest.mark.parametrize("suffix, binary", [(".vtk", True), (".vtk", False), (".vtu", True)])
def test_vtk_field_data_and_int32_arrays_are_kept_for_vtk_itself(run, tmp_path, suffix, binary):
    """A dataset's field data (ParaView's TIME) was dropped without a word, int32 cell data of
    legacy output was typed "vtktypeint32", which VTK refuses (the array was lost there), and a
    string array made meshio refuse a .vtu (now it is left out, with a warning)."""
    vtk = pytest.importorskip("vtk")
    from vtk.util import numpy_support

    grid, quads = _vtk_quad_grid(vtk)
    mat = numpy_support.numpy_to_vtk(np.arange(len(quads), dtype=np.int32), deep=1)
    mat.SetName("mat")
    grid.GetCellData().AddArray(mat)
    time_value = numpy_support.numpy_to_vtk(np.array([1.5]), deep=1)
    time_value.SetName("TIME")
    grid.GetFieldData().AddArray(time_value)
    if suffix == ".vtu":  # meshio reads no strings: the file was refused
        name = vtk.vtkStringArray()
        name.SetName("case")
        name.InsertNextValue("run 7")
        grid.GetFieldData().AddArray(name)
    writer = vtk.vtkUnstructuredGridWriter() if suffix == ".vtk" else vtk.vtkXMLUnstructuredGridWriter()
    writer.SetFileName(str(tmp_path / f"in{suffix}"))
    writer.SetInputData(grid)
    if suffix == ".vtk" and binary:
        writer.SetFileTypeToBinary()
    writer.Write()
    out = tmp_path / f"out{suffix}"
    code, _, err = run("smooth", tmp_path / f"in{suffix}", out, "-m", "laplace")
    assert code == 0 and "field data" not in err
    assert ("string array(s) case not read" in err) == (suffix == ".vtu")
    reader = vtk.vtkUnstructuredGridReader() if suffix == ".vtk" else vtk.vtkXMLUnstructuredGridReader()
    reader.SetFileName(str(out))
    reader.Update()
    got = reader.GetOutput()
    assert got.GetNumberOfCells() == len(quads)
    assert got.GetFieldData().GetArray("TIME").GetValue(0) == 1.5
    np.testing.assert_array_equal(numpy_support.vtk_to_numpy(got.GetCellData().GetArray("mat")),
                                  np.arange(len(quads)))


@pytest.mark.parametrize("sample", ["spike_tfi.vtk", "plate_hole_hexes.vtu"])
def test_ascii_ugrid_output_holds_numbers(run, tmp_path, sample):
    """meshio's ASCII .ugrid writer formats with %r: under numpy 2 every number came out as
    ``np.int64(861)`` or ``np.float64(0.0)``, exit 0, a file no reader took back."""
    out = tmp_path / "out.ugrid"
    code, _, err = run("smooth", SAMPLES / sample, out, "-m", "laplace", "-q")
    assert code == 0, err
    assert b"np." not in out.read_bytes()
    written, smoothed = meshio.read(out), meshfile.read(SAMPLES / sample)[0]
    assert len(written.points) == len(smoothed.points)
    assert [b.type for b in written.cells] == [b.type for b in smoothed.cells]
    np.testing.assert_array_equal(written.cells[0].data, smoothed.cells[0].data)


def test_nastran_output_fits_its_fields(run, tmp_path):
    """meshio's Nastran writer failed after the whole run (an AssertionError) on a coordinate
    whose 12 digits need more than its 16 characters, e.g. -1.2e-17; a real now takes the
    shortest text that reads back exactly where it fits, else the most digits that fit."""
    from meshsmooth_cli.meshfile.writing import nastran_real

    for value in (0.0, 1.0, 0.1, -1.2345678901234567e-17, 9.999999999999999e9, -2.5e300, 5e-324,
                  1 / 3, -123456.789):
        text = nastran_real(value)
        assert len(text) <= 16 and "." in text
        back = float(text.replace("E", "e"))
        assert back == value or abs(back - value) <= 1e-10 * abs(value)
    assert nastran_real(0.1) == "1.E-1" and nastran_real(-1.2345678901234567e-17) == "-1.234567890E-17"
    out = tmp_path / "o.bdf"
    assert run("smooth", SAMPLES / "spike_tfi.msh", out, "-m", "laplace", "-q")[0] == 0
    assert sum(len(b.data) for b in meshio.read(out).cells if b.type == "quad") == 800


def _legacy_ascii(points: np.ndarray, quads: np.ndarray, data: dict[str, np.ndarray]) -> str:
    """A legacy ASCII .vtk of quads with ``data`` as two-component point ("point ...") and cell
    arrays, as VTK writes them (meshio's writer would pad them to three)."""
    def table(name: str, values: np.ndarray) -> list[str]:
        return [f"{name} 2 {len(values)} double", " ".join(map(repr, values.ravel().tolist()))]

    lines = ["# vtk DataFile Version 5.1", "t", "ASCII", "DATASET UNSTRUCTURED_GRID",
             f"POINTS {len(points)} double", " ".join(map(repr, points.ravel().tolist())),
             f"CELLS {len(quads) + 1} {quads.size}", "OFFSETS vtktypeint64",
             " ".join(map(str, range(0, quads.size + 1, 4))), "CONNECTIVITY vtktypeint64",
             " ".join(map(str, quads.ravel().tolist())), f"CELL_TYPES {len(quads)}",
             " ".join(["9"] * len(quads)), f"POINT_DATA {len(points)}", "FIELD FieldData 1",
             *table("two", data["point"]), f"CELL_DATA {len(quads)}", "FIELD FieldData 1",
             *table("two", data["cell"])]
    return "\n".join(lines) + "\n"


@pytest.mark.parametrize("suffix", [".vtk", ".vtu"])
def test_two_component_arrays_keep_two_components_in_legacy_vtk(run, tmp_path, suffix):
    """meshio's legacy writer appended a zero component to every two-component data array (a
    2D displacement came back as a 3-vector), without a word; only 2D points need a third."""
    points, quads = perturbed_grid(5, amount=0.2, seed=1)
    data = {"point": np.arange(2.0 * len(points)).reshape(-1, 2),
            "cell": np.arange(2.0 * len(quads)).reshape(-1, 2)}
    if suffix == ".vtk":
        (tmp_path / "in.vtk").write_text(_legacy_ascii(points, quads, data))
    else:  # 2D points, which the legacy format needs in 3D
        meshio.write(tmp_path / "in.vtu", meshio.Mesh(
            np.ascontiguousarray(points[:, :2]), [("quad", quads)],
            point_data={"two": data["point"]}, cell_data={"two": [data["cell"]]}))
    assert run("smooth", tmp_path / f"in{suffix}", tmp_path / "out.vtk", "-m", "laplace", "-q")[0] == 0
    header = [line.split()[1:3] for line in (tmp_path / "out.vtk").read_bytes().split(b"\n")
              if line.startswith(b"two ")]
    assert sorted(header) == sorted([[b"2", str(len(points)).encode()],
                                     [b"2", str(len(quads)).encode()]])
    out = meshio.read(tmp_path / "out.vtk")
    assert out.points.shape == (len(points), 3) and not out.points[:, 2].any()
    np.testing.assert_array_equal(out.cell_data["two"][0], data["cell"])
    np.testing.assert_array_equal(out.point_data["two"], data["point"])


@pytest.mark.parametrize("scale", [1e-29, 1e29, 1e40, 1e150, 1e-300])
def test_coordinates_beyond_double_precision_are_refused_and_within_measured(run, tmp_path, scale):
    """Scaled by 1e100 every quad was counted inverted (exit 0), hexes at 1e150 gave an internal
    error, and 1e-300 printed numpy warnings with -q. Up to 1e30 (extents from 1e-30) the report
    is the unscaled mesh's, without a warning."""
    points, hexes = perturbed_box(4, amount=0.2, seed=3)
    points = points / np.abs(points).max()
    results = []
    for factor in (1.0, scale):
        meshio.write(tmp_path / "in.vtu", meshio.Mesh(points * factor, [("hexahedron", hexes)]))
        results.append(run("quality", tmp_path / "in.vtu", "--json"))
    code, out, err = results[1]
    if 1e-30 <= scale <= 1e30:
        assert code == 0 and err == ""
        unscaled, scaled = json.loads(results[0][1]), json.loads(out)
        for metric in ("scaled_jacobian", "condition", "skew"):
            assert scaled[metric]["min"] == pytest.approx(unscaled[metric]["min"], rel=1e-12)
    else:
        assert code == 2 and "rescale the mesh" in err and len(err.strip().splitlines()) == 1
        assert run("smooth", tmp_path / "in.vtu", tmp_path / "out.vtu", "-q")[0] == 2
        assert not (tmp_path / "out.vtu").exists()


def _vtk_grid_with(array_of, suffix: str, binary: bool, path, version: int | None = None):
    """A 4x4 quad grid written by VTK itself with the cell array ``array_of(vtk, n_cells)``
    (legacy files in ``version``, e.g. 42, if given)."""
    vtk = pytest.importorskip("vtk")
    from vtk.util import numpy_support

    grid, quads = _vtk_quad_grid(vtk)
    grid.GetCellData().AddArray(array_of(vtk, len(quads)))
    mat = numpy_support.numpy_to_vtk(np.arange(len(quads), dtype=np.float64), deep=1)
    mat.SetName("mat")  # after the array: the reader must find its place again
    grid.GetCellData().AddArray(mat)
    writer = vtk.vtkUnstructuredGridWriter() if suffix == ".vtk" else vtk.vtkXMLUnstructuredGridWriter()
    writer.SetFileName(str(path))
    writer.SetInputData(grid)
    if suffix == ".vtk":
        writer.SetFileTypeToBinary() if binary else writer.SetFileTypeToASCII()
        if version is not None:
            writer.SetFileVersion(version)
    else:
        writer.SetDataModeToBinary() if binary else writer.SetDataModeToAscii()
    writer.Write()
    return len(quads)


def _bits(vtk, n):
    flags = vtk.vtkBitArray()
    flags.SetName("flag")
    for i in range(n):
        flags.InsertNextValue(i % 3 == 0)
    return flags


def _strings(vtk, n):
    labels = vtk.vtkStringArray()
    labels.SetName("label")
    for i in range(n):  # binary length headers of one and two bytes, an empty string
        labels.InsertNextValue("x" * (0 if i == 0 else 5 * i))
    return labels


@pytest.mark.parametrize("binary", [False, True])
@pytest.mark.parametrize("suffix", [".vtk", ".vtu"])
def test_vtk_bit_and_string_arrays(run, tmp_path, suffix, binary):
    """Legacy bit arrays were misread in binary files (a byte each; VTK packs 8) and failed at
    writing after the whole run (meshio writes no booleans); .vtu bit arrays and legacy string
    arrays made the file unreadable. Legacy bit arrays are read and written as 0/1 bytes; .vtu bit
    arrays and string arrays are left out, with a warning naming them."""
    n = _vtk_grid_with(_bits, suffix, binary, tmp_path / f"bits{suffix}")
    code, _, err = run("smooth", tmp_path / f"bits{suffix}", tmp_path / "out.vtu", "-m", "laplace")
    assert code == 0
    out = meshio.read(tmp_path / "out.vtu")
    np.testing.assert_array_equal(out.cell_data["mat"][0], np.arange(n))
    if suffix == ".vtk":
        np.testing.assert_array_equal(out.cell_data["flag"][0], np.arange(n) % 3 == 0)
        assert b'type="UInt8" Name="flag"' in (tmp_path / "out.vtu").read_bytes()
        for target, type_name in (("out.vtk", b" unsigned_char\n"), ("out.msh", None)):
            code, _, err = run("smooth", tmp_path / f"bits{suffix}", tmp_path / target, "-m", "laplace")
            assert code == 0 and "flag" not in err
            flags = meshfile.read(tmp_path / target)[0].cell_data["flag"][0]  # meshio's reader
            # fails on the unsigned_char its own writer writes; VTK's reads it
            np.testing.assert_array_equal(np.ravel(flags), np.arange(n) % 3 == 0)
            assert type_name is None or type_name in (tmp_path / target).read_bytes()
    else:
        assert "bit array(s) flag not read" in err and "flag" not in out.cell_data
    _vtk_grid_with(_strings, suffix, binary, tmp_path / f"strings{suffix}")
    code, _, err = run("smooth", tmp_path / f"strings{suffix}", tmp_path / "out.vtk", "-m", "laplace")
    assert code == 0 and "string array(s) label not read" in err
    np.testing.assert_array_equal(meshio.read(tmp_path / "out.vtk").cell_data["mat"][0], np.arange(n))


def test_data_gmsh_and_abaqus_cannot_hold_is_named_or_fitted(run, tmp_path):
    """Gmsh data arrays take 1, 3 or 9 components: a .vtu with a 2D velocity could not be written
    as .msh at all (an error naming no file). A .vtu's TIME field data vanished from .msh and .inp
    output without a word (they hold physical names only)."""
    points, quads = perturbed_grid(5, amount=0.2, seed=1)
    velocity = np.c_[points[:, 0], -points[:, 1]]
    mesh = meshio.Mesh(points, [("quad", quads)], point_data={"velocity": velocity},
                       cell_data={"rgba": [np.ones((len(quads), 4))], "mat": [np.arange(len(quads))]},
                       field_data={"TIME": np.array([0.5])})
    meshfile.write(tmp_path / "in.vtu", mesh)  # meshio's own writer leaves field data out
    for out in ("out.msh", "out22.msh"):
        extra = ("--out-format", "msh22") if out == "out22.msh" else ()
        code, _, err = run("smooth", tmp_path / "in.vtu", tmp_path / out, "-m", "laplace", *extra)
        warnings = [line for line in err.splitlines() if "warning" in line]
        assert code == 0 and len(warnings) == 1
        for name in ("TIME", "rgba with 4 components", "velocity written with a zero third"):
            assert name in " ".join(err.split())
        back = meshfile.read(tmp_path / out)[0]
        np.testing.assert_array_equal(back.point_data["velocity"], np.c_[velocity, np.zeros(len(points))])
        np.testing.assert_array_equal(back.cell_data["mat"][0], np.arange(len(quads)))
        assert "rgba" not in back.cell_data
    code, _, err = run("smooth", tmp_path / "in.vtu", tmp_path / "out.inp", "-m", "laplace")
    assert code == 0 and "field data TIME" in " ".join(err.split())


@pytest.mark.parametrize("binary", [False, True])
def test_legacy_42_files_with_signed_char_arrays_are_read(run, tmp_path, binary):
    """VTK writes int8 arrays as signed_char, which meshio's 4.2 reader did not know (5.1 did)."""
    def signed(vtk, n):
        values = vtk.vtkSignedCharArray()
        values.SetName("material")
        for i in range(n):
            values.InsertNextValue(i % 5 - 2)
        return values

    n = _vtk_grid_with(signed, ".vtk", binary, tmp_path / "in.vtk", version=42)
    assert b"signed_char" in (tmp_path / "in.vtk").read_bytes()
    code, _, err = run("smooth", tmp_path / "in.vtk", tmp_path / "out.vtu", "-m", "laplace", "-q")
    assert code == 0, err
    np.testing.assert_array_equal(meshio.read(tmp_path / "out.vtu").cell_data["material"][0],
                                  np.arange(n) % 5 - 2)


def _with_attributes(vtk, grid) -> dict[str, np.ndarray]:
    """VTK's legacy attributes on ``grid``, set as attributes (not plain arrays), as ParaView's
    exports carry them: point tensors, normals and texture coordinates, point scalars with their
    own lookup table, cell colour scalars. Returns each array's values as VTK holds them."""
    from vtk.util import numpy_support

    rng = np.random.default_rng(3)
    n_points, n_cells = grid.GetNumberOfPoints(), grid.GetNumberOfCells()
    values = {"stress": rng.random((n_points, 9)), "normal": np.tile([0.0, 0.0, 1.0], (n_points, 1)),
              "uv": rng.random((n_points, 2)), "t": rng.random(n_points),
              "rgb": rng.integers(0, 256, (n_cells, 3)).astype(np.uint8)}
    arrays = {}
    for name, array in values.items():
        arrays[name] = numpy_support.numpy_to_vtk(np.ascontiguousarray(array), deep=1)
        arrays[name].SetName(name)
    points = grid.GetPointData()
    points.SetTensors(arrays["stress"])
    points.SetNormals(arrays["normal"])
    points.SetTCoords(arrays["uv"])
    points.SetScalars(arrays["t"])
    table = vtk.vtkLookupTable()
    table.SetNumberOfTableValues(4)
    table.Build()
    arrays["t"].SetLookupTable(table)
    grid.GetCellData().SetScalars(arrays["rgb"])
    return values


@pytest.mark.parametrize("version", [None, 42])
@pytest.mark.parametrize("binary", [True, False])
def test_legacy_vtk_attributes_are_kept(run, tmp_path, binary, version):
    """Files VTK writes with attributes: NORMALS and TEXTURE_COORDINATES made meshio refuse the
    file, ASCII COLOR_SCALARS lost its place and a binary LOOKUP_TABLE was parsed as text (refused
    too), binary COLOR_SCALARS were dropped without a word, and TENSORS were read as (n, 3, 3),
    which every writer wrote wrong: 3 or 1 components over 9 values, a corrupt file, exit 0 (a
    Gmsh output failed after the run). Every array comes out in every format, a tensor as its 9
    components; the lookup table, a colour map, is named in a warning."""
    vtk = pytest.importorskip("vtk")
    from vtk.util import numpy_support

    grid, quads = _vtk_quad_grid(vtk)
    values = _with_attributes(vtk, grid)
    writer = vtk.vtkUnstructuredGridWriter()
    writer.SetFileName(str(tmp_path / "in.vtk"))
    writer.SetInputData(grid)
    writer.SetFileTypeToBinary() if binary else writer.SetFileTypeToASCII()
    if version is not None:
        writer.SetFileVersion(version)
    writer.Write()
    text = (tmp_path / "in.vtk").read_bytes()
    assert all(word in text for word in (b"TENSORS", b"NORMALS", b"TEXTURE_COORDINATES",
                                         b"COLOR_SCALARS", b"LOOKUP_TABLE"))
    given = meshfile.read(tmp_path / "in.vtk")[0]
    # ASCII holds a colour as a fraction of 255, and VTK's ASCII writer fewer digits than doubles
    close = {"rtol": 0, "atol": 0 if binary else 1e-5}
    for name in ("stress", "normal", "uv", "t"):  # scalars as meshio reads them: (n, 1)
        np.testing.assert_allclose(np.squeeze(given.point_data[name]), values[name], **close)
    rgb = given.cell_data["rgb"][0]  # ASCII: fractions of 255 to 6 digits
    np.testing.assert_allclose(rgb if binary else rgb * 255, values["rgb"], rtol=0,
                               atol=0 if binary else 255 * 1e-6)
    for target in ("out.vtk", "out.vtu", "out.msh"):
        code, _, err = run("smooth", tmp_path / "in.vtk", tmp_path / target, "-m", "laplace")
        assert code == 0, err
        assert "lookup table(s) lookup_table not read" in " ".join(err.split())
        out = meshfile.read(tmp_path / target)[0]
        for name in ("stress", "normal", "uv", "t"):
            want = np.squeeze(given.point_data[name])
            got = np.squeeze(out.point_data[name])  # Gmsh's uv gets a zero third (a warning)
            np.testing.assert_array_equal(got[:, :2] if target == "out.msh" and name == "uv" else got,
                                          want)
        np.testing.assert_array_equal(out.cell_data["rgb"][0], rgb)
    reader = vtk.vtkUnstructuredGridReader()  # VTK itself reads the legacy output's 9 components
    reader.SetFileName(str(tmp_path / "out.vtk"))
    reader.Update()
    stress = reader.GetOutput().GetPointData().GetArray("stress")
    np.testing.assert_array_equal(numpy_support.vtk_to_numpy(stress), given.point_data["stress"])


def test_formats_meshio_only_writes_are_refused_or_read_as_their_format(run, tmp_path):
    """An .svg (meshio writes it, reads none) failed with meshio's words naming the temporary
    copy ("Unknown file format 'svg' of '/tmp/meshsmooth-.../input.svg'"); ``--format vtk42``,
    a writer's version, could not read a legacy VTK file at all."""
    points, quads = perturbed_grid(5, amount=0.2, seed=1)
    meshio.write(tmp_path / "mesh.svg", meshio.Mesh(points, [("quad", quads)]))
    code, out, err = run("quality", tmp_path / "mesh.svg")
    assert code == 2 and out == "" and len(err.splitlines()) == 1
    assert "mesh.svg: cannot read svg files (meshio only writes them)" in err
    assert "meshsmooth-" not in err and "input.svg" not in err
    meshio.write(tmp_path / "mesh.vtk", meshio.Mesh(points, [("quad", quads)]))
    for version in ("vtk42", "vtk51"):
        code, out, _ = run("quality", tmp_path / "mesh.vtk", "--format", version, "--json")
        assert code == 0 and json.loads(out)["elements"] == {"quad": len(quads)}
