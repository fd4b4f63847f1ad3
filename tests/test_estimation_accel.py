"""The chassis's translational acceleration and roll in the dynamic estimator (issue 20, item
3): the apparent gravity against MuJoCo's inverse dynamics of the loader on an accelerating
base and on a rolled one, exactly nothing where it is not used, the stream equal to the batch,
a log without the IMU's channels, and the σ of a pitched chassis."""

from __future__ import annotations

import math

import numpy as np
import pytest

from loader_helpers import loader_xml
from loadtwin.dynamics import LoaderParameters, physical_parameters
from loadtwin.errors import MissingChannelsWarning
from loadtwin.estimation import DynamicEstimator
from loadtwin.estimation.frontend import ACCEL_DEADBAND, apparent_gravity, roll_gravity
from loadtwin.estimation.model import VECTOR, Cyl, KernelParams, jacobian_cs, payload_kernel
from loadtwin.estimation.synthetic import synthetic_log
from loadtwin.kinematics import cylinder_geometry
from loadtwin.machine import load_machine

G = 9.81
N = 500

MJCF = """
<mujoco>
  <option gravity="0 0 -{g}"/>
  <compiler angle="radian"/>
  <worldbody>
    <body name="base">
      <joint name="bx" type="slide" axis="1 0 0"/>
      <joint name="bz" type="slide" axis="0 0 1"/>
      <inertial pos="0 0 0" mass="1e-9" diaginertia="1e-9 1e-9 1e-9"/>
      <body name="link2">
        <joint name="t2" type="hinge" axis="0 -1 0"/>
        <inertial pos="0 0 0" mass="1e-9" diaginertia="1e-9 1e-9 1e-9"/>
        <body name="arm" pos="{a2} 0 0">
          <joint name="t3" type="hinge" axis="0 -1 0"/>
          <inertial pos="{ax} 0 {az}" mass="{ma}" diaginertia="{ia} {ia} {ia}"/>
          <body name="imp" pos="{a3} 0 0">
            <joint name="t4" type="hinge" axis="0 -1 0"/>
            <inertial pos="{ix} 0 {iz}" mass="{mi}" diaginertia="{ii} {ii} {ii}"/>
            <body name="payload" pos="{px} 0 {pz}">
              <inertial pos="0 0 0" mass="{mp}" diaginertia="1e-9 1e-9 1e-9"/>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>
</mujoco>
"""


MP = 700.0  # [kg] the point payload of the MuJoCo tests


def _forces_and_params(machine, t3, t4, tau):
    """The cylinder rod forces that give the joint torques ``tau`` (τ3, τ4) and the kernel's
    parameters (the machine's, the payload at the payload point)."""
    p = LoaderParameters.from_machine(machine)
    px, pz = (float(v) for v in machine.spec.loader.implement.payload_point)
    arm = Cyl.of(cylinder_geometry(machine, "arm"))
    cyl_imp = Cyl.of(cylinder_geometry(machine, "implement"))
    J3 = jacobian_cs(VECTOR, arm, np.cos(t3), np.sin(t3))
    J4 = jacobian_cs(VECTOR, cyl_imp, np.cos(t4), np.sin(t4))
    P = KernelParams(tuple(physical_parameters(machine)), machine.a2, p.a3, G, px, pz, arm, cyl_imp)
    return tau[:, 0] / J3, tau[:, 1] / J4, P


