"""The MAVLink SITL benchmarks: the autopilot's full cycle over MAVLink messages, broken down by
stage; the MAVLink encode/decode a cycle costs; and the two-process lockstep SITL's speed.

Goals: the cycle (decode the period's sensor messages → estimator → law → allocator →
encode the actuator message; the frames read as the pilot reads them, by its frame lane
where it takes them) <= 35 µs median and at most half the straightforward
reference cycle's (:mod:`benchmarks.reference_cycle`), timed per period in the same run;
two-process lockstep >= 25x real time at a 400 Hz control rate and >= 100x at 100 Hz,
reported as wall seconds per simulated second (goals 0.04 and 0.01) so that, as everywhere
in the table, a ratio below 1 meets the goal. Beside them, the loopback round trip between
two processes, timed on its own in the same run: the floor of a lockstep step.
"""

from __future__ import annotations

import statistics
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from benchmarks.harness import Measurement, measure, summarise
from autopilot.configfiles import PROJECT_CONFIGS

SCENARIO = "seed-path1-t200"


def _scenario(step_s: float, duration_s: float):
    from sitl.scenario import load_scenario

    return replace(load_scenario(SCENARIO), step_s=step_s, duration_s=duration_s)


def _frames(scenario, law: str):
    """The period's HIL datagrams as the simulator sends them, and the pilot's autopilot."""
    from drivers.mavlink.frames import AHRS_COMPONENT, FrameEncoder
    from drivers.mavlink.hil import Origin
    from drivers.mavlink.protocol import dialect
    from sitl.vehicle_sim import SimulatedVehicle

    vehicle = SimulatedVehicle(scenario)
    encoder = FrameEncoder(Origin(*scenario.origin), truth_every=max(1, round(1.0 / (10.0 * scenario.step_s))))  # as the simulator sends
    mav = dialect.MAVLink(None, srcSystem=1, srcComponent=AHRS_COMPONENT)
    return vehicle, encoder, mav


def autopilot_cycle() -> list[Measurement]:
    from drivers.mavlink.frames import FrameDecoder, FrameLane
    from drivers.mavlink.hil import ActuatorChannels, Origin
    from drivers.mavlink.parser import DatagramParser
    from drivers.mavlink.protocol import dialect
    from benchmarks.reference_cycle import reference_for
    from sitl.vehicle_sim import build_autopilot

    rows = []
    for rate_hz in (100, 400):
        scenario = _scenario(1.0 / rate_hz, 30.0)
        vehicle, encoder, mav = _frames(scenario, "computed-torque")
        reference = reference_for(scenario.step_s)
        reference_us: list[float] = []
        eta_d = np.array(scenario.initial_eta, dtype=np.float64)
        autopilot = build_autopilot(scenario, "computed-torque")
        names = {}
        for spec in autopilot.navigation.config.sensors:
            names.setdefault(spec.kind, spec.name)
        decoder = FrameDecoder(Origin(*scenario.origin), names, scenario.autopilot.sensor_delays())
        parser = DatagramParser()
        # as the pilot reads its frames: the lane where it takes one, else the messages
        lane = FrameLane(decoder, parser, {s.name: i for i, s in enumerate(autopilot.navigation.config.sensors)})
        out_mav = dialect.MAVLink(None, srcSystem=1, srcComponent=1)
        channels = ActuatorChannels.from_layout(autopilot.actuation.layout)
        stage_us: dict[str, list[float]] = {k: [] for k in ("decode", "estimator", "law", "allocator", "codec", "encode", "answer", "cycle")}
        clock = time.perf_counter_ns

        def timed(name, fn):
            def wrapper(*args, **kwargs):
                start = clock()
                result = fn(*args, **kwargs)
                stage_us[name].append((clock() - start) / 1e3)
                return result

            return wrapper

        nav = autopilot.navigation
        nav.advance = timed("estimator", nav.advance)
        act = autopilot.actuation
        allocator, codec = act.allocator, act.codec
        allocator.allocate = timed("allocator", allocator.allocate)
        codec.encode = timed("codec", codec.encode)
        autopilot._wrench = timed("law", autopilot._wrench)
        for _ in range(scenario.steps):
            t = vehicle.t
            samples = vehicle.sense()
            messages = encoder.encode(t, samples, vehicle.eta_ned, vehicle.nu_body)
            datagram = b"".join(m.pack(mav) for m in messages)
            start = clock()
            tick = None
            frame = lane.take(datagram)
            if frame is not None:
                if len(frame.rows):
                    autopilot.push_rows(frame.rows, len(frame.rows))
                if decoder.accept_tick(frame.sensor_time_usec):
                    fresh = lane.sensor_rows(frame)
                    autopilot.push_rows(fresh, len(fresh))
                    tick = frame.sensor_time_usec / 1e6
            else:
                for msg in parser.parse(datagram):
                    got, closes = decoder.decode(msg)
                    autopilot.push(got)
                    tick = closes if closes is not None else tick
            decoded = clock()
            sent = []

            def answer(pwm_us, armed, tick=tick, sent=sent):
                begun = clock()
                sent.append(channels.pack(out_mav, tick, pwm_us, armed=armed))  # as the pilot packs its answer
                sent.append((begun, clock()))

            out = autopilot.cycle(tick, link_t=0.0, answer=answer)
            done = clock()
            packet, (begun, answered) = sent
            stage_us["decode"].append((decoded - start) / 1e3)
            stage_us["encode"].append((answered - begun) / 1e3)
            stage_us["answer"].append((answered - start) / 1e3)
            stage_us["cycle"].append((done - start) / 1e3)
            # the straightforward cycle on the same period's truth, timed the same way
            reference_frame = reference.frame(t, vehicle.eta_ned, vehicle.nu_body)
            start = clock()
            reference.cycle(reference_frame, eta_d)
            reference_us.append((clock() - start) / 1e3)
            eta_d = out.reference.eta
            vehicle.advance(vehicle.actuate(pwm_wire_us=out.commands.pwm_us))
            assert packet
        skip = int(2.0 * rate_hz)  # the first two seconds: caches warming, saturation at the start
        cycle = stage_us["cycle"][skip:]
        ref = summarise(f"reference cycle {rate_hz} Hz (straightforward)", "µs", reference_us[skip:], None,
                        "pymavlink parse of 3 msgs, filterpy KF 12 states, PD, pinv 8 thrusters, pack")
        ours = summarise(f"pilot cycle {rate_hz} Hz: decode→encode", "µs", cycle, 35.0, "")
        rows.append(replace(ours, note=f"the whole cycle; {ours.median / ref.median:.2f}x the reference's median (goal <= 0.5x)"))
        rows.append(ref)
        total = statistics.median(cycle)
        answered = summarise(f"  {rate_hz} Hz: decode→answer", "µs", stage_us["answer"][skip:], None, "")
        rows.append(replace(answered, note=f"the commands out (the cycle's accounting follows); {answered.median / ref.median:.2f}x the reference's median"))
        for name in ("decode", "estimator", "law", "allocator", "codec", "encode"):
            samples = stage_us[name][skip:]
            if not samples:  # a stage the cycle no longer calls on its own (a compiled path)
                continue
            share = statistics.median(samples) / total
            rows.append(summarise(f"  {rate_hz} Hz stage: {name}", "µs", samples, None, f"{share:.0%} of the cycle's median"))
    return rows


