"""The real pipeline behind the service: payload estimate + tip-over stability, per sample.

:class:`AssessmentPipeline` implements :class:`~loadtwin.realtime.service.Pipeline`. For each
sample ``{'t': [s], channel: value [SI], ...}``:

1. ``estimator.update(sample)`` gives ``payload_mass``, ``payload_mass_mvrms``,
   ``payload_sigma`` and ``valid`` (the estimators' streaming contract, ``loadtwin.estimation``).
2. The **payload used** for stability (``payload="conservative"``, the default) is the larger of
   the estimator's per-sample estimate ``payload_mass`` and its 10 s moving-window figure
   ``payload_mass_mvrms`` (the operator's number), with its sigma, when the estimate is valid
   and finite: the window lags a change of load by up to its length (after a fill it reads
   low for up to 10 s, while the per-sample estimate follows within the state filter's delay,
   ``estimator.estimate_lag``); after a dump the window keeps the heavier figure. While the
   load grows, the per-sample estimate also reads low, by its lag times the rate of growth:
   :class:`loadtwin.signals.RiseLead` adds that back (``τ·max(0, ṁ)``, τ the estimator's
   ``estimate_lag``; ``lead=False`` leaves it out). ``"mvrms"`` or ``"instant"`` take one of
   the two (the lead goes with the per-sample estimate). While the estimator is not valid,
   the last valid payload is held for ``hold_s`` seconds of sample time; without any, the
   COG, margins and allowable weight are NaN and the status is ``unknown``.
3. COG, support polygon, margins and allowable weight come from
   :class:`loadtwin.stability.FastVehicleStability` (the stability package's machine-level
   helper; plain floats per sample, the support polygon cached per attitude): the payload at
   the implement's ``payload_point``, the attitude ``R = Ry(pitch)·Rx(roll)`` (yaw 0, chassis
   origin at the world origin), the front contacts rolled with the axle by
   ``axle_roll − roll`` about its pivot, the allowable weight under ``rule`` from the
   conservative end of the payload ``m + lead + k_sigma·sigma`` (the lead: step 2). With
   ``compliance=True`` (default) the tipping payload (and the allowable weight and load ratio
   from it) accounts for the attitude change that adding the load causes (tyres, their
   contact patches and the suspension of the machine file;
   :mod:`loadtwin.stability.compliance`); its correction is cached and refreshed by the
   decimation rule (``refresh``), the same as ``VehicleStability.evaluate_log`` on the same
   samples. ``compliance=False``: the rigid numbers of the current attitude.
4. **Status**: :class:`loadtwin.stability.StatusMonitor` (hysteresis) on the minimum margin
   and the load ratio; ``unknown`` without a usable payload and on a sensor fault (a NaN or
   infinite attitude or angle channel, and with ``dynamic`` the IMU's ``acc_x/y/z``, or a
   sample without them). A timestamp going backwards (a replay restarted)
   resets the monitor (and the estimator, if it has ``reset()``).

:func:`reference_evaluation` computes the same numbers by calling the pieces directly
(``vehicle_com``, ``attitude_matrix``, ``support_polygon``, ``assess``, ``allowable_weight``:
the rigid numbers); ``tests/test_pipeline.py`` checks that the pipeline agrees with it and
prints the per-sample cost.
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Mapping
from typing import Any, Literal, Protocol

import numpy as np
from numpy.typing import NDArray

from loadtwin.dynamics import attitude_matrix, vehicle_com
from loadtwin.estimation.weighing import EVENT_CODES, BucketTracker, WeighingConfig
from loadtwin.estimation.weighing.loads import LoadBook
from loadtwin.io.schema import SENSOR_NAMES
from loadtwin.kinematics import (
    arm_phi_from_reading,
    loader_points,
    theta4_from_reading,
    to_chassis_3d,
)
from loadtwin.machine import Machine
from loadtwin.realtime.service import PipelineResult
from loadtwin.signals import RiseLead, WindowStats
from loadtwin.stability import (
    AxleStop,
    ComplianceRefresh,
    FastVehicleStability,
    RatedCapacityRule,
    RearAxleShareRule,
    Rule,
    StatusMonitor,
    StatusThresholds,
    TippingRule,
    allowable_weight,
    assess,
    support_polygon,
)
from loadtwin.stability.dynamic import ACC_COLUMNS as _ACC
from loadtwin.stability.dynamic import HORIZON_S as DYNAMIC_HORIZON_S
from loadtwin.stability.dynamic import UNASSESSED as _DYN_UNASSESSED
from loadtwin.stability.dynamic import DynamicStability, DynamicStream
from loadtwin.stability.vehicle import VehicleStability

__all__ = [
    "RULE_NAMES",
    "AssessmentPipeline",
    "Estimator",
    "make_rule",
    "reference_evaluation",
]

F64 = NDArray[np.float64]

RULE_NAMES: tuple[str, ...] = ("tipping", "rated-capacity", "rear-axle-share")
"""Names accepted by :func:`make_rule` (and ``loadtwin serve --rule``)."""

_NAN = math.nan
_INF = math.inf
_WHEELS = ("fl", "fr", "rl", "rr")


class Estimator(Protocol):
    """The streaming payload estimator contract (``loadtwin.estimation``)."""

    def update(self, sample: Mapping[str, float]) -> Mapping[str, Any]:
        """One sample in; a row with ``payload_mass``, ``payload_mass_mvrms``,
        ``payload_sigma`` [kg] and ``valid`` out."""
        ...


def make_rule(rule: str | Rule, machine: Machine | None = None) -> Rule:
    """An allowable-weight rule from its name (or a rule, returned as is).

    ``tipping``: the static tipping payload. ``rated-capacity``: the ISO 14397-1 factor of the
    machine's implement kind (bucket 0.5, pallet forks 0.8). ``rear-axle-share``: rear axle
    keeps >= 20 % of the machine mass (preset ``minimum-20``).

    Raises:
        ValueError: Unknown name.
    """
    if isinstance(rule, TippingRule | RatedCapacityRule | RearAxleShareRule):
        return rule
    if rule == "tipping":
        return TippingRule()
    if rule == "rated-capacity":
        kind = machine.spec.loader.implement.kind if machine is not None else "bucket"
        return RatedCapacityRule.preset(kind)
    if rule == "rear-axle-share":
        return RearAxleShareRule.preset("minimum-20")
    raise ValueError(f"unknown rule {rule!r}; known: {', '.join(RULE_NAMES)}")


def axle_stop(machine: Machine, roll: float, axle_roll: float) -> AxleStop:
    """Which stop the front axle rests on (``docs/conventions.md``, ``support_polygon``).

    The chassis rolled left-side-down relative to the axle (``roll − axle_roll <= −stop``)
    rests on the stop that the front-left wheel carries: ``"left"``; the mirror case
    ``"right"``.
    """
    fa = machine.spec.front_axle
    if fa.roll_stop is None:  # a rigid front axle: the four-wheel quadrilateral
        return "rigid"
    rel = roll - axle_roll
    lim = fa.roll_stop
    if rel <= -lim:
        return "left"
    if rel >= lim:
        return "right"
    return None


def contacts_chassis(machine: Machine, axle_rel: float) -> tuple[F64, F64]:
    """Tyre contacts fl, fr, rl, rr (4, 3) and the front-axle pivot (3,), chassis frame [m].

    A contact is below its wheel centre by the static loaded radius (drawing pose); the front
    ones are rolled with the axle by ``axle_rel`` [rad] (axle relative to the chassis) about
    the pivot's x axis.
    """
    w = machine.spec.wheels
    piv = np.array(machine.spec.front_axle.pivot, dtype=float)
    c, s = math.cos(axle_rel), math.sin(axle_rel)
    out = np.empty((4, 3))
    for k, name in enumerate(_WHEELS):
        wh = getattr(w, name)
        p = np.array((wh.center[0], wh.center[1], wh.center[2] - wh.radius))
        if k < 2:
            d = p - piv
            p = piv + np.array((d[0], c * d[1] - s * d[2], s * d[1] + c * d[2]))
        out[k] = p
    return out, piv


def reference_evaluation(
    machine: Machine,
    sample: Mapping[str, float],
    payload_mass: float,
    payload_sigma: float,
    *,
    rule: Rule = TippingRule(),  # noqa: B008 - frozen dataclass
    k_sigma: float = 2.0,
) -> dict[str, Any]:
    """The stability numbers of one sample, by calling the library pieces one by one.

    Slow (vectorized NumPy on single samples, full validation): the executable definition of
    what the pipeline computes, for tests. Returns ``cog`` (3,) [m] world, ``polygon`` (K, 2)
    [m], ``edge_names``, ``margins`` (K,) [m], ``min_margin`` [m], ``critical_edge``,
    ``allowable_kg``, ``tipping_mass`` [kg], ``load_ratio`` [-], ``axle_on_stop``.
    """
    roll, pitch = float(sample["roll"]), float(sample["pitch"])
    axle_roll = float(sample["axle_roll"])
    rel = 0.0 if machine.spec.front_axle.rigid else axle_roll - roll
    phi = float(arm_phi_from_reading(machine, sample["arm_angle"]))
    th4 = float(theta4_from_reading(machine, sample["implement_angle"]))
    vc = vehicle_com(machine, phi, th4, payload_mass, None, rel)
    R = attitude_matrix(roll, pitch)
    pp = R @ to_chassis_3d(loader_points(machine, phi, th4)["payload"])
    cc, piv = contacts_chassis(machine, rel)
    stop = axle_stop(machine, roll, axle_roll)
    poly = support_polygon(cc @ R.T, R @ piv, stop)
    cog = R @ vc.com
    a = assess(poly, cog)
    aw = allowable_weight(
        poly,
        R @ vc.com_no_payload,
        vc.mass_no_payload,
        pp,
        payload_mass,
        payload_sigma,
        k_sigma=k_sigma,
        rule=rule,
    )
    return {
        "cog": cog,
        "polygon": np.array(poly.vertices_2d),
        "edge_names": poly.edge_names,
        "margins": np.array(a.margins),
        "min_margin": float(a.min_margin),
        "critical_edge": str(a.critical_edge),
        "allowable_kg": float(aw.allowable),
        "tipping_mass": float(aw.tipping_mass),
        "load_ratio": float(aw.load_ratio),
        "axle_on_stop": stop,
    }


DYNAMIC_UNASSESSED: dict[str, Any] = {**_DYN_UNASSESSED, "fa_compliance": math.nan}
"""The dynamic measure's ``extra`` keys while a sample is not assessed."""


