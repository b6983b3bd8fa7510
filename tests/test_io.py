"""Round trips per format, byte-identical output, wedge orientation, Abaqus files kept as written,
atomic writes, and property tests of reading and smoothing random small meshes."""

from __future__ import annotations

import json

import meshio
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from meshsmooth_cli import grids, meshfile
from meshsmooth_cli.cells import QUAD
from meshsmooth_cli.smoothing import free_nodes

from .conftest import SAMPLES, perturbed_grid
from .corpus import DATA, INP_HEX_TET, INP_PARTS

WRITERS = [("o22a.msh", ("--out-format", "gmsh22")), ("o41a.msh", ()), ("o.vtk", ()), ("o.vtu", ()),
           ("o.inp", ())]


@pytest.mark.parametrize("source", ["plate_hole_quads.msh", "spike_tfi.vtk", "notch_tfi.inp",
                                    "plate_hole_hexes.vtu"])
@pytest.mark.parametrize(("out", "extra"), WRITERS)
def test_output_is_byte_identical_for_the_same_input(run, tmp_path, source, out, extra):
    first, second = tmp_path / f"1{out}", tmp_path / f"2{out}"
    assert run("smooth", SAMPLES / source, first, "-n", "3", "-q", *extra)[0] == 0
    assert run("smooth", SAMPLES / source, second, "-n", "3", "-q", *extra)[0] == 0
    assert first.read_bytes() == second.read_bytes()
    assert len(meshio.read(first).points) == len(meshio.read(SAMPLES / source).points)


@pytest.mark.parametrize("name", ["gmsh41_bin_saveall.msh", "gmsh41_ascii_groups.msh",
                                  "gmsh22_bin_groups.msh", "gmsh22_ascii_saveall.msh"])
def test_gmsh_variants_keep_tags_names_and_blocks(run, tmp_path, name):
    out = tmp_path / "out.msh"
    assert run("smooth", DATA / name, out, "-q")[0] == 0
    before, after = meshfile.read(DATA / name)[0], meshfile.read(out)[0]
    assert [b.type for b in after.cells] == [b.type for b in before.cells]
    for a, b in zip(after.cells, before.cells, strict=True):
        assert np.array_equal(a.data, b.data)
    for key in ("gmsh:physical", "gmsh:geometrical"):
        for a, b in zip(after.cell_data[key], before.cell_data[key], strict=True):
            assert np.array_equal(a, b)
    assert {k: list(v) for k, v in after.field_data.items()} == \
        {k: list(v) for k, v in before.field_data.items()}
    assert meshfile.gmsh_version(out) == meshfile.gmsh_version(DATA / name)
    if meshfile.gmsh_version(out)[0] == "gmsh":  # 4.1: every physical group of every entity
        for group in before.field_data:          # (curve 1 is in "bottom" and "bottom_and_right")
            assert [len(m) for m in after.cell_sets[group]] == [len(m) for m in before.cell_sets[group]]


def test_msh41_written_from_other_formats_with_several_blocks(run, tmp_path):
    """meshio alone cannot write this ("Specify entity information")."""
    out = tmp_path / "out.msh"
    assert run("smooth", SAMPLES / "plate_hole_hexes.vtu", out, "-q")[0] == 0
    source, result = meshio.read(SAMPLES / "plate_hole_hexes.vtu"), meshio.read(out)
    assert meshfile.gmsh_version(out) == ("gmsh", True)
    assert [len(b.data) for b in result.cells] == [len(b.data) for b in source.cells]
    for a, b in zip(result.cells, source.cells, strict=True):
        assert np.array_equal(a.data, b.data)


