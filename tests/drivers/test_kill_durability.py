"""Issue 9 item 6, "nothing lost": the pilot of a lockstep two-process SITL run, killed with
``kill -9`` at a seeded random wall time during the run, leaves

- tlogs (the flight recorder's and the ``--hil-tlog``/``--gcs-tlog`` ones) that read with
  ``TlogReader`` and frame as ``mavlogdump.py`` frames them, a cut last record reported as
  truncated; a CAN log that python-can reads up to a cut last line;
- a flight record whose replay gives the uninterrupted run's outputs for every replayed
  cycle, bit for bit, and loses at most the cycles of one flush period.

The harness is ``benchmarks/durability.py`` (which makes twenty kills); its log checks are
tested here too, on logs cut and damaged on purpose.
"""

from __future__ import annotations

import signal

import can
import numpy as np
import pytest

from benchmarks.durability import check_can_log, check_tlog, kill_trial, reference_flight, short_scenario_file
from drivers.mavlink.protocol import dialect
from drivers.mavlink.tlog import TlogWriter

#: simulated seconds: long enough for several flushes at the lockstep's speed, short enough
#: for a reference and three kills within a minute on two cores
DURATION_S = 6.0


@pytest.fixture(scope="module")
def scenario_file(tmp_path_factory):
    return short_scenario_file(tmp_path_factory.mktemp("kill-scenario"), DURATION_S)


@pytest.fixture(scope="module")
def reference(scenario_file, tmp_path_factory):
    ref = reference_flight(scenario_file, tmp_path_factory.mktemp("reference"))
    assert len(ref.outputs["t"]) == round(DURATION_S / 0.01) + 1
    return ref


# seeds 1, 2, 7 draw kills at 51 %, 31 % and 60 % of the reference's stepping (late enough for
# a first flush, early enough that a run faster than the reference is still flying)
@pytest.mark.parametrize("seed", [1, 2, 7])
def test_kill_9_mid_run_leaves_readable_logs_and_a_record_that_replays_what_flew(seed, scenario_file, reference, tmp_path):
    trial = kill_trial(scenario_file, tmp_path, reference, np.random.default_rng(seed))
    flight = trial.flight
    assert flight.pilot_returncode == -signal.SIGKILL, flight.pilot_output[-2000:]
    assert trial.mid_run, f"the simulator finished before the kill ({trial.kill_after_s:.2f} s after the first cycle)"
    assert "no HIL_ACTUATOR_CONTROLS" in flight.sim_output, flight.sim_output[-2000:]  # it gave up on the dead pilot
    for name, log in trial.logs.items():
        assert not log.problems, (name, log.problems)
    assert trial.logs["record-hil"].records > 0 and trial.logs["record-gcs"].records > 0
    assert trial.replay_error is None, trial.replay_error
    assert 0 < trial.replayed <= trial.sim_steps + 1  # the pilot may have answered a frame the simulator never got
    assert trial.divergence is None, str(trial.divergence)
    assert trial.lost <= trial.allowed_loss, (trial.sim_steps, trial.replayed)
    assert trial.problems() == []


# --------------------------------------------------------------------------------------
# the checks themselves find what they look for


def _tlog(path, n: int = 30) -> bytes:
    mav = dialect.MAVLink(None, srcSystem=1, srcComponent=1)  # payloads end non-zero: one length
    with TlogWriter(path, lambda: 0.0, flush_period_s=0.0) as tlog:
        for k in range(n):
            tlog.write(dialect.MAVLink_attitude_message(k + 1, 0.1 * k, 0.0, 0.0, 0.0, 0.0, 1.0 + k).pack(mav), t_s=k * 0.01)
    return path.read_bytes()


def test_a_tlog_cut_anywhere_reads_to_the_cut_and_reports_it(tmp_path):
    path = tmp_path / "cut.tlog"
    whole = _tlog(path)
    rng = np.random.default_rng(8)
    record = len(whole) // 30
    for cut in [*rng.integers(record, len(whole) - 1, 20), len(whole) - 1, 5 * record + 8, 5 * record + 1]:
        path.write_bytes(whole[:cut])
        found = check_tlog(path)
        assert not found.problems, (cut, found.problems)
        assert found.truncated == (cut % record != 0), cut
        assert found.records == cut // record


def test_a_tlog_damaged_inside_is_a_problem(tmp_path):
    path = tmp_path / "bad.tlog"
    whole = bytearray(_tlog(path))
    record = len(whole) // 30
    whole[10 * record + 8 + 12] ^= 0xFF  # a payload byte of record 10: its CRC fails
    path.write_bytes(bytes(whole))
    assert check_tlog(path).problems


def test_a_can_log_cut_mid_line_reads_to_the_cut(tmp_path):
    path = tmp_path / "record-can.log"
    writer = can.CanutilsLogWriter(str(path), channel="can0")
    for k in range(10):
        writer.on_message_received(can.Message(timestamp=100.0 + k * 0.01, arbitration_id=0x1000 + k, data=bytes([k] * 8), is_extended_id=True))
    writer.stop()
    text = path.read_bytes()
    assert check_can_log(path).records == 10 and not check_can_log(path).problems
    path.write_bytes(text[: text.index(b"\n", len(text) // 2) + 9])  # a line cut in its middle
    found = check_can_log(path)
    assert found.truncated and not found.problems and 0 < found.records < 10
