"""``auvbridge run`` on a swarm scenario: one plant process for every vehicle, one pilot
process per vehicle (each its own MAVLink system, 1..N, on its own HIL link), one
ground-station endpoint (:class:`~drivers.swarm.router.Router`) where every vehicle appears,
and the scripted ground station flying them all through it.

1. The router starts (a thread of this process); each pilot starts with its GCS link
   ``udpout`` to its vehicle-side port, its HIL link ``udpin`` on a free port.
2. The ground station (``ScriptedGcs`` of :mod:`drivers.run`, on a port the router sends
   to) waits for every vehicle's heartbeat, uploads the leader's mission to system 1 (the
   leader), then sets AUTO and arms each vehicle in turn, each addressed by its system id and
   confirmed by its ``COMMAND_ACK``.
3. The swarm's plant (:mod:`drivers.swarm.sim`) starts and flies in lockstep; when it has
   finished, the ground station disarms every vehicle and the pilots are stopped.
4. Each vehicle's records become its :class:`~sitl.runner.RunResult`; with the channel's
   record they make the report (:mod:`sitl.swarm_report`).

``OUT/N/`` holds vehicle N's pilot record, flight record (for :mod:`drivers.swarm.replay`),
parameters and tlogs; ``OUT/truth-N.npz`` and ``OUT/acoustic.npz`` the plant's.
"""

from __future__ import annotations

import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from autopilot.loop import Mode
from drivers.mavlink.protocol import dialect
from drivers.run import COMPILE_WAIT_S, RunError, ScriptedGcs, _start, _wait_ready, free_udp_port, result_from_records, upload_mission
from drivers.swarm.router import Router
from sitl.runner import RunResult
from sitl.swarm import Swarm


def _python() -> list[str]:
    return [sys.executable, "-m"]


@dataclass
class SwarmRun:
    results: dict[int, RunResult]
    wall_s: float
    stepping_wall_s: float
    out_dir: Path
    texts: list[str]
    outputs: dict[str, str]
    router: dict[str, int]


def _clear(folder: Path) -> None:
    if not folder.is_dir():
        return
    for child in folder.iterdir():
        if child.is_dir():
            _clear(child)
            child.rmdir()
        else:
            child.unlink()


def start_pilots(swarm_arg: str, swarm: Swarm, law: str, out_dir: Path, router: Router, hil_ports: list[int], *,
                 lockstep: bool = True) -> list[subprocess.Popen]:
    """One pilot process per vehicle, in lockstep, its GCS link to its port on ``router``, its
    HIL link ``udpin`` on its port of ``hil_ports``, its records in ``out_dir/N/``."""
    pilots = []
    for v, hil_port, gcs_port in zip(swarm.vehicles, hil_ports, router.vehicle_ports):
        folder = out_dir / str(v.system_id)
        folder.mkdir(parents=True, exist_ok=True)
        cmd = _python() + [
            "drivers.swarm.pilot", swarm_arg, "--system-id", str(v.system_id), "--count", str(len(swarm.vehicles)), "--law", law,
            *(["--lockstep"] if lockstep else []), "--hil", f"udpin:127.0.0.1:{hil_port}", "--gcs", f"udpout:127.0.0.1:{gcs_port}",
            "--record", str(folder / "pilot.npz"), "--record-dir", str(folder / "record"), "--params", str(folder / "params.parm"),
        ]
        pilots.append(subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True))
    return pilots


