"""The control loop and the flight procedure (runtime layer).

The tick is ATTITUDE: every one. On each the loop takes the newest
LOCAL_POSITION_NED predicted to the ATTITUDE's time_boot_ms
(``companion.tick.StateAligner``), and sends exactly one SET_ATTITUDE_TARGET
(type_mask 128: body rates and thrust) to the autopilot whose ``time_boot_ms`` is
the ATTITUDE's own (the lockstep echo of docs/protocol.md). What it sends depends
on the phase:

=============  ===============================================================
``waiting``    nothing (until the first state after setup)
``preflight``  idle (thrust 0, rates 0): streamed while the autopilot gets
               ready, before the mode change (as MAVSDK does) and while arming
``liftoff``    from the arm ACK: 1.05 x hover thrust, rates 0, until the
               vehicle leaves the ground (EXTENDED_SYS_STATE no longer
               ON_GROUND, or the estimate 0.3 m above its height at the ACK:
               the only sign from an autopilot without EXTENDED_SYS_STATE);
               the controller does not run, so nothing winds up (ArduCopter
               keeps its motors off for ARMING_DELAY, 2 s)
``mission``    the controller's setpoint; mission time t = 0 at the lift-off
               tick (controller and integrators start there), t and every dt
               from time_boot_ms
``landing``    hover (hover thrust, rates 0) until the land mode shows, then
               idle; idle throughout if the mission never started
``stopped``    nothing
=============  ===============================================================

Hover rather than idle until the land mode shows, because until the autopilot
has switched, a setpoint still acts and zero thrust would drop the vehicle.

The setpoint is sent first; the telemetry sample, the ``--trace`` line and any
event follow, so that telemetry never adds to the reaction latency (ATTITUDE
received -> SET_ATTITUDE_TARGET sent, ``timing.latency_us`` in the sample).

Safety: stale ticks (the newest position more than ``stale_s``, default 0.1 s of
stamp time, from the ATTITUDE) and non-finite states or commands get the safe
command (hover in the mission, idle otherwise) instead of the controller's; the
tilt limit levels the vehicle (``companion.safety``). No fresh state for the
watchdog time (the larger of 3 control periods and ``stale_s``) of wall-clock
time (simulated time may stop): the safe command is sent every period; after
``stale_timeout_s`` the mission is aborted and the vehicle landed. The mission's
flight envelope (``companion.envelope``) is checked before anything is sent
(:func:`fly`: InputError naming the field) and on every lift-off and mission tick
(:class:`EnvelopeExceeded`: landed). Another controller on the vehicle
(``companion.session.SecondController``, also a vehicle armed before the companion
armed it) aborts and lands. The autopilot lost or restarted, the mode changed by
someone else, or the vehicle disarmed: the loop stops commanding at once. A first
SIGINT/SIGTERM (:class:`StopRequest`) lands, a second one stops at once.

Every replaced mission tick (stale, non-finite state or command) is counted by
reason in the :class:`FlightReport`, and so are the ticks missing from a gap in
the ATTITUDE stamps longer than ``stale_s`` (``gap``: counted in stamp time, so a
lockstep simulation that waits for a slow companion shows none), in the
``mission_end`` event and the final log line; a flight that replaced more than
``max_replaced_share`` of its ticks, or had that share levelled by the tilt limit,
is reported as not clean (:attr:`FlightReport.clean`; the command line exits 3).
``mission_end`` and the report also carry the control periods missing from
ATTITUDE stamp gaps (``missing_ticks``) and the link's figures
(``Session.link_stats``: sequence-number loss, foreign and refused frames).

:func:`fly` runs a whole mission and returns a :class:`FlightReport` or raises
``FlightAborted`` naming the reason:

1. wait for the autopilot's HEARTBEAT, read its parameters (hover thrust, rate
   loop, setpoint timeout), build the controller;
2. ArduPilot: set GUID_OPTIONS bit 3 (other bits kept) so ``thrust`` is thrust;
3. SET_MESSAGE_INTERVAL: ATTITUDE and LOCAL_POSITION_NED at the control rate,
   EXTENDED_SYS_STATE at 50 Hz (the landed flag), SYS_STATUS and (ArduPilot)
   EKF_STATUS_REPORT at 2 Hz;
4. wait (``SessionTimeouts.ready_timeout_s``, 90 s) for a state and the
   autopilot's readiness (``companion.readiness``); idle setpoints stream from
   the first state on;
5. the control mode (PX4 OFFBOARD, ArduPilot GUIDED_NOGPS), confirmed from
   HEARTBEAT; from then on a HEARTBEAT in another mode stops the flight;
6. arm (ArduPilot: retried until ACCEPTED); lift-off within
   ``liftoff_timeout_s`` (10 s of stamp time) or the vehicle is landed; a disarm
   during the mission stops it;
7. after warmup_s + duration_s of mission time: the land mode (PX4 AUTO_LAND,
   NAV_LAND if refused; ArduPilot LAND), landed (EXTENDED_SYS_STATE ON_GROUND),
   and the autopilot's own disarm (a disarm command if it does not come).

Around that procedure (``_Flight``): the parameters read in 1. are the whole
attitude path of ``Autopilot.actuation`` (PX4's rate loop, ArduCopter's shaping,
angle P, rate PID and angle boost); without ``[model]`` in the mission the
autopilot's vehicle is compared with the default model and every contradiction
is a loud warning (``companion.vehicle_check``: log, ``vehicle_model`` event,
``FlightReport.model_warnings``). Whatever ends the flight (completed, aborted,
landed on SIGINT/SIGTERM, stopped at once by a second signal, failed), every
parameter the companion changed (2.) is set back; a restore that fails is logged
as an error and named in ``FlightReport.params_not_restored`` or the abort reason.
"""

