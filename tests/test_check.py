"""``meshsmooth check`` exit codes and verdicts, the per-metric quality report, per-cell fields."""

from __future__ import annotations

import json

import meshio
import numpy as np
import pytest

from meshsmooth_cli import meshfile, quality

from .conftest import SAMPLES, perturbed_grid

CHEVRON = np.array([[10, 0, 0], [11, 1.5, 0], [12, 0, 0], [11, 3, 0]], float)


@pytest.fixture
def chevron_file(tmp_path):
    """A 9 x 7 grid plus one inverted quad (element 48, nodes 63..66)."""
    points, quads = perturbed_grid(amount=0.1)
    points = np.concatenate([points, CHEVRON])
    quads = np.concatenate([quads, [np.arange(4) + len(points) - 4]])
    path = tmp_path / "chevron.vtu"
    meshio.write(path, meshio.Mesh(points, [("quad", quads)]))
    return path


def test_check_passes_a_good_mesh(run, quad_file):
    code, out, err = run("check", quad_file, "--min-scaled-jacobian", "0.2", "--max-q", "0.9")
    assert code == 0, err
    assert "PASS" in err and out == ""


def test_check_fails_on_an_inverted_element_by_default(run, chevron_file):
    code, _, err = run("check", chevron_file)
    assert code == 1
    assert "FAIL" in err and "inverted: 1 elements, at most 0 allowed" in err
    assert "48" in err and "63 64 65 66" in err  # the element and its nodes


def test_check_unreadable_input_exits_2(run, tmp_path):
    bad = tmp_path / "bad.msh"
    bad.write_text("this is not a mesh\n")
    code, out, err = run("check", bad)
    assert code == 2 and out == ""
    assert err.startswith("meshsmooth: error:") and len(err.strip().splitlines()) == 1
    assert run("check", tmp_path / "missing.vtu")[0] == 2


def test_check_json_verdict(run, chevron_file):
    code, out, _ = run("check", chevron_file, "--json", "--min-scaled-jacobian", "0.5",
                       "--max-skew", "0.99", "--worst", "2")
    verdict = json.loads(out)
    assert code == 1 and verdict["passed"] is False
    assert {r["threshold"] for r in verdict["checked"]} == {
        "max_inverted", "min_scaled_jacobian", "max_skew"}
    failed = {r["threshold"]: r for r in verdict["failed"]}
    assert set(failed) == {"max_inverted", "min_scaled_jacobian"}
    sj = failed["min_scaled_jacobian"]
    assert sj["value"] == pytest.approx(-3 / 3.25)
    assert sj["excess"] == pytest.approx(0.5 + 3 / 3.25)
    assert sj["worst"][0]["element"] == 48 and sj["worst"][0]["nodes"] == [63, 64, 65, 66]
    assert len(sj["worst"]) <= 2 and sj["offending"] >= 1
    assert failed["max_inverted"]["value"] == 1
    assert verdict["quality"]["inverted"] == 1 and "skew" in verdict["quality"]


def test_check_limits_can_allow_the_inverted_element(run, chevron_file):
    assert run("check", chevron_file, "--max-inverted", "1", "--max-invalid", "1")[0] == 0
    assert run("check", chevron_file, "--max-inverted", "1", "-q") == (0, "", "")
    assert run("check", chevron_file, "--max-invalid", "0", "--max-inverted", "5", "-q")[0] == 1


def test_check_a_clockwise_mesh_is_not_inverted(run, tmp_path):
    points, quads = perturbed_grid(amount=0.1)
    path = tmp_path / "cw.vtu"
    meshio.write(path, meshio.Mesh(points, [("quad", quads[:, ::-1])]))
    assert run("check", path)[0] == 0
    data = json.loads(run("quality", path, "--json")[1])
    assert data["orientation"] == "clockwise" and data["inverted"] == data["invalid"] == 0


def test_check_hex_mesh_and_quad_only_threshold(run):
    hexes = SAMPLES / "plate_hole_hexes.msh"
    code, out, _ = run("check", hexes, "--json", "--max-inverted", "10")
    verdict = json.loads(out)
    assert code == 0 and verdict["passed"] and verdict["quality"]["invalid"] >= 4
    code, _, err = run("check", hexes, "--max-aspect-ratio", "3")
    assert code == 2 and "quad metric" in err


