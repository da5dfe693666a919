"""Conventional sliding mode control, eqs (15)-(21) of the paper, and its boundary-layer variant.

    s = e_dot + lambda e
    u = -(1/b0) (f0 - x_ref_ddot + lambda e_dot) - (1/b0) k sign(s)

``step`` with ``boundary`` = 0 is the law exactly as the paper compares against
(discontinuous sign); ``boundary`` > 0 replaces sign(s) by sat(s / boundary), the
classic boundary-layer cure for chattering. The law is static: no integrator, so
nothing can wind up; the state is carried only to keep the controller interface.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

from companion.control.common import ChannelCommand, ChannelPlant, GainError, Reference, check_positive, clip, sign


@dataclass(frozen=True)
class SmcGains:
    """``lam`` [1/s] surface slope, ``k`` switching gain (channel acceleration units,
    must exceed the disturbance bound), ``boundary`` boundary-layer width in units of
    s (0 = pure sign)."""

    lam: float = 5.0
    k: float = 2.0
    boundary: float = 0.0

    def __post_init__(self) -> None:
        check_positive(self, "lam", "k")
        if not isinstance(self.boundary, (int, float)) or not math.isfinite(self.boundary) or self.boundary < 0.0:
            raise GainError(f"SmcGains.boundary must be a finite number >= 0, got {self.boundary!r}")


class SmcState(NamedTuple):
    """Conventional SMC has no internal state."""


def step(g: SmcGains, state: SmcState, plant: ChannelPlant, ref: Reference, dt: float) -> tuple[ChannelCommand, SmcState]:
    """One step of (boundary-layer) SMC. ``dt`` [s] is unused: the law is static."""
    e = plant.x - ref.x
    e_dot = plant.x_dot - ref.x_dot
    s = e_dot + g.lam * e
    switch = sign(s) if g.boundary == 0.0 else clip(s / g.boundary, -1.0, 1.0)
    u_unsat = (ref.x_ddot - plant.f0 - g.lam * e_dot - g.k * switch) / plant.b0
    u = clip(u_unsat, plant.u_min, plant.u_max)
    return ChannelCommand(u=u, u_unsat=u_unsat, e=e, s=s, s_dot=0.0), state
