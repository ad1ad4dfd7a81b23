"""The straightforward pilot cycle that ours is measured against, in the same process and
on the same run: pymavlink parses a three-message frame (``ATTITUDE``,
``VISION_POSITION_DELTA``, ``HIL_SENSOR``), filterpy's plain ``KalmanFilter`` with 12
states predicts and updates on it, a PD law on the pose error makes the body wrench,
a cached pseudo-inverse allocates it to the BlueROV2 Heavy's 8 thrusters (clipped to
their limits), and pymavlink packs ``HIL_ACTUATOR_CONTROLS``.

It is what one would write first with the libraries at hand, and does less than ours
(no delayed-horizon filter, no gating, no model in the law, no priority allocation, no
thrust curve); :func:`benchmarks.sitl_mavlink.autopilot_cycle` times it per period beside
our cycle and divides.
"""

from __future__ import annotations

import math

import numpy as np
from filterpy.kalman import KalmanFilter
from pymavlink.dialects.v20 import ardupilotmega as mavlink

GRAVITY = 9.80665
RHO = 1025.0
P_SURFACE = 101325.0


def _rotation(phi: float, theta: float, psi: float) -> np.ndarray:
    """Body → NED, ZYX Euler angles."""
    cf, sf, ct, st, cp, sp = math.cos(phi), math.sin(phi), math.cos(theta), math.sin(theta), math.cos(psi), math.sin(psi)
    return np.array([
        [cp * ct, -sp * cf + cp * st * sf, sp * sf + cp * cf * st],
        [sp * ct, cp * cf + sf * st * sp, -cp * sf + st * sp * cf],
        [-st, ct * sf, ct * cf],
    ])


class ReferenceCycle:
    """One straightforward cycle per :meth:`cycle` call; :meth:`frame` makes its input (not
    timed). ``B`` (6, 8) is the thrusters' effectiveness, ``f_min``/``f_max`` (8,) their
    limits (N)."""

    def __init__(self, step_s: float, B: np.ndarray, f_min: np.ndarray, f_max: np.ndarray):
        self.step_s = step_s
        self.sender = mavlink.MAVLink(None, srcSystem=1, srcComponent=mavlink.MAV_COMP_ID_IMU)
        self.parser = mavlink.MAVLink(None)
        self.out = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
        kf = KalmanFilter(dim_x=12, dim_z=10)
        kf.F = np.eye(12)
        kf.F[0:6, 6:12] = step_s * np.eye(6)  # constant velocity in the pose's coordinates
        kf.H = np.zeros((10, 12))
        kf.H[0, 2] = 1.0  # depth
        kf.H[1:4, 3:6] = np.eye(3)  # attitude
        kf.H[4:7, 6:9] = np.eye(3)  # velocity (DVL, taken as NED rates)
        kf.H[7:10, 9:12] = np.eye(3)  # body rates (gyro, taken as Euler rates)
        kf.Q = np.eye(12) * 1e-4
        kf.R = np.diag([0.01, 1e-4, 1e-4, 1e-4, 1e-4, 1e-4, 1e-4, 1e-6, 1e-6, 1e-6])
        kf.P *= 0.1
        self.kf = kf
        self.kp = np.array([40.0, 40.0, 40.0, 10.0, 10.0, 10.0])
        self.kd = np.array([60.0, 60.0, 60.0, 5.0, 5.0, 5.0])
        self.B_pinv = np.linalg.pinv(B)
        self.f_min, self.f_max = np.asarray(f_min, dtype=np.float64), np.asarray(f_max, dtype=np.float64)
        self._z = np.zeros(10)

    def frame(self, t_s: float, eta: np.ndarray, nu: np.ndarray) -> bytes:
        """The period's datagram at ``t_s`` from the truth (6,) + (6,): three packets."""
        us = int(round(t_s * 1e6))
        dt_us = int(round(self.step_s * 1e6))
        attitude = mavlink.MAVLink_attitude_message(us // 1000, *(float(v) for v in eta[3:6]), *(float(v) for v in nu[3:6]))
        delta = mavlink.MAVLink_vision_position_delta_message(us, dt_us, [0.0, 0.0, 0.0], [float(v) * self.step_s for v in nu[0:3]], 100.0)
        pressure_hpa = (P_SURFACE + RHO * GRAVITY * float(eta[2])) / 100.0
        sensor = mavlink.MAVLink_hil_sensor_message(us, 0.0, 0.0, -GRAVITY, *(float(v) for v in nu[3:6]), 0.0, 0.0, 0.0,
                                                    pressure_hpa, 0.0, 0.0, 20.0, 0b1_1100_0111, 0)
        return b"".join(m.pack(self.sender) for m in (attitude, delta, sensor))

    def cycle(self, datagram: bytes, eta_d: np.ndarray) -> bytes:
        """Parse, filter, PD, allocate, pack: the ``HIL_ACTUATOR_CONTROLS`` packet."""
        z = self._z
        t_us = 0
        for msg in self.parser.parse_buffer(datagram) or ():
            kind = msg.get_type()
            if kind == "ATTITUDE":
                z[1], z[2], z[3] = msg.roll, msg.pitch, msg.yaw
            elif kind == "VISION_POSITION_DELTA":
                dt = msg.time_delta_usec / 1e6
                z[4], z[5], z[6] = (v / dt for v in msg.position_delta)
            elif kind == "HIL_SENSOR":
                z[0] = (msg.abs_pressure * 100.0 - P_SURFACE) / (RHO * GRAVITY)
                z[7], z[8], z[9] = msg.xgyro, msg.ygyro, msg.zgyro
                t_us = msg.time_usec
        kf = self.kf
        kf.predict()
        kf.update(z)
        x = kf.x[:, 0]  # filterpy keeps a column
        eta, eta_dot = x[0:6], x[6:12]
        error = eta_d - eta
        error[5] = (error[5] + math.pi) % (2.0 * math.pi) - math.pi
        R = _rotation(eta[3], eta[4], eta[5])
        J = np.eye(6)
        J[0:3, 0:3] = R
        tau = J.T @ (self.kp * error - self.kd * eta_dot)
        forces = np.clip(self.B_pinv @ tau, self.f_min, self.f_max)
        controls = [0.0] * 16
        for i, f in enumerate(forces):
            controls[i] = float(f / self.f_max[i] if f >= 0.0 else -f / self.f_min[i])
        msg = mavlink.MAVLink_hil_actuator_controls_message(t_us, controls, mavlink.MAV_MODE_FLAG_SAFETY_ARMED, 1)
        return msg.pack(self.out)


def reference_for(step_s: float) -> ReferenceCycle:
    """The reference cycle on the BlueROV2 Heavy's thrusters."""
    from autopilot.allocation import ThrusterLayout
    from autopilot.configfiles import load_vehicle

    layout = ThrusterLayout.from_specs(load_vehicle("bluerov2-heavy").thrusters)
    return ReferenceCycle(step_s, layout.B, layout.f_min, layout.f_max)


__all__ = ["ReferenceCycle", "reference_for"]