def run_swarm(
    swarm_arg: str,
    swarm: Swarm,
    law: str,
    out_dir: Path,
    *,
    timeout_s: float = 900.0,
    log=print,
    clients: tuple[tuple[str, int], ...] = (),
    on_running: Callable[[dict], None] | None = None,
    before_start: Callable[[dict], None] | None = None,
) -> SwarmRun:
    """Fly ``law`` on every vehicle of ``swarm`` (which the processes load from ``swarm_arg``,
    as many vehicles as it has).
    ``clients``: more ground stations the router sends to from the start (``udpin``
    listeners); ``before_start`` is called with the addresses once every vehicle is armed and
    before the plant's first step, ``on_running`` once it steps."""
    n = len(swarm.vehicles)
    out_dir.mkdir(parents=True, exist_ok=True)
    _clear(out_dir)
    count_args = ["--count", str(n)]
    gcs = ScriptedGcs()
    router = Router(n, clients=((("127.0.0.1", gcs.port),) + tuple(clients))).start()
    pilots: list[subprocess.Popen] = []
    sim = None
    outputs: dict[str, str] = {}
    hil_ports = [free_udp_port() for _ in range(n)]
    started = time.perf_counter()
    try:
        pilots.extend(start_pilots(swarm_arg, swarm, law, out_dir, router, hil_ports))
        for v, pilot in zip(swarm.vehicles, pilots):
            try:
                gcs.wait_for("HEARTBEAT", COMPILE_WAIT_S, lambda m, sid=v.system_id: m.get_srcSystem() == sid and m.type == dialect.MAV_TYPE_SUBMARINE,
                             alive=lambda: all(p.poll() is None for p in pilots))
            except RunError as exc:
                dead = [p for p in pilots if p.poll() is not None]
                said = dead[0].communicate(timeout=10)[0][-2000:] if dead else ""
                raise RunError(f"vehicle {v.system_id}: {exc}; a pilot said:\n{said}") from None
        leader = swarm.leader
        gcs.target = leader.system_id
        # a lockstep vehicle's second can be a few wall milliseconds: hear the leader's clock often
        gcs.request_interval(dialect.MAVLINK_MSG_ID_ATTITUDE, 50.0)
        sim_cmd = _python() + ["drivers.swarm.sim", swarm_arg, *count_args, "--out", str(out_dir), "--wait-start",
                               "--hil", *[f"udpout:127.0.0.1:{p}" for p in hil_ports]]
        sim = subprocess.Popen(sim_cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        _wait_ready(sim, gcs, COMPILE_WAIT_S)
        upload_mission(gcs, leader.scenario)
        for v in swarm.vehicles:
            gcs.target = v.system_id
            if (result := gcs.set_mode(Mode.AUTO)) != dialect.MAV_RESULT_ACCEPTED:
                raise RunError(f"vehicle {v.system_id} refused AUTO (result {result}); it said: {gcs.texts[-3:]}")
            if (result := gcs.arm(True)) != dialect.MAV_RESULT_ACCEPTED:
                raise RunError(f"vehicle {v.system_id} refused to arm (result {result}); it said: {gcs.texts[-3:]}")
        gcs.target = leader.system_id
        addresses = {"gcs": ("127.0.0.1", router.gcs_port), "hil": [("127.0.0.1", p) for p in hil_ports], "sim_pid": sim.pid,
                     "pilot_pids": [p.pid for p in pilots], "vehicle_ms": lambda: gcs.vehicle_ms}
        if before_start is not None:
            before_start(addresses)
        _start(sim)
        log(f"run: {swarm.name}: {n} vehicles armed in AUTO ({law}); simulating {swarm.duration_s:g} s in lockstep")
        if on_running is not None:
            on_running(addresses)
        deadline = time.monotonic() + timeout_s
        while sim.poll() is None:
            if any(p.poll() is not None for p in pilots):
                raise RunError(f"a pilot exited early: {[p.returncode for p in pilots]}")
            if time.monotonic() > deadline:
                raise RunError(f"the swarm's simulation took longer than {timeout_s:g} s")
            gcs.pump(0.1)
        outputs["sim"] = sim.stdout.read()
        if sim.returncode != 0:
            raise RunError(f"the swarm's simulator failed ({sim.returncode}):\n{outputs['sim'][-3000:]}")
        for v in swarm.vehicles:
            gcs.target = v.system_id
            gcs.arm(False)
        for p in pilots:
            p.terminate()
        for v, p in zip(swarm.vehicles, pilots):
            outputs[f"pilot {v.system_id}"] = p.communicate(timeout=60)[0]
            if p.returncode != 0:
                raise RunError(f"pilot {v.system_id} failed ({p.returncode}):\n{outputs[f'pilot {v.system_id}'][-3000:]}")
    finally:
        for proc in [sim] + pilots:
            if proc is not None and proc.poll() is None:
                proc.kill()
                proc.wait()
        gcs.close()
        router_counters = router.counters.as_dict()
        router.close()
    stepping = float(np.load(out_dir / f"truth-{swarm.leader.system_id}.npz")["wall_s"])
    results = {}
    for v in swarm.vehicles:
        results[v.system_id] = result_from_records(v.scenario, law, out_dir / f"truth-{v.system_id}.npz", out_dir / str(v.system_id) / "pilot.npz",
                                                   wall_s=stepping, mission_flown=v.role == "leader")
    return SwarmRun(results, time.perf_counter() - started, stepping, out_dir, gcs.texts, outputs, router_counters)


def cmd_run_swarm(args) -> int:
    """``auvbridge run SWARM``: fly, report, the verdict; 1 when the flight failed."""
    from datetime import datetime, timezone

    from sitl.swarm import load_swarm
    from sitl.swarm_report import channel_summary, formation_errors, formation_table, min_separation, write_swarm_report

    swarm = load_swarm(args.scenario)
    if getattr(args, "laws", None):
        raise RunError("a swarm flies one law on every vehicle: give --law")
    law = args.law or swarm.leader.scenario.control.laws[0]
    out_dir = Path(args.out) if args.out else Path("out") / f"run-{swarm.name}-{datetime.now(timezone.utc):%Y%m%dT%H%M%SZ}"
    print(f"run: {swarm.name} ({len(swarm.vehicles)} vehicles, {swarm.duration_s:g} s, step {swarm.step_s:g} s), {law}, "
          f"one plant and {len(swarm.vehicles)} pilots over UDP MAVLink in lockstep", flush=True)
    clients = []
    for endpoint in getattr(args, "gcs_client", None) or ():
        from drivers.mavlink.link import parse_endpoint

        _, host, port = parse_endpoint(endpoint)
        clients.append((host, port))
    run = run_swarm(args.scenario, swarm, law, out_dir, clients=tuple(clients))
    files = write_swarm_report(swarm, law, run.results, out_dir / "acoustic.npz", out_dir)
    from sitl.swarm_report import swarm_verdict

    verdict = swarm_verdict(swarm, run.results)
    print(verdict.line)
    print("\n".join(formation_table(formation_errors(swarm, run.results))))
    sep = min_separation(swarm, run.results)
    channel = channel_summary(out_dir / "acoustic.npz")
    print(f"closest approach {sep.min_m:.2f} m (vehicles {sep.pair[0]} and {sep.pair[1]} at {sep.t:.1f} s; bound {swarm.separation_min_m:g} m); "
          f"acoustic: {channel.lost_share:.1%} of {channel.offered} packets not heard")
    print(f"simulated {swarm.duration_s:g} s x {len(swarm.vehicles)} vehicles in {run.stepping_wall_s:.2f} s wall "
          f"({swarm.duration_s / run.stepping_wall_s:.1f}x real time)")
    print(f"report: {files['report_md']}")
    if not verdict.ok:
        print(f"run: FAILED (see {files['report_md']})", file=sys.stderr)
        return 1
    return 0