def mavlink_codec() -> list[Measurement]:
    """Per cycle: the simulator packs its frame, the pilot parses it; the pilot packs its
    actuator message, the simulator parses that."""
    from drivers.mavlink.hil import hil_actuator_controls
    from drivers.mavlink.parser import DatagramParser
    from drivers.mavlink.protocol import dialect

    scenario = _scenario(0.01, 5.0)
    vehicle, encoder, mav = _frames(scenario, "computed-torque")
    frames = []
    for _ in range(300):
        samples = vehicle.sense()
        frames.append(encoder.encode(vehicle.t, samples, vehicle.eta_ned, vehicle.nu_body))
        vehicle.advance(np.zeros(6) if vehicle.bank is None else vehicle.actuate(pwm_wire_us=np.full(vehicle.layout.n, 1500.0)))
    datagrams = [b"".join(m.pack(mav) for m in f) for f in frames]
    parser = DatagramParser()
    it = iter(range(10**9))
    packets_per_frame = statistics.mean(len(f) for f in frames)
    rows = [
        measure("sim: pack one frame", lambda: [m.pack(mav) for m in frames[next(it) % len(frames)]], calls=5000,
                note=f"{packets_per_frame:.2f} packets per frame"),
        measure("pilot: parse one frame", lambda: parser.parse(datagrams[next(it) % len(datagrams)]), calls=5000),
    ]
    commands = np.linspace(-0.5, 0.5, 6)
    out = dialect.MAVLink(None)
    actuator = hil_actuator_controls(1.0, commands, armed=True).pack(out)
    rows.append(measure("pilot: build + pack HIL_ACTUATOR_CONTROLS", lambda: hil_actuator_controls(1.0, commands, armed=True).pack(out), calls=5000))
    rows.append(measure("sim: parse HIL_ACTUATOR_CONTROLS", lambda: parser.parse(actuator), calls=5000))
    return rows


def lockstep_scenario(folder: Path, rate_hz: float, duration_s: float) -> Path:
    """:data:`SCENARIO` at ``rate_hz`` for ``duration_s``, as a file the processes can load."""
    text = (PROJECT_CONFIGS / "scenarios" / f"{SCENARIO}.toml").read_text()
    path = Path(folder) / f"lockstep-{rate_hz:g}.toml"
    path.write_text(
        text.replace("duration_s = 100.0", f"duration_s = {duration_s}")
        .replace("step_s = 0.01", f"step_s = {1.0 / rate_hz}")
        .replace("transient_s = 30.0", "transient_s = 5.0")
    )
    return path


def two_process_lockstep() -> list[Measurement]:
    from benchmarks.lockstep_profile import round_trip_floor
    from drivers.run import run_two_process
    from sitl.scenario import load_scenario

    floor = round_trip_floor()[0]
    ceiling = ", ".join(f"{1e6 / rate / floor.median:.0f}x at {rate} Hz" for rate in (100, 400))
    rows = [replace(floor, note=f"{floor.note}; a step costs at least one: at most {ceiling}")]
    with tempfile.TemporaryDirectory() as tmp:
        for rate_hz, goal_x, duration in ((400, 25.0, 10.0), (100, 100.0, 30.0)):
            path = lockstep_scenario(Path(tmp), rate_hz, duration)
            scenario = load_scenario(path)
            walls = []
            for i in range(3):
                run = run_two_process(str(path), scenario, "computed-torque", Path(tmp) / f"r{rate_hz}-{i}", log=lambda *_: None)
                walls.append(run.result.wall_s / duration)
            m = summarise(f"two-process lockstep {rate_hz} Hz", "s/s", walls, 1.0 / goal_x)
            rows.append(replace(m, note=f"{1.0 / m.median:.1f}x real time (goal >= {goal_x:g}x); wall s per simulated s, 3 runs"))
    return rows


STAGES = [autopilot_cycle, mavlink_codec, two_process_lockstep]
