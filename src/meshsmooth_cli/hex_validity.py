"""Exact validity of trilinear hexahedra from the Bernstein coefficients of the Jacobian determinant.

Positive corner Jacobians do not prove a hex valid: ``det J(u, v, w)`` of the trilinear map is a
polynomial of degree 2 in each of ``u, v, w`` on the reference cube ``[0, 1]^3``, and it can dip
below zero inside. Written in the tensor-product Bernstein basis its 27 coefficients bound it: the
determinant is at least the smallest coefficient and at most the largest, and the 8 corner
coefficients are the corner values. So per (sub)cube:

- every coefficient > 0: the determinant is positive there;
- a corner coefficient <= 0: the determinant is <= 0 at that point, the hex is invalid;
- otherwise the coefficients do not decide: split the cube in 8 (de Casteljau at 1/2 along each
  axis, which gives the coefficients of the halves exactly) and look again.

The control net converges quadratically to the polynomial, so only the cubes near a dip survive a
few levels. Cubes still undecided after ``MAX_DEPTH`` levels (or elements that keep more than
``MAX_CELLS`` of them) have a determinant within round-off of zero over a region 1/4096 of the
element wide: they count as invalid (a determinant that touches zero is not positive).
"""

from __future__ import annotations

import numpy as np

from .quad_metrics import cross

MAX_DEPTH = 12
MAX_CELLS = 4096  # undecided sub-cubes one element may keep per level

# reference coordinates of the nodes (VTK order) and the 3 sample positions per axis
_REFERENCE = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0],
                       [0, 0, 1], [1, 0, 1], [1, 1, 1], [0, 1, 1]], float)
_SAMPLES = np.array([0.0, 0.5, 1.0])
# Bernstein coefficients of a quadratic from its values at 0, 1/2, 1
_FROM_VALUES = np.array([[1.0, 0.0, 0.0], [-0.5, 2.0, -0.5], [0.0, 0.0, 1.0]])
# de Casteljau at t = 1/2: coefficients of the left and right halves of a quadratic
_HALVES = np.array([[[1.0, 0.0, 0.0], [0.5, 0.5, 0.0], [0.25, 0.5, 0.25]],
                    [[0.25, 0.5, 0.25], [0.0, 0.5, 0.5], [0.0, 0.0, 1.0]]])


def _shape_derivatives() -> np.ndarray:
    """d N_k / d (u, v, w) of the 8 trilinear shape functions at the 27 sample points, (27, 3, 8)."""
    u, v, w = (g.ravel() for g in np.meshgrid(_SAMPLES, _SAMPLES, _SAMPLES, indexing="ij"))
    points = np.stack([u, v, w], axis=1)  # (27, 3)
    # N_k = prod_d (r_kd t_d + (1 - r_kd)(1 - t_d)); each factor and its derivative
    factor = np.where(_REFERENCE[None] == 1, points[:, None, :], 1 - points[:, None, :])
    slope = np.where(_REFERENCE == 1, 1.0, -1.0)[None].repeat(len(points), axis=0)
    result = np.empty((len(points), 3, 8))
    for d in range(3):
        others = [e for e in range(3) if e != d]
        result[:, d] = slope[:, :, d] * factor[:, :, others[0]] * factor[:, :, others[1]]
    return result


def _kron3(a: np.ndarray) -> np.ndarray:
    return np.kron(np.kron(a, a), a)


# everything below is one matrix product per step, on flattened (u, v, w) coefficient arrays
_DERIVATIVES = _shape_derivatives().reshape(-1, 8)  # (81, 8): rows (point, direction)
_TO_BERNSTEIN = _kron3(_FROM_VALUES)  # (27, 27)
# sub-cube (x, y, z) of a split: the 27 x 27 block of kron over the three axes of the halves
_SPLIT = np.concatenate([np.kron(np.kron(_HALVES[x], _HALVES[y]), _HALVES[z])
                         for x in (0, 1) for y in (0, 1) for z in (0, 1)])  # (216, 27)
_CORNERS = np.ravel_multi_index(np.meshgrid([0, 2], [0, 2], [0, 2], indexing="ij"),
                                (3, 3, 3)).ravel()


def determinant_coefficients(xyz: np.ndarray) -> np.ndarray:
    """The 27 Bernstein coefficients of ``det J`` of each hex, shape (n, 27), index
    ``9 i + 3 j + k`` for the power pattern (i, j, k) in (u, v, w)."""
    jac = (_DERIVATIVES @ xyz).reshape(len(xyz), 27, 3, 3)  # rows d/du, d/dv, d/dw
    det = (jac[..., 0, :] * cross(jac[..., 1, :], jac[..., 2, :])).sum(axis=-1)
    return det @ _TO_BERNSTEIN.T


def _split(cells: np.ndarray) -> np.ndarray:
    """The coefficients of the 8 half-size sub-cubes of each cube, shape (8 m, 27)."""
    return (cells @ _SPLIT.T).reshape(-1, 27)


def _corner_min(cells: np.ndarray) -> np.ndarray:
    return cells[:, _CORNERS].min(axis=1)


def _coefficient_min(cells: np.ndarray) -> np.ndarray:
    return cells.min(axis=1)


def invalid(xyz: np.ndarray) -> np.ndarray:
    """Whether ``det J <= 0`` somewhere in each trilinear hex (corners included), shape (n,).

    Only elements whose coefficients do not decide are subdivided; the work is vectorised over
    all undecided sub-cubes of all elements at once, level by level.
    """
    coefficients = determinant_coefficients(xyz)
    bad = _corner_min(coefficients) <= 0
    open_ = ~bad & (_coefficient_min(coefficients) <= 0)
    cells, owner = coefficients[open_], np.flatnonzero(open_)
    for _ in range(MAX_DEPTH):
        if not len(cells):
            break
        cells, owner = _split(cells), np.repeat(owner, 8)
        bad[owner[_corner_min(cells) <= 0]] = True
        keep = (_coefficient_min(cells) <= 0) & ~bad[owner]
        cells, owner = cells[keep], owner[keep]
        crowded = np.bincount(owner, minlength=len(xyz)) > MAX_CELLS
        if crowded.any():
            bad |= crowded
            keep = ~crowded[owner]
            cells, owner = cells[keep], owner[keep]
    bad[owner] = True  # still undecided: the determinant touches zero within round-off
    return bad
