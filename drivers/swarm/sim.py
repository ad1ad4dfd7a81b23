"""The plant of a swarm: every vehicle of a swarm scenario in one process, each on its own
HIL link as its own MAVLink system, with the acoustic channel between them.

Each vehicle is the single-vehicle simulation (:class:`~drivers.sim.Simulator`: plant,
thrusters, sensors with the vehicle's own seed, the lockstep frame), speaking as its system
id. Per step k, in lockstep:

1. the channel transmits what is due by t_k (:class:`~sitl.acoustic.AcousticChannel`, with
   the vehicles' true positions at t_k), and hands each vehicle the reports that have
   arrived by t_k;
2. every vehicle's frame goes out: those reports (the senders' packets, as their modems
   relayed them) in a datagram of their own first, then the vehicle's own sensor frame
   closed by ``HIL_SENSOR`` (one socket to one socket on loopback: they arrive in order);
3. the simulator waits until every pilot has answered its frame (re-sending the frame to a
   pilot whose answer is late), taking the ``GLOBAL_POSITION_INT`` each pilot hands its
   modem on the way;
4. every vehicle steps under its commands.

So a swarm run is a deterministic function of its configuration, as a single run is. The
truth of each vehicle goes to ``truth-N.npz``; the channel's record (what was offered,
delivered, lost, out of range or cut, per pair) to ``acoustic.npz``.

``python -m drivers.swarm.sim SWARM --hil udpout:...:P1 udpout:...:P2 ...`` runs it.
"""

from __future__ import annotations

import select
import sys
import time
from pathlib import Path

import numpy as np

from drivers.mavlink.hil import LOCKSTEP_FLAG, actuator_command
from drivers.sim import SimError, Simulator
from sitl.acoustic import AcousticChannel
from sitl.swarm import Swarm


class SwarmVehicleSim(Simulator):
    """One vehicle's simulation as system ``system_id``; its frames can carry packets that
    arrived over the acoustic channel."""

    def __init__(self, scenario, endpoint: str, system_id: int, **kwargs):
        super().__init__(scenario, endpoint, **kwargs)
        self.system_id = system_id
        self.link.mav.srcSystem = system_id

    def frame_with(self, arrived: list[bytes]) -> tuple[int, bytes | None]:
        """Send what arrived over the acoustic channel (one datagram, the senders' packets as
        their modems relayed them), then the vehicle's frame at its present time; the frame's
        time (µs) and datagram (what a resend repeats: the reports went once, as a modem's do)."""
        if arrived:
            self.link.send_bytes(b"".join(arrived))
        return self._frame()


