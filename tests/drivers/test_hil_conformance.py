"""The HIL stream true to the MAVLink definitions (DESIGN.md §8 "Wire semantics").

A manoeuvring run (the BlueROV2 Heavy turning onto path 1 from rest: it dives, surges and
yaws through 90°, rolling and pitching as it goes) is flown in process; every frame the
simulator would send is packed and parsed back by plain pymavlink (``ardupilotmega``'s own
parser, not ours), and every field is checked against the plant's truth: the truth itself
where the field is a state, finite differences of the truth for rates and accelerations,
integrals of the truth for the deltas. The sensors are noise-free here, so that the
tolerances measure the semantics, not the noise.

Tolerances, and why (float32 on the wire unless said):

| field | tolerance |
| --- | --- |
| HIL_SENSOR xacc..zacc vs backward difference of ν | per sample 0.6·|Δν̇|·(1 + |r|) + 2 mm/s² with Δν̇ the change of ν̇ over the step, median 1 mm/s² (the difference is the step's mean ν̇, the sensor the value at the step's end; under the thrusters' ramp they differ by up to 0.11 m/s² in the first 0.3 s) |
| HIL_SENSOR xacc..zacc vs the model's ν̇ | 1e-5 m/s² |
| HIL_SENSOR gyro vs ν | 1e-6 rad/s |
| HIL_SENSOR mag vs Rᵀ·B_ned | 1e-6 gauss |
| HIL_SENSOR abs_pressure vs p0 + ρgz | 0.05 Pa (float32 of ~1100 hPa) |
| ATTITUDE angles vs η | 1e-6 rad; rates vs ν 1e-6 rad/s, vs central difference of R 2e-3 rad/s |
| HIL_STATE_QUATERNION q vs η | 1e-6; rates 1e-6 rad/s; lat/lon 1.2 cm (degE7); alt 1 mm |
| HIL_STATE_QUATERNION vx..vz vs central difference of η | 1 cm/s (cm/s integers) |
| HIL_STATE_QUATERNION xacc..zacc vs backward difference | as HIL_SENSOR's, in mG, + 1 mG (integers) |
| VISION_POSITION_DELTA time_delta_usec | exact: the time since the previous report |
| angle_delta vs the rotation vector of R_prevᵀ R_cur from the attitudes | 1e-6 rad |
| angle_delta vs the rates integrated on SO(3) (one exp per plant step, mean rate) | 2e-4 rad |
| position_delta vs R_curᵀ ∫ R ν_v dt (trapezoid) | 1e-4 m |
| VISION_POSITION_ESTIMATE x, y, z vs η | 1e-5 m |
| DVL as the pilot decodes it | velocity = exp(θ/2)·position_delta / time_delta (θ = angle_delta: the current frame turned back to the midpoint's), to 1e-12, dated at the interval's midpoint |
| that velocity vs ν at the midpoint (interpolated) | 5 cm/s, median 1 mm/s (second order in the interval: the worst, 4.5 cm/s, is a 380 ms gap in the start's hard acceleration) |
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from autopilot.allocation import ThrusterLayout
from autopilot.model.constants import GRAVITY
from autopilot.model.dynamics import state_derivative
from autopilot.model.kinematics import Rzyx, ssa_array
from autopilot.configfiles import PROJECT_CONFIGS
from drivers.mavlink import hil
from drivers.mavlink.fastcodec import pack_fields
from drivers.mavlink.frames import EARTH_FIELD_NED_GAUSS, FrameEncoder, rotation_vector
from drivers.sim import origin_of
from sitl.scenario import load_scenario
from sitl.sensors import specific_force_body
from sitl.vehicle_sim import SimulatedVehicle, build_autopilot

DURATION_S = 12.0
IMU_LEVER_ARM_M = np.array([0.10, -0.05, 0.08])  # off the origin, so the lever arm terms count


def _quiet(model):
    """The sensor model without noise, bias or dropouts (the IMU moved off the origin)."""
    extra = {"position_body_m": IMU_LEVER_ARM_M} if model.kind == "imu" else {}
    return dataclasses.replace(model, sigma=np.zeros_like(model.sigma), bias_sigma=None, bias_walk=None, dropout_probability=0.0, **extra)


@pytest.fixture(scope="module")
def run():
    return fly()


def fly() -> dict:
    """The manoeuvring run: the truth per plant step, and the messages of each step's frame."""
    scenario = load_scenario(PROJECT_CONFIGS / "scenarios" / "bluerov2-heavy-path1.toml")
    est = scenario.estimation
    est = dataclasses.replace(est, sensors=tuple(_quiet(m) for m in est.sensors), disturbance_psd=None)
    # DVL samples lost at random leave longer gaps (the time delta must say so), and in a
    # window the DVL reports lost bottom lock (confidence 0)
    est = dataclasses.replace(
        est, sensors=tuple(dataclasses.replace(m, dropouts=((4.0, 4.3),), dropout_probability=0.3) if m.kind == "dvl" else m for m in est.sensors)
    )
    scenario = dataclasses.replace(scenario, estimation=est, duration_s=DURATION_S)
    vehicle = SimulatedVehicle(scenario)
    autopilot = build_autopilot(scenario, "computed-torque")
    dvl = next(m for m in est.sensors if m.kind == "dvl")
    encoder = FrameEncoder(origin_of(scenario), dvl_period_s=1.0 / dvl.rate_hz)
    closing_encoder = FrameEncoder(origin_of(scenario), dvl_period_s=1.0 / dvl.rate_hz)  # as the simulator closes its frames
    sender = mavlink2.MAVLink(None, 1, mavlink2.MAV_COMP_ID_IMU)
    counted, reference_sender = mavlink2.MAVLink(None, 1, mavlink2.MAV_COMP_ID_IMU), mavlink2.MAVLink(None, 1, mavlink2.MAV_COMP_ID_IMU)
    parser = mavlink2.MAVLink(None)
    parser.robust_parsing = False
    steps = int(round(DURATION_S / scenario.step_s))
    t, eta, nu, nu_dot, nu_dot_start = [], [], [], [], []
    frames = []  # per step: the messages pymavlink parsed
    mismatched, kinds = [], set()  # steps whose bytes are not pymavlink's; the messages sent
    for _ in range(steps + 1):
        now = vehicle.t
        truth_nu_dot = vehicle.nu_dot_body
        t.append(now), eta.append(vehicle.eta_ned.copy()), nu.append(vehicle.nu_body.copy()), nu_dot.append(truth_nu_dot)
        samples = vehicle.sense()
        accel = specific_force_body(vehicle.eta_ned, vehicle.nu_body, truth_nu_dot, np.zeros(3))
        # the bytes the simulator sends (its link packs the frame's fields without building
        # messages), and pymavlink's own classes packing the same fields
        frame = encoder.encode_fields(now, samples, vehicle.eta_ned, vehicle.nu_body, accel)
        data = b"".join(pack_fields(sender, layout, fields) for layout, fields in frame)
        reference = b"".join(bytes(layout.cls(*fields).pack(sender)) for layout, fields in frame)
        if data != reference:
            mismatched.append(now)
        # the simulator's own frame: the samples' messages packed from their fields, then the
        # truth and HIL_SENSOR packed in one compiled call, sequence numbers counting on;
        # against pymavlink's classes packing the same fields in turn
        closing_encoder.remember(now, vehicle.eta_ned, vehicle.nu_body)
        part = closing_encoder.sample_fields(samples)
        packets = []
        for layout, fields in part.messages:
            packets.append(pack_fields(counted, layout, fields))
            counted.seq = (counted.seq + 1) % 256
        packets += closing_encoder.close_packets(counted, now, part, vehicle.eta_ned, vehicle.nu_body, accel)
        expected = []
        for layout, fields in frame:
            expected.append(bytes(layout.cls(*fields).pack(reference_sender)))
            reference_sender.seq = (reference_sender.seq + 1) % 256
        if packets != expected:
            mismatched.append(("closed", now))
        kinds.update(layout.name for layout, _ in frame)
        frames.append(parser.parse_buffer(data) or [])
        autopilot.push(samples, now)
        out = autopilot.cycle(now)
        wrench = vehicle.actuate(pwm_wire_us=out.commands.pwm_us)
        x = np.concatenate((vehicle.eta_ned, vehicle.nu_body))
        nu_dot_start.append(state_derivative(x, wrench, np.asarray(vehicle.plant.current_ned(), dtype=np.float64), vehicle.plant.model.packed)[6:12])
        vehicle.advance(wrench)
    latency = {m.kind: m.latency_s for m in est.sensors}
    return dict(t=np.array(t), eta=np.array(eta), nu=np.array(nu), nu_dot=np.array(nu_dot), nu_dot_start=np.array(nu_dot_start), frames=frames, dt=scenario.step_s,
                latency=latency, scenario=scenario, origin=origin_of(scenario), density=est.filter.water_density_kg_m3,
                p0=est.filter.surface_pressure_pa, mismatched=mismatched, kinds=kinds)


