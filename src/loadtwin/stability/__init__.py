"""Tip-over stability of the tractor: support polygon, margins, Force-Angle, allowable payload.

Pure geometry and assessment, SI units ([m], [rad], [kg], [N], [N·m], [s]); frames and signs as
in ``docs/conventions.md`` (world x forward, y left, z up; contacts ordered fl, fr, rl, rr).

* :func:`support_polygon`: wheel contacts (+ front-axle pivot, axle stop, gravity) → the
  :class:`SupportPolygon` in the plane perpendicular to gravity (floating-axle triangle, or
  the quadrilateral with the axle on a stop).
* :func:`static_margins`: signed distances of a 2D point from each edge of a convex polygon.
* :func:`assess`: static margins of the COG, the critical edge, and optionally the Force-Angle
  measure (:func:`force_angle`, Papadopoulos & Rey 1996).
* :func:`allowable_weight`: allowable payload under a tipping, rated-capacity or rear-axle
  rule, from the conservative end of the payload estimate.
* :class:`VehicleStability` (batch) and :class:`FastVehicleStability` (streaming, plain
  floats): the whole machine from its sensors and a payload estimate; the tipping payload with
  the machine's tyre and suspension compliance by default (:mod:`.compliance`:
  :class:`ComplianceModel`, the decimation rule :class:`ComplianceRefresh`).
* :class:`StatusMonitor` / :func:`status_sequence`: ok / warning / danger / unknown with
  hysteresis.
* :func:`fit_weighing` (:mod:`.weighing`): the machine file's chassis mass and COG fitted to
  wheel-scale readings (a :class:`~loadtwin.machine.weighing.WeighingRecord`), the machine as
  weighed.
"""

from loadtwin.stability._common import StabilityGeometryError
from loadtwin.stability.allowable import (
    RATED_CAPACITY_PRESETS,
    REAR_AXLE_SHARE_PRESETS,
    AllowableWeight,
    RatedCapacityRule,
    RearAxleShareRule,
    Rule,
    TippingRule,
    allowable_weight,
)
from loadtwin.stability.assess import Assessment, assess
from loadtwin.stability.compliance import ComplianceModel, ComplianceRefresh
from loadtwin.stability.force_angle import ForceAngle, force_angle
from loadtwin.stability.margins import static_margins
from loadtwin.stability.polygon import CONTACT_NAMES, AxleStop, SupportPolygon, support_polygon
from loadtwin.stability.status import Status, StatusMonitor, StatusThresholds, status_sequence
from loadtwin.stability.vehicle import (
    FastAssessment,
    FastVehicleStability,
    VehicleAssessment,
    VehicleStability,
)
from loadtwin.stability.weighing import WeighingFit, fit_weighing

__all__ = [
    "CONTACT_NAMES",
    "RATED_CAPACITY_PRESETS",
    "REAR_AXLE_SHARE_PRESETS",
    "AllowableWeight",
    "Assessment",
    "AxleStop",
    "ComplianceModel",
    "ComplianceRefresh",
    "FastAssessment",
    "FastVehicleStability",
    "ForceAngle",
    "RatedCapacityRule",
    "RearAxleShareRule",
    "Rule",
    "StabilityGeometryError",
    "Status",
    "StatusMonitor",
    "StatusThresholds",
    "SupportPolygon",
    "TippingRule",
    "VehicleAssessment",
    "VehicleStability",
    "WeighingFit",
    "allowable_weight",
    "assess",
    "fit_weighing",
    "force_angle",
    "static_margins",
    "status_sequence",
    "support_polygon",
]
