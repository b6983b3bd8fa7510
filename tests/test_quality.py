"""Quality metrics on hand-computable elements."""

from __future__ import annotations

import numpy as np
import pytest

from meshsmooth_cli import grids, quality
from meshsmooth_cli.cells import HEXAHEDRON, QUAD

from .conftest import perturbed_grid

SQUARE = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], float)
CUBE = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0],
                 [0, 0, 1], [1, 0, 1], [1, 1, 1], [0, 1, 1]], float)


def _quad_metrics(*quads):
    xyz = np.array(quads, float)
    elements = np.arange(xyz.shape[0] * 4).reshape(-1, 4)
    points = xyz.reshape(-1, 3)
    return quality.element_metrics(points, elements, QUAD, quality.quad_orientation(xyz))


def test_unit_square_and_rectangle():
    rect = SQUARE * [1, 7, 0]
    m = _quad_metrics(SQUARE, rect + [3, 0, 0])
    np.testing.assert_allclose(m["scaled_jacobian"], [1, 1])
    np.testing.assert_allclose(m["Q"], [0, 0], atol=1e-15)
    np.testing.assert_allclose(m["q"], [0, 0], atol=1e-15)
    assert not m["inverted"].any()


def test_trapezoid_parallelogram_measures():
    trapezoid = np.array([[0, 0, 0], [4, 0, 0], [3, 1, 0], [1, 1, 0]], float)
    m = _quad_metrics(trapezoid, SQUARE + [10, 0, 0])
    # v1 - v2 + v3 - v4 = (0,0) - (4,0) + (3,1) - (1,1) = (-2, 0); Q = 1, q = 2 / (half perimeter)
    half_perimeter = (4 + 2 + 2 * np.sqrt(2)) / 2
    np.testing.assert_allclose(m["Q"][0], 1.0)
    np.testing.assert_allclose(m["q"][0], 2 / half_perimeter)


def test_sheared_parallelogram_scaled_jacobian_is_sine_of_angle():
    sheared = np.array([[0, 0, 0], [1, 0, 0], [2, 1, 0], [1, 1, 0]], float)
    m = _quad_metrics(sheared, SQUARE + [5, 0, 0])
    np.testing.assert_allclose(m["scaled_jacobian"][0], np.sin(np.pi / 4))
    np.testing.assert_allclose(m["Q"][0], 0.0, atol=1e-15)


def test_inverted_chevron_is_counted():
    chevron = np.array([[0, 0, 0], [1, 1.5, 0], [2, 0, 0], [1, 3, 0]], float)  # reflex at node 1
    m = _quad_metrics(SQUARE, SQUARE + [2, 0, 0], chevron + [5, 0, 0])
    assert m["inverted"].tolist() == [False, False, True]
    assert m["scaled_jacobian"][2] < 0


def test_orientation_clockwise_mesh_is_not_inverted():
    clockwise = SQUARE[::-1]
    xyz = np.array([clockwise, clockwise + [1, 0, 0], SQUARE + [2, 0, 0]])
    orientation = quality.quad_orientation(xyz)
    assert orientation.sense == "mixed"
    all_cw = quality.quad_orientation(xyz[:2])
    assert all_cw.sense == "clockwise"
    m = _quad_metrics(clockwise, clockwise + [1, 0, 0])
    assert not m["inverted"].any()
    # in a mesh that is mostly clockwise, the one counter-clockwise quad is the inverted one
    m = _quad_metrics(clockwise, clockwise + [1, 0, 0], SQUARE + [2, 0, 0])
    assert m["inverted"].tolist() == [False, False, True]


def test_unit_cube_and_inverted_hex():
    xyz = np.array([CUBE, CUBE * [1, 1, -1]])  # mirrored: inside out
    jac = quality.hex_corner_jacobians(xyz)
    np.testing.assert_allclose(jac[0], np.ones(8))
    np.testing.assert_allclose(jac[1], -np.ones(8))
    assert quality.inverted(jac).tolist() == [False, True]
    np.testing.assert_allclose(quality.hex_scaled_jacobian(xyz), [1, -1])
    np.testing.assert_allclose(quality.parallelogram_measure(xyz, HEXAHEDRON), [0, 0], atol=1e-15)


def test_collapsed_elements_get_guarded_values():
    collapsed = np.array([[0, 0, 0], [1, 0, 0], [1, 0, 0], [0, 1, 0]], float)
    point = np.zeros((4, 3))
    assert quality.quad_scaled_jacobian(np.array([collapsed, point])).tolist() == [0.0, 0.0]
    assert quality.parallelogram_ratio(np.array([point]), QUAD).tolist() == [1.0]
    assert np.all(np.isfinite(quality.hex_scaled_jacobian(np.zeros((1, 8, 3)))))


