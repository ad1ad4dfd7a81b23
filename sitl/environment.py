"""Ocean currents for the plant: irrotational, horizontal-or-not, given in NED.

``ConstantCurrent`` is a fixed velocity. ``GaussMarkovCurrent`` varies slowly: its speed
follows a first-order Gauss-Markov process V' + mu V = w around a mean (Fossen 2021,
§10.3), its direction a random walk, both driven by a seeded generator and held over each
plant step.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np


class Current(Protocol):
    def velocity_ned(self, t: float) -> np.ndarray:
        """Current velocity (3,) NED in m/s at time t; called once per plant step, in time order."""


@dataclass(frozen=True)
class ConstantCurrent:
    """A current of ``speed_m_s`` towards ``direction_rad`` (from north, clockwise), level."""

    speed_m_s: float
    direction_rad: float
    vertical_m_s: float = 0.0

    def velocity_ned(self, t: float) -> np.ndarray:
        return np.array(
            [self.speed_m_s * math.cos(self.direction_rad), self.speed_m_s * math.sin(self.direction_rad), self.vertical_m_s]
        )


@dataclass
class GaussMarkovCurrent:
    """A slowly varying current, stepped with the plant (dt from successive calls)."""

    mean_speed_m_s: float
    direction_rad: float
    time_constant_s: float = 60.0
    speed_sigma_m_s: float = 0.05
    direction_sigma_rad_per_sqrt_s: float = 0.01
    max_speed_m_s: float = 3.0
    seed: int = 0
    _rng: np.random.Generator = field(init=False, repr=False)
    _speed: float = field(init=False)
    _direction: float = field(init=False)
    _t: float | None = field(init=False, default=None)

    def __post_init__(self) -> None:
        self._rng = np.random.default_rng(self.seed)
        self._speed = self.mean_speed_m_s
        self._direction = self.direction_rad

    def velocity_ned(self, t: float) -> np.ndarray:
        if self._t is not None and t > self._t:
            dt = t - self._t
            # exact discretisation of V' = -(V - mean)/T + w, stationary std speed_sigma
            decay = math.exp(-dt / self.time_constant_s)
            noise = self.speed_sigma_m_s * math.sqrt(1.0 - decay * decay)
            self._speed = self.mean_speed_m_s + decay * (self._speed - self.mean_speed_m_s) + noise * self._rng.standard_normal()
            self._speed = min(max(self._speed, 0.0), self.max_speed_m_s)
            self._direction += self.direction_sigma_rad_per_sqrt_s * math.sqrt(dt) * self._rng.standard_normal()
        self._t = t if self._t is None else max(self._t, t)
        return np.array([self._speed * math.cos(self._direction), self._speed * math.sin(self._direction), 0.0])
