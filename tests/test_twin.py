"""The twin (MuJoCo multibody + hydraulics + sensors): the issue's "must show" items.

Runs are short (a few simulated seconds, ~50x real time) so the whole file stays well under two
minutes on a shared 2-core machine; the one long test (every built-in scenario in full, for the
loop error) is marked ``slow`` but still runs by default.
"""

from __future__ import annotations

import argparse
import itertools
import math
from pathlib import Path

import numpy as np
import pytest

from loadtwin.dynamics import vehicle_com
from loadtwin.errors import MachineFileError, ScenarioFileError, SimulationDivergedError
from loadtwin.io import read_log
from loadtwin.io.schema import SENSOR_NAMES, TRUTH_NAMES
from loadtwin.machine import Machine, load_machine
from loadtwin.studies.breakdown import eq13_payload, payload_error
from loadtwin.twin import (
    BUILTIN,
    COLUMNS,
    Twin,
    load_scenario,
    measure_rtf,
    parse_scenario,
    perturb,
    perturb_with_deltas,
    simulate,
)
from loadtwin.twin import hydraulics as hyd
from loadtwin.twin.hydraulics import CylinderHydraulics
from loadtwin.twin.mjcf import WHEELS
from twin_helpers import chassis_com_as_drawn

G = 9.81


@pytest.fixture(scope="module")
def nominal() -> Machine:
    return load_machine("reference")


# --- perturbation ------------------------------------------------------------------------
def test_perturb_is_seeded_bounded_and_leaves_the_nominal_alone(nominal: Machine) -> None:
    a, da = perturb_with_deltas(nominal, 5)
    b = perturb(nominal, 5)
    c = perturb(nominal, 6)
    assert a.hash == b.hash != c.hash != nominal.hash
    assert nominal.hash == load_machine("reference").hash
    tol = nominal.twin.tolerances
    # every draw is clipped at 3 sigma (small slack for the polar <-> cartesian round trip)
    assert abs(da["chassis.mass"]) <= 3 * tol.mass * nominal.spec.chassis.mass + 1e-9
    assert max(abs(v) for v in da["chassis.cog"]) <= 3 * tol.cog + 1e-12
    assert max(abs(v) for v in da["loader.arm_pivot"]) <= 3 * tol.pivot + 1e-12
    assert abs(da["loader.arm.length"]) <= 3 * tol.pivot + 1e-12
    assert max(abs(v) for v in da["loader.arm.cog_xz"]) <= 3 * tol.cog + 1e-12
    assert abs(a.spec.loader.arm.mass / nominal.spec.loader.arm.mass - 1) <= 3 * tol.mass + 1e-12


# --- model generation --------------------------------------------------------------------
def test_model_is_generated_from_the_machine_file(nominal: Machine) -> None:
    d = nominal.to_dict()
    for w in ("fl", "fr"):
        d["wheels"][w]["center"][0] = 3.0
    d["front_axle"]["pivot"][0] = 3.0
    d["front_axle"]["cog"][0] = 3.0
    longer = Machine.from_dict(d)
    tw = Twin(longer, "hold", perturb=False)
    m = tw.model
    axle = tw.tm.ids["axle_carrier"]
    assert m.body_pos[axle][0] == pytest.approx(3.0)
    # the arm hinge turns about -y (positive angles take +x toward +z)
    import mujoco

    jid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, "arm")
    assert list(m.jnt_axis[jid]) == [0.0, -1.0, 0.0]
    assert tw.metadata()["machine_hash"] == longer.hash


def test_axle_joints_follow_the_machine_file(nominal: Machine) -> None:
    """The builder adds the ``axle_roll`` hinge only for an oscillating axle
    (``front_axle.type``) and the ``suspension`` slide only for a suspended one
    (``suspension_stiffness``): the reference (oscillating, suspended), the compact machine
    (oscillating, no suspension) and the reference made rigid (neither)."""
    import mujoco

    from loadtwin.twin.effects import Effects
    from loadtwin.twin.mjcf import InitialState, build_model

    d = nominal.to_dict()
    fa = d["front_axle"]
    for k in ("roll_stop", "suspension_stiffness", "suspension_travel"):
        fa.pop(k, None)
    fa["type"] = "rigid"
    rigid = Machine.from_dict(d, source="reference+rigid")
    ini = InitialState(0.0, 0.0, 0.0, (1.0, 0.3), (0.1, 0.1, 0.1))
    J = mujoco.mjtObj.mjOBJ_JOINT
    cases = ((nominal, True, True), (load_machine("compact"), True, False), (rigid, False, False))
    for machine, has_roll, has_susp in cases:
        assert (machine.spec.front_axle.rigid, machine.spec.front_axle.suspended) == (
            not has_roll,
            has_susp,
        )
        tm = build_model(machine, Effects(), ini)
        assert (mujoco.mj_name2id(tm.model, J, "axle_roll") >= 0) == has_roll
        assert ("axle_roll" in tm.qadr) == has_roll
        assert (mujoco.mj_name2id(tm.model, J, "suspension") >= 0) == has_susp
        assert ("suspension" in tm.qadr) == has_susp


