"""The twin's sensor models: sampling, latency, noise, offsets, quantization, sample-and-hold.

All figures come from the machine file's ``[sensors]`` (documented there and in
``docs/twin.md``):

* pressures (4): ``rate`` (1 kHz), ``latency`` (1 ms), Gaussian ``noise``, a per-sensor zero
  offset drawn once per run, uniform in ``±offset_max``, quantization to ``resolution``;
  the measured quantity is the *sensor-port* pressure (chamber + line loss);
* ``arm_angle``, ``implement_angle``: a camera at ``rate`` (30 Hz) with ``latency`` (60 ms) and
  Gaussian ``noise``; reading ``= sign·angle + zero_offset`` with the arm's chord angle φ
  relative to the chassis x axis and the implement's θ4;
* chassis IMU: ``pitch``, ``roll`` (ISO 8855 Tait-Bryan of the chassis, pitch positive
  nose-down), specific force ``acc_x/y/z`` and angular rate ``gyro_x/y/z`` in the chassis frame
  at the IMU's position (MuJoCo ``accelerometer``/``gyro`` sensors), 100 Hz, 5 ms;
* front-axle IMU: ``axle_roll`` (world roll of the axle), 100 Hz, 5 ms.

A sample taken at step ``s`` is visible from step ``s + round(latency/dt)`` on and held until
the next one (zero-order hold onto the 1 kHz log grid); before the first one is visible the
sensor shows a measurement of the initial state. Noise is drawn from a NumPy generator in
fixed-size chunks, so the same seed gives the same log whatever the run's length or callbacks.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence

import numpy as np

from loadtwin.machine import Machine

CHUNK = 4096


class SensorGroup:
    """Channels sampled together (same rate and latency).

    Args:
        names: Channel names.
        rate: [Hz]; ``None`` or ≥ 1/dt samples every step.
        latency: [s].
        noise: Standard deviation per channel (SI).
        offsets: Constant offset per channel (SI).
        resolution: Quantization step (SI), 0 for none.
        dt: Step [s].
        rng: Noise generator (only used when some noise > 0).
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
        rng: np.random.Generator,
    ) -> None:
        self.names = tuple(names)
        n = len(self.names)
        self.every = rate is None or rate * dt >= 1.0 - 1e-9
        self.step_per_sample = 1.0 if self.every else 1.0 / (rate * dt)  # type: ignore[operator]
        self.lag = round(latency / dt)
        self.noise = [float(v) for v in noise]
        self.offsets = [float(v) for v in offsets]
        self.res = float(resolution)
        self.noisy = any(v > 0 for v in self.noise)
        self.rng = rng
        self.pending: deque[tuple[int, Sequence[float]]] = deque()
        self.next_j = 0
        self.next_step = 0
        self.held: list[float] = [0.0] * n
        self._buf: list[list[float]] = []
        self._i = 0
        self.n = n

    def _z(self) -> list[float]:
        if self._i >= len(self._buf):
            self._buf = self.rng.standard_normal((CHUNK, self.n)).tolist()
            self._i = 0
        z = self._buf[self._i]
        self._i += 1
        return z

    def _measure(self, true: Sequence[float]) -> list[float]:
        offs, res, fl = self.offsets, self.res, math.floor
        if self.noisy:
            z = self._z()
            if res > 0.0:
                return [
                    fl((t + o + s * e) / res + 0.5) * res
                    for t, o, s, e in zip(true, offs, self.noise, z, strict=False)
                ]
            return [t + o + s * e for t, o, s, e in zip(true, offs, self.noise, z, strict=False)]
        if res > 0.0:
            return [fl((t + o) / res + 0.5) * res for t, o in zip(true, offs, strict=False)]
        return [t + o for t, o in zip(true, offs, strict=False)]

    def start(self, true: Sequence[float]) -> None:
        """Hold a first measurement of the initial truth; schedule the first sample."""
        self.held = self._measure(true)
        self.pending.clear()
        self.next_j = 1
        self.next_step = round(self.next_j * self.step_per_sample)

    def update(self, k: int, true: Sequence[float]) -> list[float]:
        """Offer the truth at step k (k ≥ 1); return the held readings at step k.

        A sample is taken at the steps ``round(j·rate⁻¹/dt)`` and becomes visible ``lag``
        steps later (a queue of taken, not yet visible samples).
        """
        if k >= self.next_step:
            self.pending.append((k + self.lag, tuple(true)))
            self.next_j += 1
            self.next_step = round(self.next_j * self.step_per_sample)
        pend = self.pending
        if pend and pend[0][0] <= k:
            self.held = self._measure(pend.popleft()[1])
        return self.held


