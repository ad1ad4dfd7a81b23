"""A real ArduSub ground-station log replayed through our pipeline.

A BlueROV2 Heavy's tlog (what a ground station received from ArduSub) carries its sensors
as telemetry: depth as ``SCALED_PRESSURE2`` (the external pressure sensor), attitude and
rates as ``ATTITUDE``; ArduSub's own estimates as ``VFR_HUD.alt`` and
``GLOBAL_POSITION_INT.relative_alt`` (depth, negative) and ``ATTITUDE.yaw``; the pilot's sticks
as ``MANUAL_CONTROL`` and the motor outputs as ``SERVO_OUTPUT_RAW``; its parameters as
``PARAM_VALUE``. :func:`replay_ardusub_log` parses every packet on its own (corrupt ones are
counted, never fatal), feeds the sensors, stamped with the vehicle's ``time_boot_ms``,
through our navigation filter on the ``bluerov2-heavy`` model, and feeds the sticks through
our MANUAL mode, armed or not as ArduSub's heartbeat says, with our thrusters wired as the
log's ``MOT_n_DIRECTION`` say.

Depth from pressure as ArduSub computes it: (p − ``BARO2_GND_PRESS``) / (ρ g) with
ρ = 1000 kg/m³ × ``BARO_SPEC_GRAV`` (1.0 fresh water, 1.024 sea water).

ArduSub's pilot input, for comparison (ArduSub 4.1, ``joystick.cpp`` and
``AP_Motors6DOF``): each stick becomes an RC pulse, 1500 ± 400 µs × ``JS_GAIN`` at full
deflection (x forward, y lateral, r yaw in ±1000; z throttle 0-1000 about 500); each motor
mixes the normalised inputs by its frame's factors (roll, pitch, yaw, throttle, forward,
lateral), is limited to ±1, and goes out as 1500 + 400 µs × out × ``MOT_n_DIRECTION``;
disarmed, every output sits at 1500 µs. :func:`ardusub_motor_pwm` computes that, so our
MANUAL mode can be checked motor by motor against it.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from autopilot.estimation import NavigationFilter, estimator_config_from_table
from autopilot.estimation.samples import AttitudeSample, GyroSample, PressureSample
from autopilot.loop import ManualInput, Mode
from autopilot.model.kinematics import ssa_array
from autopilot.model.vehicle import VehicleModel
from drivers.mavlink.parser import DatagramParser
from drivers.mavlink.protocol import dialect
from drivers.mavlink.tlog import TlogReader

#: ArduSub's VECTORED_6DOF motor factors (AP_Motors6DOF.cpp): roll, pitch, yaw, throttle, forward, lateral
VECTORED_6DOF_FACTORS = np.array(
    [
        (0, 0, +1, 0, -1, +1),
        (0, 0, -1, 0, -1, -1),
        (0, 0, -1, 0, +1, +1),
        (0, 0, +1, 0, +1, -1),
        (+1, -1, 0, -1, 0, 0),
        (-1, -1, 0, -1, 0, 0),
        (+1, +1, 0, -1, 0, 0),
        (-1, +1, 0, -1, 0, 0),
    ],
    dtype=np.float64,
)
VEHICLE_SYSTEM = 1
#: process noise for a vehicle handled by hand ((m/s²)²/Hz, (rad/s²)²/Hz)
HAND_ACCEL_PSD = [0.5, 0.5, 0.5, 4.0, 4.0, 4.0]


def ardusub_motor_pwm(x: float, y: float, z: float, r: float, *, gain: float, directions: np.ndarray, armed: bool = True) -> np.ndarray:
    """The eight motor pulses ArduSub's MANUAL mode gives for MANUAL_CONTROL (x, y, z, r)."""
    if not armed:
        return np.full(8, 1500.0)
    forward, lateral, yaw = (np.clip(v / 1000.0, -1.0, 1.0) * gain for v in (x, y, r))
    throttle = np.clip((z - 500.0) / 500.0, -1.0, 1.0) * gain
    inputs = np.array([0.0, 0.0, yaw, throttle, forward, lateral])
    out = np.clip(VECTORED_6DOF_FACTORS @ inputs, -1.0, 1.0)
    return 1500.0 + 400.0 * out * np.asarray(directions, dtype=np.float64)


