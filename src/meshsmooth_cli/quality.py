"""Per-element quality metrics, each one vectorised function over ``(n_elements, n_nodes, 3)``.

Node order and corner tables are in ``cells.py``. Every function returns one value per element.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .cells import HEXAHEDRON, QUAD, ElementKind

# Verdict's guard for lengths and areas that count as zero.
DBL_MIN = 1e-30


@dataclass(frozen=True)
class Orientation:
    """How a quad mesh sits in space: its unit normal (None for a curved surface) and its sense."""

    normal: np.ndarray | None
    sense: str  # "counter-clockwise", "clockwise", "mixed" (planar quads) or "3d"


def corners_of(points: np.ndarray, elements: np.ndarray) -> np.ndarray:
    """The element node coordinates, shape (n_elements, n_nodes, 3)."""
    return points[elements]


def quad_orientation(xyz: np.ndarray) -> Orientation:
    """The normal of a planar quad mesh, pointing to the side most of its area faces.

    For a mesh in a plane z = const the normal is +z or -z and the sense is counter-clockwise or
    clockwise seen from +z; a curved quad surface has no single normal.
    """
    d1 = xyz[:, 2] - xyz[:, 0]
    d2 = xyz[:, 3] - xyz[:, 1]
    vector_area = 0.5 * np.cross(d1, d2)
    total = vector_area.sum(axis=0)
    if np.linalg.norm(total) <= DBL_MIN:
        return Orientation(None, "mixed")
    normal = total / np.linalg.norm(total)
    flat = xyz.reshape(-1, 3)
    extent = np.linalg.norm(np.ptp(flat, axis=0))
    if np.abs((flat - flat[0]) @ normal).max() > 1e-9 * max(extent, DBL_MIN):
        return Orientation(None, "3d")
    # the axis closest to the normal decides the sense: +z for a mesh in the xy plane
    axis = int(np.argmax(np.abs(normal)))
    reference = np.zeros(3)
    reference[axis] = np.sign(normal[axis])
    signed = vector_area @ normal
    if (signed > 0).all() or (signed < 0).all():
        sense = "counter-clockwise" if reference[axis] > 0 else "clockwise"
    else:
        sense = "mixed"
    return Orientation(reference if np.allclose(normal, reference) else normal, sense)


def quad_corner_jacobians(xyz: np.ndarray, normal: np.ndarray | None) -> np.ndarray:
    """Corner cross products ``(v_{i+1} - v_i) x (v_{i-1} - v_i)`` along ``normal`` (n, 4).

    Without a mesh normal (a curved surface) each element's own centre normal is used.
    """
    c = QUAD.corners
    cross = np.cross(xyz[:, c[:, 1]] - xyz[:, c[:, 0]], xyz[:, c[:, 2]] - xyz[:, c[:, 0]])
    if normal is None:
        normal_per = _quad_centre_normal(xyz)[:, np.newaxis, :]
        return (cross * normal_per).sum(axis=2)
    return cross @ normal


def hex_corner_jacobians(xyz: np.ndarray) -> np.ndarray:
    """The 8 corner determinants ``det[e1, e2, e3]``, right-handed edges at each corner (n, 8)."""
    c = HEXAHEDRON.corners
    base = xyz[:, c[:, 0]]
    e1, e2, e3 = (xyz[:, c[:, k]] - base for k in (1, 2, 3))
    return (e1 * np.cross(e2, e3)).sum(axis=2)


def inverted(corner_jacobians: np.ndarray) -> np.ndarray:
    """An element is inverted if any corner Jacobian is <= 0 (degenerate corners count)."""
    return (corner_jacobians <= 0).any(axis=1)


def face_parallelogram_vectors(xyz: np.ndarray, kind: ElementKind) -> np.ndarray:
    """``v1 - v2 + v3 - v4`` for every quad face of every element, shape (n, n_faces, 3)."""
    f = kind.faces
    return xyz[:, f[:, 0]] - xyz[:, f[:, 1]] + xyz[:, f[:, 2]] - xyz[:, f[:, 3]]


def parallelogram_measure(xyz: np.ndarray, kind: ElementKind) -> np.ndarray:
    """The paper's ``Q``: distance between the diagonal midpoints, ``||v1 - v2 + v3 - v4|| / 2``,
    summed over the six faces for a hex (paper eq. 1 and 2). A length; 0 for a parallelogram or a
    parallelepiped. Range [0, inf)."""
    return 0.5 * np.linalg.norm(face_parallelogram_vectors(xyz, kind), axis=2).sum(axis=1)


def parallelogram_ratio(xyz: np.ndarray, kind: ElementKind) -> np.ndarray:
    """The dimensionless ``q = ||v1 - v2 + v3 - v4|| / (perimeter / 2)`` of the math note, in [0, 1];
    for a hex the mean over its six faces. A face of zero perimeter gets 1 (worst)."""
    f = kind.faces
    faces = xyz[:, f]  # (n, n_faces, 4, 3)
    perimeter = np.linalg.norm(np.roll(faces, -1, axis=2) - faces, axis=3).sum(axis=2)
    numerator = np.linalg.norm(face_parallelogram_vectors(xyz, kind), axis=2)
    ratio = np.ones_like(perimeter)
    ok = perimeter > DBL_MIN
    ratio[ok] = numerator[ok] / (0.5 * perimeter[ok])
    return np.clip(ratio, 0.0, 1.0).mean(axis=1)


def quad_scaled_jacobian(xyz: np.ndarray) -> np.ndarray:
    """Verdict's quad scaled Jacobian: the smallest corner area, measured along the element's centre
    normal, over the product of the two edge lengths at that corner. Range [-1, 1], 1 for a
    rectangle; 0 when an edge has zero length (Verdict's guard)."""
    c = QUAD.corners
    e_next = xyz[:, c[:, 1]] - xyz[:, c[:, 0]]
    e_prev = xyz[:, c[:, 2]] - xyz[:, c[:, 0]]
    areas = (np.cross(e_next, e_prev) * _quad_centre_normal(xyz)[:, np.newaxis, :]).sum(axis=2)
    lengths = np.linalg.norm(e_next, axis=2) * np.linalg.norm(e_prev, axis=2)
    degenerate = (np.linalg.norm(e_next, axis=2) < DBL_MIN).any(axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        values = np.min(areas / np.where(lengths > 0, lengths, 1.0), axis=1)
    return np.where(degenerate, 0.0, values)


def hex_scaled_jacobian(xyz: np.ndarray) -> np.ndarray:
    """Verdict's hex scaled Jacobian: the smallest determinant of unit edge vectors over the eight
    corners and of the unit principal axes at the centre. Range [-1, 1], 1 for a box; 0 when an
    edge or axis has zero length (Verdict's guard)."""
    c = HEXAHEDRON.corners
    base = xyz[:, c[:, 0]]
    edges = np.stack([xyz[:, c[:, k]] - base for k in (1, 2, 3)], axis=2)  # (n, 8, 3, 3)
    axes = _hex_principal_axes(xyz)[:, np.newaxis]  # (n, 1, 3, 3)
    vectors = np.concatenate([edges, axes], axis=1)  # (n, 9, 3, 3)
    lengths = np.linalg.norm(vectors, axis=3)
    degenerate = (lengths < DBL_MIN).any(axis=(1, 2))
    unit = vectors / np.where(lengths > 0, lengths, 1.0)[..., np.newaxis]
    dets = (unit[:, :, 0] * np.cross(unit[:, :, 1], unit[:, :, 2])).sum(axis=2)
    return np.where(degenerate, 0.0, dets.min(axis=1))


def _quad_centre_normal(xyz: np.ndarray) -> np.ndarray:
    """Verdict's unit centre normal: the cross product of the two principal axes."""
    axis0 = xyz[:, 1] + xyz[:, 2] - xyz[:, 0] - xyz[:, 3]
    axis1 = xyz[:, 2] + xyz[:, 3] - xyz[:, 0] - xyz[:, 1]
    normal = np.cross(axis0, axis1)
    length = np.linalg.norm(normal, axis=1, keepdims=True)
    return normal / np.where(length > DBL_MIN, length, 1.0)


def _hex_principal_axes(xyz: np.ndarray) -> np.ndarray:
    """The three principal axes (xi, eta, zeta) at the hex centre, shape (n, 3, 3)."""
    p = xyz
    xi = (p[:, 1] + p[:, 2] + p[:, 5] + p[:, 6]) - (p[:, 0] + p[:, 3] + p[:, 4] + p[:, 7])
    eta = (p[:, 2] + p[:, 3] + p[:, 6] + p[:, 7]) - (p[:, 0] + p[:, 1] + p[:, 4] + p[:, 5])
    zeta = (p[:, 4] + p[:, 5] + p[:, 6] + p[:, 7]) - (p[:, 0] + p[:, 1] + p[:, 2] + p[:, 3])
    return np.stack([xi, eta, zeta], axis=1)


def element_metrics(
    points: np.ndarray, elements: np.ndarray, kind: ElementKind, orientation: Orientation | None
) -> dict[str, np.ndarray]:
    """All metrics of the foundation report for every element, computed in chunks to stay in cache."""
    chunks = [
        _chunk_metrics(points[elements[s : s + 65536]], kind, orientation)
        for s in range(0, max(len(elements), 1), 65536)
    ]
    return {key: np.concatenate([c[key] for c in chunks]) for key in chunks[0]}


def _chunk_metrics(
    xyz: np.ndarray, kind: ElementKind, orientation: Orientation | None
) -> dict[str, np.ndarray]:
    if kind is QUAD:
        jac = quad_corner_jacobians(xyz, orientation.normal if orientation else None)
        sj = quad_scaled_jacobian(xyz)
    else:
        jac = hex_corner_jacobians(xyz)
        sj = hex_scaled_jacobian(xyz)
    return {
        "inverted": inverted(jac),
        "Q": parallelogram_measure(xyz, kind),
        "q": parallelogram_ratio(xyz, kind),
        "scaled_jacobian": sj,
    }
