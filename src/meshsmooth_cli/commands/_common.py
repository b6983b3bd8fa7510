"""What the subcommands share: loading a mesh, metrics, JSON output, progress, errors."""

from __future__ import annotations

import contextlib
import json
import os
import stat
import sys
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import BinaryIO

import click
import meshio
import numpy as np
from rich.console import Console
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

from .. import domain, meshfile, plot, preload, quality, report
from ..cells import QUAD
from ..cli import one_line  # (cli imports the commands only when they run)
from ..meshfile import ElementMesh
from ..topology import free_nodes

DEFAULT_SWEEPS = 10
MAX_SWEEPS_WITH_TOL = 1000

# soft wrap: a message or warning stays one line in a CI log (rich wrapped them at 80 columns
# when stderr is not a terminal, splitting file names); off a terminal, with no COLUMNS, tables
# get LOG_WIDTH columns (at 80, check's worst-element table broke its headers and node ids)
LOG_WIDTH = 200
MIN_WIDTH = 40  # a narrower COLUMNS is taken for none


def _real_stderr():
    """``sys.stderr`` as it is now, past the proxy rich puts there while a progress bar runs
    (writing into the proxy printed into this console again: every terminal run hung)."""
    stream = sys.stderr
    return getattr(stream, "rich_proxied_file", stream)


class _Diagnostics:
    """``sys.stderr`` (looked up at each call) for messages, tables and the progress bar: a write
    that fails (a full disk under a CI log, ``2>/dev/full``) is dropped, not a failure of the run
    (an internal error whose own line failed too, and exit 1 for any command)."""

    def write(self, text: str) -> int:
        with contextlib.suppress(OSError, ValueError, AttributeError):
            _real_stderr().write(text)
        return len(text)

    def flush(self) -> None:
        with contextlib.suppress(OSError, ValueError, AttributeError):
            _real_stderr().flush()

    def isatty(self) -> bool:
        try:
            return bool(_real_stderr()) and _real_stderr().isatty()
        except (OSError, ValueError, AttributeError):  # closed
            return False

    @property
    def encoding(self) -> str:
        return getattr(_real_stderr(), "encoding", None) or "utf-8"


def _width() -> int | None:
    """The tables' width: ``COLUMNS`` if it is a usable one (rich printed nothing at all for
    COLUMNS=0, and empty boxes below 20), else the terminal's, or ``LOG_WIDTH`` off one."""
    columns = os.environ.get("COLUMNS")
    if columns is not None and columns.strip().isdecimal() and columns.strip().isascii() \
            and int(columns) >= MIN_WIDTH:
        return int(columns)
    if not _DIAGNOSTICS.isatty():
        return LOG_WIDTH
    if columns is None:
        return None  # rich asks the terminal
    try:  # rich would read the unusable COLUMNS itself
        return max(os.get_terminal_size(sys.stderr.fileno()).columns, MIN_WIDTH)
    except (OSError, ValueError, AttributeError):
        return 80


_DIAGNOSTICS = _Diagnostics()
stderr = Console(file=_DIAGNOSTICS, soft_wrap=True, width=_width())


def on_terminal() -> bool:
    """Whether stderr is a terminal, for the progress bar (rich's ``is_terminal`` is true under
    ``FORCE_COLOR``, which wrote the bar's redraws into CI logs)."""
    return _DIAGNOSTICS.isatty()  # False where stderr is closed (``2>&-``: sys.stderr is None)


class Failure(Exception):
    """A problem the user can fix; printed as one line, exit code 2."""


class StdoutGone(Exception):
    """The reader of stdout went away (``| head``, ``| true``): not an error, exit 0. Not an
    ``OSError``: click turned the broken pipe into exit 1 (a failed check's code), and a file
    write around the JSON (``before_commit``) into a failure to write that file."""


def bins_option(command):
    """``--bins K``: the number of histogram bins of every metric, one option for every command."""
    return click.option("--bins", type=click.IntRange(1, 1000), default=10, show_default=True,
                        help="Histogram bins of every metric in the report.")(command)


