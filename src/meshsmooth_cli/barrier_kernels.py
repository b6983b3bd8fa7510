"""The corner barrier of ``untangle.py``, compiled (numba, the optional ``fast`` extra).

One pass over the element table computes every corner's edge vectors straight from the node
coordinates and the element's reference size, its energy and its share of the gradient, which is
added to the corner's nodes at once: no sparse edge matrices, no (d, d, corners) temporaries. The
formula is ``Barrier.energy``'s term by term (the same products, the same ``chi`` without
cancellation), so both agree to rounding. ``untangle.barrier(..., compiled=True)`` builds a
``CompiledBarrier``; ``untangle.minimise`` runs on either. This module is imported only then.
"""

from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field

import numba
import numpy as np

from .cells import ElementKind
from .untangle import THETA

# elements per thread at least: below that a thread costs more than the work it takes over
THREAD_MIN_ELEMENTS = 20_000


@numba.njit(cache=True, nogil=True)
def _chi(det, root, eps):  # pragma: no cover - compiled
    """``(D + sqrt(eps^2 + D^2)) / 2`` without the cancellation that makes it 0 for D << -eps."""
    if det >= 0.0:
        return 0.5 * (det + root)
    return eps * eps / (2.0 * (root - det))


@numba.njit(cache=True, nogil=True)
def _energy(local, elements, corners, inv_h, eps, theta, start, stop,
            grad):  # pragma: no cover - compiled
    """Energy of the corners of elements ``start:stop``; adds their gradient to ``grad`` (n, d)
    when it has rows (pass an empty array for the energy alone). Per element its nodes are read
    once (scaled by 1 / h: the products of the sparse edge matrix) and its gradient is summed in
    a small buffer, then added to its nodes once."""
    want = grad.shape[0] > 0
    per, d = elements.shape[1], local.shape[1]
    xe = np.empty((per, d))
    ge = np.zeros((per, d))
    out = np.empty(d * d)
    total_shape = 0.0
    total_size = 0.0
    for el in range(start, stop):
        s = inv_h[el]
        for i in range(per):
            for c in range(d):
                xe[i, c] = s * local[elements[el, i], c]
        for k in range(per):
            if d == 2:
                shape, size = _corner2(xe, corners[k], eps, theta, want, out)
            else:
                shape, size = _corner3(xe, corners[k], eps, theta, want, out)
            total_shape += shape
            total_size += size
            if want:
                p = corners[k, 0]
                for c in range(d):
                    back = 0.0
                    for j in range(d):
                        g = out[c * d + j]
                        ge[corners[k, j + 1], c] += g
                        back += g
                    ge[p, c] -= back
        if want:
            for i in range(per):
                for c in range(d):
                    grad[elements[el, i], c] += ge[i, c] * s
                    ge[i, c] = 0.0
    return (1.0 - theta) * total_shape + theta * total_size


@numba.njit(cache=True, nogil=True, inline="always")
def _corner2(xe, corner, eps, theta, want, out):  # pragma: no cover - compiled
    """(shape term, size term) of one quad corner of the scaled element nodes ``xe``; with
    ``want`` the derivative with respect to component c of edge j in ``out[2 * c + j]``."""
    p, q, r = corner[0], corner[1], corner[2]
    a0 = xe[q, 0] - xe[p, 0]  # component c of edge 0 is a_c, of edge 1 b_c
    a1 = xe[q, 1] - xe[p, 1]
    b0 = xe[r, 0] - xe[p, 0]
    b1 = xe[r, 1] - xe[p, 1]
    det = a0 * b1 + a1 * -b0
    root = np.sqrt(eps * eps + det * det)
    inv_chi = 1.0 / _chi(det, root, eps)
    shape = (a0 * a0 + a1 * a1 + b0 * b0 + b1 * b1) * inv_chi
    size = (det * det + 1.0) * inv_chi
    if want:
        dchi = 1.0 / (inv_chi * root)  # d chi / d det = chi / root
        d_det = ((1.0 - theta) * -1.0 * shape * dchi + theta * (2.0 * det - size * dchi)) * inv_chi
        w = 2.0 * (1.0 - theta) * inv_chi
        out[0] = d_det * b1 + w * a0
        out[1] = d_det * -a1 + w * b0
        out[2] = d_det * -b0 + w * a1
        out[3] = d_det * a0 + w * b1
    return shape, size


