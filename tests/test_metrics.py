"""Every Verdict metric on hand-computable elements, and exact hex validity."""

from __future__ import annotations

import numpy as np
import pytest

from meshsmooth_cli import hex_metrics, hex_validity, quad_metrics, quality
from meshsmooth_cli.cells import HEXAHEDRON, QUAD
from meshsmooth_cli.formulas import nodes_first

SQUARE = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], float)
CUBE = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0],
                 [0, 0, 1], [1, 0, 1], [1, 1, 1], [0, 1, 1]], float)
RECTANGLE = SQUARE * [1, 7, 0]
SHEARED = np.array([[0, 0, 0], [1, 0, 0], [2, 1, 0], [1, 1, 0]], float)  # 45 / 135 degrees
CHEVRON = np.array([[0, 0, 0], [1, 1.5, 0], [2, 0, 0], [1, 3, 0]], float)  # reflex at node 1
COLLAPSED = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 1, 0]], float)  # node 3 == node 2
ZERO_EDGE = np.array([[0, 0, 0], [1, 0, 0], [1, 0, 0], [0, 1, 0]], float)  # node 2 == node 1
# a cube whose top face is turned half a turn and tilted: 8 positive corners, negative inside
TWISTED = np.concatenate([CUBE[:4], [[1, 1, 1.5], [0, 1, 1], [0, 0, 0.5], [1, 0, 1]]])

S2 = np.sqrt(2.0)
# (element, metric, value): each value worked out by hand from the metric's definition
QUAD_CASES = [
    (SQUARE, dict(scaled_jacobian=1, jacobian=1, skew=0, taper=0, aspect_ratio=1, condition=1,
                  min_angle=90, max_angle=90, warpage=1, area=1)),
    # aspect ratio: longest edge 7 x perimeter 16 / (4 x area 7); condition (1 + 49) / (2 x 7)
    (RECTANGLE, dict(scaled_jacobian=1, jacobian=7, skew=0, taper=0, aspect_ratio=4,
                     condition=50 / 14, min_angle=90, max_angle=90, warpage=1, area=7)),
    # axes (2, 0) and (2, 2); corner areas 1; edges 1 and sqrt 2
    (SHEARED, dict(scaled_jacobian=1 / S2, jacobian=1, skew=1 / S2, taper=0,
                   aspect_ratio=S2 * (2 + 2 * S2) / 4, condition=1.5, min_angle=45,
                   max_angle=135, warpage=1, area=1)),
    # corner areas 1.5, -3, 1.5, 6 (centre normal +z); the reflex corner has edges sqrt(3.25)
    (CHEVRON, dict(scaled_jacobian=-3 / 3.25, jacobian=-3, area=1.5,
                   min_angle=np.degrees(np.arccos(5.5 / np.sqrt(10 * 3.25))),
                   max_angle=360 - np.degrees(np.arccos(1.25 / 3.25)))),
    # Verdict hands a collapsed quad to the triangle (0, 0), (1, 0), (0, 1)
    (COLLAPSED, dict(scaled_jacobian=2 / np.sqrt(3) / S2, jacobian=1, condition=2 / np.sqrt(3),
                     min_angle=45, max_angle=90)),
    # a zero-length edge gets Verdict's guard values
    (ZERO_EDGE, dict(scaled_jacobian=0, min_angle=360, max_angle=0, condition=1e30,
                     warpage=quad_metrics.WARPAGE_DEGENERATE)),
]

