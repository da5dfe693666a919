"""Third-order integral terminal sliding mode control (3-ITSMC), section 3 of the paper.

Surface (22):   s = c1 e + c2 * integral(phi(e) dt)
Auxiliary (31): xi = s_dot + k3 |s|^(2/3) sign(s)
Twisting (32)-(33): v = -k1 |xi|^(1/2) sign(xi) + omega,  omega_dot = -k2 sign(xi)

Two forms are offered (see docs/controller-derivation.md for the derivation):

``step_corrected`` (controller name ``itsmc3``): the exact second derivative of s,
    s_ddot = c1 (f0 + b0 u + d - x_ref_ddot) + c2 phi'(e) e_dot,
cancelled with the measured e_dot, so that ``s_ddot = c1 (v + d)`` holds everywhere,
not only on s_dot = 0. ``phi`` is |e|^alpha sign(e) outside a band |e| < eps and its
C^1 cubic continuation inside, so phi' is bounded and the law is non-singular at
e = 0. The twisting term sits inside the 1/b0 factor and f0 is the full model drift.

``step_paper`` (``itsmc3-paper``): eqs (36)-(39) as printed,
    u = (1/b0) [x_ref_ddot - f0 + alpha (c2/c1)^2 sig(e)^(2 alpha - 1) + v],
which equals the exact law only where s_dot = 0; the caller passes the printed f0
(gravity for altitude, nothing for the attitude axes).

Both integrators (the surface integral and omega) use conditional integration
when the command saturates.

With ``start_on_surface`` (default, corrected form only) the surface integral is
initialised so that s = 0 at the first step, and shifted by c1/c2 times any jump
of the reference so that s stays continuous across it: Utkin and Shi's integral
sliding mode, which removes the reaching phase of the integral part. Without it
(and always in the paper form) the integral starts at 0 as in (22), and a step of
the reference first has to be "reached" while the integral winds up, which is
what makes the printed law overshoot.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

from companion.control.common import (
    ChannelCommand,
    ChannelPlant,
    GainError,
    Reference,
    check_positive,
    clip,
    integrate_conditionally,
    sig,
)


@dataclass(frozen=True)
class Itsmc3Gains:
    """Gains of one 3-ITSMC channel.

    ``c1`` [-] and ``c2`` [1/s * unit^(1-alpha)] weight the surface, ``alpha`` in
    (1/2, 1) is the terminal exponent, ``k1``, ``k2``, ``k3`` the third-order
    twisting gains (in the channel's acceleration units), ``eps`` the half-width of
    the regularised band around e = 0 (corrected form only; channel units).
    """

    c1: float = 1.0
    c2: float = 1.0
    alpha: float = 0.7
    k1: float = 10.0
    k2: float = 10.0
    k3: float = 2.0
    eps: float = 1e-3
    start_on_surface: bool = True
    xi_layer: float = 0.0
    """Half-width of a boundary layer around xi = 0 (units of s_dot; 0: none). Inside it the
    twisting part is linear, ``-k1 xi / sqrt(xi_layer) + omega`` with ``omega_dot = -k2
    xi / xi_layer``: the same values at its edges, but a bounded gain at xi = 0, so that
    measurement noise and the actuators' lag meet a finite gain instead of an infinite one."""

    def __post_init__(self) -> None:
        check_positive(self, "c1", "c2", "k1", "k2", "k3", "eps")
        if isinstance(self.xi_layer, bool) or not isinstance(self.xi_layer, (int, float)) \
                or not math.isfinite(self.xi_layer) or self.xi_layer < 0.0:
            raise GainError(f"Itsmc3Gains.xi_layer must be a finite number >= 0, got {self.xi_layer!r}")
        if not isinstance(self.start_on_surface, bool):
            raise GainError(f"Itsmc3Gains.start_on_surface must be true or false, got {self.start_on_surface!r}")
        if not 0.5 < self.alpha < 1.0:
            raise GainError(f"Itsmc3Gains.alpha must be in (0.5, 1), got {self.alpha!r}")


class Itsmc3State(NamedTuple):
    """Integrator states: the surface integral, the twisting omega, and the last
    phi(e) and reference (None before the first step)."""

    integral: float = 0.0
    omega: float = 0.0
    phi_prev: float | None = None
    ref_prev: Reference | None = None


def terminal_power(e: float, alpha: float, eps: float) -> tuple[float, float]:
    """Regularised ``|e|^alpha sign(e)`` and its derivative.

    Outside |e| < eps the exact power; inside, the odd cubic ``a e + b e^3`` that
    matches its value and slope at |e| = eps, so the result is C^1 with a bounded
    derivative ``a = (3 - alpha)/2 eps^(alpha - 1)`` at 0.
    """
    ae = abs(e)
    if ae >= eps:
        p = ae**alpha
        return (p if e > 0.0 else -p), alpha * p / ae
    ea = eps ** (alpha - 1.0)
    a = 0.5 * (3.0 - alpha) * ea
    b = 0.5 * (alpha - 1.0) * ea / (eps * eps)
    return e * (a + b * e * e), a + 3.0 * b * e * e


def _twisting(
    g: Itsmc3Gains,
    state: Itsmc3State,
    plant: ChannelPlant,
    e: float,
    phi: float,
    e_dot: float,
    accel_ff: float,
    dt: float,
) -> tuple[ChannelCommand, Itsmc3State]:
    """Shared part of both forms: surface, xi, twisting, saturation, integrators.

    ``accel_ff`` is the model-cancelling part of the bracket (acceleration units).
    """
    phi_prev = phi if state.phi_prev is None else state.phi_prev
    d_integral = 0.5 * (phi_prev + phi) * dt
    integral = state.integral + d_integral
    s = g.c1 * e + g.c2 * integral
    s_dot = g.c1 * e_dot + g.c2 * phi
    xi = s_dot + g.k3 * sig(s, 2.0 / 3.0)
    if abs(xi) < g.xi_layer:
        root, switch = xi / math.sqrt(g.xi_layer), xi / g.xi_layer
    else:
        root, switch = sig(xi, 0.5), (1.0 if xi > 0.0 else (-1.0 if xi < 0.0 else 0.0))
    v = -g.k1 * root + state.omega
    u_unsat = (accel_ff + v) / plant.b0
    u = clip(u_unsat, plant.u_min, plant.u_max)
    d_omega = -g.k2 * switch * dt
    omega = integrate_conditionally(state.omega, d_omega, u_unsat, plant.u_min, plant.u_max, 1.0)
    # A larger integral raises s and xi and so lowers u.
    integral = integrate_conditionally(state.integral, d_integral, u_unsat, plant.u_min, plant.u_max, -1.0)
    cmd = ChannelCommand(u=u, u_unsat=u_unsat, e=e, s=s, s_dot=s_dot, xi=xi, omega=state.omega)
    return cmd, Itsmc3State(integral=integral, omega=omega, phi_prev=phi, ref_prev=state.ref_prev)


def reference_jump(prev: Reference | None, ref: Reference, dt: float) -> float:
    """How far ``ref.x`` moved beyond what its rate explains since ``prev`` (0 if smooth).

    A jump is reported only when it exceeds 1e-9 plus 1e-6 of the reference's
    size, so rounding never triggers it.
    """
    if prev is None:
        return 0.0
    jump = (ref.x - prev.x) - 0.5 * (ref.x_dot + prev.x_dot) * dt - (ref.x_ddot - prev.x_ddot) * dt * dt / 12.0
    return jump if abs(jump) > 1e-9 + 1e-6 * abs(ref.x) else 0.0


def step_corrected(
    g: Itsmc3Gains, state: Itsmc3State, plant: ChannelPlant, ref: Reference, dt: float
) -> tuple[ChannelCommand, Itsmc3State]:
    """One step of the corrected, non-singular 3-ITSMC. ``dt`` [s] since the last step."""
    e = plant.x - ref.x
    e_dot = plant.x_dot - ref.x_dot
    phi, dphi = terminal_power(e, g.alpha, g.eps)
    if g.start_on_surface:
        if state.phi_prev is None:
            state = state._replace(integral=-g.c1 * e / g.c2)
        else:
            jump = reference_jump(state.ref_prev, ref, dt)
            if jump:
                # e jumped by -jump: shift the integral so that s is continuous, and
                # restart the trapezoid from the new phi.
                state = state._replace(integral=state.integral + g.c1 * jump / g.c2, phi_prev=phi)
    accel_ff = ref.x_ddot - plant.f0 - (g.c2 / g.c1) * dphi * e_dot
    cmd, new = _twisting(g, state, plant, e, phi, e_dot, accel_ff, dt)
    return cmd, new._replace(ref_prev=ref)


def step_paper(
    g: Itsmc3Gains, state: Itsmc3State, plant: ChannelPlant, ref: Reference, dt: float
) -> tuple[ChannelCommand, Itsmc3State]:
    """One step of 3-ITSMC as printed in eqs (36)-(39). ``dt`` [s] since the last step."""
    e = plant.x - ref.x
    e_dot = plant.x_dot - ref.x_dot
    phi = sig(e, g.alpha)
    ratio = g.c2 / g.c1
    accel_ff = ref.x_ddot - plant.f0 + g.alpha * ratio * ratio * sig(e, 2.0 * g.alpha - 1.0)
    return _twisting(g, state, plant, e, phi, e_dot, accel_ff, dt)
