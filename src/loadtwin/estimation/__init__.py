"""Payload estimators: ``interpolation`` (Kyrtsos & Worrell 1990), ``static`` (Yung et al. 2016)
and ``dynamic`` (Tuerlinckx et al. 2025 after Ferlibas & Ghabcheloo 2021).

All follow one contract (:class:`~loadtwin.estimation.base.PayloadEstimator`)::

    est = make_estimator("dynamic", machine, damping="ideal")
    est.calibrate([empty_log, loaded_log], known_payloads=[0, 475])   # -> est
    df = est.estimate(log)          # one row per sample: payload_mass, payload_mass_mvrms, ...
    row = est.update(sample)        # streaming, same numbers as estimate
    est.save("cal.json")
    est = load_calibration("cal.json", machine)

See ``docs/estimators.md``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from loadtwin.errors import CalibrationFileError
from loadtwin.estimation.base import BASE_COLUMNS, PayloadEstimator, as_log, sensor_frame
from loadtwin.estimation.calfile import SCHEMA_VERSION, read_calibration
from loadtwin.estimation.dynamic import DynamicEstimator
from loadtwin.estimation.interpolation import InterpolationEstimator
from loadtwin.estimation.metrics import evaluate
from loadtwin.estimation.static import StaticEstimator
from loadtwin.machine import Machine, load_machine

ESTIMATORS: dict[str, type[PayloadEstimator]] = {
    "interpolation": InterpolationEstimator,
    "static": StaticEstimator,
    "dynamic": DynamicEstimator,
}
"""Method name → estimator class."""

PRESETS: dict[str, dict[str, dict[str, Any]]] = {
    "dynamic": {
        "tuerlinckx2025": {
            "damping": "ideal",
            "friction": "viscous",
            "force_offset": False,
            "eta": "machine",
            "latency": "none",
            "payload_point": "implement",
            "extrapolate": False,
            "chassis_accel": False,
        },
        "tuerlinckx2025-none": {
            "damping": "none",
            "friction": "viscous",
            "force_offset": False,
            "eta": "machine",
            "latency": "none",
            "payload_point": "implement",
            "extrapolate": False,
            "chassis_accel": False,
        },
    },
    "static": {"yung2016": {"payload_point": "implement", "loss": "linear", "latency": "none"}},
    "interpolation": {"kyrtsos1990": {"latency": "none"}},
}
"""Named configurations of the papers (method → preset → settings): the reproductions use them;
the defaults of each estimator are the most accurate configuration measured
(``docs/estimators.md``). ``tuerlinckx2025``: Tuerlinckx et al. 2025 §3.1 (π from the
no-payload log, C_HC against the ideal torque); ``tuerlinckx2025-none``: the same without the
damping model (their initial model); ``yung2016``: Yung et al. 2016; ``kyrtsos1990``: the
linear interpolation of Kyrtsos & Worrell."""


def preset_settings(method: str, preset: str | None) -> dict[str, Any]:
    """The settings of a named preset of ``method`` (``{}`` for ``None``).

    Raises:
        ValueError: unknown preset (the message lists the method's presets).
    """
    if preset is None:
        return {}
    names = PRESETS.get(method, {})
    if preset not in names:
        raise ValueError(
            f"unknown preset {preset!r} for {method}; presets: {', '.join(sorted(names)) or 'none'}"
        )
    return dict(names[preset])


def make_estimator(
    method: str,
    machine: Machine | str | Path = "reference",
    *,
    preset: str | None = None,
    **settings: Any,
) -> PayloadEstimator:
    """A new (uncalibrated) estimator of ``method``: its defaults (the best configuration
    measured), or a named ``preset`` (:data:`PRESETS`), overridden by ``settings``."""
    try:
        cls = ESTIMATORS[method]
    except KeyError:
        raise ValueError(f"unknown method {method!r}; choose from {sorted(ESTIMATORS)}") from None
    return cls(machine, **{**preset_settings(method, preset), **settings})


def load_calibration(
    path: str | Path, machine: Machine | str | Path = "reference"
) -> PayloadEstimator:
    """The calibrated estimator stored in a calibration file (any method).

    Raises:
        CalibrationFileError: malformed, newer schema, unknown method, or another machine.
    """
    m = load_machine(machine)
    doc = read_calibration(path, m)
    cls = ESTIMATORS.get(doc["method"])
    if cls is None:
        raise CalibrationFileError(
            f"unknown method {doc['method']!r}", path=str(path), field="method"
        )
    return cls._from_doc(doc, m, str(path))


__all__ = [
    "BASE_COLUMNS",
    "ESTIMATORS",
    "PRESETS",
    "SCHEMA_VERSION",
    "DynamicEstimator",
    "InterpolationEstimator",
    "PayloadEstimator",
    "StaticEstimator",
    "as_log",
    "evaluate",
    "load_calibration",
    "make_estimator",
    "preset_settings",
    "sensor_frame",
]
