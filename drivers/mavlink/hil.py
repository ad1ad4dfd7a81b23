"""Pure codecs between the standard MAVLink HIL messages and auvbridge's samples and commands.

No sockets: each function maps one message to or from our types (SI inside; MAVLink's
units at the edge: hPa, gauss, degE7, mm, cm/s, µs). The plant (``auvbridge sim``) encodes,
the autopilot (``auvbridge pilot``) decodes; both directions are tested as round trips.

- ``HIL_SENSOR``: accelerometer (specific force, m/s²), gyro (rad/s), magnetometer
  (gauss), absolute pressure (hPa; under water it is the water pressure, depth follows from
  it), with the ``fields_updated`` bits saying which are fresh.
- ``VISION_POSITION_DELTA``: a DVL, per ardupilotmega.xml: ``time_delta_usec`` the time
  since the last report, ``angle_delta`` the rotation vector from the previous body frame
  (FRD) to the current one, ``position_delta`` the change in position from the previous
  body frame, rotated to the current one (so ``R_cur^T (p_cur - p_prev)`` in NED terms);
  the pilot reads the DVL's velocity as ``position_delta / time_delta`` (the interval's
  mean, in the current body frame) turned back by half ``angle_delta`` into the body frame
  of the interval's midpoint, the time it is dated at; ``confidence`` 0 means no bottom lock.
- ``VISION_POSITION_ESTIMATE``: a USBL fix in local NED; its attitude fields are NaN
  (a USBL measures no attitude).
- ``HIL_GPS``: a surface fix, latitude and longitude about a configured origin.
- ``HIL_ACTUATOR_CONTROLS``: normalised thruster commands [-1, 1] (``_norm``), thruster
  with ``channel`` c in ``controls[c - 1]``, at most 16 channels, with the lockstep flag.
  The normalisation lives here (:class:`ActuatorChannels`), not in the core, which hands
  over PWM µs already limited.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from autopilot.errors import ConfigError
from autopilot.estimation.samples import DvlSample, GpsSample, GyroSample, ImuSample, PressureSample, UsblSample
from drivers.mavlink import fastcodec
from drivers.mavlink.fastcodec import BY_NAME, FAST_CLASSES
from drivers.mavlink.protocol import dialect

# the dialect's message classes with the fast pack (drivers.mavlink.fastcodec): the same
# messages and the same packets, written without pymavlink's per-byte work
_HIL_SENSOR = FAST_CLASSES["HIL_SENSOR"]
_VISION_POSITION_DELTA = FAST_CLASSES["VISION_POSITION_DELTA"]
_VISION_POSITION_ESTIMATE = FAST_CLASSES["VISION_POSITION_ESTIMATE"]
_HIL_GPS = FAST_CLASSES["HIL_GPS"]
_HIL_ACTUATOR_CONTROLS = FAST_CLASSES["HIL_ACTUATOR_CONTROLS"]
#: the hot messages' layouts, for the ``*_fields`` builders and a link's ``send_fields``
ACTUATOR_LAYOUT = BY_NAME["HIL_ACTUATOR_CONTROLS"]
SENSOR_LAYOUT = BY_NAME["HIL_SENSOR"]
DELTA_LAYOUT = BY_NAME["VISION_POSITION_DELTA"]
ESTIMATE_LAYOUT = BY_NAME["VISION_POSITION_ESTIMATE"]
GPS_LAYOUT = BY_NAME["HIL_GPS"]
_CONTROLS_AT = np.array(fastcodec.CONTROLS_AT, dtype=np.int64)

# HIL_SENSOR fields_updated bits (MAVLink common.xml, HIL_SENSOR_UPDATED_FLAGS)
ACCEL_BITS = 0b111
GYRO_BITS = 0b111 << 3
MAG_BITS = 0b111 << 6
ABS_PRESSURE_BIT = 1 << 9
TEMPERATURE_BIT = 1 << 12
#: HIL_ACTUATOR_CONTROLS flags bit 0: lockstep (the simulator steps once per message)
LOCKSTEP_FLAG = 1
#: HIL_ACTUATOR_CONTROLS carries this many controls
HIL_CHANNELS = 16
EARTH_RADIUS_M = 6_378_137.0  # WGS-84 equatorial radius, for the local flat-earth projection


def usec(t_s: float) -> int:
    return int(round(t_s * 1e6))


def seconds(t_usec: int) -> float:
    return t_usec * 1e-6


# ------------------------------------------------------------------------------------------
# HIL_SENSOR


def hil_sensor(t_s: float, **fresh):
    """A HIL_SENSOR message with the given fields marked fresh (the others are zero);
    the keywords are :func:`hil_sensor_fields`'s."""
    return _HIL_SENSOR(*hil_sensor_fields(t_s, **fresh))


