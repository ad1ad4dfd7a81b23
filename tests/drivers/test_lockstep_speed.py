"""What makes lockstep fast changes no number, and what measures it adds up.

- The compiled specific force equals its NumPy twin bit for bit.
- The simulated vehicle's sensors, with ν̇ computed only when an IMU is due, deliver
  exactly the samples of a suite fed ν̇ every step.
- A simulator that takes a step's measurements after its frame is out, and makes the next
  frame's sample messages then, sends the frames, byte for byte, of one that does it all
  before each frame.
- The poll-then-sleep policy is bounded: never longer than its bound, not at all while
  answers come slowly, again once they come fast.
- A step profile's stages add up to the loop's time up to its last step (injected clock).
- A real two-process lockstep run with the profile on writes both processes' profiles,
  one step per frame.
"""

from __future__ import annotations

import json
import os
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from drivers.mavlink.link import PROFILE_ENV, SpinPolicy, StepProfile
from sitl.scenario import load_scenario
from sitl.sensors import SensorSuite, specific_force_body, specific_force_readable
from sitl.vehicle_sim import SimulatedVehicle


def test_the_compiled_specific_force_equals_its_twin_bit_for_bit():
    rng = np.random.default_rng(15)
    for i in range(2000):
        eta = rng.normal(0.0, 1.0, 6)
        nu, nu_dot = rng.normal(0.0, 1.0, 6), rng.normal(0.0, 2.0, 6)
        arm = rng.normal(0.0, 0.3, 3) if i % 2 else np.zeros(3)
        np.testing.assert_array_equal(specific_force_body(eta, nu, nu_dot, arm), specific_force_readable(eta, nu, nu_dot, arm))


def _samples(samples) -> list:
    out = []
    for s in samples:
        fields = [type(s).__name__, s.t]
        for value in vars(s).values():
            if isinstance(value, np.ndarray):
                fields.extend(value.tolist())
            elif isinstance(value, (int, float, bool, str)):
                fields.append(value)
        out.append(tuple(fields))
    return out


def test_sensors_with_nu_dot_on_demand_deliver_what_an_eager_suite_delivers():
    scenario = replace(load_scenario("seed-path1-t200"), duration_s=3.0)
    vehicle = SimulatedVehicle(scenario)
    spec = scenario.estimation
    eager = SensorSuite(spec.sensors, seed=spec.seed, water_density_kg_m3=spec.filter.water_density_kg_m3,
                        surface_pressure_pa=spec.filter.surface_pressure_pa, gps_max_depth_m=spec.filter.gps_max_depth_m)
    assert any(m.kind == "imu" for m in eager.models)
    pwm = np.array([t.curve.neutral_pwm_us for t in vehicle.layout.thrusters]) + np.linspace(-150.0, 150.0, vehicle.layout.n)
    delivered = 0
    for _ in range(scenario.steps):
        t = vehicle.t
        nu_dot = vehicle.nu_dot_body.copy()
        eager.measure(t, vehicle.eta_ned.copy(), vehicle.nu_body.copy(), nu_dot)
        expected = _samples(eager.deliver(t))
        got = _samples(vehicle.sense())
        assert got == expected
        delivered += len(got)
        vehicle.advance(vehicle.actuate(pwm_wire_us=pwm))
    assert delivered > 3 * 50  # the IMU alone delivers 50 a second: the comparison saw samples


def _frames(scenario, *, late: bool, steps: int) -> list[bytes]:
    """The datagrams a simulator sends over ``steps`` lockstep steps under one fixed sweep of
    commands: its measurements taken before each frame, or (``late``) after it, with the next
    frame's samples made into messages then, as :meth:`Simulator.run_lockstep` does; a real
    socket on loopback receives them."""
    import socket

    from drivers.sim import Simulator

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as receiver:
        receiver.bind(("127.0.0.1", 0))
        sim = Simulator(scenario, f"udpout:127.0.0.1:{receiver.getsockname()[1]}")
        try:
            n = sim.vehicle.layout.n
            out = []
            first_part = None
            for k in range(steps):
                if late:
                    _, datagram, first_part = sim._lockstep_frame(True, first_part)
                else:
                    datagram = sim._frame()[1]
                out.append(datagram)
                sweep = 1500.0 + 300.0 * np.sin(0.02 * k + np.arange(n))
                sim._apply(sweep, True)
            return out
        finally:
            sim.close()


