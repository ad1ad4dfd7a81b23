"""The lockstep HIL frame: what the plant sends per step, and how the autopilot reads it.

Per plant step at time t_k the simulator sends one datagram holding, in order:

- one message per sample delivered at t_k, stamped with its *measurement* time:
  ``VISION_POSITION_DELTA`` (DVL; the deltas since the previous report: the truth's
  rotation between the two reports, and the DVL's velocity, the mean over the interval as
  the plant's sensor measures it, × the interval, in the current body frame),
  ``VISION_POSITION_ESTIMATE`` (USBL), ``HIL_GPS`` (GPS at the surface), ``ATTITUDE`` from
  the AHRS (component ``MAV_COMP_ID_IMU``; milliseconds, so AHRS times are exact when they
  fall on whole ms; its rates are the body rates at the measurement time);
- ``HIL_STATE_QUATERNION``, the truth, every ``truth_every``-th frame (for the log and
  ground-station tools; the autopilot does not read it, and the run's metrics come from the
  simulator's full-rate truth record); ``xacc..zacc`` are what an accelerometer at the body
  origin reads (specific force, body FRD, mG), as in SCALED_IMU, whose unit it shares;
- ``HIL_SENSOR`` stamped t_k, last: the clock tick that closes the frame, PX4's lockstep
  convention. Its fresh fields (``fields_updated``) carry the pressure, gyro and
  accelerometer samples delivered at t_k, and the magnetometer. It has one time for all
  of them, so the autopilot dates each field by its configured sensor delay
  (t_k − delay, as ArduPilot's EKF does with its ``*_DELAY`` parameters).

Times travel in whole µs (ms for ``ATTITUDE``); :func:`autopilot.timebase.wire_time` is the time both sides
agree on (:mod:`autopilot.timebase`), so that the in-process loop and the two-process one see identical sample times.
"""

from __future__ import annotations

import collections
import math
from dataclasses import dataclass, field

import numpy as np
from numba import njit

from autopilot.counters import Counters
from autopilot.estimation.kernels import R_SLOT, R_T, R_VALID, R_VALUES, ROW_COLUMNS
from autopilot.estimation.samples import (
    AttitudeSample,
    DvlSample,
    GpsSample,
    GyroSample,
    ImuSample,
    PressureSample,
    Sample,
    UsblSample,
)
from autopilot.model.constants import GRAVITY
from autopilot.model.kinematics import Rzyx, quaternion_wxyz
from drivers.mavlink import fastcodec, hil
from drivers.mavlink.fastcodec import BY_NAME, FAST_CLASSES
from drivers.mavlink.hil import Origin
from drivers.mavlink.protocol import dialect

#: The earth's field (gauss, NED) the simulated magnetometer sees: roughly Trondheim's
#: (WMM: ~0.14 north, ~0.01 east, ~0.50 down); the filter does not fuse it.
EARTH_FIELD_NED_GAUSS = np.array([0.14, 0.01, 0.50])
AHRS_COMPONENT = dialect.MAV_COMP_ID_IMU
# the dialect's classes with the fast pack (drivers.mavlink.fastcodec): the same packets
_HIL_STATE_QUATERNION = FAST_CLASSES["HIL_STATE_QUATERNION"]
ATTITUDE_LAYOUT = BY_NAME["ATTITUDE"]
TRUTH_LAYOUT = BY_NAME["HIL_STATE_QUATERNION"]


def _quaternion(phi: float, theta: float, psi: float) -> list[float]:
    return list(quaternion_wxyz(phi, theta, psi))


def hil_state_quaternion(t_s: float, eta_ned: np.ndarray, nu_body: np.ndarray, origin: Origin, specific_force_body: np.ndarray | None = None):
    """The truth as ``HIL_STATE_QUATERNION``: velocities in NED cm/s, position about
    ``origin``, and ``specific_force_body`` (3,) m/s² (the accelerometer at the origin) in mG."""
    return _HIL_STATE_QUATERNION(*hil_state_quaternion_fields(t_s, eta_ned, nu_body, origin, specific_force_body))


def hil_state_quaternion_fields(
    t_s: float, eta_ned: np.ndarray, nu_body: np.ndarray, origin: Origin, specific_force_body: np.ndarray | None = None
) -> tuple:
    """:func:`hil_state_quaternion`'s field values, in its constructor order."""
    phi, theta, psi = (float(v) for v in eta_ned[3:6])
    v_ned = Rzyx(phi, theta, psi) @ np.asarray(nu_body[0:3], dtype=np.float64)
    lat, lon = origin.to_global(float(eta_ned[0]), float(eta_ned[1]))
    accel_mg = np.zeros(3) if specific_force_body is None else np.asarray(specific_force_body, dtype=np.float64) / GRAVITY * 1000.0

    def int16(v: float) -> int:
        return int(max(-32768, min(32767, round(v))))

    return (
        hil.usec(t_s),
        _quaternion(phi, theta, psi),
        float(nu_body[3]),
        float(nu_body[4]),
        float(nu_body[5]),
        int(round(lat * 1e7)),
        int(round(lon * 1e7)),
        int(round((origin.alt_m - float(eta_ned[2])) * 1000.0)),
        int16(v_ned[0] * 100.0),
        int16(v_ned[1] * 100.0),
        int16(v_ned[2] * 100.0),
        0,  # airspeeds: none under water
        0,
        int16(accel_mg[0]),
        int16(accel_mg[1]),
        int16(accel_mg[2]),
    )


