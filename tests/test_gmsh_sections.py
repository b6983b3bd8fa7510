"""Gmsh sections meshio 5.3.5 misreads: ``$ElementData`` (msh 2.2 always failed, and so did a
view of some elements only), ``$PartitionedEntities`` (partitioned msh 4.1 failed) and large node
tags (meshio's tag tables span the largest tag: 37 GiB for 16 nodes tagged from 5e9)."""

from __future__ import annotations

import tracemalloc
from pathlib import Path

import numpy as np
import pytest

from meshsmooth_cli import meshfile
from meshsmooth_cli.meshfile.errors import MeshFileError
from meshsmooth_cli.meshfile.gmsh import tag_finder

DATA = Path(__file__).resolve().parent / "data"

# a 4 x 4 node grid: 9 quads, their inner nodes moved, and 3 lines along the bottom
XY = np.array([(i / 3, j / 3) for j in range(4) for i in range(4)])
XY[[5, 6, 9, 10]] += [(-0.04, 0.05), (0.04, 0.05), (-0.04, 0.05), (0.04, 0.05)]
QUADS = np.array([(j * 4 + i, j * 4 + i + 1, j * 4 + i + 5, j * 4 + i + 4)
                  for j in range(3) for i in range(3)])
LINES = np.array([(0, 1), (1, 2), (2, 3)])
ELEMENT_TAGS = np.array([907, 5, 312, 44, 1000, 6, 71, 23, 8, 600, 11, 402])  # lines, then quads


def _values(tags) -> np.ndarray:
    return 0.5 * np.asarray(tags, dtype=float) + 1


def _element_data(tags, binary: bool) -> bytes:
    head = f'$ElementData\n1\n"E"\n1\n0.0\n3\n0\n1\n{len(tags)}\n'.encode()
    if binary:
        rows = np.zeros(len(tags), dtype=[("tag", "<i4"), ("value", "<f8")])
        rows["tag"], rows["value"] = tags, _values(tags)
        return head + rows.tobytes() + b"\n$EndElementData\n"
    body = "".join(f"{t} {v!r}\n" for t, v in zip(tags, _values(tags).tolist(), strict=True))
    return head + body.encode() + b"$EndElementData\n"


def _msh22(binary: bool, node_base: int = 1, data: bytes = b"", line_tags: int = 2) -> bytes:
    """msh 2.2 of the grid, its lines with ``line_tags`` tags (physical, elementary: 1 each), its
    quads with 2."""
    node_tags = node_base + np.arange(16)
    xyz = np.column_stack([XY, np.zeros(16)])
    elements = [(1, LINES, ELEMENT_TAGS[:3]), (3, QUADS, ELEMENT_TAGS[3:])]
    if binary:
        nodes = np.zeros(16, dtype=[("tag", "<i4"), ("x", "<f8", (3,))])
        nodes["tag"], nodes["x"] = node_tags, xyz
        out = b"$MeshFormat\n2.2 1 8\n" + np.int32(1).tobytes() + b"\n$EndMeshFormat\n"
        out += b"$Nodes\n16\n" + nodes.tobytes() + b"\n$EndNodes\n$Elements\n12\n"
        for kind, nodes_of, tags in elements:
            count = line_tags if kind == 1 else 2
            rows = np.column_stack([tags, np.ones((len(tags), count), int), node_tags[nodes_of]])
            out += np.array([kind, len(tags), count], "<i4").tobytes() + rows.astype("<i4").tobytes()
        return out + b"\n$EndElements\n" + data
    text = "$MeshFormat\n2.2 0 8\n$EndMeshFormat\n$Nodes\n16\n"
    text += "".join(f"{t} {x!r} {y!r} 0\n" for t, (x, y) in zip(node_tags, XY.tolist(), strict=True))
    text += "$EndNodes\n$Elements\n12\n"
    for kind, nodes_of, tags in elements:
        count = line_tags if kind == 1 else 2
        text += "".join(f"{t} {kind} {count} {'1 ' * count}{' '.join(map(str, node_tags[n]))}\n"
                        for t, n in zip(tags, nodes_of, strict=True))
    return (text + "$EndElements\n").encode() + data