SHEARED_HEX = CUBE + np.array([[0, 0, 0]] * 4 + [[1, 0, 0]] * 4)  # top face shifted by 1 in x
HEX_CASES = [
    (CUBE, dict(scaled_jacobian=1, jacobian=1, skew=0, taper=0, condition=1, shape=1, volume=1)),
    # corner matrix diag(1, 1, 7): |A|^2 = 51, |adj A|^2 = 99; shape 3 x 7^(2/3) / 51
    (CUBE * [1, 1, 7], dict(scaled_jacobian=1, jacobian=7, skew=0, taper=0,
                            condition=np.sqrt(51 * 99) / 21, shape=3 * 7 ** (2 / 3) / 51,
                            volume=7)),
    # edges (1, 0, 0), (0, 1, 0), (1, 0, 1) at every corner; axes xi and zeta at 45 degrees
    (SHEARED_HEX, dict(scaled_jacobian=1 / S2, jacobian=1, skew=1 / S2, taper=0, volume=1,
                       condition=4 / 3, shape=3 / 4)),
    (CUBE * [1, 1, -1], dict(scaled_jacobian=-1, jacobian=-1, shape=0, condition=1e30, volume=-1)),
    # two nodes on top of each other: Verdict's guards
    (np.concatenate([CUBE[:1], CUBE[:1], CUBE[2:]]),
     dict(scaled_jacobian=1e30, shape=0, condition=1e30)),
]


@pytest.mark.parametrize(("element", "expected"), QUAD_CASES)
def test_quad_metrics_by_hand(element, expected):
    for name, value in expected.items():
        got = quad_metrics.METRICS[name](element[None])[0]
        assert got == pytest.approx(value, rel=1e-12, abs=1e-12), name


@pytest.mark.parametrize(("element", "expected"), HEX_CASES)
def test_hex_metrics_by_hand(element, expected):
    for name, value in expected.items():
        got = hex_metrics.METRICS[name](element[None])[0]
        assert got == pytest.approx(value, rel=1e-12, abs=1e-12), name


def test_clockwise_quad_scores_like_its_mirror():
    # Verdict measures along each element's own normal
    for name, metric in quad_metrics.METRICS.items():
        np.testing.assert_allclose(metric(SHEARED[None, ::-1]), metric(SHEARED[None]), err_msg=name)


def test_metrics_do_not_change_under_rigid_motion_and_scale_as_they_should():
    rng = np.random.default_rng(4)
    quads = SQUARE + rng.uniform(-0.2, 0.2, (50, 4, 3)) * [1, 1, 0]
    hexes = CUBE + rng.uniform(-0.2, 0.2, (50, 8, 3))
    rotation, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    rotation *= np.sign(np.linalg.det(rotation))
    powers = {"jacobian": 2, "area": 2}
    for name, metric in quad_metrics.METRICS.items():
        moved = (quads @ rotation.T) * 3 + 5
        np.testing.assert_allclose(metric(moved), metric(quads) * 3.0 ** powers.get(name, 0),
                                   rtol=1e-9, atol=1e-12, err_msg=name)
    for name, metric in hex_metrics.METRICS.items():
        moved = (hexes @ rotation.T) * 3 + 5
        power = 3 if name in ("jacobian", "volume") else 0
        np.testing.assert_allclose(metric(moved), metric(hexes) * 3.0**power, rtol=1e-9,
                                   atol=1e-12, err_msg=name)


def test_element_metrics_report_every_metric_of_the_kind():
    quads = np.array([SQUARE, CHEVRON + [3, 0, 0]])
    m = quality.element_metrics(quads.reshape(-1, 3), np.arange(8).reshape(2, 4), QUAD,
                                quality.quad_orientation(quads))
    assert list(m) == ["inverted", "invalid", *quality.metric_names(QUAD)]
    assert set(quality.metric_names(QUAD)) == {"Q", "q", *quad_metrics.METRICS}
    assert m["inverted"].tolist() == m["invalid"].tolist() == [False, True]
    hexes = np.array([CUBE, TWISTED + [3, 0, 0]])
    m = quality.element_metrics(hexes.reshape(-1, 3), np.arange(16).reshape(2, 8), HEXAHEDRON, None)
    assert set(quality.metric_names(HEXAHEDRON)) == {"Q", "q", *hex_metrics.METRICS}
    assert m["inverted"].tolist() == [False, False]
    assert m["invalid"].tolist() == [False, True]


