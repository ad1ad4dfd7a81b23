"""Property-based fuzzing of the MAVLink decoders: the datagram parser, the HIL frame decoder
and the HIL codecs. Nothing raises, each input is handled within its time budget, and what
is refused moves a counter (or, for the pure codecs, comes back as None)."""

from __future__ import annotations

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from drivers.mavlink.parser import DatagramParser
from fuzz import inputs
from fuzz.targets import feed_timed, target

#: derandomized: the same inputs on every run, no example database; the deadline is loose
#: (the first input pays for imports), each input's own time is asserted by feed_timed
FUZZ = settings(derandomize=True, database=None, deadline=1000, suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])

DECODER_TARGETS = (
    "mavlink.DatagramParser.parse",
    "mavlink.DatagramParser.decode_packet",
    "mavlink.FrameDecoder.decode",
    "hil.actuator_command",
    "hil.samples_from_hil_sensor",
    "hil.dvl_from_vision_position_delta",
    "hil.usbl_from_vision_position_estimate",
    "hil.gps_from_hil_gps",
)
_STATES: dict[str, object] = {}


def _state(t):
    # built once per target: the objects keep their state across inputs, as on a link
    if t.name not in _STATES:
        _STATES[t.name] = t.setup()
    return _STATES[t.name]


@pytest.mark.parametrize("name", DECODER_TARGETS)
@settings(FUZZ, max_examples=300)
@given(rng=st.randoms(use_true_random=False))
def test_decoder_never_raises_and_counts_what_it_refuses(name, rng):
    t = target(name)
    state = _state(t)
    assert feed_timed(t, state, t.generate(rng, state)) in ("accepted", "rejected")


@settings(FUZZ, max_examples=300)
@given(data=st.binary(max_size=400))
def test_parser_on_raw_bytes_counts_every_byte_it_drops(data):
    parser = DatagramParser()
    out = parser.parse(data)
    c = parser.counters
    assert c.datagrams == 1 and c.packets == len(out)
    if b"".join(bytes(m.get_msgbuf()) for m in out) != data:
        assert c.bad + c.unknown + c.truncated > 0


@settings(FUZZ, max_examples=200)
@given(rng=st.randoms(use_true_random=False), cut=st.integers(min_value=1, max_value=40))
def test_a_packet_cut_short_is_counted_truncated_and_the_next_datagram_is_unharmed(rng, cut):
    parser = DatagramParser()
    packet = inputs.valid_packet(rng)
    assert parser.parse(packet[: max(1, len(packet) - cut)]) == []
    assert parser.counters.truncated + parser.counters.bad >= 1
    assert len(parser.parse(packet)) == 1


@pytest.mark.parametrize("msg_id", inputs.MESSAGE_IDS)
def test_every_message_id_with_edge_values_decodes_from_a_valid_packet(msg_id):
    import random

    rng = random.Random(msg_id)
    parser = DatagramParser()
    for _ in range(5):
        packet = inputs.mavlink2_packet(msg_id, inputs.mavlink_payload(rng, msg_id))
        msg = parser.decode_packet(packet)
        assert msg is not None and msg.get_msgId() == msg_id
        assert [m.get_msgId() for m in parser.parse(packet)] == [msg_id]
    assert parser.counters.bad == parser.counters.unknown == 0


def test_garbage_moves_the_parser_counters():
    parser = DatagramParser()
    parser.parse(bytes(range(0xFD)))
    parser.parse(b"\xfd\x09\x00")
    assert parser.decode_packet(b"\xfd\x01") is None
    c = parser.counters
    assert c.bad >= 2 and c.truncated == 1 and c.packets == 0
