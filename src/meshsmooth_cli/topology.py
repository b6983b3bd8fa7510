"""Mesh topology from the reference tables: unique edges, boundary nodes, node colouring.

Edges and faces are found per element from ``cells.py`` tables and deduplicated by their sorted node
keys (sorting, no Python loops over elements). A facet (an edge in 2D, a quad face in 3D) used by
exactly one element lies on the boundary; one used by more than two elements is non-manifold. The
nodes of either kind never move.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING

import numpy as np

from .cells import ElementKind
from .preload import compiled_wanted

if TYPE_CHECKING:  # scipy is imported where a function needs it: ``check`` and ``quality`` do not
    import scipy.sparse as sp

    from .setup_kernels import Corners

NUMPY_COMPONENTS_MAX = 200_000  # graph nodes: orientation groups of 100k elements

# An odd 64-bit constant that mixes two sorted-node keys of a quad face into one sort key.
_MIX = np.uint64(0x9E3779B97F4A7C15)


def _sorted_columns(rows: np.ndarray) -> list[np.ndarray]:
    """The columns of ``rows`` (2 or 4 nodes a row) sorted within each row, by a sorting network
    (a few vector min/max passes: much faster than ``np.sort(axis=1)`` on millions of short rows)."""
    cols = [rows[:, k] for k in range(rows.shape[1])]
    if len(cols) == 2:
        return [np.minimum(*cols), np.maximum(*cols)]
    for i, j in ((0, 1), (2, 3), (0, 2), (1, 3), (1, 2)):
        cols[i], cols[j] = np.minimum(cols[i], cols[j]), np.maximum(cols[i], cols[j])
    return cols


def _facet_groups(rows: np.ndarray, n_points: int) -> tuple[np.ndarray, np.ndarray]:
    """Group the rows of ``rows`` that hold the same nodes (in any order inside a row).

    Returns (order, starts): ``rows[order]`` puts equal facets next to each other and ``starts``
    marks the first row of every group in that order. One sort of int64 keys: exact pair keys
    ``a * n + b`` for edges; for quad faces a mixed key of two such pairs, checked for collisions
    (then an exact lexsort is used).
    """
    cols = _sorted_columns(rows)
    n = np.int64(n_points)
    low = cols[0] * n + cols[1]
    if len(cols) == 2:
        order = np.argsort(low)
        ordered = low[order]
        starts = np.ones(len(rows), dtype=bool)
        starts[1:] = ordered[1:] != ordered[:-1]
        return order, starts
    high = cols[2] * n + cols[3]
    mixed = (low.astype(np.uint64) * _MIX) ^ high.astype(np.uint64)
    order = np.argsort(mixed)
    ordered = mixed[order]
    same_face = ordered[1:] == ordered[:-1]
    first, second = order[:-1][same_face], order[1:][same_face]
    if np.any((low[first] != low[second]) | (high[first] != high[second])):
        # two different faces share a mixed key: sort exactly
        order = np.lexsort((high, low))
        same_face = (low[order][1:] == low[order][:-1]) & (high[order][1:] == high[order][:-1])
    starts = np.ones(len(rows), dtype=bool)
    starts[1:] = ~same_face
    return order, starts


def unique_edges(elements: np.ndarray, kind: ElementKind) -> np.ndarray:
    """The distinct edges of the mesh as node pairs ``(a < b)``, shape (n_edges, 2), ordered by
    ``(a, b)``; a collapsed edge joins no two nodes and is left out. On large meshes with numba
    they are read off the compiled Laplacian (no key sort)."""
    from .smoothers import laplace  # it imports this module

    n = max(int(elements.max(initial=-1)) + 1, 1)
    corners = compiled_corners(elements, n)
    if corners is not None:
        return laplacian_edges(laplace.system_matrix(elements, kind, n, corners))
    low, high = _sorted_columns(elements[:, kind.edges].reshape(-1, 2))
    joins = low != high  # a collapsed edge joins no two nodes
    keys = sorted_unique(low[joins] * np.int64(n) + high[joins])
    return np.stack([keys // n, keys % n], axis=1)


def laplacian_edges(laplacian: sp.csr_matrix) -> np.ndarray:
    """The edges ``(a < b)`` of a graph Laplacian (its off-diagonal entries), ordered by (a, b)."""
    if not laplacian.has_sorted_indices:
        laplacian = laplacian.sorted_indices()
    rows = np.repeat(np.arange(laplacian.shape[0]), np.diff(laplacian.indptr))
    upper = laplacian.indices > rows
    return np.stack([rows[upper], laplacian.indices[upper].astype(rows.dtype)], axis=1)


def sorted_unique(values: np.ndarray) -> np.ndarray:
    """``np.unique`` of a 1-D array by one sort (numpy 2's ``np.unique`` hashes first, and on
    millions of int64 keys that took 30x longer than the sort)."""
    ordered = np.sort(values)
    keep = np.ones(len(ordered), dtype=bool)
    keep[1:] = ordered[1:] != ordered[:-1]
    return ordered[keep]


def facets(elements: np.ndarray, kind: ElementKind) -> np.ndarray:
    """Every element's facets (edges of a quad, faces of a hex), shape (n_elements * k, nodes)."""
    local = kind.edges if kind.dim == 2 else kind.faces
    return elements[:, local].reshape(-1, local.shape[1])


