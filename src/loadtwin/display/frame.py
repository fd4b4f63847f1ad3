"""What the operator display draws: static sizes (`DisplayGeometry`) and one live state
(`DisplayFrame`).

The display does no physics and no kinematics. Every pose in a `DisplayFrame` is already in
world coordinates (ISO 8855: x forward, y left, z up, metres); the producer (the twin or the
replay service) computes them. SI units throughout; kg and m are only turned into text at the
edge (see `loadtwin.display.readout`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Final, Literal

import numpy as np
import numpy.typing as npt

Status = Literal["ok", "warning", "danger", "unknown"]
STATUSES: Final[tuple[str, ...]] = ("ok", "warning", "danger", "unknown")

FloatArray = npt.NDArray[np.float64]

#: Marker colours per status (RGB 0-255): green -> amber -> red, grey when unknown.
STATUS_COLORS: Final[dict[str, tuple[int, int, int]]] = {
    "ok": (30, 170, 60),
    "warning": (255, 170, 0),
    "danger": (220, 30, 30),
    "unknown": (140, 140, 140),
}

WHEEL_NAMES: Final[tuple[str, str, str, str]] = ("fl", "fr", "rl", "rr")


def status_color(status: str) -> tuple[int, int, int]:
    """RGB colour of the COG marker for a status; raises ValueError for an unknown word."""
    try:
        return STATUS_COLORS[status]
    except KeyError:
        raise ValueError(f"status must be one of {STATUSES}, got {status!r}") from None


_I3: Final = np.eye(3)


def _vec(value: object, shape: tuple[int, ...], name: str) -> FloatArray:
    arr = np.array(value, dtype=np.float64)  # a copy: the producer may reuse its buffers
    if arr.shape != shape:
        raise ValueError(f"DisplayFrame.{name}: expected shape {shape}, got {arr.shape}")
    return arr


def _det3(R: FloatArray) -> float:
    (a, b, c), (d, e, f), (g, h, i) = R.tolist()
    return float(a * (e * i - f * h) - b * (d * i - f * g) + c * (d * h - e * g))


def _rotation(value: object, name: str) -> FloatArray:
    R = _vec(value, (3, 3), name)
    # Written so that NaN fails too (NaN < tol is False). Cheap: frames may come at 1 kHz.
    if not (float(np.abs(R.T @ R - _I3).max()) < 1e-3 and _det3(R) > 0.0):
        raise ValueError(
            f"DisplayFrame.{name}: not a finite rotation matrix (R^T R != I or det <= 0)"
        )
    return R


@dataclass(frozen=True)
class WeighView:
    """What the operator's scale shows (``loadtwin.estimation.weighing``), already as plain numbers.

    Attributes:
        state: The bucket detector's state: ``empty``, ``filling``, ``loaded``, ``dumping``.
        steady: The reading is steady (arm and implement still, in a weighing window).
        bucket_kg, bucket_sigma_kg: The open bucket's weight so far [kg] (NaN: none open).
        method: How the open bucket is weighed (``hold``, ``lift``, ``dynamic``; "" none).
        load_number: Number of the open load.
        total_kg, total_sigma_kg: Its total of accepted buckets [kg].
        target_kg, remaining_kg: Its target and target − total [kg] (NaN: no target).
        pending_kg: Flagged buckets awaiting a decision [kg].
        last_buckets: The last closed buckets: (index, weight [kg], flags), oldest first.
        marks: Fill and dump times of the recent buckets: (t [s], "fill" | "dump").
        full_scale_kg: The scale's full scale [kg] (the load drawn in the bucket is scaled
            to it).
        payload_used_kg: The payload the stability numbers use [kg].
        payload_rule: In words, which payload that is.
    """

    state: str = "empty"
    steady: bool = False
    bucket_kg: float = math.nan
    bucket_sigma_kg: float = math.nan
    method: str = ""
    load_number: int = 1
    total_kg: float = 0.0
    total_sigma_kg: float = 0.0
    target_kg: float = math.nan
    remaining_kg: float = math.nan
    pending_kg: float = 0.0
    last_buckets: tuple[tuple[int, float, tuple[str, ...]], ...] = ()
    marks: tuple[tuple[float, str], ...] = ()
    full_scale_kg: float = math.nan
    payload_used_kg: float = math.nan
    payload_rule: str = ""


@dataclass(frozen=True, eq=False)
class DisplayFrame:
    """One state of the machine, already in world geometry. Arrays are copied to float64.

    Attributes:
        chassis_rotation: (3, 3) chassis-to-world rotation matrix.
        chassis_position: (3,) world position of the chassis frame origin [m].
        arm_pivot: (3,) world position of the loader arm pivot A [m] (loader plane, y = 0
            of the chassis).
        implement_pivot: (3,) world position of the implement pivot B [m].
        implement_rotation: (3, 3) implement-to-world rotation (implement x axis = bucket
            floor towards the cutting edge).
        wheel_centers: (4, 3) world wheel centres [m], order fl, fr, rl, rr.
        wheel_radii: (4,) loaded wheel radii [m], same order.
        cog: (3,) world position of the whole machine's centre of gravity [m]; may be NaN
            when unknown (the marker is then hidden).
        support_polygon: (K, 3) world points on the ground, the stability zone, in order
            around the polygon (K >= 3 to be drawn as an area).
        margins: stability margin per tipping edge [m] (positive = stable), e.g.
            {"front": 0.41, "left": 0.62}.
        min_margin: smallest margin [m].
        payload_mvrms: payload estimate, moving RMS [kg].
        payload_mass: instantaneous payload estimate [kg].
        payload_sigma: one standard deviation of the payload estimate [kg].
        allowable_kg: remaining payload that may still be added before tip-over [kg].
        status: "ok", "warning", "danger" or "unknown".
        sensor_fault: True while a sensor is faulty (a banner is shown).
        fault_text: what is faulty, shown in the banner ("" when none).
        t: time of this state [s].
        link_text: the link's state (lagging, data age, counters); "" when not known.
        payload_shown: the operator's payload [kg]: its average restarts at every fill and
            dump event (``loadtwin.estimation.weighing``); NaN: use ``payload_mvrms``.
        payload_shown_sigma: its standard deviation [kg].
        weighing: the scale's buckets and load (None: not known).
    """

    chassis_rotation: FloatArray
    chassis_position: FloatArray
    arm_pivot: FloatArray
    implement_pivot: FloatArray
    implement_rotation: FloatArray
    wheel_centers: FloatArray
    wheel_radii: FloatArray
    cog: FloatArray
    support_polygon: FloatArray
    margins: dict[str, float] = field(default_factory=dict)
    min_margin: float = math.nan
    payload_mvrms: float = math.nan
    payload_mass: float = math.nan
    payload_sigma: float = math.nan
    allowable_kg: float = math.nan
    status: Status = "unknown"
    sensor_fault: bool = False
    fault_text: str = ""
    t: float = 0.0
    link_text: str = ""
    payload_shown: float = math.nan
    payload_shown_sigma: float = math.nan
    weighing: WeighView | None = None

    def __post_init__(self) -> None:
        s = object.__setattr__
        s(self, "chassis_rotation", _rotation(self.chassis_rotation, "chassis_rotation"))
        s(self, "implement_rotation", _rotation(self.implement_rotation, "implement_rotation"))
        for name in ("chassis_position", "arm_pivot", "implement_pivot", "cog"):
            s(self, name, _vec(getattr(self, name), (3,), name))
        s(self, "wheel_centers", _vec(self.wheel_centers, (4, 3), "wheel_centers"))
        s(self, "wheel_radii", _vec(self.wheel_radii, (4,), "wheel_radii"))
        poly = np.array(self.support_polygon, dtype=np.float64)
        if poly.ndim != 2 or poly.shape[1] != 3:
            raise ValueError(
                f"DisplayFrame.support_polygon: expected shape (K, 3), got {poly.shape}"
            )
        s(self, "support_polygon", poly)
        if self.status not in STATUSES:
            raise ValueError(f"DisplayFrame.status must be one of {STATUSES}, got {self.status!r}")
        s(self, "margins", {str(k): float(v) for k, v in self.margins.items()})
        for name in (
            "min_margin",
            "payload_mvrms",
            "payload_mass",
            "payload_sigma",
            "allowable_kg",
            "t",
            "payload_shown",
            "payload_shown_sigma",
        ):
            s(self, name, float(getattr(self, name)))
        s(self, "sensor_fault", bool(self.sensor_fault))
        s(self, "fault_text", str(self.fault_text))


@dataclass(frozen=True)
class DisplayGeometry:
    """Static sizes of the drawn machine [m]. Positions are in the chassis frame (origin on the
    ground midway between the rear tyre contact points, x forward, y left, z up); the bucket
    is given in the implement frame (origin at the implement pivot B, x along the bucket floor
    towards the cutting edge, z up from the floor).

    The defaults draw a mid-size tractor (wheelbase about 2.5 m) with a 2 m bucket; the
    service fills the real values from the machine file.

    Attributes:
        chassis_size: (length, width, height) of the body box (engine hood and frame).
        chassis_center: centre of the body box in the chassis frame.
        cab_size: (length, width, height) of the cab box.
        cab_center: centre of the cab box in the chassis frame.
        wheel_widths: tyre widths, order fl, fr, rl, rr.
        arm_width: lateral size of one loader arm (box cross-section).
        arm_thickness: vertical size of one loader arm.
        arm_spacing: lateral distance between the two loader arms (0 draws one arm).
        implement_depth: bucket floor length, heel to cutting edge.
        implement_width: bucket width.
        implement_height: height of the bucket's back wall.
        implement_heel: position of the bucket heel (back-bottom edge, middle of the width)
            in the implement frame.
        cog_radius: radius of the COG sphere.
        ground_size: side of the square ground grid.
        view_center: point the default camera looks at, in the chassis frame.
        view_distance: distance of the default camera from `view_center`.
        view_elevation_deg: elevation of the default camera above the horizontal [deg]
            (display edge: degrees are allowed here).
        view_fov_deg: vertical field of view of the default camera [deg].
    """

    chassis_size: tuple[float, float, float] = (3.3, 0.9, 0.75)
    chassis_center: tuple[float, float, float] = (1.05, 0.0, 0.95)
    cab_size: tuple[float, float, float] = (1.3, 1.3, 1.25)
    cab_center: tuple[float, float, float] = (-0.1, 0.0, 2.0)
    wheel_widths: tuple[float, float, float, float] = (0.38, 0.38, 0.5, 0.5)
    arm_width: float = 0.12
    arm_thickness: float = 0.18
    arm_spacing: float = 1.25
    implement_depth: float = 0.85
    implement_width: float = 2.0
    implement_height: float = 0.75
    implement_heel: tuple[float, float, float] = (-0.1, 0.0, -0.55)
    cog_radius: float = 0.14
    ground_size: float = 30.0
    view_center: tuple[float, float, float] = (1.6, 0.0, 1.1)
    view_distance: float = 9.0
    view_elevation_deg: float = 26.0
    view_fov_deg: float = 45.0

    def __post_init__(self) -> None:
        for name in ("chassis_size", "cab_size", "wheel_widths"):
            if any(not (v > 0.0) for v in getattr(self, name)):
                raise ValueError(f"DisplayGeometry.{name}: sizes must be > 0")
        for name in (
            "arm_width",
            "arm_thickness",
            "implement_depth",
            "implement_width",
            "implement_height",
            "cog_radius",
            "ground_size",
            "view_distance",
        ):
            if not (getattr(self, name) > 0.0):
                raise ValueError(f"DisplayGeometry.{name}: must be > 0")
        if self.arm_spacing < 0.0:
            raise ValueError("DisplayGeometry.arm_spacing: must be >= 0")
        if not (0.0 < self.view_fov_deg < 170.0):
            raise ValueError("DisplayGeometry.view_fov_deg: must be in (0, 170)")
