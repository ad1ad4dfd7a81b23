"""The MAVLink parameter protocol (drivers.mavlink.params_protocol) as round trips through
real packing and parsing: every request and every reply is packed to bytes and parsed back
with a fresh ``dialect.MAVLink(None)``, so the float32 of the wire is exercised.

Values are compared with :func:`float32` of the value held: the wire carries float32, and a
value is "the same" when it is the same float32. Most definitions below are float32-exact
(so the comparison is equality with the value itself); ``YAW_KP`` is deliberately not (0.1
and 0.3 are not float32s), to check that a value read and written back changes nothing and
that the maximum, sent as its float32, is accepted.
"""

from __future__ import annotations

import math
import struct

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from autopilot.params import ParamDef, ParamError, Params
from drivers.mavlink import dialect
from drivers.mavlink.params_protocol import ParamServer, float32

PROPERTY = settings(max_examples=100, deadline=None, derandomize=True)
SYSTEM_ID = 1
GCS_SYSTEM_ID, GCS_COMPONENT = 255, 190


def defs() -> list[ParamDef]:
    return [
        ParamDef("YAW_KP", 0.1, 0.0, 0.3),
        ParamDef("DEPTH_MAX", 100.0, 0.0, 300.0, unit="m"),
        ParamDef("THR_COUNT", 6, 1, 16, integer=True),
        ParamDef("TRIM_NEG", -1.25, -5.0, 5.0),
        ParamDef("FAILSAFE_TIMEOUT", 0.5, 0.1, 60.0, unit="s"),  # 16 characters: no NUL on the wire
        ParamDef("LOG_BITMASK", 1_000_000, 0, 2**24, integer=True),  # integers up to 2**24 are float32-exact
    ]


def wire(msg):
    """``msg`` as the other side sees it: packed by one MAVLink object, parsed by a fresh one."""
    data = bytes(msg.pack(dialect.MAVLink(None, GCS_SYSTEM_ID, GCS_COMPONENT)))
    (back,) = dialect.MAVLink(None).parse_buffer(data)
    return back


def exchange(server: ParamServer, msg) -> list:
    return [wire(reply) for reply in server.handle(wire(msg))]


def request_list(target=SYSTEM_ID):
    return dialect.MAVLink_param_request_list_message(target, 1)


def request_read(name: str = "", index: int = -1, target=SYSTEM_ID):
    return dialect.MAVLink_param_request_read_message(target, 1, name.encode(), index)


def param_set(name: str, value: float, target=SYSTEM_ID, param_type=dialect.MAV_PARAM_TYPE_REAL32):
    return dialect.MAVLink_param_set_message(target, 1, name.encode(), value, param_type)


@pytest.fixture
def stored() -> list[str]:
    return []


@pytest.fixture
def server(stored) -> ParamServer:
    return ParamServer(Params(defs()), system_id=SYSTEM_ID, store=stored.append)


def assert_value(msg, params: Params, name: str):
    assert msg.get_type() == "PARAM_VALUE"
    assert msg.param_id == name and isinstance(msg.param_id, str)
    assert msg.param_value == float32(params[name])
    assert msg.param_count == params.count and msg.param_index == params.index(name)
    integer = params.definition(name).integer
    assert msg.param_type == (dialect.MAV_PARAM_TYPE_INT32 if integer else dialect.MAV_PARAM_TYPE_REAL32)


# --- reading ------------------------------------------------------------------------------


def test_request_list_sends_every_parameter_in_order(server):
    replies = exchange(server, request_list())
    assert [m.param_id for m in replies] == list(server.params.names)
    for msg in replies:
        assert_value(msg, server.params, msg.param_id)
    assert replies[0].param_value == float32(0.1) != 0.1  # the wire's float32, not float64
    assert server.counters.requests == 1


def test_request_read_by_name_and_by_index(server):
    for i, name in enumerate(server.params.names):
        (by_name,) = exchange(server, request_read(name))
        (by_index,) = exchange(server, request_read("IGNORED", index=i))  # the index wins when >= 0
        assert_value(by_name, server.params, name)
        assert_value(by_index, server.params, name)
    assert server.counters.requests == 2 * server.params.count and server.counters.unknown == 0


