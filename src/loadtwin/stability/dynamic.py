"""Force-Angle stability with the loader's inertial forces and the chassis acceleration.

The static margins (:func:`loadtwin.stability.assess`) assume the machine at rest: the only
force on the COG is its weight. The Force-Angle measure of Papadopoulos & Rey (1996;
:func:`loadtwin.stability.force_angle`) takes instead the net force ``f_r`` and moment ``n_r``
on the COG *excluding the support reactions*. Per sample of a log:

* **Chassis.** The chassis IMU gives the specific force ``f = R_Cᵀ(a − g)`` [m/s²] (chassis
  frame; ``+9.81`` up at rest). Treating every part as moving with the chassis, gravity plus the
  inertial force of the whole machine is ``M·(g − a) = −M·R·f``: the accelerometer gives gravity
  and the chassis acceleration at once (and, on a slope, the gravity direction independently of
  the IMU's angle estimate).
* **Loader.** On top of that, each loader body ``i`` (arm, implement, payload) accelerates
  relative to the chassis by ``a_i``: from the arm chord angle ``φ`` and the implement's
  absolute angle ``ψ = φ + θ4`` differentiated by the estimators' state filter
  (:class:`loadtwin.signals.StateFilter`, 4th order by default: a low-pass section,
  then a 2nd-order section with exact derivative outputs, so ``θ̈`` rolls off above the
  cut-off instead of passing the camera's angle noise), ``a_P = a_O + ψ̈·J·(P − O) −
  ψ̇²·(P − O)`` for a point ``P`` of a body turning about ``O`` (``J`` the +90° rotation in
  the loader plane; ``O`` = arm pivot for the arm, implement pivot for the implement and
  payload). Their inertial forces ``−m_i·a_i`` add to ``f_r``; their moments about the COG,
  ``−(p_i − c) × m_i·a_i − I_i·α_i``, make ``n_r`` (the chassis part adds no moment about the
  COG, since ``Σ m_i (p_i − c) = 0``).

Left out (small, documented): the cylinders' inertia (20 kg against 1.6 t of loader), the
Coriolis and centripetal terms of the chassis rotation and the IMU's offset from the COG (the
chassis turns by a few mrad/s while it stands), the payload's own rotational inertia about its
COG unless given. The angles go through the state filter, whose extra low-pass section exists
so that their *derivatives* roll off; the specific force is not differentiated, so it goes
through the state section's position output alone (``acc_order = 2``, the same damping) at
its own cut-off (:data:`ACC_CUTOFF_HZ`): the loader's inertial terms are delayed by the
angles' filter's ``order·ζ/ω``, the chassis term (gravity and the chassis acceleration, what
a braking or a turn changes) by ``2·ζ/ω_acc`` (:attr:`DynamicStability.acc_delay`), a small
part of the angles' delay at the default cut-offs.

With the machine at rest (``f = R_Cᵀ·(0, 0, g)``, no loader motion) the result is the static
Force-Angle: ``θ_i = 0`` exactly where the static margin of edge ``i`` is 0.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from loadtwin.dynamics.com import attitude_matrix, vehicle_com
from loadtwin.kinematics.angles import arm_phi_from_reading, theta4_from_reading
from loadtwin.kinematics.forward import loader_points
from loadtwin.signals import RiseLead, StateFilter, biquad_step, ffill
from loadtwin.stability._common import edge_name_of
from loadtwin.stability.force_angle import force_angle
from loadtwin.stability.vehicle import VehicleStability, attitude_groups

F64 = NDArray[np.float64]

ACC_COLUMNS = ("acc_x", "acc_y", "acc_z")
HORIZON_S = 0.5
"""[s] how far ahead :class:`DynamicStream` predicts the dynamic load ratio (its rise over
the last half second extrapolated): the warning time the operator's status must give before
a wheel lifts (the goal of the driving validation, ``docs/driving.md``; *assumed* as the
time an operator needs to react, not taken from a standard)."""
ACC_CUTOFF_HZ = 5.0
"""[Hz] the cut-off of the IMU specific force's filter in the dynamic measure (at most a
fifth of the sample rate). The specific force is not differentiated, so it needs no more
low-pass than the engine's and the ground's vibration calls for, and its delay ``2·ζ/ω`` is
what a braking's warning loses. Chosen on ``docs/driving.md``'s runs (its table of cut-offs
and their delays, measured once) as the lowest cut-off tried that warns every braking tipping
run 0.5 s ahead, and no higher, since the twin has no engine vibration or rough ground to
weigh the noise against: *assumed*. A second-order critically damped section passes a
vibration at ``f`` with the gain ``1/(1 + (f/f_c)²)``: an engine's tens of Hz are damped, a
chassis bouncing on its tyres at a few Hz passes nearly whole (driving.md)."""
RATE_FLOOR = 1e-9
"""[1/s] a restoring moment falling by less than this fraction of itself per second holds (the
round-off of a machine at rest)."""
UNASSESSED: dict[str, Any] = {
    "fa_min_theta": np.nan,
    "fa_edge": "",
    "fa_static_min_theta": np.nan,
    "time_to_tip_s": np.nan,
    "fa_tipping_mass": np.nan,
    "fa_load_ratio": np.nan,
    "fa_margin": np.nan,
    "fa_load_ratio_predicted": np.nan,
}
""":meth:`DynamicStream.evaluate`'s outputs where a sample is not assessed."""