# --- statics: wheel loads and COG ----------------------------------------------------------
@pytest.mark.parametrize(
    ("arm", "imp", "payload"),
    [(-0.6, 0.0, 0.0), (0.0, 0.5, 800.0), (0.6, -0.5, 1500.0), (0.3, 0.8, 300.0)],
)
def test_at_rest_wheel_loads_sum_to_weight_and_cog_matches_vehicle_com(
    arm: float, imp: float, payload: float
) -> None:
    tw = Twin(
        "reference",
        "hold",
        seed=7,
        overrides={"initial_arm": arm, "initial_implement": imp, "payload": payload},
    )
    res = tw.run(1.0)
    last = res.df.iloc[-1]
    weight = (tw.machine.total_mass + payload) * G
    fz = sum(last[f"true_fz_{w}"] for w in WHEELS)
    # 0.1 % is the bound; after 1.3 s of settling the residual is ~1e-4 (tyre/contact
    # oscillation), the contact forces themselves are exact to the solver tolerance
    assert abs(fz - weight) / weight < 1e-3
    d = tw.data
    com_c = chassis_com_as_drawn(tw)  # the tyre slides and suspension as drawn
    vc = vehicle_com(
        tw.machine,
        float(d.qpos[tw.layout.qpos_arm]),
        float(d.qpos[tw.layout.qpos_implement]),
        payload,
        tw.payload_point,
    )
    # 1 mm (the bound), at the same configuration (chassis_com_as_drawn puts the tyre
    # slides back: they hardly move on these linear tyres, balanced at the drawing pose)
    assert np.max(np.abs(com_c - vc.com)) < 1e-3
    # the logged COG is MuJoCo's subtree_com of the root, world frame
    assert last["true_cog_x"] == pytest.approx(d.subtree_com[0][0], abs=1e-9)
    assert res.metadata["max_loop_error_m"] < 1e-4


def test_contact_forces_match_mj_contact_force() -> None:
    import mujoco

    tw = Twin("reference", "hold", seed=1)
    res = tw.run(0.3)
    model, data = tw.model, tw.data
    out = np.zeros(6)
    tot = 0.0
    for i in range(data.ncon):
        mujoco.mj_contactForce(model, data, i, out)
        tot += out[0]  # normal force, contact frame (the ground's normal)
    assert tot == pytest.approx(sum(res.df.iloc[-1][f"true_fz_{w}"] for w in WHEELS), rel=1e-9)


# --- ideal mode: eq. (13) recovers the payload ----------------------------------------------
def test_ideal_mode_eq13_recovers_the_payload_while_moving(nominal: Machine) -> None:
    tw = Twin("reference", "tuerlinckx2025", ideal=True, seed=3)
    res = tw.run(14.0)
    df = res.df
    assert res.metadata["ideal"] and res.metadata["perturbation"] is None
    moving = (df["t"] > 2.5).to_numpy()
    rate = np.abs(np.gradient(df["true_theta3"].to_numpy(), 1e-3))
    assert np.median(rate[moving]) > 0.05  # the loader really moves
    est = eq13_payload(df, nominal)  # sensor channels (perfect in ideal mode), nominal machine
    pe = payload_error(est, df, t0=2.5, t1=df["t"].iloc[-1] - 0.1)
    # 0.5 % is the bound, on the paper's own metric (eq. 16) and on 95 % of the samples;
    # what remains is the differentiator (31 ms window) at the make-up valve's pressure kinks
    assert pe.mean_abs_pct < 0.5
    assert pe.p95_pct < 0.5
    # the twin's rod force is the pressure force in ideal mode (massless, frictionless
    # cylinders): 0.1 % of the peak (the 1 kg numerical rod mass and the soft loop)
    from loadtwin.hydraulics import piston_force

    fa = piston_force(df["p_arm_cap"], df["p_arm_rod"], nominal.arm_cylinder)
    assert np.max(np.abs(df["true_f_arm"] - fa)) < 1e-3 * np.max(np.abs(fa))


def test_realistic_mode_does_not_meet_eq13(nominal: Machine) -> None:
    tw = Twin("reference", "tuerlinckx2025", seed=3)
    res = tw.run(8.0)
    pe = payload_error(eq13_payload(res.df, nominal, window_s=0.5, polyorder=3), res.df, 3.0)
    assert pe.mean_abs_pct > 5.0  # see docs/twin.md for the breakdown by effect


# --- loop error in every built-in scenario; divergence --------------------------------------
@pytest.mark.slow
def test_loop_error_below_0_1_mm_in_every_builtin_scenario() -> None:
    for name in BUILTIN:
        res = Twin("reference", name, seed=11).run()
        assert res.metadata["max_loop_error_m"] < 1e-4, name


def test_divergence_raises_with_time_and_place_and_leaves_no_log(
    nominal: Machine, tmp_path: Path
) -> None:
    d = nominal.to_dict()
    d["twin"]["hydraulics"]["bulk_modulus"] = 1.0e14  # oil 1e5 times too stiff for a 1 ms step
    bad = Machine.from_dict(d)
    out = tmp_path / "run.parquet"
    with pytest.raises(SimulationDivergedError) as ei:
        simulate("work-cycle", bad, out=out, duration=5.0)
    assert 0.0 <= ei.value.time < 5.0
    assert ei.value.where
    assert not out.exists()
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize(("circuit", "where"), [("hyd_imp", "implement"), ("hyd_arm", "arm")])
def test_divergence_mid_run_reports_when_and_where(circuit: str, where: str) -> None:
    """The circuit that went bad is named, not the first one checked: a NaN force spreads
    through MuJoCo to every joint and the other circuit within one step (MuJoCo 4.1 no longer
    resets the state on it), so the check must come before the force is applied."""
    tw = Twin("reference", "work-cycle", seed=1)

    def poison(sample: dict[str, float]) -> None:
        if sample["t"] >= 0.5:
            getattr(tw, circuit).p_rod = math.nan  # an integration blow-up in one circuit

    with pytest.raises(SimulationDivergedError) as ei:
        tw.run(2.0, on_sample=poison)
    assert ei.value.time == pytest.approx(0.501, abs=1e-9)
    assert ei.value.where == f"hydraulics {where}"
    assert "0.5010 s" in str(ei.value)