def hil_sensor_fields(
    t_s: float,
    *,
    specific_force_body: np.ndarray | None = None,
    rates_body: np.ndarray | None = None,
    mag_body_gauss: np.ndarray | None = None,
    pressure_pa: float | None = None,
    temperature_c: float | None = None,
) -> tuple:
    """:func:`hil_sensor`'s field values, in the message's constructor order."""
    fields = 0
    acc = np.zeros(3) if specific_force_body is None else np.asarray(specific_force_body, dtype=np.float64)
    gyro = np.zeros(3) if rates_body is None else np.asarray(rates_body, dtype=np.float64)
    mag = np.zeros(3) if mag_body_gauss is None else np.asarray(mag_body_gauss, dtype=np.float64)
    fields |= ACCEL_BITS if specific_force_body is not None else 0
    fields |= GYRO_BITS if rates_body is not None else 0
    fields |= MAG_BITS if mag_body_gauss is not None else 0
    fields |= ABS_PRESSURE_BIT if pressure_pa is not None else 0
    fields |= TEMPERATURE_BIT if temperature_c is not None else 0
    return (
        usec(t_s),
        *acc.tolist(),
        *gyro.tolist(),
        *mag.tolist(),
        (pressure_pa or 0.0) / 100.0,
        0.0,
        0.0,
        temperature_c or 0.0,
        fields,
        0,
    )


#: sensor names when no map is given: each kind's own name
DEFAULT_SENSOR_NAMES = {"pressure": "pressure", "gyro": "gyro", "imu": "imu"}


def samples_from_hil_sensor(msg, names: dict[str, str] | None = None, delays_s: dict[str, float] | None = None) -> list:
    """The fresh fields of a HIL_SENSOR as samples (pressure, gyro, IMU): the one decoder of
    this message (the pilot's frame decoder, replay and the tests use it).

    ``names`` maps each kind to the sensor that reads it (kinds absent are not decoded);
    ``delays_s`` dates each kind's field at ``time_usec`` less its delay (s), computed in
    whole µs so that every reader gets the same float."""
    names = DEFAULT_SENSOR_NAMES if names is None else names
    delays_s = delays_s or {}
    t_usec = msg.time_usec
    fields = msg.fields_updated
    out = []

    def stamp(kind: str) -> float:
        return (t_usec - int(round(delays_s.get(kind, 0.0) * 1e6))) / 1e6

    if fields & ABS_PRESSURE_BIT and "pressure" in names:
        out.append(PressureSample(stamp("pressure"), float(msg.abs_pressure) * 100.0, names["pressure"]))
    if fields & GYRO_BITS == GYRO_BITS and "gyro" in names:
        out.append(GyroSample(stamp("gyro"), np.array([msg.xgyro, msg.ygyro, msg.zgyro], dtype=np.float64), names["gyro"]))
    if fields & ACCEL_BITS == ACCEL_BITS and "imu" in names:
        out.append(ImuSample(stamp("imu"), np.array([msg.xacc, msg.yacc, msg.zacc], dtype=np.float64), names["imu"]))
    return out


def mag_from_hil_sensor(msg) -> np.ndarray | None:
    """The magnetometer reading (gauss, body) if fresh."""
    if msg.fields_updated & MAG_BITS != MAG_BITS:
        return None
    return np.array([msg.xmag, msg.ymag, msg.zmag], dtype=np.float64)


