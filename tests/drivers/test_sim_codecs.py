"""The simulator's two compiled codecs do what the readable paths do, byte for byte.

- ``FrameEncoder.close_packets`` packs a frame's truth (HIL_STATE_QUATERNION) and its closing
  HIL_SENSOR in one compiled call. Held to ``close_fields`` + ``pack_fields`` (which the
  conformance test holds to pymavlink's own classes) over random poses and rates, values at
  the int16 clamps and their half-way points, missing sensors, and the values pymavlink
  refuses or that are not finite (the compiled call hands those to the readable path).
- ``AnswerLane`` reads a lockstep answer without a message. Held to the parser's messages,
  ``actuator_command`` and ``ActuatorChannels.pwm_us`` over random controls (NaN, ±inf,
  beyond ±1, trailing zeros cut), stamps and flags past int64, and damaged datagrams, with
  the parser's counters equal after every datagram.
"""

from __future__ import annotations

import random

import numpy as np
import pytest

import drivers.mavlink.frames as frames
from drivers.mavlink.frames import FrameEncoder, SampleFields
from drivers.mavlink.hil import ActuatorChannels, Origin
from drivers.mavlink.protocol import dialect
from fuzz.crosscheck import AnswerLanePair, close_by_fields
from sitl.scenario import load_scenario
from sitl.vehicle_sim import build_autopilot


def _pair(truth_every: int):
    origin = Origin(47.3769, 8.5417, 408.0)
    return (FrameEncoder(origin, truth_every=truth_every), dialect.MAVLink(None, srcSystem=1, srcComponent=dialect.MAV_COMP_ID_IMU),
            FrameEncoder(origin, truth_every=truth_every), dialect.MAVLink(None, srcSystem=1, srcComponent=dialect.MAV_COMP_ID_IMU))


def _outcome(fn):
    try:
        return fn()
    except Exception as exc:  # the readable path's refusal: both must refuse alike
        return type(exc)


@pytest.mark.parametrize("truth_every", [1, 3])
def test_the_compiled_close_packs_what_the_fields_pack(monkeypatch, truth_every):
    rng = np.random.default_rng(11 + truth_every)
    fast, fast_mav, slow, slow_mav = _pair(truth_every)
    ran = []
    kernel = frames._pack_closing
    monkeypatch.setattr(frames, "_pack_closing", lambda *args: (ran.append(kernel(*args)), ran[-1])[1])
    edges = [32767.0, 32767.5, 32766.5, -32768.0, -32768.5, -32767.5, 1e6, -1e6, 0.5, -0.5, 1.5, 2.5]
    for k in range(3000):
        t = 0.01 * k + float(rng.uniform(0.0, 2e-3))
        eta = rng.normal(size=6) * np.array([40.0, 40.0, 8.0, 0.5, 0.4, 4.0]) * 10.0 ** rng.integers(-2, 3)
        nu = rng.normal(size=6) * 10.0 ** rng.integers(-3, 3)
        accel = None if rng.random() < 0.3 else rng.normal(size=3) * 10.0 ** rng.integers(-1, 6)
        if k % 7 == 0:  # velocities at the cm/s clamps and their half-way points (round half to even)
            nu[0:3] = np.array([rng.choice(edges) for _ in range(3)]) / 100.0
            eta[3:6] = 0.0
        if accel is not None and k % 11 == 0:
            accel = np.array([rng.choice(edges) for _ in range(3)]) * 9.80665 / 1000.0
        pressure = None if rng.random() < 0.3 else float(rng.choice([0.0, rng.uniform(9e4, 3e6)]))
        gyro = None if rng.random() < 0.3 else rng.normal(size=3)
        imu = None if rng.random() < 0.3 else rng.normal(size=3) * 20.0
        if k % 97 == 0:  # what the fast path hands back: not finite, beyond float32, far off the origin, signing
            choice = k // 97 % 4
            if choice == 0 and gyro is not None:
                gyro = gyro.copy()
                gyro[1] = np.nan
            elif choice == 1 and imu is not None:
                imu = imu.copy()
                imu[0] = 1e39
            elif choice == 2:
                eta[0] = 3e7  # a latitude int32 cannot hold in 1e-7 degrees
        part = SampleFields([], pressure, gyro, imu)
        a = _outcome(lambda: fast.close_packets(fast_mav, t, part, eta, nu, accel))
        b = _outcome(lambda: close_by_fields(slow, slow_mav, t, part, eta, nu, accel))
        assert a == b, f"step {k}"
        assert (fast_mav.seq, fast._frames) == (slow_mav.seq, slow._frames), f"step {k}"
    # the compiled call took nearly every frame, and handed back the few it must
    assert len(ran) == 3000 and 2900 < sum(r > 0 for r in ran) < 3000


