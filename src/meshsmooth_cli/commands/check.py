"""``meshsmooth check``: pass or fail a mesh against quality thresholds, for Makefiles and CI.

Exit code 0 when every threshold holds, 1 when one fails, 2 when the input cannot be read (as for
every command). ``--json`` prints ``{"passed", "failed", "checked", "quality"}`` on stdout.
"""

from __future__ import annotations

import contextlib
from dataclasses import dataclass

import click
import numpy as np

from .. import meshfile, quality, report
from ._common import (
    FiniteFloat,
    StdoutGone,
    bins_option,
    format_option,
    load,
    mesh_report,
    metrics,
    print_json,
    stderr,
)

EXIT_FAILED = 1


@dataclass(frozen=True)
class Threshold:
    """One limit: on the count of a flag (``inverted``, ``invalid``) or on every element's value."""

    option: str  # the command-line option
    metric: str
    bound: str  # "max" or "min"
    help: str
    count: bool = False  # limit the number of flagged elements, not the values

    @property
    def name(self) -> str:
        """The option as a name: ``max_inverted``, ``min_scaled_jacobian``, ..."""
        return self.option.removeprefix("--").replace("-", "_")


THRESHOLDS = (
    Threshold("--max-inverted", "inverted", "max", "Fail when more than N elements are inverted "
              "(a corner Jacobian <= 0).", count=True),
    Threshold("--max-invalid", "invalid", "max", "Fail when more than N elements are invalid "
              "(Jacobian <= 0 anywhere inside).", count=True),
    Threshold("--min-scaled-jacobian", "scaled_jacobian", "min",
              "Fail when an element's scaled Jacobian is below X."),
    Threshold("--max-q", "q", "max", "Fail when an element's q is above X."),
    Threshold("--max-skew", "skew", "max", "Fail when an element's skew is above X."),
    Threshold("--max-aspect-ratio", "aspect_ratio", "max",
              "Fail when a quad's aspect ratio is above X (quad meshes only)."),
)


def evaluate(threshold: Threshold, limit: float, arrays: dict, elements: np.ndarray,
             worst: int, node_ids: np.ndarray | None = None,
             file_index: np.ndarray | None = None) -> dict:
    """The verdict of one threshold: the value it saw, whether it holds, by how much it misses,
    how many elements offend and the worst of them (``file_index``: their file indices where the
    file repeats elements)."""
    if threshold.count:
        offending = np.asarray(arrays[threshold.metric], dtype=bool)
        value: float = int(offending.sum())
        by = "scaled_jacobian"
    else:
        values = arrays[threshold.metric]
        offending = ~(values >= limit if threshold.bound == "min" else values <= limit)  # NaN fails
        value = float(np.nanmin(values) if threshold.bound == "min" else np.nanmax(values)) \
            if len(values) else float("nan")
        # Verdict's +-1e30 for an element it cannot measure offends either bound: a quad of four
        # coinciding nodes (aspect ratio -1e30) passed any --max-aspect-ratio
        degenerate = quality.unmeasured(values)
        if degenerate.any():
            offending |= degenerate
            value = float(values[degenerate][0]) if not offending[~degenerate].any() else value
        by = threshold.metric
    n_offending = int(offending.sum())
    passed = value <= limit if threshold.count else n_offending == 0
    excess = abs((limit - value) if threshold.bound == "min" else (value - limit))
    # a threshold that holds has no offending elements: 4 inverted within --max-inverted 10
    # were listed (and counted) while a metric threshold that held listed none
    return {
        "threshold": threshold.name,
        "metric": threshold.metric, "bound": threshold.bound, "limit": limit, "value": value,
        "passed": bool(passed), "excess": 0 if passed else excess,
        "offending": 0 if passed else n_offending,
        "worst": [] if passed else report.worst_elements(
            arrays, elements, by, worst, among=offending, node_ids=node_ids, file_index=file_index),
    }


