"""The MAVLink mission protocol (drivers.mavlink.mission_protocol) driven as a ground station
drives it: every message, both ways, is packed to bytes and parsed back by a fresh
``dialect.MAVLink(None)``, so what is checked is what crosses the wire."""

from __future__ import annotations

import math

import numpy as np
import pytest

from autopilot.errors import ConfigError
from drivers.mavlink import dialect
from drivers.mavlink.hil import Origin
from drivers.mavlink.mission_protocol import MissionError, MissionServer

VEHICLE = (1, 1)
GCS = (255, 190)
ORIGIN = Origin(47.3977, 8.5456, 408.0)
# independent of the code under test: a degree of latitude is 2πR/360 on the WGS-84 equator radius
METRES_PER_DEG = 2.0 * math.pi * 6_378_137.0 / 360.0  # 1e-5 deg ≈ 1.113 m
MISSION = dialect.MAV_MISSION_TYPE_MISSION
FENCE = dialect.MAV_MISSION_TYPE_FENCE
RALLY = dialect.MAV_MISSION_TYPE_RALLY
REL_INT = dialect.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
WAYPOINT = dialect.MAV_CMD_NAV_WAYPOINT


def wire(msg, sender=GCS):
    """``msg`` as the other side sees it: packed by ``sender``'s MAVLink, parsed by a fresh one."""
    data = bytes(msg.pack(dialect.MAVLink(None, *sender)))
    (back,) = dialect.MAVLink(None).parse_buffer(data)
    return back


def exchange(server, msg, now_s=0.0, sender=GCS) -> list:
    return [wire(reply, VEHICLE) for reply in server.handle(wire(msg, sender), now_s)]


def poll(server, now_s) -> list:
    return [wire(reply, VEHICLE) for reply in server.poll(now_s)]


def item(seq, lat_deg=ORIGIN.lat_deg, lon_deg=ORIGIN.lon_deg, alt_m=0.0, *, frame=REL_INT, command=WAYPOINT, params=(0.0, 0.0, 0.0, math.nan)):
    return dialect.MAVLink_mission_item_int_message(
        *VEHICLE, seq, frame, command, 0, 1, *params, round(lat_deg * 1e7), round(lon_deg * 1e7), alt_m, MISSION
    )


def local_item(seq, north_m, east_m, down_m, params=(0.0, 0.0, 0.0, math.nan)):
    return dialect.MAVLink_mission_item_int_message(
        *VEHICLE, seq, dialect.MAV_FRAME_LOCAL_NED, WAYPOINT, 0, 1, *params, round(north_m * 1e4), round(east_m * 1e4), down_m, MISSION
    )


def legacy_item(seq, x, y, z, frame=dialect.MAV_FRAME_GLOBAL_RELATIVE_ALT, params=(0.0, 0.0, 0.0, math.nan)):
    return dialect.MAVLink_mission_item_message(*VEHICLE, seq, frame, WAYPOINT, 0, 1, *params, x, y, z, MISSION)


def count(n, mission_type=MISSION):
    return dialect.MAVLink_mission_count_message(*VEHICLE, n, mission_type)


def home():
    return item(0, frame=dialect.MAV_FRAME_GLOBAL, alt_m=ORIGIN.alt_m)


def mission_a():
    """Home and three waypoints in three frames, with hold, radius and yaw set or defaulted."""
    return [
        home(),
        item(1, ORIGIN.lat_deg + 1e-5, ORIGIN.lon_deg, -12.0, params=(4.0, 0.0, 0.0, 90.0)),
        item(2, ORIGIN.lat_deg, ORIGIN.lon_deg + 1e-5, 403.0, frame=dialect.MAV_FRAME_GLOBAL_INT, params=(0.0, 1.5, 0.0, math.nan)),
        local_item(3, 3.5, -2.25, 7.0, params=(0.0, 0.0, 0.0, -45.0)),
    ]


def upload(server, items, now_s=0.0, sender=GCS, message_count=None):
    """A ground station's upload: answer each request with the item asked for; the last replies."""
    requested = []
    replies = exchange(server, count(len(items) if message_count is None else message_count), now_s, sender)
    while replies and replies[0].get_type() == "MISSION_REQUEST_INT":
        (request,) = replies
        assert (request.target_system, request.target_component) == sender
        requested.append(request.seq)
        replies = exchange(server, items[request.seq], now_s, sender)
    return replies, requested


