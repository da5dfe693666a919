"""One control tick, from MAVLink state messages to a setpoint (pure: no I/O, no clock).

:class:`StateAligner` pairs each ATTITUDE (the tick) with the latest
LOCAL_POSITION_NED whose time_boot_ms is not newer than the ATTITUDE's and not
older than 1.5 control periods; without one the tick's state is stale.
Messages whose time_boot_ms does not increase are dropped. Everything dropped is
counted in :class:`Counters`.

:class:`FlightComputer` runs the controller (``companion.control.flight.step``)
on the paired state in the paper's frame, maps U1..U4 to a body-rate and thrust
setpoint through the inverse of the autopilot's own path (PX4's rate PID,
``companion.actuation.to_setpoint``; ArduCopter's shaping, angle P, rate PID and
angle boost, ``companion.actuation_ardupilot.to_setpoint``) and applies the safety rules of
``companion.safety``. Its controller believes the mission file's VehicleModel
with the thrust envelope cut to what thrust 0..1 can deliver according to the
autopilot's hover thrust, so that the controller's own saturation (and
anti-windup) sees the real limit.

:func:`step_sample` builds the telemetry step sample (schema in
``companion.telemetry``).
"""

from __future__ import annotations

import dataclasses
import math
from collections import deque
from dataclasses import dataclass
from typing import Any, NamedTuple

from companion import safety
from companion import actuation_ardupilot
from companion.actuation import ActuationState, RateLoopModel, Setpoint, ThrustModel, thrust_envelope_n, to_setpoint
from companion.actuation_ardupilot import ArduPilotAttitudeModel, ArduPilotState
from companion.control import flight
from companion.frames import PaperMeasurement, to_paper_frame, torques_to_frd
from companion.mission_file import Mission

Vec3 = tuple[float, float, float]


@dataclass
class Counters:
    """Messages and commands dropped or replaced since the start."""

    out_of_order_attitude: int = 0
    out_of_order_position: int = 0
    stale: int = 0
    """ATTITUDE ticks without a LOCAL_POSITION_NED within 1.5 control periods."""
    nonfinite_state: int = 0
    nonfinite_command: int = 0
    tilt_limited: int = 0


class Tick(NamedTuple):
    time_boot_ms: int
    measurement: PaperMeasurement | None
    """The state in the paper's frame; None when no fresh position pairs with the ATTITUDE."""
    euler_frd_rad: Vec3
    rates_frd_rad_s: Vec3


class StateAligner:
    """Pairs ATTITUDE with LOCAL_POSITION_NED by time_boot_ms (see module doc).

    Takes pymavlink messages (or anything with their field names).
    """

    def __init__(self, control_rate_hz: float, counters: Counters) -> None:
        self.max_age_ms = 1.5 * 1000.0 / control_rate_hz
        self.counters = counters
        self._positions: deque[Any] = deque(maxlen=8)
        self._last_attitude_ms: int | None = None
        self._last_position_ms: int | None = None

    def position(self, msg: Any) -> bool:
        """Store a LOCAL_POSITION_NED; False (and counted) if its time_boot_ms does not increase."""
        t = msg.time_boot_ms
        if self._last_position_ms is not None and t <= self._last_position_ms:
            self.counters.out_of_order_position += 1
            return False
        self._last_position_ms = t
        self._positions.append(msg)
        return True

    def attitude(self, msg: Any) -> Tick | None:
        """The tick of an ATTITUDE; None (and counted) if its time_boot_ms does not increase."""
        t = msg.time_boot_ms
        if self._last_attitude_ms is not None and t <= self._last_attitude_ms:
            self.counters.out_of_order_attitude += 1
            return None
        self._last_attitude_ms = t
        euler = (msg.roll, msg.pitch, msg.yaw)
        rates = (msg.rollspeed, msg.pitchspeed, msg.yawspeed)
        for pos in reversed(self._positions):
            if pos.time_boot_ms <= t:
                if t - pos.time_boot_ms <= self.max_age_ms:
                    meas = to_paper_frame((pos.x, pos.y, pos.z), (pos.vx, pos.vy, pos.vz), euler, rates)
                    return Tick(t, meas, euler, rates)
                break
        self.counters.stale += 1
        return Tick(t, None, euler, rates)