def test_quality_json_has_every_metric_with_fixed_edges(run):
    data = json.loads(run("quality", SAMPLES / "spike_tfi.msh", "--json", "--bins", "4")[1])
    assert data["orientation"] == "counter-clockwise"
    assert data["invalid"] == data["inverted"] == 0
    for name in quality.metric_names(meshfile.load(SAMPLES / "spike_tfi.msh").kind):
        stats = data[name]
        assert set(stats) == {"min", "mean", "max", "histogram"}
        assert sum(stats["histogram"]["counts"]) == 800
        fixed = quality.METRICS[name].histogram
        if fixed:
            assert stats["histogram"]["edges"] == pytest.approx(np.linspace(*fixed, 5))
    assert data["min_angle"]["histogram"]["edges"] == [0, 22.5, 45, 67.5, 90]
    hexes = json.loads(run("quality", SAMPLES / "plate_hole_hexes.vtu", "--json")[1])
    assert "volume" in hexes and "shape" in hexes and "area" not in hexes


def test_quality_worst_lists_smallest_scaled_jacobians(run, chevron_file):
    data = json.loads(run("quality", chevron_file, "--json", "--worst", "3")[1])
    values = [row["scaled_jacobian"] for row in data["worst"]]
    assert values == sorted(values) and data["worst"][0]["element"] == 48


def test_quality_fields_write_one_cell_array_per_metric(run, tmp_path):
    out = tmp_path / "fields.vtu"
    code, _, err = run("quality", SAMPLES / "plate_hole_hexes.msh", "--fields", out, "-q")
    assert code == 0, err
    written = meshio.read(out)
    em = meshfile.load(SAMPLES / "plate_hole_hexes.msh")
    expected = quality.element_metrics(em.points, em.elements, em.kind, None)
    hex_block = [i for i, b in enumerate(written.cells) if b.type == "hexahedron"]
    assert len(hex_block) == 1
    for name, values in expected.items():
        np.testing.assert_allclose(written.cell_data[name][hex_block[0]], values.astype(float))
        other = [a for i, a in enumerate(written.cell_data[name]) if i != hex_block[0]]
        assert all(np.isnan(a).all() for a in other)  # boundary quads are not measured


def test_fields_refuse_formats_without_cell_data(run, tmp_path):
    out = tmp_path / "fields.inp"
    code, _, err = run("quality", SAMPLES / "notch_tfi.inp", "--fields", out)
    assert code == 2 and "cannot store per-cell fields" in err and not out.exists()
    code, _, err = run("smooth", SAMPLES / "notch_tfi.inp", out, "--fields")
    assert code == 2 and not out.exists()


def test_smooth_fields_are_the_quality_after_smoothing(run, tmp_path):
    out, report = tmp_path / "out.msh", tmp_path / "r.json"
    code, _, err = run("smooth", SAMPLES / "spike_tfi.msh", out, "--fields", "--report", report)
    assert code == 0, err
    assert "written as binary Gmsh" in " ".join(err.split())  # the input is ASCII Gmsh 2.2
    written = meshio.read(out)
    after = json.loads(report.read_text())["after"]
    q = np.concatenate(written.cell_data["q"])
    assert q.max() == pytest.approx(after["q"]["max"])
    assert np.concatenate(written.cell_data["inverted"]).sum() == after["inverted"] == 0
    assert set(quality.metric_names(meshfile.load(out).kind)) <= set(written.cell_data)


DATA = SAMPLES.parent / "tests" / "data"


def test_worst_elements_name_the_files_own_node_numbers(run, tmp_path):
    """Gmsh node tags (sparse here) and Abaqus node numbers, not 0-based positions."""
    gmsh_file = DATA / "gmsh41_bin_renumbered.msh"
    source = meshfile.load(gmsh_file)
    tags = meshfile.node_ids(source.source)
    assert tags is not None and not np.array_equal(tags, np.arange(1, len(tags) + 1))
    code, out, _ = run("check", gmsh_file, "--min-scaled-jacobian", "0.99", "--json")
    assert code == 1
    worst = json.loads(out)["failed"][0]["worst"][0]
    position = {int(t): i for i, t in enumerate(tags)}
    assert [position[t] for t in worst["nodes"]] == source.elements[worst["element"]].tolist()

    inp = tmp_path / "shifted.inp"
    points, quads = perturbed_grid(4, 4)
    lines = ["*NODE"] + [f"{1000 + i}, {x}, {y}, 0" for i, (x, y, _) in enumerate(points)]
    lines += ["*ELEMENT, TYPE=CPS4"] + [f"{i + 1}, " + ", ".join(str(1000 + n) for n in q)
                                        for i, q in enumerate(quads)]
    inp.write_text("\n".join(lines) + "\n")
    code, out, _ = run("quality", inp, "--json", "--worst", "1")
    assert code == 0
    (row,) = json.loads(out)["worst"]
    assert row["nodes"] == [1000 + int(n) for n in quads[row["element"]]]


