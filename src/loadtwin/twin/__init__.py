"""The twin: a MuJoCo multibody model of the tractor and loader that produces sensor logs with
ground truth (``docs/twin.md``).

Public API: :class:`Twin`, :func:`simulate`, :func:`measure_rtf`, :class:`Effects`,
:func:`perturb`, :func:`load_scenario`, :class:`Scenario`.
"""

from loadtwin.twin.effects import EFFECT_NAMES, Effects
from loadtwin.twin.perturb import perturb, perturb_with_deltas
from loadtwin.twin.scenario import BUILTIN, Scenario, load_scenario, parse_scenario
from loadtwin.twin.simulate import COLUMNS, SimResult, Twin, measure_rtf, simulate

__all__ = [
    "BUILTIN",
    "COLUMNS",
    "EFFECT_NAMES",
    "Effects",
    "Scenario",
    "SimResult",
    "Twin",
    "load_scenario",
    "measure_rtf",
    "parse_scenario",
    "perturb",
    "perturb_with_deltas",
    "simulate",
]