def with_compliance(dyn: dict[str, Any], tipping: float, rigid: float) -> dict[str, Any]:
    """The dynamic measure's tipping payload and load ratios with the machine's compliance.

    The dynamic stream is rigid (the attitude it is given is the one measured now); adding
    the payload that would tip the machine deflects the tyres further and tips it sooner.
    The static assessment's compliance factor ``k = min(1, tipping/rigid)`` of the current
    sample (``loadtwin.stability.compliance``: the compliant over the rigid static tipping
    payload, both [kg]) scales ``fa_tipping_mass`` by ``k`` and the ratios by ``1/k``; ``k``
    goes into ``fa_compliance``. At rest the dynamic ratio is then the static one.
    """
    k = 1.0
    if math.isfinite(tipping) and math.isfinite(rigid) and rigid > 0.0 and tipping >= 0.0:
        k = min(1.0, tipping / rigid)
    out = dict(dyn)
    out["fa_compliance"] = k
    if k > 0.0:
        out["fa_tipping_mass"] = dyn["fa_tipping_mass"] * k
        out["fa_load_ratio"] = dyn["fa_load_ratio"] / k
        out["fa_load_ratio_predicted"] = dyn["fa_load_ratio_predicted"] / k
    else:  # the machine tips with no payload (compliant): every payload tips it
        out["fa_tipping_mass"] = 0.0
        out["fa_load_ratio"] = out["fa_load_ratio_predicted"] = math.inf
    return out


