"""The fast codecs held to their references: MAVLink's HIL messages to pymavlink, DroneCAN's
RawCommand and esc.Status to the ``dronecan`` package. A seeded slice of what ``make fuzz``
runs 10^5 times per codec (fuzz/crosscheck.py), and the pieces checked on their own: the
CRCs, the half floats, signing and MAVLink 1 left to pymavlink, the hot path wired in."""

from __future__ import annotations

import random
import struct

import dronecan
import numpy as np
import pytest
from dronecan import transport
from pymavlink.generator.mavcrc import x25crc

from drivers.can import fast_dronecan
from drivers.can.dronecan_codec import DroneCanNode, RawCommand, raw_command
from drivers.mavlink import fastcodec, frames, hil
from drivers.mavlink.parser import DatagramParser
from drivers.mavlink.protocol import dialect
from fuzz import crosscheck, inputs
from fuzz.targets import feed_timed, target

SLICE = {
    "fast.mavlink.parse": 3000,
    "fast.mavlink.decode_packet": 2000,
    "fast.mavlink.decode_packet_unread": 2000,
    "fast.mavlink.pack": 2000,
    "fast.mavlink.pack_wire": 2000,
    "fast.mavlink.pack_controls": 2000,
    "fast.mavlink.answer_lane": 2000,
    "fast.mavlink.close_packets": 2000,
    "fast.dronecan.raw_command_encode": 2000,
    "fast.dronecan.raw_command_decode": 2000,
    "fast.dronecan.esc_status_decode": 2000,
    "fast.dronecan.esc_status_encode": 2000,
    "fast.dronecan.node_decode": 2000,
}


@pytest.fixture(scope="module", autouse=True)
def compiled():
    fastcodec.warm_up()
    fast_dronecan.warm_up()
    frames.warm_up()


@pytest.mark.parametrize("name", sorted(SLICE))
def test_fast_codec_agrees_with_its_reference_on_a_seeded_slice(name):
    """Each input: the same accept or reject, fields, packets and counters (a disagreement
    raises crosscheck.Mismatch); both outcomes occur, so both sides of the check ran."""
    t = target(name)
    rng = random.Random(f"test:{name}")
    state = t.setup()
    outcomes = {"accepted": 0, "rejected": 0, "pending": 0}  # pending: a transfer still waiting for its frames
    for _ in range(SLICE[name]):
        outcomes[feed_timed(t, state, t.generate(rng, state))] += 1
    assert outcomes["accepted"] > SLICE[name] // 3 and outcomes["rejected"] > 0, outcomes
    if name == "fast.mavlink.parse":
        fast = state.pair.fast
        # the fast path decoded most of what was accepted (the rest went to pymavlink)
        assert fast._fast.decoded > 0.5 * fast.counters.packets, (fast._fast.decoded, fast.counters.packets)
        assert fast.counters.bad > 0 and fast.counters.truncated > 0 and fast.counters.seq_lost > 0 and fast.counters.mavlink1 > 0


def test_x25_crc_is_pymavlinks():
    rng = random.Random(1)
    for _ in range(300):
        data = rng.randbytes(rng.randint(0, 300))
        extra = rng.randint(0, 255)
        crc = x25crc(data)
        crc.accumulate(bytes([extra]))
        assert fastcodec.x25_crc(data, 0, len(data), extra) == crc.crc
        assert fastcodec.x25_crc(data, 0, len(data), -1) == x25crc(data).crc


def test_layouts_are_read_from_pymavlinks_classes():
    for name in fastcodec.HOT_MESSAGES:
        cls = dialect.mavlink_map[getattr(dialect, f"MAVLINK_MSG_ID_{name}")]
        layout = fastcodec.BY_NAME[name]
        assert (layout.cls, layout.msg_id, layout.crc_extra, layout.size) == (cls, cls.id, cls.crc_extra, cls.unpacker.size)
        assert sum(count for _start, count in layout.fields) == len(cls.unpacker.unpack(bytes(cls.unpacker.size)))


def _frame(rng, name: str) -> bytes:
    msg_id = getattr(dialect, f"MAVLINK_MSG_ID_{name}")
    return inputs.mavlink2_packet(msg_id, inputs.mavlink_payload(rng, msg_id), seq=3, system=1, component=1)


