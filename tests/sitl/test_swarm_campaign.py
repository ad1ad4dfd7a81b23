"""A swarm campaign on Dask: the runs its grid names, rows that say what the channel did
(no loss: nothing lost; half lost: about half), and a cluster's row equal to the same run
flown alone (the runs are deterministic)."""

from __future__ import annotations

from pathlib import Path

import pytest

from autopilot.errors import ConfigError
from sitl.swarm_campaign import execute_swarm_run, load_swarm_campaign, run_swarm_campaign, swarm_of

ROOT = Path(__file__).resolve().parents[2]


def _campaign(tmp_path, grid: str = "loss = [0.0, 0.5]\n"):
    swarm = tmp_path / "pair.toml"
    swarm.write_text(f'extends = "{ROOT / "configs/scenarios/swarm-triangle.toml"}"\nname = "pair"\ncount = 2\n')
    path = tmp_path / "campaign.toml"
    path.write_text(f'name = "pair-loss"\nswarm = "{swarm}"\nduration_s = 12.0\nlaws = ["computed-torque"]\n[grid]\n{grid}')
    return load_swarm_campaign(path)


def test_shipped_campaign_loads():
    campaign = load_swarm_campaign("swarm-triangle-comms")
    assert len(campaign.runs()) == 2 * 2 * 3 * 2
    run = next(r for r in campaign.runs() if r.spacing == 0.5 and r.loss == 0.6 and r.delay_s == 2.0)
    swarm = swarm_of(campaign, run)
    assert swarm.channel.loss == 0.6 and swarm.channel.delay_s == 2.0
    assert list(swarm.vehicle(2).slot_m) == [-2.0, -1.5, 0.0]
    assert list(swarm.vehicle(2).scenario.initial_eta[0:3]) == [-2.0, -1.5, 1.0]  # the start scaled about the leader's


def test_bad_grid_is_refused(tmp_path):
    with pytest.raises(ConfigError, match=r"grid.loss\[1\].*\[0, 1\]"):
        _campaign(tmp_path, "loss = [0.0, 1.5]\n")


def test_campaign_on_dask(tmp_path):
    campaign = _campaign(tmp_path)
    rows = run_swarm_campaign(campaign, tmp_path / "results.csv", workers=1)
    by_loss = {r["loss"]: r for r in rows}
    assert sorted(by_loss) == [0.0, 0.5] and all(r["status"] == "ok" for r in rows)
    assert by_loss[0.0]["lost_share"] == 0.0
    assert 0.2 < by_loss[0.5]["lost_share"] < 0.8  # 12 broadcasts by each of two vehicles: a binomial's 4 sigma
    assert by_loss[0.0]["min_separation_m"] >= by_loss[0.0]["separation_bound_m"]
    alone = execute_swarm_run(campaign, next(r for r in campaign.runs() if r.loss == 0.5))
    for key in ("formation_rms_max_m", "min_separation_m", "lost_share", "holds"):
        assert alone[key] == pytest.approx(by_loss[0.5][key], rel=1e-12, abs=1e-15)