@dataclass
class ArdusubLog:
    """The parts of the log we use, as arrays (times in s of the vehicle's clock)."""

    path: Path
    duration_s: float
    records: int
    parser: dict[str, int]
    params: dict[str, float]
    attitude: np.ndarray  # (n, 7): t, roll, pitch, yaw, p, q, r
    pressure: np.ndarray  # (n, 2): t, Pa
    vfr_depth: np.ndarray  # (n, 2): t, depth m (−VFR_HUD.alt), on the log's clock
    gpi: np.ndarray  # (n, 3): t, depth m (−relative_alt), heading rad
    servo: np.ndarray  # (n, 9): t, 8 PWM
    manual: np.ndarray  # (n, 5): t, x, y, z, r
    armed: np.ndarray  # (n, 2): t, armed
    log_clock: np.ndarray  # (n, 2): tlog time, vehicle time (s): maps one onto the other


def read_ardusub_log(path: str | Path) -> ArdusubLog:
    path = Path(path)
    parser = DatagramParser()
    rows: dict[str, list] = {k: [] for k in ("attitude", "pressure", "vfr", "gpi", "servo", "manual", "armed", "clock")}
    params: dict[str, float] = {}
    first = last = None
    records = 0
    vehicle_t = None
    for stamp, packet in TlogReader(path):
        records += 1
        t_log = stamp / 1e6
        first = t_log if first is None else first
        last = t_log
        msg = parser.decode_packet(packet)  # a tlog record is one whole packet
        if msg is not None:
            kind = msg.get_type()
            src = msg.get_srcSystem()
            if kind == "MANUAL_CONTROL":
                rows["manual"].append((t_log, msg.x, msg.y, msg.z, msg.r))
            elif src != VEHICLE_SYSTEM:
                pass
            elif kind == "ATTITUDE":
                vehicle_t = msg.time_boot_ms / 1e3
                rows["clock"].append((t_log, vehicle_t))
                rows["attitude"].append((vehicle_t, msg.roll, msg.pitch, msg.yaw, msg.rollspeed, msg.pitchspeed, msg.yawspeed))
            elif kind == "SCALED_PRESSURE2":
                rows["pressure"].append((msg.time_boot_ms / 1e3, msg.press_abs * 100.0))
            elif kind == "VFR_HUD":
                rows["vfr"].append((t_log, -msg.alt))
            elif kind == "GLOBAL_POSITION_INT":
                rows["gpi"].append((msg.time_boot_ms / 1e3, -msg.relative_alt / 1000.0, math.radians(msg.hdg / 100.0) if msg.hdg != 65535 else math.nan))
            elif kind == "SERVO_OUTPUT_RAW":
                rows["servo"].append((t_log, *(getattr(msg, f"servo{i}_raw") for i in range(1, 9))))
            elif kind == "HEARTBEAT" and msg.get_srcComponent() == dialect.MAV_COMP_ID_AUTOPILOT1:
                rows["armed"].append((t_log, bool(msg.base_mode & dialect.MAV_MODE_FLAG_SAFETY_ARMED)))
            elif kind == "PARAM_VALUE":
                params[msg.param_id] = float(msg.param_value)

    def arr(key: str, width: int) -> np.ndarray:
        return np.array(rows[key], dtype=np.float64).reshape(-1, width)

    return ArdusubLog(
        path, (last - first) if first is not None else 0.0, records, parser.counters.as_dict(), params,
        arr("attitude", 7), arr("pressure", 2), arr("vfr", 2), arr("gpi", 3), arr("servo", 9), arr("manual", 5), arr("armed", 2), arr("clock", 2),
    )


@dataclass
class ArdusubComparison:
    log: ArdusubLog
    t: np.ndarray  # vehicle time of each estimate (s)
    depth_ours: np.ndarray
    depth_ardusub: np.ndarray  # GLOBAL_POSITION_INT's, at the same times
    yaw_ours: np.ndarray
    yaw_ardusub: np.ndarray
    filter_counters: dict
    pwm_t: np.ndarray  # log time of each SERVO_OUTPUT_RAW
    pwm_ours: np.ndarray  # (n, 8)
    pwm_ardusub: np.ndarray  # (n, 8)
    wall_s: float
    directions: np.ndarray
    notes: list[str] = field(default_factory=list)

    @property
    def depth_error(self) -> np.ndarray:
        return self.depth_ours - self.depth_ardusub

    @property
    def yaw_error_deg(self) -> np.ndarray:
        return np.degrees(ssa_array(self.yaw_ours - self.yaw_ardusub))

    def figures(self) -> dict[str, float]:
        d, y = self.depth_error, self.yaw_error_deg
        pwm = np.abs(self.pwm_ours - self.pwm_ardusub)
        return {
            "depth_rms_m": float(np.sqrt(np.nanmean(d**2))),
            "depth_max_m": float(np.nanmax(np.abs(d))),
            "heading_rms_deg": float(np.sqrt(np.nanmean(y**2))),
            "heading_max_deg": float(np.nanmax(np.abs(y))),
            "pwm_max_diff_us": float(pwm.max()) if pwm.size else math.nan,
            "corrupt_packets": float(self.log.parser["bad"] + self.log.parser["truncated"]),
            "speed_recorded_s_per_wall_s": self.log.duration_s / self.wall_s if self.wall_s > 0 else math.inf,
        }


