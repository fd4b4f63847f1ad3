"""Causal signal kernels, each in two forms that compute the same numbers: a vectorized batch
form (NumPy/SciPy over a whole log) and a streaming form (one sample at a time, O(1) state).

The pairs are built so that the arithmetic is the same, operation by operation:

* :class:`StateFilter`: a cascade of 2nd-order low-pass sections ``ω²/(s² + 2ζωs + ω²)``, the
  last one with first and second derivative outputs ``s·H`` and ``s²·H``, each discretized by
  the bilinear transform into a biquad. Batch: :func:`scipy.signal.lfilter` (direct form II
  transposed); stream: the same DF2T recurrence written out in :func:`biquad_step`, in the same
  order of operations as SciPy's C loop. Low-frequency group delay ``order·ζ/ω`` [s].
* :class:`DelayLine`: an integer delay ``y[n] = x[max(n − d, 0)]`` (the first sample is held).
* :class:`WindowStats`: causal moving mean / RMS (eq. 17) / median over the valid samples of the
  last ``W`` samples. Mean and RMS are differences of running sums ``C[n] − C[n−W]``; the batch
  form uses :func:`numpy.cumsum` (a strictly sequential sum) and the stream keeps the same running
  sum, so both subtract the same two floats.

Tests (``tests/test_estimation_signals.py``) check each pair equal to 1e-12 relative.
"""

from __future__ import annotations

import bisect
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy import signal

F64 = NDArray[np.float64]
B = NDArray[np.bool_]

__all__ = [
    "Biquad",
    "DelayLine",
    "RiseLead",
    "StateFilter",
    "WindowStats",
    "biquad_step",
    "ffill",
]


@dataclass(frozen=True)
class Biquad:
    """One biquad ``(b0 + b1 z⁻¹ + b2 z⁻²) / (1 + a1 z⁻¹ + a2 z⁻²)``, normalized ``a0 = 1``.

    Attributes:
        b: Numerator (3,). a: Denominator (3,), ``a[0] == 1``.
        zi: DF2T state for a unit constant input at steady state (2,).
    """

    b: tuple[float, float, float]
    a: tuple[float, float, float]
    zi: tuple[float, float]

    @classmethod
    def from_ba(cls, b: Sequence[float], a: Sequence[float]) -> Biquad:
        """Normalize and pad a 2nd-order (b, a) pair."""
        bb = np.zeros(3)
        bb[3 - len(b) :] = b  # bilinear returns right-aligned numerators
        aa = np.asarray(a, dtype=float)
        bb, aa = bb / aa[0], aa / aa[0]
        zi = signal.lfilter_zi(bb, aa)
        return cls(
            (float(bb[0]), float(bb[1]), float(bb[2])),
            (1.0, float(aa[1]), float(aa[2])),
            (float(zi[0]), float(zi[1])),
        )

    def batch(self, x: F64, x0: float | None = None) -> F64:
        """Filter a whole signal, starting at steady state for the constant input ``x0``
        (default: the first value)."""
        if x.size == 0:
            return x.copy()
        zi = np.array(self.zi) * (x[0] if x0 is None else x0)
        y, _ = signal.lfilter(np.array(self.b), np.array(self.a), x, zi=zi)
        out: F64 = y
        return out

    def state(self, x0: float) -> list[float]:
        """Streaming state at steady state for a constant input ``x0``."""
        return [self.zi[0] * x0, self.zi[1] * x0]


def biquad_step(c: Biquad, z: list[float], x: float) -> float:
    """One DF2T step, updating ``z`` in place; same operation order as SciPy's ``lfilter``."""
    b0, b1, b2 = c.b
    y = z[0] + b0 * x
    z[0] = z[1] + x * b1 - y * c.a[1]
    z[1] = x * b2 - y * c.a[2]
    return y


