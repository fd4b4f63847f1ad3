"""The twin's progressive tyres (``[twin.tyres] model = "progressive"``, opt-in: ``--twin tyres``).

Each wheel body hangs on three slide joints in its parent's frame (chassis for the rear wheels,
front axle for the front ones): ``tyre_<w>_x`` (longitudinal) and ``tyre_<w>_y`` (lateral),
linear springs and dampers from :class:`~loadtwin.machine.model.TwinTyre`, and ``tyre_<w>``
(radial, along the parent's z) whose force is the tyre's load-deflection curve

    F(δ) = F_r · (δ / δ_r)^n   for δ > 0, else F_r·δ/δ_r (a lifted wheel hangs at its free
                               radius: the tyre pushes on the ground only, holds its wheel),

with δ = (r_free − r_static) + q_z the radial deflection [m]: ``r_free`` the tyre's unloaded
radius, ``r_static`` the machine file's static loaded radius (the sphere that touches the
ground, at q_z = 0 in the drawing pose), q_z the slide's position (positive: the wheel moves
toward its parent, the tyre compresses). MuJoCo's joint springs are linear, so the radial force
goes into ``qfrc_applied`` of the slide every step (:meth:`TyreLaw.apply`, before
``mj_step2``), like a joint spring evaluated at the step's positions; the radial damping stays
MuJoCo's (``twin.damping.<w>``, integrated implicitly).

Nothing here is the stability model's: the drawing pose is not made the equilibrium. The twin
starts in the drawing pose and **settles** (:meth:`loadtwin.twin.stepper.Stepper.settle_tyres`,
``settle_time``): MuJoCo steps the whole machine, hydraulics holding. For the first half the
radial forces move smoothly (smoothstep) from those that hold the drawing pose to the tyres'
curves (a homotopy: the start is at rest, the machine moves quasi-statically; a sudden switch
jolted the loader's hydraulics into divergence with a heavy payload, measured), with *kinetic
damping* (every velocity set to zero whenever the kinetic-energy proxy ``|q̇|²`` passes a
peak, the dynamic-relaxation method) up to three quarters, then freely. Only the curves act
from then on. The rest state is where
MuJoCo's contacts, tyres, suspension and loader come to rest. (Raising the tyre joints'
damping instead made the explicit hydraulic coupling diverge at once.)
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from loadtwin.machine import Machine
from loadtwin.machine.model import TwinTyre
from loadtwin.twin.spec import WHEELS


def tyre_of(machine: Machine, wheel: str) -> TwinTyre:
    """The :class:`~loadtwin.machine.model.TwinTyre` of ``wheel`` (fl, fr: front; rl, rr)."""
    t = machine.twin.tyres
    return t.front if wheel[0] == "f" else t.rear


def progressive(machine: Machine) -> bool:
    """True when the twin simulates the progressive tyres (this module)."""
    return machine.twin.tyres.model == "progressive"


@dataclass(frozen=True)
class TyreLaw:
    """The four radial tyre curves of a compiled twin.

    Attributes:
        qadr, dadr: qpos / dof addresses of the radial slides (fl, fr, rl, rr).
        dadr_x, dadr_y: dof addresses of the longitudinal and lateral slides (a free-rolling
            front wheel has no longitudinal slide).
        d0: Deflection at q_z = 0 [m] (``r_free − r_static``).
        gain: ``F_r / δ_r^n`` [N/m^n]. exponent: n [-].
        hang: ``F_r / δ_r`` [N/m]: the stiffness holding a lifted wheel at its free radius.
    """

    qadr: tuple[int, ...]
    dadr: tuple[int, ...]
    d0: tuple[float, ...]
    gain: tuple[float, ...]
    exponent: tuple[float, ...]
    dadr_x: tuple[int, ...] = ()
    dadr_y: tuple[int, ...] = ()
    hang: tuple[float, ...] = ()

    @classmethod
    def of(cls, machine: Machine, qadr: dict[str, int], dadr: dict[str, int]) -> TyreLaw:
        """The law of ``machine``'s tyres at the compiled twin's joint addresses."""
        d0, gain, ex, hang = [], [], [], []
        for n in WHEELS:
            t = tyre_of(machine, n)
            r_static = getattr(machine.spec.wheels, n).radius
            d0.append(t.free_radius - r_static)
            ex.append(t.exponent)
            gain.append(t.load_rated / t.deflection_rated**t.exponent)
            hang.append(t.load_rated / t.deflection_rated)
        return cls(
            tuple(qadr[f"tyre_{n}"] for n in WHEELS),
            tuple(dadr[f"tyre_{n}"] for n in WHEELS),
            tuple(d0),
            tuple(gain),
            tuple(ex),
            tuple(dadr[f"tyre_{n}_x"] for n in WHEELS if f"tyre_{n}_x" in dadr),
            tuple(dadr[f"tyre_{n}_y"] for n in WHEELS if f"tyre_{n}_y" in dadr),
            tuple(hang),
        )

    def force(self, deflection: float, i: int) -> float:
        """Radial force [N] of tyre ``i`` at ``deflection`` [m]: the curve for δ > 0; below,
        the tyre at its free radius holds the hanging wheel (a lifted wheel), a tension
        ``k_r·δ`` with the rated secant stiffness ``k_r = F_r/δ_r`` (:attr:`hang`)."""
        d = deflection
        return self.gain[i] * d ** self.exponent[i] if d > 0.0 else self.hang[i] * d

    def stiffness(self, deflection: float, i: int) -> float:
        """Tangent radial stiffness dF/dδ [N/m] of tyre ``i`` at ``deflection`` [m]."""
        if deflection <= 0.0:
            return self.hang[i]
        n = self.exponent[i]
        return n * self.gain[i] * deflection ** (n - 1.0)

    def apply(self, qpos: np.ndarray, qfrc: np.ndarray) -> None:
        """Write the four radial forces into ``qfrc`` (``qfrc_applied``) from ``qpos``."""
        for i in range(4):
            qfrc[self.dadr[i]] = -self.force(self.d0[i] + qpos.item(self.qadr[i]), i)

    def apply_blend(
        self, qpos: np.ndarray, qfrc: np.ndarray, s: float, hold: Sequence[tuple[int, float]]
    ) -> None:
        """The settle's homotopy: on each ``(dof, force)`` of ``hold`` (the joint forces [N]
        that hold the drawing pose: radial and tangential), ``(1 − s)·force`` plus ``s·`` the
        tyre's own force (the radial curve; the tangential slides' springs are MuJoCo's and
        always act), s in [0, 1]."""
        self.apply(qpos, qfrc)
        radial = set(self.dadr)
        for j, f in hold:
            qfrc[j] = (1.0 - s) * f + (s * qfrc[j] if j in radial else 0.0)

    def deflections(self, qpos: np.ndarray) -> list[float]:
        """The four radial deflections [m] at ``qpos``."""
        return [self.d0[i] + float(qpos[self.qadr[i]]) for i in range(4)]