def _filter_for(log: ArdusubLog, vehicle: VehicleModel) -> NavigationFilter:
    spec_grav = log.params.get("BARO_SPEC_GRAV", 1.0)
    ground = log.params.get("BARO2_GND_PRESS", float(log.pressure[0, 1]) if len(log.pressure) else 101325.0)
    config = estimator_config_from_table(
        {
            "water_density_kg_m3": 1000.0 * spec_grav,
            "surface_pressure_pa": ground,
            "fusion_delay_s": 0.0,  # the log's samples are in time order: fuse each as it comes
            # the vehicle was moved by hand: forces the model cannot know, so the process
            # noise is a hand's accelerations, not a thruster-driven vehicle's
            "accel_psd": HAND_ACCEL_PSD,
            "sensors": {"pressure": {"kind": "pressure"}, "ahrs": {"kind": "ahrs"}, "gyro": {"kind": "gyro", "required": False}},
        }
    )
    x0 = np.zeros(12)
    if len(log.attitude):
        x0[3:6] = log.attitude[0, 1:4]
    t0 = float(min(log.attitude[0, 0], log.pressure[0, 0])) if len(log.attitude) and len(log.pressure) else 0.0
    return NavigationFilter(vehicle, config, t0=t0, x0=x0)


def replay_ardusub_log(path: str | Path, *, scenario: str = "bluerov2-heavy-path1", control_rate_hz: float = 10.0) -> ArdusubComparison:
    """Our estimator on the log's sensors, and our MANUAL mode on its sticks."""
    from sitl.scenario import load_scenario
    from sitl.vehicle_sim import build_autopilot

    started = time.perf_counter()
    log = read_ardusub_log(path)
    base = load_scenario(scenario)
    # the log's wiring: MOT_n_DIRECTION = -1 is a reversed thruster
    directions = np.array([log.params.get(f"MOT_{i}_DIRECTION", 1.0) for i in range(1, 9)])
    thrusters = tuple(replace(t, reversed=bool(d < 0)) for t, d in zip(base.vehicle.thrusters, directions))
    scenario_for_log = replace(base, vehicle=replace(base.vehicle, thrusters=thrusters))
    nav = _filter_for(log, VehicleModel(base.vehicle, "full"))

    # the estimator on the sensors, in the vehicle's time order; the wrench is zero (the
    # vehicle was disarmed, so it only knows the thrust it commanded: none)
    events = [(row[0], 0, row) for row in log.attitude] + [(row[0], 1, row) for row in log.pressure]
    events.sort(key=lambda e: (e[0], e[1]))
    t_out, depth, yaw = [], [], []
    last_t = -math.inf
    for t, kind, row in events:
        if t < last_t:
            continue  # a vehicle clock that went back (a reboot): counted by the filter as late otherwise
        if kind == 0:
            nav.process(AttitudeSample(t, np.array(row[1:4]), "ahrs"))
            nav.process(GyroSample(t, np.array(row[4:7]), "gyro"))
            x = nav.x  # with no fusion delay the filter's horizon is now: its state is the estimate
            t_out.append(t)
            depth.append(x[2])
            yaw.append(x[5])
        else:
            nav.process(PressureSample(t, float(row[1]), "pressure"))
        last_t = t
    t_out = np.array(t_out)
    # ArduSub's depth and heading at those times (GLOBAL_POSITION_INT, interpolated)
    if len(log.gpi):
        depth_ardusub = np.interp(t_out, log.gpi[:, 0], log.gpi[:, 1])
    else:
        depth_ardusub = np.full(len(t_out), np.nan)
    yaw_ardusub = log.attitude[:, 3] if len(log.attitude) == len(t_out) else np.interp(t_out, log.attitude[:, 0], log.attitude[:, 3])

    # our MANUAL mode on the sticks, armed as ArduSub was, cycled at control_rate_hz of the
    # log's clock; its PWM sampled where the log has SERVO_OUTPUT_RAW
    autopilot = build_autopilot(replace(scenario_for_log, estimation=replace(base.estimation, mode="truth")), base.control.laws[0], mode=Mode.MANUAL, armed=False)
    gain = log.params.get("JS_GAIN_DEFAULT", 0.5)
    autopilot.params.set("PILOT_GAIN", max(0.1, min(1.0, gain)))
    manual_i = armed_i = servo_i = 0
    pwm_ours, pwm_ardusub, pwm_t = [], [], []
    if len(log.servo):
        t = log.servo[0, 0] - 1.0
        end = log.servo[-1, 0]
        period = 1.0 / control_rate_hz
        state = None
        from autopilot.control import VehicleState

        state = VehicleState(np.zeros(6), np.zeros(6))
        while t <= end + 1e-9:
            newest = None
            while manual_i < len(log.manual) and log.manual[manual_i, 0] <= t:
                newest = log.manual[manual_i]
                manual_i += 1
            if newest is not None:  # the sticks as they were at this cycle
                _, x, y, z, r = newest
                autopilot.set_manual(ManualInput(x / 1000.0, y / 1000.0, (500.0 - z) / 500.0, r / 1000.0))
            while armed_i < len(log.armed) and log.armed[armed_i, 0] <= t:
                want = bool(log.armed[armed_i, 1])
                if want != autopilot.armed:
                    autopilot.arm(force=True) if want else autopilot.disarm()
                armed_i += 1
            out = autopilot.cycle(t, state=state)
            while servo_i < len(log.servo) and log.servo[servo_i, 0] <= t + period:
                pwm_t.append(log.servo[servo_i, 0])
                pwm_ours.append(out.commands.pwm_us.copy())
                pwm_ardusub.append(log.servo[servo_i, 1:9])
                servo_i += 1
            t += period
    notes = []
    if len(log.armed) and not log.armed[:, 1].any():
        notes.append("ArduSub stayed disarmed for the whole log: every output of both is neutral")
    return ArdusubComparison(
        log, t_out, np.array(depth), depth_ardusub, np.array(yaw), yaw_ardusub, nav.report(),
        np.array(pwm_t), np.array(pwm_ours).reshape(-1, 8), np.array(pwm_ardusub).reshape(-1, 8), time.perf_counter() - started, directions, notes,
    )