def test_unknown_reads_get_no_reply_and_are_counted(server):
    assert exchange(server, request_read("NOPE")) == []
    assert exchange(server, request_read(index=server.params.count)) == []
    assert server.counters.unknown == 2 and server.counters.requests == 2


def test_integer_parameters_are_sent_as_the_float_of_their_value(server):
    (reply,) = server.handle(wire(request_read("THR_COUNT")))
    assert wire(reply).param_type == dialect.MAV_PARAM_TYPE_INT32
    packet = bytes(reply.pack(dialect.MAVLink(None, SYSTEM_ID, 1)))
    # the payload follows MAVLink 2's 10-byte header; param_value is its first field
    (on_wire,) = struct.unpack_from("<f", packet, dialect.HEADER_LEN_V2)
    assert on_wire == 6.0  # ArduPilot's float-cast convention, not the int's bytes reinterpreted


def test_trailing_nuls_in_param_id_are_stripped(server):
    msg = request_read("DEPTH_MAX")
    msg.param_id = "DEPTH_MAX\x00\x00\x00"  # as a message built by hand may carry it
    (reply,) = server.handle(msg)
    assert reply.param_id == "DEPTH_MAX"
    assert_value(wire(server.param_value("DEPTH_MAX")), server.params, "DEPTH_MAX")


# --- setting ------------------------------------------------------------------------------


NEW_VALUES = {  # float32-exact, so each must come back as itself
    "YAW_KP": 0.25,
    "DEPTH_MAX": 212.5,
    "THR_COUNT": 8.0,
    "TRIM_NEG": -4.75,
    "FAILSAFE_TIMEOUT": 30.0,
    "LOG_BITMASK": 2**24,
}


def test_every_parameter_is_set_and_read_back(server, stored):
    for n, (name, value) in enumerate(NEW_VALUES.items(), start=1):
        (reply,) = exchange(server, param_set(name, value))
        assert reply.param_value == value and server.params[name] == value
        assert_value(reply, server.params, name)
        (read,) = exchange(server, request_read(name))
        assert read.param_value == value
        assert len(stored) == n and stored[-1] == server.params.to_text()
    listed = {m.param_id: m.param_value for m in exchange(server, request_list())}
    assert listed == NEW_VALUES
    assert server.counters.sets_accepted == len(NEW_VALUES) and server.counters.sets_refused == 0


def test_a_set_that_changes_nothing_is_not_stored(server, stored):
    (reply,) = exchange(server, param_set("DEPTH_MAX", 100.0))
    assert reply.param_value == 100.0
    assert stored == [] and server.params.revision == 0 and server.counters.sets_accepted == 1


def test_a_value_read_and_written_back_through_float32_changes_nothing(server, stored):
    (read,) = exchange(server, request_read("YAW_KP"))
    exchange(server, param_set("YAW_KP", read.param_value))  # 0.10000000149... on the wire
    assert server.params["YAW_KP"] == 0.1 and server.params.revision == 0 and stored == []
    (reply,) = exchange(server, param_set("YAW_KP", 0.3))  # the max, which rounds up in float32
    assert server.params["YAW_KP"] == 0.3 and reply.param_value == float32(0.3)
    assert server.counters.sets_refused == 0


@pytest.mark.parametrize(
    ("name", "value", "reason"),
    [
        ("DEPTH_MAX", 300.5, "above max 300"),
        ("DEPTH_MAX", -0.5, "below min 0"),
        ("DEPTH_MAX", math.nan, "finite"),
        ("DEPTH_MAX", math.inf, "finite"),
        ("THR_COUNT", 2.5, "not an integer"),
        ("YAW_KP", 0.30000004, "above max 0.3"),  # the float32 just above 0.3's
    ],
)
def test_refused_sets_echo_the_old_value_and_warn(server, stored, name, value, reason):
    old = server.params[name]
    reply, warning = exchange(server, param_set(name, value))
    assert server.params[name] == old and server.params.revision == 0 and stored == []
    assert_value(reply, server.params, name)
    assert warning.get_type() == "STATUSTEXT" and warning.severity == dialect.MAV_SEVERITY_WARNING
    assert warning.text.startswith(f"{name}: ") and reason in warning.text and len(warning.text) <= 50
    assert server.counters.sets_refused == 1 and server.counters.sets_accepted == 0


