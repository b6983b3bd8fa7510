"""Per-element quality metrics, each one vectorised function over ``(n_elements, n_nodes, 3)``.

This module holds the mesh-level pieces (orientation, corner Jacobians, ``inverted``, the paper's
``Q`` and our ``q``) and ``element_metrics``, which computes every metric of a mesh. Verdict's
metrics live in ``quad_metrics.py`` and ``hex_metrics.py``, exact hex validity in
``hex_validity.py``. Node order and corner tables are in ``cells.py``. Every function returns one
value per element.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass
from functools import partial

import numpy as np

from . import hex_metrics, hex_validity, quad_metrics
from .cells import HEXAHEDRON, QUAD, ElementKind
from .formulas import DBL_MAX, face_parallelogram, nodes_first
from .preload import compiled_available
from .quad_metrics import DBL_MIN
from .topology import against_neighbours, orientation_groups

# the summed vector area below this share of the areas' sum: the senses cancel (the largest
# quad's is taken)
MIXED_SHARE = 1e-12

CHUNK = 8192  # quads per chunk of element_metrics: the temporaries stay in cache (1.4x faster than 65536)
HEX_CHUNK = 8192  # hexes per numpy chunk: the formulas' rows of one chunk stay in the L2 cache
# Elements (hexes or quads) from which the compiled pass pays for numba's start-up (about 0.5 s:
# its import and first call), and from which it runs once numba is loaded anyway (by the sweep).
COMPILED_MIN_ELEMENTS = 300_000
COMPILED_MIN_LOADED = 2_000


@dataclass(frozen=True)
class Metric:
    """What a report needs to know about one metric."""

    name: str
    histogram: tuple[float, float] | None  # fixed histogram range; None: the data's range
    bad_end: str  # "low" or "high": which end of the range is bad (for --worst and check)


# Every metric of the report, in report order; the README's metric table lists the same.
METRICS: dict[str, Metric] = {m.name: m for m in (
    Metric("Q", None, "high"),
    Metric("q", (0.0, 1.0), "high"),
    Metric("scaled_jacobian", (-1.0, 1.0), "low"),
    Metric("jacobian", None, "low"),
    Metric("skew", (0.0, 1.0), "high"),
    Metric("taper", (0.0, 1.0), "high"),
    Metric("aspect_ratio", (1.0, 4.0), "high"),
    Metric("condition", (1.0, 8.0), "high"),
    Metric("shape", (0.0, 1.0), "low"),
    Metric("min_angle", (0.0, 90.0), "low"),
    Metric("max_angle", (90.0, 180.0), "high"),
    Metric("warpage", (0.0, 1.0), "low"),
    Metric("area", None, "low"),
    Metric("volume", None, "low"),
)}
VERDICT_METRICS = {QUAD.name: quad_metrics.METRICS, HEXAHEDRON.name: hex_metrics.METRICS}
FLAGS = ("inverted", "invalid")  # per-element booleans; the report counts them


def metric_names(kind: ElementKind) -> list[str]:
    """The value metrics of ``kind``, in report order."""
    return [name for name in METRICS if name in ("Q", "q") or name in VERDICT_METRICS[kind.name]]


@dataclass(frozen=True)
class Orientation:
    """How a quad mesh sits in space: its unit normal (None for a curved surface) and its sense."""

    normal: np.ndarray | None
    sense: str  # "counter-clockwise", "clockwise", "mixed" (planar quads) or "3d"


def quad_orientation(points: np.ndarray, elements: np.ndarray | None = None) -> Orientation:
    """The normal of a planar quad mesh, pointing to the side most of its area faces.

    For a mesh in a plane z = const the normal is +z or -z and the sense is counter-clockwise or
    clockwise seen from +z; a curved quad surface has no single normal. The quads are
    ``points[elements]``, gathered ``CHUNK`` at a time (no (n, 4, 3) copy), or without ``elements``
    ``points`` itself is the (n, 4, 3) array of their corners.
    """
    if elements is None:
        if points.shape[1:] != (4, 3):
            raise ValueError(f"quad corners must be an (n, 4, 3) array, not {points.shape}")
        points, elements = points.reshape(-1, 3), np.arange(points.shape[0] * 4).reshape(-1, 4)
    areas = np.concatenate(_chunks(_vector_areas, points, elements), axis=1)  # (3, n)
    total = areas.sum(axis=1)
    sizes = np.sqrt((areas * areas).sum(axis=0))
    # relative to the areas, not 1e-30: at 1e-16 across a valid grid came out "mixed" and a folded
    # quad was no longer counted as inverted
    if np.linalg.norm(total) <= MIXED_SHARE * sizes.sum():
        if not sizes.any():
            return Orientation(None, "mixed")
        # the senses cancel (a part and its mirror image merged): the largest quad's decides,
        # else each quad was judged by its own normal and none counted inverted
        total = areas[:, int(np.argmax(sizes))]
    normal = total / np.linalg.norm(total)
    corner = np.zeros(len(points), dtype=bool)
    corner[elements.ravel()] = True
    used = points[corner]
    extent = np.linalg.norm([np.ptp(column) for column in used.T])
    height = used @ normal
    if np.abs(height - height[0]).max() > _plane_tolerance(used, extent):
        return Orientation(None, "3d")
    # the axis closest to the normal decides the sense: +z for a mesh in the xy plane
    axis = int(np.argmax(np.abs(normal)))
    reference = np.zeros(3)
    reference[axis] = np.sign(normal[axis])
    signed = normal @ areas
    signed = signed[signed != 0]  # a quad of no area has no sense (one made a valid mesh "mixed")
    if (signed > 0).all() or (signed < 0).all():
        sense = "counter-clockwise" if reference[axis] > 0 else "clockwise"
    else:
        sense = "mixed"
    return Orientation(reference if np.allclose(normal, reference) else normal, sense)


def _plane_tolerance(used: np.ndarray, extent: float) -> float:
    """How far from one plane the nodes ``used`` may lie and count as planar: 1e-9 of the
    mesh's extent, or, when every coordinate is a float32 value (a VTK file of Float32 points),
    what rounding to float32 explains (the heights sum three coordinates, each within half an
    ulp: 2^-24 of the largest magnitude; 4x that). A tilted plane stored in float32 lies about
    1e-7 of its coordinates off its plane, and was refused as curved."""
    tolerance = 1e-9 * max(extent, DBL_MIN)
    if np.array_equal(used.astype(np.float32), used):
        tolerance = max(tolerance, 4 * 3 * 2.0**-24 * float(np.abs(used).max()))
    return tolerance


def _vector_areas(xyz: np.ndarray) -> np.ndarray:
    """Each quad's vector area, component first (3, n): half the cross product of its diagonals
    (by components: ``np.cross`` on short rows costs several times more)."""
    a, b = (xyz[:, 2] - xyz[:, 0]).T, (xyz[:, 3] - xyz[:, 1]).T
    return 0.5 * np.stack([a[(k + 1) % 3] * b[(k + 2) % 3] - a[(k + 2) % 3] * b[(k + 1) % 3]
                           for k in range(3)])


def quad_corner_jacobians(xyz: np.ndarray, normal: np.ndarray | None) -> np.ndarray:
    """Corner cross products ``(v_{i+1} - v_i) x (v_{i-1} - v_i)`` along ``normal`` (n, 4).

    Without a mesh normal (a curved surface) each element's own centre normal is used.
    """
    c = QUAD.corners
    cross = np.cross(xyz[:, c[:, 1]] - xyz[:, c[:, 0]], xyz[:, c[:, 2]] - xyz[:, c[:, 0]])
    if normal is None:
        normal_per = quad_metrics.centre_normal(xyz)[:, np.newaxis, :]
        return (cross * normal_per).sum(axis=2)
    return cross @ normal


def inside_out(points: np.ndarray, elements: np.ndarray, kind: ElementKind,
               orientation: Orientation | None) -> np.ndarray:
    """Per element, whether every corner is negative (quads: along the mesh's normal; none on a
    curved surface): the element's mirror image is valid. In chunks; a hex whose first corner is
    not negative (most of a mesh) is not measured further (512k hexes: 114 -> 25 ms)."""
    if kind is QUAD and (orientation is None or orientation.normal is None):
        return np.zeros(len(elements), dtype=bool)
    corners = _corner_function(kind, orientation)
    if kind is QUAD:
        return np.concatenate(_chunks(lambda xyz: (corners(xyz) < 0).all(axis=1), points, elements))
    first = np.concatenate(_chunks(hex_metrics.first_corner_jacobian, points,
                                   elements[:, HEXAHEDRON.corners[0]]))
    out = first < 0
    maybe = np.flatnonzero(out)
    if len(maybe):
        out[maybe] = np.concatenate(_chunks(lambda xyz: (corners(xyz) < 0).all(axis=1), points,
                                            elements[maybe]))
    return out


def mirrored(points: np.ndarray, elements: np.ndarray, kind: ElementKind,
             orientation: Orientation | None) -> tuple[np.ndarray | None, int]:
    """The elements to smooth as their mirror images (None if none), and how many of them are
    inside-out as a whole.

    An element with every corner negative has a mirrored node order (a mirrored part merged into
    a mesh) or is folded over by its neighbours. Node order tells the two apart: a mirrored part
    runs its shared facets the same way as the elements around it do, a fold does not
    (``topology.orientation_groups``). Every element of a group most of whose elements are
    inside-out is taken as mirrored, its tangled ones too; an element without a group, if it is
    inside-out itself. Before, every inside-out element was: the folds of a perturbed star mesh
    (14 of 644 quads) were kept folded as "mirrored" by ``auto``."""
    inside = inside_out(points, elements, kind, orientation)
    if not inside.any():
        return None, 0
    groups, none = orientation_groups(elements, kind, len(points))
    # a degenerate element (a zero corner: a collapsed one) has no sense, so no vote: a mirrored
    # part holding collapsed quads was outvoted by them
    votes = ~_zero_corner(points, elements, kind, orientation)
    mostly = 2 * np.bincount(groups, weights=inside) > np.bincount(groups, weights=votes)
    mask = mostly[groups]
    mask[none] = inside[none]
    return (mask if mask.any() else None), int(np.count_nonzero(mask & inside))


def _zero_corner(points: np.ndarray, elements: np.ndarray, kind: ElementKind,
                 orientation: Orientation | None) -> np.ndarray:
    """Per element, whether a corner is exactly zero (quads: along the mesh's normal)."""
    corners = _corner_function(kind, orientation)
    return np.concatenate(_chunks(lambda xyz: (corners(xyz) == 0).any(axis=1), points, elements))


def _corner_function(kind: ElementKind, orientation: Orientation | None):
    """The corner Jacobians (n, corners) of element coordinates (n, nodes, 3): quads' along the
    mesh's normal, hexes' right-handed."""
    if kind is QUAD:
        return partial(quad_corner_jacobians, normal=orientation.normal)
    return hex_corner_jacobians


def hex_corner_jacobians(xyz: np.ndarray) -> np.ndarray:
    """The 8 corner determinants ``det[e1, e2, e3]``, right-handed edges at each corner (n, 8)."""
    return hex_metrics.corner_jacobians(xyz)


def unmeasured(values: np.ndarray) -> np.ndarray:
    """Where a metric holds Verdict's +-1e30 for an element it cannot measure: the worst at either
    end (``check`` fails it on every bound, the worst-element lists put it first)."""
    return np.abs(values) >= DBL_MAX


def inverted(corner_jacobians: np.ndarray) -> np.ndarray:
    """An element is inverted if any corner Jacobian is <= 0 (degenerate corners count)."""
    return (corner_jacobians <= 0).any(axis=1)


def _face_measures(xyz: np.ndarray, kind: ElementKind) -> tuple[np.ndarray, np.ndarray]:
    """``formulas.face_parallelogram`` of every quad face: (lengths, ratios), each (n_faces, n)."""
    p = nodes_first(xyz)
    with np.errstate(all="ignore"):
        measures = [face_parallelogram(p, *face) for face in kind.faces]
    return np.array([m[0] for m in measures]), np.array([m[1] for m in measures])


def parallelogram_measure(xyz: np.ndarray, kind: ElementKind) -> np.ndarray:
    """The paper's ``Q``: distance between the diagonal midpoints, ``||v1 - v2 + v3 - v4|| / 2``,
    summed over the six faces for a hex (paper eq. 1 and 2). A length; 0 for a parallelogram or a
    parallelepiped. Range [0, inf)."""
    lengths = _face_measures(xyz, kind)[0]
    total = lengths[0]
    for face in lengths[1:]:
        total = total + face
    return 0.5 * total


def parallelogram_ratio(xyz: np.ndarray, kind: ElementKind) -> np.ndarray:
    """The dimensionless ``q = ||v1 - v2 + v3 - v4|| / (perimeter / 2)`` of the math note, in [0, 1];
    for a hex the mean over its six faces. A face of zero perimeter gets 1 (worst)."""
    ratios = _face_measures(xyz, kind)[1]
    total = ratios[0]
    for face in ratios[1:]:
        total = total + face
    return total / len(ratios)


# Verdict's scaled Jacobians under the names the foundation exported.
quad_scaled_jacobian = quad_metrics.scaled_jacobian
hex_scaled_jacobian = hex_metrics.scaled_jacobian


# Verdict's thresholds (``quad_metrics.LENGTH_MIN``, ``formulas.DBL_MIN``) are absolute: a quad of
# 3e-8 edges (a nanometre mesh in metres) got scaled Jacobian 0. A mesh whose edges are far from 1
# is measured in units of a power of two near its edge length, which is exact (every value the
# same bit for bit, the sizes scaled back exactly), so the thresholds judge shapes, not the unit.
UNIT_RANGE = 2.0**20
SIZE_POWERS = {"Q": 1, "area": 2, "volume": 3}  # lengths, areas, volumes; "jacobian": the dimension


def measuring_unit(points: np.ndarray, elements: np.ndarray, kind: ElementKind) -> float:
    """1, or a power of two near the median length of the edges of about 1,000 elements when
    that is outside [1 / ``UNIT_RANGE``, ``UNIT_RANGE``]. Every edge: with edge 0-1 alone, a
    mesh of mostly near-collapsed elements (a triangle stored as a quad, its edge 0-1 1e-16 long)
    was measured in units of 1e-16, and its other elements' areas overflowed (a unit square's
    came out 0.0123)."""
    if len(elements) == 0:
        return 1.0
    sample = elements[:: max(1, len(elements) // 1024)]
    ends = sample[:, np.asarray(kind.edges)]  # (m, edges, 2)
    lengths = np.linalg.norm(points[ends[..., 1]] - points[ends[..., 0]], axis=-1).ravel()
    lengths = lengths[np.isfinite(lengths) & (lengths > 0)]
    typical = float(np.median(lengths)) if len(lengths) else 1.0
    return 1.0 if 1.0 / UNIT_RANGE <= typical <= UNIT_RANGE else power_of_two_near(typical)


def power_of_two_near(length: float) -> float:
    """The power of two nearest ``length`` on a log scale (1 for a length not positive and
    finite): dividing by it, and multiplying back, is exact."""
    return float(2.0 ** np.round(np.log2(length))) if np.isfinite(length) and length > 0 else 1.0


def element_metrics(
    points: np.ndarray, elements: np.ndarray, kind: ElementKind, orientation: Orientation | None
) -> dict[str, np.ndarray]:
    """Every metric of every element: the flags ``inverted`` and ``invalid`` (bool) and the values
    of ``metric_names(kind)`` (float).

    ``inverted``: a corner Jacobian <= 0 (quad corners along the mesh's normal, see
    ``quad_corner_jacobians``); ``invalid``: the Jacobian determinant is <= 0 somewhere in the
    element, which the corners decide for a bilinear quad and ``hex_validity`` decides for a hex.
    Hexes run in one compiled pass when numba is installed and the mesh is large (``kernels``),
    else in numpy chunks that stay in cache; quads the same way (``quad_metrics.all_metrics``).
    A mesh of very small or large elements is measured in its ``measuring_unit``.
    """
    unit = measuring_unit(points, elements, kind)
    if unit != 1.0:
        values = element_metrics(points / unit, elements, kind, orientation)
        powers = SIZE_POWERS | {"jacobian": kind.dim}
        return {name: v * unit ** powers[name] if name in powers else v for name, v in values.items()}
    if kind is HEXAHEDRON:
        return _hex_metrics(points, elements)
    flags = _quad_inverted(points, elements, orientation)
    values = _all_values(points, elements, QUAD)
    return {"inverted": flags, "invalid": flags} | {name: values[name] for name in metric_names(QUAD)}


def inverted_and_scaled_jacobian(points: np.ndarray, elements: np.ndarray, kind: ElementKind,
                                 orientation: Orientation | None, compiled: bool = False,
                                 unit: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The report's ``inverted`` flags and ``scaled_jacobian`` values alone (what ``auto``
    compares): the same values as ``element_metrics``'s, from the same formulas (``_score`` of
    ``hex_metrics`` and ``quad_metrics``), compiled where the report's pass would be or where
    ``compiled`` asks (a caller on numba's route: after its first call, 0.09 ms on 1,936 quads
    against 0.58 ms in numpy), else in numpy chunks; in the mesh's ``measuring_unit`` or in
    ``unit`` (a power of two, which changes no value: a caller measuring many versions of one
    mesh finds it once, 0.5 ms on 2,000 quads)."""
    unit = measuring_unit(points, elements, kind) if unit is None else unit
    if unit != 1.0:
        points = points / unit
    normal = orientation.normal if orientation else None
    if kind is QUAD and normal is None:  # a curved surface: each element's own normal
        sj = np.concatenate(_chunks(quad_metrics.scaled_jacobian, points, elements))
        return _quad_inverted(points, elements, orientation), sj
    if compiled or compiled_pass(len(elements)):
        from . import kernels

        values = kernels.score_compiled(points, elements, normal if kind is QUAD else None)
    else:
        with np.errstate(all="ignore"):
            values = np.concatenate(_chunks(lambda xyz: _score_chunk(xyz, kind, normal), points,
                                            elements), axis=1)
    return values[0].astype(bool), values[1]


def _score_chunk(xyz: np.ndarray, kind: ElementKind, normal: np.ndarray | None) -> np.ndarray:
    p = nodes_first(xyz)
    if kind is HEXAHEDRON:
        flags, sj = hex_metrics._score(p, np.empty_like(p))
    else:
        flags, sj = quad_metrics._score(p, *normal)
    return np.stack([np.broadcast_to(flags, len(xyz)), np.broadcast_to(sj, len(xyz))])


def _quad_inverted(points: np.ndarray, elements: np.ndarray, orientation: Orientation | None) -> np.ndarray:
    """Inverted quads: a corner Jacobian <= 0 along the mesh's normal; on a curved surface
    (no normal) along each quad's own, or a node order running against most of its part's (a
    flipped quad faces its own way: a cylinder patch with one passed ``check``), where parts
    meet at edges that do not crease (``smooth_across``)."""
    normal = orientation.normal if orientation else None
    flags = np.concatenate(_chunks(lambda xyz: inverted(quad_corner_jacobians(xyz, normal)), points,
                                   elements))
    if normal is None:
        flags |= against_neighbours(elements, QUAD, len(points), smooth_across(points, elements))
    return flags


# Quads meeting at an edge at more than this angle between their planes are on two faces of the
# surface (a box's faces meet at 90 degrees); a quad flipped within a face meets its neighbours at
# about 0 (its normal turned by about 180 degrees).
CREASE_DEGREES = 60.0


def smooth_across(points: np.ndarray, elements: np.ndarray):
    """For pairs of quads ``(ea, eb)`` sharing an edge: whether their planes meet at an angle under
    ``CREASE_DEGREES`` (either normal's sense), i.e. whether one's node order should follow the
    other's. The faces of a CAD model are meshed face by face, each in its own sense: a box surface
    whose faces ran opposite ways had the minority faces' quads counted inverted."""
    areas = np.concatenate(_chunks(_vector_areas, points, elements), axis=1)  # (3, n)
    sizes = np.sqrt((areas * areas).sum(axis=0))
    normals = np.divide(areas, sizes, out=np.zeros_like(areas), where=sizes > 0)
    limit = np.cos(np.radians(CREASE_DEGREES))

    def joins(ea: np.ndarray, eb: np.ndarray) -> np.ndarray:
        return np.abs((normals[:, ea] * normals[:, eb]).sum(axis=0)) > limit

    return joins


def _chunks(function, points: np.ndarray, elements: np.ndarray, size: int = CHUNK) -> list:
    """``function`` of the node coordinates of every block of ``size`` elements (one empty block
    for no elements), each element's relative to its first node: the temporaries of a block stay
    in cache, and the values do not depend on where the mesh lies (``local_corners``)."""
    return [function(local_corners(points, elements[s : s + size]))
            for s in range(0, max(len(elements), 1), size)]


def local_corners(points: np.ndarray, elements: np.ndarray) -> np.ndarray:
    """``points[elements]`` (m, n, 3) less each element's first node, which is exact for nodes of
    one element: the sums of absolute coordinates that Verdict's axes take lost digits far from
    the origin (1 cm quads at UTM coordinates, 5e6 m: skew off VTK's by 4e-5 relative; a flat
    quad at 1e7 skew 1 where VTK gives 0)."""
    xyz = np.take(points, elements, axis=0)  # 3x faster than ``points[elements]`` (numpy 2.4)
    return xyz - xyz[:, :1]


def compiled_pass(n_elements: int) -> bool:
    """Whether the metrics (and the report's histograms) run compiled: numba installed and either
    loaded already or paid for by the mesh size."""
    loaded = "numba" in sys.modules
    return compiled_available() and n_elements >= (COMPILED_MIN_LOADED if loaded else COMPILED_MIN_ELEMENTS)


def _all_values(points: np.ndarray, elements: np.ndarray, kind: ElementKind) -> dict[str, np.ndarray]:
    """``all_metrics`` of ``kind``'s module: one compiled pass where ``compiled_pass``, else numpy
    chunks."""
    if compiled_pass(len(elements)):
        from . import kernels

        compiled = kernels.hex_metrics_compiled if kind is HEXAHEDRON else kernels.quad_metrics_compiled
        return compiled(points, elements)
    module, size = (hex_metrics, HEX_CHUNK) if kind is HEXAHEDRON else (quad_metrics, CHUNK)
    chunks = _chunks(module.all_metrics, points, elements, size)
    return {key: np.concatenate([c[key] for c in chunks]) for key in chunks[0]}


def _hex_metrics(points: np.ndarray, elements: np.ndarray) -> dict[str, np.ndarray]:
    values = _all_values(points, elements, HEXAHEDRON)
    validity = values.pop("validity")
    invalid = validity == hex_validity.INVALID
    undecided = np.flatnonzero(validity == hex_validity.UNDECIDED)
    if len(undecided):  # coefficients of both signs: subdivide these few
        invalid[undecided] = hex_validity.invalid(local_corners(points, elements[undecided]))
    out = {"inverted": values.pop("inverted").astype(bool), "invalid": invalid}
    # the compiled pass's rows are float64 already: no copy of them
    return out | {name: np.asarray(values[name], dtype=np.float64) for name in metric_names(HEXAHEDRON)}


def cell_fields(metrics: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """The per-element arrays for a viewer: every metric as float64, flags as 0 / 1."""
    return {name: np.asarray(values, dtype=np.float64) for name, values in metrics.items()}


def as_stored(points: np.ndarray, elements: np.ndarray, kind: ElementKind,
              orientation: Orientation | None, dtype: np.dtype) -> tuple[np.ndarray, np.dtype, list[str]]:
    """The smoothed points as a file of coordinate type ``dtype`` holds them, the type to write
    and warnings: rounded to float32 (VTK Float32 points) unless that rounding inverts more
    elements than the float64 result has (an offset mesh's float32 steps can be a few percent
    of an edge), then in float64; integer coordinates are written as float64 (``dtype`` is then
    float64 already). The report measures these."""
    if dtype == np.float64:
        return points, dtype, []
    rounded = points.astype(dtype).astype(np.float64)
    counts = [int(inverted_and_scaled_jacobian(p, elements, kind, orientation)[0].sum())
              for p in (rounded, points)]
    if counts[0] <= counts[1]:
        return rounded, dtype, []
    return points, np.dtype(np.float64), [
        f"written with float64 coordinates: rounding them to the input's {dtype} would invert "
        f"{counts[0] - counts[1]} element(s)"]
