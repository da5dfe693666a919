"""The session with the autopilot over one MAVLink link (runtime layer).

The companion is a MAVLink component of its own (sysid 1, compid 191 =
MAV_COMP_ID_ONBOARD_COMPUTER by default) and sends HEARTBEAT at 1 Hz as
MAV_TYPE_ONBOARD_CONTROLLER with autopilot INVALID. It locks on to the first
autopilot HEARTBEAT (compid 1, autopilot != INVALID), tells PX4 from ArduPilot by
its autopilot field (or as told), and from then on listens to that component
only.

Everything is single-threaded: :meth:`Session.pump` receives what arrived
within a timeout and dispatches it; waits (for an ACK, a parameter, a mode)
pump while they wait, so the control loop, attached as the session's
:class:`MessageHandler`, keeps answering every ATTITUDE meanwhile.

Commands (COMMAND_LONG) wait for the COMMAND_ACK of the same command from the
autopilot, are sent again on timeout (``confirmation`` counting up; the timeout
runs on the wall clock and on the autopilot's ATTITUDE stamps, so that a slow
lockstep simulation is not sent a command twice) and fail with a message naming
the command and the autopilot's answer. Modes are confirmed
from HEARTBEAT custom_mode, not from the ACK alone. While setpoints stream
(:attr:`Session.tick_period_s` set), commands are held until the next tick and
sent just before its setpoint (at most two control periods or 50 ms late, then
alone): a lockstep autopilot then handles them at the simulated time of that
tick, which makes a run reproducible.

Readiness (:meth:`Session.wait_ready`, ``companion.readiness``): SYS_STATUS,
EKF_STATUS_REPORT, HEARTBEAT system_status and arming-check STATUSTEXTs are
collected in :attr:`Session.readiness` from the first HEARTBEAT on.

Guards raise at once from :meth:`Session.pump` when nothing at all comes from the
autopilot any more, or its HEARTBEAT alone stops for longer (:class:`AutopilotLost`),
HEARTBEAT shows another mode than :attr:`Session.guard_mode`
(:class:`ModeTakenOver`) or shows the vehicle disarmed while
:attr:`Session.guard_armed` (:class:`VehicleDisarmed`), the autopilot restarted
(:class:`AutopilotRebooted`) or another controller commands the vehicle
(:class:`SecondController`).

One autopilot, trusted: the session locks on to the first autopilot HEARTBEAT
(with a signing key: the first signed one), pins the link to the address it came
from (``Link.pin``) and from then on reads nothing but frames from that address
and those ids. Frames of other components that the autopilot forwards are
counted (``other_components`` in :meth:`Session.link_stats`) and otherwise ignored, except the signs of
a second controller:

* a HEARTBEAT of another onboard controller (MAV_TYPE_ONBOARD_CONTROLLER), or one
  with the companion's own sysid and compid, that it did not send;
* a setpoint (SET_ATTITUDE_TARGET, SET_POSITION_TARGET_*) for the autopilot from
  another component;
* a COMMAND_ACK addressed to the companion's ids for a command it did not send in
  the last :data:`FOREIGN_ACK_WINDOW_S`;
* (PX4-like autopilots) ATTITUDE_TARGET, the setpoint the autopilot reports,
  matching none of the setpoints the companion sent for the last
  :data:`SETPOINT_MATCH_WINDOW_S` of the autopilot's time (its time_boot_ms; of wall time
  for setpoints without a stamp) on :data:`SETPOINT_MISMATCHES` reports in a row
  while it flies in its control mode.

With a signing key, unsigned HEARTBEATs (which the codec lets through, as the spec
allows) are counted in :attr:`Session.unsigned_ignored` and never acted upon.

All timeouts are wall-clock seconds (simulated time may stop).
"""

from __future__ import annotations

import logging
import math
import time
from collections import deque
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Protocol

from companion import autopilots
from companion.autopilots import Autopilot, Mode
from companion.errors import SessionError
from companion.mavlink_io import (
    HANDLED,
    MSG_ATTITUDE,
    MSG_COMMAND_ACK,
    MSG_EKF_STATUS_REPORT,
    MSG_EXTENDED_SYS_STATE,
    MSG_HEARTBEAT,
    MSG_LOCAL_POSITION_NED,
    MSG_PARAM_VALUE,
    MSG_STATUSTEXT,
    MSG_SYS_STATUS,
    MavlinkCodec,
    Message,
    command_name,
    mavlink,
    result_name,
)
from companion.readiness import Readiness
from mavwire.link import Link

log = logging.getLogger(__name__)