def test_limits_print_whole_and_apart_from_the_value():
    """A count limit printed as 1.23457e+06, and a limit 1e-12 above the minimum as the minimum
    itself ("min -0.840356, required >= -0.840356")."""
    from meshsmooth_cli.commands.check import describe

    count = {"metric": "inverted", "bound": "max", "value": 3, "limit": 1234567, "passed": True}
    assert describe(count) == "inverted: 3 elements, at most 1234567 allowed"
    close = {"metric": "scaled_jacobian", "bound": "min", "value": -0.8403564657756,
             "limit": -0.8403564657746, "passed": False, "excess": 1e-12, "offending": 1}
    text = describe(close)
    shown, limit = text.split("min ")[1].split(", required >= ")
    assert float(shown) < float(limit.split(" (")[0]) and "0.840356," not in text
    plain = close | {"limit": 0.5, "value": 0.25, "passed": True}
    assert describe(plain) == "scaled_jacobian: min 0.25, required >= 0.5"


def test_thresholds_that_hold_list_no_offending_elements(run):
    """``--worst`` lists elements of failed thresholds only: 4 inverted hexes within
    ``--max-inverted 10`` were listed (and counted as offending), a skew within its limit not."""
    code, out, _ = run("check", SAMPLES / "plate_hole_hexes.msh", "--max-inverted", "10",
                       "--min-scaled-jacobian", "0.5", "--json")
    results = {r["threshold"]: r for r in json.loads(out)["checked"]}
    inverted, jacobian = results["max_inverted"], results["min_scaled_jacobian"]
    assert code == 1 and inverted["passed"] and inverted["value"] == 4
    assert inverted["offending"] == 0 and inverted["worst"] == []
    assert not jacobian["passed"] and jacobian["offending"] > 0 and jacobian["worst"]


def test_an_element_verdict_cannot_measure_offends_every_bound(run, tmp_path):
    """A quad of four coinciding nodes has aspect ratio -1e30 (VTK's value too), below every
    --max-aspect-ratio: it passed. Verdict's +-1e30 offends either bound now. Its zero area no
    longer makes the mesh's orientation "mixed"."""
    points = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [5, 5, 0]], float)
    quads = np.array([[0, 1, 2, 3], [4, 4, 4, 4]])
    meshio.write(tmp_path / "pt.vtu", meshio.Mesh(points, [("quad", quads)]))
    code, out, _ = run("check", tmp_path / "pt.vtu", "--max-inverted", "5", "--max-aspect-ratio",
                       "1.5", "--json")
    aspect = {r["threshold"]: r for r in json.loads(out)["checked"]}["max_aspect_ratio"]
    assert code == 1 and not aspect["passed"] and aspect["offending"] == 1 and aspect["value"] == -1e30
    assert [w["element"] for w in aspect["worst"]] == [1]
    # the line for a person does not give -1e30 as a value the limit misses by
    code, _, err = run("check", tmp_path / "pt.vtu", "--max-inverted", "5", "--max-aspect-ratio", "1.5")
    line = next(x for x in err.splitlines() if "aspect_ratio" in x)
    assert code == 1 and "cannot measure" in line and "off by" not in line
    code, out, _ = run("quality", tmp_path / "pt.vtu", "--json")
    assert code == 0 and json.loads(out)["orientation"] == "counter-clockwise"


def test_elements_verdict_cannot_measure_come_first_among_the_worst(run, tmp_path):
    """Hexes of coinciding nodes (scaled Jacobian 1e30) were listed last by --max-inverted, so a
    small --worst left them out."""
    grid = np.stack(np.meshgrid(*[np.arange(3.0)] * 3, indexing="ij"), -1).reshape(-1, 3)
    index = np.arange(27).reshape(3, 3, 3)
    corner = index[:-1, :-1, :-1].ravel()
    hexes = np.stack([corner + o for o in (0, 9, 12, 3, 1, 10, 13, 4)], axis=1)
    points = np.vstack([grid, np.full((1, 3), 9.0)])
    hexes = np.vstack([hexes, np.full((1, 8), len(grid))])  # a hex of one point
    points[13] += [0.9, 0.9, 0.9]  # the centre node: the hexes around it fold
    meshio.write(tmp_path / "h.vtu", meshio.Mesh(points, [("hexahedron", hexes)]))
    code, out, _ = run("check", tmp_path / "h.vtu", "--worst", "1", "--json")
    inverted = {r["threshold"]: r for r in json.loads(out)["checked"]}["max_inverted"]
    assert code == 1 and inverted["offending"] > 1 and inverted["worst"][0]["element"] == 8
