"""What every control law takes and returns, and the registry laws are found by name in.

A law maps the *estimated* vehicle state and a reference to a body wrench:

    compute(t, state, reference, memory) -> LawOutput(tau_body, memory)

``memory`` is the law's explicit state (an integrator, a filter); laws without memory
take and return ``None``. Laws are built by :func:`build_law` from their registered name.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np

from autopilot.errors import ConfigError
from autopilot.registry import Registry
from autopilot.reference import ReferenceSample

#: The pose axes by name, in eta's order.
AXES = ("x", "y", "z", "phi", "theta", "psi")
#: Indices of eta that are angles, whose errors are wrapped to (-pi, pi].
ANGLE_AXES = (3, 4, 5)
#: The seed's controlled degrees of freedom.
SEED_AXES = ("x", "y", "z", "psi")


class VehicleState(NamedTuple):
    """Pose in NED and velocity in body, each (6,), SI units and rad."""

    eta_ned: np.ndarray
    nu_body: np.ndarray


@dataclass(frozen=True)
class LawOutput:
    """A law's answer: the body wrench [X, Y, Z, K, M, N] (N, N m) and its next memory."""

    tau_body: np.ndarray
    memory: Any = None


def axis_mask(axes: tuple[str, ...] | list[str]) -> np.ndarray:
    """1.0 for each controlled axis of eta, 0.0 for the others (6,)."""
    unknown = [a for a in axes if a not in AXES]
    if unknown:
        raise ConfigError(f"unknown axes {unknown}; allowed: {', '.join(AXES)}", key="controlled_axes")
    return np.array([1.0 if name in axes else 0.0 for name in AXES])


class ControlLaw(ABC):
    """A control law over the controlled axes ``axes`` (names from :data:`AXES`)."""

    name: str = ""

    def __init__(self, axes: tuple[str, ...]):
        self.axes = tuple(axes)
        self.mask = axis_mask(self.axes)

    def initial_memory(self) -> Any:
        return None

    def compiled_form(self) -> tuple | None:
        """(kind, gains (2, 6), indices (2, k), packed model) for the compiled cycle
        (:mod:`autopilot.compiled_cycle`), which then computes this law's wrench with the
        same kernel; None (the default) for a law it does not know: the loop then flies
        the law through :meth:`compute`."""
        return None

    @abstractmethod
    def compute(self, t: float, state: VehicleState, reference: ReferenceSample, memory: Any = None) -> LawOutput:
        """Body wrench for ``state`` tracking ``reference`` at time ``t`` (s)."""

    @abstractmethod
    def gains(self) -> dict[str, list[float]]:
        """The gains in use, per controlled axis, for reports and the parameter protocol."""


#: Law factories by the name used in configs. Each takes (model, axes, dynamics, overrides).
LAWS: Registry = Registry("control law", factory_attribute="from_config")

register_law = LAWS.register


def build_law(name: str, **kwargs: Any) -> ControlLaw:
    """The law registered as ``name``, built with the factory's keyword arguments."""
    return LAWS.build(name, **kwargs)
