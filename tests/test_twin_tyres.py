"""The twin's progressive tyres (issue 17 item 3): a load-deflection curve of the tyre's class,
contact-patch compliance along x and y, the rest state found by MuJoCo settling, not by the
stability model's equilibrium; the harsh twin keeps the first twin's linear tyres."""

from __future__ import annotations

import math

import numpy as np
import pytest

from loadtwin.machine import load_machine
from loadtwin.twin import Twin
from loadtwin.twin.mjcf import WHEELS
from loadtwin.twin.tyres import TyreLaw
from loadtwin.twin.variants import twin_machine


def progressive(name: str):
    """The built-in machine on its progressive tyres (the ``tyres`` twin)."""
    m = twin_machine(load_machine(name), "tyres")
    assert m.twin.tyres.model == "progressive" and m.hash == load_machine(name).hash
    return m


G = 9.81


def test_the_curve_passes_its_rated_point_and_its_stiffness_is_its_derivative() -> None:
    m = progressive("reference")
    tw = Twin(m, "hold", seed=1)
    law = tw.tm.tyres
    assert isinstance(law, TyreLaw)
    for i, n in enumerate(WHEELS):
        t = m.twin.tyres.front if n[0] == "f" else m.twin.tyres.rear
        assert law.force(t.deflection_rated, i) == pytest.approx(t.load_rated, rel=1e-12)
        assert law.d0[i] == pytest.approx(t.free_radius - getattr(m.spec.wheels, n).radius)
        # off the ground the tyre holds its hanging wheel at the free radius (rated secant)
        assert law.force(-0.01, i) == pytest.approx(-0.01 * t.load_rated / t.deflection_rated)
        for d in (0.01, 0.04, 0.08):
            h = 1e-7
            fd = (law.force(d + h, i) - law.force(d - h, i)) / (2 * h)
            assert law.stiffness(d, i) == pytest.approx(fd, rel=1e-6)
        # progressive: stiffer with load
        assert law.stiffness(0.08, i) > law.stiffness(0.04, i) > law.stiffness(0.01, i)


@pytest.mark.parametrize("machine", ["reference", "compact"])
def test_the_twin_settles_on_its_tyres_not_on_the_stability_model(machine: str) -> None:
    """Right after the settle the chassis is at rest on its tyres: each contact carries its
    tyre's radial force plus the wheel body's weight, the contacts the whole weight. The rest is
    not the drawing pose the stability model balances: the chassis has pitched (the loads
    themselves are statics, the same within about 1 % on the oscillating axle)."""
    m = progressive(machine)
    tw = Twin(m, "hold", seed=2)
    res = tw.run(0.05)
    last = res.df.iloc[-1]
    d, law, tm = tw.data, tw.tm.tyres, tw.tm
    base = [tm.dadr["chassis"] + k for k in range(6)]
    tyre_dofs = [tm.dadr[f"tyre_{n}{a}"] for n in WHEELS for a in ("", "_x", "_y")]
    assert float(np.max(np.abs(d.qvel[base + tyre_dofs]))) < 5e-3  # at rest [m/s, rad/s]
    fz = {n: float(last[f"true_fz_{n}"]) for n in WHEELS}
    weight = (tw.machine.total_mass + tw.payload_mass) * G
    assert sum(fz.values()) == pytest.approx(weight, rel=2e-3)
    defl = law.deflections(d.qpos)
    for i, n in enumerate(WHEELS):
        m_w = float(tw.model.body_mass[tm.ids[f"wheel_{n}"]])
        # the wheel body hangs under the tyre spring: contact = spring + wheel weight (chassis
        # pitch below 0.02 rad: cos within 2e-4)
        assert fz[n] == pytest.approx(law.force(defl[i], i) + m_w * G, rel=5e-3), n
    drawing = tm.static["wheel_loads"]  # the stability model's equilibrium
    gap = max(abs(fz[n] - drawing[n]) / drawing[n] for n in WHEELS)
    pitch = float(res.df["true_pitch"].iloc[0])
    print(f"{machine}: settled pitch {pitch:.4f} rad, largest load gap {100 * gap:.1f} %")
    assert abs(pitch) > 1e-3  # the drawing pose would be 0 (the stress twin: < 1e-4, below)


