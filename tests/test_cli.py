"""The command line: exit codes, the JSON contract, and no output file after a failure."""

from __future__ import annotations

import importlib.util
import io
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import meshio
import numpy as np
import pytest

from meshsmooth_cli import grids

from .conftest import SAMPLES

STATS_KEYS = {"min", "mean", "max", "histogram"}


@pytest.fixture
def no_smoothing(monkeypatch):
    """Fails the test if a run gets as far as smoothing (checks that must come first)."""
    from meshsmooth_cli.commands import smooth as smooth_module

    def never(*args, **kwargs):
        raise AssertionError("smoothed although the output cannot be written")

    monkeypatch.setattr(smooth_module, "smooth_mesh", never)


def _check_quality_block(block: dict) -> None:
    assert isinstance(block["inverted"], int)
    for name in ("Q", "q", "scaled_jacobian"):
        stats = block[name]
        assert STATS_KEYS <= set(stats)
        edges, counts = stats["histogram"]["edges"], stats["histogram"]["counts"]
        assert len(edges) == len(counts) + 1
        assert stats["min"] <= stats["mean"] <= stats["max"]


def test_the_wait_for_numba_beside_the_read_is_timed_apart_from_the_setup(run, tmp_path,
                                                                         quad_file, monkeypatch):
    """The loading thread's wait after the read is ``kernels``, not the mesh's setup."""
    import threading

    from meshsmooth_cli import preload

    def start(path):
        thread = threading.Thread(target=time.sleep, args=(0.4,))
        thread.start()
        return thread

    monkeypatch.setattr(preload, "start", start)
    rep = tmp_path / "report.json"
    code, _, _ = run("smooth", quad_file, tmp_path / "out.msh", "-m", "laplace", "--report", rep,
                     "-q")
    timings = json.loads(rep.read_text())["timings"]
    assert code == 0 and timings["read"] + timings["kernels"] >= 0.4
    assert timings["kernels"] > 0 and timings["setup"] < 0.2


def test_smooth_report_follows_the_json_contract(run, tmp_path, quad_file):
    out, rep = tmp_path / "out.msh", tmp_path / "report.json"
    code, stdout, _ = run("smooth", quad_file, out, "-m", "laplace", "-n", "4", "--report", rep,
                          "--bins", "7", "-q")
    assert code == 0 and stdout == ""
    data = json.loads(rep.read_text())
    assert {"input", "output", "method", "sweeps", "converged", "max_move", "timings", "elements",
            "nodes", "before", "after"} <= set(data)
    assert set(data["timings"]) == {"read", "kernels", "setup", "smooth", "quality", "write"}
    assert data["timings"]["kernels"] == 0  # a small file: numba is not loaded beside the read
    assert data["method"] == "laplace" and data["sweeps"] == 4 and data["converged"] is False
    assert data["elements"] == {"quad": 48}
    assert data["nodes"] == {"total": 63, "free": 35, "fixed": 28}
    for block in (data["before"], data["after"]):
        _check_quality_block(block)
        assert len(block["q"]["histogram"]["counts"]) == 7
        assert sum(block["q"]["histogram"]["counts"]) == 48
    # fixed bins for bounded metrics, shared bins for Q: before and after compare bin by bin
    assert data["before"]["q"]["histogram"]["edges"][0] == 0.0
    assert data["before"]["q"]["histogram"]["edges"][-1] == 1.0
    assert data["before"]["Q"]["histogram"]["edges"] == data["after"]["Q"]["histogram"]["edges"]
    assert data["after"]["Q"]["mean"] < data["before"]["Q"]["mean"]


def test_tolerance_reports_convergence(run, tmp_path, quad_file):
    rep = tmp_path / "r.json"
    code, _, _ = run("smooth", quad_file, tmp_path / "o.vtu", "-m", "parallelogram", "-t", "1e-6",
                     "--report", rep, "-q")
    assert code == 0
    data = json.loads(rep.read_text())
    assert data["converged"] is True and 1 < data["sweeps"] < 1000
    assert data["max_move"] < 1e-6 * data["length_scale"]
    run("smooth", quad_file, tmp_path / "o.vtu", "-m", "parallelogram", "-t", "1e-12", "-n", "3",
        "--report", rep, "-q")
    data = json.loads(rep.read_text())
    assert data["converged"] is False and data["sweeps"] == 3


def test_exact_report(run, tmp_path, quad_file):
    rep = tmp_path / "r.json"
    assert run("smooth", quad_file, tmp_path / "o.vtu", "-m", "parallelogram", "--exact", "--report",
               rep, "-q")[0] == 0
    data = json.loads(rep.read_text())
    assert data["converged"] is True and data["sweeps"] == 0 and data["max_move"] < 1e-9
    assert data["exact_solver"] == "splu"  # a small 2D system


def test_quality_json_on_stdout(run, quad_file):
    code, out, err = run("quality", quad_file, "--json", "--bins", "4")
    assert code == 0 and err == ""
    data = json.loads(out)
    assert data["elements"] == {"quad": 48} and data["nodes"]["total"] == 63
    _check_quality_block(data)
    assert len(data["scaled_jacobian"]["histogram"]["counts"]) == 4
    assert data["orientation"] == "counter-clockwise"


def test_quality_table_on_stderr(run, quad_file):
    code, out, err = run("quality", quad_file)
    assert code == 0 and out == ""
    assert "scaled_jacobian" in err and "inverted" in err


@pytest.mark.parametrize("width", [40, 60, 100])
def test_tables_keep_every_digit_on_narrow_terminals(width):
    """Below about 78 columns numbers were cut to "7.336…", losing their exponent (a skew
    minimum of 1.1e-09 read as 1.1); now they fold onto a second line, and the histogram is cut."""
    from rich.console import Console

    from meshsmooth_cli import report

    stats = {"min": 7.336123e-12, "mean": 0.5, "max": 1.128e-09,
             "histogram": {"edges": [0.0, 0.5, 1.0], "counts": [3, 4]}}
    console = Console(width=width, record=True, file=io.StringIO())
    console.print(report.quality_table("quality", {"before": {"inverted": 0, "Q": stats},
                                                    "after": {"inverted": 0, "Q": stats}}, {}))
    text = console.export_text()
    rows = [line.split("│") for line in text.splitlines() if line.count("│") == 7]
    column = {k: "".join(row[k].strip() for row in rows) for k in (3, 5)}  # min, max, folded
    assert "…" not in text and "7.336e-12" in column[3] and "1.128e-09" in column[5]


def test_smooth_prints_before_and_after_table(run, tmp_path, quad_file):
    code, out, err = run("smooth", quad_file, tmp_path / "o.vtu", "-m", "parallelogram")
    assert code == 0 and out == ""
    assert "before" in err and "after" in err and "10 sweeps" in err


def _one_line_error(code: int, err: str) -> None:
    assert code == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("meshsmooth: error:")
    assert "Traceback" not in err


@pytest.mark.parametrize("content", [b"", b"\x00\x01garbage\xff" * 50, b"$MeshFormat\n2.2 0 8\n"])
def test_unreadable_input_is_exit_2_and_writes_nothing(run, tmp_path, content):
    bad = tmp_path / "bad.msh"
    bad.write_bytes(content)
    out = tmp_path / "out.vtu"
    _one_line_error(*run("smooth", bad, out)[::2])
    assert not out.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.msh"]
    _one_line_error(*run("quality", bad)[::2])


def test_missing_input_and_unknown_format(run, tmp_path, quad_file):
    _one_line_error(*run("smooth", tmp_path / "none.msh", tmp_path / "o.vtu")[::2])
    (tmp_path / "x.unknownext").write_text("hello")
    _one_line_error(*run("quality", tmp_path / "x.unknownext")[::2])
    code, _, err = run("smooth", quad_file, tmp_path / "o.unknownext")
    _one_line_error(code, err)
    assert not (tmp_path / "o.unknownext").exists()


def test_mesh_without_quads_or_hexes(run, tmp_path):
    path = tmp_path / "tri.vtu"
    meshio.write(path, meshio.Mesh(np.eye(3), [("triangle", np.array([[0, 1, 2]]))]))
    code, _, err = run("smooth", path, tmp_path / "o.vtu")
    _one_line_error(code, err)
    assert "no quadrilateral or hexahedral" in err and not (tmp_path / "o.vtu").exists()


