"""The plant: the shared vehicle model integrated with a fixed-step RK4 under a held wrench.

The plant is deterministic: the same model, step size, initial state, current and inputs
give the same trajectory bit for bit. The input is the body wrench tau itself, so the plant
stays one model for both actuator modes: with thrusters, :mod:`sitl.thrusters` turns the wire
commands into the wrench (lag, saturation, wiring) before it gets here; with ideal actuators
the law's wrench is applied as it is.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from autopilot.errors import AuvbridgeError
from autopilot.model.kinematics import check_pitch
from autopilot.model.vehicle import VehicleModel
from autopilot.linalg import all_finite
from sitl.environment import Current
from sitl.integrators import rk4_vehicle_step


class PlantError(AuvbridgeError, ValueError):
    """The plant was given an input it cannot integrate (NaN wrench, bad shape) or diverged."""


@dataclass(frozen=True)
class PlantState:
    """Truth at time ``t`` (s): pose in NED and velocity in body, each (6,)."""

    t: float
    eta_ned: np.ndarray
    nu_body: np.ndarray


class Plant:
    """Integrates ``model`` with step ``step_s`` (s) from ``eta0`` (NED) and ``nu0`` (body)."""

    def __init__(
        self,
        model: VehicleModel,
        step_s: float,
        *,
        eta0: np.ndarray | None = None,
        nu0: np.ndarray | None = None,
        current: Current | None = None,
        t0: float = 0.0,
    ):
        if not (math.isfinite(step_s) and step_s > 0.0):
            raise PlantError(f"step_s must be finite and > 0, got {step_s!r}")
        if current is not None and not model.supports_current:
            raise PlantError(f"a current needs fidelity 'full'; the plant's model is {model.fidelity!r}")
        self.model = model
        self.step_s = float(step_s)
        self.current = current
        self._x = np.zeros(12)
        if eta0 is not None:
            self._x[0:6] = _finite(eta0, 6, "eta0")
        if nu0 is not None:
            self._x[6:12] = _finite(nu0, 6, "nu0")
        check_pitch(float(self._x[4]), integrated=True)
        self._t0 = float(t0)
        self._steps = 0
        self._zero_current = np.zeros(3)

    @property
    def t(self) -> float:
        return self._t_after(self._steps)

    @property
    def next_t(self) -> float:
        """:attr:`t` after the next step."""
        return self._t_after(self._steps + 1)

    def _t_after(self, steps: int) -> float:
        # computed from the step count so that a long run does not accumulate round-off
        return self._t0 + steps * self.step_s

    @property
    def state(self) -> PlantState:
        return PlantState(self.t, self._x[0:6].copy(), self._x[6:12].copy())

    def current_ned(self) -> np.ndarray:
        return self._zero_current if self.current is None else self.current.velocity_ned(self.t)

    def step(self, tau_body: np.ndarray) -> PlantState:
        """Advance one step with the body wrench held constant; returns the new truth."""
        self.advance(tau_body)
        return self.state

    def advance(self, tau_body: np.ndarray) -> None:
        """:meth:`step` without building the returned state (the runner's hot path)."""
        tau = np.asarray(tau_body, dtype=np.float64)
        if tau.shape != (6,):
            raise PlantError(f"tau_body must have shape (6,), got {tau.shape}")
        if not all_finite(tau):
            raise PlantError(f"tau_body must be finite, got {tau.tolist()}")
        x = rk4_vehicle_step(self._x, tau, self.current_ned(), self.step_s, self.model.packed)
        if not all_finite(x):
            raise PlantError(f"the plant diverged at t = {self.t:.6g} s (state not finite)")
        check_pitch(x[4], integrated=True)
        self._x = x
        self._steps += 1

    @property
    def eta_ned(self) -> np.ndarray:
        """Current pose, a read-only view (copy it to keep it past the next step)."""
        view = self._x[0:6]
        view.flags.writeable = False
        return view

    @property
    def nu_body(self) -> np.ndarray:
        view = self._x[6:12]
        view.flags.writeable = False
        return view


def _finite(value: np.ndarray, n: int, name: str) -> np.ndarray:
    arr = np.asarray(value, dtype=np.float64)
    if arr.shape != (n,) or not np.all(np.isfinite(arr)):
        raise PlantError(f"{name} must be {n} finite numbers, got {value!r}")
    return arr
