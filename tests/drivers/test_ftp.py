"""MAVFTP for the parameters (drivers.mavlink.ftp), as ground stations use it.

- The protocol, request by request through real MAVLink 2 packing and parsing: sessions,
  open / read / burst read / terminate / reset, sequence numbers, repeated requests, and the
  NAKs ArduPilot gives for what it does not have.
- The param.pck bytes decoded by MAVProxy's own parser (``MAVProxy.modules.lib.param_ftp``),
  for the autopilot's real table, an ArduSub-sized one and random ones.
- A real ``mavproxy.py`` process against a minimal vehicle on loopback UDP (heartbeat and
  this server, no parameter protocol): MAVProxy says it received the parameters by FTP.
"""

from __future__ import annotations

import os
import re
import shutil
import signal
import socket
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from autopilot.control.base import AXES
from autopilot.control.gains import MatchedDynamics
from autopilot.param_table import autopilot_params
from autopilot.params import ParamDef, Params
from drivers.mavlink import dialect
from drivers.mavlink.ftp import (
    DATA_LENGTH,
    ERR_END_OF_FILE,
    ERR_FAIL,
    ERR_FAIL_ERRNO,
    ERR_FILE_NOT_FOUND,
    ERR_INVALID_DATA_SIZE,
    ERR_NO_SESSIONS_AVAILABLE,
    MAX_SESSIONS,
    OP_ACK,
    OP_BURST_READ_FILE,
    OP_CALC_FILE_CRC32,
    OP_CREATE_DIRECTORY,
    OP_CREATE_FILE,
    OP_LIST_DIRECTORY,
    OP_NAK,
    OP_NONE,
    OP_OPEN_FILE_RO,
    OP_OPEN_FILE_WO,
    OP_READ_FILE,
    OP_REMOVE_DIRECTORY,
    OP_REMOVE_FILE,
    OP_RENAME,
    OP_RESET_SESSIONS,
    OP_TERMINATE_SESSION,
    OP_TRUNCATE_FILE,
    OP_WRITE_FILE,
    PARAM_PATH,
    PCK_MAGIC,
    PCK_MAGIC_WITH_DEFAULTS,
    FtpServer,
    Request,
    ardupilot_crc32,
    encode_payload,
    pack_params,
    param_types,
    unpack_params,
)
from drivers.mavlink.params_protocol import float32

param_ftp = pytest.importorskip("MAVProxy.modules.lib.param_ftp", reason="MAVProxy is not installed")

PROPERTY = settings(max_examples=60, deadline=None, derandomize=True)
SYSTEM_ID, COMPONENT_ID = 1, 1
GCS, GCS_COMPONENT = 255, 230  # MAVProxy's source system and component


class FakeClock:
    def __init__(self):
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def table_defs() -> list[ParamDef]:
    return [
        ParamDef("CTL_LAW", 0, 0, 1, integer=True),
        ParamDef("CTL_WN_X", 0.7, 0.01, 20.0),
        ParamDef("CTL_WN_Y", 0.7, 0.01, 20.0),
        ParamDef("CTL", 2, 0, 3, integer=True),  # a prefix of the name before it
        ParamDef("FAILSAFE_TIMEOUT", 0.5, 0.1, 60.0),  # 16 characters
        ParamDef("TRIM_NEG", -1.25, -5.0, 5.0),
        ParamDef("LOG_BITMASK", 1_000_000, -(2**31), 2**31 - 1, integer=True),
        ParamDef("BIG_INTEGER", 0, 0, 1e10, integer=True),  # beyond int32: sent as a float
    ]


def real_table() -> Params:
    return Params(autopilot_params(("computed-torque", "pd"), AXES, MatchedDynamics(np.full(6, 0.8), np.full(6, 0.9)), manual_max=np.full(6, 40.0)))


