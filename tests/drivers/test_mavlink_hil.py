"""HIL codecs as round trips through real packing and parsing (no sockets): what the plant
encodes is what the autopilot decodes, to float32 precision, in MAVLink's own units."""

from __future__ import annotations

import math

import numpy as np
import pytest

from autopilot.estimation import DvlSample, GpsSample, UsblSample
from drivers.mavlink import DatagramParser, dialect
from drivers.mavlink import hil


def through_the_wire(msg):
    mav = dialect.MAVLink(None, 1, 1)
    (decoded,) = DatagramParser().parse(bytes(msg.pack(mav)))
    return decoded


def test_hil_sensor_round_trip_in_mavlink_units():
    f = np.array([0.1, -0.2, -9.81])
    w = np.array([0.01, -0.02, 0.3])
    msg = through_the_wire(hil.hil_sensor(12.345678, specific_force_body=f, rates_body=w, pressure_pa=201_325.0, temperature_c=11.0))
    assert msg.time_usec == 12_345_678
    assert msg.abs_pressure == pytest.approx(2013.25)  # hPa on the wire
    samples = {type(s).__name__: s for s in hil.samples_from_hil_sensor(msg)}
    assert samples["PressureSample"].pressure_pa == pytest.approx(201_325.0, rel=1e-7)
    np.testing.assert_allclose(samples["GyroSample"].rates_body, w, rtol=1e-6)
    np.testing.assert_allclose(samples["ImuSample"].specific_force_body, f, rtol=1e-6)
    assert all(s.t == pytest.approx(12.345678) for s in samples.values())
    assert hil.mag_from_hil_sensor(msg) is None  # not marked fresh


def test_hil_sensor_only_fresh_fields_become_samples():
    msg = through_the_wire(hil.hil_sensor(1.0, pressure_pa=150_000.0))
    (only,) = hil.samples_from_hil_sensor(msg)
    assert only.pressure_pa == pytest.approx(150_000.0, rel=1e-7)


@pytest.mark.parametrize("valid", [True, False])
def test_dvl_as_vision_position_delta(valid):
    sample = DvlSample(3.2, np.array([0.5, -0.1, 0.02]), valid)
    back = hil.dvl_from_vision_position_delta(through_the_wire(hil.vision_position_delta(sample, 0.125)))
    assert back.t == pytest.approx(3.2) and back.valid is valid
    np.testing.assert_allclose(back.velocity_body, sample.velocity_body, rtol=1e-6, atol=1e-7)
    with pytest.raises(ValueError):
        hil.vision_position_delta(sample, 0.0)
    zero_dt = dialect.MAVLink_vision_position_delta_message(1, 0, [0, 0, 0], [1.0, 0, 0], 100.0)
    assert hil.dvl_from_vision_position_delta(zero_dt) is None  # never a division by zero


def test_usbl_as_vision_position_estimate():
    sample = UsblSample(7.0, np.array([12.5, -3.25, 9.75]))
    msg = through_the_wire(hil.vision_position_estimate(sample, sigma_m=np.array([0.5, 0.5, 0.3])))
    assert math.isnan(msg.roll) and math.isnan(msg.yaw)  # a USBL measures no attitude
    assert msg.covariance[0] == pytest.approx(0.25) and msg.covariance[11] == pytest.approx(0.09)
    back = hil.usbl_from_vision_position_estimate(msg)
    np.testing.assert_allclose(back.position_ned, sample.position_ned, rtol=1e-6)


def test_gps_round_trip_about_an_origin():
    origin = hil.Origin(47.3977, 8.5456, 408.0)
    sample = GpsSample(5.0, np.array([123.4, -56.7]))
    msg = through_the_wire(hil.hil_gps(sample, origin))
    assert msg.fix_type == 3 and msg.alt == 408_000
    back = hil.gps_from_hil_gps(msg, origin)
    np.testing.assert_allclose(back.north_east, sample.north_east, atol=0.02)  # 1e-7 deg is 1.1 cm
    # the projection is the local flat earth: 1e-5 deg of latitude is 1.113 m at any longitude
    north, _ = origin.to_local(origin.lat_deg + 1e-5, origin.lon_deg)
    assert north == pytest.approx(1.1132, abs=1e-3)
    no_fix = dialect.MAVLink_hil_gps_message(1, 1, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0)
    assert hil.gps_from_hil_gps(no_fix, origin) is None


def test_actuator_controls_round_trip_and_bad_values():
    commands = np.array([0.5, -0.25, 1.0, -1.0, 0.0, 0.125, 2.0, np.nan])
    cmd = hil.actuator_command(through_the_wire(hil.hil_actuator_controls(0.01, commands, armed=True)))
    assert cmd.armed and cmd.lockstep and cmd.t == pytest.approx(0.01)
    np.testing.assert_allclose(cmd.commands_norm[:8], [0.5, -0.25, 1.0, -1.0, 0.0, 0.125, 1.0, 0.0])
    assert np.all(cmd.commands_norm[8:] == 0.0)
    disarmed = hil.actuator_command(through_the_wire(hil.hil_actuator_controls(0.02, np.zeros(8), armed=False, lockstep=False)))
    assert not disarmed.armed and not disarmed.lockstep
    with pytest.raises(ValueError):
        hil.hil_actuator_controls(0.0, np.zeros(17), armed=True)
    # a peer's NaN or infinite control is never passed on as a thrust command
    raw = dialect.MAVLink_hil_actuator_controls_message(1, [math.nan, math.inf, -math.inf] + [0.0] * 13, 128, 1)
    np.testing.assert_array_equal(hil.actuator_command(raw).commands_norm[:3], [0.0, 1.0, -1.0])
