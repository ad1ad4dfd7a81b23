"""DroneCAN messages on our CAN frames, with the ``dronecan`` package's DSDL definitions and
transfer layer: no field is bit-packed by hand here.

:class:`DroneCanNode` turns a message into the frames of one transfer (single- or
multi-frame: transfer CRC, toggle bit, 5-bit transfer ID per data type, all by
``dronecan.transport``) and reassembles received frames into messages, counting malformed
transfers, unknown data types and our own echoes. The functions below build the messages
the bridge sends and turn the ones it receives into our types:

- out: ``uavcan.equipment.esc.RawCommand`` (thrusters, ±8191), ``uavcan.protocol.NodeStatus``;
- in: ``uavcan.equipment.esc.Status`` (per ESC: rpm, voltage, current, temperature, errors),
  ``NodeStatus`` of the others, ``uavcan.equipment.air_data.StaticPressure`` (depth) and
  ``uavcan.equipment.ahrs.Solution`` (attitude and rates), as the same samples the estimator
  takes from MAVLink. ``StaticTemperature`` is decoded and counted but not fused (the filter
  takes the water density from its config, not from temperature).

The thruster traffic takes the compiled codec (:mod:`drivers.can.fast_dronecan`, held
equal to ``dronecan`` bit for bit by the tests): :func:`raw_command` makes a
:class:`RawCommand` value and :func:`esc_status_value` an :class:`EscStatus` one, which
:meth:`DroneCanNode.encode` turns into frames without building the DSDL object (building
one takes longer than the rest of the encoding); a reassembled RawCommand or esc.Status
transfer is checked as ``dronecan``'s ``Transfer.from_frames`` checks it (tail bytes,
transfer CRC) and decoded there too, into the same values. Every other message is
``dronecan``'s both ways.
"""

from __future__ import annotations

import collections
import math
import time
from dataclasses import dataclass, field
from typing import Any

import dronecan
import numpy as np
from dronecan import transport

from autopilot.counters import Counters
from autopilot.model.thrust_curve import RAW_COMMAND_MAX
from autopilot.estimation.samples import AttitudeSample, GyroSample, PressureSample
from autopilot.model.kinematics import quaternion_wxyz
from drivers.can import fast_dronecan
from drivers.can.bus import CanFrame

RAW_COMMAND = "uavcan.equipment.esc.RawCommand"
ESC_STATUS = "uavcan.equipment.esc.Status"
NODE_STATUS = "uavcan.protocol.NodeStatus"
STATIC_PRESSURE = "uavcan.equipment.air_data.StaticPressure"
STATIC_TEMPERATURE = "uavcan.equipment.air_data.StaticTemperature"
AHRS_SOLUTION = "uavcan.equipment.ahrs.Solution"

#: transfer priorities (0 highest, 31 lowest): commands first, housekeeping last
PRIORITY = {RAW_COMMAND: 8, ESC_STATUS: 16, STATIC_PRESSURE: 16, STATIC_TEMPERATURE: 20, AHRS_SOLUTION: 12, NODE_STATUS: 24}

#: NodeStatus health and mode values (uavcan.protocol.NodeStatus)
HEALTH_OK, HEALTH_WARNING, HEALTH_ERROR, HEALTH_CRITICAL = 0, 1, 2, 3
MODE_OPERATIONAL, MODE_INITIALIZATION, MODE_MAINTENANCE = 0, 1, 2


def message(type_name: str, **fields):
    """A DroneCAN message of ``type_name`` (e.g. ``uavcan.equipment.esc.RawCommand``)."""
    return dronecan.TYPENAMES[type_name](**fields)


def type_name(payload) -> str:
    return dronecan.get_dronecan_data_type(payload).full_name


@dataclass(frozen=True)
class Received:
    """One reassembled transfer: who sent it, its type's full name, the message."""

    source_node_id: int
    type_name: str
    payload: Any
    timestamp_s: float