def download(server, request_type="MISSION_REQUEST_INT", sender=GCS):
    (listing,) = exchange(server, dialect.MAVLink_mission_request_list_message(*VEHICLE, MISSION), sender=sender)
    assert listing.get_type() == "MISSION_COUNT" and (listing.target_system, listing.target_component) == sender
    request = getattr(dialect, f"MAVLink_{request_type.lower()}_message")
    got = []
    for seq in range(listing.count):
        (reply,) = exchange(server, request(*VEHICLE, seq, MISSION), sender=sender)
        assert reply.get_type() == "MISSION_ITEM_INT" and reply.seq == seq
        assert (reply.target_system, reply.target_component) == sender
        got.append(reply)
    assert exchange(server, dialect.MAVLink_mission_ack_message(*VEHICLE, dialect.MAV_MISSION_ACCEPTED, MISSION), sender=sender) == []
    return got


def payload(msg, target=VEHICLE) -> bytes:
    """The packed bytes of ``msg`` as if addressed to ``target`` (addressing differs by direction)."""
    copy = wire(msg)
    copy.target_system, copy.target_component = target
    return bytes(copy.pack(dialect.MAVLink(None, 0, 0)))


def only_ack(replies):
    acks = [r for r in replies if r.get_type() == "MISSION_ACK"]
    assert len(acks) == 1, replies
    assert (acks[0].target_system, acks[0].target_component) == GCS
    return acks[0]


@pytest.fixture
def server():
    return MissionServer(ORIGIN)


@pytest.fixture
def loaded(server):
    replies, _ = upload(server, mission_a())
    assert only_ack(replies).type == dialect.MAV_MISSION_ACCEPTED
    return server


# ------------------------------------------------------------------------------------------
# upload and download


def test_upload_then_download_returns_the_same_bytes(server):
    sent = mission_a()
    replies, requested = upload(server, sent)
    assert requested == [0, 1, 2, 3]  # one request at a time, in order
    assert only_ack(replies).type == dialect.MAV_MISSION_ACCEPTED
    assert server.revision == 1 and server.current_seq == 1 and len(server.items) == 4
    got = download(server)
    assert [payload(g) for g in got] == [payload(s) for s in sent]
    assert got[1].param4 == 90.0 and math.isnan(got[2].param4)  # NaN ("not set") survives the trip
    assert server.counters.as_dict() == {"uploads": 1, "downloads": 1, "rejected": 0, "retries": 0}


def test_waypoints_in_each_frame_against_an_independent_projection(loaded):
    wp1, wp2, wp3 = loaded.waypoints  # item 0 is home: stored, never flown
    assert [w.seq for w in loaded.waypoints] == [1, 2, 3]
    # relative altitude -12 m → 12 m deep; 1e-5 deg north ≈ 1.113 m
    np.testing.assert_allclose(wp1.position_ned_m, (1e-5 * METRES_PER_DEG, 0.0, 12.0), atol=1e-6)
    assert wp1.position_ned_m[0] == pytest.approx(1.1132, abs=1e-3)
    assert wp1.hold_s == 4.0 and wp1.acceptance_radius_m == 0.5 and wp1.yaw_rad == pytest.approx(math.pi / 2)
    # AMSL 403 m over an origin at 408 m → 5 m deep; 1e-5 deg east shrinks by cos(latitude)
    east = 1e-5 * METRES_PER_DEG * math.cos(math.radians(ORIGIN.lat_deg))
    np.testing.assert_allclose(wp2.position_ned_m, (0.0, east, 5.0), atol=1e-6)
    assert wp2.acceptance_radius_m == 1.5 and wp2.yaw_rad is None
    # local NED: x, y in metres × 1e4, z down
    assert wp3.position_ned_m == (3.5, -2.25, 7.0)
    assert wp3.yaw_rad == pytest.approx(-math.pi / 4)