class SwarmSimulator:
    """All of ``swarm``'s vehicles; ``endpoints`` one HIL endpoint per vehicle, in order."""

    def __init__(self, swarm: Swarm, endpoints: list[str], *, truth_rate_hz: float = 10.0):
        if len(endpoints) != len(swarm.vehicles):
            raise SimError(f"{len(endpoints)} HIL endpoints for the {len(swarm.vehicles)} vehicles of {swarm.name}")
        self.swarm = swarm
        self.sims = [SwarmVehicleSim(v.scenario, e, v.system_id, truth_rate_hz=truth_rate_hz) for v, e in zip(swarm.vehicles, endpoints)]
        self.channel = AcousticChannel(swarm.channel, swarm.system_ids)
        self.reports_offered = 0

    def _take(self, i: int, msgs, frame_usec: int):
        """Messages from pilot ``i``: its report to the modem is offered to the channel; the
        command answering ``frame_usec``, if among them."""
        sim = self.sims[i]
        command = None
        for msg in msgs:
            kind = msg.get_type()
            if kind == "GLOBAL_POSITION_INT" and msg.get_srcSystem() == sim.system_id:
                self.channel.offer(sim.system_id, msg.time_boot_ms / 1e3, bytes(msg.get_msgbuf()))
                self.reports_offered += 1
            elif kind == "HIL_ACTUATOR_CONTROLS":
                if msg.time_usec != frame_usec or not msg.flags & LOCKSTEP_FLAG:
                    sim.counters.stale_commands += 1
                    continue
                command = actuator_command(msg)
        return command

    def run_lockstep(self, *, reply_timeout_s: float = 10.0, resend_s: float = 0.25, spin_s: float = 0.002) -> float:
        """Fly the swarm's duration; the stepping's wall time (s)."""
        sims = self.sims
        n = len(sims)
        steps = self.swarm.steps
        socks = [s.link.sock for s in sims]
        started = time.perf_counter()
        for _ in range(steps + 1):
            t = sims[0].vehicle.t
            positions = np.array([s.vehicle.eta_ned[0:3] for s in sims])
            self.channel.transmit_until(t, positions)
            arrived = self.channel.arrived(t)
            frames = [s.frame_with(arrived[i]) for i, s in enumerate(sims)]
            commands = [None] * n
            waiting = set(range(n))
            silent_since = [time.monotonic()] * n
            resent_at = [time.monotonic()] * n
            spin_until = time.perf_counter() + spin_s
            while waiting:
                got_any = False
                for i in list(waiting):
                    msgs = sims[i].link.recv(0.0)
                    if msgs:
                        got_any = True
                        command = self._take(i, msgs, frames[i][0])
                        if command is not None:
                            commands[i] = command
                            waiting.discard(i)
                if not waiting or got_any or time.perf_counter() < spin_until:
                    continue
                ready, _, _ = select.select([socks[i] for i in waiting], [], [], 0.01)
                if ready:
                    continue
                now = time.monotonic()
                for i in waiting:
                    if now - silent_since[i] > reply_timeout_s:
                        raise SimError(f"vehicle {sims[i].system_id}: no HIL_ACTUATOR_CONTROLS for the frame at t = {frames[i][0] / 1e6:.3f} s "
                                       f"in {reply_timeout_s:g} s")
                    if now - resent_at[i] >= resend_s and frames[i][1] is not None:
                        sims[i].link.send_bytes(frames[i][1])
                        sims[i].counters.resent += 1
                        resent_at[i] = now
            for sim, command in zip(sims, commands):
                sim.counters.commands += 1
                sim._apply(sim._pwm(command), command.armed)
        return time.perf_counter() - started

    def save(self, out_dir: Path, wall_s: float) -> None:
        for sim in self.sims:
            sim.save_truth(out_dir / f"truth-{sim.system_id}.npz", wall_s=wall_s)
        ch = self.channel
        pairs = sorted(ch.pairs)
        deliveries = np.array(ch.deliveries, dtype=np.float64).reshape(-1, 4)
        np.savez_compressed(
            out_dir / "acoustic.npz",
            counters=np.array([getattr(ch.counters, k) for k in ("transmissions", "offered", "delivered", "lost", "out_of_range", "cut")]),
            counter_names=np.array(["transmissions", "offered", "delivered", "lost", "out_of_range", "cut"]),
            pairs=np.array(pairs, dtype=np.int64).reshape(-1, 2),
            pair_counts=np.array([ch.pairs[p] for p in pairs], dtype=np.int64).reshape(-1, 2),
            deliveries=deliveries,  # arrival t, sender, receiver, frame t
            reports_offered=self.reports_offered,
        )

    def close(self) -> None:
        for sim in self.sims:
            sim.close()


def main(argv=None) -> int:
    from drivers.cli import _Parser, _config, _endpoint
    from drivers.sim import check_hil_scenario
    from sitl.swarm import load_swarm
    from sitl.vehicle_sim import warm_up

    p = _Parser(prog="python -m drivers.swarm.sim", description="The plant of a swarm scenario: every vehicle on its own HIL link, the acoustic channel between them.")
    p.add_argument("swarm", type=_config("scenarios"))
    p.add_argument("--count", type=int)
    p.add_argument("--hil", type=_endpoint, nargs="+", required=True, help="one HIL endpoint per vehicle, in system id order")
    p.add_argument("--out", required=True, help="folder for truth-N.npz and acoustic.npz")
    p.add_argument("--wait-start", action="store_true")
    p.add_argument("--reply-timeout", type=float, default=10.0)
    args = p.parse_args(argv)
    swarm = load_swarm(args.swarm, count=args.count)
    for v in swarm.vehicles:
        check_hil_scenario(v.scenario)
    warm_up(swarm.vehicles[0].scenario)
    sim = SwarmSimulator(swarm, list(args.hil))
    print(f"swarm sim: {swarm.name}, {len(sim.sims)} vehicles, lockstep; ready", flush=True)
    if args.wait_start and not sys.stdin.readline():
        print("swarm sim: standard input closed before the start: not started", flush=True)
        sim.close()
        return 1
    out = Path(args.out)
    wall = float("nan")
    try:
        wall = sim.run_lockstep(reply_timeout_s=args.reply_timeout)
    finally:
        sim.save(out, wall)
        sim.close()
    simulated = swarm.steps * swarm.step_s
    c = sim.channel.counters
    print(f"swarm sim: {swarm.steps} steps ({simulated:g} s) x {len(sim.sims)} vehicles in {wall:.2f} s wall: {simulated / wall:.1f}x real time; "
          f"acoustic {c.as_dict()}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