@dataclass(frozen=True)
class StateFilter:
    """Causal low-pass with derivative outputs (position, velocity, acceleration).

    Args:
        cutoff_hz: Natural frequency ``f_c = ω/2π`` of every section [Hz].
        zeta: Damping ratio ζ of every section [-] (1: critically damped, no overshoot).
        dt: Sample period [s].
        order: 2, 4 or 6. The state section has outputs ``ω²/D``, ``ω²s/D``, ``ω²s²/D`` with
            ``D = s² + 2ζωs + ω²``; ``(order − 2)/2`` low-pass sections ``ω²/D`` come before it.
            With order 2 the acceleration output does not roll off (its gain tends to ω²), so
            sensor noise passes into θ̈ unattenuated; order 4 makes it fall as 1/f².

    Every section is discretized by the bilinear transform into its own biquad (a cascade of
    second-order sections is numerically sound where one high-order polynomial with a
    repeated pole near z = 1 is not). Velocity and acceleration are exact derivatives of the
    same continuous filter, so all three outputs share its delay ``order·ζ/ω``.
    """

    cutoff_hz: float
    zeta: float
    dt: float
    order: int = 4

    def __post_init__(self) -> None:
        if self.order not in (2, 4, 6):
            raise ValueError(f"filter order must be 2, 4 or 6, not {self.order}")
        if not (0 < self.cutoff_hz < 0.25 / self.dt):
            raise ValueError(f"cutoff {self.cutoff_hz} Hz must lie in (0, fs/4)")

    @property
    def omega(self) -> float:
        """ω [rad/s]."""
        return 2.0 * math.pi * self.cutoff_hz

    @property
    def delay(self) -> float:
        """Low-frequency group delay ``order·ζ/ω`` [s] of all three outputs."""
        return self.order * self.zeta / self.omega

    @property
    def settle(self) -> float:
        """Time for the start-up transient to fall below ~1 % [s] (``3.3·order/(ζ'ω)``)."""
        return 3.3 * self.order / (self.omega * min(self.zeta, 1.0))

    def sections(self) -> tuple[list[Biquad], tuple[Biquad, Biquad, Biquad]]:
        """(pre-filter sections, (position, velocity, acceleration) biquads)."""
        w = self.omega
        den = [1.0, 2.0 * self.zeta * w, w * w]
        fs = 1.0 / self.dt
        out = []
        for num in ([w * w], [w * w, 0.0], [w * w, 0.0, 0.0]):
            b, a = signal.bilinear(num, den, fs=fs)
            out.append(Biquad.from_ba(b, a))
        pre = [out[0]] * ((self.order - 2) // 2)
        return pre, (out[0], out[1], out[2])


def ffill(x: F64, start: int) -> F64:
    """Forward-fill non-finite values from index ``start`` on (``x[start]`` must be finite).

    Entries before ``start`` are left as they are.
    """
    y = x.copy()
    bad = ~np.isfinite(y)
    bad[:start] = False
    if not bad.any():
        return y
    idx = np.where(bad, 0, np.arange(y.size))
    idx[:start] = np.arange(start)
    np.maximum.accumulate(idx, out=idx)
    out: F64 = y[idx]
    return out


@dataclass(frozen=True)
class DelayLine:
    """Integer delay of ``d`` samples: ``y[n] = x[max(n − d, 0)]``."""

    d: int

    def batch(self, x: NDArray[Any]) -> NDArray[Any]:
        """Delay a whole signal (the first value is held for the first ``d`` samples)."""
        if self.d <= 0 or x.size == 0:
            return x.copy()
        y = np.empty_like(x)
        d = min(self.d, x.size)
        y[:d] = x[0]
        y[d:] = x[: x.size - d]
        return y

    def state(self, x0: object) -> list[object]:
        """Ring buffer pre-filled with the first value."""
        return [x0] * (self.d + 1)


class WindowStats:
    """Causal moving statistics over the valid samples among the last ``W`` samples.

    Outputs per sample: ``count`` (valid samples in the window), ``mean``, ``rms``
    (``sqrt(mean(M²))``, eq. 17) and, if asked, ``median``; NaN where the window holds no valid
    sample.

    Args:
        window: W [samples] (≥ 1).
        median: Also compute the moving median.
    """

    def __init__(self, window: int, median: bool = False) -> None:
        if window < 1:
            raise ValueError("window must be at least one sample")
        self.window = int(window)
        self.median = bool(median)

    # --- batch -------------------------------------------------------------------------------
    def batch(self, m: F64, valid: B) -> dict[str, F64]:
        """Statistics of ``m`` over a whole log (``valid`` selects the samples used)."""
        n = m.size
        W = self.window
        v = valid & np.isfinite(m)
        x = np.where(v, m, 0.0)
        c1 = np.cumsum(x)
        c2 = np.cumsum(x * x)
        cn = np.cumsum(v.astype(np.int64))
        s1, s2, sn = c1.copy(), c2.copy(), cn.copy()
        if n > W:
            s1[W:] = c1[W:] - c1[:-W]
            s2[W:] = c2[W:] - c2[:-W]
            sn[W:] = cn[W:] - cn[:-W]
        with np.errstate(invalid="ignore", divide="ignore"):
            mean = np.where(sn > 0, s1 / sn, np.nan)
            ms = np.where(sn > 0, s2 / sn, np.nan)
        out = {"count": sn.astype(float), "mean": mean, "rms": np.sqrt(np.maximum(ms, 0.0))}
        if self.median:
            import pandas as pd

            s = pd.Series(np.where(v, m, np.nan))
            out["median"] = s.rolling(W, min_periods=1).median().to_numpy()
        return out

    # --- stream ------------------------------------------------------------------------------
    def stream(self) -> WindowStream:
        """A fresh streaming state."""
        return WindowStream(self.window, self.median)


class WindowStream:
    """Streaming form of :class:`WindowStats` (ring buffers of the running sums)."""

    __slots__ = ("W", "c1", "c2", "cn", "hist", "i", "sorted", "vals", "with_median")

    def __init__(self, window: int, median: bool) -> None:
        self.W = window
        self.with_median = median
        self.c1 = 0.0
        self.c2 = 0.0
        self.cn = 0
        # history of running sums, oldest first: (c1, c2, cn) at n − W
        self.hist: list[tuple[float, float, int]] = [(0.0, 0.0, 0)] * window
        self.i = 0
        self.vals: list[float] = [math.nan] * window
        self.sorted: list[float] = []

    def step(self, m: float, valid: bool) -> tuple[float, float, float, float]:
        """Add one sample; return ``(count, mean, rms, median)`` (median NaN if not asked)."""
        v = valid and math.isfinite(m)
        x = m if v else 0.0
        self.c1 = self.c1 + x
        self.c2 = self.c2 + x * x
        self.cn = self.cn + (1 if v else 0)
        j = self.i % self.W
        o1, o2, on = self.hist[j]
        self.hist[j] = (self.c1, self.c2, self.cn)
        self.i += 1
        if self.i > self.W:
            s1, s2, sn = self.c1 - o1, self.c2 - o2, self.cn - on
        else:
            s1, s2, sn = self.c1, self.c2, self.cn
        if sn > 0:
            mean = s1 / sn
            rms = math.sqrt(max(s2 / sn, 0.0))
        else:
            mean = rms = math.nan
        med = math.nan
        if self.with_median:
            old = self.vals[j]
            if self.i > self.W and not math.isnan(old):
                del self.sorted[bisect.bisect_left(self.sorted, old)]
            self.vals[j] = m if v else math.nan
            if v:
                bisect.insort(self.sorted, m)
            k = len(self.sorted)
            if k:
                srt = self.sorted
                med = srt[k // 2] if k % 2 else (srt[k // 2 - 1] + srt[k // 2]) / 2.0
        return float(sn), mean, rms, med


class RiseLead:
    """How far a lagging estimate may already have risen: ``τ·max(0, ṁ)`` [unit of m].

    A causal estimate that lags the quantity by ``τ`` reads low by ``τ·ṁ`` while the quantity
    grows at the rate ``ṁ`` (a bucket filled in the air, a hopper pouring into it). The lead
    puts that back on the conservative side only: 0 while the estimate falls or holds. The
    rate is the difference of the means of the last ``h`` valid samples and of the ``h``
    before them over ``h·dt`` (``h = max(1, round(τ/dt))``: the window spans ``2τ``); 0 until
    ``2h`` samples are in, and where either half holds no valid sample.

    Args:
        delay: τ, how far the estimate lags [s] (≥ 0).
        dt: Sample period [s].
    """

    def __init__(self, delay: float, dt: float) -> None:
        if not (math.isfinite(delay) and delay >= 0.0 and dt > 0.0):
            raise ValueError(f"delay must be >= 0 and dt > 0, got {delay}, {dt}")
        self.delay = float(delay)
        self.dt = float(dt)
        self.h = max(1, round(self.delay / self.dt))

    def batch(self, m: F64, valid: B) -> F64:
        """The lead at every sample of ``m`` (``valid`` selects the samples used)."""
        h = self.h
        v = valid & np.isfinite(m)
        c = np.concatenate(([0.0], np.cumsum(np.where(v, m, 0.0))))
        n = np.concatenate(([0], np.cumsum(v.astype(np.int64))))
        out = np.zeros(m.size)
        if self.delay == 0.0 or m.size < 2 * h:
            return out
        k = np.arange(2 * h, m.size + 1)  # the window is samples k−2h … k−1
        s2, n2 = c[k] - c[k - h], n[k] - n[k - h]
        s1, n1 = c[k - h] - c[k - 2 * h], n[k - h] - n[k - 2 * h]
        ok = (n1 > 0) & (n2 > 0)
        with np.errstate(invalid="ignore", divide="ignore"):
            rate = np.where(ok, (s2 / n2 - s1 / n1) / (h * self.dt), 0.0)
        out[2 * h - 1 :] = self.delay * np.maximum(rate, 0.0)
        return out

    def stream(self) -> RiseLeadStream:
        """A fresh streaming state."""
        return RiseLeadStream(self)


class RiseLeadStream:
    """Streaming form of :class:`RiseLead` (a ring of the running sums)."""

    __slots__ = ("c", "delay", "h", "i", "n", "ring", "scale")

    def __init__(self, lead: RiseLead) -> None:
        self.h = lead.h
        self.delay = lead.delay
        self.scale = lead.delay / (lead.h * lead.dt)
        self.c = 0.0
        self.n = 0
        self.i = 0
        self.ring: list[tuple[float, int]] = [(0.0, 0)] * (2 * lead.h)
        """The running sums (c, n) before each of the last 2h samples (slot ``i % 2h``)."""

    def step(self, m: float, valid: bool) -> float:
        """Add one sample; return the lead."""
        h, ring, i = self.h, self.ring, self.i
        w = 2 * h
        ring[i % w] = (self.c, self.n)  # the sums of the samples before this one
        if valid and math.isfinite(m):
            self.c += m
            self.n += 1
        self.i = i + 1
        c0, n0 = ring[(i + 1) % w]  # ... before the window's first sample
        ch, nh = ring[(i + 1 + h) % w]  # ... before its second half
        if self.delay == 0.0 or self.i < 2 * h:
            return 0.0
        n2, n1 = self.n - nh, nh - n0
        if n1 <= 0 or n2 <= 0:
            return 0.0
        d = (self.c - ch) / n2 - (ch - c0) / n1
        return self.scale * d if d > 0.0 else 0.0