def test_apparent_gravity_recovers_the_payload_on_an_accelerating_base_mujoco() -> None:
    """MuJoCo's mj_inverse of the loader (arm, implement, a point payload at the payload
    point) on a base that translates with an acceleration ``a`` while link 2 turns: the
    joint torques, turned into cylinder forces, give back the payload through eq. 13 to
    1e-6 when the model's gravity is the apparent one (:func:`apparent_gravity` of the
    specific force an IMU at the base would read, ISO pitch ``β − θ2``, no deadband); with
    the attitude's gravity alone the payload is off by percent (a braking of 2 m/s² is a
    fifth of g)."""
    mujoco = pytest.importorskip("mujoco")
    machine = load_machine("reference")
    model = mujoco.MjModel.from_xml_string(loader_xml(MJCF, machine, G, mp=MP))
    data = mujoco.MjData(model)
    rng = np.random.default_rng(20261218)
    beta = machine.beta
    pitch = rng.uniform(-0.3, 0.3, N)
    t2 = beta - pitch
    t3 = rng.uniform(-1.2, -0.2, N)
    t4 = rng.uniform(-0.6, 0.8, N)
    w = rng.normal(0.0, 0.3, (N, 3))
    e = rng.normal(0.0, 1.0, (N, 3))
    acc = rng.normal(0.0, 2.0, (N, 2))  # base (x, z) [m/s²]
    tau = np.empty((N, 2))
    for i in range(N):
        data.qpos[:] = (0.0, 0.0, t2[i], t3[i], t4[i])
        data.qvel[:] = (0.0, 0.0, *w[i])
        data.qacc[:] = (*acc[i], *e[i])
        mujoco.mj_inverse(model, data)
        tau[i] = data.qfrc_inverse[3:5]  # (τ3, τ4)
    fa, fi, P = _forces_and_params(machine, t3, t4, tau)
    # the specific force at the base in the chassis frame (x forward, z up; pitch nose-down +)
    c, s = np.cos(pitch), np.sin(pitch)
    fx = acc[:, 0] * c - (acc[:, 1] + G) * s
    fz = acc[:, 0] * s + (acc[:, 1] + G) * c
    shift, scale, used = apparent_gravity(fx, fz, 0.0, pitch, G, 0.0)
    np.testing.assert_allclose(used, np.hypot(acc[:, 0], acc[:, 1]), rtol=1e-12)

    def payload(t2m: np.ndarray, gs: np.ndarray | float) -> tuple[np.ndarray, np.ndarray]:
        m, den, *_ = payload_kernel(
            VECTOR, P, t2m, t3, t4, w[:, 0], w[:, 1], w[:, 2], e[:, 0], e[:, 1], e[:, 2], fa, fi,
            0.0, 0.0, gs,
        )  # fmt: skip
        return m, den

    m, den = payload(t2 - shift, scale)
    ok = np.abs(den) > 1.0
    assert ok.mean() > 0.9
    np.testing.assert_allclose(m[ok], MP, rtol=1e-6)
    m0, _ = payload(t2, 1.0)
    assert np.median(np.abs(m0[ok] / MP - 1.0)) > 0.02


MJCF_ROLLED = """
<mujoco>
  <option gravity="0 0 -{g}"/>
  <compiler angle="radian"/>
  <worldbody>
    <body name="chassis">
      <joint name="pitch" type="hinge" axis="0 1 0"/>
      <joint name="roll" type="hinge" axis="1 0 0"/>
      <inertial pos="0 0 0" mass="1e-9" diaginertia="1e-9 1e-9 1e-9"/>
      <body name="link2" euler="0 {mbeta} 0">
        <inertial pos="0 0 0" mass="1e-9" diaginertia="1e-9 1e-9 1e-9"/>
        <body name="arm" pos="{a2} 0 0">
          <joint name="t3" type="hinge" axis="0 -1 0"/>
          <inertial pos="{ax} 0 {az}" mass="{ma}" diaginertia="{ia} {ia} {ia}"/>
          <body name="imp" pos="{a3} 0 0">
            <joint name="t4" type="hinge" axis="0 -1 0"/>
            <inertial pos="{ix} 0 {iz}" mass="{mi}" diaginertia="{ii} {ii} {ii}"/>
            <body name="payload" pos="{px} 0 {pz}">
              <inertial pos="0 0 0" mass="{mp}" diaginertia="1e-9 1e-9 1e-9"/>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>
</mujoco>
"""


