"""What the thrusters can do: the 6 × n effectiveness matrix B from geometry (DESIGN.md §5).

Column i of B is the body wrench of thruster i at unit positive thrust:

    B[:, i] = [a_i, r_i × a_i]

with a_i its unit thrust axis and r_i its position in body (FRD, m), so tau = B f for the
thrust vector f (N). B is never typed in by hand. Which body degrees of freedom the layout
can act on is a property of B alone (its range), checked when a layout is asked to control
axes it cannot reach.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from autopilot.errors import ConfigError
from autopilot.model.vehicle import ThrusterSpec

#: Body wrench components, in tau's order.
WRENCH = ("X", "Y", "Z", "K", "M", "N")
#: The body wrench component that drives each pose axis (x by surge force, psi by yaw moment, ...).
AXIS_TO_WRENCH = {"x": "X", "y": "Y", "z": "Z", "phi": "K", "theta": "M", "psi": "N"}


def effectiveness_matrix(thrusters: tuple[ThrusterSpec, ...] | list[ThrusterSpec]) -> np.ndarray:
    """B (6 × n) from each thruster's position and axis."""
    if not thrusters:
        raise ConfigError("a thruster layout needs at least one thruster", key="thrusters")
    B = np.empty((6, len(thrusters)))
    for i, t in enumerate(thrusters):
        B[0:3, i] = t.axis_body
        B[3:6, i] = np.cross(t.position_body_m, t.axis_body)
    return B


def reachable(B: np.ndarray, dofs: list[int], *, tol: float = 1e-9) -> list[bool]:
    """For each body DOF index in ``dofs``: can the layout produce a pure unit wrench there,
    with the other listed DOFs held at zero? (Is e_dof in the range of B restricted to those rows?)"""
    rows = B[dofs, :]
    pinv = np.linalg.pinv(rows)
    out = []
    for k in range(len(dofs)):
        e = np.zeros(len(dofs))
        e[k] = 1.0
        out.append(bool(np.linalg.norm(rows @ (pinv @ e) - e) < tol * max(1.0, np.abs(rows).max())))
    return out


@dataclass(frozen=True)
class ThrusterLayout:
    """A vehicle's thrusters with their effectiveness matrix and thrust limits.

    ``f_min`` (negative: reverse thrust) and ``f_max`` are per thruster in N; ``B`` is 6 × n.
    Immutable: a new geometry is a new layout, and allocators cache what they derive from it.
    """

    thrusters: tuple[ThrusterSpec, ...]
    B: np.ndarray
    f_min: np.ndarray
    f_max: np.ndarray

    @classmethod
    def from_specs(cls, thrusters: tuple[ThrusterSpec, ...] | list[ThrusterSpec]) -> "ThrusterLayout":
        thrusters = tuple(thrusters)
        B = effectiveness_matrix(thrusters)
        f_min = np.array([-t.max_reverse_n for t in thrusters])
        f_max = np.array([t.max_forward_n for t in thrusters])
        for arr in (B, f_min, f_max):
            arr.flags.writeable = False
        return cls(thrusters, B, f_min, f_max)

    @property
    def n(self) -> int:
        return len(self.thrusters)

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(t.name for t in self.thrusters)

    def wrench_dofs(self, axes: tuple[str, ...] | list[str]) -> list[int]:
        """Indices into tau of the wrench components that drive ``axes``; raises if any is unreachable."""
        unknown = [a for a in axes if a not in AXIS_TO_WRENCH]
        if unknown:
            raise ConfigError(f"unknown axes {unknown}; allowed: {', '.join(AXIS_TO_WRENCH)}", key="axes")
        dofs = sorted({WRENCH.index(AXIS_TO_WRENCH[a]) for a in axes})
        ok = reachable(self.B, dofs)
        missing = [WRENCH[d] for d, good in zip(dofs, ok) if not good]
        if missing:
            acting = {WRENCH[d]: [t.name for t, col in zip(self.thrusters, self.B.T) if abs(col[d]) > 1e-9] for d in dofs}
            raise ConfigError(
                f"the thruster layout cannot act independently on {', '.join(missing)} "
                f"(needed for axes {', '.join(axes)}); thrusters acting on each: {acting}",
                key="thrusters",
            )
        return dofs