from __future__ import annotations

import json
import logging
import math
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

from companion import envelope, safety, vehicle_check
from companion.actuation import ActuationError, Setpoint
from companion.autopilots import ARDUPILOT, GUID_OPTIONS_THRUST_AS_THRUST
from companion.control.common import GainError
from companion.errors import CompanionError, FlightAborted, InputError, SessionError
from companion.identification import IdentificationError
from companion.mavlink_io import (
    MSG_ATTITUDE,
    MSG_EXTENDED_SYS_STATE,
    MSG_LOCAL_POSITION_NED,
    TYPE_MASK_RATES_THRUST,
    Message,
)
from companion.mission_file import Mission
from companion.session import (
    ACCEPTED,
    CMD_ARM_DISARM,
    LANDED_ON_GROUND,
    LANDED_UNDEFINED,
    MSG_ATTITUDE_TARGET,
    AutopilotLost,
    AutopilotRebooted,
    CommandFailed,
    ModeTakenOver,
    SecondController,
    Session,
    SessionTimeouts,
    VehicleDisarmed,
)
from companion.telemetry import NullTelemetry, TelemetrySink
from companion.tick import Counters, FlightComputer, StateAligner, Tick, finite_measurement, step_sample
from mavwire.errors import LinkError
from mavwire.link import open_link

log = logging.getLogger(__name__)

WAITING, PREFLIGHT, LIFTOFF, MISSION, LANDING, STOPPED = (
    "waiting", "preflight", "liftoff", "mission", "landing", "stopped")
BUSY_POLL_SWITCH_INTERVAL_S = 2e-4
"""With busy polling, how soon another thread (the telemetry publisher) gets the interpreter [s]."""
STALE_PERIODS = 3.0
"""Control periods without a fresh state (at least the stale time) before the watchdog sends
the safe command."""
LIFTOFF_THRUST_FACTOR = 1.05
"""Thrust between the arm ACK and lift-off: this times the autopilot's hover thrust (a land
detector that compares thrust with hover, as sitl-plant's does, then sees a take-off)."""
LIFTOFF_CLIMB_M = 0.3
"""A climb of the estimate this large [m] since the arm ACK also counts as lift-off (the only
sign without EXTENDED_SYS_STATE)."""
DEFAULT_MAX_REPLACED_SHARE = 0.01
"""A flight that replaced more than this share of its mission ticks is not a clean success."""


class StopRequest:
    """Set from a signal handler: the first request lands, a second one stops at once."""

    def __init__(self) -> None:
        self.count = 0
        self.reason = ""
        self.signum = 0

    def request(self, reason: str, signum: int = 0) -> None:
        self.count += 1
        self.reason = reason
        self.signum = signum


class Interrupted(CompanionError):
    """A stop was requested (first request: land)."""


class StopNow(CompanionError):
    """A second stop was requested: stop commanding at once."""


class StateLost(SessionError):
    """No fresh state for longer than the stale timeout."""


class LiftoffTimeout(SessionError):
    """Armed, but the vehicle did not leave the ground in time."""


class EnvelopeExceeded(SessionError):
    """The vehicle left the mission's flight envelope (companion.envelope)."""


@dataclass(frozen=True)
class CompanionConfig:
    """How to reach the autopilot and fly the mission."""

    endpoint: str = "udpin:127.0.0.1:14540"
    autopilot: str = "auto"
    """``auto``, ``px4`` or ``ardupilot``."""
    sysid: int = 1
    compid: int = 191
    controller: str | None = None
    """Controller name; None: the mission file's."""
    rate_hz: float | None = None
    """Control rate [Hz]; None: the mission file's timing.control_rate_hz."""
    trace_path: str | Path | None = None
    """Write every step sample as one JSON line here."""
    stale_timeout_s: float = 1.0
    """Abort (and land) after this long [s, wall] without a fresh state in flight."""
    stale_s: float | None = None
    """A tick whose newest LOCAL_POSITION_NED is more than this far [s of time_boot_ms]
    from its ATTITUDE is stale (replaced by the safe command); None: the mission file's
    timing.stale_s (default 0.1 s)."""
    max_replaced_share: float = DEFAULT_MAX_REPLACED_SHARE
    """Largest share (0..1) of replaced mission ticks a clean flight may have."""
    liftoff_timeout_s: float = 10.0
    """After the arm ACK, wait this long [s of time_boot_ms] for the vehicle to leave the
    ground (ArduCopter: ARMING_DELAY 2 s, then spool-up; about 2.5 s)."""
    busy_poll: bool = False
    """Poll the link without sleeping (Session.busy_poll): lower latency, one busy core."""
    landed_state_rate_hz: float = 50.0
    """EXTENDED_SYS_STATE rate requested (landed flag of the rate-loop model)."""
    attitude_target_rate_hz: float = 50.0
    """ATTITUDE_TARGET rate requested from PX4-like autopilots (the second-controller check)."""
    signing_key: bytes | None = None
    """MAVLink 2 signing key (32 bytes, mavwire.signing); None: unsigned."""
    signing_link_id: int = 0
    """Link id of the companion's signed frames (0..255)."""
    timeouts: SessionTimeouts = SessionTimeouts()


