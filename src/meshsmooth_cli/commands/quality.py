"""``meshsmooth quality``: the quality report of a mesh file, optionally its per-cell fields."""

from __future__ import annotations

import click

from .. import meshfile, plot, report
from ._common import (
    Failure,
    JsonBeforeCommit,
    bins_option,
    check_writable,
    format_option,
    load,
    mesh_report,
    metrics,
    output_format,
    outside_test,
    plot_format,
    refuse_same,
    stderr,
    summary,
    warn,
    with_fields,
    write_plot,
)


@click.command("quality")
@click.argument("input_path", metavar="IN", type=click.Path(dir_okay=False))
@click.option("--json", "as_json", is_flag=True, help="Print the report as JSON on stdout.")
@bins_option
@click.option("--fields", "fields_path", metavar="OUT", type=click.Path(dir_okay=False),
              default=None, help="Write the mesh with one cell array per metric to OUT.")
@click.option("--worst", type=click.IntRange(min=0), default=0, show_default=True,
              help="List the K elements with the smallest scaled Jacobian.")
@click.option("-q", "--quiet", is_flag=True, help="No table and no warnings.")
@click.option("--plot", "plot_path", type=click.Path(dir_okay=False), default=None,
              help="Draw the mesh and its histograms to this picture (.png, .svg or .pdf).")
@format_option
def quality_command(input_path, as_json, bins, fields_path, worst, quiet, plot_path,
                    file_format) -> None:
    """Report the quality of the quads or hexes of IN."""
    fmt = plot_format(plot_path) if plot_path else None
    stdout = {"stdout, where --json prints": "-" if as_json else None}
    refuse_same("--fields OUT", fields_path, {"the input file": input_path} | stdout)
    refuse_same("--plot", plot_path, {"the input file": input_path, "--fields OUT": fields_path}
                | stdout)
    if plot_path:
        check_writable(plot_path)
    if fields_path:
        check_writable(fields_path)
        meshfile.check_cell_data_format(fields_path)
    em, orientation = load(input_path, quiet, file_format)
    if plot_path and orientation is not None and orientation.sense == "3d":  # drawn edge-on
        raise Failure(f"{input_path}: --plot draws planar quad meshes and hex meshes, and these "
                      "quads do not lie in one plane")
    arrays = metrics(em, em.points, orientation)
    data = mesh_report(input_path, em, orientation, arrays, bins)
    if worst:
        data["worst"] = report.worst_elements(arrays, em.elements, "scaled_jacobian", worst,
                                              node_ids=meshfile.node_ids(em.source),
                                              file_index=em.file_index)

    deliver = JsonBeforeCommit(data, as_json)

    def picture_then_json() -> None:
        if not plot_path:
            return deliver()
        panel = plot.Panel("mesh", "", em.points, arrays, outside_test(em, orientation)(em.points))
        write_plot(plot_path, fmt, em, orientation, [panel], f"meshsmooth quality: {input_path}",
                   before_commit=deliver)

    if fields_path:
        target, binary = output_format(em, fields_path, None)
        out, binary = with_fields(em.source, em, arrays, fields_path, target, binary, quiet)
        warn(meshfile.write(fields_path, out, target, binary, before_commit=picture_then_json),
             quiet)
    else:
        picture_then_json()
    deliver.settle()
    if not (quiet or as_json):
        block = {k: v for k, v in data.items() if k in arrays}
        stderr.print(report.quality_table(f"meshsmooth quality: {input_path}",
                                          {"mesh": block}, summary(data)))
        if worst:
            stderr.print(report.worst_table(data["worst"]))