def test_legacy_mission_item_and_mission_request(server):
    lat, lon = ORIGIN.lat_deg + 2e-4, ORIGIN.lon_deg - 1e-4
    sent = [
        legacy_item(0, ORIGIN.lat_deg, ORIGIN.lon_deg, 0.0),
        legacy_item(1, lat, lon, -3.0, params=(1.0, 2.0, 0.0, math.nan)),
        legacy_item(2, 10.25, -4.5, 6.0, frame=dialect.MAV_FRAME_LOCAL_NED),
    ]
    replies, _ = upload(server, sent)
    assert only_ack(replies).type == dialect.MAV_MISSION_ACCEPTED
    got = download(server, "MISSION_REQUEST")
    assert all(g.get_type() == "MISSION_ITEM_INT" for g in got)
    # MISSION_ITEM carries float32 degrees (≈ 0.4 m at this latitude); stored as their degE7
    assert (got[1].x, got[1].y) == (round(float(np.float32(lat)) * 1e7), round(float(np.float32(lon)) * 1e7))
    assert (got[2].x, got[2].y, got[2].z) == (102_500, -45_000, 6.0)
    wp1, wp2 = server.waypoints
    expected_north = (float(np.float32(lat)) - ORIGIN.lat_deg) * METRES_PER_DEG
    assert wp1.position_ned_m[0] == pytest.approx(expected_north, abs=0.02)
    assert wp1.position_ned_m[2] == 3.0 and wp1.hold_s == 1.0 and wp1.acceptance_radius_m == 2.0
    assert wp2.position_ned_m == (10.25, -4.5, 6.0)


def test_an_item_out_of_order_is_asked_for_again(server):
    sent = mission_a()
    (request,) = exchange(server, count(4))
    (request,) = exchange(server, sent[0])
    assert request.seq == 1
    (again,) = exchange(server, sent[2])  # skipped 1
    assert again.get_type() == "MISSION_REQUEST_INT" and again.seq == 1
    (again,) = exchange(server, sent[0])  # a duplicate of the one before
    assert again.seq == 1
    for seq in (1, 2):
        (request,) = exchange(server, sent[seq])
        assert request.seq == seq + 1
    assert only_ack(exchange(server, sent[3])).type == dialect.MAV_MISSION_ACCEPTED
    assert server.counters.retries == 2 and len(server.waypoints) == 3


def test_silence_is_retried_then_cancelled_and_the_old_mission_kept(loaded):
    before, revision = loaded.items, loaded.revision
    new = [home(), item(1, alt_m=-1.0), item(2, alt_m=-2.0)]
    exchange(loaded, count(3), now_s=10.0)
    (request,) = exchange(loaded, new[0], now_s=10.0)
    assert request.seq == 1 and loaded.upload_in_progress
    assert poll(loaded, 10.5) == []  # not late yet
    t = 10.0
    for retry in range(5):
        t += 1.0
        (again,) = poll(loaded, t)
        assert again.get_type() == "MISSION_REQUEST_INT" and again.seq == 1
        assert (again.target_system, again.target_component) == GCS
        assert poll(loaded, t + 0.5) == []  # each retry waits a full timeout
    replies = poll(loaded, t + 1.0)
    assert only_ack(replies).type == dialect.MAV_MISSION_OPERATION_CANCELLED
    assert any(r.get_type() == "STATUSTEXT" for r in replies)
    assert not loaded.upload_in_progress
    assert exchange(loaded, new[1], now_s=t + 2.0) == []  # too late: ignored
    assert loaded.items == before and loaded.revision == revision and len(loaded.waypoints) == 3
    assert loaded.counters.retries == 5 and loaded.counters.rejected == 1
    assert poll(loaded, t + 10.0) == []


def test_a_retry_budget_is_per_item(server):
    sent = mission_a()
    exchange(server, count(4), now_s=0.0)
    t = 0.0
    for seq in range(4):
        for _ in range(5):  # every item late five times: still within budget
            t += 1.0
            (again,) = poll(server, t)
            assert again.seq == seq
        replies = exchange(server, sent[seq], now_s=t)
    assert only_ack(replies).type == dialect.MAV_MISSION_ACCEPTED