def ardusub_sized(n: int = 900) -> Params:
    """A table of ArduSub's size, with its kind of names: groups sharing long prefixes."""
    groups = ("ATC_RAT_RLL_", "ATC_RAT_PIT_", "ATC_RAT_YAW_", "PSC_POSXY_", "EK3_SRC1_", "SERVO", "RC", "INS_", "COMPASS_", "BATT_")
    per_group = -(-n // len(groups))
    defs = []
    for i in range(n):
        name = f"{groups[i // per_group]}{i % per_group}"
        if i % 3 == 0:
            defs.append(ParamDef(name, i % 7, 0, 100, integer=True))
        else:
            defs.append(ParamDef(name, 0.001 * i, -1e4, 1e4))
    return Params(defs)


def wire(msg, system=GCS, component=GCS_COMPONENT):
    """``msg`` as the other side sees it: packed by one MAVLink object, parsed by a fresh one."""
    data = bytes(msg.pack(dialect.MAVLink(None, system, component)))
    (back,) = dialect.MAVLink(None).parse_buffer(data)
    return back


def ftp(opcode, *, seq=0, session=7, size=None, offset=0, data=b"", target=(SYSTEM_ID, COMPONENT_ID)):
    size = len(data) if size is None else size
    payload = encode_payload(seq, session, opcode, size=size, offset=offset, data=data)
    return dialect.MAVLink_file_transfer_protocol_message(0, target[0], target[1], payload)


def exchange(server: FtpServer, msg, *, system=GCS, component=GCS_COMPONENT) -> list:
    """The server's replies to ``msg`` as the ground station receives them."""
    return [wire(r, SYSTEM_ID, COMPONENT_ID) for r in server.handle(wire(msg, system, component))]


def ftp_replies(replies) -> list[Request]:
    return [Request.parse(r.payload) for r in replies if r.get_type() == "FILE_TRANSFER_PROTOCOL"]


def only(server, msg, **kw) -> Request:
    (reply,) = ftp_replies(exchange(server, msg, **kw))
    return reply


def nak_code(reply: Request) -> int:
    assert reply.opcode == OP_NAK, reply
    return reply.payload[0]


def server_for(params=None, **kw) -> FtpServer:
    return FtpServer(params or Params(table_defs()), system_id=SYSTEM_ID, component_id=COMPONENT_ID, **kw)


def open_param(server, *, seq=0, session=7, path=PARAM_PATH, **kw) -> Request:
    return only(server, ftp(OP_OPEN_FILE_RO, seq=seq, session=session, data=path.encode()), **kw)


def download(server: FtpServer, *, session=7, path=PARAM_PATH, size=DATA_LENGTH, max_bursts=200) -> tuple[bytes, list[Request]]:
    """Open and burst-read the whole file as MAVProxy does; the bytes and every reply."""
    opened = open_param(server, session=session, path=path)
    assert opened.opcode == OP_ACK, opened
    seq, offset, got, seen = 1, 0, bytearray(), [opened]
    for _ in range(max_bursts):
        replies = ftp_replies(exchange(server, ftp(OP_BURST_READ_FILE, seq=seq, session=session, size=size, offset=offset)))
        seen += replies
        seq += 1
        for r in replies:
            if r.opcode == OP_ACK:
                assert r.offset == len(got)
                got += r.payload
        last = replies[-1]
        if last.opcode == OP_NAK:
            assert last.payload[0] == ERR_END_OF_FILE
            return bytes(got), seen
        assert last.burst_complete
        offset = last.offset + last.size
    raise AssertionError("no EOF within max_bursts")


# --- sessions, reads and sequence numbers ---------------------------------------------------


def test_open_acks_with_the_exact_size_and_answers_the_requester():
    server = server_for()
    replies = exchange(server, ftp(OP_OPEN_FILE_RO, seq=41, session=9, data=PARAM_PATH.encode()))
    (reply,) = replies
    assert (reply.target_system, reply.target_component) == (GCS, GCS_COMPONENT)
    ack = Request.parse(reply.payload)
    assert (ack.opcode, ack.req_opcode, ack.seq, ack.session, ack.size) == (OP_ACK, OP_OPEN_FILE_RO, 42, 9, 4)
    assert struct.unpack("<I", ack.payload)[0] == len(pack_params(server.params))
    assert server.counters.downloads == 1 and server.open_sessions() == 1


def test_opening_the_parameter_file_sends_the_banner_first_as_ardupilot_does():
    banner = [dialect.MAVLink_statustext_message(dialect.MAV_SEVERITY_INFO, b"ArduSub V4.1.0 (auvbridge)")]
    server = server_for(banner=lambda: banner)
    replies = exchange(server, ftp(OP_OPEN_FILE_RO, data=PARAM_PATH.encode()))
    assert [r.get_type() for r in replies] == ["STATUSTEXT", "FILE_TRANSFER_PROTOCOL"]
    assert replies[0].text == "ArduSub V4.1.0 (auvbridge)"
    assert [r.get_type() for r in exchange(server, ftp(OP_OPEN_FILE_RO, seq=1, session=8, data=b"/nope"))] == ["FILE_TRANSFER_PROTOCOL"]


def test_a_burst_read_sends_the_file_with_consecutive_sequence_numbers_then_eof():
    server = server_for(ardusub_sized(300))
    expected = pack_params(server.params)
    assert len(expected) > 3 * DATA_LENGTH
    open_param(server)
    replies = ftp_replies(exchange(server, ftp(OP_BURST_READ_FILE, seq=1, size=DATA_LENGTH)))
    acks, eof = replies[:-1], replies[-1]
    assert [r.seq for r in replies] == list(range(2, 2 + len(replies)))
    assert all(r.req_opcode == OP_BURST_READ_FILE and r.session == 7 for r in replies)
    assert [r.offset for r in acks] == list(range(0, len(expected), DATA_LENGTH))
    assert b"".join(r.payload for r in acks) == expected
    assert [r.burst_complete for r in acks] == [0] * (len(acks) - 1) + [1]  # the short last packet ends it
    assert 0 < acks[-1].size < DATA_LENGTH
    assert (eof.opcode, eof.payload[0], eof.offset) == (OP_NAK, ERR_END_OF_FILE, len(expected))
    assert server.counters.bytes_sent == len(expected)


def test_bursts_are_bounded_and_continue_where_the_client_asks():
    server = server_for(ardusub_sized(300), burst_packets=3)
    got, seen = download(server, size=50)
    assert got == pack_params(server.params)
    bursts = [r for r in seen if r.burst_complete and r.opcode == OP_ACK]
    assert len(bursts) >= len(got) // 150  # three packets of 50 bytes a burst
    assert all(r.size <= 50 for r in seen if r.req_opcode == OP_BURST_READ_FILE and r.opcode == OP_ACK)


def test_file_of_a_whole_number_of_blocks_ends_with_a_full_packet_then_eof():
    params = Params([ParamDef("A" * 16, 0.5, 0, 1)])  # 6 + 2 + 16 + 4 = 28 bytes
    server = server_for(params)
    open_param(server)
    replies = ftp_replies(exchange(server, ftp(OP_BURST_READ_FILE, seq=1, size=14)))
    assert [(r.opcode, r.offset, r.size, r.burst_complete) for r in replies[:2]] == [(OP_ACK, 0, 14, 0), (OP_ACK, 14, 14, 0)]
    assert (replies[2].opcode, replies[2].payload[0], replies[2].offset, replies[2].seq) == (OP_NAK, ERR_END_OF_FILE, 28, 4)


def test_read_file_fills_a_gap_and_says_eof_past_the_end():
    server = server_for()
    data = pack_params(server.params)
    open_param(server)
    part = only(server, ftp(OP_READ_FILE, seq=1, size=20, offset=10))
    assert (part.opcode, part.offset, part.payload, part.seq) == (OP_ACK, 10, data[10:30], 2)
    tail = only(server, ftp(OP_READ_FILE, seq=2, size=DATA_LENGTH, offset=len(data) - 5))
    assert tail.payload == data[-5:]
    assert nak_code(only(server, ftp(OP_READ_FILE, seq=3, size=DATA_LENGTH, offset=len(data)))) == ERR_END_OF_FILE
    assert nak_code(only(server, ftp(OP_BURST_READ_FILE, seq=4, size=DATA_LENGTH, offset=len(data) + 100))) == ERR_END_OF_FILE


def test_the_download_is_a_snapshot_taken_at_open():
    server = server_for()
    open_param(server)
    before = pack_params(server.params)
    server.params.set("CTL_WN_X", 3.0)
    got = b"".join(r.payload for r in ftp_replies(exchange(server, ftp(OP_BURST_READ_FILE, seq=1, size=DATA_LENGTH))) if r.opcode == OP_ACK)
    assert got == before
    only(server, ftp(OP_TERMINATE_SESSION, seq=2))
    again, _ = download(server, session=8)
    assert dict((n, v) for n, v, _ in unpack_params(again)[0])["CTL_WN_X"] == pytest.approx(3.0)


def test_terminate_closes_the_file_and_reads_then_find_nothing():
    server = server_for()
    open_param(server)
    ack = only(server, ftp(OP_TERMINATE_SESSION, seq=1))
    assert (ack.opcode, ack.req_opcode, ack.seq) == (OP_ACK, OP_TERMINATE_SESSION, 2)
    assert server.open_sessions() == 0
    assert nak_code(only(server, ftp(OP_BURST_READ_FILE, seq=2, size=DATA_LENGTH))) == ERR_FILE_NOT_FOUND
    assert nak_code(only(server, ftp(OP_READ_FILE, seq=3, size=DATA_LENGTH))) == ERR_FILE_NOT_FOUND
    assert open_param(server, seq=4).opcode == OP_ACK  # the session may open a file again


def test_reset_sessions_closes_that_ground_stations_sessions_only():
    server = server_for()
    open_param(server, session=1)
    open_param(server, session=2)
    open_param(server, session=3, system=200, component=190)  # another ground station
    assert server.open_sessions() == 3
    ack = only(server, ftp(OP_RESET_SESSIONS, seq=5, session=0))
    assert (ack.opcode, ack.req_opcode, ack.seq) == (OP_ACK, OP_RESET_SESSIONS, 6)
    assert server.open_sessions() == 1
    assert nak_code(only(server, ftp(OP_BURST_READ_FILE, seq=6, session=1, size=DATA_LENGTH))) == ERR_FILE_NOT_FOUND
    other = ftp_replies(exchange(server, ftp(OP_BURST_READ_FILE, seq=1, session=3, size=DATA_LENGTH), system=200, component=190))
    assert other[0].opcode == OP_ACK


def test_a_repeated_request_gets_the_same_reply_and_a_new_open_is_refused():
    server = server_for()
    first = open_param(server, seq=10)
    again = open_param(server, seq=10)  # the ACK was lost: the client sends the same request
    assert again == first and server.counters.repeats == 1
    assert nak_code(open_param(server, seq=11)) == ERR_FAIL  # a second open on an open session
    burst = ftp(OP_BURST_READ_FILE, seq=12, size=DATA_LENGTH)
    assert ftp_replies(exchange(server, burst)) == ftp_replies(exchange(server, burst))


def test_sessions_are_per_ground_station_and_limited():
    clock = FakeClock()
    server = server_for(clock=clock)
    for session in range(MAX_SESSIONS):
        assert open_param(server, session=session).opcode == OP_ACK
    busy = open_param(server, session=99)
    assert (nak_code(busy), busy.session, busy.seq) == (ERR_NO_SESSIONS_AVAILABLE, 99, 1)
    clock.t += 3.5  # the least recently used one has been idle past ArduPilot's 3 s: taken over
    assert open_param(server, session=99).opcode == OP_ACK
    assert server.open_sessions() == MAX_SESSIONS


def test_idle_sessions_are_closed_after_twenty_seconds():
    clock = FakeClock()
    server = server_for(clock=clock)
    open_param(server)
    clock.t += 21.0
    only(server, ftp(OP_NONE, seq=0, session=50))  # any request lets the server sweep
    assert server.open_sessions() == 0
    assert nak_code(only(server, ftp(OP_BURST_READ_FILE, seq=1, size=DATA_LENGTH))) == ERR_FILE_NOT_FOUND


def test_sequence_numbers_wrap_at_sixteen_bits():
    server = server_for()
    assert open_param(server, seq=0xFFFF).seq == 0
    replies = ftp_replies(exchange(server, ftp(OP_BURST_READ_FILE, seq=0xFFFE, size=DATA_LENGTH)))
    assert [r.seq for r in replies] == [(0xFFFF + i) & 0xFFFF for i in range(len(replies))]


def test_query_options_as_ardupilot_reads_them():
    params = Params(table_defs())
    params.set("CTL_WN_Y", 2.0)
    server = server_for(params)
    data, _ = download(server, path=PARAM_PATH + "?withdefaults=1")
    entries, defaults, total = unpack_params(data)
    assert struct.unpack_from("<H", data)[0] == PCK_MAGIC_WITH_DEFAULTS
    assert defaults["CTL_WN_Y"] == pytest.approx(0.7) and defaults["CTL_LAW"] == 0
    only(server, ftp(OP_TERMINATE_SESSION, seq=99))
    data, _ = download(server, session=8, path="/" + PARAM_PATH + "?start=2&count=3")
    entries, defaults, total = unpack_params(data)
    assert [e[0] for e in entries] == list(params.names[2:5]) and total == params.count and defaults is None
    for bad in ("?withdefaults=2", "?start=65535", f"?start={params.count}"):
        refused = open_param(server, session=9, path=PARAM_PATH + bad)
        assert (nak_code(refused), refused.payload[1]) == (ERR_FAIL_ERRNO, 22), bad


def test_crc32_of_the_parameter_file_is_ardupilots():
    def crc_bitwise(data: bytes) -> int:  # ArduPilot's crc_crc32: reflected 0xEDB88320, seed 0, no final xor
        crc = 0
        for byte in data:
            crc ^= byte
            for _ in range(8):
                crc = (crc >> 1) ^ (0xEDB88320 if crc & 1 else 0)
        return crc

    assert ardupilot_crc32(b"123456789") == crc_bitwise(b"123456789")
    server = server_for()
    reply = only(server, ftp(OP_CALC_FILE_CRC32, data=PARAM_PATH.encode()))
    assert reply.opcode == OP_ACK and struct.unpack("<I", reply.payload)[0] == crc_bitwise(pack_params(server.params))


# --- what we do not have --------------------------------------------------------------------


@pytest.mark.parametrize(
    "opcode, path",
    [
        (OP_OPEN_FILE_RO, "@PARAM/param.parm"),
        (OP_OPEN_FILE_RO, "@SYS/threads.txt"),
        (OP_OPEN_FILE_RO, "/APM/LOGS/00000001.BIN"),
        (OP_OPEN_FILE_RO, "@PARAM/param.pckx"),
        (OP_LIST_DIRECTORY, "/"),
        (OP_LIST_DIRECTORY, "@PARAM"),
        (OP_CALC_FILE_CRC32, "/APM/foo"),
        (OP_CREATE_FILE, "/foo.txt"),
        (OP_OPEN_FILE_WO, "/foo.txt"),
        (OP_REMOVE_FILE, "/foo.txt"),
        (OP_CREATE_DIRECTORY, "/logs"),
        (OP_REMOVE_DIRECTORY, "/logs"),
        (OP_RENAME, "/a\x00/b"),
    ],
)
def test_paths_we_do_not_have_are_file_not_found(opcode, path):
    server = server_for()
    reply = only(server, ftp(opcode, seq=3, data=path.encode()))
    assert (nak_code(reply), reply.req_opcode, reply.seq, reply.size) == (ERR_FILE_NOT_FOUND, opcode, 4, 1)


@pytest.mark.parametrize("opcode", [OP_CREATE_FILE, OP_OPEN_FILE_WO, OP_REMOVE_FILE])
def test_the_parameter_file_is_not_written_here(opcode):
    assert nak_code(only(server_for(), ftp(opcode, data=PARAM_PATH.encode()))) == ERR_FAIL


@pytest.mark.parametrize("opcode", [OP_TRUNCATE_FILE, 16, 17, 100, 127, 200])
def test_unsupported_opcodes_get_ardupilots_fail_and_a_debug_text(opcode):
    server = server_for()
    replies = exchange(server, ftp(opcode, seq=8, data=b"/x"))
    text, nak = replies
    assert text.get_type() == "STATUSTEXT" and text.severity == dialect.MAV_SEVERITY_DEBUG
    assert text.text == f"Unsupported FTP: {opcode}"
    reply = Request.parse(nak.payload)
    assert (nak_code(reply), reply.req_opcode, reply.seq) == (ERR_FAIL, opcode, 9)
    assert server.counters.unsupported == 1


def test_malformed_requests_are_invalid_data_size():
    server = server_for()
    assert nak_code(only(server, ftp(OP_OPEN_FILE_RO, data=PARAM_PATH.encode(), size=5))) == ERR_INVALID_DATA_SIZE
    assert nak_code(only(server, ftp(OP_OPEN_FILE_RO, data=b"", size=0))) == ERR_INVALID_DATA_SIZE
    assert nak_code(only(server, ftp(OP_READ_FILE, size=240))) == ERR_INVALID_DATA_SIZE
    # a name with its NUL counted in size is accepted, as ArduPilot accepts it
    assert open_param(server, path=PARAM_PATH + "\x00").opcode == OP_ACK


def test_a_write_without_a_file_open_for_writing():
    server = server_for()
    assert nak_code(only(server, ftp(OP_WRITE_FILE, data=b"abc"))) == ERR_FILE_NOT_FOUND
    open_param(server, seq=1)
    assert nak_code(only(server, ftp(OP_WRITE_FILE, seq=2, data=b"abc"))) == ERR_FAIL


def test_only_ftp_addressed_to_us_is_answered():
    server = server_for()
    assert server.handle(wire(dialect.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3))) == []
    assert exchange(server, ftp(OP_OPEN_FILE_RO, data=PARAM_PATH.encode(), target=(2, 1))) == []
    assert exchange(server, ftp(OP_OPEN_FILE_RO, data=PARAM_PATH.encode(), target=(1, 154))) == []
    assert exchange(server, ftp(OP_ACK)) == [] and exchange(server, ftp(OP_NAK)) == []
    assert only(server, ftp(OP_OPEN_FILE_RO, data=PARAM_PATH.encode(), target=(0, 0))).opcode == OP_ACK
    assert server.counters.requests == 1


