"""Mesh topology from the reference tables: unique edges, boundary nodes, node colouring.

Edges and faces are found per element from ``cells.py`` tables and deduplicated by their sorted node
keys (sorting, no Python loops over elements). A facet (an edge in 2D, a quad face in 3D) used by
exactly one element lies on the boundary; one used by more than two elements is non-manifold. The
nodes of either kind never move.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from .cells import ElementKind


def _group_rows(keys: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Group identical rows of an integer array.

    Returns (first, inverse, counts): the index of one representative of every distinct row, the
    group of every row and the size of every group. Rows are compared as given (sort them first).
    """
    order = np.lexsort(keys.T[::-1])
    sorted_keys = keys[order]
    new_group = np.ones(len(keys), dtype=bool)
    new_group[1:] = np.any(sorted_keys[1:] != sorted_keys[:-1], axis=1)
    group_of_sorted = np.cumsum(new_group) - 1
    inverse = np.empty(len(keys), dtype=np.int64)
    inverse[order] = group_of_sorted
    first = order[new_group]
    counts = np.bincount(group_of_sorted)
    return first, inverse, counts


def unique_edges(elements: np.ndarray, kind: ElementKind) -> np.ndarray:
    """The distinct edges of the mesh as sorted node pairs, shape (n_edges, 2)."""
    pairs = np.sort(elements[:, kind.edges].reshape(-1, 2), axis=1)
    first, _, _ = _group_rows(pairs)
    return pairs[np.sort(first)]


def facets(elements: np.ndarray, kind: ElementKind) -> np.ndarray:
    """Every element's facets (edges of a quad, faces of a hex), shape (n_elements * k, nodes)."""
    local = kind.edges if kind.dim == 2 else kind.faces
    return elements[:, local].reshape(-1, local.shape[1])


def boundary_facets(elements: np.ndarray, kind: ElementKind) -> np.ndarray:
    """The facets used by exactly one element, in that element's node order (n, nodes)."""
    all_facets = facets(elements, kind)
    first, _, counts = _group_rows(np.sort(all_facets, axis=1))
    return all_facets[np.sort(first[counts == 1])]


def boundary_nodes(elements: np.ndarray, kind: ElementKind, n_points: int) -> np.ndarray:
    """Boolean mask of the nodes on facets not shared by exactly two elements."""
    all_facets = facets(elements, kind)
    first, _, counts = _group_rows(np.sort(all_facets, axis=1))
    mask = np.zeros(n_points, dtype=bool)
    mask[all_facets[first[counts != 2]].ravel()] = True
    return mask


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
