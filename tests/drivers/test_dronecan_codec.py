"""DroneCAN on our frames, checked against what does not share our code: the ``dronecan``
package's own receiving side (used directly here), frames derived by hand from the DroneCAN
specification, and a CRC written here. Then the malformed, foreign and echoed frames a bus
carries: counted, never raised, and the next good transfer still decodes."""

from __future__ import annotations

import math
from types import SimpleNamespace

import dronecan
import numpy as np
import pytest
from dronecan import transport
from hypothesis import given, settings
from hypothesis import strategies as st

from autopilot.estimation.samples import AttitudeSample, GyroSample, PressureSample
from drivers.can.bus import CanFrame
from drivers.can import fast_dronecan
from drivers.can.dronecan_codec import (
    AHRS_SOLUTION,
    ESC_STATUS,
    HEALTH_WARNING,
    MODE_MAINTENANCE,
    NODE_STATUS,
    RAW_COMMAND,
    STATIC_PRESSURE,
    DroneCanNode,
    Received,
    ahrs_solution,
    esc_status,
    esc_telemetry,
    euler_from_xyzw,
    node_status,
    quaternion_xyzw,
    raw_command,
    samples_from,
    static_pressure,
)

PROPERTY = settings(max_examples=100, deadline=None, derandomize=True)
EIGHT = [8191, -8191, 0, 1, -1, 4096, -4096, 1234]


# --------------------------------------------------------------------------------------
# independent references


def dronecan_receive(frames: list[CanFrame]) -> list[transport.Transfer]:
    """Our frames through the dronecan package's own reassembly and decoding."""
    manager = transport.TransferManager()
    out = []
    for f in frames:
        done = manager.receive_frame(transport.Frame(f.can_id, f.data))
        if done:
            transfer = transport.Transfer()
            transfer.from_frames(done)
            out.append(transfer)
    return out


def crc16_ccitt_false(data: bytes, crc: int = 0xFFFF) -> int:
    """CRC-16/CCITT-FALSE: polynomial 0x1021, MSB first, no reflection, no final xor."""
    for byte in data:
        crc ^= byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1021) if crc & 0x8000 else crc << 1
            crc &= 0xFFFF
    return crc


def pack_int14_tao(values: list[int]) -> bytes:
    """A DSDL ``int14[<=20]`` as the last field (tail array optimisation: no length prefix).

    DroneCAN writes bits MSB first; a value wider than 8 bits goes little-endian: its low 8
    bits, then its remaining top bits (6 here). Padded with zero bits to a whole byte."""
    bits = ""
    for v in values:
        u = v & 0x3FFF  # two's complement in 14 bits
        bits += format(u & 0xFF, "08b") + format(u >> 8, "06b")
    bits += "0" * (-len(bits) % 8)
    return bytes(int(bits[i:i + 8], 2) for i in range(0, len(bits), 8))


