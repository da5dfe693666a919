"""From the controller's physical command U1..U4 to a SET_ATTITUDE_TARGET (pure math).

The companion sends *body rates and collective thrust* (type_mask 128: attitude
ignored), the interface PX4 offers closest to torque: the autopilot's rate
controller turns a rate setpoint into torque within its own (1 kHz) loop, so a
torque the companion wants can be obtained by choosing the rate setpoint that
makes that controller output it. An attitude setpoint would put the autopilot's
attitude P loop between our law and the vehicle and replace the torque-level
design of the paper with PX4's own.

Thrust model: collective thrust is linear in ``thrust_norm`` (PX4's allocation
with a linearised thrust curve), ``U1 = thrust_norm * max_thrust_n`` with
``max_thrust_n = m g / MPC_THR_HOVER`` from the autopilot's hover thrust.

Rate-loop model (PX4 rate_control, per FRD axis, normalised torque):

    tau_n = K (P (w_sp - w) + I_int - D w_dot + FF w_sp),    tau [N m] = tau_n * torque_scale

solved for ``w_sp`` with ``w_dot`` taken as the angular acceleration the command
asks for, ``w`` predicted half a control period ahead (the autopilot applies the
setpoint against a rate that moves during the period), and ``I_int`` the
autopilot's integrator as the companion reconstructs it from what it sent
(frozen while landed, like PX4's). The result is limited to the autopilot's
maximum rates; whatever the rate loop does not deliver is a disturbance the
sliding-mode controller absorbs.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

from mavwire import px4

Vec3 = tuple[float, float, float]


class ActuationError(ValueError):
    """An actuation model parameter is out of range; the message names it."""


@dataclass(frozen=True)
class RateLoopModel:
    """The autopilot's rate controller (PX4 MC_*RATE_* units) and torque scale, FRD axes."""

    p: Vec3 = px4.RATE_P
    i: Vec3 = px4.RATE_I
    d: Vec3 = px4.RATE_D
    ff: Vec3 = px4.RATE_FF
    k: Vec3 = px4.RATE_K
    int_lim: Vec3 = px4.RATE_INT_LIM
    rate_max_rad_s: Vec3 = (math.radians(px4.RATE_MAX_DEG_S[0]), math.radians(px4.RATE_MAX_DEG_S[1]),
                            math.radians(px4.RATE_MAX_DEG_S[2]))
    torque_scale_n_m: Vec3 = (1.152, 1.152, 0.120)
    """Physical torque [N m] of normalised torque 1 (full-range differential on a rotor pair)."""
    yaw_torque_cutoff_hz: float = px4.DEFAULTS["MC_YAW_TQ_CUTOFF"]
    """Cut-off [Hz] of the first-order low-pass on the rate loop's yaw torque output
    (PX4's MC_YAW_TQ_CUTOFF, 2 Hz by default); 0: none."""

    def __post_init__(self) -> None:
        for name in ("p", "k", "rate_max_rad_s", "torque_scale_n_m"):
            if any(not math.isfinite(v) or v <= 0.0 for v in getattr(self, name)):
                raise ActuationError(f"RateLoopModel.{name} must be three finite numbers > 0, got {getattr(self, name)!r}")
        for name in ("i", "d", "ff", "int_lim"):
            if any(not math.isfinite(v) or v < 0.0 for v in getattr(self, name)):
                raise ActuationError(f"RateLoopModel.{name} must be three finite numbers >= 0, got {getattr(self, name)!r}")
        if not math.isfinite(self.yaw_torque_cutoff_hz) or self.yaw_torque_cutoff_hz < 0.0:
            raise ActuationError(f"RateLoopModel.yaw_torque_cutoff_hz must be a finite number >= 0, "
                                 f"got {self.yaw_torque_cutoff_hz!r}")


@dataclass(frozen=True)
class ThrustModel:
    max_thrust_n: float
    """Collective thrust at thrust_norm = 1 [N]."""
    thrust_min_norm: float = 0.0
    thrust_max_norm: float = 1.0

    def __post_init__(self) -> None:
        if not math.isfinite(self.max_thrust_n) or self.max_thrust_n <= 0.0:
            raise ActuationError(f"ThrustModel.max_thrust_n must be > 0, got {self.max_thrust_n!r}")
        if not 0.0 <= self.thrust_min_norm < self.thrust_max_norm <= 1.0:
            raise ActuationError("ThrustModel needs 0 <= thrust_min_norm < thrust_max_norm <= 1")

    @classmethod
    def from_hover(cls, mass_kg: float, gravity_m_s2: float, hover_thrust_norm: float, **kw: float) -> ThrustModel:
        """The model of an autopilot that hovers ``mass_kg`` at ``hover_thrust_norm`` (MPC_THR_HOVER)."""
        if not 0.0 < hover_thrust_norm < 1.0:
            raise ActuationError(f"hover thrust must be in (0, 1), got {hover_thrust_norm!r}")
        return cls(max_thrust_n=mass_kg * gravity_m_s2 / hover_thrust_norm, **kw)