@pytest.mark.parametrize("seed", range(3))
def test_q_lies_in_unit_interval(seed):
    xyz = np.random.default_rng(seed).normal(size=(500, 4, 3))
    q = quality.parallelogram_ratio(xyz, QUAD)
    assert q.min() >= 0 and q.max() <= 1


def _orientation_reference(xyz):
    """The normal and sense from ``np.cross`` on the corner array, for comparison."""
    areas = 0.5 * np.cross(xyz[:, 2] - xyz[:, 0], xyz[:, 3] - xyz[:, 1])
    normal = areas.sum(axis=0) / np.linalg.norm(areas.sum(axis=0))
    signed = areas @ normal
    return normal, bool((signed > 0).all() or (signed < 0).all())


@pytest.mark.parametrize("kind", [QUAD, HEXAHEDRON])
@pytest.mark.parametrize("power", [-40, 40])
def test_metrics_do_not_depend_on_the_unit_of_length(kind, power):
    """Verdict's absolute thresholds made every quad of a mesh in units 2^-40 (edges 1e-13)
    degenerate: scaled Jacobian 0. Measured in a power-of-two unit, each value is the unit mesh's
    bit for bit, sizes scaled exactly (Q a length, area and volume, the Jacobian an area or a
    volume)."""
    rng = np.random.default_rng(7)
    if kind is QUAD:
        points, elements = grids.rectangle(12, 9, (1.0, 0.8))
        points[:, :2] += rng.uniform(-0.02, 0.02, (len(points), 2))
    else:
        points, elements = grids.box(6, 5, 4, (1.0, 0.8, 0.6))
        points += rng.uniform(-0.03, 0.03, points.shape)
    scale = 2.0**power

    def orientation(p):
        return quality.quad_orientation(p, elements) if kind is QUAD else None

    reference = quality.element_metrics(points, elements, kind, orientation(points))
    scaled_points = points * scale
    got = quality.element_metrics(scaled_points, elements, kind, orientation(scaled_points))
    sizes = {"Q": 1, "area": 2, "volume": 3, "jacobian": kind.dim}
    for name, values in reference.items():
        np.testing.assert_array_equal(got[name], values * scale ** sizes.get(name, 0), err_msg=name)
    assert reference["scaled_jacobian"].min() > 0.5
    flags, sj = quality.inverted_and_scaled_jacobian(scaled_points, elements, kind,
                                                     orientation(scaled_points))
    np.testing.assert_array_equal(sj, reference["scaled_jacobian"])
    assert not flags.any()


def test_a_tilted_plane_stored_in_float32_is_planar_and_a_real_bend_is_not():
    """Float32 coordinates lie about 1e-7 of their size off their plane: planar still (it was
    refused as curved). A bend float32 rounding cannot explain, or any bend of 1e-7 in float64
    coordinates, is a curved surface."""
    points, quads = grids.rectangle(21, 11, (2.0, 1.0))
    tilted = (points + [50.0, -20.0, 3.0]) @ np.linalg.qr(np.random.default_rng(1).normal(size=(3, 3)))[0].T
    single = tilted.astype(np.float32).astype(np.float64)
    off = np.abs((single - single[0]) @ quality.quad_orientation(tilted, quads).normal).max()
    assert off > 1e-9 * 2.3  # over the float64 tolerance: refused before
    assert quality.quad_orientation(single, quads).sense != "3d"
    assert quality.quad_orientation(tilted, quads).sense != "3d"
    normal = quality.quad_orientation(tilted, quads).normal
    bump = np.sin(np.pi * points[:, 0] / 2.0)[:, None] * normal
    assert quality.quad_orientation((tilted + 1e-4 * bump).astype(np.float32).astype(float),
                                    quads).sense == "3d"
    assert quality.quad_orientation(tilted + 1e-7 * bump, quads).sense == "3d"


@pytest.mark.parametrize("tilt", [False, True])
def test_orientation_from_points_and_elements_matches_a_cross_product_reference(tilt):
    """``quad_orientation(points, elements)`` (10,000 quads: two chunks) gives the normal of
    ``np.cross`` on the gathered corners and its sense, ignores nodes no quad uses (one lies off
    the plane), and says "mixed" or "3d" where it should."""
    points, quads = grids.rectangle(101, 101, (3.0, 2.0))
    assert len(quads) > quality.CHUNK
    if tilt:
        points = points @ np.linalg.qr(np.random.default_rng(4).normal(size=(3, 3)))[0].T
    normal = np.cross(points[1] - points[0], points[101] - points[0])
    points = np.vstack([points, points[0] + normal / np.linalg.norm(normal)])  # unused, off-plane
    curved = points.copy()
    curved[:, 2] += 0.1 * np.sin(points[:, 0])
    mixed = quads.copy()
    mixed[::7] = mixed[::7, ::-1]
    for p, q, sense in [(points, quads, None), (points, quads[:, ::-1], None),
                        (points, mixed, "mixed"), (curved, quads, "3d")]:
        got = quality.quad_orientation(p, q)
        if sense is not None:
            assert got.sense == sense
            continue
        reference, one_sense = _orientation_reference(p[q])
        assert one_sense and got.sense in ("counter-clockwise", "clockwise")
        np.testing.assert_allclose(got.normal, reference, rtol=0, atol=1e-12)
    ccw, cw = quality.quad_orientation(points, quads), quality.quad_orientation(points, quads[:, ::-1])
    assert {ccw.sense, cw.sense} == {"counter-clockwise", "clockwise"}


