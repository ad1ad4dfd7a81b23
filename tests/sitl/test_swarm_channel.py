"""The acoustic channel: time-division slots, delay plus travel time, range, loss, outages,
and that a seeded channel is a deterministic function of its configuration."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sitl.acoustic import AcousticChannel, ChannelSpec, Outage

STEP_S = 0.01


def _fly(spec: ChannelSpec, positions: np.ndarray, duration_s: float, ids=(1, 2, 3)):
    """Every vehicle offers a fresh report (its packet names it and the time) every step."""
    channel = AcousticChannel(spec, ids)
    got = []
    for k in range(int(round(duration_s / STEP_S)) + 1):
        t = round(k * STEP_S, 6)
        for sid in ids:
            channel.offer(sid, t, f"{sid}@{t:.2f}".encode())
        channel.transmit_until(t, positions)
        for j, packets in enumerate(channel.arrived(t)):
            got.extend((t, ids[j], p.decode()) for p in packets)
    return channel, got


def test_slots_delay_and_travel_time():
    spec = ChannelSpec(rate_hz=0.5, delay_s=0.3, sound_speed_m_s=1500.0, loss=0.0, range_m=1000.0)
    positions = np.array([[0.0, 0.0, 0.0], [300.0, 0.0, 0.0], [0.0, 600.0, 0.0]])
    channel, got = _fly(spec, positions, 20.0)
    for t, receiver, text in got:
        sender, sent = text.split("@")
        sender, sent = int(sender), float(sent)
        # vehicle i (0-based) owns the slots (k + i/N) / rate; the channel is stepped with the plant,
        # so it sends the report of the first step at or after its slot
        slot = (math.floor(sent * spec.rate_hz - (sender - 1) / 3 + 1e-9) + (sender - 1) / 3) / spec.rate_hz
        assert sent == pytest.approx(math.ceil(slot / STEP_S - 1e-6) * STEP_S, abs=1e-9)
        distance = np.linalg.norm(positions[receiver - 1] - positions[sender - 1])
        arrival = slot + spec.delay_s + distance / 1500.0
        assert arrival <= t + 1e-9 < arrival + STEP_S  # handed over at the first step at or after the arrival
    c = channel.counters
    assert c.transmissions == 11 + 10 + 10  # slots 0, 2, ..., 20 s; 0.67, ..., 18.67 s; 1.33, ..., 19.33 s
    assert c.offered == 2 * c.transmissions
    assert c.delivered + len(channel._queue) == c.offered and c.lost == c.out_of_range == c.cut == 0


def test_range_and_outage():
    spec = ChannelSpec(rate_hz=1.0, delay_s=0.0, range_m=100.0, outages=(Outage(1, 5.0, 15.0),))
    positions = np.array([[0.0, 0.0, 0.0], [50.0, 0.0, 0.0], [0.0, 150.0, 0.0]])  # 3 is out of 1's and 2's range
    channel, got = _fly(spec, positions, 30.0)
    heard = {(int(text.split("@")[0]), receiver) for _, receiver, text in got}
    assert heard == {(1, 2), (2, 1)}
    from_leader = [float(text.split("@")[1]) for _, receiver, text in got if text.startswith("1@")]
    assert from_leader and not any(5.0 <= s < 15.0 for s in from_leader)
    assert max(b - a for a, b in zip(from_leader, from_leader[1:])) == pytest.approx(11.0)  # slots at 4 s, then 15 s
    assert channel.counters.cut == 2 * 10  # ten of vehicle 1's slots, two receivers each
    assert channel.pairs[(1, 3)][1] == channel.pairs[(3, 1)][1] == 0


def test_loss_share_is_the_configured_probability():
    spec = ChannelSpec(rate_hz=10.0, delay_s=0.0, loss=0.3, seed=4)
    positions = np.zeros((3, 3))
    positions[1, 0], positions[2, 1] = 5.0, 5.0
    channel, _ = _fly(spec, positions, 200.0)
    c = channel.counters
    n = c.lost + c.delivered
    sigma = math.sqrt(0.3 * 0.7 / n)
    assert abs(c.lost / n - 0.3) < 4 * sigma
    assert channel.lost_share == pytest.approx(c.lost / n)


def test_seeded_and_no_repeats():
    spec = ChannelSpec(rate_hz=2.0, delay_s=0.1, loss=0.5, seed=11)
    positions = np.array([[0.0, 0.0, 0.0], [10.0, 0.0, 0.0], [0.0, 10.0, 0.0]])
    a = _fly(spec, positions, 30.0)[1]
    b = _fly(spec, positions, 30.0)[1]
    assert a == b
    assert len(set(a)) == len(a)
    # a modem with nothing new to say stays silent
    channel = AcousticChannel(ChannelSpec(rate_hz=1.0, delay_s=0.0), (1, 2))
    channel.offer(1, 0.0, b"once")
    for k in range(500):
        channel.transmit_until(k * STEP_S, np.zeros((2, 3)))
    assert channel.counters.transmissions == 1