def describe(result: dict) -> str:
    """One line for a person: what was measured against which limit."""
    name, value, limit = result["metric"], result["value"], result["limit"]
    unmeasured = bool(quality.unmeasured(np.float64(value)))
    if result["bound"] == "max" and name in ("inverted", "invalid"):
        text = f"{name}: {value} elements, at most {int(limit)} allowed"
    else:
        word = "min" if result["bound"] == "min" else "max"
        sign = ">=" if result["bound"] == "min" else "<="
        shown, bound = _apart(value, limit)
        if unmeasured:  # 1e30: "min 1e+30, off by 1e+30" read as a value
            shown = f"{shown} (Verdict's value for an element it cannot measure)"
        text = f"{name}: {word} {shown}, required {sign} {bound}"
    if not result["passed"]:
        off = "" if unmeasured else f"off by {result['excess']:.6g}; "
        text += f" ({off}{result['offending']} elements offend)"
    return text


def _apart(value: float, limit: float) -> tuple[str, str]:
    """``value`` and ``limit`` to 6 significant digits, or as many more as tell them apart (a
    limit 1e-12 above the minimum printed as "min -0.840356, required >= -0.840356")."""
    for digits in range(6, 18):
        shown, bound = f"{value:.{digits}g}", f"{limit:.{digits}g}"
        if shown != bound or value == limit:
            return shown, bound
    return repr(value), repr(limit)


def _with_threshold_options(command):
    """One click option per threshold; only --max-inverted has a default (0)."""
    for t in reversed(THRESHOLDS):
        default = 0 if t.metric == "inverted" else None
        command = click.option(t.option, t.name, type=click.IntRange(min=0) if t.count else FiniteFloat(),
                               default=default, show_default=default is not None,
                               metavar="N" if t.count else "X", help=t.help)(command)
    return command


@click.command("check")
@click.argument("input_path", metavar="IN", type=click.Path(dir_okay=False))
@_with_threshold_options
@click.option("--worst", type=click.IntRange(min=0), default=5, show_default=True,
              help="List at most K offending elements per failed threshold.")
@click.option("--json", "as_json", is_flag=True, help="Print the verdict as JSON on stdout.")
@bins_option
@click.option("-q", "--quiet", is_flag=True, help="Print nothing; the exit code tells.")
@format_option
def check_command(input_path, worst, as_json, bins, quiet, file_format, **limits) -> int:
    """Check the quads or hexes of IN against thresholds: exit 0 if all hold, 1 if one fails.

    Without options it fails on any inverted element (--max-inverted 0).
    """
    em, orientation = load(input_path, quiet, file_format)  # warnings also with --json
    arrays = metrics(em, em.points, orientation)
    ids = meshfile.node_ids(em.source)
    results = []
    for threshold in THRESHOLDS:
        limit = limits[threshold.name]
        if limit is None:
            continue
        if threshold.metric not in arrays:
            raise click.UsageError(f"{threshold.option}: {em.kind.name} elements have no "
                                   f"{threshold.metric} (it is a quad metric)")
        results.append(evaluate(threshold, limit, arrays, em.elements, worst, ids, em.file_index))
    passed = all(r["passed"] for r in results)
    if as_json:
        with contextlib.suppress(StdoutGone):  # a reader that went away changes no verdict
            print_json({"input": input_path, "passed": passed,
                        "failed": [r for r in results if not r["passed"]], "checked": results,
                        "quality": mesh_report(input_path, em, orientation, arrays, bins)})
    elif not quiet:
        _print_verdict(input_path, passed, results)
    return 0 if passed else EXIT_FAILED


def _print_verdict(input_path: str, passed: bool, results: list[dict]) -> None:
    failed = [r for r in results if not r["passed"]]
    head = "PASS" if passed else f"FAIL ({len(failed)} of {len(results)} thresholds)"
    stderr.print(f"meshsmooth check: {input_path}: {head}", highlight=False, markup=False)
    for result in results:
        mark = "ok  " if result["passed"] else "FAIL"
        stderr.print(f"  {mark} {describe(result)}", highlight=False, markup=False)
    for result in failed:
        if result["worst"]:
            stderr.print(report.worst_table(result["worst"],
                                            f"worst elements for {result['threshold']}"))
