"""The machine description: geometry, masses, cylinders, sensors (a validated TOML file).

The format is documented in ``docs/machine-file.md``; the built-in machines are
``reference`` and ``compact`` (``loadtwin machine show compact``).
"""

from loadtwin.machine.machine import (
    BUILTIN,
    REFERENCE,
    Machine,
    builtin_text,
    load_machine,
    parse_machine,
    reference_text,
)
from loadtwin.machine.model import MachineSpec, TwinSettings

__all__ = [
    "BUILTIN",
    "REFERENCE",
    "Machine",
    "MachineSpec",
    "TwinSettings",
    "builtin_text",
    "load_machine",
    "parse_machine",
    "reference_text",
]