def _msh41(node_base: int = 1, data: bytes = b"", element_nodes=None) -> bytes:
    """ASCII msh 4.1 without $Entities (meshio and Gmsh take that)."""
    node_tags = node_base + np.arange(16)
    nodes = node_tags[np.concatenate([LINES.ravel(), QUADS.ravel()])] if element_nodes is None \
        else np.asarray(element_nodes)
    lines, quads = nodes[:6].reshape(3, 2), nodes[6:].reshape(9, 4)
    text = f"$MeshFormat\n4.1 0 8\n$EndMeshFormat\n$Nodes\n1 16 {node_tags[0]} {node_tags[-1]}\n"
    text += "2 1 0 16\n" + "".join(f"{t}\n" for t in node_tags)
    text += "".join(f"{x!r} {y!r} 0\n" for x, y in XY.tolist()) + "$EndNodes\n"
    text += f"$Elements\n2 12 {ELEMENT_TAGS.min()} {ELEMENT_TAGS.max()}\n1 1 1 3\n"
    text += "".join(f"{t} {' '.join(map(str, n))}\n" for t, n in zip(ELEMENT_TAGS[:3], lines, strict=True))
    text += "2 1 3 9\n"
    text += "".join(f"{t} {' '.join(map(str, n))}\n" for t, n in zip(ELEMENT_TAGS[3:], quads, strict=True))
    return (text + "$EndElements\n").encode() + data


def _after_nodes(data: bytes) -> bytes:
    return data[data.index(b"$EndNodes"):]


def _by_block(mesh, name: str) -> list[np.ndarray]:
    return [np.asarray(v) for v in mesh.cell_data[name]]


@pytest.mark.parametrize("binary", [False, True])
def test_msh22_element_data_goes_to_the_element_of_its_tag_and_is_kept(run, tmp_path, binary):
    rows = np.random.default_rng(0).permutation(ELEMENT_TAGS)  # not in element order
    path = tmp_path / "in.msh"
    path.write_bytes(_msh22(binary, data=_element_data(rows, binary)))
    mesh, warnings = meshfile.read(path)
    assert warnings == []
    values = _by_block(mesh, "E")
    assert np.array_equal(values[0], _values(ELEMENT_TAGS[:3]))
    assert np.array_equal(values[1], _values(ELEMENT_TAGS[3:]))
    out = tmp_path / "out.msh"
    assert run("smooth", path, out, "-q")[0] == 0
    assert b"$ElementData" in out.read_bytes()
    assert _after_nodes(out.read_bytes()) == _after_nodes(path.read_bytes())
    assert not np.array_equal(meshfile.read(out)[0].points, mesh.points)  # it did smooth


@pytest.mark.parametrize("line_tags", [0, 1])
@pytest.mark.parametrize("binary", [False, True])
def test_msh22_elements_with_fewer_tags_than_others_are_read(run, tmp_path, binary, line_tags):
    """Elements without tags (or with the physical one only) beside elements with both: Gmsh reads
    such a file; meshio refused it ("Incompatible cell data": a tag array per cell type from the
    elements that had one). A missing tag is 0, Gmsh's "no tag"."""
    (tmp_path / "in.msh").write_bytes(_msh22(binary, line_tags=line_tags))
    mesh = meshfile.read(tmp_path / "in.msh")[0]
    tags = {b.type: data for b, data in zip(mesh.cells, mesh.cell_data["gmsh:physical"], strict=True)}
    np.testing.assert_array_equal(tags["line"], [line_tags and 1] * 3)
    np.testing.assert_array_equal(tags["quad"], [1] * 9)
    for out in ("out.msh", "out.vtu"):
        code, _, err = run("smooth", tmp_path / "in.msh", tmp_path / out, "-m", "laplace", "-q")
        assert code == 0, err
    assert meshfile.read(tmp_path / "out.msh")[0].cells[0].data.shape == (3, 2)


def test_element_data_of_some_elements_is_placed_by_tag(tmp_path):
    """Gmsh writes views of the 2D elements only, and keeps rows of elements not in the file."""
    rows = np.concatenate([ELEMENT_TAGS[3:][::-1], [12345]])
    path = tmp_path / "quads.msh"
    path.write_bytes(_msh41(data=_element_data(rows, binary=False)))
    mesh, warnings = meshfile.read(path)
    lines, quads = _by_block(mesh, "E")
    assert np.isnan(lines).all() and np.array_equal(quads, _values(ELEMENT_TAGS[3:]))
    assert warnings == ["$ElementData 'E': covers 9 of 12 elements (others NaN); "
                        "1 row(s) of absent elements ignored"]


