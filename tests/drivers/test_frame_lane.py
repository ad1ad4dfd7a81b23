"""The pilot's frame lane (drivers/mavlink/frames.py, FrameLane) reads a lockstep frame
without messages; it must do what the messages would.

Two pilots built alike are fed the same stream of simulator datagrams, one through its
parser and ``on_hil_message`` message by message (as a replay feeds a record), the other
through the lane where the lane takes a datagram and through its parser where it does not.
The stream is a flight's frames with what a link does to them mixed in: frames sent again,
frames from the past, a stamp leaping seconds ahead, an attitude from another component,
damaged and cut datagrams, and the frames that carry a DVL or USBL report (not the lane's).
After every datagram the two pilots' counters (link parser, frame decoder, filter) and
sequence accounting must be equal, and at the end their answers and every period's outputs,
bit for bit.
"""

from __future__ import annotations

import dataclasses
import random

import numpy as np

from drivers.mavlink.fastcodec import pack_fields
from drivers.mavlink.frames import AHRS_COMPONENT, FrameEncoder, FrameLane
from drivers.mavlink.hil import SENSOR_LAYOUT, hil_sensor_fields
from drivers.mavlink.protocol import dialect
from drivers.pilot import Pilot, recorded_clock
from drivers.pilot.links import OfflineLink
from drivers.replay import outputs_of
from drivers.sim import origin_of
from sitl.scenario import load_scenario
from sitl.vehicle_sim import SimulatedVehicle

SCENARIO = "seed-path1-t200"


def _pilot(scenario, now):
    pilot = Pilot(scenario.autopilot, "computed-torque", hil_link=OfflineLink(), gcs_link=OfflineLink(), lockstep=True,
                  clock=recorded_clock(lambda: now[0]), log=lambda *_: None)
    assert pilot.autopilot.arm()[0]
    return pilot


def _stream(scenario, seed: int, steps: int) -> list[bytes]:
    """The simulator's datagrams, flown open loop at hover thrust, with a link's damage."""
    rng = random.Random(seed)
    vehicle = SimulatedVehicle(scenario)
    dvl = next(m for m in scenario.estimation.sensors if m.kind == "dvl")
    encoder = FrameEncoder(origin_of(scenario), dvl_period_s=1.0 / dvl.rate_hz, truth_every=10)
    mav = dialect.MAVLink(None, srcSystem=1, srcComponent=AHRS_COMPONENT)
    other = dialect.MAVLink(None, srcSystem=1, srcComponent=dialect.MAV_COMP_ID_AUTOPILOT1 + 5)
    out: list[bytes] = []
    sent: list[bytes] = []
    for k in range(steps):
        t = vehicle.t
        frame = encoder.encode_fields(t, vehicle.sense(), vehicle.eta_ned, vehicle.nu_body)
        packets = []
        for layout, fields in frame:
            sender = other if layout.name == "ATTITUDE" and rng.random() < 0.05 else mav
            packets.append(pack_fields(sender, layout, fields))
            sender.seq = (sender.seq + 1) % 256
        datagram = b"".join(packets)
        out.append(datagram)
        sent.append(datagram)
        roll = rng.random()
        if roll < 0.05:
            out.append(datagram)  # sent again: the answer was lost
        elif roll < 0.08 and len(sent) > 3:
            out.append(sent[-3])  # from the past
        elif roll < 0.10:
            damaged = bytearray(datagram)
            damaged[rng.randrange(len(damaged))] ^= 1 << rng.randrange(8)
            out.append(bytes(damaged))
        elif roll < 0.12:
            out.append(datagram[: rng.randrange(1, len(datagram))])
        if k in (150, 151):  # one stamp 3 s ahead, twice: refused leaps
            out.append(pack_fields(mav, SENSOR_LAYOUT, hil_sensor_fields(t + 3.0, pressure_pa=2.0e5)))
            mav.seq = (mav.seq + 1) % 256
        vehicle.advance(vehicle.actuate(pwm_wire_us=np.full(vehicle.layout.n, 1500.0)))
    return out


def test_the_lane_does_what_the_messages_would():
    scenario = dataclasses.replace(load_scenario(SCENARIO), duration_s=4.0)
    datagrams = _stream(scenario, seed=11, steps=400)
    now = [100.0]
    by_message, by_lane = _pilot(scenario, now), _pilot(scenario, now)
    nav = by_lane.autopilot.navigation
    lane = FrameLane(by_lane.decoder, by_lane.hil.parser, {s.name: i for i, s in enumerate(nav.config.sensors)})
    assert lane.usable
    by_lane.lane = lane
    taken = 0
    for i, datagram in enumerate(datagrams):
        now[0] += 0.001
        for msg in by_message.hil.parser.parse(datagram):
            by_message.on_hil_message(msg, by_message._heard("hil", bytes(msg.get_msgbuf())))
        frame = lane.take(datagram)
        if frame is None:
            for msg in by_lane.hil.parser.parse(datagram):
                by_lane.on_hil_message(msg, by_lane._heard("hil", bytes(msg.get_msgbuf())))
        else:
            taken += 1
            by_lane.on_lane_frame(frame)
        assert by_lane.counters() == by_message.counters(), f"datagram {i}"
        assert {k: v.as_dict() for k, v in by_lane.hil.parser.senders.items()} == {k: v.as_dict() for k, v in by_message.hil.parser.senders.items()}
        assert by_lane.autopilot.navigation.report() == by_message.autopilot.navigation.report(), f"datagram {i}"
    # the lane took most frames, and the rest went to the parser (DVL and USBL reports, damage)
    assert 0.6 * len(datagrams) < taken < len(datagrams)
    c = by_message.decoder.counters
    assert c.out_of_order > 0 and c.future == 2 and c.ignored > 0 and by_message.resent > 0
    assert by_message.hil.parser.counters.bad > 0 and by_message.hil.parser.counters.truncated > 0
    assert by_lane.resent == by_message.resent and by_lane.cycles == by_message.cycles > 300
    assert by_lane.hil.sent == by_message.hil.sent  # every answer, bit for bit
    a, b = outputs_of(by_message), outputs_of(by_lane)
    assert a.keys() == b.keys()
    for key in a:
        assert np.array_equal(a[key], b[key], equal_nan=True), key
