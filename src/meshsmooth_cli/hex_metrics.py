"""Verdict's hexahedron metrics and the parallelogram measures of a hex, each formula written once.

Definitions and guards follow Verdict (``V_HexMetric.cpp``, behind ParaView/VTK's
``vtkMeshQuality``). The corner Jacobian matrices use the edges of ``cells.HEXAHEDRON.corners``
(corner 0: edges to nodes 1, 3, 4; ...), which is Verdict's order; the centre matrix uses the three
principal axes ``xi, eta, zeta`` (sums of the four edges in each direction).

The formulas (the functions starting with ``_``) follow ``formulas.py``: they index nodes as
``p[node, axis]`` and run either with numpy over all elements or compiled per element by numba.
``all_metrics`` computes every value of the report in one pass, sharing the corner matrices
between the metrics; the public one-metric functions take ``(n, 8, 3)`` arrays and read their
value from the same formulas.
"""

from __future__ import annotations

import numpy as np

from . import hex_validity
from .cells import HEXAHEDRON
from .formulas import (
    DBL_MAX,
    DBL_MIN,
    SCALE_MIN,
    box_scale,
    clamp,
    cross,
    dot,
    edge,
    face_parallelogram,
    nodes_first,
    norm,
    select,
    sub,
    vec,
)
from .quad_metrics import NORMALIZE_MIN

_CORNERS = HEXAHEDRON.corners
# The principal axes and the three "cross" axes used by taper (Verdict's calc_hex_efg 1, 2, 3 and
# 12, 13, 23): four nodes added, then four subtracted, in Verdict's order (so that near-degenerate
# hexes round the same way).
_AXES = ((1, 2, 5, 6, 0, 3, 4, 7), (2, 3, 6, 7, 0, 1, 4, 5), (4, 5, 6, 7, 0, 1, 2, 3))
_CROSS_AXES = ((0, 2, 4, 6, 1, 3, 5, 7), (0, 3, 5, 6, 1, 2, 4, 7), (0, 1, 6, 7, 2, 3, 4, 5))
# Verdict's hex_volume faces (outward) and the faces of the parallelogram measures (cells.py)
_VOLUME_FACES = np.array([[0, 1, 5, 4], [1, 2, 6, 5], [2, 3, 7, 6], [3, 0, 4, 7],
                          [3, 2, 1, 0], [4, 5, 6, 7]])
_FACES = HEXAHEDRON.faces

# Columns of all_metrics' output, in order; "validity" is 0 valid, 1 invalid, 2 undecided.
VALUES = ("inverted", "validity", "Q", "q", "scaled_jacobian", "jacobian", "skew", "taper",
          "condition", "shape", "volume")


def _signed_sum(p, n, d):
    return p[n[0], d] + p[n[1], d] + p[n[2], d] + p[n[3], d] - p[n[4], d] - p[n[5], d] - \
        p[n[6], d] - p[n[7], d]


def _axis(p, n):
    """Four nodes minus four nodes, a 3-vector."""
    return (_signed_sum(p, n, 0), _signed_sum(p, n, 1), _signed_sum(p, n, 2))


def _matrix_terms(a, b, c):
    """What the metrics need of the matrix with rows a, b, c: (det, |a|^2, |b|^2, |c|^2,
    |A|_F^2, |adj A|_F^2)."""
    bc = cross(b, c)
    ab, ca = cross(a, b), cross(c, a)
    sa, sb, sc = dot(a, a), dot(b, b), dot(c, c)
    return (dot(a, bc), sa, sb, sc, sa + sb + sc, dot(ab, ab) + dot(bc, bc) + dot(ca, ca))


def _corner(p, i):
    v, a, b, c = _CORNERS[i, 0], _CORNERS[i, 1], _CORNERS[i, 2], _CORNERS[i, 3]
    return _matrix_terms(edge(p, v, a), edge(p, v, b), edge(p, v, c))


def _corner_det(p, i):
    """``_corner(p, i)[0]`` alone: the same arithmetic, none of the other terms."""
    v, a, b, c = _CORNERS[i, 0], _CORNERS[i, 1], _CORNERS[i, 2], _CORNERS[i, 3]
    return dot(edge(p, v, a), cross(edge(p, v, b), edge(p, v, c)))


def _corners(p):
    return (_corner(p, 0), _corner(p, 1), _corner(p, 2), _corner(p, 3), _corner(p, 4),
            _corner(p, 5), _corner(p, 6), _corner(p, 7))


def _principal_axes(p):
    return (_axis(p, _AXES[0]), _axis(p, _AXES[1]), _axis(p, _AXES[2]))