@pytest.mark.parametrize(
    "bad, result",
    [
        (item(2, command=dialect.MAV_CMD_NAV_LAND), dialect.MAV_MISSION_UNSUPPORTED),
        (item(2, command=dialect.MAV_CMD_DO_CHANGE_SPEED), dialect.MAV_MISSION_UNSUPPORTED),
        (item(2, frame=dialect.MAV_FRAME_LOCAL_ENU), dialect.MAV_MISSION_UNSUPPORTED_FRAME),
        (item(2, frame=dialect.MAV_FRAME_BODY_FRD), dialect.MAV_MISSION_UNSUPPORTED_FRAME),
        (item(2, lat_deg=90.5), dialect.MAV_MISSION_INVALID),
        (item(2, alt_m=math.nan), dialect.MAV_MISSION_INVALID),
        (legacy_item(2, math.nan, 8.5, 0.0), dialect.MAV_MISSION_INVALID),
        (legacy_item(2, 47.0, math.inf, 0.0), dialect.MAV_MISSION_INVALID),
        (item(2, params=(-1.0, 0.0, 0.0, math.nan)), dialect.MAV_MISSION_INVALID_PARAM1),
        (item(2, params=(0.0, -0.5, 0.0, math.nan)), dialect.MAV_MISSION_INVALID_PARAM2),
    ],
)
def test_an_item_we_cannot_fly_refuses_the_upload_and_keeps_the_old_mission(loaded, bad, result):
    before, waypoints, revision = loaded.items, loaded.waypoints, loaded.revision
    new = [home(), item(1, alt_m=-1.0), bad, item(3, alt_m=-3.0)]
    replies, requested = upload(loaded, new)
    assert requested == [0, 1, 2]  # stopped at the bad item
    assert only_ack(replies).type == result
    assert loaded.items == before and loaded.waypoints == waypoints and loaded.revision == revision
    assert not loaded.upload_in_progress and loaded.counters.rejected == 1
    assert exchange(loaded, new[3]) == []


def test_too_many_items_is_no_space():
    server = MissionServer(ORIGIN, max_items=4)
    replies, requested = upload(server, [], message_count=5)
    assert requested == [] and only_ack(replies).type == dialect.MAV_MISSION_NO_SPACE
    assert not server.upload_in_progress and server.revision == 0
    replies, _ = upload(server, mission_a())  # four fit
    assert only_ack(replies).type == dialect.MAV_MISSION_ACCEPTED


def test_a_count_of_zero_clears(loaded):
    replies, requested = upload(loaded, [])
    assert requested == [] and only_ack(replies).type == dialect.MAV_MISSION_ACCEPTED
    assert loaded.items == () and loaded.waypoints == () and loaded.current_seq == 0 and loaded.revision == 2


def test_home_alone_is_a_mission_without_waypoints(server):
    replies, _ = upload(server, [home()])
    assert only_ack(replies).type == dialect.MAV_MISSION_ACCEPTED
    assert len(server.items) == 1 and server.waypoints == () and server.current_seq == 0


# ------------------------------------------------------------------------------------------
# other operations


def test_fence_and_rally_lists_are_empty_and_their_uploads_unsupported(loaded):
    for kind in (FENCE, RALLY):
        (reply,) = exchange(loaded, dialect.MAVLink_mission_request_list_message(*VEHICLE, kind))
        assert reply.get_type() == "MISSION_COUNT" and reply.count == 0 and reply.mission_type == kind
        assert (reply.target_system, reply.target_component) == GCS
        ack = only_ack(exchange(loaded, count(2, kind)))
        assert ack.type == dialect.MAV_MISSION_UNSUPPORTED and ack.mission_type == kind
        ack = only_ack(exchange(loaded, dialect.MAVLink_mission_request_int_message(*VEHICLE, 0, kind)))
        assert ack.type == dialect.MAV_MISSION_INVALID_SEQUENCE and ack.mission_type == kind
    assert len(loaded.items) == 4 and loaded.revision == 1 and not loaded.upload_in_progress


def test_download_of_a_seq_out_of_range_is_invalid_sequence(loaded):
    ack = only_ack(exchange(loaded, dialect.MAVLink_mission_request_int_message(*VEHICLE, 4, MISSION)))
    assert ack.type == dialect.MAV_MISSION_INVALID_SEQUENCE
    ack = only_ack(exchange(loaded, dialect.MAVLink_mission_request_message(*VEHICLE, 99, MISSION)))
    assert ack.type == dialect.MAV_MISSION_INVALID_SEQUENCE