# --- logs, metadata, determinism ---------------------------------------------------------------
def test_log_has_the_schema_and_metadata_and_reads_back(tmp_path: Path, nominal: Machine) -> None:
    out = tmp_path / "wc.parquet"
    res = simulate("work-cycle", payload=600.0, seed=4, duration=6.0, out=out)
    assert list(res.df.columns) == list(COLUMNS) == ["t", *SENSOR_NAMES, *TRUTH_NAMES]
    assert np.allclose(np.diff(res.df["t"]), 1e-3)
    log = read_log(out)
    md = log.metadata
    for key in (
        "loadtwin_schema",
        "loadtwin_version",
        "machine_name",
        "machine_hash",
        "machine_as_built_hash",
        "perturbation",
        "scenario",
        "scenario_content",
        "seed",
        "max_loop_error_m",
    ):
        assert key in md, key
    assert md["machine_hash"] == nominal.hash != md["machine_as_built_hash"]
    assert md["perturbation"]["seed"] == 4 and md["perturbation"]["deltas"]
    assert md["scenario_content"]["payload"] == 600.0
    assert log.df["true_payload_mass"].max() == 600.0  # filled at t = 2 s
    assert log.sample_ok.all()
    csv = simulate("hold", duration=0.2, out=tmp_path / "h.csv").path
    assert csv is not None and csv.read_text().startswith("# loadtwin-metadata:")
    assert len(read_log(csv).df) == 200


def test_same_seed_same_log_other_seed_other_log() -> None:
    a = Twin("reference", "work-cycle", seed=9).run(2.5).df
    b = Twin("reference", "work-cycle", seed=9).run(2.5).df
    c = Twin("reference", "work-cycle", seed=10).run(2.5).df
    assert a.equals(b)
    assert not a.equals(c)


def test_streaming_api_yields_the_same_samples() -> None:
    got: list[dict[str, float]] = []
    res = Twin("reference", "hold", seed=2).run(0.2, on_sample=got.append)
    rows = list(Twin("reference", "hold", seed=2).samples(0.2))
    assert len(got) == len(rows) == 200
    assert (
        got[10]["p_arm_cap"] == res.df["p_arm_cap"].iloc[10] == rows[10][COLUMNS.index("p_arm_cap")]
    )


def test_samples_continue_and_realtime_paces() -> None:
    import time

    tw = Twin("reference", "hold", seed=2)
    a = [r[0] for r in tw.samples(0.1)]
    b = [r[0] for r in tw.samples(0.1)]
    assert a[0] == 0.0 and b[0] == pytest.approx(0.1) and len(a) == len(b) == 100
    t0 = time.perf_counter()
    Twin("reference", "hold", seed=2).run(0.3, realtime=True)
    assert time.perf_counter() - t0 >= 0.28  # paced at wall clock (10 ms granularity)


def test_rows_do_not_depend_on_the_block_length() -> None:
    """The log is made in blocks (100 steps streaming, 1000 in run(), 1 with a callback): the
    rows are the same whatever the blocks, through a fill and through a lift-off that ends the
    run inside a block (and the batched companion mj_inverse equals the single one)."""
    for scenario, ov, dur in (("work-cycle", {}, 2.5), ("tip-test", {"growth": 2000.0}, None)):
        ref = Twin("reference", scenario, seed=5, overrides=ov).run(dur).df.to_numpy()
        got: list[list[float]] = []

        def keep(r: dict[str, float], got: list[list[float]] = got) -> None:
            got.append([r[c] for c in COLUMNS])

        Twin("reference", scenario, seed=5, overrides=ov).run(dur, on_sample=keep)
        assert np.array_equal(np.array(got), ref), scenario
        for block in (100, 7, 1):
            tw = Twin("reference", scenario, seed=5, overrides=ov)
            tw.stream_block = block
            assert np.array_equal(np.array(list(tw.samples(dur))), ref), (scenario, block)
    assert ref[-1, COLUMNS.index("true_fz_rl")] < 1.0  # the tip test stopped at its lift-off


def test_rod_force_is_the_connect_constraint_force() -> None:
    """true_f_* (from the rod slide's qfrc_constraint) is the connect's efc_force on the rod
    pin along the barrel axis, as MuJoCo computed it in the last step."""
    tw = Twin("reference", "work-cycle", seed=2)
    last = tw.run(3.0).df.iloc[-1]
    d = tw.data
    ef = d.efc_force[:6]
    axis_a = d.xmat[tw.layout.body_arm_barrel].reshape(3, 3)[:, 0]
    axis_i = d.xmat[tw.layout.body_imp_barrel].reshape(3, 3)[:, 0]
    assert last["true_f_arm"] == pytest.approx(-(ef[:3] @ axis_a), rel=1e-9)
    assert last["true_f_imp"] == pytest.approx(-(ef[3:6] @ axis_i), rel=1e-9)
    assert (
        last["true_chassis_x"] == d.xpos[tw.layout.body_chassis][0]
    )  # logged chassis origin, world frame