def _index(run, t_s: float) -> int:
    k = int(round(t_s / run["dt"]))
    assert abs(run["t"][k] - t_s) < 1e-9
    return k


def _messages(run, kind: str):
    return [(k, m) for k, frame in enumerate(run["frames"]) for m in frame if m.get_type() == kind]


def _step_tolerance(run, k: int, r_body: np.ndarray) -> float:
    """How far the step's mean acceleration may be from its end value: by as much as ν̇
    changed over the step (from its start, under the step's wrench, to its end)."""
    jump = float(np.max(np.abs(run["nu_dot"][k] - run["nu_dot_start"][k - 1])))
    return 0.6 * jump * (1.0 + float(np.linalg.norm(r_body))) + 2e-3


def _backward_specific_force(run, k: int, r_body: np.ndarray) -> np.ndarray:
    """What an accelerometer at r reads at step k, from backward differences of the truth."""
    dt = run["dt"]
    nu_dot = (run["nu"][k] - run["nu"][k - 1]) / dt
    return specific_force_body(run["eta"][k], run["nu"][k], nu_dot, r_body)


def test_the_frames_are_the_bytes_pymavlink_packs(run):
    """What the simulator sends (fields packed without messages, and the truth and
    HIL_SENSOR packed in one compiled call, FrameEncoder.close_packets) is byte for byte what
    pymavlink's generated classes pack, for every message kind of the frame."""
    assert run["kinds"] >= {"HIL_SENSOR", "ATTITUDE", "VISION_POSITION_DELTA", "VISION_POSITION_ESTIMATE", "HIL_STATE_QUATERNION"}, run["kinds"]
    assert run["mismatched"] == []


