"""Unit tests of loadtwin.stability: margins, support polygon, Force-Angle, allowable, status.

Tolerances: the geometry is a handful of float64 operations on coordinates of order 1-10 m,
so results that are exact in real arithmetic agree to ~1e-15 relative; 1e-12 (absolute, in m
or relative) leaves three orders of magnitude for accumulated rounding while still catching
any modelling error (which would show at the mm level or above).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from loadtwin.stability import (
    RATED_CAPACITY_PRESETS,
    REAR_AXLE_SHARE_PRESETS,
    RatedCapacityRule,
    RearAxleShareRule,
    StabilityGeometryError,
    Status,
    StatusMonitor,
    StatusThresholds,
    TippingRule,
    allowable_weight,
    assess,
    force_angle,
    static_margins,
    status_sequence,
    support_polygon,
)
from loadtwin.stability.polygon import SupportPolygon

TOL = 1e-12  # see module docstring

# A T7-class tractor on level ground: wheelbase 2.8 m, front track 1.90 m, rear 1.80 m.
CONTACTS = np.array(
    [[2.8, 0.95, 0.0], [2.8, -0.95, 0.0], [0.0, 0.90, 0.0], [0.0, -0.90, 0.0]]
)  # fl, fr, rl, rr
PIVOT = np.array([2.8, 0.0, 0.55])
SQUARE = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])


def rot_x(phi: float) -> np.ndarray:
    c, s = math.cos(phi), math.sin(phi)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rot_y(theta: float) -> np.ndarray:
    c, s = math.cos(theta), math.sin(theta)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rot_z(psi: float) -> np.ndarray:
    c, s = math.cos(psi), math.sin(psi)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


# ----------------------------------------------------------------------------- static margins


def test_unit_square_centre_is_half_everywhere() -> None:
    np.testing.assert_allclose(static_margins(SQUARE, [0.5, 0.5]), [0.5] * 4, rtol=0, atol=TOL)


def test_margins_shapes_and_edge_order() -> None:
    pts = np.array([[0.5, 0.5], [0.1, 0.2], [2.0, 0.5]])
    out = static_margins(SQUARE, pts)
    assert out.shape == (3, 4)
    # edge 0 is the bottom (y = 0), 1 the right (x = 1), 2 the top, 3 the left
    np.testing.assert_allclose(out[1], [0.2, 0.9, 0.8, 0.1], atol=TOL)
    np.testing.assert_allclose(out[2], [0.5, -1.0, 0.5, 2.0], atol=TOL)
    assert static_margins(SQUARE, [0.5, 0.5]).shape == (4,)


@pytest.mark.parametrize(
    ("vertices", "point", "word"),
    [
        (np.zeros((4, 3)), [0.0, 0.0], "vertices"),
        (np.zeros((2, 2)), [0.0, 0.0], "vertices"),
        (SQUARE, [0.0, 0.0, 0.0], "point"),
        (SQUARE, np.zeros((3, 3)), "point"),
        (np.array([[0.0, 0.0], [np.nan, 0.0], [1.0, 1.0]]), [0.0, 0.0], "vertices"),
    ],
)
def test_margins_reject_bad_shapes(vertices: np.ndarray, point: object, word: str) -> None:
    with pytest.raises(ValueError, match=word):
        static_margins(vertices, point)


@pytest.mark.parametrize(
    ("vertices", "word"),
    [
        (SQUARE[::-1], "clockwise"),
        (np.array([[0.0, 0.0], [1.0, 0.0], [2.0, 0.0]]), "zero area"),
        (np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 0.0], [0.0, 1.0]]), "repeated vertex"),
        (np.array([[0.0, 0.0], [2.0, 0.0], [1.0, 0.5], [2.0, 2.0], [0.0, 2.0]]), "convex"),
        (np.array([[0.0, 0.0], [1.0, 0.0], [2.0, 0.0], [1.0, 1.0]]), "convex"),
        # pentagram: a left turn at every corner, but two revolutions
        (
            np.array([[math.cos(a), math.sin(a)] for a in np.arange(5) * 4 * math.pi / 5]),
            "convex",
        ),
    ],
)
def test_margins_reject_bad_polygons(vertices: np.ndarray, word: str) -> None:
    with pytest.raises(StabilityGeometryError, match=word) as info:
        static_margins(vertices, [0.5, 0.5])
    assert isinstance(info.value, ValueError)
    assert info.value.argument == "vertices"


def test_margins_nan_point_propagates() -> None:
    assert np.all(np.isnan(static_margins(SQUARE, [np.nan, 0.5])))


# ---------------------------------------------------------------------------- support polygon


def test_floating_axle_triangle_on_level_ground() -> None:
    poly = support_polygon(CONTACTS, PIVOT)
    assert poly.mode == "floating"
    assert poly.edge_names == ("front-left", "rear", "front-right")
    assert poly.vertex_names == ("pivot", "rl", "rr")
    assert poly.edge_joins == (("pivot", "rl"), ("rl", "rr"), ("rr", "pivot"))
    np.testing.assert_allclose(poly.vertices_2d, [[2.8, 0.0], [0.0, 0.9], [0.0, -0.9]], atol=TOL)
    np.testing.assert_allclose(poly.vertices_3d[0], [2.8, 0.0, 0.0], atol=TOL)  # on fl–fr
    np.testing.assert_allclose(poly.basis, [[1, 0, 0], [0, 1, 0]], atol=TOL)
    assert poly.beam_length == pytest.approx(2.8, abs=TOL)


def test_axle_on_stop_gives_the_quadrilateral() -> None:
    for side in ("left", "right"):
        poly = support_polygon(CONTACTS, PIVOT, side)
        assert poly.edge_names == ("front", "left", "rear", "right")
        assert poly.vertex_names == ("fr", "fl", "rl", "rr")
        np.testing.assert_allclose(poly.vertices_2d, CONTACTS[[1, 0, 2, 3], :2], atol=TOL)


def test_one_sided_stop_polygons() -> None:
    left = support_polygon(CONTACTS, PIVOT, "left", one_sided_stop=True)
    assert left.vertex_names == ("pivot", "fl", "rl", "rr")
    assert left.edge_names == ("front", "left", "rear", "front-right")
    right = support_polygon(CONTACTS, PIVOT, "right", one_sided_stop=True)
    assert right.vertex_names == ("fr", "pivot", "rl", "rr")
    assert right.edge_names == ("front", "front-left", "rear", "right")
    # The one-sided polygon lies between the triangle and the quadrilateral.
    cog = np.array([1.0, -0.5, 1.0])
    tri = assess(support_polygon(CONTACTS, PIVOT), cog).min_margin
    quad = assess(support_polygon(CONTACTS, PIVOT, "right"), cog).min_margin
    one = assess(right, cog).min_margin
    assert isinstance(tri, float) and isinstance(quad, float) and isinstance(one, float)
    assert tri < one <= quad


def test_triangle_is_where_the_three_reactions_are_non_negative() -> None:
    """Independent statics: rl, rr and the front point carry m·g; reactions >= 0 inside."""
    poly = support_polygon(CONTACTS, PIVOT)
    pts = poly.vertices_2d  # (pivot, rl, rr)
    a = np.vstack((np.ones(3), pts.T))  # force balance; moments about the y and x axes
    rng = np.random.default_rng(1)
    for xy in rng.uniform([-1.0, -1.5], [4.0, 1.5], size=(200, 2)):
        reactions = np.linalg.solve(a, np.array([1.0, *xy]))
        margins = poly.margins_2d(xy)
        # reaction at vertex j vanishes on the opposite edge (j+1): same sign as its margin
        for j in range(3):
            assert np.sign(reactions[j]) == np.sign(margins[(j + 1) % 3])


def test_heading_frame_follows_yaw_and_gravity_may_be_unnormalized() -> None:
    r = rot_z(0.7)
    shifted = CONTACTS @ r.T + [10.0, -3.0, 0.0]
    poly = support_polygon(shifted, r @ PIVOT + [10.0, -3.0, 0.0], gravity=(0.0, 0.0, -9.81))
    ref = support_polygon(CONTACTS, PIVOT)
    offset = poly.vertices_2d[1] - ref.vertices_2d[1]
    np.testing.assert_allclose(poly.vertices_2d - offset, ref.vertices_2d, atol=1e-12)
    np.testing.assert_allclose(poly.basis[0], r[:, 0], atol=TOL)
    np.testing.assert_allclose(poly.gravity, [0.0, 0.0, -1.0], atol=TOL)


def test_support_polygon_rejects_bad_input() -> None:
    with pytest.raises(ValueError, match="contacts"):
        support_polygon(CONTACTS[:3], PIVOT)
    with pytest.raises(ValueError, match="pivot"):
        support_polygon(CONTACTS, PIVOT[:2])
    with pytest.raises(ValueError, match="gravity"):
        support_polygon(CONTACTS, PIVOT, gravity=(0.0, 0.0, 0.0))
    with pytest.raises(ValueError, match="axle_on_stop"):
        support_polygon(CONTACTS, PIVOT, "up")  # type: ignore[arg-type]
    with pytest.raises(StabilityGeometryError, match="fl, fr, rl, rr"):
        support_polygon(CONTACTS[[1, 0, 2, 3]], PIVOT, "left")  # left and right swapped
    with pytest.raises(StabilityGeometryError, match="contacts"):
        support_polygon(CONTACTS, PIVOT, gravity=(1.0, 0.0, 0.0))  # heading along gravity


def test_polygon_arrays_are_read_only() -> None:
    poly = support_polygon(CONTACTS, PIVOT)
    with pytest.raises(ValueError, match="read-only"):
        poly.vertices_2d[0, 0] = 1.0


# ------------------------------------------------------------------------ roll / pitch shift


# Equal tracks, so that the side edges are parallel to x and the margins are lateral distances.
RECT = np.array([[2.8, 0.9, 0.0], [2.8, -0.9, 0.0], [0.0, 0.9, 0.0], [0.0, -0.9, 0.0]])


@pytest.mark.parametrize("roll", [-0.4, -0.1, 0.0, 0.2, 0.5])
@pytest.mark.parametrize("h", [0.0, 0.8, 1.6])
def test_roll_shifts_projected_cog_by_h_tan_roll(roll: float, h: float) -> None:
    """Ground tilted by ``roll`` (machine rotated about x), gravity vertical.

    In the ground's own metric the gravity line through a COG at height h meets the ground
    h·tan(roll) downhill of the COG's foot; the horizontal projection scales lateral ground
    distances by cos(roll). So margin_right = cos(roll)·(t/2 − h·tan(roll)), exactly.
    """
    r = rot_x(roll)
    poly = support_polygon(RECT @ r.T, r @ PIVOT, "left")
    res = assess(poly, r @ np.array([1.4, 0.0, h]))
    right = res.margins[poly.edge_names.index("right")]
    left = res.margins[poly.edge_names.index("left")]
    assert right / math.cos(roll) == pytest.approx(0.9 - h * math.tan(roll), abs=TOL)
    assert left / math.cos(roll) == pytest.approx(0.9 + h * math.tan(roll), abs=TOL)
    # the projected COG itself, measured along the tilted ground: −h·tan(roll) laterally
    assert res.cog_2d[1] / math.cos(roll) == pytest.approx(-h * math.tan(roll), abs=TOL)


@pytest.mark.parametrize("pitch", [-0.3, 0.25])
def test_pitch_shifts_projected_cog_by_h_tan_pitch(pitch: float) -> None:
    r = rot_y(pitch)  # ISO 8855: positive pitch is nose-down, the COG moves forward
    poly = support_polygon(RECT @ r.T, r @ PIVOT, "left")
    h, x = 1.2, 1.0
    res = assess(poly, r @ np.array([x, 0.0, h]))
    front, rear = res.margins[0], res.margins[2]
    assert front / math.cos(pitch) == pytest.approx(2.8 - x - h * math.tan(pitch), abs=TOL)
    assert rear / math.cos(pitch) == pytest.approx(x + h * math.tan(pitch), abs=TOL)


# --------------------------------------------------------------------------------- assess


def test_assess_scalar_batch_and_nan() -> None:
    poly = support_polygon(CONTACTS, PIVOT, "left")
    one = assess(poly, [2.7, 0.1, 1.0])
    assert one.critical_edge == "front"
    assert one.inside is True
    assert one.min_margin == pytest.approx(0.1, abs=TOL)
    batch = assess(poly, [[2.7, 0.1, 1.0], [1.0, 2.0, 1.0], [np.nan, 0.0, 0.0]])
    assert batch.margins.shape == (3, 4)
    assert batch.critical_edge == ("front", "left", "")
    np.testing.assert_array_equal(batch.inside, [True, False, False])
    assert np.isnan(batch.min_margin[2])  # type: ignore[index]
    with pytest.raises(ValueError, match="cog"):
        assess(poly, [1.0, 0.0])


# ---------------------------------------------------------------------------- force angle


def paper_force_angle(
    points_cw: np.ndarray, pc: np.ndarray, fr: np.ndarray, nr: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Papadopoulos & Rey (1996), literally: clockwise points, σ from (l̂ × f̂*)·â < 0."""
    k = len(points_cw)
    thetas, betas = [], []
    for i in range(k):
        p1, p2 = points_cw[i], points_cw[(i + 1) % k]
        a = (p2 - p1) / np.linalg.norm(p2 - p1)
        proj = np.eye(3) - np.outer(a, a)
        l_vec = proj @ (p2 - pc)
        f = proj @ fr
        n = np.outer(a, a) @ nr
        l_hat = l_vec / np.linalg.norm(l_vec)
        f_star = f + np.cross(l_hat, n) / np.linalg.norm(l_vec)
        f_hat = f_star / np.linalg.norm(f_star)
        sigma = 1.0 if np.cross(l_hat, f_hat) @ a < 0 else -1.0
        theta = sigma * math.acos(float(np.clip(f_hat @ l_hat, -1.0, 1.0)))
        d = -l_vec + (l_vec @ f_hat) * f_hat
        thetas.append(theta)
        betas.append(theta * np.linalg.norm(d) * np.linalg.norm(f_star))
    return np.array(thetas), np.array(betas)


