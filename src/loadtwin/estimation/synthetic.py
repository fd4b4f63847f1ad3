"""Synthetic sensor logs from the project's own rigid-body model, for unit tests and benchmarks.

**Not the twin.** These logs are made with the very model the dynamic estimator inverts
(regressor × π, pressures back-computed through the cylinder Jacobians), so they test the
plumbing — filters, alignment, identification, streaming — not the model's fidelity. The
twin (``loadtwin simulate``) is the reference for accuracy claims.

What they contain beyond the rigid model, each switchable (:class:`SyntheticSpec`):

* the machine *as built*: masses, COGs and inertias perturbed within the machine file's
  tolerances (seeded);
* the payload as a point mass at the machine's ``payload_point`` (not the implement's COG);
* per-cylinder viscous damping ``C_HC·v``, Coulomb seal friction, and a line loss ``k·Q·|Q|``
  between each chamber and its sensor port: the cap reading rises on inflow, the rod reading
  falls on outflow. C_HC and k are the machine file's harsh ones (``twin.stress``: Table 1's
  C_HC on the reference machine) where it has them, else its ``twin.damping`` and
  ``twin.hydraulics.line_loss``: these logs exercise the damping model on a machine that has
  damping (the fitted twin has none, :mod:`loadtwin.twin.variants`);
* the sensors of the machine file: rate (sample-and-hold), latency, noise, pressure zero
  offsets and quantization.

Every physical signal is a closed-form function of time (minimum-jerk joint trajectories), so
each sensor is evaluated exactly at its own (delayed, held) sampling instants.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np
import pandas as pd
from numpy.typing import NDArray

from loadtwin.dynamics import LoaderParameters, loader_regressor
from loadtwin.hydraulics import chamber_areas
from loadtwin.io.logs import Log
from loadtwin.io.schema import SENSOR_NAMES
from loadtwin.kinematics import cylinder_geometry, sensor_angles
from loadtwin.machine import Machine, load_machine

F64 = NDArray[np.float64]

__all__ = ["SyntheticSpec", "synthetic_log"]


@dataclass(frozen=True)
class SyntheticSpec:
    """What to simulate.

    Attributes:
        duration: [s]. rate: log rate [Hz]. payload: [kg]. seed: RNG seed of the run
            (motion, noise). machine_seed: RNG seed of the machine as built (perturbation,
            pressure-sensor zero offsets): logs of one machine share it.
        motion: ``"excite"`` (random moves of both joints, holds between), ``"lifts"``
            (repeated arm lifts and lowerings with the implement held at ``bucket_angle``) or
            ``"hold"`` (no motion).
        speed: Scale of the joint speeds (1 ≈ full lever: 0.12 m/s arm rod speed).
        bucket_angle: θ4 [rad] during lifts (default: mid-range).
        damping: Scale of the machine's cylinder damping C_HC [-].
        coulomb: Coulomb seal friction per cylinder [N].
        line_loss: Scale of the machine's line-loss coefficient [-].
        noise, offsets: Sensor noise and quantization; pressure zero offsets.
        latency: Sensor latencies and sample-and-hold at each sensor's rate.
        perturb: The machine as built differs from its drawing (within tolerances).
        payload_point: Payload COG in the implement frame [m] (default: the machine's).
        pitch_amplitude: Amplitude of a slow chassis pitch oscillation [rad].
    """

    duration: float = 60.0
    rate: float = 1000.0
    payload: float = 0.0
    seed: int = 0
    machine_seed: int = 0
    motion: str = "excite"
    speed: float = 1.0
    bucket_angle: float | None = None
    damping: float = 1.0
    coulomb: float = 800.0
    line_loss: float = 1.0
    noise: bool = True
    offsets: bool = True
    latency: bool = True
    perturb: bool = True
    payload_point: tuple[float, float] | None = None
    pitch_amplitude: float = 0.004


class _MinJerk:
    """Piecewise minimum-jerk trajectory through waypoints (times T, values X)."""

    def __init__(self, T: F64, X: F64) -> None:
        self.T, self.X = T, X

    def __call__(self, t: F64) -> tuple[F64, F64, F64]:
        k = np.clip(np.searchsorted(self.T, t, side="right") - 1, 0, self.T.size - 2)
        D = self.T[k + 1] - self.T[k]
        s = np.clip((t - self.T[k]) / D, 0.0, 1.0)
        dx = self.X[k + 1] - self.X[k]
        p = self.X[k] + dx * (10 * s**3 - 15 * s**4 + 6 * s**5)
        v = dx * (30 * s**2 - 60 * s**3 + 30 * s**4) / D
        a = dx * (60 * s - 180 * s**2 + 120 * s**3) / D**2
        return p, v, a


def _waypoints(
    rng: np.random.Generator,
    lo: float,
    hi: float,
    duration: float,
    wmax: float,
    start: float,
    hold: tuple[float, float],
) -> _MinJerk:
    T, X = [0.0], [start]
    while T[-1] < duration + 5.0:
        if rng.random() < 0.35:
            T.append(T[-1] + rng.uniform(*hold))
            X.append(X[-1])
        x = rng.uniform(lo, hi)
        d = max(1.875 * abs(x - X[-1]) / wmax, 0.4)
        T.append(T[-1] + d)
        X.append(x)
    return _MinJerk(np.array(T), np.array(X))


def _lifts(lo: float, hi: float, duration: float, wmax: float) -> _MinJerk:
    T, X = [0.0], [lo]
    d = 1.875 * (hi - lo) / wmax
    while T[-1] < duration + 5.0:
        for dt, x in ((2.0, lo), (d, hi), (2.0, hi), (d * 0.7, lo)):
            T.append(T[-1] + dt)
            X.append(x)
    return _MinJerk(np.array(T), np.array(X))


def _perturbed(machine: Machine, rng: np.random.Generator, on: bool) -> LoaderParameters:
    p = LoaderParameters.from_machine(machine)
    if not on:
        return p
    tol = machine.twin.tolerances
    n = rng.standard_normal(8)
    return LoaderParameters(
        m_arm=p.m_arm * (1 + tol.mass * n[0]),
        r3=p.r3 + tol.cog * n[1],
        alpha3=p.alpha3 + tol.cog * n[2] / p.r3,
        i_arm=p.i_arm * (1 + tol.inertia * n[3]),
        m_imp=p.m_imp * (1 + tol.mass * n[4]),
        r4=p.r4 + tol.cog * n[5],
        alpha4=p.alpha4 + tol.cog * n[6] / p.r4,
        i_imp=p.i_imp * (1 + tol.inertia * n[7]),
        a3=p.a3,
    )


def synthetic_log(
    spec: SyntheticSpec | None = None, machine: Machine | str = "reference", **overrides: object
) -> Log:
    """Make one synthetic log (see the module docstring). ``overrides`` replace spec fields."""
    spec = spec or SyntheticSpec()
    if overrides:
        spec = SyntheticSpec(**{**asdict(spec), **overrides})
    m = load_machine(machine)
    rng = np.random.default_rng(spec.seed)
    mrng = np.random.default_rng([spec.machine_seed, 7])
    ga, gi = cylinder_geometry(m, "arm"), cylinder_geometry(m, "implement")
    r3lo, r3hi = ga.angle_range()
    r4lo, r4hi = gi.angle_range()
    m3, m4 = 0.12 * (r3hi - r3lo), 0.12 * (r4hi - r4lo)
    w3 = 0.2 * spec.speed
    w4 = 0.35 * spec.speed
    if spec.motion == "excite":
        tr3 = _waypoints(
            rng, r3lo + m3, r3hi - m3, spec.duration, w3, 0.5 * (r3lo + r3hi), (0.5, 3.0)
        )
        tr4 = _waypoints(rng, r4lo + m4, r4hi - m4, spec.duration, w4, 0.0, (0.5, 3.0))
    elif spec.motion == "lifts":
        tr3 = _lifts(r3lo + m3, r3hi - m3, spec.duration, w3)
        b = 0.5 * (r4lo + r4hi) if spec.bucket_angle is None else spec.bucket_angle
        tr4 = _MinJerk(np.array([0.0, spec.duration + 10]), np.array([b, b]))
    elif spec.motion == "hold":
        mid = 0.5 * (r3lo + r3hi)
        tr3 = _MinJerk(np.array([0.0, spec.duration + 10]), np.array([mid, mid]))
        tr4 = _MinJerk(np.array([0.0, spec.duration + 10]), np.array([0.0, 0.0]))
    else:
        raise ValueError(f"unknown motion {spec.motion!r}")
    true = _perturbed(m, mrng, spec.perturb)
    offsets = mrng.uniform(-1.0, 1.0, 4)
    pp = m.spec.loader.implement.payload_point if spec.payload_point is None else spec.payload_point
    px, pz = float(pp[0]), float(pp[1])
    pi_true = true.pi() + spec.payload * np.array(
        [px * px + pz * pz, true.a3**2, px, pz, true.a3, 0.0]
    )
    ph = rng.uniform(0, 2 * math.pi)
    wp = 2 * math.pi * 0.13
    ac, ar = chamber_areas(m.arm_cylinder)
    ic, ir = chamber_areas(m.implement_cylinder)
    st, td = m.twin.stress, m.twin.damping
    c_arm, c_imp, k_ll = (
        (st.arm_cylinder, st.implement_cylinder, st.line_loss)
        if st is not None
        else (td.arm_cylinder, td.implement_cylinder, m.twin.hydraulics.line_loss)
    )
    k_ll *= spec.line_loss
    p0 = 5.0e5

    def physics(t: F64) -> dict[str, F64]:
        q3, v3, a3_ = tr3(t)
        q4, v4, a4 = tr4(t)
        pitch = spec.pitch_amplitude * np.sin(wp * t + ph)
        dp = spec.pitch_amplitude * wp * np.cos(wp * t + ph)
        ddp = -spec.pitch_amplitude * wp * wp * np.sin(wp * t + ph)
        q = np.stack([m.beta - pitch, q3, q4], -1)
        qd = np.stack([-dp, v3, v4], -1)
        qdd = np.stack([-ddp, a3_, a4], -1)
        tau = loader_regressor(q, qd, qdd, m.a2, m.a3, m.g) @ pi_true
        J3, J4 = ga.jacobian(q3), gi.jacobian(q4)
        f_arm = (tau[:, 0] + tau[:, 1]) / J3
        f_imp = tau[:, 0] / J4
        out = {
            "q": q,
            "qd": qd,
            "tau3": tau[:, 0] + tau[:, 1],
            "tau4": tau[:, 0],
            "f_arm": f_arm,
            "f_imp": f_imp,
            "pitch": pitch,
            "dpitch": dp,
        }
        for name, F, J, v, (a_c, a_r), C in (
            ("arm", f_arm, J3, v3, (ac, ar), c_arm),
            ("imp", f_imp, J4, v4, (ic, ir), c_imp),
        ):
            rv = J * v  # rod velocity [m/s]
            Fc = F + spec.damping * C * rv + spec.coulomb * np.tanh(rv / 0.002)
            p_cap = np.where(Fc >= 0, (Fc + a_r * p0) / a_c, p0)
            p_rod = np.where(Fc >= 0, p0, (a_c * p0 - Fc) / a_r)
            qc, qr = a_c * rv, a_r * rv  # cap inflow, rod outflow when extending [m³/s]
            out[f"p_{name}_cap"] = p_cap + k_ll * qc * np.abs(qc)
            out[f"p_{name}_rod"] = p_rod - k_ll * qr * np.abs(qr)
        return out

    n = round(spec.duration * spec.rate)
    t = np.arange(n) / spec.rate
    se = m.spec.sensors
    tn = m.twin.sensors

    def sample_times(rate: float, latency: float) -> tuple[F64, NDArray[np.int64]]:
        if not spec.latency:
            return t, np.arange(n)
        k = np.floor(t * rate + 1e-9).astype(np.int64)
        return k / rate - latency, k

    def noise(k: NDArray[np.int64], sd: float) -> F64:
        if not spec.noise or sd == 0:
            return np.zeros(k.size)
        u, inv = np.unique(k, return_inverse=True)
        return rng.normal(0.0, sd, u.size)[inv]

    cols: dict[str, F64] = {"t": t}
    ts, k = sample_times(se.arm_angle.rate, se.arm_angle.latency)
    ph_a = physics(ts)
    _, arm_read, _ = sensor_angles(m, ph_a["q"])
    cols["arm_angle"] = arm_read + noise(k, tn.arm_angle.noise)
    ts, k = sample_times(se.implement_angle.rate, se.implement_angle.latency)
    _, _, imp_read = sensor_angles(m, physics(ts)["q"])
    cols["implement_angle"] = imp_read + noise(k, tn.implement_angle.noise)
    imu = tn.imu_chassis
    ts, k = sample_times(se.imu_chassis.rate, se.imu_chassis.latency)
    ph_i = physics(ts)
    cols["pitch"] = ph_i["pitch"] + noise(k, imu.angle_noise)
    cols["roll"] = noise(k, imu.angle_noise)
    cols["axle_roll"] = noise(k, tn.imu_axle.angle_noise)
    cols["acc_x"] = -m.g * np.sin(ph_i["pitch"]) + noise(k, imu.acc_noise)
    cols["acc_y"] = noise(k, imu.acc_noise)
    cols["acc_z"] = m.g * np.cos(ph_i["pitch"]) + noise(k, imu.acc_noise)
    cols["gyro_x"] = noise(k, imu.gyro_noise)
    cols["gyro_y"] = ph_i["dpitch"] + noise(k, imu.gyro_noise)
    cols["gyro_z"] = noise(k, imu.gyro_noise)
    ps = se.pressure
    ts, k = sample_times(ps.rate, ps.latency)
    ph_p = physics(ts)
    for j, c in enumerate(("p_arm_cap", "p_arm_rod", "p_imp_cap", "p_imp_rod")):
        off = offsets[j] * tn.pressure.offset_max if spec.offsets else 0.0
        v = ph_p[c] + off + noise(k, tn.pressure.noise)
        res = tn.pressure.resolution
        if spec.noise and res > 0:
            v = np.round(v / res) * res
        cols[c] = v
    ph_t = physics(t)
    truth = {
        "true_payload_mass": np.full(n, float(spec.payload)),
        "true_theta2": ph_t["q"][:, 0],
        "true_theta3": ph_t["q"][:, 1],
        "true_theta4": ph_t["q"][:, 2],
        "true_pitch": ph_t["pitch"],
        "true_roll": np.zeros(n),
        "true_f_arm": ph_t["f_arm"],
        "true_f_imp": ph_t["f_imp"],
        "true_tau_arm": ph_t["tau3"],
        "true_tau_imp": ph_t["tau4"],
    }
    df = pd.DataFrame({"t": t, **{c: cols[c] for c in SENSOR_NAMES}, **truth})
    meta = {
        "loadtwin_schema": 1,
        "machine_name": m.name,
        "machine_hash": m.hash,
        "source": "synthetic",
        "synthetic": {**asdict(spec), "payload_point": [px, pz]},
    }
    return Log(df=df, metadata=meta)
