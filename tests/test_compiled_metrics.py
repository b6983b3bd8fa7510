"""The compiled hex quality pass (numba, the ``fast`` extra) gives the numpy formulas' values."""

from __future__ import annotations

import numpy as np
import pytest

from meshsmooth_cli import hex_metrics, hex_validity, quad_metrics, quality
from meshsmooth_cli.cells import HEXAHEDRON, QUAD

from .conftest import sample_elements, with_degenerate

kernels = pytest.importorskip("meshsmooth_cli.kernels")  # numba is in the test extra


def _hexes() -> np.ndarray:
    xyz = with_degenerate(sample_elements("plate_hole_hexes.vtu"), seed=3)
    rng = np.random.default_rng(5)
    cube = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0],
                     [0, 0, 1], [1, 0, 1], [1, 1, 1], [0, 1, 1]], float)
    twisted = cube + rng.uniform(-0.45, 0.45, (2000, 8, 3))  # some valid only at the corners
    return np.concatenate([xyz, twisted])


def test_compiled_hex_values_equal_the_numpy_formulas():
    xyz = _hexes()
    points, elements = xyz.reshape(-1, 3), np.arange(8 * len(xyz)).reshape(-1, 8)
    compiled = kernels.hex_metrics_compiled(points, elements)
    reference = hex_metrics.all_metrics(xyz - xyz[:, :1])  # both measure from the first node
    assert (compiled["validity"] == hex_validity.UNDECIDED).any()  # the subdivision is reached
    for name in hex_metrics.VALUES:  # bit for bit: no transcendental runs in the compiled pass
        np.testing.assert_array_equal(compiled[name], reference[name], err_msg=name)


def test_element_metrics_are_the_same_on_both_paths(monkeypatch):
    xyz = _hexes()
    points, elements = xyz.reshape(-1, 3), np.arange(8 * len(xyz)).reshape(-1, 8)
    compiled = _assert_both_paths_agree(monkeypatch, points, elements, HEXAHEDRON)
    assert (compiled["invalid"] == hex_validity.invalid(xyz)).all()
    assert (compiled["invalid"] & ~compiled["inverted"]).any()


def _assert_both_paths_agree(monkeypatch, points, elements, kind) -> dict[str, np.ndarray]:
    """``element_metrics`` compiled and in numpy give the same; returns the compiled one."""
    monkeypatch.setattr(quality, "COMPILED_MIN_ELEMENTS", 0)
    monkeypatch.setattr(quality, "COMPILED_MIN_LOADED", 0)
    compiled = quality.element_metrics(points, elements, kind, None)
    monkeypatch.setattr(quality, "compiled_available", lambda: False)
    numpy_path = quality.element_metrics(points, elements, kind, None)
    assert list(compiled) == list(numpy_path)
    for name, values in numpy_path.items():  # bit for bit: smooth's report and quality's agree
        np.testing.assert_array_equal(compiled[name], values, err_msg=name)
    return compiled


def _quads() -> np.ndarray:
    xyz = with_degenerate(sample_elements("plate_hole_quads.msh"), seed=3)
    rng = np.random.default_rng(1)
    square = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], float)
    twisted = square + rng.uniform(-0.7, 0.7, (2000, 4, 3))  # bow-ties, non-convex, warped
    collapsed = twisted[:200].copy()
    collapsed[:, 3] = collapsed[:, 2]
    return np.concatenate([xyz, twisted, collapsed])


def test_quad_formulas_equal_the_one_metric_functions():
    xyz = _quads()
    values = quad_metrics.all_metrics(xyz)
    reference = {"Q": quality.parallelogram_measure(xyz, QUAD),
                 "q": quality.parallelogram_ratio(xyz, QUAD)} | {
        name: metric(xyz) for name, metric in quad_metrics.METRICS.items()}
    for name in quad_metrics.VALUES:
        np.testing.assert_array_equal(values[name], reference[name], err_msg=name)


def test_compiled_quad_values_equal_the_numpy_formulas(monkeypatch):
    xyz = _quads()
    points, elements = xyz.reshape(-1, 3), np.arange(4 * len(xyz)).reshape(-1, 4)
    compiled = kernels.quad_metrics_compiled(points, elements)
    reference = quad_metrics.all_metrics(xyz - xyz[:, :1])  # both measure from the first node
    for name in quad_metrics.VALUES:
        np.testing.assert_array_equal(compiled[name], reference[name], err_msg=name)
    _assert_both_paths_agree(monkeypatch, points, elements, QUAD)


@pytest.mark.parametrize("seed", range(4))
def test_compiled_histogram_counts_equal_numpys(seed, monkeypatch):
    """The report's histograms, compiled and in numpy: values on the edges and just below them,
    outside the range (to the end bins), NaN (left out), evenly spaced or uneven edges."""
    from meshsmooth_cli import quality, report

    rng = np.random.default_rng(seed)
    values = rng.normal(0.3, 0.8, 5000)
    edges = np.linspace(-1.0, 1.0, 11) if seed % 2 else np.sort(rng.uniform(-1, 1, 8))
    values[:200] = rng.choice(edges, 200)
    values[200:300] = np.nextafter(rng.choice(edges, 100), -np.inf)
    values[300:320] = np.nan
    got = kernels.histogram_counts(values, edges)
    expected = np.histogram(np.clip(values[~np.isnan(values)], edges[0], edges[-1]), bins=edges)[0]
    np.testing.assert_array_equal(got, expected)
    assert got.sum() == 4980 and got[0] > 0 and got[-1] > 0
    stats = {}
    for compiled in (True, False):
        monkeypatch.setattr(quality, "compiled_pass", lambda n, c=compiled: c)
        monkeypatch.setattr(report, "compiled_pass", lambda n, c=compiled: c)
        stats[compiled] = report.stats(values, edges)
    assert stats[True] == stats[False]


def test_compiled_hex_guards_of_thin_and_flat_hexes_equal_the_numpy_ones():
    """The box-diagonal guards (VTK 9.7's) in both paths and in auto's score."""
    def box(a, t):
        return np.array([[x, y, z] for z in (0.0, t) for x, y in ((0, 0), (a, 0), (a, a), (0, a))])

    flat = box(1.0, 1.0)
    flat[4] = flat[0] + [0.0, 1.0, 0.0]
    xyz = np.array([box(1, 5e-8), box(1000, 5e-5), box(1, 5e-15), box(1e-3, 1e-17), box(1, 1e-6), flat])
    points, elements = xyz.reshape(-1, 3), np.arange(8 * len(xyz)).reshape(-1, 8)
    compiled, reference = kernels.hex_metrics_compiled(points, elements), hex_metrics.all_metrics(xyz)
    for name in hex_metrics.VALUES:
        np.testing.assert_allclose(compiled[name], reference[name], rtol=1e-13, atol=1e-15, err_msg=name)
    assert compiled["scaled_jacobian"][0] == 1e30 and compiled["condition"][5] == 1e30
    np.testing.assert_array_equal(kernels.score_compiled(points, elements, None)[1],
                                  compiled["scaled_jacobian"])