def test_a_mesh_of_mostly_near_collapsed_elements_is_measured_in_its_own_unit():
    """The unit came from edge 0-1 alone: two triangles stored as quads with that edge 1e-16 long
    set a unit of 2^-53, and the unit square beside them got area 0.0123 and the triangles a
    scaled Jacobian of 0.707 (VTK: 0, as a collapsed edge gets), so a check passed."""
    e = 1e-16
    points = np.array([[0, 0, 0], [e, 0, 0], [1, 1, 0], [0, 1, 0], [0, 2, 0], [e, 2, 0], [1, 3, 0],
                       [0, 3, 0], [4, 0, 0], [5, 0, 0], [5, 1, 0], [4, 1, 0]], dtype=float)
    quads = np.arange(12).reshape(3, 4)
    values = quality.element_metrics(points, quads, QUAD, quality.quad_orientation(points, quads))
    np.testing.assert_allclose(values["area"], [0.5, 0.5, 1.0])
    np.testing.assert_array_equal(values["scaled_jacobian"], [0.0, 0.0, 1.0])
    corners = np.array([[0, 0, 0], [1e-11, 0, 0], [1, 1, 0], [0, 1, 0], [0, 0, 1], [1, 0, 1],
                        [1, 1, 1], [0, 1, 1]], dtype=float)
    hexes = np.arange(8)[None]
    hexes_and_a_cube = np.vstack([corners, corners + 2.0]), np.vstack([hexes, hexes + 8])
    np.testing.assert_allclose(quality.element_metrics(*hexes_and_a_cube, HEXAHEDRON, None)["volume"],
                               [0.75, 0.75], rtol=1e-9)


@pytest.mark.parametrize("scale", [1.0, 1e-16, 1e-25])
def test_orientation_and_inverted_count_do_not_depend_on_the_unit(scale):
    """The test for "no sense prevails" was an absolute 1e-30 on the summed area: at 1e-16
    across, a valid grid came out "mixed" and a folded quad was no longer counted as inverted."""
    points, quads = perturbed_grid(4, 4, amount=0.0)
    middle = np.flatnonzero(np.all(np.isclose(points[:, :2], [1.0, 1.0]), axis=1))[0]
    folded = points.copy()
    folded[middle, :2] = [2.4, 2.4]  # past its neighbours: the quads around it fold
    for mesh, valid in ((points, True), (folded, False)):
        orientation = quality.quad_orientation(mesh * scale, quads)
        unscaled = quality.quad_orientation(mesh, quads)
        assert orientation.sense == unscaled.sense and (unscaled.sense == "counter-clockwise") == valid
        flags = quality.element_metrics(mesh * scale, quads, QUAD, orientation)["inverted"]
        reference = quality.element_metrics(mesh, quads, QUAD, unscaled)["inverted"]
        assert np.array_equal(flags, reference) and reference.any() != valid


def test_a_mirrored_half_of_equal_area_is_found():
    """With exactly half the area in each sense the summed area cancelled: every quad was judged
    by its own normal, 0 counted inverted, and check passed. The largest quad's sense decides."""
    points, quads = perturbed_grid(5, 5, amount=0.0)
    left = points[quads].mean(axis=1)[:, 0] < 2.0
    quads[left] = quads[left][:, ::-1]  # two of four columns wound the other way
    orientation = quality.quad_orientation(points, quads)
    assert orientation.normal is not None and orientation.sense == "mixed"
    flags = quality.element_metrics(points, quads, QUAD, orientation)["inverted"]
    assert flags.sum() == 8 and ((flags == left).all() or (flags == ~left).all())


