"""Compile the pipeline before anyone can arm.

numba compiles each kernel on its first call: seconds on a fresh machine. A pilot that met
those calls in flight would stand still while armed (the filter's fusion kernels are first
called ``fusion_delay_s`` after the first samples, the allocator's constrained path at the
first saturation). So the pilot first flies a throwaway copy of its own autopilot on
synthetic samples of every sensor it has, long enough to fuse each, through every law it
may be switched to, through the modes' different axis sets, and through a saturating
allocation. The filter's reset to a measurement (after a sensor's gate timeout, seconds of
sample time that a warm-up does not fly) is compiled by one call on a throwaway state. Nothing
of that copy survives; the kernels stay compiled (and cached on disk).
"""

from __future__ import annotations

import math

import numpy as np

from autopilot.build import build_autopilot
from autopilot.configuration import AutopilotConfig
from autopilot.estimation import kernels
from autopilot.estimation.samples import AttitudeSample, DvlSample, GpsSample, GyroSample, ImuSample, PressureSample, UsblSample
from autopilot.loop import ManualInput, Mode

GRAVITY_M_S2 = 9.81


def synthetic_samples(config: AutopilotConfig, t: float, depth_m: float = 1.0) -> list:
    """One sample of every sensor of the filter, all measured at ``t``, of a vehicle at rest
    at ``depth_m`` under the origin."""
    est = config.estimation
    if est is None:
        return []
    samples = []
    for spec in est.sensors:
        kind, name = spec.kind, spec.name
        if kind == "pressure":
            samples.append(PressureSample(t, est.surface_pressure_pa + est.water_density_kg_m3 * GRAVITY_M_S2 * depth_m, name))
        elif kind == "ahrs":
            samples.append(AttitudeSample(t, np.zeros(3), name))
        elif kind == "gyro":
            samples.append(GyroSample(t, np.zeros(3), name))
        elif kind == "imu":
            samples.append(ImuSample(t, np.array([0.0, 0.0, -GRAVITY_M_S2]), name))
        elif kind == "dvl":
            samples.append(DvlSample(t, np.zeros(3), True, name))
        elif kind == "usbl":
            samples.append(UsblSample(t, np.array([0.0, 0.0, depth_m]), name))
        elif kind == "gps":
            samples.append(GpsSample(t, np.zeros(2), name))
    return samples


def warm_up(config: AutopilotConfig, law: str) -> int:
    """Fly a throwaway copy of the pipeline (see the module docstring); the cycles flown."""
    autopilot = build_autopilot(config, law, mode=Mode.POSHOLD, armed=False)
    autopilot.arm(force=True)
    step = config.step_s
    fusion = config.estimation.fusion_delay_s if config.estimation is not None else 0.0
    steps = int(math.ceil((fusion + 0.5) / step)) + 2
    t = 0.0
    cycles = 0
    for k in range(steps):
        t = round(k * step, 6)
        autopilot.push(synthetic_samples(config, t), t)
        autopilot.cycle(t, state=None if autopilot.navigation is not None else _rest(config))
        cycles += 1
    for index in range(len(config.control.laws)):  # a ground station may switch the law in flight
        autopilot.params.set("CTL_LAW", index)
        for mode in (Mode.POSHOLD, Mode.ALT_HOLD, Mode.STABILIZE, Mode.MANUAL):
            autopilot.set_mode(mode)
            autopilot.set_manual(ManualInput(1.0, -1.0, 1.0, 1.0))  # full sticks: saturates
            t = round(t + step, 6)
            autopilot.push(synthetic_samples(config, t), t)
            autopilot.cycle(t, state=None if autopilot.navigation is not None else _rest(config))
            cycles += 1
    if autopilot.actuation is not None:  # the allocator's constrained path, whatever the modes gave
        big = np.full(6, 1e4)
        autopilot.actuation.allocator.allocate(big)
        autopilot.actuation.allocator.allocate(-big)
    if config.estimation is not None:  # the gate timeout's reset (the readable filter calls it)
        sensor = kernels.pack_sensor(np.array([2]), np.eye(1), np.zeros(1), 1.0)
        kernels.reset_packed(np.zeros(12), np.eye(12), sensor, np.ones(1))
    return cycles


def _rest(config: AutopilotConfig):
    from autopilot.control import VehicleState

    return VehicleState(np.array(config.initial_eta, dtype=np.float64), np.zeros(6))


__all__ = ["synthetic_samples", "warm_up"]
