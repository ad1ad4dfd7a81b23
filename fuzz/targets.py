"""The fuzz targets: each of our decoders and dispatchers, with the property it must keep.

A target builds its object once (``setup``), draws one input from an ``rng``
(``generate``) and feeds it (``feed``), which returns an :data:`Outcome`:

- ``accepted``: decoded or handled;
- ``rejected``: refused, and a counter of the target said so;
- ``pending``: part of a multi-frame DroneCAN transfer, kept for the frames to come;
- ``uncounted``: refused (or dropped) with no counter moving: a property violation.

Any exception escaping ``feed`` is a crash; for the ``fast.*`` targets, which hold a fast
codec against pymavlink or dronecan (:mod:`fuzz.crosscheck`), a disagreement is one too. The objects keep their state across inputs,
as they do on a link (a mission upload spans messages, DroneCAN transfers span frames).
"""

from __future__ import annotations

import gc
import random
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

from drivers.mavlink.protocol import GCS_SYSTEM_ID, dialect
from fuzz import inputs

Outcome = Literal["accepted", "rejected", "pending", "uncounted"]

ORIGIN = (63.44, 10.4, 0.0)
SENSOR_NAMES = {"pressure": "pressure", "gyro": "gyro", "imu": "imu", "ahrs": "ahrs", "dvl": "dvl", "usbl": "usbl", "gps": "gps"}
SENSOR_DELAYS_S = {"pressure": 0.02, "gyro": 0.01, "imu": 0.01}

_ID = {name: getattr(dialect, f"MAVLINK_MSG_ID_{name}") for name in (
    "HIL_SENSOR", "VISION_POSITION_DELTA", "VISION_POSITION_ESTIMATE", "HIL_GPS", "ATTITUDE", "HIL_STATE_QUATERNION",
    "HIL_ACTUATOR_CONTROLS", "HEARTBEAT", "COMMAND_LONG", "COMMAND_INT", "SET_MODE", "MANUAL_CONTROL",
    "SET_POSITION_TARGET_LOCAL_NED", "REQUEST_DATA_STREAM", "PARAM_REQUEST_LIST", "PARAM_REQUEST_READ", "PARAM_SET",
    "MISSION_COUNT", "MISSION_ITEM_INT", "MISSION_ITEM", "MISSION_REQUEST_LIST", "MISSION_REQUEST_INT",
    "MISSION_REQUEST", "MISSION_ACK", "MISSION_CLEAR_ALL", "MISSION_SET_CURRENT",
)}  # fmt: skip
HIL_IDS = tuple(_ID[n] for n in ("HIL_SENSOR", "VISION_POSITION_DELTA", "VISION_POSITION_ESTIMATE", "HIL_GPS", "ATTITUDE", "HIL_STATE_QUATERNION"))
GCS_IDS = tuple(_ID[n] for n in _ID if n not in ("HIL_SENSOR", "VISION_POSITION_DELTA", "VISION_POSITION_ESTIMATE", "HIL_GPS",
                                                  "HIL_STATE_QUATERNION", "HIL_ACTUATOR_CONTROLS", "ATTITUDE"))
#: the commands the ground-station server acts on, drawn often so their parameters get fuzzed
GCS_COMMANDS = (
    dialect.MAV_CMD_COMPONENT_ARM_DISARM, dialect.MAV_CMD_DO_SET_MODE, dialect.MAV_CMD_MISSION_START,
    dialect.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, dialect.MAV_CMD_REQUEST_MESSAGE, dialect.MAV_CMD_GET_HOME_POSITION,
    dialect.MAV_CMD_SET_MESSAGE_INTERVAL, dialect.MAV_CMD_DO_REPOSITION, dialect.MAV_CMD_NAV_WAYPOINT,
)  # fmt: skip


def _decoder_parser():
    from drivers.mavlink.parser import DatagramParser

    return DatagramParser()


def message_of(rng, parser, msg_ids: tuple[int, ...], *, system: int | None = None, component: int | None = None):
    """A decoded dialect message of one of ``msg_ids``: valid packet, random fields."""
    msg_id = rng.choice(msg_ids)
    payload = inputs.mavlink_payload(rng, msg_id)
    if rng.random() < 0.2:
        payload = payload.rstrip(b"\x00") or payload[:1]
    comp = component if component is not None else inputs.edge_int(rng, "B")
    sysid = system if system is not None else inputs.edge_int(rng, "B")
    msg = parser.decode_packet(inputs.mavlink2_packet(msg_id, payload, system=sysid, component=comp))
    assert msg is not None, f"a valid packet of message {msg_id} did not decode"
    return msg