def dynamic_allowable(rule: Rule, dyn: Mapping[str, Any], m_dyn: float, m_cons: float) -> float:
    """The allowable weight [kg] under the dynamic measure, to be taken where it is below the
    static one (a machine that brakes or turns may take less than one standing at the same
    attitude): ``f·M_d − m_cons``, ``M_d`` the smaller of the dynamic tipping payload now
    (``fa_tipping_mass``, with the compliance) and the one its prediction implies
    (``m_dyn / fa_load_ratio_predicted``, ``m_dyn`` the conservative payload the measure was
    given [kg]), ``f`` the rated-capacity rule's factor (1 for the others: the tipping bound
    holds under every rule), ``m_cons`` the static assessment's conservative payload [kg].
    NaN where the measure is not assessed."""
    m_tip = float(dyn.get("fa_tipping_mass", _NAN))
    pred = float(dyn.get("fa_load_ratio_predicted", _NAN))
    if pred > 0.0 and math.isfinite(m_dyn):
        m_pred = m_dyn / pred  # 0 where the prediction is infinite
        if not m_pred >= m_tip:  # also where the tipping payload is NaN
            m_tip = m_pred
    if not math.isfinite(m_tip):
        return _NAN
    factor = rule.factor if isinstance(rule, RatedCapacityRule) else 1.0
    return factor * m_tip - m_cons


