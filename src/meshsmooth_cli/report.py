"""Quality reports: JSON-ready dictionaries from metric arrays, and rich tables for people.

The JSON contract (README, "JSON schema") is built here and nowhere else:
``QUALITY = {"inverted": int, "invalid": int, "Q": STATS, "q": STATS, "scaled_jacobian": STATS,
...one STATS per metric of the element kind}`` and
``STATS = {"min", "mean", "max", "histogram": {"edges": [k+1], "counts": [k]}}``.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence

import numpy as np
from rich.table import Table

from .quality import FLAGS, METRICS, compiled_pass, unmeasured

# Metrics with a bounded range get fixed histogram edges, so two reports compare bin by bin.
FIXED_RANGES: dict[str, tuple[float, float]] = {
    m.name: m.histogram for m in METRICS.values() if m.histogram is not None}
BARS = " ▁▂▃▄▅▆▇█"


def histogram_edges(name: str, samples: Sequence[np.ndarray], bins: int) -> np.ndarray:
    """Bin edges of one metric: its fixed range, or for a dimensional metric (``Q``, ``jacobian``,
    ``area``, ``volume``) [min(0, smallest), largest] of the values seen in all ``samples``."""
    if name in FIXED_RANGES:
        low, high = FIXED_RANGES[name]
    else:
        values = [s[np.isfinite(s)] for s in samples]
        values = [v for v in values if len(v)]
        low = min((float(v.min()) for v in values), default=0.0)
        low = min(low, 0.0)
        high = max((float(v.max()) for v in values), default=0.0)
        if high <= low:
            high = low + 1.0
    return np.linspace(low, high, bins + 1)


def stats(values: np.ndarray, edges: np.ndarray) -> dict:
    """min/mean/max and the histogram of one metric (values outside the edges go to the end bins;
    NaN, which Verdict's clamps leave out, is left out here too)."""
    counts = _counts(values, edges)
    if np.isnan(values).any():
        values = values[~np.isnan(values)]
    empty = len(values) == 0
    return {
        "min": None if empty else float(values.min()),
        "mean": None if empty else float(values.mean()),
        "max": None if empty else float(values.max()),
        "histogram": {"edges": [float(e) for e in edges], "counts": [int(c) for c in counts]},
    }


def _counts(values: np.ndarray, edges: np.ndarray) -> np.ndarray:
    """``stats``' histogram counts: in one compiled pass where the metrics ran compiled (numpy's
    ``histogram`` with an edge array sorts the values to bin them; with the kernel the nine
    metrics' statistics of 493k hexes took 33 ms instead of 56)."""
    if compiled_pass(len(values)):
        from .kernels import histogram_counts

        return histogram_counts(np.ascontiguousarray(values, dtype=np.float64),
                                np.ascontiguousarray(edges, dtype=np.float64))
    values = values[~np.isnan(values)]
    return np.histogram(np.clip(values, edges[0], edges[-1]), bins=edges)[0]


def quality_blocks(
    metric_sets: Iterable[Mapping[str, np.ndarray]], bins: int
) -> list[dict]:
    """One QUALITY block per metric set (all of one element kind), with shared histogram edges
    across the sets: the flags counted, every other metric as STATS. The sets are taken one at a
    time, and of each only the metrics without a fixed range (their edges wait for every set) are
    held after it: an iterator that makes each set when asked holds one set at a time (on 203k
    quads the before and after sets are 20 MiB each)."""
    blocks, held = [], []
    for metrics in metric_sets:
        names = [name for name in metrics if name not in FLAGS]
        block = {flag: int(np.count_nonzero(metrics[flag])) for flag in FLAGS if flag in metrics}
        block |= {name: stats(metrics[name], histogram_edges(name, [], bins))
                  if name in FIXED_RANGES else None for name in names}
        blocks.append(block)
        held.append({name: metrics[name] for name in names if name not in FIXED_RANGES})
        del metrics  # before the next set is made
    for name in held[0] if held else ():
        edges = histogram_edges(name, [h[name] for h in held], bins)
        for block, h in zip(blocks, held, strict=True):
            block[name] = stats(h[name], edges)
    return blocks


def worst_elements(metrics: Mapping[str, np.ndarray], elements: np.ndarray, by: str, count: int,
                   among: np.ndarray | None = None, node_ids: np.ndarray | None = None,
                   file_index: np.ndarray | None = None) -> list[dict]:
    """The ``count`` worst elements by metric ``by`` (optionally only those in the mask
    ``among``): index in the file's element order (``file_index`` maps rows to it where the
    file repeats elements), nodes (the file's own node numbers when ``node_ids`` gives them,
    else 0-based indices), and their key metrics."""
    values = metrics[by]
    candidates = np.flatnonzero(among) if among is not None else np.arange(len(values))
    key = values[candidates] if METRICS[by].bad_end == "low" else -values[candidates]
    # an element Verdict cannot measure (+-1e30) is among the worst, at either end (hexes of
    # coinciding nodes, scaled Jacobian 1e30, came last and a small --worst left them out)
    key = np.where(unmeasured(values[candidates]), -np.inf, key)
    order = candidates[np.argsort(np.nan_to_num(key, nan=np.inf), kind="stable")[:count]]
    shown = dict.fromkeys([by, "scaled_jacobian"])
    ids = node_ids if node_ids is not None else np.arange(int(elements.max(initial=-1)) + 1)
    index = np.arange(len(values)) if file_index is None else file_index
    return [{"element": int(index[i]), "nodes": [int(n) for n in ids[elements[i]]]}
            | {flag: bool(metrics[flag][i]) for flag in FLAGS}
            | {name: float(metrics[name][i]) for name in shown} for i in order]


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
    # on a narrow terminal the histogram is cut, and a number folds onto a second line: cut,
    # "7.336e-12" showed as "7.336…"
    for header in ("metric", "", "min", "mean", "max"):
        table.add_column(header, justify="left" if header in ("metric", "") else "right",
                         overflow="fold")
    table.add_column("histogram", no_wrap=True, overflow="crop")
    first = next(iter(blocks.values()))
    for flag in (f for f in FLAGS if f in first):
        for i, (label, block) in enumerate(blocks.items()):
            table.add_row(flag if i == 0 else "", label, str(block[flag]), "", "", "",
                          end_section=i == len(blocks) - 1)
    for name in (n for n in first if n not in FLAGS):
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
    table.add_column("", overflow="fold")
    for label in columns:
        table.add_column(label, justify="right", overflow="fold")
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
def worst_table(rows: Sequence[Mapping], title: str = "worst elements") -> Table:
    """The rows of ``worst_elements``: element index, flags, metric values and node indices."""
    table = Table(title=title, title_justify="left")
    if not rows:
        return table
    keys = [k for k in rows[0] if k != "nodes"]
    for key in [*keys, "nodes"]:
        table.add_column(key, justify="left" if key == "nodes" else "right", overflow="fold")
    for row in rows:
        cells = [_fmt(row[k]) if isinstance(row[k], float) else str(row[k]).lower()
                 if isinstance(row[k], bool) else str(row[k]) for k in keys]
        table.add_row(*cells, " ".join(str(n) for n in row["nodes"]))
    return table
