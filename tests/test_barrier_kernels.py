"""The compiled corner barrier (barrier_kernels.py) against the numpy one (untangle.Barrier)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from meshsmooth_cli import grids, meshfile, quality
from meshsmooth_cli.cells import HEXAHEDRON, QUAD
from meshsmooth_cli.smoothing import free_nodes
from meshsmooth_cli.untangle import barrier, directions, frame, minimise

pytest.importorskip("numba")

DATA = Path(__file__).resolve().parent / "data" / "tangled"


def _mesh(kind, amplitude, seed):
    """A small grid, its interior nodes moved by up to ``amplitude`` edges (0.6: tangled)."""
    points, elements = grids.rectangle(9, 7) if kind is QUAD else grids.box(4, 5, 4)
    h = np.ptp(points, axis=0).max() / (8 if kind is QUAD else 4)
    rng = np.random.default_rng(seed)
    local = points[:, : kind.dim] + rng.uniform(-amplitude, amplitude, (len(points), kind.dim)) * h
    free = np.flatnonzero(free_nodes(elements, kind, np.zeros(len(points), bool))[0])
    return local, elements, free


@pytest.mark.parametrize("kind", [QUAD, HEXAHEDRON])
@pytest.mark.parametrize("amplitude", [0.1, 0.6])
@pytest.mark.parametrize("threads", [1, 2])
def test_compiled_energy_gradient_and_determinants_equal_numpy(kind, amplitude, threads):
    from meshsmooth_cli.barrier_kernels import compiled_barrier
    from meshsmooth_cli.untangle import reference_sizes

    local, elements, free = _mesh(kind, amplitude, seed=3)
    numpy_barrier = barrier(local, elements, kind, free)
    compiled = compiled_barrier(local, elements, kind, free, reference_sizes(local, elements, kind),
                                threads)
    x = np.ascontiguousarray(local[free].T)
    det = numpy_barrier.determinants(x)
    assert (det < 0).any() == (amplitude > 0.5)  # tangled and valid cases both
    np.testing.assert_allclose(compiled.determinants(x), det, rtol=1e-13, atol=1e-13)
    for eps in (1.0, 1e-2, 1e-5, 1e-10):
        value, grad = numpy_barrier.energy(x, eps)
        compiled_value, compiled_grad = compiled.energy(x, eps)
        assert compiled_value == pytest.approx(value, rel=1e-12)
        assert compiled.energy(x, eps, want_gradient=False) == (compiled_value, None)
        assert compiled_grad.shape == x.shape
        np.testing.assert_allclose(compiled_grad, grad, rtol=1e-12, atol=1e-12 * np.abs(grad).max())


def test_compiled_gradient_matches_finite_differences():
    local, elements, free = _mesh(HEXAHEDRON, 0.6, seed=4)
    energy = barrier(local, elements, HEXAHEDRON, free, compiled=True)
    x = np.ascontiguousarray(local[free].T)
    eps = 1e-2
    grad = energy.energy(x, eps)[1]
    rng = np.random.default_rng(0)
    for i, k in zip(rng.integers(0, 3, 12), rng.integers(0, x.shape[1], 12), strict=True):
        step = np.zeros_like(x)
        step[i, k] = 1e-6
        numeric = (energy.energy(x + step, eps, False)[0] - energy.energy(x - step, eps, False)[0]) / 2e-6
        assert numeric == pytest.approx(grad[i, k], rel=1e-5, abs=1e-6 * np.abs(grad).max())


def test_compiled_directions_equal_numpy():
    from meshsmooth_cli.barrier_kernels import directions as compiled_directions

    rng = np.random.default_rng(1)
    grad = rng.normal(size=(3, 50))
    s, y = rng.normal(size=(2, 9, 3, 50))
    y += 3 * s  # s.y > 0, as the pairs L-BFGS keeps
    rho = 1.0 / np.einsum("mij,mij->m", s, y)
    for history in ([], [4], [2, 7, 0, 5, 1]):
        order = np.array(history, dtype=np.int64)
        np.testing.assert_allclose(compiled_directions(grad, s, y, rho, order),
                                   directions(grad, s, y, rho, order), rtol=1e-12, atol=1e-14)


@pytest.mark.parametrize("name", sorted(p.name for p in DATA.glob("*.msh")))
def test_minimise_compiled_untangles_like_numpy(name):
    em = meshfile.load(DATA / name)
    free = np.flatnonzero(free_nodes(em.elements, em.kind, em.constrained)[0])
    normal = quality.quad_orientation(em.points, em.elements).normal if em.kind is QUAD else None
    local = frame(em.points, em.elements, em.kind, normal).local(em.points)
    reference = minimise(barrier(local, em.elements, em.kind, free), local)
    result = minimise(barrier(local, em.elements, em.kind, free, compiled=True), local)
    assert result.min_det > 0 and (result.rounds, result.evaluations) == (
        reference.rounds, reference.evaluations)
    size = np.ptp(local, axis=0).max()
    # rounding grows over the L-BFGS steps: 1e-16 to 8e-11 of the size on most cases, 1.4e-8 on
    # the pinched patch, whose thin quads make the steps ill-conditioned
    np.testing.assert_allclose(result.local, reference.local, rtol=0, atol=1e-7 * size)
    assert np.array_equal(result.local[np.setdiff1d(np.arange(len(local)), free)],
                          local[np.setdiff1d(np.arange(len(local)), free)])
