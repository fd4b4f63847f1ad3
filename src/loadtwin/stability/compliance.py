"""The machine's compliance: how adding payload changes the attitude, and the tipping payload
that follows from it.

The static tipping payload of :mod:`loadtwin.stability.allowable` is evaluated at the current
attitude. Adding payload at the implement changes the wheel loads; the tyres and the front
suspension (linear springs of the machine file) deflect, the chassis pitches nose-down (and
rolls), the COG and the payload point move forward and the tip comes earlier, so a rigid
prediction is too high (by how much on the twin: ``docs/stability.md``). Here:

* :func:`static_wheel_loads`: the static normal loads on the four tyres (the floating front
  axle makes the support statically determinate; a rigid one is closed by the tyres'
  compatibility, as the twin's ``static_support``);
* :func:`deflection`: tyre and suspension deflections and the chassis attitude change from a
  change of those loads;
* :class:`ComplianceModel`: the tipping payload with the compliance, by fixed-point iteration
  from one state (sensor readings and the payload carried now, whose deflection the measured
  attitude already contains). The contacts of the round tyres stay under their centres along
  the ground normal; their contact patches (``wheels.*.longitudinal_stiffness``,
  ``lateral_stiffness``, optional) carry gravity's component along the chassis x and y, so the
  chassis moves over its contacts as that force and the wheels' loads change
  (:meth:`ComplianceModel.slide`). **The ground normal is taken as the chassis z axis at the
  current state**: the machine does not measure the ground, so on level ground and on a slope
  alike the chassis is taken parallel to it now (the attitude change that the current payload has
  already caused relative to the drawing pose, a few mrad, is ignored). Plain floats;
  :func:`compliant_tipping_mass` is the same as a function;
* :class:`ComplianceRefresh`, :class:`CompliantTipping`: the decimated cache of the operator
  path. The correction ``k = min(1, M_tip,compliant / M_tip,rigid)`` (it only ever lowers the
  tipping payload) changes slowly; it is recomputed
  when a reading moved beyond a step since the last refresh, at most every ``min_interval``;
  in between ``M_tip = k·M_tip,rigid`` with the rigid ``M_tip`` of each sample (exact at a
  refresh, and it follows the fast geometry in between).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from loadtwin.dynamics.com import vehicle_com
from loadtwin.kinematics.angles import arm_phi_from_reading, theta4_from_reading
from loadtwin.kinematics.forward import loader_points
from loadtwin.machine import Machine

WHEELS = ("fl", "fr", "rl", "rr")
CONVERGED_KG = 0.1
"""[kg] the fixed-point iteration stops once the tipping payload moves by less than this."""


@dataclass(frozen=True)
class Deflection:
    """Tyre and suspension deflections from a change of the wheel loads (linear springs of the
    machine file; the suspension clipped at its travel).

    Attributes:
        shifts: (4,) [m] wheel centres moved up in the chassis frame (fl, fr, rl, rr).
        pivot_shift: [m] the front-axle pivot likewise (suspension compression).
        pitch: [rad] chassis pitch change relative to the ground (ISO: nose-down +).
        roll: [rad] chassis roll change (left up +). axle_roll: [rad] front-axle roll change.
    """

    shifts: Any
    pivot_shift: float
    pitch: float
    roll: float
    axle_roll: float


def deflection(machine: Machine, dN: Sequence[float] | NDArray[np.float64]) -> Deflection:
    """Deflections for wheel-load changes ``dN`` (4,) [N] (fl, fr, rl, rr; positive: more load).

    Tyres: ``ΔN_i/k_i``; suspension: ``(ΔN_fl + ΔN_fr)/k_s`` within ``± travel`` (none
    without a suspension). The chassis drops by the deflection at each corner: pitch
    ``(front − rear)/wheelbase``, roll ``(δ_rr − δ_rl)/track`` (the front axle floats, so only
    the rear tyres roll the chassis; a rigid axle's loads keep the four deflections on a
    plane, :func:`static_wheel_loads`, so the rear pair gives its roll as well, and the axle
    rolls with the chassis).
    """
    w = machine.spec.wheels
    fa = machine.spec.front_axle
    dn = [float(v) for v in dN]
    tyre = [dn[i] / getattr(w, n).stiffness for i, n in enumerate(WHEELS)]
    s = 0.0
    if fa.suspension_stiffness is not None and fa.suspension_travel is not None:
        trv = fa.suspension_travel
        s = min(max((dn[0] + dn[1]) / fa.suspension_stiffness, -trv), trv)
    roll = (tyre[3] - tyre[2]) / (w.rl.center[1] - w.rr.center[1])
    front = s + 0.5 * (tyre[0] + tyre[1])
    rear = 0.5 * (tyre[2] + tyre[3])
    return Deflection(
        shifts=np.array([tyre[0] + s, tyre[1] + s, tyre[2], tyre[3]]),
        pivot_shift=s,
        pitch=(front - rear) / (w.fl.center[0] - w.rl.center[0]),
        roll=roll,
        axle_roll=roll if fa.rigid else (tyre[1] - tyre[0]) / (w.fl.center[1] - w.fr.center[1]),
    )


def static_wheel_loads(vs: Any, s: dict[str, float], payload_mass: float) -> NDArray[np.float64]:
    """Static normal loads (4,) [N] on fl, fr, rl, rr for sensor readings ``s`` (pitch, roll,
    axle_roll, arm_angle, implement_angle) and a payload [kg] at ``vs.payload_point`` (``vs``:
    a :class:`~loadtwin.stability.VehicleStability`). The same equations as the twin's
    ``loadtwin.twin.mjcf.static_support`` (tested), without the simulator."""
    cm = ComplianceModel(vs.machine, vs.payload_point)
    axle = s["roll"] if cm._rigid else s["axle_roll"]
    S, p = cm.moments(s["roll"], axle, s["arm_angle"], s["implement_angle"])
    a = cm._axle_com(axle - s["roll"])
    S = [S[k] - cm._m_axle * a[k] for k in range(3)]
    return np.array(cm._loads(S, p, (s["roll"], s["pitch"], axle), payload_mass))


@dataclass(frozen=True)
class CompliantTip:
    """Result of :meth:`ComplianceModel.solve`.

    Attributes:
        tipping_mass: [kg] with the compliance (inf: no payload at the point tips the machine).
        rigid: [kg] the static tipping payload at the given attitude (no compliance).
        edge: Edge crossed (``""`` if none). readings: Predicted pitch, roll, axle_roll (and
            the loader readings) at the tip. iterations: Fixed-point iterations used.
    """

    tipping_mass: float
    rigid: float
    edge: str
    readings: dict[str, float]
    iterations: int


class ComplianceModel:
    """Tipping payload of one machine with its tyre and suspension compliance (module docstring).

    Args:
        machine: The machine (the nominal file in the operator path).
        payload_point: Payload COG in the implement frame (x, z) [m]; default the machine's.
    """

    def __init__(self, machine: Machine, payload_point: ArrayLike | None = None) -> None:
        s = machine.spec
        self.machine = machine
        pp = s.loader.implement.payload_point if payload_point is None else payload_point
        self.payload_point = np.asarray(pp, float)
        self._centres = [tuple(float(v) for v in getattr(s.wheels, n).center) for n in WHEELS]
        self._radius = [float(getattr(s.wheels, n).radius) for n in WHEELS]
        fa = s.front_axle
        self._pivot = tuple(float(v) for v in fa.pivot)
        self._axle_off = tuple(float(c - p) for c, p in zip(fa.cog, fa.pivot, strict=True))
        self._m_axle = float(fa.mass)
        self._rigid = fa.rigid
        self._stop = math.inf if fa.roll_stop is None else float(fa.roll_stop)
        self._k = [float(getattr(s.wheels, n).stiffness) for n in WHEELS]
        w = s.wheels
        kx = [float(getattr(w, n).longitudinal_stiffness or 0.0) for n in WHEELS]
        ky = [float(getattr(w, n).lateral_stiffness or 0.0) for n in WHEELS]
        self._k_tangential = ((kx, sum(kx)), (ky, sum(ky)))
        """Contact-patch stiffnesses per wheel and their sum, along x and y (:meth:`slide`)."""
        self._g = float(s.model.gravity)
        self._M0 = float(vehicle_com(machine, 0.0, 0.0).mass_no_payload)
        # The support: 4 loads from vertical force, pitch and roll moments about the chassis
        # origin (rows A, constant) and the floating axle's roll moment about its pivot (a row
        # that depends on the attitude): N = A⁺·r + λ·v, v spanning A's null space. A rigid
        # axle: λ from the tyres' compatibility v·(N/k) = 0 instead.
        A = np.array([[1.0] * 4, [c[0] for c in self._centres], [c[1] for c in self._centres]])
        self._pinv = np.linalg.pinv(A).tolist()
        self._null = np.linalg.svd(A)[2][-1].tolist()

    def _axle_com(self, rel: float) -> tuple[float, float, float]:
        (px, py, pz), (ox, oy, oz) = self._pivot, self._axle_off
        c, s = math.cos(rel), math.sin(rel)
        return (px + ox, py + c * oy - s * oz, pz + s * oy + c * oz)

    def _moment(self, S: Any, rel: float) -> list[float]:
        """Unloaded mass moment (chassis frame) with the front axle rolled by ``rel``."""
        a = self._axle_com(rel)
        return [S[k] + self._m_axle * a[k] for k in range(3)]

    def _loads(self, S: Any, p: Any, att: tuple[float, float, float], m: float) -> list[float]:
        """Static wheel loads [N] with the payload ``m`` at attitude ``att`` (roll, pitch, axle
        roll); ``S`` the unloaded moment without the front axle, ``p`` the payload point."""
        roll, pitch, axle = att
        rel = 0.0 if self._rigid else axle - roll
        mom = self._moment(S, rel)
        mt = self._M0 + m
        cx, cy, cz = ((mom[k] + m * p[k]) / mt for k in range(3))
        cp, g = math.cos(pitch), self._g
        gy, gz = -g * cp * math.sin(roll), -g * cp * math.cos(roll)  # gravity, chassis frame
        Gx, Gy, Gz = mt * g * math.sin(pitch), mt * gy, mt * gz
        a = self._axle_com(rel)
        _, py, pz = self._pivot
        r = (-Gz, cz * Gx - cx * Gz, cz * Gy - cy * Gz)
        r4 = -self._m_axle * ((a[1] - py) * gz - (a[2] - pz) * gy)
        Np = [row[0] * r[0] + row[1] * r[1] + row[2] * r[2] for row in self._pinv]
        ca = self._centres[0][1] - py + pz * Gy / Gz
        cb = self._centres[1][1] - py + pz * Gy / Gz
        v = self._null
        if self._rigid:
            k = self._k
            lam = -sum(v[i] * Np[i] / k[i] for i in range(4)) / sum(
                v[i] * v[i] / k[i] for i in range(4)
            )
            return [Np[i] + lam * v[i] for i in range(4)]
        lam = (r4 - ca * Np[0] - cb * Np[1]) / (ca * v[0] + cb * v[1])
        return [Np[k] + lam * v[k] for k in range(4)]

    def _downhill(self, att: tuple[float, float, float], m: float) -> tuple[float, float]:
        """Gravity's components along the chassis x and y [N] on the machine with payload m
        [kg] at attitude ``att`` (roll, pitch, axle roll): what the tyres carry tangentially."""
        roll, pitch, _ = att
        mt, g = self._M0 + m, self._g
        return mt * g * math.sin(pitch), -mt * g * math.cos(pitch) * math.sin(roll)

    def slide(
        self,
        att0: tuple[float, float, float],
        m0: float,
        N0: Sequence[float],
        att: tuple[float, float, float],
        m: float,
        N: Sequence[float],
    ) -> tuple[float, float]:
        """How far the contacts move along the chassis x and y [m] relative to the chassis
        from the state ``(att0, m0)`` with wheel loads ``N0`` [N] to ``(att, m)`` with ``N``:
        the tyres' contact patches (``wheels.*.longitudinal_stiffness``,
        ``lateral_stiffness``) carry the downhill force, ``u = G_t/Σ k_i·w_i`` per direction,
        each wheel's share ``w_i = N_i/N0_i`` (clipped to [0, 1]: an unloading tyre holds less,
        as its friction does; a lifted one none; the sum held above 5 % of ``Σ k_i``); the
        contacts move by ``−(u − u0)``. (0, 0) for a direction without stiffnesses."""
        g0, g = self._downhill(att0, m0), self._downhill(att, m)
        out = [0.0, 0.0]
        for j, (k, total) in enumerate(self._k_tangential):
            if total <= 0.0:
                continue
            keff = sum(
                ki * min(max(N[i] / N0[i], 0.0), 1.0) for i, ki in enumerate(k) if N0[i] > 0.0
            )
            out[j] = -(g[j] / max(keff, 0.05 * total) - g0[j] / total)
        return out[0], out[1]

    def _edges(
        self,
        S: Any,
        p: Any,
        att: tuple[float, float, float],
        shifts: Any,
        pivot_shift: float,
        normal: tuple[float, ...] = (),
        slide: tuple[float, float] = (0.0, 0.0),
    ) -> tuple[float, str]:
        """Smallest tipping payload over the edges of the support polygon (projected along
        gravity; the floating-axle triangle, or the quadrilateral on a stop): round tyres on the
        ground of ``normal`` (world), or without it the rigid contacts of
        :class:`~loadtwin.stability.VehicleStability` (fixed below the centres); ``slide``: the
        contacts moved along the chassis x and y [m] (:meth:`slide`)."""
        roll, pitch, axle = att
        rel = 0.0 if self._rigid else axle - roll
        cr, sr, cp, sp = math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch)
        R = ((cp, sp * sr, sp * cr), (0.0, cr, -sr), (-sp, cp * sr, cp * cr))  # Ry·Rx
        px, py, pz = self._pivot[0], self._pivot[1], self._pivot[2] + pivot_shift
        c, s = math.cos(rel), math.sin(rel)
        pts = []
        for i, (x, y, z) in enumerate(self._centres):
            z += shifts[i] - (0.0 if normal else self._radius[i])
            if i < 2:  # front wheels roll with the axle about its (shifted) pivot
                y, z = py + c * (y - py) - s * (z - pz), pz + s * (y - py) + c * (z - pz)
            x, y = x + slide[0], y + slide[1]
            q = [R[k][0] * x + R[k][1] * y + R[k][2] * z for k in range(3)]
            if normal:  # round tyre: the contact under the centre along the ground normal
                q = [q[k] - self._radius[i] * normal[k] for k in range(3)]
            pts.append(q)
        hx = 0.5 * (pts[0][0] + pts[1][0] - pts[2][0] - pts[3][0])
        hy = 0.5 * (pts[0][1] + pts[1][1] - pts[2][1] - pts[3][1])
        h = math.hypot(hx, hy)
        ex, ey = hx / h, hy / h  # heading; 2D frame (e1, up × e1), gravity −z

        def two(q: Any) -> tuple[float, float]:
            return (q[0] * ex + q[1] * ey, -q[0] * ey + q[1] * ex)

        fl, fr, rl, rr = (two(q) for q in pts)
        names: tuple[str, ...]
        if not self._rigid and -self._stop < roll - axle < self._stop:  # floating: (pivot, rl, rr)
            piv = [R[k][0] * px + R[k][1] * py + R[k][2] * pz for k in range(3)]
            t = (two(piv)[1] - fl[1]) / (fr[1] - fl[1])
            verts = [(fl[0] + t * (fr[0] - fl[0]), fl[1] + t * (fr[1] - fl[1])), rl, rr]
            names = ("front-left", "rear", "front-right")
        else:  # on a stop, or a rigid axle: (fr, fl, rl, rr)
            verts, names = [fr, fl, rl, rr], ("front", "left", "rear", "right")
        mom = self._moment(S, rel)
        q0 = two([R[k][0] * mom[0] + R[k][1] * mom[1] + R[k][2] * mom[2] for k in range(3)])
        qp = two([R[k][0] * p[0] + R[k][1] * p[1] + R[k][2] * p[2] for k in range(3)])
        best, edge, M0 = math.inf, "", self._M0
        for i, (vx, vy) in enumerate(verts):
            wx, wy = verts[(i + 1) % len(verts)]
            ln = math.hypot(wx - vx, wy - vy)
            nx, ny = (vy - wy) / ln, (wx - vx) / ln  # inward normal (counter-clockwise)
            o = nx * vx + ny * vy
            g0 = (nx * q0[0] + ny * q0[1]) / M0 - o
            gp = nx * qp[0] + ny * qp[1] - o
            mi = (math.inf if gp >= 0.0 else M0 * g0 / -gp) if g0 > 0.0 else 0.0
            if mi < best:
                best, edge = mi, names[i]
        return best, edge

    def moments(self, roll: float, axle_roll: float, arm: float, implement: float) -> Any:
        """``(S, p)``: the unloaded mass moment (3,) [kg·m] and the payload point (3,) [m],
        chassis frame (:func:`~loadtwin.dynamics.vehicle_com`), for :meth:`solve`."""
        m = self.machine
        phi = float(arm_phi_from_reading(m, arm))
        th4 = float(theta4_from_reading(m, implement))
        rel = 0.0 if self._rigid else axle_roll - roll
        vc = vehicle_com(m, phi, th4, 0.0, self.payload_point, axle_roll=rel)
        pl = loader_points(m, phi, th4, self.payload_point)["payload"]
        return [float(v) * self._M0 for v in vc.com_no_payload], (float(pl[0]), 0.0, float(pl[1]))

    def solve(
        self,
        pitch: float,
        roll: float,
        axle_roll: float,
        arm_angle: float,
        implement_angle: float,
        payload_mass: float,
        iterations: int = 8,
        *,
        moments: Any = None,
    ) -> CompliantTip:
        """Tipping payload from one state: readings [rad] (as :meth:`VehicleStability.evaluate`)
        and the payload carried now [kg].

        As the payload grows to ``m``, the wheel loads change by ``N(m) − N(now)``, the tyres
        and suspension deflect (:func:`deflection`), the chassis attitude changes and the
        contacts move under the wheel centres; ``m`` is iterated to the tipping payload of the
        deflected machine (at most ``iterations`` times, until it moves < 0.1 kg).

        Args:
            moments: :meth:`moments` of this state if the caller has them (the streaming path
                computes them per sample anyway).
        """
        if self._rigid:
            axle_roll = roll  # the axle rolls with the chassis (its reading is not used)
        if moments is None:
            moments = self.moments(roll, axle_roll, arm_angle, implement_angle)
        S0, p = moments
        a0 = self._axle_com(axle_roll - roll)
        S = [S0[k] - self._m_axle * a0[k] for k in range(3)]  # without the front axle
        att0 = (float(roll), float(pitch), float(axle_roll))
        cr = math.cos(roll)
        normal = (math.sin(pitch) * cr, -math.sin(roll), math.cos(pitch) * cr)  # chassis z
        rigid, edge = self._edges(S, p, att0, (0.0,) * 4, 0.0)
        N0 = self._loads(S, p, att0, payload_mass)
        m_tip, att, used = rigid, att0, 0
        for used in range(1, iterations + 1):  # noqa: B007 - `used` is reported
            if not math.isfinite(m_tip):
                break
            N = self._loads(S, p, att, m_tip)
            d = deflection(self.machine, [N[k] - N0[k] for k in range(4)])
            att = (att0[0] + d.roll, att0[1] + d.pitch, att0[2] + d.axle_roll)
            sl = self.slide(att0, payload_mass, N0, att, m_tip, N)
            m_new, edge = self._edges(S, p, att, d.shifts, d.pivot_shift, normal, sl)
            done = abs(m_new - m_tip) < CONVERGED_KG
            m_tip = m_new
            if done:
                break
        readings = {
            "pitch": att[1],
            "roll": att[0],
            "axle_roll": att[2],
            "arm_angle": arm_angle,
            "implement_angle": implement_angle,
        }
        return CompliantTip(m_tip, rigid, edge, readings, used)


def compliant_tipping_mass(
    machine: Machine,
    s0: dict[str, float],
    payload0: float,
    *,
    payload_point: Any = None,
    iterations: int = 8,
) -> tuple[float, dict[str, float]]:
    """Tipping payload [kg] from one state with the machine's compliance
    (:meth:`ComplianceModel.solve`): ``(m_tip, readings at the tip)``.

    Args:
        s0: Sensor readings (pitch, roll, axle_roll, arm_angle, implement_angle). payload0: the
            payload then [kg]. payload_point: in the implement frame; default the machine's.
    """
    s = s0
    tip = ComplianceModel(machine, payload_point).solve(
        s["pitch"],
        s["roll"],
        s["axle_roll"],
        s["arm_angle"],
        s["implement_angle"],
        payload0,
        iterations,
    )
    return tip.tipping_mass, tip.readings


@dataclass(frozen=True)
class ComplianceRefresh:
    """When :class:`CompliantTipping` recomputes its correction (the decimation rule).

    A refresh happens at the first sample, when the time goes backwards, and otherwise when at
    least ``min_interval`` [s] passed since the last refresh (no limit for samples without a
    time) **and** a reading moved beyond its step since then: pitch, roll, axle roll, arm or
    implement angle by ``angle_step`` [rad], the payload by ``mass_step`` [kg].
    """

    min_interval: float = 0.05
    angle_step: float = 0.005
    mass_step: float = 20.0


class CompliantTipping:
    """Cached compliance correction ``k = M_tip,compliant / M_tip,rigid`` (module docstring).

    Streaming and batch call :meth:`factor` sample by sample in time order, so both refresh at
    the same samples and give the same numbers. ``refreshes`` counts the refreshes, ``last``
    is the last :class:`CompliantTip`.
    """

    def __init__(self, model: ComplianceModel, refresh: ComplianceRefresh | None = None) -> None:
        self.model = model
        self.refresh = ComplianceRefresh() if refresh is None else refresh
        self.refreshes = 0
        self.reset()

    def reset(self) -> None:
        """Forget the cached correction (the next sample refreshes)."""
        self._t: float | None = None
        self._key: tuple[float, ...] | None = None
        self._k = 1.0
        self.last: CompliantTip | None = None

    @staticmethod
    def ratio(r: CompliantTip) -> float:
        """``k = min(1, M_tip,compliant / M_tip,rigid)``; 1 where either is not finite or not
        > 0. Capped at 1: the correction only lowers the tipping payload (on a side slope the
        model can predict a gain, the chassis rolling back onto its uphill tyres; the twin does
        not confirm it: the roll rows of ``docs/stability.md``)."""
        ok = math.isfinite(r.tipping_mass) and math.isfinite(r.rigid) and r.rigid > 0.0
        return min(1.0, r.tipping_mass / r.rigid) if ok else 1.0

    def due(self, t: float | None, key: tuple[float, ...]) -> bool:
        """Whether the sample with time ``t`` [s] and readings ``key`` (pitch, roll, axle_roll,
        arm, implement [rad], payload [kg]) refreshes (:class:`ComplianceRefresh`)."""
        if self._key is None:
            return True
        rf = self.refresh
        if t is not None and self._t is not None and math.isfinite(t):
            if t < self._t:
                return True
            if t - self._t < rf.min_interval:
                return False
        old = self._key
        for i in range(5):
            if abs(key[i] - old[i]) > rf.angle_step:
                return True
        return abs(key[5] - old[5]) > rf.mass_step

    def factor(
        self,
        t: float | None,
        pitch: float,
        roll: float,
        axle_roll: float,
        arm_angle: float,
        implement_angle: float,
        payload_mass: float,
        moments: Any = None,
    ) -> float:
        """The correction for this sample (refreshed first if :meth:`due`; a sample with a
        non-finite reading or payload leaves the cache as it is). ``moments``:
        :meth:`ComplianceModel.moments` of the sample, or None (computed on a refresh)."""
        key = (pitch, roll, axle_roll, arm_angle, implement_angle, payload_mass)
        if math.isfinite(
            pitch + roll + axle_roll + arm_angle + implement_angle + payload_mass
        ) and self.due(t, key):
            r = self.model.solve(*key, moments=moments)
            self._k = self.ratio(r)
            self._t, self._key, self.last = t, key, r
            self.refreshes += 1
        return self._k