# --- tyres: contact, wheels, position --------------------------------------------------------
@pytest.mark.parametrize(
    "overrides", [{}, {"slope_pitch": math.radians(10.0), "arm_height": -0.4}], ids=str
)
def test_wheel_loads_are_smooth_in_the_tip_test(overrides: dict[str, float]) -> None:
    """No isolated zero-load samples while a wheel carries its load, no jumps: the earlier rigid
    contact chattered once the chassis pitched (single-sample zeros at 500 Hz, ±30 kN)."""
    res = Twin("reference", "tip-test", seed=0, overrides=overrides).run()
    df = res.df
    grow = next(p for p in res.metadata["phases"] if p["name"] == "grow")
    i0 = round(grow["t_start"] / 1e-3)
    i1 = round(res.metadata["rear_liftoff_time"] / 1e-3) - 50
    for w in WHEELS:
        f = df[f"true_fz_{w}"].to_numpy()[i0:i1]
        isolated = (f[1:-1] < 1.0) & (f[:-2] > 1000.0) & (f[2:] > 1000.0)
        assert not isolated.any(), w
        assert np.max(np.abs(np.diff(f))) < 50.0, w  # [N] per ms; the load grows ~1.5 N/ms


def test_tip_test_arm_lock_is_a_scenario_parameter() -> None:
    for name in ("tip-test", "tip-test-ballast"):
        sc = load_scenario(name)
        assert sc.params["lock"] and sc.phases[1].lock_arm
        assert not sc.with_overrides(lock=False).phases[1].lock_arm
    for lock in (True, False):
        tw = Twin("reference", "tip-test", seed=0, overrides={"lock": lock})
        tw.run(6.2)  # into the settle phase, locked like the growth that follows
        assert tw.data.eq_active[tw.layout.eq_arm_lock] == lock


def test_free_front_wheels_roll() -> None:
    """``front_wheels = "free"``: a spin joint per front wheel; facing downhill the front tyres
    then carry no braking force (the braked rear tyres hold the machine)."""
    tangential = {}
    for fw in ("braked", "free"):
        tw = Twin("reference", "hold", seed=1, overrides={"slope_pitch": 0.1, "front_wheels": fw})
        assert ("spin_fl" in tw.tm.qadr) == (fw == "free")
        df = tw.run(1.0).df
        sd = tw.data.sensordata
        adr = {w: tw.tm.sensors[f"contact_{w}"][0] for w in WHEELS}
        tangential[fw] = {w: float(np.hypot(sd[a + 1], sd[a + 2])) for w, a in adr.items()}
        assert abs(df["true_chassis_x"].iloc[-1] - df["true_chassis_x"].iloc[0]) < 1e-3
    assert min(tangential["braked"].values()) > 1000.0  # [N] the slope load, shared
    assert max(tangential["free"]["fl"], tangential["free"]["fr"]) < 10.0
    # free: the braked rear tyres alone hold the machine's downhill weight (contact frame)
    downhill = (tw.machine.total_mass + tw.payload_mass) * G * math.sin(0.1)
    rear = tangential["free"]["rl"] + tangential["free"]["rr"]
    assert rear == pytest.approx(downhill, rel=0.01)
    assert tangential["free"]["rl"] > 1.8 * tangential["braked"]["rl"]
    with pytest.raises(ScenarioFileError):
        Twin("reference", "hold", overrides={"front_wheels": "locked"})


def test_perturbation_of_a_field_does_not_depend_on_the_others(nominal: Machine) -> None:
    """One random stream per field: a scenario ballast does not move the as-built loader."""
    d = nominal.to_dict()
    d["ballast"] = [*d.get("ballast", []), {"name": "x", "mass": 900.0, "cog": [-1.0, 0.0, 0.6]}]
    _, plain = perturb_with_deltas(nominal, 4)
    _, more = perturb_with_deltas(Machine.from_dict(d), 4)
    assert set(plain) < set(more)
    assert all(plain[k] == more[k] for k in plain)
    a = Twin("reference", "hold", seed=4)
    b = Twin("reference", "hold", seed=4, overrides={"rear_ballast": 1000.0})
    assert a.machine.spec.loader == b.machine.spec.loader
    assert a.machine.spec.chassis == b.machine.spec.chassis


# --- sensors ---------------------------------------------------------------------------------
def test_sensor_timing_noise_and_angle_convention(nominal: Machine) -> None:
    tw = Twin("reference", "calibration", seed=1)
    df = tw.run(3.0).df
    s = nominal.spec.sensors
    # camera: a new arm_angle every 1/30 s, 60 ms late, reading = sign*phi + zero
    changes = np.flatnonzero(np.diff(df["arm_angle"].to_numpy()) != 0)
    gaps = np.diff(changes)
    assert set(np.unique(gaps)) <= {33, 34}
    phi = df["true_theta3"] + tw.beta_true
    lag = round(s.arm_angle.latency * 1000)
    k = changes[20] + 1  # first sample that shows a new frame
    expect = s.arm_angle.sign * phi.iloc[k - lag] + s.arm_angle.zero_offset
    tn = nominal.twin.sensors
    assert df["arm_angle"].iloc[k] == pytest.approx(expect, abs=5 * tn.arm_angle.noise)
    # pressures: quantized to the resolution
    q = df["p_arm_cap"].to_numpy() / tn.pressure.resolution
    assert np.allclose(q, np.round(q), atol=1e-6)
    # IMU at 100 Hz
    ch = np.flatnonzero(np.diff(df["acc_z"].to_numpy()) != 0)
    assert set(np.unique(np.diff(ch))) == {10}
    assert df["acc_z"].mean() == pytest.approx(G, abs=0.05)  # specific force at rest-ish