MAV_TYPE_ONBOARD_CONTROLLER = mavlink.MAV_TYPE_ONBOARD_CONTROLLER
MAV_COMP_ID_ONBOARD_COMPUTER = mavlink.MAV_COMP_ID_ONBOARD_COMPUTER
AUTOPILOT_COMPID = 1
ACCEPTED = mavlink.MAV_RESULT_ACCEPTED
IN_PROGRESS = mavlink.MAV_RESULT_IN_PROGRESS
UNSUPPORTED = mavlink.MAV_RESULT_UNSUPPORTED
LANDED_ON_GROUND = mavlink.MAV_LANDED_STATE_ON_GROUND
LANDED_UNDEFINED = mavlink.MAV_LANDED_STATE_UNDEFINED
CMD_ARM_DISARM = mavlink.MAV_CMD_COMPONENT_ARM_DISARM
CMD_DO_SET_MODE = mavlink.MAV_CMD_DO_SET_MODE
CMD_NAV_LAND = mavlink.MAV_CMD_NAV_LAND
CMD_SET_MESSAGE_INTERVAL = mavlink.MAV_CMD_SET_MESSAGE_INTERVAL
_STATE_CRITICAL = mavlink.MAV_STATE_CRITICAL
COMMAND_HOLD_MIN_S = 0.05
"""A command held for the next tick goes out alone after this long [s] at most."""
MSG_ATTITUDE_TARGET = mavlink.MAVLINK_MSG_ID_ATTITUDE_TARGET
CONTROL_MESSAGES = frozenset({mavlink.MAVLINK_MSG_ID_SET_ATTITUDE_TARGET,
                              mavlink.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED,
                              mavlink.MAVLINK_MSG_ID_SET_POSITION_TARGET_GLOBAL_INT})
"""Setpoints with which another controller would fly the autopilot. (A ground station's
forwarded COMMAND_LONGs are not among them: a pilot's mode change is the mode guard's.)"""
SESSION_HANDLED = HANDLED | CONTROL_MESSAGES | {MSG_ATTITUDE_TARGET}
FOREIGN_ACK_WINDOW_S = 10.0
"""A COMMAND_ACK for the companion's ids of a command it did not send this recently is another controller's [s]."""
SETPOINT_MATCH_WINDOW_S = 0.5
"""ATTITUDE_TARGET is compared with the setpoints sent for this much of the autopilot's time before
its stamp [s] (a simulator in lockstep may run far slower than the wall clock)."""
SETPOINT_MISMATCHES = 3
"""ATTITUDE_TARGET reports in a row matching no recent setpoint that mean another controller."""
SETPOINT_TOLERANCE = 1e-3
"""Largest difference [rad/s, normalised thrust] of a report that matches a setpoint (float32 rounding)."""
REBOOT_JUMP_MS = 1000
"""time_boot_ms going back by more than this [ms], twice in a row, is a restart of the autopilot."""
_AUTOPILOT_CHOICES = ("auto", "px4", "ardupilot")


class HeartbeatTimeout(SessionError):
    """No autopilot HEARTBEAT arrived in time."""


class AutopilotLost(SessionError):
    """The autopilot's HEARTBEAT stopped."""


class CommandFailed(SessionError):
    """A command was refused or never acknowledged."""


class NoAck(CommandFailed):
    """A command got no COMMAND_ACK after every attempt."""


class NotReady(SessionError):
    """The autopilot did not report itself ready to fly in time."""


class ModeTakenOver(SessionError):
    """The autopilot left the mode the companion flies in (a pilot, another client or a failsafe)."""


class VehicleDisarmed(SessionError):
    """The autopilot disarmed while the companion was flying."""


class AutopilotRebooted(SessionError):
    """The autopilot restarted under the companion (its time_boot_ms went back)."""


class SecondController(SessionError):
    """Another controller commands the same vehicle."""


@dataclass(frozen=True)
class SessionTimeouts:
    """Wall-clock timeouts [s] and attempt counts of the session."""

    heartbeat_wait_s: float = 10.0
    """Wait this long for the autopilot's first HEARTBEAT."""
    heartbeat_loss_s: float = 3.0
    """The autopilot is lost after this long without any message from it."""
    heartbeat_silence_s: float = 10.0
    """... or after this long without its HEARTBEAT while other messages still arrive
    (the mode and arming state are unknown without it); while the autopilot streams
    ATTITUDE, this long of its time_boot_ms too (a simulator in lockstep may run slower
    than the wall clock and send its 1 Hz HEARTBEAT seconds of wall time apart)."""
    ready_timeout_s: float = 90.0
    """Wait this long for a state and the autopilot's readiness (ArduCopter SITL has a
    position 40-47 s after boot)."""
    readiness_rate_hz: float = 2.0
    """SYS_STATUS and (ArduPilot) EKF_STATUS_REPORT rate asked for while waiting."""
    ack_timeout_s: float = 0.5
    """A command unanswered this long is sent again: this long of wall time and, while the
    autopilot streams ATTITUDE, of its time_boot_ms too, at most ``ack_wall_cap_s`` of wall
    time. A simulator in lockstep may run slower than real time; sent again there, a command
    would be handled twice, once at a tick that depends on the wall clock."""
    ack_wall_cap_s: float = 10.0
    command_attempts: int = 8
    """Sends of a command before NoAck: at 30 % loss each way a command and its ACK get
    through 49 % of the time, so 8 attempts fail 0.5 % of the time (4 would fail 7 %)."""
    param_timeout_s: float = 0.5
    param_attempts: int = 8
    mode_confirm_s: float = 5.0
    """Wait this long for HEARTBEAT to show a mode (or arming) the autopilot accepted: 1 Hz
    HEARTBEATs at 30 % loss miss 2.5 s one time in 11, 5 s one in 400. Of wall time and, while
    the autopilot streams ATTITUDE, of its time_boot_ms too (a simulator in lockstep may run
    slower than real time), at most ``confirm_wall_cap_s`` of wall time."""
    confirm_wall_cap_s: float = 60.0
    arm_retry_s: float = 60.0
    """ArduPilot refuses to arm while it settles after boot: keep trying this long."""
    arm_retry_interval_s: float = 1.0
    land_timeout_s: float = 120.0
    """From the land command to landed (EXTENDED_SYS_STATE ON_GROUND) or disarmed, of wall time and,
    while the autopilot streams ATTITUDE, of its time_boot_ms too, at most ``land_wall_cap_s`` of
    wall time. A vehicle still drifting fast when it is told to land (a 10 s bank of 0.3 rad leaves
    it at 30 m/s) brakes and flies back to where it was told: PX4 takes about a minute for that."""
    land_wall_cap_s: float = 600.0
    disarm_wait_s: float = 5.0
    """After landing, wait this long for the autopilot's own disarm before sending one."""