def test_the_run_manoeuvres(run):
    psi, z, nu = run["eta"][:, 5], run["eta"][:, 2], run["nu"]
    assert np.ptp(psi) > 1.0 and np.ptp(z) > 2.0  # turns and dives
    assert np.max(np.abs(nu[:, 5])) > 0.2 and np.max(np.abs(run["nu_dot"][:, 0:3])) > 0.3
    assert np.max(np.abs(run["eta"][:, 3:5])) > 1e-3  # rolls and pitches a little


def test_hil_sensor_fields_and_bits(run):
    msgs = _messages(run, "HIL_SENSOR")
    assert len(msgs) == len(run["frames"])
    counts = {"acc": 0, "gyro": 0, "press": 0}
    worst = {"acc_model": 0.0}
    fd_errors = []
    for k, m in msgs:
        assert m.time_usec == round(run["t"][k] * 1e6)
        R = Rzyx(*run["eta"][k, 3:6])
        np.testing.assert_allclose([m.xmag, m.ymag, m.zmag], R.T @ EARTH_FIELD_NED_GAUSS, atol=1e-6)
        assert m.fields_updated & hil.MAG_BITS == hil.MAG_BITS
        assert not m.fields_updated & hil.TEMPERATURE_BIT and m.temperature == 0.0
        acc = np.array([m.xacc, m.yacc, m.zacc])
        if m.fields_updated & hil.ACCEL_BITS:
            assert m.fields_updated & hil.ACCEL_BITS == hil.ACCEL_BITS
            j = _index(run, run["t"][k] - run["latency"]["imu"])
            model = specific_force_body(run["eta"][j], run["nu"][j], run["nu_dot"][j], IMU_LEVER_ARM_M)
            worst["acc_model"] = max(worst["acc_model"], float(np.max(np.abs(acc - model))))
            if j > 0:
                error = float(np.max(np.abs(acc - _backward_specific_force(run, j, IMU_LEVER_ARM_M))))
                assert error <= _step_tolerance(run, j, IMU_LEVER_ARM_M), (run["t"][j], error)
                fd_errors.append(error)
            counts["acc"] += 1
        else:
            assert np.all(acc == 0.0)  # nothing sent where the bits say nothing is fresh
        gyro = np.array([m.xgyro, m.ygyro, m.zgyro])
        if m.fields_updated & hil.GYRO_BITS:
            assert m.fields_updated & hil.GYRO_BITS == hil.GYRO_BITS
            j = _index(run, run["t"][k] - run["latency"]["gyro"])
            np.testing.assert_allclose(gyro, run["nu"][j, 3:6], atol=1e-6)
            counts["gyro"] += 1
        else:
            assert np.all(gyro == 0.0)
        if m.fields_updated & hil.ABS_PRESSURE_BIT:
            j = _index(run, run["t"][k] - run["latency"]["pressure"])
            expected_pa = run["p0"] + run["density"] * GRAVITY * run["eta"][j, 2]
            assert m.abs_pressure * 100.0 == pytest.approx(expected_pa, abs=0.05)
            counts["press"] += 1
        else:
            assert m.abs_pressure == 0.0
    assert counts["acc"] > 100 and counts["gyro"] > 100 and counts["press"] > 50
    assert worst["acc_model"] < 1e-5, worst
    assert np.median(fd_errors) < 1e-3