#: each input is handled within this, s (the tests assert it; the long job reports the slowest)
INPUT_BUDGET_S = 0.050


@dataclass
class Target:
    name: str
    setup: Callable[[], Any]
    generate: Callable[[Any, Any], Any]  # (rng, state) → input
    feed: Callable[[Any, Any], Outcome]  # (state, input) → outcome


# ------------------------------------------------------------------------------------------
# MAVLink: the datagram parser


def _counts(counters, names) -> int:
    return sum(getattr(counters, n) for n in names)


_PARSER_REJECTS = ("bad", "unknown", "truncated")


def _parse_feed(parser, datagram: bytes) -> Outcome:
    before = _counts(parser.counters, _PARSER_REJECTS)
    packets_before = parser.counters.packets
    out = parser.parse(datagram)
    assert parser.counters.packets - packets_before == len(out), "packets counter disagrees with the messages returned"
    rejected = _counts(parser.counters, _PARSER_REJECTS) - before
    if rejected:
        return "rejected"
    # every byte must be in a returned packet, or something was dropped uncounted
    return "accepted" if b"".join(bytes(m.get_msgbuf()) for m in out) == datagram else "uncounted"


def _packet_input(rng, _state) -> bytes:
    kind = rng.randint(0, 3)
    if kind == 0:
        return inputs.raw_bytes(rng, 300)
    packet = inputs.valid_packet(rng)
    return packet if kind == 1 else inputs.mutate(rng, packet)


def _decode_packet_feed(parser, packet: bytes) -> Outcome:
    before = _counts(parser.counters, ("bad", "unknown"))
    msg = parser.decode_packet(packet)
    if msg is not None:
        return "accepted"
    return "rejected" if _counts(parser.counters, ("bad", "unknown")) == before + 1 else "uncounted"


# ------------------------------------------------------------------------------------------
# MAVLink: the HIL frame decoder and the pure HIL codecs


def _frame_decoder_setup():
    from drivers.mavlink.frames import FrameDecoder
    from drivers.mavlink.hil import Origin

    return FrameDecoder(Origin(*ORIGIN), dict(SENSOR_NAMES), dict(SENSOR_DELAYS_S)), _decoder_parser()


def _frame_decoder_input(rng, state):
    from drivers.mavlink.frames import AHRS_COMPONENT

    ids = HIL_IDS if rng.random() < 0.8 else inputs.MESSAGE_IDS
    return message_of(rng, state[1], ids, component=AHRS_COMPONENT if rng.random() < 0.5 else None)


#: FrameDecoder counters that are not refusals; every other counter is one (out_of_order, ...)
_FRAME_KEPT = ("frames", "truth", "samples")


def _frame_decoder_feed(state, msg) -> Outcome:
    """Each message moves exactly one event counter, or (a sensor message) returns its sample."""
    decoder = state[0]
    before = decoder.counters.as_dict()
    samples, tick = decoder.decode(msg)
    moved = {n: v - before[n] for n, v in decoder.counters.as_dict().items()}
    assert moved["samples"] == len(samples), "samples counter disagrees with the samples returned"
    events = sum(v for n, v in moved.items() if n != "samples")
    if msg.get_type() != "HIL_SENSOR" and len(samples) == 1 and events == 0:
        return "accepted"
    if events != 1:
        return "uncounted"
    assert (tick is not None) == bool(moved["frames"]), "a frame time without a counted frame"
    return "accepted" if moved["frames"] or moved["truth"] else "rejected"


def _hil_codec(kind: str) -> Target:
    """One pure HIL codec on messages of its type; None (a fix-less GPS, a non-positive DVL
    interval) is its rejection: these functions keep no counters, the FrameDecoder counts."""
    from drivers.mavlink import hil

    origin = hil.Origin(*ORIGIN)
    calls = {
        "actuator_command": ("HIL_ACTUATOR_CONTROLS", hil.actuator_command),
        "samples_from_hil_sensor": ("HIL_SENSOR", hil.samples_from_hil_sensor),
        "dvl_from_vision_position_delta": ("VISION_POSITION_DELTA", hil.dvl_from_vision_position_delta),
        "usbl_from_vision_position_estimate": ("VISION_POSITION_ESTIMATE", hil.usbl_from_vision_position_estimate),
        "gps_from_hil_gps": ("HIL_GPS", lambda m: hil.gps_from_hil_gps(m, origin)),
    }
    msg_type, call = calls[kind]

    def feed(parser, msg) -> Outcome:
        got = call(msg)
        if kind == "actuator_command":
            assert got.commands_norm.shape == (16,) and np.all(np.abs(got.commands_norm) <= 1.0), "commands outside [-1, 1]"
        return "rejected" if got is None else "accepted"

    return Target(f"hil.{kind}", _decoder_parser, lambda rng, parser: message_of(rng, parser, (_ID[msg_type],)), feed)