def test_force_angle_equals_the_papers_definition() -> None:
    rng = np.random.default_rng(7)
    for _ in range(50):
        r = rot_x(rng.uniform(-0.4, 0.4)) @ rot_y(rng.uniform(-0.3, 0.3))
        poly = support_polygon(
            CONTACTS @ r.T, r @ PIVOT, (None, "left", "right")[int(rng.integers(3))]
        )
        pc = rng.uniform([-0.5, -1.2, 0.3], [3.5, 1.2, 2.5])
        fr = 6000.0 * np.array([0.0, 0.0, -9.81]) + rng.normal(0.0, 2e4, 3)
        nr = rng.normal(0.0, 5e3, 3)
        res = force_angle(poly, pc, fr, nr)
        k = len(poly.edge_names)
        theta_p, beta_p = paper_force_angle(poly.vertices_3d[::-1], pc, fr, nr)
        # paper edge j (clockwise) is our edge k-2-j traversed backwards
        order = [(k - 2 - j) % k for j in range(k)]
        # acos near ±1 loses ~sqrt(eps) ≈ 1e-8 rad; the atan2 form is the accurate one
        np.testing.assert_allclose(res.theta[order], theta_p, rtol=0, atol=1e-7)
        np.testing.assert_allclose(res.beta[order], beta_p, rtol=1e-6, atol=1e-3)