def unpack_int14_tao(payload: bytes) -> list[int]:
    bits = "".join(format(b, "08b") for b in payload)
    out = []
    for i in range(len(bits) // 14):  # padding is < 8 bits, so never a whole element
        chunk = bits[14 * i:14 * i + 14]
        u = int(chunk[:8], 2) | int(chunk[8:], 2) << 8
        out.append(u - 0x4000 if u & 0x2000 else u)
    return out


def reassembled_payload(frames: list[CanFrame]) -> bytes:
    return b"".join(f.data[:-1] for f in frames)


def f16(x: float) -> float:
    return float(np.float16(x))


def test_the_reference_crc_is_ccitt_false():
    assert crc16_ccitt_false(b"123456789") == 0x29B1  # the catalogue check value


def test_the_reference_packer_is_its_own_inverse():
    rng = np.random.default_rng(7)
    for n in range(1, 21):
        values = [int(v) for v in rng.integers(-8192, 8192, n)]
        assert unpack_int14_tao(pack_int14_tao(values)) == values


# --------------------------------------------------------------------------------------
# frames derived by hand


def test_single_esc_raw_command_matches_the_hand_derived_frame():
    # RawCommand is data type id 1030 = 0x406 (DSDL file 1030.RawCommand.uavcan).
    # Message frame, 29-bit ID: priority 8 << 24 | 0x406 << 8 | service bit 0 << 7 | node 10
    #   = 0x08000000 | 0x00040600 | 0x0A = 0x0804060A.
    # Payload: cmd is the last (only) field, int14[<=20] -> TAO, no length prefix.
    #   1000 = 0x03E8 in 14 bits; low byte 0xE8 = 11101000, top 6 bits 0b000011;
    #   stream 11101000 000011|00 (pad) -> 0xE8 0x0C.
    # One frame (2 bytes <= 7): no CRC; tail = start 0x80 | end 0x40 | toggle 0 | tid 0 = 0xC0.
    assert dronecan.TYPENAMES[RAW_COMMAND].default_dtid == 1030
    frames = DroneCanNode(10).encode(raw_command([1000]), priority=8)
    assert frames == [CanFrame(0x0804060A, bytes([0xE8, 0x0C, 0xC0]))]


def test_two_esc_raw_command_matches_the_hand_derived_frame():
    # second transfer of the type from this node: tid 1, tail 0xC1.
    # -1000 in 14 bits: 0x4000 - 1000 = 15384 = 0x3C18; low 0x18 = 00011000, top 6 = 111100.
    # stream: 11101000 000011 00011000 111100 (28 bits) + 0000
    #   -> 11101000 00001100 01100011 11000000 = E8 0C 63 C0
    node = DroneCanNode(10)
    node.encode(raw_command([0]))
    assert node.encode(raw_command([1000, -1000])) == [CanFrame(0x0804060A, bytes([0xE8, 0x0C, 0x63, 0xC0, 0xC1]))]


def test_node_status_matches_the_hand_derived_frame():
    # NodeStatus, data type id 341 = 0x155, priority 24 by default, node 10:
    #   24 << 24 | 0x155 << 8 | 10 = 0x1801550A.
    # uint32 uptime_sec 5 -> 05 00 00 00; uint2 health 1, uint3 mode 2, uint3 sub_mode 0
    #   -> 01 010 000 = 0x50; uint16 vendor code 0xBEEF little-endian -> EF BE; tail 0xC0.
    assert dronecan.TYPENAMES[NODE_STATUS].default_dtid == 341
    frames = DroneCanNode(10).encode(node_status(5.9, health=HEALTH_WARNING, mode=MODE_MAINTENANCE, vendor_code=0xBEEF))
    assert frames == [CanFrame(0x1801550A, bytes([0x05, 0, 0, 0, 0x50, 0xEF, 0xBE, 0xC0]))]


def test_eight_esc_command_is_a_three_frame_transfer_with_the_spec_crc():
    node = DroneCanNode(10)
    node.encode(raw_command([0]))  # so that this is transfer id 1
    frames = node.encode(raw_command(EIGHT))
    payload = pack_int14_tao(EIGHT)
    assert len(payload) == 14  # 8 * 14 bits
    signature = dronecan.TYPENAMES[RAW_COMMAND].get_data_type_signature()
    crc = crc16_ccitt_false(signature.to_bytes(8, "little") + payload)
    # CRC (little-endian) then the payload, 7 bytes per frame: 7 + 7 + 2
    assert reassembled_payload(frames) == bytes([crc & 0xFF, crc >> 8]) + payload
    assert [len(f.data) for f in frames] == [8, 8, 3]
    tails = [f.data[-1] for f in frames]
    assert [t & 0x80 for t in tails] == [0x80, 0, 0]  # start
    assert [t & 0x40 for t in tails] == [0, 0, 0x40]  # end
    assert [t & 0x20 for t in tails] == [0, 0x20, 0]  # toggle 0, 1, 0
    assert [t & 0x1F for t in tails] == [1, 1, 1]
    assert {f.can_id for f in frames} == {0x0804060A}


def test_transfer_ids_count_mod_32_per_data_type():
    node = DroneCanNode(10)
    raw_tids, status_tids = [], []
    for i in range(40):
        raw_tids.append(node.encode(raw_command([i]))[0].data[-1] & 0x1F)
        if i % 3 == 0:
            status_tids.append(node.encode(node_status(i))[0].data[-1] & 0x1F)
    assert raw_tids == [i % 32 for i in range(40)]
    assert status_tids == list(range(len(status_tids)))  # its own count, not RawCommand's


def test_priority_goes_in_the_top_five_bits():
    node = DroneCanNode(10)
    assert node.encode(raw_command([1]))[0].can_id >> 24 == 8  # commands first
    assert node.encode(node_status(1))[0].can_id >> 24 == 24
    assert node.encode(raw_command([1]), priority=31)[0].can_id >> 24 == 31


# --------------------------------------------------------------------------------------
# decoded by the dronecan package's own receiving side


@PROPERTY
@given(st.lists(st.integers(-8191, 8191), min_size=1, max_size=20), st.integers(1, 127))
def test_raw_commands_decode_with_the_dronecan_package(values, node_id):
    frames = DroneCanNode(node_id).encode(raw_command(values))
    payload_len = math.ceil(14 * len(values) / 8)
    assert len(frames) == (1 if payload_len <= 7 else math.ceil((payload_len + 2) / 7))
    (transfer,) = dronecan_receive(frames)
    assert list(transfer.payload.cmd) == values
    assert (transfer.source_node_id, transfer.transfer_priority, transfer.transfer_id) == (node_id, 8, 0)
    assert transfer.data_type_id == 1030 and not transfer.service_not_message
    # and by hand: the payload is the DSDL packing (after the CRC when multi-frame)
    body = reassembled_payload(frames)[0 if len(frames) == 1 else 2:]
    assert unpack_int14_tao(body) == values


def test_eight_esc_command_decodes_with_the_dronecan_package():
    (transfer,) = dronecan_receive(DroneCanNode(10).encode(raw_command(EIGHT)))
    assert list(transfer.payload.cmd) == EIGHT


def test_raw_command_saturates_and_refuses_more_than_twenty():
    (transfer,) = dronecan_receive(DroneCanNode(10).encode(raw_command(np.array([9000, -9000, 8191, -8192]))))
    assert list(transfer.payload.cmd) == [8191, -8191, 8191, -8191]
    with pytest.raises(ValueError, match="20"):
        raw_command([0] * 21)


def test_node_ids_outside_1_to_127_are_refused():
    for bad in (0, 128, -1):
        with pytest.raises(ValueError):
            DroneCanNode(bad)


def test_node_status_round_trips():
    msg = node_status(123456.7, health=HEALTH_WARNING, mode=MODE_MAINTENANCE, vendor_code=0xBEEF)
    frames = DroneCanNode(20).encode(msg)
    (t,) = dronecan_receive(frames)
    p = t.payload
    assert (p.uptime_sec, p.health, p.mode, p.sub_mode, p.vendor_specific_status_code) == (123456, 1, 2, 0, 0xBEEF)
    received = DroneCanNode(10).decode(frames[0])
    assert received.type_name == NODE_STATUS and received.source_node_id == 20


def test_esc_status_round_trips_within_float16():
    msg = esc_status(3, rpm=-3465.4, voltage_v=15.7, current_a=23.83, temperature_k=305.07, power_pct=87.6, error_count=70000)
    frames = DroneCanNode(23).encode(msg)
    assert len(frames) > 1
    (t,) = dronecan_receive(frames)
    p = t.payload
    assert (p.esc_index, p.rpm, p.power_rating_pct, p.error_count) == (3, -3465, 88, 70000)
    assert (p.voltage, p.current, p.temperature) == (f16(15.7), f16(23.83), f16(305.07))
    node = DroneCanNode(10)
    received = [r for r in (node.decode(f) for f in frames) if r is not None]
    assert [r.type_name for r in received] == [ESC_STATUS]
    telemetry = esc_telemetry(received[0], t=4.5)
    assert (telemetry.node_id, telemetry.index, telemetry.rpm, telemetry.error_count, telemetry.t) == (23, 3, -3465, 70000, 4.5)
    assert telemetry.temperature_c == pytest.approx(f16(305.07) - 273.15)
    assert telemetry.current_a == f16(23.83) and telemetry.power_pct == 88


def test_static_pressure_round_trips():
    frames = DroneCanNode(30).encode(static_pressure(201_325.5, variance_pa2=400.0))
    (t,) = dronecan_receive(frames)
    assert t.payload.static_pressure == float(np.float32(201_325.5))
    assert t.payload.static_pressure_variance == 400.0
    assert t.data_type_id == dronecan.TYPENAMES[STATIC_PRESSURE].default_dtid


def test_ahrs_solution_round_trips_within_float16():
    rpy = np.array([0.1, -0.25, 2.0])
    rates = np.array([0.05, -0.3, 1.2])
    frames = DroneCanNode(40).encode(ahrs_solution(12_345_678, rpy, rates))
    (t,) = dronecan_receive(frames)
    p = t.payload
    assert p.timestamp.usec == 12_345_678
    assert [float(v) for v in p.orientation_xyzw] == [f16(v) for v in quaternion_xyzw(*rpy)]
    assert [float(v) for v in p.angular_velocity] == [f16(v) for v in rates]
    np.testing.assert_allclose(euler_from_xyzw(*p.orientation_xyzw), rpy, atol=2e-3)


# --------------------------------------------------------------------------------------
# attitude conventions


def rotation_zyx(phi, theta, psi):
    cx, sx, cy, sy, cz, sz = math.cos(phi), math.sin(phi), math.cos(theta), math.sin(theta), math.cos(psi), math.sin(psi)
    rx = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    ry = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    rz = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    return rz @ ry @ rx


def rotation_of_xyzw(x, y, z, w):
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


angle = st.floats(-math.pi, math.pi)
pitch = st.floats(-1.5, 1.5)


@PROPERTY
@given(angle, pitch, angle)
def test_quaternion_is_the_body_to_ned_rotation_of_the_euler_angles(phi, theta, psi):
    q = quaternion_xyzw(phi, theta, psi)
    assert math.isclose(sum(v * v for v in q), 1.0, rel_tol=1e-12)
    np.testing.assert_allclose(rotation_of_xyzw(*q), rotation_zyx(phi, theta, psi), atol=1e-12)
    back = euler_from_xyzw(*(3.0 * v for v in q))  # any scale: normalised first
    np.testing.assert_allclose(rotation_zyx(*back), rotation_zyx(phi, theta, psi), atol=1e-9)
    assert abs(back[1] - theta) < 1e-9


def test_a_zero_or_non_finite_quaternion_is_refused():
    for q in ((0.0, 0.0, 0.0, 0.0), (math.nan, 0.0, 0.0, 1.0)):
        with pytest.raises(ValueError):
            euler_from_xyzw(*q)


# --------------------------------------------------------------------------------------
# samples for the estimator

NAMES = {"pressure": "depth0", "ahrs": "ahrs0", "gyro": "gyro0"}


def received(payload, type_name, source=40):
    return Received(source, type_name, payload, 0.0)


def test_static_pressure_is_dated_by_arrival_less_its_delay():
    (s,) = samples_from(received(static_pressure(150_000.0), STATIC_PRESSURE), 10.0, delays_s={"pressure": 0.05}, names=NAMES)
    assert s == PressureSample(pytest.approx(9.95), 150_000.0, "depth0")
    assert samples_from(received(static_pressure(150_000.0), STATIC_PRESSURE), 10.0, delays_s={}, names={}) == []
    assert samples_from(received(static_pressure(math.nan), STATIC_PRESSURE), 10.0, delays_s={}, names=NAMES) == []


def test_ahrs_solution_gives_attitude_and_rates_at_its_own_timestamp():
    rpy, rates = np.array([0.2, -0.1, -2.5]), np.array([0.01, 0.02, -0.03])
    out = samples_from(received(ahrs_solution(7_250_000, rpy, rates), AHRS_SOLUTION), 99.0, delays_s={"ahrs": 0.5}, names=NAMES)
    att, gyro = out
    assert isinstance(att, AttitudeSample) and isinstance(gyro, GyroSample)
    assert att.t == gyro.t == 7.25 and (att.sensor, gyro.sensor) == ("ahrs0", "gyro0")
    # the message holds float16 (a DSDL message value is cast when set)
    np.testing.assert_allclose(att.rpy_rad, rpy, atol=2e-3)
    np.testing.assert_array_equal(gyro.rates_body, [f16(v) for v in rates])


def test_ahrs_solution_without_timestamp_is_dated_by_arrival():
    msg = ahrs_solution(0, np.zeros(3), np.zeros(3))
    out = samples_from(received(msg, AHRS_SOLUTION), 20.0, delays_s={"ahrs": 0.02}, names=NAMES)
    assert [s.t for s in out] == [pytest.approx(19.98)] * 2


def test_ahrs_solution_with_a_bad_quaternion_still_gives_rates():
    for q in ([0.0, 0.0, 0.0, 0.0], [math.nan, 0.0, 0.0, 1.0]):
        msg = ahrs_solution(1_000_000, np.zeros(3), np.array([0.1, 0.2, 0.3]))
        msg.orientation_xyzw = q
        out = samples_from(received(msg, AHRS_SOLUTION), 2.0, delays_s={}, names=NAMES)
        assert [type(s) for s in out] == [GyroSample]


# --------------------------------------------------------------------------------------
# what a bus carries besides good transfers: counted, never raised


@pytest.fixture
def steady_clock(monkeypatch):
    """dronecan dates partial transfers with time.monotonic; a fixed clock keeps the
    reassembly independent of how fast the test runs."""
    clock = SimpleNamespace(now=1000.0)
    monkeypatch.setattr(transport, "time", SimpleNamespace(monotonic=lambda: clock.now))
    return clock


def decode_all(node, frames):
    return [r for r in (node.decode(f) for f in frames) if r is not None]


def esc_frames(source=20, values=EIGHT):
    return DroneCanNode(source).encode(raw_command(values))


def assert_still_decodes(node):
    got = decode_all(node, esc_frames(source=21, values=[1, 2, 3, 4, 5, 6, 7, 8]))
    assert [list(r.payload.cmd) for r in got] == [[1, 2, 3, 4, 5, 6, 7, 8]]


def test_empty_frame_is_malformed():
    node = DroneCanNode(10)
    assert node.decode(CanFrame(0x0804060A | 20, b"")) is None
    assert node.counters.malformed == 1
    assert_still_decodes(node)


def test_bad_transfer_crc_is_malformed():
    node = DroneCanNode(10)
    frames = esc_frames()
    frames[1] = CanFrame(frames[1].can_id, bytes([frames[1].data[0] ^ 0x01]) + frames[1].data[1:])
    assert decode_all(node, frames) == []
    assert node.counters.malformed == 1 and node.counters.transfers == 0
    assert_still_decodes(node)


def test_a_repeated_middle_frame_breaks_the_toggle_and_is_malformed():
    node = DroneCanNode(10)
    f = esc_frames()
    assert decode_all(node, [f[0], f[1], f[1], f[2]]) == []
    assert node.counters.malformed == 1
    assert_still_decodes(node)


def test_a_middle_frame_without_its_start_is_ignored_and_harmless():
    node = DroneCanNode(10)
    f = esc_frames()
    assert decode_all(node, [f[1], f[2]]) == []
    assert node.counters.transfers == 0 and node.counters.frames_in == 2
    assert_still_decodes(node)


def test_a_middle_frame_without_its_start_is_counted_as_malformed():
    node = DroneCanNode(10)
    f = esc_frames()
    decode_all(node, [f[1], f[2]])
    assert node.counters.malformed == 2


def test_truncated_single_frame_is_malformed():
    node = DroneCanNode(10)
    (good,) = DroneCanNode(20).encode(node_status(5))
    assert node.decode(CanFrame(good.can_id, good.data[:2] + good.data[-1:])) is None
    assert node.decode(CanFrame(good.can_id, good.data[-1:])) is None  # a tail byte and nothing else
    assert node.counters.malformed == 2
    assert_still_decodes(node)


def test_unknown_data_type_and_services_are_counted_as_unknown():
    node = DroneCanNode(10)
    unknown_dtid = 999
    assert (unknown_dtid, dronecan.dsdl.CompoundType.KIND_MESSAGE) not in dronecan.DATATYPES
    assert node.decode(CanFrame(16 << 24 | unknown_dtid << 8 | 20, b"\x01\xc0")) is None
    # a GetNodeInfo request (service 1) to us: service bit 7, request bit 15, destination 10
    assert node.decode(CanFrame(16 << 24 | 1 << 16 | 1 << 15 | 10 << 8 | 0x80 | 20, b"\xc0")) is None
    assert node.counters.unknown_type == 2
    assert_still_decodes(node)


def test_our_own_echoes_and_anonymous_frames_are_counted_and_dropped():
    node = DroneCanNode(10)
    ours = DroneCanNode(10).encode(raw_command(EIGHT))
    assert decode_all(node, ours) == []
    assert node.counters.own == 3
    # anonymous message (node-ID allocation, source 0): priority 30, discriminator 0x155, dtid 1
    assert node.decode(CanFrame(30 << 24 | 0x155 << 10 | 1 << 8 | 0, b"\x00\xc0")) is None
    assert node.counters.anonymous == 1
    assert_still_decodes(node)


def test_echoes_of_the_other_nodes_of_this_process_are_counted_as_own():
    # the simulator's ESC nodes share one bus link: each listener drops all of their echoes
    node = DroneCanNode(20, ignore_sources=frozenset({20, 21}))
    assert decode_all(node, esc_frames(source=21)) == []
    assert node.counters.own == 3
    got = decode_all(node, esc_frames(source=10, values=[9]))
    assert [list(r.payload.cmd) for r in got] == [[9]]


def test_interleaved_transfers_from_two_nodes_both_decode():
    node = DroneCanNode(10)
    a = esc_frames(source=20, values=EIGHT)
    b = esc_frames(source=21, values=[-v for v in EIGHT])
    got = decode_all(node, [x for pair in zip(a, b) for x in pair])
    assert {r.source_node_id: list(r.payload.cmd) for r in got} == {20: EIGHT, 21: [-v for v in EIGHT]}


def test_random_frames_never_raise(steady_clock):
    message_dtids = sorted(k[0] for k in dronecan.DATATYPES if k[1] == dronecan.dsdl.CompoundType.KIND_MESSAGE)
    for seed in range(3):
        rng = np.random.default_rng(seed)
        node = DroneCanNode(10)
        for _ in range(1500):
            kind = int(rng.integers(3))
            if kind == 0:
                can_id = int(rng.integers(0, 1 << 29))
            else:  # a known type from a random node: exercises the DSDL decoders
                can_id = int(rng.integers(32)) << 24 | int(rng.choice(message_dtids)) << 8 | int(rng.integers(1, 128))
            data = bytes(rng.integers(0, 256, int(rng.integers(0, 9)), dtype=np.uint8))
            if kind == 2 and data:  # a single-frame transfer: decoded, not just buffered
                data = data[:-1] + bytes([0xC0 | (data[-1] & 0x1F)])
            node.decode(CanFrame(can_id, data))
        c = node.counters
        assert c.frames_in == 1500 and c.malformed > 0 and c.transfers > 0
        assert_still_decodes(node)


def test_a_transfer_whose_end_never_came_is_dropped_without_raising(steady_clock):
    node = DroneCanNode(10)
    node.decode(esc_frames()[0])  # the rest of this transfer is lost
    steady_clock.now += 5.0
    sender = DroneCanNode(21)
    for _ in range(300):  # past the 256-frame housekeeping
        node.decode(sender.encode(node_status(1))[0])
    assert node.counters.transfers == 300
    assert_still_decodes(node)


# --------------------------------------------------------------------------------------
# float16 as dronecan writes it: the compiled conversion, bit for bit


def float16_values() -> np.ndarray:
    """Every finite float16 and ±inf, as float32 (exact)."""
    halves = np.arange(1 << 16, dtype=np.uint16).view(np.float16)
    return halves[~np.isnan(halves)].astype(np.float32)


def assert_f16_as_dronecans(values) -> None:
    """The compiled conversion gives ``transport.f16_from_f32``'s bits for each value (floats)."""
    values = [float(v) for v in values]
    got = [fast_dronecan.f16_bits(v) for v in values]
    want = [transport.f16_from_f32(v) for v in values]
    wrong = [(v.hex(), hex(g), hex(w)) for v, g, w in zip(values, got, want) if g != w]
    assert not wrong, f"{len(wrong)} of {len(values)} differ (value, ours, dronecan's), first: {wrong[:5]}"


def test_float16_bits_are_dronecans_for_every_float16_value():
    values = float16_values()
    assert len(values) == (1 << 16) - 2046  # all but the NaNs
    assert_f16_as_dronecans(values)


def test_float16_bits_are_dronecans_for_every_nan():
    halves = np.arange(1 << 16, dtype=np.uint16)
    nans = halves.view(np.float16)[np.isnan(halves.view(np.float16))].astype(np.float64)  # every float16 NaN payload, both signs
    rng = np.random.default_rng(16)
    # double NaNs whose payload lives only in bits float32 drops, signalling ones, both signs
    doubles = (np.uint64(0x7FF) << np.uint64(52)) | rng.integers(1, 1 << 52, 200, dtype=np.uint64)
    doubles[::2] |= np.uint64(1 << 63)
    values = [*nans, *doubles.view(np.float64), math.nan, -math.nan]
    assert all(math.isnan(v) for v in values)
    assert_f16_as_dronecans(values)
    assert {fast_dronecan.f16_bits(v) for v in values} == {0x7FFF, 0xFFFF}


def rounding_probes() -> dict[str, np.ndarray]:
    """float32s where rounding algorithms part: the finite float16s (sorted, one zero), one
    float32 ulp either side of each, the midpoints between neighbours and one ulp either side."""
    finite = float16_values()
    finite = np.unique(finite[np.isfinite(finite)])
    mids = ((finite[:-1].astype(np.float64) + finite[1:]) / 2).astype(np.float32)
    assert np.array_equal(mids.astype(np.float64) * 2, finite[:-1].astype(np.float64) + finite[1:])  # exact: 12 bits
    down, up = np.float32(-np.inf), np.float32(np.inf)
    return {"finite": finite, "below": np.nextafter(finite, down), "above": np.nextafter(finite, up), "mids": mids,
            "mids_below": np.nextafter(mids, down), "mids_above": np.nextafter(mids, up)}


def test_float16_bits_are_dronecans_next_to_every_float16_and_its_rounding_midpoints():
    probes = rounding_probes()
    assert_f16_as_dronecans(np.concatenate([probes[k] for k in ("below", "above", "mids_below", "mids", "mids_above")]))


def test_float16_rounding_is_ieees_but_a_tie_goes_away_from_zero():
    """What f16_bits's docstring says of dronecan's rounding (held to dronecan above)."""
    probes = rounding_probes()
    bits = np.vectorize(fast_dronecan.f16_bits, otypes=[np.int64])
    for k in ("below", "above", "mids_below", "mids_above"):
        assert np.array_equal(bits(probes[k].astype(np.float64)), probes[k].astype(np.float16).view(np.uint16)), k
    finite, mids = probes["finite"], probes["mids"]
    away = np.where(mids > 0, finite[1:], finite[:-1])
    assert np.array_equal(bits(mids.astype(np.float64)), away.astype(np.float16).view(np.uint16))
    assert (mids.astype(np.float16) != away.astype(np.float16)).sum() > 15_000  # IEEE's ties to even: half of them


def test_float16_bits_are_dronecans_in_the_subnormal_range():
    """Below 2**-14 float16 is subnormal and the conversion's product a float32 subnormal;
    below 2**-25 everything goes to zero. Seeded float32s there, the edges, float32's own
    subnormals, and doubles float32 rounds to zero or to its smallest subnormal."""
    rng = np.random.default_rng(14)
    bits = rng.integers(0, np.float32(2.0**-14).view(np.uint32), 20_000, dtype=np.uint32)
    bits[::2] |= np.uint32(1 << 31)
    edges = np.array([2.0**-14, 2.0**-24, 2.0**-25, 3 * 2.0**-26, 2.0**-26, 2.0**-126, 2.0**-149], dtype=np.float32)
    edges = np.concatenate([edges, np.nextafter(edges, np.float32(0)), np.nextafter(edges, np.float32(1))])
    f32_subnormals = np.arange(1, 2000, dtype=np.uint32)
    tiny_doubles = [2.0**-150, np.nextafter(2.0**-150, 1.0), 2.0**-149 * 1.5, 1e-300, 5e-324]
    values = [*bits.view(np.float32), *edges, *-edges, *f32_subnormals.view(np.float32), *tiny_doubles, *(-v for v in tiny_doubles)]
    assert_f16_as_dronecans(values)


def test_float16_bits_are_dronecans_at_the_top_of_the_range_and_the_saturated_bound():
    """Every float32 from 65440 (two float16s below 65504) past 65520, where float16 rounds
    to infinity, and esc.Status's fields: what the saturated cast
    lets through (at most 65504) and what a truncated one does (infinity)."""
    top = np.arange(np.float32(65440.0).view(np.uint32), np.float32(65600.0).view(np.uint32), dtype=np.uint32).view(np.float32)
    assert_f16_as_dronecans([*top, *-top])
    assert fast_dronecan.f16_bits(65519.99) == 0x7BFF and fast_dronecan.f16_bits(65520.0) == 0x7C00
    saturated = [t for t in fast_dronecan.ESC_STATUS_LAYOUT.types if t.kind == t.KIND_FLOAT]
    assert [t.bitlen for t in saturated] == [16, 16, 16] and all(t.cast_mode == t.CAST_MODE_SATURATED for t in saturated)
    truncated = dronecan.dsdl.PrimitiveType(dronecan.dsdl.PrimitiveType.KIND_FLOAT, 16, dronecan.dsdl.PrimitiveType.CAST_MODE_TRUNCATED)
    for ptype in (saturated[0], truncated):
        for v in (65503.99, 65504.0, 65504.01, 65519.99, 65520.0, 1e6, 1e39, 1e300, math.inf, math.nan, 3, 2**80):
            for x in (v, -v):
                assert fast_dronecan._wire_value(ptype, x) == transport.f16_from_f32(transport.cast(x, ptype)), (ptype, x)


def test_float16_bits_are_dronecans_on_random_float32_bits():
    """Seeded float32 bit patterns within ±65504 (uniform over patterns, so every binade),
    doubles between float32 neighbours (rounded to float32 first, to nearest, ties to even,
    as struct "=f" does), NaN and both zeros."""
    rng = np.random.default_rng(32)
    bits = rng.integers(0, np.float32(65504.0).view(np.uint32) + 1, 20_000, dtype=np.uint32)
    bits |= rng.integers(0, 2, bits.shape[0], dtype=np.uint32) << np.uint32(31)
    f32 = bits.view(np.float32)[:2000].astype(np.float64)
    ties = (f32 + np.nextafter(f32.astype(np.float32), np.float32(np.inf)).astype(np.float64)) / 2
    between = [*ties, *np.nextafter(ties, -np.inf), *np.nextafter(ties, np.inf)]
    assert_f16_as_dronecans([*bits.view(np.float32), *between, math.nan, 0.0, -0.0])
    assert fast_dronecan.f16_bits(0.0) == 0 and fast_dronecan.f16_bits(-0.0) == 0x8000
