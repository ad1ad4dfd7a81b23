"""A swarm flown in one process: every vehicle's simulation and autopilot joined by function
calls, the acoustic channel between them. What campaigns fly (thousands of runs cannot each
start N + 1 processes); ``auvbridge run`` flies the same swarm as processes over MAVLink.

Per control period k at t_k, the order is the process run's:

1. the channel transmits what is due by t_k (true positions at t_k) and hands over what has
   arrived by then;
2. each follower hears the leader's reports that arrived, and its formation reference is
   advanced to t_k (announcing holds and rejoins);
3. each vehicle senses, its autopilot cycles, and every ``report_period_s`` it hands its
   modem its estimate (the report the channel sends at its next slot);
4. each vehicle's thrusters act and its plant steps.

The one difference from the process run: reports travel here as
:class:`~autopilot.formation.LeaderReport` objects, not as ``GLOBAL_POSITION_INT``, so they
are not rounded to the message's resolution (1 cm, 1 cm/s, 0.01 deg).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from autopilot.formation import FormationReference, LeaderReport
from autopilot.loop import Mode
from autopilot.modes import AUTO_CONFIGURED
from autopilot.model.kinematics import Rzyx
from sitl.acoustic import AcousticChannel, ChannelCounters
from sitl.runner import RunResult
from sitl.swarm import Swarm
from sitl.vehicle_sim import SimulatedVehicle, build_autopilot
from sitl.verdict import FlightLog, events_from_autopilot

#: how often a vehicle hands its modem a fresh report (s), as the swarm pilot does
REPORT_PERIOD_S = 0.1


@dataclass
class SwarmFlight:
    results: dict[int, RunResult]
    channel: ChannelCounters
    wall_s: float

    @property
    def lost_share(self) -> float:
        c = self.channel
        dropped = c.lost + c.out_of_range + c.cut
        done = dropped + c.delivered
        return dropped / done if done else 0.0


def _report(out) -> LeaderReport:
    est = out.estimate
    eta = est.eta_ned
    velocity = Rzyx(float(eta[3]), float(eta[4]), float(eta[5])) @ np.asarray(est.nu_body[0:3], dtype=np.float64)
    return LeaderReport(out.t, np.array(eta[0:3]), velocity, float(eta[5]))


def fly_swarm(swarm: Swarm, law: str) -> SwarmFlight:
    """Fly ``law`` on every vehicle of ``swarm``, armed in AUTO from the first period."""
    started = time.perf_counter()
    ids = swarm.system_ids
    vehicles = [SimulatedVehicle(v.scenario) for v in swarm.vehicles]
    autopilots = []
    formations: list[FormationReference | None] = []
    for v in swarm.vehicles:
        spec = swarm.formation(v.system_id)
        autopilot = build_autopilot(v.scenario, law, mode=None, armed=False)
        formation = None
        if spec is not None:
            formation = FormationReference(spec)
            autopilot.trajectory = formation
            autopilot.params.set("AUTO_TRAJ", AUTO_CONFIGURED)
        ok, why = autopilot.set_mode(Mode.AUTO)  # then armed, as the ground station does it
        if ok:
            ok, why = autopilot.arm()
        if not ok:
            raise ValueError(f"vehicle {v.system_id}: {why}")
        autopilots.append(autopilot)
        formations.append(formation)
    channel = AcousticChannel(swarm.channel, ids)
    leader = swarm.leader.system_id
    n = swarm.steps
    k_rows = n + 1
    rec = {sid: {key: np.empty((k_rows, 6)) for key in ("eta", "nu", "eta_d", "eta_dot_d", "tau", "applied")} for sid in ids}
    t_rec = np.empty(k_rows)
    armed = {sid: np.zeros(k_rows, dtype=bool) for sid in ids}
    report_due = [0.0] * len(ids)
    for k in range(k_rows):
        t = vehicles[0].t
        t_rec[k] = t
        channel.transmit_until(t, np.array([v.eta_ned[0:3] for v in vehicles]))
        arrived = channel.arrived(t)
        for i, (sid, vehicle, autopilot, formation) in enumerate(zip(ids, vehicles, autopilots, formations)):
            if formation is not None:
                for sender, report in arrived[i]:
                    if sender == leader:
                        formation.heard(report)
                last = autopilot.last
                own = last.estimate.eta_ned if last is not None and last.estimate is not None else vehicle.eta_ned
                for severity, text in formation.at(t, own):
                    autopilot.announce(severity, text)
            r = rec[sid]
            r["eta"][k], r["nu"][k] = vehicle.eta_ned, vehicle.nu_body
            autopilot.push(vehicle.sense(), t)
            out = autopilot.cycle(t)
            if t >= report_due[i] - 1e-9 and out.estimate is not None:
                report_due[i] = t + REPORT_PERIOD_S
                channel.offer(sid, t, (sid, _report(out)))
            r["eta_d"][k], r["eta_dot_d"][k], r["tau"][k] = out.reference.eta, out.reference.eta_dot, out.tau_body
            armed[sid][k] = out.armed
            wrench = vehicle.actuate(pwm_wire_us=out.commands.pwm_us)
            r["applied"][k] = wrench
            if k < n:
                vehicle.advance(wrench)
    results = {}
    for v, autopilot in zip(swarm.vehicles, autopilots):
        r = rec[v.system_id]
        results[v.system_id] = RunResult(
            scenario=v.scenario.name, law=law, gains={}, t=t_rec.copy(), eta_ned=r["eta"], nu_body=r["nu"], eta_d_ned=r["eta_d"],
            eta_dot_d_ned=r["eta_dot_d"], tau_body=r["tau"], tau_applied=r["applied"], actuators="thrusters",
            flight=FlightLog(armed[v.system_id], events_from_autopilot(autopilot.events), mission_total=len(autopilot.mission)),
        )
    return SwarmFlight(results, channel.counters, time.perf_counter() - started)