def test_attitude_carries_angles_and_rates(run):
    msgs = _messages(run, "ATTITUDE")
    assert len(msgs) > 100
    dt = run["dt"]
    for _, m in msgs:
        assert m.get_srcComponent() == mavlink2.MAV_COMP_ID_IMU
        j = _index(run, m.time_boot_ms / 1e3)
        np.testing.assert_allclose(ssa_array(np.array([m.roll, m.pitch, m.yaw]) - run["eta"][j, 3:6]), 0.0, atol=1e-6)
        rates = np.array([m.rollspeed, m.pitchspeed, m.yawspeed])
        np.testing.assert_allclose(rates, run["nu"][j, 3:6], atol=1e-6)
        if 0 < j < len(run["t"]) - 1:
            R_prev, R_next = Rzyx(*run["eta"][j - 1, 3:6]), Rzyx(*run["eta"][j + 1, 3:6])
            np.testing.assert_allclose(rates, rotation_vector(R_prev.T @ R_next) / (2 * dt), atol=2e-3)


def _rotation_from_quaternion(q) -> np.ndarray:
    w, x, y, z = q
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


def test_hil_state_quaternion_is_the_truth_with_accelerations(run):
    msgs = _messages(run, "HIL_STATE_QUATERNION")
    assert len(msgs) > 100
    dt, origin = run["dt"], run["origin"]
    acc_errors_mg = []
    for k, m in msgs:
        eta, nu = run["eta"][k], run["nu"][k]
        np.testing.assert_allclose(_rotation_from_quaternion(m.attitude_quaternion), Rzyx(*eta[3:6]), atol=1e-6)
        np.testing.assert_allclose([m.rollspeed, m.pitchspeed, m.yawspeed], nu[3:6], atol=1e-6)
        lat, lon = origin.to_global(eta[0], eta[1])
        assert abs(m.lat - lat * 1e7) <= 1 and abs(m.lon - lon * 1e7) <= 1
        assert abs(m.alt - (origin.alt_m - eta[2]) * 1000.0) <= 0.5
        if 0 < k < len(run["t"]) - 1:
            v_fd = (run["eta"][k + 1, 0:3] - run["eta"][k - 1, 0:3]) / (2 * dt)
            np.testing.assert_allclose(np.array([m.vx, m.vy, m.vz]) / 100.0, v_fd, atol=0.01)
            f_fd = _backward_specific_force(run, k, np.zeros(3))
            error_mg = float(np.max(np.abs(np.array([m.xacc, m.yacc, m.zacc]) - f_fd / GRAVITY * 1000.0)))
            assert error_mg <= _step_tolerance(run, k, np.zeros(3)) / GRAVITY * 1000.0 + 1.0, (run["t"][k], error_mg)
            acc_errors_mg.append(error_mg)
    assert np.median(acc_errors_mg) < 1.0
    # at rest and level at the start: an accelerometer reads −g on z (−1000 mG), and a little
    # more as the slightly buoyant vehicle starts to rise
    first = msgs[0][1]
    assert first.xacc == 0 and first.yacc == 0 and -1010 < first.zacc < -1000


