"""The driving twin (``loadtwin.twin.drive``), the dynamic load ratio and the driving study.

The generated tables of ``docs/driving.md`` come from ``python -m loadtwin.studies.driving``;
the quick variant here runs one build of the turn with two runs.
"""

from __future__ import annotations

import math
import re
from pathlib import Path

import mujoco
import numpy as np
import pytest

from loadtwin.errors import ScenarioFileError
from loadtwin.machine import load_machine
from loadtwin.realtime.pipeline import DYNAMIC_SMOOTH_S, AssessmentPipeline
from loadtwin.stability import VehicleStability
from loadtwin.stability.dynamic import (
    ACC_CUTOFF_HZ,
    DynamicStability,
    tipping_axes,
    tipping_payload,
)
from loadtwin.twin.drive import Driver, ackermann
from loadtwin.twin.scenario import builtin_text, load_scenario, parse_scenario, parse_scenario_dict
from loadtwin.twin.simulate import Twin

ROOT = Path(__file__).resolve().parents[1]
MACHINE = load_machine()


def test_a_driving_scenario_names_a_bad_field_and_its_line() -> None:
    text = builtin_text("brake-downhill").replace("speed = 0.0\n", "speed = 40.0\n")
    with pytest.raises(ScenarioFileError) as e:
        parse_scenario(text, source="brake.toml")
    line = next(i for i, t in enumerate(text.splitlines(), 1) if t == "speed = 40.0")
    assert str(e.value).startswith(f"brake.toml:{line}: field 'phases[2].speed'")
    sc = load_scenario("turn-side-slope")
    assert sc.drives and not load_scenario("hold").drives
    d = sc.to_dict()
    d["front_wheels"] = "free"
    with pytest.raises(ScenarioFileError, match="front_wheels"):
        parse_scenario_dict(d)


def test_an_override_reaches_a_table_field_and_names_itself() -> None:
    """``--set rut.depth=0.3`` (``with_overrides``) changes the field of the scenario's table;
    a key that is not one names itself and says what an override reaches."""
    sc = load_scenario("rut-side-slope")
    assert sc.with_overrides(**{"rut.depth": 0.3}).rut.depth == 0.3
    assert sc.rut is not None and sc.rut.depth != 0.3  # the original unchanged
    with pytest.raises(ScenarioFileError, match=r"overrides rut\.nope: field 'rut\.nope'"):
        sc.with_overrides(**{"rut.nope": 1.0})
    with pytest.raises(ScenarioFileError, match="'phases' is not a table"):
        sc.with_overrides(**{"phases.speed": 1.0})
    with pytest.raises(ScenarioFileError, match="overrides payload: field 'payload'"):
        sc.with_overrides(payload=-100.0)


def test_only_a_driving_scenario_builds_the_driving_joints() -> None:
    stand = Twin("reference", "hold")
    drive = Twin("reference", "drive-flat")
    joints = lambda m: {  # noqa: E731
        mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_JOINT, j) for j in range(m.njnt)
    }
    assert stand.model.nu == 0 and not {j for j in joints(stand.model) if "spin" in j}
    assert drive.model.nu == 6
    assert {"steer_fl", "steer_fr", "spin_fl", "spin_fr", "spin_rl", "spin_rr"} <= joints(
        drive.model
    )


def test_ackermann_wheel_axes_meet_on_the_rear_axle_line() -> None:
    """Each front wheel's axis (perpendicular to its heading) crosses the rear axle's line
    (x = 0) at the same point: the turn's centre, at ``L / tan δ`` from the middle."""
    L, y = 2.73, 0.95
    for delta in (0.3, -0.2, 0.05):
        centre = L / math.tan(delta)
        for yw in (y, -y):
            dw = ackermann(delta, L, yw)
            # the axis through (L, yw) perpendicular to the heading dw meets x = 0 at
            assert yw + L / math.tan(dw) == pytest.approx(centre, rel=1e-12)


