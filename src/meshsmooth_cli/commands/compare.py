"""``meshsmooth compare``: several smoothers on the same input, side by side (and in one picture)."""

from __future__ import annotations

import time

import click
import numpy as np

from .. import plot, report
from ..driver import SingularSystemError
from ..smoothers import METHODS
from ..smoothing import ALL_METHODS, DEFAULT_METHOD, smooth_mesh
from ._common import (
    Failure,
    JsonBeforeCommit,
    bins_option,
    check_writable,
    element_counts,
    format_option,
    load,
    max_sweeps,
    metrics,
    node_counts,
    on_terminal,
    outside_test,
    plot_format,
    progress,
    refuse_same,
    sense_facts,
    stderr,
    stored_points,
    sweep_options,
    write_plot,
)

# The paper's pair and whatever ``smooth`` does by default, each once, in this order.
DEFAULT_METHODS = tuple(dict.fromkeys(("laplace", "parallelogram", DEFAULT_METHOD)))


@click.command("compare")
@click.argument("input_path", metavar="IN", type=click.Path(dir_okay=False))
@click.option("-m", "--method", "methods", multiple=True,
              type=click.Choice(ALL_METHODS),
              help=f"A smoother to run; repeat for several [default: {', '.join(DEFAULT_METHODS)}].")
@sweep_options
@click.option("--plot", "plot_path", type=click.Path(dir_okay=False), default=None,
              help="Draw the input and every result to this picture (.png, .svg or .pdf).")
@click.option("--json", "as_json", is_flag=True, help="Print the comparison as JSON on stdout.")
@bins_option
@click.option("-q", "--quiet", is_flag=True, help="No table, no progress, no warnings.")
@format_option
def compare_command(input_path, methods, sweeps, tol, exact, plot_path, as_json, bins,
                    quiet, file_format) -> None:
    """Smooth IN with each method (same options) and compare the results; IN is not changed."""
    budget = max_sweeps(sweeps, tol, exact)
    methods = tuple(dict.fromkeys(methods)) or DEFAULT_METHODS
    if (exact or tol is not None) and not set(methods) & set(METHODS):  # it reported "exact solve"
        raise click.UsageError("--exact and -t are for -m laplace and -m parallelogram, and no "
                               "method compared is one of them")
    if sweeps is not None and set(methods) == {"untangle"}:  # it ran its own rounds, said nothing
        raise click.UsageError("-n is not for -m untangle (it chooses its own steps), and no "
                               "other method is compared")
    fmt = plot_format(plot_path) if plot_path else None
    refuse_same("--plot", plot_path, {"the input file": input_path,
                                      "stdout, where --json prints": "-" if as_json else None})
    if plot_path:
        check_writable(plot_path)
    em, orientation = load(input_path, quiet, file_format)  # warnings also with --json
    if orientation is not None and orientation.sense == "3d":
        raise Failure(f"{input_path}: the quads do not lie in one plane; "
                      "meshsmooth smooths planar quad meshes and hex meshes")
    outside = outside_test(em, orientation)
    panels = [plot.Panel("input", "", em.points, metrics(em, em.points, orientation),
                         outside(em.points))]
    runs = []
    for method in methods:
        start = time.perf_counter()
        outcome = _run(em, input_path, method, budget, tol, exact, not (quiet or as_json))
        seconds = time.perf_counter() - start
        points = stored_points(em, outcome.points, orientation)[0]  # what smooth would write
        runs.append({"method": method, "sweeps": outcome.sweeps, "converged": outcome.converged,
                     "max_move": outcome.max_move, "seconds": seconds} | outcome.details)
        panels.append(plot.Panel(method, _note(outcome, exact, seconds), points,
                                 metrics(em, points, orientation), outside(points)))

    blocks = report.quality_blocks([p.metrics for p in panels], bins)
    for block, panel in zip(blocks, panels, strict=True):
        if panel.outside is not None:
            block["outside_nodes"] = int(np.count_nonzero(panel.outside))
    elements, others = element_counts(em)
    data = {"input": input_path, "before": blocks[0],
            "methods": [{"method": r["method"], "after": b} | r
                        for r, b in zip(runs, blocks[1:], strict=True)],
            "exact": exact, "max_sweeps": None if exact else budget, "tolerance": tol,
            "elements": elements, "other_cells": others, "nodes": node_counts(em)}
    data |= sense_facts(em, orientation)
    deliver = JsonBeforeCommit(data, as_json)
    if plot_path:
        write_plot(plot_path, fmt, em, orientation, panels, f"meshsmooth compare: {input_path}",
                   before_commit=deliver)
    else:
        deliver()
    deliver.settle()
    if not (quiet or as_json):
        stderr.print(report.comparison_table(
            f"meshsmooth compare: {input_path}",
            {"input": blocks[0]} | {r["method"]: b | r for r, b in zip(runs, blocks[1:], strict=True)},
            f"{len(em.elements)} {em.kind.name} elements; "
            + ("exact solve" if exact else f"at most {budget} sweeps")
            + (f", tolerance {tol:g}" if tol is not None else "")))


def _run(em, input_path, method, budget, tol, exact, show):
    label = f"{method}: " + ("solve" if exact else "smooth")
    with progress(label, None if exact else budget, show and on_terminal()) as tick:
        try:
            return smooth_mesh(em.points, em.elements, em.kind, em.constrained, method,
                               budget, tol, exact, tick, mirrored=em.mirrored)
        except SingularSystemError as exc:
            raise Failure(f"{input_path}: the exact solve of {method} failed: {exc}") from None


def _note(outcome, exact: bool, seconds: float) -> str:
    """How a panel's mesh was made: auto's chain, or the exact solve, or the sweeps."""
    chain = outcome.details.get("chain")
    if chain:
        how = " > ".join(chain)
    elif outcome.method not in METHODS:
        how = f"{outcome.sweeps} rounds"
    else:
        how = "exact solve" if exact else f"{outcome.sweeps} sweeps"
    return f"{how}, {seconds:.2f} s"