# ------------------------------------------------------------------------------------------
# MAVLink: the ground-station server (and its parameter and mission servers)


def gcs_server():
    """The server as tests/drivers/test_gcs_server.py builds it, after one control cycle."""
    from autopilot.loop import Mode
    from drivers.mavlink.gcs import GroundStationServer
    from drivers.mavlink.hil import Origin
    from sitl.scenario import load_scenario
    from sitl.vehicle_sim import SimulatedVehicle, build_autopilot

    scenario = load_scenario("seed-path1-t200")
    autopilot = build_autopilot(scenario, "computed-torque", mode=Mode.MANUAL, armed=False)
    vehicle = SimulatedVehicle(scenario)
    autopilot.push(vehicle.sense(), vehicle.t)
    autopilot.cycle(vehicle.t, link_t=0.0)
    return GroundStationServer(autopilot, Origin(*scenario.origin))


@dataclass
class GcsState:
    server: Any
    parser: Any
    packer: Any
    now_s: float = 0.0
    param_names: tuple[str, ...] = ()
    silent: dict[str, int] = field(default_factory=dict)


def _gcs_setup() -> GcsState:
    server = gcs_server()
    return GcsState(server, _decoder_parser(), dialect.MAVLink(None, srcSystem=1, srcComponent=1), param_names=tuple(server.params.params.names))


def _gcs_input(rng, state: GcsState):
    """A message a ground station might send, its fields at the edges, but addressed to us
    (0 or 1) and naming a command or parameter we know more often than chance would."""
    sysid = GCS_SYSTEM_ID if rng.random() < 0.9 else None  # the others are refused as unauthorised
    msg = message_of(rng, state.parser, GCS_IDS if rng.random() < 0.85 else inputs.MESSAGE_IDS, system=sysid)
    if hasattr(msg, "target_system") and rng.random() < 0.8:
        msg.target_system = rng.choice((0, 1))
    if hasattr(msg, "target_component") and rng.random() < 0.8:
        msg.target_component = rng.choice((0, 1))
    if msg.get_type() in ("COMMAND_LONG", "COMMAND_INT") and rng.random() < 0.8:
        msg.command = rng.choice(GCS_COMMANDS)
    if msg.get_type() == "HEARTBEAT" and rng.random() < 0.5:
        msg.type = dialect.MAV_TYPE_GCS
    if hasattr(msg, "mission_type") and rng.random() < 0.6:
        msg.mission_type = 0
    if msg.get_type() in ("PARAM_SET", "PARAM_REQUEST_READ") and rng.random() < 0.6:
        msg.param_id = rng.choice(state.param_names).encode("ascii")
    return msg


#: counters that move when the server refuses what it got
_GCS_REFUSALS = ("ignored", "unauthorised", "commands_refused", "commands_unsupported", "guided_refused")


def _all_counts(server) -> tuple[dict, dict, dict]:
    return server.counters.as_dict(), server.params.counters.as_dict(), server.missions.counters.as_dict()


def _gcs_feed(state: GcsState, msg) -> Outcome:
    server = state.server
    state.now_s += 0.01
    before = _all_counts(server)
    replies = server.handle(msg, state.now_s)
    replies += server.poll(state.now_s)  # telemetry and retries from the state the input left
    for reply in replies:  # what the link would send must pack
        reply.pack(state.packer)
    after = _all_counts(server)
    gcs, params, missions = ({k: a[k] - b[k] for k in a} for a, b in zip(after, before))
    if any(gcs.get(n) for n in _GCS_REFUSALS) or params["unknown"] or params["sets_refused"] or missions["rejected"]:
        return "rejected"
    if any(replies) or any(gcs.values()) or any(params.values()) or any(missions.values()):
        return "accepted"
    kind = msg.get_type()
    state.silent[kind] = state.silent.get(kind, 0) + 1
    return "uncounted"


