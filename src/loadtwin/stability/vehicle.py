"""Stability of a whole machine from its sensors and a payload estimate.

Glue between the machine file, the kinematics and the pure geometry of this package, for one
sample (streaming) or a whole log (batch). Per sample:

1. the wheel contacts and the front-axle pivot in the chassis frame (front contacts rolled
   about the pivot by the measured axle roll relative to the chassis), turned into the world
   frame by the IMU's roll and pitch (``R = Ry(pitch)·Rx(roll)``, ISO 8855; heading 0);
2. the front axle is on a stop when ``|roll − axle_roll|`` reaches ``front_axle.roll_stop``
   (a rigid front axle: always the four-wheel quadrilateral, the axle roll reading unused);
3. the support polygon projected along gravity (:func:`support_polygon`), cached while roll,
   pitch and axle roll stay the same (they change at the IMU rate, not the pressure rate);
4. the whole-vehicle COG (:func:`loadtwin.dynamics.vehicle_com`) with the payload at the
   implement's payload point, its margins (:func:`assess`) and the allowable weight
   (:func:`allowable_weight`) from the conservative end ``m̂ + k·σ`` of the estimate;
5. with ``compliance=True`` (the default) the tipping payload accounts for the attitude change
   that adding the payload causes (tyres and front suspension of the machine file, the ground
   taken parallel to the chassis now: :mod:`loadtwin.stability.compliance`):
   ``M_tip = k·M_tip,rigid`` with ``k <= 1`` the compliance correction (it never raises the
   rigid figure: :meth:`~loadtwin.stability.compliance.CompliantTipping.ratio`); the
   allowable weight and load ratio of the tipping and rated-capacity rules follow from that
   ``M_tip`` (``allowable = f·M_tip − (m̂ + k_σ·σ)``; the rear-axle-share rule is not a
   tipping limit and keeps its capacity). :meth:`VehicleStability.evaluate` solves ``k``
   for every sample; :meth:`VehicleStability.evaluate_log` and
   :meth:`FastVehicleStability.evaluate_one` refresh it by the decimation rule
   :class:`~loadtwin.stability.compliance.ComplianceRefresh` (the same samples in both, so
   the same numbers). The margins are those of the current state. ``compliance=False`` gives
   the rigid numbers of the current attitude.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from loadtwin.dynamics.com import attitude_matrix, vehicle_com
from loadtwin.kinematics.angles import arm_phi_from_reading, theta4_from_reading
from loadtwin.kinematics.forward import loader_points
from loadtwin.machine import Machine
from loadtwin.stability._common import TURN_RTOL
from loadtwin.stability.allowable import (
    AllowableWeight,
    RatedCapacityRule,
    RearAxleShareRule,
    Rule,
    TippingRule,
    allowable_weight,
)
from loadtwin.stability.assess import assess
from loadtwin.stability.compliance import ComplianceModel, ComplianceRefresh, CompliantTipping
from loadtwin.stability.polygon import PIVOT_NAME, AxleStop, SupportPolygon, support_polygon

F64 = NDArray[np.float64]
_WHEELS = ("fl", "fr", "rl", "rr")
# vertex and edge names of the support polygon (as support_polygon gives them)
_FLOAT_V: tuple[str, ...] = (PIVOT_NAME, "rl", "rr")
_FLOAT_E: tuple[str, ...] = ("front-left", "rear", "front-right")
_STOP_V: tuple[str, ...] = ("fr", "fl", "rl", "rr")
_STOP_E: tuple[str, ...] = ("front", "left", "rear", "right")
_POLY_FIELDS = frozenset(f.name for f in fields(SupportPolygon))


@dataclass(frozen=True)
class VehicleAssessment:
    """One sample's (or a batch's) stability.

    Attributes:
        polygon: The support polygon (for a batch: of the last sample).
        cog: Whole-vehicle COG with the payload [m], world frame, (3,) or (M, 3).
        margins: Signed distance of the projected COG to each edge [m], (K,) or (M, K).
        min_margin: Smallest margin [m]. critical_edge: The edge it belongs to.
        allowable: The allowable-weight result (remaining [kg], tipping mass [kg], load ratio;
            with the compliance if on).
        axle_on_stop: None, 'left', 'right' or 'rigid' (a rigid front axle).
        tipping_mass_rigid: The tipping mass without the compliance [kg].
    """

    polygon: SupportPolygon
    cog: F64
    margins: F64
    min_margin: Any
    critical_edge: Any
    allowable: AllowableWeight
    axle_on_stop: AxleStop
    tipping_mass_rigid: Any = None


def attitude_groups(att: NDArray[Any], ok: NDArray[np.bool_]) -> list[NDArray[np.intp]]:
    """Runs of consecutive usable samples that share one attitude.

    Args:
        att: (N, 3) roll, pitch, axle roll [rad] (held between IMU updates, so they repeat).
        ok: (N,) which samples to use.

    Returns:
        Index arrays, in time order; each run's samples have bit-identical attitudes, so one
        support polygon serves the whole run.
    """
    idx = np.flatnonzero(ok)
    if idx.size == 0:
        return []
    change = np.ones(idx.size, dtype=bool)
    change[1:] = np.any(att[idx[1:]] != att[idx[:-1]], axis=1)
    starts = np.flatnonzero(change)
    ends = np.append(starts[1:], idx.size)
    return [idx[a:b] for a, b in zip(starts, ends, strict=True)]


class VehicleStability:
    """Stability assessment of one machine (the nominal file, as an estimator sees it).

    Args:
        machine: The machine.
        rule: Allowable-weight rule (default :class:`TippingRule`).
        k_sigma: Coverage factor of the conservative payload ``m̂ + k·σ``.
        payload_point: Payload COG in the implement frame (x, z) [m]; default the machine's.
        compliance: Tipping payload with the machine's compliance (module docstring, step 5);
            False: rigid, at the current attitude.
        refresh: Decimation rule of the compliance correction (default
            :class:`~loadtwin.stability.compliance.ComplianceRefresh`).

    Attributes:
        compliance_model: The :class:`~loadtwin.stability.compliance.ComplianceModel` (None
            with ``compliance=False``).
    """

    def __init__(
        self,
        machine: Machine,
        rule: Rule | None = None,
        k_sigma: float = 2.0,
        payload_point: ArrayLike | None = None,
        *,
        compliance: bool = True,
        refresh: ComplianceRefresh | None = None,
    ) -> None:
        self.machine = machine
        self.rule: Rule = TippingRule() if rule is None else rule
        self.k_sigma = k_sigma
        ld = machine.spec.loader
        self.payload_point = np.asarray(
            ld.implement.payload_point if payload_point is None else payload_point, float
        )
        w = machine.spec.wheels
        fa = machine.spec.front_axle
        contacts = []
        for name in _WHEELS:
            wh = getattr(w, name)
            contacts.append([wh.center[0], wh.center[1], wh.center[2] - wh.radius])
        self._contacts_c = np.array(contacts)  # chassis frame [m]
        self._pivot_c = np.array(fa.pivot, dtype=float)
        self._rigid_axle = fa.rigid
        self._stop = math.inf if fa.roll_stop is None else fa.roll_stop
        self._cache_key: tuple[float, float, float] | None = None
        self._cache_poly: SupportPolygon | None = None
        self._cache_R: F64 | None = None
        self._cache_stop: AxleStop = None
        self.compliance = bool(compliance)
        self.refresh = ComplianceRefresh() if refresh is None else refresh
        self.compliance_model = (
            ComplianceModel(machine, self.payload_point) if self.compliance else None
        )

    # --- geometry -------------------------------------------------------------------------
    def contacts_world(self, roll: float, pitch: float, axle_roll: float) -> tuple[F64, F64]:
        """Wheel contacts (4, 3) fl, fr, rl, rr and the axle pivot (3,) [m], world frame.

        Args:
            roll, pitch: Chassis attitude, ISO 8855 [rad]. axle_roll: Front-axle roll [rad].
        """
        # axle relative to chassis, about the pivot's x axis (a rigid axle: none)
        rel = 0.0 if self._rigid_axle else axle_roll - roll
        c, s = np.cos(rel), np.sin(rel)
        pts = self._contacts_c.copy()
        off = pts[:2] - self._pivot_c
        pts[:2, 1] = self._pivot_c[1] + c * off[:, 1] - s * off[:, 2]
        pts[:2, 2] = self._pivot_c[2] + s * off[:, 1] + c * off[:, 2]
        R = attitude_matrix(roll, pitch)
        return pts @ R.T, R @ self._pivot_c

    def axle_stop(self, roll: float, axle_roll: float) -> AxleStop:
        """Which stop the front axle rests on.

        ``roll − axle_roll`` is the chassis roll relative to the axle (ISO 8855: positive left
        side up). Beyond ``+roll_stop`` the chassis leans right on the axle, so the front-right
        wheel carries it in roll: ``'right'``; beyond ``−roll_stop``: ``'left'``. A rigid front
        axle: always ``'rigid'`` (the four-wheel quadrilateral).
        """
        if self._rigid_axle:
            return "rigid"
        rel = roll - axle_roll
        if rel >= self._stop:
            return "right"
        if rel <= -self._stop:
            return "left"
        return None

    def polygon(self, roll: float, pitch: float, axle_roll: float) -> SupportPolygon:
        """The support polygon for one attitude (cached for repeated attitudes)."""
        key = (float(roll), float(pitch), float(axle_roll))
        if key != self._cache_key or self._cache_poly is None:
            contacts, pivot = self.contacts_world(*key)
            stop = self.axle_stop(key[0], key[2])
            self._cache_poly = support_polygon(contacts, pivot, stop)
            self._cache_R = attitude_matrix(key[0], key[1])
            self._cache_stop = stop
            self._cache_key = key
        return self._cache_poly

    # --- one sample or a batch ------------------------------------------------------------
    def _rigid(
        self,
        pitch: float,
        roll: float,
        axle_roll: float,
        arm_angle: ArrayLike,
        implement_angle: ArrayLike,
        payload_mass: ArrayLike,
        payload_sigma: ArrayLike = 0.0,
    ) -> VehicleAssessment:
        """:meth:`evaluate` without the compliance."""
        poly = self.polygon(roll, pitch, axle_roll)
        R = self._cache_R
        assert R is not None
        m = self.machine
        phi = arm_phi_from_reading(m, arm_angle)
        th4 = theta4_from_reading(m, implement_angle)
        rel = 0.0 if self._rigid_axle else axle_roll - roll
        com = vehicle_com(m, phi, th4, payload_mass, self.payload_point, axle_roll=rel)
        pp = loader_points(m, phi, th4, self.payload_point)["payload"]
        pp3 = np.stack([pp[..., 0], np.zeros(pp.shape[:-1]), pp[..., 1]], axis=-1)
        cog_w = com.com @ R.T
        a = assess(poly, cog_w)
        allow = allowable_weight(
            poly,
            com.com_no_payload @ R.T,
            com.mass_no_payload,
            pp3 @ R.T,
            payload_mass,
            payload_sigma,
            k_sigma=self.k_sigma,
            rule=self.rule,
        )
        return VehicleAssessment(
            polygon=poly,
            cog=cog_w,
            margins=a.margins,
            min_margin=a.min_margin,
            critical_edge=a.critical_edge,
            allowable=allow,
            axle_on_stop=self._cache_stop,
            tipping_mass_rigid=allow.tipping_mass,
        )

    def _corrected(self, va: VehicleAssessment, k: Any) -> VehicleAssessment:
        """``va`` with the tipping mass scaled by the compliance correction ``k``."""
        aw = va.allowable
        tip: Any = np.asarray(k) * aw.tipping_mass
        cap: Any
        allow: Any
        ratio: Any
        if isinstance(self.rule, RearAxleShareRule):  # not a tipping limit: capacity unchanged
            cap, allow, ratio = aw.capacity, aw.allowable, aw.load_ratio
        else:
            f = self.rule.factor if isinstance(self.rule, RatedCapacityRule) else 1.0
            cap = f * tip
            allow = cap - aw.payload_conservative
            with np.errstate(divide="ignore", invalid="ignore"):
                ratio = np.where(cap == 0.0, np.inf, aw.payload_conservative / cap)
        if np.ndim(tip) == 0:
            tip, cap, allow, ratio = (float(v) for v in (tip, cap, allow, ratio))
        aw = replace(aw, tipping_mass=tip, capacity=cap, allowable=allow, load_ratio=ratio)
        return replace(va, allowable=aw)

    def evaluate(
        self,
        pitch: float,
        roll: float,
        axle_roll: float,
        arm_angle: ArrayLike,
        implement_angle: ArrayLike,
        payload_mass: ArrayLike,
        payload_sigma: ArrayLike = 0.0,
    ) -> VehicleAssessment:
        """Stability at one attitude, for one or several loader states and payloads.

        With the compliance on, its correction is solved for every sample (no cache; the log
        and streaming paths refresh it by the decimation rule instead).

        Args:
            pitch, roll, axle_roll: ISO 8855 [rad] (one attitude).
            arm_angle, implement_angle: Sensor readings [rad], scalar or (M,).
            payload_mass: Estimated payload [kg], scalar or (M,). payload_sigma: Its 1σ [kg].
        """
        va = self._rigid(
            pitch, roll, axle_roll, arm_angle, implement_angle, payload_mass, payload_sigma
        )
        model = self.compliance_model
        if model is None:
            return va
        a, i, m = np.broadcast_arrays(
            *(np.asarray(v, float) for v in (arm_angle, implement_angle, payload_mass))
        )
        flat = zip(a.ravel().tolist(), i.ravel().tolist(), m.ravel().tolist(), strict=True)
        k = [CompliantTipping.ratio(model.solve(pitch, roll, axle_roll, *x)) for x in flat]
        return self._corrected(va, np.reshape(k, a.shape))

    def evaluate_log(
        self, df: Any, payload_mass: ArrayLike, payload_sigma: ArrayLike = 0.0
    ) -> dict[str, NDArray[Any]]:
        """Per-sample stability over a log (pandas DataFrame with the schema's columns).

        Samples sharing an attitude (roll, pitch, axle roll held between IMU updates) are
        evaluated together. Returns arrays: ``min_margin`` [m], ``critical_edge`` (str),
        ``allowable_kg`` [kg], ``tipping_mass`` [kg], ``tipping_mass_rigid`` [kg] (without
        the compliance), ``load_ratio`` [-], ``cog_x/y/z`` [m] (world), and ``margin_<edge>``
        [m] for the edges of each sample's polygon (NaN where the polygon has no such edge).
        With the compliance, the samples go through the decimated correction in order (the
        ``t`` column, if any, gives the refresh times): as the streaming path.
        """
        n = len(df)
        pm = np.broadcast_to(np.asarray(payload_mass, float), (n,))
        ps = np.broadcast_to(np.asarray(payload_sigma, float), (n,))
        att = df[["roll", "pitch", "axle_roll"]].to_numpy(float)
        arm = df["arm_angle"].to_numpy(float)
        imp = df["implement_angle"].to_numpy(float)
        out: dict[str, NDArray[Any]] = {
            k: np.full(n, np.nan)
            for k in (
                "min_margin",
                "allowable_kg",
                "tipping_mass",
                "load_ratio",
                "cog_x",
                "cog_y",
                "cog_z",
            )
        }
        out["critical_edge"] = np.full(n, "", dtype=object)
        ok = np.isfinite(att).all(axis=1) & np.isfinite(arm) & np.isfinite(imp) & np.isfinite(pm)
        idx = np.flatnonzero(ok)
        if idx.size == 0:
            return out
        for rows in attitude_groups(att, ok):
            r, p, ax = att[rows[0]]
            va = self._rigid(
                p,
                r,
                ax,
                arm[rows],
                imp[rows],
                pm[rows],
                np.where(np.isfinite(ps[rows]), ps[rows], 0.0),
            )
            out["min_margin"][rows] = va.min_margin
            out["critical_edge"][rows] = va.critical_edge
            out["allowable_kg"][rows] = va.allowable.allowable
            out["tipping_mass"][rows] = va.allowable.tipping_mass
            out["load_ratio"][rows] = va.allowable.load_ratio
            for k, col in enumerate(("cog_x", "cog_y", "cog_z")):
                out[col][rows] = va.cog[:, k]
            for k, name in enumerate(va.polygon.edge_names):
                col = f"margin_{name}"
                if col not in out:
                    out[col] = np.full(n, np.nan)
                out[col][rows] = va.margins[:, k]
        out["tipping_mass_rigid"] = out["tipping_mass"].copy()
        if self.compliance_model is not None:
            self._compliance_log(df, out, idx, att, arm, imp, pm, ps)
        return out

    def _compliance_log(
        self,
        df: Any,
        out: dict[str, Any],
        idx: Any,
        att: F64,
        arm: F64,
        imp: F64,
        pm: Any,
        ps: Any,
    ) -> None:
        """Apply the decimated compliance correction to the rows ``idx`` of ``out`` (in time
        order, by the same rule and cache as :meth:`FastVehicleStability.evaluate_one`)."""
        model = self.compliance_model
        assert model is not None
        cache = CompliantTipping(model, self.refresh)
        t = df["t"].to_numpy(float).tolist() if "t" in df else None
        rows = att[idx].tolist()
        arm_l, imp_l, pm_l = arm[idx].tolist(), imp[idx].tolist(), np.asarray(pm)[idx].tolist()
        k = np.ones(len(out["tipping_mass"]))
        for j, i in enumerate(idx.tolist()):
            r, p, ax = rows[j]
            k[i] = cache.factor(None if t is None else t[i], p, r, ax, arm_l[j], imp_l[j], pm_l[j])
        tip = k * out["tipping_mass_rigid"]
        out["tipping_mass"] = tip
        if not isinstance(self.rule, RearAxleShareRule):
            f = self.rule.factor if isinstance(self.rule, RatedCapacityRule) else 1.0
            cap = f * tip
            m_cons = pm + self.k_sigma * np.where(np.isfinite(ps), ps, 0.0)
            out["allowable_kg"] = cap - m_cons
            with np.errstate(divide="ignore", invalid="ignore"):
                out["load_ratio"] = np.where(cap == 0.0, np.inf, m_cons / cap)


@dataclass(frozen=True)
class FastAssessment:
    """Result of :meth:`FastVehicleStability.evaluate` (plain floats, one sample).

    Attributes:
        margins: Per-edge margins [m]. edge_names: Their names. min_margin [m],
        critical_edge: smallest margin and its edge. allowable_kg [kg], tipping_mass [kg],
        load_ratio [-] (conservative payload / capacity). cog: World COG (x, y, z) [m].
        polygon: The support polygon (one object per attitude; on the plain-float path its
        NumPy attributes are built when first read). tipping_mass_rigid [kg]: without the
        compliance.
    """

    margins: tuple[float, ...]
    edge_names: tuple[str, ...]
    min_margin: float
    critical_edge: str
    allowable_kg: float
    tipping_mass: float
    load_ratio: float
    cog: tuple[float, float, float]
    polygon: SupportPolygon
    tipping_mass_rigid: float = math.nan


class _FloatPolygon(SupportPolygon):
    """The support polygon of :meth:`FastVehicleStability.evaluate_one`, built lazily.

    The streaming path computes the polygon in plain floats (world x, y); this object carries
    ``edge_names``, ``vertex_names`` and ``mode`` from that, ``vertices_2d`` from its vertices
    on first access, and every other :class:`SupportPolygon` attribute on first access from
    :func:`~loadtwin.stability.polygon.support_polygon` of the same attitude (the NumPy path of
    :meth:`VehicleStability.polygon`; the same numbers to rounding).
    """

    def __init__(
        self,
        owner: VehicleStability,
        attitude: tuple[float, float, float],
        stop: AxleStop,
        verts: tuple[tuple[float, float], ...],
        heading: tuple[float, float],
        vertex_names: tuple[str, ...],
        edge_names: tuple[str, ...],
        mode: str,
    ) -> None:
        d = self.__dict__
        d["_source"] = (owner, attitude, stop, verts, heading)
        d["vertex_names"] = vertex_names
        d["edge_names"] = edge_names
        d["mode"] = mode

    def __getattr__(self, name: str) -> Any:
        # only called for attributes not set yet: the lazily built SupportPolygon fields
        d = self.__dict__
        if name not in _POLY_FIELDS or "_source" not in d:
            raise AttributeError(name)
        owner, attitude, stop, verts, (hx, hy) = d["_source"]
        if name == "vertices_2d":  # world (x, y) → the frame (e1, e2) of the heading
            h = math.hypot(hx, hy)
            ex, ey = hx / h, hy / h
            v2 = np.array([(x * ex + y * ey, y * ex - x * ey) for x, y in verts])
            v2.flags.writeable = False
            d[name] = v2
            return v2
        contacts, pivot = owner.contacts_world(*attitude)
        full = support_polygon(contacts, pivot, stop)
        for f in _POLY_FIELDS - d.keys() - {"vertices_2d"}:
            d[f] = getattr(full, f)
        return d[name]


class FastVehicleStability(VehicleStability):
    """The streaming path: the same mathematics as :meth:`VehicleStability.evaluate` for one
    sample, in plain floats (its cost: ``loadtwin bench``, section ``stream``), tested equal to
    it.

    Margins are linear in the COG: per attitude (cached) ``margin_i = a_i·c − o_i`` with
    ``a_i = n_iᵀ·E·R`` (n_i the inward edge normal in the gravity plane, E its basis, R the
    attitude), c the COG in the chassis frame. The polygon and these rows are rebuilt in plain
    floats at each new attitude (:meth:`_attitude_floats`, no NumPy); the returned
    :class:`SupportPolygon` builds its arrays only when they are read. The tipping mass on
    edge i is the payload m with
    ``a_i·(S + m·p) / (M0 + m) − o_i = 0``: ``m_i = M0·g0_i / −gp_i`` with g0_i the unloaded
    margin and gp_i the payload point's margin (the same formula as :func:`allowable_weight`).
    Supports the tipping and rated-capacity rules; other rules fall back to the general path.

    With the compliance on, the correction comes from :attr:`compliance_cache` (refreshed by
    the decimation rule, so pass the sample time ``t``): the same numbers as
    :meth:`VehicleStability.evaluate_log` on the same samples. A refresh runs at most once per
    ``refresh.min_interval``.
    """

    def __init__(
        self,
        machine: Machine,
        rule: Rule | None = None,
        k_sigma: float = 2.0,
        payload_point: ArrayLike | None = None,
        *,
        compliance: bool = True,
        refresh: ComplianceRefresh | None = None,
    ) -> None:
        super().__init__(
            machine, rule, k_sigma, payload_point, compliance=compliance, refresh=refresh
        )
        model = self.compliance_model
        self.compliance_cache = None if model is None else CompliantTipping(model, self.refresh)
        self._factor: float | None = None
        if isinstance(self.rule, TippingRule):
            self._factor = 1.0
        elif isinstance(self.rule, RatedCapacityRule):
            self._factor = float(self.rule.factor)
        s = machine.spec
        ld = s.loader
        mom = np.array(s.chassis.cog, float) * s.chassis.mass
        for b in s.ballast:
            mom = mom + b.mass * np.array(b.cog, float)
        self._S_fixed = tuple(float(v) for v in mom)
        self._m_fa = s.front_axle.mass
        self._fa_off = tuple(float(v) for v in np.array(s.front_axle.cog) - self._pivot_c)
        ac, ic = ld.arm_cylinder, ld.implement_cylinder
        self._M0 = float(machine.total_mass)  # [kg] everything but the payload
        sa, si = s.sensors.arm_angle, s.sensors.implement_angle
        self._sa = (float(sa.sign), sa.zero_offset)
        self._si = (float(si.sign), si.zero_offset)
        self._A = (float(ld.arm_pivot[0]), float(ld.arm_pivot[1]))
        self._a3 = ld.arm.length
        # plain floats (np.float64 scalars would make every per-sample operation slower)
        self._arm = tuple(
            float(v)
            for v in (ld.arm.mass, ld.arm.r * np.cos(ld.arm.alpha), ld.arm.r * np.sin(ld.arm.alpha))
        )
        self._imp = tuple(
            float(v)
            for v in (
                ld.implement.mass,
                ld.implement.r * np.cos(ld.implement.alpha),
                ld.implement.r * np.sin(ld.implement.alpha),
            )
        )
        self._pp = (float(self.payload_point[0]), float(self.payload_point[1]))
        self._acyl = (
            ac.count * ac.mass_barrel,
            ac.count * ac.mass_rod,
            0.5 * ac.l_min,
            tuple(ac.barrel),
            tuple(ac.rod),
        )
        self._icyl = (
            ic.count * ic.mass_barrel,
            ic.count * ic.mass_rod,
            0.5 * ic.l_min,
            tuple(ic.barrel),
            tuple(ic.rod),
        )
        self._fkey: tuple[float, float, float] | None = None
        self._fpoly: SupportPolygon | None = None
        self._rows: tuple[tuple[float, float, float, float], ...] = ()
        self._Rt: tuple[tuple[float, ...], ...] = ()
        self._axle_mom = (0.0, 0.0, 0.0)
        # plain-float polygon (_attitude_floats): contacts in the chassis frame, the front ones
        # as (x, y, z) − pivot in y and z; the degeneracy tolerance 1e-9 × the contacts' size
        cf = [tuple(float(v) for v in row) for row in self._contacts_c]
        self._pivot_f = tuple(float(v) for v in self._pivot_c)
        py, pz = self._pivot_f[1], self._pivot_f[2]
        self._front_off = tuple((x, y - py, z - pz) for x, y, z in cf[:2])
        self._rear_f = tuple(cf[2:])
        self._tol = 1e-9 * float(np.ptp(self._contacts_c, axis=0).max())

    def _attitude(self, roll: float, pitch: float, axle_roll: float) -> None:
        """Per-attitude constants of :meth:`evaluate_one`: the support polygon, the margin rows
        ``(a_i, o_i)``, ``R`` and the front axle's mass moment. Plain floats
        (:meth:`_attitude_floats`); degenerate or non-finite geometry goes through the NumPy
        path (:meth:`_attitude_numpy`), which raises as :meth:`VehicleStability.polygon`."""
        try:
            done = self._attitude_floats(roll, pitch, axle_roll)
        except (ValueError, ZeroDivisionError, OverflowError):
            done = False
        if not done:
            self._attitude_numpy(roll, pitch, axle_roll)
        self._fkey = (roll, pitch, axle_roll)

    def _axle_moment(self, c: float, s: float) -> None:
        """Mass moment of the front axle [kg·m], chassis frame, rolled by ``(cos, sin)``."""
        ox, oy, oz = self._fa_off
        px, py, pz = self._pivot_f
        m = self._m_fa
        self._axle_mom = (m * (px + ox), m * (py + c * oy - s * oz), m * (pz + s * oy + c * oz))

    def _attitude_floats(self, roll: float, pitch: float, axle_roll: float) -> bool:
        """:meth:`_attitude` in plain floats; False (nothing set) for degenerate geometry.

        The mathematics of :func:`~loadtwin.stability.polygon.support_polygon` on
        :meth:`contacts_world` with gravity ``(0, 0, −1)``: its 2D frame (heading ``e1``,
        ``e2 = up × e1``) is a rotation of the world (x, y), so the margin rows are built in
        world (x, y) (``a_i = n_iᵀ·R`` with ``n_i`` the inward normal there), the pivot point
        is the point of fl–fr on the line through the pivot along the heading, and the checks
        are those of ``support_polygon`` (heading, track, wheelbase, edge lengths, convexity).
        """
        cr, sr, cp, sp = math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch)
        r01, r02 = sp * sr, sp * cr  # R = Ry·Rx; world (x, y) = rows 0 and 1 (0, cr, −sr)
        rel = 0.0 if self._rigid_axle else axle_roll - roll
        c, s = math.cos(rel), math.sin(rel)
        px, py, pz = self._pivot_f
        (x, oy, oz), (x1, oy1, oz1) = self._front_off  # front wheels roll about the pivot
        y, z = py + c * oy - s * oz, pz + s * oy + c * oz
        flx, fly = cp * x + r01 * y + r02 * z, cr * y - sr * z
        y, z = py + c * oy1 - s * oz1, pz + s * oy1 + c * oz1
        frx, fry = cp * x1 + r01 * y + r02 * z, cr * y - sr * z
        (x, y, z), (x1, y1, z1) = self._rear_f
        rlx, rly = cp * x + r01 * y + r02 * z, cr * y - sr * z
        rrx, rry = cp * x1 + r01 * y1 + r02 * z1, cr * y1 - sr * z1
        hx, hy = flx + frx - rlx - rrx, fly + fry - rly - rry  # twice the heading
        ux, uy = frx - flx, fry - fly  # front contact line fl → fr
        lat = hx * uy - hy * ux  # |h|·(lateral distance fl → fr)
        bx, by = 0.5 * (rlx + rrx) - flx, 0.5 * (rly + rry) - fly
        behind = uy * bx - ux * by  # |u|·(distance of the rear-axle midpoint behind fl–fr)
        tol2 = self._tol * self._tol
        h2 = hx * hx + hy * hy
        if not (h2 > 4.0 * tol2 and lat * lat > tol2 * h2):
            return False
        if not behind * behind > tol2 * (ux * ux + uy * uy):
            return False
        stop = self.axle_stop(roll, axle_roll)
        verts: tuple[tuple[float, float], ...]
        if stop is None:  # floating: (pivot point on fl–fr, rl, rr)
            pwx, pwy = cp * px + r01 * py + r02 * pz, cr * py - sr * pz
            t = (hx * (pwy - fly) - hy * (pwx - flx)) / lat
            verts = ((flx + t * ux, fly + t * uy), (rlx, rly), (rrx, rry))
            vnames, enames, mode = _FLOAT_V, _FLOAT_E, "floating"
        else:
            verts = ((frx, fry), (flx, fly), (rlx, rly), (rrx, rry))
            vnames, enames = _STOP_V, _STOP_E
            mode = "rigid" if stop == "rigid" else f"stop-{stop}"
        rows = []
        normals = []
        tol = self._tol
        wx, wy = verts[-1]
        for vx, vy in verts:  # edges K−1, 0, 1, …, K−2: from the previous vertex (w) to v
            dx, dy = vx - wx, vy - wy
            ln = math.hypot(dx, dy)
            if not ln > tol:
                return False
            nx, ny = -dy / ln, dx / ln  # inward normal (counter-clockwise)
            normals.append((nx, ny))
            rows.append((nx * cp, nx * r01 + ny * cr, nx * r02 - ny * sr, nx * wx + ny * wy))
            wx, wy = vx, vy
        rows.append(rows.pop(0))  # edge 0 first, as support_polygon
        mx, my = normals[-1]
        for nx, ny in normals:  # strictly convex, counter-clockwise: every turn to the left
            if not mx * ny - my * nx > TURN_RTOL:
                return False
            mx, my = nx, ny
        self._rows = tuple(rows)
        self._Rt = ((cp, r01, r02), (0.0, cr, -sr), (-sp, cp * sr, cp * cr))
        self._axle_moment(c, s)
        att = (roll, pitch, axle_roll)
        self._fpoly = _FloatPolygon(self, att, stop, verts, (hx, hy), vnames, enames, mode)
        return True

    def _attitude_numpy(self, roll: float, pitch: float, axle_roll: float) -> None:
        """:meth:`_attitude` by :meth:`VehicleStability.polygon` (NumPy)."""
        poly = self.polygon(roll, pitch, axle_roll)
        R = self._cache_R
        assert R is not None
        A = poly.normals @ poly.basis @ R  # (K, 3)
        self._rows = tuple(
            (float(a[0]), float(a[1]), float(a[2]), float(o))
            for a, o in zip(A, poly.offsets, strict=True)
        )
        self._Rt = tuple(tuple(float(v) for v in row) for row in R)
        rel = 0.0 if self._rigid_axle else axle_roll - roll
        self._axle_moment(math.cos(rel), math.sin(rel))
        self._fpoly = poly

    def evaluate_one(
        self,
        pitch: float,
        roll: float,
        axle_roll: float,
        arm_angle: float,
        implement_angle: float,
        payload_mass: float,
        payload_sigma: float = 0.0,
        t: float | None = None,
    ) -> FastAssessment:
        """One sample; arguments as :meth:`VehicleStability.evaluate` (scalars), ``t`` the
        sample time [s] for the compliance refresh (None: refresh on the reading steps only)."""
        cache = self.compliance_cache
        if self._factor is None:
            va = self._rigid(
                pitch, roll, axle_roll, arm_angle, implement_angle, payload_mass, payload_sigma
            )
            if cache is not None:
                k = cache.factor(
                    t, pitch, roll, axle_roll, arm_angle, implement_angle, payload_mass
                )
                va = self._corrected(va, k)
            return FastAssessment(
                tuple(float(v) for v in va.margins),
                va.polygon.edge_names,
                float(va.min_margin),
                str(va.critical_edge),
                float(va.allowable.allowable),
                float(va.allowable.tipping_mass),
                float(va.allowable.load_ratio),
                (float(va.cog[0]), float(va.cog[1]), float(va.cog[2])),
                va.polygon,
                float(va.tipping_mass_rigid),
            )
        if (roll, pitch, axle_roll) != self._fkey:
            self._attitude(roll, pitch, axle_roll)
        poly = self._fpoly
        assert poly is not None
        phi = self._sa[0] * (arm_angle - self._sa[1])
        th4 = self._si[0] * (implement_angle - self._si[1])
        c, s = math.cos(phi), math.sin(phi)
        psi = phi + th4
        c2, s2 = math.cos(psi), math.sin(psi)
        ax, az = self._A
        bx, bz = ax + self._a3 * c, az + self._a3 * s
        ma, lax, laz = self._arm
        mi, lix, liz = self._imp
        mx = ma * (ax + c * lax - s * laz) + mi * (bx + c2 * lix - s2 * liz)
        mz = ma * (az + s * lax + c * laz) + mi * (bz + s2 * lix + c2 * liz)
        # arm cylinder: barrel on the chassis, rod on the arm
        mb, mr, h, (b0, b1), (r0, r1) = self._acyl
        rx, rz = ax + c * r0 - s * r1, az + s * r0 + c * r1
        dx, dz = rx - b0, rz - b1
        inv = h / math.hypot(dx, dz)
        mx += mb * (b0 + inv * dx) + mr * (rx - inv * dx)
        mz += mb * (b1 + inv * dz) + mr * (rz - inv * dz)
        # implement cylinder: barrel on the arm, rod on the implement
        mb, mr, h, (b0, b1), (r0, r1) = self._icyl
        gx, gz = ax + c * b0 - s * b1, az + s * b0 + c * b1
        rx, rz = bx + c2 * r0 - s2 * r1, bz + s2 * r0 + c2 * r1
        dx, dz = rx - gx, rz - gz
        inv = h / math.hypot(dx, dz)
        mx += mb * (gx + inv * dx) + mr * (rx - inv * dx)
        mz += mb * (gz + inv * dz) + mr * (rz - inv * dz)
        p0, p1 = self._pp
        px, pz = bx + c2 * p0 - s2 * p1, bz + s2 * p0 + c2 * p1
        am = self._axle_mom
        S0 = (
            self._S_fixed[0] + am[0] + mx,
            self._S_fixed[1] + am[1],
            self._S_fixed[2] + am[2] + mz,
        )
        M0 = self._M0
        m = payload_mass
        mt = M0 + m
        cx, cy, cz = (S0[0] + m * px) / mt, S0[1] / mt, (S0[2] + m * pz) / mt
        margins = []
        m_tip = math.inf
        tip_i = -1
        crit = -1
        mn = math.inf
        for i, (a0, a1, a2, o) in enumerate(self._rows):
            mg = a0 * cx + a1 * cy + a2 * cz - o
            margins.append(mg)
            if mg < mn:
                mn, crit = mg, i
            g0 = (a0 * S0[0] + a1 * S0[1] + a2 * S0[2]) / M0 - o
            gp = a0 * px + a2 * pz - o
            cross = (math.inf if gp >= 0.0 else M0 * g0 / -gp) if g0 > 0.0 else 0.0
            if cross < m_tip:
                m_tip, tip_i = cross, i
        m_rigid = m_tip
        if cache is not None:
            m_tip = m_rigid * cache.factor(
                t, pitch, roll, axle_roll, arm_angle, implement_angle, m, (S0, (px, 0.0, pz))
            )
        m_cons = m + self.k_sigma * payload_sigma
        capacity = self._factor * m_tip
        ratio = math.inf if capacity == 0.0 else m_cons / capacity
        Rt = self._Rt
        cog = (
            Rt[0][0] * cx + Rt[0][1] * cy + Rt[0][2] * cz,
            Rt[1][0] * cx + Rt[1][1] * cy + Rt[1][2] * cz,
            Rt[2][0] * cx + Rt[2][1] * cy + Rt[2][2] * cz,
        )
        del tip_i
        return FastAssessment(
            tuple(margins),
            poly.edge_names,
            mn,
            poly.edge_names[crit],
            capacity - m_cons,
            m_tip,
            ratio,
            cog,
            poly,
            m_rigid,
        )
