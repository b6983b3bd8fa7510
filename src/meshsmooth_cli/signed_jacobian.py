"""The scaled Jacobian signed against the mesh, fast: the measure of the move guard and of ``auto``.

Quads: the smallest corner cross product along the mesh's normal over the product of the corner's
two edge lengths (Verdict's per-element normal would make a flipped quad look valid). Hexes:
Verdict's ``hex_scaled_jacobian`` (signed by construction), in the file's units: the report's
(``hex_metrics.scaled_jacobian``) measures each hex in units of its box diagonal, as VTK 9.7 does,
so the two agree to rounding (1e-15 relative), not bit for bit.

Why not the Verdict functions themselves: the guard measures a few hundred to a few thousand
elements per colour-class step, thousands of times a run. Here the node coordinates are laid out
node first with the element index last, so every corner edge vector is one difference of two
contiguous rows and the arithmetic runs on long vectors, in blocks of ``CHUNK`` elements (larger
blocks were up to 10x slower per element here: their temporaries cost more in fresh memory than
in arithmetic). About 7x faster than ``hex_metrics.scaled_jacobian`` on hexes. No BLAS call:
OpenBLAS threads on small products cost seconds on a busy machine.
"""

from __future__ import annotations

import numpy as np

from . import hex_metrics, quality
from .cells import HEXAHEDRON, QUAD, ElementKind
from .quad_metrics import DBL_MIN

CHUNK = 512


def _corner_nodes(kind: ElementKind) -> tuple[np.ndarray, np.ndarray]:
    """For every corner edge, (n_corners * dim,) its end node and its corner node: entry
    ``q * dim + j`` is edge ``j`` of corner ``q`` (``kind.corners``, Verdict's order for hexes)."""
    c = kind.corners
    return c[:, 1:].ravel(), np.repeat(c[:, 0], kind.dim)


def _axis_nodes() -> list[tuple[np.ndarray, np.ndarray]]:
    """For each hex principal axis, the nodes added and the nodes subtracted, in increasing order
    (Verdict's order), read off ``hex_metrics.principal_axes`` applied to the identity."""
    weights = hex_metrics.principal_axes(np.eye(8)[None])[0]  # (3 axes, 8 nodes)
    return [(np.flatnonzero(w > 0), np.flatnonzero(w < 0)) for w in weights]


_CORNERS = {QUAD.name: _corner_nodes(QUAD), HEXAHEDRON.name: _corner_nodes(HEXAHEDRON)}
_AXIS_NODES = _axis_nodes()


def _chunked(function, xyz: np.ndarray, *args):
    """``function`` over blocks of ``CHUNK`` elements (see the module doc); tuples are joined."""
    if len(xyz) <= CHUNK:
        return function(xyz, *args)
    parts = [function(xyz[s : s + CHUNK], *args) for s in range(0, len(xyz), CHUNK)]
    if isinstance(parts[0], tuple):
        return tuple(np.concatenate(p, axis=-1) for p in zip(*parts, strict=True))
    return np.concatenate(parts)


def _nodes_first(xyz: np.ndarray) -> np.ndarray:
    """(n_nodes, d, m): node, component, element."""
    return np.ascontiguousarray(xyz.transpose(1, 2, 0))


def signed_scaled_jacobian(xyz: np.ndarray, kind: ElementKind, normal: np.ndarray | None) -> np.ndarray:
    """Per element (xyz: (m, n_nodes, 3)), the scaled Jacobian signed against the mesh (see the
    module doc); range [-1, 1], 0 for an element with a zero-length edge (or hex axis): the guard
    must not take a collapsed hex for a perfect one, as Verdict's DBL_MAX would."""
    if kind is not QUAD:
        return _chunked(hex_parts, xyz)[0]
    if normal is None:  # a curved quad surface: each element's own normal
        return _quad_own_normal(xyz)
    return _chunked(_quad_measure, xyz, normal)


def quad_plane_scaled_jacobian(xy: np.ndarray, sign: float) -> np.ndarray:
    """The same for quads given by two in-plane coordinates (m, 4, 2); ``sign`` is +1 when the mesh
    normal is the cross product of the two coordinate axes, -1 if opposite."""
    return _chunked(_quad_plane_measure, xy, sign)