@dataclass(frozen=True)
class LoaderMotion:
    """Filtered loader motion per sample (chassis frame, loader plane).

    Attributes:
        phi, phi_dot, phi_ddot: Arm chord angle [rad], rate [rad/s], acceleration [rad/s²].
        psi, psi_dot, psi_ddot: Implement absolute angle ``φ + θ4`` likewise.
        acc_arm, acc_implement, acc_payload: Accelerations (N, 2) (x, z) [m/s²] of the arm COG,
            the implement COG and the payload point relative to the chassis.
    """

    phi: F64
    phi_dot: F64
    phi_ddot: F64
    psi: F64
    psi_dot: F64
    psi_ddot: F64
    acc_arm: F64
    acc_implement: F64
    acc_payload: F64


def _states(filt: StateFilter, x: F64) -> tuple[F64, F64, F64]:
    """(position, velocity, acceleration) of one signal through the state filter (its
    pre-filter sections, then the state section). NaN samples hold the last finite value
    (:func:`ffill`); before the first one, the first is used.
    """
    good = np.flatnonzero(np.isfinite(x))
    if good.size == 0:
        nan = np.full(x.shape, np.nan)
        return nan, nan.copy(), nan.copy()
    start = int(good[0])
    y = ffill(x, start)
    y[:start] = y[start]
    pre, (p, v, a) = filt.sections()
    for sec in pre:
        y = sec.batch(y)
    return p.batch(y), v.batch(y), a.batch(y)


def _point_acc(rel: F64, w: F64, e: F64) -> F64:
    """Acceleration [m/s²] of a point at ``rel`` (N, 2) from a pivot turning at ``w``, ``e``."""
    perp = np.stack([-rel[:, 1], rel[:, 0]], axis=-1)
    return e[:, None] * perp - (w * w)[:, None] * rel


def loader_motion(
    machine: Any,
    arm_angle: ArrayLike,
    implement_angle: ArrayLike,
    dt: float,
    payload_point: ArrayLike | None = None,
    *,
    cutoff_hz: float = 1.5,
    zeta: float = 1.0,
    order: int = 4,
) -> LoaderMotion:
    """Filter the loader angles and give the body accelerations relative to the chassis.

    Args:
        machine: The (nominal) machine.
        arm_angle, implement_angle: Sensor readings (N,) [rad] (NaN held from the last value).
        dt: Sample period [s].
        payload_point: Payload COG in the implement frame (x, z) [m]; default the machine's.
        cutoff_hz, zeta, order: The state filter (the estimators' defaults).
    """
    filt = StateFilter(cutoff_hz, zeta, dt, order)
    phi_raw = arm_phi_from_reading(machine, np.asarray(arm_angle, float))
    psi_raw = phi_raw + theta4_from_reading(machine, np.asarray(implement_angle, float))
    phi, w3, e3 = _states(filt, phi_raw)
    psi, w4, e4 = _states(filt, psi_raw)
    return _motion(machine, phi, w3, e3, psi, w4, e4, payload_point)