def _inverted_dets(dets):
    """A corner Jacobian <= 0 (degenerate corners count), of the 8 corner determinants."""
    bad = dets[0] <= 0
    for i in range(1, 8):
        bad = bad | (dets[i] <= 0)
    return bad


def _jacobian(centre_det, dets):
    """Smallest of the 8 corner determinants and the centre determinant / 64 (Verdict
    ``hex_jacobian``)."""
    smallest = centre_det / 64.0
    for i in range(8):
        smallest = np.minimum(smallest, dets[i])
    return clamp(smallest)


def _scaled_jacobian(centre, corners):
    """Smallest determinant over the product of its three edge lengths, over the centre axes and
    the 8 corners (of a ``_normalised`` hex); DBL_MAX when an edge or axis is about zero long
    (Verdict's guard: a squared length up to SCALE_MIN)."""
    zero = SCALE_MIN
    degenerate = (centre[1] <= zero) | (centre[2] <= zero) | (centre[3] <= zero)
    smallest = centre[0] / np.sqrt(centre[1] * centre[2] * centre[3])
    for i in range(8):
        m = corners[i]
        degenerate = degenerate | (m[1] <= zero) | (m[2] <= zero) | (m[3] <= zero)
        smallest = np.minimum(smallest, m[0] / np.sqrt(m[1] * m[2] * m[3]))
    return select(degenerate, DBL_MAX, clamp(smallest))


def _skew(axes, lengths):
    """Largest ``|cos|`` between two unit principal axes (of a ``_normalised`` hex); DBL_MAX when
    an axis is about zero long (up to NORMALIZE_MIN)."""
    zero = NORMALIZE_MIN
    degenerate = (lengths[0] <= zero) | (lengths[1] <= zero) | (lengths[2] <= zero)
    u0 = _scaled(axes[0], select(degenerate, 1.0, lengths[0]))
    u1 = _scaled(axes[1], select(degenerate, 1.0, lengths[1]))
    u2 = _scaled(axes[2], select(degenerate, 1.0, lengths[2]))
    largest = np.maximum(np.maximum(np.abs(dot(u0, u1)), np.abs(dot(u0, u2))), np.abs(dot(u1, u2)))
    return select(degenerate, DBL_MAX, clamp(largest))


def _scaled(a, length):
    return (a[0] / length, a[1] / length, a[2] / length)