def test_ideal_sensors_are_the_truth() -> None:
    tw = Twin("reference", "work-cycle", ideal=True)
    df = tw.run(3.0).df
    assert np.allclose(df["pitch"], df["true_pitch"], atol=1e-12)
    assert np.allclose(df["arm_angle"], df["true_theta3"] + tw.beta_true, atol=1e-12)


def test_imu_pitch_on_a_slope_is_iso_signed() -> None:
    df = Twin("reference", "hold", seed=1, overrides={"slope_pitch": 0.1}).run(0.5).df
    level = Twin("reference", "hold", seed=1).run(0.5).df["true_pitch"].iloc[-1]
    # facing downhill on 0.1 rad: ISO pitch (nose-down positive) ~ +0.1, plus the tyres' own
    # (the settled pitch on level ground: 0 on the linear tyres, balanced at the drawing pose)
    assert df["true_pitch"].iloc[-1] == pytest.approx(0.1 + level, abs=0.003)
    assert df["pitch"].mean() == pytest.approx(0.1 + level, abs=0.005)


# --- hydraulics --------------------------------------------------------------------------------
def test_line_loss_raises_inflow_reading_lowers_outflow_zero_at_rest(nominal: Machine) -> None:
    c_hc = nominal.twin.damping.arm_cylinder
    h = CylinderHydraulics(nominal.arm_cylinder, nominal.twin.hydraulics, c_hc=c_hc)
    h.set_holding(50_000.0)
    assert h.port_pressures() == (h.p_cap, h.p_rod)  # at rest
    for _ in range(300):  # full lever, extending at the speed the flow allows
        h.step(1e-3, 1.0, 1.4, 2e-3 / h.a_cap * 0.95)
    pc, pr = h.port_pressures()
    assert pc > h.p_cap and pr < h.p_rod
    # k·Q|Q| at (nearly) full flow: the machine file's drop at max_flow (0.5 bar as fitted)
    hy = nominal.twin.hydraulics
    full = hy.line_loss * hy.max_flow**2
    assert 0.8 * full < pc - h.p_cap < 1.05 * full


# The valve model of loadtwin.twin.hydraulics with each flow term as its own function: the oracle
# of the inlined CylinderHydraulics.step_force (the run loop's).
def _oracle_comp(dp: float) -> tuple[float, float]:
    """Compensated meter-in characteristic φ(Δp) in [0, 1] and dφ/dΔp."""
    if dp <= 0.0:
        return 0.0, 0.0
    if dp >= hyd.COMP_MARGIN:
        return 1.0, 0.0
    r, dr = hyd._root(dp)
    k = 1.0 / hyd._root(hyd.COMP_MARGIN)[0]
    return min(r * k, 1.0), dr * k


def _oracle_pilot(au: float) -> float:
    """Opening of the load-holding valve (0..1) at spool opening |u| (smoothstep)."""
    x = (au - hyd.PILOT_CRACK) / hyd.PILOT_SPAN
    if x <= 0.0:
        return 0.0
    if x >= 1.0:
        return 1.0
    return x * x * (3.0 - 2.0 * x)


def _oracle_flows(
    h: CylinderHydraulics, p: float, inflow: bool, k_out: float, au: float
) -> tuple[float, float]:
    """Flow into a chamber [m³/s] and its derivative wrt the chamber pressure."""
    if inflow:
        phi, dphi = _oracle_comp(h.p_s - p)
        q = au * h.q_max * phi
        dq = -au * h.q_max * dphi
    else:
        r, dr = hyd._root(p - h.p_t)
        q = -au * k_out * _oracle_pilot(au) * r
        dq = -au * k_out * _oracle_pilot(au) * dr
    if p > h.p_relief:
        q -= h.k_relief * (p - h.p_relief)
        dq -= h.k_relief
    if p < h.p_t:
        q += h.k_makeup * (h.p_t - p)
        dq -= h.k_makeup
    return q, dq


def test_inlined_hydraulics_step_is_the_flow_model(nominal: Machine) -> None:
    """step_force (the run loop's, inlined) = the step written with the oracle's flows, then
    force(v)."""
    rng = np.random.default_rng(0)
    td = nominal.twin.damping
    for cyl, c_hc in (
        (nominal.arm_cylinder, td.arm_cylinder),
        (nominal.implement_cylinder, td.implement_cylinder),
    ):
        a = CylinderHydraulics(cyl, nominal.twin.hydraulics, c_hc=c_hc)
        ref = CylinderHydraulics(cyl, nominal.twin.hydraulics, c_hc=c_hc)
        a.set_holding(40_000.0)
        ref.set_holding(40_000.0)
        for i in range(3000):
            lever = float(np.clip(np.sin(i / 300.0) * 1.3, -1, 1)) if i % 700 > 50 else 0.0
            length = cyl.l_min + (cyl.l_max - cyl.l_min) * (0.5 + 0.45 * np.sin(i / 500.0))
            v = float(rng.normal(0.0, 0.05))
            f, pc, pr = a.step_force(1e-3, lever, length, v)
            # the reference: the model as written in the oracle
            ref.u += (lever - ref.u) * (1.0 - math.exp(-1e-3 / 0.05))
            au = abs(ref.u)
            x, xr = max(length - ref.l_min, 0.0), max(ref.l_max - length, 0.0)
            bc, br = ref.B / (ref.v0 + ref.a_cap * x), ref.B / (ref.v0 + ref.a_rod * xr)
            p0c, p0r = ref.p_cap, ref.p_rod
            qc, dqc = _oracle_flows(ref, p0c, ref.u >= 0.0, ref.k_out_cap, au)
            qr, dqr = _oracle_flows(ref, p0r, ref.u < 0.0, ref.k_out_rod, au)
            ref.p_cap = p0c + 1e-3 * bc * (qc - ref.a_cap * v) / (1.0 - 1e-3 * bc * dqc)
            ref.p_rod = p0r + 1e-3 * br * (qr + ref.a_rod * v) / (1.0 - 1e-3 * br * dqr)
            ref.q_cap = qc + dqc * (ref.p_cap - p0c)
            ref.q_rod = qr + dqr * (ref.p_rod - p0r)
            assert (a.p_cap, a.p_rod) == pytest.approx((ref.p_cap, ref.p_rod), rel=1e-12, abs=1e-6)
            assert f == pytest.approx(ref.force(v), rel=1e-12, abs=1e-6)
            assert (pc, pr) == pytest.approx(ref.port_pressures(), rel=1e-12, abs=1e-6)


