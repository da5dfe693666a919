"""Vehicle-level controller: altitude and attitude channels composed into U1..U4.

Pure math. The companion believes in a :class:`VehicleModel` (which may differ
from the true vehicle); from it and the measured state it forms each channel's
``x_ddot = f0 + b0 u`` (paper eqs (1)-(6)) and runs the chosen algorithm on
altitude z, roll, pitch and yaw (pitch and yaw hold their references, zero in the
paper's experiments, so the vehicle stays level). All quantities are in the
paper's frame: z up, body x forward, y left, z up.

Controllers by name (used on command lines, in files and in results):

=================  ==========================================================
``itsmc3``         3-ITSMC, corrected non-singular form, full model drift f0
``itsmc3-paper``   3-ITSMC as printed in (36)-(39) (gravity-only f0)
``smc``            conventional SMC (15)-(21) with sign(), full model drift
``smc-bl``         SMC with a boundary layer
``pid``            PX4-style cascaded P/PID, gravity feed-forward only
=================  ==========================================================
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any, NamedTuple

from companion.control import itsmc3, pid, smc
from companion.control.common import ChannelCommand, ChannelPlant, GainError, Reference, gains_from_mapping

CHANNELS = ("z", "roll", "pitch", "yaw")


@dataclass(frozen=True)
class VehicleModel:
    """The controller's belief about the vehicle (SI units) and its actuation envelope.

    Defaults are the nominal values of the simulated vehicle. ``jr_kg_m2`` with the
    rotor constants lets the controller estimate the gyroscopic term from its own
    last command (set it to 0 to drop the term). Envelope: collective thrust within
    [``thrust_min_n``, ``thrust_max_n``], torques within +-``torque_max_*``.
    """

    mass_kg: float = 0.65
    ixx_kg_m2: float = 7.5e-3
    iyy_kg_m2: float = 7.5e-3
    izz_kg_m2: float = 1.3e-2
    arm_length_m: float = 0.23
    kf_n_s2: float = 3.13e-5
    km_n_m_s2: float = 7.5e-7
    jr_kg_m2: float = 6.0e-5
    drag_z_n_s_m: float = 0.01
    gravity_m_s2: float = 9.81
    thrust_min_n: float = 0.5008
    thrust_max_n: float = 18.03
    torque_max_roll_n_m: float = 0.3667
    torque_max_pitch_n_m: float = 0.3667
    torque_max_yaw_n_m: float = 0.0764
    tilt_max_rad: float = 1.0
    """Largest tilt for which thrust is tilt-compensated (1/cos); beyond, held at this."""

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            ok = isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
            ok = ok and (v >= 0.0 if f.name in ("jr_kg_m2", "drag_z_n_s_m") else v > 0.0)
            if not ok:
                raise GainError(f"VehicleModel.{f.name} must be a finite number > 0, got {v!r}")
        if self.thrust_min_n >= self.thrust_max_n:
            raise GainError("VehicleModel.thrust_min_n must be below thrust_max_n")
        if self.thrust_max_n <= self.mass_kg * self.gravity_m_s2:
            raise GainError("VehicleModel.thrust_max_n must exceed the weight")
        if not self.tilt_max_rad < math.pi / 2:
            raise GainError("VehicleModel.tilt_max_rad must be below pi/2")

    @property
    def hover_thrust_n(self) -> float:
        return self.mass_kg * self.gravity_m_s2


class VehicleState(NamedTuple):
    """Measured state in the paper's frame."""

    z_m: float
    vz_m_s: float
    roll_rad: float
    pitch_rad: float
    yaw_rad: float
    p_rad_s: float
    q_rad_s: float
    r_rad_s: float


class FlightReference(NamedTuple):
    z: Reference
    roll: Reference
    pitch: Reference = Reference(0.0)
    yaw: Reference = Reference(0.0)


