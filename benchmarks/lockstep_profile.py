"""Where one lockstep step's wall time goes, in both processes of a real two-process run on
loopback (``auvbridge sim`` and ``auvbridge pilot``, started by ``auvbridge run``'s
machinery), and the floor under it: the loopback round trip between two processes, timed
on its own in the same run.

Both processes are started with :data:`drivers.mavlink.link.PROFILE_ENV` set, so each
times its loop with a :class:`~drivers.mavlink.link.StepProfile` (laps of
``time.perf_counter``: the stages add up to the loop's wall time) and writes it at exit.
Each row is a stage's mean wall µs per step and its share of that process's step, and in
its note the CPU µs the process spent in it (``time.thread_time``): wall less CPU is time
off the CPU, asleep or, on a busy machine, preempted. The waits ("wait": polling and
sleeping until the other process answers) are where one process's step holds the other's
work and the round trip.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from benchmarks.harness import Measurement, summarise

RATE_HZ = 100
DURATION_S = 20.0

#: the order rows are printed in, per process (stages not listed follow, by size)
ORDER = {
    "sim": ("sensors", "plant", "encode", "send", "wait", "recv", "decode", "record", "CAN sensors", "CAN commands", "CAN telemetry"),
    "pilot": ("loop", "housekeeping", "wait", "recv", "decode", "record", "cycle", "encode", "send", "accounting", "telemetry", "ground station",
              "CAN", "CAN commands"),
}

#: an echo peer for the round-trip floor: answers every datagram with a short one, waiting
#: as the lockstep processes wait (SpinPolicy, then select)
_ECHO = """
import socket, sys, select
from drivers.mavlink.link import SpinPolicy
sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
sock.bind(("127.0.0.1", 0))
sock.setblocking(False)
print(sock.getsockname()[1], flush=True)
poller = select.poll()
poller.register(sock, select.POLLIN)
reply = bytes(60)
import time
spin = SpinPolicy()
clock = time.perf_counter
while True:
    started = clock()
    window = spin.window()
    deadline = started + window
    while not poller.poll(0) and clock() < deadline:
        pass
    if not poller.poll(0) and not poller.poll(2000):
        break
    data, sender = sock.recvfrom(65535)
    spin.waited(clock() - started)
    if data == b"stop":
        break
    sock.sendto(reply, sender)
