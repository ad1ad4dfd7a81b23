"""One ground-station endpoint for every vehicle of a swarm, as mavlink-router and
MAVProxy's multi-vehicle outputs give one.

Vehicle side: one UDP socket per vehicle on loopback, which that vehicle's GCS link sends
to (``udpout:127.0.0.1:PORT``); the router learns the vehicle's address from its first
datagram and its system id from the packets in it. Ground side: one socket bound to
``gcs_port``; every address that sends a MAVLink packet to it becomes a client (a ground
station on ``udpout:``, as MAVProxy's ``--master=udpout:``), and ``clients`` are sent to from
the start (ground stations listening on ``udpin:``, as QGroundControl on 14550).

- Every datagram from a vehicle goes to every client, as it came.
- Every packet from a client goes to the vehicle its ``target_system`` names, and only to
  it; a packet with no target (``HEARTBEAT``) or target 0 (broadcast) goes to every vehicle.
  A target no vehicle has is counted (``unroutable``) and dropped.
- Ground stations do not hear each other, and vehicles do not hear each other here (their
  channel is the water's, :mod:`sitl.acoustic`).

Undecodable datagrams are counted, never forwarded.
"""

from __future__ import annotations

import select
import socket
import threading
from dataclasses import dataclass

from autopilot.counters import Counters
from drivers.mavlink.parser import DatagramParser

MAX_DATAGRAM = 65535


@dataclass
class RouterCounters(Counters):
    from_vehicles: int = 0
    to_clients: int = 0
    from_clients: int = 0
    to_vehicles: int = 0
    broadcast: int = 0
    unroutable: int = 0
    bad: int = 0
    send_errors: int = 0


class Router:
    """``vehicles`` vehicle-side sockets, one ground-side socket (``gcs_port``, 0: any free)."""

    def __init__(self, vehicles: int, *, gcs_port: int = 0, clients: tuple[tuple[str, int], ...] = (), host: str = "127.0.0.1"):
        self.vehicle_socks = []
        for _ in range(vehicles):
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            s.bind((host, 0))
            s.setblocking(False)
            self.vehicle_socks.append(s)
        self.ground = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.ground.bind((host, gcs_port))
        self.ground.setblocking(False)
        self.vehicle_addr: list[tuple[str, int] | None] = [None] * vehicles
        self.system_of: list[int | None] = [None] * vehicles  # vehicle socket index -> system id
        self.clients: list[tuple[str, int]] = list(clients)
        self.counters = RouterCounters()
        self._vehicle_parser = DatagramParser()
        self._ground_parser = DatagramParser()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    @property
    def vehicle_ports(self) -> list[int]:
        return [s.getsockname()[1] for s in self.vehicle_socks]

    @property
    def gcs_port(self) -> int:
        return self.ground.getsockname()[1]

    def _send(self, sock: socket.socket, data: bytes, addr) -> None:
        try:
            sock.sendto(data, addr)
        except OSError:
            self.counters.send_errors += 1

    def _from_vehicle(self, i: int) -> None:
        sock = self.vehicle_socks[i]
        for _ in range(256):
            try:
                data, sender = sock.recvfrom(MAX_DATAGRAM)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                continue
            if self.system_of[i] is None:
                messages = self._vehicle_parser.parse(data)
                if not messages:
                    self.counters.bad += 1
                    continue
                self.system_of[i] = messages[0].get_srcSystem()
            self.vehicle_addr[i] = sender
            self.counters.from_vehicles += 1
            for client in self.clients:
                self._send(self.ground, data, client)
                self.counters.to_clients += 1

    def _from_ground(self) -> None:
        for _ in range(256):
            try:
                data, sender = self.ground.recvfrom(MAX_DATAGRAM)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                continue
            messages = self._ground_parser.parse(data)
            if not messages:
                self.counters.bad += 1
                continue
            if sender not in self.clients:
                self.clients.append(sender)
            for msg in messages:
                self.counters.from_clients += 1
                packet = bytes(msg.get_msgbuf())
                target = getattr(msg, "target_system", 0)
                if target == 0:
                    self.counters.broadcast += 1
                    for sock, addr in zip(self.vehicle_socks, self.vehicle_addr):
                        if addr is not None:
                            self._send(sock, packet, addr)
                            self.counters.to_vehicles += 1
                    continue
                for i, system in enumerate(self.system_of):
                    if system == target and self.vehicle_addr[i] is not None:
                        self._send(self.vehicle_socks[i], packet, self.vehicle_addr[i])
                        self.counters.to_vehicles += 1
                        break
                else:
                    self.counters.unroutable += 1

    def poll(self, timeout_s: float) -> None:
        """Forward what arrives within ``timeout_s``."""
        socks = self.vehicle_socks + [self.ground]
        try:
            ready, _, _ = select.select(socks, [], [], timeout_s)
        except (OSError, ValueError):
            return
        for sock in ready:
            if sock is self.ground:
                self._from_ground()
            else:
                self._from_vehicle(self.vehicle_socks.index(sock))

    def start(self) -> "Router":
        """Forward on a thread of its own until :meth:`close`."""
        def serve():
            while not self._stop.is_set():
                self.poll(0.05)

        self._thread = threading.Thread(target=serve, name="swarm-router", daemon=True)
        self._thread.start()
        return self

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        for sock in self.vehicle_socks + [self.ground]:
            sock.close()