class FlightCommand(NamedTuple):
    """U1 [N], U2..U4 [N m] after saturation, and each channel's internals."""

    u: tuple[float, float, float, float]
    channels: tuple[ChannelCommand, ChannelCommand, ChannelCommand, ChannelCommand]


class Algorithm(NamedTuple):
    gains_type: type
    state_type: type
    step: Callable[..., tuple[ChannelCommand, Any]]
    full_model: bool
    """Whether f0 is the full model drift (True) or gravity only (False)."""


ALGORITHMS: dict[str, Algorithm] = {
    "itsmc3": Algorithm(itsmc3.Itsmc3Gains, itsmc3.Itsmc3State, itsmc3.step_corrected, True),
    "itsmc3-paper": Algorithm(itsmc3.Itsmc3Gains, itsmc3.Itsmc3State, itsmc3.step_paper, False),
    "smc": Algorithm(smc.SmcGains, smc.SmcState, smc.step, True),
    "smc-bl": Algorithm(smc.SmcGains, smc.SmcState, smc.step, True),
    "pid": Algorithm(pid.PidGains, pid.PidState, pid.step, False),
}
CONTROLLER_NAMES = tuple(ALGORITHMS)

# Default gains per controller and channel (docs/controller-derivation.md, "Gains from
# declared bounds"): chosen for the declared +-30 % mass and inertia and wind up to 1.0 at
# 1 Hz, through PX4's rate loop (and on the ideal path, which applies the torque directly).
_ITSMC3_Z = itsmc3.Itsmc3Gains(c1=1.0, c2=1.4, alpha=0.7, k1=4.5, k2=10.0, k3=0.86, eps=1e-3, xi_layer=0.03)
_ITSMC3_ATT = itsmc3.Itsmc3Gains(c1=1.0, c2=2.3, alpha=0.7, k1=6.7, k2=10.0, k3=1.7, eps=1e-3, xi_layer=0.02)
# Yaw: the attitude set time-scaled by kappa = 0.3 (c2 kappa, k1 kappa^1.5, k2 kappa^3, k3 kappa)
# with a wider layer. Its torque authority is a twelfth of roll's per unit inertia and PX4
# low-passes the yaw torque (MC_YAW_TQ_CUTOFF, 2 Hz): through them the attitude set runs
# into a saturated limit cycle (docs/controller-derivation.md, "The yaw channel").
_ITSMC3_YAW = itsmc3.Itsmc3Gains(c1=1.0, c2=0.69, alpha=0.7, k1=1.1, k2=0.27, k3=0.51, eps=1e-3, xi_layer=0.05)
# Through ArduCopter's attitude-command path (input shaping, angle P, rate limits: a far
# longer lag than PX4's rate loop) the attitude set above does not settle; there the
# attitude channels fly the gains tuned for the paper's wind.
_ITSMC3_ATT_ARDUPILOT = itsmc3.Itsmc3Gains(c1=1.0, c2=1.0, alpha=0.7, k1=3.0, k2=2.0, k3=1.0, eps=1e-3)
AUTOPILOTS = ("px4", "ardupilot")
"""The actuation paths gains are chosen for: ``px4`` (PX4's rate loop; also the ideal path)
and ``ardupilot`` (ArduCopter's attitude-command path)."""
DEFAULT_GAINS: dict[str, dict[str, Any]] = {
    "itsmc3": {"z": _ITSMC3_Z, "roll": _ITSMC3_ATT, "pitch": _ITSMC3_ATT, "yaw": _ITSMC3_YAW},
    "itsmc3-paper": {"z": _ITSMC3_Z, "roll": _ITSMC3_ATT, "pitch": _ITSMC3_ATT, "yaw": _ITSMC3_YAW},
    # SMC's altitude gain meets its bound on the declared set, k > (g + |d|) / beta_min - g
    # = 3.6 m/s^2 (docs/controller-derivation.md); with k = 2 it stayed on the ground above
    # +15 % mass, and every comparison over the set was against a baseline that never flew.
    "smc": {
        "z": smc.SmcGains(lam=2.0, k=4.0),
        "roll": smc.SmcGains(lam=8.0, k=2.0),
        "pitch": smc.SmcGains(lam=8.0, k=2.0),
        "yaw": smc.SmcGains(lam=8.0, k=2.0),
    },
    "smc-bl": {
        "z": smc.SmcGains(lam=2.0, k=4.0, boundary=0.2),
        "roll": smc.SmcGains(lam=8.0, k=2.0, boundary=0.2),
        "pitch": smc.SmcGains(lam=8.0, k=2.0, boundary=0.2),
        "yaw": smc.SmcGains(lam=8.0, k=2.0, boundary=0.2),
    },
    "pid": {
        "z": pid.PidGains(kp_outer=1.5, kp=6.0, ki=3.0, kd=0.05, rate_max=3.0, i_max=5.0),
        "roll": pid.PidGains(kp_outer=8.0, kp=30.0, ki=40.0, kd=0.5, rate_max=4.0, i_max=10.0),
        "pitch": pid.PidGains(kp_outer=8.0, kp=30.0, ki=40.0, kd=0.5, rate_max=4.0, i_max=10.0),
        "yaw": pid.PidGains(kp_outer=4.0, kp=15.0, ki=10.0, kd=0.1, rate_max=2.0, i_max=5.0),
    },
}
AUTOPILOT_GAINS: dict[str, dict[str, dict[str, Any]]] = {
    "px4": {},
    "ardupilot": {
        name: {"roll": _ITSMC3_ATT_ARDUPILOT, "pitch": _ITSMC3_ATT_ARDUPILOT, "yaw": _ITSMC3_ATT_ARDUPILOT}
        for name in ("itsmc3", "itsmc3-paper")
    },
}
"""Per actuation path, the channels whose defaults differ from :data:`DEFAULT_GAINS`."""


