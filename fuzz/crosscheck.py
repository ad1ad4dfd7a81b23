"""The fast codecs held against their references, one input at a time.

- MAVLink (:mod:`drivers.mavlink.fastcodec`): a :class:`~drivers.mavlink.parser.DatagramParser`
  with the fast path and one without (pymavlink alone) parse the same datagram, or decode
  the same packet; they must return the same messages (class, every attribute, floats bit
  for bit, header, buffers), move the same counters (ours, the per-sender sequence
  accounting, and pymavlink's protocol counters), and leave the same parser state. The fast
  encoder must write pymavlink's packet and leave the message as pymavlink's ``pack`` does.
- DroneCAN (:mod:`drivers.can.fast_dronecan`): RawCommand and esc.Status payloads encode
  to the bits ``dronecan`` writes and decode to the values it reads, or are refused by both.

Each check raises :class:`Mismatch` naming what differs; it returns the outcome for the
fuzz table.
"""

from __future__ import annotations

import struct

import numpy as np

from drivers.mavlink.parser import DatagramParser
from drivers.mavlink.protocol import dialect


class Mismatch(AssertionError):
    """The fast codec and its reference disagree."""


def canonical(value):
    """A value with every float as its bits, recursively (NaN payloads and -0.0 count)."""
    if isinstance(value, float):
        return ("f", struct.pack("<d", value))
    if isinstance(value, (list, tuple)):
        return (type(value).__name__, tuple(canonical(v) for v in value))
    if isinstance(value, dict):
        return ("d", tuple(sorted((k, canonical(v)) for k, v in value.items())))
    if isinstance(value, (bytes, bytearray)):
        return (type(value).__name__, bytes(value))
    if isinstance(value, dialect.MAVLink_header):
        return ("header", canonical(vars(value)))
    if isinstance(value, dialect.MAVLink_message):
        return message_state(value)
    return (type(value).__name__, value)


def message_state(msg) -> tuple:
    """Everything a message object holds: its class and all its attributes."""
    return (type(msg).__module__, type(msg).__qualname__, canonical(dict(vars(msg))))


def _protocol_state(mav) -> dict:
    signing = mav.signing
    return {
        "total_packets_received": mav.total_packets_received,
        "total_bytes_received": mav.total_bytes_received,
        "total_receive_errors": mav.total_receive_errors,
        "have_prefix_error": mav.have_prefix_error,
        "pending": bytes(mav.buf[mav.buf_index :]),
        "expected_length": mav.expected_length,
        "signing": (signing.sig_count, signing.goodsig_count, signing.badsig_count, signing.unsigned_count, signing.reject_count),
    }


def parser_state(parser: DatagramParser, senders=None) -> dict:
    """The parser's counters and protocol state, and the sequence accounting of ``senders``
    ((system, component) keys; None: all)."""
    keys = parser.senders.keys() if senders is None else senders
    return {
        "counters": parser.counters.as_dict(),
        "senders": {k: _sender(parser, k) for k in keys},
        "protocol": _protocol_state(parser.mav),
    }


def _sender(parser: DatagramParser, key) -> tuple | None:
    s = parser.senders.get(key)
    return None if s is None else (s.last_seq, s.packets, s.lost, s.dup, s._behind)


def _same(what: str, fast, reference) -> None:
    if fast != reference:
        raise Mismatch(f"{what}: fast {fast!r} != reference {reference!r}")


def _same_messages(fast: list, reference: list) -> None:
    _same("message count", len(fast), len(reference))
    for i, (a, b) in enumerate(zip(fast, reference)):
        if message_state(a) != message_state(b):
            raise Mismatch(f"message {i} ({b.get_type()}): fast {vars(a)!r} != pymavlink {vars(b)!r}")


class ParserPair:
    """A fast parser and a pymavlink-only one, fed the same inputs (their state carries on)."""

    #: every this many inputs every sender's accounting is compared (each input compares its own senders')
    FULL_EVERY = 1000

    def __init__(self) -> None:
        self.fast = DatagramParser(fast=True)
        self.reference = DatagramParser(fast=False)
        self.inputs = 0

    def _compare_state(self, messages: list) -> None:
        self.inputs += 1
        senders = None if self.inputs % self.FULL_EVERY == 0 else {(m.get_srcSystem(), m.get_srcComponent()) for m in messages}
        _same("parser state", parser_state(self.fast, senders), parser_state(self.reference, senders))
        if senders is None:
            _same("senders", self.fast.senders.keys(), self.reference.senders.keys())

    def parse(self, datagram: bytes) -> str:
        got = self.fast.parse(datagram)
        want = self.reference.parse(datagram)
        _same_messages(got, want)
        self._compare_state(want)
        return "accepted" if want else "rejected"

    def decode_packet(self, packet: bytes) -> str:
        got = self.fast.decode_packet(packet)
        want = self.reference.decode_packet(packet)
        _same_messages([] if got is None else [got], [] if want is None else [want])
        self._compare_state([] if want is None else [want])
        return "rejected" if want is None else "accepted"


