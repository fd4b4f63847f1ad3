"""Every built-in machine: its file loads and checks, the twin settles on it, the library's
statics agree with MuJoCo's; the rigid front axle; the twin settings outside the identity."""

from __future__ import annotations

import numpy as np
import pytest

from loadtwin.cli import main
from loadtwin.dynamics import vehicle_com
from loadtwin.errors import MachineFileError
from loadtwin.estimation import make_estimator
from loadtwin.estimation.synthetic import synthetic_log
from loadtwin.machine import BUILTIN, Machine, builtin_text, load_machine, parse_machine
from loadtwin.stability import VehicleStability, support_polygon
from loadtwin.stability.compliance import ComplianceModel, static_wheel_loads
from loadtwin.stability.vehicle import FastVehicleStability
from loadtwin.studies.stability_validation import TipCase, run_tip_case
from loadtwin.twin.mjcf import WHEELS, static_support
from loadtwin.twin.scenario import BUILTIN as SCENARIOS
from loadtwin.twin.simulate import Twin
from twin_helpers import chassis_com_as_drawn

MACHINES = sorted(BUILTIN)
G = 9.81


def rigid(machine: Machine) -> Machine:
    """``machine`` with its front axle made rigid (no oscillation, no suspension)."""
    d = machine.to_dict()
    fa = d["front_axle"]
    for k in ("roll_stop", "suspension_stiffness", "suspension_travel"):
        fa.pop(k, None)
    fa["type"] = "rigid"
    return Machine.from_dict(d, source=f"{machine.source}+rigid")


# --- the files ---------------------------------------------------------------------------------
@pytest.mark.parametrize("name", MACHINES)
def test_builtin_machine_shows_and_checks(name: str, tmp_path, capsys) -> None:
    m = load_machine(name)
    assert m.name == name and m.rated_payload > 0.0
    assert main(["machine", "show", name]) == 0
    out = capsys.readouterr().out
    assert f"hash {m.hash}" in out and "rated_payload" in out
    p = tmp_path / f"{name}.toml"
    p.write_text(builtin_text(name))
    assert main(["machine", "check", str(p)]) == 0
    assert load_machine(p).hash == m.hash


def test_the_compact_machine_is_another_class() -> None:
    ref, cmp_ = load_machine("reference"), load_machine("compact")
    assert (ref.rated_payload, cmp_.rated_payload) == (1500.0, 500.0)
    assert cmp_.total_mass < 0.5 * ref.total_mass
    assert cmp_.a3 < 0.8 * ref.a3 and cmp_.spec.loader.arm_cylinder.count == 2
    assert not cmp_.spec.front_axle.suspended and ref.spec.front_axle.suspended


# --- the twin on every built-in machine ------------------------------------------------------
@pytest.mark.parametrize("name", MACHINES)
@pytest.mark.parametrize("axle", ["as-built", "rigid"])
@pytest.mark.parametrize(("arm", "imp", "fraction"), [(-0.6, 0.0, 0.0), (0.3, 0.5, 1.0)])
def test_twin_settles_loads_sum_to_weight_com_is_mujocos(
    name: str, axle: str, arm: float, imp: float, fraction: float
) -> None:
    nominal = load_machine(name)
    if axle == "rigid":
        nominal = rigid(nominal)
    payload = fraction * nominal.rated_payload
    tw = Twin(
        nominal,
        "hold",
        seed=7,
        overrides={"initial_arm": arm, "initial_implement": imp, "payload": payload},
    )
    res = tw.run(1.0)
    last = res.df.iloc[-1]
    weight = (tw.machine.total_mass + payload) * G
    fz = sum(last[f"true_fz_{w}"] for w in WHEELS)
    # 0.1 % as the reference's statics test (the residual is the settling tyre oscillation)
    assert abs(fz - weight) / weight < 1e-3
    assert min(last[f"true_fz_{w}"] for w in WHEELS) > 0.0
    d = tw.data
    com_c = chassis_com_as_drawn(tw)  # the tyre slides and suspension as drawn
    if axle == "rigid":
        assert "axle_roll" not in tw.tm.qadr and "suspension" not in tw.tm.qadr
        rel = 0.0
    else:
        rel = float(d.qpos[tw.tm.qadr["axle_roll"]])
    # the same perturbed machine (tw.machine) in the library and in MuJoCo: 1 mm
    vc = vehicle_com(
        tw.machine,
        float(d.qpos[tw.layout.qpos_arm]),
        float(d.qpos[tw.layout.qpos_implement]),
        payload,
        tw.payload_point,
        axle_roll=rel,
    )
    assert np.max(np.abs(com_c - vc.com)) < 1e-3
    assert res.metadata["max_loop_error_m"] < 1e-4


