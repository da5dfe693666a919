"""The control loop and the flight procedure (runtime layer).

The tick is ATTITUDE: every one. On each the loop takes the newest
LOCAL_POSITION_NED predicted to the ATTITUDE's time_boot_ms
(``companion.tick.StateAligner``), and sends exactly one SET_ATTITUDE_TARGET
(type_mask 128: body rates and thrust) to the autopilot whose ``time_boot_ms`` is
the ATTITUDE's own (the lockstep echo of docs/protocol.md). What it sends is
decided by the flight's phases, ``companion.phases.PhaseMachine`` (waiting,
preflight, liftoff, mission, landing, stopped; the table is there):
:class:`ControlLoop` hands it every tick and every report of the autopilot, and
does the sending, the logging and the telemetry around it.

The setpoint is sent first; the telemetry sample, the ``--trace`` line and any
event follow, so that telemetry never adds to the reaction latency (ATTITUDE
received -> SET_ATTITUDE_TARGET sent, ``timing.latency_us`` in the sample).

Safety: stale ticks (the newest position more than ``stale_s``, default 0.1 s of
stamp time, from the ATTITUDE) and non-finite states or commands get the safe
command (hover in the mission, idle otherwise) instead of the controller's; a
frozen state in the air (position or attitude values unchanged for longer than
``stale_s`` while their stamps advance) gets hover thrust, levelled, and lands the
vehicle after ``stale_timeout_s`` of stamp time (``companion.phases``); the
tilt limit levels the vehicle (``companion.safety``). No fresh state for the
watchdog time (the larger of 3 control periods and ``stale_s``) of wall-clock
time (simulated time may stop): the safe command is sent every period; after
``stale_timeout_s`` the mission is aborted and the vehicle landed. The mission's
flight envelope (``companion.envelope``) is checked before anything is sent
(:func:`fly`: InputError naming the field) and on every lift-off and mission tick
(``companion.phases.EnvelopeExceeded``: landed). Another controller on the vehicle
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
   the first state on (none before: a lockstep simulator starts its run at the
   first setpoint, and its run then begins with the autopilot configured);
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

import gc
import json
import logging
import math
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

from ddsketch import DDSketch

from companion import envelope, vehicle_check
from companion.actuation import ActuationError
from companion.autopilots import ARDUPILOT, GUID_OPTIONS_THRUST_AS_THRUST
from companion.control.common import GainError
from companion.errors import FlightAborted, InputError, SessionError
from companion.identification import IdentificationError
from companion.mavlink_io import (
    MSG_ATTITUDE,
    MSG_EXTENDED_SYS_STATE,
    MSG_LOCAL_POSITION_NED,
    TYPE_MASK_RATES_THRUST,
    Message,
)
from companion.mission_file import Mission
from companion.phases import (
    STALE_PERIODS,
    Armed,
    EnvelopeLeft,
    Event,
    Interrupted,
    LiftedOff,
    MissionEnded,
    MissionStarted,
    MissionStep,
    Output,
    Phase,
    PhaseMachine,
    Replaced,
    Saturated,
    StateFresh,
    StateStale,
    StopNow,
    TiltLimited,
)
from companion.session import (
    ACCEPTED,
    CMD_ARM_DISARM,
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
from companion.tick import Counters, FlightComputer, StateAligner, step_sample
from companion.tick import warm_up as warm_up_controller
from mavwire import cpu
from mavwire.errors import LinkError
from mavwire.link import open_link

log = logging.getLogger(__name__)

BUSY_POLL_SWITCH_INTERVAL_S = 2e-4
"""With busy polling, how soon another thread (the telemetry publisher) gets the interpreter [s]."""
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
    """Abort (and land) after this long [s, wall] without a fresh state in flight, or
    after this long [s of time_boot_ms] of a frozen state (companion.phases)."""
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
    cpu: int | None = None
    """The CPU the control loop's thread (the one calling :func:`fly`) runs on
    (:mod:`mavwire.cpu`; None: any)."""
    landed_state_rate_hz: float = 50.0
    """EXTENDED_SYS_STATE rate requested (landed flag of the rate-loop model)."""
    attitude_target_rate_hz: float = 50.0
    """ATTITUDE_TARGET rate requested from PX4-like autopilots (the second-controller check)."""
    signing_key: bytes | None = None
    """MAVLink 2 signing key (32 bytes, mavwire.signing); None: unsigned."""
    signing_link_id: int = 0
    """Link id of the companion's signed frames (0..255)."""
    timeouts: SessionTimeouts = SessionTimeouts()