@PROPERTY
@given(
    requests=st.lists(
        st.tuples(
            st.sampled_from(list(range(0, 18)) + [128, 129, 200, 255]),
            st.integers(0, 0xFFFF),
            st.integers(0, 3),
            st.integers(0, 255),
            st.sampled_from([0, 1, 238, 239, 10_000, 2**32 - 1]),
            st.one_of(st.binary(max_size=DATA_LENGTH), st.sampled_from([PARAM_PATH.encode(), b"/" + PARAM_PATH.encode() + b"?start=1\xb2&count=2"])),
        ),
        min_size=1,
        max_size=30,
    )
)
def test_any_request_gets_well_formed_replies_and_never_raises(requests):
    clock = FakeClock()
    server = server_for(clock=clock)
    for opcode, seq, session, size, offset, data in requests:
        clock.t += 0.5
        payload = encode_payload(seq, session, opcode, size=size, offset=offset, data=data)
        msg = dialect.MAVLink_file_transfer_protocol_message(0, SYSTEM_ID, COMPONENT_ID, payload)
        replies = ftp_replies(exchange(server, msg))
        if opcode in (OP_ACK, OP_NAK):
            assert replies == []
            continue
        assert replies, opcode
        assert [r.seq for r in replies] == [(seq + 1 + i) & 0xFFFF for i in range(len(replies))]
        for r in replies:
            assert r.opcode in (OP_ACK, OP_NAK) and r.req_opcode == opcode and r.session == session
            assert r.size <= DATA_LENGTH and (r.opcode == OP_ACK or r.size in (1, 2))


