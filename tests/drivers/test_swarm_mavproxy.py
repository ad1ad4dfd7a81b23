"""MAVProxy, a ground station we did not write, on the swarm's one ground-station endpoint:
it sees every vehicle (each its own system id) and commands vehicle 2 alone.

Three swarm pilots run as processes with their GCS links to the router; no plant is needed
(a vehicle heartbeats and answers parameters before its first sensor frame). MAVProxy
listens (``--master=udpin:``) where the router sends; a listener of ours is a second ground
station on the router, so what each vehicle says is read apart from MAVProxy's display."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from drivers.mavlink.link import UdpLink, dialect
from drivers.run import free_udp_port
from drivers.swarm.router import Router
from drivers.swarm.run import start_pilots
from sitl.swarm import load_swarm

ROOT = Path(__file__).resolve().parents[2]
PILOT_START_S = 300.0  # three pilots compiling at once on a busy machine (cached afterwards)


def _mavproxy() -> Path | None:
    beside = Path(sys.executable).parent / "mavproxy.py"
    if beside.exists():
        return beside
    found = shutil.which("mavproxy.py")
    return Path(found) if found else None


MAVPROXY = _mavproxy()
pytestmark = pytest.mark.skipif(MAVPROXY is None, reason="mavproxy.py is not installed (make test installs it)")


def _param_values(listener: UdpLink, into: dict, seconds: float) -> None:
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        for msg in listener.recv(0.05):
            if msg.get_type() == "PARAM_VALUE":
                name = msg.param_id.decode() if isinstance(msg.param_id, bytes) else msg.param_id
                into[(msg.get_srcSystem(), name.rstrip("\x00"))] = msg.param_value


def test_mavproxy_sees_every_vehicle_and_commands_vehicle_2_alone(tmp_path):
    swarm = load_swarm("swarm-triangle")
    mavproxy_port = free_udp_port()
    listener = UdpLink("udpin:127.0.0.1:0", system_id=254, component_id=190)
    router = Router(3, clients=(("127.0.0.1", mavproxy_port), listener.address)).start()
    pilots = start_pilots("swarm-triangle", swarm, "computed-torque", tmp_path, router, [free_udp_port() for _ in range(3)], lockstep=False)
    lines: list[str] = []
    mavproxy = None
    try:
        heard = set()
        deadline = time.monotonic() + PILOT_START_S
        while heard != {1, 2, 3} and time.monotonic() < deadline:
            assert all(p.poll() is None for p in pilots), "a pilot exited"
            heard |= {m.get_srcSystem() for m in listener.recv(0.2) if m.get_type() == "HEARTBEAT"}
        assert heard == {1, 2, 3}
        env = dict(os.environ, PYTHONPATH=str(ROOT), PYTHONUNBUFFERED="1", HOME=str(tmp_path))
        mavproxy = subprocess.Popen([sys.executable, str(MAVPROXY), f"--master=udpin:127.0.0.1:{mavproxy_port}"], cwd=tmp_path, env=env,
                                    stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, bufsize=1,
                                    start_new_session=True)
        reader = threading.Thread(target=lambda: lines.extend(iter(mavproxy.stdout.readline, "")), daemon=True)
        reader.start()

        def read_until(pattern: str, timeout_s: float, since: int = 0) -> bool:
            end = time.monotonic() + timeout_s
            while time.monotonic() < end:
                if any(pattern in line for line in list(lines)[since:]):
                    return True
                time.sleep(0.1)
            return False

        for sid in (1, 2, 3):
            assert read_until(f"Detected vehicle {sid}:1 on link 0", 60.0), "\n".join(lines[-30:])
        mavproxy.stdin.write("vehicle 2\n")
        mavproxy.stdin.flush()
        assert read_until("Set vehicle 2", 10.0)
        mark = len(lines)
        # MAVProxy sets a parameter it knows: it downloads vehicle 2's first
        assert read_until("Received", 90.0, since=mark), "\n".join(lines[-30:])
        mavproxy.stdin.write("param set WP_SPEED 0.8\n")
        mavproxy.stdin.flush()
        values: dict = {}
        end = time.monotonic() + 20.0
        while values.get((2, "WP_SPEED")) != pytest.approx(0.8) and time.monotonic() < end:
            _param_values(listener, values, 0.5)
        assert values.get((2, "WP_SPEED")) == pytest.approx(0.8)
        # the others still have their own: ask each (our listener is a ground station on the router too)
        for sid in (1, 3):
            listener.send(dialect.MAVLink_param_request_read_message(sid, 1, b"WP_SPEED", -1))
        end = time.monotonic() + 20.0
        while not all((sid, "WP_SPEED") in values for sid in (1, 3)) and time.monotonic() < end:
            _param_values(listener, values, 0.5)
        assert values[(1, "WP_SPEED")] == pytest.approx(0.5) and values[(3, "WP_SPEED")] == pytest.approx(0.5)
        assert router.counters.unroutable == 0
    finally:
        if mavproxy is not None:
            mavproxy.stdin.close()
            try:
                mavproxy.wait(timeout=5)
            except subprocess.TimeoutExpired:
                os.killpg(mavproxy.pid, 9)
                mavproxy.wait()
            (ROOT / "out").mkdir(exist_ok=True)
            (ROOT / "out" / "mavproxy-swarm-session.txt").write_text("".join(lines))
        for p in pilots:
            p.terminate()
        for p in pilots:
            try:
                p.wait(timeout=30)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
        router.close()
        listener.close()