def format_option(command: Callable) -> Callable:
    """``--format FMT``: the format of IN when its extension is wrong or missing (every command
    that reads a mesh takes it; pass the value on as ``load(..., file_format=...)``)."""
    return click.option("--format", "file_format", type=click.Choice(meshfile.format_names(),
                        case_sensitive=False), default=None, metavar="FMT",
                        help="Format of IN (msh, vtk, vtu, inp, ...); default: its content "
                             "and extension.")(command)


def load(path: str, quiet: bool, file_format: str | None = None
         ) -> tuple[ElementMesh, quality.Orientation | None]:
    tell_compiling(quiet)
    element_mesh = meshfile.load(path, file_format)
    uncached = preload.uncached_warning(len(element_mesh.points))
    if uncached:
        element_mesh.warnings.append(uncached)
    orientation = None
    if element_mesh.kind is QUAD:
        orientation = quality.quad_orientation(element_mesh.points, element_mesh.elements)
        if orientation.sense == "mixed":  # quads that wind against the others as a whole
            mirrored, wholly = quality.mirrored(element_mesh.points, element_mesh.elements, QUAD,
                                                orientation)
            if mirrored is not None:
                element_mesh.mirrored = mirrored
                element_mesh.warnings.append(meshfile.mirrored_warning(
                    int(mirrored.sum()), wholly, len(mirrored), QUAD))
    warn(element_mesh.warnings, quiet)
    return element_mesh, orientation


def tell_compiling(quiet: bool) -> None:
    """One line on a terminal (not with ``-q``) when numba first compiles a kernel in this run: a
    first large run on a machine compiles them all, silent for a minute (57 s against 16 s for
    `auto` on 200k quads), and a person watching would think it stuck. Not in logs: no one
    waits there, and the diagnostics stay the same on a cold and a warm cache."""
    preload.report_compiles(None if quiet or not on_terminal() else _say_compiling)


def _say_compiling() -> None:
    stderr.print("meshsmooth: compiling its numba kernels for this machine, once (a minute or two; "
                 "later runs load them from numba's cache)", highlight=False, markup=False)


def warn(lines: list[str], quiet: bool) -> None:
    if not quiet:
        for line in lines:
            stderr.print(f"meshsmooth: warning: {one_line(line)}", highlight=False, markup=False)


def metrics(em: ElementMesh, points: np.ndarray, orientation) -> dict[str, np.ndarray]:
    return quality.element_metrics(points, em.elements, em.kind, orientation)


def mesh_report(path: str, em: ElementMesh, orientation, metric_arrays: dict, bins: int) -> dict:
    """The ``quality --json`` report of one mesh: what it holds plus its QUALITY keys."""
    (block,) = report.quality_blocks([metric_arrays], bins)
    elements, others = element_counts(em)
    data = {"input": path, "elements": elements, "other_cells": others, "nodes": node_counts(em)}
    return data | sense_facts(em, orientation) | block


def sense_facts(em: ElementMesh, orientation) -> dict:
    """The input's ``orientation`` (quads) and ``mirrored`` count (if any) for a JSON report."""
    facts = {} if orientation is None else {"orientation": orientation.sense}
    if em.mirrored is not None:  # inside-out as a whole: a mirrored node order, not a tangle
        facts["mirrored"] = int(np.count_nonzero(em.mirrored))
    return facts


def output_format(em, output_path: str, out_format: str | None) -> tuple[str | None, bool | None]:
    """Gmsh to Gmsh (and VTK to VTK) keeps the input's version and encoding (``--out-format``
    may change the version); otherwise ``--out-format`` or the extension decides."""
    source = meshfile.source_of(em.source)
    wanted = out_format.lower() if out_format else None
    gmsh_out = wanted in ("msh", "gmsh") or (wanted is None and Path(output_path).suffix.lower() == ".msh")
    from_gmsh = source is not None and source.file_format in ("gmsh", "gmsh22")
    if gmsh_out and from_gmsh:
        return source.file_format, source.binary
    if from_gmsh and wanted is not None and meshfile.formats.normalise(wanted) in ("gmsh", "gmsh22"):
        return wanted, source.binary  # another version, the same encoding (ASCII became binary)
    if source is not None and source.file_format == "vtk" and (
            wanted == "vtk" or (wanted is None and Path(output_path).suffix.lower() == ".vtk")):
        return "vtk", source.binary
    return wanted, None