# ------------------------------------------------------------------------------------------
# DroneCAN

#: the types our CAN side reads or sends, drawn often
CAN_TYPES = (
    "uavcan.equipment.esc.Status", "uavcan.protocol.NodeStatus", "uavcan.equipment.air_data.StaticPressure",
    "uavcan.equipment.ahrs.Solution", "uavcan.equipment.esc.RawCommand", "uavcan.equipment.air_data.StaticTemperature",
)  # fmt: skip
PILOT_NODE_ID = 10


def _senders(ids=(PILOT_NODE_ID, 20, 21, 22, 23, 24, 25, 30, 31, 99)):
    from drivers.can.dronecan_codec import DroneCanNode

    return [DroneCanNode(i) for i in ids]


_CAN_REJECTS = ("malformed", "unknown_type", "own", "anonymous")


def _can_outcome(before: int, after: int, received: bool) -> Outcome:
    if received:
        return "accepted"
    return "rejected" if after > before else "pending"


@dataclass
class CanState:
    node: Any
    senders: list
    t: float = 0.0


def _can_decode_setup() -> CanState:
    from drivers.can.dronecan_codec import DroneCanNode

    return CanState(DroneCanNode(PILOT_NODE_ID), _senders())


def _can_input(rng, state) -> list:
    return inputs.can_frames(rng, state.senders, CAN_TYPES)


def _can_decode_feed(state: CanState, frames: list) -> Outcome:
    from drivers.can.dronecan_codec import ESC_STATUS, esc_telemetry, samples_from

    node = state.node
    before = _counts(node.counters, _CAN_REJECTS)
    got_any = False
    for frame in frames:
        state.t += 0.001
        got = node.decode(frame)
        if got is None:
            continue
        got_any = True
        samples_from(got, state.t, delays_s={"pressure": 0.02, "ahrs": 0.005}, names=dict(SENSOR_NAMES))
        if got.type_name == ESC_STATUS:
            esc_telemetry(got, state.t)
    return _can_outcome(before, _counts(node.counters, _CAN_REJECTS), got_any)


def _pilot_esc_setup() -> CanState:
    from drivers.can.links import links_from_config
    from drivers.can.thrusters import PilotEscLink
    from drivers.replay import OfflineCanLink

    links = links_from_config({"thrusters": {"link": "can"}, "can": {"interface": "virtual", "channel": "fuzz", "node_id": PILOT_NODE_ID}})
    return CanState(PilotEscLink(links, 6, 0.01, clock=lambda: 0.0, link=OfflineCanLink()), _senders())


def _pilot_esc_feed(state: CanState, frames: list) -> Outcome:
    link = state.node
    counters = link.node.counters
    before = _counts(counters, _CAN_REJECTS) + link.unknown_nodes
    received = False
    for frame in frames:
        state.t += 0.001
        frames_before = counters.transfers
        got = link.handle_frame(frame, state.t)
        received |= got is not None or counters.transfers > frames_before
    return _can_outcome(before, _counts(counters, _CAN_REJECTS) + link.unknown_nodes, received)


class FrameFeed:
    """A CAN link stand-in whose ``recv`` hands over the frames given to it."""

    def __init__(self) -> None:
        self.frames: list = []

    def recv(self, *_args, **_kwargs) -> list:
        frames, self.frames = self.frames, []
        return frames

    def send(self, frames) -> int:
        return len(frames)

    def close(self) -> None:
        pass


def _sim_esc_setup() -> CanState:
    from autopilot.allocation import ThrusterLayout
    from drivers.can.links import links_from_config
    from drivers.can.sim_nodes import SimEscNodes
    from sitl.scenario import load_scenario

    links = links_from_config({"thrusters": {"link": "can"}, "can": {"interface": "virtual", "channel": "fuzz", "node_id": PILOT_NODE_ID}})
    layout = ThrusterLayout.from_specs(load_scenario("seed-path1-t200").vehicle.thrusters)
    return CanState(SimEscNodes(links, layout, 0.01, link=FrameFeed()), _senders())