@numba.njit(cache=True, nogil=True, inline="always")
def _corner3(xe, corner, eps, theta, want, out):  # pragma: no cover - compiled
    """``_corner2`` for a hex corner: edges a, b, c (the columns), derivative of component i of
    edge j in ``out[3 * i + j]``; d det / d edge_j is the cross product of the other two."""
    p = corner[0]
    a0, a1, a2 = xe[corner[1], 0] - xe[p, 0], xe[corner[1], 1] - xe[p, 1], xe[corner[1], 2] - xe[p, 2]
    b0, b1, b2 = xe[corner[2], 0] - xe[p, 0], xe[corner[2], 1] - xe[p, 1], xe[corner[2], 2] - xe[p, 2]
    c0, c1, c2 = xe[corner[3], 0] - xe[p, 0], xe[corner[3], 1] - xe[p, 1], xe[corner[3], 2] - xe[p, 2]
    bc0, bc1, bc2 = b1 * c2 - b2 * c1, b2 * c0 - b0 * c2, b0 * c1 - b1 * c0
    det = a0 * bc0 + a1 * bc1 + a2 * bc2
    root = np.sqrt(eps * eps + det * det)
    inv_chi = 1.0 / _chi(det, root, eps)
    scale = np.cbrt(inv_chi) ** 2  # chi^(-2/3)
    shape = (a0 * a0 + a1 * a1 + a2 * a2 + b0 * b0 + b1 * b1 + b2 * b2
             + c0 * c0 + c1 * c1 + c2 * c2) * scale
    size = (det * det + 1.0) * inv_chi
    if want:
        ca0, ca1, ca2 = c1 * a2 - c2 * a1, c2 * a0 - c0 * a2, c0 * a1 - c1 * a0
        ab0, ab1, ab2 = a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0
        dchi = 1.0 / (inv_chi * root)
        d_det = ((1.0 - theta) * (-2.0 / 3.0) * shape * dchi
                 + theta * (2.0 * det - size * dchi)) * inv_chi
        w = 2.0 * (1.0 - theta) * scale
        out[0], out[1], out[2] = d_det * bc0 + w * a0, d_det * ca0 + w * b0, d_det * ab0 + w * c0
        out[3], out[4], out[5] = d_det * bc1 + w * a1, d_det * ca1 + w * b1, d_det * ab1 + w * c1
        out[6], out[7], out[8] = d_det * bc2 + w * a2, d_det * ca2 + w * b2, d_det * ab2 + w * c2
    return shape, size


@numba.njit(cache=True, nogil=True)
def determinants(local, elements, corners, inv_h, out):  # pragma: no cover - compiled
    """Corner determinants of the corner matrices (edges / h) into ``out`` (elements, corners)."""
    d = local.shape[1]
    e = np.empty((d, d))
    for el in range(elements.shape[0]):
        s = inv_h[el]
        for k in range(corners.shape[0]):
            p = elements[el, corners[k, 0]]
            for j in range(d):
                q = elements[el, corners[k, j + 1]]
                for c in range(d):
                    e[c, j] = s * local[q, c] - s * local[p, c]
            if d == 2:
                out[el, k] = e[0, 0] * e[1, 1] + e[1, 0] * -e[0, 1]
            else:
                out[el, k] = (e[0, 0] * (e[1, 1] * e[2, 2] - e[2, 1] * e[1, 2])
                              + e[1, 0] * (e[2, 1] * e[0, 2] - e[0, 1] * e[2, 2])
                              + e[2, 0] * (e[0, 1] * e[1, 2] - e[1, 1] * e[0, 2]))


@dataclass
class CompiledBarrier:
    """``untangle.Barrier``'s interface on the compiled kernels. Holds the full local coordinates
    (fixed nodes included; the free ones are overwritten by every call) and one gradient buffer
    per thread; the elements are split over the threads when there are enough of them."""

    elements: np.ndarray
    corners: np.ndarray  # (n_nodes, d + 1) local corner table
    inv_h: np.ndarray  # (n_elements,) 1 / reference size
    local: np.ndarray  # (n, d) node coordinates
    free: np.ndarray
    dim: int
    bounds: np.ndarray = field(init=False)
    grads: list = field(init=False)

    def __post_init__(self) -> None:
        threads = max(1, min(_threads(), len(self.elements) // THREAD_MIN_ELEMENTS))
        self.bounds = np.linspace(0, len(self.elements), threads + 1).astype(np.int64)
        self.grads = [np.empty_like(self.local) for _ in range(threads)]

    def _place(self, x: np.ndarray) -> None:
        self.local[self.free] = x.T

    def determinants(self, x: np.ndarray) -> np.ndarray:
        self._place(x)
        out = np.empty(self.corners.shape[0] * len(self.elements))
        determinants(self.local, self.elements, self.corners, self.inv_h,
                     out.reshape(len(self.elements), -1))
        return out

    def energy(self, x: np.ndarray, eps: float, want_gradient: bool = True):
        """Total energy and its gradient with respect to the free coordinates ``x`` (d, n_free)."""
        self._place(x)
        empty = np.empty((0, self.dim))

        def block(i: int) -> float:
            grad = self.grads[i] if want_gradient else empty
            grad[:] = 0.0
            return _energy(self.local, self.elements, self.corners, self.inv_h, float(eps), THETA,
                          self.bounds[i], self.bounds[i + 1], grad)

        if len(self.grads) == 1:
            total = block(0)
        else:
            with ThreadPoolExecutor(len(self.grads)) as pool:
                total = sum(pool.map(block, range(len(self.grads))))
        if not want_gradient:
            return float(total), None
        grad = self.grads[0]
        for other in self.grads[1:]:
            grad += other
        return float(total), np.ascontiguousarray(grad[self.free].T)


def compiled_barrier(points_local: np.ndarray, elements: np.ndarray, kind: ElementKind,
                     free: np.ndarray, h: np.ndarray) -> CompiledBarrier:
    """The compiled barrier of ``elements`` with reference sizes ``h`` (``untangle.barrier``)."""
    d = kind.dim
    return CompiledBarrier(np.ascontiguousarray(elements), np.ascontiguousarray(kind.corners),
                           1.0 / h, np.array(points_local[:, :d], dtype=np.float64), free, d)


def _threads() -> int:
    return max(1, len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1)