def test_out_of_range_node_index(run, tmp_path):
    path = tmp_path / "bad.vtu"
    meshio.write(path, meshio.Mesh(np.eye(3), [("quad", np.array([[0, 1, 2, 7]]))]))
    code, _, err = run("quality", path)
    _one_line_error(code, err)


@pytest.mark.parametrize("argv", [
    ["smooth", "--bogus"],
    ["smooth", "a.msh"],
    ["smooth", "IN.msh", "OUT.vtu", "-n", "0"],
    ["smooth", "IN.msh", "OUT.vtu", "-t", "-1"],
    ["smooth", "IN.msh", "OUT.vtu", "-m", "nonsense"],
    ["quality", "IN.msh", "--bins", "0"],
    ["frobnicate"],
])
def test_usage_errors_are_one_line_exit_2(run, argv):
    _one_line_error(*run(*argv)[::2])


def test_exact_with_sweeps_is_a_usage_error(run, tmp_path, quad_file):
    _one_line_error(*run("smooth", quad_file, tmp_path / "o.vtu", "--exact", "-n", "3")[::2])


def test_output_over_input_needs_in_place(run, tmp_path, quad_file):
    original = quad_file.read_bytes()
    _one_line_error(*run("smooth", quad_file, quad_file)[::2])
    assert quad_file.read_bytes() == original
    assert run("smooth", quad_file, quad_file, "--in-place", "-q")[0] == 0
    assert quad_file.read_bytes() != original


@pytest.mark.parametrize("value", ["0", "-1", "abc"])
def test_a_bad_thread_count_is_a_usage_error(run, tmp_path, quad_file, monkeypatch, value):
    monkeypatch.setenv("MESHSMOOTH_THREADS", value)
    _one_line_error(*run("smooth", quad_file, tmp_path / "o.vtu")[::2])
    assert not (tmp_path / "o.vtu").exists()


def test_outputs_that_cannot_be_named_or_reached(run, tmp_path, quad_file):
    """A name of 242-255 bytes failed (the temporary file's name was 14 bytes longer than
    NAME_MAX); a symlink loop as OUT or --report was an internal error."""
    long_name = tmp_path / ("x" * 250 + ".vtu")
    assert run("smooth", quad_file, long_name, "--report", tmp_path / ("y" * 250 + ".json"),
               "-q")[0] == 0
    assert meshio.read(long_name).points.shape[0] > 0
    (tmp_path / "a.vtu").symlink_to(tmp_path / "b.vtu")
    (tmp_path / "b.vtu").symlink_to(tmp_path / "a.vtu")
    code, _, err = run("smooth", quad_file, f"{tmp_path}/new.vtu/")  # was written as new.vtu
    _one_line_error(code, err)
    assert not (tmp_path / "new.vtu").exists()
    for argv in (("smooth", quad_file, tmp_path / "a.vtu"),
                 ("smooth", quad_file, tmp_path / "o.vtu", "--report", tmp_path / "a.vtu"),
                 ("quality", quad_file, "--fields", tmp_path / "a.vtu")):
        code, _, err = run(*argv)
        _one_line_error(code, err)
        assert "symbolic links" in err


def test_no_usable_temporary_directory_is_one_line(run, tmp_path, quad_file, monkeypatch):
    """Where TMPDIR, /tmp, /var/tmp, /usr/tmp and the current directory are all unwritable,
    ``tempfile.gettempdir`` raises: every command, --version too, printed its traceback, exit 1
    (``check``'s "fails"). --version works; a read that needs the copy is one line, exit 2."""
    import tempfile

    def none_usable():
        raise FileNotFoundError(2, "No usable temporary directory found in ['/tmp']")

    monkeypatch.setattr(tempfile, "gettempdir", none_usable)
    monkeypatch.setattr(tempfile, "mkdtemp", lambda *a, **k: none_usable())
    code, out, _ = run("--version")
    assert code == 0 and "version" in out
    code, _, err = run("check", quad_file)
    _one_line_error(code, err)
    assert "No usable temporary directory" in err and "set TMPDIR" in err


def test_limits_met_in_other_words_are_out_of_memory(run, quad_file, monkeypatch):
    """Under ``ulimit -v`` numba's LLVM library could not be mapped (an OSError chained to
    "failed to map segment") and a thread could not start: both were "internal error", exit 3."""
    from meshsmooth_cli import cli, meshfile

    def unmappable(*args, **kwargs):
        try:
            raise OSError("libllvmlite.so: failed to map segment from shared object")
        except OSError:
            raise OSError("Could not find/load shared object file 'libllvmlite.so'") from None

    def no_thread(*args, **kwargs):
        raise RuntimeError("can't start new thread")

    for failure in (unmappable, no_thread):
        monkeypatch.setattr(meshfile, "load", failure)  # looked up at each call (the commands
        # bind _common's own load when they are first imported)
        code, _, err = run("quality", quad_file)
        _one_line_error(code, err)
        assert err.startswith("meshsmooth: error: out of memory")
    assert cli._exhausted(RuntimeError("something else")) == ""


def test_a_signal_raised_in_a_library_callback_prints_no_traceback():
    """A signal's exception raised in a C library's callback (numba storing a kernel in its cache)
    is reported by Python as unraisable: 12 lines before the signal's own. Only other exceptions
    reach the hook."""
    from types import SimpleNamespace

    from meshsmooth_cli import cli

    seen = []
    for exc in (cli.Interrupted(), cli.Terminated(), ValueError("a real one")):
        cli._unraisable(seen.append, SimpleNamespace(exc_value=exc))
    assert [type(u.exc_value) for u in seen] == [ValueError]
    before = sys.unraisablehook  # a run sets the filter and puts the hook back after
    assert cli.main(["--version"]) == 0 and sys.unraisablehook is before


def test_a_full_temporary_directory_is_a_file_error(run, tmp_path, quad_file, monkeypatch):
    """The reader and the writer copy through TMPDIR: a full one was an internal error (exit 3)."""
    import errno

    from meshsmooth_cli.meshfile import reading, writing

    def full(*args, **kwargs):
        raise OSError(errno.ENOSPC, "No space left on device")

    with monkeypatch.context() as patch:
        patch.setattr(reading, "scratch_directory", full)
        code, _, err = run("quality", quad_file)
    _one_line_error(code, err)
    assert "temporary copy" in err and "No space left" in err
    monkeypatch.setattr(writing, "scratch_directory", full)
    code, _, err = run("smooth", quad_file, tmp_path / "o.vtu")
    _one_line_error(code, err)
    assert "temporary file" in err and not (tmp_path / "o.vtu").exists()


def test_an_internal_error_is_exit_3_with_or_without_its_traceback(run, quad_file, monkeypatch):
    """With MESHSMOOTH_DEBUG the error was re-raised: Python's exit 1, ``check``'s "fails"."""
    from meshsmooth_cli.commands import check

    def bug(*args, **kwargs):
        raise ZeroDivisionError("a bug")

    monkeypatch.setattr(check, "metrics", bug)
    code, _, err = run("check", quad_file)
    assert code == 3 and err.count("\n") == 1 and "internal error: ZeroDivisionError" in err
    monkeypatch.setenv("MESHSMOOTH_DEBUG", "1")
    code, _, err = run("check", quad_file)
    assert code == 3 and "Traceback" in err and "ZeroDivisionError: a bug" in err

    def no_memory(*args, **kwargs):
        raise MemoryError

    monkeypatch.setattr(check, "metrics", no_memory)
    code, _, err = run("check", quad_file)  # the machine's limit, not a bug (was exit 3)
    _one_line_error(code, err)
    assert "out of memory" in err


def test_repeated_elements_get_fields_and_file_indices(run, tmp_path):
    """A file that repeats an element among the others: ``--fields`` was an internal error (one
    value per distinct element), and ``--worst`` gave indices among the distinct elements."""
    points, quads = grids.rectangle(4, 4, (3.0, 3.0))
    points[10, :2] += [0.45, 0.4]  # node (2, 2): quad 8 (the last one) gets the worst corner
    cells = np.vstack([quads[:5], quads[2:3], quads[5:]])  # quad 2 again, at file index 5
    meshio.write(tmp_path / "rep.vtu", meshio.Mesh(points, [("quad", cells)]))
    code, out, _ = run("quality", tmp_path / "rep.vtu", "--json", "--worst", "1",
                       "--fields", tmp_path / "f.vtu")
    assert code == 0 and json.loads(out)["worst"][0]["element"] == 9  # quad 8, after the repeat
    sj = meshio.read(tmp_path / "f.vtu").cell_data["scaled_jacobian"][0]
    assert len(sj) == 10 and sj[5] == sj[2] and sj[9] == sj.min()
    code, out, _ = run("check", tmp_path / "rep.vtu", "--min-scaled-jacobian", "0.99", "--json")
    assert code == 1 and json.loads(out)["failed"][0]["worst"][0]["element"] == 9


