"""Verdict's quadrilateral metrics, each one vectorised function over ``(n, 4, 3)`` node arrays.

Definitions, guards and node order follow Verdict (``V_QuadMetric.cpp``, the library behind
ParaView/VTK's ``vtkMeshQuality``), so the values equal what ParaView shows. Verdict's conventions
that matter here:

- the corner areas are measured along the element's own unit centre normal (the cross product of
  its two principal axes), so a clockwise quad scores like its counter-clockwise mirror image;
- a *collapsed* quad (node 3 equal to node 2, bit for bit) is handed to the triangle metric
  (nodes 0, 1, 2) by ``jacobian``, ``scaled_jacobian``, ``condition``, ``min_angle`` and
  ``max_angle``;
- lengths up to ``LENGTH_MIN`` (2.2e-15) and areas, volumes and squared lengths up to
  ``DBL_MIN`` (1e-30) count as zero, results are clamped to +-``DBL_MAX`` (1e30), and the
  degenerate cases get Verdict's fixed values (listed in each docstring).
"""

from __future__ import annotations

import numpy as np

from . import formulas
from .formulas import (
    DBL_MAX,
    DBL_MIN,
    box_scale,
    dot,
    edge,
    face_parallelogram,
    nodes_first,
    norm,
    select,
    sub,
)
from .formulas import clamp as vclamp
from .formulas import cross as cross3

# Verdict's thresholds: what counts as zero, what stands for "infinite" (DBL_MIN, DBL_MAX are in
# formulas.py). As measured on VTK 9.7, its Verdict takes lengths up to LENGTH_MIN as zero, and
# areas, volumes and squared lengths up to DBL_MIN.
LENGTH_MIN = 10 * np.finfo(float).eps
# Measured on VTK 9.7: its Verdict normalises a vector shorter than this to zero in the quad centre
# normal (so a quad with an area below about 1e-15 gets zero corner areas) and the hex skew, and
# gives a quad with a corner of zero normal a warpage of WARPAGE_DEGENERATE.
NORMALIZE_MIN = 20 * np.finfo(float).eps
WARPAGE_DEGENERATE = 10 * np.finfo(float).eps
# Measured on VTK 9.7 (a corner closed by rounding, as a hanging node's midpoint gives): warpage
# takes a corner normal shorter than WARPAGE_NORMAL_MIN times the longest edge squared (or DBL_MIN)
# as zero, and condition a corner area below CONDITION_AREA_MIN times it (or DBL_MIN); DBL_MIN alone
# gave warpage -1 and condition 2.5e14 where VTK gives 2.2e-15 and 1e30. (VTK's own rule is not
# exactly this: on a sliver whose corner normal is 24 eps times the longest edge squared, VTK took
# it as zero; the limits here hold on the four shapes that measured them to four digits.)
WARPAGE_NORMAL_MIN = 20 * np.finfo(float).eps
CONDITION_AREA_MIN = 10 * np.finfo(float).eps
SQRT3 = np.sqrt(3.0)
_NEXT, _PREVIOUS = np.array([1, 2, 3, 0]), np.array([3, 0, 1, 2])  # node k + 1 and k - 1


def _dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    # written out: a sum over an axis of length 3 costs numpy more than the products
    return a[..., 0] * b[..., 0] + a[..., 1] * b[..., 1] + a[..., 2] * b[..., 2]


def cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a x b`` over the last axis; the same arithmetic as ``np.cross``, without its copies."""
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    return np.stack([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0], axis=-1)


def _norm(a: np.ndarray) -> np.ndarray:
    return np.sqrt(_dot(a, a))


def clamp(values: np.ndarray) -> np.ndarray:
    """Verdict's final clamp to [-DBL_MAX, DBL_MAX]; like its ``fmax`` a NaN becomes -DBL_MAX."""
    with np.errstate(invalid="ignore"):
        return formulas.clamp(values)


