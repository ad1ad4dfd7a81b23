"""The swarm SITL's speed, and the shipped swarm's flight.

- ``swarm_plant_step``: what the swarm's plant costs per vehicle and step (every vehicle's
  frame: sensors, encoding, the relayed reports; its thrusters and RK4 step; its share of
  the acoustic channel), against one vehicle's plant (:class:`drivers.sim.Simulator`) doing
  the same. Goal: at most 2x.
- ``swarm_lockstep``: eight vehicles as processes in lockstep at 100 Hz (one plant, eight
  pilots, the router, the scripted ground station), 20 simulated seconds: simulated seconds
  per wall second, goal >= 10x real time. The note gives the pilots' median cycle: the
  pilots' CPU per simulated second (8 x 100 cycles) is what bounds this on a small machine.
- ``swarm_shipped``: the shipped ``swarm-triangle`` in full; its verdict, formation error per
  follower, closest approach and share of packets lost in the notes.
"""

from __future__ import annotations

import re
import socket
import tempfile
import time
from pathlib import Path

import numpy as np

from benchmarks.harness import Measurement, summarise

ROOT = Path(__file__).resolve().parents[1]
SWARM = ROOT / "configs" / "scenarios" / "swarm-triangle.toml"
STEPS = 2000


def _sink() -> socket.socket:
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.setblocking(False)
    return sock


def _drain(sock: socket.socket) -> None:
    for _ in range(10_000):
        try:
            sock.recv(65535)
        except BlockingIOError:
            return


def swarm_plant_step() -> list[Measurement]:
    from drivers.mavlink.hil import ActuatorChannels
    from drivers.sim import Simulator
    from drivers.swarm.position_report import position_report
    from drivers.swarm.sim import SwarmSimulator
    from drivers.mavlink.hil import Origin
    from sitl.swarm import load_swarm
    from sitl.vehicle_sim import warm_up

    swarm = load_swarm(SWARM, count=8)
    warm_up(swarm.vehicles[0].scenario)
    sinks = [_sink() for _ in swarm.vehicles]
    plant = SwarmSimulator(swarm, [f"udpout:127.0.0.1:{s.getsockname()[1]}" for s in sinks])
    single_sink = _sink()
    single = Simulator(swarm.vehicles[0].scenario, f"udpout:127.0.0.1:{single_sink.getsockname()[1]}")
    origin = Origin(*swarm.vehicles[0].scenario.origin)
    layout = single.vehicle.layout
    hover = ActuatorChannels.from_layout(layout).neutral_pwm_us.copy()
    report_bytes = [bytes(position_report(0.0, v.scenario.initial_eta, np.zeros(6), origin).pack(sim.link.mav)) for v, sim in zip(swarm.vehicles, plant.sims)]

    def swarm_step() -> list[float]:
        """One swarm step; each vehicle's cost (µs) with its share of the channel's. Timed per
        vehicle, as the single vehicle's step is: on a loaded machine a long timed block
        catches more of the other processes' time slices than a short one."""
        clock = time.perf_counter_ns
        sims = plant.sims
        start = clock()
        t = sims[0].vehicle.t
        for sim, packet in zip(sims, report_bytes):  # every pilot hands its modem a report every step: the most it can
            plant.channel.offer(sim.system_id, t, packet)
        plant.channel.transmit_until(t, np.array([s.vehicle.eta_ned[0:3] for s in sims]))
        arrived = plant.channel.arrived(t)
        shared = (clock() - start) / 1e3 / len(sims)
        out = []
        for i, sim in enumerate(sims):
            start = clock()
            sim.frame_with(arrived[i])
            sim._apply(hover, True)
            out.append((clock() - start) / 1e3 + shared)
        return out

    def single_step():
        single._frame()
        single._apply(hover, True)

    def timed(fn, n: int) -> list[float]:
        samples = []
        for k in range(n):
            start = time.perf_counter_ns()
            got = fn()
            if got is None:
                samples.append((time.perf_counter_ns() - start) / 1e3)
            else:
                samples.extend(got)
            if k % 100 == 0:
                for s in sinks + [single_sink]:
                    _drain(s)
        return samples

    timed(single_step, 50)
    timed(swarm_step, 50)
    single_us, swarm_us = [], []
    for _ in range(STEPS // 200):  # interleaved blocks: a shared machine's load drifts alike for both
        single_us += timed(single_step, 200)
        swarm_us += timed(swarm_step, 200 // len(plant.sims))
    for s in sinks + [single_sink]:
        s.close()
    plant.close()
    single.close()
    one = summarise("plant step, one vehicle (Simulator)", "µs", single_us, None, "sensors, frame, thrusters, RK4")
    ratio = float(np.median(swarm_us)) / one.median
    many = summarise("plant step per vehicle, swarm of 8", "µs", swarm_us, 2.0 * one.median,
                     f"{ratio:.2f}x the single vehicle's (goal <= 2x); relayed reports and the channel included")
    return [one, many]


def _fly(path: Path, out: Path):
    from drivers.swarm.run import run_swarm
    from sitl.swarm import load_swarm

    swarm = load_swarm(path)
    return swarm, run_swarm(str(path), swarm, "computed-torque", out, log=lambda *_: None)


def _pilot_median_us(run) -> str:
    medians = [float(m.group(1)) for text in run.outputs.values() for m in re.finditer(r"cycles, median ([0-9.]+) us", text)]
    return f"pilot cycle median {np.median(medians):.0f} µs" if medians else "pilot cycle not reported"


def swarm_lockstep() -> list[Measurement]:
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "swarm-8.toml"
        path.write_text(f'extends = "{SWARM}"\nname = "swarm-v8"\ncount = 8\nduration_s = 20.0\n[formation]\ntransient_s = 10.0\n')
        swarm, run = _fly(path, Path(tmp) / "out")
        per_s = run.stepping_wall_s / swarm.duration_s
        note = f"{1.0 / per_s:.2f}x real time (goal >= 10x); {_pilot_median_us(run)}; 8 pilots + plant on this machine's cores"
        return [summarise("swarm lockstep 8 vehicles 100 Hz", "s/s", [per_s], 0.1, note)]


def swarm_shipped() -> list[Measurement]:
    from sitl.swarm_report import channel_summary, formation_errors, min_separation, swarm_verdict

    with tempfile.TemporaryDirectory() as tmp:
        swarm, run = _fly(SWARM, Path(tmp) / "out")
        verdict = swarm_verdict(swarm, run.results)
        sep = min_separation(swarm, run.results)
        lost = channel_summary(run.out_dir / "acoustic.npz").lost_share
        per_s = run.stepping_wall_s / swarm.duration_s
        rows = [summarise("swarm-triangle 3 vehicles, lockstep", "s/s", [per_s], None,
                          f"{1.0 / per_s:.2f}x real time; {verdict.line}; closest {sep.min_m:.2f} m (bound {swarm.separation_min_m:g}); "
                          f"{lost:.1%} of packets not heard")]
        for e in formation_errors(swarm, run.results):
            rows.append(summarise(f"swarm-triangle follower {e.system_id} formation error", "m", [e.rms_after_transient_m], swarm.error_max_m,
                                  f"RMS after {swarm.transient_s:g} s (whole flight {e.rms_m:.3f} m, max after {e.max_after_transient_m:.3f} m)"))
        return rows


STAGES = [swarm_plant_step, swarm_lockstep, swarm_shipped]
