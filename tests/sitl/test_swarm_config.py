"""Swarm files: the shipped one loads as documented, ``count`` and ``extends`` work, and bad
files are refused with the file, the key and why."""

from __future__ import annotations


import numpy as np
import pytest

from autopilot.errors import ConfigError
from sitl.swarm import is_swarm_file, load_swarm
from sitl.scenario import load_scenario


def test_the_shipped_triangle():
    swarm = load_swarm("swarm-triangle")
    base = load_scenario("bluerov2-heavy-survey")
    assert swarm.system_ids == (1, 2, 3) and swarm.leader.system_id == 1
    assert [v.role for v in swarm.vehicles] == ["leader", "follower", "follower"]
    assert [v.scenario.estimation.seed for v in swarm.vehicles] == [0, 1, 2]  # each its own sensor noise
    assert swarm.vehicles[0].scenario.mission == ((0.0, 0.0, 3.0), (15.0, 0.0, 3.0), (15.0, 15.0, 3.0))
    assert all(v.scenario.mission == () for v in swarm.vehicles[1:])
    for v in swarm.vehicles:
        assert v.scenario.vehicle.name == "bluerov2-heavy" and v.scenario.step_s == base.step_s
        assert v.scenario.duration_s == swarm.duration_s == 125.0
    np.testing.assert_array_equal(swarm.formation(2).slot_m, [-4.0, -3.0, 0.0])
    assert swarm.formation(1) is None
    assert swarm.channel.rate_hz == 1.0 and swarm.channel.loss == 0.1
    # the followers start in their slots: the closest two start 5 m apart, above the bound
    gaps = [np.linalg.norm(a.scenario.initial_eta[:3] - b.scenario.initial_eta[:3]) for i, a in enumerate(swarm.vehicles) for b in swarm.vehicles[i + 1:]]
    assert min(gaps) == pytest.approx(5.0) and min(gaps) > swarm.separation_min_m
    assert is_swarm_file("swarm-triangle") and not is_swarm_file("bluerov2-heavy-survey") and not is_swarm_file("no-such-thing")


def test_count_up_to_eight():
    swarm = load_swarm("swarm-triangle", count=8)
    assert swarm.system_ids == tuple(range(1, 9))
    for bad in (0, 9):
        with pytest.raises(ConfigError, match="count"):
            load_swarm("swarm-triangle", count=bad)


def _write(tmp_path, text: str):
    path = tmp_path / "swarm.toml"
    path.write_text(f'extends = "swarm-triangle"\n{text}')
    return path


def test_extends_merges_tables(tmp_path):
    swarm = load_swarm(_write(tmp_path, 'duration_s = 40.0\n[acoustic]\nloss = 0.0\n[[acoustic.outage]]\nsystem_id = 1\nstart_s = 10.0\nend_s = 20.0\n'))
    assert swarm.duration_s == 40.0 and swarm.channel.loss == 0.0
    assert swarm.channel.rate_hz == 1.0 and swarm.channel.delay_s == 0.2  # kept from the file it extends
    assert swarm.channel.outages[0].system_id == 1 and swarm.channel.outages[0].end_s == 20.0
    assert len(swarm.vehicles) == 3 and swarm.timeout_s == 4.5


@pytest.mark.parametrize(
    ("text", "key", "why"),
    [
        ("[acoustic]\nloss = 1.5\n", "acoustic.loss", "1"),
        ("[acoustic]\nrate_hz = 0\n", "acoustic.rate_hz", ""),
        ("[[acoustic.outage]]\nsystem_id = 7\nstart_s = 1.0\nend_s = 2.0\n", "system_id", "no vehicle 7"),
        ("[[acoustic.outage]]\nsystem_id = 1\nstart_s = 3.0\nend_s = 2.0\n", "end_s", "after start_s"),
        ("[formation]\ntimout_s = 3\n", "formation", "unknown key"),
        ("[leader]\nwaypoints = [[0, 0, -1]]\n", "waypoints[0]", "down_m"),
        ('[[vehicle]]\nrole = "leader"\n[[vehicle]]\nrole = "leader"\ninitial_eta = [9, 9, 1, 0, 0, 0]\n', "vehicle", "exactly one leader"),
        ('[[vehicle]]\nrole = "leader"\n[[vehicle]]\nrole = "follower"\n', "slot_m", "required"),
        ('[[vehicle]]\nrole = "leader"\n[[vehicle]]\nrole = "follower"\nslot_m = [-1, 0, 0]\ninitial_eta = [0.5, 0, 1, 0, 0, 0]\n', "vehicle",
         "0.50 m apart"),
        ('[[vehicle]]\nrole = "leader"\nvehicle = "bluerov2"\n', "vehicle", "needs a base scenario"),
        ('[[vehicle]]\nrole = "captain"\n', "role", ""),
    ],
)
def test_bad_files_are_refused_by_key(tmp_path, text, key, why):
    with pytest.raises(ConfigError, match=f"(?s){key.replace('[', '.').replace(']', '.')}.*{why}") as err:
        load_swarm(_write(tmp_path, text))
    assert str(tmp_path / "swarm.toml") in str(err.value)