def test_the_speed_reference_is_jerk_limited_and_stops_at_its_target() -> None:
    drv = Driver.__new__(Driver)
    drv.v_ref, drv._a_ref = 10.0, 0.0
    dt, jerk, accel = 0.01, 1.5, 3.5
    acc = []
    for _ in range(900):
        drv._speed_ref(0.0, accel, jerk, dt)
        acc.append(drv._a_ref)
    a = np.array(acc)
    assert drv.v_ref == 0.0 and a[-1] == 0.0
    assert np.max(np.abs(np.diff(a))) <= jerk * dt + 1e-12
    assert a.min() >= -accel - 1e-12 and a.min() < -0.9 * accel  # it reaches the deceleration


def test_the_twin_drives_at_its_target_speed() -> None:
    """``drive-flat``: after its start the machine cruises at 10 km/h within 1 %, straight."""
    tw = Twin("reference", "drive-flat", payload=400.0)
    df = tw.run(duration=12.0).df
    t = df["t"].to_numpy()
    x, y = df["true_chassis_x"].to_numpy(), df["true_chassis_y"].to_numpy()
    sel = (t > 10.0) & (t < 12.0)
    v = np.hypot(np.diff(x[sel]), np.diff(y[sel])) / np.diff(t[sel])
    assert np.mean(v) == pytest.approx(2.78, rel=0.01)
    assert abs(y[-1]) < 0.05  # no steer: it keeps its heading


def test_the_braked_machine_stands_on_the_slope() -> None:
    """``brake-downhill`` with a payload that does not tip: facing down the 10° slope it stands
    while it raises the load, and after braking to a stop it stands again, on the parking brake
    (``PARK_SOLREF``, ``PARK_SOLIMP``; the parking brake taking over from the service brake
    once every wheel spins below ``BRAKE_SLIP``). Before, it rolled down at 0.11–0.13 m/s in both
    (MuJoCo's default soft friction loss, and a service brake that, as a damper below
    ``BRAKE_SLIP``, held the machine at a crawl). 20 mm/s: about twice the 9 mm/s measured
    once (MuJoCo's soft friction)."""
    tw = Twin("reference", "brake-downhill", seed=1, payload=500.0)
    df = tw.run().df
    assert tw.liftoff_time is None
    t = df["t"].to_numpy()
    p = df[["true_chassis_x", "true_chassis_y", "true_chassis_z"]].to_numpy()

    def speed(a: float, b: float) -> float:
        i, j = np.searchsorted(t, [a, b])
        return float(np.linalg.norm(p[j] - p[i]) / (t[j] - t[i]))

    assert speed(1.5, 4.9) < 0.02  # the raise, parked
    assert speed(14.0, 15.9) < 0.02  # after the stop
    assert speed(9.0, 10.0) == pytest.approx(2.8, rel=0.01)  # it did drive in between


def test_a_rut_lane_carries_its_wheel_like_the_ground_then_drops_it() -> None:
    """Before the rut, the front-right tyre on its lane (a height field) carries what it
    carries on the ground plane (within 2 %); past the rut's start the wheel drops by about
    the rut's depth."""
    rut = Twin("reference", "rut-side-slope", payload=300.0)
    plain = Twin("reference", "rut-side-slope", payload=300.0, overrides={"rut": None})
    a = rut.run(duration=9.0).df
    b = plain.run(duration=9.0).df
    t = a["t"].to_numpy()
    before = (t > 6.0) & (t < 7.0)
    fa, fb = a["true_fz_fr"].to_numpy()[before], b["true_fz_fr"].to_numpy()[before]
    assert np.mean(fa) > 10e3
    assert np.mean(fa) == pytest.approx(np.mean(fb), rel=0.02)
    c = Twin("reference", "rut-side-slope", payload=300.0)
    c.stepper.watched = []  # no stop at a lift-off
    d = c.run(duration=14.0).df
    # the front axle rolls right side down (ISO: positive) by about the drop over the track
    axle = d["axle_roll"].to_numpy() - d["roll"].to_numpy()
    w = c.machine.spec.wheels
    track = w.fl.center[1] - w.fr.center[1]
    drop = np.mean(axle[13_000:14_000]) - np.mean(axle[6_000:7_000])
    assert drop == pytest.approx(math.atan(0.15 / track), rel=0.2)


