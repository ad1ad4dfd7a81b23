"""A swarm vehicle's pilot: :class:`~drivers.pilot.Pilot` as MAVLink system ``system_id``,
with the acoustic modem on its HIL link and, on a follower, the formation.

- **Its own reports out.** Every ``report_period_s`` of control time, just before the
  cycle's ``HIL_ACTUATOR_CONTROLS``, the pilot hands its modem (the simulator, which carries
  the channel) its navigation estimate as ``GLOBAL_POSITION_INT``
  (:mod:`drivers.swarm.position_report`). The modem broadcasts the newest it holds in its
  time slot.
- **The others' reports in.** What the channel delivers comes in the sensor frame, before
  its ``HIL_SENSOR`` tick: a ``GLOBAL_POSITION_INT`` from another system id. A follower
  takes the leader's into its :class:`~autopilot.formation.FormationReference`; the others
  are counted. The pilot never sees a report the channel dropped.
- **The formation.** A follower flies AUTO on the configured trajectory (``AUTO_TRAJ`` 1),
  and its trajectory is the formation reference, advanced to every frame's time before the
  cycle; what it announces (holding, rejoining) goes out as ``STATUSTEXT`` with the cycle.

``python -m drivers.swarm.pilot SWARM --system-id N`` runs one (what ``auvbridge run`` starts
for each vehicle of a swarm).
"""

from __future__ import annotations

import argparse
import sys
from collections import Counter

import numpy as np

from autopilot.formation import FormationReference, FormationSpec
from autopilot.modes import AUTO_CONFIGURED
from drivers.pilot import Pilot, install_signal_handlers
from drivers.swarm.position_report import position_report, report_from

#: how often a pilot hands its modem a fresh report (s of control time)
REPORT_PERIOD_S = 0.1


class SwarmPilot(Pilot):
    """One vehicle of a swarm. ``formation``: a follower's slot (None: the leader);
    ``leader_id``: whose reports steer it."""

    def __init__(self, config, law, *, formation: FormationSpec | None = None, leader_id: int = 1,
                 report_period_s: float = REPORT_PERIOD_S, **kwargs):
        super().__init__(config, law, **kwargs)
        self.leader_id = leader_id
        self.report_period_s = report_period_s
        self._report_due = 0.0
        #: reports heard, by sender; reports from ourselves (a loop in the channel) are counted apart
        self.reports_heard: Counter = Counter()
        self.own_reports_heard = 0
        self.bad_reports = 0
        self.formation = FormationReference(formation) if formation is not None else None
        if self.formation is not None:
            self.autopilot.trajectory = self.formation
            self.autopilot.params.set("AUTO_TRAJ", AUTO_CONFIGURED)

    def on_hil_message(self, msg, now: float) -> bool:
        kind = msg.get_type()
        if kind == "GLOBAL_POSITION_INT":
            sender = msg.get_srcSystem()
            if sender == self.system_id:
                self.own_reports_heard += 1
                return False
            self.reports_heard[sender] += 1
            if self.formation is not None and sender == self.leader_id:
                report = report_from(msg, self.origin)
                if report is None:
                    self.bad_reports += 1
                else:
                    self.formation.heard(report)
            return False
        if self.formation is not None and kind == "HIL_SENSOR" and msg.time_usec > self.decoder.last_tick_usec:
            last = self.autopilot.last
            own = last.estimate.eta_ned if last is not None and last.estimate is not None else self.config.initial_eta
            for severity, text in self.formation.at(msg.time_usec / 1e6, own):
                self.autopilot.announce(severity, text)
        return super().on_hil_message(msg, now)

    #: the position report carries this period's estimate and goes out before the commands
    answer_first = False
    #: each HIL message is looked at (the leader's reports, the formation's clock)
    reads_frames_by_lane = False

    def _send_actuators(self, tick: float, pwm_us, armed: bool):
        if self._t_control >= self._report_due - 1e-9:
            last = self.autopilot.last
            if last is not None and last.estimate is not None:
                self._report_due = self._t_control + self.report_period_s
                self._send_hil(position_report(last.t, last.estimate.eta_ned, last.estimate.nu_body, self.origin))
        return super()._send_actuators(tick, pwm_us, armed)

    def counters(self) -> dict[str, dict[str, int]]:
        out = super().counters()
        out["swarm"] = {"reports_heard": sum(self.reports_heard.values()), "own_reports_heard": self.own_reports_heard, "bad_reports": self.bad_reports}
        if self.formation is not None:
            out["swarm"] |= {"leader_reports": self.formation.reports, "stale_leader_reports": self.formation.stale_reports}
        return out


def build_parser() -> argparse.ArgumentParser:
    from drivers.cli import _Parser, _config, _endpoint, _law, _system_id

    p = _Parser(prog="python -m drivers.swarm.pilot", description="One vehicle of a swarm scenario: its autopilot on its links, as its own MAVLink system.")
    p.add_argument("swarm", type=_config("scenarios"), help="swarm scenario name or path")
    p.add_argument("--system-id", type=_system_id, required=True, help="which vehicle (its system id, 1..N)")
    p.add_argument("--count", type=int, help="fly the first COUNT vehicles (default: the file's)")
    p.add_argument("--law", type=_law, help="control law (default: the scenario's first)")
    p.add_argument("--hil", type=_endpoint, required=True)
    p.add_argument("--gcs", type=_endpoint, required=True)
    p.add_argument("--lockstep", action="store_true")
    p.add_argument("--record", metavar="NPZ")
    p.add_argument("--record-dir", metavar="DIR")
    p.add_argument("--params", metavar="FILE")
    p.add_argument("--hil-tlog", metavar="FILE")
    p.add_argument("--gcs-tlog", metavar="FILE")
    return p


def main(argv=None) -> int:
    from sitl.swarm import load_swarm
    from sitl.vehicle_sim import initial_estimate

    args = build_parser().parse_args(argv)
    swarm = load_swarm(args.swarm, count=args.count)
    vehicle = swarm.vehicle(args.system_id)
    scenario = vehicle.scenario
    config = scenario.autopilot
    law = args.law or config.control.laws[0]
    meta = {"scenario": "", "swarm": swarm.source, "count": len(swarm.vehicles), "system_id": vehicle.system_id}
    pilot = SwarmPilot.open(
        config, law, hil=args.hil, gcs=args.gcs, hil_tlog=args.hil_tlog, gcs_tlog=args.gcs_tlog, record_dir=args.record_dir, meta=meta,
        x0=initial_estimate(scenario), lockstep=args.lockstep, params_path=args.params, keep_record=bool(args.record),
        system_id=vehicle.system_id, formation=swarm.formation(vehicle.system_id), leader_id=swarm.leader.system_id,
    )
    install_signal_handlers(pilot)
    print(f"pilot {vehicle.system_id}: {vehicle.role} of {swarm.name}, law {law}; HIL {args.hil}, GCS {args.gcs}; ready", flush=True)
    try:
        pilot.serve()
    finally:
        if args.record:
            pilot.save(args.record)
        counters = pilot.counters()
        pilot.close()
    cycles = np.asarray(pilot.cycle_s) * 1e6
    if cycles.size:
        print(f"pilot {vehicle.system_id}: {pilot.cycles} cycles, median {np.median(cycles):.1f} us")
    print(f"pilot {vehicle.system_id}: counters {counters}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