@dataclass
class FlightReport:
    """What a completed flight reports."""

    mission: str
    controller: str
    autopilot: str
    steps: int
    """Controller steps flown."""
    counters: Counters
    bad_frames: int
    latencies_us: list[float] = field(repr=False)
    """Reaction latency of every controller step [us]."""
    ticks: int = 0
    """Mission ticks: controller steps plus the ticks replaced or missing."""
    replaced: dict[str, int] = field(default_factory=dict)
    """Replaced mission ticks by reason (``stale``, ``nonfinite_state``, ``nonfinite_command``,
    ``gap``: control periods missing from a gap in the ATTITUDE stamps longer than the stale time)."""
    max_replaced_share: float = DEFAULT_MAX_REPLACED_SHARE
    liftoff_s: float = math.nan
    """From the arm ACK to lift-off [s of time_boot_ms]."""
    model_warnings: list[str] = field(default_factory=list)
    """Where the autopilot's parameters contradict the vehicle model flown (no [model] given)."""
    identified: dict[str, Any] = field(default_factory=dict)
    """What online identification found (``companion.identification``), by quantity."""
    params_not_restored: str = ""
    """'' when every parameter the companion changed was set back, else which were not."""
    tilt_limited: int = 0
    """Mission ticks on which the tilt limit levelled the vehicle instead of the controller."""
    missing_ticks: int = 0
    """Control periods missing from gaps in the ATTITUDE stamps in the mission (lost or never
    sent: the autopilot's own stream gaps count too)."""
    link: dict[str, Any] = field(default_factory=dict)
    """``Session.link_stats()``: the autopilot's sequence-number loss, foreign and refused frames."""

    @property
    def replaced_ticks(self) -> int:
        return sum(self.replaced.values())

    @property
    def replaced_share(self) -> float:
        """Replaced mission ticks / mission ticks (0 without ticks)."""
        return self.replaced_ticks / self.ticks if self.ticks else 0.0

    @property
    def tilt_limited_share(self) -> float:
        return self.tilt_limited / self.ticks if self.ticks else 0.0

    @property
    def clean(self) -> bool:
        """Whether at most ``max_replaced_share`` of the mission ticks were replaced, and at
        most that share levelled by the tilt limit."""
        return self.replaced_share <= self.max_replaced_share and self.tilt_limited_share <= self.max_replaced_share

    def latency_percentiles_us(self) -> dict[str, float]:
        """p50, p90, p99 and max of the reaction latency [us] (NaN without steps)."""
        xs = sorted(self.latencies_us)
        if not xs:
            return {"p50": math.nan, "p90": math.nan, "p99": math.nan, "max": math.nan}

        def q(p: float) -> float:
            return xs[min(len(xs) - 1, int(p * len(xs)))]

        return {"p50": q(0.5), "p90": q(0.9), "p99": q(0.99), "max": xs[-1]}