class StepResult(NamedTuple):
    setpoint: Setpoint
    command: flight.FlightCommand | None
    """The controller's output; None when the state was not usable."""
    reference: flight.FlightReference
    replaced: str
    """'' when the controller's setpoint was sent, else why the safe command replaced it
    (``stale``, ``nonfinite_state``, ``nonfinite_command``)."""
    tilt_limited: bool


def finite_measurement(m: PaperMeasurement | None) -> bool:
    """Whether ``m`` is present and every field finite (one sum: NaN and inf propagate)."""
    return m is not None and math.isfinite(sum(m))


Actuation = RateLoopModel | ArduPilotAttitudeModel
"""The model of the autopilot's path from SET_ATTITUDE_TARGET to torque (``Autopilot.actuation``)."""


class FlightComputer:
    """The controller, the actuation mapping and the safety rules for one mission.

    ``hover_thrust_norm`` is the autopilot's hover thrust (MPC_THR_HOVER or
    MOT_THST_HOVER, 0..1); ``actuation`` the model of its path from a rate and
    thrust setpoint to torque: PX4's rate controller (``companion.actuation``)
    or ArduCopter's attitude controller (``companion.actuation_ardupilot``).
    """

    def __init__(self, mission: Mission, controller: str | None, hover_thrust_norm: float,
                 actuation: Actuation, counters: Counters) -> None:
        self.gains = mission.gains(controller)
        m = mission.model
        self.thrust = ThrustModel.from_hover(m.mass_kg, m.gravity_m_s2, hover_thrust_norm)
        lo, hi = thrust_envelope_n(self.thrust)
        self.model = dataclasses.replace(m, thrust_min_n=max(m.thrust_min_n, lo), thrust_max_n=min(m.thrust_max_n, hi))
        self.inertia = (m.ixx_kg_m2, m.iyy_kg_m2, m.izz_kg_m2)
        self.actuation = actuation
        self.rate_max_rad_s = actuation.rate_max_rad_s
        self.hover = safety.hover(hover_thrust_norm)
        self.counters = counters
        self._refs = tuple(mission.references[c] for c in flight.CHANNELS)
        self.start()

    def start(self) -> None:
        """Reset the controller and the reconstructed rate-loop integrator (mission start)."""
        self._state = flight.initial_state(self.gains)
        self._act: ActuationState | ArduPilotState = (ArduPilotState() if isinstance(self.actuation, ArduPilotAttitudeModel)
                                                      else ActuationState())

    def identified(self) -> dict[str, Any]:
        """What online identification found so far (empty without it)."""
        return {}

    def reference(self, t_s: float) -> flight.FlightReference:
        r = self._refs
        return flight.FlightReference(r[0].at(t_s), r[1].at(t_s), r[2].at(t_s), r[3].at(t_s))

    def step(self, tick: Tick, t_s: float, dt_s: float, period_s: float, landed: bool) -> StepResult:
        """One step at mission time ``t_s`` [s], ``dt_s`` [s] after the previous one (0 on
        the first); ``period_s`` is the nominal control period; ``landed`` freezes the
        reconstructed rate-loop integrator as the autopilot freezes its own."""
        ref = self.reference(t_s)
        meas = tick.measurement
        h = dt_s if dt_s > 0.0 else period_s
        if meas is None:
            self._follow(self.hover, tick, h, landed)
            return StepResult(self.hover, None, ref, "stale", False)
        if not finite_measurement(meas):
            self.counters.nonfinite_state += 1
            return StepResult(self.hover, None, ref, "nonfinite_state", False)
        state = flight.VehicleState(meas.z_m, meas.vz_m_s, meas.roll_rad, meas.pitch_rad, meas.yaw_rad,
                                    meas.p_rad_s, meas.q_rad_s, meas.r_rad_s)
        cmd, new_state = flight.step(self.gains, self.model, self._state, state, ref, dt_s)
        u = cmd.u
        u_frd = (u[0],) + torques_to_frd(u[1], u[2], u[3])
        act = self.actuation
        if isinstance(act, ArduPilotAttitudeModel):
            assert isinstance(self._act, ArduPilotState)
            sp, new_act = actuation_ardupilot.to_setpoint(u_frd, tick.rates_frd_rad_s, tick.euler_frd_rad,
                                                          self.inertia, self.thrust, act, self._act, h, landed)
        else:
            assert isinstance(self._act, ActuationState)
            sp, new_act = to_setpoint(u_frd, tick.rates_frd_rad_s, self.inertia, self.thrust, act, self._act, h,
                                      landed)
        if not safety.is_finite_setpoint(sp) or not safety.within_limits(sp, self.rate_max_rad_s):
            self.counters.nonfinite_command += 1
            self._follow(self.hover, tick, h, landed)
            return StepResult(self.hover, cmd, ref, "nonfinite_command", False)
        self._state = new_state
        tilted = safety.tilt_rad(meas.roll_rad, meas.pitch_rad) > self.model.tilt_max_rad
        if tilted:
            self.counters.tilt_limited += 1
            sp = safety.level(sp, tick.euler_frd_rad[0], tick.euler_frd_rad[1], self.rate_max_rad_s)
            self._follow(sp, tick, h, landed)
        else:
            self._act = new_act
        return StepResult(sp, cmd, ref, "", tilted)

    def _follow(self, sent: Setpoint, tick: Tick, dt_s: float, landed: bool) -> None:
        """Advance the reconstructed ArduPilot state by a setpoint sent instead of the controller's
        (ArduPilot integrates every sent rate into its target attitude; PX4's reconstructed
        integrator is left as it was)."""
        act = self.actuation
        if isinstance(act, ArduPilotAttitudeModel) and isinstance(self._act, ArduPilotState):
            _, self._act = actuation_ardupilot.step(act, self._act, sent.rates_frd_rad_s, sent.thrust_norm,
                                                    tick.euler_frd_rad, tick.rates_frd_rad_s, dt_s, landed)


