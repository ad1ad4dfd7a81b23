"""The pilot's links behind one small interface, and the listeners that hear what crosses them.

A link is anything with ``recv(timeout_s) -> list`` (decoded messages, or CAN frames),
``send(msg)`` and ``close()``, plus ``counters``; a MAVLink link also ``send_bytes(packet)``,
``parser`` and ``sock`` (None without a socket). :class:`~drivers.mavlink.link.UdpLink` and
:class:`~drivers.can.bus.CanLink` are the live ones; :class:`OfflineLink` and
:class:`OfflineCanLink` the ones a replay (or a test) drives by hand.

A :class:`LinkListener` is told of every packet the pilot takes from a link and every one it
sends, with the time it handled it: the flight recorder is one.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

from drivers.can.bus import CanCounters, CanFrame
from drivers.mavlink import fastcodec
from drivers.mavlink.link import LinkCounters
from drivers.mavlink.parser import DatagramParser
from drivers.mavlink.protocol import dialect


@runtime_checkable
class Link(Protocol):
    counters: object

    def recv(self, timeout_s: float = 0.0) -> list: ...

    def send(self, msg): ...

    #: hold the link's own records (its tlog) until write_records
    defer_records: bool

    def write_records(self) -> None: ...

    def close(self) -> None: ...


class LinkListener(Protocol):
    def mavlink(self, link: str, packet: bytes, t: float) -> None:
        """A MAVLink packet on link ``link`` ("hil", "gcs"), in or out, handled at ``t``."""

    def can(self, frames: list[CanFrame], t: float, *, is_rx: bool = True) -> None:
        """CAN frames handled at ``t``: received (``is_rx``) or sent by the pilot."""


class OfflineLink:
    """A MAVLink link without a socket: what is sent is packed (sequence numbers as live)
    and kept; nothing is received."""

    def __init__(self, *, system_id: int = 1, component_id: int = dialect.MAV_COMP_ID_AUTOPILOT1):
        self.parser = DatagramParser()
        self.mav = self.parser.mav
        self.mav.srcSystem, self.mav.srcComponent = system_id, component_id
        self.counters = LinkCounters()
        self.peer = ("replay", 0)
        self.sock = None
        self.sent: list[bytes] = []

    def send(self, msg) -> bytes:
        packet = msg.pack(self.mav)
        self.mav.seq = (self.mav.seq + 1) % 256
        return self.send_bytes(packet)

    def send_fields(self, layout, fields) -> bytes:
        """As :meth:`drivers.mavlink.link.UdpLink.send_fields`."""
        packet = fastcodec.pack_fields(self.mav, layout, fields)
        self.mav.seq = (self.mav.seq + 1) % 256
        return self.send_bytes(packet)

    def send_packed(self, packet: bytes) -> bytes:
        """As :meth:`drivers.mavlink.link.UdpLink.send_packed`."""
        self.mav.seq = (self.mav.seq + 1) % 256
        return self.send_bytes(packet)

    def send_bytes(self, packet: bytes) -> bytes:
        self.sent.append(bytes(packet))
        self.counters.sent += 1
        return packet

    def recv(self, *_args, **_kwargs) -> list:
        return []

    #: no tlog: nothing is held back to write
    defer_records = False

    def write_records(self) -> None:
        pass

    def close(self) -> None:
        pass


class OfflineCanLink:
    """A CAN link without a bus: what is sent is kept; nothing is received."""

    def __init__(self) -> None:
        self.counters = CanCounters()
        self.sent: list[CanFrame] = []

    def send(self, frames) -> int:
        self.sent.extend(frames)
        self.counters.sent += len(frames)
        return len(frames)

    def recv(self, *_args, **_kwargs) -> list:
        return []

    def close(self) -> None:
        pass


__all__ = ["Link", "LinkListener", "OfflineCanLink", "OfflineLink"]
