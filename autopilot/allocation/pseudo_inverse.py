"""Weighted pseudo-inverse allocation, clipped at the limits.

For the controlled rows B_s of B and positive thruster weights w (a costlier thruster has a
larger weight), the minimum-weighted-norm solution of B_s f = tau_s is

    f = P tau_s,   P = W⁻¹ B_sᵀ (B_s W⁻¹ B_sᵀ)⁻¹,   W = diag(w).

P depends on the layout alone, so it is computed once per allocator; a new layout is a new
allocator. When a force leaves its limits it is clipped, which changes the wrench: the
result reports the wrench actually achieved and which thrusters saturated.
"""

from __future__ import annotations

import numpy as np

from autopilot.allocation import kernels
from autopilot.allocation.base import Allocation, Allocator, checked_wrench, not_finite, register_allocator
from autopilot.allocation.effectiveness import ThrusterLayout
from autopilot.errors import ConfigError


def weighted_pseudo_inverse(B_s: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """P = W⁻¹ B_sᵀ (B_s W⁻¹ B_sᵀ)⁻¹ (n × k) for full-row-rank B_s (k × n)."""
    w_inv = 1.0 / weights
    BW = B_s * w_inv  # B_s W⁻¹
    return (BW.T @ np.linalg.inv(BW @ B_s.T)).copy()


@register_allocator("pseudo-inverse")
class PseudoInverseAllocator(Allocator):
    def __init__(self, layout: ThrusterLayout, axes: tuple[str, ...], *, weights: np.ndarray | None = None):
        super().__init__(layout, axes)
        w = np.ones(layout.n) if weights is None else np.asarray(weights, dtype=np.float64)
        if w.shape != (layout.n,) or not np.all(np.isfinite(w)) or np.any(w <= 0):
            raise ConfigError(f"thruster weights must be {layout.n} finite numbers > 0, got {w.tolist()}", key="weights")
        self.weights = w
        self.P = weighted_pseudo_inverse(layout.B[self.dofs, :], w)
        self._B = np.ascontiguousarray(layout.B)

    def compiled_form(self) -> tuple:
        from autopilot.compiled_cycle import ALLOCATE_PSEUDO_INVERSE

        n = self.layout.n
        lo, hi = np.ascontiguousarray(self.layout.f_min, dtype=np.float64), np.ascontiguousarray(self.layout.f_max, dtype=np.float64)
        unused_rows, unused_levels = np.zeros((1, n)), np.zeros(1, dtype=np.int64)
        return ALLOCATE_PSEUDO_INVERSE, self.P, self.dofs, self._B, lo, hi, unused_rows, unused_levels, self.weights, 0

    def allocate(self, tau_body: np.ndarray) -> Allocation:
        tau = checked_wrench(tau_body)
        forces, achieved, saturated, finite = kernels.pinv_allocate(self.P, self.dofs, tau, self._B, self.layout.f_min, self.layout.f_max)
        if not finite:
            raise not_finite(tau)
        return Allocation(forces, achieved, saturated)
