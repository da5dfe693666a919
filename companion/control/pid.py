"""Cascaded P / PID controller in the style of PX4's multicopter controllers.

An outer proportional loop turns the output error into a rate setpoint (PX4's
MPC_Z_P or MC_ROLL_P), limited to ``rate_max``; an inner PID on the rate error
gives an acceleration setpoint (MPC_Z_VEL_* or MC_ROLLRATE_*), with the derivative
taken on the measurement as PX4 does. The command is ``(a_sp - f0) / b0``: the
caller passes gravity as f0 on the altitude channel (PX4's hover-thrust
feed-forward) and nothing on the attitude axes. The integrator is clamped to
``i_max`` and frozen while the command saturates in its direction.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

from companion.control.common import (
    ChannelCommand,
    ChannelPlant,
    Reference,
    check_positive,
    clip,
    integrate_conditionally,
)


@dataclass(frozen=True)
class PidGains:
    """``kp_outer`` [1/s], rate-loop ``kp`` [1/s], ``ki`` [1/s^2], ``kd`` [-],
    ``rate_max`` (rate setpoint limit) and ``i_max`` (integrator limit, acceleration
    units)."""

    kp_outer: float = 4.0
    kp: float = 8.0
    ki: float = 4.0
    kd: float = 0.05
    rate_max: float = 3.0
    i_max: float = 5.0

    def __post_init__(self) -> None:
        check_positive(self, "kp_outer", "kp", "ki", "kd", "rate_max", "i_max")


class PidState(NamedTuple):
    integral: float = 0.0
    x_dot_prev: float | None = None


def step(g: PidGains, state: PidState, plant: ChannelPlant, ref: Reference, dt: float) -> tuple[ChannelCommand, PidState]:
    """One step of the cascaded PID. ``dt`` [s] since the last step."""
    e = plant.x - ref.x
    rate_sp = clip(ref.x_dot - g.kp_outer * e, -g.rate_max, g.rate_max)
    rate_err = rate_sp - plant.x_dot
    deriv = 0.0
    if state.x_dot_prev is not None and dt > 0.0:
        deriv = -g.kd * (plant.x_dot - state.x_dot_prev) / dt
    a_sp = g.kp * rate_err + state.integral + deriv + ref.x_ddot
    u_unsat = (a_sp - plant.f0) / plant.b0
    u = clip(u_unsat, plant.u_min, plant.u_max)
    integral = integrate_conditionally(state.integral, g.ki * rate_err * dt, u_unsat, plant.u_min, plant.u_max, 1.0)
    integral = clip(integral, -g.i_max, g.i_max)
    cmd = ChannelCommand(u=u, u_unsat=u_unsat, e=e, omega=state.integral)
    return cmd, PidState(integral=integral, x_dot_prev=plant.x_dot)
