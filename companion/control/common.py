"""Shared types and helpers of the channel controllers.

Pure math. Every controller acts on one channel modelled as

    x_ddot = f0 + b0 * u + d,

with ``x`` the channel's output (altitude [m] or an Euler angle [rad]), ``u`` the
physical command (thrust [N] or torque [N m]), ``f0``/``b0`` the controller's model
evaluated at the current state and ``d`` what the model misses (wind, errors in
the believed parameters).

A controller is a pure function ``step(gains, state, plant, ref, dt) ->
(ChannelCommand, new_state)``; gains are frozen dataclasses validated once.
"""

from __future__ import annotations

import dataclasses
import math
from typing import NamedTuple


class GainError(ValueError):
    """A controller gain is outside its allowed range; the message names the field."""


class ChannelPlant(NamedTuple):
    """What a channel controller knows about its plant at this step."""

    x: float
    """Measured output (m or rad)."""
    x_dot: float
    """Measured rate of the output (m/s or rad/s)."""
    f0: float
    """Model drift of x_ddot at this state (m/s^2 or rad/s^2)."""
    b0: float
    """Model input gain: x_ddot per unit of u (> 0)."""
    u_min: float
    """Smallest command the actuators can realise (N or N m)."""
    u_max: float
    """Largest command the actuators can realise (N or N m)."""


class Reference(NamedTuple):
    """Desired output and its first two derivatives."""

    x: float
    x_dot: float = 0.0
    x_ddot: float = 0.0


class ChannelCommand(NamedTuple):
    """A channel controller's output and the internals worth publishing."""

    u: float
    """Command after saturation (N or N m): what is sent to the actuators."""
    u_unsat: float
    """Command before saturation."""
    e: float
    """Tracking error x - x_ref."""
    s: float = 0.0
    """Sliding variable (0 for PID)."""
    s_dot: float = 0.0
    xi: float = 0.0
    """Third-order auxiliary variable xi of eq (31) (3-ITSMC only)."""
    omega: float = 0.0
    """Integral state: super-twisting omega (3-ITSMC) or the PID integrator."""


def sig(x: float, a: float) -> float:
    """``|x|^a sign(x)``."""
    if x > 0.0:
        return x**a
    if x < 0.0:
        return -((-x) ** a)
    return 0.0


def sign(x: float) -> float:
    """sign(x) with sign(0) = 0."""
    return 1.0 if x > 0.0 else (-1.0 if x < 0.0 else 0.0)


def clip(u: float, lo: float, hi: float) -> float:
    return lo if u < lo else (hi if u > hi else u)


def integrate_conditionally(value: float, increment: float, u_unsat: float, lo: float, hi: float, gain_sign: float) -> float:
    """Anti-windup by conditional integration.

    Adds ``increment`` to the integrator ``value`` unless the command is saturated
    and the increment would push it further into saturation. ``gain_sign`` is the
    sign of d(u)/d(value).
    """
    push = increment * gain_sign
    if (u_unsat > hi and push > 0.0) or (u_unsat < lo and push < 0.0):
        return value
    return value + increment


def check_positive(obj: object, *names: str) -> None:
    """Raise :class:`GainError` unless each named field of ``obj`` is finite and > 0."""
    cls = type(obj).__name__
    for name in names:
        v = getattr(obj, name)
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0.0:
            raise GainError(f"{cls}.{name} must be a finite number > 0, got {v!r}")


def gains_from_mapping(cls: type, values: dict[str, object], where: str) -> object:
    """Build a gains dataclass from a mapping, naming ``where`` in errors."""
    known = {f.name for f in dataclasses.fields(cls)}
    unknown = set(values) - known
    if unknown:
        raise GainError(f"{where}: unknown gain(s) {', '.join(sorted(unknown))} (known: {', '.join(sorted(known))})")
    try:
        return cls(**values)
    except GainError as exc:
        raise GainError(f"{where}: {exc}") from None