def test_signed_and_mavlink1_frames_and_other_messages_are_left_to_pymavlink():
    rng = random.Random(2)
    msg_id = dialect.MAVLINK_MSG_ID_HIL_SENSOR
    payload = inputs.mavlink_payload(rng, msg_id)
    signed = inputs.signed_packet(rng, msg_id, payload)
    v1 = inputs.mavlink1_packet(dialect.MAVLINK_MSG_ID_ATTITUDE, inputs.mavlink_payload(rng, dialect.MAVLINK_MSG_ID_ATTITUDE))
    heartbeat = inputs.mavlink2_packet(dialect.MAVLINK_MSG_ID_HEARTBEAT, inputs.mavlink_payload(rng, dialect.MAVLINK_MSG_ID_HEARTBEAT))
    decoder = fastcodec.PrefixDecoder()
    for packet in (signed, v1, heartbeat):
        assert fastcodec.decode_packet(packet) is None
        assert decoder.decode(packet) == ([], 0)
    good = _frame(rng, "HIL_SENSOR")
    # the run stops at the first frame it does not take; what follows is pymavlink's
    msgs, used = decoder.decode(good + heartbeat + good)
    assert used == len(good) and [m.get_type() for m in msgs] == ["HIL_SENSOR"]
    pair = crosscheck.ParserPair()
    assert pair.parse(good + signed + v1 + heartbeat + good) == "accepted"
    assert [m.get_type() for m in pair.fast.parse(good + heartbeat + good)] == ["HIL_SENSOR", "HEARTBEAT", "HIL_SENSOR"]


def test_a_parser_that_checks_signatures_takes_no_fast_path():
    from drivers.mavlink.signing import SigningConfig, SigningMAVLink, enable_signing

    rng = random.Random(3)
    parser = DatagramParser()
    mav = SigningMAVLink(None)
    mav.robust_parsing = True
    enable_signing(mav, SigningConfig(key=bytes(range(32)), allow_unsigned=False), clock=lambda: 1.7e9)
    parser.use_protocol(mav)
    before = parser._fast.decoded
    assert parser.parse(_frame(rng, "HIL_SENSOR")) == []  # unsigned: refused, as pymavlink refuses it
    assert parser.counters.bad == 1 and parser._fast.decoded == before


def test_the_hil_messages_we_send_pack_as_pymavlink_packs_them():
    """hil.py and frames.py build the fast classes; their packets are pymavlink's, also
    when the protocol object signs (then it is pymavlink's pack)."""
    channels_msg = hil.hil_actuator_controls(1.25, np.array([0.5, -1.0, 0.0, np.nan, 0.25]), armed=True)
    assert type(channels_msg) is fastcodec.FAST_CLASSES["HIL_ACTUATOR_CONTROLS"]
    reference = dialect.MAVLink_hil_actuator_controls_message(channels_msg.time_usec, list(channels_msg.controls), channels_msg.mode, channels_msg.flags)
    assert crosscheck.pack_pair(channels_msg, reference, seq=7, system=1, component=1) == "accepted"
    sensor = hil.hil_sensor(2.0, rates_body=np.array([0.1, -0.2, 0.3]), pressure_pa=101325.0)
    plain = dialect.MAVLink_hil_sensor_message(*(getattr(sensor, n) for n in sensor.fieldnames))
    signer_a, signer_b = dialect.MAVLink(None, 1, 1), dialect.MAVLink(None, 1, 1)
    for mav in (signer_a, signer_b):
        mav.signing.secret_key = bytes(32)
        mav.signing.sign_outgoing = True
        mav.signing.timestamp = 123456
    assert sensor.pack(signer_a) == plain.pack(signer_b)
    assert sensor.pack(signer_a)[2] == dialect.MAVLINK_IFLAG_SIGNED


