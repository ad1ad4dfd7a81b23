"""Thrusters on DroneCAN, both ends: the pilot's command stream and ESC watch
(:class:`PilotEscLink`), and the simulator's ESC nodes (:class:`SimEscNodes`).

The pilot sends ``RawCommand`` every ``k``-th control period (k set by the links config's
``command_rate_hz``, at most the control rate), its ``NodeStatus`` at 1 Hz, and listens
to the ESCs' ``esc.Status`` and ``NodeStatus``: an ESC unheard for ``esc_silent_s`` is
silent, and the pilot will not arm while one is. The simulator's ESCs
(:class:`sitl.esc.SimulatedEscs` behind one node each) take the RawCommand, drive the plant's
thrusters, stop them after their timeout, and report ``esc.Status`` and ``NodeStatus``.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from autopilot.allocation import ThrusterLayout
from drivers.can.bus import CanLink
from drivers.can.dronecan_codec import (
    AHRS_SOLUTION,
    ESC_STATUS,
    NODE_STATUS,
    RAW_COMMAND,
    STATIC_PRESSURE,
    DroneCanNode,
    EscTelemetry,
    esc_status,
    esc_telemetry,
    node_status,
    ahrs_solution,
    raw_command,
    static_pressure,
)
from autopilot.estimation.samples import AttitudeSample, GyroSample, PressureSample
from autopilot.timebase import usec
from drivers.can.links import LinksConfig
from sitl.esc import SimulatedEscs


def command_every(links: LinksConfig, step_s: float) -> int:
    """RawCommand goes out every this many control periods."""
    return max(1, int(round(1.0 / (links.command_rate_hz * step_s))))


@dataclass
class PilotEscLink:
    links: LinksConfig
    n_thrusters: int
    step_s: float
    clock: object = time.monotonic
    link: CanLink | None = None
    telemetry: dict[int, EscTelemetry] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.link = self.link or CanLink(self.links.can)
        self.node = DroneCanNode(self.links.can.node_id)
        self.watchdog_node = DroneCanNode(self.links.can.node_id)  # the watchdog's own transfer ids
        self.esc_ids = self.links.esc_ids(self.n_thrusters)
        self.every = command_every(self.links, self.step_s)
        self.heard: dict[int, float] = {}
        self.started = self.clock()
        self._status_at = -1e9
        self.commands_sent = 0
        self.unknown_nodes = 0
        self.sent_hook = None  # called with the frames of every send (the recorder)
        self._listened = frozenset(self.esc_ids) | frozenset(self.links.sensor_node_ids)
        self.foreign_frames = 0

    def _send(self, frames) -> None:
        self.link.send(frames)
        if self.sent_hook is not None:
            self.sent_hook(frames)

    def command(self, cycle: int, raw: np.ndarray) -> bool:
        """Send the RawCommand if this control period is one it goes out in."""
        if cycle % self.every:
            return False
        self._send(self.node.encode(raw_command(raw)))
        self.commands_sent += 1
        return True

    def housekeeping(self, now: float) -> None:
        """Our NodeStatus, once a second."""
        if now - self._status_at >= 1.0:
            self._send(self.node.encode(node_status(now - self.started)))
            self._status_at = now

    def handle_frame(self, frame, now: float):
        """One frame from the bus: ESC telemetry and liveness are kept; a completed CAN sensor
        message is returned (the caller dates it by its next control period)."""
        source = frame.can_id & 0x7F
        if source not in self._listened:
            # a node we do not listen to: counted, never reassembled (DSDL decoding costs tens
            # of µs a frame, and a flood of strangers must not eat the control loop's time)
            self.foreign_frames += 1
            return None
        got = self.node.decode(frame)
        if got is None:
            return None
        if got.type_name in (ESC_STATUS, NODE_STATUS):
            if got.source_node_id not in self.esc_ids:
                if got.type_name == ESC_STATUS:
                    self.unknown_nodes += 1  # an ESC we do not drive
                return None
            self.heard[got.source_node_id] = now
            if got.type_name == ESC_STATUS:
                tel = esc_telemetry(got, now)
                self.telemetry[tel.index] = tel
            return None
        if got.type_name in (STATIC_PRESSURE, AHRS_SOLUTION):
            if got.source_node_id not in self.links.sensor_node_ids:
                self.unknown_nodes += 1  # a sensor we were not told of: it does not steer the estimate
                return None
            return got
        return None

    def silent(self, now: float) -> list[int]:
        limit = self.links.esc_silent_s
        return [i for i in self.esc_ids if now - self.heard.get(i, -1e18) > limit]

    def arming_check(self) -> str | None:
        silent = self.silent(self.clock())
        return f"arming refused: ESC node {', '.join(map(str, silent))} silent" if silent else None

    def close(self) -> None:
        self.link.close()


#: the simulator's CAN sensor nodes
PRESSURE_NODE_ID = 30
AHRS_NODE_ID = 31


@dataclass
class SimCanSensors:
    """The plant's depth sensor and AHRS as DroneCAN nodes (when the links put them on CAN)."""

    link: CanLink
    pressure: bool
    ahrs: bool

    def __post_init__(self) -> None:
        self.pressure_node = DroneCanNode(PRESSURE_NODE_ID)
        self.ahrs_node = DroneCanNode(AHRS_NODE_ID)

    def takes(self, sample) -> bool:
        return (self.pressure and isinstance(sample, PressureSample)) or (self.ahrs and isinstance(sample, (AttitudeSample, GyroSample)))

    def publish(self, samples: list) -> None:
        """Send the samples this step delivered that belong on CAN."""
        if self.pressure:
            for s in samples:
                if isinstance(s, PressureSample):
                    self.link.send(self.pressure_node.encode(static_pressure(s.pressure_pa)))
        if self.ahrs:
            attitude = next((s for s in samples if isinstance(s, AttitudeSample)), None)
            gyro = next((s for s in samples if isinstance(s, GyroSample)), None)
            if attitude is not None or gyro is not None:
                t = attitude.t if attitude is not None else gyro.t
                rpy = attitude.rpy_rad if attitude is not None else np.full(3, np.nan)
                rates = gyro.rates_body if gyro is not None else np.full(3, np.nan)
                self.link.send(self.ahrs_node.encode(ahrs_solution(usec(t), rpy, rates)))


