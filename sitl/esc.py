"""Simulated DroneCAN ESCs: what a vehicle's ESCs do with ``RawCommand``.

Each ESC takes its entry of the newest RawCommand (±8191, its index = its place in the
array), turns it into the pulse its thruster model takes (neutral ± half range, as the
command codec's ``raw_command`` is made), and holds it; when commands stop for longer
than ``timeout_s`` (200 ms by default, as DroneCAN ESC firmware does) it stops the motor.
It reports what an ``esc.Status`` carries. RPM and current come from the thrust by the
propeller laws (thrust ∝ rpm², shaft power ∝ thrust^1.5) scaled to the Blue Robotics T200
table at 16 V: 5.25 kgf forward at 3533 rpm and 23.8 A, 4.07 kgf reverse at 3465 rpm and
24.3 A.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from autopilot.allocation import ThrusterLayout
from autopilot.model.constants import GRAVITY
from autopilot.model.thrust_curve import RAW_COMMAND_MAX

T200_FORWARD = (5.25 * GRAVITY, 3533.0, 23.83)  # N, rpm, A at full forward, 16 V
T200_REVERSE = (4.07 * GRAVITY, 3465.0, 24.30)
SUPPLY_V = 16.0
DEFAULT_TIMEOUT_S = 0.2


@dataclass(frozen=True)
class EscReport:
    index: int
    rpm: float
    voltage_v: float
    current_a: float
    temperature_k: float
    power_pct: float
    error_count: int


class SimulatedEscs:
    """The ESCs of ``layout``'s thrusters, in its order."""

    def __init__(self, layout: ThrusterLayout, *, timeout_s: float = DEFAULT_TIMEOUT_S):
        if not timeout_s > 0:
            raise ValueError(f"timeout_s must be > 0, got {timeout_s!r}")
        self.layout = layout
        self.timeout_s = float(timeout_s)
        curves = [t.curve for t in layout.thrusters]
        self.neutral = np.array([c.neutral_pwm_us for c in curves])
        self.half_range = np.array([c.half_range_us for c in curves])
        self._raw = np.zeros(layout.n)
        self._last_command_t: float | None = None
        self.commands = 0
        self.timeouts = 0
        self.short_commands = 0
        self._timed_out = True

    def command(self, raw: list[int], t: float) -> None:
        """A RawCommand arrived at ``t``; ESCs beyond its length keep their last command
        (and time out with the rest)."""
        n = min(len(raw), self.layout.n)
        if n < self.layout.n:
            self.short_commands += 1
        self._raw[:n] = np.clip(np.asarray(raw[:n], dtype=np.float64), -RAW_COMMAND_MAX, RAW_COMMAND_MAX)
        self._last_command_t = t
        self._timed_out = False
        self.commands += 1

    def timed_out(self, t: float) -> bool:
        out = self._last_command_t is None or t - self._last_command_t > self.timeout_s
        if out and not self._timed_out:
            self.timeouts += 1
        self._timed_out = out
        return out

    def pwm_us(self, t: float) -> np.ndarray:
        """The pulse each thruster sees at ``t`` (neutral once timed out)."""
        if self.timed_out(t):
            return self.neutral.copy()
        return self.neutral + self._raw / RAW_COMMAND_MAX * self.half_range

    def reports(self, thrust_n: np.ndarray, t: float) -> list[EscReport]:
        power = 0.0 if self.timed_out(t) else 1.0
        out = []
        for i, thrust in enumerate(np.asarray(thrust_n, dtype=np.float64)):
            full, rpm_full, amps_full = T200_FORWARD if thrust >= 0 else T200_REVERSE
            share = min(abs(thrust) / full, 1.0)
            rpm = math.copysign(rpm_full * math.sqrt(share), thrust)
            current = amps_full * share**1.5
            out.append(EscReport(i, rpm, SUPPLY_V, current, 293.15 + 0.5 * current, 100.0 * power * abs(self._raw[i]) / RAW_COMMAND_MAX, 0))
        return out
