"""Building an :class:`~autopilot.loop.Autopilot` from its configuration.

The same function serves a vehicle (``auvbridge pilot --autopilot FILE``), the MAVLink SITL's
pilot and the in-process loop of ``compare``: they differ only in the configuration and in
where the filter starts.
"""

from __future__ import annotations

import numpy as np

from autopilot.allocation import ALLOCATORS, ThrusterLayout, build_allocator
from autopilot.allocation.ardusub_mixer import ArduSubMixer
from autopilot.allocation.commands import CommandCodec
from autopilot.configuration import AutopilotConfig
from autopilot.control import build_law
from autopilot.control.gains import MatchedDynamics
from autopilot.errors import ConfigError
from autopilot.estimation import NavigationFilter
from autopilot.loop import Actuation, Autopilot, Mode
from autopilot.params import ParamError


def manual_authority(layout: ThrusterLayout | None) -> np.ndarray:
    """Per body wrench component, what the thrusters give when all push one way (6,)."""
    if layout is None:
        return np.full(6, 50.0)
    strength = np.minimum(layout.f_max, -layout.f_min)
    return np.abs(layout.B) @ strength


def build_autopilot(
    config: AutopilotConfig,
    law_name: str,
    *,
    x0: np.ndarray | None = None,
    mode: Mode | None = Mode.AUTO,
    armed: bool = True,
    cycle_path: str = "compiled",
) -> Autopilot:
    """The autopilot ``config`` describes, flying ``law_name``; by default armed in AUTO (what
    an in-process comparison flies). The filter starts at ``x0`` ([eta, nu], (12,)), or at
    the configuration's ``initial_eta`` at rest. ``cycle_path``: see :attr:`Autopilot.cycle_path`."""
    control = config.control
    if law_name not in control.laws:
        raise ConfigError(f"law {law_name!r} is not among the configured laws ({', '.join(control.laws)})", source=config.source, key="control.laws")
    law_model = config.model()

    def law_factory(name: str, axes: tuple[str, ...], dynamics: MatchedDynamics):
        return build_law(name, model=law_model, axes=axes, dynamics=dynamics, overrides=dict(control.overrides.get(name, {})))

    navigation = None
    if config.estimation is not None:
        x_start = np.concatenate((config.initial_eta, np.zeros(6))) if x0 is None else np.asarray(x0, dtype=np.float64)
        navigation = NavigationFilter(config.model(), config.estimation, t0=0.0, x0=x_start)
    actuation = None
    layout = None
    if config.thrusters:
        layout = ThrusterLayout.from_specs(config.vehicle.thrusters)
        name = config.actuators.allocator
        # ArduSub's mixer needs the frame's factor table; the physics allocators the geometry alone
        options = {"frame": config.vehicle.frame} if getattr(ALLOCATORS[name], "needs_frame", False) else {}
        actuation = Actuation(
            layout,
            build_allocator(name, layout, control.axes, **options),
            CommandCodec(layout, slew_rate_n_per_s=config.actuators.slew_rate_n_per_s),
            ArduSubMixer(layout, control.axes, frame=config.vehicle.frame) if config.actuators.manual == "ardusub-mixer" else None,
        )
    autopilot = Autopilot(
        laws=control.laws,
        law_factory=law_factory,
        axes=control.axes,
        dynamics=control.dynamics,
        step_s=config.step_s,
        navigation=navigation,
        actuation=actuation,
        trajectory=config.trajectory,
        manual_max=manual_authority(layout),
        cycle_path=cycle_path,
    )
    for name, value in config.param_defaults.items():
        try:
            autopilot.params.set(name, value)
        except ParamError as exc:
            raise ConfigError(str(exc), source=config.source, key=f"params.{name}") from exc
    autopilot.params.set("CTL_LAW", control.laws.index(law_name))
    return start(autopilot, mode, armed)


def start(autopilot: Autopilot, mode: Mode | None, armed: bool) -> Autopilot:
    """Put ``autopilot`` in ``mode`` (None: leave it) and arm it if ``armed``; ValueError
    with the autopilot's reason when it refuses."""
    if mode is not None:
        ok, why = autopilot.set_mode(mode)
        if not ok:
            raise ValueError(why)
    if armed:
        ok, why = autopilot.arm()
        if not ok:
            raise ValueError(why)
    return autopilot


__all__ = ["build_autopilot", "manual_authority", "start"]