@dataclass
class SimEscNodes:
    """The simulator's ESCs on the bus, one node per thruster."""

    links: LinksConfig
    layout: ThrusterLayout
    step_s: float
    status_rate_hz: float = 20.0
    link: CanLink | None = None

    def __post_init__(self) -> None:
        self.link = self.link or CanLink(self.links.can)
        ids = self.links.esc_ids(self.layout.n)
        self.nodes = [DroneCanNode(i) for i in ids]
        self.listener = DroneCanNode(ids[0], ignore_sources=frozenset(ids))
        self.escs = SimulatedEscs(self.layout, timeout_s=self.links.esc_timeout_s)
        self.pilot_id = self.links.can.node_id
        self.every = command_every(self.links, self.step_s)
        self.commands = 0
        self.foreign_commands = 0
        self.foreign_frames = 0
        self._status_at = -1e9
        self._node_status_at = -1e9

    def poll(self, t: float, timeout_s: float = 0.0) -> int:
        """Take the RawCommands on the bus (waiting up to ``timeout_s`` for the first);
        how many came."""
        got_n = 0
        for frame in self.link.recv(timeout_s):
            if frame.can_id & 0x7F != self.pilot_id:
                self.foreign_frames += 1  # only the pilot commands these ESCs: others are not even decoded
                continue
            got = self.listener.decode(frame)
            if got is None or got.type_name != RAW_COMMAND:
                continue
            if got.source_node_id != self.pilot_id:
                self.foreign_commands += 1  # a second commander: ignored, as a real ESC bus should be configured
                continue
            self.escs.command(list(got.payload.cmd), t)
            self.commands += 1
            got_n += 1
        return got_n

    def wait_command(self, t: float, deadline_s: float) -> bool:
        """Lockstep: block until a RawCommand arrives (or the wall-clock deadline)."""
        end = time.monotonic() + deadline_s
        while time.monotonic() < end:
            if self.poll(t, 0.05):
                return True
        return False

    def publish(self, thrust_n: np.ndarray, t: float, uptime_s: float) -> None:
        """esc.Status at ``status_rate_hz`` and NodeStatus at 1 Hz (both on ``t``'s clock)."""
        if t - self._status_at >= 1.0 / self.status_rate_hz - 1e-9:
            self._status_at = t
            self.publish_status(thrust_n, t)
        if t - self._node_status_at >= 1.0 - 1e-9:
            self.publish_node_status(uptime_s)
            self._node_status_at = t

    def publish_status(self, thrust_n: np.ndarray, t: float) -> None:
        for node, report in zip(self.nodes, self.escs.reports(thrust_n, t)):
            self.link.send(node.encode(esc_status(report.index, rpm=report.rpm, voltage_v=report.voltage_v, current_a=report.current_a,
                                                  temperature_k=report.temperature_k, power_pct=report.power_pct, error_count=report.error_count)))

    def announce(self, thrust_n: np.ndarray) -> None:
        """NodeStatus and esc.Status of every ESC now (before a run starts)."""
        self.publish_node_status(0.0)
        self.publish_status(thrust_n, 0.0)

    def publish_node_status(self, uptime_s: float) -> None:
        for node in self.nodes:
            self.link.send(node.encode(node_status(uptime_s)))

    def close(self) -> None:
        self.link.close()