def test_unknown_set_only_warns(server, stored):
    (warning,) = exchange(server, param_set("NOPE", 1.0))
    assert warning.get_type() == "STATUSTEXT" and warning.text == "NOPE: no such parameter"
    assert server.counters.unknown == 1 and server.counters.sets_refused == 0 and stored == []


def test_long_warnings_are_cut_to_the_field(server):
    below = 0.09999999403953552  # the float32 just below 0.1's float32
    _, warning = exchange(server, param_set("FAILSAFE_TIMEOUT", below))
    assert warning.text == "FAILSAFE_TIMEOUT: 0.09999999403953552 below min 0."  # 51 cut to 50


# --- addressing ---------------------------------------------------------------------------


def test_other_systems_are_ignored_and_broadcast_is_ours(server):
    assert exchange(server, request_list(target=2)) == []
    assert exchange(server, param_set("DEPTH_MAX", 5.0, target=2)) == []
    assert server.params["DEPTH_MAX"] == 100.0
    assert len(exchange(server, request_list(target=0))) == server.params.count
    assert exchange(server, param_set("DEPTH_MAX", 5.0, target=0))[0].param_value == 5.0
    assert server.counters.as_dict() == {"requests": 1, "sets_accepted": 1, "sets_refused": 0, "unknown": 0}


def test_other_messages_get_no_reply(server):
    heartbeat = dialect.MAVLink_heartbeat_message(dialect.MAV_TYPE_GCS, dialect.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3)
    assert exchange(server, heartbeat) == []
    assert server.counters.as_dict() == {"requests": 0, "sets_accepted": 0, "sets_refused": 0, "unknown": 0}


def test_replies_are_message_objects_and_no_store_is_fine():
    server = ParamServer(Params(defs()))
    (reply,) = server.handle(wire(param_set("DEPTH_MAX", 7.0)))
    assert isinstance(reply, dialect.MAVLink_param_value_message) and server.params["DEPTH_MAX"] == 7.0


def test_ranges_beyond_float32_are_refused_up_front():
    with pytest.raises(ParamError, match="float32"):
        ParamServer(Params([ParamDef("HUGE", 0.0, 0.0, 1e39)]))


# --- properties ---------------------------------------------------------------------------

REAL = [d for d in defs() if not d.integer]


def in_range(d: ParamDef):
    if d.integer:
        return st.integers(int(d.min), int(d.max)).map(float)
    return st.floats(min_value=d.min, max_value=d.max)


def out_of_range(d: ParamDef):
    # what a ground station can send: any float32 (and NaN, inf) that float32 can tell apart
    # from the range; values that round onto a bound are that bound on the wire
    outside = st.floats(width=32).filter(lambda v: v > float32(d.max) or v < float32(d.min))
    return st.one_of(outside, st.sampled_from([math.nan, math.inf, -math.inf]))


@PROPERTY
@given(st.sampled_from(defs()).flatmap(lambda d: st.tuples(st.just(d), in_range(d))))
def test_any_in_range_value_comes_back_within_float32(case):
    d, value = case
    server = ParamServer(Params(defs()))
    (reply,) = exchange(server, param_set(d.name, value))
    (read,) = exchange(server, request_read(d.name))
    assert reply.param_value == read.param_value == float32(value)
    assert float32(server.params[d.name]) == float32(value)
    assert server.counters.sets_accepted == 1


@PROPERTY
@given(st.sampled_from(defs()).flatmap(lambda d: st.tuples(st.just(d), out_of_range(d))))
def test_any_out_of_range_value_is_refused(case):
    d, value = case
    server = ParamServer(Params(defs()))
    reply, warning = exchange(server, param_set(d.name, value))
    assert server.params[d.name] == d.default and server.params.revision == 0
    assert reply.param_value == float32(d.default) and warning.get_type() == "STATUSTEXT"
    assert server.counters.sets_refused == 1
