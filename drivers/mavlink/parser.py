"""Parse MAVLink from UDP datagrams, one datagram at a time, counting what is rejected.

A UDP datagram carries whole packets. pymavlink's parser keeps the bytes of an incomplete
packet for the next call, so a truncated datagram would swallow the start of the next one
(and lose that packet too). :class:`DatagramParser` parses each datagram on its own: what
is left over at its end is counted as ``truncated`` and dropped. Bad CRCs, bad prefixes and undecodable payloads
are counted as ``bad``, message ids the dialect lacks as ``unknown``; nothing raises.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

from drivers.mavlink.protocol import dialect


@dataclass
class ParserCounters:
    datagrams: int = 0
    packets: int = 0
    bad: int = 0
    unknown: int = 0
    truncated: int = 0
    mavlink1: int = 0

    def as_dict(self) -> dict[str, int]:
        return dict(self.__dict__)


class DatagramParser:
    """Parses datagrams into messages of :data:`dialect`; MAVLink 1 packets are accepted and
    counted (``mavlink1``), and never change what this side sends."""

    def __init__(self) -> None:
        self._mav = dialect.MAVLink(None)
        self._mav.robust_parsing = True  # bad packets come back as MAVLink_bad_data, counted
        self.counters = ParserCounters()

    @property
    def mav(self):
        """The pymavlink protocol object (its signing state lives here)."""
        return self._mav

    def parse(self, datagram: bytes) -> list:
        """The good messages in one datagram, in order."""
        c = self.counters
        c.datagrams += 1
        out = []
        try:
            messages = self._mav.parse_buffer(datagram) or []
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
            out.append(msg)
        self._drop_leftover()
        return out

    def decode_packet(self, packet: bytes):
        """One whole packet, as a tlog record holds it, decoded by pymavlink's ``decode``
        without the byte-by-byte state machine (about 1.6x faster); the message, or None
        with the reason counted as :meth:`parse` counts it."""
        c = self.counters
        c.datagrams += 1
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
        return msg

    def _drop_leftover(self) -> None:
        mav = self._mav
        if mav.buf_len() > 0:
            self.counters.truncated += 1
        # reset pymavlink's partial-packet state: the next datagram starts afresh
        mav.buf = bytearray()
        mav.buf_index = 0
        mav.expected_length = dialect.HEADER_LEN_V1 + 2