class UnreadPair(ParserPair):
    """:meth:`DatagramParser.decode_packet` told the messages it reads (``keep``: every
    other id of the dialect) against one that has pymavlink decode every packet: the same
    read messages, the same rejections and counters."""

    KEEP = frozenset(sorted(dialect.mavlink_map)[::2])

    def __init__(self) -> None:
        super().__init__()
        self.fast = DatagramParser(fast=False)

    def decode_packet(self, packet: bytes) -> str:
        got = self.fast.decode_packet(packet, self.KEEP)
        want = self.reference.decode_packet(packet)
        read = want is not None and want.get_msgId() in self.KEEP
        _same_messages([] if got is None else [got], [want] if read else [])
        self._compare_state([] if want is None else [want])
        return "rejected" if want is None else "accepted"


def pack_pair(fast_msg, reference_msg, *, seq: int, system: int, component: int) -> str:
    """Pack a fast-class message and the same message of pymavlink's class with protocol
    objects in the same state: the same packet (or the same exception type), and the same
    message attributes after."""
    mavs = [dialect.MAVLink(None, srcSystem=system, srcComponent=component) for _ in range(2)]
    results = []
    for msg, mav in zip((fast_msg, reference_msg), mavs):
        mav.seq = seq
        try:
            results.append(("packet", bytes(msg.pack(mav))))
        except (struct.error, TypeError, ValueError, OverflowError, IndexError) as exc:
            results.append(("error", type(exc).__name__))
    _same("pack", results[0], results[1])
    if results[1][0] == "error":
        return "rejected"
    a, b = canonical(dict(vars(fast_msg))), canonical(dict(vars(reference_msg)))
    if a != b:
        raise Mismatch(f"after pack: fast {vars(fast_msg)!r} != pymavlink {vars(reference_msg)!r}")
    return "accepted"


def pack_wire_pair(reference_msg, *, seq: int, system: int, component: int) -> str:
    """:func:`drivers.mavlink.fastcodec.pack_wire` on the wire-order items of a message of
    pymavlink's class (read by its own ``ordered_fieldnames`` and ``lengths``), against that
    message's ``pack``: the same packet, or both refusing the values; and the layout's
    ``wire_from_fields`` puts the message's fields in that wire order."""
    from drivers.mavlink import fastcodec

    layout = fastcodec.BY_NAME[reference_msg.msgname]
    items = []
    for name, count in zip(reference_msg.ordered_fieldnames, reference_msg.lengths):
        value = getattr(reference_msg, name)
        if count > 1 and isinstance(value, (list, tuple)):
            items.extend(value[:count])
        else:
            items.append(value)
    results = []
    for pack in (lambda mav: fastcodec.pack_wire(mav, layout, items), reference_msg.pack):
        mav = dialect.MAVLink(None, srcSystem=system, srcComponent=component)
        mav.seq = seq
        try:
            results.append(("packet", bytes(pack(mav))))
        except (struct.error, TypeError, ValueError, OverflowError, IndexError):
            results.append(("error", ""))  # pymavlink's error type depends on the field
    _same("pack_wire", results[0], results[1])
    if results[1][0] == "error":
        return "rejected"
    spread = layout.wire_from_fields([getattr(reference_msg, n) for n in reference_msg.fieldnames])
    if canonical(spread) != canonical(items):
        raise Mismatch(f"wire_from_fields: {spread!r} != pymavlink's wire order {items!r}")
    return "accepted"


def pack_controls_pair(channels, t_s: float, pwm, *, armed: bool, lockstep: bool, seq: int, system: int, component: int) -> str:
    """The pilot's answer as :meth:`~drivers.mavlink.hil.ActuatorChannels.pack` packs it (one
    compiled call) against pymavlink's class built from the same fields and packed by
    pymavlink: the same packet, or both refusing."""
    results = []
    for pack in (
        lambda mav: channels.pack(mav, t_s, pwm, armed=armed, lockstep=lockstep),
        lambda mav: dialect.MAVLink_hil_actuator_controls_message(*channels.fields(t_s, pwm, armed=armed, lockstep=lockstep)).pack(mav),
    ):
        mav = dialect.MAVLink(None, srcSystem=system, srcComponent=component)
        mav.seq = seq
        try:
            with np.errstate(invalid="ignore", over="ignore"):  # infinite pulses are among the inputs
                results.append(("packet", bytes(pack(mav))))
        except (struct.error, TypeError, ValueError, OverflowError):
            results.append(("error", ""))
    _same("pack_controls", results[0], results[1])
    return "rejected" if results[1][0] == "error" else "accepted"


