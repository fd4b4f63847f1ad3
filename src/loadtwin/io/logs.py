"""Sensor logs: one table per run, Parquet (default) or CSV, with metadata; validated on read.

Layout: columns ``t`` + :data:`~loadtwin.io.schema.SENSOR_NAMES` (+ optional ``true_*`` and any
extra columns), SI units, one row per sample. Metadata (a JSON object) travels in the Parquet
schema metadata under the key ``loadtwin``; in CSV, as the first line
``# loadtwin-metadata: {...}``. It always holds ``loadtwin_schema`` (the schema version); the twin
also writes the machine identity, perturbation, scenario, seed and package version.

Validation names the first bad column, unit or row. Hard errors: a missing column, a non-numeric
column, time that does not increase, pressures that look like bar, a newer schema. Per-sample
problems (NaN, a value outside its plausible range) do not reject the log: they are flagged in
:attr:`Log.sample_ok` so that an estimator can skip those samples and recover afterwards.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq
from numpy.typing import NDArray

from loadtwin.errors import LogFormatError
from loadtwin.files import atomic_path
from loadtwin.io.schema import (
    CHANNELS_BY_NAME,
    PRESSURE_NAMES,
    REQUIRED_COLUMNS,
    SCHEMA_VERSION,
    SENSOR_NAMES,
)

META_KEY = b"loadtwin"
CSV_META_PREFIX = "# loadtwin-metadata: "
BAR_SUSPECT = 1000.0  # [Pa] working pressures below 0.01 bar in every sample: the unit is bar


@dataclass
class Log:
    """A validated log.

    Attributes:
        df: The samples (columns ``t``, sensor channels, optional ``true_*``) [SI].
        metadata: The run's metadata (``loadtwin_schema``, machine identity, ...).
        path: Where it was read from, if from a file.
        sample_ok: Per-sample flag: every sensor channel finite and within its plausible range.
    """

    df: pd.DataFrame
    metadata: dict[str, Any] = field(default_factory=dict)
    path: str | None = None
    sample_ok: NDArray[np.bool_] | None = None

    def __post_init__(self) -> None:
        if self.sample_ok is None:
            self.sample_ok = validate_log(self.df, self.path)

    @property
    def sensors(self) -> pd.DataFrame:
        """Only ``t`` and the sensor channels: what an estimator may see."""
        return self.df.loc[:, list(REQUIRED_COLUMNS)]

    @property
    def has_truth(self) -> bool:
        """Whether the log has a ``true_payload_mass`` column."""
        return "true_payload_mass" in self.df.columns

    @property
    def machine_hash(self) -> str | None:
        """The nominal machine's hash from the metadata, if any."""
        h = self.metadata.get("machine_hash")
        return None if h is None else str(h)


def _row_line(path: str | None, row: int) -> int | None:
    """1-based file line of a data row (CSV: metadata line + header line before the data)."""
    if path is not None and str(path).endswith(".csv"):
        return row + 3
    return None


def validate_log(df: pd.DataFrame, path: str | Path | None = None) -> NDArray[np.bool_]:
    """Check a log table; return the per-sample ``sample_ok`` flags.

    Raises:
        LogFormatError: naming the first missing/non-numeric column, the first row where time
            does not increase, or a pressure column that looks like bar.
    """
    p = None if path is None else str(path)
    missing = [c for c in REQUIRED_COLUMNS if c not in df.columns]
    if missing:
        raise LogFormatError(
            f"missing column '{missing[0]}' (a log needs: {', '.join(REQUIRED_COLUMNS)})",
            path=p,
            field=missing[0],
        )
    for c in REQUIRED_COLUMNS:
        if not pd.api.types.is_numeric_dtype(df[c]) or pd.api.types.is_bool_dtype(df[c]):
            bad = pd.to_numeric(df[c], errors="coerce").isna() & df[c].notna()
            row = int(np.argmax(bad.to_numpy())) if bad.any() else 0
            raise LogFormatError(
                f"column '{c}' is not numeric (value {df[c].iloc[row]!r})",
                path=p,
                field=c,
                row=row,
                line=_row_line(p, row),
            )
    n = len(df)
    if n == 0:
        raise LogFormatError("the log has no rows", path=p)
    t = df["t"].to_numpy(dtype=float)
    if not np.all(np.isfinite(t)):
        row = int(np.argmax(~np.isfinite(t)))
        raise LogFormatError(
            "time 't' is not finite", path=p, field="t", row=row, line=_row_line(p, row)
        )
    if n > 1:
        dt = np.diff(t)
        if np.any(dt <= 0):
            row = int(np.argmax(dt <= 0)) + 1
            raise LogFormatError(
                f"time 't' does not increase ({t[row - 1]!r} then {t[row]!r})",
                path=p,
                field="t",
                row=row,
                line=_row_line(p, row),
            )
    for c in PRESSURE_NAMES:
        v = np.abs(df[c].to_numpy(dtype=float))
        v = v[np.isfinite(v)]
        if v.size and v.max() > 0 and v.max() < BAR_SUSPECT:
            raise LogFormatError(
                f"pressures in '{c}' peak at {v.max():.4g}: that looks like bar, the log must be "
                "in Pa (multiply by 1e5)",
                path=p,
                field=c,
            )
    ok = np.ones(n, dtype=bool)
    for c in SENSOR_NAMES:
        ch = CHANNELS_BY_NAME[c]
        v = df[c].to_numpy(dtype=float)
        ok &= np.isfinite(v) & (v >= ch.lo) & (v <= ch.hi)
    return ok