def test_a_wheel_has_lifted_when_its_mean_load_is_gone() -> None:
    """``until = "wheel_liftoff"``: the lift-off instant starts the first 0.1 s window whose
    mean load is below 200 N; the window before it still carried more."""
    tw = Twin("reference", "turn-side-slope", payload=900.0)
    df = tw.run().df
    assert tw.liftoff_time is not None and tw.stepper.liftoff_wheel
    t = df["t"].to_numpy()
    f = df[f"true_fz_{tw.stepper.liftoff_wheel}"].to_numpy()
    i = int(np.searchsorted(t, tw.liftoff_time - 1e-9))
    assert np.mean(f[i : i + 100]) < 200.0
    assert np.mean(f[i - 1 : i + 99]) >= 200.0 or np.mean(f[i - 100 : i]) > 200.0


def _steady(acc_x: float, n: int = 400) -> list[dict[str, float]]:
    from loadtwin.io.schema import SENSOR_NAMES

    rows = []
    for i in range(n):
        s = dict.fromkeys(SENSOR_NAMES, 0.0)
        s.update(
            t=1e-3 * i, acc_x=acc_x, acc_z=9.81, arm_angle=0.3, implement_angle=-0.2, pitch=0.1
        )
        rows.append(s)
    return rows


def test_the_dynamic_tipping_payload_zeroes_the_restoring_moment() -> None:
    """Under a braking specific force, the Force-Angle evaluated with the payload
    ``fa_tipping_mass`` is on the point of tipping (its smallest angle 0), lighter is stable
    and heavier tips: the payload is exact, not a linearization."""
    ds = DynamicStability(VehicleStability(MACHINE, compliance=False))
    rows = _steady(-3.0)

    def last(payload: float) -> dict[str, float]:
        st = ds.stream(1e-3)
        for s in rows:
            out = st.step(s, payload)
        return out

    m_tip = last(500.0)["fa_tipping_mass"]
    assert 100.0 < m_tip < 5000.0
    assert abs(last(m_tip)["fa_min_theta"]) < 1e-9
    assert last(0.95 * m_tip)["fa_min_theta"] > 0.0 > last(1.05 * m_tip)["fa_min_theta"]
    # the same from another reference payload: the moments are linear in it
    assert last(2000.0)["fa_tipping_mass"] == pytest.approx(m_tip, rel=1e-9)
    assert last(0.0)["fa_tipping_mass"] == pytest.approx(m_tip, rel=1e-9)  # a reference payload
    assert tipping_payload(np.array([-1.0, 2.0]), np.array([0.0, 1.0]), 1.0) == 0.0
    assert tipping_payload(np.array([1.0]), np.array([2.0]), 1.0) == math.inf


def test_the_specific_force_reaches_the_measure_sooner_than_the_loader_angles() -> None:
    """The specific force is not differentiated, so it goes through the state filter's
    second-order section alone (``acc_order = 2``) at its own cut-off (``ACC_CUTOFF_HZ``). A
    braking step (specific force −3 m/s² from rest) moves the dynamic tipping payload half-way
    to its new value within that filter's delay, sooner than with the angles' filter (fourth
    order at their cut-off)."""
    vs = VehicleStability(MACHINE, compliance=False)
    fast = DynamicStability(vs)
    slow = DynamicStability(vs, acc_order=4, acc_cutoff_hz=None)  # the angles' filter
    assert fast.acc_cutoff_hz == ACC_CUTOFF_HZ and slow.acc_cutoff_hz == slow.cutoff_hz
    assert fast.acc_delay == pytest.approx(2.0 * fast.zeta / (2.0 * math.pi * ACC_CUTOFF_HZ))
    assert slow.acc_delay == pytest.approx(4.0 * slow.zeta / (2.0 * math.pi * slow.cutoff_hz))
    rows = _steady(0.0, 500) + [dict(r, t=r["t"] + 0.5) for r in _steady(-3.0, 1500)]

    def half_time(ds: DynamicStability) -> float:
        st = ds.stream(1e-3)
        tm = np.array([st.step(r, 800.0)["fa_tipping_mass"] for r in rows])
        half = 0.5 * (tm[499] + tm[-1])
        return float(rows[int(np.flatnonzero(tm < half)[0])]["t"]) - 0.5

    t_fast, t_slow = half_time(fast), half_time(slow)
    # a critically damped cascade's own 50 % point is 0.84·n·ζ/ω (n = 2) and 0.92·n·ζ/ω
    # (n = 4); the tipping payload, hyperbolic in the specific force, passes half-way about
    # there (measured 0.83 and 0.91 of the delays): the default about a seventh as late
    assert 0.78 * fast.acc_delay < t_fast < 0.88 * fast.acc_delay
    assert 0.86 * slow.acc_delay < t_slow < 0.96 * slow.acc_delay
    assert t_fast < 0.2 * t_slow
    with pytest.raises(ValueError, match="order"):
        DynamicStability(vs, acc_order=3)
    with pytest.raises(ValueError, match="acc_cutoff_hz"):
        DynamicStability(vs, acc_cutoff_hz=0.0)
    # a 20 Hz log: the cut-off is taken as a fifth of the sample rate (4 Hz), not refused
    assert fast.acc_filter(0.05).cutoff_hz == pytest.approx(4.0)
    assert fast.acc_filter(1e-3).cutoff_hz == ACC_CUTOFF_HZ
    slow_rows = [dict(r, t=0.05 * i) for i, r in enumerate(rows[::50])]
    st = fast.stream(0.05)
    assert math.isfinite(st.step(slow_rows[-1], 800.0)["fa_tipping_mass"])