class Setpoint(NamedTuple):
    thrust_norm: float
    """Normalised collective thrust 0..1."""
    rates_frd_rad_s: Vec3
    """Body-rate setpoint, FRD [rad/s]."""


class ActuationState(NamedTuple):
    integral: Vec3 = (0.0, 0.0, 0.0)
    """The autopilot's rate integrator as reconstructed here (normalised torque)."""
    yaw_torque_lp: float = 0.0
    """The output of the autopilot's yaw torque low-pass as reconstructed here (normalised torque)."""


YAW_TORQUE_TAU_S = 0.02
"""Time constant [s] the filtered yaw torque follows the asked one with: the compensation of the
yaw torque low-pass replaces its lag (80 ms at 2 Hz) by a rotor-like one, without the gain of a
dead-beat inverse (about 40 on a 4 ms period) on the estimate's noise."""


def to_setpoint(
    u: tuple[float, float, float, float],
    rates_frd_rad_s: Vec3,
    inertia_kg_m2: Vec3,
    thrust: ThrustModel,
    loop: RateLoopModel,
    state: ActuationState,
    dt_s: float,
    landed: bool,
) -> tuple[Setpoint, ActuationState]:
    """The setpoint that realises ``u`` = (U1 [N], roll, pitch, yaw torque FRD [N m]).

    ``rates_frd_rad_s`` are the measured body rates, ``inertia_kg_m2`` the believed
    diagonal inertia, ``dt_s`` the control period [s].
    """
    t = u[0] / thrust.max_thrust_n
    t = min(thrust.thrust_max_norm, max(thrust.thrust_min_norm, t))
    sp = []
    integ = []
    lp = state.yaw_torque_lp
    decay = math.exp(-2.0 * math.pi * loop.yaw_torque_cutoff_hz * dt_s) if loop.yaw_torque_cutoff_hz > 0.0 else 0.0
    for i in range(3):
        tau_n = u[i + 1] / loop.torque_scale_n_m[i]
        if i == 2 and decay > 0.0:
            # The filter's output should reach, by the end of the period, where a YAW_TORQUE_TAU_S
            # lag towards the asked torque would be: ask its input for what gets it there.
            target = lp + (1.0 - math.exp(-dt_s / YAW_TORQUE_TAU_S)) * (tau_n - lp)
            tau_n = lp + (target - lp) / (1.0 - decay)
        accel = u[i + 1] / inertia_kg_m2[i]
        w_pred = rates_frd_rad_s[i] + 0.5 * dt_s * accel
        kp = loop.k[i] * (loop.p[i] + loop.ff[i])
        rhs = tau_n - loop.k[i] * (state.integral[i] - loop.d[i] * accel - loop.p[i] * w_pred)
        w_sp = rhs / kp
        lim = loop.rate_max_rad_s[i]
        w_sp = max(-lim, min(lim, w_sp))
        sp.append(w_sp)
        if i == 2 and decay > 0.0:
            delivered = loop.k[i] * (loop.p[i] * (w_sp - w_pred) + state.integral[i] - loop.d[i] * accel
                                     + loop.ff[i] * w_sp)
            lp = 0.0 if landed else delivered + (lp - delivered) * decay
        if landed:
            integ.append(0.0)
        else:
            e = w_sp - rates_frd_rad_s[i]
            factor = max(0.0, 1.0 - (e / px4.RATE_I_ATTENUATION_RAD_S) ** 2)
            acc = state.integral[i] + factor * loop.i[i] * e * dt_s
            integ.append(max(-loop.int_lim[i], min(loop.int_lim[i], acc)))
    return Setpoint(t, (sp[0], sp[1], sp[2])), ActuationState((integ[0], integ[1], integ[2]), lp)


def rate_loop_torque(loop: RateLoopModel, setpoint_rates_frd_rad_s: Vec3, rates_frd_rad_s: Vec3,
                     accel_frd_rad_s2: Vec3, state: ActuationState) -> Vec3:
    """The forward model of PX4's rate controller: the physical torque [N m, FRD] it
    outputs for a rate setpoint, the body rates and angular acceleration it measures,
    and its integrator ``state`` (the inverse is :func:`to_setpoint`)."""
    out = []
    for i in range(3):
        w_sp = setpoint_rates_frd_rad_s[i]
        tau_n = loop.k[i] * (loop.p[i] * (w_sp - rates_frd_rad_s[i]) + state.integral[i]
                             - loop.d[i] * accel_frd_rad_s2[i] + loop.ff[i] * w_sp)
        out.append(tau_n * loop.torque_scale_n_m[i])
    return (out[0], out[1], out[2])


def thrust_envelope_n(thrust: ThrustModel) -> tuple[float, float]:
    """The collective thrust range [N] the controller may ask for."""
    return thrust.thrust_min_norm * thrust.max_thrust_n, thrust.thrust_max_norm * thrust.max_thrust_n
