"""Gmsh to Gmsh: the output is the input file with only the moved nodes' coordinates changed.

Checked on every Gmsh file in tests/data (Gmsh 4.15 wrote them; the ``*_renumbered*`` ones have
sparse shuffled node and element tags, periodic curves, triangles beside the quads, $NodeData and
$InterpolationScheme sections), read back by Gmsh itself and by meshio.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import meshio
import numpy as np
import pytest

from meshsmooth_cli import meshfile
from meshsmooth_cli.commands.smooth import output_format
from meshsmooth_cli.smoothing import free_nodes

gmsh = pytest.importorskip("gmsh")  # in the test extra

DATA = Path(__file__).resolve().parent / "data"
FILES = sorted(p.name for p in DATA.glob("gmsh*.msh"))
RENUMBERED = [n for n in FILES if "renumbered" in n]


@pytest.fixture(scope="module")
def gmsh_session():
    gmsh.initialize(readConfigFiles=False)
    gmsh.option.setNumber("General.Verbosity", 1)
    yield gmsh
    gmsh.finalize()


def _as_gmsh_sees_it(session, path: Path) -> dict:
    session.open(str(path))
    nodes, xyz, _ = session.model.mesh.getNodes()
    parametric = {}
    for dim, tag in session.model.getEntities():
        _, _, uvw = session.model.mesh.getNodes(dim, tag, includeBoundary=False,
                                                returnParametricCoord=True)
        parametric[(dim, tag)] = uvw
    types, element_tags, element_nodes = session.model.mesh.getElements()
    groups = [(d, t, session.model.getPhysicalName(d, t),
               list(session.model.getEntitiesForPhysicalGroup(d, t)))
              for d, t in session.model.getPhysicalGroups()]
    session.clear()
    return {"nodes": nodes, "xyz": xyz.reshape(-1, 3), "parametric": parametric,
            "elements": (list(types), [list(t) for t in element_tags],
                         [list(n) for n in element_nodes]), "groups": groups}


def _tags_of(seen: dict, points: np.ndarray) -> np.ndarray:
    """The tag of each point (meshio's order), found by its coordinates in what Gmsh read."""
    where = {tuple(p): t for t, p in zip(seen["nodes"].tolist(), seen["xyz"].tolist(), strict=True)}
    assert len(where) == len(points)  # no two nodes at one place in these files
    return np.array([where[tuple(p)] for p in points.tolist()])


def _by_tag(seen: dict, tags: np.ndarray) -> np.ndarray:
    order = dict(zip(seen["nodes"].tolist(), range(len(seen["nodes"])), strict=True))
    return seen["xyz"][[order[t] for t in tags.tolist()]]


def _meshio_reads(path: Path) -> bool:
    try:
        meshio.read(path)
    except (Exception, SystemExit):
        return False
    return True


def _split(data: bytes) -> tuple[bytes, bytes, bytes]:
    """(before, the node section, after) of a Gmsh file."""
    start = min(i for i in (data.find(b"\n$Nodes\n"), data.find(b"\n$ParametricNodes\n"))
                if i >= 0)
    stop = max(data.find(b"\n$EndNodes\n"), data.find(b"\n$EndParametricNodes\n"))
    return data[:start], data[start:stop], data[stop:].split(b"\n", 2)[2]


def _moved(name: str, path: Path | None = None):
    """The input read, and new coordinates: every free node moved by a different small step."""
    em = meshfile.load(path or DATA / name)
    free, _ = free_nodes(em.elements, em.kind, em.constrained)
    new = em.points.copy()
    steps = 1e-4 * (1 + np.arange(int(free.sum())))[:, None] * [1.0, 0.5, 0.25]
    new[free] += steps if em.kind.name == "hexahedron" else steps * [1, 1, 0]
    return em, new, free


def _write(em, new, out: Path) -> list[str]:
    fmt, binary = output_format(em, str(out), None)
    return meshfile.write(out, meshfile.with_points(em.source, new), fmt, binary)


@pytest.mark.parametrize("name", FILES)
def test_only_the_moved_coordinates_change(gmsh_session, tmp_path, name):
    em, new, free = _moved(name)
    out = tmp_path / "out.msh"
    warnings = _write(em, new, out)
    source, result = (DATA / name).read_bytes(), out.read_bytes()
    parametric_surface = "parametric" in name and "hex" not in name
    assert bool(warnings) == parametric_surface, warnings
    before, nodes_in, after = _split(source)
    assert _split(result)[0] == before and _split(result)[2] == after  # every other section
    if meshfile.gmsh_version(out)[1] and not parametric_surface:  # binary: same layout, only
        # the moved doubles differ
        changed = np.frombuffer(nodes_in, np.uint8) != np.frombuffer(_split(result)[1], np.uint8)
        assert 0 < changed.sum() <= 24 * free.sum()
    theirs, ours = _as_gmsh_sees_it(gmsh_session, DATA / name), _as_gmsh_sees_it(gmsh_session, out)
    assert sorted(ours["nodes"]) == sorted(theirs["nodes"])
    assert ours["elements"] == theirs["elements"] and ours["groups"] == theirs["groups"]
    assert np.array_equal(_by_tag(ours, _tags_of(theirs, em.points)), new)
    reread = meshfile.read(out)[0]
    assert np.array_equal(reread.points, new)
    if _meshio_reads(DATA / name):  # meshio alone fails on some (README)
        assert np.array_equal(meshio.read(out).points, new)


@pytest.mark.parametrize("name", [n for n in FILES if "_bin_" in n and "parametric" not in n])
def test_a_binary_rewrite_copies_the_span_of_the_moved_nodes_only(name):
    """The patched copy runs from the first moved double to the last; the rest of the file is
    written from the bytes read (the whole: the file with the moved doubles replaced)."""
    from meshsmooth_cli.meshfile import gmsh_rewrite

    em, new, _ = _moved(name)
    source = meshfile.source_of(em.source)
    pieces, _ = gmsh_rewrite.rewrite(source, new)
    copied = [len(piece) for piece in pieces if piece.obj is not source.data]
    assert len(copied) == 1 and 0 < copied[0] < len(_split(source.data)[1])
    assert len(b"".join(pieces)) == len(source.data)


@pytest.mark.parametrize("name", [n for n in FILES if "ascii" in n])
def test_ascii_lines_of_fixed_nodes_stay(name, tmp_path):
    em, new, free = _moved(name)
    out = tmp_path / "out.msh"
    _write(em, new, out)
    lines_in = _split((DATA / name).read_bytes())[1].split(b"\n")
    lines_out = _split(out.read_bytes())[1].split(b"\n")
    assert len(lines_in) == len(lines_out)
    differ = [(a, b) for a, b in zip(lines_in, lines_out, strict=True) if a != b]
    if "gmsh22" in name and "parametric" in name:  # $ParametricNodes became $Nodes: every row
        assert len(differ) == len(new) + 1
        return
    if "gmsh41" in name and "parametric" in name:  # the surface block's flag: 1 -> 0
        (a, b), *differ = differ
        assert a.split()[2] == b"1" and b.split() == a.split()[:2] + [b"0"] + a.split()[3:]
    assert len(differ) == free.sum()  # one coordinate line per moved node, nothing else
    got = np.array([[float(v) for v in b.split()[-3:]] for a, b in differ])
    assert np.array_equal(got, new[free])


@pytest.mark.parametrize("name", ["gmsh41_ascii_renumbered_parametric.msh",
                                  "gmsh41_bin_renumbered_parametric.msh",
                                  "gmsh41_ascii_parametric.msh", "gmsh41_bin_parametric.msh"])
def test_msh41_drops_parametric_coordinates_only_where_nodes_moved(gmsh_session, tmp_path, name):
    em, new, _ = _moved(name)
    out = tmp_path / "out.msh"
    warnings = _write(em, new, out)
    assert warnings and "surface 1" in warnings[0] and "without them" in warnings[0]
    theirs, ours = _as_gmsh_sees_it(gmsh_session, DATA / name), _as_gmsh_sees_it(gmsh_session, out)
    for entity, uvw in theirs["parametric"].items():
        if entity == (2, 1):  # the quads' surface: its interior nodes moved
            assert len(uvw) and not len(ours["parametric"][entity])
        else:
            assert np.array_equal(ours["parametric"][entity], uvw)


def test_msh22_parametric_nodes_become_plain_when_surface_nodes_move(tmp_path):
    em, new, _ = _moved("gmsh22_ascii_renumbered_parametric.msh")
    out = tmp_path / "out.msh"
    warnings = _write(em, new, out)
    assert "plain $Nodes" in warnings[0]
    text = out.read_bytes()
    assert b"$ParametricNodes" not in text and b"\n$Nodes\n51\n1301 0 0 0\n" in text
    plain = (DATA / "gmsh22_ascii_renumbered.msh").read_bytes()
    assert _split(text)[0] == _split(plain)[0]


def test_unmoved_parametric_file_is_byte_identical(tmp_path):
    for name in ("gmsh22_ascii_parametric.msh", "gmsh41_bin_renumbered_parametric.msh"):
        em = meshfile.load(DATA / name)
        out = tmp_path / name
        assert _write(em, em.points, out) == []
        assert out.read_bytes() == (DATA / name).read_bytes()


@pytest.mark.parametrize("name", ["gmsh41_bin_renumbered.msh", "gmsh22_ascii_renumbered.msh"])
def test_comments_and_unknown_sections_are_kept(tmp_path, name):
    data = (DATA / name).read_bytes()
    comment = b"$Comments\nmade by hand $EndNodes is not an end here\n$EndComments\n"
    unknown = b"$MeshsmoothUnknown\n1 2 3\n$EndMeshsmoothUnknown\n"
    head, at = data.find(b"$EndMeshFormat\n") + 15, data.find(b"$Elements")
    edited = tmp_path / "in.msh"
    edited.write_bytes(data[:head] + comment + data[head:at] + unknown + data[at:] + unknown)
    em, new, _ = _moved(name, edited)
    out = tmp_path / "out.msh"
    assert _write(em, new, out) == []
    result = out.read_bytes()
    assert _split(result)[0] == _split(edited.read_bytes())[0]
    assert _split(result)[2] == _split(edited.read_bytes())[2]


def test_cli_smooth_keeps_tags_and_is_deterministic(run, gmsh_session, tmp_path):
    for name in ("gmsh41_bin_renumbered_parametric.msh", "gmsh22_bin_renumbered.msh",
                 "gmsh22_ascii_hex_renumbered.msh"):
        outs = [tmp_path / f"{k}_{name}" for k in range(2)]
        for out in outs:
            assert run("smooth", DATA / name, out, "-q")[0] == 0
        assert outs[0].read_bytes() == outs[1].read_bytes()
        theirs = _as_gmsh_sees_it(gmsh_session, DATA / name)
        ours = _as_gmsh_sees_it(gmsh_session, outs[0])
        assert np.array_equal(ours["nodes"], theirs["nodes"])
        assert ours["elements"] == theirs["elements"]
        assert not np.array_equal(ours["xyz"], theirs["xyz"])  # the perturbed nodes moved
        assert np.array_equal(meshfile.read(outs[0])[0].points,
                              _by_tag(ours, _tags_of(theirs, meshfile.load(DATA / name).points)))
        assert _split(outs[0].read_bytes())[2] == _split((DATA / name).read_bytes())[2]
    in_place = tmp_path / "in_place.msh"
    shutil.copy(DATA / "gmsh41_ascii_renumbered.msh", in_place)
    assert run("smooth", in_place, in_place, "--in-place", "-q")[0] == 0
    assert _split(in_place.read_bytes())[0] == _split((DATA / "gmsh41_ascii_renumbered.msh")
                                                      .read_bytes())[0]


def test_fields_and_other_versions_go_through_meshio(run, tmp_path):
    name = "gmsh41_bin_renumbered.msh"
    out = tmp_path / "fields.msh"
    assert run("smooth", DATA / name, out, "--fields", "-q")[0] == 0
    mesh = meshio.read(out)
    assert "scaled_jacobian" in mesh.cell_data
    assert b"$NodeData" in out.read_bytes() and b"1000" not in _split(out.read_bytes())[1][:40]
    out22 = tmp_path / "o22.msh"
    assert run("smooth", DATA / name, out22, "--out-format", "msh22", "-q")[0] == 0
    assert meshfile.gmsh_version(out22)[0] == "gmsh22"


def test_a_source_that_does_not_match_falls_back_with_a_warning(tmp_path):
    em, new, _ = _moved("gmsh41_ascii_renumbered.msh")
    source = em.source.info[meshfile.SOURCE_KEY]
    source.data = source.data.replace(b"\n0 0 0\n", b"\n0 0 1e-300\n", 1)  # not what was read
    out = tmp_path / "out.msh"
    warnings = _write(em, new, out)
    assert any("could not be rewritten" in w and "renumbers" in w for w in warnings)
    assert np.array_equal(meshio.read(out).points, new)


def test_node_data_goes_to_the_node_of_its_tag():
    for name in RENUMBERED:
        em = meshfile.load(DATA / name)
        if "x" in em.source.point_data:  # a view of each node's x, rows sorted by tag
            assert np.array_equal(em.source.point_data["x"], em.points[:, 0]), name


def test_big_endian_binary_is_patched_in_its_byte_order():
    """meshio reads little-endian files only; the rewriter follows the file's int 1."""
    from meshsmooth_cli.meshfile.errors import Source
    from meshsmooth_cli.meshfile.gmsh_rewrite import rewrite

    data = (DATA / "gmsh22_bin_groups.msh").read_bytes()
    little = np.dtype([("tag", "<i4"), ("x", "<f8", (3,))])
    big = np.dtype([("tag", ">i4"), ("x", ">f8", (3,))])
    first = data.index(b"$Nodes\n25\n") + len(b"$Nodes\n25\n")
    records = np.frombuffer(data, little, 25, first)
    swapped = data.replace(b"\n\x01\x00\x00\x00\n", b"\n\x00\x00\x00\x01\n", 1)
    swapped = swapped[:first] + records.astype(big).tobytes() + swapped[first + 25 * 28:]
    coords = records["x"].astype(np.float64)
    new = coords.copy()
    new[16:] += 0.01
    pieces, warnings = rewrite(Source("gmsh22", True, swapped, coords), new)
    out = b"".join(pieces)
    assert warnings == [] and len(out) == len(swapped)
    got = np.frombuffer(out, big, 25, first)
    assert np.array_equal(got["x"], new) and np.array_equal(got["tag"], records["tag"])
    assert out[:first] == swapped[:first] and out[first + 25 * 28:] == swapped[first + 25 * 28:]


PERIODIC = ["gmsh22_ascii_renumbered.msh", "gmsh22_bin_renumbered.msh",
            "gmsh41_ascii_renumbered.msh", "gmsh41_bin_renumbered.msh"]


def _pinned_points(name: str) -> set[tuple[float, ...]]:
    em = meshfile.load(DATA / name)
    pinned = em.source.info[meshfile.PINNED_KEY]
    assert em.constrained[pinned].all()
    return {tuple(em.points[i]) for i in pinned}


def test_periodic_nodes_are_held_fixed_whatever_the_node_tags(gmsh_session):
    """meshio gives periodic pairs as tag - 1; with sparse tags only $Nodes maps them right."""
    gmsh_session.open(str(DATA / "gmsh41_bin_renumbered.msh"))
    tags, coords, _ = gmsh_session.model.mesh.getNodes()
    where = dict(zip(tags.tolist(), map(tuple, coords.reshape(-1, 3)), strict=True))
    expected = set()
    for dim, tag in gmsh_session.model.getEntities(1):
        master, slaves, masters, _ = gmsh_session.model.mesh.getPeriodicNodes(dim, tag)
        if master != tag:
            expected |= {where[t] for t in [*slaves.tolist(), *masters.tolist()]}
    assert expected
    for name in PERIODIC:
        assert _pinned_points(name) == expected


@pytest.mark.parametrize("name", [n for n in FILES if "ascii" in n])
def test_text_rewrite_in_small_pieces_writes_the_same_file(name, tmp_path, monkeypatch):
    """Numbers found and spans replaced a few at a time (pieces cut inside the $Nodes section)
    give the file the whole-section pass gives."""
    from meshsmooth_cli.meshfile import gmsh_rewrite

    em, new, _ = _moved(name)
    whole, pieces = tmp_path / "whole.msh", tmp_path / "pieces.msh"
    _write(em, new, whole)
    monkeypatch.setattr(gmsh_rewrite, "TOKEN_CHUNK", 7)
    monkeypatch.setattr(gmsh_rewrite, "SPLICE_CHUNK", 3)
    _write(em, new, pieces)
    assert pieces.read_bytes() == whole.read_bytes()


def test_a_write_that_fails_while_its_pieces_are_made_leaves_nothing(tmp_path):
    from meshsmooth_cli.meshfile import writing

    def pieces():
        yield b"$MeshFormat\n"
        raise RuntimeError("a bug while writing")

    target = tmp_path / "out.msh"
    with pytest.raises(RuntimeError):
        writing._atomic(target, pieces())
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("name", ["gmsh41_bin_renumbered.msh", "gmsh22_ascii_renumbered.msh"])
def test_periodic_pairs_follow_the_renumbering_of_another_version(name, run, tmp_path):
    """Written by meshio (another version, or --fields) the nodes are renumbered 1..n, but the
    $Periodic pairs kept the file's sparse tags: every pair named nodes not in the output."""
    from meshsmooth_cli.meshfile.gmsh_rewrite import node_tags

    def pairs_by_coordinates(path):
        mesh, tags = meshfile.read(path)[0], node_tags(path.read_bytes())
        index = {int(t): k for k, t in enumerate(tags)}
        found = set()
        for link in mesh.gmsh_periodic:
            for a, b in np.asarray(link[3]).reshape(-1, 2) + 1:
                assert a in index and b in index
                found.add((tuple(mesh.points[index[a]]), tuple(mesh.points[index[b]])))
        return found

    out = tmp_path / "out.msh"
    extra = ("--out-format", "msh22") if name.startswith("gmsh41") else ("--fields",)
    assert run("smooth", DATA / name, out, "-m", "laplace", "-q", *extra)[0] == 0
    expected = pairs_by_coordinates(DATA / name)
    assert expected and pairs_by_coordinates(out) == expected  # periodic nodes do not move


def test_periodic_links_are_mapped_with_one_read_of_the_nodes(monkeypatch):
    """Each link parsed the whole $Nodes section again (a periodic model has dozens of links)."""
    from meshsmooth_cli.meshfile import gmsh

    data = (DATA / "gmsh41_bin_renumbered.msh").read_bytes()
    mesh = meshfile.read(DATA / "gmsh41_bin_renumbered.msh")[0]
    links = list(mesh.gmsh_periodic) * 3
    calls = []
    original = gmsh.node_tags
    monkeypatch.setattr(gmsh, "node_tags", lambda d: calls.append(1) or original(d))
    mapped = gmsh.periodic_by_index(links, data, len(mesh.points))
    assert len(calls) == 1 and len(mapped) == len(links) > 1
    one = gmsh.periodic_by_index(links[:1], data, len(mesh.points))[0]
    assert all(np.array_equal(m[3], one[3]) for m in mapped[::len(mesh.gmsh_periodic)])


def test_periodic_links_of_msh22_written_as_msh41_are_left_out_with_a_warning(run, tmp_path):
    """msh 4.1 from msh 2.2 gets new entities, which the links cannot name: they were dropped
    without a word."""
    code, _, err = run("smooth", DATA / "gmsh22_ascii_renumbered.msh", tmp_path / "o.msh",
                       "-m", "laplace", "--out-format", "msh41")
    assert code == 0 and "$Periodic not written" in " ".join(err.split())


def _groups(session, path: Path) -> dict[str, set]:
    """Per physical group, its distinct elements as Gmsh reads the file (each as the set of its
    nodes' coordinates: msh 2.2 writes an element of two groups twice, msh 4.1 once)."""
    session.open(str(path))
    tags, xyz, _ = session.model.mesh.getNodes()
    where = dict(zip(tags.tolist(), map(tuple, xyz.reshape(-1, 3).round(9).tolist()), strict=True))
    groups = {}
    for dim, tag in session.model.getPhysicalGroups():
        members = set()
        for entity in session.model.getEntitiesForPhysicalGroup(dim, tag):
            for kind, _, nodes in zip(*session.model.mesh.getElements(dim, entity), strict=True):
                per = session.model.mesh.getElementProperties(kind)[3]
                rows = np.asarray(nodes).reshape(-1, per).tolist()
                members |= {frozenset(where[n] for n in row) for row in rows}
        groups[session.model.getPhysicalName(dim, tag)] = members
    session.clear()
    return groups


@pytest.mark.parametrize("name", [n for n in FILES if "groups" in n])
def test_physical_groups_keep_their_elements_in_another_version(gmsh_session, run, tmp_path, name):
    """msh 4.1 written from msh 2.2 (or from .vtu) put each block in one entity with all its
    physical tags: every boundary line came out in every line group; msh 2.2 from msh 4.1 kept a
    curve in two groups in its first only."""
    other = "msh22" if name.startswith("gmsh41") else "msh41"
    out = tmp_path / "out.msh"
    assert run("smooth", DATA / name, out, "-m", "laplace", "-q", "--out-format", other)[0] == 0
    expected, got = _groups(gmsh_session, DATA / name), _groups(gmsh_session, out)
    assert len(expected["plate"]) == len(got.pop("plate")) == 16  # its inner nodes moved
    del expected["plate"]
    assert got == expected and len(expected["bottom_and_right"]) > len(expected["bottom"]) > 0
    assert run("smooth", DATA / name, tmp_path / "mid.vtu", "-m", "laplace", "-q")[0] == 0
    assert run("smooth", tmp_path / "mid.vtu", tmp_path / "back.msh", "-m", "laplace", "-q")[0] == 0
    lines = _groups(gmsh_session, tmp_path / "back.msh")
    del lines["plate"]
    if name.startswith("gmsh22"):  # the cells twice, each with its group, go through .vtu
        assert lines == expected
    else:  # .vtu holds one group per cell (its warning names the cell sets it cannot hold)
        assert lines["bottom"] == expected["bottom"]
        assert lines["bottom_and_right"] == expected["bottom_and_right"] - expected["bottom"]


@pytest.mark.parametrize("suffix", [".vtu", ".inp"])
def test_periodic_links_left_out_of_other_formats_are_named(run, tmp_path, suffix):
    """VTK and Abaqus files have no place for $Periodic: it vanished without a word."""
    code, _, err = run("smooth", DATA / "gmsh41_bin_renumbered.msh", tmp_path / f"o{suffix}", "-m", "laplace")
    assert code == 0 and "$Periodic" in " ".join(err.split())
    code, _, err = run("smooth", DATA / "gmsh41_bin_renumbered.msh", tmp_path / "o.msh", "-m", "laplace")
    assert code == 0 and "$Periodic" not in err


@pytest.mark.parametrize("version", [4.1, 2.2])
def test_a_file_holding_its_nodes_twice_is_not_left_unsmoothed(gmsh_session, run, tmp_path, version):
    """Gmsh saves the mesh again before each view appended with PostProcessing.SaveMesh and reads
    the last copy: only the first was rewritten (4.1: the output read back unsmoothed), or
    meshio failed in its own words (2.2)."""
    session, twice = gmsh_session, tmp_path / "twice.msh"
    session.model.add("twice")
    surface = session.model.occ.addRectangle(0, 0, 0, 1, 1)
    session.model.occ.synchronize()
    for curve in range(1, 5):
        session.model.mesh.setTransfiniteCurve(curve, 6)
    session.model.mesh.setTransfiniteSurface(surface)
    session.model.mesh.setRecombine(2, surface)
    session.model.mesh.generate(2)
    tags, xyz, _ = session.model.mesh.getNodes(2, surface)  # interior nodes moved off the grid
    for tag, p in zip(tags, xyz.reshape(-1, 3) + [0.04, -0.03, 0.0], strict=True):
        session.model.mesh.setNode(tag, list(p), [])
    tags = session.model.mesh.getNodes()[0]
    view = session.view.add("temperature")
    session.view.addModelData(view, 0, "twice", "NodeData", tags, [[float(t)] for t in tags], numComponents=1)
    session.option.setNumber("Mesh.MshFileVersion", version)
    session.write(str(twice))
    session.view.write(view, str(twice), append=True)
    session.clear()
    session.option.setNumber("Mesh.MshFileVersion", 4.1)  # the session's default again
    assert twice.read_bytes().count(b"$Nodes\n") == 2
    out = tmp_path / "out.msh"
    code, _, err = run("smooth", twice, out, "-m", "laplace", "--report", tmp_path / "r.json")
    if version == 2.2:
        assert code == 2 and "holds its nodes twice" in err and not out.exists()
        return
    assert code == 0 and "holds its nodes twice" in " ".join(err.split())
    reported = json.loads((tmp_path / "r.json").read_text())["after"]["Q"]["mean"]
    measured = json.loads(run("quality", out, "--json")[1])["Q"]["mean"]
    assert measured == pytest.approx(reported) and measured < json.loads(
        run("quality", twice, "--json")[1])["Q"]["mean"]


def _square_of_quads(session, name: str):
    """The session with a new model ``name``: a unit square meshed in quads."""
    session.model.add(name)
    session.model.occ.addRectangle(0, 0, 0, 1, 1)
    session.model.occ.synchronize()
    session.model.mesh.setRecombine(2, 1)
    session.model.mesh.generate(2)
    return session


def test_msh40_that_meshio_cannot_read_says_which_version_to_save(gmsh_session, run, tmp_path):
    """meshio's reader fails on what Gmsh 4.15 writes as msh 4.0 ("unmatched data"), which gave
    no hint that the version was the cause (the README said 4.0 was read)."""
    session = _square_of_quads(gmsh_session, "v40")
    session.option.setNumber("Mesh.MshFileVersion", 4.0)
    session.write(str(tmp_path / "v40.msh"))
    session.option.setNumber("Mesh.MshFileVersion", 4.1)
    session.clear()
    code, _, err = run("quality", tmp_path / "v40.msh")
    assert code == 2 and "cannot read msh 4.0" in err and "msh 4.1 or 2.2" in err


def test_node_tags_beyond_doubles_are_listed_as_written(gmsh_session, run, tmp_path):
    """msh 4.1 tags are size_t: parsed as doubles, tags from 2^53 on collapsed into one another
    in --worst and check's lists."""
    session = _square_of_quads(gmsh_session, "big_tags")
    tags = session.model.mesh.getNodes()[0]
    session.model.mesh.renumberNodes(list(tags), [int(t) + 2**53 for t in tags])
    session.option.setNumber("Mesh.Binary", 0)
    session.write(str(tmp_path / "big.msh"))
    session.clear()
    code, out, _ = run("quality", tmp_path / "big.msh", "--json", "--worst", "3")
    nodes = [n for element in json.loads(out)["worst"] for n in element["nodes"]]
    assert code == 0 and min(nodes) > 2**53
    assert all(len(set(element["nodes"])) == 4 for element in json.loads(out)["worst"])


def test_partition_tags_of_msh22_are_named_only_where_they_are_lost(gmsh_session, run, tmp_path):
    """meshio's "tag data that couldn't be processed" came on every run of a partitioned msh 2.2,
    also where the same version keeps the tags, and said nothing of what was lost."""
    session = _square_of_quads(gmsh_session, "parts")
    session.model.mesh.partition(3)
    session.option.setNumber("Mesh.MshFileVersion", 2.2)
    session.write(str(tmp_path / "parts.msh"))
    session.option.setNumber("Mesh.MshFileVersion", 4.1)
    session.clear()
    code, _, err = run("smooth", tmp_path / "parts.msh", tmp_path / "same.msh", "-m", "laplace")
    assert code == 0 and "warning" not in err
    code, _, err = run("smooth", tmp_path / "parts.msh", tmp_path / "o.vtu", "-m", "laplace")
    assert code == 0 and "partition tags" in " ".join(err.split()) and "tag data" not in err