@dataclass
class NodeCounters(Counters):
    transfers: int = 0
    frames_in: int = 0
    malformed: int = 0
    unknown_type: int = 0
    own: int = 0
    anonymous: int = 0


_warmed = False


def _warm_fast_codec() -> None:
    """Compile the RawCommand codec once per process, when the first node is made (compiling
    into an empty numba cache is slow: better at start-up than in the first command)."""
    global _warmed
    if not _warmed:
        fast_dronecan.warm_up()
        _warmed = True


@dataclass
class DroneCanNode:
    """Our node on the bus: transfer IDs out, reassembly in."""

    node_id: int
    counters: NodeCounters = field(default_factory=NodeCounters)
    ignore_sources: frozenset[int] = frozenset()  # other nodes of this process (their echoes)
    #: the thruster traffic decoded by the compiled codec (False: every transfer by dronecan's)
    fast: bool = True
    #: a transfer whose end has not come this long (monotonic s) after its last frame is dropped
    stale_transfer_s: float = 1.0

    def __post_init__(self) -> None:
        if not 1 <= self.node_id <= 127:
            raise ValueError(f"a DroneCAN node id is 1..127, got {self.node_id}")
        _warm_fast_codec()
        self._transfer_ids: dict[int, int] = {}
        self._rx = transport.TransferManager()
        self._rx_count = 0

    def _drop_stale_transfers(self, timeout_s: float) -> None:
        """Forget transfers whose end never came. (dronecan's own remove_inactive_transfers
        deletes from the dict it iterates over, and raises once there is one to remove.)"""
        stamps = self._rx.active_transfer_timestamps
        now = time.monotonic()
        for key in [k for k, t in stamps.items() if now - t > timeout_s]:
            self._rx.active_transfers.pop(key, None)
            stamps.pop(key, None)
            self.counters.malformed += 1

    def _next_transfer_id(self, dtid: int) -> int:
        """The transfer id of this node's next transfer of data type ``dtid`` (0..31, in turn)."""
        tid = self._transfer_ids.get(dtid, 0)
        self._transfer_ids[dtid] = (tid + 1) % 32
        return tid

    def encode(self, payload, *, priority: int | None = None) -> list[CanFrame]:
        """The frames of one broadcast transfer of ``payload`` (a dronecan message, or a
        :class:`RawCommand`) from this node."""
        if isinstance(payload, RawCommand):
            tid = self._next_transfer_id(fast_dronecan.RAW_COMMAND_LAYOUT.dtid)
            prio = PRIORITY[RAW_COMMAND] if priority is None else priority
            return [CanFrame(can_id, data) for can_id, data in
                    fast_dronecan.raw_command_frames(payload.cmd, node_id=self.node_id, transfer_id=tid, priority=prio)]
        if isinstance(payload, EscStatus):
            layout = fast_dronecan.ESC_STATUS_LAYOUT
            tid = self._next_transfer_id(layout.dtid)
            prio = PRIORITY[ESC_STATUS] if priority is None else priority
            return [CanFrame(can_id, data) for can_id, data in
                    fast_dronecan.flat_frames(tuple(payload), node_id=self.node_id, transfer_id=tid, priority=prio, layout=layout)]
        data_type = dronecan.get_dronecan_data_type(payload)
        tid = self._next_transfer_id(data_type.default_dtid)
        prio = PRIORITY.get(data_type.full_name, 16) if priority is None else priority
        transfer = transport.Transfer(transfer_id=tid, source_node_id=self.node_id, payload=payload, transfer_priority=prio)
        return [CanFrame(f.message_id, bytes(f.bytes)) for f in transfer.to_frames()]

    def decode(self, frame: CanFrame) -> Received | None:
        """Feed one frame; the message when it completes a transfer, else None."""
        c = self.counters
        c.frames_in += 1
        if not frame.data:
            c.malformed += 1
            return None
        source = frame.can_id & 0x7F
        if source == self.node_id or source in self.ignore_sources:
            c.own += 1  # our own frames, looped back (udp_multicast delivers them)
            return None
        if source == 0:
            c.anonymous += 1  # anonymous (node-ID allocation): not for us
            return None
        dc_frame = transport.Frame(frame.can_id, frame.data, ts_monotonic=frame.timestamp_s)
        if not dc_frame.start_of_transfer and dc_frame.transfer_key not in self._rx.active_transfers:
            c.malformed += 1  # the middle or end of a transfer whose start we never saw
            return None
        frames = self._rx.receive_frame(dc_frame)
        self._rx_count += 1
        if self._rx_count % 256 == 0:
            self._drop_stale_transfers(self.stale_transfer_s)
        if not frames:
            return None
        fast = _FAST_DECODERS.get((frame.can_id >> 8) & 0xFFFF) if self.fast and not frame.can_id & 0x80 else None
        if fast is not None:  # a message of the thruster traffic: the compiled codec's
            name, seed, decode = fast
            payload = _checked_payload(frames, seed)
            try:
                value = decode(payload) if payload is not None else None
            except ValueError:
                value = None
            if value is None:
                c.malformed += 1
                return None
            c.transfers += 1
            return Received(source, name, value, frame.timestamp_s)
        transfer = transport.Transfer()
        try:
            transfer.from_frames(frames)
        except transport.TransferError as exc:
            if "Unrecognised" in str(exc):
                c.unknown_type += 1
            else:
                c.malformed += 1
            return None
        except (ValueError, IndexError, KeyError, dronecan.UAVCANException):
            c.malformed += 1
            return None
        if transfer.service_not_message:
            c.unknown_type += 1  # services are not served here
            return None
        c.transfers += 1
        return Received(transfer.source_node_id, type_name(transfer.payload), transfer.payload, frame.timestamp_s)