class ControlLoop:
    """The session's message handler: ticks, phases, safety watchdog, telemetry."""

    def __init__(self, session: Session, mission: Mission, controller: str, rate_hz: float,
                 sink: TelemetrySink, trace: IO[str] | None, stop: StopRequest, stale_timeout_s: float,
                 clock: Callable[[], float] = time.monotonic, stale_s: float | None = None,
                 liftoff_timeout_s: float = 10.0) -> None:
        self.session = session
        self.mission = mission
        self.controller = controller
        self.rate_hz = rate_hz
        self.period_s = 1.0 / rate_hz
        self.sink = sink
        self.trace = trace
        self.stop = stop
        self.stale_timeout_s = stale_timeout_s
        self.clock = clock
        self.counters = Counters()
        self.stale_s = mission.timing.stale_s if stale_s is None else stale_s
        self.aligner = StateAligner(self.counters, self.stale_s)
        self.liftoff_timeout_s = liftoff_timeout_s
        self.watchdog_s = max(STALE_PERIODS * self.period_s, self.stale_s)
        """Wall time without a fresh state before the watchdog sends the safe command [s]."""
        self.computer: FlightComputer | None = None
        self.phase = WAITING
        self.has_state = False
        self.mission_done = False
        self.land_confirmed = False
        self.flown = False
        """Whether the mission started (the companion took the vehicle off the ground)."""
        self.arm_accepted = False
        """Whether the autopilot ACCEPTED the companion's arm command."""
        self.steps = 0
        self.mission_ticks = 0
        self.replaced: dict[str, int] = {}
        self.liftoff_s = math.nan
        self.setpoints_sent = 0
        self.latencies_us: list[float] = []
        self.envelope = mission.envelope
        self.missing_ticks = 0
        self._prev_att_ms: int | None = None
        self._stops_seen = 0
        self._arming = False
        self._t0_ms = 0
        self._prev_step_ms: int | None = None
        self._prev_tick_ms: int | None = None
        self._last_ms = 0
        self._last_fresh = -math.inf
        self._next_safe = 0.0
        self._stale_reported = False
        self._tilt_active = False
        self._saturated = [False, False, False, False]
        self._landed_state: int | None = None
        self._arm_ms = 0
        self._z_at_arm: float | None = None
        self._liftoff_by = ""
        self._seq = 0
        self._total_s = mission.timing.total_s
        self._announce_start = False

    # -- the tick ----------------------------------------------------------------------

    def on_attitude(self, msg: Message, rx_ns: int) -> None:
        tick = self.aligner.attitude(msg)
        if tick is None or self.phase == STOPPED:
            return
        t_ms = tick.time_boot_ms
        self._last_ms = t_ms
        phase = self.phase
        if phase == WAITING:
            if self.computer is None or not finite_measurement(tick.measurement):
                return
            self.phase = phase = PREFLIGHT
            self.has_state = True
        if phase == PREFLIGHT and self.arm_accepted:
            self.phase = phase = LIFTOFF
            self._arm_ms = t_ms
            log.info("armed: thrust %.3f until the vehicle leaves the ground", self._liftoff_command().thrust_norm)
        if phase == LIFTOFF:
            if not self._lifted_off(tick):
                self._send(self._liftoff_command(), t_ms)
                self._check_envelope(tick)
                if finite_measurement(tick.measurement):
                    self._last_fresh = self.clock()
                if (t_ms - self._arm_ms) * 1e-3 > self.liftoff_timeout_s:
                    raise LiftoffTimeout(f"armed but still on the ground after {self.liftoff_timeout_s:g} s "
                                         f"(landed_state {self._landed_state}, climb below {LIFTOFF_CLIMB_M:g} m)")
                return
            self._start_mission(t_ms)
            phase = MISSION
        if phase == MISSION:
            t_s = (t_ms - self._t0_ms) * 1e-3
            prev_att = self._prev_att_ms
            self._prev_att_ms = t_ms
            if prev_att is not None and t_ms - prev_att > 1.5e3 * self.period_s:
                self.missing_ticks += max(0, round((t_ms - prev_att) * 1e-3 * self.rate_hz) - 1)
            if t_s < self._total_s - 0.5 * self.period_s:
                self._mission_step(tick, t_s, rx_ns)
                self._check_envelope(tick)
                return
            self.phase = LANDING
            self.mission_done = True
            self._send(self._safe_command(), t_ms)
            self._end_mission(t_ms, t_s)
        else:
            self._send(self._safe_command(), t_ms)
        if finite_measurement(tick.measurement):
            self._last_fresh = self.clock()

    def _check_envelope(self, tick: Tick) -> None:
        """EnvelopeExceeded (the flight lands) when a finite state is outside the envelope."""
        m = tick.measurement
        if m is None or not finite_measurement(m):
            return
        why = envelope.violation(self.envelope, m)
        if why:
            self._event("envelope", tick.time_boot_ms, why)
            raise EnvelopeExceeded(f"left the flight envelope: {why}")

    def _lifted_off(self, tick: Tick) -> bool:
        """Whether the vehicle left the ground: EXTENDED_SYS_STATE no longer ON_GROUND, or
        the estimate climbed LIFTOFF_CLIMB_M since the arm ACK."""
        ls = self._landed_state
        if ls is not None and ls not in (LANDED_ON_GROUND, LANDED_UNDEFINED):
            self._liftoff_by = "landed_state"
            return True
        m = tick.measurement
        if not finite_measurement(m):
            return False
        assert m is not None
        if self._z_at_arm is None:
            self._z_at_arm = m.z_m
        if m.z_m - self._z_at_arm >= LIFTOFF_CLIMB_M:
            self._liftoff_by = "climb"
            return True
        return False

    def _liftoff_command(self) -> Setpoint:
        assert self.computer is not None
        return safety.hover(min(1.0, LIFTOFF_THRUST_FACTOR * self.computer.hover.thrust_norm))

    def _mission_step(self, tick: Tick, t_s: float, rx_ns: int) -> None:
        computer = self.computer
        assert computer is not None
        t_ms = tick.time_boot_ms
        prev = self._prev_step_ms
        dt_s = (t_ms - prev) * 1e-3 if prev is not None else 0.0
        res = computer.step(tick, t_s, dt_s, self.period_s, self._landed())
        self._send(res.setpoint, t_ms)
        latency_us = (time.perf_counter_ns() - rx_ns) * 1e-3
        self.mission_ticks += 1
        prev_tick = self._prev_tick_ms
        self._prev_tick_ms = t_ms
        if prev_tick is not None and t_ms - prev_tick > self.stale_s * 1000.0:
            missing = max(0, round((t_ms - prev_tick) * 1e-3 * self.rate_hz) - 1)
            self.mission_ticks += missing
            self.replaced["gap"] = self.replaced.get("gap", 0) + missing
        # Everything below happens after the setpoint left.
        if self._announce_start:
            self._announce_start = False
            self._event("mission_start", t_ms, f"{self.mission.name} with {self.controller}",
                        scenario=self.mission.name, controller=self.controller, warmup_s=self.mission.timing.warmup_s,
                        duration_s=self.mission.timing.duration_s, control_rate_hz=self.rate_hz,
                        liftoff_s=self.liftoff_s, liftoff_by=self._liftoff_by)
        if res.replaced not in ("stale", "nonfinite_state"):
            self._last_fresh = self.clock()
        if res.replaced:
            self.replaced[res.replaced] = self.replaced.get(res.replaced, 0) + 1
            if res.replaced != "stale":
                self._safety_event(res.replaced, t_ms)
            return
        self._prev_step_ms = t_ms
        self.steps += 1
        self.latencies_us.append(latency_us)
        sample = step_sample(self._seq, t_ms, t_s, MISSION, tick.measurement, res, TYPE_MASK_RATES_THRUST,
                             dt_s, latency_us)
        self._seq += 1
        if self.trace is not None:
            self.trace.write(json.dumps(sample) + "\n")
        self._publish_step(sample)
        if res.tilt_limited != self._tilt_active:
            self._tilt_active = res.tilt_limited
            if res.tilt_limited:
                log.warning("tilt beyond %.2f rad: levelling", computer.model.tilt_max_rad)
                self._event("saturation", t_ms, "tilt_limit")
        for i, ch in enumerate(res.command.channels):  # type: ignore[union-attr]
            sat = ch.u != ch.u_unsat
            if sat != self._saturated[i]:
                self._saturated[i] = sat
                if sat:
                    self._event("saturation", t_ms, ("z", "roll", "pitch", "yaw")[i])

    def _send(self, sp: Setpoint, t_ms: int) -> None:
        s = self.session
        assert s.target is not None
        r = sp.rates_frd_rad_s
        s.send_setpoint(s.codec.set_attitude_target_rates(t_ms, s.target[0], s.target[1], r, sp.thrust_norm),
                        (r[0], r[1], r[2], sp.thrust_norm), t_ms)
        self.setpoints_sent += 1

    def _safe_command(self) -> Setpoint:
        """Hover while the vehicle may be in the air under the companion's control, else idle."""
        flying = self.phase == MISSION or (self.phase == LANDING and self.flown and not self.land_confirmed)
        return self.computer.hover if flying and self.computer is not None else safety.IDLE

    def _landed(self) -> bool:
        if self._landed_state is None:
            return not self.session.armed
        return self._landed_state == LANDED_ON_GROUND

    def _start_mission(self, t_ms: int) -> None:
        assert self.computer is not None
        self.computer.start()
        self.flown = True
        self._t0_ms = t_ms
        self.liftoff_s = (t_ms - self._arm_ms) * 1e-3
        self._prev_step_ms = None
        self._prev_tick_ms = None
        self.phase = MISSION
        self._announce_start = True
        log.info("lift-off (%s) %.3f s after the arm ACK: mission %s started (%s, %g s)", self._liftoff_by,
                 self.liftoff_s, self.mission.name, self.controller, self.mission.timing.total_s)

    def _end_mission(self, t_ms: int, t_s: float) -> None:
        n = sum(self.replaced.values())
        share = n / self.mission_ticks if self.mission_ticks else 0.0
        detail = ", ".join(f"{v} {k}" for k, v in sorted(self.replaced.items())) or "none"
        log.info("mission %s flown (%d steps, t = %.3f s, %d of %d ticks replaced: %s): landing", self.mission.name,
                 self.steps, t_s, n, self.mission_ticks, detail)
        link = self.session.link_stats()
        log.info("link: %d of %d frames from the autopilot lost (%.1f %%), %d missing ticks, %d foreign datagrams",
                 link["lost"], link["received"] + link["lost"], 100.0 * link["loss_share"], self.missing_ticks,
                 link["foreign_datagrams"])
        self._event("mission_end", t_ms, f"{self.steps} steps, {n} of {self.mission_ticks} ticks replaced",
                    steps=self.steps, ticks=self.mission_ticks, replaced=dict(self.replaced), replaced_share=share,
                    missing_ticks=self.missing_ticks, tilt_limited=self.counters.tilt_limited, link=link)

    # -- other messages ----------------------------------------------------------------

    def on_position(self, msg: Message) -> None:
        self.aligner.position(msg)

    def on_extended_sys_state(self, msg: Message) -> None:
        self._landed_state = msg.landed_state

    def on_command_ack(self, command: int, result: int) -> None:
        if command == CMD_ARM_DISARM and self._arming and result == ACCEPTED:
            self._arming = False
            self.arm_accepted = True

    def on_autopilot_event(self, kind: str, detail: str) -> None:
        self._event(kind, self._last_ms, detail)

    def expect_arm(self) -> None:
        """The next ACCEPTED arm command starts the mission at the following tick."""
        self._arming = True

    # -- watchdog ----------------------------------------------------------------------

    def housekeeping(self, now: float) -> float:
        if self.stop.count > self._stops_seen:
            self._stops_seen = self.stop.count
            if self.stop.count > 1:
                raise StopNow(f"stopped by a second {self.stop.reason}")
            if self.phase != LANDING:
                raise Interrupted(f"interrupted by {self.stop.reason}")
        if self.phase not in (PREFLIGHT, LIFTOFF, MISSION, LANDING):
            return math.inf
        quiet = now - self._last_fresh
        limit = self.watchdog_s
        if quiet <= limit:
            if self._stale_reported:
                self._stale_reported = False
                log.info("fresh state again")
                self._event("stale_state", self._last_ms, "recovered")
            return self._last_fresh + limit
        if not self._stale_reported:
            self._stale_reported = True
            log.warning("no fresh state for %.0f ms: sending the safe command", quiet * 1e3)
            self._event("stale_state", self._last_ms, f"no fresh state for {quiet * 1e3:.0f} ms")
        if self.phase in (PREFLIGHT, LIFTOFF, MISSION) and quiet > self.stale_timeout_s:
            raise StateLost(f"no fresh ATTITUDE/LOCAL_POSITION_NED for {quiet:.1f} s")
        if now >= self._next_safe:
            self._next_safe = now + self.period_s
            self._send(self._liftoff_command() if self.phase == LIFTOFF else self._safe_command(), self._last_ms)
        return now + self.period_s

    # -- telemetry ---------------------------------------------------------------------

    def _safety_event(self, what: str, t_ms: int) -> None:
        n = self.counters.nonfinite_state if what == "nonfinite_state" else self.counters.nonfinite_command
        if n == 1 or n % 250 == 0:  # the first, then one a second at 250 Hz
            log.warning("%s (%d so far): hover command sent instead", what.replace("_", " "), n)
            self._event("safety", t_ms, f"{what}: hover command sent", count=n)

    def _publish_step(self, sample: dict[str, Any]) -> None:
        try:
            self.sink.step(sample)
        except Exception as exc:  # a telemetry failure must never stop the flight
            self._telemetry_failed(exc)

    def _event(self, kind: str, t_ms: int, detail: str, **fields: Any) -> None:
        try:
            self.sink.event(kind, t_ms, detail, **fields)
        except Exception as exc:
            self._telemetry_failed(exc)

    def _telemetry_failed(self, exc: Exception) -> None:
        log.error("telemetry failed (%s); continuing without it", exc)
        self.sink = NullTelemetry()


