"""The seed's model-independent PD law, Eq. (8), in the stabilising sign.

    tau = J(eta)ᵀ [Gamma1 (eta_d - eta) + Gamma2 (eta_dot_d - eta_dot)]

The seed prints tau = -Gamma1 eta~ - Gamma2 nu~; with the error defined as
eta~ = eta_d - eta (as in its Eq. 3) that sign is destabilising, so the sign here is +
on e = eta_d - eta: a vehicle short of its set-point is pushed towards it. No M, C, D or g
terms: a steady weight W - B leaves a steady depth error (W - B) / Gamma1_z.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from autopilot.control import kernels
from autopilot.control.base import ControlLaw, LawOutput, VehicleState, register_law
from autopilot.control.computed_torque import _positive
from autopilot.control.gains import MatchedDynamics
from autopilot.errors import ConfigError
from autopilot.model.kinematics import check_pitch
from autopilot.model.vehicle import VehicleModel
from autopilot.reference import ReferenceSample


@register_law("pd")
class PD(ControlLaw):
    """PD on the NED pose error, mapped to body by Jᵀ; Gamma1 (N/m, N m/rad), Gamma2 (N s/m, N m s/rad)."""

    def __init__(self, axes: tuple[str, ...], gamma1: np.ndarray, gamma2: np.ndarray):
        super().__init__(axes)
        self.gamma1 = _positive(gamma1, self.mask, "gamma1")
        gamma2 = np.asarray(gamma2, dtype=np.float64)
        if gamma2.shape == (6,):
            gamma2 = gamma2 * self.mask
        if gamma2.shape != (6,) or not np.all(np.isfinite(gamma2)) or np.any(gamma2 < 0):
            raise ConfigError(f"must be six finite gains >= 0, got {gamma2.tolist()}", key="gamma2")
        self.gamma2 = np.ascontiguousarray(gamma2)

    @classmethod
    def from_config(
        cls,
        *,
        model: VehicleModel,
        axes: tuple[str, ...],
        dynamics: MatchedDynamics,
        overrides: dict[str, np.ndarray] | None = None,
    ) -> "PD":
        gamma1, gamma2 = dynamics.pd(np.diag(model.arrays.M), model.arrays.d_lin)
        overrides = overrides or {}
        return cls(axes, overrides.get("gamma1", gamma1), overrides.get("gamma2", gamma2))

    def compute(self, t: float, state: VehicleState, reference: ReferenceSample, memory: Any = None) -> LawOutput:
        eta, nu = state
        check_pitch(float(eta[4]))
        tau = kernels.pd(eta, nu, reference.eta, reference.eta_dot, self.gamma1, self.gamma2)
        return LawOutput(tau, memory)

    def gains(self) -> dict[str, list[float]]:
        idx = np.flatnonzero(self.mask)
        return {"gamma1": self.gamma1[idx].tolist(), "gamma2": self.gamma2[idx].tolist()}

    def compiled_form(self) -> tuple:
        from autopilot.compiled_cycle import LAW_PD

        no_indices = np.zeros((2, 0), dtype=np.int64)
        return LAW_PD, np.vstack((self.gamma1, self.gamma2)), no_indices, np.zeros(1)