def _sim_esc_feed(state: CanState, frames: list) -> Outcome:
    escs = state.node
    counters = escs.listener.counters
    before = _counts(counters, _CAN_REJECTS) + escs.foreign_commands
    transfers = counters.transfers
    state.t += 0.001
    escs.link.frames = list(frames)
    escs.poll(state.t)
    raw = escs.escs._raw
    assert np.all(np.abs(raw) <= 8191) and np.all(np.isfinite(raw)), "an ESC command outside ±8191"
    return _can_outcome(before, _counts(counters, _CAN_REJECTS) + escs.foreign_commands, counters.transfers > transfers)


# ------------------------------------------------------------------------------------------


def all_targets() -> list[Target]:
    return [
        Target("mavlink.DatagramParser.parse", _decoder_parser, lambda rng, _s: inputs.datagram(rng), _parse_feed),
        Target("mavlink.DatagramParser.decode_packet", _decoder_parser, _packet_input, _decode_packet_feed),
        Target("mavlink.FrameDecoder.decode", _frame_decoder_setup, _frame_decoder_input, _frame_decoder_feed),
        *(_hil_codec(k) for k in ("actuator_command", "samples_from_hil_sensor", "dvl_from_vision_position_delta",
                                  "usbl_from_vision_position_estimate", "gps_from_hil_gps")),
        Target("mavlink.GroundStationServer.handle", _gcs_setup, _gcs_input, _gcs_feed),
        Target("can.DroneCanNode.decode", _can_decode_setup, _can_input, _can_decode_feed),
        Target("can.PilotEscLink.handle_frame", _pilot_esc_setup, _can_input, _pilot_esc_feed),
        Target("can.SimEscNodes.poll", _sim_esc_setup, _can_input, _sim_esc_feed),
        *_fast_targets(),
    ]


def timed_feed(target: Target, state, given) -> tuple[Outcome, float]:
    """``target.feed(state, given)`` and what it cost, s: this thread's CPU time, with the
    garbage collector paused, so a full collection of the whole heap or another process on
    the machine is not billed to the input (a hang in a decoder still is)."""
    enabled = gc.isenabled()
    gc.disable()
    t0 = time.thread_time()
    try:
        return target.feed(state, given), time.thread_time() - t0
    finally:
        if enabled:
            gc.enable()


def feed_timed(target: Target, state, given) -> Outcome:
    """``target.feed(state, given)``, asserting it cost at most :data:`INPUT_BUDGET_S`."""
    outcome, elapsed = timed_feed(target, state, given)
    assert elapsed < INPUT_BUDGET_S, f"{target.name} took {elapsed * 1e3:.1f} ms on {given!r}"
    return outcome


def target(name: str) -> Target:
    for t in all_targets():
        if t.name == name:
            return t
    raise KeyError(name)


__all__ = ["INPUT_BUDGET_S", "FrameFeed", "Outcome", "Target", "all_targets", "feed_timed", "gcs_server", "message_of", "target", "timed_feed"]


# ------------------------------------------------------------------------------------------
# the fast codecs against their references (fuzz.crosscheck): a disagreement raises, a crash


@dataclass
class PairState:
    pair: Any
    sequence: list = field(default_factory=lambda: [0])


def _pair_setup() -> PairState:
    from fuzz.crosscheck import ParserPair

    return PairState(ParserPair())


def _unread_packet_input(rng, _state) -> bytes:
    """A packet of any message of the dialect: whole (more than half), damaged or noise."""
    roll = rng.random()
    if roll < 0.1:
        return inputs.raw_bytes(rng, 300)
    packet = inputs.valid_packet(rng)
    return packet if roll < 0.6 else inputs.mutate(rng, packet)


def _fast_packet_input(rng, _state) -> bytes:
    packet = inputs.hot_packet(rng)
    roll = rng.random()
    if roll < 0.5:
        return packet
    if roll < 0.6:
        return inputs.raw_bytes(rng, 60)
    return inputs.mutate(rng, packet)


def _fast_pack_input(rng, state: PairState):
    name, values = inputs.hot_fields(rng, state.pair.reference)
    return name, values, rng.getrandbits(8), inputs.edge_int(rng, "B"), inputs.edge_int(rng, "B")


def _fast_pack_feed(_state, given) -> Outcome:
    from drivers.mavlink.fastcodec import BY_NAME, FAST_CLASSES
    from fuzz.crosscheck import pack_pair

    name, values, seq, system, component = given
    try:
        fast, reference = FAST_CLASSES[name](*values), BY_NAME[name].cls(*values)
    except (TypeError, ValueError):
        return "rejected"  # neither constructor checks values: a wrong count only
    return pack_pair(fast, reference, seq=seq, system=system, component=component)