def test_a_signing_link_or_a_negative_stamp_takes_the_readable_path():
    fast, fast_mav, slow, slow_mav = _pair(1)
    part = SampleFields([], 1.0e5, np.ones(3), np.ones(3))
    eta, nu = np.zeros(6), np.ones(6)
    assert _outcome(lambda: fast.close_packets(fast_mav, -1.0, part, eta, nu, None)) == _outcome(lambda: close_by_fields(slow, slow_mav, -1.0, part, eta, nu, None))
    for mav in (fast_mav, slow_mav):
        mav.signing.secret_key = bytes(32)
        mav.signing.sign_outgoing = True
        mav.signing.link_id = 1
        mav.signing.timestamp = 1
    a = fast.close_packets(fast_mav, 1.0, part, eta, nu, None)
    b = close_by_fields(slow, slow_mav, 1.0, part, eta, nu, None)
    assert a == b and all(len(p) > 13 + 2 for p in a) and a[0][2] & dialect.MAVLINK_IFLAG_SIGNED


def _controls(rng: random.Random) -> list[float]:
    pool = [0.0, -0.0, 1.0, -1.0, 1.5, -7.0, float("nan"), float("inf"), -float("inf"), 1e-40, 0.999999]
    return [rng.choice(pool) if rng.random() < 0.2 else (rng.uniform(-1.2, 1.2) if rng.random() < 0.8 else 0.0) for _ in range(16)]


def test_the_answer_lane_reads_what_the_messages_say():
    """Each datagram through the lane (or, where it does not take one, the parser) and
    through pymavlink's messages: fuzz.crosscheck.AnswerLanePair checks the counters and
    senders after every datagram and each taken answer's stamp, flags, armed bit and pulses."""
    rng = random.Random(5)
    layout = build_autopilot(load_scenario("bluerov2-heavy-survey"), "computed-torque").actuation.layout
    pair = AnswerLanePair(ActuatorChannels.from_layout(layout))
    sender = dialect.MAVLink(None, srcSystem=1, srcComponent=1)
    other = dialect.MAVLink(None, srcSystem=1, srcComponent=1)
    outcomes = []
    for k in range(3000):
        time_usec = rng.choice([rng.randrange(0, 1 << 40), (1 << 64) - 1, 1 << 63, 0])
        flags = rng.choice([0, 1, 3, (1 << 64) - 1])
        mode = rng.choice([0, dialect.MAV_MODE_FLAG_SAFETY_ARMED, 255])
        controls = _controls(rng) if k % 5 else [0.0] * 16  # all zero: the payload cut to its stamp
        packet = dialect.MAVLink_hil_actuator_controls_message(time_usec, controls, mode, flags).pack(sender)
        sender.seq = (sender.seq + 1) % 256
        datagram = packet
        roll = rng.random()
        if roll < 0.05:
            damaged = bytearray(packet)
            damaged[rng.randrange(len(damaged))] ^= 1 << rng.randrange(8)
            datagram = bytes(damaged)
        elif roll < 0.08:
            datagram = packet[: rng.randrange(1, len(packet))]
        elif roll < 0.11:  # two messages in one datagram: not the lane's
            datagram = packet + dialect.MAVLink_heartbeat_message(0, 0, 0, 0, 0, 3).pack(other)
        outcomes.append(pair.feed(datagram))
    taken = outcomes.count("accepted")
    assert taken == pair.lane.frames and 2500 < taken < 3000