def _motion(
    machine: Any,
    phi: F64,
    w3: F64,
    e3: F64,
    psi: F64,
    w4: F64,
    e4: F64,
    payload_point: ArrayLike | None,
) -> LoaderMotion:
    """:class:`LoaderMotion` from the filtered angles and their derivatives (N,)."""
    pts = loader_points(machine, phi, psi - phi, payload_point)
    A = np.asarray(machine.arm_pivot, float)
    B = pts["implement_pivot"]
    a_B = _point_acc(B - A, w3, e3)
    return LoaderMotion(
        phi=phi,
        phi_dot=w3,
        phi_ddot=e3,
        psi=psi,
        psi_dot=w4,
        psi_ddot=e4,
        acc_arm=_point_acc(pts["arm_cog"] - A, w3, e3),
        acc_implement=a_B + _point_acc(pts["implement_cog"] - B, w4, e4),
        acc_payload=a_B + _point_acc(pts["payload"] - B, w4, e4),
    )


@dataclass(frozen=True)
class TippingAxes:
    """The tip-over axes of the Force-Angle while the machine moves (duck-typed for
    :func:`loadtwin.stability.force_angle`: a point and a unit direction per axis).

    Attributes:
        vertices_3d: (K, 3) a point of each axis [m], world frame.
        axes_3d: (K, 3) unit axis directions [-] (the polygon's counter-clockwise sense).
        edge_names: The axes' names.
        gravity: (3,) unit gravity direction [-], the polygon's.
    """

    vertices_3d: F64
    axes_3d: F64
    edge_names: tuple[str, ...]
    gravity: F64


def tipping_axes(vs: VehicleStability, roll: float, pitch: float, axle_roll: float) -> Any:
    """The support polygon's edges as tip-over axes under forces that are not weight alone.

    With the front axle floating (the polygon's ``floating`` mode), the axle passes the
    chassis its lateral force at the pin, not at the ground, and it is rigid in pitch
    (``loadtwin.stability.polygon``). So:

    * the two edges through the pivot point (``front-left``, ``front-right``: a roll-over)
      run from a rear contact to the **pin**, the point of the pivot axis above the front
      contact line: the chassis turns about that line with the front wheels rolling (a turn
      about a line through the pin needs, besides the hinge's own rotation, only a yaw and a
      pitch of the axle about the pin, which move both front contacts along the wheels'
      rolling direction; exact with the chassis unpitched, since pitched the point is kept
      straight above the apex, ``h·sin(pitch)`` off the pin's axis);
    * a **front** axis through the two front contacts (``fr`` → ``fl``), the forward tip-over
      of the axle rigid in pitch, which the triangle meets only at its apex.

    For weight alone both give the static polygon's tipping condition: the axes' front point
    is straight above the pivot point along gravity, at the height where the pin's axis meets
    the plane of the front contact line and gravity, so each axis lies in one plane with
    gravity and the polygon's edge, and the front axis bounds the triangle only at its apex.
    A lateral or a longitudinal force is where they differ (the lateral force's height above
    the axis, the braking's moment about the front contact line). With the axle on a stop or
    rigid, the polygon's edges (the wheel contacts) are returned unchanged.

    Returns:
        The polygon itself (not floating) or a :class:`TippingAxes`.
    """
    poly = vs.polygon(roll, pitch, axle_roll)
    if poly.mode != "floating":
        return poly
    contacts, pivot = vs.contacts_world(roll, pitch, axle_roll)
    x_c = attitude_matrix(roll, pitch)[:, 0]  # the pin's axis: the chassis x axis, world
    apex = poly.vertices_3d[0]
    fl, fr = contacts[0], contacts[1]
    # the pin's axis meets the plane of the front contact line and gravity at ``hit``; the
    # axes' front point is straight above the apex (along −ĝ) at that height
    up = -poly.gravity
    n = np.cross(up, fr - fl)
    hit = pivot + float(n @ (apex - pivot)) / float(n @ x_c) * x_c
    pin = apex + float((hit - apex) @ up) * up
    v3 = np.array((pin, poly.vertices_3d[1], poly.vertices_3d[2], fr))
    ends = np.array((poly.vertices_3d[1], poly.vertices_3d[2], pin, fl))
    ax = ends - v3
    ax /= np.sqrt((ax * ax).sum(axis=1))[:, None]
    return TippingAxes(v3, ax, (*poly.edge_names, "front"), poly.gravity)