def with_fields(mesh: meshio.Mesh, em: ElementMesh, metric_arrays: dict, output_path: str,
                file_format: str | None, binary: bool | None, quiet: bool
                ) -> tuple[meshio.Mesh, bool | None]:
    """``mesh`` with one cell array per metric (NaN on cells that are not elements), and the
    ``binary`` flag to write it with: meshio's ASCII Gmsh writer cannot write cell arrays under
    numpy 2 (it prints ``np.float64(...)``), so Gmsh files with fields are written binary."""
    file_format = meshfile.check_cell_data_format(output_path, file_format)
    if file_format.startswith("gmsh") and binary is False:
        warn([f"{output_path}: written as binary Gmsh, the only Gmsh encoding meshio writes "
              "cell fields in"], quiet)
        binary = True
    fields = quality.cell_fields(metric_arrays)
    if em.file_rows is not None:  # a value for every element of the file, repeats too
        fields = {name: values[em.file_rows] for name, values in fields.items()}
    replaced = sorted(set(fields) & set(mesh.cell_data))
    if replaced:  # the input's own arrays of these names were replaced without a word
        warn([f"{output_path}: --fields replaces the input's cell data {', '.join(replaced)} "
              "with this run's values"], quiet)
    return meshfile.with_cell_data(mesh, em.kind.name, fields), binary


def node_counts(em: ElementMesh) -> dict[str, int]:
    free, n_fixed = free_nodes(em.elements, em.kind, em.constrained)
    return {"total": len(em.points), "free": int(free.sum()), "fixed": n_fixed}


def element_counts(em: ElementMesh) -> tuple[dict[str, int], dict[str, int]]:
    others: dict[str, int] = {}
    for block in em.source.cells:
        if block.type != em.kind.name:
            others[block.type] = others.get(block.type, 0) + len(block.data)
    return {em.kind.name: len(em.elements)}, others


def json_safe(value):
    """NaN and infinity have no JSON form: they become null."""
    if isinstance(value, float):
        return value if np.isfinite(value) else None
    if isinstance(value, dict):
        return {k: json_safe(v) for k, v in value.items()}
    if isinstance(value, list):
        return [json_safe(v) for v in value]
    return value


def dump_json(data: dict) -> str:
    return json.dumps(json_safe(data), indent=2, allow_nan=False)


def print_json(data: dict) -> None:
    """``data`` as JSON on stdout. A closed stdout (``>&-``), or one that fails (a full disk), is
    an error: the report was lost with exit 0, or a write error was an internal error (exit 3)."""
    if sys.stdout is None:
        raise Failure("stdout is closed: nowhere to print the JSON")
    try:
        click.echo(dump_json(data))
        sys.stdout.flush()
    except BrokenPipeError:
        raise StdoutGone from None
    except OSError as exc:
        raise Failure(f"cannot write the JSON to stdout: {exc.strerror or exc}") from None


class JsonBeforeCommit:
    """``data`` as JSON on stdout (if ``wanted``) when called: the ``before_commit`` of the files
    a command writes, so a stdout that fails leaves none of them (exit 2). A reader that went
    away stops no file; ``settle`` ends the run then, once the files are in place (``StdoutGone``,
    exit 0), and a check's verdict is not lost to it."""

    def __init__(self, data: dict, wanted: bool = True) -> None:
        self.data, self.wanted, self.gone = data, wanted, False

    def __call__(self) -> None:
        if self.wanted and not self.gone:
            try:
                print_json(self.data)
            except StdoutGone:
                self.gone = True

    def settle(self) -> None:
        if self.gone:
            raise StdoutGone


def write_text_atomic(path: Path, text: str) -> None:
    write_atomic(path, lambda f: f.write((text + "\n").encode()), "report")