def _checked_payload(frames, seed: int) -> bytes | None:
    """A reassembled transfer's payload, checked as ``dronecan``'s ``Transfer.from_frames``
    checks it: one transfer id; start of transfer on the first frame alone, end on the last
    alone; the toggle bit alternating from 0; a multi-frame transfer's CRC (seeded with the
    data type's) over the rest. None where it would refuse the transfer."""
    tid = frames[0].bytes[-1] & 0x1F
    last = len(frames) - 1
    toggle = 0
    for i, f in enumerate(frames):
        tail = f.bytes[-1]
        if (tail & 0x1F) != tid or bool(tail & 0x80) != (i == 0) or bool(tail & 0x40) != (i == last) or (tail & 0x20) != toggle:
            return None
        toggle ^= 0x20
    payload = b"".join(bytes(f.bytes[:-1]) for f in frames)
    if last == 0:
        return payload
    if len(payload) < 2:
        return None
    body = np.frombuffer(payload, dtype=np.uint8)
    if fast_dronecan.transfer_crc(body, 2, body.shape[0], seed) != payload[0] | (payload[1] << 8):
        return None
    return payload[2:]


def _raw_command_of(payload: bytes) -> "RawCommand":
    return RawCommand(tuple(fast_dronecan.decode_raw_command(payload)))


def _esc_status_of(payload: bytes) -> "EscStatus":
    return EscStatus(**fast_dronecan.decode_esc_status(payload))


# --------------------------------------------------------------------------------------
# out