def test_guard_and_validity_only_guard_are_alternatives(run, tmp_path, quad_file):
    _one_line_error(*run("smooth", quad_file, tmp_path / "o.vtu", "--guard",
                         "--guard-validity-only")[::2])


def test_a_msh_file_of_neither_format_says_so(run, tmp_path):
    """.msh is Gmsh's and ANSYS's extension: text of neither was reported as ANSYS's failure."""
    (tmp_path / "notes.msh").write_text('{"a": 1}\n')
    code, _, err = run("quality", tmp_path / "notes.msh")
    _one_line_error(code, err)
    assert "neither a Gmsh file" in err


def test_a_report_or_picture_never_replaces_a_mesh(run, tmp_path, quad_file):
    """--report, --fields and --plot naming the input (or OUT) are refused before any work: the
    report went over the input mesh, exit 0. One device may take several outputs."""
    original = quad_file.read_bytes()
    out = tmp_path / "o.vtu"
    for argv in (("smooth", quad_file, out, "--report", quad_file),
                 ("smooth", quad_file, out, "--report", out),
                 ("smooth", quad_file, quad_file, "--in-place", "--report", quad_file),
                 ("quality", quad_file, "--plot", tmp_path / "p.png", "--fields", tmp_path / "p.png"),
                 ("compare", quad_file, "--plot", quad_file, "--format", "vtu")):
        _one_line_error(*run(*argv)[::2])
        assert quad_file.read_bytes() == original and not out.exists()
    assert run("smooth", quad_file, "/dev/null", "--out-format", "vtu", "--report", "/dev/null",
               "-q")[0] == 0


def test_unwritable_output_is_exit_2(run, tmp_path, quad_file):
    _one_line_error(*run("smooth", quad_file, tmp_path / "no" / "such" / "dir.vtu")[::2])


def test_help_and_version(run):
    assert run("--help")[0] == 0
    code, out, _ = run("--version")
    assert code == 0 and "meshsmooth" in out


def test_a_bare_meshsmooth_prints_the_help_as_it_reads(run):
    """Without a command: the usage and the command list on stderr, line by line, and exit 2
    (it was folded into one "error:" line)."""
    code, out, err = run()
    assert code == 2 and out == ""
    lines = err.splitlines()
    assert lines[0].startswith("Usage: meshsmooth") and "error" not in err
    assert any(line.split()[:1] == ["smooth"] for line in lines)


def test_console_script_end_to_end(tmp_path):
    """The installed command, as a shell or a Makefile runs it."""
    out = tmp_path / "smoothed.vtu"
    result = subprocess.run(
        [sys.executable, "-m", "meshsmooth_cli", "smooth", SAMPLES / "spike_tfi.msh", out, "-q"],
        capture_output=True, text=True, check=False)
    assert result.returncode == 0 and result.stderr == "" and out.exists()
    result = subprocess.run([sys.executable, "-m", "meshsmooth_cli", "quality", "nowhere.msh"],
                            capture_output=True, text=True, check=False)
    assert result.returncode == 2 and result.stderr.count("\n") == 1


@pytest.mark.parametrize("command", [["check"], ["quality", "--json"]])
def test_check_and_quality_import_no_scipy(tmp_path, command):
    """A check imports neither scipy (0.2-0.4 s, which ``find ... -exec meshsmooth check`` pays
    per file) nor unittest.mock; only the subcommand run is imported."""
    probe = ("import sys; from meshsmooth_cli.cli import main; code = main(sys.argv[1:]); "
             "loaded = [m for m in sys.modules if m.split('.')[0] == 'scipy' or m == 'unittest.mock' "
             "or m.startswith('meshsmooth_cli.commands.') and m != 'meshsmooth_cli.commands._common' "
             "and m != 'meshsmooth_cli.commands.' + sys.argv[1]]; "
             "print(code, loaded, file=sys.stderr)")
    for sample in ("spike_tfi.msh", "plate_hole_hexes.vtu", "notch_tfi.inp"):
        result = subprocess.run([sys.executable, "-c", probe, *command, str(SAMPLES / sample)],
                                capture_output=True, text=True, check=False)
        code, loaded = result.stderr.splitlines()[-1].split(" ", 1)
        assert code in ("0", "1") and loaded == "[]", result.stderr  # a verdict, no scipy


@pytest.mark.parametrize("limit", [20, 45, 74, 1000])
def test_the_help_lists_each_commands_own_first_line(limit):
    """``--help`` lists the subcommands from ``cli.COMMANDS`` without importing them: each line
    is the one the command's own help gives, cut as click cuts it."""
    import click

    from meshsmooth_cli.cli import COMMANDS, cli

    context = click.Context(cli)
    for name, line in COMMANDS.items():
        command = cli.get_command(context, name)
        assert click.Command(name, help=line).get_short_help_str(limit) == \
            command.get_short_help_str(limit)


def test_help_imports_no_command():
    probe = ("import sys; from meshsmooth_cli.cli import main; code = main(['--help']); "
             "print(code, [m for m in sys.modules if m.startswith('meshsmooth_cli.commands') "
             "or m in ('numpy', 'meshio')], file=sys.stderr)")
    result = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True,
                            check=False)
    assert all(name in result.stdout for name in ("check", "compare", "quality", "smooth"))
    assert result.stderr.splitlines()[-1] == "0 []", result.stderr


def test_version_imports_neither_numpy_nor_meshio():
    """``meshsmooth --version`` (a script's check that the tool is there) loads click alone: numpy
    and meshio came in with the signal handlers' module and took it from 0.16 to 0.45 s."""
    probe = ("import sys; from meshsmooth_cli.cli import main; code = main(['--version']); "
             "print(code, [m for m in ('numpy', 'meshio', 'scipy') if m in sys.modules], "
             "file=sys.stderr)")
    result = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True,
                            check=False)
    assert "version" in result.stdout
    assert result.stderr.splitlines()[-1] == "0 []", result.stderr


def test_a_signal_is_reported_whatever_its_exception_became(run, quad_file, monkeypatch):
    """numpy's C code can put its own error in place of a signal's exception: a SIGTERM during a
    read came out as "cannot read as gmsh: expected str, ..." (exit 2), or as exit 1."""
    import signal

    from meshsmooth_cli import cli
    from meshsmooth_cli.commands import check

    def replaced(*args, **kwargs):
        try:
            cli._terminate(signal.SIGTERM, None)
        except BaseException:
            raise TypeError("expected str, bytes or os.PathLike object") from None

    monkeypatch.setattr(check, "metrics", replaced)
    code, _, err = run("check", quad_file)
    assert code == 143 and err == "meshsmooth: error: terminated\n"


def test_sigterm_leaves_no_temporary_file(tmp_path):
    """Python's default SIGTERM ends the process at once: a partial ``.OUT.*.tmp`` beside OUT and
    the read's copy of the input in TMPDIR stayed behind. Now it unwinds as Ctrl-C does."""
    import signal
    import time

    points, quads = grids.rectangle(300, 300, (1.0, 1.0))
    source = tmp_path / "in.msh"
    meshio.write(source, meshio.Mesh(points, [("quad", quads)]), file_format="gmsh22", binary=False)
    scratch, out = tmp_path / "tmp", tmp_path / "out"
    scratch.mkdir()
    out.mkdir()
    process = subprocess.Popen(
        [sys.executable, "-m", "meshsmooth_cli", "smooth", source, out / "o.msh", "-m", "laplace", "-q"],
        stderr=subprocess.PIPE, text=True, env=dict(os.environ, TMPDIR=str(scratch)))
    deadline = time.monotonic() + 60
    while not any(scratch.iterdir()) and process.poll() is None and time.monotonic() < deadline:
        time.sleep(0.005)  # until the read has made its copy of the input
    process.send_signal(signal.SIGTERM)
    _, err = process.communicate(timeout=60)
    assert process.returncode == 143 and err.strip() == "meshsmooth: error: terminated"
    assert not list(scratch.iterdir()) and not list(out.iterdir())


