"""Quality reports: JSON-ready dictionaries from metric arrays, and rich tables for people.

The JSON contract (README, "JSON schema") is built here and nowhere else:
``QUALITY = {"inverted": int, "Q": STATS, "q": STATS, "scaled_jacobian": STATS, ...}`` and
``STATS = {"min", "mean", "max", "histogram": {"edges": [k+1], "counts": [k]}}``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np
from rich.table import Table

# Metrics with a bounded range get fixed histogram edges, so two reports compare bin by bin.
FIXED_RANGES: dict[str, tuple[float, float]] = {"q": (0.0, 1.0), "scaled_jacobian": (-1.0, 1.0)}
STATS_METRICS = ("Q", "q", "scaled_jacobian")
BARS = " ▁▂▃▄▅▆▇█"


def histogram_edges(name: str, samples: Sequence[np.ndarray], bins: int) -> np.ndarray:
    """Bin edges of one metric: its fixed range, or [0, largest value seen] for ``Q``."""
    if name in FIXED_RANGES:
        low, high = FIXED_RANGES[name]
    else:
        values = [s for s in samples if len(s)]
        low = 0.0
        high = max((float(v.max()) for v in values), default=0.0)
        if high <= low:
            high = low + 1.0
    return np.linspace(low, high, bins + 1)


def stats(values: np.ndarray, edges: np.ndarray) -> dict:
    """min/mean/max and the histogram of one metric (values outside the edges go to the end bins)."""
    counts, _ = np.histogram(np.clip(values, edges[0], edges[-1]), bins=edges)
    empty = len(values) == 0
    return {
        "min": None if empty else float(values.min()),
        "mean": None if empty else float(values.mean()),
        "max": None if empty else float(values.max()),
        "histogram": {"edges": [float(e) for e in edges], "counts": [int(c) for c in counts]},
    }


def quality_blocks(
    metric_sets: Sequence[Mapping[str, np.ndarray]], bins: int
) -> list[dict]:
    """One QUALITY block per metric set, with shared histogram edges across the sets."""
    edges = {
        name: histogram_edges(name, [m[name] for m in metric_sets], bins) for name in STATS_METRICS
    }
    return [
        {"inverted": int(np.count_nonzero(m["inverted"]))}
        | {name: stats(m[name], edges[name]) for name in STATS_METRICS}
        for m in metric_sets
    ]


def sparkline(counts: Sequence[int]) -> str:
    """A histogram as one line of block characters, scaled to its largest bin."""
    top = max(counts, default=0)
    if top == 0:
        return BARS[0] * len(counts)
    return "".join(BARS[0 if c == 0 else max(1, round(c / top * (len(BARS) - 1)))] for c in counts)


def _fmt(value: float | None) -> str:
    return "-" if value is None else f"{value:.4g}"


def quality_table(title: str, blocks: Mapping[str, dict], summary: Mapping[str, str]) -> Table:
    """One row per metric and block (e.g. before / after): min, mean, max and the histogram."""
    table = Table(title=title, title_justify="left", caption_justify="left")
    for header in ("metric", "", "min", "mean", "max"):
        table.add_column(header, justify="left" if header in ("metric", "") else "right")
    table.add_column("histogram", no_wrap=True)
    for label, block in blocks.items():
        table.add_row("inverted" if label == next(iter(blocks)) else "", label,
                      str(block["inverted"]), "", "", "", end_section=label == list(blocks)[-1])
    for name in STATS_METRICS:
        for i, (label, block) in enumerate(blocks.items()):
            s = block[name]
            table.add_row(name if i == 0 else "", label, _fmt(s["min"]), _fmt(s["mean"]),
                          _fmt(s["max"]), sparkline(s["histogram"]["counts"]),
                          end_section=i == len(blocks) - 1)
    table.caption = "\n".join(f"{k}: {v}" for k, v in summary.items())
    return table


# rows of the comparison table: label, key path into a column's dict, whether a count is a warning
_COMPARISON_ROWS = (
    ("inverted", ("inverted",), True),
    ("invalid", ("invalid",), True),
    ("nodes outside", ("outside_nodes",), True),
    ("scaled Jacobian min", ("scaled_jacobian", "min"), False),
    ("scaled Jacobian mean", ("scaled_jacobian", "mean"), False),
    ("q mean", ("q", "mean"), False),
    ("q max", ("q", "max"), False),
    ("Q mean", ("Q", "mean"), False),
    ("sweeps", ("sweeps",), False),
    ("converged", ("converged",), False),
    ("seconds", ("seconds",), False),
)


def comparison_table(title: str, columns: Mapping[str, Mapping], caption: str = "") -> Table:
    """One column per mesh state (a QUALITY block, with run facts for a smoothed one), one row per
    figure; rows no column has are left out, positive warning counts are shown in red."""
    table = Table(title=title, title_justify="left", caption=caption, caption_justify="left")
    table.add_column("")
    for label in columns:
        table.add_column(label, justify="right")
    for label, path, warning in _COMPARISON_ROWS:
        cells = [_lookup(column, path) for column in columns.values()]
        if all(c is None for c in cells):
            continue
        table.add_row(label, *(_cell(c, warning) for c in cells),
                      end_section=label in ("nodes outside", "Q mean"))
    return table


def _lookup(column: Mapping, path: Sequence[str]):
    for key in path:
        if not isinstance(column, Mapping) or key not in column:
            return None
        column = column[key]
    return column


def _cell(value, warning: bool) -> str:
    if value is None:
        return ""
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, int):
        return f"[bold red]{value}[/]" if warning and value > 0 else str(value)
    return _fmt(value)
