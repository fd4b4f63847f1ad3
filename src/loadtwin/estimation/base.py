"""The payload-estimator contract (scikit-learn style) shared by every method.

* ``__init__`` stores settings only (:meth:`PayloadEstimator.get_params` lists them).
* ``calibrate(logs, known_payloads) -> self`` learns; learned values end in ``_``.
* ``estimate(log) -> DataFrame``: one row per sample with ``t``, ``payload_mass`` [kg],
  ``payload_mass_mvrms`` [kg] (eq. 17, causal, over the valid samples of the last
  ``window_s``), ``payload_sigma`` [kg], ``valid``, ``payload_mass_mvmean`` [kg],
  (``payload_mass_mvmedian`` [kg] with ``median=True``), ``window_count`` and each method's
  diagnostics.
* ``update(sample) -> dict`` streams one sample and returns the same row ``estimate`` gives
  for it (same kernels: :mod:`~loadtwin.signals`, :mod:`~loadtwin.estimation.model`).
* Before calibration, all three raise :class:`~loadtwin.errors.NotCalibratedError`.
* ``save(path)`` / ``load(path, machine)``: :mod:`~loadtwin.estimation.calfile`.

Estimators see only the sensor channels: ``true_*`` columns are dropped before anything else
(and ``update`` ignores ``true_*`` keys).
"""

from __future__ import annotations

import abc
import inspect
import math
import warnings
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, ClassVar, Self, TypeAlias

import numpy as np
import pandas as pd
from numpy.typing import NDArray

from loadtwin import __version__
from loadtwin.errors import (
    CalibrationError,
    CalibrationFileError,
    LogFormatError,
    MissingChannelsWarning,
    NotCalibratedError,
)
from loadtwin.estimation.calfile import read_calibration, write_calibration
from loadtwin.estimation.check import check_calibration
from loadtwin.estimation.frontend import INPUTS, Delays, Frontend, FrontendConfig
from loadtwin.io.logs import Log, read_log, validate_log, with_channels
from loadtwin.machine import Machine, load_machine
from loadtwin.signals import StateFilter, WindowStats

F64 = NDArray[np.float64]
LogLike: TypeAlias = Log | pd.DataFrame | str | Path

BASE_COLUMNS = (
    "t",
    "payload_mass",
    "payload_mass_mvrms",
    "payload_sigma",
    "valid",
    "payload_mass_mvmean",
)
"""Columns every estimator outputs (then ``payload_mass_mvmedian`` if asked,
``window_count``, and the method's diagnostics)."""

GAP_FACTOR = 1.5
"""A time step above this many sample periods is a gap: the sample counts as bad."""


def as_log(x: LogLike, channels: Sequence[str] | None = None) -> Log:
    """A :class:`~loadtwin.io.logs.Log` from a Log, a DataFrame or a path (validated).

    Args:
        channels: The sensor channels needed (``None``: every channel of the schema); the
            others may be absent from the file (they read as NaN).
    """
    if isinstance(x, Log):
        return x
    if isinstance(x, pd.DataFrame):
        return Log(df=with_channels(x, channels))
    if isinstance(x, str | Path):
        return read_log(x, channels=channels)
    raise TypeError(f"expected a Log, a DataFrame or a path, not {type(x).__name__}")


def sensor_frame(log: Log) -> pd.DataFrame:
    """The log without its ``true_*`` columns: all an estimator may see."""
    return log.df.loc[:, [c for c in log.df.columns if not str(c).startswith("true_")]]


def _payload_list(known: float | Sequence[float] | None, n: int) -> list[float | None]:
    if known is None:
        return [None] * n
    if isinstance(known, int | float):
        known = [float(known)]
    vals = [float(v) for v in known]
    if len(vals) == 1 and n > 1:
        raise ValueError(f"{n} logs but one known payload: give one per log")
    if len(vals) != n:
        raise ValueError(f"{n} logs but {len(vals)} known payloads")
    return list(vals)


