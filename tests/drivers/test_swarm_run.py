"""A swarm flown as processes (one plant, three pilots, the router, the scripted ground
station), with the leader's messages cut for 10 s: the shipped triangle, shortened to 56 s.

Checked on the plant's truth and on what the vehicles said: no two vehicles closer than the
bound; each follower holds (it stays put while the leader moves on), announces it on its
ground-station link, and rejoins its slot when the messages return; each vehicle's flight
replays bit for bit from its record. The shipped scenario in full is flown by
``benchmarks/swarm.py`` (``make bench``), which prints its formation table and verdict."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from drivers.mavlink.parser import DatagramParser
from drivers.replay import compare, outputs_of_record, read_record
from drivers.swarm.replay import replay_swarm_vehicle
from drivers.swarm.run import run_swarm
from sitl.swarm import load_swarm
from sitl.swarm_report import channel_summary, formation_error_series, min_separation

ROOT = Path(__file__).resolve().parents[2]
CUT = (20.0, 30.0)  # the leader's modem is silent over [20, 30) s, while the leader speeds up along its first leg


@pytest.fixture(scope="module")
def flight(tmp_path_factory):
    folder = tmp_path_factory.mktemp("swarm")
    path = folder / "swarm-cut.toml"
    path.write_text(
        f'extends = "{ROOT / "configs/scenarios/swarm-triangle.toml"}"\nname = "swarm-triangle-cut"\nduration_s = 56.0\n'
        f"[formation]\nrejoin_s = 5.0\nrejoin_speed_m_s = 0.2\ntransient_s = 8.0\n"
        f"[[acoustic.outage]]\nsystem_id = 1\nstart_s = {CUT[0]}\nend_s = {CUT[1]}\n"
    )
    swarm = load_swarm(path)
    run = run_swarm(str(path), swarm, "computed-torque", folder / "out", log=lambda *_: None)
    return swarm, run


def _events(run, sid: int) -> list[tuple[float, str]]:
    return [(e.t, e.text) for e in run.results[sid].flight.events]


def test_every_vehicle_flew_as_its_own_system(flight):
    swarm, run = flight
    assert sorted(run.results) == [1, 2, 3]
    for sid, result in run.results.items():
        assert result.flight.armed.all(), f"vehicle {sid} was not armed throughout"
        assert not [t for t, text in _events(run, sid) if text.startswith("Failsafe")]
    assert run.router["unroutable"] == 0 and run.router["from_vehicles"] > 0
    channel = channel_summary(run.out_dir / "acoustic.npz")
    assert channel.cut > 0 and channel.delivered > 0


def test_no_two_vehicles_closer_than_the_bound(flight):
    swarm, run = flight
    assert min_separation(swarm, run.results).min_m >= swarm.separation_min_m


@pytest.mark.parametrize("sid", [2, 3])
def test_follower_holds_announces_and_rejoins(flight, sid):
    swarm, run = flight
    events = _events(run, sid)
    holds = [t for t, text in events if text.startswith("Formation: leader silent")]
    rejoins = [t for t, text in events if text.startswith("Formation: leader heard again")]
    in_slot = [t for t, text in events if text == "Formation: in the slot"]
    # the newest report before the cut is at most 1 s (a slot) + 0.4 s old at the cut; the hold
    # comes timeout_s after it, and the first report after the cut within a slot and a delay
    hold_t = next(t for t in holds if CUT[0] < t <= CUT[0] + swarm.timeout_s + 0.5)
    rejoin_t = next(t for t in rejoins if t > hold_t)
    assert CUT[1] < rejoin_t <= CUT[1] + 1.0 + 0.5, rejoins
    assert not [t for t in holds if hold_t < t < rejoin_t]
    back_t = next(t for t in in_slot if t > rejoin_t)
    assert back_t >= rejoin_t + swarm.rejoin_s - 0.011  # at least rejoin_s; longer when the gap asks for it
    assert back_t + 2.0 < swarm.duration_s
    # held: the follower stays where it stopped while the leader goes on
    result, leader = run.results[sid], run.results[swarm.leader.system_id]
    window = (result.t >= hold_t + 2.0) & (result.t <= rejoin_t)
    still = result.eta_ned[window, 0:3]
    assert np.max(np.linalg.norm(still - still[0], axis=1)) < 0.3
    moved = leader.eta_ned[window, 0:3]
    assert np.linalg.norm(moved[-1] - moved[0]) > 1.0
    # rejoined: back in its slot within the bound
    error = formation_error_series(swarm, run.results, sid)
    assert error[window].max() > 1.5  # it had fallen behind
    assert error[result.t >= back_t + 2.0].max() < swarm.error_max_m
    # announced on its ground-station link, and heard by the ground station through the router
    record = read_record(run.out_dir / str(sid) / "record")
    parser = DatagramParser()
    said = [parser.decode_packet(p) for _, link, p in record.items if link == "gcs"]
    texts = [m.text for m in said if m is not None and m.get_type() == "STATUSTEXT" and m.get_srcSystem() == sid]
    assert any(t.startswith("Formation: leader silent") for t in texts) and any(t.startswith("Formation: leader heard again") for t in texts)
    assert sum(t.startswith("Formation: leader silent") for t in run.texts) >= 2


@pytest.mark.parametrize("sid", [1, 2, 3])
def test_each_vehicle_replays_bit_for_bit(flight, sid):
    _, run = flight
    replayed = replay_swarm_vehicle(run.out_dir / str(sid) / "record")
    live = outputs_of_record(run.out_dir / str(sid) / "pilot.npz")
    assert len(live["t"]) == len(run.results[sid].t)
    assert compare(replayed.outputs, live) is None
    if sid != 1:
        assert any("holding position" in e for e in replayed.events)


def test_the_in_process_swarm_flies_the_same(flight):
    """Campaigns fly the swarm in one process (:func:`sitl.swarm_runner.fly_swarm`): the same
    flight, but for the resolution of the messages (a mission item's 1e-7 deg, a report's
    1 cm and 0.01 deg), and the same formation events at the same times (the end of a
    rejoin within the time a centimetre of gap takes)."""
    from sitl.swarm_runner import fly_swarm

    swarm, run = flight
    inproc = fly_swarm(swarm, "computed-torque")
    for sid, live in run.results.items():
        other = inproc.results[sid]
        np.testing.assert_array_equal(other.t, live.t)
        gap = np.max(np.abs(other.eta_ned[:, 0:3] - live.eta_ned[:, 0:3]), axis=1)
        # rounding is all that differs, but the filter's gate can turn a centimetre into a few
        # (a sample just inside the gate in one flight, just outside in the other; 9 cm seen
        # while joining), and a follower catching up at 0.7 m/s pitches several degrees
        assert gap[live.t < CUT[1]].max() < 0.15
        assert gap.max() < 0.3
        formation = [(round(e.t, 2), e.text) for e in live.flight.events if e.text.startswith("Formation")]
        ours = [(round(e.t, 2), e.text) for e in other.flight.events if e.text.startswith("Formation")]
        assert [text for _, text in ours] == [text for _, text in formation]
        for (t_ours, text), (t_live, _) in zip(ours, formation):
            # holds and rejoins follow the channel, the same in both; how long a rejoin takes
            # follows the gap (1.875 x gap / 0.3 m/s): 1 cm of rounding is 0.06 s
            assert t_ours == pytest.approx(t_live, abs=0.25 if text == "Formation: in the slot" else 1e-9)
    assert inproc.channel.as_dict() == dict(zip(("transmissions", "offered", "delivered", "lost", "out_of_range", "cut"),
                                                (int(v) for v in np.load(run.out_dir / "acoustic.npz")["counters"])))
