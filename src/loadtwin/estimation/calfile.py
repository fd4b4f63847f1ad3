"""Calibration files: JSON, schema-versioned, carrying the machine's identity, written atomically.

Layout (schema version 1)::

    {
      "format": "loadtwin-calibration",
      "schema_version": 1,
      "method": "dynamic",                      # interpolation | static | dynamic
      "machine": {"name": "reference", "hash": "0123456789abcdef"},
      "loadtwin_version": "0.1.0",
      "created": "2026-01-01T12:00:00+00:00",
      "settings": {...},                        # the estimator's __init__ arguments
      "learned": {...},                         # the calibrated values (names end in "_")
      "calibration_logs": [{"path": ..., "known_payload": ..., "samples": ...,
                             "machine_hash": ...}]
    }

Numbers are JSON numbers (exact float round trip); arrays are lists; a non-finite float is
written as ``null`` (strict JSON: no NaN or Infinity). Reading refuses, with a
:class:`~loadtwin.errors.CalibrationFileError` naming the field: another format, a newer schema,
an unknown method or setting, a missing learned value, and a file for another machine (hash
mismatch). Before that, every value is checked (:func:`check_values`): a file over
:data:`MAX_FILE_BYTES`, not UTF-8, nested deeper than :data:`MAX_DEPTH`, a list longer than
:data:`MAX_LIST`, a string longer than :data:`MAX_STRING`, ``NaN``/``Infinity`` literals,
numbers beyond :data:`MAX_ABS` (or integers of more than 30 digits), text where a learned
number is expected, and the common settings outside their range (:data:`SETTING_RANGES`) are
refused with the field's dotted path.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from loadtwin.errors import CalibrationFileError
from loadtwin.files import write_text_atomic
from loadtwin.io.jsonable import to_json
from loadtwin.machine import Machine

MAX_FILE_BYTES = 8 << 20
"""Largest calibration file read [bytes]."""
MAX_DEPTH = 8
"""Deepest nesting of objects and lists below the top level."""
MAX_LIST = 10_000
"""Longest list anywhere in the file."""
MAX_STRING = 4096
"""Longest string anywhere in the file."""
MAX_ABS = 1e15
"""Largest magnitude of any number in the file."""

SETTING_RANGES: dict[str, tuple[float, float]] = {
    "cutoff_hz": (1e-3, 1e3),
    "zeta": (1e-3, 100.0),
    "window_s": (1e-3, 3600.0),
    "settle_s": (0.0, 3600.0),
    "range_margin": (0.0, 1.0),
    "accel_deadband": (0.0, 10.0),
    "gain_sigma": (0.0, 1.0),
    "max_condition": (1.0, 1e15),
    "max_latency_s": (0.0, 10.0),
}
"""Allowed closed range of the numeric settings the estimators share (None allowed where the
estimator takes None); ``filter_order`` must be 2, 4 or 6."""

_FREE_FORM = ("report_",)  # learned diagnostics that may hold text


class _Bad:
    """A JSON number the parser must not turn into a value (NaN, Infinity, a huge integer)."""

    def __init__(self, text: str) -> None:
        self.text = text


def _walk(value: Any, path: str, depth: int, text_ok: bool, p: str) -> None:
    def bad(msg: str) -> CalibrationFileError:
        return CalibrationFileError(msg, path=p, field=path)

    if depth > MAX_DEPTH:
        raise bad(f"nested deeper than {MAX_DEPTH} levels")
    if isinstance(value, _Bad):
        raise bad(f"{value.text[:20]}{'...' if len(value.text) > 20 else ''} is not allowed here")
    if isinstance(value, bool) or value is None:
        return
    if isinstance(value, int | float):
        if not math.isfinite(value) or abs(value) > MAX_ABS:
            raise bad(f"{value!r} is not a finite number within ±{MAX_ABS:g}")
        return
    if isinstance(value, str):
        if not text_ok:
            raise bad("text where a number is expected")
        if len(value) > MAX_STRING:
            raise bad(f"a string of {len(value)} characters, at most {MAX_STRING}")
        return
    if isinstance(value, list):
        if len(value) > MAX_LIST:
            raise bad(f"a list of {len(value)} elements, at most {MAX_LIST}")
        for k, v in enumerate(value):
            _walk(v, f"{path}[{k}]", depth + 1, text_ok, p)
        return
    if isinstance(value, dict):
        if len(value) > MAX_LIST:
            raise bad(f"an object of {len(value)} members, at most {MAX_LIST}")
        for k, v in value.items():
            _walk(v, f"{path}.{k}", depth + 1, text_ok, p)
        return
    raise bad(f"unexpected {type(value).__name__}")


def check_values(doc: dict[str, Any], p: str) -> None:
    """Check every value of a parsed calibration document (module docstring).

    Raises:
        CalibrationFileError: naming the first bad field by its dotted path.
    """
    for key, value in doc.items():
        if key not in ("settings", "learned"):
            _walk(value, key, 1, True, p)
    settings, learned = doc.get("settings"), doc.get("learned")
    if isinstance(settings, dict):
        for key, value in settings.items():
            _walk(value, f"settings.{key}", 1, True, p)
            if key in SETTING_RANGES and value is not None:
                lo, hi = SETTING_RANGES[key]
                if isinstance(value, bool) or not isinstance(value, int | float):
                    raise CalibrationFileError("must be a number", path=p, field=f"settings.{key}")
                if not lo <= value <= hi:
                    raise CalibrationFileError(
                        f"{value!r} outside [{lo:g}, {hi:g}]", path=p, field=f"settings.{key}"
                    )
        fo = settings.get("filter_order")
        if fo is not None and (isinstance(fo, bool) or fo not in (2, 4, 6)):
            raise CalibrationFileError(
                f"{fo!r}: must be 2, 4 or 6", path=p, field="settings.filter_order"
            )
    if isinstance(learned, dict):
        for key, value in learned.items():
            _walk(value, f"learned.{key}", 1, key in _FREE_FORM, p)
        dt = learned.get("dt_")
        if isinstance(dt, int | float) and not isinstance(dt, bool) and not 0.0 < dt <= 1.0:
            raise CalibrationFileError(
                f"sample period {dt!r} s outside (0, 1]", path=p, field="learned.dt_"
            )


def _parse_int(text: str) -> int | _Bad:
    return int(text) if len(text.lstrip("-")) <= 30 else _Bad(text)


FORMAT = "loadtwin-calibration"
SCHEMA_VERSION = 1
"""Version of the calibration file layout; bumped on any incompatible change."""


def write_calibration(path: str | Path, doc: Mapping[str, Any]) -> Path:
    """Write a calibration document atomically (temporary file in the same folder + rename)."""
    path = Path(path)
    body = {
        "format": FORMAT,
        "schema_version": SCHEMA_VERSION,
        "created": datetime.now(UTC).isoformat(timespec="seconds"),
        **to_json(dict(doc)),
    }
    text = json.dumps(body, indent=2, allow_nan=False) + "\n"
    return write_text_atomic(path, text)


def read_calibration(path: str | Path, machine: Machine) -> dict[str, Any]:
    """Read and check a calibration document (format, schema, machine identity).

    Raises:
        CalibrationFileError: see the module docstring.
    """
    p = str(path)
    try:
        size = Path(path).stat().st_size
        if size > MAX_FILE_BYTES:
            raise CalibrationFileError(f"a file of {size} bytes, at most {MAX_FILE_BYTES}", path=p)
        raw = Path(path).read_bytes()
    except OSError as exc:
        raise CalibrationFileError(f"cannot read the file: {exc.strerror}", path=p) from exc
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise CalibrationFileError(
            f"not UTF-8 text (byte {exc.start}); save the file as UTF-8", path=p
        ) from None
    try:
        doc = json.loads(text, parse_constant=_Bad, parse_int=_parse_int)
    except json.JSONDecodeError as exc:
        raise CalibrationFileError(f"not JSON: {exc.msg}", path=p, line=exc.lineno) from exc
    except RecursionError:
        raise CalibrationFileError(f"nested deeper than {MAX_DEPTH} levels", path=p) from None
    if isinstance(doc, dict):
        check_values(doc, p)
    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        raise CalibrationFileError(
            f"not a loadtwin calibration file (format must be {FORMAT!r})", path=p, field="format"
        )
    ver = doc.get("schema_version")
    if not isinstance(ver, int) or isinstance(ver, bool) or ver < 1:
        raise CalibrationFileError(f"bad schema_version {ver!r}", path=p, field="schema_version")
    if ver > SCHEMA_VERSION:
        raise CalibrationFileError(
            f"written by a newer loadtwin (calibration schema {ver} > {SCHEMA_VERSION} that this "
            "version reads); upgrade loadtwin or calibrate again",
            path=p,
            field="schema_version",
        )
    ident = doc.get("machine")
    if not isinstance(ident, dict) or "hash" not in ident:
        raise CalibrationFileError("missing the machine identity", path=p, field="machine.hash")
    if ident["hash"] != machine.hash:
        raise CalibrationFileError(
            f"calibrated for machine {ident.get('name')!r} (hash {ident['hash']}), not for "
            f"{machine.name!r} (hash {machine.hash}) from {machine.source}; calibrate this "
            "machine",
            path=p,
            field="machine.hash",
        )
    for key in ("method", "settings", "learned"):
        if key not in doc:
            raise CalibrationFileError(f"missing '{key}'", path=p, field=key)
    if not isinstance(doc["settings"], dict) or not isinstance(doc["learned"], dict):
        raise CalibrationFileError("'settings' and 'learned' must be objects", path=p)
    return doc
