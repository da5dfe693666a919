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


DERIV_HOLD_MAX_S = 0.1
"""Longest time [s] the derivative term is held while the measured rate repeats unchanged."""


class PidState(NamedTuple):
    integral: float = 0.0
    x_dot_prev: float | None = None
    """The last new measured rate (None before the first step)."""
    deriv: float = 0.0
    """The derivative term, held between new rate samples."""
    dt_since_rate_s: float = 0.0
    """Time since ``x_dot_prev`` was measured [s]."""


def step(g: PidGains, state: PidState, plant: ChannelPlant, ref: Reference, dt: float) -> tuple[ChannelCommand, PidState]:
    """One step of the cascaded PID. ``dt`` [s] since the last step, any size.

    The derivative is taken between new rate samples, over the time between them: a
    rate that repeats unchanged (a velocity held between two of the autopilot's
    position updates, 8-40 ms apart) holds the last derivative (up to
    :data:`DERIV_HOLD_MAX_S`) instead of reading as zero and then as one step's worth
    of the whole change.
    """
    e = plant.x - ref.x
    rate_sp = clip(ref.x_dot - g.kp_outer * e, -g.rate_max, g.rate_max)
    rate_err = rate_sp - plant.x_dot
    deriv, x_dot_prev, since = state.deriv, state.x_dot_prev, state.dt_since_rate_s + dt
    if x_dot_prev is None:
        x_dot_prev, since = plant.x_dot, 0.0
    elif plant.x_dot != x_dot_prev and since > 0.0:
        deriv = -g.kd * (plant.x_dot - x_dot_prev) / since
        x_dot_prev, since = plant.x_dot, 0.0
    elif since > DERIV_HOLD_MAX_S:
        deriv = 0.0  # unchanged for longer than any gap between samples: really constant
    a_sp = g.kp * rate_err + state.integral + deriv + ref.x_ddot
    u_unsat = (a_sp - plant.f0) / plant.b0
    u = clip(u_unsat, plant.u_min, plant.u_max)
    integral = integrate_conditionally(state.integral, g.ki * rate_err * dt, u_unsat, plant.u_min, plant.u_max, 1.0)
    integral = clip(integral, -g.i_max, g.i_max)
    cmd = ChannelCommand(u=u, u_unsat=u_unsat, e=e, omega=state.integral)
    return cmd, PidState(integral=integral, x_dot_prev=x_dot_prev, deriv=deriv, dt_since_rate_s=since)