def _clean_meta(metadata: Mapping[str, Any] | None) -> dict[str, Any]:
    meta = dict(metadata or {})
    meta["loadtwin_schema"] = SCHEMA_VERSION
    json.dumps(meta)  # fail early on non-JSON metadata
    return meta


def write_log(
    df: pd.DataFrame,
    path: str | Path,
    metadata: Mapping[str, Any] | None = None,
    csv: bool | None = None,
) -> Path:
    """Write a log atomically (temporary name in the same folder, then rename).

    Args:
        df: The samples; validated first.
        path: Destination; ``.csv`` selects CSV unless ``csv`` says otherwise.
        metadata: JSON-serializable metadata; ``loadtwin_schema`` is added.
        csv: Force CSV (True) or Parquet (False).

    Returns:
        The final path.
    """
    path = Path(path)
    if csv is None:
        csv = path.suffix.lower() == ".csv"
    validate_log(df, path)
    meta = _clean_meta(metadata)
    with atomic_path(path) as tmp:
        if csv:
            with open(tmp, "w", encoding="utf-8", newline="") as fh:
                fh.write(CSV_META_PREFIX + json.dumps(meta) + "\n")
                df.to_csv(fh, index=False, float_format="%.17g")
        else:
            table = pa.Table.from_pandas(df, preserve_index=False)
            md = dict(table.schema.metadata or {})
            md[META_KEY] = json.dumps(meta).encode()
            pq.write_table(table.replace_schema_metadata(md), tmp, compression="zstd")
    return path


def with_channels(df: pd.DataFrame, channels: Sequence[str] | None) -> pd.DataFrame:
    """``df`` with the sensor channels not in ``channels`` added as NaN where absent (a reader
    that needs only ``channels`` accepts a file without the others); ``None``: ``df`` as is."""
    if channels is None:
        return df
    need = set(channels) | {"t"}
    absent = [c for c in REQUIRED_COLUMNS if c not in df.columns and c not in need]
    if not absent:
        return df
    return df.assign(**dict.fromkeys(absent, np.nan))


def read_log(path: str | Path, channels: Sequence[str] | None = None) -> Log:
    """Read and validate a log (Parquet or CSV, by suffix).

    Args:
        path: The file.
        channels: The sensor channels the reader needs (``None``: every channel of the
            schema); the others may be absent from the file and read as NaN.

    Raises:
        LogFormatError: unreadable file, bad metadata, newer schema, or a validation failure.
    """
    path = Path(path)
    p = str(path)
    if not path.exists():
        raise LogFormatError("no such file", path=p)
    meta: dict[str, Any] = {}
    try:
        if path.suffix.lower() == ".csv":
            with open(path, encoding="utf-8") as fh:
                first = fh.readline()
            skip = 0
            if first.startswith(CSV_META_PREFIX):
                meta = json.loads(first[len(CSV_META_PREFIX) :])
                skip = 1
            df = pd.read_csv(path, skiprows=skip)
            # CSV has no types: every numeric column is float64 (as the twin writes them)
            num = [
                c
                for c in df.columns
                if pd.api.types.is_numeric_dtype(df[c]) and not pd.api.types.is_bool_dtype(df[c])
            ]
            df[num] = df[num].astype(float)
        else:
            table = pq.read_table(path)
            raw = (table.schema.metadata or {}).get(META_KEY)
            if raw is not None:
                meta = json.loads(raw)
            df = table.to_pandas()
    except (OSError, ValueError, pa.ArrowException) as exc:
        raise LogFormatError(f"cannot read the log: {exc}", path=p) from exc
    version = meta.get("loadtwin_schema", SCHEMA_VERSION)
    if not isinstance(version, int) or version > SCHEMA_VERSION:
        raise LogFormatError(
            f"log schema version {version!r} is newer than this loadtwin reads "
            f"({SCHEMA_VERSION}); upgrade loadtwin",
            path=p,
            field="loadtwin_schema",
        )
    return Log(df=with_channels(df, channels), metadata=meta, path=p)