def step_sample(seq: int, t_boot_ms: int, t_mission_s: float, phase: str, meas: PaperMeasurement,
                result: StepResult, type_mask: int, dt_s: float, latency_us: float) -> dict[str, Any]:
    """The telemetry step sample (companion.telemetry schema) of a step that ran the
    controller; ``type_mask`` is the SET_ATTITUDE_TARGET type_mask sent."""
    cmd = result.command
    assert cmd is not None
    ref = result.reference
    sp = result.setpoint
    chans = {}
    for name, c in zip(flight.CHANNELS, cmd.channels):
        chans[name] = {"e": c.e, "s": c.s, "s_dot": c.s_dot, "xi": c.xi, "omega": c.omega, "u": c.u, "u_unsat": c.u_unsat}
    return {
        "seq": seq,
        "t_boot_ms": t_boot_ms,
        "t_mission_s": t_mission_s,
        "phase": phase,
        "state": {"x_m": meas.x_m, "y_m": meas.y_m, "z_m": meas.z_m, "vz_m_s": meas.vz_m_s,
                  "roll_rad": meas.roll_rad, "pitch_rad": meas.pitch_rad, "yaw_rad": meas.yaw_rad,
                  "p_rad_s": meas.p_rad_s, "q_rad_s": meas.q_rad_s, "r_rad_s": meas.r_rad_s},
        "ref": {"z": list(ref.z), "roll": list(ref.roll), "pitch": list(ref.pitch), "yaw": list(ref.yaw)},
        "channels": chans,
        "u": list(cmd.u),
        "setpoint": {"time_boot_ms": t_boot_ms, "type_mask": type_mask, "thrust": sp.thrust_norm,
                     "rates_frd_rad_s": list(sp.rates_frd_rad_s)},
        "timing": {"dt_s": dt_s, "latency_us": latency_us},
    }
