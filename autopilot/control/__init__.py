"""Control laws, chosen by name: ``computed-torque`` (the seed's Theorem 1) and ``pd`` (Eq. 8)."""

from autopilot.control.base import AXES, LAWS, SEED_AXES, ControlLaw, LawOutput, VehicleState, axis_mask, build_law
from autopilot.control.gains import MatchedDynamics

# importing the modules registers the laws
from autopilot.control import computed_torque as _computed_torque  # noqa: F401,E402
from autopilot.control import pd as _pd  # noqa: F401,E402

__all__ = ["AXES", "LAWS", "SEED_AXES", "ControlLaw", "LawOutput", "MatchedDynamics", "VehicleState", "axis_mask", "build_law"]