def test_clear_all(loaded):
    ack = only_ack(exchange(loaded, dialect.MAVLink_mission_clear_all_message(*VEHICLE, MISSION)))
    assert ack.type == dialect.MAV_MISSION_ACCEPTED
    assert loaded.items == () and loaded.waypoints == () and loaded.current_seq == 0 and loaded.revision == 2
    assert download(loaded) == []
    assert loaded.mission_current().total == 65535  # MAVLink's "no mission"


def test_set_current_and_mission_current(loaded):
    (current,) = exchange(loaded, dialect.MAVLink_mission_set_current_message(*VEHICLE, 3))
    assert current.get_type() == "MISSION_CURRENT" and current.seq == 3 and current.total == 3  # home excluded
    assert loaded.current_seq == 3
    for bad in (0, 4, 500):  # home is never flown
        (warning,) = exchange(loaded, dialect.MAVLink_mission_set_current_message(*VEHICLE, bad))
        assert warning.get_type() == "STATUSTEXT" and warning.severity == dialect.MAV_SEVERITY_WARNING
        assert loaded.current_seq == 3
    loaded.set_current(2)
    assert wire(loaded.mission_current(5.0), VEHICLE).seq == 2
    assert wire(loaded.item_reached(2), VEHICLE).seq == 2
    with pytest.raises(MissionError):
        loaded.set_current(0)
    with pytest.raises(ValueError):  # MissionError is a ValueError
        loaded.item_reached(4)


def test_a_new_upload_resets_current_and_bumps_revision(loaded):
    loaded.set_current(3)
    replies, _ = upload(loaded, mission_a()[:3])
    assert only_ack(replies).type == dialect.MAV_MISSION_ACCEPTED
    assert loaded.current_seq == 1 and loaded.revision == 2 and len(loaded.waypoints) == 2


# ------------------------------------------------------------------------------------------
# addressing and recovery


def test_replies_go_to_the_sender_and_other_targets_are_ignored(server):
    other_gcs = (42, 7)
    (request,) = exchange(server, count(2), sender=other_gcs)
    assert (request.target_system, request.target_component) == other_gcs
    server2 = MissionServer(ORIGIN, system_id=3, component_id=1)
    assert exchange(server2, count(2)) == []  # addressed to system 1
    broadcast = dialect.MAVLink_mission_request_list_message(0, 0, MISSION)
    (reply,) = exchange(server2, broadcast)
    assert reply.get_type() == "MISSION_COUNT"
    elsewhere = dialect.MAVLink_mission_request_list_message(3, 154, MISSION)  # another component of system 3
    assert exchange(server2, elsewhere) == []


def test_a_second_ground_station_is_denied_while_one_uploads(server):
    sent = mission_a()
    exchange(server, count(4))
    exchange(server, sent[0])
    other_gcs = (254, 1)
    (ack,) = [r for r in exchange(server, count(2), sender=other_gcs) if r.get_type() == "MISSION_ACK"]
    assert ack.type == dialect.MAV_MISSION_DENIED and (ack.target_system, ack.target_component) == other_gcs
    assert exchange(server, sent[1], sender=other_gcs) == []  # not its upload
    for seq in (1, 2):
        (request,) = exchange(server, sent[seq])
        assert request.seq == seq + 1
    assert only_ack(exchange(server, sent[3])).type == dialect.MAV_MISSION_ACCEPTED


def test_the_last_item_sent_again_after_a_lost_ack_is_acknowledged_again(server):
    sent = mission_a()
    upload(server, sent)
    assert only_ack(exchange(server, sent[3])).type == dialect.MAV_MISSION_ACCEPTED
    assert server.revision == 1 and server.counters.uploads == 1


def test_the_ground_station_can_cancel_its_upload(loaded):
    before = loaded.items
    exchange(loaded, count(3))
    cancel = dialect.MAVLink_mission_ack_message(*VEHICLE, dialect.MAV_MISSION_OPERATION_CANCELLED, MISSION)
    assert exchange(loaded, cancel) == []
    assert not loaded.upload_in_progress and loaded.items == before
    assert exchange(loaded, home()) == []


def test_bad_configuration_is_refused():
    for kwargs in ({"timeout_s": 0.0}, {"timeout_s": math.nan}, {"max_items": 0}, {"system_id": 0}, {"max_retries": -1}):
        with pytest.raises(ConfigError):
            MissionServer(ORIGIN, **kwargs)
