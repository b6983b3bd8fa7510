"""``meshsmooth smooth``: smooth the free nodes of a mesh file and report before and after."""

from __future__ import annotations

import sys
import time
from pathlib import Path

import click

from .. import meshfile, preload, report
from ..driver import SingularSystemError
from ..memory import release
from ..smoothing import ALL_METHODS, DEFAULT_METHOD, smooth_mesh
from ._common import (
    Failure,
    JsonBeforeCommit,
    bins_option,
    check_writable,
    dump_json,
    element_counts,
    format_option,
    load,
    max_sweeps,
    metrics,
    on_terminal,
    output_format,
    progress,
    refuse_same,
    same_file,
    stderr,
    stored_points,
    summary,
    sweep_options,
    tell_compiling,
    timed,
    warn,
    with_fields,
    write_text_atomic,
)


@click.command("smooth")
@click.argument("input_path", metavar="IN", type=click.Path(dir_okay=False))
@click.argument("output_path", metavar="OUT", type=click.Path(dir_okay=False))
@click.option("-m", "--method", type=click.Choice(ALL_METHODS), default=DEFAULT_METHOD,
              show_default=True, help="Smoother; auto untangles, smooths and improves the "
                                      "minimum scaled Jacobian, never making the mesh worse.")
@sweep_options
@click.option("--guard", is_flag=True,
              help="Keep a node move only if it inverts no element around the node and does not "
                   "lower the smallest scaled Jacobian there (shorten or drop it otherwise).")
@click.option("--guard-validity-only", is_flag=True,
              help="Like --guard, but allow moves that lower the local minimum if they invert "
                   "nothing.")
@click.option("--report", "report_path", type=click.Path(dir_okay=False, allow_dash=True),
              default=None, help="Write the JSON report to this file (- for stdout).")
@click.option("--json", "as_json", is_flag=True,
              help="Print the JSON report on stdout (as --report -, and as the other commands' --json).")
@bins_option
@click.option("--in-place", is_flag=True, help="Allow OUT to be the input file.")
@click.option("--fields", is_flag=True,
              help="Also write one cell array per quality metric (after smoothing) into OUT.")
@click.option("-q", "--quiet", is_flag=True, help="No table, no progress, no warnings.")
@format_option
@click.option("--out-format", type=click.Choice(meshfile.format_names(), case_sensitive=False),
              default=None, metavar="FMT", help="Format of OUT; default: from its extension.")