def _facet_uses(all_facets: np.ndarray, n_points: int) -> tuple[np.ndarray, np.ndarray]:
    """One row index per distinct facet and how many elements use that facet."""
    order, starts = _facet_groups(all_facets, n_points)
    first = np.flatnonzero(starts)
    counts = np.diff(np.append(first, len(order)))
    return order[first], counts


def orientation_groups(elements: np.ndarray, kind: ElementKind, n_points: int
                       ) -> tuple[np.ndarray, np.ndarray]:
    """Per element, its orientation group, and whether it has none.

    Two elements sharing a facet (an edge of two quads, a face of two hexes) run it in opposite
    directions when their node orders agree, as a consistently numbered mesh's do: they are in
    one group. Run the same way, one of the two has the mirror of the other's node order: they
    are in the two groups of a pair. Groups are the components of a graph on two copies of the
    elements (each element in both senses); an element whose two copies meet (a facet order no
    sense satisfies) has no group; collapsed facets join nothing. Returns (group ids, none)."""
    n = len(elements)
    labels = _orientation_labels(elements, kind, n_points)
    return labels[:n], labels[:n] == labels[n:]


def _orientation_labels(elements: np.ndarray, kind: ElementKind, n_points: int,
                        joins: Callable[[np.ndarray, np.ndarray], np.ndarray] | None = None
                        ) -> np.ndarray:
    """The component of each of the 2 n copies (element e in its own sense, e + n mirrored);
    ``joins(ea, eb)`` may keep neighbours apart (False)."""
    n, per = len(elements), (kind.edges if kind.dim == 2 else kind.faces).shape[0]
    all_facets = facets(elements, kind)
    order, starts = _facet_groups(all_facets, max(n_points, 1))
    first = np.flatnonzero(starts)
    pairs = first[np.diff(np.append(first, len(order))) == 2]  # facets of exactly two elements
    cols = _sorted_columns(all_facets[order[pairs]])
    collapsed = np.any([low == high for low, high in zip(cols, cols[1:], strict=False)], axis=0)
    pairs = pairs[~collapsed]
    a, b = all_facets[order[pairs]], all_facets[order[pairs + 1]]
    agree = _same_direction(a, b)
    ea, eb = order[pairs] // per, order[pairs + 1] // per
    if joins is not None:
        kept = joins(ea, eb)
        agree, ea, eb = agree[kept], ea[kept], eb[kept]
    # same sense: (e, f) and (e + n, f + n); opposite (a mirrored order): (e, f + n), (e + n, f)
    rows = np.concatenate([ea, ea + n])
    cols = np.concatenate([np.where(agree, eb + n, eb), np.where(agree, eb, eb + n)])
    return components(2 * n, rows, cols)