def test_the_roll_over_axes_run_through_the_pin_and_the_front_wheels_roll() -> None:
    """While the front axle floats, the Force-Angle's roll-over axes run from a rear contact
    to the point above the apex at the pin's height, and the front contact line is a fourth
    axis. The chassis can turn about such an axis with both front wheels rolling: the axle
    follows the chassis's rotation but for the hinge's own (about the pin's axis), and that
    moves each front contact only along the wheel (chassis x) — the claim the axes rest on.
    Exact with the chassis unpitched; pitched, the axes' front point stays straight above the
    apex (the static polygon's tipping condition at rest), ``h·sin(pitch)`` off the pin's
    axis, so the claim holds only to that."""
    vs = VehicleStability(MACHINE, compliance=False)
    for roll, pitch in [(0.0, 0.0), (0.17, 0.0), (0.1, -0.15)]:
        poly = vs.polygon(roll, pitch, roll)
        ax = tipping_axes(vs, roll, pitch, roll)
        assert poly.mode == "floating" and ax.edge_names == (*poly.edge_names, "front")
        contacts, pivot = vs.contacts_world(roll, pitch, roll)
        R = _attitude(roll, pitch)
        pin = ax.vertices_3d[0]
        # straight above the apex along gravity, on the pin's axis to the height
        np.testing.assert_allclose(np.cross(pin - poly.vertices_3d[0], poly.gravity), 0, atol=1e-12)
        up = -poly.gravity
        assert (pin - poly.vertices_3d[0]) @ up > 0.3  # the pin is well above the ground
        if pitch != 0.0:
            continue
        np.testing.assert_allclose(np.cross(pin - pivot, R[:, 0]), 0.0, atol=1e-12)  # on the pin
        for k in (0, 2):  # front-left (pin → rl) and front-right (rr → pin)
            u = ax.axes_3d[k]
            w = R.T @ u  # the chassis's rotation per unit rate, chassis frame
            w_axle = np.array([0.0, w[1], w[2]])  # the hinge takes the x part
            for c in contacts[:2]:
                v = np.cross(w_axle, R.T @ (c - pin))  # the contact's velocity, chassis frame
                assert float(np.hypot(v[1], v[2])) < 1e-12
        front = ax.axes_3d[3]
        np.testing.assert_allclose(
            front, (contacts[0] - contacts[1]) / np.linalg.norm(contacts[0] - contacts[1])
        )


def _attitude(roll: float, pitch: float) -> np.ndarray:
    from loadtwin.dynamics import attitude_matrix

    return np.asarray(attitude_matrix(roll, pitch), float)


class _Fixed:
    def __init__(self, mass: float) -> None:
        self.mass = mass

    def update(self, sample: dict[str, float]) -> dict[str, float]:
        m = self.mass
        return {"payload_mass": m, "payload_mass_mvrms": m, "payload_sigma": 10.0, "valid": True}