IDENTIFIED_WARNING_RATIO = 0.3
"""Without [model], an identified value this far (relative) from the autopilot's is a model warning."""


class _Flight:
    def __init__(self, session: Session, mission: Mission, config: CompanionConfig, sink: TelemetrySink,
                 trace: IO[str] | None, stop: StopRequest) -> None:
        self.s = session
        self.mission = mission
        self.config = config
        self.controller = config.controller or mission.controller
        self.rate_hz = config.rate_hz or mission.timing.control_rate_hz
        self.loop = ControlLoop(session, mission, self.controller, self.rate_hz, sink, trace, stop,
                                config.stale_timeout_s, stale_s=config.stale_s,
                                liftoff_timeout_s=config.liftoff_timeout_s)
        session.handler = self.loop
        session.busy_poll = config.busy_poll
        self.changed_params: dict[str, float] = {}
        """Parameters the companion changed on the autopilot -> their values before."""
        self.model_warnings: list[str] = []

    def run(self) -> FlightReport:
        """Fly; every parameter changed on the autopilot is restored whatever the outcome."""
        try:
            try:
                self._prepare()
                self._take_off()
                self.s.wait_for(lambda: self.loop.mission_done, math.inf)
                self._land()
            except (ModeTakenOver, AutopilotLost, AutopilotRebooted, VehicleDisarmed, StopNow, LinkError) as exc:
                self.loop.phase = STOPPED
                raise FlightAborted(f"{exc}; stopped commanding", landed=False) from None
            except (Interrupted, SessionError) as exc:
                raise self._abort(str(exc)) from None
        except FlightAborted as exc:
            failed = self._restore_params()
            if failed:
                raise FlightAborted(f"{exc.reason}; {failed}", exc.landed) from None
            raise
        except BaseException:
            self._restore_params()
            raise
        failed = self._restore_params()
        self.loop.phase = STOPPED
        ap = self.s.autopilot
        computer = self.loop.computer
        if computer is not None and not self.mission.model_given:
            self._report_identified(computer)
        loop = self.loop
        return FlightReport(self.mission.name, self.controller, ap.name if ap else "", loop.steps,
                            loop.counters, self.s.codec.bad_frames, loop.latencies_us, ticks=loop.mission_ticks,
                            replaced=dict(loop.replaced), max_replaced_share=self.config.max_replaced_share,
                            liftoff_s=loop.liftoff_s, model_warnings=list(self.model_warnings),
                            identified=computer.identified() if computer is not None else {},
                            params_not_restored=failed, tilt_limited=loop.counters.tilt_limited,
                            missing_ticks=loop.missing_ticks, link=self.s.link_stats())

    def _check_vehicle(self, params: dict[str, float]) -> None:
        """No [model]: warn loudly where the autopilot's parameters contradict the default model."""
        ap = self.s.autopilot
        assert ap is not None
        found = vehicle_check.contradictions(self.mission.model, ap.name, params, ap.hover_param)
        ident = self.mission.identification
        learning = ("identification is off" if not ident.enabled else
                    "online identification adapts " + " and ".join(
                        what for what, on in (("the thrust scale", ident.thrust),
                                              ("the control effectiveness", ident.effectiveness)) if on))
        if not found:
            log.info("no [model] in %s: flying the default vehicle model (%g kg); %s", self.mission.source,
                     self.mission.model.mass_kg, learning)
            return
        for text in found:
            log.warning("vehicle model: no [model] in %s, and the autopilot contradicts the default: %s",
                        self.mission.source, text)
        log.warning("vehicle model: describe the vehicle in [model]; until then %s", learning)
        self.model_warnings.extend(found)
        self.loop.on_autopilot_event("vehicle_model", "; ".join(found))

    def _report_identified(self, computer: FlightComputer) -> None:
        """No [model]: what identification adopted far from the default model is a model warning too."""
        first: dict[str, float] = {}
        for _, what, before, _after in computer.adoptions:
            first.setdefault(what, before)
        for what, before in first.items():
            now = (computer.thrust_target_m_s2 if what == "thrust_accel_m_s2"
                   else computer.effectiveness[("effectiveness_roll", "effectiveness_pitch",
                                                "effectiveness_yaw").index(what)])
            if abs(now / before - 1.0) > IDENTIFIED_WARNING_RATIO:
                text = f"identified {what} {now:.3g} where the default model and the autopilot gave {before:.3g}"
                log.warning("vehicle model: %s; describe the vehicle in [model]", text)
                self.model_warnings.append(text)

    def _set_param(self, name: str, value: float) -> None:
        """PARAM_SET that :meth:`_restore_params` undoes at the end (the first value seen is kept)."""
        if name not in self.changed_params:
            self.changed_params[name] = self.s.params[name]
        self.s.set_param(name, value)

    def _restore_params(self) -> str:
        """Set every changed parameter back; '' or what could not be restored (logged as an error).

        Runs after landing, after an abort and after a stop request; the guards are
        lifted first, since the companion no longer flies.
        """
        s = self.s
        s.guard_mode = None
        s.guard_armed = False
        self.loop.phase = STOPPED
        failed = []
        for name, value in list(self.changed_params.items()):
            try:
                s.set_param(name, value)
            except (SessionError, LinkError, StopNow, Interrupted) as exc:
                log.error("could not restore %s to %g: %s", name, value, exc)
                failed.append(f"{name} (still {s.params.get(name)!r}, was {value:g})")
                continue
            del self.changed_params[name]
            log.info("%s restored to %g", name, value)
        return f"parameter(s) not restored: {', '.join(failed)}" if failed else ""

    def _prepare(self) -> None:
        s, loop = self.s, self.loop
        ap = s.wait_autopilot()
        if s.armed:
            # Someone else flies it: refuse before sending it anything but HEARTBEAT.
            loop.phase = STOPPED
            raise FlightAborted("the vehicle is armed already: another controller or a pilot flies it; "
                                "not touching it", landed=False)
        probes = {} if self.mission.model_given else vehicle_check.probe_params(ap.name)
        params = s.read_params(ap.required_params, {**ap.optional_params, **probes})
        hover = params[ap.hover_param]
        try:
            loop.computer = FlightComputer(self.mission, self.controller, hover,
                                           ap.actuation(params, self.mission.torque_scale_n_m), loop.counters,
                                           self.mission.identification)
        except (ActuationError, GainError, IdentificationError) as exc:
            raise SessionError(f"cannot fly with the autopilot's parameters ({ap.hover_param}={hover:g}): {exc}") from None
        if not self.mission.model_given:
            self._check_vehicle(params)
        keep_alive = ap.setpoint_timeout_s(params)
        if loop.period_s * STALE_PERIODS >= 0.5 * keep_alive:
            raise SessionError(f"control rate {self.rate_hz:g} Hz is too slow for the autopilot's setpoint timeout "
                               f"of {keep_alive:g} s (need > {2.0 * STALE_PERIODS / keep_alive:g} Hz)")
        if loop.watchdog_s >= 0.5 * keep_alive:
            raise InputError(f"stale time {loop.stale_s:g} s is too long for the autopilot's setpoint timeout "
                             f"of {keep_alive:g} s (need < {0.5 * keep_alive:g} s)")
        if ap is ARDUPILOT:
            options = int(params["GUID_OPTIONS"])
            if not options & GUID_OPTIONS_THRUST_AS_THRUST:
                self._set_param("GUID_OPTIONS", options | GUID_OPTIONS_THRUST_AS_THRUST)
        s.set_message_interval(MSG_ATTITUDE, self.rate_hz, "ATTITUDE")
        s.set_message_interval(MSG_LOCAL_POSITION_NED, self.rate_hz, "LOCAL_POSITION_NED")
        try:
            s.set_message_interval(MSG_EXTENDED_SYS_STATE, self.config.landed_state_rate_hz, "EXTENDED_SYS_STATE")
        except CommandFailed as exc:
            log.warning("%s: the landed flag comes from arming alone", exc)
        if ap.reports_rate_setpoint:
            try:
                s.set_message_interval(MSG_ATTITUDE_TARGET, self.config.attitude_target_rate_hz, "ATTITUDE_TARGET")
            except CommandFailed as exc:
                log.warning("%s: a second controller is detected without the autopilot's setpoint report", exc)
            else:
                s.check_setpoints = True
        s.request_readiness_streams()
        s.wait_ready(lambda: loop.has_state)

    def _take_off(self) -> None:
        s, loop = self.s, self.loop
        ap = s.autopilot
        assert ap is not None
        s.tick_period_s = loop.period_s
        if s.armed:
            raise SecondController("the vehicle was armed by someone else while the companion prepared: another "
                                   "controller or a pilot flies it")
        s.set_mode(ap.control_mode)
        s.guard_mode = ap.control_mode
        loop.expect_arm()
        s.arm()
        if not s.wait_confirmed(lambda: s.armed):
            raise CommandFailed("COMPONENT_ARM_DISARM(arm) accepted but HEARTBEAT still shows disarmed")
        s.guard_armed = True

    def _land(self) -> None:
        s, loop = self.s, self.loop
        loop.phase = LANDING
        s.land()
        loop.land_confirmed = True
        s.wait_landed_and_disarmed()
        loop.phase = STOPPED

    def _abort(self, reason: str) -> FlightAborted:
        s = self.s
        if not (s.armed or self.loop.arm_accepted):
            self.loop.phase = STOPPED
            return FlightAborted(reason, landed=False)
        log.warning("%s: landing", reason)
        try:
            self._land()
        except (SessionError, StopNow, LinkError) as exc:
            self.loop.phase = STOPPED
            return FlightAborted(f"{reason}; landing failed: {exc}", landed=False)
        return FlightAborted(f"{reason}; landed", landed=True)


