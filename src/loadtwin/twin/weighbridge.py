"""The twin's weighbridge: the machine as built weighed on wheel-load scales, level and tilted.

:func:`weighbridge` stands the twin (the perturbed machine, empty implement) on the ground at
each of a set of tilts (:data:`TILTS`: level, 10° nose-up, 10° nose-down, as on a tilting
platform; ISO 789-6 raises one axle instead, which tilts the machine the same way relative to
gravity), lets it settle and reads, per wheel, the MuJoCo contact's normal force averaged over
the last second (``true_fz_*``) through a scale: a gain error per scale (drawn once per record,
the same scale under the same wheel at every tilt), then rounded to the display step. The
machine's own readings (IMU pitch and roll, axle roll, arm and implement angle) are the sensor
channels averaged over the same second, as an operator would read them off the display.

The record goes to :func:`loadtwin.stability.weighing.fit_weighing` with the *nominal* machine
file: the fit sees the scale readings and the sensor channels, never the as-built machine.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from loadtwin.machine import Machine
from loadtwin.machine.weighing import Weighing, WeighingRecord
from loadtwin.twin.perturb import field_rng
from loadtwin.twin.simulate import Twin

WHEELS = ("fl", "fr", "rl", "rr")

TILTS: tuple[tuple[str, float, float], ...] = (
    ("level", 0.0, 0.0),
    ("nose-up 10°", -math.radians(10.0), 0.0),
    ("nose-down 10°", math.radians(10.0), 0.0),
)
"""(name, ground slope pitch, ground slope roll) [rad] of each weighing, ISO signs (nose-down
pitch positive)."""


@dataclass(frozen=True)
class Scales:
    """Wheel-load scales.

    Attributes:
        resolution: Display step [kg].
        accuracy: Gain error of each scale, 1 sigma [fraction of the reading] (drawn once per
            record and scale, clipped at 3 sigma).
    """

    resolution: float = 10.0
    accuracy: float = 0.005


def weighbridge(
    machine: str | Path | Machine = "reference",
    *,
    seed: int = 0,
    build_seed: int | None = None,
    overrides: dict[str, Any] | None = None,
    tilts: tuple[tuple[str, float, float], ...] = TILTS,
    arm: float = -0.3,
    implement: float = 0.1,
    scales: Scales = Scales(),
    settle: float = 3.0,
    average: float = 1.0,
    swap: bool = True,
) -> WeighingRecord:
    """Weigh the twin's machine as built (module docstring).

    Args:
        machine: The nominal machine (name, path or Machine); the twin perturbs it with
            ``build_seed`` (default ``seed``) as every other run of this tractor.
        seed: Seed of the sensor noise and of the scales' gain errors.
        overrides: Scenario fields for every weighing (e.g. ``{"rear_ballast": 1000.0}``).
        tilts: The weighings (name, slope pitch, slope roll) [rad].
        arm: Arm chord angle [rad]; implement: implement angle θ4 [rad] while weighed.
        scales: The scales. settle: Time before reading [s]; average: reading window [s].
        swap: Read the first (level) weighing a second time with the scales swapped left and
            right (fl↔fr, rl↔rr): the pair cancels the scales' gain differences in the
            left/right split, which locates the front-axle pivot and the lateral COG.

    Returns:
        The record (scale readings per wheel [kg]).
    """

    gains = {
        w: 1.0
        + scales.accuracy
        * float(np.clip(field_rng(seed, f"weighbridge.scale.{w}").standard_normal(), -3, 3))
        for w in WHEELS
    }
    out: list[Weighing] = []
    name = ""
    for label, sp, sr in tilts:
        ov = dict(overrides or {})
        ov.update(
            payload=0.0,
            initial_arm=float(arm),
            initial_implement=float(implement),
            slope_pitch=float(sp),
            slope_roll=float(sr),
        )
        tw = Twin(machine, "hold", seed=seed, build_seed=build_seed, overrides=ov)
        name = tw.machine_nominal.name
        df = tw.run(settle + average).df
        seg = df[df["t"] >= df["t"].iloc[-1] - average]
        g = tw.machine.g
        mean = {
            c: float(seg[c].mean())
            for c in ("pitch", "roll", "axle_roll", "arm_angle", "implement_angle")
        }
        passes = [(label, WHEELS)]
        if swap and not out:
            passes.append((f"{label}, scales swapped", ("fr", "fl", "rr", "rl")))
        for name_, scale_of in passes:  # scale_of[i]: the scale under wheel WHEELS[i]
            loads = []
            for w, sc in zip(WHEELS, scale_of, strict=True):
                kg = float(seg[f"true_fz_{w}"].mean()) / g * gains[sc]
                step = scales.resolution
                loads.append(round(kg / step) * step if step > 0 else kg)
            out.append(
                Weighing(
                    name=name_,
                    pitch=mean["pitch"],
                    roll=mean["roll"],
                    axle_roll=mean["axle_roll"],
                    arm_angle=mean["arm_angle"],
                    implement_angle=mean["implement_angle"],
                    payload=0.0,
                    wheel_loads=(loads[0], loads[1], loads[2], loads[3]),
                )
            )
    return WeighingRecord(
        machine=name,
        description=f"loadtwin twin weighbridge: machine as built, build seed "
        f"{seed if build_seed is None else build_seed}, scale seed {seed}, "
        f"overrides {dict(overrides or {})}",
        scale_resolution=scales.resolution,
        scale_accuracy=scales.accuracy,
        weighings=tuple(out),
    )