LATENCY_RELATIVE_ACCURACY = 0.005
"""Relative accuracy of the reported latency percentiles (the maximum is exact)."""


class LatencyStats:
    """Reaction latencies [us] in memory that does not grow with the flight: a quantile sketch
    (DDSketch, percentiles within :data:`LATENCY_RELATIVE_ACCURACY` of the true ones) and the
    exact count and maximum. An hour at 250 Hz is 900,000 steps."""

    def __init__(self) -> None:
        self._sketch = DDSketch(relative_accuracy=LATENCY_RELATIVE_ACCURACY)
        self.count = 0
        self.max_us = -math.inf

    def add(self, latency_us: float) -> None:
        """One step's latency [us, >= 0]."""
        self._sketch.add(latency_us)
        self.count += 1
        self.max_us = max(self.max_us, latency_us)

    def percentiles(self) -> dict[str, float]:
        """p50, p90, p99 and max [us] (NaN without steps)."""
        if not self.count:
            return {"p50": math.nan, "p90": math.nan, "p99": math.nan, "max": math.nan}
        out = {"max": self.max_us}
        for name, q in (("p50", 0.5), ("p90", 0.9), ("p99", 0.99)):
            v = self._sketch.get_quantile_value(q)  # None only for an empty sketch
            out[name] = math.nan if v is None else v
        return {k: out[k] for k in ("p50", "p90", "p99", "max")}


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
    latencies_us: LatencyStats = field(repr=False)
    """Reaction latency of the controller steps [us]."""
    ticks: int = 0
    """Mission ticks: controller steps plus the ticks replaced or missing."""
    replaced: dict[str, int] = field(default_factory=dict)
    """Replaced mission ticks by reason (``stale``, ``nonfinite_state``, ``nonfinite_command``,
    ``frozen``, ``gap``: control periods missing from a gap in the ATTITUDE stamps longer than the stale time)."""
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
        return self.latencies_us.percentiles()