def test_the_pilots_parser_decodes_a_simulator_frame_on_the_fast_path():
    from drivers.mavlink.frames import FrameDecoder, FrameEncoder
    from drivers.mavlink.hil import Origin
    from autopilot.estimation.samples import AttitudeSample, PressureSample

    origin = Origin(63.44, 10.4)
    encoder = FrameEncoder(origin)
    eta, nu = np.array([1.0, 2.0, 3.0, 0.1, -0.05, 0.7]), np.array([0.5, 0.0, 0.1, 0.01, 0.02, 0.03])
    samples = [PressureSample(0.01, 130_000.0, "pressure"), AttitudeSample(0.01, eta[3:6], "ahrs")]
    mav = dialect.MAVLink(None, 1, dialect.MAV_COMP_ID_IMU)
    datagram = b"".join(m.pack(mav) for m in encoder.encode(0.01, samples, eta, nu))
    parser = DatagramParser()
    messages = parser.parse(datagram)
    assert parser._fast.decoded == len(messages) == 3
    reference = DatagramParser(fast=False).parse(datagram)
    assert [crosscheck.message_state(m) for m in messages] == [crosscheck.message_state(m) for m in reference]
    decoder = FrameDecoder(origin, {"pressure": "pressure", "ahrs": "ahrs"})
    got = [decoder.decode(m) for m in messages]
    assert got[-1][1] == pytest.approx(0.01) and decoder.counters.samples == 2


def test_half_floats_read_as_dronecan_reads_every_bit_pattern():
    reference = np.array([transport.f32_from_f16(h) for h in range(1 << 16)])
    assert np.array_equal(fast_dronecan.HALF_TO_FLOAT.view(np.uint64), reference.view(np.uint64))


def test_transfer_crc_is_dronecans():
    from dronecan.dsdl.common import crc16_from_bytes

    rng = random.Random(4)
    for _ in range(200):
        data = rng.randbytes(rng.randint(0, 60))
        seed = rng.getrandbits(16)
        assert fast_dronecan.transfer_crc(np.frombuffer(data, dtype=np.uint8), 0, len(data), seed) == crc16_from_bytes(data, initial=seed)


def test_the_nodes_raw_command_frames_are_dronecans_transfer_after_transfer():
    rng = random.Random(5)
    node = DroneCanNode(10)
    for tid in range(70):  # the transfer id wraps at 32
        values = [rng.randint(-9000, 9000) for _ in range(rng.randint(0, 20))]
        command = raw_command(values)
        assert isinstance(command, RawCommand)
        frames = node.encode(command)
        want = transport.Transfer(transfer_id=tid % 32, source_node_id=10, payload=command.to_dronecan(), transfer_priority=8).to_frames()
        assert [(f.can_id, f.data) for f in frames] == [(f.message_id, bytes(f.bytes)) for f in want]


def test_esc_status_decodes_as_dronecan_decodes_it():
    status = dronecan.TYPENAMES[fast_dronecan.ESC_STATUS](error_count=7, voltage=16.0, current=-3.5, temperature=300.0, rpm=-2500,
                                                          power_rating_pct=40, esc_index=3)
    payload = bytes(transport.bytes_from_bits(status._pack(True)))
    got = fast_dronecan.decode_esc_status(payload)
    assert got == {"error_count": 7, "voltage": 16.0, "current": -3.5, "temperature": 300.0, "rpm": -2500, "power_rating_pct": 40, "esc_index": 3}
    with pytest.raises(ValueError):
        fast_dronecan.decode_esc_status(payload[:-1])


def test_a_datagram_of_more_frames_than_the_fast_run_takes_is_parsed_whole():
    rng = random.Random(6)
    frames = [_frame(rng, rng.choice(fastcodec.HOT_MESSAGES)) for _ in range(fastcodec.MAX_FRAMES + 36)]
    pair = crosscheck.ParserPair()
    assert pair.parse(b"".join(frames)) == "accepted"
    assert pair.fast.counters.packets == len(frames) and pair.fast._fast.decoded == fastcodec.MAX_FRAMES


def test_the_crosscheck_tells_one_bit_apart():
    """The comparison the fuzz job relies on sees a float's last bit, the sign of a zero and a
    NaN's payload, and a buffer's type."""
    packet = dialect.MAVLink_attitude_message(1000, 0.1, -0.2, 0.0, 0.01, 0.02, 0.03).pack(dialect.MAVLink(None, 1, 1))
    a, b = DatagramParser(fast=False).decode_packet(packet), DatagramParser(fast=False).decode_packet(packet)
    assert crosscheck.message_state(a) == crosscheck.message_state(b)
    for change in (
        lambda m: setattr(m, "roll", np.nextafter(m.roll, np.inf)),
        lambda m: setattr(m, "yaw", -m.yaw if m.yaw == 0.0 else 0.0),
        lambda m: setattr(m, "pitch", struct.unpack("<d", struct.pack("<Q", 0x7FF8000000000001))[0]),
        lambda m: setattr(m, "_msgbuf", bytes(m._msgbuf)),
        lambda m: setattr(m.get_header(), "seq", (m.get_seq() + 1) % 256),
    ):
        c = DatagramParser(fast=False).decode_packet(packet)
        change(c)
        assert crosscheck.message_state(c) != crosscheck.message_state(a)