def test_measuring_after_the_frame_sends_the_same_frames():
    scenario = replace(load_scenario("seed-path1-t200"), duration_s=4.0)
    assert SimulatedVehicle(scenario).measures_late  # every sensor at least half a step late
    first, late = _frames(scenario, late=False, steps=400), _frames(scenario, late=True, steps=400)
    assert first == late
    assert sum(len(d) for d in late) > 400 * 60 and len(set(late)) == len(late)  # frames with samples in them, all different


def test_a_sensor_without_latency_is_measured_before_the_frame():
    from dataclasses import replace as changed

    scenario = load_scenario("seed-path1-t200")
    sensors = tuple(changed(m, latency_s=0.0) if m.kind == "gyro" else m for m in scenario.estimation.sensors)
    zero = replace(scenario, estimation=replace(scenario.estimation, sensors=sensors))
    assert not SimulatedVehicle(zero).measures_late  # its samples are delivered at the step they are taken


def test_the_spin_policy_is_bounded_and_backs_off_while_answers_are_slow():
    policy = SpinPolicy(0.001)
    assert 0.0 < policy.window() <= 0.001  # fresh: a short poll first
    for _ in range(50):
        policy.waited(0.0002)
    assert policy.window() == pytest.approx(min(0.001, 2 * policy.typical_s + 20e-6))
    assert policy.window() <= 0.001
    for _ in range(50):
        policy.waited(0.05)  # a busy machine: answers take 50 ms
    assert policy.window() == 0.0  # sleep at once, the core goes to the process we wait for
    for _ in range(80):
        policy.waited(0.0001)
    assert 0.0 < policy.window() <= 0.001  # fast again: polling again
    fixed = SpinPolicy(0.002, adaptive=False)
    fixed.waited(1.0)
    assert fixed.window() == 0.002


def test_a_step_profile_adds_up_to_the_time_through_its_last_step():
    now, cpu = [10.0], [2.0]
    profile = StepProfile("sim", clock=lambda: now[0], cpu_clock=lambda: cpu[0])
    profile.restart()
    for k in range(3):
        for stage, seconds, running in (("sensors", 0.001, 0.001), ("wait", 0.004 + k * 0.001, 0.0001), ("plant", 0.002, 0.0015)):
            now[0] += seconds
            cpu[0] += running
            profile.lap(stage)
        profile.step()
    now[0] += 5.0
    profile.lap("wait")  # the idle tail after the last step is no step's
    data = profile.as_dict()
    assert data["steps"] == 3
    assert data["seconds"]["sensors"] == pytest.approx(0.003)
    assert data["seconds"]["wait"] == pytest.approx(0.004 + 0.005 + 0.006)
    assert sum(data["seconds"].values()) == pytest.approx(3 * 0.007 + 0.003)
    assert data["cpu_seconds"]["wait"] == pytest.approx(0.0003)
    assert data["cpu_seconds"]["plant"] == pytest.approx(0.0045)
    assert data["laps"] == {"sensors": 3, "wait": 3, "plant": 3}


def test_a_profiled_two_process_run_writes_both_profiles(tmp_path, monkeypatch, short_scenario):
    from drivers.run import run_two_process

    text = Path(short_scenario).read_text()
    path = tmp_path / "one-second.toml"
    path.write_text(text.replace("duration_s = 15.0", "duration_s = 1.0").replace("transient_s = 5.0", "transient_s = 0.5"))
    scenario = load_scenario(path)
    folder = tmp_path / "profile"
    folder.mkdir()
    monkeypatch.setenv(PROFILE_ENV, str(folder))
    run = run_two_process(str(path), scenario, "computed-torque", tmp_path / "run", log=lambda *_: None)
    profiles = {p["process"]: p for p in (json.loads(f.read_text()) for f in folder.glob("*.json"))}
    assert set(profiles) == {"sim", "pilot"}
    assert profiles["sim"]["steps"] == scenario.steps + 1
    assert profiles["pilot"]["steps"] >= scenario.steps  # the first frame starts its count
    for data in profiles.values():
        assert {"wait", "decode", "send"} <= set(data["seconds"])
        assert all(v >= 0.0 for v in data["seconds"].values())
        assert all(0.0 <= data["cpu_seconds"][k] <= 1.01 * v + 1e-3 for k, v in data["seconds"].items())  # running is part of the wall time
    assert {"sensors", "plant", "encode"} <= set(profiles["sim"]["seconds"])
    assert {"cycle", "record"} <= set(profiles["pilot"]["seconds"])
    # the simulator's stages are its stepping, which the run timed on its own
    assert sum(profiles["sim"]["seconds"].values()) <= run.result.wall_s * 1.01 + 1e-3
    assert os.environ.get(PROFILE_ENV) == str(folder)