rotation_vector = hil.rotation_vector


def body_pose_delta(eta_prev: np.ndarray, eta_cur: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """VISION_POSITION_DELTA's deltas between two NED poses (6,): the rotation vector from
    the previous body frame to the current (R_prevᵀ R_cur, rad), and the change in position
    from the previous body frame rotated to the current (R_curᵀ (p_cur − p_prev), m)."""
    R_prev = Rzyx(float(eta_prev[3]), float(eta_prev[4]), float(eta_prev[5]))
    R_cur = Rzyx(float(eta_cur[3]), float(eta_cur[4]), float(eta_cur[5]))
    angle = rotation_vector(R_prev.T @ R_cur)
    position = R_cur.T @ (np.asarray(eta_cur[0:3], dtype=np.float64) - np.asarray(eta_prev[0:3], dtype=np.float64))
    return angle, position


class FrameError(ValueError):
    """A frame the simulator cannot send (two sensors of a kind HIL_SENSOR has one field for)."""


@dataclass
class FrameEncoder:
    """The simulator's side: delivered samples and truth → one frame of messages.

    It keeps the truth of the last ``history_s`` (longer than any sensor's latency), so
    that a sample delivered late is sent with the truth of its measurement time: the rates
    of an AHRS's ATTITUDE and the rotation of a DVL's VISION_POSITION_DELTA. The DVL's
    first report has no previous one: its interval is ``dvl_period_s`` and its deltas those
    of the velocity it measured and the rates of that instant held over that interval."""

    origin: Origin
    dvl_period_s: float = 0.125
    truth_every: int = 1
    history_s: float = 6.0
    _frames: int = 0
    _truth: collections.OrderedDict = field(default_factory=collections.OrderedDict, repr=False)
    _dvl_last: tuple | None = field(default=None, repr=False)  # (t_usec, eta (6,)) of the last report
    _closing: tuple | None = field(default=None, repr=False)  # close_packets' buffers and the origin's constants

    def _remember(self, t_s: float, eta_ned: np.ndarray, nu_body: np.ndarray) -> None:
        t_usec = hil.usec(t_s)
        self._truth[t_usec] = (np.array(eta_ned, dtype=np.float64), np.array(nu_body, dtype=np.float64))
        oldest = t_usec - int(self.history_s * 1e6)
        while self._truth and next(iter(self._truth)) < oldest:
            self._truth.popitem(last=False)

    def truth_at(self, t_s: float) -> tuple[np.ndarray, np.ndarray]:
        """(eta (6,), nu (6,)) at a measurement time within the history."""
        try:
            return self._truth[hil.usec(t_s)]
        except KeyError:
            raise FrameError(f"no truth at t = {t_s:.6f} s: a sample measured off the plant's steps, or older than {self.history_s:g} s") from None

    def _dvl(self, sample: DvlSample):
        """The DVL's velocity (the mean since its last report, dated at the interval's
        midpoint and in that midpoint's body frame, as :mod:`sitl.sensors` measures it) back
        as that report's deltas: the rotation the truth's between the two reports (θ), the
        displacement the velocity × the interval turned by −θ/2 into the current frame."""
        mid_usec = hil.usec(sample.t)
        if self._dvl_last is None:
            period_usec = hil.usec(self.dvl_period_s)
            t_usec = mid_usec + period_usec - period_usec // 2
            last_usec = t_usec - period_usec
        else:
            last_usec, last_eta = self._dvl_last
            # the midpoint is rounded down: the report is at 2·mid − last, or 1 µs later
            t_usec = 2 * mid_usec - last_usec
            if t_usec not in self._truth and t_usec + 1 in self._truth:
                t_usec += 1
            if t_usec <= last_usec:
                raise FrameError(f"DVL samples out of order at t = {sample.t:.6f} s")
        eta, nu = self.truth_at(t_usec / 1e6)
        dt = (t_usec - last_usec) / 1e6
        angle = nu[3:6] * dt if self._dvl_last is None else body_pose_delta(last_eta, eta)[0]
        self._dvl_last = (t_usec, eta)
        displacement = hil.rotation_matrix(-0.5 * angle) @ (np.asarray(sample.velocity_body, dtype=np.float64) * dt)
        return hil.vision_position_delta_fields(t_usec / 1e6, dt, angle, displacement, valid=sample.valid)

    def encode(
        self, t_s: float, samples: list[Sample], eta_ned: np.ndarray, nu_body: np.ndarray, specific_force_body: np.ndarray | None = None
    ) -> list:
        """The frame at ``t_s``: ``samples`` delivered now, the truth now (``eta_ned``,
        ``nu_body`` (6,)), and ``specific_force_body`` (3,) m/s² at the body origin now (for
        HIL_STATE_QUATERNION's accelerations; None sends 0). Its messages, in order."""
        return [FAST_CLASSES[layout.name](*fields) for layout, fields in self.encode_fields(t_s, samples, eta_ned, nu_body, specific_force_body)]

    def encode_fields(
        self, t_s: float, samples: list[Sample], eta_ned: np.ndarray, nu_body: np.ndarray, specific_force_body: np.ndarray | None = None
    ) -> list[tuple]:
        """:meth:`encode`'s frame as (layout, field values) pairs, for a link's
        ``send_many_fields`` (which packs them without building the messages)."""
        self.remember(t_s, eta_ned, nu_body)
        return self.close_fields(t_s, self.sample_fields(samples), eta_ned, nu_body, specific_force_body)

    def remember(self, t_s: float, eta_ned: np.ndarray, nu_body: np.ndarray) -> None:
        """The truth at ``t_s`` (a frame's time), kept for the samples measured then."""
        self._remember(t_s, eta_ned, nu_body)

    def sample_fields(self, samples: list[Sample]) -> "SampleFields":
        """A frame's first part: its samples' messages, and the HIL_SENSOR fields they fill.
        It needs the truth of the samples' measurement times only, so a simulator whose
        samples all arrive a step or more after they are measured can make it before the
        frame's own time (:meth:`close_fields` then finishes the frame)."""
        out = []
        pressure = gyro = accel = None
        for sample in samples:
            if isinstance(sample, PressureSample):
                if pressure is not None:
                    raise FrameError("HIL_SENSOR has one pressure field; two pressure samples arrived in one step")
                pressure = sample.pressure_pa
            elif isinstance(sample, GyroSample):
                if gyro is not None:
                    raise FrameError("HIL_SENSOR has one gyro; two gyro samples arrived in one step")
                gyro = sample.rates_body
            elif isinstance(sample, ImuSample):
                if accel is not None:
                    raise FrameError("HIL_SENSOR has one accelerometer; two IMU samples arrived in one step")
                accel = sample.specific_force_body
            elif isinstance(sample, DvlSample):
                out.append((hil.DELTA_LAYOUT, self._dvl(sample)))
            elif isinstance(sample, UsblSample):
                out.append((hil.ESTIMATE_LAYOUT, hil.vision_position_estimate_fields(sample)))
            elif isinstance(sample, GpsSample):
                out.append((hil.GPS_LAYOUT, hil.hil_gps_fields(sample, self.origin)))
            elif isinstance(sample, AttitudeSample):
                phi, theta, psi = np.asarray(sample.rpy_rad, dtype=np.float64).tolist()
                p, q, r = self.truth_at(sample.t)[1][3:6].tolist()
                # sent as the AHRS's component (MAV_COMP_ID_IMU) by the simulator's link
                out.append((ATTITUDE_LAYOUT, (int(round(sample.t * 1e3)), phi, theta, psi, p, q, r)))
            else:
                raise FrameError(f"no HIL message for {type(sample).__name__}")
        return SampleFields(out, pressure, gyro, accel)

    def close_fields(
        self, t_s: float, part: "SampleFields", eta_ned: np.ndarray, nu_body: np.ndarray, specific_force_body: np.ndarray | None = None
    ) -> list[tuple]:
        """The frame at ``t_s`` from its first part (:meth:`sample_fields`) and the truth
        now (given to :meth:`remember` first): the truth message when due, and the closing
        HIL_SENSOR."""
        out = list(part.messages)
        if self._frames % self.truth_every == 0:
            out.append((TRUTH_LAYOUT, hil_state_quaternion_fields(t_s, eta_ned, nu_body, self.origin, specific_force_body)))
        self._frames += 1
        phi, theta, psi = np.asarray(eta_ned[3:6], dtype=np.float64).tolist()
        mag = Rzyx(phi, theta, psi).T @ EARTH_FIELD_NED_GAUSS
        out.append((hil.SENSOR_LAYOUT, hil.hil_sensor_fields(t_s, specific_force_body=part.accel, rates_body=part.gyro, mag_body_gauss=mag,
                                                             pressure_pa=part.pressure)))
        return out

    def close_packets(
        self, mav, t_s: float, part: "SampleFields", eta_ned: np.ndarray, nu_body: np.ndarray, specific_force_body: np.ndarray | None = None
    ) -> list[bytes]:
        """The packets of :meth:`close_fields`'s truth and HIL_SENSOR (not the part's own
        messages), packed by ``mav`` as a link's ``send_many_fields`` packs them: sequence
        numbers from ``mav.seq`` on, moved past each. For unsigned MAVLink 2 in one compiled
        call (:func:`_pack_closing`), the same bytes; else, or for a value pymavlink refuses
        or that is not finite, through :meth:`close_fields` and ``pack_fields``."""
        t_usec = hil.usec(t_s)
        eta = np.asarray(eta_ned, dtype=np.float64)
        nu = np.asarray(nu_body, dtype=np.float64)
        if self._closing is None or self._closing[0] is not self.origin:
            o = self.origin
            # Origin.to_global's constants, as it computes them (math.degrees is x times this)
            constants = np.array([o.lat_deg, o.lon_deg, o.alt_m, hil.EARTH_RADIUS_M, hil.EARTH_RADIUS_M * math.cos(math.radians(o.lat_deg)), math.degrees(1.0)])
            self._closing = (o, constants, np.zeros(160, dtype=np.uint8), np.zeros(2, dtype=np.int64), np.zeros(3, dtype=np.int64), np.zeros(4, dtype=np.bool_))
        _, constants, out, lengths, header, sensor = self._closing
        accel_truth = _ZERO3 if specific_force_body is None else np.asarray(specific_force_body, dtype=np.float64)
        accel = _ZERO3 if part.accel is None else np.asarray(part.accel, dtype=np.float64)
        gyro = _ZERO3 if part.gyro is None else np.asarray(part.gyro, dtype=np.float64)
        shaped = eta.shape == nu.shape == (6,) and accel_truth.shape == accel.shape == gyro.shape == (3,)
        if shaped and not mav.signing.sign_outgoing and fastcodec.WIRE_V2 and 0 <= t_usec < 1 << 63:
            header[0], header[1], header[2] = mav.seq, mav.srcSystem, mav.srcComponent
            sensor[0], sensor[1], sensor[2] = part.accel is not None, part.gyro is not None, part.pressure is not None
            sensor[3] = specific_force_body is not None
            count = _pack_closing(
                t_usec, self._frames % self.truth_every == 0, eta, nu, accel_truth, sensor, accel, gyro,
                0.0 if part.pressure is None else (float(part.pressure) or 0.0), constants, EARTH_FIELD_NED_GAUSS, header,  # -0.0 sent as 0.0, as close_fields
                _TRUTH_AT, _SENSOR_AT, _CLOSING_IDS, _SENSOR_BITS, out, lengths,
            )
            if count > 0:
                self._frames += 1
                packets, start = [], 0
                for k in range(count):
                    end = start + int(lengths[k])
                    packets.append(out[start:end].tobytes())
                    start = end
                mav.seq = (mav.seq + count) % 256
                return packets
        packets = []
        for layout, fields in self.close_fields(t_s, SampleFields([], part.pressure, part.gyro, part.accel), eta_ned, nu_body, specific_force_body):
            packets.append(fastcodec.pack_fields(mav, layout, fields))
            mav.seq = (mav.seq + 1) % 256
        return packets


_ZERO3 = np.zeros(3)


def warm_up() -> None:
    """Compile (or load from numba's cache) :func:`_pack_closing`: a throwaway encoder's
    close of a frame."""
    encoder = FrameEncoder(Origin(0.0, 0.0))
    encoder.close_packets(dialect.MAVLink(None), 0.0, SampleFields([], 1e5, np.zeros(3), np.zeros(3)), np.zeros(6), np.zeros(6), np.zeros(3))


@dataclass(frozen=True)
class SampleFields:
    """A frame's samples as :meth:`FrameEncoder.sample_fields` gives them: the messages
    (layout, field values) that come before the truth, and the pressure (Pa), gyro (rad/s)
    and accelerometer (m/s²) values HIL_SENSOR carries (None: not fresh)."""

    messages: list
    pressure: float | None
    gyro: np.ndarray | None
    accel: np.ndarray | None


@dataclass
class DecoderCounters(Counters):
    frames: int = 0
    samples: int = 0
    truth: int = 0
    ignored: int = 0
    invalid: int = 0
    out_of_order: int = 0
    future: int = 0
    lost: int = 0  # steps with no frame between two accepted ticks (lost, or refused), when the step is known
    leaps: int = 0  # outages longer than the leap bound, accepted once the new timeline held


#: refused leaps in a row, each a plausible step after the one before, that show the plant's
#: clock did move on (a long outage, a paused plant) rather than one forged or corrupt stamp
LEAP_CONFIRM_FRAMES = 5


@dataclass
class FrameDecoder:
    """The autopilot's side: HIL messages → samples, and the frame's clock tick.

    ``names`` maps each sensor kind to the filter's sensor of that kind; ``delays_s`` gives
    the HIL_SENSOR fields' delays by kind (pressure, gyro, imu). ``step_usec`` (0: unknown)
    is the plant's step, by which the frames a link lost between two ticks are counted.

    A tick more than ``max_tick_jump_usec`` after the last is refused (``future``): one such
    stamp is corrupt or forged. But the plant's clock does run on through an outage of the
    link, so :data:`LEAP_CONFIRM_FRAMES` refused ticks in a row, each at most that bound after
    the one before, are taken as the plant's time (``leaps``); without it an outage longer
    than the bound would shut the link out for good."""

    origin: Origin
    names: dict[str, str]
    delays_s: dict[str, float] = field(default_factory=dict)
    counters: DecoderCounters = field(default_factory=DecoderCounters)
    last_tick_usec: int = -1
    max_tick_jump_usec: int = 1_000_000  # a frame more than this after the last is refused
    step_usec: int = 0
    #: the refused ticks that may be the plant's new timeline: (newest tick, how many in a row)
    _leap: tuple[int, int] = field(default=(-1, 0), init=False, repr=False)

    def accept_tick(self, t_usec: int) -> bool:
        """Whether a HIL_SENSOR stamped ``t_usec`` closes a frame (it is the new tick),
        counted: out of order, a refused leap, an accepted leap, the frames lost since the
        last tick."""
        c = self.counters
        if t_usec <= self.last_tick_usec:
            c.out_of_order += 1
            return False
        last = self.last_tick_usec
        if last >= 0 and t_usec - last > self.max_tick_jump_usec:
            newest, in_row = self._leap
            in_row = in_row + 1 if newest >= 0 and 0 < t_usec - newest <= self.max_tick_jump_usec else 1
            self._leap = (t_usec, in_row)
            if in_row < LEAP_CONFIRM_FRAMES:
                c.future += 1  # one leap is a corrupt or forged stamp
                return False
            c.leaps += 1  # the new timeline held: the link was out, the plant ran on
        self._leap = (-1, 0)
        if last >= 0 and self.step_usec > 0:
            c.lost += max(0, round((t_usec - last) / self.step_usec) - 1)
        self.last_tick_usec = t_usec
        c.frames += 1
        return True

    def decode(self, msg) -> tuple[list[Sample], float | None]:
        """(samples in ``msg``, the frame time if ``msg`` closes a frame, else None)."""
        kind = msg.get_type()
        c = self.counters
        out: list[Sample] = []
        if kind == "HIL_SENSOR":
            if not self.accept_tick(msg.time_usec):
                return [], None
            out = hil.samples_from_hil_sensor(msg, self.names, self.delays_s)
            c.samples += len(out)
            return out, msg.time_usec / 1e6
        sample: Sample | None = None
        if kind == "VISION_POSITION_DELTA" and "dvl" in self.names:
            sample = hil.dvl_from_vision_position_delta(msg, sensor=self.names["dvl"])
        elif kind == "VISION_POSITION_ESTIMATE" and "usbl" in self.names:
            sample = hil.usbl_from_vision_position_estimate(msg, sensor=self.names["usbl"])
        elif kind == "HIL_GPS" and "gps" in self.names:
            sample = hil.gps_from_hil_gps(msg, self.origin, sensor=self.names["gps"])
        elif kind == "ATTITUDE" and "ahrs" in self.names and msg.get_srcComponent() == AHRS_COMPONENT:
            sample = AttitudeSample(msg.time_boot_ms / 1e3, np.array([msg.roll, msg.pitch, msg.yaw], dtype=np.float64), self.names["ahrs"])
        elif kind == "HIL_STATE_QUATERNION":
            c.truth += 1
            return [], None
        else:
            c.ignored += 1
            return [], None
        if sample is None:
            c.invalid += 1
            return [], None
        c.samples += 1
        return [sample], None


@dataclass
class LaneFrame:
    """A lockstep frame read by :class:`FrameLane`: its packets (for the listeners and the
    tlog), the samples of the messages before its HIL_SENSOR as filter rows, and that
    HIL_SENSOR's stamp and its samples' rows (not counted until the pilot accepts the tick:
    :meth:`FrameLane.sensor_rows`)."""

    packets: list[bytes]
    rows: np.ndarray  # (k, ROW_COLUMNS): the ATTITUDE samples, in order
    sensor_time_usec: int
    sensor: np.ndarray  # (0..3, ROW_COLUMNS): the HIL_SENSOR's pressure, gyro and IMU samples
    #: ``rows`` then ``sensor``, one array (the two pushed at once once the tick is accepted)
    all_rows: np.ndarray


class FrameLane:
    """The pilot's reading of a lockstep frame without messages: a datagram of nothing but
    ATTITUDE, HIL_STATE_QUATERNION and one closing HIL_SENSOR, whole, unsigned MAVLink 2
    with good CRCs (the parser checks and counts it as its fast path does), is read field
    by field into filter rows (:meth:`~autopilot.estimation.NavigationFilter.push_rows`),
    counted in ``decoder``'s counters as :meth:`FrameDecoder.decode` counts the same
    messages, and gives the same samples: the replay of a record, which decodes its packets
    one by one, holds them equal. Any other datagram is the parser's (:meth:`take` gives
    None). ``slots`` maps the filter's sensor names to their rows' slots."""

    KINDS = ("ATTITUDE", "HIL_STATE_QUATERNION", "HIL_SENSOR")

    def __init__(self, decoder: FrameDecoder, parser, slots: dict[str, int]) -> None:
        self.decoder = decoder
        self.parser = parser
        index = {layout.name: i for i, layout in enumerate(fastcodec.LAYOUTS)}
        self._attitude, self._truth, self._sensor = (index[name] for name in self.KINDS)
        self._kinds = frozenset((self._attitude, self._truth, self._sensor))
        self._frames = np.zeros((fastcodec.MAX_FRAMES, 3), dtype=np.int64)
        names = decoder.names
        self._ahrs_slot = slots.get(names["ahrs"]) if "ahrs" in names else None
        #: per HIL_SENSOR kind read: (slot, delay µs); a kind whose sensor the filter lacks
        #: leaves the frame to the parser (the readable push counts it)
        self._sensor_slots = {kind: (slots.get(names[kind]), int(round(decoder.delays_s.get(kind, 0.0) * 1e6)))
                              for kind in ("pressure", "gyro", "imu") if kind in names}
        self.usable = ("ahrs" not in names or self._ahrs_slot is not None) and all(s is not None for s, _ in self._sensor_slots.values())
        # what the compiled reading takes: the kinds, the component and the bits; each
        # sensor's (slot, delay µs), slot -1 where the decoder maps no sensor
        self._codes = np.array([self._attitude, self._truth, self._sensor, AHRS_COMPONENT, hil.ABS_PRESSURE_BIT, hil.GYRO_BITS, hil.ACCEL_BITS],
                               dtype=np.int64)
        self._slots = np.full((4, 2), -1, dtype=np.int64)
        self._slots[:, 1] = 0
        if self._ahrs_slot is not None:
            self._slots[0, 0] = self._ahrs_slot
        for row, kind in enumerate(("pressure", "gyro", "imu"), start=1):
            if kind in self._sensor_slots and self._sensor_slots[kind][0] is not None:
                self._slots[row] = self._sensor_slots[kind]
        self._offsets = _LANE_OFFSETS
        self._tallies = np.zeros(4, dtype=np.int64)
        # compiled (or loaded from numba's cache) now, not on the first frame: a datagram's
        # bytes are a read-only array, as take() reads them
        _lane_rows(np.frombuffer(b"", dtype=np.uint8), self._frames, 0, self._codes, self._offsets, self._slots, np.zeros((1, ROW_COLUMNS)), self._tallies)
        #: frames read here
        self.frames = 0

    def take(self, datagram: bytes) -> LaneFrame | None:
        """The frame in ``datagram``, counted; or None (nothing counted) when it is not one
        this lane reads."""
        if not self.usable:
            return None
        frames = self._frames
        count = self.parser.take_frames(datagram, self._kinds, frames, closing=self._sensor)
        if count == 0:
            return None
        self.frames += 1
        rows = np.zeros((count - 1 + 3, ROW_COLUMNS))  # the attitudes, then the HIL_SENSOR's three at most
        tallies = self._tallies
        n = _lane_rows(np.frombuffer(datagram, dtype=np.uint8), frames, count, self._codes, self._offsets, self._slots, rows, tallies)
        c = self.decoder.counters
        c.truth += int(tallies[T_TRUTH])
        c.ignored += int(tallies[T_IGNORED])  # ATTITUDEs of another component
        c.samples += n
        packets = [datagram[start : start + fastcodec.HEADER_LEN + plen + fastcodec.CRC_LEN] for start, _kind, plen in frames[:count].tolist()]
        sensor = int(tallies[T_SENSOR_ROWS])
        return LaneFrame(packets, rows[:n], int(tallies[T_TICK]), rows[n : n + sensor], rows[: n + sensor])

    def sensor_rows(self, frame: "LaneFrame") -> np.ndarray:
        """The closing HIL_SENSOR's samples as rows (pressure, gyro, IMU, as
        :func:`~drivers.mavlink.hil.samples_from_hil_sensor` gives them), counted: the pilot
        asks for them once the frame's tick is accepted."""
        self.decoder.counters.samples += len(frame.sensor)
        return frame.sensor


# what _lane_rows writes into its tallies
T_TRUTH, T_IGNORED, T_TICK, T_SENSOR_ROWS = range(4)


#: the payload offsets _lane_rows reads: ATTITUDE's stamp and angles, then HIL_SENSOR's
#: stamp, gyro, pressure and fields_updated (pymavlink's codes checked at import)
_LANE_OFFSETS = np.array(
    fastcodec.field_offsets(BY_NAME["ATTITUDE"], {"time_boot_ms": "I", "roll": "f", "pitch": "f", "yaw": "f"})
    + fastcodec.field_offsets(BY_NAME["HIL_SENSOR"], {"time_usec": "Q", "xgyro": "f", "ygyro": "f", "zgyro": "f", "abs_pressure": "f",
                                                      "fields_updated": "I"}),
    dtype=np.int64,
)


@njit(cache=True)
def _uint_at(buf, at, nbytes, end):
    """:func:`~drivers.mavlink.fastcodec.uint_at` as an int64 (a stamp past 2⁶³ wraps, as
    the lane's int64 tallies hold it)."""
    return np.int64(fastcodec.uint_at(buf, at, nbytes, end))


@njit(cache=True)
def _float_at(buf, at, end):
    return np.float64(np.uint32(_uint_at(buf, at, 4, end)).view(np.float32))


@njit(cache=True)
def _lane_rows(buf, frames, count, codes, offsets, slots, rows, tallies):
    """A checked lockstep frame (``frames``: (start, kind, payload length) of its ``count``
    frames, HIL_SENSOR last) read into filter rows as :meth:`FrameLane.take` and
    :meth:`FrameLane.sensor_rows` read it: each ATTITUDE of the AHRS component a row, then
    the HIL_SENSOR's fresh pressure, gyro and accelerometer fields (by ``fields_updated``),
    each dated its delay before the stamp. ``codes`` is (ATTITUDE kind, HIL_STATE_QUATERNION
    kind, HIL_SENSOR kind, AHRS component, pressure bit, gyro bits, accelerometer bits);
    ``slots`` (4, 2) the (slot, delay µs) of the AHRS, pressure, gyro and IMU (slot −1: the
    filter has none). Returns the attitude rows' count; ``tallies`` takes the truth messages
    and the ignored ATTITUDEs counted, the stamp and the HIL_SENSOR's row count, which follow
    the attitude rows in ``rows``."""
    attitude, truth, sensor, ahrs_component = codes[0], codes[1], codes[2], codes[3]
    pressure_bit, gyro_bits, accel_bits = codes[4], codes[5], codes[6]
    header = 10
    n = 0
    tallies[T_TRUTH] = 0
    tallies[T_IGNORED] = 0
    for f in range(count):
        start, kind, plen = frames[f, 0], frames[f, 1], frames[f, 2]
        at, end = start + header, start + header + plen
        if kind == truth:
            tallies[T_TRUTH] += 1
        elif kind == attitude:
            if slots[0, 0] >= 0 and buf[start + 6] == ahrs_component:
                rows[n, R_SLOT] = slots[0, 0]
                rows[n, R_T] = _uint_at(buf, at + offsets[0], 4, end) / 1e3
                for j in range(3):
                    rows[n, R_VALUES + j] = _float_at(buf, at + offsets[1 + j], end)
                rows[n, R_VALID] = 1.0
                n += 1
            else:
                tallies[T_IGNORED] += 1
        elif kind == sensor:
            t_usec = _uint_at(buf, at + offsets[4], 8, end)
            fields = _uint_at(buf, at + offsets[9], 4, end)
            m = n
            if fields & pressure_bit and slots[1, 0] >= 0:
                rows[m, R_SLOT] = slots[1, 0]
                rows[m, R_T] = (t_usec - slots[1, 1]) / 1e6
                rows[m, R_VALUES] = _float_at(buf, at + offsets[8], end) * 100.0
                rows[m, R_VALID] = 1.0
                m += 1
            if fields & gyro_bits == gyro_bits and slots[2, 0] >= 0:
                rows[m, R_SLOT] = slots[2, 0]
                rows[m, R_T] = (t_usec - slots[2, 1]) / 1e6
                for j in range(3):
                    rows[m, R_VALUES + j] = _float_at(buf, at + offsets[5 + j], end)
                rows[m, R_VALID] = 1.0
                m += 1
            if fields & accel_bits == accel_bits and slots[3, 0] >= 0:
                rows[m, R_SLOT] = slots[3, 0]
                rows[m, R_T] = (t_usec - slots[3, 1]) / 1e6
                rows[m, R_VALID] = 1.0
                m += 1
            tallies[T_TICK] = t_usec
            tallies[T_SENSOR_ROWS] = m - n
    return n


# ------------------------------------------------------------------------------------------
# the frame's close, packed in one compiled call

#: the payload offsets _pack_closing writes: HIL_STATE_QUATERNION's, then HIL_SENSOR's
#: (pymavlink's codes checked at import; the fields it leaves 0 are not listed)
_TRUTH_AT = np.array(
    fastcodec.field_offsets(TRUTH_LAYOUT, {"time_usec": "Q", "attitude_quaternion": "4f", "rollspeed": "f", "pitchspeed": "f", "yawspeed": "f",
                                           "lat": "i", "lon": "i", "alt": "i", "vx": "h", "vy": "h", "vz": "h", "xacc": "h", "yacc": "h", "zacc": "h"}),
    dtype=np.int64,
)
_SENSOR_AT = np.array(
    fastcodec.field_offsets(hil.SENSOR_LAYOUT, {"time_usec": "Q", "xacc": "f", "yacc": "f", "zacc": "f", "xgyro": "f", "ygyro": "f", "zgyro": "f",
                                                "xmag": "f", "ymag": "f", "zmag": "f", "abs_pressure": "f", "fields_updated": "I"}),
    dtype=np.int64,
)
#: (msg id, CRC extra, full payload size) of HIL_STATE_QUATERNION and of HIL_SENSOR
_CLOSING_IDS = np.array([TRUTH_LAYOUT.msg_id, TRUTH_LAYOUT.crc_extra, TRUTH_LAYOUT.size,
                         hil.SENSOR_LAYOUT.msg_id, hil.SENSOR_LAYOUT.crc_extra, hil.SENSOR_LAYOUT.size], dtype=np.int64)
#: what HIL_SENSOR's fields_updated says: accelerometer, gyro, magnetometer, absolute pressure
_SENSOR_BITS = np.array([hil.ACCEL_BITS, hil.GYRO_BITS, hil.MAG_BITS, hil.ABS_PRESSURE_BIT], dtype=np.int64)
_FLOAT32_MAX = float(np.finfo(np.float32).max)


@njit(cache=True)
def _put_f32(out, at, v):
    """``v`` as ``struct``'s "f" packs it (nearest float32); False where the Python path must
    say what it makes of it (not finite, or too large for a float32)."""
    if not (abs(v) <= _FLOAT32_MAX * 2.0):  # NaN too
        return False
    f = np.float32(v)
    if not np.isfinite(f):
        return False
    fastcodec._put_uint(out, at, np.int64(f.view(np.uint32)), 4)
    return True


@njit(cache=True)
def _put_rounded(out, at, v, lo, hi, nbytes):
    """round(v) (half to even, as Python's) into a signed integer of ``nbytes`` held to [lo,
    hi] by clamping when ``nbytes`` is 2 (the int16 fields); False for a value out of a
    32-bit field's range or not finite (the Python path refuses or raises)."""
    if not (abs(v) < 1e18):  # NaN and inf too
        return False
    if nbytes == 2:
        r = hi if v > hi else lo if v < lo else round(v)
    else:
        r = round(v)
        if r < lo or r > hi:
            return False
    fastcodec._put_uint(out, at, r & ((1 << (8 * nbytes)) - 1), nbytes)
    return True


@njit(cache=True)
def _pack_closing(t_usec, truth, eta, nu, accel_truth, sensor, accel, gyro, pressure_pa, origin, earth_field, header, truth_at, sensor_at,
                  ids, bits, out, lengths):
    """:meth:`FrameEncoder.close_fields`'s truth (``truth`` true) and HIL_SENSOR packed as
    pymavlink packs them, into ``out`` one after the other; ``lengths`` takes each packet's
    length. ``sensor`` flags the fresh accelerometer, gyro and pressure (the magnetometer is
    always sent) and the truth's accelerations ``accel_truth`` (without, 0 sent). ``origin`` is (lat°, lon°, alt m,
    Earth radius, the east scale R cos(lat0), degrees per radian); ``header`` (seq, system,
    component), the truth's first. Returns the packets' count, or −1 where the Python path
    must pack (a value pymavlink refuses or that is not finite)."""
    phi, theta, psi = eta[3], eta[4], eta[5]
    seq, system, component = header[0], header[1], header[2]
    start = 0
    count = 0
    if not 0 <= t_usec:
        return -1
    if truth:
        size = ids[2]
        at = start + 10
        for i in range(size):
            out[at + i] = 0
        fastcodec._put_uint(out, at + truth_at[0], t_usec, 8)
        q0, q1, q2, q3 = quaternion_wxyz(phi, theta, psi)
        ok = _put_f32(out, at + truth_at[1], q0) and _put_f32(out, at + truth_at[1] + 4, q1)
        ok = ok and _put_f32(out, at + truth_at[1] + 8, q2) and _put_f32(out, at + truth_at[1] + 12, q3)
        for j in range(3):
            ok = ok and _put_f32(out, at + truth_at[2 + j], nu[3 + j])
        lat = origin[0] + (eta[0] / origin[3]) * origin[5]
        lon = origin[1] + (eta[1] / origin[4]) * origin[5]
        ok = ok and _put_rounded(out, at + truth_at[5], lat * 1e7, -(1 << 31), (1 << 31) - 1, 4)
        ok = ok and _put_rounded(out, at + truth_at[6], lon * 1e7, -(1 << 31), (1 << 31) - 1, 4)
        ok = ok and _put_rounded(out, at + truth_at[7], (origin[2] - eta[2]) * 1000.0, -(1 << 31), (1 << 31) - 1, 4)
        v_ned = np.dot(Rzyx(phi, theta, psi), nu[0:3])
        for j in range(3):
            ok = ok and _put_rounded(out, at + truth_at[8 + j], v_ned[j] * 100.0, -32768, 32767, 2)
        if sensor[3]:
            for j in range(3):
                ok = ok and _put_rounded(out, at + truth_at[11 + j], accel_truth[j] / GRAVITY * 1000.0, -32768, 32767, 2)
        if not ok:
            return -1
        lengths[count] = fastcodec.frame_into(out, start, size, ids[0], ids[1], seq, system, component)
        start += lengths[count]
        count += 1
        seq = (seq + 1) % 256
    size = ids[5]
    at = start + 10
    for i in range(size):
        out[at + i] = 0
    fastcodec._put_uint(out, at + sensor_at[0], t_usec, 8)
    fields = bits[2]
    ok = True
    if sensor[0]:
        fields |= bits[0]
        for j in range(3):
            ok = ok and _put_f32(out, at + sensor_at[1 + j], accel[j])
    if sensor[1]:
        fields |= bits[1]
        for j in range(3):
            ok = ok and _put_f32(out, at + sensor_at[4 + j], gyro[j])
    mag = np.dot(Rzyx(phi, theta, psi).T, earth_field)
    for j in range(3):
        ok = ok and _put_f32(out, at + sensor_at[7 + j], mag[j])
    if sensor[2]:
        fields |= bits[3]
        ok = ok and _put_f32(out, at + sensor_at[10], pressure_pa / 100.0)
    if not ok:
        return -1
    fastcodec._put_uint(out, at + sensor_at[11], fields, 4)
    lengths[count] = fastcodec.frame_into(out, start, size, ids[3], ids[4], seq, system, component)
    return count + 1