@pytest.mark.parametrize("rows", [[5, 5, 44], [777, 778]])
def test_element_data_that_fits_no_element_is_skipped_with_a_warning(tmp_path, rows):
    path = tmp_path / "bad.msh"
    path.write_bytes(_msh22(False, data=_element_data(np.array(rows), binary=False)))
    mesh, warnings = meshfile.read(path)
    assert "E" not in mesh.cell_data
    assert len(warnings) == 1 and warnings[0].startswith("$ElementData 'E'") and "not read" in warnings[0]


def test_large_node_tags_take_memory_in_proportion_to_the_mesh(tmp_path):
    files = {"41.msh": _msh41(node_base=5_000_000_001), "22.msh": _msh22(False, 2_000_000_000),
             "22b.msh": _msh22(True, 2_000_000_000)}
    for name, data in files.items():
        (tmp_path / name).write_bytes(data)
        tracemalloc.start()
        try:
            mesh, _ = meshfile.read(tmp_path / name)
            peak = tracemalloc.get_traced_memory()[1]
        finally:
            tracemalloc.stop()
        assert peak < 20e6, name
        assert np.array_equal(mesh.points[:, :2], XY)
        assert np.array_equal(mesh.cells[1].data, QUADS), name


def test_tag_finder_dense_and_sorted_agree():
    rng = np.random.default_rng(1)
    for top in (50, 10**12):
        tags = rng.choice(top, 40, replace=False) + 1
        wanted = np.concatenate([tags, [0, -3, top + 5], rng.integers(-5, top + 10, 200)])
        expected = np.array([list(tags).index(w) if w in tags else -1 for w in wanted])
        assert np.array_equal(tag_finder(tags)(wanted), expected)


def test_element_node_tags_that_no_node_has(tmp_path):
    base = 5_000_000_001
    nodes = base + np.concatenate([LINES.ravel(), QUADS.ravel()])
    for change, said in ((base + 99, "node tag 5000000100, which does not exist"),
                         (0, "node tag 0 or below")):
        path = tmp_path / "bad.msh"
        path.write_bytes(_msh41(base, element_nodes=np.where(nodes == base + 5, change, nodes)))
        with pytest.raises(MeshFileError, match=said):
            meshfile.read(path)
    gap = _msh41(base).replace(f"\n{base + 7}\n".encode(), f"\n{base + 70}\n".encode())
    (tmp_path / "gap.msh").write_bytes(gap)  # tag base + 7 is in a gap of the node tags
    with pytest.raises(MeshFileError, match="outside"):
        meshfile.load(tmp_path / "gap.msh")


def _partitioned(path: Path, binary: bool, groups: bool) -> Path:
    gmsh = pytest.importorskip("gmsh")  # in the test extra
    gmsh.initialize(readConfigFiles=False)
    try:
        gmsh.option.setNumber("General.Verbosity", 1)
        gmsh.model.occ.addRectangle(0, 0, 0, 2, 1)
        gmsh.model.occ.synchronize()
        gmsh.option.setNumber("Mesh.MeshSizeMax", 0.25)
        gmsh.model.mesh.setRecombine(2, 1)
        if groups:
            gmsh.model.addPhysicalGroup(2, [1], 7, name="domain")
            gmsh.model.addPhysicalGroup(1, [1, 2], 8, name="wall")
        gmsh.model.mesh.generate(2)
        gmsh.model.mesh.partition(3)
        gmsh.option.setNumber("Mesh.Binary", int(binary))
        gmsh.write(str(path))
    finally:
        gmsh.finalize()
    return path


@pytest.mark.parametrize("binary", [False, True])
@pytest.mark.parametrize("groups", [False, True])
def test_partitioned_msh41_is_read_smoothed_and_kept(run, tmp_path, binary, groups):
    path = _partitioned(tmp_path / "in.msh", binary, groups)
    assert b"$PartitionedEntities" in path.read_bytes()
    mesh, _ = meshfile.read(path)
    quads = [k for k, block in enumerate(mesh.cells) if block.type == "quad"]
    assert len(quads) == 3 and sum(len(mesh.cells[k].data) for k in quads) == 69
    if groups:  # the partitioned entities' physical groups
        assert all(set(mesh.cell_data["gmsh:physical"][k]) == {7} for k in quads)
        assert sum(len(mesh.cell_sets["domain"][k]) for k in quads) == 69
    out = tmp_path / "out.msh"
    assert run("smooth", path, out, "-q")[0] == 0
    data, result = path.read_bytes(), out.read_bytes()
    assert result[:result.index(b"$Nodes")] == data[:data.index(b"$Nodes")]
    assert _after_nodes(result) == _after_nodes(data)
    assert not np.array_equal(meshfile.read(out)[0].points, mesh.points)