class AnswerLanePair:
    """The simulator's answer lane (:class:`~drivers.mavlink.hil.AnswerLane`) on one parser,
    pymavlink's messages on another, fed the same datagrams (their sequence accounting
    carries on): where the lane takes a datagram, it is one HIL_ACTUATOR_CONTROLS and the
    lane's stamp, flags, armed bit and pulses are what :func:`~drivers.mavlink.hil.actuator_command`
    and ``ActuatorChannels.pwm_us`` make of pymavlink's message; where it does not, the
    messages path has it; the counters are the same either way."""

    def __init__(self, channels) -> None:
        from drivers.mavlink.hil import AnswerLane
        from drivers.mavlink.parser import DatagramParser

        self.channels = channels
        self.lane_parser, self.reference = DatagramParser(), DatagramParser()
        self.lane = AnswerLane(self.lane_parser, channels)

    def feed(self, datagram: bytes) -> str:
        from drivers.mavlink.hil import actuator_command

        frame = self.lane.take(datagram)
        if frame is None:
            self.lane_parser.parse(datagram)
        messages = self.reference.parse(datagram)
        _same("counters", self.lane_parser.counters.as_dict(), self.reference.counters.as_dict())
        _same("senders", self.lane_parser.senders, self.reference.senders)
        if frame is None:
            return "rejected"
        _same("messages behind a lane frame", [m.get_type() for m in messages], ["HIL_ACTUATOR_CONTROLS"])
        msg = messages[0]
        command = actuator_command(msg)
        _same("answer", (frame.time_usec, frame.flags, frame.armed, frame.packets), (msg.time_usec, msg.flags, command.armed, [datagram]))
        _same("pulses", canonical(frame.pwm_us.tolist()), canonical(self.channels.pwm_us(command.commands_norm).tolist()))
        return "accepted"


def close_by_fields(encoder, mav, t_s: float, part, eta, nu, accel) -> list[bytes]:
    """What :meth:`~drivers.mavlink.frames.FrameEncoder.close_packets` packs, the readable
    way: ``close_fields`` packed by ``pack_fields`` (which the conformance test holds to
    pymavlink's classes), the sequence moved past each."""
    from drivers.mavlink import fastcodec

    packets = []
    for layout, fields in encoder.close_fields(t_s, part, eta, nu, accel):
        packets.append(fastcodec.pack_fields(mav, layout, fields))
        mav.seq = (mav.seq + 1) % 256
    return packets


def close_packets_pair(origin, truth_every: int, frames_before: int, t_s: float, part, eta, nu, accel, *, seq: int, system: int, component: int) -> str:
    """:meth:`~drivers.mavlink.frames.FrameEncoder.close_packets` (one compiled call) against
    :func:`close_by_fields`: the same packets, sequence and frame count, or the same refusal."""
    from drivers.mavlink.frames import FrameEncoder

    results = []
    for close in (lambda encoder, mav: encoder.close_packets(mav, t_s, part, eta, nu, accel),
                  lambda encoder, mav: close_by_fields(encoder, mav, t_s, part, eta, nu, accel)):
        encoder = FrameEncoder(origin, truth_every=truth_every)
        encoder._frames = frames_before
        mav = dialect.MAVLink(None, srcSystem=system, srcComponent=component)
        mav.seq = seq
        try:
            with np.errstate(invalid="ignore", over="ignore"):
                results.append(("packets", close(encoder, mav), mav.seq, encoder._frames))
        except (struct.error, TypeError, ValueError, OverflowError) as exc:
            results.append(("error", type(exc).__name__))
    _same("close_packets", results[0], results[1])
    return "rejected" if results[1][0] == "error" else "accepted"


# ------------------------------------------------------------------------------------------
# DroneCAN


def _dronecan_frames(values, node_id: int, transfer_id: int, priority: int):
    import dronecan
    from dronecan import transport

    from drivers.can import fast_dronecan

    payload = dronecan.TYPENAMES[fast_dronecan.RAW_COMMAND](cmd=list(values))
    transfer = transport.Transfer(transfer_id=transfer_id, source_node_id=node_id, payload=payload, transfer_priority=priority)
    return [(f.message_id, bytes(f.bytes)) for f in transfer.to_frames()]


def raw_command_encode(values, *, node_id: int, transfer_id: int, priority: int) -> str:
    """The fast RawCommand frames are dronecan's, or both refuse the values."""
    from drivers.can import fast_dronecan

    try:
        want = ("frames", _dronecan_frames(values, node_id, transfer_id, priority))
    except (ValueError, TypeError, AttributeError, IndexError) as exc:
        want = ("refused", type(exc).__name__)
    try:
        got = ("frames", fast_dronecan.raw_command_frames(values, node_id=node_id, transfer_id=transfer_id, priority=priority))
    except ValueError as exc:
        got = ("refused", type(exc).__name__)
    if want[0] == "refused" and got[0] == "refused":
        return "rejected"
    _same(f"RawCommand frames of {list(values)!r}", got, want)
    return "accepted"


