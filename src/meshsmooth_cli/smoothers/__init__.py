"""The linear smoothers, one module each, all with one signature.

Each module provides ``system_matrix(elements, kind, n_points, corners=None) -> csr_matrix``
(``corners``: the compiled setup's ``setup_kernels.Corners``, if made): the symmetric
positive semi-definite matrix ``A`` of the quadratic energy the smoother minimises. The local update
of a node (its exact minimiser with the others fixed) is then ``p* = p - (A x)_p / A_pp``, which the
shared driver (``driver.py``) applies as Gauss-Seidel sweeps or solves for exactly.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Protocol

import numpy as np
import scipy.sparse as sp

from ..cells import ElementKind
from . import laplace, parallelogram

if TYPE_CHECKING:
    from ..setup_kernels import Corners


class SystemBuilder(Protocol):
    def __call__(self, elements: np.ndarray, kind: ElementKind, n_points: int,
                 corners: Corners | None = None) -> sp.csr_matrix: ...


METHODS: dict[str, SystemBuilder] = {
    "laplace": laplace.system_matrix,
    "parallelogram": parallelogram.system_matrix,
}
