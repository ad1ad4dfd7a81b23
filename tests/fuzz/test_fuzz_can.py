"""Property-based fuzzing of the DroneCAN side: the node's reassembly and the message
codecs, the pilot's ESC link and the simulator's ESC nodes. Raw frames, valid transfers of
every message type with random fields, and their mutations are handled without raising,
within the time budget; what is refused moves a counter."""

from __future__ import annotations

import random

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from drivers.can.bus import CanFrame
from drivers.can.dronecan_codec import DroneCanNode
from fuzz import inputs
from fuzz.targets import feed_timed, target

#: derandomized: the same inputs on every run, no example database; the deadline is loose
#: (the first input pays for imports), each input's own time is asserted by feed_timed
FUZZ = settings(derandomize=True, database=None, deadline=1000, suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])

CAN_TARGETS = ("can.DroneCanNode.decode", "can.PilotEscLink.handle_frame", "can.SimEscNodes.poll")
_STATES: dict[str, object] = {}


@pytest.mark.parametrize("name", CAN_TARGETS)
@settings(FUZZ, max_examples=300)
@given(rng=st.randoms(use_true_random=False))
def test_can_side_never_raises_and_counts_what_it_refuses(name, rng):
    t = target(name)
    state = _STATES.setdefault(name, t.setup())
    assert feed_timed(t, state, t.generate(rng, state)) in ("accepted", "rejected", "pending")


@settings(FUZZ, max_examples=300)
@given(can_id=st.integers(min_value=0, max_value=2**29 - 1), data=st.binary(max_size=8))
def test_a_raw_frame_is_decoded_counted_or_kept_for_its_transfer(can_id, data):
    node = DroneCanNode(10)
    got = node.decode(CanFrame(can_id, data))
    c = node.counters
    refused = c.malformed + c.unknown_type + c.own + c.anonymous
    assert c.frames_in == 1
    assert got is not None or refused == 1 or node._rx.active_transfers, "a single frame vanished uncounted"


@pytest.mark.parametrize("type_name", inputs.DRONECAN_MESSAGE_TYPES)
def test_every_message_type_with_random_fields_survives_a_round_trip(type_name):
    rng = random.Random(type_name)
    sender, receiver = DroneCanNode(42), DroneCanNode(10)
    for _ in range(3):
        frames = sender.encode(_message(rng, type_name))
        got = [r for r in (receiver.decode(f) for f in frames) if r is not None]
        assert len(got) == 1 and got[0].type_name == type_name and got[0].source_node_id == 42
    assert receiver.counters.malformed == receiver.counters.unknown_type == 0


def _message(rng, type_name):
    import dronecan

    msg = dronecan.TYPENAMES[type_name]()
    inputs._fill(rng, msg)
    return msg
