"""Constrained allocation with an axis priority: lexicographic bounded least squares.

When the pseudo-inverse solution lies within every thruster's limits it is returned as it
is (it is exact and of least weighted norm). Otherwise the allocator solves, level by level
of the priority list (default: roll and pitch, then depth and heading, then surge and sway),

    level l:  min_f ‖B_l f - tau_l‖²   s.t.  f_min <= f <= f_max,  B_j f = achieved_j for j < l

so a lower level gives way entirely before a higher one loses anything, and finally takes
the least weighted norm among those optima. Each stage is a small convex QP solved exactly by
a primal active-set method (``kernels.box_qp``): the limits hold exactly and the priority
axes are kept to round-off whenever they are feasible. No weights between levels are tuned.
"""

from __future__ import annotations

import numpy as np

from autopilot.allocation import kernels
from autopilot.allocation.base import Allocation, Allocator, checked_wrench, not_finite, register_allocator
from autopilot.allocation.effectiveness import AXIS_TO_WRENCH, WRENCH, ThrusterLayout
from autopilot.allocation.pseudo_inverse import weighted_pseudo_inverse
from autopilot.errors import ConfigError

#: Roll and pitch (where controlled) first, then depth and heading, then the horizontal
#: position: a vehicle that gives up its roll and pitch moments to push harder in depth or
#: forwards tumbles (the BlueROV2 Heavy on the seed's paths did, with attitude ranked lower).
DEFAULT_PRIORITY = (("phi", "theta"), ("z", "psi"), ("x", "y"))


@register_allocator("priority")
class PriorityAllocator(Allocator):
    def __init__(
        self,
        layout: ThrusterLayout,
        axes: tuple[str, ...],
        *,
        priority: tuple[tuple[str, ...], ...] | list[list[str]] = DEFAULT_PRIORITY,
        weights: np.ndarray | None = None,
    ):
        super().__init__(layout, axes)
        w = np.ones(layout.n) if weights is None else np.asarray(weights, dtype=np.float64)
        if w.shape != (layout.n,) or np.any(~np.isfinite(w)) or np.any(w <= 0):
            raise ConfigError(f"thruster weights must be {layout.n} finite numbers > 0", key="weights")
        self.weights = w
        self.priority = self._levels(priority)
        self.P = weighted_pseudo_inverse(layout.B[self.dofs, :], w)
        self._B_rows = np.ascontiguousarray(layout.B[self.dofs, :])
        self._level_of_row = np.array([self._level(d) for d in self.dofs], dtype=np.int64)
        self._B = np.ascontiguousarray(layout.B)
        self._max_iter = 4 * layout.n + 20

    def _levels(self, priority) -> list[list[int]]:
        levels: list[list[int]] = []
        seen: set[int] = set()
        for level in priority:
            rows = []
            for axis in level:
                if axis not in AXIS_TO_WRENCH:
                    raise ConfigError(f"unknown axis {axis!r} in the priority list", key="priority")
                d = WRENCH.index(AXIS_TO_WRENCH[axis])
                if d in self.dofs and d not in seen:
                    rows.append(d)
                    seen.add(d)
            if rows:
                levels.append(rows)
        rest = [int(d) for d in self.dofs if d not in seen]
        if rest:  # controlled DOFs not named in the priority list come last
            levels.append(rest)
        return levels

    def _level(self, dof: int) -> int:
        return next(level for level, rows in enumerate(self.priority) if dof in rows)

    def compiled_form(self) -> tuple:
        from autopilot.compiled_cycle import ALLOCATE_PRIORITY

        lo, hi = np.ascontiguousarray(self.layout.f_min, dtype=np.float64), np.ascontiguousarray(self.layout.f_max, dtype=np.float64)
        return ALLOCATE_PRIORITY, self.P, self.dofs, self._B, lo, hi, self._B_rows, self._level_of_row, self.weights, self._max_iter

    def allocate(self, tau_body: np.ndarray) -> Allocation:
        tau = checked_wrench(tau_body)
        lo, hi = self.layout.f_min, self.layout.f_max
        x0, achieved, clipped, finite = kernels.pinv_allocate(self.P, self.dofs, tau, self._B, lo, hi)
        if not finite:
            raise not_finite(tau)
        if not clipped.any():
            return Allocation(x0, achieved, clipped)
        x, _, _ = kernels.lexicographic(self._B_rows, self._level_of_row, tau[self.dofs], self.weights, lo, hi, x0, self._max_iter)
        forces, achieved, _ = kernels.clip_and_wrench(x, self._B, lo, hi)
        tol = 1e-9 * (hi - lo)
        saturated = (forces >= hi - tol) | (forces <= lo + tol)
        return Allocation(forces, achieved, saturated)