def test_braking_raises_the_status_the_static_assessment_does_not() -> None:
    """The same attitude and payload: standing, the status is not danger and the dynamic
    ratio is the static one; braking hard it is danger (the dynamic ratio); with
    ``dynamic=False`` braking changes nothing."""

    def run(acc_x: float, **kw: bool) -> list:  # type: ignore[type-arg]
        pipe = AssessmentPipeline(MACHINE, _Fixed(1000.0), **kw)
        return [pipe.process(s) for s in _steady(acc_x)]

    static, braking, off = run(0.0), run(-4.0), run(-4.0, dynamic=False)
    assert static[-1].status != "danger" and off[-1].status == static[-1].status
    assert braking[-1].extra["fa_load_ratio"] > 0.9 and braking[-1].status == "danger"
    # at rest (the specific force gravity's at the pitch) the dynamic ratio, with the
    # compliance factor, is the static one
    g, pitch = 9.81, 0.1
    rest = [dict(r, acc_x=-g * math.sin(pitch), acc_z=g * math.cos(pitch)) for r in _steady(0.0)]
    pipe = AssessmentPipeline(MACHINE, _Fixed(1000.0))
    still = [pipe.process(r) for r in rest][-1].extra
    assert still["fa_load_ratio"] == pytest.approx(still["load_ratio"], rel=1e-6)
    # the allowable weight follows: braking, the dynamic measure's (f·M_d − m_cons, M_d the
    # tipping payload its prediction implies), far below the standing machine's; at rest the
    # static one
    b = braking[-1]
    m_cons = b.extra["payload_used"] + 2.0 * 10.0  # m̂ + k·σ, both measures' (a fixed m̂)
    m_d = min(b.extra["fa_tipping_mass"], m_cons / b.extra["fa_load_ratio_predicted"])
    assert b.allowable_kg == pytest.approx(m_d - m_cons, rel=1e-9)
    assert b.allowable_kg < 0.2 * b.extra["allowable_static_kg"]
    assert b.extra["allowable_static_kg"] == pytest.approx(static[-1].allowable_kg, rel=1e-9)
    assert off[-1].allowable_kg == off[-1].extra["allowable_static_kg"]


class _Series:
    """A stand-in estimator giving a payload series [kg] sample by sample, exact and at once
    (σ 0, no lag)."""

    estimate_lag = 0.0
    dt_ = 1e-3

    def __init__(self, mass: np.ndarray) -> None:
        self.mass = mass.tolist()
        self.i = 0

    def update(self, sample: dict[str, float]) -> dict[str, float]:
        m = self.mass[min(self.i, len(self.mass) - 1)]
        self.i += 1
        return {"payload_mass": m, "payload_mass_mvrms": m, "payload_sigma": 0.0, "valid": True}


def test_the_dynamic_ratio_takes_the_estimates_mean_with_the_lead_of_its_lag() -> None:
    """The dynamic ratio's payload is the per-sample estimate's moving mean plus the lead of
    the mean's lag (``dynamic_smooth_s``): an estimate that wanders ±40 kg at 2 Hz about a
    constant payload is predicted less than half as far above the steady payload's ratio as
    without the mean (the raw excursions' rise is extrapolated 0.5 s ahead); a payload that
    grows at 200 kg/s is not read low (the mean lags it by 75 kg, the lead puts it back: a
    ramp is exact once both windows are full)."""
    n = 2200
    t = 1e-3 * np.arange(n)
    rows = _steady(0.0, n)

    def extra(mass: np.ndarray, **kw: float) -> list[dict[str, float]]:
        pipe = AssessmentPipeline(MACHINE, _Series(mass), payload="instant", dynamic_every=1, **kw)
        return [pipe.process(s).extra for s in rows]

    late = t >= 1.5  # both windows full and the trend's too
    const = extra(np.full(n, 1000.0))[-1]["fa_load_ratio_predicted"]
    wander = 1000.0 + 40.0 * np.sin(2.0 * np.pi * 2.0 * t)
    over = {}
    for w in (0.0, DYNAMIC_SMOOTH_S):
        pred = np.array([e["fa_load_ratio_predicted"] for e in extra(wander, dynamic_smooth_s=w)])
        over[w] = float(np.max(pred[late])) - const
    assert over[0.0] > 0.0 and over[DYNAMIC_SMOOTH_S] < 0.5 * over[0.0], over
    ramp = 500.0 + 200.0 * t
    for w in (0.0, DYNAMIC_SMOOTH_S):
        used = np.array([e["payload_dynamic"] for e in extra(ramp, dynamic_smooth_s=w)])
        np.testing.assert_allclose(used[late], ramp[late], atol=0.5)
    with pytest.raises(ValueError, match="dynamic_smooth_s"):
        AssessmentPipeline(MACHINE, _Series(ramp), dynamic_smooth_s=-1.0)