@pytest.mark.parametrize("flipped", [[], [17], [3, 40, 77], list(range(48))])
def test_quads_flipped_on_a_curved_surface_count_as_inverted(flipped):
    """On a curved surface each quad was judged by its own normal, which a reversed node order
    turns with it: a cylinder patch with flipped quads had 0 inverted and passed ``check``. Now
    the quads whose order runs against most of their part's count (as the minority sense does in
    a planar mesh); half and half: the half without the first quad."""
    points, quads = grids.rectangle(13, 9, (1.0, 1.0))
    angle, height = points[:, 0] * 2.0, points[:, 1]
    surface = np.column_stack([np.cos(angle), np.sin(angle), height])
    quads = quads.copy()
    quads[flipped] = quads[flipped][:, ::-1]
    orientation = quality.quad_orientation(surface, quads)
    assert orientation.sense == "3d"
    flags = quality.element_metrics(surface, quads, QUAD, orientation)["inverted"]
    expected = np.zeros(len(quads), bool)
    expected[flipped] = True
    if len(flipped) == len(quads) // 2:
        expected = expected if 0 not in flipped else ~expected
    np.testing.assert_array_equal(flags, expected)


def _cube_surface(n: int, reversed_faces=()):
    """The six faces of the unit cube, each an n x n grid of quads meshed on its own (as a CAD
    model's faces are), outward except the faces ``reversed_faces``; nodes merged along edges."""
    base, quads = grids.rectangle(n, n, (1.0, 1.0))
    u, v = base[:, 0], base[:, 1]
    faces = [np.column_stack(c) for c in (
        (v, u, 0 * u), (u, v, 1 + 0 * u), (u, 0 * u, v), (v, 1 + 0 * u, u),
        (0 * u, v, u), (1 + 0 * u, u, v))]
    points = np.concatenate(faces)
    elements = np.concatenate([quads + k * len(base) for k in range(6)])
    per = len(quads)
    for k in reversed_faces:
        elements[k * per:(k + 1) * per] = elements[k * per:(k + 1) * per, ::-1]
    merged, index = np.unique(np.round(points, 9), axis=0, return_inverse=True)
    return merged, index.ravel()[elements], per


@pytest.mark.parametrize("reversed_faces", [(), (0,), (1, 2, 5), (0, 1, 2, 3, 4, 5)])
def test_faces_of_a_surface_meshed_in_either_sense_are_not_inverted(reversed_faces):
    """A box surface meshed face by face in the faces' own senses (Gmsh's built-in kernel gives
    each face the sense of its curve loop): the minority faces' quads were counted inverted across
    the 90-degree edges, and ``check`` failed a mesh of squares. Parts now connect only where the
    surface does not crease; a quad flipped inside a face still counts."""
    points, quads, per = _cube_surface(5, reversed_faces)
    orientation = quality.quad_orientation(points, quads)
    assert orientation.sense == "3d"
    assert not quality.element_metrics(points, quads, QUAD, orientation)["inverted"].any()
    quads[per + 7] = quads[per + 7][::-1]
    flags = quality.element_metrics(points, quads, QUAD, orientation)["inverted"]
    assert np.flatnonzero(flags).tolist() == [per + 7]


def test_a_flipped_quad_on_a_coarse_cylinder_counts_as_inverted():
    """Eight quads around a cylinder meet at 45 degrees: under the crease angle, so one flipped
    quad is still inverted against its ring."""
    points, quads = grids.rectangle(9, 3, (1.0, 1.0))
    angle, height = points[:, 0] * 2.0 * np.pi, points[:, 1]
    surface = np.column_stack([np.cos(angle), np.sin(angle), height])
    merged, index = np.unique(np.round(surface, 9), axis=0, return_inverse=True)
    quads = index.ravel()[quads]
    quads[5] = quads[5][::-1]
    orientation = quality.quad_orientation(merged, quads)
    flags = quality.element_metrics(merged, quads, QUAD, orientation)["inverted"]
    assert np.flatnonzero(flags).tolist() == [5]


def test_report_blocks_take_the_metric_sets_one_at_a_time():
    """From an iterator the blocks are those of the list (shared edges for the dimensional
    metrics too), and when the second set is made the first one's bounded metrics are gone."""
    import gc
    import weakref

    from meshsmooth_cli import report

    points, quads = grids.rectangle(9, 7, (8.0, 6.0))
    moved, _ = perturbed_grid(9, 7, 0.3, seed=3)
    orientation = quality.quad_orientation(points, quads)
    sets = [quality.element_metrics(p, quads, QUAD, orientation) for p in (points, moved)]
    first_bounded = []

    def one_at_a_time():
        first = quality.element_metrics(points, quads, QUAD, orientation)
        first_bounded.append(weakref.ref(first["scaled_jacobian"]))
        yield first
        del first
        gc.collect()
        assert first_bounded[0]() is None  # only the dimensional metrics were kept
        yield quality.element_metrics(moved, quads, QUAD, orientation)

    assert report.quality_blocks(one_at_a_time(), 6) == report.quality_blocks(sets, 6)
    assert report.quality_blocks(sets, 6)[0]["Q"]["histogram"]["edges"][-1] == max(
        float(s["Q"].max()) for s in sets)
