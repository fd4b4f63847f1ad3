"""Rigid-body dynamics of the loader: the 3R regressor, its parameters, the payload formula,
and the whole-vehicle centre of mass. Pure functions over NumPy arrays."""

from loadtwin.dynamics.com import VehicleCom, attitude_matrix, cylinder_cogs, vehicle_com
from loadtwin.dynamics.params import LoaderParameters, physical_parameters
from loadtwin.dynamics.payload import payload_denominator, payload_from_torques
from loadtwin.dynamics.regressor import PARAM_NAMES, loader_regressor

__all__ = [
    "PARAM_NAMES",
    "LoaderParameters",
    "VehicleCom",
    "attitude_matrix",
    "cylinder_cogs",
    "loader_regressor",
    "payload_denominator",
    "payload_from_torques",
    "physical_parameters",
    "vehicle_com",
]