# --- the file format, checked by MAVProxy's parser ------------------------------------------


def mavproxy_decode(data: bytes):
    decoded = param_ftp.ftp_param_decode(data)
    assert decoded is not None, "MAVProxy refused the file"
    return decoded


def expected_value(params: Params, name: str, ptype: int) -> float:
    value = params[name]
    return int(value) if ptype == 3 else float32(value)


def assert_mavproxy_reads(params: Params, data: bytes, *, with_defaults: bool) -> None:
    decoded = mavproxy_decode(data)
    types = dict(zip(params.names, param_types(params)))
    assert [n.decode() for n, _, _ in decoded.params] == list(params.names)
    for name, value, ptype in decoded.params:
        name = name.decode()
        assert ptype == types[name]
        assert value == expected_value(params, name, ptype), name
    if with_defaults:
        for name, value, ptype in decoded.defaults:
            default = params.definition(name.decode()).default
            assert value == (int(default) if ptype == 3 else float32(default))
    else:
        assert decoded.defaults is None


@pytest.mark.parametrize("with_defaults", [False, True])
def test_mavproxy_reads_the_autopilots_real_table(with_defaults):
    params = real_table()
    params.set("WP_SPEED", 0.8)
    params.set("FENCE_ACTION", 1)
    data, _ = download(server_for(params), path=PARAM_PATH + ("?withdefaults=1" if with_defaults else ""))
    assert struct.unpack_from("<HHH", data) == (PCK_MAGIC_WITH_DEFAULTS if with_defaults else PCK_MAGIC, params.count, params.count)
    assert_mavproxy_reads(params, data, with_defaults=with_defaults)


