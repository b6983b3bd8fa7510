"""From a meshio mesh to the elements meshsmooth works on, with every check a file needs.

Errors (``MeshFileError``): no nodes, non-finite coordinates, a cell block of the wrong shape, a
node index out of range (meshio lets them through: negative ones stand for missing Gmsh tags),
no quads or hexes, second-order elements. Warnings (the mesh is still used): duplicate elements
(counted once), collapsed elements (a node used twice), duplicate nodes, unused nodes, a mesh
with hexes inside-out as a whole (a mirrored node order, ``ElementMesh.mirrored``).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import meshio
import numpy as np

from ..cells import HEXAHEDRON, QUAD, ElementKind
from .errors import PINNED_KEY, MeshFileError, source_of

SECOND_ORDER = {"quad8": "quad", "quad9": "quad", "hexahedron20": "hexahedron",
                "hexahedron24": "hexahedron", "hexahedron27": "hexahedron"}
# the largest coordinate, and the inverse of the smallest extent, meshsmooth measures (the
# observable universe is 8.8e26 m across)
COORDINATE_LIMIT = 1e30
HASH_ROWS = 16_384  # rows hashed at a time: 512k hexes 20 -> 8 ms (column by column over the whole table)


@dataclass
class ElementMesh:
    """The elements meshsmooth works on, taken out of a meshio mesh.

    ``elements`` concatenates every cell block of ``kind`` in file order, each element once (one
    block is the source's own array: nothing writes into ``elements``);
    ``constrained`` marks the nodes that other cell types use (lines, triangles, boundary quads of
    a hex mesh, prisms ...), which are held fixed.
    """

    source: meshio.Mesh
    points: np.ndarray  # (n, 3) float64
    kind: ElementKind
    elements: np.ndarray  # (m, kind.n_nodes) int64; the file's own block where it has one
    constrained: np.ndarray  # (n,) bool
    warnings: list[str] = field(default_factory=list)
    file_format: str | None = None  # what the file was read as ("gmsh22", "vtu", ...)
    # per element, whether it is inside-out as a whole (every corner negative: a mirrored node
    # order, as a mirrored part merged into a mesh has); None if none is
    mirrored: np.ndarray | None = None
    # where the file repeats elements: per element of the file (its blocks of ``kind``, in
    # order), the row of ``elements`` it is, and per row the file index of its first copy
    file_rows: np.ndarray | None = None
    file_index: np.ndarray | None = None


def extract(mesh: meshio.Mesh, name: str = "input") -> ElementMesh:
    """Find the hexes (or, without hexes, the quads) and check everything they rest on."""
    points3 = _points(mesh, name)
    blocks = [_block(b, len(points3), name) for b in mesh.cells]
    kind = _element_kind(mesh, name)
    elements = [d for b, d in zip(mesh.cells, blocks, strict=True) if b.type == kind.name]
    # one block (the usual file) is used as it is: a copy would hold 8 bytes a node index more
    elements = (elements[0] if len(elements) == 1 else np.concatenate(elements) if elements
                else np.empty((0, kind.n_nodes), np.int64))
    constrained = np.zeros(len(points3), dtype=bool)
    for block, data in zip(mesh.cells, blocks, strict=True):
        if block.type != kind.name:
            constrained[data.ravel()] = True
    pinned = (getattr(mesh, "info", None) or {}).get(PINNED_KEY)
    if pinned is not None and len(pinned):
        pinned = np.asarray(pinned)
        constrained[pinned[(pinned >= 0) & (pinned < len(points3))]] = True
    elements, warnings, file_rows, file_index = _unique_elements(elements, kind)
    warnings += _node_warnings(points3, blocks)
    mirrored = None
    if kind is HEXAHEDRON and len(elements):  # a quad's sense needs the mesh's orientation
        from ..quality import mirrored as mirrored_hexes  # local: quality imports nothing from here

        mirrored, wholly = mirrored_hexes(points3, elements, kind, None)
        if mirrored is not None:
            warnings.append(mirrored_warning(int(mirrored.sum()), wholly, len(elements), kind))
    source = source_of(mesh)
    if source is not None:
        warnings += source.notes
    return ElementMesh(mesh, points3, kind, elements, constrained, warnings,
                       source.file_format if source else None, mirrored, file_rows, file_index)


def _points(mesh: meshio.Mesh, name: str) -> np.ndarray:
    points = np.asarray(mesh.points)
    if points.size == 0:
        raise MeshFileError(f"{name}: the file holds no nodes (empty or truncated?)")
    if points.ndim != 2 or points.shape[1] not in (2, 3):
        raise MeshFileError(f"{name}: points must have 2 or 3 coordinates")
    points = np.ascontiguousarray(points, dtype=np.float64)  # a copy only if it is not one
    # per column, NaN if a coordinate is (8 ms at 1M nodes; min(axis=0) took 85, isfinite 38)
    low = np.array([points[:, k].min() for k in range(points.shape[1])])
    high = np.array([points[:, k].max() for k in range(points.shape[1])])
    if not (np.isfinite(low).all() and np.isfinite(high).all()):
        bad = ~np.isfinite(points).all(axis=1)
        first = int(np.flatnonzero(bad)[0])
        from . import node_ids  # local: the package imports this module

        ids = node_ids(mesh)  # the file's own numbers (Gmsh tags, Abaqus numbers) where it has them
        which = f"node {int(ids[first])}" if ids is not None else f"node {first}, counting from 0"
        raise MeshFileError(f"{name}: {int(bad.sum())} node(s) have NaN or infinite coordinates "
                            f"(the first is {which})")
    _check_scale(np.maximum(np.abs(low), np.abs(high)).max(), (high - low).max(), name)
    if points.shape[1] == 3:  # the file's own array, not a copy (smoothers return new arrays)
        return points
    points3 = np.zeros((len(points), 3))
    points3[:, : points.shape[1]] = points
    return points3


def _check_scale(largest: float, extent: float, name: str) -> None:
    """Refuse coordinates too large or a mesh too small for the quality measures in float64 (their
    products of lengths overflow or underflow). Measured on the sample meshes scaled by powers of
    ten: numpy warnings from 1e50, every quad counted inverted at 1e100, an internal error on hexes
    at 1e150, warnings again at 1e-300; the limits keep a wide margin."""
    if largest > COORDINATE_LIMIT:
        what = f"the largest coordinate, {largest:.3g},"
    elif extent == 0:  # every element collapsed to one point (its report was all 1e30s)
        raise MeshFileError(f"{name}: every node lies at one point; there is no mesh to measure")
    elif extent < 1 / COORDINATE_LIMIT:
        what = f"the mesh's extent, {extent:.3g},"
    else:
        return
    raise MeshFileError(f"{name}: {what} is beyond what meshsmooth measures in double precision "
                        f"(coordinates up to {COORDINATE_LIMIT:g} and extents from {1 / COORDINATE_LIMIT:g}, "
                        "in any unit); rescale the mesh")


def _block(block: meshio.CellBlock, n_points: int, name: str) -> np.ndarray:
    data = np.asarray(block.data)
    expected = meshio._common.num_nodes_per_cell.get(block.type)
    if data.ndim != 2 or (expected is not None and data.shape[1] != expected and len(data)):
        raise MeshFileError(f"{name}: a {block.type} block has rows of {data.shape[1:]} nodes, "
                            f"not {expected}")
    if data.size and not np.issubdtype(data.dtype, np.integer):
        raise MeshFileError(f"{name}: {block.type} connectivity is not integer")
    # the block's own array where it is int64, contiguous and writable already (a read-only one
    # would make numba compile its kernels again, for read-only arrays)
    data = np.require(data, np.int64, ["C", "W"])
    if data.size and (data.min() < 0 or data.max() >= n_points):
        bad = int(((data < 0) | (data >= n_points)).any(axis=1).sum())
        raise MeshFileError(
            f"{name}: {bad} {block.type} cell(s) refer to nodes outside 0..{n_points - 1} "
            "(a node id that is missing, 0, or beyond the node list)")
    return data


def _element_kind(mesh: meshio.Mesh, name: str) -> ElementKind:
    types = [b.type for b in mesh.cells if len(b.data)]
    higher = sorted({t for t in types if t in SECOND_ORDER})
    if higher:  # beside linear ones too: they were neither smoothed nor measured, and check passed
        raise MeshFileError(
            f"{name}: second-order elements ({', '.join(higher)}) are not supported; "
            "convert the mesh to linear quads or hexes first")
    for kind in (HEXAHEDRON, QUAD):
        if kind.name in types:
            return kind
    found = ", ".join(sorted(set(types))) or "no cells at all"
    raise MeshFileError(f"{name}: no quadrilateral or hexahedral elements (found: {found})")


def _unique_elements(elements: np.ndarray, kind: ElementKind) -> tuple:
    """Each element once (msh 2.2 repeats an element per physical group it is in), and where
    some repeat, each file element's row and each row's file index (else None, None)."""
    warnings = []
    file_rows = file_index = None
    if len(elements):
        node_sets = np.sort(elements, axis=1)
        # a repeat is the same element: its node order turned, not mirrored (a mirror image or a
        # bow-tie on the same nodes was dropped as a repeat, and its inversion went unseen)
        keys = _turned_to_first(elements, node_sets, kind) if _has_repeated_rows(node_sets) else None
        if keys is not None and _has_repeated_rows(keys):
            _, first, group = np.unique(keys, axis=0, return_index=True, return_inverse=True)
            warnings.append(f"{len(elements) - len(first)} {kind.name} element(s) repeat another "
                            "one (same nodes, same order up to a turn); the file keeps them, "
                            "smoothing counts each once")
            file_index = np.sort(first)
            row_of_group = np.empty(len(first), dtype=np.int64)
            row_of_group[np.argsort(first)] = np.arange(len(first))
            file_rows = row_of_group[group.ravel()]
            elements, node_sets = elements[file_index], node_sets[file_index]
        same = node_sets[:, 1:] == node_sets[:, :-1]  # sorted: a repeated node is a neighbour
        if same.any():
            collapsed = same.any(axis=1)
            warnings.append(f"{int(collapsed.sum())} collapsed {kind.name} element(s) (a node "
                            "used twice); they are degenerate and count as inverted")
    return elements, warnings, file_rows, file_index


def _turned_to_first(elements: np.ndarray, node_sets: np.ndarray, kind: ElementKind) -> np.ndarray:
    """Each element's node order under the rotation of ``kind.rotations`` that brings its
    smallest node to slot 0 and the smallest node next to it to slot 1: one row for every turn
    of an element, another for its mirror image (``node_sets``: each element's nodes sorted)."""
    rows = np.arange(len(elements))[:, None]
    turns = kind.rotations[np.argsort(kind.rotations[:, 0], kind="stable")]
    by_first = turns.reshape(kind.n_nodes, -1, kind.n_nodes)  # [slot 0's node][choice][slot]
    choices = by_first[elements.argmin(axis=1)]  # (n, turns per first node, n_nodes)
    best = elements[rows, choices[:, :, 1]].argmin(axis=1)
    keys = elements[rows, choices[np.arange(len(elements)), best]]
    tied = np.flatnonzero((node_sets[:, 1:] == node_sets[:, :-1]).any(axis=1))  # a node used twice
    if len(tied):  # the smallest node is not one slot: the lexicographically first turn
        turns = elements[tied][:, kind.rotations]  # (m, rotations, n_nodes)
        alive = np.ones(turns.shape[:2], dtype=bool)
        for k in range(kind.n_nodes):
            column = np.where(alive, turns[:, :, k], np.iinfo(turns.dtype).max)
            alive &= turns[:, :, k] == column.min(axis=1, keepdims=True)
        keys[tied] = turns[np.arange(len(tied)), alive.argmax(axis=1)]
    return keys


def _has_repeated_rows(rows: np.ndarray) -> bool:
    """Whether two rows of ``rows`` hold the same values (bit for bit): one sort of a 64-bit hash
    of each row, exact comparison of the rows whose hashes meet (``np.unique(axis=0)`` sorts the
    rows themselves, about 10x slower on a million nodes)."""
    if len(rows) < 2:
        return False
    words = np.ascontiguousarray(rows).view(np.uint64).reshape(len(rows), -1)
    key = np.zeros(len(rows), dtype=np.uint64)
    for start in range(0, len(rows), HASH_ROWS):  # a block's columns stay in cache
        part = key[start : start + HASH_ROWS]
        for column in words[start : start + HASH_ROWS].T:
            part ^= column
            part *= np.uint64(0x9E3779B97F4A7C15)
            part ^= part >> np.uint64(29)
    ordered = np.sort(key)  # 2.6x faster than argsort here, and rows rarely repeat
    if not (ordered[1:] == ordered[:-1]).any():
        return False
    order = np.argsort(key)
    meet = np.flatnonzero(key[order][1:] == key[order][:-1])
    equal = (words[order[meet]] == words[order[meet + 1]]).all(axis=1)
    if not equal.all():  # two different rows share a hash: decide exactly
        return len(np.unique(rows, axis=0)) < len(rows)
    return bool(len(equal))


def _node_warnings(points: np.ndarray, blocks: list[np.ndarray]) -> list[str]:
    warnings = []
    used = np.zeros(len(points), dtype=bool)
    for data in blocks:
        used[data.ravel()] = True
    if not used.all():
        warnings.append(f"{int((~used).sum())} node(s) belong to no element; they are kept "
                        "and not moved")
    if _has_repeated_rows(points + 0.0):  # + 0.0: -0.0 and 0.0 are one coordinate
        n_unique = len(np.unique(points, axis=0))
        warnings.append(f"{len(points) - n_unique} node(s) repeat the coordinates of another "
                        "node; they are not merged (elements meeting only there are not joined)")
    return warnings


def mirrored_warning(count: int, whole: int, total: int, kind) -> str:
    """The warning line for ``count`` of ``total`` elements taken as mirrored, ``whole`` of them
    inside-out as a whole (the others, where the whole mesh is, tangled too)."""
    names = {"quad": "quads", "hexahedron": "hexahedra"}[kind.name]
    which = f"the {names} are" if count == total else f"{count} of {total} {names} are"
    tangled = f" ({whole} wholly, the others tangled too)" if whole < count else ""
    return (f"{which} inside-out{tangled} (a mirrored node order?); the report counts them "
            "inverted, and smoothing moves them as their mirror images, keeping their node "
            "order in the file (reverse it to make them valid)")
