"""Thruster forces → the commands an ESC accepts, with the autopilot-side limits.

:class:`CommandCodec` takes the allocator's forces, limits each thruster's rate of change
(``slew_rate_n_per_s``: a step in demand becomes a ramp, sparing the ESC and the power
supply) and its range, and turns them through each thruster's thrust curve into PWM µs,
normalised [-1, 1] and DroneCAN RawCommand units. A thruster wired ``reversed`` gets the
mirrored command (about neutral), as ArduSub's ``MOT_n_DIRECTION = -1`` does. Its memory
(the forces last commanded) is an explicit value passed in and returned.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from autopilot.allocation.effectiveness import ThrusterLayout
from autopilot.errors import ConfigError
from autopilot.model.thrust_curve import RAW_COMMAND_MAX


@dataclass(frozen=True)
class ThrusterCommands:
    """One command per thruster (n,), in the layout's order (channel in ``layout``)."""

    forces_n: np.ndarray  # after the slew and range limits: what the commands ask for
    pwm_us: np.ndarray  # on the wire (reversal applied)
    normalised: np.ndarray  # on the wire, [-1, 1]
    raw_command: np.ndarray  # on the wire, int, DroneCAN RawCommand units


class CommandCodec:
    """Forces (N) → commands for ``layout``; every thruster needs a thrust curve."""

    def __init__(self, layout: ThrusterLayout, *, slew_rate_n_per_s: float | np.ndarray | None = None):
        missing = [t.name for t in layout.thrusters if t.curve is None]
        if missing:
            raise ConfigError(f"thrusters without a thrust curve cannot be commanded: {', '.join(missing)}", key="thrusters.curve")
        self.layout = layout
        n = layout.n
        if slew_rate_n_per_s is None:
            self.slew = np.full(n, np.inf)
        else:
            self.slew = np.broadcast_to(np.asarray(slew_rate_n_per_s, dtype=np.float64), (n,)).copy()
            if np.any(~(self.slew > 0)):
                raise ConfigError("slew rates must be > 0 N/s", key="slew_rate_n_per_s")
        self.sign = np.array([-1.0 if t.reversed else 1.0 for t in layout.thrusters])
        curves = [t.curve for t in layout.thrusters]
        self._shared_curve = curves[0] if all(c is curves[0] for c in curves) else None
        self._curves = curves
        self.neutral = np.array([c.neutral_pwm_us for c in curves])
        self.half_range = np.array([c.half_range_us for c in curves])

    def initial_memory(self) -> np.ndarray:
        return np.zeros(self.layout.n)

    def encode(self, forces_n: np.ndarray, dt: float, memory: np.ndarray | None = None) -> tuple[ThrusterCommands, np.ndarray]:
        """Commands for ``forces_n`` (n,) one control period ``dt`` (s) after ``memory``."""
        f = np.asarray(forces_n, dtype=np.float64)
        if memory is not None:  # an infinite slew rate makes this a no-op
            step = self.slew * dt
            f = np.minimum(np.maximum(f, memory - step), memory + step)
        f = np.minimum(np.maximum(f, self.layout.f_min), self.layout.f_max)
        if self._shared_curve is not None:
            pwm = self._shared_curve.pwm(f)
        else:
            pwm = np.array([c.pwm(v)[0] for c, v in zip(self._curves, f)])
        wire = self.neutral + self.sign * (pwm - self.neutral)
        norm = np.minimum(np.maximum((wire - self.neutral) / self.half_range, -1.0), 1.0)
        raw = np.rint(norm * RAW_COMMAND_MAX).astype(np.int64)
        return ThrusterCommands(f, wire, norm, raw), f

    def neutral_commands(self) -> ThrusterCommands:
        n = self.layout.n
        return ThrusterCommands(np.zeros(n), self.neutral.copy(), np.zeros(n), np.zeros(n, dtype=np.int64))