class RawCommandUnits:
    """PWM µs → ``esc.RawCommand`` units, thruster by thruster: round(8191 × (pwm −
    neutral) / half_range), held to ±8191 (the message's range; the core's pulses lie
    within the curve's, so the hold is only there for a pulse handed in from elsewhere)."""

    def __init__(self, neutral_pwm_us: np.ndarray, half_range_us: np.ndarray):
        self.neutral_pwm_us = np.asarray(neutral_pwm_us, dtype=np.float64)
        self.half_range_us = np.asarray(half_range_us, dtype=np.float64)

    @classmethod
    def from_layout(cls, layout) -> "RawCommandUnits":
        curves = [t.curve for t in layout.thrusters]
        return cls(np.array([c.neutral_pwm_us for c in curves]), np.array([c.half_range_us for c in curves]))

    def raw(self, pwm_us: np.ndarray) -> np.ndarray:
        """(n,) int64 RawCommand values for PWM µs (n,); NaN → 0 (stop)."""
        norm = (np.asarray(pwm_us, dtype=np.float64) - self.neutral_pwm_us) / self.half_range_us
        norm[norm != norm] = 0.0  # NaN: stop (numpy's nan_to_num costs more than this whole call)
        np.clip(norm, -1.0, 1.0, out=norm)
        return np.rint(norm * RAW_COMMAND_MAX).astype(np.int64)


@dataclass(frozen=True)
class RawCommand:
    """``uavcan.equipment.esc.RawCommand``'s content: one command per ESC (index =
    position), each within ±8191. :meth:`DroneCanNode.encode` sends it through the compiled
    codec; :meth:`to_dronecan` is the same message as a ``dronecan`` object."""

    cmd: tuple[int, ...]

    def to_dronecan(self):
        return message(RAW_COMMAND, cmd=list(self.cmd))


def raw_command(raw: np.ndarray | list[int]) -> RawCommand:
    """RawCommand for the thrusters in order (ESC index = position), rounded, clipped to
    ±8191; NaN sent as 0 (stop). At most 20 ESCs."""
    values = [int(max(-RAW_COMMAND_MAX, min(RAW_COMMAND_MAX, round(v)))) if v == v else 0 for v in np.asarray(raw, dtype=np.float64).tolist()]
    if len(values) > fast_dronecan.RAW_COMMAND_LAYOUT.max_size:
        raise ValueError(f"RawCommand carries at most {fast_dronecan.RAW_COMMAND_LAYOUT.max_size} ESCs, got {len(values)}")
    return RawCommand(tuple(values))


def node_status(uptime_s: float, *, health: int = HEALTH_OK, mode: int = MODE_OPERATIONAL, vendor_code: int = 0):
    return message(NODE_STATUS, uptime_sec=int(uptime_s), health=health, mode=mode, sub_mode=0, vendor_specific_status_code=vendor_code)


def _esc_status_fields(index: int, rpm: float, voltage_v: float, current_a: float, temperature_k: float, power_pct: float, error_count: int) -> dict:
    return {
        "error_count": int(error_count),
        "voltage": float(voltage_v),
        "current": float(current_a),
        "temperature": float(temperature_k),
        "rpm": int(round(rpm)),
        "power_rating_pct": int(max(0, min(127, round(power_pct)))),
        "esc_index": int(index),
    }


def esc_status(index: int, *, rpm: float, voltage_v: float, current_a: float, temperature_k: float, power_pct: float, error_count: int = 0):
    """esc.Status as a ``dronecan`` object."""
    return message(ESC_STATUS, **_esc_status_fields(index, rpm, voltage_v, current_a, temperature_k, power_pct, error_count))


#: ``uavcan.equipment.esc.Status``'s fields, by name and in DSDL order: what
#: :meth:`DroneCanNode.encode` sends through the compiled codec, and what it decodes to
EscStatus = collections.namedtuple("EscStatus", fast_dronecan.ESC_STATUS_LAYOUT.fields)

#: the data types decoded by the compiled codec: dtid → (type name, CRC seed, decoder)
_FAST_DECODERS = {
    fast_dronecan.RAW_COMMAND_LAYOUT.dtid: (RAW_COMMAND, fast_dronecan.RAW_COMMAND_LAYOUT.seed, _raw_command_of),
    fast_dronecan.ESC_STATUS_LAYOUT.dtid: (ESC_STATUS, fast_dronecan.ESC_STATUS_LAYOUT.seed, _esc_status_of),
}