def _lift(xz: F64) -> F64:
    return np.stack([xz[..., 0], np.zeros(xz.shape[:-1]), xz[..., 1]], axis=-1)


class DynamicStability:
    """Force-Angle per sample with the chassis acceleration and the loader's inertial forces.

    Args:
        stability: The static assessment (machine, payload point) whose polygons and COG are
            used.
        cutoff_hz, zeta, order: State filter of the angle derivatives and of the IMU specific
            force (:class:`~loadtwin.signals.StateFilter`).
        payload_inertia: Payload principal moment about the y axis per kg [m²] (a heap in a
            bucket ≈ 0.04); 0 treats the payload as a point mass.
        acc_order: Order of the specific force's filter (2, 4 or 6; the same damping as the
            angles'): 2 by default, the position output of the state section alone, since the
            specific force is not differentiated (module docstring).
        acc_cutoff_hz: The specific force filter's cut-off [Hz] (:data:`ACC_CUTOFF_HZ`; None:
            the angles' ``cutoff_hz``), at most a fifth of the sample rate (lower it is taken
            as that).
    """

    def __init__(
        self,
        stability: VehicleStability,
        *,
        cutoff_hz: float = 1.5,
        zeta: float = 1.0,
        order: int = 4,
        payload_inertia: float = 0.0,
        acc_order: int = 2,
        acc_cutoff_hz: float | None = ACC_CUTOFF_HZ,
    ) -> None:
        if acc_order not in (2, 4, 6):
            raise ValueError(f"filter order must be 2, 4 or 6, not {acc_order}")
        self.vs = stability
        self.cutoff_hz = cutoff_hz
        self.zeta = zeta
        self.order = order
        self.payload_inertia = payload_inertia
        self.acc_order = int(acc_order)
        self.acc_cutoff_hz = float(cutoff_hz if acc_cutoff_hz is None else acc_cutoff_hz)
        if not (math.isfinite(self.acc_cutoff_hz) and self.acc_cutoff_hz > 0.0):
            raise ValueError(f"acc_cutoff_hz must be finite and > 0, got {acc_cutoff_hz}")
        self.mass_no_payload = vehicle_com(stability.machine, 0.0, 0.0).mass_no_payload  # [kg]

    @property
    def acc_delay(self) -> float:
        """[s] the specific force's low-frequency delay ``acc_order·ζ/ω_acc`` (at a sample
        rate of at least five times :attr:`acc_cutoff_hz`)."""
        return self.acc_order * self.zeta / (2.0 * math.pi * self.acc_cutoff_hz)

    def acc_filter(self, dt: float) -> StateFilter:
        """The specific force's filter for samples every ``dt`` [s]: :attr:`acc_cutoff_hz`,
        at most a fifth of the sample rate."""
        return StateFilter(min(self.acc_cutoff_hz, 0.2 / dt), self.zeta, dt, self.acc_order)

    def loads(
        self, df: Any, payload_mass: ArrayLike, cog_chassis: F64, dt: float
    ) -> tuple[F64, F64, F64]:
        """Net force [N] and moment about the COG [N·m] excluding support reactions.

        Args:
            df: The log (``acc_*``, ``arm_angle``, ``implement_angle``).
            payload_mass: (N,) [kg]. cog_chassis: (N, 3) whole-vehicle COG, chassis frame [m].
            dt: Sample period [s].

        Returns:
            ``(force, moment, specific_force)`` in the chassis frame, each (N, 3).
        """
        m = self.vs.machine
        n = len(df)
        pm = np.broadcast_to(np.asarray(payload_mass, float), (n,))
        pm = np.where(np.isfinite(pm), pm, 0.0)
        mot = loader_motion(
            m,
            df["arm_angle"].to_numpy(float),
            df["implement_angle"].to_numpy(float),
            dt,
            self.vs.payload_point,
            cutoff_hz=self.cutoff_hz,
            zeta=self.zeta,
            order=self.order,
        )
        filt = self.acc_filter(dt)
        spec = np.stack([_states(filt, df[c].to_numpy(float))[0] for c in ACC_COLUMNS], axis=-1)
        force, moment = self._net(pm, mot, spec, cog_chassis)
        return force, moment, spec

    def _net(self, pm: F64, mot: LoaderMotion, spec: F64, cog_chassis: F64) -> tuple[F64, F64]:
        """:meth:`loads` from the filtered motion and specific force (N samples)."""
        m = self.vs.machine
        ld = m.spec.loader
        n = len(pm)
        M = self.mass_no_payload + pm  # [kg]
        pts = loader_points(m, mot.phi, mot.psi - mot.phi, self.vs.payload_point)
        bodies = (
            (np.full(n, ld.arm.mass), pts["arm_cog"], mot.acc_arm),
            (np.full(n, ld.implement.mass), pts["implement_cog"], mot.acc_implement),
            (pm, pts["payload"], mot.acc_payload),
        )
        force = -M[:, None] * spec  # gravity + chassis inertia [N]
        moment = np.zeros((n, 3))
        for mi, p, a in bodies:
            f_i = -mi[:, None] * _lift(a)  # inertial force [N]
            force = force + f_i
            moment = moment + np.cross(_lift(p) - cog_chassis, f_i)
        # −I·α: the loader angles turn about −y, so α = −q̈·ŷ and −I·α = +I·q̈·ŷ.
        moment[:, 1] += ld.arm.inertia * mot.phi_ddot
        moment[:, 1] += (ld.implement.inertia + self.payload_inertia * pm) * mot.psi_ddot
        return force, moment

    def evaluate_log(
        self, df: Any, payload_mass: ArrayLike, static: dict[str, NDArray[Any]] | None = None
    ) -> dict[str, NDArray[Any]]:
        """Per-sample Force-Angle over a log.

        Args:
            df: The log (pandas DataFrame with the schema's columns).
            payload_mass: (N,) or scalar [kg] (NaN: not assessed).
            static: The result of ``stability.evaluate_log(df, payload_mass)`` if already
                computed (its world COG is reused).

        Returns:
            ``fa_min_theta`` [rad], ``fa_edge`` (str, its edge), ``fa_min_beta`` [N·m] (the
            paper's β: θ weighted by the restoring moment), ``fa_theta_<edge>`` [rad] per
            edge, ``force_x/y/z`` [N] (world), and ``fa_static_min_theta`` [rad] (gravity
            only, for comparison).
        """
        n = len(df)
        pm = np.broadcast_to(np.asarray(payload_mass, float), (n,))
        if static is None:
            static = self.vs.evaluate_log(df, pm)
        t = df["t"].to_numpy(float)
        dt = float(np.median(np.diff(t))) if n > 1 else 1e-3
        att = df[["roll", "pitch", "axle_roll"]].to_numpy(float)
        cog_w = np.stack([static[c] for c in ("cog_x", "cog_y", "cog_z")], axis=-1)
        R = attitude_matrix(att[:, 0], att[:, 1])  # (N, 3, 3), NaN where the attitude is
        cog_c = np.einsum("nji,nj->ni", R, cog_w)  # Rᵀ·c
        force_c, moment_c, _ = self.loads(df, pm, cog_c, dt)
        force_w = np.einsum("nij,nj->ni", R, force_c)
        moment_w = np.einsum("nij,nj->ni", R, moment_c)
        g = self.vs.machine.spec.model.gravity
        out: dict[str, NDArray[Any]] = {
            "fa_min_theta": np.full(n, np.nan),
            "fa_min_beta": np.full(n, np.nan),
            "fa_static_min_theta": np.full(n, np.nan),
            "force_x": force_w[:, 0],
            "force_y": force_w[:, 1],
            "force_z": force_w[:, 2],
        }
        out["fa_edge"] = np.full(n, "", dtype=object)
        ok = (
            np.isfinite(cog_w).all(axis=1)
            & np.isfinite(force_w).all(axis=1)
            & np.isfinite(moment_w).all(axis=1)
        )
        for rows in attitude_groups(att, ok):
            r, p, ax = att[rows[0]]
            poly = tipping_axes(self.vs, r, p, ax)
            fa = force_angle(poly, cog_w[rows], force_w[rows], moment_w[rows])
            out["fa_min_theta"][rows] = fa.min_theta
            out["fa_min_beta"][rows] = fa.min_beta
            out["fa_edge"][rows] = edge_name_of(poly.edge_names, fa.critical_index_angle)
            weight = ((self.mass_no_payload + pm[rows]) * g)[:, None] * poly.gravity[None, :]
            out["fa_static_min_theta"][rows] = force_angle(poly, cog_w[rows], weight).min_theta
            for k, name in enumerate(poly.edge_names):
                col = f"fa_theta_{name}"
                if col not in out:
                    out[col] = np.full(n, np.nan)
                out[col][rows] = fa.theta[:, k]
        return out

    def stream(
        self, dt: float, trend_s: float = 0.5, every: int = 1, horizon_s: float = 0.0
    ) -> DynamicStream:
        """A streaming form of :meth:`evaluate_log` for samples every ``dt`` [s]
        (:class:`DynamicStream`); ``trend_s``: the window of its time-to-tip trend [s];
        ``every``: samples per evaluation (the trend counts evaluations); ``horizon_s``: how
        far ahead the dynamic load ratio is predicted [s]."""
        return DynamicStream(self, dt, trend_s, every, horizon_s)