@pytest.mark.parametrize("signal_name, code, word", [("SIGINT", 130, "interrupted"),
                                                      ("SIGTERM", 143, "terminated")])
def test_a_signal_during_the_imports_is_one_line(signal_name, code, word):
    """The imports take 0.3-0.8 s; a Ctrl-C then printed Python's traceback of them, and a
    SIGTERM ended the process without a word."""
    program = "\n".join([
        "import builtins, os, signal, sys",
        "real = builtins.__import__",
        "def interrupted(name, *args):",
        "    if name == 'cli':  # the relative import of meshsmooth_cli.cli",
        f"        os.kill(os.getpid(), signal.{signal_name})",
        "    return real(name, *args)",
        "builtins.__import__ = interrupted",
        "from meshsmooth_cli.__main__ import main",
        "sys.exit(main())",
    ])
    result = subprocess.run([sys.executable, "-c", program], capture_output=True, text=True,
                            check=False)
    assert result.returncode == code and result.stderr == f"meshsmooth: error: {word}\n"


@pytest.mark.parametrize("swallowed", [False, True])
@pytest.mark.parametrize("where", ["imports", "run"])
def test_a_signal_is_one_line_and_its_exit_code_even_if_swallowed(where, swallowed):
    """Ctrl-C during a run printed an empty line first (click's, for a KeyboardInterrupt); a
    signal whose exception a callback swallowed ("Exception ignored in ...") let the run go on
    to exit 0, so `timeout` could not stop it."""
    kill = "os.kill(os.getpid(), signal.SIGINT)"
    if swallowed:
        kill = f"exec('try:\\n    {kill}\\nexcept BaseException:\\n    pass')"
    if where == "imports":  # the relative import of meshsmooth_cli.cli
        hook = ["import builtins", "real = builtins.__import__",
                f"builtins.__import__ = lambda name, *a: ({kill} if name == 'cli' else None) "
                "or real(name, *a)"]
    else:
        hook = ["import meshsmooth_cli.commands.quality as q", "real = q.metrics",
                f"q.metrics = lambda *a: {kill} or real(*a)"]
    program = "\n".join(["import os, signal, sys", *hook, "from meshsmooth_cli.__main__ import main",
                         f"sys.argv = ['meshsmooth', 'quality', {str(SAMPLES / 'spike_tfi.msh')!r}, '-q']",
                         "sys.exit(main())"])
    result = subprocess.run([sys.executable, "-c", program], capture_output=True, text=True, check=False)
    assert result.returncode == 130 and result.stderr == "meshsmooth: error: interrupted\n"


def test_exit_codes_hold_when_stderr_is_closed():
    """With 2>&- every run exited 1 (a failed check's code): sys.stderr is None then."""
    for args, code in (("check", 0), ("quality", 0)):
        line = f'"{sys.executable}" -m meshsmooth_cli {args} "{SAMPLES / "spike_tfi.msh"}" 2>&-'
        assert subprocess.run(line, shell=True, check=False).returncode == code
    missing = f'"{sys.executable}" -m meshsmooth_cli check missing.msh 2>&-'
    assert subprocess.run(missing, shell=True, check=False).returncode == 2


def test_out_as_dev_stdout_writes_into_the_shells_file(tmp_path):
    """/dev/stdout led to the file of `>> log`: the mesh was renamed over it (a new inode: what the
    log held was lost), or opened again and truncated."""
    log = tmp_path / "log.txt"
    log.write_text("earlier lines\n")
    line = (f'"{sys.executable}" -m meshsmooth_cli smooth "{SAMPLES / "spike_tfi.msh"}" /dev/stdout '
            f'--out-format vtu -q >> "{log}"')
    inode = log.stat().st_ino
    assert subprocess.run(line, shell=True, check=False).returncode == 0
    text = log.read_text()
    assert text.startswith("earlier lines\n<?xml") and log.stat().st_ino == inode


def test_a_picture_of_a_file_whose_name_is_not_utf8(run, tmp_path, quad_file):
    """matplotlib refused the title (an internal error after all the work)."""
    pytest.importorskip("matplotlib")
    name = tmp_path / os.fsdecode(b"in_\xe9.vtu")
    name.write_bytes(quad_file.read_bytes())
    code, _, err = run("quality", name, "--plot", tmp_path / "q.png", "-q")
    assert code == 0 and (tmp_path / "q.png").stat().st_size > 0, err


@pytest.mark.parametrize("shell_redirect", [">&-", ">/dev/full"])
def test_json_that_cannot_reach_stdout_is_an_error(tmp_path, shell_redirect):
    """A closed stdout lost the JSON with exit 0; a full one was an internal error (exit 3)."""
    if not Path("/dev/full").exists():
        pytest.skip("no /dev/full here")
    command = f'"{sys.executable}" -m meshsmooth_cli quality "{SAMPLES / "spike_tfi.msh"}" --json'
    result = subprocess.run(f"{command} {shell_redirect}", shell=True, capture_output=False,
                            stderr=subprocess.PIPE, text=True, check=False)
    assert result.returncode == 2 and result.stderr.count("\n") == 1 and "stdout" in result.stderr


@pytest.mark.parametrize("command", ["quality --fields", "quality --plot", "compare --plot"])
def test_json_that_cannot_reach_stdout_leaves_no_output_file(tmp_path, command):
    """The fields or the picture were in place before the JSON failed: exit 2 left them."""
    if not Path("/dev/full").exists():
        pytest.skip("no /dev/full here")
    pytest.importorskip("matplotlib")
    name, option = command.split()
    out = tmp_path / ("out.vtu" if option == "--fields" else "out.png")
    extra = "-m laplace" if name == "compare" else ""
    line = (f'"{sys.executable}" -m meshsmooth_cli {name} "{SAMPLES / "spike_tfi.msh"}" {option} '
            f'"{out}" {extra} --json >/dev/full')
    result = subprocess.run(line, shell=True, stderr=subprocess.PIPE, text=True, check=False)
    assert result.returncode == 2 and "stdout" in result.stderr
    assert list(tmp_path.iterdir()) == []


def test_json_output_keeps_the_warnings_on_stderr(run, tmp_path, quad_file):
    """--json dropped every warning (only -q promises that): stdout holds the JSON alone."""
    misnamed = tmp_path / "grid.msh"  # a .vtu by its content
    misnamed.write_bytes(quad_file.read_bytes())
    for command in (("quality",), ("check",), ("compare", "-m", "laplace")):
        code, out, err = run(*command, misnamed, "--json")
        assert code == 0 and "warning" in err and json.loads(out)
        assert run(*command, misnamed, "--json", "-q")[2] == ""


@pytest.mark.parametrize("args, code", [(("check", "spike_tfi.msh"), 0), (("check", "missing.msh"), 2),
                                        (("check", "spike_tfi.msh", "--min-scaled-jacobian", "0.99"), 1),
                                        (("quality", "spike_tfi.msh"), 0)])
def test_exit_codes_hold_when_stderr_cannot_be_written(args, code):
    """A full stderr (a CI log on a full disk) made every run exit 1, a failed check's code: the
    table's write failed, then the internal error's line, then Python's shutdown flush."""
    if not Path("/dev/full").exists():
        pytest.skip("no /dev/full here")
    argv = " ".join(f'"{SAMPLES / a}"' if a.endswith(".msh") else a for a in args)
    result = subprocess.run(f'"{sys.executable}" -m meshsmooth_cli {argv} 2>/dev/full', shell=True,
                            check=False)
    assert result.returncode == code


def test_default_method_is_auto_and_reports_its_chain(run, tmp_path):
    source = Path(__file__).resolve().parent / "data" / "tangled" / "gear_quads.msh"
    out, rep = tmp_path / "out.msh", tmp_path / "r.json"
    code, _, err = run("smooth", source, out, "--report", rep)
    assert code == 0
    data = json.loads(rep.read_text())
    assert data["method"] == "auto" and data["guarded"] is True
    assert data["chain"][0] == "untangle" and data["untangled"] == data["before"]["inverted"] > 0
    assert data["after"]["inverted"] == 0
    assert data["after"]["scaled_jacobian"]["min"] > data["before"]["scaled_jacobian"]["min"]
    assert {"input", "candidates", "max-min", "seconds", "improved"} <= set(data["auto"])
    assert "chain" in err and "untangle" in err