def write_report(result: ArdusubComparison, out_dir: str | Path) -> dict[str, Path]:
    """Plots of depth and heading, ours against ArduSub's, and the figures as markdown."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    files = {}
    fig, axes = plt.subplots(2, 1, figsize=(9, 6), sharex=True)
    t = result.t - result.t[0] if len(result.t) else result.t
    axes[0].plot(t, result.depth_ardusub, label="ArduSub (GLOBAL_POSITION_INT)")
    axes[0].plot(t, result.depth_ours, label="ours (EKF on SCALED_PRESSURE2)", alpha=0.8)
    axes[0].set_ylabel("depth (m)")
    axes[0].invert_yaxis()
    axes[0].legend()
    axes[1].plot(t, np.degrees(result.yaw_ardusub), label="ArduSub (ATTITUDE.yaw)")
    axes[1].plot(t, np.degrees(result.yaw_ours), label="ours (EKF on ATTITUDE)", alpha=0.8)
    axes[1].set_ylabel("heading (deg)")
    axes[1].set_xlabel("time (s)")
    axes[1].legend()
    fig.suptitle(f"{result.log.path.name}: our estimate against ArduSub's")
    fig.tight_layout()
    files["plot"] = out / "ardusub_depth_heading.png"
    fig.savefig(files["plot"], dpi=110)
    plt.close(fig)
    figures = result.figures()
    lines = [
        f"# Replay of {result.log.path.name}",
        "",
        f"{result.log.records} packets over {result.log.duration_s:.1f} s; corrupt packets counted: {int(figures['corrupt_packets'])} "
        f"(parser {result.log.parser}).",
        "",
        "| figure | value |",
        "| --- | --- |",
        *(f"| {k} | {v:.4g} |" for k, v in figures.items()),
        "",
        f"Per motor, ours against SERVO_OUTPUT_RAW over {len(result.pwm_t)} samples: max |Δ| "
        + ", ".join(f"M{i + 1} {np.abs(result.pwm_ours[:, i] - result.pwm_ardusub[:, i]).max():.0f} µs" for i in range(8) if len(result.pwm_t)),
        "",
        *result.notes,
        "",
        f"![depth and heading]({files['plot'].name})",
    ]
    files["report"] = out / "ardusub_report.md"
    files["report"].write_text("\n".join(lines) + "\n")
    return files
