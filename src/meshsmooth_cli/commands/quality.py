"""``meshsmooth quality``: the quality report of a mesh file."""

from __future__ import annotations

import click

from .. import report
from ._common import (
    dump_json,
    element_counts,
    format_option,
    load,
    metrics,
    node_counts,
    stderr,
    summary,
)


@click.command("quality")
@click.argument("input_path", metavar="IN", type=click.Path(dir_okay=False))
@click.option("--json", "as_json", is_flag=True, help="Print the report as JSON on stdout.")
@click.option("--bins", type=click.IntRange(1, 1000), default=10, show_default=True,
              help="Histogram bins.")
@click.option("-q", "--quiet", is_flag=True, help="No table and no warnings.")
@format_option
def quality_command(input_path, as_json, bins, quiet, file_format) -> None:
    """Report the quality of the quads or hexes of IN."""
    em, orientation = load(input_path, quiet or as_json, file_format)
    (block,) = report.quality_blocks([metrics(em, em.points, orientation)], bins)
    elements, others = element_counts(em)
    data = {"input": input_path, "elements": elements, "other_cells": others,
            "nodes": node_counts(em)} | block
    if orientation is not None:
        data["orientation"] = orientation.sense
    if as_json:
        click.echo(dump_json(data))
    elif not quiet:
        stderr.print(report.quality_table(f"meshsmooth quality: {input_path}",
                                          {"mesh": block}, summary(data)))