PAYLOAD_MODES = ("conservative", "mvrms", "instant")
"""Which estimate drives the stability numbers (:class:`AssessmentPipeline`)."""


def payload_used(mode: str, mass: float, mvrms: float) -> float:
    """The payload [kg] the stability uses: ``"instant"`` the per-sample estimate ``mass``,
    ``"mvrms"`` the moving-window figure, ``"conservative"`` the larger of the two (the finite
    one if only one is; NaN if neither)."""
    if mode == "instant":
        return mass
    if mode == "mvrms":
        return mvrms
    if mass != mass:
        return mvrms
    if mvrms != mvrms:
        return mass
    return mass if mass > mvrms else mvrms


DYNAMIC_SMOOTH_S = 0.75
"""[s] the moving mean's window of the per-sample estimate in the dynamic ratio's payload.

The dynamic ratio is predicted :data:`~loadtwin.stability.dynamic.HORIZON_S` ahead from its
rise, so the per-sample estimate's own noise (its excursions of a few hundred ms, which the
estimator's σ covers already; ``docs/driving.md`` measures them) would be extrapolated as if
the machine were nearer tipping. The mean takes most of it out, and its lag goes into the
lead (``τ·max(0, ṁ)`` with ``τ = estimate_lag + window/2``), so that a payload that grows is
still not read low. The value was chosen on the driving study's runs (``docs/driving.md``
gives the sweep, measured once): not a property of the machine; a user may set it with
``dynamic_smooth_s``.
"""


