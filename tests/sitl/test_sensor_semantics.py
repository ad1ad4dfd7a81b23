"""The plant's sensors mean what real ones do: the IMU's specific force from ν̇, gravity and
its lever arm; one water density and one GPS depth cut-off per scenario, shared by the
plant's buoyancy, its pressure sensor and the filter; the HIL scenarios carry an IMU."""

from __future__ import annotations

import math
import tomllib

import numpy as np
import pytest

from autopilot.configfiles import PROJECT_CONFIGS
from autopilot.model.constants import GRAVITY
from sitl.scenario import load_scenario
from sitl.sensors import SensorModel, SensorSuite, specific_force_body
from sitl.swarm import is_swarm_file
from sitl.vehicle_sim import SimulatedVehicle

#: every single-vehicle scenario (a swarm file holds several, each checked by its own tests)
SCENARIOS = sorted(p.stem for p in (PROJECT_CONFIGS / "scenarios").glob("*.toml") if not is_swarm_file(p))
HIL_SCENARIOS = ["seed-path1-t200", "seed-path2-t200", "bluerov2-heavy-path1", "bluerov2-heavy-path2", "bluerov2-heavy-mission"]


def test_at_rest_an_accelerometer_reads_minus_g_up_the_body_z():
    zero = np.zeros(6)
    np.testing.assert_allclose(specific_force_body(zero, zero, zero, np.zeros(3)), [0.0, 0.0, -GRAVITY], atol=1e-12)
    rolled = np.array([0.0, 0.0, 0.0, math.pi / 2, 0.0, 0.3])  # on its side: gravity along body y
    np.testing.assert_allclose(specific_force_body(rolled, zero, zero, np.zeros(3)), [0.0, -GRAVITY, 0.0], atol=1e-12)


def test_the_lever_arm_adds_centripetal_and_angular_acceleration():
    r = 0.5
    eta = np.zeros(6)
    nu = np.array([0.0, 0.0, 0.0, 0.0, 0.0, r])  # yawing at r rad/s
    nu_dot = np.array([0.2, 0.0, 0.0, 0.0, 0.0, 0.1])
    arm = np.array([0.4, 0.0, 0.0])
    f = specific_force_body(eta, nu, nu_dot, arm)
    # v̇ + ω̇ × r + ω × (ω × r) − g_body: 0.2 − r²·0.4 along x, 0.1·0.4 along y, −g along z
    np.testing.assert_allclose(f, [0.2 - r * r * 0.4, 0.1 * 0.4, -GRAVITY], atol=1e-12)


def test_an_imu_needs_the_plant_acceleration():
    suite = SensorSuite((SensorModel("imu", "imu", 50.0, np.zeros(3)),), seed=0)
    with pytest.raises(ValueError, match="nu_dot"):
        suite.measure(0.0, np.zeros(6), np.zeros(6))


def test_the_imu_sees_the_vehicle_accelerate_under_vertical_thrust():
    scenario = load_scenario(PROJECT_CONFIGS / "scenarios" / "bluerov2-heavy-path1.toml")
    vehicle = SimulatedVehicle(scenario)
    imu, w_dot = [], {}
    for _ in range(100):
        w_dot[round(vehicle.t * 1e6)] = vehicle.nu_dot_body[2]
        imu += [s for s in vehicle.sense() if type(s).__name__ == "ImuSample"]
        vehicle.advance(np.array([0.0, 0.0, 60.0, 0.0, 0.0, 0.0]))  # 60 N down, from rest
    # heading down faster and faster, the accelerometer reads less than g up: f_z = ẇ − g
    assert max(s.specific_force_body[2] for s in imu) > -GRAVITY + 0.5
    for s in imu:
        assert s.specific_force_body[2] == pytest.approx(w_dot[round(s.t * 1e6)] - GRAVITY, abs=0.25)  # 5 σ of its noise


@pytest.mark.parametrize("name", SCENARIOS)
def test_one_water_density_and_one_gps_cut_off_per_scenario(name):
    scenario = load_scenario(PROJECT_CONFIGS / "scenarios" / f"{name}.toml")
    filt = scenario.estimation.filter
    vehicle_file = PROJECT_CONFIGS / "vehicles" / f"{scenario.vehicle.name}.toml"
    restoring = tomllib.loads(vehicle_file.read_text()).get("restoring", {})
    if "displaced_volume_m3" in restoring:  # buoyancy from a density: the same water
        assert restoring["water_density_kg_m3"] == filt.water_density_kg_m3, vehicle_file
    if scenario.estimation.mode == "ekf":
        suite = SimulatedVehicle(scenario).suite
        assert suite.water_density_kg_m3 == filt.water_density_kg_m3
        assert suite.gps_max_depth_m == filt.gps_max_depth_m


@pytest.mark.parametrize("name", HIL_SCENARIOS)
def test_the_hil_scenarios_carry_an_imu(name):
    scenario = load_scenario(PROJECT_CONFIGS / "scenarios" / f"{name}.toml")
    assert [m.kind for m in scenario.estimation.sensors].count("imu") == 1
