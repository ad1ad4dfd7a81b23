"""The vehicle side of the GCS link without sockets: messages in, messages out."""

from __future__ import annotations

import math

import numpy as np
import pytest

from autopilot.loop import Mode
from drivers.mavlink.gcs import GroundStationServer
from drivers.mavlink.hil import Origin
from drivers.mavlink.protocol import dialect
from sitl.scenario import load_scenario
from sitl.vehicle_sim import SimulatedVehicle, build_autopilot

GCS = dialect.MAVLink(None, srcSystem=255, srcComponent=190)


def wire(msg):
    """Through real bytes, as the link would carry it."""
    return dialect.MAVLink(None).parse_char(msg.pack(GCS))


@pytest.fixture()
def server():
    scenario = load_scenario("seed-path1-t200")
    autopilot = build_autopilot(scenario, "computed-torque", mode=Mode.MANUAL, armed=False)
    vehicle = SimulatedVehicle(scenario)
    autopilot.push(vehicle.sense(), vehicle.t)
    autopilot.cycle(vehicle.t, link_t=0.0)
    return GroundStationServer(autopilot, Origin(*scenario.origin))


def streamed(server, seconds: float, step: float = 0.01) -> dict[str, int]:
    counts: dict[str, int] = {}
    for k in range(int(round(seconds / step))):
        for msg in server.poll(k * step):
            counts[msg.get_type()] = counts.get(msg.get_type(), 0) + 1
    return counts


def test_default_stream_rates(server):
    counts = streamed(server, 10.0)
    assert counts["HEARTBEAT"] == 10 and counts["SYS_STATUS"] == 10 and counts["MISSION_CURRENT"] == 10
    assert counts["ATTITUDE"] == 100
    assert counts["LOCAL_POSITION_NED"] == counts["GLOBAL_POSITION_INT"] == counts["SERVO_OUTPUT_RAW"] == 50


def test_request_data_stream_sets_and_stops_groups(server):
    server.handle(wire(dialect.MAVLink_request_data_stream_message(1, 1, dialect.MAV_DATA_STREAM_POSITION, 20, 1)), 0.0)
    server.handle(wire(dialect.MAVLink_request_data_stream_message(1, 1, dialect.MAV_DATA_STREAM_EXTRA1, 0, 0)), 0.0)
    counts = streamed(server, 5.0)
    assert counts["LOCAL_POSITION_NED"] == counts["GLOBAL_POSITION_INT"] == 100
    assert "ATTITUDE" not in counts
    assert counts["HEARTBEAT"] == 5  # the heartbeat is not a stream


def test_message_interval_command(server):
    cmd = dialect.MAVLink_command_long_message(1, 1, dialect.MAV_CMD_SET_MESSAGE_INTERVAL, 0, dialect.MAVLINK_MSG_ID_ATTITUDE, 50_000, 0, 0, 0, 0, 0)
    (ack,) = server.handle(wire(cmd), 0.0)
    assert ack.result == dialect.MAV_RESULT_ACCEPTED
    assert streamed(server, 2.0)["ATTITUDE"] == 40
    bad = dialect.MAVLink_command_long_message(1, 1, dialect.MAV_CMD_SET_MESSAGE_INTERVAL, 0, dialect.MAVLINK_MSG_ID_VFR_HUD, 50_000, 0, 0, 0, 0, 0)
    (ack,) = server.handle(wire(bad), 0.0)
    assert ack.result == dialect.MAV_RESULT_UNSUPPORTED


def test_home_position_is_the_origin(server):
    cmd = dialect.MAVLink_command_long_message(1, 1, dialect.MAV_CMD_GET_HOME_POSITION, 0, 0, 0, 0, 0, 0, 0, 0)
    ack, home = server.handle(wire(cmd), 0.0)
    assert ack.result == dialect.MAV_RESULT_ACCEPTED
    home = wire(home)
    assert home.latitude == round(server.origin.lat_deg * 1e7) and home.longitude == round(server.origin.lon_deg * 1e7)


