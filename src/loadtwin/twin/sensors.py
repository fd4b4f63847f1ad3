"""The twin's sensor models: sampling, latency, noise, offsets, quantization, sample-and-hold.

All figures come from the machine file's ``[sensors]`` (rates, latencies, zero offsets, signs)
and ``[twin.sensors]`` (noise, offset bound, resolution; documented there and in
``docs/twin.md``):

* pressures (4): ``rate`` (1 kHz), ``latency`` (1 ms), Gaussian ``noise``, a per-sensor zero
  offset, quantization to ``resolution``; the measured quantity is the *sensor-port* pressure
  (chamber + line loss). The zero offset belongs to the machine: the as-built offset is drawn
  from the **build seed**, uniform in ``±offset_max`` (every log of one tractor has the same
  transducers), plus a per-run drift from the **run seed**, uniform in ``±`` :func:`zero_drift_max`
  (temperature and days between recordings);
* ``arm_angle``, ``implement_angle``: a camera at ``rate`` (30 Hz) with ``latency`` (60 ms) and
  Gaussian ``noise``; reading ``= sign·angle + zero_offset`` with the arm's chord angle φ
  relative to the chassis x axis and the implement's θ4;
* chassis IMU: ``pitch``, ``roll`` (ISO 8855 Tait-Bryan of the chassis, pitch positive
  nose-down), specific force ``acc_x/y/z`` and angular rate ``gyro_x/y/z`` in the chassis frame
  at the IMU's position (MuJoCo ``accelerometer``/``gyro`` sensors), 100 Hz, 5 ms; the specific
  force and the rate are the **mean over the sample interval** (:class:`IntervalMean`: a MEMS
  IMU's decimation filter, *assumed* a boxcar of one output period), not one step's value;
* front-axle IMU: ``axle_roll`` (world roll of the axle), 100 Hz, 5 ms.

Sample ``j`` of a group is taken at step ``s_j = round(j·rate⁻¹/dt)`` (``j ≥ 1``) and is
visible from step ``s_j + round(latency/dt)`` on, held until the next one (zero-order hold onto
the 1 kHz log grid); before the first one is visible the sensor shows a measurement of the
initial state (sample 0, at step 0, visible at once).

The models work on **blocks** of steps: :meth:`SensorSuite.process` takes the true values of
consecutive steps ``k0 … k0+n−1`` as arrays and returns the readings of those steps; the
samples taken but not yet visible at the end of a block are carried into the next. Sample
``j`` gets row ``j`` of its group's noise stream (a NumPy generator seeded from the run's seed,
drawn in fixed blocks of :data:`CHUNK` rows), so the readings do not depend on how a run is cut
into blocks: the same seed gives the same log.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

from loadtwin.machine import Machine

CHUNK = 4096
"""Rows of noise drawn at a time (per group)."""

ZERO_TEMPCO = 1.5e-4
"""Zero temperature coefficient of a pressure transducer [1/K, fraction of span per kelvin].

*Assumed* (no datasheet was opened): ±0.15 % of span per 10 K, the figure of the ±0.5 % of span
class of industrial thin-film transducers (0-400 bar) the machine file's ``[sensors.pressure]``
describes."""

RUN_DELTA_T = 3.0
"""Bound of the temperature difference of the transducers between two recordings [K].

