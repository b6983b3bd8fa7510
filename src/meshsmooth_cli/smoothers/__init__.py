"""The linear smoothers, one module each, all with one signature.

Each module provides ``system_matrix(elements, kind, n_points) -> csr_matrix``: the symmetric
positive semi-definite matrix ``A`` of the quadratic energy the smoother minimises. The local update
of a node (its exact minimiser with the others fixed) is then ``p* = p - (A x)_p / A_pp``, which the
shared driver (``driver.py``) applies as Gauss-Seidel sweeps or solves for exactly.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import scipy.sparse as sp

from ..cells import ElementKind
from . import laplace, parallelogram

SystemBuilder = Callable[[np.ndarray, ElementKind, int], sp.csr_matrix]

METHODS: dict[str, SystemBuilder] = {
    "laplace": laplace.system_matrix,
    "parallelogram": parallelogram.system_matrix,
}