@dataclass(frozen=True)
class FlightGains:
    """A controller name and its gains for each channel."""

    controller: str
    z: Any
    roll: Any
    pitch: Any
    yaw: Any
    _algo: Algorithm = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        algo = ALGORITHMS.get(self.controller)
        if algo is None:
            raise GainError(f"unknown controller {self.controller!r} (known: {', '.join(CONTROLLER_NAMES)})")
        for ch in CHANNELS:
            g = getattr(self, ch)
            if not isinstance(g, algo.gains_type):
                raise GainError(f"{self.controller} gains for {ch} must be {algo.gains_type.__name__}, got {type(g).__name__}")
        object.__setattr__(self, "_algo", algo)

    @classmethod
    def default(cls, controller: str, overrides: Mapping[str, Mapping[str, object]] | None = None,
                autopilot: str = "px4") -> FlightGains:
        """Default gains of ``controller`` for the ``autopilot``'s actuation path (one of
        :data:`AUTOPILOTS`), with per-channel field overrides on top.

        ``overrides`` maps a channel name to gain fields, e.g.
        ``{"z": {"k2": 30.0}}``; errors name the channel and field.
        """
        if controller not in ALGORITHMS:
            raise GainError(f"unknown controller {controller!r} (known: {', '.join(CONTROLLER_NAMES)})")
        if autopilot not in AUTOPILOT_GAINS:
            raise GainError(f"unknown autopilot {autopilot!r} (known: {', '.join(AUTOPILOTS)})")
        chans = {**DEFAULT_GAINS[controller], **AUTOPILOT_GAINS[autopilot].get(controller, {})}
        for ch, fields in (overrides or {}).items():
            if ch not in CHANNELS:
                raise GainError(f"gains: unknown channel {ch!r} (channels: {', '.join(CHANNELS)})")
            base = dataclasses.asdict(chans[ch])
            base.update(fields)
            chans[ch] = gains_from_mapping(ALGORITHMS[controller].gains_type, base, f"gains.{ch}")
        return cls(controller=controller, **chans)