def test_the_fast_path_can_be_switched_off_on_a_live_parser():
    rng = random.Random(8)
    frame = _frame(rng, "HIL_SENSOR")
    parser = DatagramParser()
    assert parser.fast and len(parser.parse(frame)) == 1 and parser._fast.decoded == 1
    parser.fast = False
    assert not parser.fast and len(parser.parse(frame)) == 1 and parser.counters.packets == 2
    parser.fast = True
    assert parser.fast and len(parser.parse(frame)) == 1 and parser._fast.decoded == 1


def test_the_pilots_answer_packs_from_its_wire_items_as_pymavlink_packs_the_message():
    """The pilot sends HIL_ACTUATOR_CONTROLS packed in one compiled call
    (``ActuatorChannels.pack``; before, from its fields with ``send_fields``), no message built:
    both give the bytes of pymavlink's own class packing the same fields, channels honoured
    (thruster i on its channel), NaN as 0, the trailing zeros cut; and pymavlink's signed
    packet when the link signs."""
    from drivers.pilot.links import OfflineLink

    channels = hil.ActuatorChannels((2, 0, 7), np.array([1500.0, 1500.0, 1490.0]), np.array([400.0, 400.0, 410.0]))
    rng = np.random.default_rng(5)
    link = OfflineLink(system_id=1, component_id=1)
    compiled = OfflineLink(system_id=1, component_id=1)
    mav = dialect.MAVLink(None, srcSystem=1, srcComponent=1)
    for k in range(300):  # the sequence wraps
        pwm = rng.uniform(1100.0, 1900.0, 3)
        if k % 7 == 0:
            pwm[1] = np.nan
        armed = bool(k % 2)
        sent = link.send_fields(hil.ACTUATOR_LAYOUT, channels.fields(0.01 * k, pwm, armed=armed))
        packed = channels.pack(compiled.mav, 0.01 * k, pwm, armed=armed, lockstep=k % 5 != 0)  # the compiled pack
        assert compiled.send_packed(packed) == packed
        controls = [0.0] * 16
        for i, c in enumerate((2, 0, 7)):
            controls[c] = 0.0 if np.isnan(pwm[i]) else float((pwm[i] - channels.neutral_pwm_us[i]) / channels.half_range_us[i])
        reference = dialect.MAVLink_hil_actuator_controls_message(
            int(round(0.01 * k * 1e6)), controls, dialect.MAV_MODE_FLAG_SAFETY_ARMED if armed else 0, hil.LOCKSTEP_FLAG)
        assert sent == reference.pack(mav), k
        reference.flags = hil.LOCKSTEP_FLAG if k % 5 != 0 else 0
        assert packed == reference.pack(mav), k  # the same sequence: the compiled pack's link moves with this one
        mav.seq = (mav.seq + 1) % 256
    assert link.mav.seq == compiled.mav.seq == 300 % 256 and len(link.sent) == len(compiled.sent) == 300
    # all neutral, disarmed, not lockstep: the payload is all zeros but the stamp, and MAVLink 2 cuts it
    neutral = channels.pack(compiled.mav, 0.0, channels.neutral_pwm_us, armed=False, lockstep=False)
    assert neutral == dialect.MAVLink_hil_actuator_controls_message(0, [0.0] * 16, 0, 0).pack(mav)  # mav's sequence is the link's
    assert neutral[1] == 1  # one payload byte kept
    signer = OfflineLink(system_id=1, component_id=1)
    signer.mav.signing.secret_key = bytes(32)
    signer.mav.signing.sign_outgoing = True
    signer.mav.signing.timestamp = 99
    packet = signer.send_fields(hil.ACTUATOR_LAYOUT, channels.fields(1.0, np.full(3, 1600.0), armed=True))
    assert packet[2] == dialect.MAVLINK_IFLAG_SIGNED
    assert channels.pack(signer.mav, 1.0, np.full(3, 1600.0), armed=True)[2] == dialect.MAVLINK_IFLAG_SIGNED  # pymavlink's, signed