def test_quick_driving_study_warns_before_the_lift_off_and_not_far_from_it(
    capsys: pytest.CaptureFixture[str],
) -> None:
    """``python -m loadtwin.studies.driving --quick``: the turn on the side slope for one
    machine as built, at 110 % and 50 % of its tipping load: the first tips, with danger at
    least 0.5 s before; the second neither tips nor shows danger."""
    from loadtwin.studies.driving import main

    assert main(["--quick"]) == 0
    out = capsys.readouterr().out
    rows = [r for r in out.splitlines() if r.startswith("| turn-side-slope |")]
    assert len(rows) == 2
    cells = [[c.strip() for c in r.strip("|").split("|")] for r in rows]
    tip, far = cells
    assert tip[3] == "110" and tip[5] != "—" and float(tip[7]) >= 0.5
    assert far[3] == "50" and far[5] == "—" and far[6] == "—"
    assert re.search(r"1 of 1 tipping runs showed danger", out)


def _block(name: str) -> str:
    text = (ROOT / "docs" / "driving.md").read_text("utf-8")
    return text.split(f"<!-- {name} -->")[1].split(f"<!-- /{name} -->")[0]


def _rows(name: str) -> list[list[str]]:
    lines = [ln for ln in _block(name).splitlines() if ln.startswith("|")][2:]
    return [[c.strip() for c in ln.strip("|").split("|")] for ln in lines]