def write_atomic(path: Path, write: Callable[[BinaryIO], object], what: str,
                 before_commit: Callable[[], object] | None = None) -> None:
    """``write(file)`` by ``meshfile.write_atomically``: whole or not at all."""
    try:
        meshfile.write_atomically(path, write, before_commit)
    except OSError as exc:
        raise Failure(f"{path}: cannot write {what}: {exc.strerror or exc}") from None


def plot_format(path: str) -> str:
    """Check before any work that a picture can be drawn and written at ``path``; its format."""
    fmt = Path(path).suffix.lower().lstrip(".")
    if fmt not in plot.FORMATS:
        raise Failure(f"{path}: --plot writes {', '.join(plot.FORMATS)} files; "
                      f"give the file one of these extensions")
    check_writable(path)
    try:
        plot.require()
    except plot.PlotUnavailable as exc:
        raise Failure(f"--plot: {exc}") from None
    return fmt


def write_plot(path: str, fmt: str, em: ElementMesh, orientation: quality.Orientation | None,
               panels: list[plot.Panel], title: str, before_commit: Callable[[], object] | None = None
               ) -> None:
    """The picture to ``path``; ``before_commit`` as ``meshfile.write_atomically``'s."""
    normal = None if orientation is None else orientation.normal
    # a file name that is not UTF-8 (a legal Linux name) made matplotlib refuse the title
    title = title.encode("utf-8", "backslashreplace").decode("utf-8")
    fig = plot.figure(em.elements, em.kind, normal, panels, title)
    write_atomic(Path(path), lambda f: fig.savefig(f, format=fmt), "picture", before_commit)


@contextmanager
def timed(timings: dict[str, float], key: str) -> Iterator[None]:
    """Record the wall time of the block under ``key``."""
    start = time.perf_counter()
    yield
    timings[key] = time.perf_counter() - start


def same_file(a: str | os.PathLike, b: str | os.PathLike) -> bool:
    """Whether ``a`` and ``b`` name one regular file, or one path not made yet (symlinks
    followed): writing one would replace the other. A device or pipe may take both (/dev/null)."""
    try:
        path = Path(a).resolve()
        return path == Path(b).resolve() and (path.is_file() or not path.exists())
    except (OSError, RuntimeError):  # a symlink loop names no file (the write then says so)
        return False


def refuse_same(option: str, path: str | None, others: dict[str, str | None]) -> None:
    """A usage error if the file ``option`` writes is one of ``others`` (what -> path; "-" for
    stdout, where the JSON goes: a mesh written to /dev/stdout there came out mixed with it)."""
    if not path or path == "-":
        return
    for what, other in others.items():
        if other == "-" and _is_stdout(path) or other and other != "-" and same_file(path, other):
            raise click.UsageError(f"{option} is {what}; write it elsewhere")


def _is_stdout(path: str) -> bool:
    """Whether ``path`` is the file or pipe stdout writes to (/dev/stdout, /dev/fd/1, or the
    file it was sent to); a terminal or /dev/null takes both."""
    try:
        target, out = os.stat(path), os.fstat(sys.stdout.fileno())
    except (OSError, ValueError, AttributeError):
        return False
    return (target.st_dev, target.st_ino) == (out.st_dev, out.st_ino) and not stat.S_ISCHR(out.st_mode)


def check_writable(name: str | os.PathLike) -> None:
    """Fail before any work if ``name`` cannot be written: a file created in its directory (or
    in the directory of the file a symlink names), or a device or pipe written directly."""
    if os.fspath(name).endswith(("/", os.sep)):  # "out.msh/" was written as the file out.msh
        raise Failure(f"{name}: cannot write: the name ends in '/', a directory's")
    path = Path(name)
    try:
        direct = meshfile.written_directly(path)
    except OSError as exc:  # a symlink loop
        raise Failure(f"{path}: cannot write: {exc.strerror or exc}") from None
    if direct:
        if not os.access(path, os.W_OK):
            raise Failure(f"{path}: cannot write: not writable")
        return
    directory = Path(os.path.realpath(path)).parent
    if not directory.is_dir() or not os.access(directory, os.W_OK):
        raise Failure(f"{path}: cannot write: the directory does not exist or is not writable")


