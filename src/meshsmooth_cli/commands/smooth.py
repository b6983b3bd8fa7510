"""``meshsmooth smooth``: smooth the free nodes of a mesh file and report before and after."""

from __future__ import annotations

from pathlib import Path

import click

from .. import meshfile, report
from ..driver import SingularSystemError
from ..smoothing import ALL_METHODS, DEFAULT_METHOD, smooth_mesh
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
    write_text_atomic,
)

DEFAULT_SWEEPS = 10
MAX_SWEEPS_WITH_TOL = 1000


@click.command("smooth")
@click.argument("input_path", metavar="IN", type=click.Path(dir_okay=False))
@click.argument("output_path", metavar="OUT", type=click.Path(dir_okay=False))
@click.option("-m", "--method", type=click.Choice(ALL_METHODS), default=DEFAULT_METHOD,
              show_default=True, help="Smoother; auto untangles, smooths and improves the "
                                      "minimum scaled Jacobian, never making the mesh worse.")
@click.option("-n", "--sweeps", type=click.IntRange(min=1), default=None,
              help=f"Number of sweeps [default: {DEFAULT_SWEEPS}; with -t at most "
                   f"{MAX_SWEEPS_WITH_TOL}].")
@click.option("-t", "--tol", type=click.FloatRange(min=0, min_open=True), default=None,
              help="Stop when no node moves by TOL x mean edge length in a sweep.")
@click.option("--exact", is_flag=True, help="Converged result in one sparse solve.")
@click.option("--guard", is_flag=True,
              help="Keep a node move only if it inverts no element around the node and does not "
                   "lower the smallest scaled Jacobian there (shorten or drop it otherwise).")
@click.option("--guard-validity-only", is_flag=True,
              help="Like --guard, but allow moves that lower the local minimum if they invert "
                   "nothing.")
@click.option("--report", "report_path", type=click.Path(dir_okay=False), default=None,
              help="Write the JSON report to this file.")
@click.option("--bins", type=click.IntRange(1, 1000), default=10, show_default=True,
              help="Histogram bins.")
@click.option("--in-place", is_flag=True, help="Allow OUT to be the input file.")
@click.option("-q", "--quiet", is_flag=True, help="No table, no progress, no warnings.")
def smooth_command(input_path, output_path, method, sweeps, tol, exact, guard, guard_validity_only,
                   report_path, bins, in_place, quiet) -> None:
    """Smooth the free nodes of IN and write the mesh to OUT (format from OUT's extension)."""
    if exact and (sweeps is not None or tol is not None):
        raise click.UsageError("--exact solves to convergence; it takes neither -n nor -t")
    if method in ("auto", "untangle") and (exact or tol is not None):
        raise click.UsageError(f"-m {method} chooses its own steps; --exact and -t are for "
                               "-m laplace and -m parallelogram")
    if Path(output_path).resolve() == Path(input_path).resolve() and not in_place:
        raise click.UsageError("OUT is the input file; pass --in-place to overwrite it")
    max_sweeps = sweeps or (MAX_SWEEPS_WITH_TOL if tol is not None else DEFAULT_SWEEPS)
    for path in (output_path, report_path):
        if path:
            check_writable(Path(path))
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
                                     max_sweeps, tol, exact, tick,
                                     guard=guard or guard_validity_only,
                                     keep_min=not guard_validity_only)
            except SingularSystemError as exc:
                raise Failure(f"{input_path}: the exact solve failed: {exc}") from None
    timings["setup"] = result.setup_seconds
    timings["smooth"] -= result.setup_seconds
    with timed(timings, "quality"):
        before, after = report.quality_blocks(
            [metrics(em, em.points, orientation), metrics(em, result.points, orientation)], bins)
    with timed(timings, "write"):
        out_mesh = meshfile.with_points(em.source, result.points)
        file_format, binary = output_format(input_path, output_path)
        warn(meshfile.write(output_path, out_mesh, file_format, binary), quiet)

    elements, others = element_counts(em)
    data = {
        "input": input_path, "output": output_path, "method": method,
        "exact": exact, "guarded": guard or guard_validity_only or method == "auto",
        "sweeps": result.sweeps, "converged": result.converged,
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
            {"before": before, "after": after}, summary(data) | guard_summary(data)))


def guard_summary(data: dict) -> dict[str, str]:
    """The chain auto chose, elements untangled and the guard's rejections, for the table."""
    lines = {}
    if "chain" in data:
        lines["chain"] = " > ".join(data["chain"])
    if "untangled" in data:
        lines["untangled"] = f"{data['untangled']} elements"
    if "guard" in data:
        stats = data["guard"]
        groups = stats.values() if "proposed" not in stats else [stats]
        rejected = sum(g["rejected"] for g in groups)
        shortened = sum(g["shortened"] for g in groups)
        lines["guard"] = f"{rejected} moves rejected, {shortened} shortened"
    return lines


def output_format(input_path: str, output_path: str) -> tuple[str | None, bool | None]:
    """Gmsh to Gmsh keeps the input's version and encoding; otherwise the extension decides."""
    if Path(output_path).suffix.lower() == ".msh":
        found = meshfile.gmsh_version(input_path)
        if found is not None:
            return found
    return None, None
