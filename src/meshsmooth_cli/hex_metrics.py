"""Verdict's hexahedron metrics, each one vectorised function over ``(n, 8, 3)`` node arrays.

Definitions and guards follow Verdict (``V_HexMetric.cpp``, behind ParaView/VTK's
``vtkMeshQuality``). The corner Jacobian matrices use the edges of ``cells.HEXAHEDRON.corners``
(corner 0: edges to nodes 1, 3, 4; ...), which is Verdict's order; the centre matrix uses the three
principal axes ``xi, eta, zeta`` (sums of the four edges in each direction).
"""

from __future__ import annotations

import numpy as np

from .cells import HEXAHEDRON
from .quad_metrics import DBL_MAX, DBL_MIN, LENGTH_MIN, NORMALIZE_MIN, clamp, cross

# The principal axes and the three "cross" axes used by taper (Verdict's calc_hex_efg 1, 2, 3 and
# 12, 13, 23): the nodes added, then the nodes subtracted, in Verdict's order (so that
# near-degenerate hexes round the same way).
_AXES = (((1, 2, 5, 6), (0, 3, 4, 7)), ((2, 3, 6, 7), (0, 1, 4, 5)), ((4, 5, 6, 7), (0, 1, 2, 3)))
_CROSS_AXES = (((0, 2, 4, 6), (1, 3, 5, 7)), ((0, 3, 5, 6), (1, 2, 4, 7)),
               ((0, 1, 6, 7), (2, 3, 4, 5)))


def _dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return (a * b).sum(axis=-1)


def _det(m: np.ndarray) -> np.ndarray:
    """``a . (b x c)`` of the rows (a, b, c) of each 3x3 matrix."""
    return _dot(m[..., 0, :], cross(m[..., 1, :], m[..., 2, :]))


def _signed_sums(xyz: np.ndarray, axes) -> np.ndarray:
    """For each (plus, minus) node list, the sum of the plus nodes minus the minus nodes, (n, k, 3)."""
    result = []
    for plus, minus in axes:
        total = xyz[:, plus[0]].copy()
        for node in plus[1:]:
            total += xyz[:, node]
        for node in minus:
            total -= xyz[:, node]
        result.append(total)
    return np.stack(result, axis=1)


def principal_axes(xyz: np.ndarray) -> np.ndarray:
    """The principal axes ``xi, eta, zeta`` at the centre, shape (n, 3, 3)."""
    return _signed_sums(xyz, _AXES)


def corner_matrices(xyz: np.ndarray) -> np.ndarray:
    """The three edge vectors at each of the 8 corners, shape (n, 8, 3, 3)."""
    c = HEXAHEDRON.corners
    base = xyz[:, c[:, 0]]
    return np.stack([xyz[:, c[:, k]] - base for k in (1, 2, 3)], axis=2)


def corner_jacobians(xyz: np.ndarray) -> np.ndarray:
    """The 8 corner determinants, shape (n, 8)."""
    return _det(corner_matrices(xyz))


def jacobian(xyz: np.ndarray) -> np.ndarray:
    """Smallest of the 8 corner determinants and the centre determinant / 64 (Verdict
    ``hex_jacobian``). Acceptable [0, DBL_MAX], a volume; 1 for a unit cube."""
    centre = _det(principal_axes(xyz)) / 64.0
    return clamp(np.minimum(corner_jacobians(xyz).min(axis=1), centre))


def scaled_jacobian(xyz: np.ndarray) -> np.ndarray:
    """Smallest determinant over the product of its three edge lengths, over the 8 corners and
    the centre axes (Verdict ``hex_scaled_jacobian``). Acceptable [0.5, 1], range [-1, 1], 1 for a
    box; DBL_MAX when an edge or axis has zero length (Verdict's guard)."""
    matrices = np.concatenate([principal_axes(xyz)[:, None], corner_matrices(xyz)], axis=1)
    squares = _dot(matrices, matrices)  # (n, 9, 3)
    degenerate = (squares <= DBL_MIN).any(axis=(1, 2))
    scale = np.sqrt(np.where(degenerate[:, None], 1.0, squares.prod(axis=2)))
    values = clamp((_det(matrices) / scale).min(axis=1))
    return np.where(degenerate, DBL_MAX, values)


