"""Named twins: one machine file, other dissipative losses (``--twin NAME``).

The twin simulates three losses the estimators' rigid model lacks: the viscous cylinder damping
C_HC (``twin.damping.arm_cylinder`` / ``implement_cylinder``, eq. 15), the seal friction
(``twin.hydraulics.seal_friction`` and ``seal_friction_per_pa``) and the pressure loss between
chamber and sensor port (``twin.hydraulics.line_loss``). A named twin replaces them; the
machine file is not changed and its identity (hash) neither.

* ``fitted`` (the default): the machine file as written. The built-in machines' values are the
  fit of :mod:`loadtwin.studies.reproduce.fit` (the papers' measured uncompensated errors).
* ``stress``: the losses of the machine file's ``[twin.stress]`` table in their place. The
  built-in machines carry the first twin's there (the reference machine with Table 1's C_HC
  taken as physical damping at the twin's speeds, 5 bar line loss at full flow, the drawing's
  seal friction): uncompensated errors far above the papers' (docs/results.md). A harsh test of the
  estimators. Its tyres are ``[twin.stress] tyres`` (default ``"linear"``: the first twin's
  radial springs balanced at the drawing pose, :class:`~loadtwin.machine.model.TwinTyres`).

* ``tyres``: the machine file as written on its progressive tyres (``[twin.tyres]``,
  :mod:`loadtwin.twin.tyres`: a load-deflection curve of the tyre's class, contact-patch
  compliance, the rest found by settling). Opt-in: docs/twin.md says what holds on it and
  what does not yet.

A :class:`Losses` (factors) is what the fit searches over, applied on top of a named twin.
"""

from __future__ import annotations

from dataclasses import dataclass

from loadtwin.errors import MachineFileError
from loadtwin.machine import Machine


@dataclass(frozen=True)
class Losses:
    """Factors on the machine file's losses (1: as written).

    Attributes:
        damping: On both cylinders' viscous C_HC.
        friction: On the seal friction (both terms).
        line_loss: On the chamber-to-sensor line loss.
    """

    damping: float = 1.0
    friction: float = 1.0
    line_loss: float = 1.0

    def __post_init__(self) -> None:
        for k in ("damping", "friction", "line_loss"):
            v = getattr(self, k)
            if not (v >= 0.0 and v < float("inf")):
                raise ValueError(f"Losses.{k}: must be a finite factor >= 0, got {v!r}")

    @property
    def is_identity(self) -> bool:
        """True when every factor is 1."""
        return self.damping == 1.0 and self.friction == 1.0 and self.line_loss == 1.0

    def apply(self, machine: Machine) -> Machine:
        """The machine with its twin losses scaled (the same identity)."""
        if self.is_identity:
            return machine
        hyd, td = machine.twin.hydraulics, machine.twin.damping
        return _with_losses(
            machine,
            arm_cylinder=td.arm_cylinder * self.damping,
            implement_cylinder=td.implement_cylinder * self.damping,
            line_loss=hyd.line_loss * self.line_loss,
            seal_friction=hyd.seal_friction * self.friction,
            seal_friction_per_pa=hyd.seal_friction_per_pa * self.friction,
        )


AS_WRITTEN = Losses()
"""Every factor 1: the named twin's losses as they are."""


def _with_losses(
    machine: Machine,
    *,
    arm_cylinder: float,
    implement_cylinder: float,
    line_loss: float,
    seal_friction: float,
    seal_friction_per_pa: float,
) -> Machine:
    """The machine with these five loss settings in ``twin.damping`` / ``twin.hydraulics``."""
    return machine.with_twin(
        {
            "damping": {"arm_cylinder": arm_cylinder, "implement_cylinder": implement_cylinder},
            "hydraulics": {
                "line_loss": line_loss,
                "seal_friction": seal_friction,
                "seal_friction_per_pa": seal_friction_per_pa,
            },
        }
    )


FITTED_FACTORS = Losses(damping=0.0, friction=3.65, line_loss=0.1)
"""The frozen fit's factors on the first twin's losses (:mod:`loadtwin.studies.reproduce.fit`):
the built-in machine files' ``[twin]`` losses are their ``[twin.stress]`` values times these."""

TWINS: tuple[str, ...] = ("fitted", "stress", "tyres")
"""The named twins (module docstring)."""

STRESS_LOSSES = "stress-losses"
"""An internal name (not offered on the command line): the harsh twin's losses on the machine
file's own tyres, the starting point the fit's factors multiply (:func:`stress_losses`)."""


def stress_losses(machine: Machine) -> Machine:
    """The machine with its ``[twin.stress]`` losses in place of the fitted ones, its tyres as
    written (what the fit's factors apply to: :mod:`loadtwin.studies.reproduce.fit`).

    Raises:
        MachineFileError: the machine file has no ``[twin.stress]`` table (naming it).
    """
    st = machine.twin.stress
    if st is None:
        raise MachineFileError(
            "the stress twin needs a [twin.stress] table (arm_cylinder, implement_cylinder, "
            "line_loss, seal_friction, seal_friction_per_pa): see docs/machine-file.md",
            path=machine.source,
            field="twin.stress",
        )
    return _with_losses(machine, **st.model_dump(exclude={"tyres"}))


def stress_machine(machine: Machine) -> Machine:
    """The harsh twin: :func:`stress_losses` on the ``[twin.stress] tyres`` (the first twin's
    linear ones by default).

    Raises:
        MachineFileError: the machine file has no ``[twin.stress]`` table (naming it).
    """
    m = stress_losses(machine)
    st = machine.twin.stress
    assert st is not None  # stress_losses raised otherwise
    return m.with_twin({"tyres": {"model": st.tyres}})


def twin_machine(machine: Machine, twin: str = "fitted") -> Machine:
    """The machine as the named twin simulates it (module docstring).

    Raises:
        ValueError: an unknown name (the message lists the names).
        MachineFileError: ``stress`` on a machine without ``[twin.stress]``.
    """
    if twin == "fitted":
        return machine
    if twin == "stress":
        return stress_machine(machine)
    if twin == "tyres":
        return machine.with_twin({"tyres": {"model": "progressive"}})
    if twin == STRESS_LOSSES:
        return stress_losses(machine)
    raise ValueError(f"unknown twin {twin!r}; choose from {list(TWINS)}")
