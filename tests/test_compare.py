"""``compare`` and the pictures: the paper's folding example in JSON, valid PNGs of the promised
size that show what they claim, and the one-line error without the ``plot`` extra."""

from __future__ import annotations

import builtins
import contextlib
import io
import json
import struct
import sys
import warnings

import meshio
import numpy as np
import pytest

from meshsmooth_cli import plot, report
from meshsmooth_cli.cli import main
from meshsmooth_cli.commands.compare import DEFAULT_METHODS
from meshsmooth_cli.smoothing import DEFAULT_METHOD

from .conftest import SAMPLES, perturbed_box

SPIKE = SAMPLES / "spike_tfi.msh"
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
MIN_WIDTH, MIN_HEIGHT = 1200, 720  # the size README promises


def png_size(path) -> tuple[int, int]:
    """(width, height) from the PNG header: the signature, then the IHDR chunk."""
    head = path.read_bytes()[:24]
    assert head[:8] == PNG_SIGNATURE and head[12:16] == b"IHDR"
    return struct.unpack(">II", head[16:24])


def warning_pixels(path) -> int:
    """Pixels in the exact warning colour: the interiors of inverted elements."""
    import matplotlib.image

    rgb = np.round(matplotlib.image.imread(path)[..., :3] * 255).astype(int)
    target = [int(plot.WARNING[i : i + 2], 16) for i in (1, 3, 5)]
    return int(np.all(rgb == target, axis=2).sum())


def _one_line_error(code: int, err: str) -> None:
    assert code == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("meshsmooth: error:")


@pytest.fixture(scope="module")
def spike_json():
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        assert main(["compare", str(SPIKE), "--json"]) == 0
    return json.loads(out.getvalue())


def test_default_methods_are_the_papers_pair_and_the_default_once():
    assert DEFAULT_METHODS[:2] == ("laplace", "parallelogram")
    assert DEFAULT_METHOD in DEFAULT_METHODS and len(set(DEFAULT_METHODS)) == len(DEFAULT_METHODS)


def test_compare_json_on_the_papers_folding_example(spike_json):
    data = spike_json
    assert data["input"] == str(SPIKE)
    assert [m["method"] for m in data["methods"]] == list(DEFAULT_METHODS)
    by_method = {m["method"]: m for m in data["methods"]}
    laplace, parallelogram = by_method["laplace"], by_method["parallelogram"]
    assert data["before"]["inverted"] == 0
    assert laplace["after"]["inverted"] > 0  # Laplacian folds the spike ...
    assert parallelogram["after"]["inverted"] == 0  # ... parallelogram smoothing does not
    assert laplace["after"]["outside_nodes"] > 0 and parallelogram["after"]["outside_nodes"] == 0
    assert laplace["after"]["scaled_jacobian"]["min"] < 0 < parallelogram["after"]["scaled_jacobian"]["min"]
    default = by_method[DEFAULT_METHOD]  # the default never makes the mesh worse
    assert default["after"]["inverted"] == 0
    assert default["after"]["scaled_jacobian"]["min"] >= data["before"]["scaled_jacobian"]["min"]
    for run in data["methods"]:
        assert run["seconds"] > 0
        if run["method"] in ("laplace", "parallelogram"):
            assert run["sweeps"] == 10 and run["converged"] is False
        # one set of histogram edges for every state, so they compare bin by bin
        assert run["after"]["Q"]["histogram"]["edges"] == data["before"]["Q"]["histogram"]["edges"]
        assert sum(run["after"]["q"]["histogram"]["counts"]) == 800
    assert data["elements"] == {"quad": 800} and data["orientation"] == "counter-clockwise"


def test_compare_before_is_the_quality_report(run, spike_json):
    code, out, _ = run("quality", SPIKE, "--json")
    quality = json.loads(out)
    before = spike_json["before"]
    assert code == 0 and quality["inverted"] == before["inverted"]
    assert quality["q"] == before["q"] and quality["scaled_jacobian"] == before["scaled_jacobian"]
    # Q has no fixed range: compare shares its bins with the results, so only the figures agree
    assert {k: quality["Q"][k] for k in ("min", "mean", "max")} == {
        k: before["Q"][k] for k in ("min", "mean", "max")}


def test_compare_options_reach_every_method(run):
    code, out, _ = run("compare", SPIKE, "-m", "laplace", "-m", "parallelogram", "-m", "laplace",
                       "-n", "3", "--json")
    assert code == 0
    data = json.loads(out)
    assert [m["method"] for m in data["methods"]] == ["laplace", "parallelogram"]
    assert all(m["sweeps"] == 3 for m in data["methods"])
    code, out, _ = run("compare", SPIKE, "-m", "laplace", "--exact", "--json")
    (exact,) = json.loads(out)["methods"]
    assert exact["converged"] is True and exact["sweeps"] == 0 and exact["after"]["inverted"] > 0


