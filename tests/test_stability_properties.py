"""Property tests (hypothesis) of loadtwin.stability.

Tolerances. Coordinates are drawn within ±20 m and polygons have sizes 0.5-10 m. The margins
are one dot product and one subtraction of such numbers, so the rounding error is a few ulps
of 20 m, about 1e-14 m; rotations add a few more. ``ATOL = 1e-9 m`` (a micrometre's
thousandth) is five orders above that and far below anything physical. The allowable-weight
check is the brief's 1e-9 m on the combined COG margin.
"""

from __future__ import annotations

import itertools
import math

import numpy as np
from hypothesis import assume, event, given, settings
from hypothesis import strategies as st

from loadtwin.stability import (
    AxleStop,
    Status,
    StatusMonitor,
    StatusThresholds,
    allowable_weight,
    assess,
    force_angle,
    static_margins,
    status_sequence,
    support_polygon,
)

ATOL = 1e-9  # [m], see module docstring
Machine = tuple[np.ndarray, np.ndarray, np.ndarray, AxleStop]
SETTINGS = settings(max_examples=150, deadline=None)

finite = st.floats(-20.0, 20.0, allow_nan=False, allow_infinity=False)


@st.composite
def convex_polygons(draw: st.DrawFn) -> np.ndarray:
    """Strictly convex CCW polygons: points on an ellipse at well-separated sorted angles."""
    n = draw(st.integers(3, 8))
    gaps = np.array(draw(st.lists(st.floats(0.2, 1.0), min_size=n, max_size=n)))
    angles = np.cumsum(gaps / gaps.sum() * 2.0 * math.pi)
    # max gap < π keeps the centre inside; the ellipse keeps every corner strictly convex
    assume(float(np.max(gaps / gaps.sum())) * 2.0 * math.pi < math.pi - 0.1)
    a, b = draw(st.floats(0.5, 5.0)), draw(st.floats(0.5, 5.0))
    phi = draw(st.floats(-math.pi, math.pi))
    cx, cy = draw(finite), draw(finite)
    pts = np.column_stack((a * np.cos(angles), b * np.sin(angles)))
    c, s = math.cos(phi), math.sin(phi)
    return pts @ np.array([[c, s], [-s, c]]) + [cx, cy]


def rot2(phi: float) -> np.ndarray:
    c, s = math.cos(phi), math.sin(phi)
    return np.array([[c, -s], [s, c]])