def test_sys_status_reports_sensors_and_no_fence_breach(server):
    status = wire(server._message_by_id(dialect.MAVLINK_MSG_ID_SYS_STATUS))
    for bit in (dialect.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE, dialect.MAV_SYS_STATUS_SENSOR_3D_GYRO, dialect.MAV_SYS_STATUS_AHRS):
        assert status.onboard_control_sensors_present & bit and status.onboard_control_sensors_health & bit
    assert status.onboard_control_sensors_health & dialect.MAV_SYS_STATUS_GEOFENCE


def test_global_position_follows_the_estimate_about_the_origin(server):
    ap = server.autopilot
    msg = wire(server._message_by_id(dialect.MAVLINK_MSG_ID_GLOBAL_POSITION_INT))
    north, east = server.origin.to_local(msg.lat * 1e-7, msg.lon * 1e-7)
    eta = ap.last.state.eta_ned
    assert north == pytest.approx(eta[0], abs=0.02) and east == pytest.approx(eta[1], abs=0.02)
    assert msg.relative_alt == pytest.approx(-eta[2] * 1000.0, abs=1.0)
    assert msg.hdg == round(math.degrees(eta[5]) % 360 * 100) % 36000


def test_manual_control_maps_ardusub_sticks(server):
    ap = server.autopilot
    server.handle(wire(dialect.MAVLink_manual_control_message(1, 1000, -500, 1000, 250, 0)), 0.0)
    assert (ap.manual.surge, ap.manual.sway, ap.manual.heave, ap.manual.yaw) == (1.0, -0.5, -1.0, 0.25)  # z 1000: full up
    server.check_timeouts(2.0)  # no stick for over a second: centred (checked before each cycle)
    assert (ap.manual.surge, ap.manual.heave) == (0.0, 0.0)


def test_guided_targets_in_each_local_frame(server):
    ap = server.autopilot
    assert ap.set_mode(Mode.GUIDED)[0]
    eta = np.array(ap.last.state.eta_ned)
    mask = 0b110111111000  # position only
    for frame, offset, expected in (
        (dialect.MAV_FRAME_LOCAL_NED, (3.0, 4.0, 5.0), (3.0, 4.0, 5.0)),
        (dialect.MAV_FRAME_LOCAL_OFFSET_NED, (1.0, 0.0, 1.0), (eta[0] + 1.0, eta[1], eta[2] + 1.0)),
    ):
        msg = dialect.MAVLink_set_position_target_local_ned_message(0, 1, 1, frame, mask, *offset, 0, 0, 0, 0, 0, 0, 0, 0)
        assert server.handle(wire(msg), 0.0) == []
        np.testing.assert_allclose(ap.guided_target[0:3], expected, atol=1e-5)
    msg = dialect.MAVLink_set_position_target_local_ned_message(0, 1, 1, dialect.MAV_FRAME_GLOBAL_INT, mask, 1, 1, 1, 0, 0, 0, 0, 0, 0, 0, 0)
    (warning,) = server.handle(wire(msg), 0.0)
    assert warning.get_type() == "STATUSTEXT" and "frame" in warning.text


def test_esc_telemetry_goes_out_as_ardupilots_esc_telemetry_messages():
    from drivers.can.dronecan_codec import EscTelemetry
    from drivers.mavlink.gcs import esc_telemetry_messages

    telemetry = {i: EscTelemetry(20 + i, i, rpm=(-1) ** i * 1000 * (i + 1), voltage_v=15.8, current_a=0.5 * i, temperature_c=21.4, power_pct=10, error_count=i, t=1.0) for i in range(6)}
    first, second = (wire(m) for m in esc_telemetry_messages(telemetry))
    assert first.get_type() == "ESC_TELEMETRY_1_TO_4" and second.get_type() == "ESC_TELEMETRY_5_TO_8"
    assert list(first.rpm) == [1000, 2000, 3000, 4000]  # magnitudes: the field is unsigned
    assert list(second.rpm) == [5000, 6000, 0, 0]  # ESCs 7 and 8 not there: zeros
    assert list(first.voltage) == [1580] * 4 and list(first.current) == [0, 50, 100, 150]  # cV, cA
    assert list(first.temperature) == [21] * 4 and list(second.count) == [4, 5, 0, 0]
    assert esc_telemetry_messages({}) == []