def test_compare_takes_every_method_of_smooth(run):
    """``untangle`` was refused, though ``-m`` lists it for ``smooth``."""
    code, out, _ = run("compare", SPIKE, "-m", "untangle", "-m", "laplace", "--json")
    assert code == 0
    untangled, _ = json.loads(out)["methods"]
    assert untangled["method"] == "untangle" and untangled["after"]["inverted"] == 0


def test_compare_prints_a_side_by_side_table(run):
    code, out, err = run("compare", SPIKE)
    assert code == 0 and out == ""
    header = next(line for line in err.splitlines() if "laplace" in line)
    assert "input" in header and "parallelogram" in header
    for row in ("inverted", "nodes outside", "scaled Jacobian min", "q mean", "sweeps", "seconds"):
        assert row in err


def test_compare_png_shows_the_fold(run, tmp_path):
    png = tmp_path / "spike.png"
    code, _, _ = run("compare", SPIKE, "--plot", png, "-q")
    assert code == 0
    width, height = png_size(png)
    assert width >= MIN_WIDTH and height >= MIN_HEIGHT
    assert width > 1200  # three panels need more room than the minimum
    assert warning_pixels(png) > 100  # the Laplacian's inverted elements, filled
    # parallelogram alone leaves nothing to fill in the warning colour
    clean = tmp_path / "clean.png"
    assert run("compare", SPIKE, "-m", "parallelogram", "--plot", clean, "-q")[0] == 0
    assert warning_pixels(clean) == 0
    assert "matplotlib.pyplot" not in sys.modules  # drawn on the Agg canvas: no GUI, no window
    assert sorted(p.name for p in tmp_path.iterdir()) == ["clean.png", "spike.png"]


def test_hex_compare_and_quality_plots(run, tmp_path):
    points, hexes = perturbed_box(5, 0.45, seed=3)
    path = tmp_path / "box.vtu"
    meshio.write(path, meshio.Mesh(points, [("hexahedron", hexes)]))
    code, out, _ = run("compare", path, "--json", "--plot", tmp_path / "box.png")
    assert code == 0
    data = json.loads(out)
    assert "outside_nodes" not in data["before"]  # only checked for planar quads
    assert data["before"]["inverted"] > 0
    assert min(png_size(tmp_path / "box.png")) >= MIN_HEIGHT
    assert warning_pixels(tmp_path / "box.png") > 0
    code, _, _ = run("quality", path, "--plot", tmp_path / "q.png", "-q")
    assert code == 0 and png_size(tmp_path / "q.png") >= (MIN_WIDTH, MIN_HEIGHT)


def test_quality_plot_in_svg_and_pdf(run, tmp_path):
    for name in ("q.svg", "q.pdf"):
        assert run("quality", SPIKE, "--plot", tmp_path / name, "-q")[0] == 0
    assert (tmp_path / "q.svg").read_text().lstrip().startswith("<?xml")
    assert (tmp_path / "q.pdf").read_bytes().startswith(b"%PDF")


@pytest.mark.parametrize("target", ["picture.gif", "no/such/dir/picture.png"])
def test_bad_plot_target_fails_before_any_work(run, tmp_path, target):
    _one_line_error(*run("compare", SPIKE, "--plot", tmp_path / target)[::2])
    _one_line_error(*run("quality", SPIKE, "--plot", tmp_path / target)[::2])
    assert list(tmp_path.iterdir()) == []


def test_missing_plot_extra_is_one_line_with_the_install_command(run, tmp_path, monkeypatch):
    real_import = builtins.__import__

    def no_matplotlib(name, *args, **kwargs):
        if name == "matplotlib" or name.startswith("matplotlib."):
            raise ImportError(f"No module named {name!r}")
        return real_import(name, *args, **kwargs)

    for name in [m for m in sys.modules if m == "matplotlib" or m.startswith("matplotlib.")]:
        monkeypatch.delitem(sys.modules, name)
    monkeypatch.setattr(builtins, "__import__", no_matplotlib)
    for command in ("compare", "quality"):
        code, out, err = run(command, SPIKE, "--plot", tmp_path / "x.png", "--json")
        _one_line_error(code, err)
        assert "pip install 'meshsmooth[plot]'" in err and out == ""
    assert list(tmp_path.iterdir()) == []
    # without --plot nothing needs matplotlib
    assert run("compare", SPIKE, "-m", "laplace", "-q")[0] == 0


def test_compare_usage_errors(run, tmp_path):
    _one_line_error(*run("compare", SPIKE, "--exact", "-t", "1e-3")[::2])
    _one_line_error(*run("compare", SPIKE, "-m", "nonsense")[::2])
    _one_line_error(*run("compare", tmp_path / "none.msh")[::2])
    curved = tmp_path / "curved.vtu"
    pts = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0.5], [0, 1, 0], [2, 0, 0], [2, 1, 0]], float)
    meshio.write(curved, meshio.Mesh(pts, [("quad", np.array([[0, 1, 2, 3], [1, 4, 5, 2]]))]))
    _one_line_error(*run("compare", curved)[::2])
    # quality --plot drew it edge-on along z (a cylinder patch came out as one arc)
    picture = tmp_path / "curved.png"
    _one_line_error(*run("quality", curved, "--plot", picture)[::2])
    assert not picture.exists()
    assert run("quality", curved, "-q")[0] == 0  # the report alone measures it


