"""Operator display: a live 3D side view of the machine in the browser (viser).

Public API:
    OperatorDisplay(host="127.0.0.1", port=8080, *, geometry=None, max_rate_hz=30.0)
        .update(frame) / .wait_idle() / .close() / .url / .port / .updates_sent
    DisplayFrame    one state, all geometry already in world coordinates (no physics here)
    DisplayGeometry static sizes of the drawn machine
    status_color, STATUS_COLORS, STATUSES
    readout_lines, parse_readout, TESTIDS  the panel text and how to read it back

The display does no physics and no kinematics; the producer (twin / replay service) gives it
world geometry and the already-computed numbers.
"""

from .frame import (
    STATUS_COLORS,
    STATUSES,
    WHEEL_NAMES,
    DisplayFrame,
    DisplayGeometry,
    status_color,
)
from .readout import TESTIDS, parse_readout, readout_lines
from .server import OperatorDisplay

__all__ = [
    "STATUSES",
    "STATUS_COLORS",
    "TESTIDS",
    "WHEEL_NAMES",
    "DisplayFrame",
    "DisplayGeometry",
    "OperatorDisplay",
    "parse_readout",
    "readout_lines",
    "status_color",
]
