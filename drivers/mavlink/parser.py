"""Parse MAVLink from UDP datagrams, one datagram at a time, counting what is rejected.

A UDP datagram carries whole packets. pymavlink's parser keeps the bytes of an incomplete
packet for the next call, so a truncated datagram would swallow the start of the next one
(and lose that packet too). :class:`DatagramParser` parses each datagram on its own: what
is left over at its end is counted as ``truncated`` and dropped. Bad CRCs, bad prefixes and undecodable payloads
are counted as ``bad``, message ids the dialect lacks as ``unknown``; nothing raises.

Each good packet's 8-bit sequence number is followed per sender (system, component): a
jump forward by ``n`` (modulo 256, less than 128) counts ``n - 1`` packets as ``seq_lost``;
the same number again, or one up to 128 behind the newest, counts as ``seq_dup`` (a
duplicate, or a late packet that the jump before it has already counted as lost; UDP on one
host does not reorder). A sender that restarts its numbering looks like packets from the past:
after :data:`RESYNC_AFTER` such packets in a row its newest number is taken as the new
start. Each sender's first packet starts its count.

The HIL messages of a lockstep frame take a fast path (:mod:`drivers.mavlink.fastcodec`):
the leading run of whole, unsigned MAVLink 2 frames of those messages with good CRCs is
decoded there into the very messages pymavlink would make, with pymavlink's protocol
counters moved as its parser moves them; the rest of the datagram, and every datagram when
the protocol object checks signatures, has a callback or raises on bad input, is pymavlink's, so what is
accepted, rejected and counted is the same either way (``fast=False`` parses everything
with pymavlink).
"""

from __future__ import annotations

import struct
from dataclasses import dataclass, field

import numpy as np

from autopilot.counters import Counters
from drivers.mavlink import fastcodec
from drivers.mavlink.protocol import dialect


@dataclass
class ParserCounters(Counters):
    datagrams: int = 0
    packets: int = 0
    bad: int = 0
    unknown: int = 0
    truncated: int = 0
    mavlink1: int = 0
    seq_lost: int = 0  # all senders' gaps in the sequence numbers (see SenderSequence)
    seq_dup: int = 0  # all senders' duplicate and out-of-order packets


#: packets from the past in a row after which a sender is taken to have restarted its numbering
RESYNC_AFTER = 3


@dataclass
class SenderSequence:
    """One sender's sequence numbers: its newest, and what was lost or repeated."""

    last_seq: int
    packets: int = 1
    lost: int = 0
    dup: int = 0
    _behind: int = field(default=0, repr=False)

    def as_dict(self) -> dict[str, int]:
        return {"packets": self.packets, "lost": self.lost, "dup": self.dup}


_warmed = False


def _warm_fast_codecs() -> None:
    """Compile the fast codecs once per process, when the first parser is made (compiling
    into an empty numba cache is slow: better before the first frame than in it)."""
    global _warmed
    if not _warmed:
        fastcodec.warm_up()
        _warmed = True