def test_force_angle_lateral_acceleration_and_batch() -> None:
    poly = support_polygon(CONTACTS, PIVOT, "left")
    m, cog = 6000.0, np.array([1.4, 0.0, 1.2])
    at_rest = force_angle(poly, cog, [0.0, 0.0, -m * 9.81])
    # turning left: centripetal acceleration +y, inertial force −m·a pushes to the right
    turning = force_angle(poly, cog, [0.0, -m * 3.0, -m * 9.81])
    right = poly.edge_names.index("right")
    assert turning.theta[right] < at_rest.theta[right]
    assert turning.critical_edge == "right"
    batch = force_angle(poly, [cog, cog], [[0.0, 0.0, -m * 9.81], [0.0, -m * 3.0, -m * 9.81]])
    np.testing.assert_allclose(batch.theta[1], turning.theta, atol=TOL)
    assert batch.critical_edge == (at_rest.critical_edge, "right")
    with pytest.raises(ValueError, match="same number"):
        force_angle(poly, [cog, cog], np.zeros((3, 3)))


def test_force_angle_through_assess() -> None:
    poly = support_polygon(CONTACTS, PIVOT)
    res = assess(poly, [1.0, 0.0, 1.0], force=[0.0, 0.0, -5e4], moment=[0.0, 0.0, 0.0])
    assert res.force_angle is not None
    assert res.force_angle.min_theta > 0.0
    assert assess(poly, [1.0, 0.0, 1.0]).force_angle is None


