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

Most hexes of a real mesh are valid with room to spare, which a cheaper test proves first
(``_surely_valid``, 99.8% of a 100k-hex Gmsh mesh): only the others get their coefficients.

The control net converges quadratically to the polynomial, so only the cubes near a dip survive a
few levels. Cubes still undecided after ``MAX_DEPTH`` levels (or elements that keep more than
``MAX_CELLS`` of them) have a determinant within round-off of zero over a region 1/4096 of the
element wide: they count as invalid (a determinant that touches zero is not positive).

The coefficients and the first decision are formulas in the sense of ``formulas.py`` (numpy over
all elements, or compiled per element); only the rare undecided elements are subdivided, with numpy.
"""

from __future__ import annotations

import numpy as np

from .formulas import cross, dot, edge, every, nodes_first, select

# the edges along u, v and w (each column of J is a bilinear mix of one direction's four edges)
_EDGES = (((0, 1), (3, 2), (4, 5), (7, 6)), ((0, 3), (1, 2), (4, 7), (5, 6)),
          ((0, 4), (1, 5), (3, 7), (2, 6)))
SURE_MARGIN = 0.9  # of the bound below: rounding needs far less
MAX_DEPTH = 12
MAX_CELLS = 4096  # undecided sub-cubes one element may keep per level

# de Casteljau at t = 1/2: coefficients of the left and right halves of a quadratic
_HALVES = np.array([[[1.0, 0.0, 0.0], [0.5, 0.5, 0.0], [0.25, 0.5, 0.25]],
                    [[0.25, 0.5, 0.25], [0.0, 0.5, 0.5], [0.0, 0.0, 1.0]]])
# sub-cube (x, y, z) of a split: the 27 x 27 block of kron over the three axes of the halves
_SPLIT = np.concatenate([np.kron(np.kron(_HALVES[x], _HALVES[y]), _HALVES[z])
                         for x in (0, 1) for y in (0, 1) for z in (0, 1)])  # (216, 27)
_CORNERS = np.ravel_multi_index(np.meshgrid([0, 2], [0, 2], [0, 2], indexing="ij"),
                                (3, 3, 3)).ravel()
VALID, INVALID, UNDECIDED = 0, 1, 2


def _half(a, b):
    return ((a[0] + b[0]) * 0.5, (a[1] + b[1]) * 0.5, (a[2] + b[2]) * 0.5)


def _grid(e00, e10, e01, e11):
    """A bilinear vector field from its corner values ``e_st``, sampled at s, t in {0, 1/2, 1}:
    ``grid[t][s]``."""
    low = (e00, _half(e00, e10), e10)
    high = (e01, _half(e01, e11), e11)
    return (low, (_half(low[0], high[0]), _half(low[1], high[1]), _half(low[2], high[2])), high)


def _coefficients(p, c):
    """Fill ``c[9 i + 3 j + k]`` with the Bernstein coefficients of ``det J``: the determinant at
    the 27 points (u, v, w) = (i, j, k) / 2, then per axis the quadratic's middle coefficient
    ``2 f(1/2) - (f(0) + f(1)) / 2``."""
    # d/du is bilinear in (v, w), d/dv in (u, w), d/dw in (u, v): grids [w][v], [w][u], [v][u]
    du = _grid(edge(p, 0, 1), edge(p, 3, 2), edge(p, 4, 5), edge(p, 7, 6))
    dv = _grid(edge(p, 0, 3), edge(p, 1, 2), edge(p, 4, 7), edge(p, 5, 6))
    dw = _grid(edge(p, 0, 4), edge(p, 1, 5), edge(p, 3, 7), edge(p, 2, 6))
    for i in range(3):
        for j in range(3):
            for k in range(3):
                c[9 * i + 3 * j + k] = dot(du[k][j], cross(dv[k][i], dw[j][i]))
    for stride in (1, 3, 9):  # one axis after the other: k, j, i
        for line in range(9):
            start = line % stride + (line // stride) * 3 * stride
            c[start + stride] = 2.0 * c[start + stride] - 0.5 * (c[start] + c[start + 2 * stride])


def _column(p, edges):
    """The mean of four edges (a column of J at the centre) and the largest squared distance of
    an edge from it."""
    e0, e1 = edge(p, edges[0][0], edges[0][1]), edge(p, edges[1][0], edges[1][1])
    e2, e3 = edge(p, edges[2][0], edges[2][1]), edge(p, edges[3][0], edges[3][1])
    mean = ((e0[0] + e1[0] + e2[0] + e3[0]) * 0.25, (e0[1] + e1[1] + e2[1] + e3[1]) * 0.25,
            (e0[2] + e1[2] + e2[2] + e3[2]) * 0.25)
    spread = np.maximum(np.maximum(_squared_distance(e0, mean), _squared_distance(e1, mean)),
                        np.maximum(_squared_distance(e2, mean), _squared_distance(e3, mean)))
    return mean, spread


def _squared_distance(a, b):
    return (a[0] - b[0]) ** 2 + (a[1] - b[1]) ** 2 + (a[2] - b[2]) ** 2


def _surely_valid(p):
    """Whether ``det J > 0`` on the whole hex, proved without the coefficients. Each column of J
    is a convex mix of four edges, so J = A + E with A the centre Jacobian and |E|_F at most
    R = sqrt(r_u^2 + r_v^2 + r_w^2) (r: the largest distance of an edge from its column of A).
    A's smallest singular value is at least det A / |adj A|_F, so no J is singular when R is
    below that: det J keeps the sign of det A > 0 all over the cube."""
    (a, ra), (b, rb), (c, rc) = _column(p, _EDGES[0]), _column(p, _EDGES[1]), _column(p, _EDGES[2])
    ab, bc, ca = cross(a, b), cross(b, c), cross(c, a)
    det = dot(a, bc)
    adjugate = dot(ab, ab) + dot(bc, bc) + dot(ca, ca)
    bound = SURE_MARGIN * det
    return (det > 0) & ((ra + rb + rc) * adjugate < bound * bound)


def validity(p, c, inverted):
    """``INVALID`` for elements ``inverted``; ``VALID`` where ``_surely_valid``; else ``INVALID``
    with a corner coefficient <= 0, ``VALID`` when every coefficient is positive, ``UNDECIDED``
    otherwise (``c``: scratch for the coefficients, computed only when some element needs them)."""
    sure = _surely_valid(p)
    if every(sure):  # compiled, per element: most skip the 27 coefficients
        return select(inverted, INVALID, VALID)
    _coefficients(p, c)
    corner_min, smallest = c[0], c[0]
    for i in range(1, 27):
        smallest = np.minimum(smallest, c[i])
    for i in (2, 6, 8, 18, 20, 24, 26):
        corner_min = np.minimum(corner_min, c[i])
    decided = select(corner_min <= 0, INVALID, select(smallest > 0, VALID, UNDECIDED))
    return select(inverted, INVALID, select(sure, VALID, decided))


FORMULAS = (_half, _grid, _coefficients, _column, _squared_distance, _surely_valid, validity)


def determinant_coefficients(xyz: np.ndarray) -> np.ndarray:
    """The 27 Bernstein coefficients of ``det J`` of each hex, shape (n, 27), index
    ``9 i + 3 j + k`` for the power pattern (i, j, k) in (u, v, w)."""
    c = np.empty((27, len(xyz)))
    _coefficients(nodes_first(xyz), c)
    return c.T


def _split(cells: np.ndarray) -> np.ndarray:
    """The coefficients of the 8 half-size sub-cubes of each cube, shape (8 m, 27)."""
    return (cells @ _SPLIT.T).reshape(-1, 27)


def _corner_min(cells: np.ndarray) -> np.ndarray:
    return cells[:, _CORNERS].min(axis=1)


def invalid(xyz: np.ndarray) -> np.ndarray:
    """Whether ``det J <= 0`` somewhere in each trilinear hex (corners included), shape (n,)."""
    return refine(determinant_coefficients(xyz))


def refine(coefficients: np.ndarray) -> np.ndarray:
    """Decide validity from the (n, 27) coefficients: only elements whose coefficients do not
    decide are subdivided, vectorised over all undecided sub-cubes of all elements at once, level
    by level. True where the hex is invalid."""
    bad = _corner_min(coefficients) <= 0
    open_ = ~bad & (coefficients.min(axis=1) <= 0)
    cells, owner = coefficients[open_], np.flatnonzero(open_)
    for _ in range(MAX_DEPTH):
        if not len(cells):
            break
        cells, owner = _split(cells), np.repeat(owner, 8)
        bad[owner[_corner_min(cells) <= 0]] = True
        keep = (cells.min(axis=1) <= 0) & ~bad[owner]
        cells, owner = cells[keep], owner[keep]
        crowded = np.bincount(owner, minlength=len(coefficients)) > MAX_CELLS
        if crowded.any():
            bad |= crowded
            keep = ~crowded[owner]
            cells, owner = cells[keep], owner[keep]
    bad[owner] = True  # still undecided: the determinant touches zero within round-off
    return bad
