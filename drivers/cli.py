"""The ``auvbridge`` command line.

Subcommands are thin: they load configs, call the library and print where the output
went. The CLI lives in ``drivers`` (the edge of the system) because it touches files,
the terminal and the wall clock, which the ``autopilot`` core never does.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time
from datetime import datetime, timezone
from pathlib import Path
from typing import Callable, Sequence

from autopilot import __version__
from autopilot.errors import AuvbridgeError

EPILOG = """\
examples:
  auvbridge compare seed-path1                 both laws on the seed's path 1, report in out/
  auvbridge compare configs/scenarios/seed-path2.toml --out /tmp/path2
  auvbridge compare bluerov2-heavy-path1 --actuators ideal   the same path without thruster limits
  auvbridge compare seed-path1 --estimation truth           the laws fed the true state
  auvbridge consistency seed-path1 --accel-psd 0.02 0.02 0.02 0 0 0.01
                                               NEES/NIS of the filter over 30 seeded runs
  auvbridge run seed-path1-t200 --out out/run  the MAVLink SITL: plant and autopilot as two
                                               processes on loopback, a scripted ground station
  auvbridge pilot --autopilot bluerov2-heavy --links companion-can
                                               a vehicle: the autopilot on its links, no scenario
  auvbridge pilot seed-path1-t200 --lockstep --gcs udpout:127.0.0.1:14550
                                               a scenario's autopilot for the SITL (a ground station on 14550)
  auvbridge sim seed-path1-t200 --realtime     the plant alone, paced to the wall clock
  auvbridge replay out/run/record --golden golden.npz
                                               replay the run above's flight record, compare with golden
                                               outputs (run writes OUT/record, OUT/LAW/record with several
                                               --laws; without --out, OUT is out/run-SCENARIO-UTC)
  auvbridge campaign seed-path1-model-error    500 runs on a local Dask cluster, report in out/
  auvbridge list                               the vehicles and scenarios shipped in configs/
  auvbridge show-vehicle bluerov2-heavy        a vehicle's validated parameters