# ------------------------------------------------------------------------------ allowable


def test_tipping_mass_hand_computed() -> None:
    poly = support_polygon(CONTACTS, PIVOT, "left")  # front edge at x = 2.8
    res = allowable_weight(poly, [1.2, 0.0, 1.0], 6000.0, [4.0, 0.0, 2.0], 500.0, 100.0)
    # about the front line: 6000·1.6 = M_tip·1.2
    assert res.tipping_mass == pytest.approx(8000.0, rel=TOL)
    assert res.tipping_edge == "front"
    assert res.payload_conservative == pytest.approx(700.0)  # 500 + 2·100
    assert res.allowable == pytest.approx(7300.0, rel=TOL)
    assert res.load_ratio == pytest.approx(700.0 / 8000.0, rel=TOL)
    assert res.unloaded_ok is True


def test_rated_capacity_presets() -> None:
    poly = support_polygon(CONTACTS, PIVOT, "left")
    args = (poly, [1.2, 0.0, 1.0], 6000.0, [4.0, 0.0, 2.0], 500.0, 100.0)
    for name, factor in RATED_CAPACITY_PRESETS.items():
        res = allowable_weight(*args, rule=RatedCapacityRule.preset(name))
        assert res.rule == "rated-capacity"
        assert res.capacity == pytest.approx(factor * 8000.0, rel=TOL)
    assert RATED_CAPACITY_PRESETS == {
        "bucket": 0.5,
        "pallet-forks": 0.8,
        "pallet-forks-rough": 0.6,
    }
    with pytest.raises(ValueError, match="preset"):
        RatedCapacityRule.preset("shovel")
    with pytest.raises(ValueError, match="factor"):
        RatedCapacityRule(1.5)