def test_mavproxy_reads_an_ardusub_sized_table_with_integer_and_large_values():
    params = ardusub_sized(900)
    for i, name in enumerate(params.names[::7]):
        d = params.definition(name)
        params.set(name, d.max if i % 2 else d.min)
    server = server_for(params)
    data, _ = download(server, path=PARAM_PATH + "?withdefaults=1")
    assert len(data) < 12 * params.count  # the prefix compression works (ArduPilot estimates 12 a parameter)
    assert_mavproxy_reads(params, data, with_defaults=True)
    assert_mavproxy_reads(Params(table_defs()), pack_params(Params(table_defs())), with_defaults=False)


NAMES = st.text(alphabet="ABCDEFGHIJKLMNOPQRSTUVWXYZ0123456789_", min_size=0, max_size=15).map(lambda s: "P" + s)


@st.composite
def tables(draw):
    names = draw(st.lists(NAMES, min_size=1, max_size=80, unique=True))
    if draw(st.booleans()):
        names.sort()  # neighbours share prefixes, as in ArduPilot's tables
    defs = []
    for name in names:
        if draw(st.booleans()):
            low = draw(st.integers(-(2**31), 2**31 - 2))
            high = draw(st.integers(low, 2**31 - 1))
            defs.append(ParamDef(name, draw(st.integers(low, high)), low, high, integer=True))
        else:
            value = draw(st.floats(-1e30, 1e30, allow_nan=False))
            defs.append(ParamDef(name, value, -1e30, 1e30))
    params = Params(defs)
    for name in names:
        if draw(st.booleans()):
            d = params.definition(name)
            params.set(name, draw(st.integers(int(d.min), int(d.max))) if d.integer else draw(st.floats(d.min, d.max)))
    return params


