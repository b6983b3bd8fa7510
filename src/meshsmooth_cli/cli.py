"""The ``meshsmooth`` command line: parse, validate, call the library, map errors to exit codes.

Exit codes: 0 success; 2 usage error or an input that cannot be read or has nothing to smooth (one
line on stderr, no output file); 3 an internal error (set MESHSMOOTH_DEBUG=1 for the traceback).
"""

from __future__ import annotations

import json
import os
import sys
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

import click
import numpy as np
from rich.console import Console
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

from . import meshfile, quality, report
from .cells import QUAD
from .driver import SingularSystemError
from .meshfile import ElementMesh, MeshFileError
from .smoothers import METHODS
from .smoothing import free_nodes, setup, smooth

EXIT_USAGE = 2
EXIT_INTERNAL = 3
DEFAULT_SWEEPS = 10
MAX_SWEEPS_WITH_TOL = 1000

stderr = Console(stderr=True)


class Failure(Exception):
    """A problem the user can fix; printed as one line, exit code 2."""


def _load(path: str, quiet: bool) -> tuple[ElementMesh, quality.Orientation | None]:
    element_mesh = meshfile.load(path)
    _warn(element_mesh.warnings, quiet)
    orientation = None
    if element_mesh.kind is QUAD:
        orientation = quality.quad_orientation(element_mesh.points[element_mesh.elements])
    return element_mesh, orientation


def _warn(lines: list[str], quiet: bool) -> None:
    if not quiet:
        for line in lines:
            stderr.print(f"meshsmooth: warning: {line}", highlight=False, markup=False)


def _metrics(em: ElementMesh, points: np.ndarray, orientation) -> dict[str, np.ndarray]:
    return quality.element_metrics(points, em.elements, em.kind, orientation)


def _node_counts(em: ElementMesh) -> dict[str, int]:
    free, n_fixed = free_nodes(em.elements, em.kind, em.constrained)
    return {"total": len(em.points), "free": int(free.sum()), "fixed": n_fixed}


def _element_counts(em: ElementMesh) -> tuple[dict[str, int], dict[str, int]]:
    others: dict[str, int] = {}
    for block in em.source.cells:
        if block.type != em.kind.name:
            others[block.type] = others.get(block.type, 0) + len(block.data)
    return {em.kind.name: len(em.elements)}, others


