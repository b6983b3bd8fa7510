"""Structured grids: transfinite interpolation (TFI) of four boundary curves and boxes of hexes.

Used by the shipped sample meshes, the tests and the benchmark. Node (i, j[, k]) has index
``i + nx * (j + ny * k)``; elements follow the node order of ``cells.py``.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

Curve = Callable[[np.ndarray], np.ndarray]  # s in [0, 1] -> (len(s), 2) points


def quad_connectivity(nx: int, ny: int) -> np.ndarray:
    """Counter-clockwise quads of an nx x ny node grid, shape ((nx-1)(ny-1), 4)."""
    i, j = np.meshgrid(np.arange(nx - 1), np.arange(ny - 1), indexing="xy")
    n0 = (i + nx * j).ravel()
    return np.stack([n0, n0 + 1, n0 + 1 + nx, n0 + nx], axis=1)


def hex_connectivity(nx: int, ny: int, nz: int) -> np.ndarray:
    """Positive hexes of an nx x ny x nz node grid, shape ((nx-1)(ny-1)(nz-1), 8)."""
    k, j, i = np.meshgrid(np.arange(nz - 1), np.arange(ny - 1), np.arange(nx - 1), indexing="ij")
    n0 = (i + nx * (j + ny * k)).ravel()
    layer = nx * ny
    bottom = np.stack([n0, n0 + 1, n0 + 1 + nx, n0 + nx], axis=1)
    return np.concatenate([bottom, bottom + layer], axis=1)


def tfi(bottom: Curve, right: Curve, top: Curve, left: Curve, nx: int, ny: int) -> np.ndarray:
    """Discrete TFI with uniform parameters; curves run bottom/top left to right, left/right
    bottom to top, and meet at the corners. Returns (nx * ny, 3) points with z = 0."""
    s = np.linspace(0.0, 1.0, nx)
    t = np.linspace(0.0, 1.0, ny)
    b, tp = bottom(s), top(s)
    lf, rt = left(t), right(t)
    S, T = np.meshgrid(s, t, indexing="xy")  # (ny, nx)
    S, T = S[..., None], T[..., None]
    c00, c10, c01, c11 = b[0], b[-1], tp[0], tp[-1]
    xy = ((1 - T) * b[None] + T * tp[None] + (1 - S) * lf[:, None] + S * rt[:, None]
          - ((1 - S) * (1 - T) * c00 + S * (1 - T) * c10 + (1 - S) * T * c01 + S * T * c11))
    points = np.zeros((nx * ny, 3))
    points[:, :2] = xy.reshape(-1, 2)
    return points


def line(p0: tuple[float, float], p1: tuple[float, float]) -> Curve:
    """The straight segment from p0 to p1."""
    a, b = np.asarray(p0, float), np.asarray(p1, float)
    return lambda s: a + np.asarray(s)[:, None] * (b - a)


def spike_bottom(width: float, height: float, centre: float = 0.5,
                 length: float = 2.0) -> Curve:
    """A straight bottom side from (0, 0) to (length, 0) with a triangular spike into the domain."""
    def curve(s: np.ndarray) -> np.ndarray:
        x = np.asarray(s) * length
        y = height * np.clip(1.0 - np.abs(x - centre * length) / width, 0.0, None)
        return np.stack([x, y], axis=1)
    return curve


def spike_domain(nx: int = 41, ny: int = 21, width: float = 0.2,
                 height: float = 0.7) -> tuple[np.ndarray, np.ndarray]:
    """The paper-like non-convex TFI grid: a 2 x 1 rectangle whose bottom has a spike."""
    points = tfi(spike_bottom(width, height), line((2, 0), (2, 1)), line((0, 1), (2, 1)),
                 line((0, 0), (0, 1)), nx, ny)
    return points, quad_connectivity(nx, ny)


def rectangle(nx: int, ny: int, size: tuple[float, float] = (1.0, 1.0)
              ) -> tuple[np.ndarray, np.ndarray]:
    """A uniform nx x ny node grid of quads on [0, w] x [0, h]."""
    w, h = size
    points = tfi(line((0, 0), (w, 0)), line((w, 0), (w, h)), line((0, h), (w, h)),
                 line((0, 0), (0, h)), nx, ny)
    return points, quad_connectivity(nx, ny)


def box(nx: int, ny: int, nz: int, size: tuple[float, float, float] = (1.0, 1.0, 1.0)
        ) -> tuple[np.ndarray, np.ndarray]:
    """A uniform box of hexes."""
    axes = [np.linspace(0.0, L, n) for L, n in zip(size, (nx, ny, nz), strict=True)]
    z, y, x = np.meshgrid(axes[2], axes[1], axes[0], indexing="ij")
    points = np.stack([x.ravel(), y.ravel(), z.ravel()], axis=1)
    return points, hex_connectivity(nx, ny, nz)