@pytest.mark.parametrize("name", MACHINES)
def test_rigid_axle_static_loads_are_the_stability_models(name: str) -> None:
    """The twin's balance (static_support) and the stability's static_wheel_loads solve the
    same rigid-axle statics (tyre compatibility), and they differ from the floating axle's."""
    m = rigid(load_machine(name))
    vs = VehicleStability(m, compliance=False)
    s = {"pitch": 0.0, "roll": 0.0, "axle_roll": 0.05, "arm_angle": 0.2, "implement_angle": 0.3}
    pm = 0.8 * m.rated_payload
    n_stab = static_wheel_loads(vs, s, pm)
    vc = vehicle_com(m, 0.2, 0.3, pm, vs.payload_point)  # arm reading = chord angle (sign 1)
    fa = m.spec.front_axle
    n_twin = static_support(m, vc.com, vc.mass, np.array(fa.cog), fa.mass, np.array([0.0, 0.0, -G]))
    assert n_stab == pytest.approx([n_twin[w] for w in WHEELS], rel=1e-9)
    assert n_stab.sum() == pytest.approx(vc.mass * G, rel=1e-12)
    # compatibility: the tyre deflections lie on a plane (rectangular wheel layout: the twist
    # δ_fl − δ_fr − δ_rl + δ_rr vanishes)
    k = [getattr(m.spec.wheels, w).stiffness for w in WHEELS]
    dl = [n / kk for n, kk in zip(n_stab, k, strict=True)]
    assert abs(dl[0] - dl[1] - dl[2] + dl[3]) < 1e-9 * max(dl)


# --- the rigid axle's support polygon ------------------------------------------------------------
def test_rigid_axle_polygon_is_the_four_wheel_quadrilateral() -> None:
    osc = load_machine("reference")
    m = rigid(osc)
    for cls in (VehicleStability, FastVehicleStability):
        vs = cls(m, compliance=False)
        vo = cls(osc, compliance=False)
        for roll, axle_roll in ((0.0, 0.0), (0.05, -0.04), (-0.1, 0.12)):
            if cls is VehicleStability:
                poly = vs.polygon(roll, 0.02, axle_roll)
            else:
                vs.evaluate_one(0.02, roll, axle_roll, 0.1, 0.2, 300.0)
                poly = vs._fpoly
            assert poly.mode == "rigid"
            assert poly.vertex_names == ("fr", "fl", "rl", "rr")
            assert poly.edge_names == ("front", "left", "rear", "right")
        # the oscillating axle floats at the same attitude: a triangle
        if cls is VehicleStability:
            assert vo.polygon(0.0, 0.02, 0.0).mode == "floating"
    # the axle roll reading does not move a rigid axle's contacts
    vs = VehicleStability(m, compliance=False)
    c0, _ = vs.contacts_world(0.05, 0.0, 0.05)
    c1, _ = vs.contacts_world(0.05, 0.0, -0.1)
    assert np.array_equal(c0, c1)
    # the same quadrilateral as the oscillating axle on its stop
    contacts, pivot = VehicleStability(osc, compliance=False).contacts_world(0.0, 0.0, 0.0)
    a = support_polygon(contacts, pivot, "rigid")
    b = support_polygon(contacts, pivot, "left")
    assert np.array_equal(a.vertices_2d, b.vertices_2d) and a.mode == "rigid"
    assert support_polygon(contacts, pivot, "rigid", one_sided_stop=True).mode == "rigid"


