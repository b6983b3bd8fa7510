"""``meshsmooth smooth``: smooth the free nodes of a mesh file and report before and after."""

from __future__ import annotations

from pathlib import Path

import click

from .. import meshfile, report
from ..driver import SingularSystemError
from ..smoothers import METHODS
from ..smoothing import DEFAULT_METHOD, smooth_mesh
from ._common import (
    Failure,
    check_writable,
    dump_json,
    element_counts,
    load,
    metrics,
    progress,
    stderr,
    summary,
    timed,
    warn,
    with_fields,
    write_text_atomic,
)

DEFAULT_SWEEPS = 10
MAX_SWEEPS_WITH_TOL = 1000


@click.command("smooth")
@click.argument("input_path", metavar="IN", type=click.Path(dir_okay=False))
@click.argument("output_path", metavar="OUT", type=click.Path(dir_okay=False))
@click.option("-m", "--method", type=click.Choice(sorted(METHODS)), default=DEFAULT_METHOD,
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
@click.option("--fields", is_flag=True,
              help="Also write one cell array per quality metric (after smoothing) into OUT.")
@click.option("-q", "--quiet", is_flag=True, help="No table, no progress, no warnings.")
def smooth_command(input_path, output_path, method, sweeps, tol, exact, report_path, bins,
                   in_place, fields, quiet) -> None:
    """Smooth the free nodes of IN and write the mesh to OUT (format from OUT's extension)."""
    if exact and (sweeps is not None or tol is not None):
        raise click.UsageError("--exact solves to convergence; it takes neither -n nor -t")
    if Path(output_path).resolve() == Path(input_path).resolve() and not in_place:
        raise click.UsageError("OUT is the input file; pass --in-place to overwrite it")
    max_sweeps = sweeps or (MAX_SWEEPS_WITH_TOL if tol is not None else DEFAULT_SWEEPS)
    for path in (output_path, report_path):
        if path:
            check_writable(Path(path))
    if fields:
        meshfile.check_cell_data_format(output_path, output_format(input_path, output_path)[0])
    timings = dict.fromkeys(("read", "setup", "smooth", "quality", "write"), 0.0)

    with timed(timings, "read"):
        em, orientation = load(input_path, quiet)
        if orientation is not None and orientation.sense == "3d":
            raise Failure(f"{input_path}: the quads do not lie in one plane; "
                          "meshsmooth smooths planar quad meshes and hex meshes")
    with timed(timings, "smooth"):
        show = stderr.is_terminal and not quiet
        with progress("solve" if exact else "smooth", None if exact else max_sweeps, show) as tick:
            try:
                result = smooth_mesh(em.points, em.elements, em.kind, em.constrained, method,
                                     max_sweeps, tol, exact, tick)
            except SingularSystemError as exc:
                raise Failure(f"{input_path}: the exact solve failed: {exc}") from None
    timings["setup"] = result.setup_seconds
    timings["smooth"] -= result.setup_seconds
    with timed(timings, "quality"):
        after_arrays = metrics(em, result.points, orientation)
        before, after = report.quality_blocks(
            [metrics(em, em.points, orientation), after_arrays], bins)
    with timed(timings, "write"):
        out_mesh = meshfile.with_points(em.source, result.points)
        file_format, binary = output_format(input_path, output_path)
        if fields:
            out_mesh, binary = with_fields(out_mesh, em, after_arrays, output_path, file_format,
                                           binary, quiet)
        warn(meshfile.write(output_path, out_mesh, file_format, binary), quiet)

    elements, others = element_counts(em)
    data = {
        "input": input_path, "output": output_path, "method": method,
        "exact": exact, "sweeps": result.sweeps, "converged": result.converged,
        "max_move": result.max_move, "tolerance": tol,
        "length_scale": result.length_scale,
        "timings": timings, "elements": elements, "other_cells": others,
        "nodes": {"total": len(em.points), "free": result.n_free, "fixed": result.n_fixed},
        "before": before, "after": after,
    } | result.details
    if orientation is not None:
        data["orientation"] = orientation.sense
    if report_path:
        write_text_atomic(Path(report_path), dump_json(data))
    if not quiet:
        stderr.print(report.quality_table(
            f"meshsmooth {method}: {input_path} -> {output_path}",
            {"before": before, "after": after}, summary(data)))


def output_format(input_path: str, output_path: str) -> tuple[str | None, bool | None]:
    """Gmsh to Gmsh keeps the input's version and encoding; otherwise the extension decides."""
    if Path(output_path).suffix.lower() == ".msh":
        found = meshfile.gmsh_version(input_path)
        if found is not None:
            return found
    return None, None
