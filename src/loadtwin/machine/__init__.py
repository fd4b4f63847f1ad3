"""The machine description: geometry, masses, cylinders, sensors (a validated TOML file).

The format is documented in ``docs/machine-file.md``; the built-in reference machine is
``reference`` (``loadtwin machine show reference``).
"""

from loadtwin.machine.machine import REFERENCE, Machine, load_machine, parse_machine, reference_text
from loadtwin.machine.model import MachineSpec

__all__ = ["REFERENCE", "Machine", "MachineSpec", "load_machine", "parse_machine", "reference_text"]
