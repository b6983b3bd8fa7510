"""The meshed domain as pictures and the compare report see it: the plane of a planar quad mesh,
its outline, the nodes a smoothing pushed out of it, and plane cuts through hex meshes.

Arrays in, arrays out (no plotting here). The outline is the chain of boundary edges of the
*input* mesh; those nodes never move, so the domain is the same before and after smoothing.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .cells import HEXAHEDRON, QUAD
from .topology import boundary_facets


def plane_basis(normal: np.ndarray | None) -> np.ndarray:
    """Two orthonormal in-plane axes (2, 3) for viewing a planar mesh with unit ``normal``.

    A mesh in a coordinate plane keeps its two coordinates in cyclic order (x, y for z = const), so
    pictures show the coordinates the user knows; ``None`` (no single plane) views along z.
    """
    if normal is None:
        normal = np.array([0.0, 0.0, 1.0])
    axis = int(np.argmax(np.abs(normal)))
    if np.isclose(abs(normal[axis]), 1.0):
        return np.eye(3)[[(axis + 1) % 3, (axis + 2) % 3]]
    u = np.cross(normal, np.eye(3)[int(np.argmin(np.abs(normal)))])
    u /= np.linalg.norm(u)
    return np.stack([u, np.cross(normal, u)])


def plane_coordinates(points: np.ndarray, normal: np.ndarray | None) -> np.ndarray:
    """The (n, 2) in-plane coordinates of ``points`` (see ``plane_basis``)."""
    return points @ plane_basis(normal).T


def outline(elements: np.ndarray) -> np.ndarray:
    """The boundary edges of a quad mesh, (n_edges, 2) node pairs: edges of exactly one quad."""
    return boundary_facets(elements, QUAD)


def outside_nodes(xy: np.ndarray, edges: np.ndarray, candidates: np.ndarray) -> np.ndarray:
    """Boolean mask over ``xy`` of the ``candidates`` (a node mask) outside the region bounded by
    ``edges`` (closed loops of node pairs, holes included), by the even-odd crossing rule.

    Only the (edge, node) pairs where the edge spans the node's height are tested: with the nodes
    sorted by y these are one contiguous run per edge, so the work is about the number of nodes
    times the few outline edges a horizontal line meets, not nodes times edges. Nodes on the
    outline itself should not be candidates: they are neither inside nor outside.
    """
    nodes = np.flatnonzero(candidates)
    order = nodes[np.argsort(xy[nodes, 1], kind="stable")]
    ys = xy[order, 1]
    a, b = xy[edges[:, 0]], xy[edges[:, 1]]
    # a ray to +x from p crosses edge ab iff min(ay, by) <= py < max(ay, by) and p is left of ab
    start = np.searchsorted(ys, np.minimum(a[:, 1], b[:, 1]), side="left")
    stop = np.searchsorted(ys, np.maximum(a[:, 1], b[:, 1]), side="left")
    runs = stop - start
    edge = np.repeat(np.arange(len(edges)), runs)
    offset = np.arange(runs.sum()) - np.repeat(np.cumsum(runs) - runs, runs)
    node = order[np.repeat(start, runs) + offset]
    pa, pb, p = a[edge], b[edge], xy[node]
    x_cross = pa[:, 0] + (p[:, 1] - pa[:, 1]) * (pb[:, 0] - pa[:, 0]) / (pb[:, 1] - pa[:, 1])
    crossings = np.bincount(node[p[:, 0] < x_cross], minlength=len(xy))
    return candidates & (crossings % 2 == 0)


@dataclass(frozen=True)
class Cut:
    """A plane ``x[axis] = value`` through a hex mesh: the polygons where it meets the hexes."""

    axis: int
    value: float
    elements: np.ndarray  # indices of the hexes the plane crosses
    polygons: np.ndarray  # (len(elements), 12, 2) in-plane vertices, padded by repeating one


def mid_plane(points: np.ndarray, hexes: np.ndarray) -> tuple[int, float]:
    """The axis of the mesh's smallest extent (z on ties) and, along it, the hex centre nearest
    the middle of the mesh.

    Cutting across the thinnest direction shows the largest section; going through a hex centre
    puts the plane through the middle of a layer of elements rather than along a layer of nodes.
    """
    used = points[np.unique(hexes)]
    extent = np.ptp(used, axis=0)
    axis = 2 - int(np.argmin(extent[::-1]))
    centres = points[hexes, axis].mean(axis=1)
    middle = 0.5 * (used[:, axis].min() + used[:, axis].max())
    return axis, float(centres[np.argmin(np.abs(centres - middle))])


def cut_hexes(points: np.ndarray, hexes: np.ndarray, axis: int, value: float) -> Cut:
    """Intersect every hex with the plane ``x[axis] = value``: the crossing points of its edges,
    ordered by angle around their centre (exact for convex hexes; an inverted hex gives some
    polygon, drawn as a warning anyway)."""
    side = points[:, axis] - value
    edges = HEXAHEDRON.edges
    d = side[hexes]  # (n, 8)
    crossed = (d[:, edges[:, 0]] <= 0) != (d[:, edges[:, 1]] <= 0)  # (n, 12)
    chosen = np.flatnonzero(crossed.any(axis=1))
    crossed = crossed[chosen]
    da, db = d[chosen][:, edges[:, 0]], d[chosen][:, edges[:, 1]]
    t = np.where(crossed, da / np.where(crossed, da - db, 1.0), 0.0)
    pa, pb = points[hexes[chosen][:, edges[:, 0]]], points[hexes[chosen][:, edges[:, 1]]]
    hits = pa + t[..., np.newaxis] * (pb - pa)  # (m, 12, 3)
    keep = [(axis + 1) % 3, (axis + 2) % 3]
    xy = hits[..., keep]
    counts = crossed.sum(axis=1, keepdims=True)
    centre = (xy * crossed[..., np.newaxis]).sum(axis=1) / np.maximum(counts, 1)
    angle = np.arctan2(xy[..., 1] - centre[:, 1:2], xy[..., 0] - centre[:, 0:1])
    order = np.argsort(np.where(crossed, angle, np.inf), axis=1)
    xy = np.take_along_axis(xy, order[..., np.newaxis], axis=1)
    valid = np.take_along_axis(crossed, order, axis=1)
    xy = np.where(valid[..., np.newaxis], xy, xy[:, :1])  # pad with the first vertex
    return Cut(axis, value, chosen, xy)
