"""The vehicle model: kinematics J(eta), kinetics M, C(nu), D(nu), g(eta), and vehicles as data."""

from autopilot.model.kinematics import J, J_dot, J_inv, Rzyx, Tzyx, Tzyx_inv, check_pitch, ssa
from autopilot.model.vehicle import FIDELITIES, GRAVITY, ThrusterSpec, VehicleModel, VehicleParams, vehicle_from_config

__all__ = [
    "FIDELITIES",
    "GRAVITY",
    "J",
    "J_dot",
    "J_inv",
    "Rzyx",
    "Tzyx",
    "Tzyx_inv",
    "ThrusterSpec",
    "VehicleModel",
    "VehicleParams",
    "check_pitch",
    "ssa",
    "vehicle_from_config",
]