def against_neighbours(elements: np.ndarray, kind: ElementKind, n_points: int,
                       joins: Callable[[np.ndarray, np.ndarray], np.ndarray] | None = None
                       ) -> np.ndarray:
    """Per element, whether its node order runs against most of its connected part's: it is in
    the smaller of the part's two orientation groups (``orientation_groups``; of two equal ones,
    in the group without the part's first element). Elements without a group: False. Parts
    connect through the facets where ``joins(ea, eb)`` holds for the two elements (default:
    every facet of two elements)."""
    n = len(elements)
    labels = _orientation_labels(elements, kind, n_points, joins)
    mine, other = labels[:n], labels[n:]  # other: the group of the element's mirror copy
    sizes = np.bincount(mine, minlength=2 * n)
    first = np.full(2 * n, n)
    np.minimum.at(first, mine, np.arange(n))
    smaller = (sizes[mine] < sizes[other]) | ((sizes[mine] == sizes[other]) & (first[mine] > first[other]))
    return (mine != other) & smaller


def components(n: int, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The connected components of the graph of ``n`` nodes and edges ``(a[k], b[k])``: per node,
    its component's number, numbered in the order of their smallest nodes (as scipy's
    ``connected_components`` numbers them). Up to ``NUMPY_COMPONENTS_MAX`` nodes in numpy (scipy's
    import costs a ``check`` of a small mesh 0.2-0.3 s), above by scipy (2x faster at 2M nodes)."""
    if n > NUMPY_COMPONENTS_MAX:
        import scipy.sparse as sp
        from scipy.sparse.csgraph import connected_components

        graph = sp.coo_matrix((np.ones(len(a), dtype=np.int8), (a, b)), shape=(n, n))
        return connected_components(graph, directed=False)[1]
    # each node points toward a smaller node of its component; an edge between two trees hooks
    # the larger root under the smaller one, and pointer jumping flattens the trees to their roots
    labels = np.arange(n)
    while True:
        la, lb = labels[a], labels[b]
        differ = la != lb
        if not differ.any():
            break
        a, b, la, lb = a[differ], b[differ], la[differ], lb[differ]  # joined edges stay joined
        np.minimum.at(labels, np.maximum(la, lb), np.minimum(la, lb))
        while True:
            up = labels[labels]
            if np.array_equal(up, labels):
                break
            labels = up
    roots = labels == np.arange(n)  # each component's smallest node
    return (np.cumsum(roots) - 1)[labels]


def _same_direction(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Whether rows ``a`` and ``b``, one facet seen from two elements, run in the same direction:
    an edge with the same first node, or a face cycle whose node after the smallest is the
    same."""
    if a.shape[1] == 2:
        return a[:, 0] == b[:, 0]
    rows = np.arange(len(a))

    def after_smallest(face: np.ndarray) -> np.ndarray:
        return face[rows, (np.argmin(face, axis=1) + 1) % face.shape[1]]

    return after_smallest(a) == after_smallest(b)


def boundary_facets(elements: np.ndarray, kind: ElementKind) -> np.ndarray:
    """The facets used by exactly one element, in that element's node order (n, nodes)."""
    all_facets = facets(elements, kind)
    rows, counts = _facet_uses(all_facets, max(int(elements.max(initial=-1)) + 1, 1))
    return all_facets[np.sort(rows[counts == 1])]


def boundary_nodes(elements: np.ndarray, kind: ElementKind, n_points: int,
                   corners: Corners | None = None) -> np.ndarray:
    """Boolean mask of the nodes on facets not shared by exactly two elements (on large meshes
    with numba found from each node's corners, ``setup_kernels.Corners``, instead of a sort)."""
    if corners is None:
        corners = compiled_corners(elements, n_points)
    if corners is not None:
        from .setup_kernels import unshared_facet_nodes

        return unshared_facet_nodes(corners, kind.edges if kind.dim == 2 else kind.faces)
    all_facets = facets(elements, kind)
    mask = np.zeros(n_points, dtype=bool)
    rows, counts = _facet_uses(all_facets, n_points)
    mask[all_facets[rows[counts != 2]].ravel()] = True
    return mask


