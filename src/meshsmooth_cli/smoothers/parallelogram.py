"""Parallelogram smoothing (Khattri), corrected as in shared/docs/parallelogram-math.md.

Energy: ``f = sum over elements, sum over their quad faces F of ||v1 - v2 + v3 - v4||^2`` (the
squared parallelogram measure, times 4). With ``B`` the face-by-node matrix of entries
``+1, -1, +1, -1``, ``f = ||B x||^2`` and the matrix is ``A = B^T B``. The local minimiser of node p is
the mean over its faces F of ``a_F + b_F - c_F`` (its two face neighbours minus the opposite node):
edges/2 - corners/4 on a structured quad grid, faces/3 - edge-diagonals/12 on a hex grid. The
paper's equations (5) and (8) print other weights; they are wrong.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
import scipy.sparse as sp

from ..cells import ElementKind
from ..topology import compiled_corners

if TYPE_CHECKING:
    from ..setup_kernels import Corners

_SIGNS = np.array([1, -1, 1, -1])


def face_matrix(
    elements: np.ndarray, kind: ElementKind, n_points: int, dtype: type = np.float64
) -> sp.csr_matrix:
    """``B``: one row per element face (interior faces once per element), +1 -1 +1 -1; built
    directly in CSR form (every row holds four entries)."""
    face_nodes = elements[:, kind.faces].reshape(-1, 4)
    indptr = np.arange(0, 4 * len(face_nodes) + 1, 4, dtype=np.int64)
    data = np.tile(_SIGNS.astype(dtype), len(face_nodes))
    return sp.csr_matrix((data, face_nodes.ravel(), indptr), shape=(len(face_nodes), n_points))


def system_matrix(elements: np.ndarray, kind: ElementKind, n_points: int,
                  corners: Corners | None = None, ball: np.ndarray | None = None) -> sp.csr_matrix:
    """``A = B^T B``: its diagonal counts the faces at a node; off-diagonal -1 per face for the two
    face neighbours, +1 per face for the opposite node. The product runs in integers (exact, and
    a third of the memory traffic of floats). On large meshes with numba the same matrix is
    assembled per node from its corners (``corners``, made here if not given) by a compiled pass
    instead (no sparse product)."""
    if corners is None:
        corners = compiled_corners(elements, n_points)
    if corners is not None:
        from ..setup_kernels import coupling_matrix

        return coupling_matrix(corners, *couplings(kind), ball)
    b = face_matrix(elements, kind, n_points, np.int32)
    a = (b.T.tocsr() @ b).tocsr()
    a.eliminate_zeros()
    return a.astype(np.float64)


def couplings(kind: ElementKind) -> tuple[np.ndarray, np.ndarray, bool]:
    """Every (corner, corner) pair of each quad face with its entry ``s_i s_j`` in ``B^T B``, for
    the compiled assembly (``setup_kernels.coupling_matrix``); not a graph Laplacian."""
    faces = kind.faces
    i, j = np.meshgrid(np.arange(4), np.arange(4), indexing="ij")
    pairs = np.stack([faces[:, i.ravel()], faces[:, j.ravel()]], axis=-1).reshape(-1, 2)
    weights = np.tile((_SIGNS[i] * _SIGNS[j]).ravel(), len(faces))
    return pairs, weights, False
