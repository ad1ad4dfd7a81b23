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


def _every_kind() -> tuple[SensorModel, ...]:
    """A suite with every kind, each with what makes its draws and its schedule differ: bias
    random walks, random dropouts, dropout windows, an IMU off the origin, rates that do not
    divide the step, a GPS that crosses its depth cut-off."""
    def model(name, kind, rate_hz, sigma, **extra):
        return SensorModel(name, kind, rate_hz, np.asarray(sigma, dtype=np.float64), **extra)

    walk = {"bias_sigma": np.array([0.01, 0.02, 0.03]), "bias_walk": np.array([0.001, 0.002, 0.003])}
    return (
        model("pressure", "pressure", 20.0, [2.0], latency_s=0.02, bias_sigma=np.array([5.0]), bias_walk=np.array([0.5]),
              dropouts=((1.0, 1.3),)),
        model("ahrs", "ahrs", 50.0, [0.01, 0.01, 0.02], latency_s=0.01, dropout_probability=0.1, **walk),
        model("gyro", "gyro", 77.0, [0.001, 0.001, 0.001], **walk),
        model("imu", "imu", 50.0, [0.05, 0.05, 0.05], latency_s=0.01, position_body_m=np.array([0.3, -0.1, 0.2]),
              dropouts=((0.5, 0.6), (2.0, 2.2)), **walk),
        model("dvl", "dvl", 8.0, [0.01, 0.01, 0.02], latency_s=0.05, dropout_probability=0.2, dropouts=((1.5, 2.0),)),
        model("usbl", "usbl", 1.3, [0.5, 0.5, 0.2], latency_s=0.2, dropout_probability=0.3),
        model("gps", "gps", 5.0, [1.5, 1.5], latency_s=0.1, dropouts=((3.0, 3.5),)),
    )


def _truth(t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A manoeuvre (rolling, yawing past ±π, bobbing through the GPS cut-off), and its ν̇."""
    eta = np.array([2.0 * math.sin(0.3 * t), 1.5 * t, 0.3 + 0.4 * math.sin(1.1 * t), 0.2 * math.sin(t), 0.1, 2.5 + 0.9 * t])
    nu = np.array([0.6 * math.cos(0.3 * t), 0.2, 0.44 * math.cos(1.1 * t), 0.2 * math.cos(t), 0.05, 0.9])
    nu_dot = np.array([-0.18 * math.sin(0.3 * t), 0.0, -0.484 * math.sin(1.1 * t), -0.2 * math.sin(t), 0.0, 0.0])
    return eta, nu, nu_dot


def _fields(samples) -> list[tuple]:
    out = []
    for s in samples:
        row = [type(s).__name__]
        for value in vars(s).values():
            row += np.asarray(value).ravel().tolist() if isinstance(value, (np.ndarray, np.floating)) else [value]
        out.append(tuple(row))
    return out


@pytest.mark.parametrize("seed", [0, 7])
def test_the_compiled_measure_delivers_what_the_readable_one_does_bit_for_bit(seed):
    models = _every_kind()
    fast = SensorSuite(models, seed=seed, water_density_kg_m3=997.0, compiled=True)
    readable = SensorSuite(models, seed=seed, water_density_kg_m3=997.0, compiled=False)
    delivered, kinds = 0, set()
    for k in range(500):  # 5 s at 100 Hz
        t = round(k * 0.01, 6)
        eta, nu, nu_dot = _truth(t)
        asked = []
        fast.measure(t, eta, nu, lambda: asked.append(t) or nu_dot)  # ν̇ on demand, as the plant gives it
        readable.measure(t, eta, nu, nu_dot)
        got, expected = _fields(fast.deliver(t)), _fields(readable.deliver(t))
        assert got == expected, f"t = {t}"
        assert len(asked) <= 1
        delivered += len(got)
        kinds |= {row[0] for row in got}
    assert fast._rng.bit_generator.state == readable._rng.bit_generator.state  # the same draws, no more
    assert kinds == {"PressureSample", "AttitudeSample", "GyroSample", "ImuSample", "DvlSample", "UsblSample", "GpsSample"}
    assert delivered > 5 * (20 + 50 + 50)  # the comparison saw the samples (a few hundred)


def test_the_compiled_measure_skips_what_the_readable_one_skips():
    """Random dropouts, windows and the GPS's depth cut-off each drop samples; the compiled
    suite drops the same ones (the counts per kind, not only the samples that came)."""
    models = _every_kind()
    counts = {}
    for compiled in (True, False):
        suite = SensorSuite(models, seed=3, compiled=compiled)
        seen = {m.kind: 0 for m in models}
        for k in range(400):
            t = round(k * 0.01, 6)
            eta, nu, nu_dot = _truth(t)
            suite.measure(t, eta, nu, nu_dot)
            for s in suite.deliver(t):
                seen[next(m.kind for m in models if m.name == s.sensor)] += 1
        counts[compiled] = seen
    assert counts[True] == counts[False]
    assert counts[True]["gps"] < 5 * 4  # under water for part of the run, and 0.5 s in a window
    assert counts[True]["ahrs"] < 50 * 4  # 10 % dropped at random