def _sampled_determinants(hexes: np.ndarray, n: int) -> np.ndarray:
    """det of the trilinear map's Jacobian by central differences on an n^3 grid (independent of
    the Bernstein code): shape (len(hexes), n^3)."""
    t = np.linspace(0, 1, n)
    u, v, w = (g.ravel() for g in np.meshgrid(t, t, t, indexing="ij"))
    ref = CUBE  # reference coordinates of the nodes happen to be the unit cube

    def mapping(a, b, c):
        weights = np.prod([np.where(ref[:, d] == 1, s[:, None], 1 - s[:, None])
                           for d, s in enumerate((a, b, c))], axis=0)  # (points, 8)
        return np.einsum("pk,nkc->npc", weights, hexes)

    h = 1e-6
    columns = [(mapping(*[s + h * (d == e) for e, s in enumerate((u, v, w))])
                - mapping(*[s - h * (d == e) for e, s in enumerate((u, v, w))])) / (2 * h)
               for d in range(3)]
    return np.linalg.det(np.stack(columns, axis=-1))


def test_twisted_hex_has_positive_corners_and_a_negative_jacobian_inside():
    corners = hex_metrics.corner_jacobians(TWISTED[None])[0]
    np.testing.assert_allclose(corners, [1.5, 1, 0.5, 1, 0.5, 1, 1.5, 1])
    assert _sampled_determinants(TWISTED[None], 21).min() < -0.05
    assert hex_validity.invalid(np.array([CUBE, TWISTED, SHEARED_HEX])).tolist() == [False, True,
                                                                                      False]


@pytest.mark.parametrize("spread", [0.15, 0.3, 0.45])
def test_the_quick_validity_proof_holds_only_for_valid_hexes(spread):
    """``_surely_valid`` (J within its bound of the centre Jacobian) never passes a hex that the
    Bernstein subdivision or dense sampling finds invalid; it passes most mildly distorted hexes
    and leaves the others to the coefficients."""
    hexes = CUBE + np.random.default_rng(7).uniform(-spread, spread, (3000, 8, 3))
    sure = hex_validity._surely_valid(nodes_first(hexes))
    bad = hex_validity.invalid(hexes)
    assert not bad[sure].any() and (_sampled_determinants(hexes[sure], 9) > 0).all()
    assert (~sure & ~bad).any()
    assert sure.mean() > 0.8 if spread < 0.2 else bad.any()
    assert not hex_validity._surely_valid(nodes_first(TWISTED[None])).any()


def test_bernstein_coefficients_of_a_cube_and_their_corner_values():
    coefficients = hex_validity.determinant_coefficients(np.array([CUBE * 2, TWISTED]))
    np.testing.assert_allclose(coefficients[0], 8.0)
    corners = coefficients[1].reshape(3, 3, 3)[::2, ::2, ::2].ravel()  # (u, v, w) in {0, 1}
    expected = hex_metrics.corner_jacobians(TWISTED[None])[0][[0, 4, 3, 7, 1, 5, 2, 6]]
    np.testing.assert_allclose(corners, expected)


@pytest.mark.parametrize("seed", range(2))
def test_bernstein_validity_agrees_with_dense_sampling(seed):
    rng = np.random.default_rng(seed)
    hexes = CUBE + rng.uniform(-0.45, 0.45, (3000, 8, 3))
    bad = hex_validity.invalid(hexes)
    sampled_min = _sampled_determinants(hexes, 9).min(axis=1)
    inverted = quality.inverted(hex_metrics.corner_jacobians(hexes))
    assert not (sampled_min < -1e-9)[~bad].any()  # sampling never finds what Bernstein missed
    assert (bad >= inverted).all()
    assert (bad & ~inverted).any()  # the corners alone miss some (in these samples)
    valid_min = sampled_min[~bad]
    assert (valid_min > 0).all()
