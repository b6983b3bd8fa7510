"""Laplacian smoothing: every free node moves to the mean of its edge-connected neighbours.

Energy: the sum over the mesh's unique edges of the squared edge vector; its matrix is the graph
Laplacian ``L = Deg - Adj``, and the local minimiser is the neighbour mean.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from ..cells import ElementKind
from ..topology import unique_edges


def system_matrix(elements: np.ndarray, kind: ElementKind, n_points: int) -> sp.csr_matrix:
    """Graph Laplacian of the unique element edges (diagonals of faces are not edges)."""
    edges = unique_edges(elements, kind)
    rows = np.concatenate([edges[:, 0], edges[:, 1]])
    cols = np.concatenate([edges[:, 1], edges[:, 0]])
    adjacency = sp.csr_matrix(
        (np.ones(len(rows)), (rows, cols)), shape=(n_points, n_points)
    )
    degree = np.asarray(adjacency.sum(axis=1)).ravel()
    return (sp.diags(degree) - adjacency).tocsr()