class AssessmentPipeline:
    """Payload estimator + stability assessment per sample (implements ``Pipeline``).

    Args:
        machine: The machine (nominal: what the operator's machine file says).
        estimator: Streaming payload estimator: ``update(sample)`` returns a row with
            ``payload_mass``, ``payload_mass_mvrms``, ``payload_sigma`` [kg] and ``valid``.
        rule: Allowable-weight rule: a name of :data:`RULE_NAMES` or a rule object.
        thresholds: Status thresholds and hysteresis (default ``StatusThresholds()``).
        k_sigma: Coverage factor of the conservative payload ``m + k·σ`` (default 2).
        payload: Which estimate drives the stability numbers: ``"conservative"`` (default:
            the larger of ``payload_mass`` and ``payload_mass_mvrms``, module docstring),
            ``"mvrms"`` or ``"instant"``.
        hold_s: How long the last valid payload is used while the estimator reports not
            valid [s of sample time]; 0 disables.
        compliance: Tipping payload with the machine's compliance (default True); False: rigid.
        refresh: Decimation rule of the compliance correction (default ``ComplianceRefresh()``).
        weighing: Bucket detector settings (default ``WeighingConfig`` with the machine's
            ``rated_payload`` as full scale and ``stale_s = hold_s``: the payload shown goes
            unknown when the held payload ends); its output is in ``extra``: ``shown_payload``,
            ``shown_sigma`` (the operator's payload, restarted at every event),
            ``bucket_state``, ``bucket`` (the open bucket), ``bucket_closed`` and
            ``weigh_event``.
        target_kg: Target weight of the first load [kg] (None: none).
        lead: Add the rise lead to the per-sample estimate (module docstring; default True).
        dynamic: Also the Force-Angle with the IMU's accelerations and the loader's inertia
            (:meth:`loadtwin.stability.dynamic.DynamicStability.stream`, evaluated every
            ``dynamic_every`` samples on the conservative payload ``m + lead + k·σ``, ``m``
            the estimate's moving mean over ``dynamic_smooth_s`` and ``lead`` its lag's; in
            ``extra``: ``fa_min_theta``, ``fa_edge``, ``fa_static_min_theta``,
            ``time_to_tip_s``, ``fa_margin``, ``fa_tipping_mass``, ``fa_load_ratio`` and
            ``fa_load_ratio_predicted``). On by default: the status's load ratio is then the
            larger of the static one and the dynamic ratio predicted ``horizon_s`` ahead (the
            payload over the payload that tips the machine under the accelerations it has, and
            its rise; a machine that brakes, turns or swings its load shows it before a wheel
            lifts; with the static assessment's compliance factor, :func:`with_compliance`,
            so that at rest it is the static ratio). ``docs/driving.md`` validates it on the
            twin that drives.
        horizon_s: How far ahead the dynamic ratio is predicted [s]
            (:data:`loadtwin.stability.dynamic.HORIZON_S`).
        dynamic_smooth_s: The window [s] of the moving mean of the per-sample estimate that
            the dynamic ratio's payload takes instead of the estimate itself
            (:data:`DYNAMIC_SMOOTH_S`; 0: the estimate as it comes), with the lead of its
            longer lag (``estimate_lag + window/2``); the static ratio keeps the per-sample
            estimate. ``extra["payload_dynamic"]`` is that payload [kg] (before ``k·σ``).

    Attributes:
        samples: Samples processed.
        buckets: The :class:`~loadtwin.estimation.weighing.BucketTracker`.
        loads: The :class:`~loadtwin.estimation.weighing.loads.LoadBook` (closed buckets go into its
            open load).
        stability: The :class:`~loadtwin.stability.FastVehicleStability` in use.
        monitor: The :class:`~loadtwin.stability.StatusMonitor`.
    """

    def __init__(
        self,
        machine: Machine,
        estimator: Estimator,
        rule: str | Rule = "tipping",
        thresholds: StatusThresholds | None = None,
        *,
        k_sigma: float = 2.0,
        payload: Literal["conservative", "mvrms", "instant"] = "conservative",
        hold_s: float = 1.0,
        compliance: bool = True,
        refresh: ComplianceRefresh | None = None,
        weighing: WeighingConfig | None = None,
        target_kg: float | None = None,
        lead: bool = True,
        dynamic: bool = True,
        dynamic_every: int = 10,
        horizon_s: float = DYNAMIC_HORIZON_S,
        dynamic_smooth_s: float = DYNAMIC_SMOOTH_S,
    ) -> None:
        if payload not in PAYLOAD_MODES:
            raise ValueError(f"payload must be one of {', '.join(PAYLOAD_MODES)}, got {payload!r}")
        if not hold_s >= 0.0:
            raise ValueError(f"hold_s must be >= 0, got {hold_s}")
        if not (math.isfinite(k_sigma) and k_sigma >= 0.0):
            raise ValueError(f"k_sigma must be finite and >= 0, got {k_sigma}")
        self.machine = machine
        self.estimator = estimator
        self.rule = make_rule(rule, machine)
        self.k_sigma = float(k_sigma)
        self.stability = FastVehicleStability(
            machine, rule=self.rule, k_sigma=self.k_sigma, compliance=compliance, refresh=refresh
        )
        self.thresholds = thresholds if thresholds is not None else StatusThresholds()
        self.monitor = StatusMonitor(self.thresholds)
        self.payload_mode = payload
        self.hold_s = float(hold_s)
        lag = float(getattr(estimator, "estimate_lag", 0.0)) if lead else 0.0
        self._lead_of = RiseLead(lag, float(getattr(estimator, "dt_", 1e-3)))
        self._lead = self._lead_of.stream()
        self._dynamic = (
            DynamicStability(VehicleStability(machine, compliance=False)) if dynamic else None
        )
        self._dyn_every = max(1, int(dynamic_every))
        self.horizon_s = float(horizon_s)
        self._dyn_dt = float(getattr(estimator, "dt_", 1e-3))
        if not (math.isfinite(dynamic_smooth_s) and dynamic_smooth_s >= 0.0):
            raise ValueError(f"dynamic_smooth_s must be finite and >= 0, got {dynamic_smooth_s}")
        w = max(1, round(float(dynamic_smooth_s) / self._dyn_dt))
        self._dyn_mean_of = WindowStats(w)
        self._dyn_lead_of = RiseLead(lag + 0.5 * (w - 1) * self._dyn_dt, self._dyn_dt)
        self._dyn: DynamicStream | None = None
        self._dyn_out: dict[str, Any] = {}
        self._dyn_reset()
        self.samples = 0
        self._t_last = -_INF
        self._held: tuple[float, float, float] | None = None  # (t, mass, sigma)
        self._polygon: Any = None
        self._polygon_2d: F64 | None = None
        wcfg = weighing or WeighingConfig(
            full_scale=machine.spec.loader.rated_payload, stale_s=self.hold_s
        )
        self.buckets = BucketTracker(wcfg)
        self.loads = LoadBook(target_kg, close_within_kg=wcfg.fill_threshold)

    def _dyn_reset(self) -> None:
        if self._dynamic is not None:
            self._dyn = self._dynamic.stream(
                self._dyn_dt, every=self._dyn_every, horizon_s=self.horizon_s
            )
            self._dyn_out = dict(DYNAMIC_UNASSESSED)
            self._dyn_mean = self._dyn_mean_of.stream()
            self._dyn_lead = self._dyn_lead_of.stream()

    def reset(self) -> None:
        """Forget the status history and the held payload (and reset the estimator if it can);
        the bucket detector starts afresh (closed buckets and loads are kept)."""
        self.monitor.reset()
        self.buckets.reset()
        if self.stability.compliance_cache is not None:
            self.stability.compliance_cache.reset()
        self._held = None
        self._t_last = -_INF
        self._lead = self._lead_of.stream()
        self._dyn_reset()
        reset = getattr(self.estimator, "reset", None)
        if callable(reset):
            reset()

    def zero(self, log: Any, **kw: Any) -> dict[str, Any]:
        """Tare the estimator from an empty-bucket recording (its ``zero``, e.g.
        :meth:`loadtwin.estimation.DynamicEstimator.zero`), then :meth:`reset`; returns the
        zero's record. Raises ``TypeError`` for an estimator without a zero."""
        fn = getattr(self.estimator, "zero", None)
        if not callable(fn):
            raise TypeError(f"{type(self.estimator).__name__} has no zero")
        rec: dict[str, Any] = fn(log, **kw)
        self.reset()
        return rec

    def process_log(self, df: Any) -> Iterator[PipelineResult]:
        """:meth:`process` over every row of a log's table (a DataFrame with ``t`` [s] and the
        sensor channels, SI), from a fresh state (:meth:`reset`: also the estimator's)."""
        self.reset()
        cols = ["t", *SENSOR_NAMES]
        for row in df[cols].to_numpy(float).tolist():
            yield self.process(dict(zip(cols, row, strict=True)))

    def process(self, sample: Mapping[str, float]) -> PipelineResult:
        """One sample ``{'t': [s], channel: value [SI], ...}`` → :class:`PipelineResult`."""
        t = float(sample["t"])
        if t < self._t_last:  # the source restarted (e.g. a replay from the start)
            self.reset()
        self._t_last = t
        self.samples += 1
        row = self.estimator.update(sample)
        mass = float(row["payload_mass"])
        mvrms = float(row["payload_mass_mvrms"])
        sigma = float(row["payload_sigma"])
        valid = bool(row["valid"])
        roll, pitch, axle_roll = sample["roll"], sample["pitch"], sample["axle_roll"]
        arm, imp = sample["arm_angle"], sample["implement_angle"]
        ws = self.buckets.update(t, mass, sigma, valid, arm, imp)
        tickets: list[dict[str, Any]] = []
        if ws.closed is not None:
            n = len(self.loads.closed)
            self.loads.add(ws.closed)
            tickets = self.loads.closed[n:]
        weigh = {
            "shown_payload": ws.shown_kg,
            "shown_sigma": ws.shown_sigma_kg,
            "bucket_state": ws.state,
            "bucket": ws.bucket,
            "bucket_closed": ws.closed,
            "weigh_event": ws.event,
            "event": EVENT_CODES.get(ws.event, 0),
            "steady": ws.steady,
            "loads": self.loads,
            "payload_mode": self.payload_mode,
            "full_scale": self.buckets.config.full_scale,
            "tickets": tickets,
        }
        isfinite = math.isfinite
        sensor_ok = (
            isfinite(roll)
            and isfinite(pitch)
            and isfinite(axle_roll)
            and isfinite(arm)
            and isfinite(imp)
        )
        if sensor_ok and self._dyn is not None:
            # the dynamic measure's specific force: without it the status would go on with
            # the last good value held (a braking it no longer sees), so it is a fault too
            g = sample.get
            sensor_ok = (
                isfinite(g(_ACC[0], _NAN))
                and isfinite(g(_ACC[1], _NAN))
                and isfinite(g(_ACC[2], _NAN))
            )

        lead = self._lead.step(mass, valid)
        m_dyn = _NAN
        if self._dyn is not None:
            self._dyn.update(sample)
            mbar = self._dyn_mean.step(mass, valid)[1]
            m_dyn = payload_used(self.payload_mode, mbar + self._dyn_lead.step(mass, valid), mvrms)
        m_use = payload_used(self.payload_mode, mass + lead, mvrms)
        sigma_use = sigma
        held = False
        if valid and isfinite(m_use) and isfinite(sigma) and sigma >= 0.0:
            self._held = (t, m_use, sigma)
            if not isfinite(m_dyn):
                m_dyn = m_use
        elif self._held is not None and t - self._held[0] <= self.hold_s:
            _, m_use, sigma_use = self._held
            m_dyn = m_use
            held = True
        else:
            m_use = _NAN

        if not (sensor_ok and isfinite(m_use)):
            # No usable payload or a sensor fault: unknown, no stability numbers.
            status = self.monitor.update(None, None, False, t=t)
            return PipelineResult(
                payload_mass=mass,
                payload_mvrms=mvrms,
                payload_sigma=sigma,
                valid=valid,
                min_margin=_NAN,
                allowable_kg=_NAN,
                cog=(_NAN, _NAN, _NAN),  # type: ignore[arg-type]
                status=str(status),
                margins={},
                arm_angle=arm,
                implement_angle=imp,
                pitch=pitch,
                roll=roll,
                axle_roll=axle_roll,
                support_polygon=None,
                extra={
                    "payload_used": _NAN,
                    "payload_lead": lead,
                    "payload_dynamic": _NAN,
                    **({} if self._dyn is None else DYNAMIC_UNASSESSED),
                    "payload_held": False,
                    "sensor_fault": not sensor_ok,
                    "rule": self.rule.name,
                    **weigh,
                },
            )

        ev = self.stability.evaluate_one(pitch, roll, axle_roll, arm, imp, m_use, sigma_use, t)
        ratio = ev.load_ratio
        allowable = ev.allowable_kg
        if self._dyn is not None:
            if self.samples % self._dyn_every == 0:
                self._dyn_out = with_compliance(
                    self._dyn.evaluate(sample, m_dyn + self.k_sigma * sigma_use),
                    ev.tipping_mass,
                    ev.tipping_mass_rigid,
                )
            pred = self._dyn_out["fa_load_ratio_predicted"]
            if pred > ratio:  # NaN (not assessed) leaves the static ratio
                ratio = pred
            a_dyn = dynamic_allowable(
                self.rule,
                self._dyn_out,
                m_dyn + self.k_sigma * sigma_use,
                m_use + self.k_sigma * sigma_use,
            )
            if a_dyn < allowable:  # NaN (not assessed) leaves the static one
                allowable = a_dyn
        status = self.monitor.update(ev.min_margin, ratio, True, t=t)
        if ev.polygon is not self._polygon:  # cached per attitude by the stability helper
            self._polygon = ev.polygon
            self._polygon_2d = ev.polygon.vertices_2d
        return PipelineResult(
            payload_mass=mass,
            payload_mvrms=mvrms,
            payload_sigma=sigma,
            valid=valid,
            min_margin=ev.min_margin,
            allowable_kg=allowable,
            cog=ev.cog,  # type: ignore[arg-type]
            status=str(status),
            margins=dict(zip(ev.edge_names, ev.margins, strict=True)),
            arm_angle=arm,
            implement_angle=imp,
            pitch=pitch,
            roll=roll,
            axle_roll=axle_roll,
            support_polygon=self._polygon_2d,
            extra={
                "payload_used": m_use,
                "payload_lead": lead,
                "payload_dynamic": m_dyn,
                **(self._dyn_out if self._dyn is not None else {}),
                "payload_held": held,
                "allowable_static_kg": ev.allowable_kg,
                "critical_edge": ev.critical_edge,
                "load_ratio": ev.load_ratio,
                "tipping_mass": ev.tipping_mass,
                "tipping_mass_rigid": ev.tipping_mass_rigid,
                "rule": self.rule.name,
                **weigh,
            },
        )
