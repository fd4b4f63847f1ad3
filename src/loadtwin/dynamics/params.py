"""Physical parameters (Table 1) ↔ the regressor's parameter vector π (eq. 9, corrected)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from loadtwin.machine import Machine

F64 = NDArray[np.float64]


@dataclass(frozen=True)
class LoaderParameters:
    """Masses and COGs of the planar loader model (Table 1 names).

    Attributes:
        m_arm, m_imp: Masses [kg]. r3, alpha3 / r4, alpha4: Polar COGs [m], [rad].
        i_arm, i_imp: Moments of inertia about each body's own COG [kg·m²]. a3: Chord [m].
    """

    m_arm: float
    r3: float
    alpha3: float
    i_arm: float
    m_imp: float
    r4: float
    alpha4: float
    i_imp: float
    a3: float

    @classmethod
    def from_machine(cls, machine: Machine) -> LoaderParameters:
        """The nominal parameters in a machine file (cylinders not included: massless)."""
        ld = machine.spec.loader
        return cls(
            ld.arm.mass,
            ld.arm.r,
            ld.arm.alpha,
            ld.arm.inertia,
            ld.implement.mass,
            ld.implement.r,
            ld.implement.alpha,
            ld.implement.inertia,
            ld.arm.length,
        )

    def pi(self) -> F64:
        """π = (π_d1, π_d2, π_s1, π_s2, π_s3, π_s4), eq. (9) corrected [kg·m², kg·m²,
        kg·m, kg·m, kg·m, kg·m]."""
        return np.array(
            [
                self.i_imp + self.m_imp * self.r4**2,
                self.i_arm + self.m_arm * self.r3**2 + self.m_imp * self.a3**2,
                self.m_imp * self.r4 * np.cos(self.alpha4),
                self.m_imp * self.r4 * np.sin(self.alpha4),
                self.m_imp * self.a3 + self.m_arm * self.r3 * np.cos(self.alpha3),
                self.m_arm * self.r3 * np.sin(self.alpha3),
            ]
        )

    def with_payload(self, mass: float) -> LoaderParameters:
        """The parameters with a point payload [kg] at the implement's COG (eq. 11's assumption)."""
        m = self.m_imp + mass
        return LoaderParameters(
            self.m_arm,
            self.r3,
            self.alpha3,
            self.i_arm,
            m,
            self.r4,
            self.alpha4,
            self.i_imp,
            self.a3,
        )


def physical_parameters(machine: Machine) -> F64:
    """π of the machine file's nominal loader (eq. 9 corrected)."""
    return LoaderParameters.from_machine(machine).pi()