def _exp(w: np.ndarray) -> np.ndarray:
    """exp of the skew matrix of w (Rodrigues)."""
    angle = float(np.linalg.norm(w))
    K = np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])
    if angle < 1e-12:
        return np.eye(3) + K
    return np.eye(3) + math.sin(angle) / angle * K + (1.0 - math.cos(angle)) / angle**2 * (K @ K)


def _integrated_rotation(rates: np.ndarray, dt: float) -> np.ndarray:
    """R_prevᵀ R_cur from the body rates of each step (mean of its two ends), composed."""
    R = np.eye(3)
    for w0, w1 in zip(rates[:-1], rates[1:]):
        R = R @ _exp(0.5 * (w0 + w1) * dt)
    return R


def _trapezoid(values: np.ndarray, dt: float) -> np.ndarray:
    return dt * (values[0] / 2 + values[1:-1].sum(axis=0) + values[-1] / 2)


def test_vision_position_delta_field_by_field(run):
    msgs = _messages(run, "VISION_POSITION_DELTA")
    assert len(msgs) > 50
    dt = run["dt"]
    gaps = set()
    previous = None
    mid_errors = []
    for _, m in msgs:
        t_usec = m.time_usec
        if previous is None:
            previous = t_usec
            continue
        assert m.time_delta_usec == t_usec - previous  # since the last report
        gaps.add(m.time_delta_usec)
        a, b = _index(run, previous / 1e6), _index(run, t_usec / 1e6)
        rates = run["nu"][a : b + 1, 3:6]
        R_a, R_b = Rzyx(*run["eta"][a, 3:6]), Rzyx(*run["eta"][b, 3:6])
        np.testing.assert_allclose(m.angle_delta, rotation_vector(R_a.T @ R_b), atol=1e-6)  # the definition, from the attitudes
        np.testing.assert_allclose(m.angle_delta, rotation_vector(_integrated_rotation(rates, dt)), atol=2e-4)  # from the rates
        v_ned = np.array([Rzyx(*e[3:6]) @ v[0:3] for e, v in zip(run["eta"][a : b + 1], run["nu"][a : b + 1])])
        expected = Rzyx(*run["eta"][b, 3:6]).T @ _trapezoid(v_ned, dt)
        np.testing.assert_allclose(m.position_delta, expected, atol=1e-4)
        mid_s = (previous + (t_usec - previous) // 2) / 1e6
        assert (m.confidence > 0) == (not 4.0 <= mid_s < 4.3)  # no bottom lock in the window
        back = hil.dvl_from_vision_position_delta(m)  # the pilot's reading of it
        mean_velocity = np.asarray(m.position_delta) / (m.time_delta_usec * 1e-6)  # current body frame
        np.testing.assert_allclose(back.velocity_body, hil.rotation_matrix(0.5 * np.asarray(m.angle_delta)) @ mean_velocity, rtol=0, atol=1e-12)
        assert back.t == mid_s  # a mean velocity: the interval's midpoint, in the midpoint's frame
        # ... where it is the truth's velocity to second order in the interval
        nu_mid = [np.interp(mid_s, run["t"], run["nu"][:, i]) for i in range(3)]  # between two steps
        mid_errors.append(float(np.max(np.abs(back.velocity_body - nu_mid))))
        previous = t_usec
    assert max(mid_errors) < 0.05 and np.median(mid_errors) < 1e-3, (max(mid_errors), np.median(mid_errors))
    # 8 Hz on the 100 Hz step: 120 or 130 ms between samples, and multiples where some were lost
    assert {120_000, 130_000} <= gaps and max(gaps) >= 250_000
    # yawing, the angle delta is not zero
    assert max(abs(m.angle_delta[2]) for _, m in msgs) > 0.02


def test_vision_position_estimate_is_the_position(run):
    msgs = _messages(run, "VISION_POSITION_ESTIMATE")
    assert len(msgs) >= DURATION_S - 1
    for _, m in msgs:
        j = _index(run, m.usec / 1e6)
        np.testing.assert_allclose([m.x, m.y, m.z], run["eta"][j, 0:3], atol=1e-5)


def test_actuator_controls_honour_the_channels():
    scenario = load_scenario(PROJECT_CONFIGS / "scenarios" / "bluerov2-heavy-path1.toml")
    specs = list(scenario.vehicle.thrusters)
    channels = [3, 1, 2, 16, 5, 9, 7, 8]  # thruster i on channels[i]
    layout = ThrusterLayout.from_specs([dataclasses.replace(s, channel=c) for s, c in zip(specs, channels)])
    wire = hil.ActuatorChannels.from_layout(layout)
    pwm = np.linspace(1150.0, 1850.0, layout.n)
    packet = bytes(wire.message(1.5, pwm, armed=True).pack(mavlink2.MAVLink(None, 1, 1)))
    (msg,) = mavlink2.MAVLink(None).parse_buffer(packet)
    neutral = np.array([t.curve.neutral_pwm_us for t in layout.thrusters])
    half = np.array([t.curve.half_range_us for t in layout.thrusters])
    for i, c in enumerate(channels):
        assert msg.controls[c - 1] == pytest.approx((pwm[i] - neutral[i]) / half[i], abs=1e-7)
    assert all(msg.controls[c] == 0.0 for c in range(16) if c + 1 not in channels)
    np.testing.assert_allclose(wire.pwm_us(np.asarray(msg.controls)), pwm, atol=1e-4)  # the simulator's reading
    too_many = ThrusterLayout.from_specs([dataclasses.replace(specs[0], channel=17)] + specs[1:])
    with pytest.raises(hil.ChannelError, match=r"channel 17.*1\.\.16"):
        hil.ActuatorChannels.from_layout(too_many, source="vehicle.toml")


def test_no_field_is_nan(run):
    for frame in run["frames"]:
        for m in frame:
            for name in m.get_fieldnames():
                if m.get_type() == "VISION_POSITION_ESTIMATE" and name in ("roll", "pitch", "yaw", "covariance"):
                    continue  # NaN by definition: a USBL measures no attitude
                value = getattr(m, name)
                assert all(math.isfinite(v) for v in (value if isinstance(value, list) else [value])), (m.get_type(), name)