Scenarios and vehicles are TOML files under configs/; a bare name is looked up there.
"""


# --------------------------------------------------------------------------------------
# arguments checked as they are parsed: a bad one is answered in one line, exit 2


class _Parser(argparse.ArgumentParser):
    """argparse with its errors on one line: the message and where to look, no usage block."""

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def _number(convert: Callable[[str], float], what: str, *, low: float | None = None, high: float | None = None,
            low_open: bool = False) -> Callable[[str], float]:
    """An argparse ``type``: ``convert(text)``, finite, in [low, high] (or (low, high] with
    ``low_open``); otherwise an error saying what is expected and what was given."""

    def parse(text: str):
        try:
            value = convert(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}") from None
        if not math.isfinite(value) or (low is not None and (value <= low if low_open else value < low)) or (high is not None and value > high):
            raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}")
        return value

    return parse


_seconds = _number(float, "a finite number of seconds > 0", low=0.0, low_open=True)
_rate_hz = _number(float, "a finite rate in Hz > 0", low=0.0, low_open=True)
_speed = _number(float, "a finite speed-up > 0 (simulated seconds per wall second)", low=0.0, low_open=True)
_psd = _number(float, "a finite number >= 0", low=0.0)
_count = _number(int, "a whole number >= 1", low=1)
_system_id = _number(int, "a MAVLink system id, a whole number in 1..255", low=1, high=255)
_link_id = _number(int, "a signing link id, a whole number in 0..255", low=0, high=255)


def _readable_file(text: str) -> str:
    """An existing file we may read, named in the error when it is not one."""
    path = Path(text)
    if path.is_dir():
        raise argparse.ArgumentTypeError(f"{text}: a folder, not a file")
    try:
        with path.open("rb"):
            pass
    except FileNotFoundError:
        raise argparse.ArgumentTypeError(f"{text}: no such file") from None
    except OSError as exc:
        raise argparse.ArgumentTypeError(f"{text}: cannot read it ({exc.strerror or exc})") from None
    return text


def _existing_path(text: str) -> str:
    """A file or a folder that is there (a flight record is either)."""
    if not Path(text).exists():
        raise argparse.ArgumentTypeError(f"{text}: no such file or folder")
    if not os.access(text, os.R_OK):
        raise argparse.ArgumentTypeError(f"{text}: cannot read it (permission denied)")
    return text


def _config(kind: str) -> Callable[[str], str]:
    """A config name (found in configs/KIND/) or a path to a readable file; the text is kept,
    since the command (and the processes ``run`` starts) load it by that text."""

    def parse(text: str) -> str:
        from autopilot.configfiles import resolve

        try:
            path = resolve(kind, text)
        except AuvbridgeError as exc:
            raise argparse.ArgumentTypeError(str(exc)) from None
        _readable_file(str(path))
        return text

    return parse


def _links_config(text: str) -> str:
    """A links config, loaded (it is small) so that a bad one is refused before anything starts."""
    from drivers.can.links import load_links

    try:
        load_links(text)
    except AuvbridgeError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    return text


def _law(text: str) -> str:
    from autopilot.control import LAWS

    if text not in LAWS:
        raise argparse.ArgumentTypeError(f"unknown control law {text!r}; known: {', '.join(LAWS)}")
    return text


def _endpoint(text: str) -> str:
    from drivers.mavlink.link import parse_endpoint

    try:
        _, host, port = parse_endpoint(text)
    except AuvbridgeError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    if not host:
        raise argparse.ArgumentTypeError(f"endpoint {text!r}: no host")
    if not 1 <= port <= 65535:  # the library takes 0 (any free port); on a command line nobody would learn which
        raise argparse.ArgumentTypeError(f"endpoint {text!r}: port must be in 1..65535")
    return text


def _signing_key(text: str) -> str:
    """A readable key file that :func:`~drivers.mavlink.signing.load_key` accepts."""
    from drivers.mavlink.signing import load_key

    _readable_file(text)
    try:
        load_key(text)
    except AuvbridgeError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    except UnicodeDecodeError:
        raise argparse.ArgumentTypeError(f"{text}: not a signing key (32 raw bytes, 64 hex digits, or a UTF-8 passphrase)") from None
    return text


def _tolerances(text: str) -> dict[str, float]:
    """A tolerances file, read: its ``{field: tolerance}``."""
    from drivers.replay import load_tolerances

    _readable_file(text)
    try:
        return load_tolerances(text)
    except AuvbridgeError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    except ValueError as exc:  # not UTF-8, not TOML
        raise argparse.ArgumentTypeError(f"{text}: not a TOML file of tolerances ({exc})") from None


def _existing_file_if_any(text: str) -> str:
    """A file that need not be there yet, but is not a folder (and is readable if it is there)."""
    return _readable_file(text) if Path(text).exists() else text


def _output_problem(option: str, text: str | None, *, folder: bool = False) -> str | None:
    """Why ``text`` cannot be written (a file whose folder is missing, a folder that is a
    file), or None. Checked after parsing, so a parser reading a deployment's command line
    (paths of another machine) still parses it."""
    if text is None:
        return None
    path = Path(text)
    if folder:
        return f"argument {option}: {text}: a file, not a folder" if path.exists() and not path.is_dir() else None
    if path.is_dir():
        return f"argument {option}: {text}: a folder, not a file"
    parent = path.parent
    if not parent.is_dir():
        return f"argument {option}: {text}: no folder {parent} to write it in"
    if not os.access(parent, os.W_OK):
        return f"argument {option}: {text}: cannot write in {parent}"
    return None


def _first(*problems: str | None) -> str | None:
    return next((p for p in problems if p), None)


def _check_compare(args: argparse.Namespace) -> str | None:
    return _output_problem("--out", args.out, folder=True)


def _check_consistency(args: argparse.Namespace) -> str | None:
    late = [t for t in args.times if t > args.duration]
    if late:
        return f"argument --times: {', '.join(f'{t:g}' for t in late)} s is after the end of a run (--duration {args.duration:g} s)"
    return None


def _check_sim(args: argparse.Namespace) -> str | None:
    if args.speed is not None and not args.realtime:
        return "argument --speed: only with --realtime (lockstep runs as fast as the pilot answers)"
    return _first(_output_problem("--truth", args.truth), _output_problem("--tlog", args.tlog))


def _check_pilot(args: argparse.Namespace) -> str | None:
    if args.autopilot and args.scenario:
        return "give a scenario or --autopilot, not both"
    if not args.autopilot and not args.scenario:
        return "give --autopilot FILE (a vehicle) or a scenario (SITL)"
    if not args.signing_key:
        for option, given in (("--allow-unsigned", args.allow_unsigned), ("--signing-timestamp", args.signing_timestamp),
                              ("--signing-link-id", args.signing_link_id is not None)):
            if given:
                return f"argument {option}: only with --signing-key"
    return _first(
        *(_output_problem(option, value) for option, value in (("--params", args.params), ("--record", args.record), ("--hil-tlog", args.hil_tlog),
                                                               ("--gcs-tlog", args.gcs_tlog), ("--signing-timestamp", args.signing_timestamp))),
        _output_problem("--record-dir", args.record_dir, folder=True),
    )


def _check_run(args: argparse.Namespace) -> str | None:
    if args.law and args.laws:
        return "give --law or --laws, not both"
    if args.gcs_client:
        from sitl.swarm import is_swarm_file

        if not is_swarm_file(args.scenario):
            return "argument --gcs-client: only for a swarm (one vehicle's run has its scripted ground station; `auvbridge pilot --gcs` serves one)"
        if any(not c.startswith("udpout:") for c in args.gcs_client):
            return "argument --gcs-client: give udpout:HOST:PORT (where the ground station listens)"
    return _output_problem("--out", args.out, folder=True)


def _check_replay(args: argparse.Namespace) -> str | None:
    if args.update_golden and not args.golden:
        return "argument --update-golden: only with --golden FILE (the file to write)"
    if args.golden and not args.update_golden:
        if not Path(args.golden).exists():
            return f"argument --golden: {args.golden}: no such file (to write it, add --update-golden)"
        from drivers.replay import load_outputs

        try:
            args.golden_outputs = load_outputs(args.golden)
        except AuvbridgeError as exc:
            return f"argument --golden: {exc}"
    return _first(_output_problem("--out", args.out), _output_problem("--golden", args.golden))


def _check_out_folder(args: argparse.Namespace) -> str | None:
    return _output_problem("--out", args.out, folder=True)


class _Progress:
    """A one-line progress report on stderr, shown only once a run has taken over a second."""

    def __init__(self, stream=sys.stderr, delay_s: float = 1.0):
        self.stream = stream
        self.delay_s = delay_s
        self.started: dict[str, float] = {}
        self.shown = False

    def __call__(self, label: str, fraction: float) -> None:
        now = time.monotonic()
        start = self.started.setdefault(label, now)
        if now - start < self.delay_s and fraction < 1.0 and not self.shown:
            return
        if fraction >= 1.0 and not self.shown:
            return
        self.shown = True
        end = "\n" if fraction >= 1.0 else ""
        self.stream.write(f"\r  {label}: {fraction * 100:5.1f} % ({now - start:.1f} s){end}")
        self.stream.flush()
        if fraction >= 1.0:
            self.shown = False


DEFAULT_PILOT_HIL = "udpin:127.0.0.1:14560"
DEFAULT_PILOT_GCS = "udpout:127.0.0.1:14550"


def _cmd_compare(args: argparse.Namespace) -> int:
    from sitl.metrics import actuator_metrics, estimation_metrics
    from sitl.report import all_rows, seed_claims, summary_lines, verdicts, write_report
    from sitl.runner import run_closed_loop
    from sitl.scenario import load_scenario

    scenario = load_scenario(args.scenario)
    if args.actuators and args.actuators != scenario.actuators.mode:
        from dataclasses import replace

        from autopilot.configuration import check_thruster_layout

        if args.actuators == "thrusters":
            check_thruster_layout(scenario.vehicle, scenario.control.axes, "--actuators")
        scenario = replace(scenario, actuators=replace(scenario.actuators, mode=args.actuators))
    if args.estimation and args.estimation != scenario.estimation.mode:
        from dataclasses import replace

        scenario = replace(scenario, estimation=replace(scenario.estimation, mode=args.estimation))
    laws = args.laws or list(scenario.control.laws)
    for law in laws:
        if law not in scenario.control.laws:
            scenario = _with_laws(scenario, laws)
            break
    out_dir = Path(args.out) if args.out else Path("out") / f"{scenario.name}-{datetime.now(timezone.utc):%Y%m%dT%H%M%SZ}"
    print(
        f"compare: {scenario.name} ({scenario.duration_s:g} s, step {scenario.step_s:g} s, laws {', '.join(laws)}, "
        f"{scenario.actuators.mode} actuators, {'true state' if scenario.estimation.mode == 'truth' else 'EKF estimate'})"
    )
    progress = _Progress()
    started = time.perf_counter()
    results = [run_closed_loop(scenario, law, progress=progress) for law in laws]
    wall = time.perf_counter() - started
    files = write_report(scenario, results, out_dir)
    rows = all_rows(scenario, results)
    judged = verdicts(scenario, results)
    for law, verdict in judged.items():
        print(f"{law}: {verdict.line}")
    print("\n".join(summary_lines(rows)))
    for result in results:
        est = estimation_metrics(result)
        if est is not None:
            print(
                f"  {est.law}: estimate RMS error x {est.rms[0]:.3g} m, y {est.rms[1]:.3g} m, z {est.rms[2]:.3g} m, "
                f"psi {est.rms[5]:.3g} deg; mean NEES {est.mean_nees:.3g} (12 if consistent)"
            )
    for result in results:
        act = actuator_metrics(result)
        if act is not None:
            print(
                f"  {act.law}: a thruster at a limit {act.saturation_share:.1%} of the time "
                f"(most: {act.worst_thruster}, {act.worst_thruster_share:.1%}); peak thrust {act.peak_thrust_n:.1f} N"
            )
    for claim in seed_claims(rows):
        print(f"  [{'holds' if claim.holds else 'FAILS'}] {claim.text}: {claim.evidence}")
    print(f"simulated in {wall:.2f} s wall; report: {files['metrics_md']}")
    failed = [law for law, verdict in judged.items() if not verdict.ok]
    if failed:
        print(f"compare: FAILED: {', '.join(failed)} (see the flight events in {files['metrics_md']})", file=sys.stderr)
        return 1
    return 0


def _links(args: argparse.Namespace):
    """The ``--links`` config, validated, or None."""
    if not args.links:
        return None
    from drivers.can.links import load_links

    return load_links(args.links)


def _cmd_sim(args: argparse.Namespace) -> int:
    from drivers.sim import Simulator, check_hil_scenario
    from sitl.scenario import load_scenario

    scenario = load_scenario(args.scenario)
    check_hil_scenario(scenario)  # before compiling: a scenario the HIL link cannot fly is refused at once
    if args.duration is not None:
        from dataclasses import replace

        scenario = replace(scenario, duration_s=args.duration)
    links = _links(args)
    from sitl.vehicle_sim import warm_up

    warm_up(scenario)  # compiled before the first step: the run's wall time is the stepping's
    sim = Simulator(scenario, args.hil, tlog_path=args.tlog, truth_rate_hz=args.truth_rate, links=links)
    print(f"sim: {scenario.name}, {'real time' if args.realtime else 'lockstep'}; ready", flush=True)
    if args.wait_start and not sys.stdin.readline():
        print("sim: standard input closed before the start: not started", flush=True)
        sim.close()
        return 1
    result = None
    try:
        result = sim.run_realtime(speed=args.speed if args.speed is not None else 1.0) if args.realtime else sim.run_lockstep(reply_timeout_s=args.reply_timeout)
    finally:
        if args.truth:
            sim.save_truth(args.truth, wall_s=result.wall_s if result is not None else float("nan"))
        sim.close()
    simulated = result.steps * scenario.step_s
    print(
        f"sim: {result.steps} steps ({simulated:g} s) in {result.wall_s:.2f} s wall: "
        f"{simulated / result.wall_s if result.wall_s > 0 else float('inf'):.1f}x real time; {result.counters.as_dict()}; parser {result.parser}"
    )
    return 0


def _pilot_config(args: argparse.Namespace):
    """What the pilot runs: ``--autopilot FILE`` (a vehicle: no scenario), or a scenario's
    autopilot (the SITL shortcut), whose filter then starts where the scenario's does.
    Returns (config, x0, what record.toml says of it); :func:`_check_pilot` has made sure
    exactly one is given."""
    if args.autopilot:
        from autopilot.configuration import load_autopilot

        return load_autopilot(args.autopilot), None, {}
    from sitl.scenario import load_scenario
    from sitl.vehicle_sim import initial_estimate

    scenario = load_scenario(args.scenario)
    return scenario.autopilot, initial_estimate(scenario), {"scenario": scenario.source}


def _cmd_pilot(args: argparse.Namespace) -> int:
    from drivers.pilot import Pilot, install_signal_handlers

    config, x0, meta = _pilot_config(args)
    law = args.law or config.control.laws[0]
    links = _links(args)
    # endpoints: the command line's, else the links file's, else the defaults
    hil = args.hil or (links.hil if links is not None and links.hil else DEFAULT_PILOT_HIL)
    gcs = args.gcs or (links.gcs if links is not None and links.gcs else DEFAULT_PILOT_GCS)
    signing = None
    if args.signing_key:
        from drivers.mavlink.signing import SigningConfig, load_key

        stamp = Path(args.signing_timestamp or f"{args.signing_key}.timestamp")
        signing = SigningConfig(load_key(args.signing_key), link_id=args.signing_link_id or 0, allow_unsigned=args.allow_unsigned, timestamp_path=stamp)
    pilot = Pilot.open(config, law, hil=hil, gcs=gcs, hil_tlog=args.hil_tlog, gcs_tlog=args.gcs_tlog, record_dir=args.record_dir, meta=meta,
                       x0=x0, lockstep=args.lockstep, params_path=args.params, links=links, gcs_system_ids=tuple(args.gcs_sysid),
                       signing=signing, keep_record=bool(args.record))
    install_signal_handlers(pilot)
    timing = "lockstep (timeouts on simulated time)" if args.lockstep else "real time"
    print(f"pilot: {config.name}, law {law}, {timing}; HIL {hil}, GCS {gcs}; ready", flush=True)
    try:
        pilot.serve(duration_s=args.duration)
    finally:
        if args.record:
            pilot.save(args.record)
        counters = pilot.counters()
        pilot.close()
    import numpy as np

    cycles = np.asarray(pilot.cycle_s) * 1e6
    if cycles.size:
        print(f"pilot: {pilot.cycles} cycles, median {np.median(cycles):.1f} us, p99 {np.percentile(cycles, 99):.1f} us")
    print(f"pilot: counters {counters}", flush=True)
    return 0


def _cmd_run(args: argparse.Namespace) -> int:
    from sitl.metrics import actuator_metrics, estimation_metrics
    from sitl.report import all_rows, summary_lines, verdicts, write_report
    from drivers.run import run_two_process
    from sitl.scenario import load_scenario
    from sitl.swarm import is_swarm_file

    if is_swarm_file(args.scenario):  # several vehicles: one plant, a pilot each, one ground-station endpoint
        from drivers.swarm.run import cmd_run_swarm

        return cmd_run_swarm(args)
    scenario = load_scenario(args.scenario)
    laws = args.laws or ([args.law] if args.law else [scenario.control.laws[0]])
    for law in laws:
        if law not in scenario.control.laws:
            scenario = _with_laws(scenario, laws)
            break
    out_dir = Path(args.out) if args.out else Path("out") / f"run-{scenario.name}-{datetime.now(timezone.utc):%Y%m%dT%H%M%SZ}"
    print(f"run: {scenario.name} ({scenario.duration_s:g} s, step {scenario.step_s:g} s), {', '.join(laws)}, "
          "two processes over UDP MAVLink in lockstep", flush=True)
    runs = []
    for law in laws:
        folder = out_dir / law if len(laws) > 1 else out_dir
        runs.append(run_two_process(args.scenario, scenario, law, folder, links=args.links))
    results = [run.result for run in runs]
    files = write_report(scenario, results, out_dir)
    judged = verdicts(scenario, results)
    for law, verdict in judged.items():
        print(f"{law}: {verdict.line}")
    print("\n".join(summary_lines(all_rows(scenario, results))))
    for run in runs:
        est = estimation_metrics(run.result)
        if est is not None:
            print(f"  {run.result.law}: estimate RMS error x {est.rms[0]:.3g} m, y {est.rms[1]:.3g} m, z {est.rms[2]:.3g} m, psi {est.rms[5]:.3g} deg")
        act = actuator_metrics(run.result)
        if act is not None:
            print(f"  {run.result.law}: a thruster at a limit {act.saturation_share:.1%} of the time; peak thrust {act.peak_thrust_n:.1f} N")
        print(f"  {run.result.law}: simulated {scenario.duration_s:g} s in {run.result.wall_s:.2f} s wall "
              f"({scenario.duration_s / run.result.wall_s:.1f}x real time)")
    print(f"report: {files['metrics_md']}")
    for run in runs:
        print(f"logs ({run.result.law}): {run.files['hil_tlog']} (HIL link), {run.files['gcs_tlog']} (GCS link)")
    failed = [law for law, verdict in judged.items() if not verdict.ok]
    if failed:
        print(f"run: FAILED: {', '.join(failed)} (see the flight events in {files['metrics_md']})", file=sys.stderr)
        return 1
    return 0


def _is_swarm_record(path: str) -> bool:
    import tomllib

    from drivers.replay import FILES

    folder = Path(path).parent if Path(path).is_file() else Path(path)
    try:
        return "swarm" in tomllib.loads((folder / FILES["meta"]).read_text())
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError):
        return False  # replay() says what is wrong with it


def _cmd_replay(args: argparse.Namespace) -> int:
    from drivers.replay import ReplayError, compare, load_outputs, movement_summary, replay, save_outputs

    if _is_swarm_record(args.record):  # a swarm vehicle's: replayed through its swarm pilot
        from drivers.swarm.replay import replay_swarm_vehicle

        result = replay_swarm_vehicle(args.record)
    else:
        result = replay(args.record)  # a record with no valid input: a ReplayError saying what it holds
    cut = [link for link, was in result.truncated.items() if was]
    print(
        f"replay: {sum(result.inputs.values())} inputs ({', '.join(f'{k} {v}' for k, v in result.inputs.items())}), "
        f"{len(result.outputs['t'])} cycles, {result.recorded_s:.2f} recorded s in {result.wall_s:.2f} s wall "
        f"({result.speed:.0f} recorded s per wall s)"
    )
    bad = {k: v for k, v in result.parser.items() if v["bad"] or v["truncated"]}
    if bad:
        print(f"replay: corrupt packets counted: {bad}")
    if cut:
        print(f"replay: the record is cut short in {', '.join(cut)}; replayed up to the cut")
    if args.out:
        save_outputs(args.out, result.outputs)
        print(f"replay: outputs written to {args.out}")
    if args.golden:
        golden_path = Path(args.golden)
        if args.update_golden:
            if golden_path.exists():
                try:
                    old = load_outputs(golden_path)
                except ReplayError as exc:
                    print(f"  the old golden file is unreadable ({exc}): written afresh")
                else:
                    for line in movement_summary(result.outputs, old):
                        print(f"  {line}")
            save_outputs(golden_path, result.outputs)
            print(f"replay: golden outputs re-blessed: {golden_path}")
            return 0
        divergence = compare(result.outputs, args.golden_outputs, args.tolerances or {})  # both read by _check_replay
        if divergence is not None:
            print(f"replay: MISMATCH against {golden_path}: {divergence}")
            return 1
        print(f"replay: outputs match {golden_path}")
    return 0


def _cmd_ardusub_log(args: argparse.Namespace) -> int:
    from drivers.ardusub_log import motor_table, replay_ardusub_log, write_report

    result = replay_ardusub_log(args.log, latency_s=args.latency)
    files = write_report(result, args.out)
    figures = result.figures()
    print(f"ardusub-log: {result.log.records} packets, {int(figures['corrupt_packets'])} corrupt packets counted; {result.log.duration_s:.1f} s of log "
          f"in {result.wall_s:.2f} s wall ({figures['speed_recorded_s_per_wall_s']:.0f} recorded s per wall s)")
    print(f"  depth: ours {result.depth_verdict()}")
    print(f"  heading (ours from RAW_IMU, against ArduSub's ATTITUDE): RMS {figures['heading_rms_deg']:.3f} deg, max {figures['heading_max_deg']:.3f} deg")
    latency = "not estimated (no stick moved the outputs)" if result.latency_s is None else f"{result.latency_s * 1000:.0f} ms (cross-correlation)"
    print(f"  latency between sticks and outputs: {latency}; {result.latency_used_s * 1000:.0f} ms used")
    print(f"  thruster PWM against SERVO_OUTPUT_RAW over {len(result.pwm_t)} samples: {'reproduces' if result.reproduces else 'DIFFERS FROM'} ArduSub")
    for line in motor_table(result):
        print(f"  {line}")
    for note in result.notes:
        print(f"  {note}")
    print(f"report: {files['report']}; {files['pwm']}, {files['summary']}")
    return 0


def _cmd_campaign(args: argparse.Namespace) -> int:
    from autopilot.configfiles import read_toml, resolve
    from sitl.campaign import claim, load_campaign, run_campaign, summarise, write_report

    if "swarm" in read_toml(resolve("campaigns", args.campaign)):  # a swarm's parameters: its own runner
        return _cmd_swarm_campaign(args)
    spec = load_campaign(args.campaign)
    out = Path(args.out) if args.out else Path("out") / f"campaign-{spec.name}"
    out.mkdir(parents=True, exist_ok=True)
    results = out / "results.csv"
    runs = spec.runs()
    print(f"campaign: {spec.name}: {len(runs)} runs of {spec.base.name} ({', '.join(spec.laws)}), "
          f"{'on ' + args.scheduler if args.scheduler else 'on a local Dask cluster'}; results stream to {results}", flush=True)
    bar = _Progress(delay_s=0.0)
    result = run_campaign(spec, results, scheduler=args.scheduler, workers=args.workers, resume=args.resume,
                          progress=lambda done, total: bar("runs", done / total if total else 1.0))
    summary = summarise(spec, result.rows)
    files = write_report(spec, result.rows, out)
    print(f"campaign: {result.ran} runs in {result.wall_s:.1f} s ({result.runs_per_s:.1f} runs/s); skipped {result.skipped} already done; "
          f"{summary['failed']} failed")
    print(f"  {claim(spec, summary)}")
    print(f"report: {files['report']}")
    return 0


def _cmd_swarm_campaign(args: argparse.Namespace) -> int:
    from sitl.swarm_campaign import load_swarm_campaign, run_swarm_campaign, write_swarm_campaign_report

    campaign = load_swarm_campaign(args.campaign)
    out = Path(args.out) if args.out else Path("out") / f"campaign-{campaign.name}"
    out.mkdir(parents=True, exist_ok=True)
    if args.resume:
        raise AuvbridgeError("--resume: a swarm campaign runs whole (remove its results.csv to run it again)")
    runs = campaign.runs()
    print(f"swarm campaign: {campaign.name}: {len(runs)} runs of {campaign.swarm.name} "
          f"({len(campaign.swarm.vehicles)} vehicles); results stream to {out / 'results.csv'}", flush=True)
    bar = _Progress(delay_s=0.0)
    started = time.perf_counter()
    rows = run_swarm_campaign(campaign, out / "results.csv", scheduler=args.scheduler, workers=args.workers,
                              progress=lambda done, total: bar("runs", done / total if total else 1.0))
    report = write_swarm_campaign_report(campaign, rows, out)
    failed = sum(1 for r in rows if r.get("status") != "ok")
    flown_badly = sum(1 for r in rows if r.get("status") == "ok" and not int(r.get("ok", 0)))
    print(f"swarm campaign: {len(rows)} runs in {time.perf_counter() - started:.1f} s; {failed} failed to run, {flown_badly} flights failed")
    print(f"report: {report}")
    return 0


def _with_laws(scenario, laws):
    from dataclasses import replace

    from autopilot.control import LAWS

    for law in laws:
        LAWS[law]  # raises UnknownNameError listing the known laws
    return replace(scenario, control=replace(scenario.control, laws=tuple(laws)))


def _cmd_consistency(args: argparse.Namespace) -> int:
    from dataclasses import replace

    import numpy as np

    from sitl.consistency import monte_carlo
    from sitl.scenario import load_scenario

    scenario = load_scenario(args.scenario)
    if args.accel_psd is not None:
        est = scenario.estimation
        scenario = replace(scenario, estimation=replace(est, filter=replace(est.filter, accel_psd=np.array(args.accel_psd))))
    print(
        f"consistency: {scenario.name}, {args.runs} runs of {args.duration:g} s, law {args.law}; "
        f"plant noise = filter accel_psd {[float(v) for v in scenario.estimation.filter.accel_psd]}"
    )
    c = monte_carlo(scenario, args.law, runs=args.runs, duration_s=args.duration, fixed_times_s=tuple(args.times))
    lo, hi = c.nees_interval
    for t, v in zip(c.fixed_times_s, c.nees_at_times):
        print(f"  mean NEES at {t:g} s: {v:.3f}  (95 % interval {lo:.2f}..{hi:.2f}) {'inside' if lo <= v <= hi else 'OUTSIDE'}")
    v = c.nees_time_average
    print(f"  time-averaged NEES:  {v:.3f}  {'inside' if lo <= v <= hi else 'OUTSIDE'}")
    for name, value in c.nis.items():
        a, b = c.nis_interval[name]
        print(f"  mean NIS {name:<9} {value:.3f}  (95 % interval {a:.2f}..{b:.2f}) {'inside' if a <= value <= b else 'OUTSIDE'}")
    print(f"  gated: {c.gated_share:.3%} of the samples that reached the gate (those that reset the filter to them included)")
    return 0


def _cmd_list(args: argparse.Namespace) -> int:
    from autopilot.configfiles import PROJECT_CONFIGS, available

    for kind in ("vehicles", "scenarios"):
        print(f"{kind} (in {PROJECT_CONFIGS / kind}):")
        for name in available(kind):
            print(f"  {name}")
    return 0


def _cmd_show_vehicle(args: argparse.Namespace) -> int:
    import numpy as np

    from autopilot.model.vehicle import VehicleModel
    from autopilot.configfiles import load_vehicle

    params = load_vehicle(args.vehicle)
    model = VehicleModel(params, args.fidelity)
    with np.printoptions(precision=4, suppress=True, linewidth=120):
        print(f"{params.name}: {params.description}")
        print(f"  file: {params.source}")
        print(f"  mass {params.mass_kg:g} kg, weight {params.weight_n:.2f} N, buoyancy {params.buoyancy_n:.2f} N")
        print(f"  M (fidelity {args.fidelity}):\n{model.M}")
        print(f"  D linear {params.damping_linear}, quadratic {params.damping_quadratic}")
        print(f"  g(0) = {model.g(np.zeros(6))}")
        print(f"  thrusters: {len(params.thrusters)}" + (f" (frame {params.frame})" if params.frame else ""))
        for t in params.thrusters:
            print(f"    ch {t.channel}: {t.name:<28} at {t.position_body_m} axis {t.axis_body}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="auvbridge",
        description="Hardware-in-the-loop autopilot bridge for underwater vehicles: vehicle model, "
        "control laws, a software-in-the-loop plant, MAVLink and CAN links, recording and replay.",
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--version", action="version", version=f"auvbridge {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")

    compare = sub.add_parser(
        "compare",
        help="run control laws on a scenario in-process and write a report",
        description="Fly each law of a scenario on the SITL plant (in-process, deterministic) and write plots "
        "and metrics tables to a report folder.",
    )
    compare.add_argument("scenario", type=_config("scenarios"), help="scenario name (configs/scenarios/NAME.toml) or path to a .toml file")
    compare.add_argument("--out", metavar="DIR", help="report folder (default: a new folder under out/)")
    compare.add_argument("--laws", nargs="+", type=_law, metavar="LAW", help="laws to run (default: the scenario's)")
    compare.add_argument(
        "--actuators",
        choices=("ideal", "thrusters"),
        help="fly with ideal actuators or through the vehicle's thrusters (default: the scenario's)",
    )
    compare.add_argument(
        "--estimation",
        choices=("ekf", "truth"),
        help="fly on the EKF's estimate from simulated sensors, or on the true state (default: the scenario's, ekf)",
    )
    compare.set_defaults(func=_cmd_compare, check=_check_compare)

    cons = sub.add_parser(
        "consistency",
        help="Monte Carlo NEES/NIS check of the navigation filter on a scenario",
        description="Fly a scenario N times with seeded sensors and the filter's process noise made real in "
        "the plant, and print the mean NEES and each sensor's mean NIS against their 95 % chi-square intervals.",
    )
    cons.add_argument("scenario", type=_config("scenarios"), help="scenario name or path (use one whose uncontrolled axes cannot tumble)")
    cons.add_argument("--runs", type=_count, default=30, help="seeded runs, each with its own sensor noise (default 30)")
    cons.add_argument("--duration", type=_seconds, default=12.0, help="seconds per run (default 12)")
    cons.add_argument("--law", type=_law, default="computed-torque", help="control law flown in every run (default computed-torque)")
    cons.add_argument("--times", type=_seconds, nargs="+", default=[4.0, 8.0, 12.0], metavar="S",
                      help="fixed times for the NEES test, within --duration (s; default 4 8 12)")
    cons.add_argument("--accel-psd", type=_psd, nargs=6, metavar="Q", help="the filter's (and plant's) accel_psd (default: the scenario's)")
    cons.set_defaults(func=_cmd_consistency, check=_check_consistency)

    sim = sub.add_parser(
        "sim",
        help="the plant as a MAVLink HIL peer (lockstep, or --realtime)",
        description="Simulate a scenario's vehicle and speak the standard HIL messages to an autopilot: "
        "HIL_SENSOR, HIL_GPS, VISION_POSITION_DELTA/ESTIMATE, ATTITUDE (AHRS) and HIL_STATE_QUATERNION out, "
        "HIL_ACTUATOR_CONTROLS in.",
    )
    sim.add_argument("scenario", type=_config("scenarios"), help="scenario name or path (its actuators: thrusters)")
    sim.add_argument("--hil", type=_endpoint, default="udpout:127.0.0.1:14560", help="HIL link endpoint (default udpout:127.0.0.1:14560)")
    sim.add_argument("--realtime", action="store_true", help="pace to the wall clock; neutral thrust when commands stop")
    sim.add_argument("--speed", type=_speed, help="with --realtime: simulated seconds per wall second (default 1)")
    sim.add_argument("--duration", type=_seconds, help="override the scenario's duration (s)")
    sim.add_argument("--truth", metavar="NPZ", help="write the true state here at the end")
    sim.add_argument("--tlog", metavar="FILE", help="tlog of the HIL link as the simulator sees it")
    sim.add_argument("--links", type=_links_config, metavar="LINKS",
                     help="links config (configs/links/NAME.toml or a path): e.g. sitl-can puts the thrusters on DroneCAN")
    sim.add_argument("--truth-rate", type=_rate_hz, default=10.0, help="HIL_STATE_QUATERNION rate (Hz; at most one per step; default 10)")
    sim.add_argument("--wait-start", action="store_true", help="say 'ready' once compiled and wait for a line on standard input before the first step")
    sim.add_argument("--reply-timeout", type=_seconds, default=10.0, help="lockstep: give up after this long without an answer (s)")
    sim.set_defaults(func=_cmd_sim, check=_check_sim)

    pilot = sub.add_parser(
        "pilot",
        help="the autopilot: HIL link to the plant, GCS link to a ground station",
        description="Run the autopilot (estimator, law, allocator) on a HIL link and be a MAVLink vehicle "
        "(ArduSub modes, parameters, missions, failsafes) on a GCS link.",
    )
    pilot.add_argument("scenario", nargs="?", type=_config("scenarios"), help="SITL shortcut: fly this scenario's autopilot (its filter starts where the scenario's vehicle does)")
    pilot.add_argument("--autopilot", type=_config("autopilot"), metavar="FILE", help="the autopilot configuration (configs/autopilot/NAME.toml or a path): a vehicle, no scenario")
    pilot.add_argument("--lockstep", action="store_true",
                       help="the plant waits for every answer (SITL): timeouts run on simulated time and a wall-clock stall only warns; "
                       "default: real time, where the watchdog holds the thrusters and disarms")
    pilot.add_argument("--law", type=_law, help="control law (default: the configuration's first); also the CTL_LAW parameter")
    pilot.add_argument("--hil", type=_endpoint, help=f"HIL link endpoint (default: the links file's, else {DEFAULT_PILOT_HIL})")
    pilot.add_argument("--gcs", type=_endpoint, help=f"GCS link endpoint (default: the links file's, else {DEFAULT_PILOT_GCS}, where QGroundControl listens)")
    pilot.add_argument("--params", type=_existing_file_if_any, metavar="FILE", help="parameter file (.parm), loaded at start and written on every change")
    pilot.add_argument("--record", metavar="NPZ", help="write the autopilot's per-cycle outputs here at exit")
    pilot.add_argument("--gcs-sysid", type=_system_id, nargs="+", default=[255], metavar="ID",
                       help="the ground stations' system ids allowed to command (default 255, QGroundControl's and MAVProxy's)")
    pilot.add_argument("--signing-key", type=_signing_key, metavar="FILE", help="MAVLink 2 signing on the GCS link: a key file (32 bytes, 64 hex digits, or a passphrase as MAVProxy's `signing setup`)")
    pilot.add_argument("--signing-link-id", type=_link_id, help="our signing link id (default 0)")
    pilot.add_argument("--allow-unsigned", action="store_true", help="with --signing-key: accept unsigned packets too (counted)")
    pilot.add_argument("--signing-timestamp", type=_existing_file_if_any, metavar="FILE", help="where the signing timestamp survives restarts (default: KEY.timestamp)")
    pilot.add_argument("--record-dir", metavar="DIR", help="flight recorder: every input and output, per link (tlogs, candump .log), for auvbridge replay")
    pilot.add_argument("--hil-tlog", metavar="FILE")
    pilot.add_argument("--gcs-tlog", metavar="FILE")
    pilot.add_argument("--duration", type=_seconds, help="stop after this many wall seconds")
    pilot.add_argument("--links", type=_links_config, metavar="LINKS", help="links config (configs/links or configs/deploy NAME, or a path): thrusters and sensors on CAN")
    pilot.set_defaults(func=_cmd_pilot, check=_check_pilot)

    run = sub.add_parser(
        "run",
        help="the MAVLink SITL: sim and pilot as two processes, a scripted ground station, a report",
        description="Start the autopilot and the plant as two processes on loopback, arm and fly the scenario "
        "in AUTO from a scripted ground station, and write the report (as compare), tlogs of both links and the "
        "pilot's flight record, which `auvbridge replay` reads: OUT/record (OUT/LAW/record with several --laws).",
    )
    run.add_argument("scenario", type=_config("scenarios"), help="scenario name or path (its actuators: thrusters)")
    run.add_argument("--law", type=_law, help="control law (default: the scenario's first)")
    run.add_argument("--laws", nargs="+", type=_law, metavar="LAW", help="fly each of these laws in turn, one report")
    run.add_argument("--out", metavar="DIR", help="output folder (default: a new folder out/run-SCENARIO-UTC)")
    run.add_argument("--links", type=_links_config, metavar="LINKS", help="links config for both processes, e.g. sitl-can: thrusters on DroneCAN (udp_multicast)")
    run.add_argument("--gcs-client", type=_endpoint, action="append", metavar="udpout:HOST:PORT",
                     help="a swarm: a ground station listening there (QGroundControl: udpout:127.0.0.1:14550) gets every vehicle; repeatable")
    run.set_defaults(func=_cmd_run, check=_check_run)

    rep = sub.add_parser(
        "replay",
        help="feed a flight record back through the pilot; compare with golden outputs",
        description="Replay a pilot's flight record (a --record-dir folder, or a file in one) through the same "
        "pipeline, without sockets or sleeping, and write or compare its per-cycle outputs.",
    )
    rep.add_argument("record", type=_existing_path, help="the record folder (record.toml, record-*.tlog, record-can.log) or a file in it")
    rep.add_argument("--out", metavar="NPZ", help="write the outputs here")
    rep.add_argument("--golden", type=_existing_file_if_any, metavar="NPZ", help="compare with these outputs; exit 1 at the first divergence")
    rep.add_argument("--tolerances", type=_tolerances, metavar="TOML", help="[tolerances] FIELD = absolute tolerance (default 0 for every field)")
    rep.add_argument("--update-golden", action="store_true", help="re-bless: write the outputs as the golden file and say what moved")
    rep.set_defaults(func=_cmd_replay, check=_check_replay)

    alog = sub.add_parser(
        "ardusub-log",
        help="replay a real ArduSub tlog's sensors through our estimator and its sticks through our MANUAL mode",
        description="Read an ArduSub ground-station tlog (corrupt packets counted), estimate depth and heading from its "
        "SCALED_PRESSURE2 and ATTITUDE, fly its MANUAL_CONTROL through our MANUAL mode, and compare with ArduSub's own.",
    )
    alog.add_argument("log", type=_readable_file, help="the .tlog")
    alog.add_argument("--out", default="out/ardusub-log", help="report folder: the report, pwm.csv and summary.json (default out/ardusub-log)")
    alog.add_argument("--latency", type=float, default=None, help="latency between sticks and outputs (s; default: estimated by cross-correlation)")
    alog.set_defaults(func=_cmd_ardusub_log, check=_check_out_folder)

    camp = sub.add_parser(
        "campaign",
        help="run a Monte Carlo campaign or gain sweep on Dask, with a summary report",
        description="Expand a campaign file (configs/campaigns) into runs, fly them on a Dask cluster (local by default), "
        "stream the results to a CSV as they finish, and summarise them per law.",
    )
    camp.add_argument("campaign", type=_config("campaigns"), help="campaign name (configs/campaigns/NAME.toml) or path")
    camp.add_argument("--out", metavar="DIR", help="output folder (default out/campaign-NAME)")
    camp.add_argument("--scheduler", metavar="ADDRESS", help="an existing Dask scheduler (tcp://host:8786); default: a local cluster")
    camp.add_argument("--workers", type=_count, help="local cluster size (default: one worker per CPU)")
    camp.add_argument("--resume", action="store_true", help="continue an interrupted campaign: skip the runs already in results.csv")
    camp.set_defaults(func=_cmd_campaign, check=_check_out_folder)

    lst = sub.add_parser("list", help="list the vehicles and scenarios in configs/")
    lst.set_defaults(func=_cmd_list)

    show = sub.add_parser("show-vehicle", help="print a vehicle's validated parameters")
    show.add_argument("vehicle", type=_config("vehicles"), help="vehicle name (configs/vehicles/NAME.toml) or path")
    show.add_argument("--fidelity", choices=("seed", "full"), default="full")
    show.set_defaults(func=_cmd_show_vehicle)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run one subcommand; its exit status. Bad arguments: one line on stderr and 2 (argparse's
    own exit is returned too, so the CLI can be called in-process)."""
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # a bad argument (2), or --help / --version (0)
        return exc.code if isinstance(exc.code, int) else 0
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    check: Callable[[argparse.Namespace], str | None] | None = getattr(args, "check", None)
    problem = check(args) if check is not None else None
    if problem:
        print(f"auvbridge {args.command}: error: {problem} (see auvbridge {args.command} --help)", file=sys.stderr)
        return 2
    func: Callable[[argparse.Namespace], int] = args.func
    try:
        return func(args)
    except AuvbridgeError as exc:
        print(f"auvbridge {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"auvbridge {args.command}: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # output piped into head and the like
        sys.stderr.close()
        return 0
    except OSError as exc:  # a file or socket the command needed once it ran: named, no traceback
        where = f"{exc.filename}: " if exc.filename else ""
        print(f"auvbridge {args.command}: error: {where}{exc.strerror or exc}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