def rot3(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """R = Rz(yaw)·Ry(pitch)·Rx(roll), ISO 8855 (docs/conventions.md)."""
    cr, sr, cp, sp, cy, sy = (
        math.cos(roll),
        math.sin(roll),
        math.cos(pitch),
        math.sin(pitch),
        math.cos(yaw),
        math.sin(yaw),
    )
    rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    return rz @ ry @ rx


@st.composite
def machines(draw: st.DrawFn) -> Machine:
    """Tractor-like contacts (fl, fr, rl, rr), pivot and gravity, on tilted ground."""
    wb = draw(st.floats(1.8, 3.5))
    tf, tr = draw(st.floats(1.2, 2.2)), draw(st.floats(1.2, 2.4))
    dz = np.array(draw(st.lists(st.floats(-0.05, 0.05), min_size=4, max_size=4)))
    chassis = np.array(
        [[wb, tf / 2, dz[0]], [wb, -tf / 2, dz[1]], [0.0, tr / 2, dz[2]], [0.0, -tr / 2, dz[3]]]
    )
    pivot = np.array([wb, draw(st.floats(-0.1, 0.1)), draw(st.floats(0.3, 0.8))])
    r = rot3(draw(st.floats(-0.5, 0.5)), draw(st.floats(-0.5, 0.5)), draw(st.floats(-3.2, 3.2)))
    t = np.array([draw(finite), draw(finite), draw(st.floats(-2.0, 2.0))])
    stop: AxleStop = draw(st.sampled_from([None, "left", "right"]))
    return chassis @ r.T + t, r @ pivot + t, r, stop


# ------------------------------------------------------------------------------- margins


@SETTINGS
@given(convex_polygons(), st.floats(-math.pi, math.pi), finite, finite, finite, finite)
def test_margins_invariant_under_rotation_and_translation(
    poly: np.ndarray, phi: float, tx: float, ty: float, px: float, py: float
) -> None:
    p = np.array([px, py])
    r, t = rot2(phi), np.array([tx, ty])
    before = static_margins(poly, p)
    after = static_margins(poly @ r.T + t, r @ p + t)
    np.testing.assert_allclose(after, before, rtol=0, atol=ATOL)


@SETTINGS
@given(convex_polygons(), st.integers(0, 7), st.floats(0.0, 1.0))
def test_point_on_an_edge_has_zero_margin_there(poly: np.ndarray, i: int, u: float) -> None:
    i %= len(poly)
    p = poly[i] + u * (poly[(i + 1) % len(poly)] - poly[i])
    m = static_margins(poly, p)
    assert abs(m[i]) <= ATOL
    assert np.all(m >= -ATOL)  # on the boundary of a convex polygon: no edge is violated


@SETTINGS
@given(convex_polygons(), st.integers(0, 7), st.floats(0.0, 1.0), st.floats(1e-3, 10.0))
def test_point_beyond_an_edge_is_negative_on_it(
    poly: np.ndarray, i: int, u: float, depth: float
) -> None:
    """The point reached by crossing edge i by ``depth`` has margin −depth on edge i."""
    i %= len(poly)
    a, b = poly[i], poly[(i + 1) % len(poly)]
    e = (b - a) / np.linalg.norm(b - a)
    inward = np.array([-e[1], e[0]])
    p = a + u * (b - a) - depth * inward
    m = static_margins(poly, p)
    assert m[i] < 0.0
    assert abs(m[i] + depth) <= ATOL


@SETTINGS
@given(convex_polygons(), st.lists(st.tuples(finite, finite), min_size=1, max_size=5))
def test_batch_margins_equal_single(poly: np.ndarray, pts: list[tuple[float, float]]) -> None:
    arr = np.array(pts)
    batch = static_margins(poly, arr)
    for k, p in enumerate(arr):
        np.testing.assert_allclose(batch[k], static_margins(poly, p), rtol=0, atol=ATOL)


# ---------------------------------------------------------------------- 3D polygon frames


@SETTINGS
@given(machines(), st.floats(-3.2, 3.2), finite, finite)
def test_support_margins_invariant_under_yaw_and_shift(
    machine: Machine, yaw: float, tx: float, ty: float
) -> None:
    contacts, pivot, r, stop = machine
    cog = r @ np.array([1.2, 0.1, 1.3]) + contacts.mean(axis=0)
    rz, t = rot3(0.0, 0.0, yaw), np.array([tx, ty, 0.0])
    a = assess(support_polygon(contacts, pivot, stop), cog)
    b = assess(support_polygon(contacts @ rz.T + t, rz @ pivot + t, stop), rz @ cog + t)
    np.testing.assert_allclose(b.margins, a.margins, rtol=0, atol=ATOL)


@SETTINGS
@given(st.floats(-0.7, 0.7), st.floats(0.0, 3.0), st.floats(1.0, 2.5), st.floats(0.5, 3.0))
def test_roll_shift_is_h_tan_roll(roll: float, h: float, track: float, x: float) -> None:
    """Exact: lateral margins measured along the tilted ground are t/2 ∓ h·tan(roll)."""
    chassis = np.array(
        [[3.0, track / 2, 0.0], [3.0, -track / 2, 0.0], [0, track / 2, 0.0], [0, -track / 2, 0]]
    )
    r = rot3(roll, 0.0, 0.0)
    poly = support_polygon(chassis @ r.T, r @ np.array([3.0, 0.0, 0.5]), "right")
    m = assess(poly, r @ np.array([x, 0.0, h])).margins / math.cos(roll)
    assert abs(m[3] - (track / 2 - h * math.tan(roll))) <= ATOL  # right
    assert abs(m[1] - (track / 2 + h * math.tan(roll))) <= ATOL  # left


# ---------------------------------------------------------------------------- force angle


@SETTINGS
@given(
    machines(),
    st.tuples(st.floats(-1.0, 4.0), st.floats(-1.5, 1.5), st.floats(0.0, 3.0)),
    st.floats(100.0, 2e4),
)
def test_force_angle_sign_is_the_static_margin_sign_under_gravity(
    machine: Machine,
    local: tuple[float, float, float],
    mass: float,
) -> None:
    contacts, pivot, r, stop = machine
    poly = support_polygon(contacts, pivot, stop)
    cog = r @ np.array(local) + contacts[2]
    res = assess(poly, cog, force=[0.0, 0.0, -mass * 9.81])
    assert res.force_angle is not None
    m, theta, beta = res.margins, res.force_angle.theta, res.force_angle.beta
    clear = np.abs(m) > ATOL  # away from the boundary the signs must agree
    np.testing.assert_array_equal(np.sign(theta[clear]), np.sign(m[clear]))
    np.testing.assert_array_equal(np.sign(beta[clear]), np.sign(m[clear]))
    if bool(np.all(clear)):
        assert (res.force_angle.min_theta > 0) == res.inside


@SETTINGS
@given(machines(), st.floats(0.5, 3.0), st.floats(0.1, 10.0))
def test_force_angle_scales_with_force(machine: Machine, h: float, k: float) -> None:
    """θ is invariant and β linear under scaling the force (and moment) by k > 0."""
    contacts, pivot, r, stop = machine
    poly = support_polygon(contacts, pivot, stop)
    cog = r @ np.array([1.0, 0.0, h]) + contacts[2]
    f, n = np.array([3e3, -2e3, -5e4]), np.array([1e3, 2e3, -5e2])
    a, b = force_angle(poly, cog, f, n), force_angle(poly, cog, k * f, k * n)
    np.testing.assert_allclose(b.theta, a.theta, rtol=0, atol=1e-12)  # [rad]
    np.testing.assert_allclose(b.beta, k * a.beta, rtol=1e-9, atol=1e-6)


# ------------------------------------------------------------------------------ allowable


@SETTINGS
@given(
    machines(),
    st.tuples(st.floats(0.8, 1.6), st.floats(-0.2, 0.2), st.floats(0.8, 1.3)),
    st.tuples(st.floats(-3.0, 7.0), st.floats(-4.0, 4.0), st.floats(0.2, 4.0)),
    st.floats(2000.0, 12000.0),
)
def test_tipping_mass_puts_combined_cog_on_the_boundary(
    machine: Machine,
    c_local: tuple[float, float, float],
    p_local: tuple[float, float, float],
    m0: float,
) -> None:
    contacts, pivot, r, stop = machine
    poly = support_polygon(contacts, pivot, stop)
    origin = 0.5 * (contacts[2] + contacts[3])  # rear-axle midpoint on the ground
    c0 = r @ np.array(c_local) + origin
    pp = r @ np.array(p_local) + origin
    assume(float(assess(poly, c0).min_margin) > 1e-3)  # the unloaded machine stands
    res = allowable_weight(poly, c0, m0, pp, 0.0)
    if float(assess(poly, pp).min_margin) >= 0.0:
        event("payload point inside")
        assert res.tipping_mass == math.inf  # payload point inside: nothing can tip it
        return
    m_tip = float(res.tipping_mass)
    event(f"tips over {res.tipping_edge}")
    assume(m_tip < 1e9)  # a payload point a hair outside needs astronomic masses
    combined = (m0 * c0 + m_tip * pp) / (m0 + m_tip)
    margins = assess(poly, combined).margins
    assert abs(margins[int(res.tipping_index)]) <= 1e-9  # the brief's tolerance [m]
    assert float(np.min(margins)) >= -1e-9  # and no other edge was crossed before
    # conservative payload: allowable = M_tip − (m + k·σ)
    res2 = allowable_weight(poly, c0, m0, pp, 100.0, 10.0, k_sigma=2.0)
    assert math.isclose(float(res2.allowable), m_tip - 120.0, rel_tol=1e-12, abs_tol=1e-9)


# --------------------------------------------------------------------------------- status


def level_changes(statuses: list[Status]) -> int:
    return sum(a is not b for a, b in itertools.pairwise(statuses))


@SETTINGS
@given(
    st.sampled_from(["warning", "danger"]),
    st.lists(st.floats(-1.0, 1.0), min_size=50, max_size=400),
    st.floats(0.0, 0.99),
)
def test_status_never_flickers_on_noise_at_a_threshold(
    which: str, noise: list[float], amp_frac: float
) -> None:
    """Noise below half the band around a threshold, sampled at 1 kHz: at most one change."""
    th = StatusThresholds(ratio_warning=None, ratio_danger=None)
    assert th.margin_warning is not None and th.margin_danger is not None
    if which == "warning":  # start well clear (ok), then hover at the warning threshold
        threshold, start, first = th.margin_warning, 1.0, Status.OK
    else:  # start between the thresholds (warning), then hover at the danger threshold
        threshold, start, first = (
            th.margin_danger,
            (th.margin_warning + th.margin_danger) / 2,
            Status.WARNING,
        )
    amp = amp_frac * th.margin_band / 2.0
    margins = [start] * 5 + [threshold + amp * x for x in noise]
    out = status_sequence(np.arange(len(margins)) * 1e-3, margins, None, thresholds=th)
    assert out[0] is first
    assert level_changes(out) <= 1


@SETTINGS
@given(
    st.lists(
        st.tuples(
            st.floats(0.0, 0.05),  # dt [s]
            st.one_of(st.floats(-0.5, 1.0), st.just(math.nan)),  # margin [m]
            st.one_of(st.floats(0.0, 1.2), st.just(math.nan), st.just(math.inf)),  # ratio
            st.booleans(),  # valid
        ),
        min_size=1,
        max_size=200,
    ),
    st.floats(0.0, 0.3),
)
def test_status_batch_equals_streaming_and_is_never_ok_on_bad_data(
    samples: list[tuple[float, float, float, bool]], hold: float
) -> None:
    th = StatusThresholds(hold_time=hold)
    t = np.cumsum([s[0] for s in samples])
    m = np.array([s[1] for s in samples])
    r = np.array([s[2] for s in samples])
    v = np.array([s[3] for s in samples])
    batch = status_sequence(t, m, r, v, thresholds=th)
    mon = StatusMonitor(th)
    stream = [mon.update(m[i], r[i], bool(v[i]), t=t[i]) for i in range(len(t))]
    assert batch == stream
    for i, s in enumerate(stream):
        if not v[i] or math.isnan(m[i]) or math.isnan(r[i]):
            assert s is Status.UNKNOWN
        if s is Status.OK:  # ok only when clear of the warning thresholds
            assert th.margin_warning is not None and th.ratio_warning is not None
            assert m[i] >= th.margin_warning and r[i] <= th.ratio_warning


@SETTINGS
@given(st.lists(st.floats(0.0, 0.6), min_size=2, max_size=300), st.floats(0.0, 0.2))
def test_status_improves_only_after_a_clear_hold(margins: list[float], hold: float) -> None:
    """Every change to a better level follows >= hold_time of samples clear by the band."""
    th = StatusThresholds(ratio_warning=None, ratio_danger=None, hold_time=hold)
    dt = 0.01
    out = status_sequence(np.arange(len(margins)) * dt, margins, None, thresholds=th)
    rank = {Status.OK: 0, Status.WARNING: 1, Status.DANGER: 2}
    assert th.margin_warning is not None and th.margin_danger is not None
    for i in range(1, len(out)):
        if rank[out[i]] < rank[out[i - 1]]:
            limit = (
                th.margin_warning if out[i] is Status.OK else th.margin_danger
            ) + th.margin_band
            need = math.ceil(hold / dt - 1e-9)  # samples after the first clear one
            window = margins[max(0, i - need) : i + 1]
            assert len(window) == need + 1
            assert all(x >= limit for x in window)
