"""The linear smoothers, one module each, all with one signature.

Each module provides ``system_matrix(elements, kind, n_points, corners=None, ball=None) ->
csr_matrix`` (``corners``: the compiled setup's ``setup_kernels.Corners``, if made; ``ball``: the
nodes whose elements make a ball around them, the free ones, which spares it a pass:
``setup_kernels.coupling_matrix``): the symmetric
positive semi-definite matrix ``A`` of the quadratic energy the smoother minimises, and
``couplings(kind) -> (pairs, weights, laplacian)``: the same matrix as local corner couplings,
from which the compiled setup assembles it (``setup_kernels.coupling_matrix``) or writes the
compiled sweep's rows without it (``setup_kernels.sweep_rows``). The local update
of a node (its exact minimiser with the others fixed) is then ``p* = p - (A x)_p / A_pp``, which the
shared driver (``driver.py``) applies as Gauss-Seidel sweeps or solves for exactly.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, Protocol

import numpy as np
import scipy.sparse as sp

from ..cells import ElementKind
from . import laplace, parallelogram

if TYPE_CHECKING:
    from ..setup_kernels import Corners


class SystemBuilder(Protocol):
    def __call__(self, elements: np.ndarray, kind: ElementKind, n_points: int,
                 corners: Corners | None = None, ball: np.ndarray | None = None
                 ) -> sp.csr_matrix: ...


METHODS: dict[str, SystemBuilder] = {
    "laplace": laplace.system_matrix,
    "parallelogram": parallelogram.system_matrix,
}
COUPLINGS: dict[str, Callable[[ElementKind], tuple[np.ndarray, np.ndarray, bool]]] = {
    "laplace": laplace.couplings,
    "parallelogram": parallelogram.couplings,
}
