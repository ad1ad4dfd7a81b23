"""Gains that give two laws the same closed-loop natural frequency and damping.

Per controlled axis i with natural frequency omega_i and damping ratio zeta_i:

- computed torque: K_p = omega², K_d = 2 zeta omega (the error obeys e'' + K_d e' + K_p e = 0);
- PD, on the model linearised at rest, m_i e'' + d_i e' = u: Gamma1 = m_i omega²,
  Gamma2 = 2 zeta omega m_i - d_i (floored at 0), with m_i = M_ii and d_i the linear damping
  of the same body axis (surge for x, sway for y, heave for z, yaw for psi; exact at psi = 0,
  an approximation in x and y at other headings).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from autopilot.errors import ConfigError


@dataclass(frozen=True)
class MatchedDynamics:
    """Desired closed-loop second-order dynamics per eta axis, each (6,)."""

    natural_frequency_rad_s: np.ndarray
    damping_ratio: np.ndarray

    def __post_init__(self) -> None:
        for name in ("natural_frequency_rad_s", "damping_ratio"):
            values = np.asarray(getattr(self, name), dtype=np.float64)
            if values.shape != (6,) or not np.all(np.isfinite(values)) or np.any(values < 0):
                raise ConfigError(f"must be six finite values >= 0 (0 on uncontrolled axes), got {values.tolist()}", key=name)
            object.__setattr__(self, name, values)

    def computed_torque(self) -> tuple[np.ndarray, np.ndarray]:
        w, z = self.natural_frequency_rad_s, self.damping_ratio
        return w * w, 2.0 * z * w

    def pd(self, mass_diagonal: np.ndarray, linear_damping: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        w, z = self.natural_frequency_rad_s, self.damping_ratio
        gamma1 = mass_diagonal * w * w
        gamma2 = np.maximum(2.0 * z * w * mass_diagonal - linear_damping, 0.0)
        return gamma1, gamma2