class ControlLoop:
    """The session's message handler: the I/O around :class:`companion.phases.PhaseMachine`.

    It pairs the state messages into ticks, hands every event to the machine, sends the
    setpoint it returns, measures the reaction latency, writes the trace and the
    telemetry, logs, and raises the error that ends the flight.
    """

    def __init__(self, session: Session, mission: Mission, controller: str, rate_hz: float,
                 sink: TelemetrySink, trace: IO[str] | None, stop: StopRequest, stale_timeout_s: float,
                 clock: Callable[[], float] = time.monotonic, stale_s: float | None = None,
                 liftoff_timeout_s: float = 10.0) -> None:
        self.session = session
        self.mission = mission
        self.controller = controller
        self.sink = sink
        self.trace = trace
        self.stop = stop
        self.clock = clock
        self.counters = Counters()
        stale_s = mission.timing.stale_s if stale_s is None else stale_s
        self.aligner = StateAligner(self.counters, stale_s)
        self.machine = PhaseMachine(rate_hz, mission.timing.total_s, stale_s, stale_timeout_s, liftoff_timeout_s,
                                    mission.envelope, self.counters)
        self.latencies_us = LatencyStats()
        """Reaction latency of the controller steps [us]."""
        self._seq = 0
        self._stops_seen = 0

    @property
    def phase(self) -> Phase:
        return self.machine.phase

    @property
    def computer(self) -> FlightComputer | None:
        return self.machine.computer

    @computer.setter
    def computer(self, computer: FlightComputer) -> None:
        self.machine.computer = computer

    @property
    def mission_done(self) -> bool:
        return self.machine.mission_done

    @property
    def steps(self) -> int:
        return self.machine.steps

    @property
    def mission_ticks(self) -> int:
        return self.machine.mission_ticks

    @property
    def replaced(self) -> dict[str, int]:
        return self.machine.replaced

    # -- messages ----------------------------------------------------------------------

    def on_attitude(self, msg: Message, rx_ns: int) -> None:
        tick = self.aligner.attitude(msg)
        if tick is not None:
            self._apply(self.machine.tick(tick, self.clock()), rx_ns)

    def on_position(self, msg: Message) -> None:
        self.aligner.position(msg)

    def on_extended_sys_state(self, msg: Message) -> None:
        self.machine.on_landed_state(msg.landed_state)

    def on_command_ack(self, command: int, result: int) -> None:
        if command == CMD_ARM_DISARM:
            self.machine.on_arm_ack(result == ACCEPTED)

    def on_autopilot_event(self, kind: str, detail: str) -> None:
        if kind == "arming":
            self.machine.on_armed(self.session.armed)
        self._event(kind, self.machine.last_ms, detail)

    def expect_arm(self) -> None:
        """The next ACCEPTED arm command starts the lift-off at the following tick."""
        self.machine.expect_arm()

    def housekeeping(self, now: float) -> float:
        if self.stop.count > self._stops_seen:
            self._stops_seen = self.stop.count
            self._apply(self.machine.stop_requested(self.stop.count > 1, self.stop.reason), 0)
        out, wake = self.machine.watchdog(now)
        self._apply(out, 0)
        return wake

    # -- what the machine asks for -----------------------------------------------------

    def _apply(self, out: Output, rx_ns: int) -> None:
        """Send the setpoint, then report the events, then raise the abort."""
        sp = out.setpoint
        if sp is not None:
            s = self.session
            assert s.target is not None
            r = sp.rates_frd_rad_s
            t_ms = out.time_boot_ms
            s.send_setpoint(s.codec.set_attitude_target_rates(t_ms, s.target[0], s.target[1], r, sp.thrust_norm),
                            (r[0], r[1], r[2], sp.thrust_norm), t_ms)
            computer = self.machine.computer
            if computer is not None:
                computer.settle()  # the identification update the step deferred, now that the setpoint is out
        if out.events:
            latency_us = (time.perf_counter_ns() - rx_ns) * 1e-3
            for ev in out.events:
                if isinstance(ev, MissionStep):
                    self._step(ev, latency_us)
                else:
                    self._report(ev)
        if out.abort is not None:
            raise out.abort

    def _step(self, ev: MissionStep, latency_us: float) -> None:
        self.latencies_us.add(latency_us)
        assert ev.tick.measurement is not None  # the controller ran, so the tick had a measurement
        sample = step_sample(self._seq, ev.tick.time_boot_ms, ev.t_s, Phase.MISSION.value, ev.tick.measurement,
                             ev.result, TYPE_MASK_RATES_THRUST, ev.dt_s, latency_us)
        self._seq += 1
        if self.trace is not None:
            self.trace.write(json.dumps(sample) + "\n")
        self._publish_step(sample)

    def _report(self, ev: Event) -> None:
        """Log ``ev`` and publish its telemetry event."""
        if isinstance(ev, Saturated):
            self._event("saturation", ev.time_boot_ms, ev.channel)
        elif isinstance(ev, Replaced):
            if ev.so_far == 1 or ev.so_far % 250 == 0:  # the first, then one a second at 250 Hz
                what = "levelled hover" if ev.reason == "frozen" else "hover"
                log.warning("%s (%d so far): %s command sent instead", ev.reason.replace("_", " "), ev.so_far, what)
                self._event("safety", ev.time_boot_ms, f"{ev.reason}: {what} command sent", count=ev.so_far)
        elif isinstance(ev, TiltLimited):
            log.warning("tilt beyond %.2f rad: levelling", ev.tilt_max_rad)
            self._event("saturation", ev.time_boot_ms, "tilt_limit")
        elif isinstance(ev, Armed):
            log.info("armed: thrust %.3f until the vehicle leaves the ground", ev.thrust_norm)
        elif isinstance(ev, LiftedOff):
            log.info("lift-off (%s) %.3f s after the arm ACK: mission %s started (%s, %g s)", ev.by,
                     ev.liftoff_s, self.mission.name, self.controller, self.mission.timing.total_s)
        elif isinstance(ev, MissionStarted):
            timing = self.mission.timing
            self._event("mission_start", ev.time_boot_ms, f"{self.mission.name} with {self.controller}",
                        scenario=self.mission.name, controller=self.controller, warmup_s=timing.warmup_s,
                        duration_s=timing.duration_s, control_rate_hz=self.machine.rate_hz,
                        liftoff_s=ev.liftoff_s, liftoff_by=ev.by)
        elif isinstance(ev, EnvelopeLeft):
            self._event("envelope", ev.time_boot_ms, ev.why)
        elif isinstance(ev, MissionEnded):
            self._mission_ended(ev)
        elif isinstance(ev, StateStale):
            log.warning("no fresh state for %.0f ms: sending the safe command", ev.quiet_s * 1e3)
            self._event("stale_state", ev.time_boot_ms, f"no fresh state for {ev.quiet_s * 1e3:.0f} ms")
        elif isinstance(ev, StateFresh):
            log.info("fresh state again")
            self._event("stale_state", ev.time_boot_ms, "recovered")

    def _mission_ended(self, ev: MissionEnded) -> None:
        n = sum(ev.replaced.values())
        detail = ", ".join(f"{v} {k}" for k, v in sorted(ev.replaced.items())) or "none"
        log.info("mission %s flown (%d steps, t = %.3f s, %d of %d ticks replaced: %s): landing", self.mission.name,
                 ev.steps, ev.t_s, n, ev.ticks, detail)
        link = self.session.link_stats()
        log.info("link: %d of %d frames from the autopilot lost (%.1f %%), %d missing ticks, %d foreign datagrams",
                 link["lost"], link["received"] + link["lost"], 100.0 * link["loss_share"], ev.missing_ticks,
                 link["foreign_datagrams"])
        self._event("mission_end", ev.time_boot_ms, f"{ev.steps} steps, {n} of {ev.ticks} ticks replaced",
                    steps=ev.steps, ticks=ev.ticks, replaced=ev.replaced, replaced_share=ev.replaced_share,
                    missing_ticks=ev.missing_ticks, tilt_limited=ev.tilt_limited, link=link)

    # -- telemetry ---------------------------------------------------------------------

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
        self.phases = self.loop.machine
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
                self.s.wait_for(lambda: self.phases.mission_done, math.inf)
                self._land()
            except (ModeTakenOver, AutopilotLost, AutopilotRebooted, VehicleDisarmed, StopNow, LinkError) as exc:
                self.phases.stop()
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
        ap = self.s.autopilot
        m = self.phases
        computer = m.computer
        if computer is not None and not self.mission.model_given:
            self._report_identified(computer)
        return FlightReport(self.mission.name, self.controller, ap.name if ap else "", m.steps,
                            m.counters, self.s.codec.bad_frames, self.loop.latencies_us, ticks=m.mission_ticks,
                            replaced=dict(m.replaced), max_replaced_share=self.config.max_replaced_share,
                            liftoff_s=m.liftoff_s, model_warnings=list(self.model_warnings),
                            identified=computer.identified() if computer is not None else {},
                            params_not_restored=failed, tilt_limited=m.counters.tilt_limited,
                            missing_ticks=m.missing_ticks, link=self.s.link_stats())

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
        self.phases.stop()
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
        s, phases = self.s, self.phases
        ap = s.wait_autopilot()
        if s.armed:
            # Someone else flies it: refuse before sending it anything but HEARTBEAT.
            phases.stop()
            raise FlightAborted("the vehicle is armed already: another controller or a pilot flies it; "
                                "not touching it", landed=False)
        probes = {} if self.mission.model_given else vehicle_check.probe_params(ap.name)
        params = s.read_params(ap.required_params, {**ap.optional_params, **probes})
        hover = params[ap.hover_param]
        try:
            computer = FlightComputer(self.mission, self.controller, hover,
                                      ap.actuation(params, self.mission.torque_scale_n_m), phases.counters,
                                      self.mission.identification)
        except (ActuationError, GainError, IdentificationError) as exc:
            raise SessionError(f"cannot fly with the autopilot's parameters ({ap.hover_param}={hover:g}): {exc}") from None
        computer.defer_identification = True  # run after each setpoint is sent (ControlLoop._apply)
        if not self.mission.model_given:
            self._check_vehicle(params)
        keep_alive = ap.setpoint_timeout_s(params)
        if phases.period_s * STALE_PERIODS >= 0.5 * keep_alive:
            raise SessionError(f"control rate {self.rate_hz:g} Hz is too slow for the autopilot's setpoint timeout "
                               f"of {keep_alive:g} s (need > {2.0 * STALE_PERIODS / keep_alive:g} Hz)")
        if phases.watchdog_s >= 0.5 * keep_alive:
            raise InputError(f"stale time {phases.stale_s:g} s is too long for the autopilot's setpoint timeout "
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
        # Setpoints stream from here on, once the autopilot is configured: a lockstep simulator
        # starts its run at the first one, so the run does not depend on when the answers came.
        phases.computer = computer
        s.wait_ready(lambda: phases.has_state)

    def _take_off(self) -> None:
        s = self.s
        ap = s.autopilot
        assert ap is not None
        s.tick_period_s = self.phases.period_s
        if s.armed:
            raise SecondController("the vehicle was armed by someone else while the companion prepared: another "
                                   "controller or a pilot flies it")
        s.set_mode(ap.control_mode)
        s.guard_mode = ap.control_mode
        self.loop.expect_arm()
        s.arm()
        if not s.wait_confirmed(lambda: s.armed):
            raise CommandFailed("COMPONENT_ARM_DISARM(arm) accepted but HEARTBEAT still shows disarmed")
        s.guard_armed = True

    def _land(self) -> None:
        s, phases = self.s, self.phases
        phases.begin_landing()
        s.land()
        phases.on_land_mode()
        s.wait_landed_and_disarmed()
        phases.stop()

    def _abort(self, reason: str) -> FlightAborted:
        s = self.s
        if not (s.armed or self.phases.arm_accepted):
            self.phases.stop()
            return FlightAborted(reason, landed=False)
        log.warning("%s: landing", reason)
        try:
            self._land()
        except (SessionError, StopNow, LinkError) as exc:
            self.phases.stop()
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
    if config.cpu is not None:
        try:
            cpu.check_cpu(config.cpu)
        except ValueError as exc:
            raise InputError(str(exc)) from None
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
        # What exists now (modules, the session, the mission) lives for the whole flight: out of
        # the cyclic collector's way, so that its full passes, which stopped a tick for 1.5-3 ms,
        # scan only what the flight makes (max reaction latency 1.5-2.4 ms -> 0.3-0.5 ms).
        warm_up_controller()
        gc.freeze()
        with cpu.pinned(config.cpu):
            return _Flight(session, mission, config, sink or NullTelemetry(), trace, stop or StopRequest()).run()
    finally:
        gc.unfreeze()
        sys.setswitchinterval(switch)
        senders = getattr(link, "foreign_senders", {})
        if senders:
            log.warning("%d datagram(s) from other addresses than the autopilot's were dropped: %s",
                        link.foreign_datagrams, ", ".join(f"{a} ({n})" for a, n in list(senders.items())[:8]))
        link.close()
        if trace is not None:
            trace.close()