@contextmanager
def progress(label: str, total: int | None, show: bool) -> Iterator[Callable[[int, float], None]]:
    """A progress bar on stderr when a person watches; a no-op otherwise."""
    if not show:
        yield lambda done, move: None
        return
    count = [TextColumn("{task.completed}/{task.total}")] if total is not None else []
    columns = [TextColumn(label), BarColumn(), *count,
               TextColumn("max move {task.fields[move]:.3g}"), TimeElapsedColumn()]
    with Progress(*columns, console=stderr, transient=True) as bar:
        task = bar.add_task(label, total=total, move=0.0)
        yield lambda done, move: bar.update(task, completed=done, move=move)


def summary(data: dict) -> dict[str, str]:
    kind, count = next(iter(data["elements"].items()))
    nodes = data["nodes"]
    summary = {kind: str(count),
               "nodes": f"{nodes['total']} ({nodes['free']} free, {nodes['fixed']} fixed)"}
    if "sweeps" in data:
        run = "exact solve" if data.get("exact") else f"{data['sweeps']} sweeps"
        state = "converged" if data["converged"] else "not converged"
        summary["run"] = f"{run}, {state}, max move {data['max_move']:.3g}"
    return summary


def outside_test(em: ElementMesh, orientation: quality.Orientation | None
                 ) -> Callable[[np.ndarray], np.ndarray | None]:
    """For planar quads, a function from coordinates to the mask of the nodes outside the input's
    outline (outline nodes excluded); otherwise one giving None (not checked)."""
    if em.kind is not QUAD or orientation is None or orientation.normal is None:
        return lambda points: None
    edges = domain.outline(em.elements)
    candidates = np.zeros(len(em.points), dtype=bool)
    candidates[em.elements.ravel()] = True
    candidates[edges.ravel()] = False
    return lambda points: domain.outside_nodes(
        domain.plane_coordinates(points, orientation.normal), edges, candidates)



class FiniteFloat(click.FloatRange):
    """A float option that must be a finite number: click's ``FloatRange`` lets ``nan`` (which
    compares false with every bound) and ``inf`` through."""

    name = "float"

    def _describe_range(self) -> str:
        return super()._describe_range() if self.min is not None or self.max is not None else "finite"

    def convert(self, value, param, ctx):
        number = super().convert(value, param, ctx)
        if not np.isfinite(number):
            self.fail(f"{value!r} is not a finite number.", param, ctx)
        return number


def sweep_options(command: Callable) -> Callable:
    """The ``-n``, ``-t`` and ``--exact`` options of every command that smooths."""
    options = [
        click.option("-n", "--sweeps", type=click.IntRange(min=1), default=None,
                     help=f"Number of sweeps [default: {DEFAULT_SWEEPS}; with -t at most "
                          f"{MAX_SWEEPS_WITH_TOL}]."),
        click.option("-t", "--tol", type=FiniteFloat(min=0, min_open=True), default=None,
                     help="Stop when no node moves by TOL x mean edge length in a sweep."),
        click.option("--exact", is_flag=True, help="Converged result in one sparse solve."),
    ]
    for option in reversed(options):
        command = option(command)
    return command


def max_sweeps(sweeps: int | None, tol: float | None, exact: bool) -> int:
    """The sweep budget of ``sweep_options``; ``--exact`` with ``-n`` or ``-t`` is a usage error."""
    if exact and (sweeps is not None or tol is not None):
        raise click.UsageError("--exact solves to convergence; it takes neither -n nor -t")
    return sweeps or (MAX_SWEEPS_WITH_TOL if tol is not None else DEFAULT_SWEEPS)


def stored_points(em, points, orientation) -> tuple[np.ndarray, np.dtype, list[str]]:
    """The smoothed points as OUT will hold them (``quality.as_stored`` in the input's type)."""
    return quality.as_stored(points, em.elements, em.kind, orientation,
                             meshfile.point_dtype(em.source))