def smooth_command(input_path, output_path, method, sweeps, tol, exact, guard, guard_validity_only,
                   report_path, as_json, bins, in_place, fields, quiet, file_format, out_format) -> None:
    """Smooth the free nodes of IN and write the mesh to OUT (format from OUT's extension)."""
    if as_json and report_path not in (None, "-"):
        raise click.UsageError("--json prints the report on stdout, --report FILE writes it to a "
                               "file; pass one")
    report_path = "-" if as_json else report_path
    budget = max_sweeps(sweeps, tol, exact)
    if method in ("auto", "untangle") and (exact or tol is not None) or (
            method == "untangle" and sweeps is not None):  # it sweeps nothing: -n was ignored
        raise click.UsageError(f"-m {method} chooses its own steps; --exact, -t (and -n for "
                               "untangle) are for -m laplace and -m parallelogram")
    if guard and guard_validity_only:
        raise click.UsageError("--guard and --guard-validity-only are alternatives; pass one")
    if same_file(output_path, input_path) and not in_place:
        raise click.UsageError("OUT is the input file; pass --in-place to overwrite it")
    refuse_same("--report", report_path, {"the input file": input_path, "OUT": output_path})
    refuse_same("OUT", output_path, {"stdout, where --report - prints": report_path})
    if report_path == "-" and sys.stdout is None:
        raise click.UsageError("--report -: stdout is closed")
    for path in (output_path, report_path):
        if path and path != "-":
            check_writable(path)
    if fields:
        meshfile.check_cell_data_format(output_path, out_format)
    timings = dict.fromkeys(("read", "kernels", "setup", "smooth", "quality", "write"), 0.0)

    tell_compiling(quiet)  # before the loading thread may compile
    loading = preload.start(input_path)  # numba on the other core while the file is read
    with timed(timings, "read"):
        em, orientation = load(input_path, quiet, file_format)
        if orientation is not None and orientation.sense == "3d":
            raise Failure(f"{input_path}: the quads do not lie in one plane; "
                          "meshsmooth smooths planar quad meshes and hex meshes")
        meshfile.check_output(output_path, out_format, em.kind.name, em.source)
    if loading is not None:
        with timed(timings, "kernels"):  # whatever of numba's loading the read did not cover
            loading.join()
    with timed(timings, "setup"):
        release()  # what the read's temporaries left on the heap
    with timed(timings, "smooth"):
        show = on_terminal() and not quiet
        stepwise = not exact and method not in ("auto", "untangle")  # these report no sweep count
        label = "solve" if exact else method if not stepwise else "smooth"
        with progress(label, budget if stepwise else None, show) as tick:
            try:
                result = smooth_mesh(em.points, em.elements, em.kind, em.constrained, method,
                                     budget, tol, exact, tick,
                                     guard=guard or guard_validity_only,
                                     keep_min=not guard_validity_only, mirrored=em.mirrored)
            except SingularSystemError as exc:
                raise Failure(f"{input_path}: the exact solve failed: {exc}") from None
    release()
    timings["setup"] += result.setup_seconds
    timings["smooth"] -= result.setup_seconds
    points, dtype, stored = stored_points(em, result.points, orientation)
    warn(stored, quiet)
    with timed(timings, "quality"):
        after_arrays = metrics(em, points, orientation) if fields else None  # they go into OUT

        def metric_sets():  # one at a time: 100 bytes an element each
            yield metrics(em, em.points, orientation)
            yield metrics(em, points, orientation) if after_arrays is None else after_arrays

        before, after = report.quality_blocks(metric_sets(), bins)
        release()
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
    start = time.perf_counter()  # the write, timed up to the report (which comes first)
    out_mesh = meshfile.with_points(em.source, points, dtype)
    target, binary = output_format(em, output_path, out_format)
    if fields:
        out_mesh, binary = with_fields(out_mesh, em, after_arrays, output_path, target, binary,
                                       quiet)

    to_stdout = JsonBeforeCommit(data, report_path == "-")

    def deliver() -> None:  # the mesh is complete and not yet in place
        timings["write"] = time.perf_counter() - start
        deliver_report(data, report_path, to_stdout)

    warn(meshfile.write(output_path, out_mesh, target, binary, before_commit=deliver), quiet)
    to_stdout.settle()  # the report's reader went away: the mesh is in place
    if not quiet:
        stderr.print(report.quality_table(
            f"meshsmooth {method}: {input_path} -> {output_path}",
            {"before": before, "after": after}, summary(data) | guard_summary(data)))


def deliver_report(data: dict, report_path: str | None, to_stdout: JsonBeforeCommit) -> None:
    """The JSON report to stdout or its file, before OUT is renamed into place: a report that
    fails leaves OUT (or the input, with --in-place) as it was, as exit 2 promises (OUT was
    written first and then removed: a symlink named OUT was deleted, an old OUT lost)."""
    try:
        if report_path == "-":
            to_stdout()
        elif report_path:
            write_text_atomic(Path(report_path), dump_json(data))
    except Failure as exc:
        output = data["output"]
        if meshfile.written_directly(Path(output)):  # a device or pipe has the mesh already
            raise Failure(f"{exc} (the mesh went to {output})") from None
        raise Failure(f"{exc}; {output} was not written") from None


def guard_summary(data: dict) -> dict[str, str]:
    """The chain auto chose, elements untangled and the guard's rejections, for the table."""
    lines = {}
    if "chain" in data:
        lines["chain"] = " > ".join(data["chain"])
    if "untangled" in data:
        moved = data.get("auto", {}).get("untangle", {}).get("moved_nodes")
        lines["untangled"] = f"{data['untangled']} elements" + (
            f" (the untangler moved {moved} nodes)" if moved is not None else "")
    if "guard" in data:
        stats = data["guard"]
        groups = stats.values() if "proposed" not in stats else [stats]
        rejected = sum(g["rejected"] for g in groups)
        shortened = sum(g["shortened"] for g in groups)
        lines["guard"] = f"{rejected} moves rejected, {shortened} shortened"
    return lines

