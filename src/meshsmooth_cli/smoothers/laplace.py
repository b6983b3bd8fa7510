"""Laplacian smoothing: every free node moves to the mean of its edge-connected neighbours.

Energy: the sum over the mesh's unique edges of the squared edge vector; its matrix is the graph
Laplacian ``L = Deg - Adj``, and the local minimiser is the neighbour mean.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
import scipy.sparse as sp

from ..cells import ElementKind
from ..topology import compiled_corners, unique_edges

if TYPE_CHECKING:
    from ..setup_kernels import Corners


def couplings(kind: ElementKind) -> tuple[np.ndarray, np.ndarray, bool]:
    """The element edges both ways, for the compiled assembly (``setup_kernels.coupling_matrix``):
    a graph Laplacian, every distinct neighbour once."""
    pairs = np.concatenate([kind.edges, kind.edges[:, ::-1]])
    return pairs, -np.ones(len(pairs)), True


def system_matrix(elements: np.ndarray, kind: ElementKind, n_points: int,
                  corners: Corners | None = None, ball: np.ndarray | None = None) -> sp.csr_matrix:
    """Graph Laplacian of the unique element edges (diagonals of faces are not edges); on large
    meshes with numba assembled per node from its corners (``corners``, made here if not given)
    by a compiled pass (the same matrix, no edge sort)."""
    if corners is None:
        corners = compiled_corners(elements, n_points)
    if corners is not None:
        from ..setup_kernels import coupling_matrix

        return coupling_matrix(corners, *couplings(kind), ball)
    edges = unique_edges(elements, kind)
    # edges come sorted by (a, b) with a < b: they already are the upper triangle in CSR order
    indptr = np.zeros(n_points + 1, dtype=np.int64)
    np.cumsum(np.bincount(edges[:, 0], minlength=n_points), out=indptr[1:])
    upper = sp.csr_matrix((np.ones(len(edges)), edges[:, 1], indptr), shape=(n_points, n_points))
    adjacency = (upper + upper.T).tocsr()
    degree = np.asarray(adjacency.sum(axis=1)).ravel()
    return (sp.diags(degree, format="csr") - adjacency).tocsr()