def test_rear_axle_share_independent_beam() -> None:
    poly = support_polygon(CONTACTS, PIVOT, "left")
    m0, c0, p = 6000.0, np.array([1.2, 0.0, 1.0]), np.array([4.0, 0.0, 2.0])
    for share in REAR_AXLE_SHARE_PRESETS.values():
        res = allowable_weight(poly, c0, m0, p, 0.0, rule=RearAxleShareRule(share))
        m = float(res.capacity)
        x = (m0 * c0[0] + m * p[0]) / (m0 + m)  # combined COG, level ground
        rear = (m0 + m) * (2.8 - x) / 2.8  # moments about the front contact line
        assert rear == pytest.approx(share * m0, rel=1e-12)
    ref = allowable_weight(
        poly, c0, m0, p, 300.0, rule=RearAxleShareRule.preset("minimum-20", reference_mass=7000)
    )
    assert ref.capacity == pytest.approx((m0 * 1.6 - 0.2 * 7000 * 2.8) / 1.2, rel=TOL)
    assert ref.rear_axle_load == pytest.approx((m0 * 1.6 - 300.0 * 1.2) / 2.8, rel=TOL)


def test_allowable_edge_cases() -> None:
    poly = support_polygon(CONTACTS, PIVOT, "left")
    inside = allowable_weight(poly, [1.2, 0.0, 1.0], 6000.0, [2.0, 0.0, 1.0], 500.0)
    assert inside.tipping_mass == math.inf and inside.tipping_edge == ""
    assert inside.load_ratio == 0.0
    outside = allowable_weight(poly, [3.0, 0.0, 1.0], 6000.0, [4.0, 0.0, 1.0], 0.0)
    assert outside.tipping_mass == 0.0 and outside.unloaded_ok is False
    assert outside.load_ratio == math.inf  # at the limit whatever the payload: danger
    nan = allowable_weight(poly, [1.2, 0.0, 1.0], 6000.0, [4.0, 0.0, 1.0], math.nan)
    assert math.isnan(nan.allowable) and math.isnan(nan.load_ratio)
    with pytest.raises(ValueError, match="machine_mass"):
        allowable_weight(poly, [1.2, 0.0, 1.0], 0.0, [4.0, 0.0, 1.0], 1.0)
    with pytest.raises(ValueError, match="payload_sigma"):
        allowable_weight(poly, [1.2, 0.0, 1.0], 6e3, [4.0, 0.0, 1.0], 1.0, -1.0)
    with pytest.raises(ValueError, match="k_sigma"):
        allowable_weight(poly, [1.2, 0.0, 1.0], 6e3, [4.0, 0.0, 1.0], 1.0, k_sigma=-1.0)
    with pytest.raises(ValueError, match="same number"):
        allowable_weight(poly, np.zeros((2, 3)), 6e3, np.zeros((3, 3)), 1.0)