def tipping_payload(s_empty: F64, s_ref: F64, m_ref: float) -> float:
    """The payload [kg] at which the first restoring moment reaches zero, from the restoring
    moments ``s_empty`` with no payload and ``s_ref`` with ``m_ref`` [kg] (each edge's moment
    is linear in the payload); 0 where the machine tips without one, inf where no payload
    tips it."""
    if np.any(s_empty <= 0.0):
        return 0.0
    k = (s_ref - s_empty) / m_ref  # [N·m/kg] < 0: the payload tips the machine over the edge
    with np.errstate(divide="ignore"):
        m = np.where(k < 0.0, s_empty / np.maximum(-k, 1e-300), np.inf)
    return float(np.min(m))


class DynamicStream:
    """:meth:`DynamicStability.evaluate_log` one sample at a time (the same filters, the same
    numbers from the first sample on whose channels are all finite; a NaN holds the channel's
    last finite value, as the batch's forward fill), plus a time-to-tip.

    **Time to tip** ``min_i s_i/(−ṡ_i)`` [s]: over the tip-over axes, each restoring moment
    ``s_i`` [N·m] over its falling rate ``ṡ_i`` (:class:`loadtwin.signals.RiseLead` of ``−s_i``
    over ``trend_s``: the difference of the means of its last and previous half), the
    soonest; ``inf`` while none falls (faster than :data:`RATE_FLOOR` of itself), 0 once one
    is ``≤ 0`` (where the smallest Force-Angle reaches 0 too). A linear extrapolation: it
    says how soon the machine tips if the trend goes on. The restoring moments are linear in
    the specific force, so a braking or a turn that builds at a steady rate is extrapolated
    exactly; the angle θ, an arctangent of them, is not.

    **Dynamic tipping payload** ``fa_tipping_mass`` [kg]: the payload at which the first
    restoring moment reaches zero under the same accelerations (each edge's moment is linear
    in the payload; :func:`tipping_payload`), the **dynamic load ratio** ``fa_load_ratio`` (the
    payload over it) and ``fa_load_ratio_predicted``: the ratio plus its rise over the trend
    window extrapolated ``horizon_s`` ahead. ``fa_margin`` [m]: the net force's moment arm
    about the critical axis (at rest the static margin).

    :meth:`step` is :meth:`update` (the filters, every sample) then :meth:`evaluate` (the
    Force-Angle at the filters' current state; a caller may evaluate every ``every`` samples).

    Args:
        ds: The batch form (machine, payload point, filter settings).
        dt: Sample period [s]. trend_s: The time-to-tip trend window [s].
        every: Samples between evaluations (the trend's time step is ``every·dt``).
    """

    def __init__(
        self,
        ds: DynamicStability,
        dt: float,
        trend_s: float = 0.5,
        every: int = 1,
        horizon_s: float = 0.0,
    ) -> None:
        self.ds = ds
        self._sections = {
            "angle": StateFilter(ds.cutoff_hz, ds.zeta, dt, ds.order).sections(),
            "acc": ds.acc_filter(dt).sections(),
        }
        self._z: dict[str, list[list[float]]] = {}
        self._last: dict[str, float] = {}
        self._half = 0.5 * trend_s  # [s] the fall's lead over half the window: τ·(−θ̇)
        self._trend = RiseLead(self._half, dt * max(1, int(every)))
        self._fall: dict[str, Any] = {}  # per tip-over axis: the trend of −s_i
        self._rise = RiseLead(self._half, dt * max(1, int(every))).stream()
        self.horizon = float(horizon_s)
        self._state: tuple[float, ...] = (np.nan,) * 9

    def _filter(self, name: str, x: float) -> tuple[float, float, float]:
        """(position, velocity, acceleration) of channel ``name`` after sample ``x``."""
        if not np.isfinite(x):
            x = self._last.get(name, np.nan)
            if not np.isfinite(x):
                return np.nan, np.nan, np.nan
        self._last[name] = x
        pre, secs = self._sections["acc" if name in ACC_COLUMNS else "angle"]
        z = self._z.get(name)
        if z is None:  # steady state at the first finite value, as the batch
            z = [sec.state(x) for sec in pre] + [sec.state(x) for sec in secs]
            self._z[name] = z
        y = x
        for k, sec in enumerate(pre):
            y = biquad_step(sec, z[k], y)
        n = len(pre)
        p, v, a = (biquad_step(sec, z[n + j], y) for j, sec in enumerate(secs))
        return p, v, a

    def step(self, sample: Mapping[str, float], payload_mass: float) -> dict[str, Any]:
        """One sample (``roll``, ``pitch``, ``axle_roll``, ``arm_angle``, ``implement_angle``,
        ``acc_x/y/z``; SI) and its payload [kg] → ``fa_min_theta`` [rad], ``fa_edge``,
        ``fa_static_min_theta`` [rad], ``time_to_tip_s`` [s] (NaN / "" while not assessed)."""
        self.update(sample)
        return self.evaluate(sample, payload_mass)

    def update(self, sample: Mapping[str, float]) -> None:
        """Filter one sample's arm and implement angles and specific force."""
        m = self.ds.vs.machine
        phi_raw = float(arm_phi_from_reading(m, sample["arm_angle"]))
        psi_raw = phi_raw + float(theta4_from_reading(m, sample["implement_angle"]))
        self._state = (
            *self._filter("phi", phi_raw),
            *self._filter("psi", psi_raw),
            *(self._filter(c, float(sample.get(c, np.nan)))[0] for c in ACC_COLUMNS),
        )

    def evaluate(self, sample: Mapping[str, float], payload_mass: float) -> dict[str, Any]:
        """The Force-Angle at the filters' state after the last :meth:`update`, the attitude
        and loader readings of ``sample`` and ``payload_mass`` [kg] (as :meth:`step`)."""
        ds, m = self.ds, self.ds.vs.machine
        phi, w3, e3, psi, w4, e4, *spec = self._state
        out = dict(UNASSESSED)
        roll, pitch, axle = (float(sample[k]) for k in ("roll", "pitch", "axle_roll"))
        pm = float(payload_mass)
        vals = (phi, w3, e3, psi, w4, e4, *spec, roll, pitch, axle, pm)
        if not all(np.isfinite(v) for v in vals):
            return out
        # one batch of rows: the payload, none (the restoring moments are linear in the
        # payload: every payload term is its mass times a point's specific force, so the two
        # give the payload that makes each one zero), a reference payload where there is none
        # to take out; and the static weight at the payload's COG (moment-free)
        m_ref = pm if pm > 1.0 else 1000.0
        masses = [pm, 0.0] + ([m_ref] if m_ref != pm else [])
        n = len(masses)
        rel = 0.0 if m.spec.front_axle.rigid else axle - roll
        com = vehicle_com(
            m,
            np.full(n, float(arm_phi_from_reading(m, sample["arm_angle"]))),
            np.full(n, float(theta4_from_reading(m, sample["implement_angle"]))),
            np.array(masses),
            ds.vs.payload_point,
            axle_roll=np.full(n, rel),
        )
        R = attitude_matrix(roll, pitch)
        cog_c = np.asarray(com.com, float)  # (n, 3) chassis frame
        cogs = cog_c @ R.T
        cog_w = cogs[0]
        rows = lambda x: np.full(n, x)  # noqa: E731
        mot = _motion(
            m, rows(phi), rows(w3), rows(e3), rows(psi), rows(w4), rows(e4), ds.vs.payload_point
        )
        force_c, moment_c = ds._net(np.array(masses), mot, np.tile(spec, (n, 1)), cog_c)
        poly = tipping_axes(ds.vs, roll, pitch, axle)
        g = m.spec.model.gravity
        weight = ((ds.mass_no_payload + pm) * g) * poly.gravity
        fa = force_angle(
            poly,
            np.vstack([cogs, cog_w]),
            np.vstack([force_c @ R.T, weight]),
            np.vstack([moment_c @ R.T, np.zeros(3)]),
        )
        min_theta = np.asarray(fa.min_theta)  # (n + 1,): the rows of the batch
        theta = float(min_theta[0])
        out["fa_min_theta"] = theta
        # the moment arm of the net force about the critical axis, ‖l_i‖·sin θ_i [m]: at rest
        # the distance of the COG's projection from the edge (the static margin)
        k = int(np.asarray(fa.critical_index_angle)[0])
        ax = poly.axes_3d[k]
        r = poly.vertices_3d[k] - cog_w
        lk = float(np.linalg.norm(r - (r @ ax) * ax))
        out["fa_margin"] = lk * math.sin(theta)
        out["fa_edge"] = edge_name_of(poly.edge_names, k)
        out["fa_static_min_theta"] = float(min_theta[n])
        s_all = np.asarray(fa.restoring_moment)
        out["time_to_tip_s"] = self._time_to_tip(poly.edge_names, s_all[0])
        tm = tipping_payload(s_all[1], s_all[n - 1 if m_ref != pm else 0], m_ref)
        ratio = pm / tm if tm > 0.0 else np.inf
        out["fa_tipping_mass"] = tm
        out["fa_load_ratio"] = ratio
        # the ratio's trend over the horizon: the rate from the half-window means (RiseLead)
        rise = self._rise.step(ratio, bool(np.isfinite(ratio)))  # half·max(0, ṙ)
        out["fa_load_ratio_predicted"] = ratio + (self.horizon / self._half) * rise
        return out

    def _time_to_tip(self, names: tuple[str, ...], s: F64) -> float:
        """[s] the soonest any axis's restoring moment ``s_i`` [N·m] reaches 0 at its trend
        (an axis that appears, e.g. when the front axle reaches a stop, starts its trend)."""
        if tuple(self._fall) != names:
            self._fall = {n: self._fall.get(n) or self._trend.stream() for n in names}
        soonest = np.inf
        for name, si in zip(names, np.asarray(s, float).tolist(), strict=True):
            fall = self._fall[name].step(-si, True)  # τ·max(0, −ṡ_i), 0 until the window is full
            if si <= 0.0:
                soonest = 0.0
            elif fall > RATE_FLOOR * self._half * si:
                soonest = min(soonest, si * self._half / fall)
        return soonest
