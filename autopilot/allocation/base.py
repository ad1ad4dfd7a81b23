"""What every allocator takes and returns, and the registry allocators are found by name in.

An allocator turns a body wrench into thruster forces for one :class:`ThrusterLayout` and a
set of controlled body DOFs. It reports the forces, the wrench they actually make (all six
components: what the uncontrolled DOFs get too) and which thrusters hit a limit.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass

import numpy as np

from autopilot.allocation.effectiveness import WRENCH, ThrusterLayout
from autopilot.errors import AuvbridgeError
from autopilot.registry import Registry


@dataclass(frozen=True)
class Allocation:
    """Thruster forces (n,) in N, the body wrench B f they achieve (6,), saturation flags (n,)."""

    forces_n: np.ndarray
    achieved_body: np.ndarray
    saturated: np.ndarray

    @property
    def any_saturated(self) -> bool:
        return bool(self.saturated.any())


class AllocationError(AuvbridgeError, ValueError):
    """A wrench the allocator cannot take: wrong shape, NaN or infinite."""


def checked_wrench(tau_body: np.ndarray) -> np.ndarray:
    """The wrench as six float64s (the allocation kernels then refuse a non-finite one)."""
    tau = np.asarray(tau_body, dtype=np.float64)
    if tau.shape != (6,):
        raise AllocationError(f"a body wrench has 6 components, got shape {tau.shape}")
    return tau


def not_finite(tau: np.ndarray) -> AllocationError:
    return AllocationError(f"the body wrench must be finite, got {tau.tolist()}")


class Allocator(ABC):
    """Allocates the wrench components ``dofs`` (indices into tau) over ``layout``."""

    name: str = ""

    def __init__(self, layout: ThrusterLayout, axes: tuple[str, ...]):
        self.layout = layout
        self.axes = tuple(axes)
        self.dofs = np.array(layout.wrench_dofs(self.axes), dtype=np.int64)

    @property
    def dof_names(self) -> tuple[str, ...]:
        return tuple(WRENCH[d] for d in self.dofs)

    def compiled_form(self) -> tuple | None:
        """(kind, P, dofs, B, f_min, f_max, B_rows, level_of_row, weights, max_iter) for the
        compiled cycle (:mod:`autopilot.compiled_cycle`), which then allocates with the same
        kernels; None (the default) for an allocator it does not know."""
        return None

    @abstractmethod
    def allocate(self, tau_body: np.ndarray) -> Allocation:
        """Forces for the body wrench ``tau_body`` (6,); components outside ``dofs`` are ignored.
        Raises :class:`AllocationError` for a wrench that is not six finite numbers."""


#: Allocator classes by the name used in configs; each takes (layout, axes, **options).
ALLOCATORS: Registry = Registry("allocator")

register_allocator = ALLOCATORS.register


def build_allocator(name: str, layout: ThrusterLayout, axes: tuple[str, ...], **options) -> Allocator:
    return ALLOCATORS.build(name, layout, axes, **options)
