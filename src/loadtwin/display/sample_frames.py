"""Made-up frames for tests, screenshots and ``python -m loadtwin.display``.

Nothing here is the twin's physics: the geometry is a plausible mid-size tractor, the COG is a
two-mass mix and the margins are 2-D distances to the edges of a rectangle of tyre contact
points. Use the real pipeline for real numbers.
"""

from __future__ import annotations

import math

import numpy as np

from .frame import DisplayFrame, FloatArray


def _roty(angle: float) -> FloatArray:
    """Rotation about +y that lifts +x toward +z by `angle` (the loader plane's angle)."""
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, 0.0, -s], [0.0, 1.0, 0.0], [s, 0.0, c]])


def _rotz(angle: float) -> FloatArray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def demo_frame(
    *,
    t: float = 0.0,
    payload_kg: float = 300.0,
    arm_angle: float = math.radians(-25.0),
    implement_angle: float = math.radians(5.0),
    status: str | None = None,
    sensor_fault: bool = False,
    fault_text: str = "",
    position: tuple[float, float] = (0.0, 0.0),
    yaw: float = 0.0,
    wheelbase: float = 2.5,
    track: float = 1.8,
    radius_front: float = 0.55,
    radius_rear: float = 0.8,
    arm_pivot_c: tuple[float, float] = (1.45, 2.05),
    arm_length: float = 2.9,
    tractor_mass: float = 4200.0,
    tractor_cog_c: tuple[float, float, float] = (1.0, 0.0, 0.95),
) -> DisplayFrame:
    """A frame of a tractor on level ground, loader chord at `arm_angle` above horizontal,
    bucket floor at `implement_angle` above horizontal [rad]. `status` defaults to one
    derived from the demo margin (ok > 0.6 m > warning > 0.3 m > danger)."""
    R = _rotz(yaw)
    p = np.array([position[0], position[1], 0.0])

    def w(x: float, y: float, z: float) -> FloatArray:
        return p + R @ np.array([x, y, z])

    A = w(arm_pivot_c[0], 0.0, arm_pivot_c[1])
    B = A + R @ (arm_length * np.array([math.cos(arm_angle), 0.0, math.sin(arm_angle)]))
    R_imp = R @ _roty(implement_angle)
    # Payload COG roughly in the middle of the bucket.
    load = B + R_imp @ np.array([0.35, 0.0, -0.25])
    cog_t = w(*tractor_cog_c)
    m = max(payload_kg, 0.0)
    cog = (tractor_mass * cog_t + m * load) / (tractor_mass + m)
    half = track / 2.0
    wheels = np.array(
        [
            w(wheelbase, half, radius_front),
            w(wheelbase, -half, radius_front),
            w(0.0, half, radius_rear),
            w(0.0, -half, radius_rear),
        ]
    )
    # Contact rectangle (rl, rr, fr, fl), counter-clockwise seen from above.
    poly = np.array([w(0, half, 0), w(0, -half, 0), w(wheelbase, -half, 0), w(wheelbase, half, 0)])
    # Demo margins: distance of the COG's ground point to each edge, in the chassis frame.
    c = R.T @ (cog - p)
    margins = {
        "front": wheelbase - c[0],
        "rear": c[0],
        "left": half - c[1],
        "right": c[1] + half,
    }
    min_margin = min(margins.values())
    if status is None:
        status = "ok" if min_margin > 0.6 else "warning" if min_margin > 0.3 else "danger"
    # Demo "allowable": payload that brings the COG 0.3 m from the front edge (lever rule).
    x_lim = wheelbase - 0.3
    xl = float((R.T @ (load - p))[0])
    if xl > x_lim:
        allowable = tractor_mass * (x_lim - tractor_cog_c[0]) / (xl - x_lim) - m
    else:
        allowable = math.inf
    return DisplayFrame(
        chassis_rotation=R,
        chassis_position=p,
        arm_pivot=A,
        implement_pivot=B,
        implement_rotation=R_imp,
        wheel_centers=wheels,
        wheel_radii=np.array([radius_front, radius_front, radius_rear, radius_rear]),
        cog=cog,
        support_polygon=poly,
        margins={k: float(v) for k, v in margins.items()},
        min_margin=float(min_margin),
        payload_mvrms=float(payload_kg),
        payload_mass=float(payload_kg),
        payload_sigma=12.0,
        allowable_kg=float(allowable),
        status=status,  # type: ignore[arg-type]
        sensor_fault=sensor_fault,
        fault_text=fault_text,
        t=t,
    )
