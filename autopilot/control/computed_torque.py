"""The seed's model-dependent law (Theorem 1) in its computed-torque form (DESIGN.md §3).

    a = eta_ddot_d + K_d (eta_dot_d - eta_dot) + K_p (eta_d - eta)
    nu_dot_d = J(eta)⁻¹ (a - J_dot(eta, nu) nu)
    tau = M nu_dot_d + C(nu) nu + D(nu) nu + g(eta)

With the exact model the pose error e = eta_d - eta of every controlled axis obeys
e'' + K_d e' + K_p e = 0: exponentially stable for positive K_p, K_d. The seed's Eq. (4)
as printed is not a usable law; this is the form Theorem 1 intends.

When only some axes are controlled (the seed's x, y, z, psi), the wrench components that
drive the others (roll and pitch moments) are left at zero and the actuated ones are solved
for so that the controlled rows of eta_ddot still equal a (see ``kernels.computed_torque``):
at fidelity ``seed`` this is the formula above exactly; at ``full`` it stays exact while the
Munk moments of C_A(nu) roll and pitch the vehicle, which zeroing two rows of the formula
above would not be. The law's model may differ from the plant's (a model-error study); it
never sees the current.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from autopilot.control import kernels
from autopilot.control.base import ControlLaw, LawOutput, VehicleState, register_law
from autopilot.control.gains import MatchedDynamics
from autopilot.errors import ConfigError, SingularityError
from autopilot.model.kinematics import check_pitch
from autopilot.model.vehicle import VehicleModel
from autopilot.reference import ReferenceSample
from autopilot.linalg import all_finite


@register_law("computed-torque")
class ComputedTorque(ControlLaw):
    """Computed torque with diagonal K_p (1/s²) and K_d (1/s) per eta axis (6,)."""

    def __init__(self, model: VehicleModel, axes: tuple[str, ...], kp: np.ndarray, kd: np.ndarray):
        super().__init__(axes)
        self.model = model
        self.kp = _positive(kp, self.mask, "kp")
        self.kd = _positive(kd, self.mask, "kd")
        self.controlled = np.flatnonzero(self.mask).astype(np.int64)
        # the wrench component that drives each controlled axis (x by X, ..., psi by N)
        self.actuated = self.controlled.copy()

    @classmethod
    def from_config(
        cls,
        *,
        model: VehicleModel,
        axes: tuple[str, ...],
        dynamics: MatchedDynamics,
        overrides: dict[str, np.ndarray] | None = None,
    ) -> "ComputedTorque":
        kp, kd = dynamics.computed_torque()
        overrides = overrides or {}
        return cls(model, axes, overrides.get("kp", kp), overrides.get("kd", kd))

    def compute(self, t: float, state: VehicleState, reference: ReferenceSample, memory: Any = None) -> LawOutput:
        eta, nu = state
        check_pitch(float(eta[4]))
        tau = kernels.computed_torque(
            eta, nu, reference.eta, reference.eta_dot, reference.eta_ddot, self.kp, self.kd, self.controlled, self.actuated, self.model.packed
        )
        if not all_finite(tau):
            raise SingularityError(
                f"at roll {math.degrees(eta[3]):.2f} deg, pitch {math.degrees(eta[4]):.2f} deg the actuated wrench "
                f"({', '.join('XYZKMN'[i] for i in self.actuated)}) cannot drive the controlled axes ({', '.join(self.axes)})"
            )
        return LawOutput(tau, memory)

    def gains(self) -> dict[str, list[float]]:
        idx = np.flatnonzero(self.mask)
        return {"kp": self.kp[idx].tolist(), "kd": self.kd[idx].tolist()}

    def compiled_form(self) -> tuple:
        from autopilot.compiled_cycle import LAW_COMPUTED_TORQUE

        return LAW_COMPUTED_TORQUE, np.vstack((self.kp, self.kd)), np.vstack((self.controlled, self.actuated)), self.model.packed


def _positive(values: np.ndarray, mask: np.ndarray, name: str) -> np.ndarray:
    """Six gains over eta, zeroed off the controlled axes; > 0 and finite on them."""
    values = np.asarray(values, dtype=np.float64)
    if values.shape != (6,):
        raise ConfigError(f"must have one gain per axis (6), got shape {values.shape}", key=name)
    values = values * mask
    if not np.all(np.isfinite(values)) or np.any(values[mask > 0] <= 0.0):
        raise ConfigError(f"gains must be finite and > 0 on the controlled axes, got {values[mask > 0].tolist()}", key=name)
    return np.ascontiguousarray(values)