def test_guard_option_reports_rejections(run, tmp_path):
    source = SAMPLES / "spike_tfi.msh"
    rep = tmp_path / "r.json"
    code, _, err = run("smooth", source, tmp_path / "o.vtu", "-m", "laplace", "-n", "20", "--guard",
                       "--report", rep)
    assert code == 0 and "moves rejected" in err
    data = json.loads(rep.read_text())
    assert data["after"]["inverted"] == 0 and data["guard"]["proposed"] > 0
    code, _, _ = run("smooth", source, tmp_path / "o.vtu", "-m", "laplace", "-n", "20", "--report",
                     rep, "-q")
    assert json.loads(rep.read_text())["after"]["inverted"] > 0  # unguarded, it folds
    code, _, _ = run("smooth", source, tmp_path / "o.vtu", "-m", "laplace", "--exact",
                     "--guard-validity-only", "--report", rep, "-q")
    data = json.loads(rep.read_text())
    assert code == 0 and data["after"]["inverted"] == 0 and data["guarded"] is True


@pytest.mark.parametrize("method", ["auto", "untangle"])
@pytest.mark.parametrize("extra", [["--exact"], ["-t", "1e-3"]])
def test_auto_and_untangle_take_no_exact_or_tolerance(run, tmp_path, quad_file, method, extra):
    _one_line_error(*run("smooth", quad_file, tmp_path / "o.vtu", "-m", method, *extra)[::2])
    assert not (tmp_path / "o.vtu").exists()


def test_smooth_takes_a_tilted_plane_in_float32_and_refuses_a_curved_surface(run, tmp_path):
    """VTK files often hold Float32 points: a tilted planar mesh then lies about 1e-7 of its
    coordinates off its plane and is smoothed, staying in it, written in Float32 again; a
    half cylinder is refused with one line and exit 2, leaving no output file."""
    x, y = np.meshgrid(np.linspace(0.0, 2.0, 9), np.linspace(0.0, 1.0, 6))
    flat = np.column_stack([x.ravel(), y.ravel(), np.zeros(x.size)])
    flat[20, :2] += [0.1, 0.05]  # an interior node off its place: something to smooth
    i = (np.arange(8)[None, :] + 9 * np.arange(5)[:, None]).ravel()
    quads = np.column_stack([i, i + 1, i + 10, i + 9])
    rotation = np.linalg.qr(np.random.default_rng(3).normal(size=(3, 3)))[0]
    tilted = (flat @ rotation.T + [40.0, 7.0, -3.0]).astype(np.float32)
    src, out = tmp_path / "tilted.vtu", tmp_path / "out.vtu"
    meshio.write(src, meshio.Mesh(tilted, [("quad", quads)]))
    code, _, err = run("smooth", src, out, "-m", "laplace", "-q")
    assert code == 0, err
    result = meshio.read(out)
    assert result.points.dtype == np.float32
    normal = rotation[:, 2]
    heights = (result.points.astype(float) - tilted[0]) @ normal
    assert np.abs(heights).max() < 1e-5 and not np.array_equal(result.points, tilted)
    theta, z = np.meshgrid(np.linspace(0.0, np.pi, 9), np.linspace(0.0, 1.0, 6))
    cylinder = np.column_stack([np.cos(theta.ravel()), np.sin(theta.ravel()), z.ravel()])
    curved, out2 = tmp_path / "curved.vtu", tmp_path / "out2.vtu"
    meshio.write(curved, meshio.Mesh(cylinder, [("quad", quads)]))
    code, _, err = run("smooth", curved, out2, "-q")
    assert code == 2 and "do not lie in one plane" in err and len(err.strip().splitlines()) == 1
    assert not out2.exists()


@pytest.mark.parametrize("argv", [("smooth", "OUT", "-m", "laplace", "-t", "nan"),
                                  ("smooth", "OUT", "-m", "laplace", "-t", "inf"),
                                  ("check", "--min-scaled-jacobian", "nan"),
                                  ("check", "--max-skew", "inf")])
def test_a_threshold_or_tolerance_that_is_not_a_finite_number_is_a_usage_error(run, tmp_path,
                                                                              quad_file, argv):
    """click's float ranges let nan through (it compares false with every bound): -t nan ran
    every sweep, and check --min-scaled-jacobian nan failed every mesh with exit 1."""
    out = tmp_path / "out.vtu"
    command, *rest = argv
    args = [command, quad_file, *[out if a == "OUT" else a for a in rest]]
    code, _, err = run(*args)
    assert code == 2 and "not a finite number" in err and not out.exists()


@pytest.mark.parametrize("out_name, cells", [("out.stl", "quad"), ("out.off", "quad"),
                                             ("out.wkt", "hexahedron"), ("out.ply", "hexahedron")])
def test_a_format_that_cannot_hold_the_elements_is_refused_before_smoothing(run, tmp_path,
                                                                            out_name, cells,
                                                                            no_smoothing):
    """meshio's STL, OFF and WKT writers keep triangles only, and PLY no volume cells: the
    quads or hexes were dropped without a word (an .stl of a quad mesh was empty, exit 0)."""
    if cells == "quad":
        points, elements = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], float), [[0, 1, 2, 3]]
    else:
        points = np.array([[x, y, z] for z in (0, 1) for y in (0, 1) for x in (0, 1)], float)
        elements = [[0, 1, 3, 2, 4, 5, 7, 6]]
    src, out = tmp_path / "in.vtu", tmp_path / out_name
    meshio.write(src, meshio.Mesh(points, [(cells, np.array(elements))]))
    code, _, err = run("smooth", src, out, "-q")
    assert code == 2 and "cannot hold" in err and len(err.strip().splitlines()) == 1
    assert not out.exists()


def test_obj_output_keeps_the_quads_and_says_which_cells_it_drops(run, tmp_path):
    """OBJ holds triangles and quads; meshio failed on a Gmsh file's boundary lines after the
    whole run. They are left out, with one warning line."""
    x, y = np.meshgrid(np.arange(4.0), np.arange(4.0))
    points = np.column_stack([x.ravel(), y.ravel(), np.zeros(16)])
    points[5, :2] += 0.3
    i = (np.arange(3)[None, :] + 4 * np.arange(3)[:, None]).ravel()
    quads = np.column_stack([i, i + 1, i + 5, i + 4])
    lines = np.array([[0, 1], [1, 2], [2, 3]])
    src, out = tmp_path / "in.vtu", tmp_path / "out.obj"
    meshio.write(src, meshio.Mesh(points, [("line", lines), ("quad", quads)]))
    code, _, err = run("smooth", src, out, "-m", "laplace")
    assert code == 0 and "obj cannot hold cells line; not written" in err
    written = meshio.read(out)
    assert [b.type for b in written.cells] == ["quad"] and len(written.cells[0].data) == 9
    assert not np.allclose(written.points[5], points[5])


def test_integer_coordinates_are_written_as_floats_not_truncated(run, tmp_path):
    """A legacy VTK file may hold integer points: meshio reads them as int32, and the smoothed
    coordinates were cast back to int32 (truncated) on writing."""
    lines = ["# vtk DataFile Version 4.2", "ints", "ASCII", "DATASET UNSTRUCTURED_GRID", "POINTS 16 int"]
    lines += [f"{10 * (k % 4) + (7 if k == 6 else 0)} {10 * (k // 4) + (3 if k == 6 else 0)} 0"
              for k in range(16)]  # node 6 off the grid: node 5's average is no integer
    cells = [f"4 {a} {a + 1} {a + 5} {a + 4}" for a in (j * 4 + i for j in range(3) for i in range(3))]
    lines += ["CELLS 9 45", *cells, "CELL_TYPES 9", *["9"] * 9]
    src, out = tmp_path / "ints.vtk", tmp_path / "out.vtk"
    src.write_text("\n".join(lines) + "\n")
    assert meshio.read(src).points.dtype.kind == "i"
    code, _, err = run("smooth", src, out, "-m", "laplace", "-n", "1", "-q")
    assert code == 0, err
    written = meshio.read(out).points
    assert written.dtype == np.float64
    assert not np.allclose(written[5, :2], np.round(written[5, :2]))