"""


def round_trip_floor(n: int = 3000) -> list[Measurement]:
    """One datagram of a frame's size out, a short one back, between two processes on
    loopback, each waiting as the lockstep ones do: the least a lockstep step can cost."""
    import select
    import socket

    from drivers.mavlink.link import SpinPolicy

    root = Path(__file__).resolve().parents[1]
    echo = subprocess.Popen([sys.executable, "-c", _ECHO], stdout=subprocess.PIPE, text=True, cwd=root)
    try:
        port = int(echo.stdout.readline())
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.bind(("127.0.0.1", 0))
        sock.setblocking(False)
        poller = select.poll()
        poller.register(sock, select.POLLIN)
        frame = bytes(300)
        samples = []
        spin = SpinPolicy()
        clock = time.perf_counter
        for _ in range(n + 200):
            started = clock()
            sock.sendto(frame, ("127.0.0.1", port))
            deadline = started + spin.window()
            while not poller.poll(0) and clock() < deadline:
                pass
            if not poller.poll(0) and not poller.poll(2000):
                raise RuntimeError("the echo process did not answer in 2 s")
            sock.recvfrom(65535)
            spin.waited(clock() - started)
            samples.append((clock() - started) * 1e6)
        sock.sendto(b"stop", ("127.0.0.1", port))
        sock.close()
    finally:
        try:
            echo.wait(timeout=5)
        except subprocess.TimeoutExpired:
            echo.kill()
            echo.wait()
    return [summarise("loopback round trip, two processes (floor)", "µs", samples[200:], None,
                      "300 B out, 60 B back; the same poll-then-sleep waits as lockstep")]


def _profiles(folder: Path) -> dict[str, dict]:
    out = {}
    for path in folder.glob("*.json"):
        data = json.loads(path.read_text())
        out[data["process"]] = data
    return out


def profile_rows(profiles: dict[str, dict], label: str, rate_hz: float = RATE_HZ) -> list[Measurement]:
    rows = []
    for process in ("sim", "pilot"):
        data = profiles.get(process)
        if not data or not data["steps"]:
            continue
        steps = data["steps"]
        seconds, cpu = data["seconds"], data["cpu_seconds"]
        total_us = sum(seconds.values()) / steps * 1e6
        cpu_us = sum(cpu.values()) / steps * 1e6
        rows.append(Measurement(f"{label} {process}: whole step", "µs", total_us, total_us, None, steps,
                                f"mean over {steps} steps = {1e6 / total_us / rate_hz:.1f}x real time at {rate_hz:g} Hz; "
                                f"on the CPU {cpu_us:.0f} µs ({cpu_us / total_us:.0%})"))
        known = ORDER[process]
        stages = [s for s in known if s in seconds] + sorted((s for s in seconds if s not in known), key=lambda s: -seconds[s])
        for stage in stages:
            us = seconds[stage] / steps * 1e6
            stage_cpu_us = cpu.get(stage, 0.0) / steps * 1e6
            rows.append(Measurement(f"  {process}: {stage}", "µs", us, us, None, steps,
                                    f"{us / total_us:.1%} of the step; CPU {stage_cpu_us:.1f} µs ({stage_cpu_us / cpu_us:.1%} of the "
                                    f"step's CPU); {data['laps'][stage] / steps:.2f} laps per step"))
    return rows


def profiled_lockstep(rate_hz: int = RATE_HZ, duration_s: float = DURATION_S, *, links: str | None = None,
                      label: str | None = None) -> tuple[list[Measurement], dict[str, dict], float]:
    """One profiled two-process lockstep run: its rows, the raw profiles and the run's wall
    seconds per simulated second (the simulator's stepping)."""
    from benchmarks.sitl_mavlink import lockstep_scenario
    from drivers.mavlink.link import PROFILE_ENV
    from drivers.run import run_two_process
    from sitl.scenario import load_scenario

    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp) / "profile"
        folder.mkdir()
        path = lockstep_scenario(Path(tmp), rate_hz, duration_s)
        scenario = load_scenario(path)
        if links == "can":
            from benchmarks.can import links_file

            links = str(links_file(Path(tmp)))
        before = os.environ.get(PROFILE_ENV)
        os.environ[PROFILE_ENV] = str(folder)
        try:
            run = run_two_process(str(path), scenario, "computed-torque", Path(tmp) / "run", log=lambda *_: None, links=links)
        finally:
            if before is None:
                os.environ.pop(PROFILE_ENV, None)
            else:
                os.environ[PROFILE_ENV] = before
        profiles = _profiles(folder)
    return profile_rows(profiles, label or f"profile {rate_hz} Hz", rate_hz), profiles, run.result.wall_s / duration_s


def lockstep_profile() -> list[Measurement]:
    """The floor, then the profile of a MAVLink lockstep run and of one with its thrusters
    on DroneCAN (``links="can"``: ``configs/links/sitl-can.toml`` on a port of its own)."""
    rows = round_trip_floor()
    for links, label in ((None, f"profile {RATE_HZ} Hz"), ("can", f"profile CAN {RATE_HZ} Hz")):
        profiled, _, wall_per_s = profiled_lockstep(RATE_HZ, DURATION_S if links is None else DURATION_S / 2, links=links, label=label)
        rows += profiled
        rows.append(Measurement(f"{label}: wall per simulated s", "s/s", wall_per_s, wall_per_s, None, 1,
                                f"{1.0 / wall_per_s:.1f}x real time with the profile on"))
    return rows


STAGES = [lockstep_profile]

if __name__ == "__main__":
    from benchmarks.harness import table

    print(table(lockstep_profile()))
