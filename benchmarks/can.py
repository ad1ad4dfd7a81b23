"""The CAN benchmarks: DroneCAN encode/decode of one RawCommand (8 ESCs: a three-frame
transfer), the CAN round trip (the pilot's RawCommand out, an ESC's esc.Status back) on
python-can buses: ``virtual`` (in-process) and ``udp_multicast`` (host-local sockets), and
the two-process lockstep SITL with its thrusters on DroneCAN (``udp_multicast``) at 100 Hz:
goal >= 30x real time, reported as wall seconds per simulated second (goal 1/30)."""

from __future__ import annotations

import socket
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from benchmarks.harness import Measurement, measure, summarise


def _port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def codec() -> list[Measurement]:
    from drivers.can.dronecan_codec import DroneCanNode, esc_status, raw_command

    pilot, esc = DroneCanNode(10), DroneCanNode(20)
    raw = np.array([1200, -800, 3000, -3000, 50, -50, 8191, -8191])
    frames = pilot.encode(raw_command(raw))

    def decode():
        for f in frames:
            got = esc.decode(f)
        return got

    status = esc_status(3, rpm=2500, voltage_v=16.0, current_a=8.2, temperature_k=300.0, power_pct=40)
    return [
        measure("DroneCAN RawCommand x8: build + encode", lambda: pilot.encode(raw_command(raw)), calls=3000, note=f"{len(frames)} frames"),
        measure("DroneCAN RawCommand x8: reassemble + decode", decode, calls=3000),
        measure("DroneCAN esc.Status: encode", lambda: esc.encode(status), calls=3000),
    ]


def round_trip() -> list[Measurement]:
    from drivers.can.bus import CanConfig, CanLink
    from drivers.can.dronecan_codec import ESC_STATUS, RAW_COMMAND, DroneCanNode, esc_status, raw_command

    rows = []
    for interface in ("virtual", "udp_multicast"):
        if interface == "virtual":
            a_cfg = b_cfg = CanConfig(interface="virtual", channel=f"bench-{time.monotonic_ns()}")
        else:
            port = _port()
            a_cfg = b_cfg = CanConfig(interface="udp_multicast", channel="239.74.163.2", port=port, hop_limit=0)
        a, b = CanLink(a_cfg), CanLink(b_cfg)
        pilot, esc = DroneCanNode(10), DroneCanNode(20)
        raw = np.arange(8) * 500 - 2000
        samples = []
        for _ in range(600):
            start = time.perf_counter()
            a.send(pilot.encode(raw_command(raw)))
            got = None
            while got is None or got.type_name != RAW_COMMAND:
                for frame in b.recv(0.5):
                    got = esc.decode(frame) or got
            b.send(esc.encode(esc_status(0, rpm=int(got.payload.cmd[0]), voltage_v=16.0, current_a=1.0, temperature_k=300.0, power_pct=10)))
            back = None
            while back is None or back.type_name != ESC_STATUS:
                for frame in a.recv(0.5):
                    back = pilot.decode(frame) or back
            samples.append((time.perf_counter() - start) * 1e6)
        a.close()
        b.close()
        rows.append(summarise(f"CAN round trip, {interface}", "µs", samples[50:], None, "RawCommand x8 out, esc.Status back, encode and decode included"))
    return rows


def links_file(folder: Path) -> Path:
    """The SITL's CAN links (``configs/links/sitl-can.toml``) on a bus port of their own."""
    from autopilot.configfiles import PROJECT_CONFIGS

    text = (PROJECT_CONFIGS / "links" / "sitl-can.toml").read_text()
    path = Path(folder) / "links-can.toml"
    path.write_text(text.replace("port = 43113", f"port = {_port()}"))
    return path


def lockstep_can(rate_hz: int = 100, duration_s: float = 15.0, runs: int = 3) -> list[Measurement]:
    from benchmarks.sitl_mavlink import lockstep_scenario
    from drivers.run import run_two_process
    from sitl.scenario import load_scenario

    goal_x = 30.0
    walls = []
    with tempfile.TemporaryDirectory() as tmp:
        path = lockstep_scenario(Path(tmp), rate_hz, duration_s)
        scenario = load_scenario(path)
        links = links_file(Path(tmp))
        for i in range(runs):
            run = run_two_process(str(path), scenario, "computed-torque", Path(tmp) / f"can-{i}", log=lambda *_: None, links=str(links))
            walls.append(run.result.wall_s / duration_s)
    m = summarise(f"lockstep, CAN thrusters, {rate_hz} Hz", "s/s", walls, 1.0 / goal_x)
    return [replace(m, note=f"{1.0 / m.median:.1f}x real time (goal >= {goal_x:g}x); RawCommand on udp_multicast; {runs} runs")]


STAGES = [codec, round_trip, lockstep_can]
