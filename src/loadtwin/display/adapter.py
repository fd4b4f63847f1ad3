"""From the service's numbers to what the display draws: `DisplayFrame` and `DisplayGeometry`.

The display itself does no kinematics; this adapter does it with the project's own functions
(`loadtwin.kinematics`, `loadtwin.dynamics.attitude_matrix`) in the frame the pipeline uses
(`loadtwin.realtime.pipeline`): chassis origin at the world origin, yaw 0, attitude
``R = Ry(pitch)·Rx(roll)`` (ISO 8855), the front axle rolled by ``axle_roll − roll`` about its
pivot.

* :func:`geometry_from_machine`: static sizes of the drawn machine from the machine file.
* :func:`frame_from`: one frame from a sample (sensor readings) and a pipeline result.
* :func:`frame_from_update`: the same from a service update, with the status and the sensor
  faults of the published result packet (watchdog faults included).
* :class:`DisplayBridge`: the ``on_result`` callback of ``UdpServer`` that feeds an
  `OperatorDisplay`: cheap in the server thread (a frame is built only at most ``rate_hz``
  times a second, and at once when the status or the faults change).
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable, Mapping
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np

from loadtwin.dynamics import attitude_matrix
from loadtwin.kinematics import arm_phi_from_reading, theta4_from_reading
from loadtwin.machine import Machine
from loadtwin.realtime.packets import Fault

from .frame import DisplayFrame, DisplayGeometry, FloatArray, WeighView

if TYPE_CHECKING:
    from loadtwin.realtime.service import PipelineResult, ServiceUpdate

__all__ = ["DisplayBridge", "frame_from", "frame_from_update", "geometry_from_machine"]

log = logging.getLogger(__name__)

_WHEELS = ("fl", "fr", "rl", "rr")
_NAN3 = np.full(3, np.nan)


def _roty(angle: float) -> FloatArray:
    """Rotation that takes +x toward +z by `angle` (a positive loader-plane angle)."""
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, 0.0, -s], [0.0, 1.0, 0.0], [s, 0.0, c]])


def _rx(angle: float) -> FloatArray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def geometry_from_machine(machine: Machine) -> DisplayGeometry:
    """Sizes of the drawn machine from its file (boxes around the real wheel positions).

    The body spans from behind the rear axle to in front of the front axle, the cab sits over
    the rear axle, the bucket's size follows the implement's width and payload point.
    """
    s = machine.spec
    w = s.wheels
    x_front = 0.5 * (w.fl.center[0] + w.fr.center[0])
    x_rear = 0.5 * (w.rl.center[0] + w.rr.center[0])
    r_front = 0.5 * (w.fl.radius + w.fr.radius)
    r_rear = 0.5 * (w.rl.radius + w.rr.radius)
    track = min(w.fl.center[1] - w.fr.center[1], w.rl.center[1] - w.rr.center[1])
    body_lo = x_rear - 0.6 * r_rear
    body_hi = x_front + 1.1 * r_front
    body_z = s.chassis.cog[2]
    body_h = max(0.5, 1.4 * (body_z - 0.6 * r_front))
    arm_x, arm_z = s.loader.arm_pivot
    cab_z0 = r_rear + 0.5 * body_h
    cab_h = max(1.0, arm_z + 0.6 - cab_z0)
    imp = s.loader.implement
    ppx, ppz = imp.payload_point
    depth = max(0.4, 2.0 * ppx + 0.1)
    height = max(0.3, 2.0 * ppz + 0.15)
    mid_x = 0.5 * (body_lo + body_hi)
    return DisplayGeometry(
        chassis_size=(body_hi - body_lo, max(0.5, 0.45 * track), body_h),
        chassis_center=(mid_x, 0.0, body_z),
        cab_size=(1.4 * r_rear, max(0.8, 0.7 * track), cab_h),
        cab_center=(x_rear + 0.1, 0.0, cab_z0 + 0.5 * cab_h),
        wheel_widths=(w.fl.width, w.fr.width, w.rl.width, w.rr.width),
        arm_width=0.12,
        arm_thickness=0.18,
        arm_spacing=min(track * 0.7, max(0.0, imp.width - 0.4)),
        implement_depth=depth,
        implement_width=imp.width,
        implement_height=height,
        implement_heel=(-0.05, 0.0, -0.05),
        cog_radius=0.14,
        view_center=(0.5 * (x_rear + x_front + machine.a3), 0.0, 0.5 * arm_z + 0.3),
        view_distance=max(9.0, 1.9 * (x_front - x_rear + arm_x + machine.a3)),
    )


def _f(x: Any) -> float:
    return math.nan if x is None else float(x)


def frame_from(
    machine: Machine,
    sample: Mapping[str, float] | None,
    result: PipelineResult,
    *,
    status: str | None = None,
    sensor_fault: bool = False,
    fault_text: str = "",
    t: float | None = None,
    link_text: str = "",
) -> DisplayFrame:
    """One display frame.

    Args:
        machine: The machine.
        sample: Sensor readings (``roll``, ``pitch``, ``axle_roll``, ``arm_angle``,
            ``implement_angle`` [rad], ``t`` [s]); None: the angles the result carries.
        result: The pipeline's output for that sample (its ``payload_mass``, the "Payload
            (instant)" line, is shown only while its ``valid`` is true; NaN, ``n/a``,
            otherwise).
        status: Status to show (default the result's); ``loadtwin serve`` passes the published
            one, which is ``unknown`` on a sensor fault.
        sensor_fault, fault_text: The fault banner.
        t: Time to show [s] (default the sample's ``t``, else 0).
        link_text: The link line (lagging, age, counters; :func:`link_description`).
    """

    def get(name: str) -> float:
        if sample is not None and name in sample:
            return float(sample[name])
        return _f(getattr(result, name, None))

    roll, pitch, axle_roll = get("roll"), get("pitch"), get("axle_roll")
    arm, imp = get("arm_angle"), get("implement_angle")
    roll = roll if math.isfinite(roll) else 0.0
    pitch = pitch if math.isfinite(pitch) else 0.0
    s = machine.spec
    rigid = s.front_axle.rigid  # a rigid axle rolls with the chassis
    rel = axle_roll - roll if math.isfinite(axle_roll) and not rigid else 0.0
    R = attitude_matrix(roll, pitch)
    phi = float(arm_phi_from_reading(machine, arm)) if math.isfinite(arm) else 0.0
    th4 = float(theta4_from_reading(machine, imp)) if math.isfinite(imp) else 0.0
    A = machine.arm_pivot
    B = A + machine.a3 * np.array([math.cos(phi), math.sin(phi)])
    arm_pivot = R @ np.array([A[0], 0.0, A[1]])
    imp_pivot = R @ np.array([B[0], 0.0, B[1]])
    imp_rot = R @ _roty(phi + th4)

    piv = np.array(s.front_axle.pivot)
    Rax = _rx(rel)
    centers = np.empty((4, 3))
    radii = np.empty(4)
    contacts = np.empty((4, 3))
    for k, name in enumerate(_WHEELS):
        wh = getattr(s.wheels, name)
        c = np.array(wh.center, dtype=float)
        g = c - np.array([0.0, 0.0, wh.radius])
        if k < 2:
            c = piv + Rax @ (c - piv)
            g = piv + Rax @ (g - piv)
        centers[k] = R @ c
        contacts[k] = R @ g
        radii[k] = wh.radius

    # Support polygon on the ground: the 2D vertices (gravity plane = world x, y at yaw 0)
    # lifted onto the plane through the tyre contacts.
    poly2 = result.support_polygon
    if poly2 is not None and poly2.shape[0] >= 3 and bool(np.all(np.isfinite(poly2))):
        A3 = np.column_stack([contacts[:, 0], contacts[:, 1], np.ones(4)])
        coef = np.linalg.lstsq(A3, contacts[:, 2], rcond=None)[0]
        z = poly2[:, 0] * coef[0] + poly2[:, 1] * coef[1] + coef[2]
        poly = np.column_stack([poly2, z])
    else:  # no stability numbers: no zone drawn
        poly = np.empty((0, 3))

    if t is None:
        t = float(sample["t"]) if sample is not None and "t" in sample else 0.0
    st = status if status is not None else result.status
    if st not in ("ok", "warning", "danger", "unknown"):
        st = "unknown"
    cog = result.cog if bool(np.all(np.isfinite(result.cog))) else _NAN3
    extra = getattr(result, "extra", None) or {}
    return DisplayFrame(
        chassis_rotation=R,
        chassis_position=np.zeros(3),
        arm_pivot=arm_pivot,
        implement_pivot=imp_pivot,
        implement_rotation=imp_rot,
        wheel_centers=centers,
        wheel_radii=radii,
        cog=cog,
        support_polygon=poly,
        margins=dict(result.margins),
        min_margin=result.min_margin,
        payload_mvrms=result.payload_mvrms,
        # the per-sample estimate only while the estimator says it is valid: an estimate that
        # is settling or flagged reads n/a, not a figure that looks like any other
        payload_mass=result.payload_mass if bool(getattr(result, "valid", True)) else math.nan,
        payload_sigma=result.payload_sigma,
        allowable_kg=result.allowable_kg,
        status=st,  # type: ignore[arg-type]
        sensor_fault=sensor_fault,
        fault_text=fault_text,
        t=t,
        link_text=link_text,
        payload_shown=_f(extra.get("shown_payload")),
        payload_shown_sigma=_f(extra.get("shown_sigma")),
        weighing=weigh_view(extra),
    )


PAYLOAD_RULES: dict[str, str] = {
    "conservative": "the larger of the instant and the 10 s window, + 2σ",
    "mvrms": "the 10 s window, + 2σ",
    "instant": "the instant estimate, + 2σ",
}
"""In words, which payload drives the allowable weight, per ``AssessmentPipeline.payload``."""


def weigh_view(extra: Mapping[str, Any]) -> WeighView | None:
    """The scale's view from a pipeline result's ``extra`` (None without a bucket detector)."""
    if "bucket_state" not in extra:
        return None
    bucket = extra.get("bucket")
    book = extra.get("loads")
    load = book.load if book is not None else None
    kw: dict[str, Any] = {
        "state": str(extra["bucket_state"]),
        "steady": bool(extra.get("steady", False)),
        "payload_used_kg": _f(extra.get("payload_used")),
        "payload_rule": PAYLOAD_RULES.get(str(extra.get("payload_mode", "")), ""),
        "full_scale_kg": _f(extra.get("full_scale")),
    }
    if bucket is not None:
        kw.update(bucket_kg=_f(bucket.weight_kg), bucket_sigma_kg=_f(bucket.sigma_kg))
        kw["method"] = str(bucket.method)
    if load is not None:
        kw.update(
            load_number=int(load.number),
            total_kg=float(load.total_kg),
            total_sigma_kg=float(load.sigma_kg),
            target_kg=float(load.target_kg),
            remaining_kg=float(load.remaining_kg),
            pending_kg=float(load.pending_kg),
        )
        closed = sorted([*load.buckets, *load.pending], key=lambda b: b.index)[-6:]
        kw["last_buckets"] = tuple(
            (int(b.index), float(b.weight_kg), tuple(b.flags)) for b in closed
        )
        marks = [(float(b.t_start), "fill") for b in closed]
        marks += [(float(b.t_end), "dump") for b in closed if math.isfinite(b.t_end)]
        if bucket is not None:
            marks.append((float(bucket.t_start), "fill"))
        kw["marks"] = tuple(sorted(marks))
    return WeighView(**kw)


def fault_description(update: ServiceUpdate) -> str:
    """Plain words for the faults of a published result ("" when none)."""

    res = update.result
    parts = []
    if Fault.STALE in res.faults:
        parts.append("no sensor data (stale)")
    if Fault.FROZEN in res.faults:
        chans = ", ".join(res.faulted_channels()) or "a channel"
        parts.append(f"frozen: {chans}")
    if Fault.STUCK in res.faults:
        chans = ", ".join(res.faulted_channels()) or "a pressure"
        parts.append(f"stuck (no response to motion): {chans}")
    if Fault.LAG in res.faults:
        parts.append(f"data {res.age * 1e3:.0f} ms old (service lagging)")
    if Fault.RECORDER in res.faults:
        parts.append("recording stopped")
    if Fault.PIPELINE_ERROR in res.faults:
        parts.append("processing error")
    return "; ".join(parts)


def link_description(update: ServiceUpdate) -> str:
    """The link line of the page: lagging or not, the data's age and the main counters."""
    res = update.result
    if res.version < 2:
        return ""
    c = res.counters_dict()
    malformed = sum(v for k, v in c.items() if k.startswith("malformed_"))
    age = f"age {res.age * 1e3:.0f} ms" if math.isfinite(res.age) else "age n/a"
    state = "LAGGING" if res.lagging else "ok"
    return (
        f"{state}, {age}; received {c['received']}, lost {c['lost']} "
        f"(kernel {c['kernel_drops']}), bridged {c['bridged']}, late {c['late']}, "
        f"duplicate {c['duplicate']}, malformed {malformed}, untrusted "
        f"{c['untrusted_source'] + c['malformed_auth']}, shed {c['shed']}, "
        f"resyncs {c['resyncs']}, stale/frozen/stuck {c['stale_events']}/"
        f"{c['frozen_events']}/{c['stuck_events']}, recorder errors {c['recorder_errors']}"
    )


def frame_from_update(machine: Machine, update: ServiceUpdate) -> DisplayFrame | None:
    """The frame for a service update (None when there are no pipeline numbers to show).

    The status is the published one; stale, frozen, stuck, lag, recorder and pipeline-error
    faults show the banner (an estimate that is not yet valid is shown as status ``unknown``,
    not as a sensor fault); the link line shows lagging, the data's age and the counters.
    """

    if update.pipeline is None:
        return None
    res = update.result
    text = fault_description(update)
    sample = update.sensor.as_dict() if update.sensor is not None else None
    return frame_from(
        machine,
        sample,
        update.pipeline,
        status=res.status.name.lower(),
        sensor_fault=bool(res.faults & _BANNER),
        fault_text=text,
        t=res.t,
        link_text=link_description(update),
    )


def _banner_faults() -> int:
    return int(
        Fault.STALE | Fault.FROZEN | Fault.PIPELINE_ERROR | Fault.STUCK | Fault.LAG | Fault.RECORDER
    )


_BANNER = _banner_faults()


class _Display(Protocol):
    def update(self, frame: DisplayFrame) -> None: ...


class DisplayBridge:
    """``on_result`` callback feeding a display from the service, cheap in the server thread.

    A frame is built (about 0.1 ms) only when ``1/rate_hz`` has passed since the last one, or
    at once (but at most every 5 ms) when the published status or fault bits change, or for a
    watchdog-tick result; every other call is a few attribute reads. The display then applies
    its own throttle.

    Args:
        machine: The machine.
        display: Anything with ``update(frame)`` (an `OperatorDisplay`).
        rate_hz: Most frames built per second (default 60, twice the display's push rate).
        clock: Monotonic clock [s].

    Attributes:
        frames: Frames built and offered to the display.
        calls: Updates seen.
        errors: Frames that could not be built (logged once).
    """

    def __init__(
        self,
        machine: Machine,
        display: _Display,
        rate_hz: float = 60.0,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.machine = machine
        self.display = display
        self.period = 0.0 if math.isinf(rate_hz) else 1.0 / rate_hz
        self.clock = clock
        self.frames = 0
        self.calls = 0
        self.errors = 0
        self._next = -math.inf
        self._last = -math.inf
        self.min_gap = min(self.period, 0.005)
        self._key: tuple[int, int] | None = None
        self._update: ServiceUpdate | None = None

    def refresh(self) -> None:
        """Build and offer a frame from the last update now (after an operator's action: the
        page shows its effect even when no sensor data comes in)."""
        up = self._update
        if up is not None:
            self._next = -math.inf
            self._last = -math.inf
            self(up)

    def __call__(self, update: ServiceUpdate) -> None:
        self.calls += 1
        res = update.result
        if update.pipeline is not None:
            self._update = update
        key = (int(res.status), int(res.faults))
        now = self.clock()
        if now < self._next:
            urgent = key != self._key or res.is_tick
            # a change goes out at once, but a flickering status cannot make it build every packet
            if not urgent or now - self._last < self.min_gap:
                return
        self._next = now + self.period
        self._last = now
        self._key = key
        try:
            frame = frame_from_update(self.machine, update)
        except Exception:  # a display problem must not stop the service
            self.errors += 1
            if self.errors == 1:
                log.exception("display frame failed")
            return
        if frame is not None:
            self.display.update(frame)
            self.frames += 1