def test_sections_meshio_does_not_read_are_named_when_meshio_writes(run, tmp_path):
    """$ElementNodeData views (and $InterpolationScheme) vanished from .vtu output, or Gmsh output
    of another version, without a word."""
    text = (DATA / "gmsh22_ascii_groups.msh").read_text()
    first = int(text.split("$Elements\n", 1)[1].split("\n")[1].split()[0])
    view = ('$ElementNodeData\n1\n"EN"\n1\n0.0\n3\n0\n1\n1\n'
            f"{first} 2 1.0 2.0\n$EndElementNodeData\n")
    (tmp_path / "in.msh").write_text(text + view)
    for out in ("out.vtu", "out.inp"):  # the Abaqus writer's warning did not name it
        code, _, err = run("smooth", tmp_path / "in.msh", tmp_path / out, "-m", "laplace")
        assert code == 0 and "leaves out $ElementNodeData" in " ".join(err.split())
    # the name inside another section's data is no section
    comment = "$Comments\n\n$ElementNodeData\n$EndComments\n"
    (tmp_path / "quoted.msh").write_text(text.replace("$PhysicalNames\n", comment + "$PhysicalNames\n", 1))
    code, _, err = run("smooth", tmp_path / "quoted.msh", tmp_path / "q.vtu", "-m", "laplace")
    assert code == 0 and "$ElementNodeData" not in err
    code, _, err = run("smooth", tmp_path / "in.msh", tmp_path / "out.msh", "-m", "laplace")
    assert code == 0 and "not written" not in err  # the rewrite keeps it
    assert view in (tmp_path / "out.msh").read_text()


def test_sections_and_view_steps_meshio_drops_are_named(run, tmp_path):
    """$Comments, a program's own sections and every step of a view but the last vanished from
    output that meshio writes (another version, --fields, .vtu) without a word."""
    text = (DATA / "gmsh22_ascii_groups.msh").read_text()
    nodes = int(text.split("$Nodes\n")[1].split("\n")[0])
    view = "".join(f'$NodeData\n1\n"T"\n1\n{t}.0\n3\n{t}\n1\n{nodes}\n'
                   + "".join(f"{k} {t}.5\n" for k in range(1, nodes + 1)) + "$EndNodeData\n"
                   for t in (0, 1, 2))
    own = "$Comments\nmade by hand\n$EndComments\n$SolverSettings\ndt 0.1\n$EndSolverSettings\n"
    (tmp_path / "in.msh").write_text(text + own + view)
    for out, extra in (("o.vtu", ()), ("o.msh", ("--out-format", "msh41")), ("f.msh", ("--fields",))):
        code, _, err = run("smooth", tmp_path / "in.msh", tmp_path / out, "-m", "laplace", *extra)
        said = " ".join(err.split())
        assert code == 0 and "$Comments, $SolverSettings" in said and "views named T" in said
    code, _, err = run("smooth", tmp_path / "in.msh", tmp_path / "same.msh", "-m", "laplace")
    assert code == 0 and "warning" not in err and own in (tmp_path / "same.msh").read_text()


def test_a_physical_name_of_two_groups_is_named_on_reading(run, tmp_path):
    """Gmsh allows a curve group and a surface group "wall"; meshio keeps one group per name, so
    outputs other than the same version lost one (the curve came out unnamed) without a word."""
    text = (DATA / "gmsh22_ascii_groups.msh").read_text().replace('"plate"', '"bottom"')
    (tmp_path / "shared.msh").write_text(text)
    code, _, err = run("quality", tmp_path / "shared.msh")
    assert code == 0 and "physical name(s) bottom name more than one group" in " ".join(err.split())
    assert "more than one group" not in run("quality", DATA / "gmsh22_ascii_groups.msh")[2]