@pytest.mark.parametrize("offset, kept", [(1e3, True), (1e5, False)])
def test_float32_output_is_what_the_report_measures(run, tmp_path, offset, kept):
    """Float32 input stays float32 unless rounding the result would invert elements (far from the
    origin a float32 step is a few percent of an edge): then float64, with a warning. Either way
    the report's "after" is the written file's."""
    from meshsmooth_cli import meshfile, quality

    em = meshfile.load(Path(__file__).parent / "data" / "tangled" / "gear_quads.msh")
    src, out, rep = tmp_path / "in.vtu", tmp_path / "out.vtu", tmp_path / "r.json"
    points = (em.points + [offset, offset, 0.0]).astype(np.float32)
    meshio.write(src, meshio.Mesh(points, [("quad", em.elements)]))
    code, _, err = run("smooth", src, out, "--report", rep)
    assert code == 0, err
    written = meshio.read(out)
    assert (written.points.dtype == np.float32) == kept
    assert ("written with float64 coordinates" in err) == (not kept)
    p = written.points.astype(np.float64)
    flags, sj = quality.inverted_and_scaled_jacobian(p, em.elements, em.kind,
                                                     quality.quad_orientation(p, em.elements))
    after = json.loads(rep.read_text())["after"]
    assert after["inverted"] == int(flags.sum()) == 0
    assert after["scaled_jacobian"]["min"] == float(sj.min())


def test_report_to_stdout_and_outputs_that_are_not_regular_files(run, tmp_path, quad_file,
                                                                   monkeypatch):
    """``--report -`` prints the JSON on stdout (it wrote a file named "-"). A symlinked output
    is written through the link, which stays; a FIFO (as /dev/stdout or /dev/null are) is written
    into, not replaced: renaming over /dev/stdout as root replaced the device with a file."""
    import os
    import threading

    monkeypatch.chdir(tmp_path)  # where a file named "-" would appear
    out = tmp_path / "out.vtu"
    code, stdout, err = run("smooth", quad_file, out, "-m", "laplace", "--report", "-", "-q")
    assert code == 0, err
    assert json.loads(stdout)["method"] == "laplace" and not (tmp_path / "-").exists()

    target, link = tmp_path / "real.vtu", tmp_path / "link.vtu"
    link.symlink_to(target)
    assert run("smooth", quad_file, link, "-m", "laplace", "-q")[0] == 0
    assert link.is_symlink() and target.is_file() and len(meshio.read(link).points) > 0

    fifo = tmp_path / "report.fifo"
    os.mkfifo(fifo)
    received = []
    reader = threading.Thread(target=lambda: received.append(fifo.read_bytes()))
    reader.start()
    code, _, err = run("smooth", quad_file, out, "-m", "laplace", "--report", fifo, "-q")
    reader.join(timeout=30)
    assert code == 0, err
    assert fifo.is_fifo() and json.loads(received[0])["method"] == "laplace"


def test_a_replaced_output_keeps_its_permissions(run, tmp_path, quad_file):
    """The atomic write replaces OUT by a new file: it gave every file the umask's default mode,
    so a private (0600) mesh smoothed in place came back readable by everyone."""
    import os
    import stat

    out = tmp_path / "private.vtu"
    out.write_bytes(b"old")
    out.chmod(0o600)
    assert run("smooth", quad_file, out, "-m", "laplace", "-q")[0] == 0
    assert stat.S_IMODE(out.stat().st_mode) == 0o600 and len(meshio.read(out).points) > 0
    fresh = tmp_path / "fresh.vtu"
    assert run("smooth", quad_file, fresh, "-m", "laplace", "-q")[0] == 0
    umask = os.umask(0)
    os.umask(umask)
    assert stat.S_IMODE(fresh.stat().st_mode) == 0o666 & ~umask


def test_a_writer_that_needs_a_missing_package_fails_before_smoothing(run, tmp_path, quad_file,
                                                                     monkeypatch, no_smoothing):
    """meshio's Exodus writer imports netCDF4 and its XDMF, CGNS, MED and H5M writers h5py: the
    run failed only at the end, after the smoothing, with "No module named 'netCDF4'"."""
    from meshsmooth_cli.meshfile import writing

    monkeypatch.setattr(writing, "installed", lambda package: False)
    out = tmp_path / "out.exo"
    code, _, err = run("smooth", quad_file, out, "-q")
    assert code == 2 and "needs the netCDF4 package" in err and str(out) in err
    assert not out.exists()


def test_a_partly_mirrored_hex_mesh_is_smoothed_not_folded(run, tmp_path):
    """A block of hexes with a mirrored node order: one warning, the file's node order kept, and
    the mesh smoothed as if numbered consistently (auto folded it: 118 truly inverted hexes)."""
    from meshsmooth_cli import quality
    from meshsmooth_cli.cells import HEXAHEDRON

    from .conftest import perturbed_box

    points, hexes = perturbed_box(7, amount=0.15, seed=4)
    centres = points[hexes].mean(axis=1)
    mirrored = centres[:, 0] < np.quantile(centres[:, 0], 0.3)
    labelled = hexes.copy()
    labelled[mirrored] = labelled[mirrored][:, HEXAHEDRON.mirror]
    src, out, rep = tmp_path / "in.vtu", tmp_path / "out.vtu", tmp_path / "r.json"
    meshio.write(src, meshio.Mesh(points, [("hexahedron", labelled)]))
    code, _, err = run("smooth", src, out, "--report", rep)
    assert code == 0 and f"{int(mirrored.sum())} of {len(hexes)} hexahedra are inside-out" in err
    written = meshio.read(out)
    np.testing.assert_array_equal(written.cells[0].data, labelled)
    data = json.loads(rep.read_text())
    assert data["mirrored"] == int(mirrored.sum()) == data["before"]["inverted"] == data["after"]["inverted"]
    consistent = quality.element_metrics(written.points, hexes, HEXAHEDRON, None)
    before = quality.element_metrics(points, hexes, HEXAHEDRON, None)
    assert not consistent["inverted"].any()
    assert consistent["scaled_jacobian"].min() > before["scaled_jacobian"].min()


def test_a_writer_that_fails_on_the_mesh_fails_before_smoothing(run, tmp_path, quad_file,
                                                                 monkeypatch, no_smoothing):
    """meshio 5.3's SU2 writer fails on any quad mesh ("cannot unpack non-iterable CellBlock
    object"; here a stand-in that always fails, so the test outlives a fix): one cell of each
    type is written first, so the run stops before smoothing."""
    real_write = meshio.write

    def broken_su2(path, mesh, file_format=None, **kwargs):
        if file_format == "su2":
            raise TypeError("cannot unpack non-iterable CellBlock object")
        return real_write(path, mesh, file_format=file_format, **kwargs)

    monkeypatch.setattr(meshio, "write", broken_su2)
    out = tmp_path / "out.su2"
    code, _, err = run("smooth", quad_file, out, "-q")
    assert code == 2 and err.startswith(f"meshsmooth: error: {out}: cannot write su2")
    assert not out.exists()


def test_an_output_name_that_is_not_utf8_is_written(run, tmp_path, quad_file):
    """A legal Linux name such as b"out_\\xe9.vtu" failed after the whole run (exit 3)."""
    out = tmp_path / os.fsdecode(b"out_\xe9.vtu")
    assert run("smooth", quad_file, out, "-m", "laplace", "-q")[0] == 0
    assert meshio.read(out).points.shape[0] == meshio.read(quad_file).points.shape[0]
    assert sorted(os.listdir(tmp_path)) == sorted(["grid.vtu", out.name])


def test_messages_stay_on_one_line_in_a_log(run, tmp_path, quad_file):
    """rich wrapped check's verdict and warnings at 80 columns when stderr was not a terminal,
    splitting the file name: grep for it found nothing."""
    deep = tmp_path / ("a_long_folder_name_" * 4) / "meshes"
    deep.mkdir(parents=True)
    path = deep / "grid.vtu"
    path.write_bytes(quad_file.read_bytes())
    code, _, err = run("check", path)
    assert code == 0 and f"{path}: PASS" in err.splitlines()[0]


def test_tables_in_a_log_keep_their_headers_and_node_lists_whole(tmp_path):
    """Off a terminal rich laid tables out at 80 columns: check's worst-element table split
    "scaled_jacobian" and the node ids of a hex over two lines."""
    env = {k: v for k, v in os.environ.items() if k != "COLUMNS"}
    result = subprocess.run([sys.executable, "-m", "meshsmooth_cli", "check",
                             str(SAMPLES / "plate_hole_hexes.msh"), "--max-skew", "0.4", "--worst", "2"],
                            capture_output=True, text=True, env=env, check=False)
    rows = [line for line in result.stderr.splitlines() if line.startswith("│")]
    assert result.returncode == 1 and "scaled_jacobian" in result.stderr
    assert len(rows) == 4 and all(len(row.split("│")[-2].split()) == 8 for row in rows)  # 2 tables


