"""Files: logs (Parquet/CSV + metadata), the log schema, calibration files, packets' schema."""

from loadtwin.io.logs import Log, read_log, validate_log, write_log
from loadtwin.io.schema import SCHEMA_VERSION, SENSOR_NAMES, TRUTH_NAMES

__all__ = [
    "SCHEMA_VERSION",
    "SENSOR_NAMES",
    "TRUTH_NAMES",
    "Log",
    "read_log",
    "validate_log",
    "write_log",
]