def test_load_holding_keeps_pressure_with_lever_neutral() -> None:
    df = Twin("reference", "hold", seed=1, overrides={"payload": 1000.0}).run(2.0).df
    assert df["true_theta3"].iloc[-1] == pytest.approx(df["true_theta3"].iloc[0], abs=1e-4)


# --- scenarios ------------------------------------------------------------------------------------
def test_payload_fill_and_dump_and_tip_test_liftoff() -> None:
    df = Twin("reference", "work-cycle", seed=1).run().df
    m = df["true_payload_mass"].to_numpy()
    assert m[0] == 0 and m.max() == 800.0 and m[-1] == 0
    tip = Twin("reference", "tip-test", seed=1, overrides={"growth": 600.0})
    res = tip.run()
    md = res.metadata
    assert md["rear_liftoff_time"] is not None
    last = res.df.iloc[-1]
    assert last["true_fz_rl"] < 1.0 and last["true_fz_rr"] < 1.0
    assert 1500.0 < md["payload_final_kg"] < 6000.0


def test_calibration_scenario_excites_all_six_parameters(nominal: Machine) -> None:
    from scipy.signal import savgol_filter

    from loadtwin.dynamics import loader_regressor, physical_parameters
    from loadtwin.hydraulics import torques_from_pressures
    from loadtwin.kinematics import model_angles

    df = Twin("reference", "calibration", ideal=True).run(25.0).df
    q = model_angles(nominal, df["pitch"], df["arm_angle"], df["implement_angle"])
    f = {"window_length": 31, "polyorder": 5, "axis": 0}
    qs = savgol_filter(q, **f)
    qd = savgol_filter(q, deriv=1, delta=1e-3, **f)
    qdd = savgol_filter(q, deriv=2, delta=1e-3, **f)
    t3, t4 = torques_from_pressures(
        nominal, qs, df["p_arm_cap"], df["p_arm_rod"], df["p_imp_cap"], df["p_imp_rod"]
    )
    A = loader_regressor(qs, qd, qdd, nominal.a2, nominal.a3, G)[1000:-100].reshape(-1, 6)
    b = np.stack([t4, t3 - t4], -1)[1000:-100].reshape(-1)
    # well conditioned once each column is scaled: every parameter is excited (< 10; ~1.5)
    assert np.linalg.cond(A / np.linalg.norm(A, axis=0)) < 10.0
    pi, *_ = np.linalg.lstsq(A, b, rcond=None)
    p0 = physical_parameters(nominal)
    # the gravity parameters and the arm's inertia come out within 2 % (what remains is the
    # undamped hydraulic ringing of ideal mode, faster than the 31 ms differentiator); π_d1
    # (implement inertia about its pivot) only within ~10 %: it carries the least torque
    rel = np.abs(pi - p0) / np.abs(p0)
    assert np.all(rel[1:] < 0.02) and rel[0] < 0.15


def test_builtin_scenarios_validate() -> None:
    for name in BUILTIN:
        sc = load_scenario(name)
        assert sc.duration > 0
    assert load_scenario("tuerlinckx2025").payload == 475.0


def test_bad_scenario_names_field_and_line(tmp_path: Path) -> None:
    text = 'name = "x"\n\n[[phases]]\nduration = 2.0\narm_sped = 0.1\n'
    with pytest.raises(ScenarioFileError) as ei:
        parse_scenario(text, source="x.toml")
    assert ei.value.field == "phases[0].arm_sped" and ei.value.line == 5
    with pytest.raises(ScenarioFileError) as ei:
        parse_scenario('name = "x"\n[[phases]]\nduration = -1.0\n', source="y.toml")
    assert ei.value.field == "phases[0].duration" and ei.value.line == 3
    with pytest.raises(ScenarioFileError) as ei:
        parse_scenario('name = "x"\n[[phases]]\nduration = 1.0\narm = "$nope"\n', source="z.toml")
    assert ei.value.field == "phases[0].arm" and ei.value.line == 4
    with pytest.raises(ScenarioFileError) as ei:
        parse_scenario('name = "x"\n[[phases]]\nduration = 1.0\narm = 0.1\narm_lever = 0.5\n')
    assert ei.value.field == "phases[0].arm_lever"
    with pytest.raises(ScenarioFileError) as ei:
        load_scenario(tmp_path / "missing.toml")
    p = tmp_path / "bad.toml"
    p.write_text('name = "b"\nslope_pitch = 2.0\n[[phases]]\nduration = 1.0\n')
    with pytest.raises(ScenarioFileError) as ei:
        Twin("reference", p)
    assert ei.value.field == "slope_pitch" and ei.value.line == 2 and str(p) in str(ei.value)