def test_generated_driving_table_is_complete_and_its_summary_counts_it() -> None:
    """docs/driving.md (``python -m loadtwin.studies.driving --write``): both scenarios × 3
    builds × 7 runs, and the summary's counts are the table's.

    Both scenarios: every tipping run warned at least 0.5 s ahead (the lead from the onset of
    the danger at the lift-off; the braking's since the specific force's own cut-off,
    ``ACC_CUTOFF_HZ``). The turn: no run below 80 % showed danger (its 75 % runs did while
    the dynamic ratio took the per-sample estimate, before ``DYNAMIC_SMOOTH_S``). The
    braking: no 50 % run showed danger; the 75 % runs that did are those the continued
    braking (the reach table) lifts a tyre of within 0.5 s more braking, which a warning
    0.5 s ahead on the trend must cover; a 60 % run may (the dynamic payload's lead, the
    page's window sweep).

    With the twin's true payload (the last column, no estimate): the turn's runs below 80 %
    peak below every tipping run 0.5 s before its lift-off, the braking's do not, so that no
    threshold on the prediction meets the braking's goal whatever the estimate; the summary
    says which.

    The measure alone (the dynamic ratio with the twin's true payload, "the same, true
    payload"): in every run that did not tip it peaks from 0.05 below to 0.07 above the
    run's fraction of the tipping load, the payload over the tipping load's bracket (above it
    by up to 0.06 in the braking, measured: the safe side), and in the tipping runs it reached at least 0.9 by the lift-off (below 1:
    the filters' delay; the table gives each).

    The payload over the maneuvers: the IMU's roll and acceleration lower the median RMS
    error in both (the generated summary gives both figures)."""
    rows = _rows("driving-runs")
    assert len(rows) == 2 * 3 * 7
    summary = _block("driving-summary")
    reach = {(r[0], r[1]): r for r in _rows("driving-reach")}
    for sc in ("turn-side-slope", "brake-downhill"):
        mine = [r for r in rows if r[0] == sc]
        tipping = [r for r in mine if r[5] != "—"]
        assert tipping and all(float(r[3]) >= 100 for r in tipping)  # the bisection's bracket
        ok = [r for r in tipping if r[7] != "—" and float(r[7]) >= 0.5]
        below = [r for r in mine if r[5] == "—" and float(r[3]) < 80]
        false = [r for r in below if r[6] != "—"]
        assert f"**{sc}**: {len(ok)} of {len(tipping)} tipping runs" in summary
        assert f"{len(false)} of {len(below)} runs below 80 %" in summary
        for r in mine:
            if r[5] == "—":
                # the run's fraction of the tipping load, within the bisection's bracket
                lo, hi = (float(v) for v in r[2].split("–"))
                m = float(r[4])
                assert m / hi - 0.05 <= float(r[10]) <= m / lo + 0.07, r
            else:
                assert float(r[10]) >= 0.9, r
        assert len(ok) == len(tipping), (sc, tipping)
        if sc == "turn-side-slope":
            assert not false, false
        else:
            assert all(r[6] == "—" for r in mine if r[3] == "50")
            for r in false:  # 60 % (the dynamic payload's lead) or within the reach
                assert r[3] in ("60", "75"), r
                if r[3] == "75":
                    gap = reach[(r[1], r[3])][5]
                    assert gap != "—" and float(gap) < 0.5, r
        # with the true payload: the turn's runs are apart, the braking's overlap
        low_p = [float(r[11]) for r in below]
        tip_p = [float(r[11]) for r in tipping]
        m = re.search(
            rf"\*\*{sc}\*\*, with the twin's true payload .*? peaks at ([\d.]+) … ([\d.]+), "
            rf"that of the tipping runs .*? at ([\d.]+) … ([\d.]+): (.*)",
            summary,
        )
        assert m, sc
        got = [float(m.group(k)) for k in (1, 2, 3, 4)]
        assert got == [
            round(min(low_p), 2),
            round(max(low_p), 2),
            round(min(tip_p), 2),
            round(max(tip_p), 2),
        ], (sc, got)
        apart = max(low_p) < min(tip_p)
        assert apart == (sc == "turn-side-slope"), (sc, low_p, tip_p)
        assert m.group(5).startswith("a danger threshold" if apart else "no danger threshold")
    for sc in ("brake-downhill", "turn-side-slope"):
        m = re.search(rf"\*\*{sc}\*\*, the payload estimate .*?: (\d+) kg .*?, (\d+) kg", summary)
        assert m and int(m.group(1)) < int(m.group(2)), sc


def test_generated_braking_reach_table_is_complete_and_its_summary_counts_it() -> None:
    """docs/driving.md's continued braking: 3 builds × (102, 75, 60 %); the 102 % payload,
    which tips in the scenario itself, lifts a tyre within the scenario's braking (its gap
    below 0, up to the controller's lag behind the commanded deceleration: 0.1 s), the lighter
    ones only beyond it (a gap above 0); the summary counts the table."""
    rows = _rows("driving-reach")
    assert len(rows) == 9 and sorted({r[0] for r in rows}) == ["1", "2", "3"]
    assert sorted({r[1] for r in rows}) == ["102", "60", "75"]
    for r in rows:
        if r[1] == "102":
            assert r[5] != "—" and float(r[5]) < 0.1
        elif r[5] != "—":
            assert float(r[5]) > 0.0 and float(r[3]) > float(r[4])
    below = [r for r in rows if r[1] in ("75", "60")]
    close = [r for r in below if r[5] != "—" and float(r[5]) < 0.5]
    assert f"{len(close)} of {len(below)} payloads" in _block("driving-reach-summary")


def test_generated_rut_and_accuracy_tables_cover_every_build() -> None:
    rut = _rows("driving-rut")
    assert sorted({r[0] for r in rut}) == ["1", "2", "3"] and len(rut) == 9
    acc = _rows("driving-accuracy")
    assert len(acc) == 3 * 2 * 3
    assert {r[2] for r in acc} == {"accelerate", "cruise", "stop"}
    # the chassis acceleration from the IMU: a lower per-sample RMS error wherever the machine
    # accelerates or stops, the same (to the table's kilogram) while it cruises
    for r in acc:
        rms, alone = float(r[3].split("/")[1]), float(r[6])
        if r[2] == "cruise":
            assert abs(rms - alone) <= 1.0, r
        else:
            assert rms < alone, r
