"""Logs: round trips in Parquet and CSV with metadata; bad logs get errors that name the fault."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from loadtwin.errors import LogFormatError
from loadtwin.io import SENSOR_NAMES, read_log, write_log


def _log(n: int = 50) -> pd.DataFrame:
    rng = np.random.default_rng(1)
    df = pd.DataFrame({"t": np.arange(n) * 1e-3})
    for c in SENSOR_NAMES:
        df[c] = rng.normal(0, 0.01, n)
    for c in ("p_arm_cap", "p_arm_rod", "p_imp_cap", "p_imp_rod"):
        df[c] = 50e5 + rng.normal(0, 1e4, n)
    df["true_payload_mass"] = 475.0
    return df


@pytest.mark.parametrize("suffix", [".parquet", ".csv"])
def test_round_trip_keeps_values_and_metadata(tmp_path, suffix):
    df = _log()
    path = write_log(df, tmp_path / f"run{suffix}", {"machine_name": "reference", "seed": 3})
    log = read_log(path)
    pd.testing.assert_frame_equal(log.df, df, check_exact=True)
    assert log.metadata["machine_name"] == "reference" and log.metadata["seed"] == 3
    assert log.metadata["loadtwin_schema"] == 1
    assert log.sample_ok.all() and log.has_truth
    assert list(log.sensors.columns) == ["t", *SENSOR_NAMES]
    assert not list(tmp_path.glob(".*tmp*"))  # the temporary file is gone


def test_missing_column(tmp_path):
    with pytest.raises(LogFormatError, match="missing column 'p_imp_rod'") as ei:
        write_log(_log().drop(columns="p_imp_rod"), tmp_path / "x.parquet")
    assert ei.value.field == "p_imp_rod"
    assert not (tmp_path / "x.parquet").exists()


def test_pressures_in_bar(tmp_path):
    df = _log()
    df["p_arm_cap"] /= 1e5
    with pytest.raises(LogFormatError, match="looks like bar") as ei:
        write_log(df, tmp_path / "x.parquet")
    assert ei.value.field == "p_arm_cap"


def test_time_not_increasing_names_the_row_and_csv_line(tmp_path):
    df = _log()
    path = tmp_path / "x.csv"
    write_log(df, path)
    lines = path.read_text().splitlines()
    # repeat row 20's time in row 21 (file line: metadata + header + 1-based row)
    df.loc[21, "t"] = df.loc[20, "t"]
    cells = lines[21 + 2].split(",")
    cells[0] = lines[20 + 2].split(",")[0]
    lines[21 + 2] = ",".join(cells)
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(LogFormatError, match="does not increase") as ei:
        read_log(path)
    assert ei.value.row == 21 and ei.value.line == 24
    assert lines[ei.value.line - 1] == lines[23]


def test_text_in_numeric_column(tmp_path):
    df = _log().astype({"pitch": object})
    df.loc[7, "pitch"] = "n/a"
    with pytest.raises(LogFormatError, match="not numeric") as ei:
        write_log(df, tmp_path / "x.csv")
    assert ei.value.field == "pitch" and ei.value.row == 7


def test_nan_runs_and_out_of_range_are_flagged_not_fatal(tmp_path):
    df = _log()
    df.loc[10:19, "p_arm_cap"] = np.nan
    df.loc[30, "arm_angle"] = 7.0  # outside ±3.2 rad: a broken sensor
    log = read_log(write_log(df, tmp_path / "x.parquet"))
    ok = log.sample_ok
    assert not ok[10:20].any() and not ok[30]
    assert ok.sum() == 50 - 11


def test_newer_schema_refused(tmp_path):
    path = tmp_path / "x.csv"
    write_log(_log(), path)
    text = path.read_text().replace('"loadtwin_schema": 1', '"loadtwin_schema": 99')
    path.write_text(text)
    with pytest.raises(LogFormatError, match="newer"):
        read_log(path)


def test_unreadable_file(tmp_path):
    bad = tmp_path / "x.parquet"
    bad.write_bytes(b"not parquet at all")
    with pytest.raises(LogFormatError, match="cannot read"):
        read_log(bad)
    with pytest.raises(LogFormatError, match="no such file"):
        read_log(tmp_path / "missing.parquet")
