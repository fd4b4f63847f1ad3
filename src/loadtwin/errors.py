"""One exception hierarchy for the whole package.

Every error carries the inputs that caused it (file, field, line, row, column) so that a user
can find the fault in their own file without reading a traceback.
"""

from __future__ import annotations

from pathlib import Path


class LoadtwinError(Exception):
    """Base class of every error raised on purpose by loadtwin."""


class FileFormatError(LoadtwinError):
    """A user file (machine, scenario, log, calibration) is malformed.

    Attributes:
        path: The file, or None for in-memory input.
        field: Dotted path of the offending field or column name, if known.
        line: 1-based line number in the file, if known.
        detail: What is wrong, in plain words.
    """

    kind = "file"

    def __init__(
        self,
        detail: str,
        *,
        path: str | Path | None = None,
        field: str | None = None,
        line: int | None = None,
    ) -> None:
        self.path = None if path is None else str(path)
        self.field = field
        self.line = line
        self.detail = detail
        super().__init__(self._compose())

    def _compose(self) -> str:
        where = self.path or f"<{self.kind}>"
        if self.line is not None:
            where += f":{self.line}"
        if self.field:
            where += f": field '{self.field}'"
        return f"{where}: {self.detail}"


class MachineFileError(FileFormatError):
    """A machine description (TOML) is invalid."""

    kind = "machine"


class ScenarioFileError(FileFormatError):
    """A scenario description (TOML) is invalid."""

    kind = "scenario"


class StudySpecError(FileFormatError):
    """A study specification (TOML) is invalid."""

    kind = "study"


class LogFormatError(FileFormatError):
    """A sensor log is malformed (missing column, wrong unit, bad rows)."""

    kind = "log"

    def __init__(
        self,
        detail: str,
        *,
        path: str | Path | None = None,
        field: str | None = None,
        line: int | None = None,
        row: int | None = None,
    ) -> None:
        self.row = row
        if row is not None:
            detail = f"{detail} (first at row {row})"
        super().__init__(detail, path=path, field=field, line=line)


class CalibrationFileError(FileFormatError):
    """A calibration file is malformed, for another machine, or of a newer schema."""

    kind = "calibration"


class NotCalibratedError(LoadtwinError):
    """An estimator was used before `calibrate` (or `load`)."""


class CalibrationError(LoadtwinError):
    """Calibration data cannot identify the parameters (e.g. too little excitation)."""


class SimulationDivergedError(LoadtwinError):
    """The twin's integration produced NaN or a runaway state.

    Attributes:
        time: Simulation time of the failure [s].
        where: Which quantity (body, joint, equality) went bad.
    """

    def __init__(self, time: float, where: str, detail: str = "") -> None:
        self.time = time
        self.where = where
        msg = f"simulation diverged at t = {time:.4f} s in {where}"
        if detail:
            msg += f": {detail}"
        super().__init__(msg)


class StudyError(LoadtwinError):
    """A study could not run (its cluster did not start or cannot be reached)."""


class PacketError(LoadtwinError):
    """A UDP packet cannot be decoded (size, magic, version, NaN, range)."""

    def __init__(self, reason: str, detail: str = "") -> None:
        self.reason = reason
        super().__init__(f"bad packet ({reason}){': ' + detail if detail else ''}")


class MissingChannelsWarning(UserWarning):
    """A log lacks channels the estimator reads when they are there (its
    ``optional_channels()``): it is estimated without what they add."""
