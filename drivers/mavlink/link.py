"""A MAVLink 2 link over UDP on a socket of our own.

Endpoints as MAVProxy and QGroundControl write them: ``udpin:HOST:PORT`` binds and talks to
the first sender of a good MAVLink packet (from system ``peer_system`` when one is given;
another sender takes over only after the peer has
been silent for ``peer_timeout_s``); ``udpout:HOST:PORT`` sends to that address from an
ephemeral port. Datagrams from any other address are parsed (so their garbage is counted
as such) and dropped, counted as ``foreign``: a stray sender cannot steer the link.
Every datagram is parsed on its own (:class:`~drivers.mavlink.parser.DatagramParser`);
socket errors are counted, never raised from :meth:`recv` or :meth:`send`; only failing to
open the socket raises :class:`MavlinkError`. Sent and received packets go to a tlog when
one is given.

:class:`StepProfile` measures where a loop's wall time goes (the lockstep processes switch it
on with the environment variable :data:`PROFILE_ENV`); a link given one splits its own time
into waiting, system calls, decoding and the tlog. With ``defer_records`` the tlog's
records wait, each stamped as its packet crossed the link, until :meth:`write_records`: a
lockstep process writes them after it has answered, while the other process works.
"""

from __future__ import annotations

import json
import os
import select
import socket
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from autopilot.counters import Counters
from autopilot.errors import AuvbridgeError
from autopilot.registry import Registry
from drivers.mavlink import fastcodec
from drivers.mavlink.parser import DatagramParser
from drivers.mavlink.protocol import dialect
from drivers.mavlink.tlog import TlogWriter

MAX_DATAGRAM = 65535

#: a folder: a lockstep process started with it set writes its :class:`StepProfile` there
PROFILE_ENV = "AUVBRIDGE_LOCKSTEP_PROFILE"


class StepProfile:
    """Where a loop's wall time goes, by stage, and how much of it the process was running.

    Each :meth:`lap` gives the time since the previous lap to one stage, on two clocks: the
    wall (``time.perf_counter``) and the thread's CPU time (``time.thread_time``), so the
    stages add up to the loop's wall time and nothing is counted twice, and a stage's wall
    time less its CPU time is time the process was off the CPU (asleep, or preempted on a
    busy machine). :meth:`step` counts the loop's steps. Off means no object at all: the
    code it times checks for None and does nothing else."""

    def __init__(self, process: str, clock=time.perf_counter, cpu_clock=time.thread_time):
        self.process = process
        self.clock = clock
        self.cpu_clock = cpu_clock
        self.seconds: dict[str, float] = {}
        self.cpu_seconds: dict[str, float] = {}
        self.laps: dict[str, int] = {}
        self.steps = 0
        self._last = clock()
        self._last_cpu = cpu_clock()
        self._through_last_step: tuple = ({}, {}, {})

    @classmethod
    def from_environment(cls, process: str) -> "StepProfile | None":
        """A profile when :data:`PROFILE_ENV` names a folder, else None."""
        return cls(process) if os.environ.get(PROFILE_ENV) else None

    def restart(self) -> None:
        """Forget what was measured (the steps start now)."""
        self.seconds.clear()
        self.cpu_seconds.clear()
        self.laps.clear()
        self.steps = 0
        self._last = self.clock()
        self._last_cpu = self.cpu_clock()

    def lap(self, stage: str) -> None:
        """The time since the previous lap was spent in ``stage``."""
        now, cpu = self.clock(), self.cpu_clock()
        self.seconds[stage] = self.seconds.get(stage, 0.0) + (now - self._last)
        self.cpu_seconds[stage] = self.cpu_seconds.get(stage, 0.0) + (cpu - self._last_cpu)
        self.laps[stage] = self.laps.get(stage, 0) + 1
        self._last, self._last_cpu = now, cpu

    def step(self) -> None:
        """A step ended: what is reported is the time up to the last step (a loop's idle
        tail after its last step is not part of any step)."""
        self.steps += 1
        self._through_last_step = (dict(self.seconds), dict(self.cpu_seconds), dict(self.laps))

    def as_dict(self) -> dict:
        seconds, cpu_seconds, laps = self._through_last_step
        return {"process": self.process, "steps": self.steps, "seconds": seconds, "cpu_seconds": cpu_seconds, "laps": laps}

    def save(self, folder: str | Path | None = None) -> Path | None:
        """Write the profile as JSON into ``folder`` (default: :data:`PROFILE_ENV`'s) as
        ``PROCESS-PID.json``; the path, or None without a folder."""
        folder = folder if folder is not None else os.environ.get(PROFILE_ENV)
        if not folder:
            return None
        path = Path(folder) / f"{self.process}-{os.getpid()}.json"
        path.write_text(json.dumps(self.as_dict()))
        return path