def hex_parts(xyz: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Scaled Jacobian (0 where degenerate), the 8 corner determinants (8, m) and the degenerate
    flag (a squared edge or axis length <= DBL_MIN) of every hex."""
    m = len(xyz)
    nodes = _nodes_first(xyz)  # (8, 3, m)
    e = np.empty((9, 3, 3, m))  # matrix (8 corners, then the centre), edge, component, element
    ends, corners = _CORNERS[HEXAHEDRON.name]
    np.subtract(nodes[ends], nodes[corners], out=e[:8].reshape(24, 3, m))
    for j, (plus, minus) in enumerate(_AXIS_NODES):  # Verdict's summation order
        axis = e[8, j]
        axis[:] = nodes[plus[0]]
        for node in plus[1:]:
            axis += nodes[node]
        for node in minus:
            axis -= nodes[node]
    a, b, c = e[:, 0], e[:, 1], e[:, 2]  # (9, 3, m)
    det = (a[:, 0] * (b[:, 1] * c[:, 2] - b[:, 2] * c[:, 1])
           + a[:, 1] * (b[:, 2] * c[:, 0] - b[:, 0] * c[:, 2])
           + a[:, 2] * (b[:, 0] * c[:, 1] - b[:, 1] * c[:, 0]))
    squares = (e * e).sum(axis=2)  # (9, 3, m)
    degenerate = (squares <= DBL_MIN).any(axis=(0, 1))
    values = np.min(det / np.sqrt(squares[:, 0] * squares[:, 1] * squares[:, 2] + degenerate), axis=0)
    return np.where(degenerate, 0.0, values), det[:8], degenerate


def _quad_measure(xyz: np.ndarray, normal) -> np.ndarray:
    m, _, d = xyz.shape
    nodes = _nodes_first(xyz)
    ends, corners = _CORNERS[QUAD.name]
    e = (nodes[ends] - nodes[corners]).reshape(4, 2, d, m)
    a, b = e[:, 0], e[:, 1]  # (4 corners, d, m)
    area = (normal[0] * (a[:, 1] * b[:, 2] - a[:, 2] * b[:, 1])
            + normal[1] * (a[:, 2] * b[:, 0] - a[:, 0] * b[:, 2])
            + normal[2] * (a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]))
    lengths = (a * a).sum(axis=1) * (b * b).sum(axis=1)  # squared length products, (4, m)
    degenerate = (lengths < DBL_MIN ** 2).any(axis=0)
    values = np.min(area / np.sqrt(lengths + degenerate), axis=0)
    return np.where(degenerate, 0.0, values)


_NEXT, _PREVIOUS = QUAD.corners[:, 1], QUAD.corners[:, 2]  # each corner's neighbours


def _quad_plane_measure(xy: np.ndarray, sign: float) -> np.ndarray:
    """``_quad_measure`` in two coordinates from the four edges: corner q's edges are edge q and
    minus edge q-1, so every product is the same to the bit, in half the operations (the guard's
    calls are short and their overhead counts)."""
    x = _nodes_first(xy)  # (4, 2, m)
    edge = x[_NEXT] - x  # edge q: node q to q+1
    before = edge[_PREVIOUS]
    area = sign * (edge[:, 1] * before[:, 0] - edge[:, 0] * before[:, 1])
    squares = (edge * edge).sum(axis=1)
    lengths = squares * squares[_PREVIOUS]
    degenerate = (lengths < DBL_MIN ** 2).any(axis=0)
    values = np.min(area / np.sqrt(lengths + degenerate), axis=0)
    return np.where(degenerate, 0.0, values)


def _quad_own_normal(xyz: np.ndarray) -> np.ndarray:
    c = QUAD.corners
    areas = quality.quad_corner_jacobians(xyz, None)
    lengths = (np.linalg.norm(xyz[:, c[:, 1]] - xyz[:, c[:, 0]], axis=2)
               * np.linalg.norm(xyz[:, c[:, 2]] - xyz[:, c[:, 0]], axis=2))
    degenerate = (lengths < DBL_MIN).any(axis=1)
    values = np.min(areas / np.where(degenerate[:, None], 1.0, lengths), axis=1)
    return np.where(degenerate, 0.0, values)