def test_panel_counts_and_table_use_invalid_when_the_metrics_have_it():
    metrics = {"inverted": np.array([True, False, False]), "invalid": np.array([True, True, False]),
               "q": np.zeros(3), "scaled_jacobian": np.ones(3), "Q": np.zeros(3)}
    panel = plot.Panel("m", "", np.zeros((4, 3)), metrics, np.array([False, True, True, False]))
    assert plot.counts(panel) == {"inverted": 1, "invalid": 2, "outside": 2}
    (block,) = report.quality_blocks([metrics], 4)
    assert block["invalid"] == 2
    assert "invalid" in report.comparison_table("t", {"a": block}).columns[0]._cells
    without = {k: v for k, v in block.items() if k != "invalid"}
    assert "invalid" not in report.comparison_table("t", {"a": without}).columns[0]._cells


def test_a_failed_write_leaves_no_picture(run, tmp_path, monkeypatch):
    import matplotlib.figure

    def disk_full(self, file, **kwargs):
        file.write(PNG_SIGNATURE)  # half a picture, then the disk is full
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(matplotlib.figure.Figure, "savefig", disk_full)
    code, _, err = run("compare", SPIKE, "-m", "laplace", "--plot", tmp_path / "x.png", "-q")
    _one_line_error(code, err)
    assert "No space left on device" in err and list(tmp_path.iterdir()) == []


def test_a_mesh_of_no_extent_is_refused_before_any_picture(run, tmp_path):
    """Its magnified view had identical limits (matplotlib's UserWarning, with -q too), and its
    report was all 1e30s: a mesh whose nodes all lie at one point is refused, one line, exit 2."""
    meshio.write(tmp_path / "point.vtu", meshio.Mesh(np.zeros((4, 3)), [("quad", np.array([[0, 1, 2, 3]]))]))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        code, _, err = run("quality", tmp_path / "point.vtu", "--plot", tmp_path / "q.png", "-q")
    assert code == 2 and "every node lies at one point" in err and not (tmp_path / "q.png").exists()


def test_compare_measures_what_smooth_writes_for_float32_points(run, tmp_path):
    """compare measured the float64 result, smooth the float32 points it writes: on a float32
    mesh far from the origin they disagreed (min scaled Jacobian 0.8475 against 0.8290)."""
    mesh = meshio.read(SAMPLES / "plate_hole_quads.msh")
    points = (mesh.points + [30000.0, 0.0, 0.0]).astype(np.float32)
    meshio.write(tmp_path / "far.vtu", meshio.Mesh(points, [b for b in mesh.cells if b.type == "quad"]))
    code, out, _ = run("compare", tmp_path / "far.vtu", "-m", "laplace", "--json")
    assert code == 0
    compared = json.loads(out)["methods"][0]["after"]["scaled_jacobian"]["min"]
    code, out, _ = run("smooth", tmp_path / "far.vtu", tmp_path / "o.vtu", "-m", "laplace",
                       "-q", "--report", "-")
    assert code == 0 and json.loads(out)["after"]["scaled_jacobian"]["min"] == compared


def test_the_legend_names_what_is_filled_red():
    """Hexes invalid but not inverted (a fold inside, every corner positive) were filled red
    under the legend "inverted", beside a title of 0 inverted; and "inverted" was in the legend
    where the only inverted hex was off the cut (nothing red on it)."""
    from meshsmooth_cli import domain, grids, quality
    from meshsmooth_cli.cells import HEXAHEDRON

    points, hexes = grids.box(4, 4, 4, (3.0, 3.0, 3.0))
    base = quality.element_metrics(points, hexes, HEXAHEDRON, None)
    on_cut = domain.cut_hexes(points, hexes, *domain.mid_plane(points, hexes)).elements
    none = np.zeros(len(hexes), bool)
    shown, hidden = none.copy(), none.copy()
    shown[on_cut[0]] = True
    hidden[np.setdiff1d(np.arange(len(hexes)), on_cut)[0]] = True

    def labels(inverted, invalid):
        metrics = base | {"inverted": inverted, "invalid": invalid}
        fig = plot.figure(hexes, HEXAHEDRON, None, [plot.Panel("m", "", points, metrics, None)], "t")
        found = {label for ax in fig.axes for label in ax.get_legend_handles_labels()[1]}
        return found - {"m"}  # the histograms' panel label

    assert labels(shown, shown) == {"inverted"}
    assert labels(none, shown) == {"inverted or invalid"}
    assert labels(hidden, hidden) == {"inverted, off the cut"}