class MavlinkError(AuvbridgeError, ConnectionError):
    """A MAVLink link that cannot be opened (bad endpoint, address in use)."""


@dataclass
class LinkCounters(Counters):
    sent: int = 0
    send_errors: int = 0
    no_peer: int = 0
    received_datagrams: int = 0
    receive_errors: int = 0
    foreign: int = 0  # datagrams from an address other than the peer's (parsed, counted, dropped)


class SpinPolicy:
    """How long a lockstep wait polls before it sleeps: about as long as the peer has lately
    taken to answer, when that is short, never longer than ``max_s``.

    A poll catches an answer the moment it lands, where waking from a sleep costs a trip
    through the scheduler; but the poll keeps a core busy. When answers take longer than ``max_s`` (a busy
    machine, a slow peer) it does not poll at all: sleeping frees the core for the process
    it waits for, and a sleeper woken by its datagram gets the core back first."""

    def __init__(self, max_s: float = 0.0005, *, smoothing: float = 0.125, adaptive: bool = True):
        self.max_s = max_s
        self.smoothing = smoothing
        #: False: always poll for ``max_s`` first, however long answers take
        self.adaptive = adaptive
        #: the recent waits' moving average (s)
        self.typical_s = 0.0

    def window(self) -> float:
        """How long to poll before sleeping (s): twice the typical wait, up to ``max_s``; 0
        while the typical wait is longer than that."""
        if not self.adaptive:
            return self.max_s
        return min(self.max_s, 2.0 * self.typical_s + 20e-6) if self.typical_s < self.max_s else 0.0

    def waited(self, seconds: float) -> None:
        """A wait took ``seconds`` until its datagram came."""
        self.typical_s += self.smoothing * (seconds - self.typical_s)


#: How an endpoint's socket is set up, by the mode its text starts with (``udpin:``...).
ENDPOINT_MODES: Registry = Registry("MAVLink endpoint mode")

register_endpoint_mode = ENDPOINT_MODES.register


@register_endpoint_mode("udpin")
class UdpIn:
    """Bind HOST:PORT and wait: the peer is whoever sends a good packet first, and another
    sender may take over once the peer has gone silent."""

    takes_peer = True

    @staticmethod
    def open(sock: socket.socket, host: str, port: int) -> tuple[str, int] | None:
        """Set up ``sock``; the peer known from the start (none)."""
        sock.bind((host, port))
        return None


@register_endpoint_mode("udpout")
class UdpOut:
    """Send to HOST:PORT from an ephemeral port; the peer is fixed."""

    takes_peer = False

    @staticmethod
    def open(sock: socket.socket, host: str, port: int) -> tuple[str, int] | None:
        """Set up ``sock``; the peer known from the start (HOST:PORT)."""
        sock.bind((host if host.startswith("127.") else "0.0.0.0", 0))
        return (host, port)


def parse_endpoint(text: str) -> tuple[str, str, int]:
    """``udpin:HOST:PORT`` / ``udpout:HOST:PORT`` → (mode, host, port)."""
    parts = text.split(":")
    if len(parts) != 3 or parts[0] not in ENDPOINT_MODES:
        expected = " or ".join(f"{mode}:HOST:PORT" for mode in ENDPOINT_MODES)
        raise MavlinkError(f"endpoint {text!r}: expected {expected}")
    try:
        port = int(parts[2])
    except ValueError:
        raise MavlinkError(f"endpoint {text!r}: port must be a number") from None
    if not 0 <= port <= 65535:
        raise MavlinkError(f"endpoint {text!r}: port must be in 0..65535")
    return parts[0], parts[1], port