@pytest.mark.parametrize("via", [".msh", ".inp", ".vtk", ".vtu"])
def test_wedges_keep_their_orientation(run, tmp_path, via):
    """A wedge VTK calls positive stays positive in Gmsh's and Abaqus's (the same) convention."""
    mid = tmp_path / f"mid{via}"
    back = tmp_path / "back.vtu"
    assert run("smooth", DATA / "vtu_zlib_binary.vtu", mid, "-q")[0] == 0
    assert run("smooth", mid, back, "-q")[0] == 0
    for path in (mid, back):
        mesh = meshfile.read(path)[0]
        (wedge,) = [b.data for b in mesh.cells if b.type == "wedge"]
        p = mesh.points[wedge[0]]
        # bottom (0, 1, 2) counter-clockwise seen from the top (3, 4, 5): positive volume
        normal = np.cross(p[1] - p[0], p[2] - p[0])
        assert normal @ (p[3] - p[0]) > 0
    raw = meshio.read(back)  # meshio's own reading of what meshsmooth wrote matches VTK's file
    assert np.array_equal([b.data for b in raw.cells if b.type == "wedge"][0],
                          [b.data for b in meshio.read(DATA / "vtu_zlib_binary.vtu").cells
                           if b.type == "wedge"][0])


def test_abaqus_to_abaqus_changes_only_moved_node_lines(run, tmp_path):
    src = tmp_path / "parts.inp"
    text = INP_PARTS.replace("5, 1., 1.", "5, 1.3, 0.8").replace(
        "*Part, name=PLATE\n*Node\n1, 0., 0.\n2, 1., 0.\n3, 2., 0.\n4, 0., 1.\n",
        "*Part, name=PLATE\n*Node\n1, 0., 0.\n2, 1., 0.\n3, 2., 0.\n4, 0., 1.\n")
    # a 3 x 3 node plate so that node 5 is interior
    text = text.replace("6, 2., 1.\n*Element, type=CPS4R\n1, 1, 2, 5, 4\n2, 2, 3, 6, 5\n",
                        "6, 2., 1.\n7, 0., 2.\n8, 1., 2.\n9, 2., 2.\n*Element, type=CPS4R\n"
                        "1, 1, 2, 5, 4\n2, 2, 3, 6, 5\n3, 4, 5, 8, 7\n4, 5, 6, 9, 8\n")
    text = text.replace("1, 2, 1\n*End Part", "1, 4, 1\n*End Part")
    src.write_text(text)
    out = tmp_path / "out.inp"
    code, _, err = run("smooth", src, out, "-q", "-m", "laplace", "-n", "50")
    assert code == 0, err
    before, after = text.split("\n"), out.read_text().split("\n")
    changed = [(a, b) for a, b in zip(before, after, strict=True) if a != b]
    assert len(changed) == 1 and changed[0][0] == "5, 1.3, 0.8"
    x, y = (float(v) for v in changed[0][1].split(",")[1:])
    assert abs(x - 1.0) < 1e-6 and abs(y - 1.0) < 1e-6


def _grid_inp(nodes: list[str], extra: str = "") -> str:
    """A 3x3-quad Abaqus grid (nodes 1..16, 4 per row) with the node lines given."""
    quads = [(r * 4 + c + 1, r * 4 + c + 2, r * 4 + c + 6, r * 4 + c + 5) for r in range(3)
             for c in range(3)]
    elements = "\n".join(f"{k + 1}, " + ", ".join(map(str, q)) for k, q in enumerate(quads))
    return "*Node\n" + "\n".join(nodes) + f"\n*Element, type=CPS4\n{elements}\n{extra}"