class DatagramParser:
    """Parses datagrams into messages of :data:`dialect`; MAVLink 1 packets are accepted and
    counted (``mavlink1``), and never change what this side sends. ``fast`` (default)
    decodes the HIL messages on the fast path (module docstring)."""

    def __init__(self, *, fast: bool = True) -> None:
        self._mav = dialect.MAVLink(None)
        self._mav.robust_parsing = True  # bad packets come back as MAVLink_bad_data, counted
        self.counters = ParserCounters()
        #: (system id, component id) → its sequence accounting; at most 256 × 256 entries
        self.senders: dict[tuple[int, int], SenderSequence] = {}
        self._fast = fastcodec.PrefixDecoder() if fast else None
        if fast:
            _warm_fast_codecs()

    @property
    def mav(self):
        """The pymavlink protocol object (its signing state lives here)."""
        return self._mav

    def use_protocol(self, mav) -> None:
        """Parse with ``mav`` from now on (a signing protocol object, :mod:`drivers.mavlink.signing`)."""
        self._mav = mav

    @property
    def fast(self) -> bool:
        """Whether the HIL messages take the fast path (module docstring); settable."""
        return self._fast is not None

    @fast.setter
    def fast(self, on: bool) -> None:
        if on and self._fast is None:
            _warm_fast_codecs()
            self._fast = fastcodec.PrefixDecoder()
        elif not on:
            self._fast = None

    def _fast_allowed(self) -> bool:
        mav = self._mav
        # robust parsing: pymavlink counts bad input instead of raising, as the fast path does
        return self._fast is not None and mav.robust_parsing and mav.signing.secret_key is None and mav.callback is None

    def parse(self, datagram: bytes) -> list:
        """The good messages in one datagram, in order."""
        c = self.counters
        c.datagrams += 1
        out = []
        rest = datagram
        if self._fast_allowed():
            fast, used = self._fast.decode(datagram)
            if fast:
                mav = self._mav
                # as pymavlink's parser would have counted these frames
                mav.total_bytes_received += used
                mav.total_packets_received += len(fast)
                mav.have_prefix_error = False
                mav.expected_length = dialect.HEADER_LEN_V2 + 2
                for msg in fast:
                    c.packets += 1
                    self._count_sequence(msg)
                out.extend(fast)
                rest = datagram[used:]
                if not rest:
                    self._drop_leftover()
                    return out
        try:
            messages = self._mav.parse_buffer(rest) or []
        except dialect.MAVError:
            messages = []
            c.bad += 1
        for msg in messages:
            if msg.get_type() == "BAD_DATA":
                c.bad += 1
                continue
            if isinstance(msg, dialect.MAVLink_unknown):  # a message id this dialect lacks
                c.unknown += 1
                continue
            if bytes(msg.get_msgbuf()[:1]) == b"\xfe":  # MAVLink 1 magic (MAVLink 2 is 0xfd)
                c.mavlink1 += 1
            c.packets += 1
            self._count_sequence(msg)
            out.append(msg)
        self._drop_leftover()
        return out

    def take_frames(self, datagram: bytes, kinds: frozenset[int], rows: np.ndarray, *, closing: int) -> int:
        """For a datagram of nothing but whole fast-decodable frames, all of them of the
        hot messages ``kinds`` (indices into ``fastcodec.LAYOUTS``), the last one and only
        that one of kind ``closing``, with the fast path allowed: count it as :meth:`parse`
        would and return its frame count, their (start, kind, payload length) in ``rows``,
        for the caller to read without messages. Any other datagram: 0, nothing counted
        (it is :meth:`parse`'s)."""
        if not self._fast_allowed() or type(datagram) is not bytes:
            return 0
        count = fastcodec.scan_whole(datagram, rows)
        if count == 0:
            return 0
        found = rows[:count, 1].tolist()
        if found[-1] != closing or found.count(closing) != 1 or not kinds.issuperset(found):
            return 0
        c = self.counters
        c.datagrams += 1
        mav = self._mav
        mav.total_bytes_received += len(datagram)
        mav.total_packets_received += count
        mav.have_prefix_error = False
        mav.expected_length = dialect.HEADER_LEN_V2 + 2
        self._fast.decoded += count
        for start in rows[:count, 0].tolist():
            c.packets += 1
            self._count_key((datagram[start + 5], datagram[start + 6]), datagram[start + 4])
        self._drop_leftover()
        return count

    def decode_packet(self, packet: bytes, keep: frozenset[int] | None = None):
        """One whole packet, as a tlog record holds it, decoded by pymavlink's ``decode``
        without the byte-by-byte state machine (about 1.6x faster); the message, or None
        with the reason counted as :meth:`parse` counts it.

        ``keep``: the message ids the caller reads. A packet of another message that
        pymavlink would accept without a doubt (unsigned MAVLink 2, a known id, the length
        its header says, the CRC with the message's CRC extra, checked by pymavlink's own
        ``x25crc``) is counted and sequenced but not unpacked, and None comes back; every
        other packet is decoded as above, so what is accepted and counted is the same."""
        c = self.counters
        c.datagrams += 1
        if keep is not None and self._mav.signing.secret_key is None:
            sender = _unread_sender(packet, keep)
            if sender is not None:
                c.packets += 1
                self._count_key(sender[0], sender[1])
                return None
        msg = fastcodec.decode_packet(packet) if self._fast_allowed() else None
        if msg is not None:
            c.packets += 1
            self._count_sequence(msg)
            return msg
        try:
            msg = self._mav.decode(bytearray(packet))
        except (dialect.MAVError, struct.error, IndexError, ValueError):
            c.bad += 1
            return None
        if isinstance(msg, dialect.MAVLink_unknown):
            c.unknown += 1
            return None
        if packet[:1] == b"\xfe":
            c.mavlink1 += 1
        c.packets += 1
        self._count_sequence(msg)
        return msg

    def _count_sequence(self, msg) -> None:
        self._count_key((msg.get_srcSystem(), msg.get_srcComponent()), msg.get_seq())

    def _count_key(self, key: tuple[int, int], seq: int) -> None:
        sender = self.senders.get(key)
        if sender is None:
            self.senders[key] = SenderSequence(seq)
            return
        sender.packets += 1
        ahead = (seq - sender.last_seq) % 256
        if 0 < ahead < 128:
            sender.lost += ahead - 1
            self.counters.seq_lost += ahead - 1
            sender.last_seq = seq
            sender._behind = 0
            return
        sender.dup += 1
        self.counters.seq_dup += 1
        sender._behind += 1
        if sender._behind >= RESYNC_AFTER:
            sender.last_seq = seq
            sender._behind = 0

    def _drop_leftover(self) -> None:
        mav = self._mav
        if mav.buf_len() > 0:
            self.counters.truncated += 1
        # reset pymavlink's partial-packet state: the next datagram starts afresh
        mav.buf = bytearray()
        mav.buf_index = 0
        mav.expected_length = dialect.HEADER_LEN_V1 + 2


def _unread_sender(packet: bytes, keep: frozenset[int]) -> tuple[tuple[int, int], int] | None:
    """((system, component), seq) of ``packet`` when it is a good unsigned MAVLink 2 packet
    of a known message not in ``keep`` (:meth:`DatagramParser.decode_packet`), else None."""
    size = len(packet)
    if size < _V2_MIN or packet[0] != dialect.PROTOCOL_MARKER_V2 or packet[2] & dialect.MAVLINK_IFLAG_SIGNED:
        return None
    if size != _V2_MIN + packet[1]:
        return None
    msg_id = packet[7] | packet[8] << 8 | packet[9] << 16
    if msg_id in keep:
        return None
    kind = dialect.mavlink_map.get(msg_id)
    if kind is None:
        return None
    body = bytearray(packet[1:-2])
    body.append(kind.crc_extra)
    if dialect.x25crc(body).crc != packet[-2] | packet[-1] << 8:
        return None
    return (packet[5], packet[6]), packet[4]


#: an unsigned MAVLink 2 packet's header and CRC (bytes)
_V2_MIN = dialect.HEADER_LEN_V2 + 2