# ------------------------------------------------------------------------------------------
# DVL and USBL


def rotation_vector(R: np.ndarray) -> np.ndarray:
    """The rotation vector (axis × angle, rad, angle in [0, π)) of a rotation matrix (3 × 3)."""
    cos_angle = min(1.0, max(-1.0, (float(R[0, 0] + R[1, 1] + R[2, 2]) - 1.0) / 2.0))
    angle = math.acos(cos_angle)
    axis_sin = 0.5 * np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])  # axis · sin(angle)
    if angle < 1e-6:
        return axis_sin  # sin(angle) ≈ angle
    return axis_sin * (angle / math.sin(angle))


def rotation_matrix(rotvec: np.ndarray) -> np.ndarray:
    """The rotation matrix (3 × 3) of a rotation vector (rad), by Rodrigues' formula."""
    w = np.asarray(rotvec, dtype=np.float64)
    angle = math.sqrt(float(w @ w))
    K = np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])
    if angle < 1e-9:
        return np.eye(3) + K + 0.5 * (K @ K)
    return np.eye(3) + (math.sin(angle) / angle) * K + ((1.0 - math.cos(angle)) / (angle * angle)) * (K @ K)


def vision_position_delta(sample: DvlSample, dt_s: float):
    """The report of a DVL that held ``sample``'s velocity, without turning, over the
    ``dt_s`` about its time (a test's shorthand; the simulator sends the true deltas
    through :func:`vision_position_delta_message`). It decodes back to ``sample``."""
    if not dt_s > 0.0:
        raise ValueError(f"dt_s must be > 0, got {dt_s!r}")
    dt_usec = usec(dt_s)
    delta = np.asarray(sample.velocity_body, dtype=np.float64) * (dt_usec / 1e6)
    end_s = (usec(sample.t) + dt_usec - dt_usec // 2) / 1e6
    return vision_position_delta_message(end_s, dt_usec / 1e6, np.zeros(3), delta, valid=sample.valid)


def vision_position_delta_message(
    t_s: float, time_delta_s: float, angle_delta_rad: np.ndarray, position_delta_m: np.ndarray, *, valid: bool = True
):
    """A DVL report as ardupilotmega.xml defines VISION_POSITION_DELTA (module docstring):
    ``time_delta_s`` since the last report, ``angle_delta_rad`` (3,) the rotation vector
    from the previous body frame to the current, ``position_delta_m`` (3,) the change in
    position rotated to the current body frame; no bottom lock → confidence 0."""
    return _VISION_POSITION_DELTA(*vision_position_delta_fields(t_s, time_delta_s, angle_delta_rad, position_delta_m, valid=valid))


def vision_position_delta_fields(
    t_s: float, time_delta_s: float, angle_delta_rad: np.ndarray, position_delta_m: np.ndarray, *, valid: bool = True
) -> tuple:
    """:func:`vision_position_delta_message`'s field values, in its constructor order."""
    if not time_delta_s > 0.0:
        raise ValueError(f"time_delta_s must be > 0, got {time_delta_s!r}")
    return usec(t_s), usec(time_delta_s), [float(v) for v in angle_delta_rad], [float(v) for v in position_delta_m], 100.0 if valid else 0.0


def dvl_from_vision_position_delta(msg, *, sensor: str = "dvl") -> DvlSample | None:
    """The DVL sample in a VISION_POSITION_DELTA: position_delta / time_delta is the mean
    velocity over the interval in the current body frame; dated at the interval's midpoint
    (whole µs, rounded down: the time a mean velocity stands for), it is turned by half
    ``angle_delta`` into that midpoint's body frame. None if the time delta is not positive
    or a delta is not finite."""
    t_usec, dt_usec = msg.time_usec, msg.time_delta_usec
    angle = np.asarray(msg.angle_delta, dtype=np.float64)
    if dt_usec <= 0 or not np.all(np.isfinite(angle)) or not np.all(np.isfinite(msg.position_delta)):
        return None
    half_turn = rotation_matrix(0.5 * angle)
    velocity = half_turn @ (np.asarray(msg.position_delta, dtype=np.float64) / seconds(dt_usec))
    prev_usec = t_usec - dt_usec
    return DvlSample((prev_usec + dt_usec // 2) / 1e6, velocity, bool(msg.confidence > 0.0), sensor)


def vision_position_estimate(sample: UsblSample, sigma_m: np.ndarray | None = None):
    """A USBL fix in local NED; attitude NaN; the position variances in the covariance's
    upper triangle (x, y, z diagonal entries 0, 6, 11) when ``sigma_m`` is given (else NaN)."""
    return _VISION_POSITION_ESTIMATE(*vision_position_estimate_fields(sample, sigma_m))


def vision_position_estimate_fields(sample: UsblSample, sigma_m: np.ndarray | None = None) -> tuple:
    """:func:`vision_position_estimate`'s field values, in its constructor order."""
    covariance = [math.nan] * 21
    if sigma_m is not None:
        var = np.asarray(sigma_m, dtype=np.float64) ** 2
        covariance = [0.0] * 21
        covariance[0], covariance[6], covariance[11] = var
    x, y, z = (float(v) for v in sample.position_ned)
    return usec(sample.t), x, y, z, math.nan, math.nan, math.nan, covariance, 0


def usbl_from_vision_position_estimate(msg, *, sensor: str = "usbl") -> UsblSample:
    return UsblSample(seconds(msg.usec), np.array([msg.x, msg.y, msg.z], dtype=np.float64), sensor)


# ------------------------------------------------------------------------------------------
# GPS at the surface


@dataclass(frozen=True)
class Origin:
    """The local NED origin: latitude, longitude (deg) and altitude (m, above MSL)."""

    lat_deg: float
    lon_deg: float
    alt_m: float = 0.0

    def to_global(self, north_m: float, east_m: float) -> tuple[float, float]:
        lat = self.lat_deg + math.degrees(north_m / EARTH_RADIUS_M)
        lon = self.lon_deg + math.degrees(east_m / (EARTH_RADIUS_M * math.cos(math.radians(self.lat_deg))))
        return lat, lon

    def to_local(self, lat_deg: float, lon_deg: float) -> tuple[float, float]:
        north = math.radians(lat_deg - self.lat_deg) * EARTH_RADIUS_M
        east = math.radians(lon_deg - self.lon_deg) * EARTH_RADIUS_M * math.cos(math.radians(self.lat_deg))
        return north, east


def hil_gps(sample: GpsSample, origin: Origin, *, eph_m: float = 2.5, satellites: int = 10):
    """A surface fix as HIL_GPS: 3D fix at ``origin``'s altitude, no velocity or course."""
    return _HIL_GPS(*hil_gps_fields(sample, origin, eph_m=eph_m, satellites=satellites))


def hil_gps_fields(sample: GpsSample, origin: Origin, *, eph_m: float = 2.5, satellites: int = 10) -> tuple:
    """:func:`hil_gps`'s field values, in its constructor order."""
    lat, lon = origin.to_global(*sample.north_east)
    return (
        usec(sample.t),
        3,  # 3D fix
        int(round(lat * 1e7)),
        int(round(lon * 1e7)),
        int(round(origin.alt_m * 1000.0)),
        int(round(eph_m * 100.0)),
        65535,
        65535,
        0,
        0,
        0,
        65535,
        satellites,
        0,
        0,
    )


def gps_from_hil_gps(msg, origin: Origin, *, sensor: str = "gps") -> GpsSample | None:
    """The fix as local north/east (m) about ``origin``; None without a 2D or 3D fix."""
    if msg.fix_type < 2:
        return None
    north, east = origin.to_local(msg.lat * 1e-7, msg.lon * 1e-7)
    return GpsSample(seconds(msg.time_usec), np.array([north, east]), sensor)


# ------------------------------------------------------------------------------------------
# actuators


class ChannelError(ConfigError):
    """A thruster layout HIL_ACTUATOR_CONTROLS cannot carry (a channel above 16, or shared)."""


@dataclass(frozen=True)
class ActuatorChannels:
    """Where each thruster's command goes in HIL_ACTUATOR_CONTROLS, and its unit there.

    ``index[i]`` is thruster i's ``channel`` − 1 (layout order); ``neutral_pwm_us`` and
    ``half_range_us`` (n,) turn PWM µs into ``_norm`` [-1, 1] and back, as ArduSub and the
    thrust curves define it (``(pwm − neutral) / half_range``)."""

    index: tuple[int, ...]
    neutral_pwm_us: np.ndarray
    half_range_us: np.ndarray

    @classmethod
    def from_layout(cls, layout, *, source: str | None = None) -> "ActuatorChannels":
        """From a :class:`~autopilot.allocation.ThrusterLayout` (every thruster with a curve);
        :class:`ChannelError` names the file (``source``), the thruster and the key whose
        channel the message cannot carry."""
        index = []
        for i, thruster in enumerate(layout.thrusters):
            if not 1 <= thruster.channel <= HIL_CHANNELS:
                raise ChannelError(
                    f"thruster {thruster.name!r} is on channel {thruster.channel}; HIL_ACTUATOR_CONTROLS carries channels 1..{HIL_CHANNELS}",
                    source=source,
                    key=f"thrusters[{i}].channel",
                )
            if thruster.curve is None:
                raise ChannelError(f"thruster {thruster.name!r} has no thrust curve: no command unit for it", source=source, key=f"thrusters[{i}].curve")
            index.append(thruster.channel - 1)
        if len(set(index)) != len(index):
            raise ChannelError("two thrusters share a HIL_ACTUATOR_CONTROLS channel", source=source, key="thrusters.channel")
        curves = [t.curve for t in layout.thrusters]
        return cls(tuple(index), np.array([c.neutral_pwm_us for c in curves]), np.array([c.half_range_us for c in curves]))

    def __post_init__(self) -> None:
        # the compiled pack's inputs: the channels as an array, a buffer for the packet
        object.__setattr__(self, "_index", np.array(self.index, dtype=np.int64))
        object.__setattr__(self, "_buffer", np.zeros(fastcodec.HEADER_LEN + ACTUATOR_LAYOUT.size + fastcodec.CRC_LEN, dtype=np.uint8))
        object.__setattr__(self, "_header", np.zeros(3, dtype=np.int64))  # (seq, system, component) of the packet being packed

    def _header_of(self, mav) -> np.ndarray:
        header = self._header
        header[0], header[1], header[2] = mav.seq, mav.srcSystem, mav.srcComponent
        return header

    @property
    def n(self) -> int:
        return len(self.index)

    def controls(self, pwm_us: np.ndarray) -> list[float]:
        """The 16 controls for the thrusters' PWM µs (n,): ``_norm`` on each one's channel,
        0 elsewhere; NaN sent as 0 (neutral). No clamp: the core's codec already holds each
        pulse within the curve's [min, max], which maps into [-1, 1]."""
        pwm = np.asarray(pwm_us, dtype=np.float64)
        if pwm.shape != (self.n,):
            raise ValueError(f"need {self.n} PWM values, got shape {pwm.shape}")
        norm = ((pwm - self.neutral_pwm_us) / self.half_range_us).tolist()
        controls = [0.0] * HIL_CHANNELS
        for i, v in zip(self.index, norm):
            controls[i] = v if v == v else 0.0
        return controls

    def pwm_us(self, controls_norm: np.ndarray) -> np.ndarray:
        """The thrusters' PWM µs (n,) from the 16 controls (the simulator's side)."""
        c = np.asarray(controls_norm, dtype=np.float64)
        return self.neutral_pwm_us + c[list(self.index)] * self.half_range_us

    def message(self, t_s: float, pwm_us: np.ndarray, *, armed: bool, lockstep: bool = True):
        """HIL_ACTUATOR_CONTROLS at ``t_s`` for the thrusters' PWM µs (n,)."""
        return _HIL_ACTUATOR_CONTROLS(*self.fields(t_s, pwm_us, armed=armed, lockstep=lockstep))

    def pack(self, mav, t_s: float, pwm_us: np.ndarray, *, armed: bool, lockstep: bool = True) -> bytes:
        """:meth:`message` packed by ``mav`` (with its sequence, system and component), as
        pymavlink packs it: in one compiled call (:func:`~drivers.mavlink.fastcodec.pack_controls`)
        for an unsigned MAVLink 2 packet with a stamp uint64 holds, else through :meth:`fields`
        (which refuses what pymavlink refuses)."""
        pwm = np.asarray(pwm_us, dtype=np.float64)
        time_usec = usec(t_s)
        if pwm.shape == (self.n,) and 0 <= time_usec < 1 << 63 and not mav.signing.sign_outgoing and fastcodec.WIRE_V2:
            length = fastcodec.pack_controls(
                pwm, self._index, self.neutral_pwm_us, self.half_range_us, time_usec, LOCKSTEP_FLAG if lockstep else 0,
                dialect.MAV_MODE_FLAG_SAFETY_ARMED if armed else 0, self._header_of(mav),
                ACTUATOR_LAYOUT.msg_id, ACTUATOR_LAYOUT.crc_extra, _CONTROLS_AT, self._buffer,
            )
            if length > 0:
                return self._buffer[:length].tobytes()
        return fastcodec.pack_fields(mav, ACTUATOR_LAYOUT, self.fields(t_s, pwm_us, armed=armed, lockstep=lockstep))

    def fields(self, t_s: float, pwm_us: np.ndarray, *, armed: bool, lockstep: bool = True) -> tuple:
        """:meth:`message`'s field values, in its constructor's order (for a link's
        ``send_fields``, which packs them without building the message)."""
        mode = dialect.MAV_MODE_FLAG_SAFETY_ARMED if armed else 0
        return usec(t_s), self.controls(pwm_us), mode, LOCKSTEP_FLAG if lockstep else 0


def hil_actuator_controls(t_s: float, controls_norm: np.ndarray, *, armed: bool, lockstep: bool = True):
    """HIL_ACTUATOR_CONTROLS from controls already in channel order (``controls_norm[c - 1]``
    for channel c, at most 16; the rest 0); NaN sent as 0, and values held to [-1, 1]: the
    raw form, for neutral commands and tests (a cycle's commands go through
    :meth:`ActuatorChannels.message`)."""
    values = controls_norm.tolist() if isinstance(controls_norm, np.ndarray) else list(controls_norm)
    if len(values) > HIL_CHANNELS or (isinstance(controls_norm, np.ndarray) and controls_norm.ndim != 1):
        raise ValueError(f"at most {HIL_CHANNELS} commands in one dimension, got shape {np.shape(controls_norm)}")
    controls = [0.0] * HIL_CHANNELS
    for i, v in enumerate(values):
        controls[i] = (-1.0 if v < -1.0 else 1.0 if v > 1.0 else float(v)) if v == v else 0.0
    mode = dialect.MAV_MODE_FLAG_SAFETY_ARMED if armed else 0
    return _HIL_ACTUATOR_CONTROLS(usec(t_s), controls, mode, LOCKSTEP_FLAG if lockstep else 0)


@dataclass(frozen=True)
class ActuatorCommand:
    t: float
    commands_norm: np.ndarray  # (16,)
    armed: bool
    lockstep: bool


@dataclass(frozen=True)
class AnswerFrame:
    """A lockstep answer read by :class:`AnswerLane`, without a message: what
    :func:`actuator_command` makes of its HIL_ACTUATOR_CONTROLS, and the thrusters' pulses
    :meth:`ActuatorChannels.pwm_us` makes of its controls. ``packets``: the one packet (for
    the tlog)."""

    packets: list[bytes]
    time_usec: int
    flags: int
    armed: bool
    pwm_us: np.ndarray  # (n,) µs, from the controls as actuator_command holds them (NaN 0, within ±1)


class AnswerLane:
    """The simulator's reading of a lockstep answer: a datagram of one whole unsigned
    MAVLink 2 HIL_ACTUATOR_CONTROLS with a good CRC (``parser.take_frames`` checks it and
    counts it as its ``parse`` would) read in one compiled call (:func:`_read_answer`)
    into an :class:`AnswerFrame`; any other datagram None, for the messages path."""

    def __init__(self, parser, channels: ActuatorChannels) -> None:
        self.parser = parser
        self.channels = channels
        self._kind = [layout.name for layout in fastcodec.LAYOUTS].index(ACTUATOR_LAYOUT.name)
        self._kinds = frozenset((self._kind,))
        self._frames = np.zeros((fastcodec.MAX_FRAMES, 3), dtype=np.int64)
        self._words = np.zeros(3, dtype=np.uint64)  # time_usec, flags, mode
        self.frames = 0  # answers taken
        # compiled now (or loaded from numba's cache), before the first answer: on a
        # read-only buffer, as a datagram's bytes are (numba compiles each apart)
        _read_answer(np.frombuffer(bytes(fastcodec.HEADER_LEN + ACTUATOR_LAYOUT.size), dtype=np.uint8), 0, ACTUATOR_LAYOUT.size, _CONTROLS_AT,
                     channels._index, channels.neutral_pwm_us, channels.half_range_us, np.empty(channels.n), self._words)

    def take(self, datagram: bytes) -> AnswerFrame | None:
        if not datagram or self.parser.take_frames(datagram, self._kinds, self._frames, closing=self._kind) != 1:
            return None
        self.frames += 1
        start, _kind, plen = self._frames[0].tolist()
        c = self.channels
        pwm = np.empty(c.n)
        words = self._words
        _read_answer(np.frombuffer(datagram, dtype=np.uint8), start, plen, _CONTROLS_AT, c._index, c.neutral_pwm_us, c.half_range_us, pwm, words)
        time_usec, flags, mode = words.tolist()
        return AnswerFrame([datagram], time_usec, flags, bool(mode & dialect.MAV_MODE_FLAG_SAFETY_ARMED), pwm)


@njit(cache=True)
def _read_answer(buf, start, plen, at, index, neutral, half_range, pwm, words):
    """HIL_ACTUATOR_CONTROLS's payload (``plen`` bytes after the header at ``start``; the
    zeros MAVLink 2 cut from its end read as 0; ``at``: :data:`~drivers.mavlink.fastcodec.CONTROLS_AT`,
    the offsets the pilot packs it at): its stamp, flags and mode into ``words``,
    and thruster i's pulse ``neutral + control[index[i]] · half_range`` into ``pwm``, each
    control as :func:`actuator_command` holds it (NaN 0, clipped to ±1)."""
    payload = start + fastcodec.HEADER_LEN
    end = payload + plen
    words[0] = fastcodec.uint_at(buf, payload + at[0], 8, end)
    words[1] = fastcodec.uint_at(buf, payload + at[1], 8, end)
    words[2] = fastcodec.uint_at(buf, payload + at[3], 1, end)
    for i in range(index.shape[0]):
        v = np.float64(np.uint32(fastcodec.uint_at(buf, payload + at[2] + 4 * index[i], 4, end)).view(np.float32))
        v = 0.0 if v != v else -1.0 if v < -1.0 else 1.0 if v > 1.0 else v
        pwm[i] = neutral[i] + v * half_range[i]


def actuator_command(msg) -> ActuatorCommand:
    """What a HIL_ACTUATOR_CONTROLS asks for; NaN or out-of-range controls become 0 or ±1."""
    # element by element: sixteen floats, where numpy's calls would cost more than the work
    controls = np.array([0.0 if v != v else -1.0 if v < -1.0 else 1.0 if v > 1.0 else v for v in msg.controls], dtype=np.float64)
    return ActuatorCommand(
        seconds(msg.time_usec),
        controls,
        bool(msg.mode & dialect.MAV_MODE_FLAG_SAFETY_ARMED),
        bool(msg.flags & LOCKSTEP_FLAG),
    )
