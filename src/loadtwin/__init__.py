"""loadtwin: a digital twin of a tractor with a hydraulic front loader.

Weighs the load in the implement from cylinder pressures and angles, and tells how close the
machine is to tipping over. SI units throughout: Pa, rad, kg, m, N, N·m, s.
"""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("loadtwin")
except PackageNotFoundError:  # pragma: no cover - running from a source tree
    __version__ = "0.0.0+unknown"

__all__ = ["__version__"]