def test_the_roll_recovers_the_payload_on_a_side_slope_mujoco() -> None:
    """MuJoCo's mj_inverse of the loader on a chassis pitched then rolled (ISO 8855 order:
    the chassis is ``R_y(pitch)·R_x(roll)``), standing, the arm and the implement moving: eq.
    13 gives back the payload to 1e-6 with the plane's share of gravity
    (:func:`roll_gravity`, what :func:`apparent_gravity` returns for the specific force such
    a chassis's IMU reads at rest), and is off by percent with the whole ``g`` in the plane
    (the roll ignored: a 15° side slope leaves 96.6 % of it)."""
    mujoco = pytest.importorskip("mujoco")
    machine = load_machine("reference")
    model = mujoco.MjModel.from_xml_string(
        loader_xml(MJCF_ROLLED, machine, G, mp=MP, mbeta=-machine.beta)
    )
    data = mujoco.MjData(model)
    rng = np.random.default_rng(20261218)
    pitch = rng.uniform(-0.3, 0.3, N)
    roll = rng.uniform(-0.26, 0.26, N)
    t2 = machine.beta - pitch
    t3 = rng.uniform(-1.2, -0.2, N)
    t4 = rng.uniform(-0.6, 0.8, N)
    w = rng.normal(0.0, 0.3, (N, 2))
    e = rng.normal(0.0, 1.0, (N, 2))
    tau = np.empty((N, 2))
    for i in range(N):
        data.qpos[:] = (pitch[i], roll[i], t3[i], t4[i])
        data.qvel[:] = (0.0, 0.0, *w[i])
        data.qacc[:] = (0.0, 0.0, *e[i])
        mujoco.mj_inverse(model, data)
        tau[i] = data.qfrc_inverse[2:4]  # (τ3, τ4)
        # the chassis's z axis in the world: the IMU's specific force at rest is g along it
        R = data.xmat[model.body("chassis").id].reshape(3, 3)
        np.testing.assert_allclose(
            G * R[2, [0, 2]], (-G * np.sin(pitch[i]), G * np.cos(pitch[i]) * np.cos(roll[i])),
            atol=1e-9,
        )  # fmt: skip
    fa, fi, P = _forces_and_params(machine, t3, t4, tau)
    fx, fz = -G * np.sin(pitch), G * np.cos(pitch) * np.cos(roll)
    shift, scale, used = apparent_gravity(fx, fz, roll, pitch, G, 0.8)
    assert np.all(used == 0.0)  # at rest: the roll's part alone

    def payload(t2m: np.ndarray, gs: np.ndarray | float) -> tuple[np.ndarray, np.ndarray]:
        z = np.zeros(N)
        m, den, *_ = payload_kernel(
            VECTOR, P, t2m, t3, t4, z, w[:, 0], w[:, 1], z, e[:, 0], e[:, 1], fa, fi,
            0.0, 0.0, gs,
        )  # fmt: skip
        return m, den

    m, den = payload(t2 - shift, scale)
    ok = np.abs(den) > 1.0
    assert ok.mean() > 0.9
    np.testing.assert_allclose(m[ok], MP, rtol=1e-6)
    m0, _ = payload(t2, 1.0)
    steep = ok & (np.abs(roll) > 0.2)
    assert np.median(np.abs(m0[steep] / MP - 1.0)) > 0.01


