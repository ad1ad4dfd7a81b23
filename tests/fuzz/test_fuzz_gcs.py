"""Property-based fuzzing of the ground-station dispatcher (and the parameter and mission
servers behind it): any message of the dialect with edge values (NaN, ±inf, type limits,
non-UTF-8 names) is handled without raising, within its time budget, and every reply packs."""

from __future__ import annotations

import math

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from drivers.mavlink.protocol import dialect
from fuzz.targets import feed_timed, gcs_server, target

#: derandomized: the same inputs on every run, no example database; the deadline is loose
#: (the first input pays for imports), each input's own time is asserted by feed_timed
FUZZ = settings(derandomize=True, database=None, deadline=1000, suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])

#: kinds the servers drop without a reply or a counter, by design: heartbeats of other
#: vehicle types, stream-rate requests, the closing MISSION_ACK of a download, mission
#: messages for another component or outside an upload, PARAM_EXT_* and other PARAM_/MISSION_
#: kinds the sub-servers do not speak (reported by ``make fuzz``)
SILENT_BY_DESIGN_PREFIXES = ("HEARTBEAT", "REQUEST_DATA_STREAM", "MISSION_", "PARAM_")

GCS = dialect.MAVLink(None, srcSystem=255, srcComponent=190)


@pytest.fixture(scope="module")
def fuzz_state():
    t = target("mavlink.GroundStationServer.handle")
    return t, t.setup()


@settings(FUZZ, max_examples=1000)
@given(rng=st.randoms(use_true_random=False))
def test_gcs_never_raises_and_its_replies_pack(fuzz_state, rng):
    t, state = fuzz_state
    msg = t.generate(rng, state)
    outcome = feed_timed(t, state, msg)
    if outcome == "uncounted":
        assert msg.get_type().startswith(SILENT_BY_DESIGN_PREFIXES), f"{msg.get_type()} dropped without a counter"


def _wire(msg):
    return dialect.MAVLink(None).parse_char(msg.pack(GCS))


NAN, INF = math.nan, math.inf


@pytest.mark.parametrize(
    "command, param1, param2, accepted",
    [
        (dialect.MAV_CMD_COMPONENT_ARM_DISARM, 1.0, NAN, True),  # int(NaN) raised; NaN is not the force magic
        (dialect.MAV_CMD_COMPONENT_ARM_DISARM, 1.0, INF, True),
        (dialect.MAV_CMD_DO_SET_MODE, NAN, 19.0, False),
        (dialect.MAV_CMD_DO_SET_MODE, -INF, 19.0, False),
        (dialect.MAV_CMD_REQUEST_MESSAGE, NAN, 0.0, False),
        (dialect.MAV_CMD_SET_MESSAGE_INTERVAL, INF, 1e5, False),
        (dialect.MAV_CMD_SET_MESSAGE_INTERVAL, float(dialect.MAVLINK_MSG_ID_ATTITUDE), NAN, False),
    ],
)
def test_non_finite_command_parameters_are_answered_not_raised(command, param1, param2, accepted):
    server = gcs_server()
    replies = server.handle(_wire(dialect.MAVLink_command_long_message(1, 1, command, 0, param1, param2, 0, 0, 0, 0, 0)), 0.0)
    acks = [r for r in replies if r.get_type() == "COMMAND_ACK"]
    assert len(acks) == 1 and (acks[0].result == dialect.MAV_RESULT_ACCEPTED) == accepted
    assert not any(math.isnan(rate) for rate in server.rates_hz.values())  # a NaN interval would stop a stream for good


def test_reposition_with_nan_flags_is_handled():
    server = gcs_server()
    msg = dialect.MAVLink_command_int_message(1, 1, dialect.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, dialect.MAV_CMD_DO_REPOSITION, 0, 0,
                                              -1.0, NAN, 0.0, NAN, int(63.44e7), int(10.4e7), -5.0)
    (ack, *_rest) = server.handle(_wire(msg), 0.0)
    assert ack.get_type() == "COMMAND_ACK"


def test_guided_mission_item_is_acked():
    """MISSION_ITEM_INT with current = 2 built its MISSION_ACK with an argument pymavlink
    2.4.50 does not take, and raised TypeError."""
    server = gcs_server()
    item = dialect.MAVLink_mission_item_int_message(1, 1, 0, dialect.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, dialect.MAV_CMD_NAV_WAYPOINT,
                                                    2, 1, 0, 0, 0, NAN, int(63.44e7), int(10.4e7), -5.0)
    replies = server.handle(_wire(item), 0.0)
    assert replies[0].get_type() == "MISSION_ACK"
    for reply in replies:
        reply.pack(GCS)
