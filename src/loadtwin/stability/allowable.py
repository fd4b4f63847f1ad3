"""Allowable payload [kg] at a payload point: tipping load, rated capacity, rear-axle share.

The paper's display shows "the remaining allowable weight before instability is reached"
(Tuerlinckx et al. 2025, section 4.3) without defining it. Three rules are offered:

* :class:`TippingRule`: ``M_tip − M_now``. ``M_tip`` is the payload at the payload point that
  puts the combined COG projection on the boundary of the support polygon. With ``g_i`` the
  static margin of a point to edge ``i`` (affine in the point) and the combined COG
  ``(M0·c0 + m·p)/(M0 + m)``, the combined margin is ``(M0·g_i(c0) + m·g_i(p))/(M0 + m)``; it
  crosses zero at ``m_i = M0·g_i(c0)/(−g_i(p))`` for every edge with ``g_i(p) < 0``, and
  ``M_tip = min_i m_i`` (``inf`` if the payload point is inside the polygon: no payload there
  can tip the machine statically). If the unloaded machine is itself on or outside an edge,
  ``M_tip = 0``.
* :class:`RatedCapacityRule`: ``f·M_tip − M_now``. ISO 14397-1 (earth-moving loaders, rated
  operating capacity) limits it to 50 % of the tipping load with a bucket, 80 % with pallet
  forks on firm level ground and 60 % on rough terrain. Tractor front loaders fall under
  EN 12525 (agricultural front loaders, safety) instead, which sets no such factor: the
  factors are *borrowed* from ISO 14397-1. ISO 14397 also fixes the arm pose and the ground
  (level) for the tipping load; here ``M_tip`` is that of the current pose and ground.
* :class:`RearAxleShareRule`: the rear axle must keep at least ``share·M_ref`` [kg], as the
  ballast rules of tractor and implement manuals ask for front-mounted equipment (steering
  and braking need load on the axles). Rear axle load from a two-axle static beam: moments
  about the front contact line (fl–fr projected along gravity),
  ``R·L = M0·s(c0) + m·s(p)`` with ``s`` the distance behind the front line and ``L`` that of
  the rear-axle midpoint. Presets: ``"minimum-20"`` = 0.20 (the brief's example; the same
  20 % figure that those manuals require on the *front* axle with rear-mounted implements),
  ``"ballast-formula-45"`` = 0.45 (the minimum-rear-ballast formula for front-mounted
  implements printed in many implement manuals, e.g. CLAAS Disco and RAUCH AXIS operator's
  manuals: ``G_H,min = (G_V·a − T_H·b + 0.45·T_L·b)/(b + c + d)``, i.e. rear-axle load
  >= 45 % of the tractor's unladen mass ``T_L``). Check the machine's own manual.

All rules use the conservative end of the payload estimate: ``M_now = m̂ + k·σ`` (default
``k = 2``, about a one-sided 97.7 % bound for a Gaussian estimate).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from loadtwin.stability._common import (
    BoolArray,
    FloatArray,
    IntArray,
    argmin_finite,
    as_points,
    edge_name_of,
)
from loadtwin.stability.polygon import SupportPolygon

RATED_CAPACITY_PRESETS: dict[str, float] = {
    "bucket": 0.5,
    "pallet-forks": 0.8,
    "pallet-forks-rough": 0.6,
}
"""ISO 14397-1 rated-operating-capacity factors (fraction of the tipping load) [-]:
bucket 50 %, pallet forks on firm level ground 80 %, pallet forks on rough terrain 60 %."""

REAR_AXLE_SHARE_PRESETS: dict[str, float] = {
    "minimum-20": 0.20,
    "ballast-formula-45": 0.45,
}
"""Minimum rear-axle load as a share of the reference mass [-] (see the module docstring)."""


@dataclass(frozen=True)
class TippingRule:
    """Allowable payload = static tipping payload ``M_tip`` minus the conservative payload."""

    name: ClassVar[str] = "tipping"


@dataclass(frozen=True)
class RatedCapacityRule:
    """Allowable payload = ``factor·M_tip`` minus the conservative payload.

    Attributes:
        factor: Fraction of the tipping payload [-], 0 < factor <= 1 (ISO 14397-1 presets in
            :data:`RATED_CAPACITY_PRESETS`).
    """

    factor: float = 0.5
    name: ClassVar[str] = "rated-capacity"

    def __post_init__(self) -> None:
        if not 0.0 < self.factor <= 1.0:
            raise ValueError(f"factor must be in (0, 1], got {self.factor}")

    @classmethod
    def preset(cls, name: str) -> RatedCapacityRule:
        """Rule from a preset name: ``bucket``, ``pallet-forks``, ``pallet-forks-rough``."""
        try:
            return cls(RATED_CAPACITY_PRESETS[name])
        except KeyError:
            raise ValueError(
                f"unknown rated-capacity preset {name!r}; known: {sorted(RATED_CAPACITY_PRESETS)}"
            ) from None


@dataclass(frozen=True)
class RearAxleShareRule:
    """Allowable payload keeps the rear-axle load >= ``share·reference_mass``.

    Attributes:
        share: Minimum rear-axle load as a fraction of the reference mass [-], 0 <= share < 1.
        reference_mass: Reference mass [kg]; None means the machine mass without payload.
    """

    share: float = 0.20
    reference_mass: float | None = None
    name: ClassVar[str] = "rear-axle-share"

    def __post_init__(self) -> None:
        if not 0.0 <= self.share < 1.0:
            raise ValueError(f"share must be in [0, 1), got {self.share}")
        if self.reference_mass is not None and not (
            np.isfinite(self.reference_mass) and self.reference_mass > 0.0
        ):
            raise ValueError(f"reference_mass must be > 0 [kg], got {self.reference_mass}")

    @classmethod
    def preset(cls, name: str, reference_mass: float | None = None) -> RearAxleShareRule:
        """Rule from a preset name: ``minimum-20``, ``ballast-formula-45``."""
        try:
            return cls(REAR_AXLE_SHARE_PRESETS[name], reference_mass)
        except KeyError:
            raise ValueError(
                f"unknown rear-axle-share preset {name!r}; known: {sorted(REAR_AXLE_SHARE_PRESETS)}"
            ) from None


Rule = TippingRule | RatedCapacityRule | RearAxleShareRule


@dataclass(frozen=True, eq=False)
class AllowableWeight:
    """Allowable payload at a payload point under one rule, with diagnostics.

    Scalars for one sample, ``(M,)`` arrays for ``M`` samples.

    Attributes:
        rule: The rule's name (``tipping``, ``rated-capacity``, ``rear-axle-share``).
        allowable: ``capacity − payload_conservative`` [kg]; < 0 means over the limit.
        capacity: Largest payload [kg] the rule allows at the payload point (may be inf).
        payload_conservative: ``payload_mass + k_sigma·payload_sigma`` [kg].
        load_ratio: ``payload_conservative / capacity`` [-] (0 for infinite capacity, inf for
            zero capacity).
        tipping_mass: ``M_tip`` [kg] (inf if the payload point is inside the polygon).
        tipping_index: Edge crossed at ``M_tip`` (−1 if none / not finite).
        edge_names: The polygon's edge names.
        rear_axle_load: Rear-axle load [kg] of the beam model with the conservative payload.
        unloaded_ok: Whether the machine without payload satisfies the rule (inside the polygon
            for the tipping rules); if not, the capacity is 0.
    """

    rule: str
    allowable: float | FloatArray
    capacity: float | FloatArray
    payload_conservative: float | FloatArray
    load_ratio: float | FloatArray
    tipping_mass: float | FloatArray
    tipping_index: int | IntArray
    edge_names: tuple[str, ...]
    rear_axle_load: float | FloatArray
    unloaded_ok: bool | BoolArray

    @property
    def tipping_edge(self) -> str | tuple[str, ...]:
        """Name of the edge crossed at ``M_tip`` (``""`` if none); a tuple for batches."""
        return edge_name_of(self.edge_names, self.tipping_index)


def _mass_array(value: Any, name: str, *, positive: bool) -> FloatArray:
    arr = np.asarray(value, dtype=np.float64)
    if arr.ndim > 1:
        raise ValueError(f"{name} must be a scalar or have shape (M,), got {arr.shape}")
    if positive and not bool(np.all(np.isfinite(arr) & (arr > 0.0))):
        raise ValueError(f"{name} must be finite and > 0 [kg]")
    if not positive and bool(np.any(arr < 0.0)):
        raise ValueError(f"{name} must be >= 0 [kg] (NaN allowed: it propagates)")
    return arr.reshape(-1)


def allowable_weight(
    polygon: SupportPolygon,
    machine_cog: Any,
    machine_mass: Any,
    payload_point: Any,
    payload_mass: Any,
    payload_sigma: Any = 0.0,
    *,
    k_sigma: float = 2.0,
    rule: Rule = TippingRule(),  # frozen dataclass: an immutable default
) -> AllowableWeight:
    """Allowable payload [kg] at ``payload_point`` under ``rule`` (see the module docstring).

    Args:
        polygon: The support polygon (from :func:`loadtwin.stability.support_polygon`).
        machine_cog: ``(3,)`` or ``(M, 3)`` COG of the machine without payload [m], world.
        machine_mass: Machine mass without payload ``M0`` [kg], scalar or ``(M,)``, > 0.
        payload_point: ``(3,)`` or ``(M, 3)`` where the payload acts (its COG) [m], world.
        payload_mass: Estimated payload ``m̂`` [kg], scalar or ``(M,)`` (NaN propagates).
        payload_sigma: Standard deviation of the estimate [kg], >= 0, scalar or ``(M,)``.
        k_sigma: Coverage factor ``k`` >= 0 of the conservative payload ``m̂ + k·σ``.
        rule: :class:`TippingRule`, :class:`RatedCapacityRule` or :class:`RearAxleShareRule`.

    Returns:
        :class:`AllowableWeight`: scalars if every input is a single sample, else ``(M,)``.

    Raises:
        ValueError: Wrong shapes, non-positive machine mass, negative sigma or ``k_sigma``,
            or sample counts that do not broadcast.
    """
    c0, single_c = as_points(machine_cog, "machine_cog", 3)
    pp, single_p = as_points(payload_point, "payload_point", 3)
    m0 = _mass_array(machine_mass, "machine_mass", positive=True)
    pm = np.asarray(payload_mass, dtype=np.float64)
    if pm.ndim > 1:
        raise ValueError(f"payload_mass must be a scalar or have shape (M,), got {pm.shape}")
    single = single_c and single_p and pm.ndim == 0 and np.ndim(machine_mass) == 0
    sigma = _mass_array(payload_sigma, "payload_sigma", positive=False)
    single = single and np.ndim(payload_sigma) == 0
    if not (np.isfinite(k_sigma) and k_sigma >= 0.0):
        raise ValueError(f"k_sigma must be finite and >= 0, got {k_sigma}")
    try:
        n = np.broadcast_shapes(
            c0.shape[:1], pp.shape[:1], m0.shape, pm.reshape(-1).shape, sigma.shape
        )
    except ValueError:
        raise ValueError(
            "machine_cog, machine_mass, payload_point, payload_mass and payload_sigma must have "
            "the same number of samples (or one)"
        ) from None
    m_cons = pm.reshape(-1) + k_sigma * sigma  # (n,) or (1,)

    # Static margins of the unloaded COG and of the payload point to every edge, (., K).
    g0 = (c0 @ polygon.basis.T) @ polygon.normals.T - polygon.offsets
    gp = (pp @ polygon.basis.T) @ polygon.normals.T - polygon.offsets
    g0, gp = np.broadcast_arrays(g0, gp)
    m0k = m0[:, None]
    out_side = gp < 0.0
    with np.errstate(divide="ignore", invalid="ignore"):
        cross = np.where(out_side, m0k * g0 / np.where(out_side, -gp, 1.0), np.inf)
    cross = np.where(g0 <= 0.0, 0.0, cross)
    cross = np.where(np.isnan(g0) | np.isnan(gp), np.nan, cross)  # NaN in, NaN out
    m_tip, tip_idx = argmin_finite(np.broadcast_to(cross, n + cross.shape[-1:]))
    tip_idx = np.where(np.isinf(m_tip), -1, tip_idx)
    inside0 = np.broadcast_to(np.min(g0, axis=-1) > 0.0, n)

    # Two-axle beam about the front contact line (fl–fr in the gravity plane).
    fl2, fr2 = polygon.contacts_2d[0], polygon.contacts_2d[1]
    rear_mid = 0.5 * (polygon.contacts_2d[2] + polygon.contacts_2d[3])
    u = fr2 - fl2
    nrm = np.array((u[1], -u[0])) / float(np.hypot(u[0], u[1]))
    wheelbase = float(nrm @ (rear_mid - fl2))
    if wheelbase < 0.0:
        nrm, wheelbase = -nrm, -wheelbase
    s0 = (c0 @ polygon.basis.T - fl2) @ nrm  # distance behind the front line [m]
    sp = (pp @ polygon.basis.T - fl2) @ nrm
    moment0 = m0 * s0  # [kg·m]
    rear_load = np.broadcast_to((moment0 + m_cons * sp) / wheelbase, n)

    if isinstance(rule, RearAxleShareRule):
        m_ref = m0 if rule.reference_mass is None else np.asarray(rule.reference_mass)
        excess = moment0 - rule.share * m_ref * wheelbase  # [kg·m] above the limit, unloaded
        with np.errstate(divide="ignore", invalid="ignore"):
            lim = np.where(sp < 0.0, excess / np.where(sp < 0.0, -sp, 1.0), np.inf)
        unloaded_ok = np.broadcast_to(excess >= 0.0, n)
        capacity = np.broadcast_to(np.where(excess >= 0.0, lim, 0.0), n)
        capacity = np.where(np.isnan(excess) | np.isnan(sp), np.nan, capacity)
    else:
        factor = rule.factor if isinstance(rule, RatedCapacityRule) else 1.0
        unloaded_ok = inside0
        capacity = factor * m_tip

    m_cons_n = np.broadcast_to(m_cons, n)
    allowable = capacity - m_cons_n
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.where(capacity == 0.0, np.inf, m_cons_n / capacity)
    ratio = np.where(np.isnan(capacity) | np.isnan(m_cons_n), np.nan, ratio)

    if single:
        return AllowableWeight(
            rule=rule.name,
            allowable=float(allowable[0]),
            capacity=float(capacity[0]),
            payload_conservative=float(m_cons_n[0]),
            load_ratio=float(ratio[0]),
            tipping_mass=float(m_tip[0]),
            tipping_index=int(tip_idx[0]),
            edge_names=polygon.edge_names,
            rear_axle_load=float(rear_load[0]),
            unloaded_ok=bool(unloaded_ok[0]),
        )
    return AllowableWeight(
        rule=rule.name,
        allowable=np.asarray(allowable, dtype=np.float64),
        capacity=np.asarray(capacity, dtype=np.float64),
        payload_conservative=np.array(m_cons_n, dtype=np.float64),
        load_ratio=np.asarray(ratio, dtype=np.float64),
        tipping_mass=m_tip,
        tipping_index=tip_idx,
        edge_names=polygon.edge_names,
        rear_axle_load=np.array(rear_load, dtype=np.float64),
        unloaded_ok=np.array(unloaded_ok),
    )
