"""Pictures of meshes and their quality: one matplotlib figure from arrays, nothing written here.

matplotlib is an optional extra (``pip install 'meshsmooth[plot]'``) imported only when a picture
is asked for. The figure is drawn on matplotlib's Agg canvas directly, without pyplot: no global
state, no GUI backend, no window.

Layout: one mesh panel per result (the input first), each naming its method and counts, with
inverted elements filled in a warning colour and nodes outside the domain ringed; below them the
histograms of q and the scaled Jacobian of every panel on shared bins. Planar quad meshes are
drawn whole; hex meshes as a mid-plane cut (``domain.cut_hexes``), the centres of inverted hexes
off the cut marked too.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from . import domain
from .cells import QUAD, ElementKind
from .report import FIXED_RANGES

INSTALL_HINT = "pip install 'meshsmooth[plot]'"
FORMATS = ("png", "svg", "pdf")
DPI = 100
PANEL_WIDTH = 5.0  # inches per mesh panel
HIST_HEIGHT = 3.2  # inches of the histogram row
MIN_WIDTH = 12.0  # inches: the figure is never narrower (so at least 1200 px at DPI)
HIST_BINS = 40
WARNING = "#e4002b"  # inverted elements
OUTSIDE = "#ff9f1c"  # nodes outside the domain
OUTLINE = "black"
COLOURMAP = "viridis"  # scaled Jacobian on [0, 1]; inverted elements are drawn in WARNING instead
LINE_COLOURS = ("black", "#1f77b4", "#2ca02c", "#9467bd", "#8c564b", "#17becf")
ZOOM_BELOW = 0.5  # trouble spots within this share of the mesh's extent get a magnified row
ZOOM_ASPECT = 0.55  # height / width of the magnified views
DENSE = 20_000  # elements above which element edges are no longer drawn (they would only blacken)


class PlotUnavailable(Exception):
    """matplotlib (the ``plot`` extra) is not installed."""


@dataclass(frozen=True)
class Panel:
    """One mesh state to draw: its label, a line of facts (sweeps, seconds), coordinates, the
    per-element metrics of ``quality.element_metrics`` and the mask of nodes outside the domain."""

    label: str
    note: str
    points: np.ndarray
    metrics: Mapping[str, np.ndarray]
    outside: np.ndarray | None = None


def require() -> None:
    """Raise ``PlotUnavailable`` with the install command unless matplotlib can be imported."""
    try:
        import matplotlib  # noqa: F401
    except ImportError:
        raise PlotUnavailable(f"drawing needs matplotlib: {INSTALL_HINT}") from None


def figure(elements: np.ndarray, kind: ElementKind, normal: np.ndarray | None,
           panels: Sequence[Panel], title: str):
    """The figure of ``panels`` (all states of one mesh: same elements, different points)."""
    require()
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    view = _View.of(elements, kind, normal, panels[0].points)
    shapes = [view.shapes(p) for p in panels]
    zoom = _zoom_box([view.trouble_spots(p, s) for p, s in zip(panels, shapes, strict=True)],
                     np.concatenate([s.polygons.reshape(-1, 2) for s in shapes]))
    n = len(panels)
    mesh_height = float(np.clip(PANEL_WIDTH * view.aspect, 2.5, 6.0)) + 0.9  # + two title lines
    # one panel: the magnified view beside it; several: a row of magnified views below them
    zoom_row = zoom is not None and n > 1
    heights = [mesh_height] + ([PANEL_WIDTH * ZOOM_ASPECT + 0.4] if zoom_row else [])
    heights.append(HIST_HEIGHT)
    width = max(MIN_WIDTH, PANEL_WIDTH * n + 1.0)
    fig = Figure(figsize=(width, sum(heights) + 0.6), dpi=DPI, layout="constrained")
    FigureCanvasAgg(fig)
    fig.suptitle(title, fontsize=13, fontweight="bold")
    grid = fig.add_gridspec(len(heights), 2 * n, height_ratios=heights)
    mesh_axes = []
    for i, (panel, shape) in enumerate(zip(panels, shapes, strict=True)):
        whole = grid[0, 2 * i : 2 * i + 2] if zoom is None or zoom_row else grid[0, 0]
        mesh_axes.append(fig.add_subplot(whole))
        image = view.draw(mesh_axes[-1], panel, shape)
        if zoom is not None:
            mesh_axes.append(fig.add_subplot(grid[1, 2 * i : 2 * i + 2] if zoom_row else grid[0, 1]))
            view.draw(mesh_axes[-1], panel, shape, zoom)
    fig.colorbar(image, ax=mesh_axes, label="scaled Jacobian", shrink=0.8, location="right")
    q_ax, sj_ax = fig.add_subplot(grid[-1, :n]), fig.add_subplot(grid[-1, n:])
    _histograms(q_ax, "q", panels, "q (0 = parallelogram)")
    _histograms(sj_ax, "scaled_jacobian", panels, "scaled Jacobian (1 = rectangle; shaded: <= 0)")
    sj_ax.axvspan(-1.0, 0.0, color=WARNING, alpha=0.08, lw=0)
    return fig


def counts(panel: Panel) -> dict[str, int]:
    """The numbers each panel shows: inverted (and invalid, where the metrics have it), outside."""
    found = {"inverted": int(np.count_nonzero(panel.metrics["inverted"]))}
    if "invalid" in panel.metrics:
        found["invalid"] = int(np.count_nonzero(panel.metrics["invalid"]))
    if panel.outside is not None:
        found["outside"] = int(np.count_nonzero(panel.outside))
    return found


@dataclass(frozen=True)
class _Shapes:
    """One panel's polygons: in-plane node coordinates (planar quads only), the polygons drawn,
    which element each polygon is, and the inverted (or invalid) mask over all elements."""

    xy: np.ndarray | None
    polygons: np.ndarray
    shown: np.ndarray
    bad: np.ndarray
    bad_label: str = "inverted"  # "inverted or invalid" where an invalid one is not inverted


@dataclass(frozen=True)
class _View:
    """How every panel of one mesh is drawn: quads whole in their plane, hexes as one cut."""

    elements: np.ndarray
    kind: ElementKind
    normal: np.ndarray | None
    cut: tuple[int, float] | None
    edges: np.ndarray  # the domain outline (quads) or nothing
    aspect: float  # height / width of the drawn region

    @classmethod
    def of(cls, elements, kind, normal, points) -> _View:
        if kind is QUAD:
            xy = domain.plane_coordinates(points, normal)[elements].reshape(-1, 2)
            edges, cut = domain.outline(elements), None
        else:
            cut = domain.mid_plane(points, elements)
            keep = [(cut[0] + 1) % 3, (cut[0] + 2) % 3]
            xy, edges = points[np.unique(elements)][:, keep], np.empty((0, 2), np.int64)
        extent = np.ptp(xy, axis=0) if len(xy) else np.ones(2)
        aspect = float(extent[1] / extent[0]) if extent[0] > 0 else 1.0
        return cls(elements, kind, normal, cut, edges, aspect)

    def shapes(self, panel: Panel) -> _Shapes:
        inverted = np.asarray(panel.metrics["inverted"], dtype=bool)
        bad = inverted | np.asarray(panel.metrics.get("invalid", inverted), dtype=bool)
        # a hex with a fold inside and every corner positive is invalid, not inverted: the legend
        # said "inverted" over it, under a title of 0 inverted
        label = "inverted" if np.array_equal(bad, inverted) else "inverted or invalid"
        if self.cut is None:
            xy = domain.plane_coordinates(panel.points, self.normal)
            return _Shapes(xy, xy[self.elements], np.arange(len(self.elements)), bad, label)
        cut = domain.cut_hexes(panel.points, self.elements, *self.cut)
        return _Shapes(None, cut.polygons, cut.elements, bad, label)

    def draw(self, ax, panel: Panel, shapes: _Shapes, zoom: np.ndarray | None = None):
        """Draw ``panel`` on ``ax``, whole or (``zoom``: [[x0, y0], [x1, y1]]) magnified."""
        body = self._paint(ax, panel, shapes, legend=zoom is None)
        if zoom is None:
            ax.autoscale_view()
            ax.set_aspect("equal", adjustable="datalim")
            ax.set_title(self._title(panel), fontsize=10, loc="left")
            if ax.get_legend_handles_labels()[0]:
                ax.legend(loc="upper right", fontsize=8, framealpha=0.85)
        else:
            ax.set_xlim(zoom[0, 0], zoom[1, 0])
            ax.set_ylim(zoom[0, 1], zoom[1, 1])
            ax.set_aspect("equal", adjustable="box")
            ax.set_title(f"{panel.label}, magnified", fontsize=9, loc="left")
        ax.tick_params(labelsize=8)
        return body

    def trouble_spots(self, panel: Panel, shapes: _Shapes) -> np.ndarray:
        """In-plane points of the inverted elements and of the nodes outside the domain."""
        spots = [shapes.polygons[shapes.bad[shapes.shown]].reshape(-1, 2)]
        if shapes.xy is not None and panel.outside is not None:
            spots.append(shapes.xy[panel.outside])
        if self.cut is not None:
            spots.append(self._off_cut_centres(panel.points, shapes))
        return np.concatenate(spots)

    def _paint(self, ax, panel: Panel, shapes: _Shapes, legend: bool):
        from matplotlib.collections import LineCollection, PolyCollection

        xy, polygons, shown, bad = shapes.xy, shapes.polygons, shapes.shown, shapes.bad
        sj = panel.metrics["scaled_jacobian"]
        dense = len(polygons) > DENSE and legend  # the zoom always shows element edges
        good = ~bad[shown]
        body = PolyCollection(polygons[good], array=sj[shown][good], cmap=COLOURMAP,
                              edgecolors="face" if dense else "#2b2b2b",
                              linewidths=0.0 if dense else 0.3)
        body.set_clim(0.0, 1.0)
        ax.add_collection(body)
        # inverted elements last, so a fold that overlaps good elements shows on top
        ax.add_collection(PolyCollection(polygons[~good], facecolors=WARNING, edgecolors="black",
                                         linewidths=0.6,
                                         label=shapes.bad_label if legend and not good.all()
                                         else None))
        if xy is not None:
            ax.add_collection(LineCollection(xy[self.edges], colors=OUTLINE, linewidths=1.6))
            if panel.outside is not None and panel.outside.any():
                out = xy[panel.outside]
                ax.scatter(out[:, 0], out[:, 1], s=45 if not legend else 16, facecolors="none",
                           edgecolors=OUTSIDE, linewidths=1.6, zorder=5,
                           label="node outside the domain" if legend else None)
        else:
            centres = self._off_cut_centres(panel.points, shapes)
            if len(centres):
                ax.scatter(centres[:, 0], centres[:, 1], marker="x", s=30, color=WARNING, zorder=5,
                           linewidths=1.5,
                           label=f"{shapes.bad_label}, off the cut" if legend else None)
        return body

    def _off_cut_centres(self, points: np.ndarray, shapes: _Shapes) -> np.ndarray:
        """Inverted hexes the cut misses still show: their centres, projected onto the cut."""
        off = shapes.bad.copy()
        off[shapes.shown] = False
        axis = self.cut[0]
        return points[self.elements[off]].mean(axis=1)[:, [(axis + 1) % 3, (axis + 2) % 3]]

    def _title(self, panel: Panel) -> str:
        found = counts(panel)
        sj = panel.metrics["scaled_jacobian"]
        parts = [f"{k} {v}" for k, v in found.items()]
        parts.append(f"min SJ {sj.min():.3g}" if len(sj) else "no elements")
        where = "" if self.cut is None else f"  (cut {'xyz'[self.cut[0]]} = {self.cut[1]:.4g})"
        head = f"{panel.label}{where}" + (f"  -  {panel.note}" if panel.note else "")
        return f"{head}\n" + ", ".join(parts)


def _zoom_box(spots: Sequence[np.ndarray], everything: np.ndarray) -> np.ndarray | None:
    """The region around every panel's trouble spots (one region, so the magnified views compare),
    or None when there is none or it is not small next to the mesh."""
    spots = np.concatenate(spots)
    if len(spots) == 0 or len(everything) == 0:
        return None
    low, high = spots.min(axis=0), spots.max(axis=0)
    extent = np.ptp(everything, axis=0)
    span = np.maximum(high - low, 0.02 * extent.max()) * 1.4
    if (span > ZOOM_BELOW * extent).all() or not span.any():  # none: a mesh of no extent
        return None
    if span[1] < ZOOM_ASPECT * span[0]:  # fill the row: widen or heighten to its shape
        span[1] = ZOOM_ASPECT * span[0]
    else:
        span[0] = span[1] / ZOOM_ASPECT
    centre = (low + high) / 2
    return np.stack([centre - span / 2, centre + span / 2])


def _histograms(ax, name: str, panels: Sequence[Panel], xlabel: str) -> None:
    low, high = FIXED_RANGES[name]
    edges = np.linspace(low, high, HIST_BINS + 1)
    for i, panel in enumerate(panels):
        values = np.clip(panel.metrics[name], low, high)
        counts_, _ = np.histogram(values, bins=edges)
        # the input dashed and on top: a method that leaves the mesh as it was still shows both
        ax.stairs(counts_, edges, label=panel.label, linewidth=2.0 if i else 1.3,
                  color=LINE_COLOURS[i % len(LINE_COLOURS)], linestyle="--" if i == 0 else "-",
                  zorder=3 if i == 0 else 2)
    ax.set_yscale("symlog", linthresh=1.0)
    ax.set_ylim(bottom=0)
    ax.set_xlim(low, high)
    ax.set_xlabel(xlabel)
    ax.set_ylabel("elements")
    ax.set_title(f"{name} histogram ({HIST_BINS} bins)", fontsize=10, loc="left")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