def test_bad_machine_file_names_field(tmp_path: Path) -> None:
    from loadtwin.machine import reference_text

    p = tmp_path / "m.toml"
    p.write_text(reference_text().replace("bulk_modulus = 1.0e9", "bulk_modulus = -1.0e9"))
    with pytest.raises(MachineFileError) as ei:
        Twin(p, "hold")
    assert ei.value.field == "twin.hydraulics.bulk_modulus" and ei.value.line is not None


# --- CLI and speed ----------------------------------------------------------------------------------
def test_cli_simulate(tmp_path: Path) -> None:
    from loadtwin.commands import simulate as cmd

    parser = argparse.ArgumentParser()
    sub = parser.add_subparsers(dest="command")
    cmd.register(sub)
    out = tmp_path / "cli.csv"
    args = parser.parse_args(
        [
            "simulate",
            "work-cycle",
            "--payload",
            "300",
            "--seed",
            "3",
            "--duration",
            "0.5",
            "--csv",
            "--quiet",
            "--set",
            "lift_speed=0.2",
            "--out",
            str(out),
        ]
    )
    assert args.run(args) == 0
    log = read_log(out)
    assert (
        log.metadata["seed"] == 3
        and log.metadata["scenario_content"]["params"]["lift_speed"] == 0.2
    )
    args = parser.parse_args(
        [
            "simulate",
            "hold",
            "--ideal",
            "--duration",
            "0.2",
            "--quiet",
            "--out",
            str(tmp_path / "i.parquet"),
        ]
    )
    assert args.run(args) == 0
    assert read_log(tmp_path / "i.parquet").metadata["ideal"] is True
    # --twin: the named twin's losses reach the simulation (and its log); the machine is the same
    logs = {}
    for twin in ("fitted", "stress", "tyres"):
        p = tmp_path / f"{twin}.parquet"
        args = parser.parse_args(
            ["simulate", "hold", "--twin", twin, "--duration", "0.05", "--quiet", "--out", str(p)]
        )
        assert args.run(args) == 0
        logs[twin] = read_log(p).metadata
    assert logs["fitted"]["machine_twin"]["damping"]["arm_cylinder"] == 0.0
    assert logs["stress"]["machine_twin"]["damping"]["arm_cylinder"] == 3.9e5
    assert logs["stress"]["machine_twin"]["hydraulics"]["line_loss"] == 1.25e11
    assert logs["fitted"]["machine_hash"] == logs["stress"]["machine_hash"]
    # tyres: the same losses as written, on the progressive tyres
    assert logs["tyres"]["machine_twin"]["tyres"]["model"] == "progressive"
    assert logs["fitted"]["machine_twin"]["tyres"]["model"] == "linear"
    assert logs["tyres"]["machine_twin"]["damping"] == logs["fitted"]["machine_twin"]["damping"]
    with pytest.raises(SystemExit):
        parser.parse_args(["simulate", "hold", "--twin", "harsh", "--out", str(p)])


def test_measure_rtf_is_positive() -> None:
    rtf = measure_rtf(0.5)
    assert math.isfinite(rtf) and rtf > 1.0


def test_build_seed_fixes_the_machine_as_built_not_the_noise():
    """Logs of one tractor: the same build seed gives the same machine as built whatever the
    noise seed; another build seed gives another machine."""
    from loadtwin.twin import Twin

    a = Twin("reference", "hold", seed=1, build_seed=7).run(0.05).metadata
    b = Twin("reference", "hold", seed=2, build_seed=7).run(0.05).metadata
    c = Twin("reference", "hold", seed=1, build_seed=8).run(0.05).metadata
    assert a["machine_as_built_hash"] == b["machine_as_built_hash"]
    assert a["machine_as_built_hash"] != c["machine_as_built_hash"]
    assert a["pressure_offsets_pa"] != b["pressure_offsets_pa"]  # the run's drift still acts
    d = Twin("reference", "hold", seed=7).run(0.05).metadata  # default: build seed = seed
    assert d["machine_as_built_hash"] == a["machine_as_built_hash"] and d["build_seed"] == 7


def test_pressure_zero_offsets_belong_to_the_build_plus_a_small_run_drift():
    """The transducers are the machine's: one build seed gives one as-built zero offset per
    transducer (within ±offset_max) whatever the run seed; each run adds a drift within the
    assumed datasheet bound, far smaller than the as-built offsets."""
    from loadtwin.machine import load_machine
    from loadtwin.twin.sensors import SensorSuite, zero_drift_max

    m = load_machine("reference")
    ps, pn = m.spec.sensors.pressure, m.twin.sensors.pressure
    runs = [SensorSuite(m, 1e-3, seed, build_seed=5) for seed in range(20)]
    built = np.array([r.pressure_offsets_built for r in runs])
    drift = np.array([r.pressure_drift for r in runs])
    total = np.array([r.pressure_offsets for r in runs])
    assert np.ptp(built, axis=0).max() == 0.0  # one build: the same transducers
    assert np.abs(built).max() <= pn.offset_max
    dmax = zero_drift_max(ps.span)
    assert 0.0 < np.abs(drift).max() <= dmax and dmax < 0.25 * pn.offset_max
    assert np.ptp(drift, axis=0).min() > 0.5 * dmax  # it does change from run to run
    np.testing.assert_allclose(total, built + drift)
    other = SensorSuite(m, 1e-3, 0, build_seed=6).pressure_offsets_built
    assert np.abs(np.array(other) - built[0]).min() > 0.0  # another tractor, other sensors
    assert SensorSuite(m, 1e-3, 3, noise=False).pressure_offsets == [0.0] * 4