class MessageHandler(Protocol):
    """What the session hands to the control loop."""

    def on_attitude(self, msg: Message, rx_ns: int) -> None:
        """An ATTITUDE from the autopilot; ``rx_ns`` is time.perf_counter_ns() at its arrival."""

    def on_position(self, msg: Message) -> None: ...

    def on_extended_sys_state(self, msg: Message) -> None: ...

    def on_command_ack(self, command: int, result: int) -> None: ...

    def on_autopilot_event(self, kind: str, detail: str) -> None:
        """Mode and arming changes, failsafes and STATUSTEXT warnings seen from the autopilot."""

    def housekeeping(self, now: float) -> float:
        """Called on every pump with the wall clock [s]; returns when it wants the next call."""


class Session:
    """MAVLink session with one autopilot over ``link``.

    ``autopilot`` is ``auto`` (detect from HEARTBEAT), ``px4`` or ``ardupilot``.
    """

    def __init__(self, link: Link, sysid: int = 1, compid: int = MAV_COMP_ID_ONBOARD_COMPUTER,
                 autopilot: str = "auto", timeouts: SessionTimeouts = SessionTimeouts(),
                 clock: Callable[[], float] = time.monotonic, signing_key: bytes | None = None,
                 signing_link_id: int = 0) -> None:
        if autopilot not in _AUTOPILOT_CHOICES:
            raise ValueError(f"autopilot must be one of {', '.join(_AUTOPILOT_CHOICES)}, got {autopilot!r}")
        self.link = link
        self.codec = MavlinkCodec(sysid, compid, SESSION_HANDLED, signing_key, signing_link_id)
        self.unsigned_ignored = 0
        """With a signing key: unsigned HEARTBEAT / RADIO_STATUS frames passed by the codec, ignored."""
        self.check_setpoints = False
        """Compare the autopilot's ATTITUDE_TARGET with the setpoints sent (second controller)."""
        self._sent_setpoints: deque[tuple[float, int | None, tuple[float, float, float, float]]] = deque(maxlen=4096)
        """(wall time [s], the time_boot_ms it answered or None, values) of each setpoint sent."""
        self._mismatches = 0
        self._commands_sent: dict[int, float] = {}
        self._boot_ms = -1
        self._heartbeat_boot_ms = -1
        """The newest ATTITUDE time_boot_ms [ms] when the last HEARTBEAT came."""
        self._boot_back = 0
        self.timeouts = timeouts
        self.handler: MessageHandler | None = None
        self.autopilot: Autopilot | None = None
        self.target: tuple[int, int] | None = None
        """(sysid, compid) of the autopilot once its HEARTBEAT arrived."""
        self.custom_mode: int | None = None
        self.armed = False
        self.system_status: int | None = None
        self.landed_state: int | None = None
        """EXTENDED_SYS_STATE landed_state, None until one arrives."""
        self.readiness: Readiness | None = None
        """What the autopilot reported about its readiness (from its first HEARTBEAT on)."""
        self.params: dict[str, float] = {}
        self.param_types: dict[str, int] = {}
        self.guard_mode: Mode | None = None
        self.guard_armed = False
        self.tick_period_s: float | None = None
        self.busy_poll = False
        """Poll the link without ever sleeping: lower and steadier reaction latency
        (the process stays on its CPU, caches warm) for one busy CPU core."""
        self._forced = autopilot
        self._clock = clock
        self._acks: dict[int, Any] = {}
        self._outbox: list[bytes] = []
        self._outbox_since = 0.0
        self._last_tick = -math.inf
        self._last_heartbeat = -math.inf
        self._last_heard = -math.inf
        self._next_own_heartbeat = clock()
        self._wake = math.inf

    # -- receiving -------------------------------------------------------------------

    def pump(self, timeout_s: float) -> None:
        """Receive for up to ``timeout_s`` [s] and dispatch what arrived; run the guards.

        With :attr:`busy_poll` it only polls, without blocking, and returns at once:
        the caller's wait loop then spins.
        """
        now = self._clock()
        self._housekeeping(now)
        wait = 0.0 if self.busy_poll else min(timeout_s, self._next_own_heartbeat - now, self._wake - now)
        data = self.link.recv(wait if wait > 0.0 else 0.0)
        if data is None:
            return
        rx_ns = time.perf_counter_ns()
        for msg in self.codec.decode(data, self.link.datagram):
            self._dispatch(msg, rx_ns)

    def _housekeeping(self, now: float) -> None:
        if now >= self._next_own_heartbeat:
            hb = self.codec.heartbeat(MAV_TYPE_ONBOARD_CONTROLLER, autopilots.MAV_AUTOPILOT_INVALID)
            if self.link.send(hb):
                self._next_own_heartbeat = now + 1.0
            else:
                self._next_own_heartbeat = now + 0.05  # udpin: no peer yet
        if self.target is not None:
            t = self.timeouts
            if now - self._last_heard > t.heartbeat_loss_s:
                raise AutopilotLost(f"autopilot lost: nothing from it for {now - self._last_heard:.1f} s"
                                    f"{self._foreign_note()}")
            if now - self._last_heartbeat > t.heartbeat_silence_s and self._heartbeat_silent_on_autopilot_clock():
                raise AutopilotLost(f"autopilot HEARTBEAT lost: none for {now - self._last_heartbeat:.1f} s "
                                    "although other messages still arrive")
        if self._outbox and now - self._outbox_since > self._hold_s():
            self._flush_outbox()
        self._wake = self.handler.housekeeping(now) if self.handler is not None else math.inf

    def _heartbeat_silent_on_autopilot_clock(self) -> bool:
        """Whether the autopilot's own clock agrees that its HEARTBEAT is silent: more than
        ``heartbeat_silence_s`` of ATTITUDE time since it, or no ATTITUDE time to tell."""
        if self._boot_ms <= self._heartbeat_boot_ms:
            return True  # no newer ATTITUDE since the HEARTBEAT: the wall clock decides
        return self._boot_ms - self._heartbeat_boot_ms > 1000.0 * self.timeouts.heartbeat_silence_s

    def _foreign_note(self) -> str:
        senders = getattr(self.link, "foreign_senders", None)
        if not senders:
            return ""
        return (f"; meanwhile {self.link.foreign_datagrams} datagram(s) came from other addresses "
                f"({', '.join(list(senders)[:3])}): the autopilot restarted elsewhere or someone else is sending")

    def _dispatch(self, msg: Message, rx_ns: int) -> None:
        mid = msg.get_msgId()  # not msg.id: some messages (HIGHRES_IMU) have a field of that name
        if self.codec.signing and not msg.get_signed():
            self.unsigned_ignored += 1
            return
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        if src != self.target:
            if self.target is None:
                if mid == MSG_HEARTBEAT:
                    self._consider_autopilot(msg)
                return
            self._other_component(msg, mid, src)
            return
        self._last_heard = self._clock()
        handler = self.handler
        if mid == MSG_ATTITUDE:
            self._check_boot_time(msg.time_boot_ms)
            if handler is not None:
                handler.on_attitude(msg, rx_ns)
        elif mid == MSG_ATTITUDE_TARGET:
            self._check_attitude_target(msg)
        elif mid == MSG_LOCAL_POSITION_NED:
            if handler is not None:
                handler.on_position(msg)
        elif mid == MSG_HEARTBEAT:
            self._on_heartbeat(msg)
        elif mid == MSG_EXTENDED_SYS_STATE:
            self.landed_state = msg.landed_state
            if handler is not None:
                handler.on_extended_sys_state(msg)
        elif mid == MSG_COMMAND_ACK:
            own = (self.codec.sysid, self.codec.compid)
            if (msg.target_system, msg.target_component) == own:
                sent = self._commands_sent.get(msg.command)
                if sent is None or self._clock() - sent > FOREIGN_ACK_WINDOW_S:
                    raise SecondController(
                        f"another controller commands the vehicle: the autopilot acknowledged "
                        f"{command_name(msg.command)} ({result_name(msg.result)}) to sysid {own[0]} compid {own[1]}, "
                        "which this companion never sent")
            if msg.target_system in (0, self.codec.sysid) and msg.target_component in (0, self.codec.compid):
                self._acks[msg.command] = msg
                if handler is not None:
                    handler.on_command_ack(msg.command, msg.result)
        elif mid == MSG_PARAM_VALUE:
            name = msg.param_id.decode(errors="replace") if isinstance(msg.param_id, bytes) else msg.param_id
            name = name.rstrip("\x00")
            assert self.autopilot is not None
            self.params[name] = self.autopilot.decode_param(msg.param_value, msg.param_type)
            self.param_types[name] = msg.param_type
        elif mid == MSG_SYS_STATUS:
            if self.readiness is not None:
                self.readiness.sys_status(msg.onboard_control_sensors_present, msg.onboard_control_sensors_enabled,
                                          msg.onboard_control_sensors_health)
        elif mid == MSG_EKF_STATUS_REPORT:
            if self.readiness is not None:
                self.readiness.ekf_status(msg.flags)
        elif mid == MSG_STATUSTEXT:
            text = msg.text.decode(errors="replace") if isinstance(msg.text, bytes) else msg.text
            text = text.rstrip("\x00")
            if self.readiness is not None:
                self.readiness.statustext(text)
            level = logging.WARNING if msg.severity <= mavlink.MAV_SEVERITY_WARNING else logging.INFO
            log.log(level, "autopilot: %s", text)
            if level == logging.WARNING and handler is not None:
                handler.on_autopilot_event("failsafe" if "failsafe" in text.lower() else "statustext", text)

    def _other_component(self, msg: Message, mid: int, src: tuple[int, int]) -> None:
        """A frame of another component over the autopilot's link: a second controller's raises."""
        assert self.target is not None
        own = (self.codec.sysid, self.codec.compid)
        if mid == MSG_HEARTBEAT:
            if src == own or msg.type == MAV_TYPE_ONBOARD_CONTROLLER:
                what = ("with this companion's own ids" if src == own else "of another onboard controller")
                raise SecondController(f"another controller on the vehicle's link: a HEARTBEAT {what} "
                                       f"(sysid {src[0]} compid {src[1]}) came through the autopilot")
        elif mid in CONTROL_MESSAGES and getattr(msg, "target_system", 0) in (0, self.target[0]):
            raise SecondController(f"another controller commands the vehicle: {msg.get_type()} from sysid {src[0]} "
                                   f"compid {src[1]} to the autopilot came through its link")

    def _check_boot_time(self, t_ms: int) -> None:
        """A restart of the autopilot: time_boot_ms back by more than REBOOT_JUMP_MS twice in a row."""
        if self._boot_ms >= 0 and t_ms + REBOOT_JUMP_MS < self._boot_ms:
            self._boot_back += 1
            if self._boot_back >= 2:
                was, self._boot_ms = self._boot_ms, t_ms
                raise AutopilotRebooted(f"the autopilot restarted: its time_boot_ms went back from {was} ms "
                                        f"to {t_ms} ms")
            return
        self._boot_back = 0
        self._boot_ms = max(self._boot_ms, t_ms)

    def _check_attitude_target(self, msg: Message) -> None:
        if not self.check_setpoints or self.guard_mode is None or not self._sent_setpoints:
            self._mismatches = 0
            return
        if self._boot_back or msg.time_boot_ms + REBOOT_JUMP_MS < self._boot_ms:
            # The autopilot's clock went back: a restart being confirmed. What it reports now
            # is its own state after the restart, not a sign of another controller.
            self._mismatches = 0
            return
        now = self._clock()
        got = (msg.body_roll_rate, msg.body_pitch_rate, msg.body_yaw_rate, msg.thrust)
        recent = False
        window_ms = 1000.0 * SETPOINT_MATCH_WINDOW_S
        for t, boot_ms, sp in reversed(self._sent_setpoints):  # newest first: usually the last one sent
            if boot_ms is None:
                if now - t > SETPOINT_MATCH_WINDOW_S:
                    break
            elif boot_ms > msg.time_boot_ms:
                continue  # answers a later state than the report's
            elif msg.time_boot_ms - boot_ms > window_ms:
                # The newest setpoint from before the window may still be the one in force: when
                # this companion fell behind (a wall-clock stall, a simulator run faster than real
                # time), the later ones left after the autopilot made this report.
                if recent and all(abs(a - b) <= SETPOINT_TOLERANCE for a, b in zip(got, sp)):
                    self._mismatches = 0
                    return
                break
            recent = True
            if all(abs(a - b) <= SETPOINT_TOLERANCE for a, b in zip(got, sp)):
                self._mismatches = 0
                return
        if not recent:
            self._mismatches = 0
            return
        self._mismatches += 1
        if self._mismatches >= SETPOINT_MISMATCHES:
            raise SecondController(
                f"another controller commands the vehicle: the autopilot reports the setpoint rates "
                f"({got[0]:.3f}, {got[1]:.3f}, {got[2]:.3f}) rad/s, thrust {got[3]:.3f}, which this companion did "
                f"not send ({self._mismatches} reports in a row)")

    def link_stats(self) -> dict[str, Any]:
        """What the link delivered and refused: the autopilot's sequence-number loss, foreign
        datagrams, frames of other components, and (with a key) the signing refusals."""
        st = self.codec.seq_stats.get(self.target) if self.target is not None else None
        out: dict[str, Any] = {
            "received": st.received if st else 0, "lost": st.lost if st else 0,
            "loss_share": st.loss_share if st else 0.0, "late": st.late if st else 0,
            "foreign_datagrams": getattr(self.link, "foreign_datagrams", 0),
            "other_components": sum(v.received for k, v in self.codec.seq_stats.items() if k != self.target),
            "bad_frames": self.codec.bad_frames,
        }
        if self.codec.verifier is not None:
            out["signing"] = {**self.codec.verifier.counts.as_dict(), "ignored_unsigned": self.unsigned_ignored}
        return out

    def _consider_autopilot(self, msg: Message) -> None:
        if msg.get_srcComponent() != AUTOPILOT_COMPID or msg.autopilot == autopilots.MAV_AUTOPILOT_INVALID:
            return
        detected = autopilots.detect(msg.autopilot)
        if self._forced == "auto":
            if detected is None:
                raise SessionError(f"unsupported autopilot (HEARTBEAT autopilot {msg.autopilot}); "
                                   "choose one with --autopilot px4 or --autopilot ardupilot")
            chosen = detected
        else:
            chosen = autopilots.AUTOPILOTS[self._forced]
            if detected is not chosen:
                log.warning("HEARTBEAT says autopilot %d, flying it as %s as told", msg.autopilot, chosen.name)
        self.autopilot = chosen
        self.readiness = Readiness(chosen.name)
        self.target = (msg.get_srcSystem(), AUTOPILOT_COMPID)
        pin = getattr(self.link, "pin", None)  # test doubles of a Link may lack it
        if pin is not None:
            pin()
        self._last_heard = self._clock()
        log.info("autopilot %s found: sysid %d compid %d", chosen.name, *self.target)
        self._on_heartbeat(msg)

    def _on_heartbeat(self, msg: Message) -> None:
        assert self.autopilot is not None
        self._last_heartbeat = self._clock()
        self._heartbeat_boot_ms = self._boot_ms
        armed = bool(msg.base_mode & autopilots.MAV_MODE_FLAG_SAFETY_ARMED)
        mode = msg.custom_mode
        handler = self.handler
        if mode != self.custom_mode:
            name = self.autopilot.mode_name(mode)
            if self.custom_mode is not None:
                log.info("autopilot mode: %s", name)
            self.custom_mode = mode
            if handler is not None:
                handler.on_autopilot_event("mode", name)
        if armed != self.armed:
            self.armed = armed
            log.info("autopilot %s", "armed" if armed else "disarmed")
            if handler is not None:
                handler.on_autopilot_event("arming", "armed" if armed else "disarmed")
        if self.readiness is not None:
            self.readiness.heartbeat(msg.system_status)
        if msg.system_status != self.system_status:
            self.system_status = msg.system_status
            if msg.system_status == _STATE_CRITICAL and handler is not None:
                handler.on_autopilot_event("failsafe", "system_status CRITICAL")
        if self.guard_mode is not None and not self.autopilot.is_mode(mode, self.guard_mode):
            guard, self.guard_mode = self.guard_mode, None
            raise ModeTakenOver(f"autopilot left {guard.name} for {self.autopilot.mode_name(mode)}: "
                                "another client, a pilot or a failsafe took control")
        if self.guard_armed and not armed:
            self.guard_armed = False
            raise VehicleDisarmed("autopilot disarmed the vehicle during the mission")

    # -- sending ---------------------------------------------------------------------

    def send_setpoint(self, data: bytes, values: tuple[float, float, float, float] | None = None,
                      time_boot_ms: int | None = None) -> None:
        """Send a setpoint now, after any command held for this tick; ``values`` (roll, pitch,
        yaw rate [rad/s], thrust 0..1) and the ``time_boot_ms`` [ms] of the state it answers are
        remembered for the ATTITUDE_TARGET check."""
        if self._outbox:
            self._flush_outbox()
        self._last_tick = self._clock()
        self.link.send(data)
        if values is not None:
            self._sent_setpoints.append((self._last_tick, time_boot_ms, values))

    def _send_command(self, data: bytes, command: int | None = None) -> None:
        now = self._clock()
        if command is not None:
            self._commands_sent[command] = now
        if self.tick_period_s is not None and now - self._last_tick < self._hold_s():
            if not self._outbox:
                self._outbox_since = now
            self._outbox.append(data)
        else:
            self.link.send(data)

    def _hold_s(self) -> float:
        """How long a command may wait for the next tick [s]: two control periods, at least 50 ms."""
        return max(2.0 * (self.tick_period_s or 0.0), COMMAND_HOLD_MIN_S)

    def _flush_outbox(self) -> None:
        for data in self._outbox:
            self.link.send(data)
        self._outbox.clear()

    # -- waiting ---------------------------------------------------------------------

    def wait_for(self, predicate: Callable[[], bool], timeout_s: float) -> bool:
        """Pump until ``predicate()`` holds (True) or ``timeout_s`` [s] passed (False)."""
        deadline = self._clock() + timeout_s
        while not predicate():
            now = self._clock()
            if now >= deadline:
                return False
            self.pump(deadline - now)
        return True

    def wait_confirmed(self, predicate: Callable[[], bool]) -> bool:
        """Pump until ``predicate()`` holds (True), or False once ``mode_confirm_s`` has passed of wall
        time and of the autopilot's own time (its ATTITUDE stamps; wall time alone when they do not
        advance), or ``confirm_wall_cap_s`` of wall time. HEARTBEAT confirms at 1 Hz of its clock."""
        t = self.timeouts
        start = (self._clock(), self._boot_ms)
        while not predicate():
            if self._waited(start, t.mode_confirm_s, t.confirm_wall_cap_s) <= 0.0:
                return False
            self.pump(0.05)
        return True

    def _waited(self, start: tuple[float, int], span_s: float, wall_cap_s: float) -> float:
        """How much longer [s, > 0] to wait from ``start`` (wall clock [s], newest ATTITUDE stamp [ms])
        until ``span_s`` [s] have passed of wall time and of the autopilot's own time (its ATTITUDE
        stamps; wall time alone when they do not advance), or ``wall_cap_s`` [s] of wall time; <= 0
        once they have. Before ``span_s`` of wall time, the wall time left; then a 50 ms slice."""
        start_wall, start_ms = start
        wall = self._clock() - start_wall
        if wall >= wall_cap_s:
            return 0.0
        if wall < span_s:
            return span_s - wall
        if start_ms < 0 or self._boot_ms == start_ms:
            return 0.0  # no clock of its own to wait on (no ATTITUDE, or it stopped)
        return 0.05 if self._boot_ms - start_ms < 1000.0 * span_s else 0.0

    def wait_autopilot(self) -> Autopilot:
        """Wait for the autopilot's HEARTBEAT; HeartbeatTimeout after ``heartbeat_wait_s``."""
        t = self.timeouts.heartbeat_wait_s
        log.info("waiting for an autopilot HEARTBEAT on %s", self.link.endpoint.text)
        if not self.wait_for(lambda: self.autopilot is not None, t):
            if self.codec.verifier is not None:
                raise HeartbeatTimeout(f"no signed autopilot HEARTBEAT on {self.link.endpoint.text} within {t:g} s "
                                       f"({self.unsigned_ignored} unsigned frame(s) ignored, "
                                       f"{self.codec.verifier.counts.refused} refused: does the autopilot sign "
                                       "with this key?)")
            raise HeartbeatTimeout(f"no autopilot HEARTBEAT on {self.link.endpoint.text} within {t:g} s")
        assert self.autopilot is not None
        return self.autopilot

    def request_readiness_streams(self) -> None:
        """Ask for SYS_STATUS and, from ArduPilot, EKF_STATUS_REPORT; a refusal is logged and
        the readiness checks built on that message are skipped."""
        assert self.autopilot is not None
        rate = self.timeouts.readiness_rate_hz
        wanted = [(MSG_SYS_STATUS, "SYS_STATUS")]
        if self.autopilot is autopilots.ARDUPILOT:
            wanted.append((MSG_EKF_STATUS_REPORT, "EKF_STATUS_REPORT"))
        for msg_id, label in wanted:
            try:
                self.set_message_interval(msg_id, rate, label)
            except CommandFailed as exc:
                log.warning("%s: readiness is judged without it", exc)
            else:
                if self.readiness is not None:
                    self.readiness.expect(label)

    def wait_ready(self, has_state: Callable[[], bool]) -> None:
        """Pump until ``has_state()`` and the autopilot reports itself ready (see
        companion.readiness); progress is logged at INFO. NotReady after ``ready_timeout_s``
        names what was not ready."""
        readiness = self.readiness
        assert readiness is not None
        t = self.timeouts.ready_timeout_s
        start = self._clock()
        last: list[str] | None = None

        def ready() -> bool:
            nonlocal last
            missing = readiness.missing(has_state())
            if missing != last:
                last = missing
                if missing:
                    log.info("waiting for the autopilot (%.0f s): %s", self._clock() - start, "; ".join(missing))
            return not missing

        if not self.wait_for(ready, t):
            raise NotReady(f"autopilot not ready to fly after {t:g} s: {'; '.join(last or ())} "
                           f"({readiness.describe()})")
        log.info("autopilot ready after %.1f s", self._clock() - start)

    @property
    def mode_name(self) -> str:
        """The autopilot's current mode as HEARTBEAT shows it."""
        if self.autopilot is None or self.custom_mode is None:
            return "unknown"
        return self.autopilot.mode_name(self.custom_mode)

    def in_mode(self, mode: Mode) -> bool:
        return (self.autopilot is not None and self.custom_mode is not None
                and self.autopilot.is_mode(self.custom_mode, mode))

    # -- commands --------------------------------------------------------------------

    def command(self, command: int, params: tuple[float, ...], label: str) -> int:
        """Send COMMAND_LONG ``command`` and return the MAV_RESULT of its ACK.

        Retries on timeout (``ack_timeout_s``, ``command_attempts``); IN_PROGRESS extends the wait.
        NoAck names ``label`` when no ACK ever came.
        """
        assert self.target is not None
        t = self.timeouts
        self._acks.pop(command, None)
        for attempt in range(t.command_attempts):
            self._send_command(self.codec.command_long(*self.target, command, params, confirmation=attempt), command)
            start = (self._clock(), self._boot_ms)
            while True:
                ack = self._acks.pop(command, None)
                if ack is not None:
                    if ack.result != IN_PROGRESS:
                        return ack.result
                    start = (self._clock(), self._boot_ms)
                left = self._waited(start, t.ack_timeout_s, t.ack_wall_cap_s)
                if left <= 0.0:
                    break
                self.pump(left)
            log.warning("%s: no COMMAND_ACK within %g s (attempt %d of %d)", label, t.ack_timeout_s,
                        attempt + 1, t.command_attempts)
        raise NoAck(f"{label}: no COMMAND_ACK from the autopilot after {t.command_attempts} attempts")

    def command_ok(self, command: int, params: tuple[float, ...], label: str) -> None:
        """:meth:`command`, failing unless the autopilot ACCEPTED it."""
        result = self.command(command, params, label)
        if result != ACCEPTED:
            raise CommandFailed(f"{label} refused: {result_name(result)}")

    def set_message_interval(self, msg_id: int, rate_hz: float, label: str) -> None:
        """Ask the autopilot to stream message ``msg_id`` at ``rate_hz`` [Hz]."""
        self.command_ok(CMD_SET_MESSAGE_INTERVAL, (float(msg_id), 1e6 / rate_hz),
                        f"SET_MESSAGE_INTERVAL({label}, {rate_hz:g} Hz)")

    def set_mode(self, mode: Mode) -> None:
        """DO_SET_MODE, confirmed from HEARTBEAT; sent again while the mode does not show."""
        assert self.autopilot is not None
        label = f"DO_SET_MODE({mode.name})"
        attempts = self.autopilot.mode_attempts
        for attempt in range(attempts):
            try:
                self.command_ok(CMD_DO_SET_MODE, self.autopilot.set_mode_params(mode, self.armed), label)
            except NoAck:
                if attempt == attempts - 1:
                    raise
                continue
            if self.wait_confirmed(lambda: self.in_mode(mode)):
                return
            log.warning("%s accepted but HEARTBEAT still shows %s (attempt %d of %d)", label, self.mode_name,
                        attempt + 1, attempts)
        raise CommandFailed(f"{label} accepted but HEARTBEAT still shows {self.mode_name} after {attempts} attempts")

    def arm(self) -> None:
        """Arm; on ArduPilot keep trying until ACCEPTED (refused while it settles after boot)."""
        assert self.autopilot is not None
        label = "COMPONENT_ARM_DISARM(arm)"
        if not self.autopilot.arm_until_accepted:
            result = self.command(CMD_ARM_DISARM, (1.0,), label)
            if result != ACCEPTED:
                raise CommandFailed(f"{label} refused: {result_name(result)}{self._arming_text()}")
            return
        t = self.timeouts
        deadline = self._clock() + t.arm_retry_s
        while True:
            result = self.command(CMD_ARM_DISARM, (1.0,), label)
            if result == ACCEPTED:
                return
            if result == UNSUPPORTED or self._clock() + t.arm_retry_interval_s > deadline:
                raise CommandFailed(f"{label} refused: {result_name(result)} (tried for {t.arm_retry_s:g} s)"
                                    f"{self._arming_text()}")
            log.info("%s refused (%s); trying again", label, result_name(result))
            self.wait_for(lambda: False, t.arm_retry_interval_s)

    def _arming_text(self) -> str:
        text = self.readiness.arming_text if self.readiness is not None else ""
        return f"; the autopilot said {text!r}" if text else ""

    def disarm(self) -> None:
        self.command_ok(CMD_ARM_DISARM, (0.0,), "COMPONENT_ARM_DISARM(disarm)")

    def land(self) -> None:
        """Switch to the autopilot's land mode (PX4: AUTO_LAND, falling back to NAV_LAND; ArduPilot: LAND)."""
        ap = self.autopilot
        assert ap is not None
        self.guard_mode = None
        self.guard_armed = False
        try:
            self.set_mode(ap.land_mode)
        except CommandFailed as exc:
            if ap is not autopilots.PX4:
                raise
            log.warning("%s; trying NAV_LAND", exc)
            self.command_ok(CMD_NAV_LAND, (), "NAV_LAND")
            if not self.wait_confirmed(lambda: self.in_mode(ap.land_mode)):
                raise CommandFailed(f"NAV_LAND accepted but HEARTBEAT still shows {self.mode_name}") from None

    def wait_landed_and_disarmed(self) -> None:
        """Wait for landed (or disarmed), then for the autopilot's disarm; disarm if it does not."""
        t = self.timeouts
        start = (self._clock(), self._boot_ms)
        while not (landed := not self.armed or self.landed_state == LANDED_ON_GROUND):
            if self._waited(start, t.land_timeout_s, t.land_wall_cap_s) <= 0.0:
                break
            self.pump(0.05)
        if not landed:
            raise SessionError(f"landing not confirmed within {t.land_timeout_s:g} s (vehicle still armed and "
                               f"not on the ground, mode {self.mode_name})")
        if self.wait_for(lambda: not self.armed, t.disarm_wait_s):
            return
        log.info("landed but still armed after %g s: disarming", t.disarm_wait_s)
        self.disarm()
        if not self.wait_for(lambda: not self.armed, t.mode_confirm_s):
            raise CommandFailed("COMPONENT_ARM_DISARM(disarm) accepted but HEARTBEAT still shows armed")

    # -- parameters ------------------------------------------------------------------

    def read_params(self, required: Sequence[str], optional: Mapping[str, float]) -> dict[str, float]:
        """Read parameters by name (PARAM_REQUEST_READ, retried). A missing ``required`` one is
        an error; a missing ``optional`` one takes the value given, with a warning.

        An optional one with a NaN default is a probe of a parameter the autopilot may not
        have: requested first, once, never waited for beyond the others (its answer comes
        before theirs when it exists), NaN without a warning when it did not come.
        """
        assert self.target is not None
        t = self.timeouts
        probes = [n for n in optional if n not in required and math.isnan(optional[n])]
        names = list(required) + [n for n in optional if n not in required and n not in probes]
        for n in probes + names:
            self.params.pop(n, None)
        for n in probes:
            self._send_command(self.codec.param_request_read(*self.target, n))
        missing = names
        for _ in range(t.param_attempts):
            for n in missing:
                self._send_command(self.codec.param_request_read(*self.target, n))
            # mypy cannot type a lambda with a default argument (python/mypy#15459)
            self.wait_for(lambda want=missing: all(n in self.params for n in want), t.param_timeout_s)  # type: ignore[misc]
            missing = [n for n in missing if n not in self.params]
            if not missing:
                break
        lost = [n for n in required if n not in self.params]
        if lost:
            raise SessionError(f"autopilot did not answer PARAM_REQUEST_READ for {', '.join(lost)} "
                               f"after {t.param_attempts} attempts")
        defaulted = [n for n in missing if n not in required]
        if defaulted:
            log.warning("autopilot has no %s: using %s", ", ".join(defaulted),
                        ", ".join(f"{n}={optional[n]:g}" for n in defaulted))
        return {n: self.params.get(n, optional.get(n, math.nan)) for n in probes + names}

    def set_param(self, name: str, value: float) -> None:
        """PARAM_SET with the type the autopilot reported, confirmed by its PARAM_VALUE echo."""
        assert self.target is not None
        t = self.timeouts
        ptype = self.param_types.get(name, mavlink.MAV_PARAM_TYPE_REAL32)
        for _ in range(t.param_attempts):
            encoded = self.autopilot.encode_param(value, ptype) if self.autopilot else float(value)
            self._send_command(self.codec.param_set(*self.target, name, encoded, ptype))
            if self.wait_for(lambda: self.params.get(name) == value, t.param_timeout_s):
                log.info("%s set to %g", name, value)
                return
        raise SessionError(f"PARAM_SET {name}={value:g}: the autopilot did not confirm the new value "
                           f"after {t.param_attempts} attempts (it reports {self.params.get(name)!r})")
