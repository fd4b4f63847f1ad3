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
  EN 12525 (agricultural front loaders, safety), not ISO 14397: the factors are *borrowed*
  (the figures follow the brief and common summaries of ISO 14397-1, not a reading of the
  standard's text). ISO 14397 also fixes the arm pose and the ground (level) for the tipping
  load; here ``M_tip`` is that of the current pose and ground.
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

import math
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
import numpy.typing as npt

from loadtwin.stability._common import BoolArray, FloatArray, IntArray, as_points, edge_name_of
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
        reference_mass: Reference mass [kg]; None means ``machine_mass`` (tractor and loader
            without payload). The manuals' ballast formula uses the tractor's unladen mass
            ``T_L``: pass it here to follow them.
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


def _mass_array(value: Any, name: str, *, lower: str) -> tuple[FloatArray, bool]:
    """``value`` as a ``(n,)`` float array and whether it was a scalar; checks its range.

    ``lower``: ``"positive"`` (finite, > 0), ``"non-negative"`` (>= 0 or NaN) or ``"any"``.
    """
    arr = np.asarray(value, dtype=np.float64)
    if arr.ndim > 1:
        raise ValueError(f"{name} must be a scalar or have shape (M,), got {arr.shape}")
    if lower == "positive" and not (np.isfinite(arr) & (arr > 0.0)).all():
        raise ValueError(f"{name} must be finite and > 0 [kg]")
    if lower == "non-negative" and (arr < 0.0).any():
        raise ValueError(f"{name} must be >= 0 [kg] (NaN allowed: it propagates)")
    return arr.reshape(-1), arr.ndim == 0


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
    m0, single_m0 = _mass_array(machine_mass, "machine_mass", lower="positive")
    pm, single_pm = _mass_array(payload_mass, "payload_mass", lower="any")
    sigma, single_sg = _mass_array(payload_sigma, "payload_sigma", lower="non-negative")
    if not (math.isfinite(k_sigma) and k_sigma >= 0.0):
        raise ValueError(f"k_sigma must be finite and >= 0, got {k_sigma}")
    single = single_c and single_p and single_m0 and single_pm and single_sg
    counts = {c0.shape[0], pp.shape[0], m0.shape[0], pm.shape[0], sigma.shape[0]} - {1}
    if len(counts) > 1:
        raise ValueError(
            "machine_cog, machine_mass, payload_point, payload_mass and payload_sigma must have "
            f"the same number of samples (or one), got {sorted(counts)}"
        )
    n = (counts.pop() if counts else 1,)
    m_cons = pm + k_sigma * sigma  # [kg]

    q0 = c0 @ polygon.basis.T  # unloaded COG and payload point in the gravity plane [m]
    qp = pp @ polygon.basis.T
    with np.errstate(divide="ignore", invalid="ignore"):
        # Tipping payload: zero crossing of each edge's combined margin (module docstring).
        g0 = q0 @ polygon.normals.T - polygon.offsets  # (., K) [m]
        gp = qp @ polygon.normals.T - polygon.offsets
        cross = np.where(gp >= 0.0, np.inf, m0[:, None] * g0 / -gp)  # NaN stays NaN
        cross = np.where(g0 > 0.0, cross, np.where(np.isnan(g0), np.nan, 0.0))
        m_tip = cross.min(axis=-1)
        tip_idx = np.where(np.isfinite(m_tip), cross.argmin(axis=-1), -1)

        # Two-axle beam about the front contact line: s = distance behind it [m].
        s0 = q0 @ polygon.beam_normal - polygon.beam_offset
        sp = qp @ polygon.beam_normal - polygon.beam_offset
        moment0 = m0 * s0  # [kg·m]
        rear_load = (moment0 + m_cons * sp) / polygon.beam_length  # [kg]

        if isinstance(rule, RearAxleShareRule):
            m_ref = m0 if rule.reference_mass is None else rule.reference_mass
            excess = moment0 - rule.share * m_ref * polygon.beam_length  # [kg·m], unloaded
            lim = np.where(sp >= 0.0, np.inf, excess / -sp)
            capacity = np.where(excess < 0.0, 0.0, lim)
            capacity = np.where(np.isnan(excess), np.nan, capacity)
            unloaded_ok = excess >= 0.0
        else:
            factor = rule.factor if isinstance(rule, RatedCapacityRule) else 1.0
            capacity = factor * m_tip
            unloaded_ok = g0.min(axis=-1) > 0.0
        allowable = capacity - m_cons
        # Zero capacity: the unloaded machine is at/over the limit, whatever the payload.
        ratio = np.where(capacity == 0.0, np.inf, m_cons / capacity)

    if single:
        return AllowableWeight(
            rule=rule.name,
            allowable=float(allowable[0]),
            capacity=float(capacity[0]),
            payload_conservative=float(m_cons[0]),
            load_ratio=float(ratio[0]),
            tipping_mass=float(m_tip[0]),
            tipping_index=int(tip_idx[0]),
            edge_names=polygon.edge_names,
            rear_axle_load=float(rear_load[0]),
            unloaded_ok=bool(unloaded_ok[0]),
        )

    def _n(x: npt.NDArray[Any]) -> npt.NDArray[Any]:
        return np.array(np.broadcast_to(x, n))

    return AllowableWeight(
        rule=rule.name,
        allowable=_n(allowable),
        capacity=_n(capacity),
        payload_conservative=_n(m_cons),
        load_ratio=_n(ratio),
        tipping_mass=_n(m_tip),
        tipping_index=_n(tip_idx),
        edge_names=polygon.edge_names,
        rear_axle_load=_n(rear_load),
        unloaded_ok=_n(unloaded_ok),
    )