@pytest.mark.parametrize("name", MACHINES)
def test_rigid_axle_compliant_tipping_is_finite_and_below_rigid(name: str) -> None:
    m = rigid(load_machine(name))
    tip = ComplianceModel(m).solve(0.0, 0.0, 0.0, 0.2, 0.3, 0.0)
    assert np.isfinite(tip.tipping_mass) and 0.0 < tip.tipping_mass <= tip.rigid
    assert tip.edge == "front"


# --- the machine file: rigid axle, optional suspension, twin settings -----------------------------
def _ref_without_suspension() -> str:
    text = builtin_text("reference")
    for line in ("suspension_stiffness = 6.0e5\n", "suspension_travel = 0.05\n"):
        assert line in text
        text = text.replace(line, "")
    return text


def test_axle_fields_by_type(tmp_path) -> None:
    m = parse_machine(_ref_without_suspension())
    assert not m.spec.front_axle.suspended
    text = _ref_without_suspension().replace('type = "oscillating"', 'type = "rigid"')
    with pytest.raises(MachineFileError) as ei:
        parse_machine(text)
    assert ei.value.field == "front_axle.roll_stop" and "rigid" in ei.value.detail
    text = text.replace("roll_stop = 0.15\n", "").replace("pivot = [2.73, 0.0, 0.72]\n", "")
    r = parse_machine(text)
    assert r.rigid_front_axle and r.spec.front_axle.pivot == (2.73, 0.0, 0.66)
    # no axle IMU on a rigid axle: the chassis IMU's timing at the axle
    i0 = text.index("[sensors.imu_axle]")
    i1 = text.index("[model]")
    r2 = parse_machine(text[:i0] + text[i1:])
    ia, ic = r2.spec.sensors.imu_axle, r2.spec.sensors.imu_chassis
    assert (ia.rate, ia.latency, ia.position) == (ic.rate, ic.latency, (2.73, 0.0, 0.66))
    with pytest.raises(MachineFileError) as ei:  # an oscillating axle needs it
        parse_machine(builtin_text("reference").replace("[sensors.imu_axle]", "[sensors.imu_x]"))
    assert ei.value.field == "sensors.imu_x"
    one = builtin_text("reference").replace("suspension_travel = 0.05\n", "")
    with pytest.raises(MachineFileError) as ei:
        parse_machine(one)
    assert ei.value.field == "front_axle.suspension_travel"


def test_twin_settings_are_outside_the_identity() -> None:
    ref = load_machine("reference")
    edited = builtin_text("reference").replace("line_loss = 1.25e10", "line_loss = 0.0")
    m = parse_machine(edited)
    assert m.twin.hydraulics.line_loss == 0.0 and m.hash == ref.hash
    # a machine file without [twin] gets the defaults: the reference's values (no harsh twin)
    bare = builtin_text("reference").split("# ====")[0]
    assert parse_machine(bare).twin == ref.twin.model_copy(update={"stress": None})
    w = ref.with_twin({"hydraulics": {"line_loss": 0.0}, "damping": {"arm_cylinder": 1.0}})
    assert w.hash == ref.hash and w.twin.hydraulics.line_loss == 0.0
    assert w.twin.damping.arm_cylinder == 1.0 and w.twin.hydraulics.max_flow == 2.0e-3
    with pytest.raises(MachineFileError) as ei:
        ref.with_twin({"hydraulics": {"max_flow": -1.0}})
    assert ei.value.field == "hydraulics.max_flow"
    # a description value changes the identity
    assert (
        parse_machine(edited.replace("rated_payload = 1500.0", "rated_payload = 1600.0")).hash
        != ref.hash
    )


@pytest.mark.parametrize(
    ("old", "new", "field", "needle"),
    [
        ("[twin.hydraulics]", "[hydraulics]", "hydraulics", "[hydraulics]"),
        ("span = 4.0e7\n", "span = 4.0e7\nnoise = 2.0e4\n", "sensors.pressure.noise", "noise ="),
        ("[twin.tolerances]", "[tolerances]", "tolerances", "[tolerances]"),
    ],
)
def test_a_moved_field_says_where_it_went(
    tmp_path, old: str, new: str, field: str, needle: str
) -> None:
    text = builtin_text("reference").replace(old, new)
    p = tmp_path / "old.toml"
    p.write_text(text)
    with pytest.raises(MachineFileError) as ei:
        load_machine(p)
    assert "twin setting" in ei.value.detail and f"'twin.{field}'" in ei.value.detail
    assert ei.value.field == field
    assert ei.value.line == next(
        i for i, line in enumerate(text.splitlines(), 1) if line.startswith(needle)
    )


