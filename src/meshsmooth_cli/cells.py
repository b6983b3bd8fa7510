"""Reference tables of the elements meshsmooth smooths.

Node order is the one meshio, VTK and Gmsh share (one convention, written down once here):

- quad ``(0, 1, 2, 3)`` runs around the element; counter-clockwise seen from +z is positive.
- hexahedron ``(0 .. 7)``: ``0-3`` the bottom face, ``4-7`` the top face, node ``4 + i`` above node ``i``;
  positive when the bottom face is counter-clockwise seen from the top.

Everything else (edge lists, face lists, corner triples) is derived from these tables.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class ElementKind:
    """One element type: its meshio name, dimension, edges, quad faces and corner triples."""

    name: str
    dim: int
    n_nodes: int
    edges: np.ndarray  # (n_edges, 2) local node pairs
    faces: np.ndarray  # (n_faces, 4) local quad faces, outward, cyclic
    corners: np.ndarray  # (n_nodes, dim + 1): corner node followed by its dim neighbours, right-handed
    mirror: np.ndarray  # the node order of the same element with the opposite orientation
    reference: np.ndarray  # (n_nodes, dim) the reference element's node coordinates, 0 or 1
    # (rotations, n_nodes): the node orders of the same element, turned (mirror images excluded)
    rotations: np.ndarray = field(init=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "rotations", _rotations(self.reference))


def _rotations(reference: np.ndarray) -> np.ndarray:
    """The node permutations of the reference element's rotations (signed axis permutations of
    determinant 1 about its centre): 4 for a quad, 24 for a hexahedron."""
    centred = 2 * reference - 1
    dim = reference.shape[1]
    found = []
    for axes in itertools.permutations(range(dim)):
        for signs in itertools.product((1, -1), repeat=dim):
            turn = np.zeros((dim, dim))
            turn[range(dim), axes] = signs
            if np.linalg.det(turn) > 0:
                moved = centred @ turn.T
                found.append([int(np.flatnonzero((centred == row).all(axis=1))[0]) for row in moved])
    return np.array(sorted(found))


QUAD = ElementKind(
    name="quad",
    dim=2,
    n_nodes=4,
    edges=np.array([[0, 1], [1, 2], [2, 3], [3, 0]]),
    faces=np.array([[0, 1, 2, 3]]),
    # corner i: (v_i, v_{i+1}, v_{i-1}); cross(v_{i+1}-v_i, v_{i-1}-v_i) > 0 for a ccw quad
    corners=np.array([[0, 1, 3], [1, 2, 0], [2, 3, 1], [3, 0, 2]]),
    mirror=np.array([0, 3, 2, 1]),
    reference=np.array([[0, 0], [1, 0], [1, 1], [0, 1]]),
)

HEXAHEDRON = ElementKind(
    name="hexahedron",
    dim=3,
    n_nodes=8,
    edges=np.array(
        [[0, 1], [1, 2], [2, 3], [3, 0], [4, 5], [5, 6], [6, 7], [7, 4], [0, 4], [1, 5], [2, 6], [3, 7]]
    ),
    faces=np.array(
        [[0, 3, 2, 1], [4, 5, 6, 7], [0, 1, 5, 4], [1, 2, 6, 5], [2, 3, 7, 6], [3, 0, 4, 7]]
    ),
    # corner i: (v_i, e1, e2, e3) with det[e1 - v_i, e2 - v_i, e3 - v_i] > 0 for a positive hex
    corners=np.array(
        [
            [0, 1, 3, 4],
            [1, 2, 0, 5],
            [2, 3, 1, 6],
            [3, 0, 2, 7],
            [4, 7, 5, 0],
            [5, 4, 6, 1],
            [6, 5, 7, 2],
            [7, 6, 4, 3],
        ]
    ),
    mirror=np.array([4, 5, 6, 7, 0, 1, 2, 3]),
    reference=np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0],
                        [0, 0, 1], [1, 0, 1], [1, 1, 1], [0, 1, 1]]),
)