_CHATTER = pytest.mark.xfail(
    strict=True,
    reason="known twin defect, open: the cylinder seal friction F·tanh(v/v_s) is evaluated "
    "with the previous step's rod speed (twin/hydraulics.py, CylinderHydraulics.step_force), an "
    "explicit damper of slope F/v_s; on the compact machine's light implement it sits near the "
    "explicit limit (c·dt/m ≈ 2) and the held implement chatters at half the step rate (the "
    "IMU's reading, a mean over its sample interval, no longer folds it into an offset: the "
    "test above). When the friction is made stable this test passes and the marker must go "
    "(strict).",
)


def test_interval_mean_is_the_causal_boxcar_whatever_the_blocks() -> None:
    """``IntervalMean``: step k reads the mean of steps k−n+1 … k (the first step's value
    before the run), identical to the bit however the run is cut into blocks (shorter than
    ``n`` too), and a period-2 oscillation averages out over an even ``n``."""
    from loadtwin.twin.sensors import IntervalMean

    x = np.random.default_rng(3).normal(size=(700, 6))
    full = np.concatenate((np.repeat(x[:1], 9, axis=0), x))
    ref = np.array([full[i : i + 10].mean(axis=0) for i in range(len(x))])
    whole = IntervalMean(6, 10).process(0, x)
    np.testing.assert_allclose(whole, ref, rtol=0, atol=1e-14)
    im = IntervalMean(6, 10)
    cut = [0, 3, 4, 260, 699, 700]
    parts = np.concatenate([im.process(a, x[a:b]) for a, b in itertools.pairwise(cut)])
    np.testing.assert_array_equal(parts, whole)
    alt = np.where(np.arange(100) % 2 == 0, 1.0, -1.0)[:, None] * np.ones((1, 6))
    assert np.abs(IntervalMean(6, 10).process(0, 5.0 + alt)[10:] - 5.0).max() < 1e-12
    assert IntervalMean(6, 1).process(0, x) is x
    with pytest.raises(ValueError, match="n must be >= 1"):
        IntervalMean(6, 0)


@pytest.mark.parametrize("machine", ["compact", "reference"])
def test_the_imu_reads_the_mean_over_its_interval_and_folds_no_chatter(machine: str) -> None:
    """The chassis IMU at 100 Hz reads, over any half second of a held loader, the mean
    specific force the simulation had (its decimation mean, ``sensors.IntervalMean``): the
    compact machine's step-rate chatter (the test below) is not folded into an offset. The
    IMU that sampled single steps failed this on the compact by more than an order of
    magnitude (checked once against the previous sensors.py)."""
    from loadtwin.twin.effects import Effects
    from loadtwin.twin.variants import twin_machine

    m = twin_machine(load_machine(machine), "fitted")
    quiet = Effects().with_(sensor_noise=False)
    read = Twin(m, "hold", payload=0.0, seed=1, effects=quiet).run().df
    true = Twin(m, "hold", payload=0.0, seed=1, effects=quiet.with_(sensor_timing=False))
    truth = true.run().df
    w = 500
    worst = 0.0
    for c in ("acc_x", "acc_z"):
        a, b = read[c].to_numpy(), truth[c].to_numpy()
        for i in range(w, len(a) - w + 1, w):  # past the first window: the latency's start
            worst = max(worst, abs(float(a[i : i + w].mean() - b[i : i + w].mean())))
    # 0.01 m/s²: the 5 ms latency and 10 ms mean shift a window by 1.5 % of its samples (the
    # held loader's specific force changes by far less than 0.6 m/s² within one), the IMU's
    # quantization is none
    assert worst < 0.01, worst


@pytest.mark.parametrize("machine", [pytest.param("compact", marks=_CHATTER), "reference"])
def test_a_held_implement_does_not_chatter_at_the_step_rate(machine: str) -> None:
    """The held loader's implement rod force has no period-2 (500 Hz at the 1 ms step)
    component: a real cylinder has none, and the chassis IMU must not alias one. The reference
    machine passes (its amplitude is below 1 N); the compact does not (about 1.9 kN)."""
    from loadtwin.twin.effects import Effects
    from loadtwin.twin.variants import twin_machine

    m = twin_machine(load_machine(machine), "fitted")
    eff = Effects().with_(sensor_noise=False, sensor_timing=False)
    d = Twin(m, "hold", payload=0.0, seed=1, effects=eff).run().df
    alt = np.where(np.arange(len(d)) % 2 == 0, 1.0, -1.0)
    worst = {}
    for c in ("true_f_imp", "acc_z"):
        v = d[c].to_numpy()
        w = 500  # 0.5 s windows: the amplitude of the alternating component in each
        worst[c] = max(
            abs(float(np.mean((v[i : i + w] - v[i : i + w].mean()) * alt[i : i + w])))
            for i in range(0, len(v) - w + 1, w)
        )
    # 50 N of rod force (the sensor noise is 2e4 Pa × the chamber area, some 100 N) and
    # 0.02 m/s² (the IMU's own noise is 0.015 m/s²)
    assert worst["true_f_imp"] < 50.0 and worst["acc_z"] < 0.02, worst