def fly(mission: Mission, config: CompanionConfig = CompanionConfig(), sink: TelemetrySink | None = None,
        stop: StopRequest | None = None) -> FlightReport:
    """Fly ``mission`` with the autopilot at ``config.endpoint``.

    Returns the report of a completed mission (flown, landed, disarmed). Raises
    ``WireInputError`` for a malformed endpoint, ``LinkError`` when the link cannot
    open, ``FlightAborted`` (with the reason and whether the vehicle was landed)
    otherwise.
    """
    rate_hz = config.rate_hz or mission.timing.control_rate_hz
    try:
        envelope.check_mission(mission.envelope, mission.references, rate_hz, mission.timing.total_s)
    except envelope.EnvelopeError as exc:
        raise InputError(f"{mission.source}: {exc}") from None
    link = open_link(config.endpoint)
    try:
        trace = open(config.trace_path, "w", encoding="utf-8") if config.trace_path else None
    except OSError as exc:
        link.close()
        raise InputError(f"{config.trace_path}: cannot write the trace: {exc.strerror or exc}") from None
    switch = sys.getswitchinterval()
    if config.busy_poll:
        # The polling loop holds the GIL nearly always; without this the telemetry thread
        # would wait out the 5 ms default and then publish at any moment, across a tick.
        sys.setswitchinterval(BUSY_POLL_SWITCH_INTERVAL_S)
    try:
        session = Session(link, config.sysid, config.compid, config.autopilot, config.timeouts,
                          signing_key=config.signing_key, signing_link_id=config.signing_link_id)
        return _Flight(session, mission, config, sink or NullTelemetry(), trace, stop or StopRequest()).run()
    finally:
        sys.setswitchinterval(switch)
        senders = getattr(link, "foreign_senders", {})
        if senders:
            log.warning("%d datagram(s) from other addresses than the autopilot's were dropped: %s",
                        link.foreign_datagrams, ", ".join(f"{a} ({n})" for a, n in list(senders.items())[:8]))
        link.close()
        if trace is not None:
            trace.close()
