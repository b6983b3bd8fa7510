"""The corner barrier of ``untangle.py``, compiled (numba, the optional ``fast`` extra).

One pass over the element table computes every corner's edge vectors straight from the node
coordinates and the element's reference size, its energy and its share of the gradient, which is
added to the corner's nodes at once: no sparse edge matrices, no (d, d, corners) temporaries. The
formula is ``Barrier.energy``'s term by term (the same products, the same ``chi`` without
cancellation), so both agree to rounding. ``untangle.barrier(..., compiled=True)`` builds a
``CompiledBarrier``; ``untangle.minimise`` runs on either. This module is imported only then.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numba
import numpy as np

from .cells import ElementKind
from .parallel import pool
from .preload import watch_compiles
from .untangle import FIRST_STEP, THETA

watch_compiles()  # a first run compiles the kernels: the CLI may say so

# elements per thread at least: below that a thread costs more than the work it takes over
THREAD_MIN_ELEMENTS = 20_000
MAX_BLOCKS = 2


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _chi(det, root, eps):  # pragma: no cover - compiled
    """``(D + sqrt(eps^2 + D^2)) / 2`` without the cancellation that makes it 0 for D << -eps."""
    if det >= 0.0:
        return 0.5 * (det + root)
    return eps * eps / (2.0 * (root - det))


@numba.njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _power_minus_two_thirds(chi, scratch, bits):  # pragma: no cover - compiled
    """``chi ** (-2/3)`` to a few ulp, as ``np.cbrt(1 / chi) ** 2`` at a fraction of its cost
    (cbrt was half a hex corner's time): ``z = chi ** (-1/3)`` guessed from the bits of ``chi``
    (``scratch``, one float, viewed as the integer ``bits``: the exponent divided by -3, with a
    constant fitted for a 3.4 % error at most), then four Newton steps, which need no division,
    ``z += z (1 - chi z^3) / 3`` (errors 3e-2 -> 2e-3 -> 1e-5 -> 3e-10 -> 2e-15)."""
    if not 1e-300 < chi < 1e300:
        return np.cbrt(1.0 / chi) ** 2
    scratch[0] = chi
    bits[0] = 6142612654157950092 - bits[0] // 3
    z = scratch[0]
    for _ in range(4):
        z += z * (1.0 - chi * z * z * z) * (1.0 / 3.0)
    return z * z


@numba.njit(cache=True, nogil=True, error_model="numpy")
def energy2(local, elements, corners, inv_h, eps, theta, start, stop,
            grad):  # pragma: no cover - compiled
    """Energy of the quad corners of elements ``start:stop``; adds their gradient to ``grad``
    (n, 2) when it has rows (pass an empty array for the energy alone). Edge components are the
    sparse product's, ``s * x_q - s * x_p``, so they round alike. An element at a time: its
    nodes read once, then its corners' determinants and ``chi`` in one loop and the rest in
    another, so that the corners' chains of square root and divisions overlap."""
    want = grad.shape[0] > 0
    n_corners = corners.shape[0]
    xs = np.empty((elements.shape[1], 2))  # the element's nodes, times s
    edges = np.empty((n_corners, 4))  # a_0, a_1, b_0, b_1 of each corner
    det, root, inv_chi = np.empty(n_corners), np.empty(n_corners), np.empty(n_corners)
    total_shape = 0.0
    total_size = 0.0
    for el in range(start, stop):
        s = inv_h[el]
        _scaled_nodes(local, elements, el, s, xs)
        for k in range(n_corners):
            p, q, r = corners[k, 0], corners[k, 1], corners[k, 2]
            a0, a1 = xs[q, 0] - xs[p, 0], xs[q, 1] - xs[p, 1]  # component c of edge 0: a_c
            b0, b1 = xs[r, 0] - xs[p, 0], xs[r, 1] - xs[p, 1]  # ... of edge 1: b_c
            edges[k, 0], edges[k, 1], edges[k, 2], edges[k, 3] = a0, a1, b0, b1
            det[k] = a0 * b1 + a1 * -b0
            root[k] = np.sqrt(eps * eps + det[k] * det[k])
            inv_chi[k] = 1.0 / _chi(det[k], root[k], eps)
        for k in range(n_corners):
            a0, a1, b0, b1 = edges[k, 0], edges[k, 1], edges[k, 2], edges[k, 3]
            shape = (a0 * a0 + a1 * a1 + b0 * b0 + b1 * b1) * inv_chi[k]
            size = (det[k] * det[k] + 1.0) * inv_chi[k]
            total_shape += shape
            total_size += size
            if want:
                dchi = 1.0 / (inv_chi[k] * root[k])  # d chi / d det = chi / root
                d_det = ((1.0 - theta) * -1.0 * shape * dchi
                         + theta * (2.0 * det[k] - size * dchi)) * inv_chi[k]
                w = 2.0 * (1.0 - theta) * inv_chi[k]
                ga0 = (d_det * b1 + w * a0) * s  # d energy / d x_q (cofactors of the edges)
                ga1 = (d_det * -b0 + w * a1) * s
                gb0 = (d_det * -a1 + w * b0) * s  # ... / d x_r
                gb1 = (d_det * a0 + w * b1) * s
                p = elements[el, corners[k, 0]]
                q = elements[el, corners[k, 1]]
                r = elements[el, corners[k, 2]]
                grad[q, 0] += ga0
                grad[q, 1] += ga1
                grad[r, 0] += gb0
                grad[r, 1] += gb1
                grad[p, 0] -= ga0 + gb0
                grad[p, 1] -= ga1 + gb1
    return (1.0 - theta) * total_shape + theta * total_size


@numba.njit(cache=True, nogil=True, error_model="numpy")
def energy3(local, elements, corners, inv_h, eps, theta, start, stop,
            grad):  # pragma: no cover - compiled
    """``energy2`` for hex corners: edges a, b, c (the columns of the corner matrix); d det /
    d edge is the cross product of the other two. Three loops over an element's corners: the
    determinants and ``chi``, the powers, the rest (one loop took 1.6x the time: each corner's
    chain of square root, divisions and Newton steps waited for the one before)."""
    want = grad.shape[0] > 0
    scratch = np.empty(1)
    bits = scratch.view(np.int64)
    n_corners = corners.shape[0]
    xs = np.empty((elements.shape[1], 3))
    edges = np.empty((n_corners, 9))  # a_0..2, b_0..2, c_0..2 of each corner
    det, root, chi = np.empty(n_corners), np.empty(n_corners), np.empty(n_corners)
    squares, scale = np.empty(n_corners), np.empty(n_corners)
    total_shape = 0.0
    total_size = 0.0
    for el in range(start, stop):
        s = inv_h[el]
        _scaled_nodes(local, elements, el, s, xs)
        for k in range(n_corners):
            p, q, r, t = corners[k, 0], corners[k, 1], corners[k, 2], corners[k, 3]
            p0, p1, p2 = xs[p, 0], xs[p, 1], xs[p, 2]
            a0, a1, a2 = xs[q, 0] - p0, xs[q, 1] - p1, xs[q, 2] - p2
            b0, b1, b2 = xs[r, 0] - p0, xs[r, 1] - p1, xs[r, 2] - p2
            c0, c1, c2 = xs[t, 0] - p0, xs[t, 1] - p1, xs[t, 2] - p2
            edges[k, 0], edges[k, 1], edges[k, 2] = a0, a1, a2
            edges[k, 3], edges[k, 4], edges[k, 5] = b0, b1, b2
            edges[k, 6], edges[k, 7], edges[k, 8] = c0, c1, c2
            d = a0 * (b1 * c2 - b2 * c1) + a1 * (b2 * c0 - b0 * c2) + a2 * (b0 * c1 - b1 * c0)
            det[k] = d
            root[k] = np.sqrt(eps * eps + d * d)
            chi[k] = _chi(d, root[k], eps)
            squares[k] = (a0 * a0 + a1 * a1 + a2 * a2 + b0 * b0 + b1 * b1 + b2 * b2
                          + c0 * c0 + c1 * c1 + c2 * c2)
        for k in range(n_corners):
            scale[k] = _power_minus_two_thirds(chi[k], scratch, bits)
        for k in range(n_corners):
            inv_chi = 1.0 / chi[k]
            shape = squares[k] * scale[k]
            size = (det[k] * det[k] + 1.0) * inv_chi
            total_shape += shape
            total_size += size
            if want:
                a0, a1, a2 = edges[k, 0], edges[k, 1], edges[k, 2]
                b0, b1, b2 = edges[k, 3], edges[k, 4], edges[k, 5]
                c0, c1, c2 = edges[k, 6], edges[k, 7], edges[k, 8]
                bc0, bc1, bc2 = b1 * c2 - b2 * c1, b2 * c0 - b0 * c2, b0 * c1 - b1 * c0
                ca0, ca1, ca2 = c1 * a2 - c2 * a1, c2 * a0 - c0 * a2, c0 * a1 - c1 * a0
                ab0, ab1, ab2 = a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0
                dchi = 1.0 / (inv_chi * root[k])
                d_det = ((1.0 - theta) * (-2.0 / 3.0) * shape * dchi
                         + theta * (2.0 * det[k] - size * dchi)) * inv_chi
                w = 2.0 * (1.0 - theta) * scale[k]
                p, q = elements[el, corners[k, 0]], elements[el, corners[k, 1]]
                r, t = elements[el, corners[k, 2]], elements[el, corners[k, 3]]
                _add3(grad, p, q, r, t, 0, s, d_det * bc0 + w * a0, d_det * ca0 + w * b0,
                      d_det * ab0 + w * c0)
                _add3(grad, p, q, r, t, 1, s, d_det * bc1 + w * a1, d_det * ca1 + w * b1,
                      d_det * ab1 + w * c1)
                _add3(grad, p, q, r, t, 2, s, d_det * bc2 + w * a2, d_det * ca2 + w * b2,
                      d_det * ab2 + w * c2)
    return (1.0 - theta) * total_shape + theta * total_size


@numba.njit(cache=True, nogil=True, inline="always")
def _scaled_nodes(local, elements, el, s, xs):  # pragma: no cover - compiled
    """``xs``: element ``el``'s node coordinates times ``s``."""
    for v in range(elements.shape[1]):
        for c in range(xs.shape[1]):
            xs[v, c] = s * local[elements[el, v], c]


@numba.njit(cache=True, nogil=True, inline="always")
def _add3(grad, p, q, r, t, c, s, ga, gb, gc):  # pragma: no cover - compiled
    """Component ``c`` of a hex corner's gradient: edges a, b, c run from node p to q, r, t."""
    ga *= s
    gb *= s
    gc *= s
    grad[q, c] += ga
    grad[r, c] += gb
    grad[t, c] += gc
    grad[p, c] -= ga + gb + gc


@numba.njit(cache=True, nogil=True)
def place(local, free, x):  # pragma: no cover - compiled
    """``local[free] = x.T`` for free coordinates ``x`` given component first (d, n_free)."""
    for i in range(len(free)):
        for c in range(x.shape[0]):
            local[free[i], c] = x[c, i]


@numba.njit(cache=True, nogil=True)
def gather(grads, free):  # pragma: no cover - compiled
    """The sum of the per-thread gradients ``grads`` (threads, n, d) at the free nodes,
    component first (d, n_free)."""
    out = np.zeros((grads.shape[2], len(free)))
    for t in range(grads.shape[0]):
        for i in range(len(free)):
            for c in range(grads.shape[2]):
                out[c, i] += grads[t, free[i], c]
    return out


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


@numba.njit(cache=True, nogil=True)
def directions(grad, s, y, rho, history):  # pragma: no cover - compiled
    """``untangle.directions`` in one call: each update of the direction also takes the dot
    product the next step needs, so the recursion reads every pair once per loop. The pairs may
    be single precision (``untangle.lbfgs`` keeps them so); every product is taken in double."""
    g = grad.ravel()
    n = g.size
    s2 = s.reshape(s.shape[0], n)
    y2 = y.reshape(y.shape[0], n)
    m = len(history)
    q = np.empty(n)
    alphas = np.empty(m)
    largest = 0.0
    for k in range(n):
        q[k] = -g[k]
        largest = max(largest, abs(g[k]))
    dot = _dot(s2[history[m - 1]], q) if m else 0.0  # s[newest] . q, for the next step
    for j in range(m - 1, -1, -1):
        i = history[j]
        a = rho[i] * dot
        alphas[j] = a
        dot = _add_and_dot(q, -a, y2[i], s2[history[j - 1]], j > 0)
    if m:
        last = history[m - 1]
        gamma = _dot(s2[last], y2[last]) / _dot(y2[last], y2[last])
    else:
        gamma = FIRST_STEP / max(largest, 1e-300)
    for k in range(n):
        q[k] *= gamma
    dot = _dot(y2[history[0]], q) if m else 0.0
    for j in range(m):
        i = history[j]
        step = alphas[j] - rho[i] * dot
        dot = _add_and_dot(q, step, s2[i], y2[history[(j + 1) % m]], j + 1 < m)
    return q.reshape(grad.shape)


@numba.njit(cache=True, nogil=True, inline="always")
def _dot(u, v):  # pragma: no cover - compiled
    """``u . v`` in double, in four partial sums (so the additions need not wait for each other:
    the recursion's passes ran 2-3x faster than with one)."""
    n = len(u)
    s0 = s1 = s2 = s3 = 0.0
    end = n - n % 4
    for k in range(0, end, 4):
        s0 += np.float64(u[k]) * np.float64(v[k])
        s1 += np.float64(u[k + 1]) * np.float64(v[k + 1])
        s2 += np.float64(u[k + 2]) * np.float64(v[k + 2])
        s3 += np.float64(u[k + 3]) * np.float64(v[k + 3])
    for k in range(end, n):
        s0 += np.float64(u[k]) * np.float64(v[k])
    return (s0 + s1) + (s2 + s3)


@numba.njit(cache=True, nogil=True, inline="always")
def _add_and_dot(q, a, u, v, with_dot):  # pragma: no cover - compiled
    """``q += a * u``, then ``v . q`` (``_dot``'s sums) if ``with_dot``, else 0, in one pass."""
    n = len(q)
    if not with_dot:
        for k in range(n):
            q[k] += a * np.float64(u[k])
        return 0.0
    s0 = s1 = s2 = s3 = 0.0
    end = n - n % 4
    for k in range(0, end, 4):
        q[k] += a * np.float64(u[k])
        q[k + 1] += a * np.float64(u[k + 1])
        q[k + 2] += a * np.float64(u[k + 2])
        q[k + 3] += a * np.float64(u[k + 3])
        s0 += np.float64(v[k]) * q[k]
        s1 += np.float64(v[k + 1]) * q[k + 1]
        s2 += np.float64(v[k + 2]) * q[k + 2]
        s3 += np.float64(v[k + 3]) * q[k + 3]
    for k in range(end, n):
        q[k] += a * np.float64(u[k])
        s0 += np.float64(v[k]) * q[k]
    return (s0 + s1) + (s2 + s3)


@dataclass
class CompiledBarrier:
    """``untangle.Barrier``'s interface on the compiled kernels. Holds the full local coordinates
    (fixed nodes included; the free ones are overwritten by every call) and one gradient buffer
    per thread; the elements are split over ``threads`` threads (the kernels release the GIL)."""

    elements: np.ndarray
    corners: np.ndarray  # (n_nodes, d + 1) local corner table
    inv_h: np.ndarray  # (n_elements,) 1 / reference size
    local: np.ndarray  # (n, d) node coordinates
    free: np.ndarray
    dim: int
    threads: int = 1
    bounds: np.ndarray = field(init=False)
    grads: np.ndarray = field(init=False)  # (threads, n, d)

    def __post_init__(self) -> None:
        self.bounds = np.linspace(0, len(self.elements), self.threads + 1).astype(np.int64)
        self.grads = np.empty((self.threads, *self.local.shape))

    def two_loop(self, grad, s, y, rho, history) -> np.ndarray:
        """The L-BFGS direction (``untangle.directions``), compiled."""
        return directions(grad, s, y, rho, history)

    def determinants(self, x: np.ndarray) -> np.ndarray:
        """Every corner's determinant (of its edges / h), element major as ``Barrier``'s."""
        place(self.local, self.free, x)
        out = np.empty((len(self.elements), self.corners.shape[0]))
        determinants(self.local, self.elements, self.corners, self.inv_h, out)
        return out.ravel()

    def energy(self, x: np.ndarray, eps: float, want_gradient: bool = True):
        """Total energy and its gradient with respect to the free coordinates ``x`` (d, n_free)."""
        place(self.local, self.free, x)
        kernel = energy2 if self.dim == 2 else energy3
        empty = np.empty((0, self.dim))

        def block(i: int) -> float:
            grad = self.grads[i] if want_gradient else empty
            grad[:] = 0.0
            return kernel(self.local, self.elements, self.corners, self.inv_h, float(eps), THETA,
                          self.bounds[i], self.bounds[i + 1], grad)

        if self.threads == 1:
            total = block(0)
        else:
            total = sum(pool(self.threads).map(block, range(self.threads)))  # in block order
        return float(total), gather(self.grads, self.free) if want_gradient else None


def compiled_barrier(points_local: np.ndarray, elements: np.ndarray, kind: ElementKind,
                     free: np.ndarray, h: np.ndarray, threads: int | None = None
                     ) -> CompiledBarrier:
    """The compiled barrier of ``elements`` with reference sizes ``h`` (``untangle.barrier``), in
    ``threads`` blocks on as many threads (by default one per ``THREAD_MIN_ELEMENTS`` elements, at
    most ``MAX_BLOCKS`` whatever the cores: the blocks' sums, and so the mesh, are then the same on
    every machine, and each block's gradient buffer costs memory)."""
    if threads is None:
        threads = max(1, min(MAX_BLOCKS, len(elements) // THREAD_MIN_ELEMENTS))
    d = kind.dim
    return CompiledBarrier(np.ascontiguousarray(elements), np.ascontiguousarray(kind.corners),
                           1.0 / h, np.array(points_local[:, :d], dtype=np.float64),
                           np.ascontiguousarray(free, dtype=np.int64), d, threads)

