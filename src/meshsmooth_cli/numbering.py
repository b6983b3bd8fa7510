"""The mesh renumbered for memory locality, and mapped back.

The compiled setup and sweeps read the arrays of a node's neighbours and elements. In a generator's
numbering these lie far apart in memory (in Gmsh's 203k-quad mesh, a quad's elements around a node
are 19,000 places apart on average, 140 after renumbering), so the linear smoothers run on a
breadth-first numbering of the nodes and elements where the file's is not as local, and return
the points in the file's order: the numbering is the user's. Measured on that mesh: the
parallelogram setup 123-145 ms in the file's order, 85-115 ms renumbered (the renumbering
included); whole ``-m parallelogram`` runs on 15%-perturbed and 512k-hex Gmsh meshes 0.2-0.4 s
faster. ``auto`` keeps the file's numbering: its whole runs were no faster renumbered (within the
noise of 4-5 s), and the copies added 21 MB (0.1 KB an element) to its peak, the barrier stage.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from .cells import ElementKind
from .preload import compiled_wanted
from .topology import compiled_corners

if TYPE_CHECKING:
    from .setup_kernels import Corners

# The file's numbering is kept when its element edges join nodes at most this many times as far
# apart (mean index distance over the edges of this many sampled elements) as the breadth-first
# one's, or, before that one is made, as the front of a breadth-first search of a compact mesh
# (n^(1/2) nodes for quads, n^(2/3) for hexes): a structured grid's rows are about that local.
LOCAL_ENOUGH = 1.5
SAMPLE = 1 << 14


@dataclass(frozen=True)
class Numbering:
    """A numbering of a mesh: ``nodes[i]`` is the file's index of new node ``i``, and ``table``
    the file's element table in it (its rows reordered too); both None for the file's own
    numbering. ``local``: whether the order is known to be local (the compiled route checks it;
    the numpy route does not look)."""

    nodes: np.ndarray | None = None
    table: np.ndarray | None = None
    local: bool = True

    def mesh(self, points: np.ndarray, elements: np.ndarray, constrained: np.ndarray
             ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The points, element table (``elements`` in the file's numbering) and constrained mask
        in this numbering."""
        if self.nodes is None:
            return points, elements, constrained
        return np.take(points, self.nodes, axis=0), self.table, np.take(constrained, self.nodes)

    def restore(self, points: np.ndarray) -> np.ndarray:
        """Points of this numbering in the file's node order."""
        if self.nodes is None:
            return points
        out = np.empty_like(points)
        out[self.nodes] = points
        return out


def local_numbering(elements: np.ndarray, kind: ElementKind, n_points: int
                    ) -> tuple[Numbering, Corners | None]:
    """Where the setup runs compiled, a local numbering of the mesh: breadth-first, or the file's
    own if that is about as local (then with its corner table, for the setup to reuse, when the
    file's was known to be local without the search). Where the setup runs in numpy (small
    meshes, no numba), the file's numbering, not known to be local."""
    if not compiled_wanted(n_points):
        return Numbering(local=False), None
    if len(elements) == 0:
        return Numbering(), compiled_corners(elements, n_points)
    rows = np.linspace(0, len(elements) - 1, min(len(elements), SAMPLE)).astype(np.int64)
    sample = elements[rows].astype(np.int64)  # signed: the spread takes differences
    file_spread = _spread(sample, kind)
    if file_spread <= LOCAL_ENOUGH * n_points ** ((kind.dim - 1) / kind.dim):
        return Numbering(), compiled_corners(elements, n_points)
    from .setup_kernels import breadth_first

    numbered = breadth_first(elements, n_points)
    if file_spread <= LOCAL_ENOUGH * _spread(numbered.place[sample].astype(np.int64), kind):
        return Numbering(), None  # the setup makes the file's corner table
    return Numbering(numbered.nodes, numbered.table), None


def _spread(elements: np.ndarray, kind: ElementKind) -> float:
    """Mean index distance of the nodes the element edges join."""
    return float(np.mean([np.abs(elements[:, a] - elements[:, b]).mean() for a, b in kind.edges]))