# --- scenarios and estimators on every built-in machine ------------------------------------------
QUICK_S = 12.0
"""[s] of each scenario in the quick variant (the full runs: the report's command)."""


@pytest.mark.slow
@pytest.mark.parametrize("scenario", sorted(SCENARIOS))
def test_every_builtin_scenario_runs_on_the_compact(scenario: str) -> None:
    res = Twin("compact", scenario, seed=1).run(QUICK_S)
    df = res.df
    # a run stops early only where its scenario says so (a tyre lifting off)
    full = len(df) == round(QUICK_S / 1e-3)
    assert full or res.metadata["rear_liftoff_time"] is not None
    assert np.isfinite(df.to_numpy(float)).all()
    assert res.metadata["max_loop_error_m"] < 1e-4


@pytest.mark.parametrize("name", MACHINES)
@pytest.mark.parametrize("method", ["dynamic", "interpolation", "static"])
def test_estimators_weigh_on_every_builtin_machine(name: str, method: str) -> None:
    """Synthetic logs of each machine (its own geometry, perturbed, with noise and offsets):
    calibrated at 0 kg and/or the rated payload, the median estimate of a lift log at 60 % of
    the rated payload is within 2 % of the rated payload (measured: 1.3 % at worst)."""
    rated = load_machine(name).rated_payload
    kw = dict(machine=name, machine_seed=1, rate=500.0)
    lifts = dict(kw, duration=40.0, motion="lifts")
    if method == "dynamic":
        logs = [synthetic_log(payload=0.0, seed=1, duration=60.0, **kw)]
        known = [0.0]
    elif method == "interpolation":
        logs = [synthetic_log(payload=p, seed=s, **lifts) for p, s in ((0.0, 2), (rated, 3))]
        known = [0.0, rated]
    else:
        logs = [synthetic_log(payload=rated, seed=3, **lifts)]
        known = [rated]
    est = make_estimator(method, name).calibrate(logs, known)
    out = est.estimate(synthetic_log(payload=0.6 * rated, seed=4, **lifts))
    m = out["payload_mass"].to_numpy(float)
    ok = np.isfinite(m) & out["valid"].to_numpy(bool)
    assert ok.mean() > 0.5
    assert abs(np.median(m[ok]) - 0.6 * rated) < 0.02 * rated


@pytest.mark.slow
def test_stability_validation_runs_on_the_compact() -> None:
    """One tip test of the validation on the compact machine: the operator's tipping payload
    (the machine as weighed, compliance on) within 2 % of the twin's, as the reference's
    validation claims (measured on the compact: -0.4 %; -0.2 % and +0.1 % at the other level
    arm heights)."""
    r, _ = run_tip_case(TipCase(0.1, "level", 0.0), machine="compact")
    assert r.twin_tip is not None and r.twin_wheel in r.lifted
    assert abs(r.error()) < 0.02, r


def test_twin_settings_reach_the_log_and_the_reproduce_cache_key(tmp_path) -> None:
    """Outside the machine hash, the twin settings still name a log: in its metadata and in
    the reproductions' cache key (an edited [twin] never serves a stale cached log)."""
    from loadtwin.studies.reproduce.data import Run

    p = tmp_path / "m.toml"
    p.write_text(builtin_text("reference").replace("line_loss = 1.25e10", "line_loss = 0.0"))
    assert load_machine(p).hash == load_machine("reference").hash
    assert Run.make("hold", 0.0).key() != Run.make("hold", 0.0, machine=str(p)).key()
    meta = Twin(p, "hold", seed=0).run(0.01).metadata
    assert meta["machine_twin"]["hydraulics"]["line_loss"] == 0.0