class PayloadEstimator(abc.ABC):
    """Base class of the payload estimators (see the module docstring).

    Args:
        machine: The nominal machine (``"reference"``, a path or a Machine).
        cutoff_hz: Natural frequency of the state filter's sections [Hz].
        zeta: Damping ratio of the state filter's sections [-].
        filter_order: 2, 4 or 6 (:class:`~loadtwin.signals.StateFilter`); the
            estimates lag the sensors by ``filter_order·ζ/(2π·cutoff_hz)`` [s].
        window_s: Moving window of the post-processing (eq. 17) [s].
        median: Also output the moving median.
        settle_s: Samples are invalid this long after the start and after a bad sample [s]
            (default: the filter's settling time, ``6.6/ω``).
        eta: Pressure factors η_P (eq. 5): ``"machine"`` (the machine file's
            ``sensors.eta_arm``/``eta_implement``) or ``(η_arm, η_implement)``.
        latency: Channel alignment: ``"none"`` or ``"machine"`` (latencies from the machine
            file, plus half a sample period for sensors slower than the log).
    """

    method: ClassVar[str] = ""
    learned_names: ClassVar[tuple[str, ...]] = ("dt_", "delays_", "eta_")
    learned_shapes: ClassVar[dict[str, tuple[int, ...]]] = {"eta_": (4,)}
    """Shapes of the learned arrays, checked when a calibration file is loaded (``-1``: any
    length; ``()``: one number)."""
    learned_defaults: ClassVar[dict[str, Any]] = {}
    """Learned values added after files were written: their value when a file has none."""
    diag_names: ClassVar[tuple[str, ...]] = ()

    def __init__(
        self,
        machine: Machine | str | Path = "reference",
        *,
        cutoff_hz: float = 1.5,
        zeta: float = 1.0,
        filter_order: int = 4,
        window_s: float = 10.0,
        median: bool = False,
        settle_s: float | None = None,
        eta: str | Sequence[float] = "machine",
        latency: str = "none",
    ) -> None:
        self.machine = load_machine(machine)
        self.cutoff_hz = cutoff_hz
        self.zeta = zeta
        self.filter_order = filter_order
        self.window_s = window_s
        self.median = median
        self.settle_s = settle_s
        self.eta = eta
        self.latency = latency
        self._stream: Any = None
        self._last_t = -math.inf
        self.zeros: list[dict[str, Any]] = []
        """The zeros (tares) applied since the calibration, oldest first."""
        self._prefit_findings: list[Any] = []

    # --- settings ----------------------------------------------------------------------------
    def get_params(self) -> dict[str, Any]:
        """The settings (``__init__`` arguments except ``machine``)."""
        sig = inspect.signature(type(self).__init__)
        return {k: getattr(self, k) for k in sig.parameters if k not in ("self", "machine")}

    def __repr__(self) -> str:
        args = ", ".join(f"{k}={v!r}" for k, v in self.get_params().items())
        return f"{type(self).__name__}(machine={self.machine.name!r}, {args})"

    @property
    def filter_delay(self) -> float:
        """How far the estimate lags the sensors because of the state filter [s]."""
        return StateFilter(
            self.cutoff_hz, self.zeta, getattr(self, "dt_", 1e-3), self.filter_order
        ).delay

    @property
    def estimate_lag(self) -> float:
        """How far the per-sample estimate lags the load [s]: :attr:`filter_delay` plus the
        channel latency the calibration aligned (``latency_s_``, 0 without one)."""
        return self.filter_delay + float(getattr(self, "latency_s_", 0.0))

    @property
    def is_calibrated(self) -> bool:
        """Whether every learned value is set."""
        return all(hasattr(self, n) for n in type(self).learned_names)

    def _check(self) -> None:
        if self._stream is not None:
            return  # calibrated when the stream was set up
        if not self.is_calibrated:
            raise NotCalibratedError(
                f"{type(self).__name__} is not calibrated: call calibrate(...) or load a "
                "calibration file first"
            )

    # --- contract ----------------------------------------------------------------------------
    def calibrate(
        self,
        logs: LogLike | Sequence[LogLike],
        known_payloads: float | Sequence[float] | None = None,
    ) -> Self:
        """Learn from one or several logs with their known payloads [kg] (one per log).

        Raises:
            CalibrationError: the logs cannot identify what the method needs.
            LogFormatError: a log is malformed.
        """
        for n in type(self).learned_names:
            if hasattr(self, n):
                delattr(self, n)
        loaded, payloads, cols = self._prepare(logs, known_payloads)
        self._calibration_logs = [
            {
                "path": lg.path,
                "known_payload": pl,
                "samples": len(lg.df),
                "machine_hash": lg.machine_hash,
            }
            for lg, pl in zip(loaded, payloads, strict=True)
        ]
        self._fit(cols, payloads)
        self._fit_sigma(cols, payloads)
        self.reset()
        self._self_check = self._estimate_back(loaded, cols, payloads)
        return self

    def _prepare(
        self, logs: LogLike | Sequence[LogLike], known_payloads: float | Sequence[float] | None
    ) -> tuple[list[Log], list[float | None], list[dict[str, F64]]]:
        """Read the logs, pair them with their payloads, set ``dt_``, ``eta_``, ``delays_``."""
        seq = [logs] if isinstance(logs, Log | pd.DataFrame | str | Path) else list(logs)
        if not seq:
            raise CalibrationError("no calibration log given")
        loaded = [as_log(x, self.channels()) for x in seq]
        for lg in loaded:
            self._warn_missing(lg, stacklevel=4)  # the caller of calibrate
        payloads = _payload_list(known_payloads, len(loaded))
        dts = [self._period(sensor_frame(lg)["t"].to_numpy(float)) for lg in loaded]
        if max(dts) > min(dts) * (1 + 1e-3):
            raise CalibrationError(f"calibration logs have different sample periods: {dts}")
        dt = float(dts[0])
        cols = [self._columns(lg, dt) for lg in loaded]
        self.dt_ = dt
        self.eta_ = self._eta_setting()
        self.delays_ = self._machine_delays(dt) if self.latency == "machine" else Delays().as_dict()
        return loaded, payloads, cols

    def _fit_sigma(  # noqa: B027 - an optional hook
        self, cols: list[dict[str, F64]], payloads: list[float | None]
    ) -> None:
        """Hook: fit what the estimate's σ needs from the calibration logs (after ``_fit``)."""

    def _estimate_back(
        self, loaded: list[Log], cols: list[dict[str, F64]], payloads: list[float | None]
    ) -> list[tuple[str, float, float | None]]:
        """Each calibration log's known payload estimated back by the calibrated estimator
        (the mean of its valid estimates [kg]), for the self-check."""
        out: list[tuple[str, float, float | None]] = []
        for i, (lg, c, pl) in enumerate(zip(loaded, cols, payloads, strict=True)):
            if pl is None:
                continue
            r = self._batch(c)
            v = np.asarray(r["valid"], dtype=bool) & np.isfinite(r["payload_mass"])
            said = float(np.mean(r["payload_mass"][v])) if v.any() else None
            out.append((lg.path or f"log {i + 1}", float(pl), said))
        return out

    @classmethod
    def channels(cls) -> tuple[str, ...]:
        """The log channels this method reads (a log needs only these, besides ``t``)."""
        return INPUTS

    def optional_channels(self) -> tuple[str, ...]:
        """The channels this configuration also reads when a log or a sample has them (the
        dynamic method with ``chassis_accel``: the chassis IMU's ``acc_x``, ``acc_z`` and
        ``roll``). A log without them is estimated without what they add, and
        :meth:`estimate` and :meth:`calibrate` say so
        (:class:`~loadtwin.errors.MissingChannelsWarning`, naming the log and the channels);
        a stream (:meth:`update`) should send them with every sample."""
        return self._optional_inputs()

    def _warn_missing(self, lg: Log, stacklevel: int = 3) -> None:
        """Warn if ``lg`` lacks some of :meth:`optional_channels` (a reader fills a channel a
        file does not have with NaN: absent or never finite is the same); ``stacklevel``
        points the warning at the caller's line."""
        df = lg.df
        missing = [
            k
            for k in self._optional_inputs()
            if k not in df.columns or not np.isfinite(df[k].to_numpy(dtype=float)).any()
        ]
        if missing:
            warnings.warn(
                MissingChannelsWarning(
                    f"{lg.path or 'log'}: no channel {', '.join(missing)}: estimated without "
                    f"what {'they add' if len(missing) > 1 else 'it adds'} "
                    f"({type(self).__name__}.optional_channels())"
                ),
                stacklevel=stacklevel,
            )

    def estimate(self, log: LogLike) -> pd.DataFrame:
        """Estimate the payload at every sample of a log (``true_*`` columns are ignored)."""
        self._check()
        lg = as_log(log, self.channels())
        self._warn_missing(lg)
        cols = self._columns(lg, self.dt_)
        res = self._batch(cols)
        ws = WindowStats(self._window(), self.median).batch(res["payload_mass"], res["valid"])
        out: dict[str, Any] = {
            "t": np.array(cols["t"], dtype=float),  # the log's own may be a view of its frame
            "payload_mass": res["payload_mass"],
            "payload_mass_mvrms": ws["rms"],
            "payload_sigma": res["payload_sigma"],
            "valid": res["valid"],
            "payload_mass_mvmean": ws["mean"],
        }
        if self.median:
            out["payload_mass_mvmedian"] = ws["median"]
        out["window_count"] = ws["count"]
        for k in self._diag_names():
            out[k] = res[k]
        # every column is an array of its own, made here: the frame takes them as they are
        # (``copy=False``: no consolidation into one block, the peak memory and time of a
        # second copy of the whole result); one that is another's object is copied
        seen: set[int] = set()
        for k, v in out.items():
            if id(v) in seen:
                out[k] = np.array(v)
            seen.add(id(out[k]))
        return pd.DataFrame(out, copy=False)

    def update(self, sample: Mapping[str, float]) -> dict[str, Any]:
        """Stream one sample (``{'t': s, channel: SI value, ...}``); returns its row.

        A sample whose time does not increase is flagged invalid and leaves the state as it
        was; a missing channel counts as NaN (a bad sample).
        """
        self._check()
        if self._stream is None:
            self._stream = (self._stream_init(), WindowStats(self._window(), self.median).stream())
            self._stream_inputs = INPUTS + self._optional_inputs()
        t = float(sample.get("t", math.nan))
        if not (t > self._last_t):
            return self._row(t, None, None)
        gap = t - self._last_t > GAP_FACTOR * self.dt_ and math.isfinite(self._last_t)
        self._last_t = t
        raw = [math.nan if gap else float(sample.get(k, math.nan)) for k in self._stream_inputs]
        st, win = self._stream
        r = self._stream_step(st, raw)
        w = win.step(r[0], r[2])
        return self._row(t, r, w)

    def reset(self) -> None:
        """Forget the streaming state (the calibration stays)."""
        self._stream = None
        self._last_t = -math.inf

    # --- persistence -------------------------------------------------------------------------
    def save(self, path: str | Path) -> Path:
        """Write the calibration file (JSON, atomic)."""
        self._check()
        return write_calibration(
            path,
            {
                "method": self.method,
                "machine": self.machine.identity,
                "loadtwin_version": __version__,
                "settings": self.get_params(),
                "learned": {n: getattr(self, n) for n in type(self).learned_names},
                "calibration_logs": getattr(self, "_calibration_logs", []),
                "check": self.check().as_dict() if hasattr(self, "_self_check") else None,
                "zeros": getattr(self, "zeros", []),
            },
        )

    def check(self) -> Any:
        """The calibration's own check (:func:`~loadtwin.estimation.check.check_calibration`):
        parameters with standard errors, findings, a verdict."""
        self._check()
        rep = check_calibration(self)
        rep.findings = list(getattr(self, "_prefit_findings", [])) + rep.findings
        return rep

    @classmethod
    def load(cls, path: str | Path, machine: Machine | str | Path = "reference") -> Self:
        """Read a calibration file written by :meth:`save` for this method and machine."""
        m = load_machine(machine)
        doc = read_calibration(path, m)
        if cls.method and doc["method"] != cls.method:
            raise CalibrationFileError(
                f"a {doc['method']!r} calibration, not {cls.method!r}",
                path=str(path),
                field="method",
            )
        return cls._from_doc(doc, m, str(path))

    @classmethod
    def _from_doc(cls, doc: dict[str, Any], machine: Machine, path: str) -> Self:
        try:
            est = cls(machine, **doc["settings"])
        except (TypeError, ValueError) as exc:
            raise CalibrationFileError(f"bad settings: {exc}", path=path, field="settings") from exc
        learned = doc["learned"]
        for n in cls.learned_names:
            if n not in learned and n in cls.learned_defaults:
                setattr(est, n, cls.learned_defaults[n])
                continue
            if n not in learned:
                raise CalibrationFileError("missing learned value", path=path, field=f"learned.{n}")
            _check_learned(n, learned[n], cls.learned_shapes.get(n), path)
            setattr(est, n, est._learned_from_json(n, learned[n]))
        bad = est._inconsistent()
        if bad is not None:
            raise CalibrationFileError(bad[1], path=path, field=f"learned.{bad[0]}")
        est._calibration_logs = doc.get("calibration_logs", [])
        est.zeros = list(doc.get("zeros") or [])
        est._after_load()
        return est

    def _learned_from_json(self, name: str, value: Any) -> Any:
        """Decode a learned value (lists of numbers → float arrays, null → NaN)."""
        if isinstance(value, list) and all(isinstance(v, int | float) or v is None for v in value):
            return np.array([math.nan if v is None else v for v in value], dtype=float)
        if value is None:
            return math.nan
        return value

    def _inconsistent(self) -> tuple[str, str] | None:
        """Hook: ``(field, reason)`` when learned values of the right shapes disagree with
        each other (checked when a calibration file is loaded), else None."""
        return None

    def _after_load(self) -> None:  # noqa: B027 - an optional hook: nothing to rebuild by default
        """Hook: rebuild caches after loading."""

    # --- helpers for subclasses ---------------------------------------------------------------
    def _period(self, t: F64) -> float:
        if t.size < 2:
            raise LogFormatError("the log needs at least two samples", field="t")
        return float(np.median(np.diff(t)))

    def _columns(self, lg: Log, dt: float) -> dict[str, F64]:
        """Sensor arrays of a log (``t`` + :data:`INPUTS`), gaps set to NaN."""
        if lg.sample_ok is None:  # a Log validates itself when built; do it if it did not
            validate_log(lg.df, lg.path)
        df = sensor_frame(lg)
        mh = lg.machine_hash
        if mh is not None and mh != self.machine.hash:
            warnings.warn(
                f"log {lg.path or '<memory>'} was recorded for machine hash {mh}, "
                f"the estimator's machine is {self.machine.hash}",
                stacklevel=3,
            )
        t = df["t"].to_numpy(dtype=float)
        period = self._period(t)
        if abs(period - dt) > 1e-3 * dt:
            raise LogFormatError(
                f"sample period {period:.6g} s differs from the calibration's {dt:.6g} s; "
                "resample the log",
                path=lg.path,
                field="t",
            )
        cols = {"t": t}
        gap = np.zeros(t.size, dtype=bool)
        gap[1:] = np.diff(t) > GAP_FACTOR * dt
        for k in INPUTS:
            v = df[k].to_numpy(dtype=float)
            cols[k] = np.where(gap, np.nan, v) if gap.any() else v
        for k in self._optional_inputs():
            if k in df.columns:
                v = df[k].to_numpy(dtype=float)
                cols[k] = np.where(gap, np.nan, v) if gap.any() else v
        return cols

    def _window(self) -> int:
        return max(1, round(self.window_s / self.dt_))

    def _eta_setting(self) -> list[float]:
        if isinstance(self.eta, str):
            if self.eta != "machine":
                raise ValueError(f"eta must be 'machine' or (η_arm, η_implement), not {self.eta!r}")
            s = self.machine.spec.sensors
            ea, ei = s.eta_arm, s.eta_implement
        else:
            ea, ei = (float(v) for v in self.eta)
        return [ea, ea, ei, ei]

    def _machine_delays(self, dt: float) -> dict[str, int]:
        """Delays [samples] aligning every channel group to the most-lagging one."""
        se = self.machine.spec.sensors
        fs = 1.0 / dt

        def eff(rate: float, lat: float) -> float:
            return lat + (0.5 / rate if rate < 0.99 * fs else 0.0)

        lat = {
            "pitch": eff(se.imu_chassis.rate, se.imu_chassis.latency),
            "arm": eff(se.arm_angle.rate, se.arm_angle.latency),
            "implement": eff(se.implement_angle.rate, se.implement_angle.latency),
            "pressure": eff(se.pressure.rate, se.pressure.latency),
        }
        top = max(lat.values())
        return {k: round((top - v) / dt) for k, v in lat.items()}

    def _frontend(self) -> Frontend:
        fe = getattr(self, "_fe_cache", None)
        key = (
            self.dt_,
            tuple(sorted(self.delays_.items())),
            tuple(self.eta_),
            self._needs_pressures(),
        )
        if fe is None or fe[0] != key:
            filt = StateFilter(self.cutoff_hz, self.zeta, self.dt_, self.filter_order)
            settle_s = filt.settle if self.settle_s is None else self.settle_s
            cfg = FrontendConfig(
                self.dt_,
                self.cutoff_hz,
                self.zeta,
                Delays(**self.delays_),
                math.ceil(settle_s / self.dt_),
                tuple(float(e) for e in self.eta_),  # type: ignore[arg-type]
                self.filter_order,
                self._needs_pressures(),
            )
            fe = (key, Frontend(self.machine, cfg))
            self._fe_cache = fe
        return fe[1]

    def _row(
        self, t: float, r: tuple[Any, ...] | None, w: tuple[float, float, float, float] | None
    ) -> dict[str, Any]:
        nan = math.nan
        names = self._diag_names()
        if r is None or w is None:
            row: dict[str, Any] = {
                "t": t,
                "payload_mass": nan,
                "payload_mass_mvrms": nan,
                "payload_sigma": nan,
                "valid": False,
                "payload_mass_mvmean": nan,
            }
            if self.median:
                row["payload_mass_mvmedian"] = nan
            row["window_count"] = nan
            row.update(dict.fromkeys(names, nan))
            return row
        row = {
            "t": t,
            "payload_mass": r[0],
            "payload_mass_mvrms": w[2],
            "payload_sigma": r[1],
            "valid": bool(r[2]),
            "payload_mass_mvmean": w[1],
        }
        if self.median:
            row["payload_mass_mvmedian"] = w[3]
        row["window_count"] = w[0]
        for k, v in zip(names, r[3:], strict=True):
            row[k] = v
        return row

    # --- to implement ------------------------------------------------------------------------
    def _needs_pressures(self) -> bool:
        """Whether the method uses the filtered mean chamber pressures."""
        return False

    def _optional_inputs(self) -> tuple[str, ...]:
        """Log channels the method reads when the log has them (after :data:`INPUTS` in the
        stream's ``raw``); a log without them is estimated without what they add."""
        return ()

    def _diag_names(self) -> tuple[str, ...]:
        """The method's diagnostic columns (after the base columns)."""
        return type(self).diag_names

    @abc.abstractmethod
    def _fit(self, cols: list[dict[str, F64]], payloads: list[float | None]) -> None: ...

    @abc.abstractmethod
    def _batch(self, cols: dict[str, F64]) -> dict[str, NDArray[Any]]:
        """Arrays ``payload_mass``, ``payload_sigma``, ``valid`` and :attr:`diag_names`."""
        ...

    @abc.abstractmethod
    def _stream_init(self) -> Any: ...

    @abc.abstractmethod
    def _stream_step(self, state: Any, raw: list[float]) -> tuple[Any, ...]:
        """``(payload_mass, payload_sigma, valid, *diagnostics)`` for one sample."""
        ...