def test_the_contact_patch_yields_along_the_slope() -> None:
    """On a 10° side slope the tyre joints carry the weight above them, the lateral slides its
    downhill part: the forces of the twelve tyre joints on their parents (world frame, along
    each joint's axis) balance the weight above them, and the lateral springs alone carry the
    downhill component to within the chassis' extra roll on its tyres (< 10 %)."""
    roll = math.radians(10.0)
    tw = Twin(progressive("reference"), "hold", seed=3, overrides={"slope_roll": roll})
    tw.run(0.05)
    m, d, tm = tw.machine, tw.data, tw.tm
    law = tm.tyres
    defl = law.deflections(d.qpos)
    total = np.zeros(3)
    lateral = np.zeros(3)
    jid = {j: tw.model.dof_jntid[tm.dadr[j]] for j in tm.dadr}
    for i, n in enumerate(WHEELS):
        t = m.twin.tyres.front if n[0] == "f" else m.twin.tyres.rear
        f_y = (
            t.lateral_stiffness
            * float(d.qpos[tm.qadr[f"tyre_{n}_y"]])
            * d.xaxis[jid[f"tyre_{n}_y"]]
        )
        total += f_y + law.force(defl[i], i) * d.xaxis[jid[f"tyre_{n}"]]
        total += (
            t.longitudinal_stiffness
            * float(d.qpos[tm.qadr[f"tyre_{n}_x"]])
            * d.xaxis[jid[f"tyre_{n}_x"]]
        )
        lateral += f_y
    wheels = sum(float(tw.model.body_mass[tm.ids[f"wheel_{n}"]]) for n in WHEELS)
    w_above = (m.total_mass + tw.payload_mass - wheels) * G
    np.testing.assert_allclose(total, [0.0, 0.0, w_above], atol=2e-3 * w_above)
    downhill = float(np.linalg.norm(lateral))
    assert downhill == pytest.approx(w_above * math.sin(roll), rel=0.1)


def test_the_default_and_stress_twins_keep_the_first_twins_linear_tyres() -> None:
    assert load_machine("reference").twin.tyres.model == "linear"  # progressive: opt-in
    m = twin_machine(load_machine("reference"), "stress")
    assert m.twin.tyres.model == "linear"
    tw = Twin(m, "hold", seed=1)
    assert tw.tm.tyres is None and "tyre_fl_x" not in tw.tm.qadr
    res = tw.run(0.2)
    # balanced at the drawing pose, as before: no pitch at rest
    assert abs(float(res.df["true_pitch"].iloc[0])) < 1e-4


def test_a_rear_wheel_landing_on_the_progressive_tyres_keeps_the_loops_closed() -> None:
    """The case that diverged with 20 line-search iterations: the reference as built 1 with
    1500 kg in the work cycle lifts its rear wheels while the implement curls; they land at
    2.63 s, and the Newton solver's line search ran out there (the next step gave the arm's
    rod 41 m/s and opened the loop by 121 mm). With :data:`~loadtwin.twin.mjcf.LS_ITERATIONS`
    the loops stay closed to micrometres, as in every other run."""
    tw = Twin(progressive("reference"), "work-cycle", payload=1500.0, seed=1)
    df = tw.run(3.5).df
    assert df["t"].iloc[-1] == pytest.approx(3.499)
    rear = df[["true_fz_rl", "true_fz_rr"]].to_numpy(float).sum(axis=1)
    lifted = np.flatnonzero(rear < 1.0)
    assert lifted.size and df["t"].iloc[lifted[-1]] < 2.7  # the rear wheels lifted and landed
    assert max(tw.max_loop_error) < 2e-5  # [m]; 121 mm before (the divergence check: 5 mm)