def test_allowable_vectorized_equals_scalar_calls() -> None:
    poly = support_polygon(CONTACTS @ rot_x(0.2).T, rot_x(0.2) @ PIVOT)
    rng = np.random.default_rng(3)
    c0 = rng.uniform([0.8, -0.2, 0.8], [1.6, 0.2, 1.2], (20, 3))
    pp = rng.uniform([2.0, -1.0, 0.5], [5.0, 1.0, 3.5], (20, 3))
    pm, sg = rng.uniform(0, 2000, 20), rng.uniform(0, 100, 20)
    for rule in (TippingRule(), RatedCapacityRule(0.5), RearAxleShareRule(0.45)):
        batch = allowable_weight(poly, c0, 6000.0, pp, pm, sg, k_sigma=1.5, rule=rule)
        assert isinstance(batch.allowable, np.ndarray)
        for i in range(20):
            one = allowable_weight(poly, c0[i], 6000.0, pp[i], pm[i], sg[i], k_sigma=1.5, rule=rule)
            assert one.allowable == pytest.approx(batch.allowable[i], rel=TOL)
            assert one.tipping_edge == batch.tipping_edge[i]


# --------------------------------------------------------------------------------- status


def test_status_rises_immediately_and_falls_after_band_and_hold() -> None:
    mon = StatusMonitor(
        StatusThresholds(margin_warning=0.30, margin_danger=0.10, margin_band=0.05, hold_time=0.5)
    )
    assert mon.status is Status.UNKNOWN
    assert mon.update(1.0, 0.1, t=0.0) is Status.OK
    assert mon.update(0.29, 0.1, t=0.01) is Status.WARNING  # immediately
    assert mon.update(0.05, 0.1, t=0.02) is Status.DANGER
    assert mon.update(0.2, 0.1, t=0.03) is Status.DANGER  # cleared, not yet held
    assert mon.update(0.2, 0.1, t=0.52) is Status.DANGER  # 0.49 s < 0.5 s
    assert mon.update(0.2, 0.1, t=0.531) is Status.WARNING  # held 0.501 s
    assert mon.update(0.33, 0.1, t=2.0) is Status.WARNING  # inside the band: no release
    assert mon.update(0.36, 0.1, t=2.1) is Status.WARNING
    assert mon.update(0.36, 0.1, t=2.61) is Status.OK
    assert mon.update(0.36, 0.95, t=2.62) is Status.DANGER  # load ratio too