DELAY_KEYS = ("pitch", "arm", "implement", "pressure")
"""The channel groups of ``delays_`` [samples]."""


def _shape(value: Any) -> tuple[int, ...] | None:
    """The shape of a number or a rectangular nested list of numbers (None: anything else)."""
    if value is None or (isinstance(value, int | float) and not isinstance(value, bool)):
        return ()
    if not isinstance(value, list):
        return None
    inner = {_shape(v) for v in value}
    if len(inner) > 1:
        return None
    sub = inner.pop() if inner else ()
    return None if sub is None else (len(value), *sub)


def _check_learned(name: str, value: Any, shape: tuple[int, ...] | None, path: str) -> None:
    """Refuse a learned value of the wrong shape (a short ``pi_``, a list where a number goes),
    naming the field, instead of loading a calibration that then fails every sample."""
    field = f"learned.{name}"
    if name == "delays_":
        if not isinstance(value, dict) or set(value) != set(DELAY_KEYS):
            raise CalibrationFileError(
                f"must map {', '.join(DELAY_KEYS)} to delays in samples", path=path, field=field
            )
        for k, v in value.items():
            if isinstance(v, bool) or not isinstance(v, int) or not 0 <= v <= 100_000:
                raise CalibrationFileError(
                    f"{v!r}: a delay is a whole number of samples in [0, 100000]",
                    path=path,
                    field=f"{field}.{k}",
                )
        return
    if shape is None:
        return
    got = _shape(value)
    if (
        got is None
        or len(got) != len(shape)
        or any(w not in (-1, g) for w, g in zip(shape, got, strict=True))
    ):
        want = "one number" if not shape else "x".join("N" if w < 0 else str(w) for w in shape)
        have = (
            "not numbers" if got is None else ("one number" if not got else "x".join(map(str, got)))
        )
        raise CalibrationFileError(f"expected {want} value(s), got {have}", path=path, field=field)