def _fast_pack_wire_feed(_state, given) -> Outcome:
    from drivers.mavlink.fastcodec import BY_NAME
    from fuzz.crosscheck import pack_wire_pair

    name, values, seq, system, component = given
    try:
        reference = BY_NAME[name].cls(*values)
    except (TypeError, ValueError):
        return "rejected"
    return pack_wire_pair(reference, seq=seq, system=system, component=component)


def _pack_controls_input(rng, _state):
    """Thrusters on distinct channels with their units, pulses at the edges of float32 and
    beyond (NaN, inf, huge), a stamp from negative to past uint64, the armed and lockstep bits."""
    from drivers.mavlink.hil import ActuatorChannels

    n = rng.randint(1, 16)
    channels = ActuatorChannels(tuple(rng.sample(range(16), n)), np.array([rng.uniform(1400.0, 1600.0) for _ in range(n)]),
                                np.array([rng.choice((400.0, rng.uniform(1e-3, 600.0))) for _ in range(n)]))
    pwm = np.array([rng.uniform(1000.0, 2000.0) if rng.random() < 0.7 else _edge_float_wide(rng) for _ in range(n)])
    roll = rng.random()
    t_s = rng.uniform(0.0, 1e5) if roll < 0.8 else rng.choice((0.0, -1e-6, -5.0, 1.8446744073709552e13, 9.3e12, 1e300))
    return channels, t_s, pwm, rng.random() < 0.5, rng.random() < 0.7, rng.getrandbits(8), inputs.edge_int(rng, "B"), inputs.edge_int(rng, "B")


def _edge_float_wide(rng) -> float:
    """A float for a pulse: float32's edges, or a double beyond them."""
    return inputs.edge_float(rng, "f") if rng.random() < 0.6 else inputs.edge_float(rng, "d")


def _pack_controls_feed(_state, given) -> Outcome:
    from fuzz.crosscheck import pack_controls_pair

    channels, t_s, pwm, armed, lockstep, seq, system, component = given
    return pack_controls_pair(channels, t_s, pwm, armed=armed, lockstep=lockstep, seq=seq, system=system, component=component)


def _answer_lane_setup():
    from drivers.mavlink.hil import ActuatorChannels
    from fuzz.crosscheck import AnswerLanePair

    rng = random.Random("answer lane channels")
    n = 8
    return AnswerLanePair(ActuatorChannels(tuple(rng.sample(range(16), n)), np.array([rng.uniform(1400.0, 1600.0) for _ in range(n)]),
                                           np.array([rng.uniform(300.0, 500.0) for _ in range(n)])))


def _answer_datagram(rng, _state) -> bytes:
    """A HIL_ACTUATOR_CONTROLS alone (edge controls, stamps, flags and modes; trailing zeros
    cut), from one of a few senders, or damaged, cut, with another message, or another
    hot datagram."""
    from drivers.mavlink.protocol import dialect

    roll = rng.random()
    if roll < 0.15:
        return inputs.hot_datagram(rng)
    controls = [inputs.edge_float(rng, "f") if rng.random() < 0.3 else (rng.uniform(-1.2, 1.2) if rng.random() < 0.7 else 0.0) for _ in range(16)]
    msg = dialect.MAVLink_hil_actuator_controls_message(inputs.edge_int(rng, "Q"), controls, inputs.edge_int(rng, "B"), inputs.edge_int(rng, "Q"))
    mav = dialect.MAVLink(None, srcSystem=rng.choice((1, 1, 2)), srcComponent=rng.choice((1, 1, 190)))
    mav.seq = rng.getrandbits(8)
    packet = bytes(msg.pack(mav))
    roll = rng.random()
    if roll < 0.6:
        return packet
    if roll < 0.8:
        return inputs.mutate(rng, packet)
    return packet + inputs.valid_packet(rng) if rng.random() < 0.5 else inputs.valid_packet(rng) + packet


