"""Arithmetic written once for two ways of running it: numpy over all elements, numba per element.

A formula function takes node coordinates ``p`` indexed ``p[node, axis]``: either an
``(n_nodes, 3, n_elements)`` array, so ``p[k, d]`` is one row of values and every operation below is
a numpy operation over all elements, or (compiled by numba, ``kernels.py``) one element's
``(n_nodes, 3)`` array, so ``p[k, d]`` is a float. Only operators and numpy ufuncs that mean the
same on arrays and on scalars are used; ``select`` stands for ``np.where`` (numba's ``np.where`` of
scalars makes an array, so ``kernels.py`` gives it a scalar body). Vectors are 3-tuples. Numpy
callers run the formulas under ``np.errstate(all="ignore")``: the guards select around divisions
by zero, as numba's numpy error model does.
"""

from __future__ import annotations

import numpy as np

DBL_MAX = 1e30
DBL_MIN = 1e-30


def select(condition, if_true, if_false):
    """``if_true`` where ``condition`` holds, else ``if_false`` (``np.where``)."""
    return np.where(condition, if_true, if_false)


def every(condition) -> bool:
    """Whether ``condition`` holds for every element (numpy; compiled, for the one element)."""
    return bool(np.all(condition))


def vec(p, k):
    """Node ``k`` as a 3-vector."""
    return (p[k, 0], p[k, 1], p[k, 2])


def sub(a, b):
    return (a[0] - b[0], a[1] - b[1], a[2] - b[2])


def edge(p, i, j):
    """The vector from node ``i`` to node ``j``."""
    return (p[j, 0] - p[i, 0], p[j, 1] - p[i, 1], p[j, 2] - p[i, 2])


def dot(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def cross(a, b):
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def norm(a):
    return np.sqrt(dot(a, a))


def clamp(value):
    """Verdict's final clamp to [-DBL_MAX, DBL_MAX]; like its ``fmax`` a NaN becomes -DBL_MAX."""
    return select(value > 0, np.fmin(value, DBL_MAX), np.fmax(value, -DBL_MAX))


def face_parallelogram(p, a, b, c, d):
    """The parallelogram measure of the quad face (a, b, c, d): ``||v_a - v_b + v_c - v_d||`` (twice
    the distance between the diagonal midpoints; 0 for a parallelogram) and that length over half
    the perimeter, clipped to [0, 1] (1 for a face of zero perimeter: worst)."""
    length = norm((p[a, 0] - p[b, 0] + p[c, 0] - p[d, 0], p[a, 1] - p[b, 1] + p[c, 1] - p[d, 1],
                   p[a, 2] - p[b, 2] + p[c, 2] - p[d, 2]))
    perimeter = norm(edge(p, a, b)) + norm(edge(p, b, c)) + norm(edge(p, c, d)) + norm(edge(p, d, a))
    ok = perimeter > DBL_MIN
    ratio = select(ok, length / select(ok, 0.5 * perimeter, 1.0), 1.0)
    return length, np.minimum(np.maximum(ratio, 0.0), 1.0)


# VTK 9.7's Verdict measures a hex (and a quad's scaled Jacobian) in units of its bounding box
# diagonal before its guards, where that diagonal is at least SCALE_MIN (found by disassembling its
# library and bisecting each threshold: a 1 x 1 x 5e-8 hex has scaled Jacobian 1e30 there, at any
# size; plain Verdict's guards are absolute, 1e-30)
SCALE_MIN = 10 * np.finfo(float).eps


def box_scale(p, n_nodes):
    """The diagonal of the element's bounding box, or 1 where it is below ``SCALE_MIN``: the unit
    the guards measure in."""
    total = 0.0 * p[0, 0]
    for d in range(3):
        low, high = p[0, d], p[0, d]
        for k in range(1, n_nodes):
            low, high = np.minimum(low, p[k, d]), np.maximum(high, p[k, d])
        total = total + (high - low) * (high - low)
    diagonal = np.sqrt(total)
    return select(diagonal >= SCALE_MIN, diagonal, 1.0)


def nodes_first(xyz: np.ndarray) -> np.ndarray:
    """``(n, nodes, 3)`` element coordinates as the ``(nodes, 3, n)`` array the formulas index."""
    return np.ascontiguousarray(np.moveaxis(xyz, 0, -1))


FORMULAS = (select, every, vec, sub, edge, dot, cross, norm, clamp, face_parallelogram, box_scale)