def _json_safe(value):
    """NaN and infinity have no JSON form: they become null."""
    if isinstance(value, float):
        return value if np.isfinite(value) else None
    if isinstance(value, dict):
        return {k: _json_safe(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_json_safe(v) for v in value]
    return value


def _dump(data: dict) -> str:
    return json.dumps(_json_safe(data), indent=2, allow_nan=False)


def _write_text_atomic(path: Path, text: str) -> None:
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        tmp.write_text(text + "\n")
        os.replace(tmp, path)
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        raise Failure(f"{path}: cannot write report: {exc.strerror or exc}") from None


@contextmanager
def _progress(label: str, total: int | None, show: bool) -> Iterator[Callable[[int, float], None]]:
    """A progress bar on stderr when a person watches; a no-op otherwise."""
    if not show:
        yield lambda done, move: None
        return
    columns = [TextColumn(label), BarColumn(), TextColumn("{task.completed}/{task.total}"),
               TextColumn("max move {task.fields[move]:.3g}"), TimeElapsedColumn()]
    with Progress(*columns, console=stderr, transient=True) as bar:
        task = bar.add_task(label, total=total, move=0.0)
        yield lambda done, move: bar.update(task, completed=done, move=move)


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(package_name="meshsmooth", prog_name="meshsmooth")
def cli() -> None:
    """Smooth quadrilateral and hexahedral meshes and report their quality."""


@cli.command("smooth")
@click.argument("input_path", metavar="IN", type=click.Path(dir_okay=False))
@click.argument("output_path", metavar="OUT", type=click.Path(dir_okay=False))
@click.option("-m", "--method", type=click.Choice(sorted(METHODS)), default="parallelogram",
              show_default=True, help="Smoother.")
@click.option("-n", "--sweeps", type=click.IntRange(min=1), default=None,
              help=f"Number of sweeps [default: {DEFAULT_SWEEPS}; with -t at most "
                   f"{MAX_SWEEPS_WITH_TOL}].")
@click.option("-t", "--tol", type=click.FloatRange(min=0, min_open=True), default=None,
              help="Stop when no node moves by TOL x mean edge length in a sweep.")
@click.option("--exact", is_flag=True, help="Converged result in one sparse solve.")
@click.option("--report", "report_path", type=click.Path(dir_okay=False), default=None,
              help="Write the JSON report to this file.")
@click.option("--bins", type=click.IntRange(1, 1000), default=10, show_default=True,
              help="Histogram bins.")
@click.option("--in-place", is_flag=True, help="Allow OUT to be the input file.")
@click.option("-q", "--quiet", is_flag=True, help="No table, no progress, no warnings.")
def smooth_command(input_path, output_path, method, sweeps, tol, exact, report_path, bins,
                   in_place, quiet) -> None:
    """Smooth the free nodes of IN and write the mesh to OUT (format from OUT's extension)."""
    if exact and (sweeps is not None or tol is not None):
        raise click.UsageError("--exact solves to convergence; it takes neither -n nor -t")
    if Path(output_path).resolve() == Path(input_path).resolve() and not in_place:
        raise click.UsageError("OUT is the input file; pass --in-place to overwrite it")
    max_sweeps = sweeps or (MAX_SWEEPS_WITH_TOL if tol is not None else DEFAULT_SWEEPS)
    timings: dict[str, float] = {}

    start = time.perf_counter()
    em, orientation = _load(input_path, quiet)
    if orientation is not None and orientation.sense == "3d":
        raise Failure(f"{input_path}: the quads do not lie in one plane; "
                      "meshsmooth smooths planar quad meshes and hex meshes")
    timings["read"] = time.perf_counter() - start

    start = time.perf_counter()
    prepared = setup(em.points, em.elements, em.kind, em.constrained, method)
    timings["setup"] = time.perf_counter() - start

    start = time.perf_counter()
    show = stderr.is_terminal and not quiet
    with _progress("solve" if exact else "smooth", None if exact else max_sweeps, show) as tick:
        try:
            result = smooth(prepared, em.points, max_sweeps, tol, exact, tick)
        except SingularSystemError as exc:
            raise Failure(f"{input_path}: the exact solve failed: {exc}") from None
    timings["smooth"] = time.perf_counter() - start

    start = time.perf_counter()
    before, after = report.quality_blocks(
        [_metrics(em, em.points, orientation), _metrics(em, result.points, orientation)], bins
    )
    timings["quality"] = time.perf_counter() - start

    start = time.perf_counter()
    out_mesh = meshfile.with_points(em.source, result.points)
    file_format, binary = _output_format(input_path, output_path)
    _warn(meshfile.write(output_path, out_mesh, file_format, binary), quiet)
    timings["write"] = time.perf_counter() - start

    elements, others = _element_counts(em)
    data = {
        "input": input_path, "output": output_path, "method": method,
        "exact": exact, "sweeps": result.sweeps, "converged": result.converged,
        "max_move": result.max_move, "tolerance": tol,
        "length_scale": prepared.length_scale,
        "timings": timings, "elements": elements, "other_cells": others,
        "nodes": {"total": len(em.points), "free": int(prepared.free.sum()),
                  "fixed": prepared.n_fixed},
        "before": before, "after": after,
    }
    if orientation is not None:
        data["orientation"] = orientation.sense
    if report_path:
        _write_text_atomic(Path(report_path), _dump(data))
    if not quiet:
        stderr.print(report.quality_table(
            f"meshsmooth {method}: {input_path} -> {output_path}",
            {"before": before, "after": after}, _summary(data)))


def _summary(data: dict) -> dict[str, str]:
    kind, count = next(iter(data["elements"].items()))
    nodes = data["nodes"]
    summary = {kind: str(count),
               "nodes": f"{nodes['total']} ({nodes['free']} free, {nodes['fixed']} fixed)"}
    if "sweeps" in data:
        run = "exact solve" if data.get("exact") else f"{data['sweeps']} sweeps"
        state = "converged" if data["converged"] else "not converged"
        summary["run"] = f"{run}, {state}, max move {data['max_move']:.3g}"
    return summary


def _output_format(input_path: str, output_path: str) -> tuple[str | None, bool | None]:
    """Gmsh to Gmsh keeps the input's version and encoding; otherwise the extension decides."""
    if Path(output_path).suffix.lower() == ".msh":
        found = meshfile.gmsh_version(input_path)
        if found is not None:
            return found
    return None, None


@cli.command("quality")
@click.argument("input_path", metavar="IN", type=click.Path(dir_okay=False))
@click.option("--json", "as_json", is_flag=True, help="Print the report as JSON on stdout.")
@click.option("--bins", type=click.IntRange(1, 1000), default=10, show_default=True,
              help="Histogram bins.")
@click.option("-q", "--quiet", is_flag=True, help="No table and no warnings.")
def quality_command(input_path, as_json, bins, quiet) -> None:
    """Report the quality of the quads or hexes of IN."""
    em, orientation = _load(input_path, quiet or as_json)
    (block,) = report.quality_blocks([_metrics(em, em.points, orientation)], bins)
    elements, others = _element_counts(em)
    data = {"input": input_path, "elements": elements, "other_cells": others,
            "nodes": _node_counts(em)} | block
    if orientation is not None:
        data["orientation"] = orientation.sense
    if as_json:
        click.echo(_dump(data))
    elif not quiet:
        stderr.print(report.quality_table(f"meshsmooth quality: {input_path}",
                                          {"mesh": block}, _summary(data)))


def main(argv: list[str] | None = None) -> int:
    """Entry point: runs the CLI and turns every failure into one line and an exit code."""
    try:
        code = cli.main(args=argv, prog_name="meshsmooth", standalone_mode=False)
        return int(code or 0)
    except click.exceptions.Abort:
        _error("interrupted")
        return 130
    except click.ClickException as exc:
        _error(exc.format_message())
        return EXIT_USAGE
    except (MeshFileError, Failure) as exc:
        _error(str(exc))
        return EXIT_USAGE
    except BrokenPipeError:
        sys.stderr.close()  # the reader went away (e.g. `| head`): not an error
        return 0
    except KeyboardInterrupt:
        _error("interrupted")
        return 130
    except Exception as exc:  # the last guard: a bug must still not print a traceback
        if os.environ.get("MESHSMOOTH_DEBUG"):
            raise
        _error(f"internal error: {type(exc).__name__}: {exc} (MESHSMOOTH_DEBUG=1 shows more)")
        return EXIT_INTERNAL


def _error(message: str) -> None:
    line = " ".join(message.split())
    click.echo(f"meshsmooth: error: {line}", err=True)