def _close_packets_input(rng, _state):
    """A frame's close: poses and rates from everyday to float64's edges, missing sensors,
    stamps from negative to huge, a frame count for the truth's schedule."""
    from drivers.mavlink.frames import SampleFields
    from drivers.mavlink.hil import Origin

    def vector(size: int, scale: float):
        return np.array([rng.gauss(0.0, scale) if rng.random() < 0.85 else inputs.edge_float(rng, "d") for _ in range(size)])

    origin = Origin(rng.uniform(-80.0, 80.0), rng.uniform(-180.0, 180.0), rng.uniform(-10.0, 500.0))
    part = SampleFields([], None if rng.random() < 0.3 else (rng.uniform(9e4, 3e6) if rng.random() < 0.85 else inputs.edge_float(rng, "d")),
                        None if rng.random() < 0.3 else vector(3, 1.0), None if rng.random() < 0.3 else vector(3, 10.0))
    t_s = rng.uniform(0.0, 1e4) if rng.random() < 0.9 else rng.choice((0.0, -1e-6, -3.0, 9.3e12, 1.9e13, 1e300, float("nan")))
    scale = 10.0 ** rng.randint(-2, 4)
    accel = None if rng.random() < 0.3 else vector(3, 10.0 * scale)
    return (origin, rng.choice((1, 2, 10)), rng.randint(0, 30), t_s, part, vector(6, scale), vector(6, scale), accel,
            rng.getrandbits(8), inputs.edge_int(rng, "B"), inputs.edge_int(rng, "B"))


def _close_packets_feed(_state, given) -> Outcome:
    from fuzz.crosscheck import close_packets_pair

    origin, truth_every, frames_before, t_s, part, eta, nu, accel, seq, system, component = given
    return close_packets_pair(origin, truth_every, frames_before, t_s, part, eta, nu, accel, seq=seq, system=system, component=component)


def _raw_command_encode_input(rng, _state):
    return inputs.raw_command_values(rng), rng.randint(1, 127), rng.randint(0, 40), rng.randint(0, 31)


def _raw_command_encode_feed(_state, given) -> Outcome:
    from fuzz.crosscheck import raw_command_encode

    values, node_id, transfer_id, priority = given
    return raw_command_encode(values, node_id=node_id, transfer_id=transfer_id, priority=priority)


def _esc_status_encode_input(rng, _state):
    return inputs.esc_status_values(rng), rng.randint(1, 127), rng.randint(0, 40), rng.randint(0, 31)


def _esc_status_encode_feed(_state, given) -> Outcome:
    from fuzz.crosscheck import esc_status_encode

    values, node_id, transfer_id, priority = given
    return esc_status_encode(values, node_id=node_id, transfer_id=transfer_id, priority=priority)


def _fast_targets() -> list[Target]:
    from fuzz import crosscheck

    RAW, STATUS = "uavcan.equipment.esc.RawCommand", "uavcan.equipment.esc.Status"
    return [
        Target("fast.mavlink.parse", _pair_setup, lambda rng, s: inputs.hot_datagram(rng, s.sequence), lambda s, d: s.pair.parse(d)),
        Target("fast.mavlink.decode_packet", _pair_setup, _fast_packet_input, lambda s, p: s.pair.decode_packet(p)),
        Target("fast.mavlink.decode_packet_unread", lambda: PairState(crosscheck.UnreadPair()), _unread_packet_input,
               lambda s, p: s.pair.decode_packet(p)),
        Target("fast.mavlink.pack", _pair_setup, _fast_pack_input, _fast_pack_feed),
        Target("fast.mavlink.pack_wire", _pair_setup, _fast_pack_input, _fast_pack_wire_feed),
        Target("fast.mavlink.pack_controls", lambda: None, _pack_controls_input, _pack_controls_feed),
        Target("fast.mavlink.answer_lane", _answer_lane_setup, _answer_datagram, lambda s, d: s.feed(d)),
        Target("fast.mavlink.close_packets", lambda: None, _close_packets_input, _close_packets_feed),
        Target("fast.dronecan.raw_command_encode", lambda: None, _raw_command_encode_input, _raw_command_encode_feed),
        Target("fast.dronecan.raw_command_decode", lambda: None, lambda rng, _s: inputs.dronecan_payload(rng, RAW),
               lambda _s, p: crosscheck.raw_command_decode(p)),
        Target("fast.dronecan.esc_status_decode", lambda: None, lambda rng, _s: inputs.dronecan_payload(rng, STATUS),
               lambda _s, p: crosscheck.esc_status_decode(p)),
        Target("fast.dronecan.esc_status_encode", lambda: None, _esc_status_encode_input, _esc_status_encode_feed),
        Target("fast.dronecan.node_decode", crosscheck.NodePair, lambda rng, _s: inputs.thruster_transfer_frames(rng),
               lambda s, frames: s.feed(frames)),
    ]