def _grid_nodes(z: float | None = None, moved: tuple[float, float] = (0.0, 0.0)) -> list[str]:
    lines = []
    for k in range(16):
        x, y = float(k % 4), float(k // 4)
        if k == 5:
            x, y = x + moved[0], y + moved[1]
        lines.append(f"{k + 1}, {x!r}, {y!r}" + ("" if z is None else f", {z!r}"))
    return lines


def test_abaqus_node_fields_as_abaqus_reads_them():
    """An empty field is 0 ("2, , 0.2" was read as (0.2, 0): a valid grid had inverted quads),
    and Fortran exponents (1.0D+00) were refused."""
    from meshsmooth_cli.meshfile import abaqus

    nodes = _grid_nodes()
    nodes[1] = "2, 1.0D+00, "  # y left empty, then a trailing comma
    nodes[4] = "5, , 1.0"
    mesh = abaqus.read(_grid_inp(nodes).encode(), "t.inp")
    np.testing.assert_array_equal(mesh.points[[1, 4], :2], [[1.0, 0.0], [0.0, 1.0]])


def test_abaqus_sets_parts_and_springs_as_abaqus_reads_them():
    """generate lines without an increment were refused; part and instance names are case-
    insensitive and *EndPart is *End Part (both were refused); the element ids of a block of
    unknown elements (springs) were held fixed as if they were nodes."""
    from meshsmooth_cli.meshfile import abaqus

    springs = "*Element, type=SPRINGA\n100, 1, 4\n6, 13, 16\n*Nset, nset=all, generate\n1, 16\n"
    text = _grid_inp(_grid_nodes(), springs).replace("*Node", "*Part, name=Plate\n*Node")
    text += ("*EndPart\n*Assembly, name=A\n*Instance, name=P-1, part=PLATE\n*EndInstance\n"
             "*Nset, nset=corner, instance=p-1\n1\n*End Assembly\n")
    mesh = abaqus.read(text.encode(), "t.inp")
    assert len(mesh.points) == 16 and len(mesh.point_sets["Plate.all"]) == 16
    np.testing.assert_array_equal(mesh.point_sets["corner"], [0])
    pinned = mesh.info[meshfile.errors.PINNED_KEY]
    assert sorted(pinned.tolist()) == [0, 3, 12, 15]  # node 6 (an element id) is free


def test_abaqus_sets_of_elements_of_unknown_types(run, tmp_path):
    """An *Elset naming springs (a type meshsmooth does not read) was refused: "refers to element
    10, which is not defined". The set keeps its quads; the .inp output keeps the whole file but
    for the moved node, and a set naming an element that no block defines is still refused."""
    springs = ("*Element, type=SPRING1\n100, 1\n101, 4\n*Element, type=CONN3D2\n102, 1,\n4\n"
               "*Elset, elset=Grounds\n100, 101, 102, 1\n")
    (tmp_path / "in.inp").write_text(_grid_inp(_grid_nodes(), springs))
    mesh = meshfile.read(tmp_path / "in.inp")[0]
    assert [len(v) for v in mesh.cell_sets["Grounds"]] == [1]
    code, _, err = run("smooth", tmp_path / "in.inp", tmp_path / "out.inp", "-m", "laplace", "-q")
    assert code == 0, err
    given, written = ((tmp_path / f).read_text().splitlines() for f in ("in.inp", "out.inp"))
    assert len(given) == len(written) and "100, 101, 102, 1" in written
    (tmp_path / "bad.inp").write_text(_grid_inp(_grid_nodes(), springs.replace("102, 1\n", "103\n")))
    code, _, err = run("smooth", tmp_path / "bad.inp", tmp_path / "bad_out.inp", "-q")
    assert code == 2 and "refers to element 103, which is not defined" in err


def test_abaqus_beams_connectors_and_instance_labels_as_abaqus_reads_them():
    """Element data is cut per line (a B31's optional orientation node made 3 beams 4 made-up
    lines, its node moved); assembly-level connectors and sets name instance members as
    ``INSTANCE.LABEL`` ("'P-1.43' is not an integer"); an empty *Element block adds nothing
    (it was refused)."""
    from meshsmooth_cli.meshfile import abaqus

    beams = "*Element, type=B31, elset=STIFF\n20, 5, 6, 16\n21, 6, 7, 16\n22, 9, 10\n"
    text = _grid_inp(_grid_nodes(), beams + "*Element, type=S4R\n").replace(
        "*Node", "*Part, name=Plate\n*Node")
    text += ("*EndPart\n*Assembly, name=A\n*Instance, name=P-1, part=Plate\n*EndInstance\n"
             "*Element, type=CONN3D2, elset=Wire\n1, P-1.6, P-1.11\n"
             "*Nset, nset=Tip\nP-1.6, P-1.11\n*Elset, elset=Beams\nP-1.STIFF\n*End Assembly\n")
    mesh = abaqus.read(text.encode(), "t.inp")
    lines = [b.data.tolist() for b in mesh.cells if b.type == "line"]
    assert lines == [[[4, 5], [5, 6], [8, 9]]] and [b.type for b in mesh.cells] == ["quad", "line"]
    pinned = mesh.info[meshfile.errors.PINNED_KEY].tolist()
    assert 15 in pinned and {5, 10} <= set(pinned)  # orientation node, connector's nodes
    assert sorted(mesh.point_sets["Tip"].tolist()) == [5, 10]
    assert [len(v) for v in mesh.cell_sets["Beams"]] == [0, 3]
    # lines ending in a comma after a whole element each, and an empty block's set named later
    trailing = text.replace("20, 5, 6, 16\n21, 6, 7, 16\n22, 9, 10", "20, 5, 6,\n21, 6, 7,\n22, 9, 10")
    trailing = trailing.replace("*Element, type=S4R\n", "*Element, type=S4R, elset=None\n"
                                "*Elset, elset=Later\nNONE, STIFF\n")
    mesh = abaqus.read(trailing.encode(), "t.inp")
    assert [b.data.tolist() for b in mesh.cells if b.type == "line"] == [[[4, 5], [5, 6], [8, 9]]]
    assert [len(v) for v in mesh.cell_sets["Plate.Later"]] == [0, 3]
    # orientation nodes on lines ending in a comma (cut by 3 values: four made-up beams), and an
    # orientation node on the next line
    for beam_lines in ("20, 5, 6, 16,\n21, 6, 7, 16,\n22, 9, 10", "20, 5, 6,\n16\n21, 6, 7, 16\n22, 9, 10",
                       "20, 5, 6, 16\n21, 6, 7, 16\n22, 9, 10,"):  # the last: no orientation node
        mesh = abaqus.read(text.replace("20, 5, 6, 16\n21, 6, 7, 16\n22, 9, 10", beam_lines).encode(),
                           "t.inp")
        assert [b.data.tolist() for b in mesh.cells if b.type == "line"] == [[[4, 5], [5, 6], [8, 9]]]
        assert 15 in mesh.info[meshfile.errors.PINNED_KEY].tolist()
    for bad, message in (("20, 5, 6, 16, 17", "has 4 nodes; the type takes 2"),
                         ("22, 9", "the data ends inside an element")):
        with pytest.raises(meshfile.MeshFileError, match=message):
            abaqus.read(text.replace("20, 5, 6, 16" if "17" in bad else "22, 9, 10", bad).encode(),
                        "t.inp")


def test_abaqus_rewrite_keeps_a_new_z_and_refuses_generated_meshes(run, tmp_path):
    """A node line without z (Abaqus's 0) lost its new z when the node moved in z; *ELGEN and
    the like were skipped, so another mesh was measured (1 quad for 30)."""
    from meshsmooth_cli.meshfile import abaqus

    nodes = _grid_nodes()
    text = _grid_inp(nodes)
    (tmp_path / "in.inp").write_text(text)
    mesh, _ = meshfile.read(tmp_path / "in.inp")
    points = np.array(mesh.points)
    points[5, 2] = 0.25
    out = abaqus.rewrite(meshfile.source_of(mesh), points).decode().split("\n")
    assert [float(v) for v in out[6].split(",")[1:]] == [1.0, 1.0, 0.25]
    assert out[7] == nodes[6]  # unmoved lines stay as they were
    (tmp_path / "gen.inp").write_text(text + "*ELGEN, elset=more\n1, 3, 1, 1\n")
    code, _, err = run("quality", tmp_path / "gen.inp")
    assert code == 2 and "*ELGEN is not supported" in err


def test_abaqus_reading_types_parts_and_sets():
    from meshsmooth_cli.meshfile import abaqus

    mesh = abaqus.read(INP_PARTS.encode(), "parts.inp")
    assert [(b.type, len(b.data)) for b in mesh.cells] == [("quad", 2), ("quad", 1)]
    assert len(mesh.points) == 10  # each part has its own node ids
    assert list(mesh.point_sets["FIXED"]) == [0, 3]
    assert [list(v) for v in mesh.cell_sets["PLATE.ALL"]] == [[0, 1], []]
    mesh = abaqus.read(INP_HEX_TET.encode(), "hex.inp")
    assert [b.type for b in mesh.cells] == ["hexahedron", "tetra"]
    for name, expected in [("CPE4", "quad"), ("cax4r", "quad"), ("CPS4R", "quad"), ("S4R5", "quad"),
                           ("C3D8RH", "hexahedron"), ("C3D4H", "tetra"), ("C3D20R", "hexahedron20"),
                           ("B33", "line"), ("SPRING2", None)]:
        assert abaqus.meshio_type(name) == expected


def test_abaqus_set_names_ignore_case_as_abaqus_does():
    """A set named in another set's data in other letters (PLATE for Plate) came out empty, and
    TOP and Top were two sets."""
    from meshsmooth_cli.meshfile import abaqus

    text = INP_PARTS.replace("*End Assembly", "*Nset, nset=fixed, instance=PLATE-1\n2\n"
                             "*Nset, nset=Both\nFixed\n*End Assembly")
    mesh = abaqus.read(text.encode(), "parts.inp")
    assert list(mesh.point_sets["FIXED"]) == [0, 1, 3] and "fixed" not in mesh.point_sets
    assert list(mesh.point_sets["Both"]) == [0, 1, 3]


def test_abaqus_writer_uses_plain_types_and_physical_groups(run, tmp_path):
    out = tmp_path / "out.inp"
    assert run("smooth", SAMPLES / "plate_hole_quads.msh", out, "-q")[0] == 0
    text = out.read_text()
    assert "type=CPS4" in text and "CAX4P" not in text
    source = meshio.read(SAMPLES / "plate_hole_quads.msh")
    for name in source.field_data:
        assert f"*Elset, elset={name}" in text
    out3 = tmp_path / "hex.inp"
    assert run("smooth", SAMPLES / "plate_hole_hexes.vtu", out3, "-q")[0] == 0
    assert "type=C3D8\n" in out3.read_text()


def test_abaqus_set_names_are_safe_and_written_once():
    """Physical groups came out twice (meshio's cell set under the raw name, the group under a
    safe one), and "left wall" unquoted, which Abaqus reads as "leftwall"."""
    from meshsmooth_cli.meshfile import abaqus

    points, quads = grids.rectangle(4, 3, (3.0, 2.0))
    lines = np.array([[0, 1], [1, 2], [4, 5]])
    mesh = meshio.Mesh(points, [("line", lines[:2]), ("line", lines[2:]), ("quad", quads)],
                       cell_data={"gmsh:physical": [np.full(2, 1), np.full(1, 2), np.full(len(quads), 3)]},
                       field_data={"left wall": np.array([1, 1]), "left_wall": np.array([2, 1]),
                                   "1st domain": np.array([3, 2])},
                       cell_sets={"left wall": [np.arange(2), np.arange(0), np.arange(0)],
                                  "left_wall": [np.arange(0), np.arange(1), np.arange(0)],
                                  "1st domain": [np.arange(0), np.arange(0), np.arange(len(quads))]},
                       point_sets={"my nodes": np.array([0, 3])})
    text = abaqus.write_text(mesh)
    sets = [line for line in text.splitlines() if line.startswith(("*Elset", "*Nset"))]
    assert sets == ["*Elset, elset=left_wall", "*Elset, elset=left_wall_2",
                    "*Elset, elset=1st_domain", "*Nset, nset=my_nodes"]
    after = text.splitlines()
    assert after[after.index("*Elset, elset=left_wall_2") + 1] == "1, 2"  # "left wall"'s lines


def test_gmsh_physical_points_become_abaqus_node_sets(run, tmp_path):
    """Abaqus has no point element: a .msh with a physical point failed to write as .inp (exit 2,
    "no element for meshio's 'vertex'"). Its vertex cells are node sets now, named as the group."""
    points, quads = grids.rectangle(4, 3, (3.0, 2.0))
    blocks = [("vertex", np.array([[0], [3]])), ("line", np.array([[0, 1], [1, 2]])), ("quad", quads)]
    tags = [np.array([1, 1]), np.array([2, 2]), np.full(len(quads), 3)]
    meshio.write(tmp_path / "in.msh", meshio.Mesh(
        points, blocks, cell_data={"gmsh:physical": tags, "gmsh:geometrical": tags},
        field_data={"corners": np.array([1, 0]), "bottom": np.array([2, 1]),
                    "plate": np.array([3, 2])}), file_format="gmsh22", binary=False)
    code, _, err = run("smooth", tmp_path / "in.msh", tmp_path / "out.inp", "-m", "laplace")
    assert code == 0 and "2 vertex cell(s) not written as elements" in " ".join(err.split())
    assert err.count("warning:") == 1  # one line for what the output lacks (it was two)
    out = meshio.read(tmp_path / "out.inp")
    np.testing.assert_array_equal(out.point_sets["corners"], [0, 3])
    assert [b.type for b in out.cells] == ["line", "quad"]
    assert sorted(out.cell_sets) == ["bottom", "plate"]


def test_abaqus_set_names_are_distinct_without_case_and_80_long():
    """Abaqus ignores case in names ("Left" and "LEFT" were written as two sets, one for it) and
    takes 80 characters."""
    from meshsmooth_cli.meshfile import abaqus

    points, quads = grids.rectangle(3, 3, (2.0, 2.0))
    names = ["Left", "LEFT", "x" * 90, "x" * 85]
    mesh = meshio.Mesh(points, [("quad", quads)],
                       cell_sets={name: [np.array([k % 4])] for k, name in enumerate(names)})
    written = [line.split("=", 1)[1] for line in abaqus.write_text(mesh).splitlines()
               if line.startswith("*Elset")]
    assert written == ["Left", "LEFT_2", "x" * 80, "x" * 78 + "_2"]


def test_cross_format_loss_is_one_warning_line(run, tmp_path):
    code, _, err = run("smooth", SAMPLES / "plate_hole_quads.msh", tmp_path / "o.inp")
    assert code == 0
    lines = [line for line in err.splitlines() if "warning" in line]
    assert len(lines) == 1 and "cannot hold" in lines[0]


def test_writers_do_not_modify_the_mesh_given(tmp_path):
    mesh, _ = meshfile.read(DATA / "gmsh41_ascii_groups.msh")
    cells = [b.data.copy() for b in mesh.cells]
    data = {k: [v.copy() for v in vs] for k, vs in mesh.cell_data.items()}
    sets = set(mesh.cell_sets)
    for suffix in (".vtk", ".vtu", ".inp", ".msh"):
        meshfile.write(tmp_path / f"o{suffix}", mesh)
    assert all(np.array_equal(a.data, b) for a, b in zip(mesh.cells, cells, strict=True))
    assert set(mesh.cell_data) == set(data) and set(mesh.cell_sets) == sets


def test_unwritable_output_leaves_nothing(run, tmp_path, quad_file):
    """Root may write anywhere, so the unwritable place is below a file, not a locked folder."""
    code, _, err = run("smooth", quad_file, quad_file / "o.vtu")
    assert code == 2 and err.count("\n") == 1
    with pytest.raises(meshfile.MeshFileError):  # a failing writer: its temporary file goes too
        meshfile.write(tmp_path / "o.inp", meshio.Mesh(np.eye(3), [("polygon", np.array([[0, 1, 2]]))]))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["grid.vtu"]


def _random_mesh(nx, ny, seed, amount):
    points, quads = perturbed_grid(nx, ny, amount, seed)
    return meshio.Mesh(points, [("quad", quads)]), points, quads


@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(nx=st.integers(3, 7), ny=st.integers(3, 7), seed=st.integers(0, 10**6),
       amount=st.floats(0.0, 0.45), suffix=st.sampled_from([".msh", ".vtk", ".vtu", ".inp"]))
def test_reading_and_smoothing_random_meshes(run, tmp_path_factory, nx, ny, seed, amount, suffix):
    directory = tmp_path_factory.mktemp("prop")
    mesh, points, quads = _random_mesh(nx, ny, seed, amount)
    inp = directory / f"in{suffix}"
    meshfile.write(inp, mesh)
    em = meshfile.load(inp)
    assert np.array_equal(em.points, points) and np.array_equal(em.elements, quads)
    outs = [directory / f"out{k}{suffix}" for k in range(2)]
    for out in outs:
        code, _, err = run("smooth", inp, out, "-n", "4", "-q")
        assert code == 0, err
    assert outs[0].read_bytes() == outs[1].read_bytes()  # deterministic
    smoothed = meshfile.load(outs[0]).points
    assert np.isfinite(smoothed).all()
    free, _ = free_nodes(quads, QUAD, np.zeros(len(points), bool))
    assert np.array_equal(smoothed[~free], points[~free])  # boundary fixed, bit for bit


def test_binary_legacy_vtk_without_final_newline_reads(run, tmp_path):
    """Gmsh writes binary legacy VTK files that end right after the last array."""
    points, quads = grids.rectangle(5, 4)
    path = tmp_path / "gmsh_style.vtk"
    meshio.write(path, meshio.Mesh(points, [("quad", quads)],
                                   cell_data={"CellEntityIds": [np.arange(12, dtype=np.int32)]}),
                 binary=True)
    path.write_bytes(path.read_bytes().rstrip(b"\n"))
    code, out, err = run("quality", path, "--json")
    assert code == 0, err
    assert json.loads(out)["elements"] == {"quad": 12}


@pytest.mark.parametrize("name", ["gmsh41_bin_groups.msh", "gmsh22_ascii_groups.msh",
                                  "tangled/plate_hole_hexes.msh"])
def test_smoothing_leaves_the_read_points_as_they_were(name):
    """The reader hands one points array to the mesh, its source and the smoothers (no copies):
    no method may write into it."""
    from pathlib import Path

    from meshsmooth_cli.smoothing import smooth_mesh

    em = meshfile.load(Path(__file__).resolve().parent / "data" / name)
    source = meshfile.source_of(em.source)
    before = em.points.copy()
    for method, exact in [("laplace", False), ("parallelogram", True), ("untangle", False),
                          ("auto", False)]:
        result = smooth_mesh(em.points, em.elements, em.kind, em.constrained, method, 3, None, exact)
        assert result.points is not em.points
        assert np.array_equal(em.points, before), method
        read = np.asarray(em.source.points)
        assert np.array_equal(read, before[:, :read.shape[1]]), method
        if source.file_format.startswith("gmsh"):  # the array the rewrite checks the file against
            assert np.array_equal(source.nodes, before), method
    assert em.points.flags.c_contiguous  # msh 2.2 text: meshio's strided view is made compact


def test_a_reader_that_needs_a_missing_package_says_which(tmp_path, monkeypatch):
    """meshio's Exodus reader imports netCDF4 when it reads: the error names the package and
    how to install it."""
    import builtins

    real_import = builtins.__import__

    def without_netcdf(name, *args, **kwargs):
        if name == "netCDF4":
            raise ModuleNotFoundError("No module named 'netCDF4'", name="netCDF4")
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", without_netcdf)
    path = tmp_path / "mesh.exo"
    path.write_bytes(b"CDF\x01" + bytes(200))
    with pytest.raises(meshfile.MeshFileError, match=r"needs the netCDF4 package \(pip install netCDF4\)"):
        meshfile.load(path)


@pytest.mark.parametrize("name, version, header", [("gmsh41_ascii_groups.msh", "msh22", b"2.2 0 8"),
                                                   ("gmsh22_bin_groups.msh", "msh41", b"4.1 1 8")])
def test_another_gmsh_version_keeps_the_encoding(run, tmp_path, name, version, header):
    """--out-format msh22 of an ASCII 4.1 file wrote binary 2.2."""
    out = tmp_path / "out.msh"
    assert run("smooth", DATA / name, out, "-m", "laplace", "-q", "--out-format", version)[0] == 0
    assert out.read_bytes().split(b"\n")[1].strip() == header


def test_abaqus_elements_of_unknown_types_are_named_where_they_are_left_out(run, tmp_path):
    """SPRING2 elements vanished from .vtu output while the warning said they were kept."""
    (tmp_path / "in.inp").write_text(INP_HEX_TET)
    code, _, err = run("smooth", tmp_path / "in.inp", tmp_path / "out.vtu", "-m", "laplace")
    text = " ".join(err.split())
    assert code == 0 and "its SPRING2 elements" in text and "were kept" not in text
    code, _, err = run("smooth", tmp_path / "in.inp", tmp_path / "out.inp", "-m", "laplace")
    assert code == 0 and "SPRING2" in (tmp_path / "out.inp").read_text()


def test_a_non_finite_coordinate_is_named_by_the_file_node_number(run, tmp_path):
    """The error named the node by its 0-based place, not the tag a Gmsh user looks for."""
    text = (DATA / "gmsh22_ascii_renumbered.msh").read_text()
    line = text.split("$Nodes\n")[1].split("\n")[3]
    tag = line.split()[0]
    (tmp_path / "nan.msh").write_text(text.replace(f"\n{line}\n", f"\n{tag} nan 0 0\n", 1))
    code, _, err = run("quality", tmp_path / "nan.msh")
    assert code == 2 and f"the first is node {tag})" in err


def test_patching_restores_meshio_after_an_error():
    """The read/write fixes of meshio's attributes and tables last for one call, even one that fails."""
    from types import SimpleNamespace

    from meshsmooth_cli.meshfile import patching

    owner, table = SimpleNamespace(f=len), {"a": 1}
    with pytest.raises(RuntimeError), patching.attribute(owner, "f", max), \
            patching.entries(table, {"a": 2, "b": 3}):
        assert owner.f is max and table == {"a": 2, "b": 3}
        raise RuntimeError
    assert owner.f is len and table == {"a": 1}


def test_a_signal_between_a_report_and_its_output_waits_for_both_renames(tmp_path, monkeypatch):
    """A SIGTERM after the report's rename and before OUT's left a report of an OUT never
    written; holding signals through the whole before_commit held them while a picture was
    drawn. Now only the renames hold them: a signal during the picture ends the run at once."""
    import os

    from meshsmooth_cli.meshfile import scratch, writing

    real_replace = os.replace

    def replace(source, target):
        real_replace(source, target)
        if str(target).endswith("report.json"):
            scratch.interrupt(KeyboardInterrupt())  # the signal, with the report in place

    monkeypatch.setattr(os, "replace", replace)
    out, report = tmp_path / "out.msh", tmp_path / "report.json"
    with pytest.raises(KeyboardInterrupt):
        writing.write_atomically(out, lambda f: f.write(b"mesh"), before_commit=lambda: (
            writing.write_atomically(report, lambda f: f.write(b"{}"))))
    assert out.read_bytes() == b"mesh" and report.read_bytes() == b"{}"

    def picture():
        scratch.interrupt(KeyboardInterrupt())  # nothing renamed yet: raised here and now

    late = tmp_path / "late.msh"
    with pytest.raises(KeyboardInterrupt):
        writing.write_atomically(late, lambda f: f.write(b"mesh"), before_commit=picture)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.msh", "report.json"]


def test_one_quad_block_is_used_as_it_is_and_a_read_only_one_is_copied():
    """A file's single block of int64 quads is the elements' array (no second copy of the
    table); a read-only block (a reader's frombuffer) is copied, so that what the kernels get
    is writable, as every run's is."""
    points, quads = grids.rectangle(5, 4, (4.0, 3.0))
    own = meshfile.extract(meshio.Mesh(points, [("quad", quads)]))
    assert own.elements is own.source.cells[0].data
    frozen = np.frombuffer(quads.tobytes(), dtype=np.int64).reshape(quads.shape)
    copied = meshfile.extract(meshio.Mesh(points, [("quad", frozen)]))
    assert copied.elements.flags.writeable and np.array_equal(copied.elements, quads)