@PROPERTY
@given(params=tables(), with_defaults=st.booleans(), block=st.sampled_from([DATA_LENGTH, 17, 64]))
def test_mavproxy_reads_any_table_and_no_value_straddles_a_block(params, with_defaults, block):
    data = pack_params(params, with_defaults=with_defaults, block=block)
    assert_mavproxy_reads(params, data, with_defaults=with_defaults)
    # the padding: each entry's last value starts in the block where it ends
    entries, _, _ = unpack_params(data)
    pos = 6
    for name, _, ptype in entries:
        while data[pos] == 0:
            pos += 1
        size = 4
        has_default = with_defaults and data[pos] >> 4
        common = data[pos + 1] & 0x0F
        end = pos + 2 + (len(name) - common) + size * (2 if has_default else 1)
        assert (end - size) // block == (end - 1) // block, (name, end)
        pos = end
    assert pos == len(data)


# --- a real MAVProxy against a minimal vehicle over UDP --------------------------------------


def _mavproxy_script() -> Path | None:
    beside = Path(sys.executable).parent / "mavproxy.py"
    if beside.exists():
        return beside
    found = shutil.which("mavproxy.py")
    return Path(found) if found else None


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


class MinimalVehicle:
    """An ArduSub heartbeat (1 Hz) and the FTP server, sending to ``endpoint`` as the pilot's
    ``--gcs udpout:`` does, served by a thread; it records when each FTP request arrived."""

    def __init__(self, params: Params, endpoint: str):
        from drivers.mavlink.link import UdpLink

        self.link = UdpLink(endpoint, system_id=SYSTEM_ID, component_id=COMPONENT_ID)
        self.server = FtpServer(params, system_id=SYSTEM_ID, component_id=COMPONENT_ID)
        self.requests: list[tuple[float, Request]] = []
        self.other: dict[str, int] = {}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="minimal-vehicle", daemon=True)

    def start(self) -> None:
        self._thread.start()

    def _run(self) -> None:
        next_heartbeat = 0.0
        deadline = time.monotonic() + 120.0  # bounded even if the test forgets to stop it
        while not self._stop.is_set() and time.monotonic() < deadline:
            now = time.monotonic()
            if now >= next_heartbeat:
                self.link.send(dialect.MAVLink_heartbeat_message(
                    dialect.MAV_TYPE_SUBMARINE, dialect.MAV_AUTOPILOT_ARDUPILOTMEGA, dialect.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 19, dialect.MAV_STATE_STANDBY, 3
                ))
                next_heartbeat = now + 1.0
            for msg in self.link.recv(0.02):
                kind = msg.get_type()
                if kind != "FILE_TRANSFER_PROTOCOL":
                    self.other[kind] = self.other.get(kind, 0) + 1
                    continue
                self.requests.append((time.monotonic(), Request.parse(msg.payload)))
                replies = self.server.handle(msg)
                for i in range(0, len(replies), 4):  # a few packets a datagram, as a UDP link may carry them
                    self.link.send_many(replies[i : i + 4])

    def sessions(self) -> dict[int, list[tuple[float, int]]]:
        """(time, opcode) of each request, by FTP session."""
        out: dict[int, list[tuple[float, int]]] = {}
        for t, r in self.requests:
            out.setdefault(r.session, []).append((t, r.opcode))
        return out

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5.0)
        self.link.close()


