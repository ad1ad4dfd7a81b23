"""The MAVLink dialect, chosen explicitly: ArduPilot's ``ardupilotmega`` (a superset of
``common``, so ArduSub's and QGroundControl's messages and the HIL messages are all in it),
generated for MAVLink 2."""

from __future__ import annotations

from pymavlink.dialects.v20 import ardupilotmega as dialect

#: Our vehicle's component and the ground station's usual system id.
AUTOPILOT_COMPONENT = dialect.MAV_COMP_ID_AUTOPILOT1
GCS_SYSTEM_ID = 255

__all__ = ["AUTOPILOT_COMPONENT", "GCS_SYSTEM_ID", "dialect"]