def test_status_unknown_on_bad_data_never_ok() -> None:
    mon = StatusMonitor()
    assert mon.update(1.0, 0.1, t=0.0) is Status.OK
    assert mon.update(math.nan, 0.1, t=0.1) is Status.UNKNOWN
    assert mon.update(1.0, math.nan, t=0.2) is Status.UNKNOWN
    assert mon.update(1.0, None, t=0.3) is Status.UNKNOWN  # ratio thresholds are on
    assert mon.update(1.0, 0.1, False, t=0.4) is Status.UNKNOWN
    assert mon.update(math.inf, 0.1, t=0.5) is Status.UNKNOWN
    assert mon.update(1.0, 0.1, t=0.6) is Status.OK
    assert mon.update(1.0, 0.1, t=0.5) is Status.UNKNOWN  # time went backwards
    assert mon.update(1.0, 0.1, t=math.nan) is Status.UNKNOWN
    assert mon.update(1.0, math.inf, t=0.7) is Status.DANGER  # zero capacity
    mon.reset()
    assert mon.status is Status.UNKNOWN


def test_status_fault_is_no_shortcut_from_danger() -> None:
    mon = StatusMonitor(StatusThresholds(hold_time=1.0))
    mon.update(0.05, 0.1, t=0.0)
    mon.update(1.0, 0.1, t=0.5)
    assert mon.update(1.0, 0.1, False, t=0.9) is Status.UNKNOWN
    assert mon.update(1.0, 0.1, t=1.0) is Status.DANGER  # hold restarted at 1.0
    assert mon.update(1.0, 0.1, t=1.99) is Status.DANGER
    assert mon.update(1.0, 0.1, t=2.0) is Status.OK


def test_status_first_sample_is_conservative_and_criteria_can_be_disabled() -> None:
    th = StatusThresholds()
    assert th.margin_warning is not None
    inside_band = th.margin_warning + th.margin_band / 2
    assert StatusMonitor().update(inside_band, 0.1, t=0.0) is Status.WARNING  # within the band
    margin_only = StatusThresholds(ratio_warning=None, ratio_danger=None)
    assert StatusMonitor(margin_only).update(1.0, None, t=0.0) is Status.OK
    ratio_only = StatusThresholds(margin_warning=None, margin_danger=None)
    assert StatusMonitor(ratio_only).update(None, 0.8, t=0.0) is Status.WARNING
    with pytest.raises(ValueError, match="margin_danger"):
        StatusThresholds(margin_warning=0.1, margin_danger=0.2)
    with pytest.raises(ValueError, match="hold_time"):
        StatusThresholds(hold_time=-1.0)


def test_status_sequence_matches_and_validates() -> None:
    t = np.arange(6) * 0.1
    m = np.array([1.0, 0.2, np.nan, 0.5, 0.5, 0.05])
    th = StatusThresholds(margin_warning=0.30, margin_danger=0.10, margin_band=0.05)
    out = status_sequence(
        t, m, np.full(6, 0.2), [True, True, True, False, True, True], thresholds=th
    )
    assert [s.value for s in out] == ["ok", "warning", "unknown", "unknown", "warning", "danger"]
    with pytest.raises(ValueError, match="margin"):
        status_sequence(t, m[:3])
    with pytest.raises(ValueError, match="load_ratio"):
        status_sequence(t, m, np.zeros((6, 1)))


def test_support_polygon_type() -> None:
    assert isinstance(support_polygon(CONTACTS, PIVOT), SupportPolygon)