@pytest.mark.timing
@pytest.mark.skipif(_mavproxy_script() is None, reason="mavproxy.py is not installed")
@pytest.mark.parametrize("table", ["autopilot", "ardusub-sized"])
def test_mavproxy_downloads_the_parameters_by_ftp(tmp_path, table):
    """MAVProxy as a user starts it (``--master=udpin:``, the pilot sending with ``--gcs
    udpout:``); its output says it received every parameter by FTP, and the download itself
    (a session's OpenFileRO to its TerminateSession, as the vehicle sees them) is well under
    a second. MAVProxy may run two downloads (one for the vehicle id it assumes before the
    first heartbeat, one after): the first to finish is timed."""
    params = real_table() if table == "autopilot" else ardusub_sized(900)
    changed = "WP_SPEED" if table == "autopilot" else params.names[-1]
    params.set(changed, 0.8)
    port = _free_udp_port()
    vehicle = MinimalVehicle(params, f"udpout:127.0.0.1:{port}")
    argv = [sys.executable, str(_mavproxy_script()), f"--master=udpin:127.0.0.1:{port}", "--non-interactive"]
    env = dict(os.environ, HOME=str(tmp_path), PYTHONUNBUFFERED="1")
    proc = subprocess.Popen(argv, cwd=tmp_path, env=env, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, start_new_session=True)
    lines: list[tuple[float, str]] = []
    reader = threading.Thread(target=lambda: lines.extend((time.monotonic(), line) for line in iter(proc.stdout.readline, "")), daemon=True)
    reader.start()
    vehicle.start()
    try:
        received = None
        deadline = time.monotonic() + 60.0  # MAVProxy's start-up on a loaded machine, then the download
        while time.monotonic() < deadline and received is None:
            received = next((t, m) for t, line in list(lines) if (m := re.search(r"Received (\d+) parameters \(ftp\)", line))) if any("parameters (ftp)" in line for _, line in list(lines)) else None
            if proc.poll() is not None:
                break
            time.sleep(0.05)
        output = "".join(line for _, line in lines)
        assert received, f"MAVProxy did not report an FTP parameter download:\n{output[-3000:]}"
        received_at, found = received
        assert int(found.group(1)) == params.count
        # MAVProxy prints the count as the last burst arrives and terminates the session after
        # it: wait for that datagram (bounded), rather than expect it before the print
        deadline = time.monotonic() + 10.0
        while True:
            finished = [(events[-1][0] - events[0][0], events) for events in vehicle.sessions().values() if events[-1][1] == OP_TERMINATE_SESSION]
            if finished or time.monotonic() > deadline:
                break
            time.sleep(0.02)
        assert finished, vehicle.sessions()
        download_s, events = min(finished, key=lambda f: f[1][-1][0])
        detected_at = next(t for t, line in lines if "Detected vehicle" in line)
        print(
            f"MAVProxy FTP parameter download: {params.count} parameters, {download_s * 1e3:.1f} ms open to terminate, "
            f"'Received {params.count} parameters (ftp)' printed {(received_at - events[0][0]) * 1e3:.1f} ms after the open "
            f"({received_at - detected_at:.2f} s after 'Detected vehicle': MAVProxy checks its parameters at 1 Hz)"
        )
        assert [op for _, op in events] == [OP_OPEN_FILE_RO, OP_BURST_READ_FILE, OP_TERMINATE_SESSION], events  # no retry, no gap
        assert download_s < 1.0, events  # tens of ms in practice; see benchmarks/ftp.py
        assert "PARAM_REQUEST_LIST" not in vehicle.other  # no fallback to the parameter protocol
        # what MAVProxy saved from the download (mav.parm in its working directory) holds our values
        saved = next(tmp_path.rglob("mav*.parm"), None)
        if saved is not None:
            assert re.search(rf"^{changed}\s+0\.8", saved.read_text(), re.M), saved.read_text()[:500]
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
            try:
                proc.wait(timeout=5.0)
            except subprocess.TimeoutExpired:
                pass
        try:
            os.killpg(proc.pid, signal.SIGKILL)  # the group we started (MAVProxy's logger child)
        except ProcessLookupError:
            pass
        proc.wait(timeout=5.0)
        reader.join(timeout=2.0)
        vehicle.stop()