def skew(xyz: np.ndarray) -> np.ndarray:
    """Largest ``|cos|`` between two unit principal axes (Verdict ``hex_skew``). Acceptable
    [0, 0.5], range [0, 1], 0 for a box; DBL_MAX when an axis has zero length."""
    axes = principal_axes(xyz)
    lengths = np.sqrt(_dot(axes, axes))
    degenerate = (lengths <= NORMALIZE_MIN).any(axis=1)
    unit = axes / np.where(degenerate[:, None], 1.0, lengths)[..., None]
    cosines = np.abs(np.stack([_dot(unit[:, 0], unit[:, 1]), _dot(unit[:, 0], unit[:, 2]),
                               _dot(unit[:, 1], unit[:, 2])], axis=1))
    return np.where(degenerate, DBL_MAX, clamp(cosines.max(axis=1)))


def taper(xyz: np.ndarray) -> np.ndarray:
    """Largest ratio of a cross axis to the shorter of its two principal axes (Verdict
    ``hex_taper``). Acceptable [0, 0.5], range [0, DBL_MAX], 0 for a parallelepiped; a ratio
    whose denominator is below DBL_MIN is DBL_MAX."""
    lengths = np.linalg.norm(principal_axes(xyz), axis=2)
    cross_lengths = np.linalg.norm(_signed_sums(xyz, _CROSS_AXES), axis=2)
    pairs = ((0, 1), (0, 2), (1, 2))  # cross axis 12, 13, 23
    shorter = np.stack([np.minimum(lengths[:, i], lengths[:, j]) for i, j in pairs], axis=1)
    small = shorter < LENGTH_MIN
    ratios = np.where(small, DBL_MAX, cross_lengths / np.where(small, 1.0, shorter))
    return clamp(ratios.max(axis=1))


def condition(xyz: np.ndarray) -> np.ndarray:
    """Largest corner Frobenius condition number ``|A| |adj A| / (3 det A)`` (Verdict
    ``hex_condition`` = ``hex_max_aspect_frobenius``). Acceptable [1, 8], range [1, DBL_MAX], 1
    for a cube; DBL_MAX when a corner determinant is below DBL_MIN."""
    m = corner_matrices(xyz)
    a, b, c = m[..., 0, :], m[..., 1, :], m[..., 2, :]
    det = _det(m)
    frobenius = _dot(a, a) + _dot(b, b) + _dot(c, c)
    ab, bc, ca = cross(a, b), cross(b, c), cross(c, a)
    adjugate = _dot(ab, ab) + _dot(bc, bc) + _dot(ca, ca)
    bad = det <= DBL_MIN
    with np.errstate(invalid="ignore"):
        corner = np.where(bad, DBL_MAX, np.sqrt(frobenius * adjugate) / np.where(bad, 1.0, det))
    worst = corner.max(axis=1)
    return np.where(worst >= DBL_MAX, DBL_MAX, worst / 3.0)


def shape(xyz: np.ndarray) -> np.ndarray:
    """Smallest corner ``3 det^(2/3) / |A|^2`` (Verdict ``hex_shape``). Acceptable [0.3, 1], range
    [0, 1], 1 for a cube; 0 when a corner determinant is not above DBL_MIN."""
    m = corner_matrices(xyz)
    det = _det(m)
    bad = (det <= DBL_MIN).any(axis=1)
    frobenius = _dot(m, m).sum(axis=2)
    with np.errstate(divide="ignore", invalid="ignore"):
        corner = 3.0 * np.cbrt(np.where(det > 0, det, 0.0)) ** 2 / frobenius
    smallest = np.minimum(corner.min(axis=1), 1.0)
    return np.where(bad | (smallest <= DBL_MIN), 0.0, smallest)


def volume(xyz: np.ndarray) -> np.ndarray:
    """Volume: the sum over 24 tetrahedra, each from a face edge, the face centre and the hex
    centre (Verdict ``hex_volume``); exact for a trilinear hex with planar faces. Range
    [-DBL_MAX, DBL_MAX], a length cubed."""
    faces = np.array([[0, 1, 5, 4], [1, 2, 6, 5], [2, 3, 7, 6], [3, 0, 4, 7],
                      [3, 2, 1, 0], [4, 5, 6, 7]])
    centre = xyz.mean(axis=1)[:, None, None, :]
    corners = xyz[:, faces]  # (n, 6, 4, 3)
    to_corner = centre - corners
    to_face = centre - corners.mean(axis=2, keepdims=True)
    normals = cross(np.roll(to_corner, -1, axis=2), to_corner)
    return clamp((_dot(to_face, normals) / 6.0).sum(axis=(1, 2)))


METRICS = {
    "scaled_jacobian": scaled_jacobian, "jacobian": jacobian, "skew": skew, "taper": taper,
    "condition": condition, "shape": shape, "volume": volume,
}
