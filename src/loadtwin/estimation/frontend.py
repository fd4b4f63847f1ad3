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
from loadtwin.signals import Biquad, DelayLine, StateFilter, ffill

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
        i0 = int(np.argmax(good)) if good.any() else n
        if i0 == 0:  # the usual case: no copies
            seg = self._batch_live([ffill(v, 0) for v in x], [g_pitch, g_arm, g_imp, g_p])
            return FrontendOut(**seg, live=np.ones(n, dtype=bool))
        out: dict[str, NDArray[Any]] = {k: np.full(n, np.nan) for k in OUTPUTS}
        out["ok"] = np.zeros(n, dtype=bool)
        live = np.zeros(n, dtype=bool)
        if i0 < n:
            seg = self._batch_live(
                [ffill(v[i0:], 0) for v in x], [g_pitch[i0:], g_arm[i0:], g_imp[i0:], g_p[i0:]]
            )
            for name in (*OUTPUTS, "ok"):
                out[name][i0:] = seg[name]
            live[i0:] = True
        return FrontendOut(**out, live=live)

    def _batch_live(self, x: list[F64], flags: list[NDArray[np.bool_]]) -> dict[str, NDArray[Any]]:
        pitch, arm, imp, pac, par, pic, pir = x
        d = self.cfg.delays
        th2, th3, th4, fa, fi, pa, pim = self.convert(pitch, arm, imp, pac, par, pic, pir)
        dl_p, dl_a, dl_i, dl_f = (
            DelayLine(d.pitch),
            DelayLine(d.arm),
            DelayLine(d.implement),
            DelayLine(d.pressure),
        )
        th2, th3, th4 = dl_p.batch(th2), dl_a.batch(th3), dl_i.batch(th4)
        fa, fi = dl_f.batch(fa), dl_f.batch(fi)
        pa, pim = dl_f.batch(pa), dl_f.batch(pim)
        badd: NDArray[Any] = (
            dl_p.batch(flags[0])
            | dl_a.batch(flags[1])
            | dl_i.batch(flags[2])
            | dl_f.batch(flags[3])
        )
        bp, bv, ba = self.bq
        res: dict[str, NDArray[Any]] = {}
        # every section starts at steady state for the raw first value (as the stream does)
        for name, v in (("2", th2), ("3", th3), ("4", th4)):
            v0 = float(v[0])
            for sec in self.pre:
                v = sec.batch(v, v0)
            res["t" + name] = bp.batch(v, v0)
            res["w" + name] = bv.batch(v, v0)
            res["e" + name] = ba.batch(v, v0)
        chans: tuple[tuple[str, F64], ...] = (("fa", fa), ("fi", fi), ("pa", pa), ("pi", pim))
        if not self.cfg.pressures:
            res["pa"] = res["pi"] = np.zeros(th2.size)
            chans = chans[:2]
        for name, v in chans:
            v0 = float(v[0])
            for sec in self.pre:
                v = sec.batch(v, v0)
            res[name] = bp.batch(v, v0)
        idx = np.arange(th2.size)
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