def normalized(vectors: np.ndarray, shortest: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Unit vectors and lengths as Verdict's ``normalize``: a vector not longer than ``shortest``
    stays as it is (zero) and reports length 0."""
    length = _norm(vectors)
    ok = length > shortest
    unit = np.where(ok[..., None], vectors / np.where(ok, length, 1.0)[..., None], 0.0)
    return unit, np.where(ok, length, 0.0)


def edges(xyz: np.ndarray) -> np.ndarray:
    """The four edge vectors ``x_{k+1} - x_k``, shape (n, 4, 3)."""
    return xyz[:, _NEXT] - xyz


def principal_axes(xyz: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The two principal axes ``x1 + x2 - x3 - x0`` and ``x2 + x3 - x0 - x1``, summed in
    Verdict's order (so near-degenerate quads round the same way)."""
    p = xyz
    return p[:, 1] + p[:, 2] - p[:, 3] - p[:, 0], p[:, 2] + p[:, 3] - p[:, 0] - p[:, 1]


def corner_normals(xyz: np.ndarray) -> np.ndarray:
    """Corner cross products ``e_{k-1} x e_k`` (the corner at node k), shape (n, 4, 3)."""
    e = edges(xyz)
    return cross(e[:, _PREVIOUS], e)


def centre_normal(xyz: np.ndarray) -> np.ndarray:
    """Verdict's unit centre normal: the normalised cross product of the principal axes, which
    Verdict forms here from the edges, ``(e0 - e2) x (e1 - e3)``."""
    e = edges(xyz)
    a0, a1 = e[:, 0] - e[:, 2], e[:, 1] - e[:, 3]
    return normalized(cross(a0, a1), NORMALIZE_MIN)[0]


def signed_corner_areas(xyz: np.ndarray) -> np.ndarray:
    """The corner cross products along the unit centre normal (twice the corner triangle areas)."""
    return _dot(corner_normals(xyz), centre_normal(xyz)[:, None, :])


def is_collapsed(xyz: np.ndarray) -> np.ndarray:
    """Verdict's collapsed quad: node 3 equals node 2 exactly."""
    return (xyz[:, 3] == xyz[:, 2]).all(axis=1)


def _with_triangle(xyz: np.ndarray, quad_values: np.ndarray, triangle_metric) -> np.ndarray:
    collapsed = is_collapsed(xyz)
    if collapsed.any():
        quad_values = quad_values.copy()
        quad_values[collapsed] = triangle_metric(xyz[collapsed, :3])
    return quad_values


def jacobian(xyz: np.ndarray) -> np.ndarray:
    """Smallest signed corner area (Verdict ``quad_jacobian``). Acceptable [0, DBL_MAX], range
    [-DBL_MAX, DBL_MAX], 1 for a unit square; a collapsed quad gets twice its triangle's area."""
    values = clamp(signed_corner_areas(xyz).min(axis=1))
    return _with_triangle(xyz, values, lambda t: clamp(_norm(cross(t[:, 1] - t[:, 0],
                                                                      t[:, 2] - t[:, 0]))))


def scaled_jacobian(xyz: np.ndarray) -> np.ndarray:
    """Smallest corner area over the product of the corner's two edge lengths (Verdict
    ``quad_scaled_jacobian``). Acceptable [0.3, 1], range [-1, 1], 1 for a rectangle; 0 if an edge
    has zero length; a collapsed quad gets the triangle scaled Jacobian."""
    lengths = _norm(edges(xyz))
    products = lengths * lengths[:, _PREVIOUS]  # corner k: edges k and k-1
    # an edge up to LENGTH_MIN in units of the quad's box diagonal is zero, as in VTK 9.7
    diagonal = np.sqrt((np.ptp(xyz, axis=1) ** 2).sum(axis=1))
    scale = np.where(diagonal >= formulas.SCALE_MIN, diagonal, 1.0)
    degenerate = (lengths < LENGTH_MIN * scale[:, None]).any(axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        ratios = signed_corner_areas(xyz) / np.where(degenerate[:, None], 1.0, products)
    values = np.where(degenerate, 0.0, clamp(np.fmin.reduce(ratios, axis=1)))
    return _with_triangle(xyz, values, triangle_scaled_jacobian)


def skew(xyz: np.ndarray) -> np.ndarray:
    """``|cos|`` of the angle between the unit principal axes (Verdict ``quad_skew``). Acceptable
    [0, 0.5], range [0, 1], 0 for a rectangle; 0 when an axis has zero length."""
    (u0, l0), (u1, l1) = (normalized(a) for a in principal_axes(xyz))
    degenerate = (l0 < LENGTH_MIN) | (l1 < LENGTH_MIN)
    return np.where(degenerate, 0.0, np.minimum(np.abs(_dot(u0, u1)), DBL_MAX))


def taper(xyz: np.ndarray) -> np.ndarray:
    """Length of the cross derivative ``x0 - x1 + x2 - x3`` over the shorter principal axis
    (Verdict ``quad_taper``). Acceptable [0, 0.7], range [0, DBL_MAX], 0 for a parallelogram;
    DBL_MAX when an axis has zero length."""
    p = xyz
    derivative = _norm(p[:, 0] + p[:, 2] - p[:, 1] - p[:, 3])
    shortest = np.minimum(*(_norm(a) for a in principal_axes(xyz)))
    degenerate = shortest < LENGTH_MIN
    with np.errstate(divide="ignore", invalid="ignore"):
        values = np.minimum(derivative / np.where(degenerate, 1.0, shortest), DBL_MAX)
    return np.where(degenerate, DBL_MAX, values)


def aspect_ratio(xyz: np.ndarray) -> np.ndarray:
    """Longest edge times the perimeter over the sum of the corner areas, i.e. over four times
    the area (Verdict ``quad_aspect_ratio``). Acceptable [1, 1.3], range [1, DBL_MAX], 1 for a
    square; Verdict has no guard: a zero area gives DBL_MAX, 0/0 gives NaN."""
    lengths = _norm(edges(xyz))
    with np.errstate(divide="ignore", invalid="ignore"):
        values = lengths.max(axis=1) * lengths.sum(axis=1) / signed_corner_areas(xyz).sum(axis=1)
    return clamp(values)


def condition(xyz: np.ndarray) -> np.ndarray:
    """Largest corner condition number ``(|a|^2 + |b|^2) / (2 area)`` of the four corners
    (Verdict ``quad_condition``). Acceptable [1, 4], range [1, DBL_MAX], 1 for a square; DBL_MAX
    when a corner area is below ``CONDITION_AREA_MIN`` times the longest edge squared; a collapsed
    quad gets the triangle condition."""
    e = edges(xyz)
    squares = _dot(e, e)
    numerators = squares + squares[:, _PREVIOUS]  # corner k: edges k and k-1
    areas = signed_corner_areas(xyz)
    tiny = areas < np.maximum(CONDITION_AREA_MIN * squares.max(axis=1, keepdims=True), DBL_MIN)
    degenerate = tiny.any(axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        worst = (numerators / np.where(tiny, 1.0, areas)).max(axis=1)
    values = np.where(degenerate | (worst >= DBL_MAX), DBL_MAX, worst / 2.0)
    return _with_triangle(xyz, values, triangle_condition)


# Verdict starts the smallest angle at 360 radians and the largest at 0, and skips a NaN angle
# (a cosine rounded past 1: collinear nodes off the z = 0 plane): with every angle NaN, VTK gives
# 360 radians in degrees and 0 (meshsmooth gave 1e30 and -1e30, outside the metrics' ranges)
NO_SMALLEST_ANGLE = float(np.degrees(360.0))


def _extreme_cosines(xyz: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The largest and smallest cosine of the four interior angles (of the smallest and largest
    angle: NaN where rounding pushes every cosine past 1) and a mask of quads with an edge of
    zero length. The extremes first, then one arccos each (``angles``): the same steps as the
    shared formulas below."""
    e = edges(xyz)
    lengths = _norm(e)
    degenerate = (lengths <= LENGTH_MIN).any(axis=1)
    nxt = e[:, _NEXT]
    with np.errstate(divide="ignore", invalid="ignore"):
        cosine = -_dot(e, nxt) / (lengths * lengths[:, _NEXT])
        cosine = np.where(np.abs(cosine) <= 1.0, cosine, np.nan)  # Verdict skips a NaN angle
    return (np.fmax.reduce(cosine, axis=1, initial=np.nan),
            np.fmin.reduce(cosine, axis=1, initial=np.nan), degenerate)


def angles(cosines: np.ndarray) -> np.ndarray:
    """Degrees of the angles of ``cosines`` (NaN stays NaN)."""
    with np.errstate(invalid="ignore"):
        return np.degrees(np.arccos(cosines))


def min_angle(xyz: np.ndarray) -> np.ndarray:
    """Smallest interior angle in degrees (Verdict ``quad_minimum_angle``). Acceptable [45, 90],
    range [0, 90] for convex quads; 360 when an edge has zero length; a collapsed quad gets the
    triangle's smallest angle."""
    largest_cosine, _, degenerate = _extreme_cosines(xyz)
    smallest = np.where(np.isnan(largest_cosine), NO_SMALLEST_ANGLE, angles(largest_cosine))
    values = np.where(degenerate, 360.0, smallest)
    return _with_triangle(xyz, clamp(values), lambda t: triangle_angle(t, smallest=True))


def max_angle(xyz: np.ndarray) -> np.ndarray:
    """Largest interior angle in degrees (Verdict ``quad_maximum_angle``); when a corner area is
    negative (a non-convex or inverted quad), ``360 - largest``. Acceptable [90, 135], range
    [90, 360]; 0 when an edge has zero length; a collapsed quad gets the triangle's largest
    angle."""
    _, smallest_cosine, degenerate = _extreme_cosines(xyz)
    largest = np.where(np.isnan(smallest_cosine), 0.0, angles(smallest_cosine))
    largest = np.where((signed_corner_areas(xyz) < 0).any(axis=1), 360.0 - largest, largest)
    values = np.where(degenerate, 0.0, largest)
    return _with_triangle(xyz, clamp(values), lambda t: triangle_angle(t, smallest=False))


def warpage(xyz: np.ndarray) -> np.ndarray:
    """Cube of the smaller cosine between the unit normals of opposite corners (Verdict
    ``quad_warpage``). Range [-1, 1], 1 for a planar convex quad (Verdict's own name for a
    measure where 1 is best); a corner without a normal (shorter than ``WARPAGE_NORMAL_MIN`` times
    the longest edge squared) gives 2.2e-15 (Verdict's guard value)."""
    units, lengths = normalized(corner_normals(xyz))
    longest = (_norm(edges(xyz)) ** 2).max(axis=1, keepdims=True)
    degenerate = (lengths < np.maximum(WARPAGE_NORMAL_MIN * longest, DBL_MIN)).any(axis=1)
    cosines = np.fmin(_dot(units[:, 0], units[:, 2]), _dot(units[:, 1], units[:, 3]))
    return np.where(degenerate, WARPAGE_DEGENERATE, clamp(cosines * cosines * cosines))


def area(xyz: np.ndarray) -> np.ndarray:
    """Area: the mean signed corner area along the centre normal (Verdict ``quad_area``), exact
    for a planar quad. Range [-DBL_MAX, DBL_MAX], a length squared."""
    return clamp(0.25 * signed_corner_areas(xyz).sum(axis=1))


def triangle_scaled_jacobian(tri: np.ndarray) -> np.ndarray:
    """Verdict ``tri_scaled_jacobian``: ``2 / sqrt(3)`` times twice the area over the largest
    product of two edge lengths, 1 for an equilateral triangle; 0 for a point."""
    a, b, c = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0], tri[:, 2] - tri[:, 1]
    la, lb, lc = _norm(a), _norm(b), _norm(c)
    largest = np.maximum(la * lb, np.maximum(lb * lc, la * lc))
    twice_area = _norm(cross(b - a, c - a))
    degenerate = largest < DBL_MIN
    values = twice_area * (2.0 / SQRT3) / np.where(degenerate, 1.0, largest)
    return np.where(degenerate, 0.0, clamp(values))


def triangle_condition(tri: np.ndarray) -> np.ndarray:
    """Verdict ``tri_condition``: ``(|a|^2 + |b|^2 - a.b) / (sqrt(3) |a x b|)``, 1 for an
    equilateral triangle; DBL_MAX for a zero area."""
    a, b = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    twice_area = _norm(cross(a, b))
    degenerate = twice_area == 0.0
    values = (_dot(a, a) + _dot(b, b) - _dot(a, b)) / (np.where(degenerate, 1.0, twice_area) * SQRT3)
    return np.where(degenerate, DBL_MAX, np.minimum(values, DBL_MAX))


def triangle_angle(tri: np.ndarray, smallest: bool) -> np.ndarray:
    """Verdict ``tri_minimum_angle`` / ``tri_maximum_angle``: the angle (degrees) opposite the
    shortest / longest side; 0 when a side has zero length."""
    s0, s1, s2 = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 1], tri[:, 2] - tri[:, 0]
    squares = np.stack([_dot(s0, s0), _dot(s1, s1), _dot(s2, s2)], axis=1)
    # Verdict scans sides 0, 1, 2 and switches only on a strict improvement
    pick = np.zeros(len(tri), dtype=int)
    better = np.less if smallest else np.greater
    for k in (1, 2):
        pick = np.where(better(squares[:, k], squares[np.arange(len(tri)), pick]), k, pick)
    # the angle opposite side 0 is between s2 and s1, opposite 1 between s0 and s2, 2: s0 and -s1
    first = np.where((pick == 0)[:, None], s2, s0)
    second = np.where((pick == 0)[:, None], s1, np.where((pick == 1)[:, None], s2, -s1))
    with np.errstate(divide="ignore", invalid="ignore"):
        cosine = np.clip(_dot(first, second) / (_norm(first) * _norm(second)), -1.0, 1.0)
    return np.where((squares == 0.0).any(axis=1), 0.0, clamp(angles(cosine)))


METRICS = {
    "scaled_jacobian": scaled_jacobian, "jacobian": jacobian, "skew": skew, "taper": taper,
    "aspect_ratio": aspect_ratio, "condition": condition, "min_angle": min_angle,
    "max_angle": max_angle, "warpage": warpage, "area": area,
}


# --- the same metrics in the shared form of formulas.py: numpy over all quads or numba per quad ---
# Columns of all_metrics' output, in order; ``_all`` gives one more (ROWS), which ``finish`` reads.
VALUES = ("Q", "q", "scaled_jacobian", "jacobian", "skew", "taper", "aspect_ratio", "condition",
          "min_angle", "max_angle", "warpage", "area")
ROWS = (*VALUES, "angle_case")
# ``angle_case`` bits: what ``finish`` makes of the two angles' cosines
COLLAPSED, SIDE_ZERO, ZERO_EDGE, NEGATIVE = 1, 2, 4, 8


def _neg(a):
    return (-a[0], -a[1], -a[2])


def _pick(condition, a, b):
    """The 3-vector ``a`` where ``condition`` holds, else ``b``."""
    return (select(condition, a[0], b[0]), select(condition, a[1], b[1]),
            select(condition, a[2], b[2]))


def _unit(a, length, ok):
    """``a / length`` where ``ok``, else the zero vector (Verdict's ``normalize``)."""
    safe = select(ok, length, 1.0)
    return _pick(ok, (a[0] / safe, a[1] / safe, a[2] / safe), (0.0 * a[0], 0.0 * a[1], 0.0 * a[2]))


def _principal(p):
    """The principal axes ``x1 + x2 - x3 - x0`` and ``x2 + x3 - x0 - x1`` in Verdict's order."""
    return ((p[1, 0] + p[2, 0] - p[3, 0] - p[0, 0], p[1, 1] + p[2, 1] - p[3, 1] - p[0, 1],
             p[1, 2] + p[2, 2] - p[3, 2] - p[0, 2]),
            (p[2, 0] + p[3, 0] - p[0, 0] - p[1, 0], p[2, 1] + p[3, 1] - p[0, 1] - p[1, 1],
             p[2, 2] + p[3, 2] - p[0, 2] - p[1, 2]))


def _triangle_scaled_jacobian(p):
    a, b, c = edge(p, 0, 1), edge(p, 0, 2), edge(p, 1, 2)
    la, lb, lc = norm(a), norm(b), norm(c)
    largest = np.maximum(la * lb, np.maximum(lb * lc, la * lc))
    twice_area = norm(cross3(sub(b, a), sub(c, a)))
    degenerate = largest < DBL_MIN
    return select(degenerate, 0.0, vclamp(twice_area * (2.0 / SQRT3) / select(degenerate, 1.0, largest)))


def _triangle_condition(p):
    a, b = edge(p, 0, 1), edge(p, 0, 2)
    twice_area = norm(cross3(a, b))
    degenerate = twice_area == 0.0
    values = (dot(a, a) + dot(b, b) - dot(a, b)) / (select(degenerate, 1.0, twice_area) * SQRT3)
    return select(degenerate, DBL_MAX, np.minimum(values, DBL_MAX))


def _triangle_cosine(p, smallest):
    """The cosine of Verdict's ``tri_minimum_angle`` / ``tri_maximum_angle`` (the angle opposite
    the shortest / longest side), and whether a side has zero length (the angle is then 0)."""
    s0, s1, s2 = edge(p, 0, 1), edge(p, 1, 2), edge(p, 0, 2)
    squares = (dot(s0, s0), dot(s1, s1), dot(s2, s2))
    # Verdict scans sides 0, 1, 2 and switches only on a strict improvement
    pick, best = 0 * squares[0], squares[0]
    for k in range(1, 3):
        better = select(smallest, squares[k] < best, squares[k] > best)
        pick, best = select(better, k + 0 * pick, pick), select(better, squares[k], best)
    # the angle opposite side 0 is between s2 and s1, opposite 1 between s0 and s2, 2: s0 and -s1
    first = _pick(pick == 0, s2, s0)
    second = _pick(pick == 0, s1, _pick(pick == 1, s2, _neg(s1)))
    cosine = np.minimum(np.maximum(dot(first, second) / (norm(first) * norm(second)), -1.0), 1.0)
    return cosine, (squares[0] == 0.0) | (squares[1] == 0.0) | (squares[2] == 0.0)


def _corner_terms(p):
    """Edges, their lengths, the corner cross products ``e_{k-1} x e_k`` and the corner areas
    along the unit centre normal, whether node 3 equals node 2 and whether an edge is short."""
    e = (edge(p, 0, 1), edge(p, 1, 2), edge(p, 2, 3), edge(p, 3, 0))
    lengths = (norm(e[0]), norm(e[1]), norm(e[2]), norm(e[3]))
    normal = cross3(sub(e[0], e[2]), sub(e[1], e[3]))
    normal_length = norm(normal)
    unit = _unit(normal, normal_length, normal_length > NORMALIZE_MIN)
    corner = (cross3(e[3], e[0]), cross3(e[0], e[1]), cross3(e[1], e[2]), cross3(e[2], e[3]))
    areas = (dot(corner[0], unit), dot(corner[1], unit), dot(corner[2], unit), dot(corner[3], unit))
    collapsed = (p[3, 0] == p[2, 0]) & (p[3, 1] == p[2, 1]) & (p[3, 2] == p[2, 2])
    zero = LENGTH_MIN * box_scale(p, 4)  # VTK 9.7 measures the scaled Jacobian's edges so
    short = (lengths[0] < zero) | (lengths[1] < zero) | (lengths[2] < zero) | (lengths[3] < zero)
    return e, lengths, corner, areas, collapsed, short


def _scaled(p, lengths, areas, collapsed, short):
    """Verdict's quad scaled Jacobian from ``_corner_terms``."""
    ratio = np.inf
    for k in range(4):  # corner k: edges k - 1 and k
        ratio = np.fmin(ratio, areas[k] / select(short, 1.0, lengths[k] * lengths[(k + 3) % 4]))
    return select(collapsed, _triangle_scaled_jacobian(p), select(short, 0.0, vclamp(ratio)))


def _score(p, n0, n1, n2):
    """What ``auto`` compares: inverted against the mesh normal ``(n0, n1, n2)`` (a corner cross
    product along it <= 0, as ``quality.quad_corner_jacobians``) and the scaled Jacobian."""
    e, lengths, corner, areas, collapsed, short = _corner_terms(p)
    inverted = False
    for k in range(4):
        inverted = inverted | (dot(corner[k], (n0, n1, n2)) <= 0)
    return inverted, _scaled(p, lengths, areas, collapsed, short)


def _all(p):
    """Every value of ``VALUES`` for the quad(s) ``p``."""
    e, lengths, corner, areas, collapsed, short = _corner_terms(p)
    zero_edge = (lengths[0] <= LENGTH_MIN) | (lengths[1] <= LENGTH_MIN) | \
        (lengths[2] <= LENGTH_MIN) | (lengths[3] <= LENGTH_MIN)
    longest = np.maximum(np.maximum(lengths[0], lengths[1]), np.maximum(lengths[2], lengths[3]))
    zero_area = np.maximum(CONDITION_AREA_MIN * longest * longest, DBL_MIN)  # as VTK's
    small_area = (areas[0] < zero_area) | (areas[1] < zero_area) | (areas[2] < zero_area) | \
        (areas[3] < zero_area)
    negative = (areas[0] < 0) | (areas[1] < 0) | (areas[2] < 0) | (areas[3] < 0)

    smallest_area, worst = areas[0], -np.inf
    largest_cosine, smallest_cosine = np.nan, np.nan  # of the smallest and the largest angle
    area_sum, length_sum = 0.0, 0.0
    for k in range(4):  # corner k: edges k - 1 and k; angle k: edges k and k + 1
        before, after = (k + 3) % 4, (k + 1) % 4
        smallest_area = np.minimum(smallest_area, areas[k])
        tiny = areas[k] < zero_area
        worst = np.maximum(worst, (dot(e[k], e[k]) + dot(e[before], e[before]))
                           / select(tiny, 1.0, areas[k]))
        cosine = -dot(e[k], e[after]) / (lengths[k] * lengths[after])
        cosine = select(np.abs(cosine) <= 1.0, cosine, np.nan)  # Verdict skips a NaN angle
        largest_cosine, smallest_cosine = np.fmax(largest_cosine, cosine), np.fmin(smallest_cosine, cosine)
        area_sum, length_sum = area_sum + areas[k], length_sum + lengths[k]

    jacobian_value = select(collapsed, vclamp(norm(cross3(edge(p, 0, 1), edge(p, 0, 2)))),
                            vclamp(smallest_area))
    scaled = _scaled(p, lengths, areas, collapsed, short)
    condition_value = select(collapsed, _triangle_condition(p),
                             select(small_area | (worst >= DBL_MAX), DBL_MAX, worst / 2.0))
    # the angles as the cosines ``finish`` takes the arccos of, and what else it needs to know
    smallest_cosine_of_triangle, side_zero = _triangle_cosine(p, True)
    largest_cosine_of_triangle, _ = _triangle_cosine(p, False)
    min_angle_cosine = select(collapsed, smallest_cosine_of_triangle, largest_cosine)
    max_angle_cosine = select(collapsed, largest_cosine_of_triangle, smallest_cosine)
    angle_case = (select(collapsed, COLLAPSED, 0) + select(collapsed & side_zero, SIDE_ZERO, 0)
                  + select(zero_edge, ZERO_EDGE, 0) + select(negative, NEGATIVE, 0))

    axes = _principal(p)
    axis_lengths = (norm(axes[0]), norm(axes[1]))
    no_axis = (axis_lengths[0] < LENGTH_MIN) | (axis_lengths[1] < LENGTH_MIN)
    u0 = _unit(axes[0], axis_lengths[0], axis_lengths[0] > 0)
    u1 = _unit(axes[1], axis_lengths[1], axis_lengths[1] > 0)
    skew_value = select(no_axis, 0.0, np.minimum(np.abs(dot(u0, u1)), DBL_MAX))
    derivative = norm((p[0, 0] + p[2, 0] - p[1, 0] - p[3, 0], p[0, 1] + p[2, 1] - p[1, 1] - p[3, 1],
                       p[0, 2] + p[2, 2] - p[1, 2] - p[3, 2]))
    shortest = np.minimum(axis_lengths[0], axis_lengths[1])
    thin = shortest < LENGTH_MIN
    taper_value = select(thin, DBL_MAX, np.minimum(derivative / select(thin, 1.0, shortest), DBL_MAX))

    corner_lengths = (norm(corner[0]), norm(corner[1]), norm(corner[2]), norm(corner[3]))
    no_normal = np.maximum(WARPAGE_NORMAL_MIN * longest * longest, DBL_MIN)
    flat = (corner_lengths[0] < no_normal) | (corner_lengths[1] < no_normal) | \
        (corner_lengths[2] < no_normal) | (corner_lengths[3] < no_normal)
    n0 = _unit(corner[0], corner_lengths[0], corner_lengths[0] > 0)
    n1 = _unit(corner[1], corner_lengths[1], corner_lengths[1] > 0)
    n2 = _unit(corner[2], corner_lengths[2], corner_lengths[2] > 0)
    n3 = _unit(corner[3], corner_lengths[3], corner_lengths[3] > 0)
    cosine = np.fmin(dot(n0, n2), dot(n1, n3))
    # a product, not a power: numpy's pow(c, 3) and numba's c * c * c round apart
    warpage_value = select(flat, WARPAGE_DEGENERATE, vclamp(cosine * cosine * cosine))

    q_measure, q_ratio = face_parallelogram(p, 0, 1, 2, 3)
    return (0.5 * q_measure, q_ratio, scaled, jacobian_value, skew_value, taper_value,
            vclamp(longest * length_sum / area_sum), condition_value, min_angle_cosine,
            max_angle_cosine, warpage_value, vclamp(0.25 * area_sum), 1.0 * angle_case)


def fill(points, elements, out, p):  # pragma: no cover - compiled by kernels.py
    """The per-element loop of the compiled path: ``out[:, e]`` gets the ``ROWS`` of quad ``e``;
    ``p`` (4, 3) is a scratch array."""
    for e in range(len(elements)):
        for k in range(4):  # relative to the first node, as ``quality.local_corners``
            for d in range(3):
                p[k, d] = points[elements[e, k], d] - points[elements[e, 0], d]
        (out[0, e], out[1, e], out[2, e], out[3, e], out[4, e], out[5, e], out[6, e], out[7, e],
         out[8, e], out[9, e], out[10, e], out[11, e], out[12, e]) = _all(p)


def fill_score(points, elements, normal, out):  # pragma: no cover - compiled by kernels.py
    """``_score`` of every quad: ``out[0, e]`` inverted (0 or 1), ``out[1, e]`` scaled Jacobian."""
    p = np.empty((4, 3))
    for e in range(len(elements)):
        for k in range(4):  # relative to the first node, as ``quality.local_corners``
            for d in range(3):
                p[k, d] = points[elements[e, k], d] - points[elements[e, 0], d]
        out[0, e], out[1, e] = _score(p, normal[0], normal[1], normal[2])


FORMULAS = (_neg, _pick, _unit, _principal, _triangle_scaled_jacobian, _triangle_condition,
            _triangle_cosine, _corner_terms, _scaled, _score, _all)


def all_metrics(xyz: np.ndarray) -> dict[str, np.ndarray]:
    """Every value of ``VALUES`` for ``(n, 4, 3)`` quads with numpy (the compiled path is
    ``kernels.quad_metrics_compiled``)."""
    with np.errstate(all="ignore"):
        values = _all(nodes_first(xyz))
    return finish({name: np.array(np.broadcast_to(v, len(xyz)), dtype=np.float64)
                   for name, v in zip(ROWS, values, strict=True)})


def finish(rows: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """The ``VALUES`` from ``_all``'s ``ROWS`` (either route): the two angles from their cosines,
    in numpy. The arccos runs here, not in the compiled pass: numba's (libm's) and numpy's (SIMD
    on AVX-512 machines) differ in the last bits (2,560 of 203k quads), and the report must not
    depend on the route."""
    case = rows.pop("angle_case").astype(np.int64)
    collapsed, side_zero, zero_edge, negative = ((case & bit) != 0 for bit in
                                                 (COLLAPSED, SIDE_ZERO, ZERO_EDGE, NEGATIVE))
    smallest, largest = angles(rows["min_angle"]), angles(rows["max_angle"])
    # a collapsed quad has its triangle's angles (0 with a side of zero length)
    triangle_min = np.where(side_zero, 0.0, clamp(smallest))
    triangle_max = np.where(side_zero, 0.0, clamp(largest))
    smallest = np.where(zero_edge, 360.0, np.where(np.isnan(smallest), NO_SMALLEST_ANGLE, smallest))
    largest = np.where(np.isnan(largest), 0.0, largest)
    largest = np.where(zero_edge, 0.0, np.where(negative, 360.0 - largest, largest))
    return rows | {"min_angle": np.where(collapsed, triangle_min, clamp(smallest)),
                   "max_angle": np.where(collapsed, triangle_max, clamp(largest))}
