"""The sensor front-end shared by every estimator: log channels → filtered joint states and
cylinder forces, with a per-sample validity flag. Batch (:meth:`Frontend.batch`) and stream
(:meth:`Frontend.stream` → :class:`FrontendStream`) compute the same numbers.

Per sample, in this order:

1. **Bad samples.** A channel that is not finite (or a pressure outside the schema's plausible
   range) is *bad*; its last good value is held (forward fill). Nothing is output before the
   first sample where every channel used is good.
2. **Model angles and forces** (``docs/conventions.md``): ``θ2 = β − pitch``,
   ``θ3 = s_arm·(arm_angle − zero_arm) − β``, ``θ4 = s_imp·(implement_angle − zero_imp)``;
   rod forces ``F = η_cap·A_cap·p_cap − η_rod·A_rod·p_rod`` (2025 paper eq. 1-5) and mean
   chamber pressures ``(p_cap + p_rod)/2`` (for pressure-dependent seal friction).
3. **Alignment** (optional): integer delays per channel group (pitch, arm angle, implement
   angle, pressures) so that every channel refers to the same instant as the most-lagging one.
4. **Filtering**: the same :class:`~loadtwin.signals.StateFilter` on every channel;
   angles give position, velocity and acceleration, forces their low-passed value. Filtering the
   forces exactly as the angles keeps torques and states aligned (same delay ``2ζ/ω``).
5. **Validity**: ``ok`` is false from a bad sample (after its delay) until ``settle`` samples
   have passed, and for the first ``settle`` samples.

:class:`ApparentGravity` (the dynamic estimator's, optional channels :data:`ACC_INPUTS`) adds
the chassis's translational acceleration in the loader's plane from the IMU's specific force:
the gravity the loader feels is ``g − a``, turned and scaled from the one the attitude gives.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from loadtwin.hydraulics import chamber_areas
from loadtwin.io.schema import CHANNELS_BY_NAME
from loadtwin.machine import Machine
from loadtwin.signals import Biquad, DelayLine, StateFilter, biquad_step, ffill

F64 = NDArray[np.float64]

INPUTS = (
    "pitch",
    "arm_angle",
    "implement_angle",
    "p_arm_cap",
    "p_arm_rod",
    "p_imp_cap",
    "p_imp_rod",
)
"""Log channels the front-end reads, in the order :meth:`FrontendStream.step` takes them."""

OUTPUTS = ("t2", "t3", "t4", "w2", "w3", "w4", "e2", "e3", "e4", "fa", "fi", "pa", "pi")
"""Front-end outputs: θ [rad], θ̇ [rad/s], θ̈ [rad/s²] for joints 2, 3, 4; arm and implement
rod force [N]; arm and implement mean chamber pressure ``(p_cap + p_rod)/2`` [Pa] (all
filtered)."""

ACC_INPUTS = ("acc_x", "acc_z", "roll")
"""Optional log channels of the chassis IMU (specific force x, z [m/s²], roll [rad]) that
:class:`ApparentGravity` reads; a log without them is estimated without the correction."""

ACCEL_DEADBAND = 0.3
"""[m/s²] the part of the low-passed translational acceleration :class:`ApparentGravity`
ignores (*assumed*). The correction is for a machine that brakes, starts or bounces (0.5 to
3 m/s²), not for what the IMU of a standing machine reads off its attitude: the calibration
takes off the constant part (``acc_offset_``); what is left changes with the loader's pose, an
IMU whose tilt against the chassis changes by 1.7° (a cab on rubber mounts as the loader
moves) reads this much. Below it a standing machine's estimate is the attitude's alone."""

GRAVITY_CHUNK = 1 << 16
"""Samples per block of :meth:`ApparentGravity.batch` (memory: its temporaries per block)."""

_P_LO = CHANNELS_BY_NAME["p_arm_cap"].lo
_P_HI = CHANNELS_BY_NAME["p_arm_cap"].hi


@dataclass(frozen=True)
class Delays:
    """Integer delays [samples] applied to each channel group before filtering."""

    pitch: int = 0
    arm: int = 0
    implement: int = 0
    pressure: int = 0

    def as_dict(self) -> dict[str, int]:
        return {
            "pitch": self.pitch,
            "arm": self.arm,
            "implement": self.implement,
            "pressure": self.pressure,
        }


@dataclass(frozen=True)
class FrontendConfig:
    """Everything the front-end needs (plain numbers, from the machine and the settings).

    Attributes:
        dt: Sample period [s].
        cutoff_hz, zeta, order: The state filter (see :class:`StateFilter`).
        delays: Channel alignment.
        settle: Samples to wait after the start and after a bad sample [samples].
        eta: (η_arm_cap, η_arm_rod, η_imp_cap, η_imp_rod) pressure factors (eq. 5) [-].
        pressures: Filter the mean chamber pressures too (else ``pa`` and ``pi`` are 0).
    """

    dt: float
    cutoff_hz: float
    zeta: float
    delays: Delays
    settle: int
    eta: tuple[float, float, float, float]
    order: int = 4
    pressures: bool = True


@dataclass
class FrontendOut:
    """Batch output: one array per name in :data:`OUTPUTS`, plus ``ok`` and ``live``."""

    t2: F64
    t3: F64
    t4: F64
    w2: F64
    w3: F64
    w4: F64
    e2: F64
    e3: F64
    e4: F64
    fa: F64
    fi: F64
    pa: F64
    pi: F64
    ok: NDArray[np.bool_]
    live: NDArray[np.bool_]


class Frontend:
    """The shared front-end for one machine and configuration."""

    def __init__(self, machine: Machine, cfg: FrontendConfig) -> None:
        self.cfg = cfg
        s = machine.spec.sensors
        self.beta = machine.beta
        self.sa, self.za = float(s.arm_angle.sign), s.arm_angle.zero_offset
        self.si, self.zi = float(s.implement_angle.sign), s.implement_angle.zero_offset
        ac, ar = chamber_areas(machine.arm_cylinder)
        ic, ir = chamber_areas(machine.implement_cylinder)
        e = cfg.eta
        # F = k_cap·p_cap − k_rod·p_rod  [N per Pa]
        self.ka = (e[0] * ac, e[1] * ar)
        self.ki = (e[2] * ic, e[3] * ir)
        self.filt = StateFilter(cfg.cutoff_hz, cfg.zeta, cfg.dt, cfg.order)
        pre, bq = self.filt.sections()
        self.pre: list[Biquad] = pre
        self.bq: tuple[Biquad, Biquad, Biquad] = bq

    def convert(
        self, pitch: Any, arm: Any, imp: Any, pac: Any, par: Any, pic: Any, pir: Any
    ) -> tuple[Any, ...]:
        """Readings → model quantities, for floats (stream) and arrays (batch) alike.

        ``(θ2, θ3, θ4)`` [rad] as :func:`loadtwin.kinematics.model_angles`, the rod forces
        ``F = η·p_cap·A_cap − η·p_rod·A_rod`` [N] as :func:`loadtwin.hydraulics.piston_force`
        (eq. 1-5), and the mean chamber pressures [Pa] of the arm and implement cylinders.
        """
        return (
            self.beta - pitch,
            self.sa * (arm - self.za) - self.beta,
            self.si * (imp - self.zi),
            self.ka[0] * pac - self.ka[1] * par,
            self.ki[0] * pic - self.ki[1] * pir,
            0.5 * (pac + par),
            0.5 * (pic + pir),
        )

    # --- batch -------------------------------------------------------------------------------
    def batch(self, cols: dict[str, F64]) -> FrontendOut:
        """Process whole arrays (keys :data:`INPUTS`)."""
        x = [np.asarray(cols[k], dtype=float) for k in INPUTS]
        n = x[0].size
        for k in range(3, 7):
            x[k] = np.where((x[k] >= _P_LO) & (x[k] <= _P_HI), x[k], np.nan)
        bad = [~np.isfinite(v) for v in x]
        g_pitch, g_arm, g_imp = bad[0], bad[1], bad[2]
        g_p = bad[3] | bad[4] | bad[5] | bad[6]
        good = ~(g_pitch | g_arm | g_imp | g_p)
        del bad
        i0 = int(np.argmax(good)) if good.any() else n
        if i0 == 0:  # the usual case: no copies
            seg = self._batch_live(x, [g_pitch, g_arm, g_imp, g_p])
            return FrontendOut(**seg, live=np.ones(n, dtype=bool))
        out: dict[str, NDArray[Any]] = {k: np.full(n, np.nan) for k in OUTPUTS}
        out["ok"] = np.zeros(n, dtype=bool)
        live = np.zeros(n, dtype=bool)
        if i0 < n:
            seg = self._batch_live(
                [v[i0:] for v in x], [g_pitch[i0:], g_arm[i0:], g_imp[i0:], g_p[i0:]]
            )
            for name in (*OUTPUTS, "ok"):
                out[name][i0:] = seg[name]
            live[i0:] = True
        return FrontendOut(**out, live=live)

    def _batch_live(self, x: list[F64], flags: list[NDArray[np.bool_]]) -> dict[str, NDArray[Any]]:
        """The front-end from a first sample where every channel is finite. ``x`` (the seven
        raw channels) is consumed: each intermediate whole-log array is dropped as soon as
        the next stage has it (memory: a 1-hour 1 kHz log's arrays are 29 MB each)."""
        d = self.cfg.delays
        for k, v in enumerate(x):
            if not np.isfinite(v).all():
                x[k] = ffill(v, 0)
        q = list(self.convert(*x))  # new arrays: nothing below writes into the log's own
        x.clear()
        # every channel group delayed to the most-lagging one (a zero delay: as it is)
        dls = [DelayLine(v) for v in (d.pitch, d.arm, d.implement, *(d.pressure,) * 4)]
        for k, dl in enumerate(dls):
            if dl.d > 0:
                q[k] = dl.batch(q[k])
        badd: NDArray[Any] = (
            dls[0].batch(flags[0])
            | dls[1].batch(flags[1])
            | dls[2].batch(flags[2])
            | dls[3].batch(flags[3])
        )
        bp, bv, ba = self.bq
        res: dict[str, NDArray[Any]] = {}
        n = q[0].size
        names = ["2", "3", "4", "fa", "fi", "pa", "pi"]
        if not self.cfg.pressures:
            res["pa"] = res["pi"] = np.zeros(n)
            del q[5:], names[5:]
        # every section starts at steady state for the raw first value (as the stream does)
        for name in names:
            v = q.pop(0)
            v0 = float(v[0])
            for sec in self.pre:
                v = sec.batch(v, v0)
            if len(name) == 1:  # an angle: position, velocity, acceleration
                res["t" + name] = bp.batch(v, v0)
                res["w" + name] = bv.batch(v, v0)
                res["e" + name] = ba.batch(v, v0)
            else:
                res[name] = bp.batch(v, v0)
            del v
        idx = np.arange(n)
        last_bad = np.maximum.accumulate(np.where(badd, idx, -1))
        res["ok"] = (idx - last_bad) > self.cfg.settle
        return res

    # --- stream ------------------------------------------------------------------------------
    def stream(self) -> FrontendStream:
        """A fresh streaming state."""
        return FrontendStream(self)


class FrontendStream:
    """Streaming form of :class:`Frontend` (call :meth:`step` once per sample)."""

    def __init__(self, fe: Frontend) -> None:
        self.fe = fe
        self.started = False
        self.n = 0
        self.last_bad = -1
        self.hold: list[float] = []
        d = fe.cfg.delays
        self.dl = (d.pitch, d.arm, d.implement, d.pressure)
        self.rings: list[list[object]] = []
        self.z: list[float] = []
        self.npre = 0
        self.nch = 7
        self.plan: list[tuple[int, tuple[float, ...]]] = []
        self.cp: tuple[float, ...] = ()

    def step(self, raw: list[float]) -> tuple[tuple[float, ...], bool] | None:
        """Process one sample (values in :data:`INPUTS` order).

        Returns:
            None before the first good sample, else (outputs in :data:`OUTPUTS` order, ok).
        """
        fe = self.fe
        x = list(raw)
        for k in range(3, 7):
            if not (_P_LO <= x[k] <= _P_HI):  # also false for NaN
                x[k] = math.nan
        fin = [math.isfinite(v) for v in x]
        flags = (not fin[0], not fin[1], not fin[2], not (fin[3] and fin[4] and fin[5] and fin[6]))
        if not self.started:
            if any(flags):
                return None
            self._start(x)
        else:
            for k in range(7):
                if fin[k]:
                    self.hold[k] = x[k]
        pitch, arm, imp, pac, par, pic, pir = self.hold
        th2, th3, th4, fa, fi, pa, pim = fe.convert(pitch, arm, imp, pac, par, pic, pir)
        n = self.n
        vals = ((th2, flags[0]), (th3, flags[1]), (th4, flags[2]), ((fa, fi, pa, pim), flags[3]))
        delayed: list[Any] = []
        for g in range(4):
            ring = self.rings[g]
            m = len(ring)
            ring[n % m] = vals[g]
            delayed.append(ring[(n + 1) % m])
        (d2, f2), (d3, f3), (d4, f4), ((dfa, dfi, dpa, dpi), ff) = delayed
        if f2 or f3 or f4 or ff:
            self.last_bad = n
        # the DF2T biquads (see signals.biquad_step), written out; all sections share the
        # position coefficients, the state section adds the velocity and acceleration ones
        b0, b1, b2, _, a1, a2 = self.cp
        z = self.z
        u = [d2, d3, d4, dfa, dfi, dpa, dpi]
        i = 0
        for j in range(self.nch):
            x = u[j]
            for _ in range(self.npre):
                y = z[i] + b0 * x
                z[i] = z[i + 1] + x * b1 - y * a1
                z[i + 1] = x * b2 - y * a2
                x = y
                i += 2
            u[j] = x
        o = []
        for j, c in self.plan:
            b0, b1, b2, _, a1, a2 = c
            x = u[j]
            y = z[i] + b0 * x
            z[i] = z[i + 1] + x * b1 - y * a1
            z[i + 1] = x * b2 - y * a2
            o.append(y)
            i += 2
        if self.nch == 5:
            o += (0.0, 0.0)
        ok = (n - self.last_bad) > fe.cfg.settle
        self.n = n + 1
        return tuple(o), ok

    def _start(self, x: list[float]) -> None:
        fe = self.fe
        self.started = True
        self.hold = list(x)
        pitch, arm, imp, pac, par, pic, pir = x
        th2, th3, th4, fa, fi, pa, pim = fe.convert(pitch, arm, imp, pac, par, pic, pir)
        firsts: list[object] = [
            (th2, False),
            (th3, False),
            (th4, False),
            ((fa, fi, pa, pim), False),
        ]
        self.rings = [DelayLine(d).state(f) for d, f in zip(self.dl, firsts, strict=True)]
        bp, bv, ba = fe.bq
        x0 = [th2, th3, th4, fa, fi, pa, pim]
        self.npre = len(fe.pre)
        self.nch = 7 if fe.cfg.pressures else 5
        z: list[float] = []
        for j in range(self.nch):
            for sec in fe.pre:
                z += sec.state(x0[j])
        # outputs in OUTPUTS order: positions, velocities, accelerations of the angles, then
        # the low-passed forces and pressures
        plan = (
            [(j, bp) for j in range(3)]
            + [(j, bv) for j in range(3)]
            + [(j, ba) for j in range(3)]
            + [(j, bp) for j in range(3, self.nch)]
        )
        for j, c in plan:
            z += c.state(x0[j])
        self.z = z
        self.plan = [(j, (*c.b, *c.a)) for j, c in plan]
        self.cp = (*bp.b, *bp.a)


def apparent_gravity(
    fx: Any,
    fz: Any,
    roll: Any,
    pitch: Any,
    g: float,
    deadband: float,
    offset: tuple[float, float] = (0.0, 0.0),
) -> tuple[Any, Any, Any]:
    """The gravity the loader feels in its plane, from the chassis IMU, relative to the
    model's (``g`` along the pitch alone).

    In the chassis x-z plane, the loader's plane, the specific force at rest is
    ``e = g·(−sin p, cos p·cos r)`` (ISO 8855 pitch ``p`` nose-down +, roll ``r``): on a side
    slope the plane holds only part of gravity (the rest acts across it, on the pins), which
    the model, turning ``g`` by the pitch alone, does not know (:func:`roll_gravity`). What the
    accelerometer reads beyond ``e``, ``a = f − e``, is the chassis's translational
    acceleration, felt by the loader as gravity ``e − a``, once the IMU's own ``offset`` (x, z)
    [m/s²] is taken off (what it reads beyond the attitude on a machine that stands: its
    mounting and bias, from the calibration logs). The part of ``|a|`` below ``deadband``
    [m/s²] is dropped (shrunk towards 0, continuous). For floats and arrays alike (NumPy).

    Args:
        fx, fz: Low-passed specific force along chassis x and z [m/s²].
        roll, pitch: Low-passed attitude [rad].
        g: Gravity [m/s²].
        deadband: [m/s²] (≥ 0).
        offset: The IMU's own reading beyond the attitude at rest, chassis x and z [m/s²].

    Returns:
        ``(shift, scale, accel)``: the apparent gravity's angle from the model's [rad] (the
        model's θ2 becomes ``θ2 − shift``, since ``θ2 = β − pitch``), its magnitude over ``g``
        [-], and the acceleration used [m/s²]. Within the deadband, the roll's alone
        (:func:`roll_gravity`, ``accel`` 0): exactly ``(0, 1, 0)`` at zero roll.
    """
    sp, cp, cr = np.sin(pitch), np.cos(pitch), np.cos(roll)
    r_shift, r_scale = _roll_gravity(sp, cp, cr)
    ex = -g * sp
    ez = g * cp * cr
    ax, az = fx - ex - offset[0], fz - ez - offset[1]
    an = np.hypot(ax, az)
    k = np.where(an > deadband, 1.0 - deadband / np.where(an > 0.0, an, 1.0), 0.0)
    gx, gz = ex + k * ax, ez + k * az
    shift = np.arctan2(-gx, gz) - np.arctan2(-ex, ez)
    scale = np.hypot(gx, gz) / np.hypot(ex, ez)
    return r_shift + shift, r_scale * scale, k * an


def roll_gravity(roll: Any, pitch: Any) -> tuple[Any, Any]:
    """The attitude's gravity in the loader's plane (chassis x-z) relative to the model's.

    The plane holds ``g·(−sin p, cos p·cos r)``: its magnitude over ``g`` is
    ``sqrt(1 − cos²p·sin²r)`` and its angle from the model's (the pitch ``p`` alone)
    ``atan2(sin p·cos p·(1 − cos r), cos²p·cos r + sin²p)`` [rad] (the difference of the
    angles ``atan2(sin p, cos p·cos r)`` and ``p``, written so that both are exactly the
    model's at zero roll). A 10° roll leaves 98.5 % of ``g`` in the plane: without it the
    model reads the missing 1.5 % of the loader's own weight moment as a lighter payload.
    For floats and arrays alike (NumPy).

    Returns:
        ``(shift, scale)`` [rad], [-].
    """
    return _roll_gravity(np.sin(pitch), np.cos(pitch), np.cos(roll))


_ATAN_SERIES = 0.1
"""Below this ``|u|`` :func:`_atan` sums the series to ``u⁹`` (error below ``u¹¹/11``, 1e-12
rad), above it calls ``arctan`` (an attitude of some 50° and more)."""


def _atan(u: Any) -> Any:
    """``arctan(u)`` for the small ``u`` of :func:`roll_gravity` (a tenth of the cost of
    ``arctan2`` on a whole log; exactly 0 at 0), floats and arrays alike."""
    if isinstance(u, float):
        return _atan_1(u)
    u2 = u * u
    y = u * (1.0 - u2 * (1.0 / 3.0 - u2 * (0.2 - u2 * (1.0 / 7.0 - u2 / 9.0))))
    big = np.flatnonzero(np.abs(u) >= _ATAN_SERIES)
    if big.size:
        y[big] = np.arctan(u[big])
    return y


def _atan_1(u: float) -> float:
    """:func:`_atan` for one float (the same series, the same operations)."""
    if not abs(u) < _ATAN_SERIES:
        return math.atan(u)
    u2 = u * u
    return u * (1.0 - u2 * (1.0 / 3.0 - u2 * (0.2 - u2 * (1.0 / 7.0 - u2 / 9.0))))


def _roll_gravity(sp: Any, cp: Any, cr: Any) -> tuple[Any, Any]:
    """:func:`roll_gravity` from the sine and cosine of the pitch and the cosine of the roll
    (``sin²r = 1 − cos²r``: exactly 0 at zero roll)."""
    return (
        _atan(sp * cp * (1.0 - cr) / (cp * cp * cr + sp * sp)),
        np.sqrt(1.0 - cp * cp * (1.0 - cr * cr)),
    )


def at_pitch_joint(fx: Any, fz: Any, w2: Any, e2: Any, rx: float, rz: float) -> tuple[Any, Any]:
    """The specific force at the model's pitch joint from the IMU's, chassis x and z [m/s²].

    The chassis is rigid: the IMU at ``r = (rx, rz)`` [m] from the pitch joint (chassis frame)
    reads ``a_J + α×r + ω×(ω×r)`` beyond gravity, with the pitch rate ``q = −θ̇2`` and
    ``q̇ = −θ̈2`` (``θ2 = β − pitch``). The model turns the loader about the pitch joint itself
    (θ̇2, θ̈2), so what it lacks is the joint's own acceleration ``a_J``::

        f_J,x = f_x + θ̈2·rz + θ̇2²·rx        f_J,z = f_z − θ̈2·rx + θ̇2²·rz
    """
    w2s = w2 * w2
    return fx + e2 * rz + w2s * rx, fz - e2 * rx + w2s * rz


def _apparent_gravity_1(
    fx: float,
    fz: float,
    roll: float,
    pitch: float,
    g: float,
    deadband: float,
    offset: tuple[float, float],
) -> tuple[float, float, float]:
    """:func:`apparent_gravity` for one sample (``math``: the stream's per-sample cost)."""
    sp, cp, cr = math.sin(pitch), math.cos(pitch), math.cos(roll)
    r_shift = _atan_1(sp * cp * (1.0 - cr) / (cp * cp * cr + sp * sp))
    r_scale = math.sqrt(1.0 - cp * cp * (1.0 - cr * cr))
    ex = -g * sp
    ez = g * cp * cr
    ax, az = fx - ex - offset[0], fz - ez - offset[1]
    an = math.hypot(ax, az)
    if not an > deadband:
        return r_shift, r_scale, 0.0
    k = 1.0 - deadband / an
    gx, gz = ex + k * ax, ez + k * az
    return (
        r_shift + (math.atan2(-gx, gz) - math.atan2(-ex, ez)),
        r_scale * (math.hypot(gx, gz) / math.hypot(ex, ez)),
        k * an,
    )


class ApparentGravity:
    """The chassis's roll and translational acceleration for the loader model (optional
    channels).

    ``acc_x``, ``acc_z`` and ``roll`` (:data:`ACC_INPUTS`) get the pitch channel's alignment
    delay and the front-end's low-pass (the position output of the same state filter, so they
    refer to the same instant as θ2), are moved from the IMU's position (the machine file's
    ``sensors.imu_chassis.position``) to the model's pitch joint (:func:`at_pitch_joint`, with
    the filtered θ̇2, θ̈2), then :func:`apparent_gravity` with the filtered pitch ``β − θ2``.
    A channel that is not finite holds its last good value; before all three have had one,
    and in a log without them, there is no correction (``(0, 1, 0)``).

    Args:
        fe: The front-end (its filter, delays and β).
        g: Gravity [m/s²].
        lever: The IMU's position from the model's pitch joint, chassis x and z [m].
        deadband: :data:`ACCEL_DEADBAND` [m/s²].
        offset: The IMU's reading beyond the attitude at rest, chassis x and z [m/s²].
    """

    def __init__(
        self,
        fe: Frontend,
        g: float,
        lever: tuple[float, float],
        deadband: float = ACCEL_DEADBAND,
        offset: tuple[float, float] = (0.0, 0.0),
    ) -> None:
        self.fe = fe
        self.g = float(g)
        self.rx, self.rz = (float(v) for v in lever)
        self.deadband = float(deadband)
        self.offset = (float(offset[0]), float(offset[1]))

    def batch(self, cols: dict[str, F64], o: FrontendOut) -> tuple[F64, ...]:
        """``(shift, scale, accel)`` per sample (arrays) for the front-end's output ``o`` (its
        filtered θ2, θ̇2, θ̈2 and where it has started, ``live``)."""
        n = o.t2.size
        shift, scale, accel = np.zeros(n), np.ones(n), np.zeros(n)
        f = self._filtered(cols, o)
        if f is None:
            return shift, scale, accel
        a, fx, fz, roll = f
        # in blocks (memory: a few block-sized temporaries, not whole-log ones), and the
        # acceleration's part only where it passes the deadband (elsewhere the roll's alone)
        g, off = self.g, self.offset
        for b0 in range(0, fx.size, GRAVITY_CHUNK):
            b = slice(b0, min(fx.size, b0 + GRAVITY_CHUNK))
            ob = slice(a + b.start, a + b.stop)
            jx, jz = at_pitch_joint(fx[b], fz[b], o.w2[ob], o.e2[ob], self.rx, self.rz)
            p = self.fe.beta - o.t2[ob]
            with np.errstate(invalid="ignore"):
                # the roll's part everywhere (exactly none at zero roll), the acceleration's
                # where it passes the deadband (a sample at its very edge gets the roll's
                # part either way: apparent_gravity adds exactly nothing there)
                sp, cp, cr = np.sin(p), np.cos(p), np.cos(roll[b])
                shift[ob], scale[ob] = _roll_gravity(sp, cp, cr)
                ax = jx + g * sp - off[0]
                az = jz - g * cp * cr - off[1]
                idx = np.flatnonzero(ax * ax + az * az > self.deadband * self.deadband)
                if idx.size:
                    sh, sc, ac = apparent_gravity(
                        jx[idx], jz[idx], roll[b][idx], p[idx], g, self.deadband, off
                    )
                    k = idx + ob.start
                    shift[k], scale[k], accel[k] = sh, sc, ac
        return shift, scale, accel

    def residual(self, cols: dict[str, F64], o: FrontendOut) -> tuple[F64, F64]:
        """What the IMU reads beyond the attitude at the pitch joint, chassis x and z [m/s²]
        (low-passed; no offset, no deadband), on the samples where it reads at all: on a
        machine that stands, its mounting and bias."""
        f = self._filtered(cols, o)
        if f is None:
            return np.zeros(0), np.zeros(0)
        a, fx, fz, roll = f
        jx, jz = at_pitch_joint(fx, fz, o.w2[a:], o.e2[a:], self.rx, self.rz)
        p = self.fe.beta - o.t2[a:]
        return jx + self.g * np.sin(p), jz - self.g * np.cos(p) * np.cos(roll)

    def _filtered(self, cols: dict[str, F64], o: FrontendOut) -> tuple[int, F64, F64, F64] | None:
        """``(a, fx, fz, roll)``: from sample ``a`` on, the IMU's specific force (at the IMU)
        and the roll, aligned and low-passed; None where there is nothing to read."""
        live = o.live
        if any(k not in cols for k in ACC_INPUTS) or not live.any():
            return None
        i0 = int(np.argmax(live))
        x = [np.asarray(cols[k], dtype=float)[i0:] for k in ACC_INPUTS]
        good = np.isfinite(x[0]) & np.isfinite(x[1]) & np.isfinite(x[2])
        if not good.any():
            return None
        j = int(np.argmax(good))
        del good
        dl = DelayLine(self.fe.cfg.delays.pitch)
        y = []
        for v in x:  # views of the log's own: no stage below writes into its input
            v = v[j:] if np.isfinite(v[j:]).all() else ffill(v, j)[j:]
            if dl.d > 0:
                v = dl.batch(v)
            v0 = float(v[0])
            for sec in self.fe.pre:
                v = sec.batch(v, v0)
            y.append(self.fe.bq[0].batch(v, v0))
        return i0 + j, y[0], y[1], y[2]

    def stream(self) -> ApparentGravityStream:
        """A fresh streaming state."""
        return ApparentGravityStream(self)


class ApparentGravityStream:
    """Streaming form of :class:`ApparentGravity`: call :meth:`step` for every sample the
    front-end's stream returned a state for."""

    def __init__(self, ag: ApparentGravity) -> None:
        self.ag = ag
        self.hold: list[float] | None = None
        self.rings: list[list[float]] = []
        self.z: list[list[list[float]]] = []
        self.n = 0
        self.secs = [*ag.fe.pre, ag.fe.bq[0]]  # the low-pass: the front-end's position output

    def step(
        self, fx: float, fz: float, roll: float, t2: float, w2: float, e2: float
    ) -> tuple[float, float, float]:
        """``(shift, scale, accel)`` for one sample (``t2``, ``w2``, ``e2``: the front-end's
        filtered θ2, θ̇2, θ̈2)."""
        x = [fx, fz, roll]
        fin = [math.isfinite(v) for v in x]
        if self.hold is None:
            if not all(fin):
                return 0.0, 1.0, 0.0
            self._start(x)
        assert self.hold is not None
        for k in range(3):
            if fin[k]:
                self.hold[k] = x[k]
        secs = self.secs
        y = []
        for k in range(3):
            ring = self.rings[k]
            m = len(ring)
            ring[self.n % m] = self.hold[k]
            v = ring[(self.n + 1) % m]
            for sec, zz in zip(secs, self.z[k], strict=True):
                v = biquad_step(sec, zz, v)
            y.append(v)
        self.n += 1
        ag = self.ag
        jx, jz = at_pitch_joint(y[0], y[1], w2, e2, ag.rx, ag.rz)
        return _apparent_gravity_1(jx, jz, y[2], ag.fe.beta - t2, ag.g, ag.deadband, ag.offset)

    def _start(self, x: list[float]) -> None:
        self.hold = list(x)
        d = self.ag.fe.cfg.delays.pitch
        self.rings = [DelayLine(d).state(v) for v in x]  # type: ignore[misc]
        self.z = [[sec.state(v) for sec in self.secs] for v in x]