def test_no_progress_bar_off_a_terminal_even_with_force_color(monkeypatch):
    """rich's is_terminal is true under FORCE_COLOR: the bar's redraws went into CI logs."""
    from meshsmooth_cli.commands import _common

    monkeypatch.setenv("FORCE_COLOR", "1")
    monkeypatch.setattr(_common.sys, "stderr", io.StringIO())
    assert not _common.on_terminal()


@pytest.mark.skipif(not Path("/dev/full").exists(), reason="needs /dev/full")
def test_a_report_that_cannot_be_written_keeps_no_output(run, tmp_path, quad_file):
    """The mesh was put in place before the report failed: exit 2 left OUT behind, and removing
    it afterwards deleted a symlink named OUT and lost an old OUT."""
    out = tmp_path / "out.vtu"
    code, _, err = run("smooth", quad_file, out, "-m", "laplace", "-q", "--report", "/dev/full")
    assert code == 2 and "not written" in err and not out.exists()
    copy = tmp_path / "copy.vtu"
    copy.write_bytes(quad_file.read_bytes())
    code, _, err = run("smooth", copy, copy, "--in-place", "-m", "laplace", "-q", "--report", "/dev/full")
    assert code == 2 and copy.read_bytes() == quad_file.read_bytes()
    (tmp_path / "real").mkdir()
    target = tmp_path / "real" / "old.vtu"
    target.write_bytes(b"the old OUT")
    link = tmp_path / "link.vtu"
    link.symlink_to(target)
    code, _, err = run("smooth", quad_file, link, "-m", "laplace", "-q", "--report", "/dev/full")
    assert code == 2 and link.is_symlink() and target.read_bytes() == b"the old OUT"
    assert sorted(os.listdir(tmp_path / "real")) == ["old.vtu"]


def test_quality_json_counts_the_mirrored_elements(run, tmp_path):
    """quality --json counted them inverted with no sign of a mirrored node order (smooth's
    report had "mirrored")."""
    mesh = meshio.read(SAMPLES / "plate_hole_hexes.vtu")
    hexes = np.concatenate([c.data for c in mesh.cells if c.type == "hexahedron"])
    mirrored = hexes[:, [4, 5, 6, 7, 0, 1, 2, 3]]  # every hex inside-out as a whole
    meshio.write(tmp_path / "m.vtu", meshio.Mesh(mesh.points, [("hexahedron", mirrored)]))
    code, out, _ = run("quality", tmp_path / "m.vtu", "--json")
    data = json.loads(out)
    assert code == 0 and data["mirrored"] >= len(hexes) - 10 and data["inverted"] == len(hexes)
    assert "mirrored" not in json.loads(run("quality", SAMPLES / "plate_hole_hexes.vtu", "--json")[1])
    # compare --json had no "mirrored" (its "before" block was quality's otherwise)
    code, out, _ = run("compare", tmp_path / "m.vtu", "--json", "-m", "laplace", "-n", "1", "-q")
    assert code == 0 and json.loads(out)["mirrored"] == data["mirrored"]


def test_fields_say_which_arrays_of_the_input_they_replace(run, tmp_path, quad_file):
    """An input array named like a metric (the user's own "q") was replaced without a word."""
    mesh = meshio.read(quad_file)
    n = sum(len(c.data) for c in mesh.cells)
    mesh.cell_data = {"q": [np.full(len(c.data), 7.0) for c in mesh.cells], "mine": [np.zeros(n)]}
    mesh.write(tmp_path / "in.vtu")
    code, _, err = run("quality", tmp_path / "in.vtu", "--fields", tmp_path / "out.vtu")
    assert code == 0 and "replaces the input's cell data q with" in " ".join(err.split())
    out = meshio.read(tmp_path / "out.vtu")
    assert (out.cell_data["q"][0] != 7.0).all() and "mine" in out.cell_data


def test_a_json_reader_that_goes_away_stops_no_output_and_no_verdict(tmp_path):
    """`| true`: click turned the broken pipe into exit 1 (a failed check's code), and a write
    around the JSON into "cannot write OUT: Broken pipe" (exit 2)."""
    sample = SAMPLES / "spike_tfi.msh"
    runs = [(f'smooth "{sample}" "{tmp_path / "o.vtu"}" --report - -q', 0, tmp_path / "o.vtu"),
            (f'quality "{sample}" --json --plot "{tmp_path / "q.png"}"', 0, tmp_path / "q.png"),
            (f'check "{sample}" --json', 0, None),
            (f'check "{sample}" --json --min-scaled-jacobian 0.99', 1, None)]
    if importlib.util.find_spec("matplotlib") is None:
        runs = [r for r in runs if "--plot" not in r[0]]
    for args, code, made in runs:
        line = f'"{sys.executable}" -m meshsmooth_cli {args} | true; exit "${{PIPESTATUS[0]}}"'
        result = subprocess.run(["bash", "-c", line], capture_output=True, text=True, check=False)
        assert result.returncode == code and result.stderr == "", args
        assert made is None or made.stat().st_size > 0


def test_a_file_and_the_json_are_never_both_sent_to_stdout(tmp_path, quad_file):
    """``smooth IN /dev/stdout --report -`` wrote the mesh and then the JSON into one stream;
    with stdout sent to a file or a pipe it is refused before any work, as --report is OUT."""
    cases = [["smooth", quad_file, "/dev/stdout", "--out-format", "vtk", "--report", "-", "-q"],
             ["quality", quad_file, "--json", "--fields", "/dev/stdout"]]
    for argv in cases:
        with open(tmp_path / "log", "w") as log:
            result = subprocess.run([sys.executable, "-m", "meshsmooth_cli", *map(str, argv)],
                                    stdout=log, stderr=subprocess.PIPE, text=True, check=False)
        assert result.returncode == 2 and "is stdout, where" in result.stderr, argv
        assert (tmp_path / "log").read_text() == ""


def test_options_a_method_would_ignore_are_usage_errors(run, quad_file, tmp_path):
    """``-m untangle -n 5`` did nothing with its -n, and ``compare -m untangle --exact`` reported
    an "exact solve" that no method made."""
    code, _, err = run("smooth", quad_file, tmp_path / "o.vtu", "-m", "untangle", "-n", "5")
    assert code == 2 and "-n for untangle" in err and not (tmp_path / "o.vtu").exists()
    code, _, err = run("compare", quad_file, "-m", "untangle", "--exact")
    assert code == 2 and "no method compared" in err
    assert run("compare", quad_file, "-m", "untangle", "-m", "laplace", "--exact", "-q")[0] == 0
    code, _, err = run("compare", quad_file, "-m", "untangle", "-n", "1")  # -n was ignored
    assert code == 2 and "-n is not for -m untangle" in err
    assert run("compare", quad_file, "-m", "untangle", "-m", "laplace", "-n", "1", "-q")[0] == 0


def test_untangle_guard_reports_the_largest_displacement(run, tmp_path):
    """``max_move`` of ``untangle --guard`` was its last pass's move, 0.0 where nodes had moved
    0.043 (the README: for untangle, the largest node displacement from the input)."""
    source = SAMPLES / "plate_hole_quads.msh"
    out = tmp_path / "o.msh"
    code, text, _ = run("smooth", source, out, "-m", "untangle", "--guard", "--report", "-", "-q")
    moved = np.linalg.norm(meshio.read(out).points - meshio.read(source).points, axis=1).max()
    assert code == 0 and moved > 0 and json.loads(text)["max_move"] == pytest.approx(moved, rel=1e-12)


def test_untangle_guard_converged_says_whether_no_element_is_left_inverted(run, tmp_path):
    """``untangle --guard`` reported ``converged: false`` with 0 left inverted (whether its passes
    reached the untangled target) and its passes as ``sweeps``; the README: for untangle,
    converged is no element left inverted, and sweeps are its rounds."""
    source = Path(__file__).resolve().parent / "data" / "tangled" / "gear_quads.msh"
    code, text, _ = run("smooth", source, tmp_path / "o.msh", "-m", "untangle", "--guard",
                        "--report", "-", "-q")
    report = json.loads(text)
    assert code == 0 and report["before"]["inverted"] > 0 and report["after"]["inverted"] == 0
    assert report["converged"] is True and report["target_gap"] > 0
    assert report["sweeps"] == report["untangle"]["rounds"]
    assert report["untangle"]["guarded_passes"] > 1