class UdpLink:
    """One MAVLink 2 endpoint as system ``system_id``, component ``component_id``."""

    def __init__(
        self,
        endpoint: str,
        *,
        system_id: int,
        component_id: int,
        tlog: TlogWriter | None = None,
        peer_timeout_s: float = 2.0,
        peer_system: int | None = None,
        clock=time.monotonic,
    ):
        self.mode, host, port = parse_endpoint(endpoint)
        self._endpoint_mode = ENDPOINT_MODES[self.mode]
        self.parser = DatagramParser()
        self.mav = self.parser.mav  # one protocol object packs and parses: one signing state
        self.mav.srcSystem = system_id
        self.mav.srcComponent = component_id
        self.tlog = tlog
        self.counters = LinkCounters()
        self._peer_timeout = peer_timeout_s
        self._clock = clock
        self._peer_heard = -float("inf")
        self._peer_system = peer_system
        #: a :class:`StepProfile` this link's receive and send time goes to (None: off)
        self.profile: StepProfile | None = None
        #: hold the tlog's records until :meth:`write_records` (the same records, in order)
        self.defer_records = False
        self._unwritten: list[tuple[bytes, float]] = []
        #: reads a datagram from the peer without messages, or gives None (the parser's
        #: then): what it gives back (with ``packets``) is handed out in the messages' place
        self.lane: Callable[[bytes], object | None] | None = None
        try:
            self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            self.peer: tuple[str, int] | None = self._endpoint_mode.open(self.sock, host, port)
        except OSError as exc:
            raise MavlinkError(f"cannot open {endpoint}: {exc.strerror or exc}") from exc
        self.sock.setblocking(False)
        self._poller = select.poll()
        self._poller.register(self.sock, select.POLLIN)

    @property
    def address(self) -> tuple[str, int]:
        """The local (host, port) the socket is bound to."""
        return self.sock.getsockname()

    def send(self, msg) -> bytes | None:
        """Pack and send ``msg`` (a :data:`dialect` message); returns the packet or None."""
        packet = msg.pack(self.mav)
        self.mav.seq = (self.mav.seq + 1) % 256
        if self.peer is None:
            self.counters.no_peer += 1
            return None
        return self.send_bytes(packet)

    def send_fields(self, layout, fields) -> bytes | None:
        """Send the hot message of ``layout`` (:mod:`~drivers.mavlink.fastcodec`) with the
        field values ``fields`` (its constructor's order), packed without building it
        (:func:`~drivers.mavlink.fastcodec.pack_fields`); as :meth:`send`."""
        packet = fastcodec.pack_fields(self.mav, layout, fields)
        self.mav.seq = (self.mav.seq + 1) % 256
        if self.peer is None:
            self.counters.no_peer += 1
            return None
        return self.send_bytes(packet)

    def send_packed(self, packet: bytes) -> bytes | None:
        """Send a packet already packed with this link's protocol object (``mav``: its
        sequence, system and component, e.g. by
        :meth:`~drivers.mavlink.hil.ActuatorChannels.pack`); as :meth:`send`, the sequence
        moves on."""
        self.mav.seq = (self.mav.seq + 1) % 256
        if self.peer is None:
            self.counters.no_peer += 1
            return None
        return self.send_bytes(packet)

    def send_many(self, messages) -> bytes | None:
        """Pack ``messages`` into one datagram (MAVLink over UDP may carry several packets
        in one; a lockstep frame then arrives whole and in order)."""
        mav = self.mav
        packets = []
        for msg in messages:
            packets.append(msg.pack(mav))
            mav.seq = (mav.seq + 1) % 256
        return self._send_packets(packets)

    def send_many_fields(self, frame, closing=None) -> bytes | None:
        """:meth:`send_many` for messages given as (layout, field values) pairs (a
        :class:`~drivers.mavlink.frames.FrameEncoder`'s ``encode_fields``), packed without
        building them (:func:`~drivers.mavlink.fastcodec.pack_fields`); then, with
        ``closing``, the packets ``closing(mav)`` packs (moving the sequence past each: a
        ``FrameEncoder.close_packets``), in the same datagram."""
        mav = self.mav
        packets = []
        for layout, fields in frame:
            packets.append(fastcodec.pack_fields(mav, layout, fields))
            mav.seq = (mav.seq + 1) % 256
        if closing is not None:
            packets.extend(closing(mav))
        return self._send_packets(packets)

    def _send_packets(self, packets: list) -> bytes | None:
        prof = self.profile
        if prof is not None:
            prof.lap("encode")
        if self.peer is None:
            self.counters.no_peer += 1
            return None
        datagram = b"".join(packets)
        try:
            self.sock.sendto(datagram, self.peer)
        except OSError:
            self.counters.send_errors += 1
            return None
        finally:
            if prof is not None:
                prof.lap("send")
        self.counters.sent += len(packets)
        if self.tlog is not None:
            for packet in packets:
                self._log(packet)
            if prof is not None:
                prof.lap("record")
        return datagram

    def send_bytes(self, packet: bytes) -> bytes | None:
        if self.peer is None:
            self.counters.no_peer += 1
            return None
        prof = self.profile
        if prof is not None:
            prof.lap("encode")
        try:
            self.sock.sendto(packet, self.peer)
        except OSError:
            self.counters.send_errors += 1
            return None
        finally:
            if prof is not None:
                prof.lap("send")
        self.counters.sent += 1
        if self.tlog is not None:
            self._log(packet)
            if prof is not None:
                prof.lap("record")
        return packet

    def poll(self, timeout_s: float) -> bool:
        """Whether a datagram waits within ``timeout_s`` (0: just look), without reading it."""
        return bool(self._poller.poll(max(0.0, timeout_s) * 1e3))

    def recv(self, timeout_s: float = 0.0, *, max_datagrams: int = 256, spin: "SpinPolicy | None" = None) -> list:
        """Messages from the datagrams that arrive within ``timeout_s`` (at most ``max_datagrams``).

        With ``spin``, the socket is polled for the policy's window before sleeping in
        ``select`` (a lockstep peer answers within a fraction of a millisecond, and waking
        from a sleep costs about as much again), and the time the first datagram took is
        reported back to the policy."""
        prof = self.profile
        sock = self.sock
        out: list = []
        wait = timeout_s
        if spin is not None and timeout_s > 0.0:
            clock = time.perf_counter
            started = clock()
            window = min(spin.window(), timeout_s)
            ready = False
            if window > 0.0:
                poll = self._poller.poll
                deadline = started + window
                while not (ready := bool(poll(0))) and clock() < deadline:
                    pass
                if prof is not None:
                    prof.lap("wait")
            got = self.recv(0.0 if ready else timeout_s - (clock() - started), max_datagrams=max_datagrams)
            spin.waited(clock() - started if got else timeout_s)
            return got
        for _ in range(max_datagrams):
            if wait > 0.0:  # the socket is non-blocking: without a wait, just try to read
                try:
                    ready, _, _ = select.select([sock], [], [], wait)
                except (OSError, ValueError):
                    self.counters.receive_errors += 1
                    break
                if prof is not None:
                    prof.lap("wait")
                if not ready:
                    break
            try:
                data, sender = sock.recvfrom(MAX_DATAGRAM)
            except BlockingIOError:
                if prof is not None:
                    prof.lap("recv" if out else "wait")  # a look that found nothing is waiting
                break
            except OSError:  # e.g. ICMP port unreachable reported on the next read
                self.counters.receive_errors += 1
                continue
            if prof is not None:
                prof.lap("recv")
            self.counters.received_datagrams += 1
            if self.lane is not None and sender == self.peer:
                frame = self.lane(data)
                if frame is not None:
                    if prof is not None:
                        prof.lap("decode")
                    wait = 0.0
                    self._peer_heard = self._clock()
                    if self.tlog is not None:
                        for packet in frame.packets:
                            self._log(packet)
                    out.append(frame)
                    # a lockstep peer sends one frame a step: no second look (a read that
                    # finds nothing raises, and costs about as much as a poll); what else
                    # waits keeps the socket readable for the pilot's next turn
                    break
            messages = self.parser.parse(data)
            if prof is not None:
                prof.lap("decode")
            wait = 0.0  # drain what is already there, then return
            if sender != self.peer:
                now = self._clock()
                takeover = (
                    self._endpoint_mode.takes_peer
                    and messages
                    and (self._peer_system is None or any(m.get_srcSystem() == self._peer_system for m in messages))
                    and (self.peer is None or now - self._peer_heard > self._peer_timeout)
                )
                if not takeover:
                    self.counters.foreign += 1
                    continue
                self.peer = sender
            if messages:
                self._peer_heard = self._clock()
            if self.tlog is not None:
                for msg in messages:
                    self._log(bytes(msg.get_msgbuf()))
                if prof is not None:
                    prof.lap("record")
            out.extend(messages)
        return out

    def _log(self, packet: bytes) -> None:
        if self.defer_records:
            self._unwritten.append((packet, self.tlog.now()))
        else:
            self.tlog.write(packet)

    def write_records(self) -> None:
        """Write the tlog records held back by ``defer_records``, in the order their packets
        crossed the link, with the times they crossed it."""
        if self._unwritten:
            write = self.tlog.write
            for packet, t in self._unwritten:
                write(packet, t)
            self._unwritten.clear()

    def close(self) -> None:
        self.sock.close()
        if self.tlog is not None:
            self.write_records()
            self.tlog.close()

    def __enter__(self) -> "UdpLink":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


__all__ = ["ENDPOINT_MODES", "PROFILE_ENV", "LinkCounters", "MavlinkError", "SpinPolicy", "StepProfile", "UdpLink", "dialect", "parse_endpoint"]