*Assumed*: logs are recorded with the oil at working temperature (after warm-up), a few kelvin
apart from one recording to the next; the long-term zero drift over days (of the order of 0.1 %
of span per year for this class, *assumed*) is far below it."""


def zero_drift_max(span: float) -> float:
    """Bound of the per-run zero drift of a transducer of ``span`` [Pa] → [Pa]."""
    return ZERO_TEMPCO * RUN_DELTA_T * float(span)


F64 = NDArray[np.float64]


class IntervalMean:
    """The causal mean of the last ``n`` steps, per channel, carried across blocks.

    A MEMS IMU does not hand out one instant of its sensing element at its output rate: it
    low-passes and decimates (*assumed* here, no datasheet opened: a boxcar over one output
    period, the simplest such filter). Sampling single steps instead folds whatever the
    simulation does at the step rate into the output: a period-2 oscillation of the rod forces
    (``tests/test_twin.py``, the held implement's chatter) becomes a constant offset at 100 Hz,
    since every sample lands on a step of the same parity. The boxcar's response is zero at
    multiples of the output rate, where such aliases fold to DC.

    Args:
        channels: Number of channels.
        n: Steps averaged (≥ 1; 1 passes the values through).
    """

    def __init__(self, channels: int, n: int) -> None:
        if n < 1:
            raise ValueError(f"n must be >= 1, got {n}")
        self.n = int(n)
        self.channels = int(channels)
        self.hist = np.zeros((0, self.channels))

    def process(self, k0: int, x: F64) -> F64:
        """The means at steps ``k0 …`` of the values ``x`` (rows = steps); before step
        ``n − 1`` the first step's value stands in for the steps before the run."""
        n = self.n
        if n == 1:
            return x
        hist = np.repeat(x[:1], n - 1, axis=0) if k0 == 0 else self.hist
        full = np.concatenate((hist, x))
        m = len(x)
        out = full[0:m].copy()
        for i in range(1, n):  # the same order of additions for every step: a run's readings
            out += full[i : i + m]  # do not depend on how it is cut into blocks
        self.hist = full[len(full) - (n - 1) :]
        return out / n


class SensorGroup:
    """Channels sampled together (same rate and latency), processed in blocks of steps.

    Args:
        names: Channel names.
        rate: [Hz]; ``None`` or ≥ 1/dt samples every step.
        latency: [s].
        noise: Standard deviation per channel (SI).
        offsets: Constant offset per channel (SI).
        resolution: Quantization step (SI), 0 for none.
        dt: Step [s].
        rng: Noise generator (only used when some noise > 0); or ``[(generator, channels),
            ...]``: sensors of equal rate and latency with their own noise streams, processed
            together (their noise rows are the generators' rows side by side).
    """

    def __init__(
        self,
        names: Sequence[str],
        rate: float | None,
        latency: float,
        noise: Sequence[float],
        offsets: Sequence[float],
        resolution: float,
        dt: float,
        rng: np.random.Generator | Sequence[tuple[np.random.Generator, int]],
    ) -> None:
        self.names = tuple(names)
        n = len(self.names)
        self.n = n
        self.every = rate is None or rate * dt >= 1.0 - 1e-9
        self.step_per_sample = 1.0 if self.every else 1.0 / (rate * dt)  # type: ignore[operator]
        self.lag = round(latency / dt)
        self.noise = np.array([float(v) for v in noise], dtype=float)
        self.offsets = np.array([float(v) for v in offsets], dtype=float)
        self.res = float(resolution)
        self.noisy = bool(np.any(self.noise > 0))
        self.rngs = [(rng, n)] if isinstance(rng, np.random.Generator) else list(rng)
        assert sum(c for _, c in self.rngs) == n
        self._z = np.zeros((0, n))  # noise rows [_z0, _z0 + len)
        self._z0 = 0
        self.reset()

    def reset(self) -> None:
        """Forget every sample (a new run starts at step 0)."""
        self.next_j = 0  # index of the next sample to take
        self.next_s = 0  # ... and its step
        self.held = np.zeros((1, self.n))  # the visible reading
        self.pend_v: list[int] = []  # visible steps of taken, not yet visible samples
        self.pend_m = np.zeros((0, self.n))  # ... and their measured values
        self.hist = np.zeros((0, self.n))  # every-step groups: the last `lag` measurements

    def _noise(self, j0: int, m: int) -> F64:
        """Noise rows ``j0 … j0+m−1`` of this group's stream (drawn in blocks of CHUNK)."""
        i = j0 - self._z0
        if i + m > len(self._z):
            blocks = [self._z[i:]]
            need = i + m - len(self._z)
            while need > 0:
                if len(self.rngs) == 1:
                    blocks.append(self.rngs[0][0].standard_normal((CHUNK, self.n)))
                else:
                    blocks.append(
                        np.concatenate([g.standard_normal((CHUNK, c)) for g, c in self.rngs], 1)
                    )
                need -= CHUNK
            self._z = np.concatenate(blocks)
            self._z0 = j0
            i = 0
        return self._z[i : i + m]

    def measure(self, true: F64, j0: int) -> F64:
        """Measured values of samples ``j0 …`` with true values ``true`` (m, n)."""
        res = self.res
        if self.noisy:
            v = true + self.offsets + self.noise * self._noise(j0, len(true))
        else:
            v = true + self.offsets
        if res > 0.0:
            return np.floor(v / res + 0.5) * res
        return v

    def process(self, k0: int, true: F64) -> F64:
        """Readings at steps ``k0 … k0+n−1`` given the true values there (n, channels).

        Blocks must follow each other (``k0`` = the previous block's end; 0 first).
        """
        nrow = len(true)
        if self.every:  # sample j = step j, visible from step max(j + lag, 0 if j = 0)
            m = self.measure(true, k0)
            lag = self.lag
            if lag == 0:
                return m
            hist = np.repeat(m[:1], lag, axis=0) if k0 == 0 else self.hist
            full = np.concatenate((hist, m))  # full[i] = sample k0 − lag + i
            self.hist = full[nrow:]
            return full[:nrow]
        k1 = k0 + nrow
        # samples taken in this block (few: the rates are well below 1/dt)
        j, s, sps, lag = self.next_j, self.next_s, self.step_per_sample, self.lag
        taken: list[int] = []
        vis = self.pend_v
        while s < k1:
            taken.append(s - k0)
            vis.append(0 if j == 0 else s + lag)  # the initial measurement shows at once
            j += 1
            s = round(j * sps)
        if taken:
            m = self.measure(true[taken], self.next_j)
            pend = np.concatenate((self.pend_m, m)) if len(self.pend_m) else m
            self.next_j, self.next_s = j, s
        else:
            pend = self.pend_m
        # piecewise constant: the held value, then each sample from its visible step on
        counts = []
        start = k0
        nvis = 0
        for v in vis:
            if v >= k1:
                break
            if v > start:
                counts.append(v - start)
            else:
                counts.append(0)
            start = max(v, start)
            nvis += 1
        counts.append(k1 - start)
        table = np.concatenate((self.held, pend[:nvis])) if nvis else self.held
        out = np.repeat(table, counts, axis=0)
        if nvis:
            self.held = pend[nvis - 1 : nvis]
        self.pend_v = vis[nvis:]
        self.pend_m = pend[nvis:]
        return out


class SensorSuite:
    """The machine's sensors (see the module docstring).

    Args:
        machine: The machine whose ``[sensors]`` (rates, latencies, zero offsets and signs: the
            nominal file's, the sensors are installed as documented) and ``[twin.sensors]``
            (noise, offsets, quantization) give the figures.
        dt: Step [s].
        seed: Seed of the run: the noise and the per-run zero drift of the pressures.
        build_seed: Seed of the machine as built: the as-built zero offset of each pressure
            transducer (default ``seed``).
        noise: Noise, offsets and quantization on.
        timing: Rates and latencies on (off: every channel sampled each step, no delay).
    """

    PRESSURES = ("p_arm_cap", "p_arm_rod", "p_imp_cap", "p_imp_rod")
    ANGLES = ("arm_angle", "implement_angle")
    IMU = ("pitch", "roll", "acc_x", "acc_y", "acc_z", "gyro_x", "gyro_y", "gyro_z")
    AXLE = ("axle_roll",)

    def __init__(
        self,
        machine: Machine,
        dt: float,
        seed: int,
        *,
        build_seed: int | None = None,
        noise: bool = True,
        timing: bool = True,
    ) -> None:
        s = machine.spec.sensors
        tn = machine.twin.sensors
        ss = np.random.SeedSequence([int(seed) & 0xFFFFFFFF, 0x5E45])
        # children 0-5 as before; 6 (new) for the per-run drift
        _, r_p, r_cam, r_imu, r_axle, r_cam2, r_drift = (
            np.random.default_rng(c) for c in ss.spawn(7)
        )
        bs = int(seed if build_seed is None else build_seed) & 0xFFFFFFFF
        r_off = np.random.default_rng(np.random.SeedSequence([bs, 0x5E45]).spawn(1)[0])
        ps, pn = s.pressure, tn.pressure
        if noise:
            built = r_off.uniform(-pn.offset_max, pn.offset_max, 4)
            dmax = zero_drift_max(ps.span)
            drift = r_drift.uniform(-dmax, dmax, 4)
            off = (built + drift).tolist()
        else:
            built = drift = np.zeros(4)
            off = [0.0] * 4
        self.pressure_offsets = off
        """Zero offset of each transducer in this run [Pa] (as built + drift)."""
        self.pressure_offsets_built = built.tolist()
        """As-built zero offset of each transducer [Pa] (from the build seed)."""
        self.pressure_drift = drift.tolist()
        """Per-run zero drift of each transducer [Pa] (from the run seed)."""

        def rl(rate: float, lat: float) -> tuple[float | None, float]:
            return (rate, lat) if timing else (None, 0.0)

        k = 1.0 if noise else 0.0
        self.p = SensorGroup(
            self.PRESSURES,
            *rl(ps.rate, ps.latency),
            [k * pn.noise] * 4,
            off,
            pn.resolution if noise else 0.0,
            dt,
            r_p,
        )
        a, i = s.arm_angle, s.implement_angle
        an, inn = tn.arm_angle.noise, tn.implement_angle.noise
        self.cam_i: SensorGroup | None
        if timing and (a.rate != i.rate or a.latency != i.latency):
            # two cameras: each its own noise stream
            self.cam_a = SensorGroup(
                ("arm_angle",), a.rate, a.latency, [k * an], [0.0], 0.0, dt, r_cam
            )
            self.cam_i = SensorGroup(
                ("implement_angle",), i.rate, i.latency, [k * inn], [0.0], 0.0, dt, r_cam2
            )
        else:
            self.cam_a = SensorGroup(
                self.ANGLES,
                *rl(a.rate, a.latency),
                [k * an, k * inn],
                [0.0, 0.0],
                0.0,
                dt,
                r_cam,
            )
            self.cam_i = None
        c, x = s.imu_chassis, s.imu_axle
        cn, xn = tn.imu_chassis, tn.imu_axle
        imu_noise = [k * cn.angle_noise] * 2 + [k * cn.acc_noise] * 3 + [k * cn.gyro_noise] * 3
        self.axle: SensorGroup | None
        if rl(c.rate, c.latency) == rl(x.rate, x.latency):
            # both IMUs at one rate and latency: one group, each IMU its own noise stream
            self.imu = SensorGroup(
                (*self.IMU, *self.AXLE),
                *rl(c.rate, c.latency),
                [*imu_noise, k * xn.angle_noise],
                [0.0] * 9,
                0.0,
                dt,
                [(r_imu, 8), (r_axle, 1)],
            )
            self.axle = None
        else:
            self.imu = SensorGroup(
                self.IMU, *rl(c.rate, c.latency), imu_noise, [0.0] * 8, 0.0, dt, r_imu
            )
            self.axle = SensorGroup(
                self.AXLE, *rl(x.rate, x.latency), [k * xn.angle_noise], [0.0], 0.0, dt, r_axle
            )
        self.imu_mean = IntervalMean(6, max(1, round(1.0 / (c.rate * dt))) if timing else 1)
        """The chassis IMU's specific force and rate over its sample interval."""
        self.arm_sign, self.arm_zero = a.sign, a.zero_offset
        self.imp_sign, self.imp_zero = i.sign, i.zero_offset
        self._ang_sign = np.array([a.sign, i.sign], dtype=float)
        self._ang_zero = np.array([a.zero_offset, i.zero_offset], dtype=float)
        self.names = (*self.PRESSURES, *self.ANGLES, *self.IMU, *self.AXLE)

    def process(self, k0: int, pressures: F64, angles: F64, imu: F64) -> F64:
        """Readings at steps ``k0 … k0+n−1``, in :data:`loadtwin.io.schema.SENSOR_NAMES` order.

        Args:
            k0: First step of the block (blocks follow each other from 0).
            pressures: (n, 4) sensor-port pressures [Pa] (arm cap, rod, implement cap, rod).
            angles: (n, 2) arm chord angle φ and implement angle θ4 [rad].
            imu: (n, 9) pitch, roll, acc_x/y/z, gyro_x/y/z (chassis IMU truth), then the world
                roll of the front axle [rad].

        Returns:
            (n, 15) readings.
        """
        n = len(angles)
        out = np.empty((n, 15))
        ang = angles * self._ang_sign + self._ang_zero
        if self.cam_i is None:
            out[:, 9:11] = self.cam_a.process(k0, ang)
        else:
            out[:, 9:10] = self.cam_a.process(k0, ang[:, :1])
            out[:, 10:11] = self.cam_i.process(k0, ang[:, 1:])
        if self.imu_mean.n > 1:
            imu = imu.copy()
            imu[:, 2:8] = self.imu_mean.process(k0, imu[:, 2:8])
        if self.axle is None:
            im = self.imu.process(k0, imu)
            out[:, 2] = im[:, 8]
        else:
            im = self.imu.process(k0, imu[:, :8])
            out[:, 2:3] = self.axle.process(k0, imu[:, 8:9])
        out[:, 0:2] = im[:, 0:2]
        out[:, 3:9] = im[:, 2:8]
        out[:, 11:15] = self.p.process(k0, pressures)
        return out