def test_quality_fields_keep_the_gmsh_version_and_say_the_encoding(run, tmp_path):
    """``quality --fields`` from ASCII msh 4.1 wrote binary without the warning ``smooth
    --fields`` gives; an unknown extension suggested --out-format, which quality lacks."""
    out = tmp_path / "f.msh"
    code, _, err = run("quality", SAMPLES / "plate_hole_quads.msh", "--fields", out)
    assert code == 0 and "written as binary Gmsh" in err
    assert out.read_bytes().split(b"\n")[1] == b"4.1 1 8"
    code, _, err = run("quality", SAMPLES / "spike_tfi.msh", "--fields", tmp_path / "fields")
    assert code == 2 and ".vtu, .vtk or .msh" in err and "--out-format" not in err


def test_sweeps_import_no_sparse_solver(tmp_path):
    """``smooth -m laplace`` (sweeps, no solve) leaves scipy.sparse.linalg and scipy.linalg out:
    0.1-0.2 s of every run."""
    probe = ("import sys; from meshsmooth_cli.cli import main; code = main(sys.argv[1:]); "
             "print(code, [m for m in ('scipy.sparse.linalg', 'scipy.linalg') if m in sys.modules], "
             "file=sys.stderr)")
    result = subprocess.run([sys.executable, "-c", probe, "smooth", str(SAMPLES / "spike_tfi.msh"),
                             str(tmp_path / "o.msh"), "-m", "laplace", "-q"],
                            capture_output=True, text=True, check=False)
    assert result.stderr.splitlines()[-1] == "0 []", result.stderr


def test_a_bug_in_the_read_fixes_is_an_internal_error(run, quad_file, monkeypatch):
    """A NameError in meshsmooth's own fixes of meshio's reader (met in a half-edited tree) came
    out as "cannot read as gmsh" (exit 2: the user's file) instead of exit 3 (meshsmooth's bug)."""
    import contextlib

    from meshsmooth_cli.meshfile import vtk

    @contextlib.contextmanager
    def broken():
        raise NameError("name 'patching' is not defined")
        yield

    monkeypatch.setattr(vtk, "reading_fixes", broken)
    code, _, err = run("quality", quad_file)
    assert code == 3 and "internal error: NameError" in err


def test_a_mistyped_command_gets_a_suggestion(run):
    """The lazily imported subcommands are still suggested (click's own list was empty)."""
    code, _, err = run("smoth", "a.msh", "b.msh")
    assert code == 2 and err.strip().endswith("No such command 'smoth'. Did you mean 'smooth'?")


def test_odd_environments_keep_their_codes_and_lines(tmp_path):
    """COLUMNS=0 made rich print nothing (no verdict, no warning); --help into a full stdout and
    a name too long for the system were internal errors (exit 3)."""
    def meshsmooth(*argv, **kw):
        return subprocess.run([sys.executable, "-m", "meshsmooth_cli", *map(str, argv)],
                              capture_output=True, text=True, check=False, **kw)

    for columns in ("0", "3", "-5"):
        result = meshsmooth("check", SAMPLES / "plate_hole_hexes.msh",
                            env=dict(os.environ, COLUMNS=columns))
        assert result.returncode == 1 and "FAIL inverted: 4 elements" in result.stderr, columns
    with open("/dev/full", "w") as full:
        result = subprocess.run([sys.executable, "-m", "meshsmooth_cli", "--help"], stdout=full,
                                stderr=subprocess.PIPE, text=True, check=False)
    assert result.returncode == 2 and result.stderr.strip() == "meshsmooth: error: No space left on device"
    with open(os.devnull) as read_only:  # a stdout that cannot be written (EBADF)
        result = subprocess.run([sys.executable, "-m", "meshsmooth_cli", "--help"], stdout=read_only,
                                stderr=subprocess.PIPE, text=True, check=False)
    assert result.returncode == 2 and result.stderr.strip() == "meshsmooth: error: Bad file descriptor"
    result = meshsmooth("quality", tmp_path / ("a" * 300 + ".msh"))
    assert result.returncode == 2 and result.stderr.count("\n") == 1 and "File name too long" in result.stderr


def test_a_full_disk_under_meshio_s_writer_names_the_output_and_the_cause(run, quad_file,
                                                                          tmp_path, monkeypatch):
    """``cannot write vtk: 3200 requested and 1715 written`` named neither OUT nor where the
    temporary file was (numpy's words for a full TMPDIR, or ``ulimit -f``)."""
    def full(*args, **kwargs):
        raise OSError("3200 requested and 1715 written")

    monkeypatch.setattr(meshio, "write", full)
    out = tmp_path / "o.vtk"
    code, _, err = run("smooth", quad_file, out, "-m", "laplace", "-q")
    assert code == 2 and err.startswith(f"meshsmooth: error: {out}: cannot write vtk: its temporary file in")
    assert "3200 requested" in err and not out.exists()


def test_names_with_line_breaks_and_double_blanks_stay_one_exact_line(run, tmp_path):
    """Messages were folded on blanks: "bad<newline>name.msh" came out "bad name.msh" (another
    file's name) and a warning about it took two lines; "a  b" came out "a b"."""
    bad = tmp_path / "bad\nname.msh"
    bad.write_text("x")
    code, _, err = run("quality", bad)
    assert code == 2 and err.count("\n") == 1 and "bad\\nname.msh: cannot read" in err
    spaced = tmp_path / "a  b.msh"
    spaced.write_bytes((SAMPLES / "spike_tfi.vtk").read_bytes())
    code, _, err = run("quality", spaced, "--json")
    assert code == 0 and err.count("\n") == 1 and "a  b.msh holds vtk data" in err


def test_an_oserror_of_no_refusal_is_still_an_internal_error(run, quad_file, monkeypatch):
    """Only the system's refusals (a name too long, no space, no permission) are exit 2: another
    OSError is a bug (it printed "meshsmooth: error: " and nothing else, exit 2)."""
    from meshsmooth_cli import meshfile

    def broken(*args, **kwargs):
        raise OSError(9, None)

    monkeypatch.setattr(meshfile, "load", broken)
    code, _, err = run("quality", quad_file)
    assert code == 3 and "internal error: OSError" in err


def test_a_signal_as_the_handlers_go_in_is_one_line(capsys, monkeypatch):
    """A SIGTERM that arrived just as cli.main put its handler in place (right after the first
    temporary-directory probe, which is what the SIGTERM test waits for) was raised outside every
    guard: a traceback and exit 1, about once in 30 runs."""
    import signal

    from meshsmooth_cli import cli

    real_signal, before = signal.signal, signal.getsignal(signal.SIGTERM)

    def install(number, handler):  # the signal comes the moment its handler is in
        previous = real_signal(number, handler)
        if number == signal.SIGTERM and callable(handler) and handler is not before:
            handler(number, None)
        return previous

    monkeypatch.setattr(cli.signal, "signal", install)
    try:
        code = cli.main(["--version"])
    finally:
        real_signal(signal.SIGTERM, before)
        real_signal(signal.SIGINT, signal.default_int_handler)
    assert code == 143 and capsys.readouterr().err == "meshsmooth: error: terminated\n"


def test_smooth_json_prints_the_report_as_report_dash_does(run, tmp_path, quad_file):
    """``smooth --json`` was "No such option" while the other commands take it; with --report
    FILE as well it is a usage error (which would win?)."""
    code, out, err = run("smooth", quad_file, tmp_path / "a.vtu", "-m", "laplace", "-n", "2", "--json")
    code_dash, out_dash, _ = run("smooth", quad_file, tmp_path / "b.vtu", "-m", "laplace", "-n", "2",
                                 "--report", "-")
    assert code == code_dash == 0, err
    first, second = json.loads(out), json.loads(out_dash)
    assert first["after"] == second["after"] and first["method"] == "laplace"
    code, out, err = run("smooth", quad_file, tmp_path / "c.vtu", "--json", "--report", tmp_path / "r.json")
    assert code == 2 and out == "" and "pass one" in err
    assert not (tmp_path / "c.vtu").exists() and not (tmp_path / "r.json").exists()