def _taper(p, lengths):
    """Largest ratio of a cross axis to the shorter of its two principal axes (of a
    ``_normalised`` hex); a ratio whose denominator is below SCALE_MIN is DBL_MAX."""
    largest = -np.inf
    for k in range(3):  # cross axis 12, 13, 23: principal axes (0, 1), (0, 2), (1, 2)
        shorter = np.minimum(lengths[k // 2], lengths[(k + 3) // 2])
        small = shorter < SCALE_MIN
        ratio = select(small, DBL_MAX, norm(_axis(p, _CROSS_AXES[k])) / select(small, 1.0, shorter))
        largest = np.maximum(largest, ratio)
    return clamp(largest)


def _condition(corners):
    """Largest corner Frobenius condition number ``|A| |adj A| / (3 det A)`` (Verdict
    ``hex_condition``, of a ``_normalised`` hex); DBL_MAX when a corner determinant is up to
    SCALE_MIN (a flat corner that rounding leaves at 1e-16)."""
    worst = -np.inf
    zero = SCALE_MIN
    for i in range(8):
        det, frobenius, adjugate = corners[i][0], corners[i][4], corners[i][5]
        bad = det <= zero
        worst = np.maximum(worst, select(bad, DBL_MAX, np.sqrt(frobenius * adjugate)
                                         / select(bad, 1.0, det)))
    return select(worst >= DBL_MAX, DBL_MAX, worst / 3.0)


def _shape(corners):
    """The cube of the smallest corner ``3 det^(2/3) / |A|^2`` (Verdict ``hex_shape``, of a
    ``_normalised`` hex): the smallest ``27 det^2 / |A|^6``; 0 when a corner determinant is not
    above SCALE_MIN. ``finish`` takes the root, outside the compiled pass: numba's cube root
    (libm's) and numpy's (SIMD on AVX-512 machines) differ in the last bits, and the report must
    not depend on the route (5,823 of 5,832 hexes differed)."""
    zero = SCALE_MIN
    bad = corners[0][0] <= zero
    smallest = np.inf
    for i in range(8):
        det, frobenius = corners[i][0], corners[i][4]
        bad = bad | (det <= zero)
        smallest = np.minimum(smallest, 27.0 * (det * det) / (frobenius * frobenius * frobenius))
    return select(bad, 0.0, smallest)


def finish(values: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """``values`` of ``_all`` (either route) with the cube root ``_shape`` leaves taken, in numpy."""
    shape = np.minimum(np.cbrt(values["shape"]), 1.0)
    return values | {"shape": np.where(shape <= DBL_MIN, 0.0, shape)}


def _volume(p):
    """The sum over 24 tetrahedra, each from a face edge, the face centre and the hex centre
    (Verdict ``hex_volume``); exact for a trilinear hex with planar faces."""
    centre = (_mean8(p, 0), _mean8(p, 1), _mean8(p, 2))
    total = 0.0
    for f in range(6):
        a, b, c, d = _VOLUME_FACES[f, 0], _VOLUME_FACES[f, 1], _VOLUME_FACES[f, 2], _VOLUME_FACES[f, 3]
        to_corner = (sub(centre, vec(p, a)), sub(centre, vec(p, b)), sub(centre, vec(p, c)),
                     sub(centre, vec(p, d)))
        face_centre = (_mean4(p, a, b, c, d, 0), _mean4(p, a, b, c, d, 1), _mean4(p, a, b, c, d, 2))
        to_face = sub(centre, face_centre)
        for k in range(4):
            total = total + dot(to_face, cross(to_corner[(k + 1) % 4], to_corner[k])) / 6.0
    return clamp(total)


def _mean8(p, d):
    return (p[0, d] + p[1, d] + p[2, d] + p[3, d] + p[4, d] + p[5, d] + p[6, d] + p[7, d]) / 8.0


def _mean4(p, a, b, c, d, axis):
    return (p[a, axis] + p[b, axis] + p[c, axis] + p[d, axis]) / 4.0


def _parallelogram(p):
    """The paper's ``Q`` (half the summed face measures, a length) and ``q`` (the mean of the
    faces' ratios): ``formulas.face_parallelogram`` over the six faces."""
    total, ratios = 0.0, 0.0
    for f in range(6):
        length, ratio = face_parallelogram(p, _FACES[f, 0], _FACES[f, 1], _FACES[f, 2], _FACES[f, 3])
        total = total + length
        ratios = ratios + ratio
    return 0.5 * total, ratios / 6.0


def _normalised(p, out):
    """``p`` as VTK 9.7's Verdict measures a hex: less its centroid, in units of its bounding
    box diagonal (``box_scale``), into ``out``; returns ``out`` and that unit. The guards then
    hold at any size (plain Verdict's are absolute: a 1 x 1 x 5e-8 hex had scaled Jacobian 1
    where VTK gives 1e30), and rounding runs as VTK's (a flat hex's axis came out 1e-15, not
    zero)."""
    scale = box_scale(p, 8)
    inverse = 1.0 / scale  # one division, not 24
    for d in range(3):
        centre = (p[0, d] + p[1, d] + p[2, d] + p[3, d] + p[4, d] + p[5, d] + p[6, d] + p[7, d]) * 0.125
        for k in range(8):
            out[k, d] = (p[k, d] - centre) * inverse
    return out, scale


def _shape_terms(n):
    """What the guarded metrics need of a ``_normalised`` hex ``n``."""
    corners = _corners(n)
    axes = _principal_axes(n)
    lengths = (norm(axes[0]), norm(axes[1]), norm(axes[2]))
    return corners, axes, _matrix_terms(axes[0], axes[1], axes[2]), lengths


def _all(p, coefficients, scratch):
    """Every value of ``VALUES`` for the element(s) ``p``; ``coefficients`` is scratch space for
    the 27 Bernstein coefficients (``hex_validity``), computed only for elements not inverted,
    ``scratch`` for the ``_normalised`` nodes (of ``p``'s shape)."""
    # the signs and sizes in the file's units: the corner determinants alone
    dets = (_corner_det(p, 0), _corner_det(p, 1), _corner_det(p, 2), _corner_det(p, 3),
            _corner_det(p, 4), _corner_det(p, 5), _corner_det(p, 6), _corner_det(p, 7))
    inverted = _inverted_dets(dets)
    q_measure, q_ratio = _parallelogram(p)
    n, scale = _normalised(p, scratch)
    n_corners, n_axes, n_centre, n_lengths = _shape_terms(n)
    jacobian = _jacobian(n_centre[0] * (scale * scale * scale), dets)  # in the file's units
    return (inverted, hex_validity.validity(p, coefficients, inverted), q_measure, q_ratio,
            _scaled_jacobian(n_centre, n_corners), jacobian, _skew(n_axes, n_lengths),
            _taper(n, n_lengths), _condition(n_corners), _shape(n_corners), _volume(p))


def _score(p, scratch):
    """What ``auto`` compares: inverted and the scaled Jacobian, as ``_all`` computes them."""
    n, _ = _normalised(p, scratch)
    n_corners = _corners(n)
    axes = _principal_axes(n)
    dets = (_corner_det(p, 0), _corner_det(p, 1), _corner_det(p, 2), _corner_det(p, 3),
            _corner_det(p, 4), _corner_det(p, 5), _corner_det(p, 6), _corner_det(p, 7))
    return _inverted_dets(dets), _scaled_jacobian(_matrix_terms(axes[0], axes[1], axes[2]), n_corners)


def fill_score(points, elements, out):  # pragma: no cover - compiled by kernels.py
    """``_score`` of every hex: ``out[0, e]`` inverted (0 or 1), ``out[1, e]`` scaled Jacobian."""
    p, scratch = np.empty((8, 3)), np.empty((8, 3))
    for e in range(len(elements)):
        for k in range(8):  # relative to the first node, as ``quality.local_corners``
            for d in range(3):
                p[k, d] = points[elements[e, k], d] - points[elements[e, 0], d]
        out[0, e], out[1, e] = _score(p, scratch)


def fill(points, elements, out, p, coefficients, scratch):  # pragma: no cover - compiled by kernels.py
    """The per-element loop of the compiled path: ``out[:, e]`` gets the ``VALUES`` of element
    ``e``; ``p`` (8, 3), ``coefficients`` (27,) and ``scratch`` (8, 3) are scratch arrays."""
    for e in range(len(elements)):
        for k in range(8):  # relative to the first node, as ``quality.local_corners``
            for d in range(3):
                p[k, d] = points[elements[e, k], d] - points[elements[e, 0], d]
        (out[0, e], out[1, e], out[2, e], out[3, e], out[4, e], out[5, e], out[6, e], out[7, e],
         out[8, e], out[9, e], out[10, e]) = _all(p, coefficients, scratch)


FORMULAS = (_signed_sum, _axis, _matrix_terms, _corner, _corner_det, _corners, _principal_axes,
            _inverted_dets,
            _normalised, _shape_terms,
            _jacobian, _scaled_jacobian, _skew, _scaled, _taper, _condition, _shape, _volume,
            _mean8, _mean4, _parallelogram, _score, _all)


def all_metrics(xyz: np.ndarray) -> dict[str, np.ndarray]:
    """Every value of ``VALUES`` for ``(n, 8, 3)`` hexes with numpy (the compiled path is
    ``kernels.hex_metrics``); ``validity`` as in ``hex_validity.validity``."""
    p = nodes_first(xyz)
    coefficients = np.empty((27, len(xyz)))
    with np.errstate(all="ignore"):
        values = _all(p, coefficients, np.empty_like(p))
        return finish({name: np.broadcast_to(v, len(xyz)) for name, v in zip(VALUES, values, strict=True)})


def _one(name: str):
    def metric(xyz: np.ndarray) -> np.ndarray:
        return np.array(all_metrics(xyz)[name], dtype=np.float64)

    metric.__name__ = name
    return metric


def principal_axes(xyz: np.ndarray) -> np.ndarray:
    """The principal axes ``xi, eta, zeta`` at the centre, shape (n, 3, d) for (n, 8, d) nodes."""
    p = nodes_first(xyz)
    return np.stack([np.stack([_signed_sum(p, nodes, d) for d in range(xyz.shape[2])], axis=-1)
                     for nodes in _AXES], axis=1)


def first_corner_jacobian(xyz: np.ndarray) -> np.ndarray:
    """``corner_jacobians(...)[:, 0]`` with the same arithmetic, from the coordinates of that
    corner's four nodes ``_CORNERS[0]`` alone, (n, 4, 3): a quarter of the gather."""
    p = xyz.transpose(1, 2, 0)
    return dot(edge(p, 0, 1), cross(edge(p, 0, 2), edge(p, 0, 3)))


def corner_jacobians(xyz: np.ndarray) -> np.ndarray:
    """The 8 corner determinants, shape (n, 8)."""
    p = nodes_first(xyz)
    return np.stack([_corner_det(p, i) for i in range(8)], axis=1)


# One function per Verdict metric, (n, 8, 3) -> (n,); acceptable ranges (Verdict's): scaled
# Jacobian [0.5, 1], skew [0, 0.5], taper [0, 0.5], condition [1, 8], shape [0.3, 1].
METRICS = {name: _one(name) for name in
           ("scaled_jacobian", "jacobian", "skew", "taper", "condition", "shape", "volume")}
scaled_jacobian = METRICS["scaled_jacobian"]