def esc_status_encode(values, *, node_id: int, transfer_id: int, priority: int) -> str:
    """The fast esc.Status frames (its fields' ``values`` in DSDL order) are dronecan's, or
    both refuse the values."""
    import dronecan
    from dronecan import transport

    from drivers.can import fast_dronecan

    layout = fast_dronecan.ESC_STATUS_LAYOUT
    try:
        payload = dronecan.TYPENAMES[layout.name](**dict(zip(layout.fields, values)))
        transfer = transport.Transfer(transfer_id=transfer_id, source_node_id=node_id, payload=payload, transfer_priority=priority)
        want = ("frames", [(f.message_id, bytes(f.bytes)) for f in transfer.to_frames()])
    except (ValueError, TypeError, AttributeError, IndexError, AssertionError, OverflowError) as exc:
        want = ("refused", type(exc).__name__)
    try:
        got = ("frames", fast_dronecan.flat_frames(values, node_id=node_id, transfer_id=transfer_id, priority=priority, layout=layout))
    except (ValueError, TypeError, AttributeError, IndexError, AssertionError, OverflowError) as exc:
        got = ("refused", type(exc).__name__)
    if want[0] == "refused" and got[0] == "refused":
        return "rejected"
    _same(f"esc.Status frames of {list(values)!r}", got, want)
    return "accepted"


class NodePair:
    """Two DroneCAN nodes fed the same frames: the compiled codec's decoding and dronecan's
    alone (``fast=False``); what completes, and the counters, must agree. Neither drops
    stale transfers (a wall-clock matter, not the codec's)."""

    def __init__(self) -> None:
        from drivers.can.dronecan_codec import DroneCanNode

        # neither drops a transfer by the wall clock: each would see its own
        self.fast = DroneCanNode(10, stale_transfer_s=float("inf"))
        self.reference = DroneCanNode(10, fast=False, stale_transfer_s=float("inf"))

    def feed(self, frames) -> str:
        from drivers.can import fast_dronecan

        outcome = "pending"
        malformed = self.fast.counters.malformed
        for frame in frames:
            got, want = self.fast.decode(frame), self.reference.decode(frame)
            _same(f"a transfer completed on {frame!r}", got is not None, want is not None)
            if got is None:
                continue
            _same("the type and sender", (got.type_name, got.source_node_id), (want.type_name, want.source_node_id))
            if got.type_name == fast_dronecan.RAW_COMMAND:
                _same("RawCommand", list(got.payload.cmd), list(want.payload.cmd))
            else:
                names = fast_dronecan.ESC_STATUS_LAYOUT.fields
                _same("esc.Status", canonical([getattr(got.payload, n) for n in names]), canonical([getattr(want.payload, n) for n in names]))
            outcome = "accepted"
        _same("counters", self.fast.counters.as_dict(), self.reference.counters.as_dict())
        if outcome == "pending" and self.fast.counters.malformed > malformed:
            outcome = "rejected"
        return outcome


def _dronecan_unpack(type_name: str, payload: bytes):
    """dronecan's reading of a transfer's payload (its ``Transfer.from_frames`` last step),
    or None where it raises."""
    import dronecan
    from dronecan import transport

    value = dronecan.TYPENAMES[type_name]()
    try:
        value._unpack(transport.bits_from_bytes(bytearray(payload)), True)
    except ValueError:
        return None
    return value


def _decode_pair(type_name: str, payload: bytes, fast_decode, read) -> str:
    want = _dronecan_unpack(type_name, payload)
    try:
        got = fast_decode(payload)
    except ValueError:
        got = None
    if want is None or got is None:
        _same(f"{type_name} refused {payload!r}", got is None, want is None)
        return "rejected"
    _same(f"{type_name} of {payload!r}", canonical(got), canonical(read(want)))
    return "accepted"


def raw_command_decode(payload: bytes) -> str:
    from drivers.can import fast_dronecan

    return _decode_pair(fast_dronecan.RAW_COMMAND, payload, fast_dronecan.decode_raw_command, lambda v: [int(c) for c in v.cmd])


def esc_status_decode(payload: bytes) -> str:
    from drivers.can import fast_dronecan

    fields = fast_dronecan.ESC_STATUS_LAYOUT.fields
    return _decode_pair(fast_dronecan.ESC_STATUS, payload, fast_dronecan.decode_esc_status, lambda v: {k: getattr(v, k) for k in fields})


__all__ = [
    "Mismatch", "NodePair", "ParserPair", "canonical", "esc_status_decode", "esc_status_encode", "message_state", "pack_pair", "parser_state", "raw_command_decode",
    "raw_command_encode",
]  # fmt: skip