class FlightState(NamedTuple):
    channels: tuple[Any, Any, Any, Any]
    u_prev: tuple[float, float, float, float] | None = None


def initial_state(gains: FlightGains) -> FlightState:
    return FlightState(channels=tuple(gains._algo.state_type() for _ in CHANNELS))


def rotor_net_speed(u: tuple[float, float, float, float], m: VehicleModel) -> float:
    """Estimate omega_r = Omega1 - Omega2 + Omega3 - Omega4 [rad/s] from a wrench U."""
    u1, u2, u3, u4 = u
    a = u1 / m.kf_n_s2
    d = u4 / m.km_n_m_s2
    lk = m.arm_length_m * m.kf_n_s2
    b, c = u2 / lk, u3 / lk
    s13, s24 = 0.5 * (a + d), 0.5 * (a - d)
    w = (0.5 * (s13 - c), 0.5 * (s24 - b), 0.5 * (s13 + c), 0.5 * (s24 + b))
    o = [math.sqrt(v) if v > 0.0 else 0.0 for v in w]
    return o[0] - o[1] + o[2] - o[3]


def channel_plants(m: VehicleModel, s: VehicleState, full_model: bool, omega_r: float) -> tuple[ChannelPlant, ...]:
    """Each channel's measured output, rate, model drift f0, gain b0 and limits."""
    tilt_cos = math.cos(s.roll_rad) * math.cos(s.pitch_rad)
    tilt_cos = max(tilt_cos, math.cos(m.tilt_max_rad))
    g = m.gravity_m_s2
    p, q, r = s.p_rad_s, s.q_rad_s, s.r_rad_s
    ixx, iyy, izz = m.ixx_kg_m2, m.iyy_kg_m2, m.izz_kg_m2
    if full_model:
        hr = m.jr_kg_m2 * omega_r
        f_z = -g - m.drag_z_n_s_m / m.mass_kg * s.vz_m_s
        f_roll = ((iyy - izz) * q * r + hr * q) / ixx
        f_pitch = ((izz - ixx) * p * r - hr * p) / iyy
        f_yaw = (ixx - iyy) * p * q / izz
    else:
        f_z, f_roll, f_pitch, f_yaw = -g, 0.0, 0.0, 0.0
    tr, tp, ty = m.torque_max_roll_n_m, m.torque_max_pitch_n_m, m.torque_max_yaw_n_m
    return (
        ChannelPlant(s.z_m, s.vz_m_s, f_z, tilt_cos / m.mass_kg, m.thrust_min_n, m.thrust_max_n),
        ChannelPlant(s.roll_rad, p, f_roll, 1.0 / ixx, -tr, tr),
        ChannelPlant(s.pitch_rad, q, f_pitch, 1.0 / iyy, -tp, tp),
        ChannelPlant(s.yaw_rad, r, f_yaw, 1.0 / izz, -ty, ty),
    )


def step(
    gains: FlightGains,
    model: VehicleModel,
    state: FlightState,
    meas: VehicleState,
    ref: FlightReference,
    dt: float,
) -> tuple[FlightCommand, FlightState]:
    """One control step: measured state and references -> U1..U4 and new state.

    ``dt`` [s] is the time since the previous step's measurement (0 on the first).
    """
    algo = gains._algo
    omega_r = rotor_net_speed(state.u_prev, model) if (state.u_prev and model.jr_kg_m2 > 0.0) else 0.0
    plants = channel_plants(model, meas, algo.full_model, omega_r)
    g = (gains.z, gains.roll, gains.pitch, gains.yaw)
    cmds = []
    new = []
    for i in range(4):
        c, st = algo.step(g[i], state.channels[i], plants[i], ref[i], dt)
        cmds.append(c)
        new.append(st)
    u = (cmds[0].u, cmds[1].u, cmds[2].u, cmds[3].u)
    return FlightCommand(u=u, channels=(cmds[0], cmds[1], cmds[2], cmds[3])), FlightState(channels=tuple(new), u_prev=u)
