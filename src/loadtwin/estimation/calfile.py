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
mismatch).
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from loadtwin.errors import CalibrationFileError
from loadtwin.io.jsonable import to_json
from loadtwin.machine import Machine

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
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    try:
        with open(tmp, "w", encoding="utf-8") as fh:
            fh.write(text)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()
    return path


def read_calibration(path: str | Path, machine: Machine) -> dict[str, Any]:
    """Read and check a calibration document (format, schema, machine identity).

    Raises:
        CalibrationFileError: see the module docstring.
    """
    p = str(path)
    try:
        text = Path(path).read_text("utf-8")
    except OSError as exc:
        raise CalibrationFileError(f"cannot read the file: {exc.strerror}", path=p) from exc
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as exc:
        raise CalibrationFileError(f"not JSON: {exc.msg}", path=p, line=exc.lineno) from exc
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