def test_apparent_gravity_is_exactly_the_attitude_within_the_deadband() -> None:
    """At rest (the specific force the attitude gives) and within the deadband the correction
    is the roll's alone, and exactly none at zero roll: shift 0, scale 1 (so a level standing
    machine's estimate is unchanged to the bit); beyond it only the excess is used,
    continuously."""
    pitch, roll = np.array([0.0, 0.17, -0.1]), np.array([0.0, 0.05, -0.2])
    fx = -G * np.sin(pitch)
    fz = G * np.cos(pitch) * np.cos(roll)
    r_sh, r_sc = roll_gravity(roll, pitch)
    for dx in (0.0, 0.79):
        sh, sc, a = apparent_gravity(fx + dx, fz, roll, pitch, G, 0.8)
        assert np.all(sh == r_sh) and np.all(sc == r_sc) and np.all(a == 0.0)
        level = apparent_gravity(-G * np.sin(0.17) + dx, G * np.cos(0.17), 0.0, 0.17, G, 0.8)
        assert level[0] == 0.0 and level[1] == 1.0 and level[2] == 0.0
    # the roll's part is the plane's share of gravity, g·(−sin p, cos p·cos r), against g
    # turned by the pitch alone
    np.testing.assert_allclose(
        r_sh, np.arctan2(np.sin(pitch), np.cos(pitch) * np.cos(roll)) - pitch, atol=1e-15
    )
    np.testing.assert_allclose(r_sc, np.hypot(fx, fz) / G, rtol=1e-14)
    assert r_sc[0] == 1.0 and r_sh[0] == 0.0 and np.all(r_sc[1:] < 1.0)
    sh, sc, a = apparent_gravity(fx - 1.8, fz, roll, pitch, G, 0.8)
    np.testing.assert_allclose(a, 1.0, rtol=1e-12)  # 1.8 m/s² read, 0.8 ignored
    # the IMU's own offset (the calibration's) comes off first
    sh2, _, a2 = apparent_gravity(fx - 1.3, fz, roll, pitch, G, 0.8, (0.5, 0.0))
    np.testing.assert_allclose(a2, 1.0, rtol=1e-12)
    np.testing.assert_allclose(sh2, sh, rtol=1e-12)
    assert np.all(sh > 0.0)  # a deceleration (f_x more negative) looks like more nose-down
    # the apparent pitch: atan2 of the specific force with the excess alone
    ex, ez = -G * np.sin(pitch), G * np.cos(pitch) * np.cos(roll)
    np.testing.assert_allclose(sh, np.arctan2(-(ex - 1.0), ez) - pitch, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(sc, np.hypot(ex - 1.0, ez) / G, rtol=1e-12)


@pytest.fixture(scope="module")
def calibrated() -> DynamicEstimator:
    cal = synthetic_log(payload=0.0, seed=21, duration=60.0, rate=500.0)
    return DynamicEstimator("reference").calibrate(cal)


def _braking(payload: float = 600.0):
    """A synthetic log (standing machine) whose IMU reads a braking: 2 m/s² for 4 s, built
    and released over 1 s each, plus 0.1 m/s² of noise."""
    log = synthetic_log(payload=payload, seed=5, duration=30.0, rate=500.0)
    df = log.df.copy()
    t = df["t"].to_numpy()
    ramp = np.clip(np.minimum(t - 10.0, 16.0 - t), 0.0, 1.0) * 2.0
    rng = np.random.default_rng(3)
    p = df["pitch"].to_numpy()
    df["roll"] = 0.0  # level across (the roll's own part: test_a_rolled_log_*)
    df["acc_x"] = -G * np.sin(p) - ramp + rng.normal(0.0, 0.1, t.size)
    df["acc_z"] = G * np.cos(p) + rng.normal(0.0, 0.1, t.size)
    return df, ramp


def test_the_stream_equals_the_batch_and_rest_is_untouched(calibrated: DynamicEstimator) -> None:
    """With the IMU's channels: the stream gives the batch's payload and ``chassis_accel``
    (1e-9); where ``chassis_accel`` is 0 the estimate equals the one without the correction
    exactly; where the IMU reads the braking it moves."""
    df, _ = _braking()
    est = calibrated
    out = est.estimate(df)
    est.reset()
    rows = [est.update(r) for r in df.to_dict("records")]
    for k in ("payload_mass", "payload_sigma", "chassis_accel"):
        np.testing.assert_allclose(
            [r[k] for r in rows], out[k].to_numpy(float), rtol=1e-9, atol=1e-9, equal_nan=True
        )
    est.chassis_accel = False
    try:
        plain = est.estimate(df)
    finally:
        est.chassis_accel = True
    a = out["chassis_accel"].to_numpy()
    m, m0 = out["payload_mass"].to_numpy(), plain["payload_mass"].to_numpy()
    rest = a == 0.0
    assert rest.mean() > 0.5
    np.testing.assert_array_equal(m[rest], m0[rest])
    t = df["t"].to_numpy()
    braking = (t >= 12.0) & (t <= 15.0) & np.isfinite(m)  # the plateau, past the filter's delay
    assert np.all(np.abs(a[braking] - (2.0 - ACCEL_DEADBAND)) < 0.1)  # 2 m/s² read
    # the standing loader did not brake, so the estimate moves by what a braking would need:
    # a/g (0.17 with the deadband's 0.3 taken off) times the load's height over its reach (the MuJoCo test checks by how much)
    rel = np.abs(np.median(m[braking] - m0[braking])) / 600.0
    assert 0.01 < rel < 0.17


def test_a_rolled_log_streams_as_its_batch_and_reads_the_planes_gravity(
    calibrated: DynamicEstimator,
) -> None:
    """Across a 10° side slope (the IMU reading it, no braking) the stream still gives the
    batch (1e-9), and the estimate moves as the model's gravity does: the synthetic log's
    torques were made with the whole ``g`` in the loader's plane, so the estimate that takes
    only ``g·cos r`` in it reads them as a heavier payload."""
    df, _ = _braking()  # its IMU channels replaced: no braking
    r = np.deg2rad(10.0)
    p = df["pitch"].to_numpy()
    df["roll"] = r
    df["acc_x"] = -G * np.sin(p)
    df["acc_z"] = G * np.cos(p) * np.cos(r)
    est = calibrated
    out = est.estimate(df)
    est.reset()
    rows = [est.update(x) for x in df.to_dict("records")]
    np.testing.assert_allclose(
        [x["payload_mass"] for x in rows], out["payload_mass"].to_numpy(float), rtol=1e-9,
        atol=1e-9, equal_nan=True,
    )  # fmt: skip
    assert np.all(out["chassis_accel"].to_numpy() == 0.0)  # the attitude alone
    level = df.assign(roll=0.0, acc_z=G * np.cos(p))
    m, m0 = out["payload_mass"].to_numpy(), est.estimate(level)["payload_mass"].to_numpy()
    ok = np.isfinite(m) & np.isfinite(m0)
    assert ok.mean() > 0.9
    # 1/cos 10° − 1 = 1.5 % of the whole loader's gravity moment, read as payload
    assert 0.01 < np.median(m[ok] - m0[ok]) / np.median(m0[ok]) < 0.1


def test_a_log_without_the_imu_channels_is_estimated_without_the_correction(
    calibrated: DynamicEstimator,
) -> None:
    df, _ = _braking()
    bare = df.drop(columns=["acc_x", "acc_z"])
    est = calibrated
    with pytest.warns(MissingChannelsWarning, match=r"no channel acc_x, acc_z: "):
        out = est.estimate(bare)
    est.chassis_accel = False
    try:
        plain = est.estimate(df)
    finally:
        est.chassis_accel = True
    np.testing.assert_array_equal(out["payload_mass"].to_numpy(), plain["payload_mass"].to_numpy())
    assert np.all(out["chassis_accel"].to_numpy()[np.isfinite(out["payload_mass"])] == 0.0)
    est.reset()
    row = {}
    for r in bare.head(3000).to_dict("records"):
        row = est.update(r)
    assert math.isfinite(row["payload_mass"]) and row["chassis_accel"] == 0.0


def test_a_pitched_chassis_is_flagged_but_sigma_widens_only_outside_the_loaders_range(
    calibrated: DynamicEstimator,
) -> None:
    """The chassis pitch turns only gravity's direction, which the rigid-body model holds at
    any pitch: a sample pitched beyond the calibration's range is flagged ``extrapolated``
    with its σ unwidened; an arm angle the same distance outside widens it."""
    est = calibrated
    (plo, phi), (alo, ahi), (ilo, ihi) = est.range_
    t3, t4 = 0.5 * (alo + ahi), 0.5 * (ilo + ihi)
    o = VECTOR
    _, inr, dist = est._valid(
        o, True, 30.0, np.array([phi + 0.1]), np.array([t3]), np.array([t4]), 0.0, 0.0
    )
    assert not inr[0] and dist[0] == 0.0
    _, inr, dist = est._valid(
        o, True, 30.0, np.array([0.5 * (plo + phi)]), np.array([ahi + 0.1]), np.array([t4]),
        0.0, 0.0,
    )  # fmt: skip
    assert not inr[0] and dist[0] == pytest.approx(0.1)


def test_the_imu_reading_moved_to_the_pitch_joint_is_mujocos_accelerometer() -> None:
    """MuJoCo's accelerometer at an IMU site on the chassis (link 2 turned back by β: the
    chassis frame), the base translating while the chassis pitches: moved to the pitch joint
    by :func:`at_pitch_joint` (the chassis's θ̇2, θ̈2 and the IMU's lever arm), it is the specific
    force of the joint's own acceleration, to rounding (1e-9 m/s²)."""
    mujoco = pytest.importorskip("mujoco")
    from loadtwin.estimation.frontend import at_pitch_joint

    machine = load_machine("reference")
    beta = machine.beta
    xml = f"""
    <mujoco><option gravity="0 0 -{G}"/><compiler angle="radian"/>
    <worldbody><body name="base">
      <joint name="bx" type="slide" axis="1 0 0"/><joint name="bz" type="slide" axis="0 0 1"/>
      <inertial pos="0 0 0" mass="1" diaginertia="1 1 1"/>
      <body name="link2"><joint name="t2" type="hinge" axis="0 -1 0"/>
        <inertial pos="0 0 0" mass="1" diaginertia="1 1 1"/>
        <site name="imu" pos="0.9 0 1.4" quat="{np.cos(beta / 2)} 0 {np.sin(beta / 2)} 0"/>
      </body></body></worldbody>
    <sensor><accelerometer name="acc" site="imu"/></sensor></mujoco>"""
    model = mujoco.MjModel.from_xml_string(xml)
    data = mujoco.MjData(model)
    rng = np.random.default_rng(7)
    worst = 0.0
    for _ in range(200):
        t2 = beta - rng.uniform(-0.3, 0.3)
        w2, e2 = rng.normal(0.0, 0.5), rng.normal(0.0, 2.0)
        ax, az = rng.normal(0.0, 2.0, 2)
        data.qpos[:] = (0.0, 0.0, t2)
        data.qvel[:] = (0.0, 0.0, w2)
        data.qacc[:] = (ax, az, e2)
        mujoco.mj_inverse(model, data)  # computes the acceleration sensors too
        f = data.sensordata.copy()
        R = data.site_xmat[0].reshape(3, 3)
        r = R.T @ data.site_xpos[0]  # the IMU from the pitch joint (at the origin), chassis frame
        assert abs(r[1]) < 1e-12 and abs(r[0]) > 0.1 and abs(r[2]) > 0.1
        jx, jz = at_pitch_joint(f[0], f[2], w2, e2, r[0], r[2])
        p = beta - t2
        c, s = np.cos(p), np.sin(p)
        worst = max(worst, abs(jx - (ax * c - (az + G) * s)), abs(jz - (ax * s + (az + G) * c)))
    assert worst < 1e-9


def test_the_calibration_takes_off_the_imus_constant_offset(
    calibrated: DynamicEstimator, tmp_path
) -> None:
    """An IMU mounted off the pitch sensor's axis reads a constant offset at rest: the
    calibration (a standing log) learns it (``acc_offset_``, kept in the calibration file),
    and a braking read through that IMU gives the payload the same braking gives through a
    true one."""
    cal = synthetic_log(payload=0.0, seed=21, duration=60.0, rate=500.0).df.copy()
    off = np.array([0.6, -0.2])
    p, r = cal["pitch"].to_numpy(), cal["roll"].to_numpy()
    cal["acc_x"] = -G * np.sin(p) + off[0]
    cal["acc_z"] = G * np.cos(p) * np.cos(r) + off[1]
    est = DynamicEstimator("reference").calibrate(cal)
    np.testing.assert_allclose(est.acc_offset_, off, atol=0.01)
    again = DynamicEstimator.load(est.save(tmp_path / "cal.json"))
    np.testing.assert_allclose(again.acc_offset_, est.acc_offset_, rtol=0, atol=0)
    df, _ = _braking()
    tilted = df.copy()
    tilted["acc_x"] += off[0]
    tilted["acc_z"] += off[1]
    a = again.estimate(tilted)
    calibrated.acc_offset_ = np.array(again.acc_offset_) - off  # the same residual offset
    try:
        b = calibrated.estimate(df)
    finally:
        calibrated.acc_offset_ = np.zeros(2)
    assert (a["chassis_accel"] > 1.0).any()
    np.testing.assert_allclose(a["chassis_accel"], b["chassis_accel"], atol=1e-9)
    np.testing.assert_allclose(a["payload_mass"], b["payload_mass"], rtol=1e-9, equal_nan=True)


def test_a_strongly_tilted_imu_is_a_warning_of_the_calibration_check() -> None:
    """An IMU whose reading at rest is off its attitude by more than the check's limit (a
    tilt of about 6°) is named in the calibration's check, with the tilt."""
    from loadtwin.estimation.check import ACC_OFFSET_WARN

    cal = synthetic_log(payload=0.0, seed=21, duration=60.0, rate=500.0).df.copy()
    p, r = cal["pitch"].to_numpy(), cal["roll"].to_numpy()
    cal["acc_x"] = -G * np.sin(p) + 1.5 * ACC_OFFSET_WARN
    cal["acc_z"] = G * np.cos(p) * np.cos(r)
    rep = DynamicEstimator("reference").calibrate(cal).check()
    hits = [f for f in rep.findings if f.topic == "acc_offset_"]
    assert len(hits) == 1 and hits[0].level == "warning" and "8.8°" in hits[0].message