def free_nodes(
    elements: np.ndarray, kind: ElementKind, constrained: np.ndarray, corners: Corners | None = None,
    boundary: np.ndarray | None = None,
) -> tuple[np.ndarray, int]:
    """Nodes of the elements that are neither on the boundary nor used by other cell types
    (``corners``: the compiled setup's, if made; ``boundary``: the boundary mask, if found)."""
    n_points = len(constrained)
    if corners is not None:  # the nodes with corners: 0.4 ms instead of 11 for 512k hexes
        in_elements = np.diff(corners.ptr) > 0
    else:
        in_elements = np.zeros(n_points, dtype=bool)
        in_elements[elements.ravel()] = True
    if boundary is None:
        boundary = boundary_nodes(elements, kind, n_points, corners)
    fixed = in_elements & (boundary | constrained)
    return in_elements & ~fixed, int(fixed.sum())


def compiled_corners(elements: np.ndarray, n_points: int) -> Corners | None:
    """The compiled setup's ``setup_kernels.Corners`` of the mesh, or None where the setup runs
    in numpy (small meshes, or no numba)."""
    if not compiled_wanted(n_points):
        return None
    from .setup_kernels import Corners

    return Corners.of(elements, n_points)


def mean_edge_length(points: np.ndarray, edges: np.ndarray) -> float:
    """Mean length of the given edges (the length scale of tolerances)."""
    if len(edges) == 0:
        return 0.0
    return float(np.linalg.norm(points[edges[:, 1]] - points[edges[:, 0]], axis=1).mean())


def colour_classes(pattern: sp.csr_matrix, nodes: np.ndarray, seed: int = 0) -> list[np.ndarray]:
    """Split ``nodes`` into classes of which no two members are coupled by ``pattern``.

    Updating one class at a time is then exactly a Gauss-Seidel sweep. Each class is a maximal
    independent set found by rounds of random priorities (Luby's algorithm), all vectorised; the
    priorities come from a seeded generator, so the colouring is reproducible.
    """
    sub = pattern[nodes][:, nodes].tocsr()
    sub = (sub + sub.T).tocsr()
    sub.setdiag(0)
    sub.eliminate_zeros()
    sub.data[:] = 1.0
    rng = np.random.default_rng(seed)
    priority = rng.permutation(len(nodes)).astype(np.float64) + 1.0
    remaining = np.ones(len(nodes), dtype=bool)
    classes = []
    while remaining.any():
        chosen = _maximal_independent_set(sub, remaining, priority)
        classes.append(nodes[chosen])
        remaining[chosen] = False
    return classes


def _maximal_independent_set(
    adjacency: sp.csr_matrix, candidates: np.ndarray, priority: np.ndarray
) -> np.ndarray:
    """Indices of a maximal independent set among ``candidates`` (Luby rounds)."""
    open_ = candidates.copy()
    chosen = np.zeros(len(candidates), dtype=bool)
    while open_.any():
        live = np.where(open_, priority, 0.0)
        # largest live neighbour priority of every node
        neighbour_max = _row_max(adjacency.multiply(live[np.newaxis, :]).tocsr())
        winners = open_ & (live > neighbour_max)
        chosen |= winners
        # winners and their neighbours leave the pool
        blocked = (adjacency @ winners.astype(np.float64)) > 0
        open_ &= ~(winners | blocked)
    return np.flatnonzero(chosen)


def _row_max(matrix: sp.csr_matrix) -> np.ndarray:
    """Row-wise maximum of a CSR matrix with non-negative entries (0 for empty rows)."""
    out = np.zeros(matrix.shape[0])
    nonempty = np.diff(matrix.indptr) > 0
    if matrix.nnz:
        out[nonempty] = np.maximum.reduceat(matrix.data, matrix.indptr[:-1][nonempty])
    return out