class SensorSuite:
    """The machine's sensors (see the module docstring).

    Args:
        machine: The machine whose ``[sensors]`` give the figures (zero offsets and signs are
            the nominal file's: the sensors are installed as documented).
        dt: Step [s].
        seed: Seed of the noise and the per-sensor offsets.
        noise: Noise, offsets and quantization on.
        timing: Rates and latencies on (off: every channel sampled each step, no delay).
    """

    PRESSURES = ("p_arm_cap", "p_arm_rod", "p_imp_cap", "p_imp_rod")
    ANGLES = ("arm_angle", "implement_angle")
    IMU = ("pitch", "roll", "acc_x", "acc_y", "acc_z", "gyro_x", "gyro_y", "gyro_z")
    AXLE = ("axle_roll",)

    def __init__(
        self, machine: Machine, dt: float, seed: int, *, noise: bool = True, timing: bool = True
    ) -> None:
        s = machine.spec.sensors
        ss = np.random.SeedSequence([int(seed) & 0xFFFFFFFF, 0x5E45])
        r_off, r_p, r_cam, r_imu, r_axle = (np.random.default_rng(c) for c in ss.spawn(5))
        ps = s.pressure
        off = r_off.uniform(-ps.offset_max, ps.offset_max, 4).tolist() if noise else [0.0] * 4
        self.pressure_offsets = off

        def rl(rate: float, lat: float) -> tuple[float | None, float]:
            return (rate, lat) if timing else (None, 0.0)

        k = 1.0 if noise else 0.0
        self.p = SensorGroup(
            self.PRESSURES,
            *rl(ps.rate, ps.latency),
            [k * ps.noise] * 4,
            off,
            ps.resolution if noise else 0.0,
            dt,
            r_p,
        )
        a, i = s.arm_angle, s.implement_angle
        if timing and (a.rate != i.rate or a.latency != i.latency):
            self.cam_a = SensorGroup(
                ("arm_angle",), a.rate, a.latency, [k * a.noise], [0.0], 0.0, dt, r_cam
            )
            self.cam_i: SensorGroup | None = SensorGroup(
                ("implement_angle",), i.rate, i.latency, [k * i.noise], [0.0], 0.0, dt, r_cam
            )
        else:
            self.cam_a = SensorGroup(
                self.ANGLES,
                *rl(a.rate, a.latency),
                [k * a.noise, k * i.noise],
                [0.0, 0.0],
                0.0,
                dt,
                r_cam,
            )
            self.cam_i = None
        c = s.imu_chassis
        self.imu = SensorGroup(
            self.IMU,
            *rl(c.rate, c.latency),
            [k * c.angle_noise] * 2 + [k * c.acc_noise] * 3 + [k * c.gyro_noise] * 3,
            [0.0] * 8,
            0.0,
            dt,
            r_imu,
        )
        x = s.imu_axle
        self.axle = SensorGroup(
            self.AXLE, *rl(x.rate, x.latency), [k * x.angle_noise], [0.0], 0.0, dt, r_axle
        )
        self.arm_sign, self.arm_zero = a.sign, a.zero_offset
        self.imp_sign, self.imp_zero = i.sign, i.zero_offset
        self.names = (*self.PRESSURES, *self.ANGLES, *self.IMU, *self.AXLE)

    def _angles(self, phi: float, th4: float) -> tuple[float, float]:
        return (self.arm_sign * phi + self.arm_zero, self.imp_sign * th4 + self.imp_zero)

    def start(
        self,
        pressures: Sequence[float],
        phi: float,
        th4: float,
        imu: Sequence[float],
        axle_roll: float,
    ) -> None:
        """Initialize every group with the truth at t = 0."""
        self.p.start(pressures)
        ang = self._angles(phi, th4)
        if self.cam_i is None:
            self.cam_a.start(ang)
        else:
            self.cam_a.start(ang[:1])
            self.cam_i.start(ang[1:])
        self.imu.start(imu)
        self.axle.start((axle_roll,))

    def update(
        self,
        k: int,
        pressures: Sequence[float],
        phi: float,
        th4: float,
        imu: Sequence[float],
        axle_roll: float,
    ) -> list[float]:
        """Readings at step k (k ≥ 1), in :data:`loadtwin.io.schema.SENSOR_NAMES` order."""
        p = self.p.update(k, pressures)
        ang = self._angles(phi, th4)
        if self.cam_i is None:
            a = self.cam_a.update(k, ang)
        else:
            a = self.cam_a.update(k, ang[:1]) + self.cam_i.update(k, ang[1:])
        im = self.imu.update(k, imu)
        ax = self.axle.update(k, (axle_roll,))
        return [
            im[0],
            im[1],
            ax[0],
            im[2],
            im[3],
            im[4],
            im[5],
            im[6],
            im[7],
            a[0],
            a[1],
            p[0],
            p[1],
            p[2],
            p[3],
        ]

    def held(self) -> list[float]:
        """The current held readings (after :meth:`start`), in ``SENSOR_NAMES`` order."""
        p, im, ax = self.p.held, self.imu.held, self.axle.held
        a = self.cam_a.held + (self.cam_i.held if self.cam_i is not None else [])
        return [
            im[0],
            im[1],
            ax[0],
            im[2],
            im[3],
            im[4],
            im[5],
            im[6],
            im[7],
            a[0],
            a[1],
            p[0],
            p[1],
            p[2],
            p[3],
        ]