def esc_status_value(index: int, *, rpm: float, voltage_v: float, current_a: float, temperature_k: float, power_pct: float,
                     error_count: int = 0) -> EscStatus:
    """:func:`esc_status` as an :class:`EscStatus` value, for the compiled codec."""
    return EscStatus(**_esc_status_fields(index, rpm, voltage_v, current_a, temperature_k, power_pct, error_count))


def static_pressure(pressure_pa: float, variance_pa2: float = 400.0):
    return message(STATIC_PRESSURE, static_pressure=float(pressure_pa), static_pressure_variance=float(variance_pa2))


def static_temperature(temperature_k: float, variance_k2: float = 0.25):
    return message(STATIC_TEMPERATURE, static_temperature=float(temperature_k), static_temperature_variance=float(variance_k2))


def ahrs_solution(t_usec: int, rpy_rad: np.ndarray, rates_body: np.ndarray):
    return message(
        AHRS_SOLUTION,
        timestamp=message("uavcan.Timestamp", usec=int(t_usec)),
        orientation_xyzw=quaternion_xyzw(*(float(v) for v in rpy_rad)),
        angular_velocity=[float(v) for v in rates_body],
        linear_acceleration=[0.0, 0.0, 0.0],
    )


def quaternion_xyzw(phi: float, theta: float, psi: float) -> list[float]:
    """Body-to-NED quaternion (x, y, z, w) of the zyx Euler angles."""
    w, x, y, z = quaternion_wxyz(phi, theta, psi)
    return [x, y, z, w]


def euler_from_xyzw(x: float, y: float, z: float, w: float) -> np.ndarray:
    """zyx Euler angles (roll, pitch, yaw) of a quaternion, normalised first."""
    n = math.sqrt(x * x + y * y + z * z + w * w)
    if not n > 0.0 or not math.isfinite(n):
        raise ValueError("quaternion of zero or non-finite norm")
    x, y, z, w = x / n, y / n, z / n, w / n
    phi = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    theta = math.asin(max(-1.0, min(1.0, 2.0 * (w * y - z * x))))
    psi = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return np.array([phi, theta, psi])


# --------------------------------------------------------------------------------------
# in


@dataclass(frozen=True)
class EscTelemetry:
    """One ESC's esc.Status, SI (temperature in °C as ground stations show it)."""

    node_id: int
    index: int
    rpm: int
    voltage_v: float
    current_a: float
    temperature_c: float
    power_pct: int
    error_count: int
    t: float


def esc_telemetry(received: Received, t: float) -> EscTelemetry:
    p = received.payload
    return EscTelemetry(received.source_node_id, int(p.esc_index), int(p.rpm), float(p.voltage), float(p.current),
                        float(p.temperature) - 273.15, int(p.power_rating_pct), int(p.error_count), t)


def samples_from(received: Received, t_arrival: float, *, delays_s: dict[str, float], names: dict[str, str]) -> list:
    """The estimator's samples in a CAN sensor message. StaticPressure carries no time: it is
    dated by its arrival less the sensor's configured delay; ahrs.Solution by its own
    timestamp when it has one."""
    p = received.payload
    out = []
    if received.type_name == STATIC_PRESSURE and "pressure" in names:
        value = float(p.static_pressure)
        if math.isfinite(value):
            out.append(PressureSample(t_arrival - delays_s.get("pressure", 0.0), value, names["pressure"]))
    elif received.type_name == AHRS_SOLUTION:
        t = p.timestamp.usec / 1e6 if p.timestamp.usec else t_arrival - delays_s.get("ahrs", 0.0)
        q = [float(v) for v in p.orientation_xyzw]
        if "ahrs" in names and all(math.isfinite(v) for v in q):
            try:
                out.append(AttitudeSample(t, euler_from_xyzw(*q), names["ahrs"]))
            except ValueError:
                pass
        rates = np.array([float(v) for v in p.angular_velocity])
        if "gyro" in names and rates.shape == (3,) and np.all(np.isfinite(rates)):
            out.append(GyroSample(t, rates, names["gyro"]))
    return out
