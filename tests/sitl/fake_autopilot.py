"""A small scripted autopilot for protocol tests: PX4-like or ArduPilot-like.

It speaks MAVLink 2 through pymavlink's ``common`` dialect over one of four
transports (its side of the companion's endpoint), streams ATTITUDE and
LOCAL_POSITION_NED at the requested intervals from a simulated clock, answers
commands and parameter requests the way docs/protocol.md describes (PX4) or
ArduPilot Copter does (GUIDED_NOGPS, GUID_OPTIONS, arming refused while it
settles, LAND), and can be told to misbehave: refuse or never acknowledge a
command, ignore mode requests, stop its HEARTBEAT or its state streams, change
mode by itself, send NaN or stale or out-of-order state.

The vehicle does not move: its state is whatever the test sets (NED/FRD), sent with
an estimator's hum (:data:`HUM`, alternating sample to sample on the down velocity
and the yaw rate), as no real estimate repeats a sample exactly; the companion holds
a state that does (frozen). ``bad.frozen`` sends it without the hum. A second UDP
port (``gcs_port``) accepts commands from another MAVLink client.

ArduPilot's start-up and take-off, scaled down: ``ekf_position_ms`` is when its
"EKF" has a position (LOCAL_POSITION_NED is streamed only from then on, and
EKF_STATUS_REPORT, streamed when asked, has its position and horizontal velocity
flags from then on); ``prearm_ok_ms`` is when its pre-arm checks pass (SYS_STATUS
shows MAV_SYS_STATUS_PREARM_CHECK healthy, arming is refused before, and a
``PreArm: ...`` STATUSTEXT goes out every 2 s until then); ``arming_delay_ms`` is
ArduCopter's ARMING_DELAY: after arming, EXTENDED_SYS_STATE stays ON_GROUND this
long before a thrust above half the hover thrust makes it IN_AIR. ``time_scale``
runs the simulated clock that many times faster than real time (before lockstep
takes over), so a 45 s EKF start costs a fraction of it.

In ``lockstep`` mode the simulated clock runs as docs/protocol.md describes:
after each ATTITUDE it waits for the SET_ATTITUDE_TARGET echoing that ATTITUDE's
time_boot_ms (or 2 s of wall time), and before the first setpoint it runs in
real time.

Everything runs in one thread; :meth:`FakeAutopilot.close` stops it and closes
every socket and descriptor.
"""

from __future__ import annotations

import math
import os
import select
import socket
import threading
import time
import tty
from dataclasses import dataclass, field

os.environ["MAVLINK20"] = "1"
from pymavlink.dialects.v20 import ardupilotmega  # noqa: E402  (EKF_STATUS_REPORT only)
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from mavwire import px4  # noqa: E402

PX4_OFFBOARD = 6 << 16
PX4_LOITER = (4 << 16) | (3 << 24)
PX4_LAND = (4 << 16) | (6 << 24)
PX4_POSCTL = 3 << 16
AP_STABILIZE, AP_GUIDED, AP_LAND, AP_GUIDED_NOGPS = 0, 4, 9, 20
ON_GROUND, IN_AIR = mavlink.MAV_LANDED_STATE_ON_GROUND, mavlink.MAV_LANDED_STATE_IN_AIR

PX4_RATE_PARAMS = ([f"MC_{axis}_{suffix}" for axis in px4.RATE_AXES for suffix in ("P", "I", "D", "FF", "K", "MAX")]
                   + list(px4.RATE_INT_LIM_PARAMS) + ["MC_YAW_TQ_CUTOFF"])
PX4_PARAMS = {"MPC_THR_HOVER": 0.32, "COM_OF_LOSS_T": px4.DEFAULTS["COM_OF_LOSS_T"],
              **{name: px4.DEFAULTS[name] for name in PX4_RATE_PARAMS}}
ARDUPILOT_PARAMS = {
    "MOT_THST_HOVER": 0.37, "GUID_OPTIONS": 1, "DISARM_DELAY": 10,
    "ATC_RAT_RLL_P": 0.135, "ATC_RAT_RLL_I": 0.135, "ATC_RAT_RLL_D": 0.0036, "ATC_RAT_RLL_FF": 0.0,
    "ATC_RAT_RLL_IMAX": 0.5, "ATC_RAT_PIT_P": 0.135, "ATC_RAT_PIT_I": 0.135, "ATC_RAT_PIT_D": 0.0036,
    "ATC_RAT_PIT_FF": 0.0, "ATC_RAT_PIT_IMAX": 0.5, "ATC_RAT_YAW_P": 0.18, "ATC_RAT_YAW_I": 0.018,
    "ATC_RAT_YAW_D": 0.0, "ATC_RAT_YAW_FF": 0.0, "ATC_RAT_YAW_IMAX": 0.5,
}
ARDUPILOT_ATTITUDE_PARAMS = {
    **{f"ATC_RAT_{a}_{k}": v for a in ("RLL", "PIT", "YAW")
       for k, v in (("FLTT", 20.0), ("FLTE", 2.5 if a == "YAW" else 0.0), ("FLTD", 20.0))},
    "ATC_ANG_RLL_P": 4.5, "ATC_ANG_PIT_P": 4.5, "ATC_ANG_YAW_P": 4.5,
    "ATC_ACC_R_MAX": 1100.0, "ATC_ACC_P_MAX": 1100.0, "ATC_ACC_Y_MAX": 270.0,
    "ATC_RATE_R_MAX": 0.0, "ATC_RATE_P_MAX": 0.0, "ATC_RATE_Y_MAX": 0.0, "ACRO_RP_RATE": 360.0, "ACRO_Y_RATE": 202.5,
    "ATC_RATE_FF_ENAB": 1, "ATC_ANGLE_BOOST": 1, "FRAME_CLASS": 1,
}
"""What the companion's model of ArduCopter's attitude controller and its vehicle check read
(ArduCopter 4.8 defaults, a quad)."""
ARDUPILOT_PARAMS.update(ARDUPILOT_ATTITUDE_PARAMS)
_INT_PARAMS = {"GUID_OPTIONS", "DISARM_DELAY"}
MSG_EKF_STATUS_REPORT = 193
HUM = 1e-6
"""Down velocity [m/s] and yaw rate [rad/s] added to every other sample: the estimator's hum."""
_STREAMABLE = {mavlink.MAVLINK_MSG_ID_ATTITUDE, mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
               mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, mavlink.MAVLINK_MSG_ID_SYS_STATUS,
               mavlink.MAVLINK_MSG_ID_ATTITUDE_TARGET}
SIGNING_EPOCH_UNIX_S = 1420070400
SENSORS = 0x1 | 0x2 | 0x4 | 0x8 | 0x20 | 0x200000
"""SYS_STATUS sensors present, enabled and healthy: gyro, accel, mag, baro, GPS, AHRS."""
PREARM_CHECK = 0x10000000
EKF_BEFORE_POSITION = 0x1 | 0x4 | 0x20 | 0x80
"""Attitude, vertical velocity and position, constant-position mode: no GPS yet."""
EKF_WITH_POSITION = 0x1 | 0x2 | 0x4 | 0x8 | 0x10 | 0x20 | 0x100 | 0x200
PREARM_TEXT = "PreArm: Need Position Estimate"


def free_port() -> int:
    """A currently free UDP/TCP port on 127.0.0.1."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_until(predicate, timeout_s: float = 5.0, what: str = "condition") -> None:
    """Poll ``predicate`` until it holds; AssertionError naming ``what`` after ``timeout_s``."""
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")
        time.sleep(0.002)


@dataclass
class Setpoint:
    wall_s: float
    sim_ms: int
    """The fake's simulated time when it arrived."""
    time_boot_ms: int
    type_mask: int
    rates: tuple[float, float, float]
    thrust: float
    custom_mode: int


@dataclass
class Command:
    command: int
    params: tuple[float, ...]
    confirmation: int
    source: tuple[int, int]
    sim_ms: int
    """The fake's simulated time when it arrived."""


@dataclass
class Misbehaviour:
    """What the test tells the fake to get wrong."""

    refuse: dict[int, int] = field(default_factory=dict)
    """command -> MAV_RESULT answered instead of handling it."""
    drop: set[int] = field(default_factory=set)
    """Commands received and never acknowledged."""
    refuse_modes: set[int] = field(default_factory=set)
    """custom_mode values DO_SET_MODE answers with DENIED."""
    ignore_mode_requests: int = 0
    """ACK this many DO_SET_MODE with ACCEPTED without changing the mode."""
    heartbeat: bool = True
    streams: bool = True
    nan_roll: bool = False
    position_lag_ms: int = 0
    """LOCAL_POSITION_NED stamped this much older than the simulated time (stale state)."""
    unhealthy_sensors: int = 0
    """SYS_STATUS sensor bits reported present and enabled but unhealthy."""
    no_landed_state: bool = False
    """Never send EXTENDED_SYS_STATE (SET_MESSAGE_INTERVAL for it: FAILED), as an
    autopilot without a land detector."""
    frozen: bool = False
    """Send the state exactly as set, sample after sample (a frozen estimate): no hum."""


class FakeAutopilot:
    """See the module doc. ``transport`` is the fake's side: ``udpout`` (it sends to the
    companion's udpin port, like PX4 SITL), ``udpin`` (the companion uses udpout),
    ``tcp`` (it listens; the companion connects) or ``pty`` (the companion opens the
    pty's device as a serial port)."""

    def __init__(self, flavour: str = "px4", transport: str = "udpout", lockstep: bool = False,
                 heartbeat_hz: float = 5.0, land_time_ms: int = 150, arm_refused_ms: int = 0,
                 auto_disarm: bool = True, spin: bool = False, ekf_position_ms: int = 0, prearm_ok_ms: int = 0,
                 arming_delay_ms: int = 0, time_scale: float = 1.0, gcs_streams: bool = False,
                 signing_key: bytes | None = None) -> None:
        assert flavour in ("px4", "ardupilot") and transport in ("udpout", "udpin", "tcp", "pty")
        self.flavour = flavour
        self.transport = transport
        self.lockstep = lockstep
        self.heartbeat_period_s = 1.0 / heartbeat_hz
        self.land_time_ms = land_time_ms
        self.arm_refused_ms = arm_refused_ms
        self.auto_disarm = auto_disarm
        self.ekf_position_ms = ekf_position_ms
        self.prearm_ok_ms = prearm_ok_ms
        self.arming_delay_ms = arming_delay_ms
        self.time_scale = time_scale
        self.spin = spin
        """Poll without sleeping, as a flight controller on its own processor is always awake."""
        self.bad = Misbehaviour()
        self.params: dict[str, float] = dict(PX4_PARAMS if flavour == "px4" else ARDUPILOT_PARAMS)
        self.custom_mode = PX4_LOITER if flavour == "px4" else AP_STABILIZE
        self.armed = False
        self.landed_state = ON_GROUND
        self.system_status = mavlink.MAV_STATE_STANDBY
        # State (NED / FRD), set freely by the test.
        self.position_ned = [0.0, 0.0, 0.0]
        self.velocity_ned = [0.0, 0.0, 0.0]
        self.euler = [0.0, 0.0, 0.0]
        self.rates = [0.0, 0.0, 0.0]
        # What happened.
        self.setpoints: list[Setpoint] = []
        self.commands: list[Command] = []
        self.attitudes_sent: list[int] = []
        self.positions_sent: list[int] = []
        """time_boot_ms of every LOCAL_POSITION_NED sent."""
        self.heartbeats_received = 0
        self.companion_ids: tuple[int, int] | None = None
        self.mode_history: list[tuple[int, int]] = [(0, self.custom_mode)]
        """(simulated ms, custom_mode) of every mode the fake was in."""
        self.lockstep_timeouts = 0
        self.liftoff_ms: int | None = None
        """Simulated time at which EXTENDED_SYS_STATE left ON_GROUND (None: not yet)."""
        self.texts_sent: list[tuple[int, str]] = []
        # Streams: msg id -> interval ms (PX4's ONBOARD defaults; ArduPilot streams nothing).
        self.intervals: dict[int, int] = ({mavlink.MAVLINK_MSG_ID_ATTITUDE: 10, mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 33,
                                            mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 200} if flavour == "px4" else {})
        self._mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
        self._rx = mavlink.MAVLink(None)
        self._rx.robust_parsing = True
        self.gcs_streams = gcs_streams
        """Send every message to the GCS port's client too (a second controller can fly)."""
        self.last_frames: dict[int, bytes] = {}
        """msg id -> the last frame of that id sent on the main link (for replays)."""
        self.rejected_frames = 0
        """With a signing key: frames from the companion refused (unsigned or bad signature)."""
        self._last_setpoint = ((0.0, 0.0, 0.0), 0.0, 0)
        if signing_key is not None:
            # As PX4 v1.18 and ArduPilot: sign everything, accept unsigned HEARTBEAT/RADIO_STATUS only.
            self._mav.signing.secret_key = signing_key
            self._mav.signing.sign_outgoing = True
            self._mav.signing.link_id = 0
            self._mav.signing.timestamp = int((time.time() - SIGNING_EPOCH_UNIX_S) * 100_000)
            self._rx.signing.secret_key = signing_key
            self._rx.signing.allow_unsigned_callback = lambda _mav, msg_id: msg_id in (0, 109)
        self._gcs_rx = mavlink.MAVLink(None)
        self._gcs_rx.robust_parsing = True
        self._lock = threading.Lock()
        self._actions: list = []
        self._pending_mode: int | None = None
        self._inject_old_attitude = False
        self._running = True
        self._t_ms = 0
        self._last_valid_setpoint_ms = -10**9
        self._land_started_ms: int | None = None
        self._landed_at_ms: int | None = None
        self._armed_at_ms = 0
        self._thrust_sp = 0.0
        self._next_prearm_text_ms = 0
        self._in_air = False
        self._wait_echo: int | None = None
        self._wait_deadline = 0.0
        self._lockstep_live = False
        self._rt_base = (time.monotonic(), 0)
        self._next_hb = 0.0
        self._open_transport()
        self._gcs = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._gcs.bind(("127.0.0.1", 0))
        self._gcs.setblocking(False)
        self._gcs_peer = None
        self.gcs_port = self._gcs.getsockname()[1]
        self._thread = threading.Thread(target=self._run, name=f"fake-{flavour}", daemon=True)
        self._thread.start()

    # -- transports ----------------------------------------------------------------------

    def _open_transport(self) -> None:
        self._sock = self._listener = self._conn = None
        self._master = self._slave = None
        self._peer = None
        if self.transport == "udpout":
            port = free_port()
            self.companion_endpoint = f"udpin:127.0.0.1:{port}"
            self._peer = ("127.0.0.1", port)
            self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            self._sock.bind(("127.0.0.1", 0))
            self._sock.setblocking(False)
        elif self.transport == "udpin":
            self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            self._sock.bind(("127.0.0.1", 0))
            self._sock.setblocking(False)
            self.companion_endpoint = f"udpout:127.0.0.1:{self._sock.getsockname()[1]}"
        elif self.transport == "tcp":
            self._listener = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
            self._listener.bind(("127.0.0.1", 0))
            self._listener.listen(1)
            self._listener.setblocking(False)
            self.companion_endpoint = f"tcp:127.0.0.1:{self._listener.getsockname()[1]}"
        else:
            self._master, self._slave = os.openpty()
            tty.setraw(self._slave)
            os.set_blocking(self._master, False)
            self.companion_endpoint = f"serial:{os.ttyname(self._slave)}:921600"

    def _readables(self) -> list:
        out = [self._gcs]
        for r in (self._sock, self._listener, self._conn, self._master):
            if r is not None:
                out.append(r)
        return out

    def _send(self, msg) -> None:
        data = msg.pack(self._mav)
        self._mav.seq = (self._mav.seq + 1) & 0xFF  # as an autopilot's link does (pack alone does not)
        self.last_frames[msg.get_msgId()] = data
        self.send_bytes(data)
        if self._gcs_peer is not None and (self.gcs_streams or msg.get_msgId() == mavlink.MAVLINK_MSG_ID_HEARTBEAT):
            try:
                self._gcs.sendto(data, self._gcs_peer)
            except OSError:
                pass

    def send_bytes(self, data: bytes) -> None:
        """Send raw bytes on the main link (from the fake's own address)."""
        try:
            if self._sock is not None:
                if self._peer is not None:
                    self._sock.sendto(data, self._peer)
            elif self._conn is not None:
                self._conn.sendall(data)
            elif self._master is not None:
                os.write(self._master, data)
        except (BlockingIOError, ConnectionError, OSError):
            pass

    def send_message(self, msg) -> None:
        """Send a message on the main link as the fake (sysid 1, compid 1), from the fake's thread."""
        self.call_soon(lambda: self._send(msg))

    def call_soon(self, action) -> None:
        """Run ``action()`` in the fake's thread at its next turn."""
        with self._lock:
            self._actions.append(action)

    def encoder(self, sysid: int = 1, compid: int = 1) -> mavlink.MAVLink:
        """A pymavlink encoder with other ids (frames another component would send)."""
        return mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)

    def reboot(self) -> None:
        """Restart as after a power cycle: simulated time from 0, disarmed, in the default mode."""
        self.call_soon(self._reboot)

    def _reboot(self) -> None:
        self._t_ms = 0
        self._rt_base = (time.monotonic(), 0)
        self._wait_echo = None
        self._lockstep_live = False
        self.armed = False
        self.custom_mode = PX4_LOITER if self.flavour == "px4" else AP_STABILIZE
        self.landed_state = ON_GROUND
        self._last_valid_setpoint_ms = -10**9
        self._mav.seq = 0

    # -- the test's handles ------------------------------------------------------------

    @property
    def sim_ms(self) -> int:
        return self._t_ms

    def set_mode_by_itself(self, custom_mode: int) -> None:
        """Change mode as a pilot's switch or a failsafe would."""
        with self._lock:
            self._pending_mode = custom_mode

    def inject_old_attitude(self) -> None:
        """Send, once, an ATTITUDE older than the last one."""
        self._inject_old_attitude = True

    def close(self) -> None:
        self._running = False
        self._thread.join(timeout=5.0)
        for s in (self._sock, self._listener, self._conn, self._gcs):
            if s is not None:
                s.close()
        for fd in (self._master, self._slave):
            if fd is not None:
                os.close(fd)

    def __enter__(self) -> FakeAutopilot:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # -- main loop -----------------------------------------------------------------------

    def _run(self) -> None:
        while self._running:
            now = time.monotonic()
            if now >= self._next_hb:
                self._next_hb = now + self.heartbeat_period_s
                if self.bad.heartbeat:
                    self._heartbeat()
            with self._lock:
                if self._pending_mode is not None:
                    self._set_mode(self._pending_mode)
                    self._pending_mode = None
                actions, self._actions = self._actions, []
            for action in actions:
                action()
            timeout = 0.0 if self.spin else 0.001
            if self._wait_echo is not None:
                if now > self._wait_deadline:
                    self.lockstep_timeouts += 1
                    self._wait_echo = None
                    self._lockstep_live = False
                    self._rt_base = (now, self._t_ms)
                elif not self.spin:
                    timeout = 0.005
            elif self._lockstep_live:
                self._advance(self._t_ms + 1)
                timeout = 0.0
            else:
                base_wall, base_ms = self._rt_base
                self._advance(base_ms + int((now - base_wall) * 1000.0 * self.time_scale))
            self._poll(timeout)

    def _advance(self, target_ms: int) -> None:
        while self._t_ms < target_ms and self._wait_echo is None and self._running:
            self._t_ms += 1
            self._step_ms()

    def _poll(self, timeout: float) -> None:
        try:
            ready, _, _ = select.select(self._readables(), [], [], timeout)
        except (OSError, ValueError):
            return
        for r in ready:
            if r is self._gcs:
                try:
                    data, addr = self._gcs.recvfrom(65535)
                except OSError:
                    continue
                self._gcs_peer = addr
                for m in self._gcs_rx.parse_buffer(data) or ():
                    self._handle(m, gcs=True)
                continue
            if r is self._listener:
                self._conn, _ = self._listener.accept()
                self._conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
                continue
            try:
                if r is self._sock:
                    data, addr = self._sock.recvfrom(65535)
                    if self.transport == "udpin":
                        self._peer = addr
                elif r is self._conn:
                    data = self._conn.recv(65535)
                    if not data:
                        self._conn.close()
                        self._conn = None
                        continue
                else:
                    data = os.read(self._master, 65535)
            except (BlockingIOError, ConnectionError, OSError):
                continue
            for m in self._rx.parse_buffer(data) or ():
                if isinstance(m, mavlink.MAVLink_bad_data):
                    self.rejected_frames += "signature" in str(m.reason)
                    continue
                self._handle(m, gcs=False)

    # -- simulated vehicle ---------------------------------------------------------------

    def _step_ms(self) -> None:
        t = self._t_ms
        if self.flavour == "px4" and self.custom_mode == PX4_OFFBOARD and self.armed \
                and t - self._last_valid_setpoint_ms > self.params["COM_OF_LOSS_T"] * 1000.0:
            self._set_mode(PX4_LOITER)
            self._statustext("Failsafe activated: offboard lost")
        if self.flavour == "ardupilot" and self.armed and not self._in_air \
                and t - self._armed_at_ms > self.params["DISARM_DELAY"] * 1000.0:
            self._set_armed(False)
        hover = self.params.get("MPC_THR_HOVER", self.params.get("MOT_THST_HOVER", 0.5))
        if (self.armed and self.landed_state == ON_GROUND and self._land_started_ms is None
                and t - self._armed_at_ms >= self.arming_delay_ms and self._thrust_sp > 0.5 * hover):
            self._in_air = True
            self.landed_state = IN_AIR
            self.liftoff_ms = t
        if self.flavour == "ardupilot" and not self.armed and t < self.prearm_ok_ms and t >= self._next_prearm_text_ms \
                and self.intervals:
            self._next_prearm_text_ms = t + 2000
            self._statustext(PREARM_TEXT)
        if self._land_started_ms is not None and self.armed:
            if self.landed_state != ON_GROUND and t - self._land_started_ms >= self.land_time_ms:
                self.landed_state = ON_GROUND
                self._landed_at_ms = t
            if self.auto_disarm and self._landed_at_ms is not None and t - self._landed_at_ms >= 50:
                self._set_armed(False)
        if not self.bad.streams:
            return
        iv = self.intervals
        ess = iv.get(mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE)
        if ess and t % ess == 0 and not self.bad.no_landed_state:
            self._send(self._mav.extended_sys_state_encode(0, self.landed_state))
        sst = iv.get(mavlink.MAVLINK_MSG_ID_SYS_STATUS)
        if sst and t % sst == 0:
            present = SENSORS | (PREARM_CHECK if self.flavour == "ardupilot" else 0)
            health = (SENSORS & ~self.bad.unhealthy_sensors) | (PREARM_CHECK if t >= self.prearm_ok_ms else 0)
            self._send(self._mav.sys_status_encode(present, present, health, 100, 12000, -1, 100, 0, 0, 0, 0, 0, 0))
        ekf = iv.get(MSG_EKF_STATUS_REPORT)
        if ekf and t % ekf == 0:
            flags = EKF_WITH_POSITION if t >= self.ekf_position_ms else EKF_BEFORE_POSITION
            self._send(ardupilotmega.MAVLink_ekf_status_report_message(flags, 0.01, 0.01, 0.01, 0.01, 0.0))
        lpn = iv.get(mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED)
        if lpn and t % lpn == 0 and t >= self.ekf_position_ms:
            p, v = self.position_ned, self.velocity_ned
            stamp = max(0, t - self.bad.position_lag_ms)
            self._send(self._mav.local_position_ned_encode(stamp, *p, v[0], v[1], v[2] + self._hum(t // lpn)))
            self.positions_sent.append(stamp)
        ats = iv.get(mavlink.MAVLINK_MSG_ID_ATTITUDE_TARGET)
        if ats and t % ats == 0 and self.setpoints:
            rates, thrust, mask = self._last_setpoint
            self._send(self._mav.attitude_target_encode(t, mask, (1.0, 0.0, 0.0, 0.0), *rates, thrust))
        att = iv.get(mavlink.MAVLINK_MSG_ID_ATTITUDE)
        if att and t % att == 0:
            if self._inject_old_attitude and self.attitudes_sent:
                self._inject_old_attitude = False
                self._send(self._attitude(self.attitudes_sent[-1] - 2 * att))
            self._send(self._attitude(t))
            self.attitudes_sent.append(t)
            if self._lockstep_live:
                self._wait_echo = t
                self._wait_deadline = time.monotonic() + 2.0

    def _attitude(self, t_ms: int):
        roll = math.nan if self.bad.nan_roll else self.euler[0]
        period = self.intervals.get(mavlink.MAVLINK_MSG_ID_ATTITUDE) or 1
        return self._mav.attitude_encode(t_ms, roll, self.euler[1], self.euler[2], self.rates[0], self.rates[1],
                                         self.rates[2] + self._hum(t_ms // period))

    def _hum(self, k: int) -> float:
        """The estimator's hum of the ``k``-th sample of a stream (0 with ``bad.frozen``)."""
        return 0.0 if self.bad.frozen else HUM * (k % 2)

    def _heartbeat(self) -> None:
        if self.flavour == "px4":
            base = 1 | (128 if self.armed else 0)
            autopilot = mavlink.MAV_AUTOPILOT_PX4
        else:
            base = 81 | (128 if self.armed else 0)
            autopilot = mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA
        self._send(self._mav.heartbeat_encode(mavlink.MAV_TYPE_QUADROTOR, autopilot, base, self.custom_mode,
                                              self.system_status, 3))

    def _statustext(self, text: str) -> None:
        self.texts_sent.append((self._t_ms, text))
        self._send(self._mav.statustext_encode(mavlink.MAV_SEVERITY_CRITICAL, text.encode()))

    def _set_mode(self, custom_mode: int) -> None:
        if custom_mode == self.custom_mode:
            return
        self.custom_mode = custom_mode
        self.mode_history.append((self._t_ms, custom_mode))
        if custom_mode == (PX4_LAND if self.flavour == "px4" else AP_LAND):
            self._land_started_ms = self._t_ms
        self._heartbeat()

    def _set_armed(self, armed: bool) -> None:
        if armed == self.armed:
            return
        self.armed = armed
        self.system_status = mavlink.MAV_STATE_ACTIVE if armed else mavlink.MAV_STATE_STANDBY
        if armed:
            self._armed_at_ms = self._t_ms
            self._land_started_ms = self._landed_at_ms = None
        else:
            self._in_air = False
            self.landed_state = ON_GROUND
        self._heartbeat()

    # -- messages ------------------------------------------------------------------------

    def _handle(self, m, gcs: bool) -> None:
        mid = m.get_msgId()
        if mid < 0:
            return
        if mid == mavlink.MAVLINK_MSG_ID_HEARTBEAT:
            if not gcs:
                self.heartbeats_received += 1
                self.companion_ids = (m.get_srcSystem(), m.get_srcComponent())
        elif mid == mavlink.MAVLINK_MSG_ID_COMMAND_LONG:
            if m.target_system == 1 and m.target_component in (0, 1):
                self._command(m, gcs)
        elif mid == mavlink.MAVLINK_MSG_ID_SET_ATTITUDE_TARGET:
            self._setpoint(m)
        elif mid == mavlink.MAVLINK_MSG_ID_PARAM_REQUEST_READ:
            name = m.param_id if isinstance(m.param_id, str) else m.param_id.decode()
            if name in self.params:
                self._param_value(name)
        elif mid == mavlink.MAVLINK_MSG_ID_PARAM_SET:
            name = m.param_id if isinstance(m.param_id, str) else m.param_id.decode()
            if name in self.params:
                self.params[name] = int(m.param_value) if name in _INT_PARAMS else m.param_value
                self._param_value(name)

    def _param_value(self, name: str) -> None:
        ptype = mavlink.MAV_PARAM_TYPE_INT32 if name in _INT_PARAMS else mavlink.MAV_PARAM_TYPE_REAL32
        names = sorted(self.params)
        self._send(self._mav.param_value_encode(name.encode(), float(self.params[name]), ptype, len(names),
                                                names.index(name)))

    def _setpoint(self, m) -> None:
        rates = (m.body_roll_rate, m.body_pitch_rate, m.body_yaw_rate)
        self.setpoints.append(Setpoint(time.monotonic(), self._t_ms, m.time_boot_ms, m.type_mask, rates, m.thrust,
                                       self.custom_mode))
        valid = all(math.isfinite(x) for x in rates + (m.thrust,)) and 0.0 <= m.thrust <= 1.0
        if valid:
            self._last_valid_setpoint_ms = self._t_ms
            self._thrust_sp = m.thrust
            self._last_setpoint = (rates, m.thrust, m.type_mask)
        if self.lockstep:
            if self._wait_echo is not None and m.time_boot_ms >= self._wait_echo:
                self._wait_echo = None
            if not self._lockstep_live:
                self._lockstep_live = True

    def _ack(self, m, result: int, gcs: bool) -> None:
        ack = self._mav.command_ack_encode(m.command, result, 0, 0, m.get_srcSystem(), m.get_srcComponent())
        if gcs:
            self._gcs.sendto(ack.pack(self._mav), self._gcs_peer)
        else:
            self._send(ack)

    def _command(self, m, gcs: bool) -> None:
        params = (m.param1, m.param2, m.param3, m.param4, m.param5, m.param6, m.param7)
        self.commands.append(Command(m.command, params, m.confirmation, (m.get_srcSystem(), m.get_srcComponent()),
                                     self._t_ms))
        if m.command in self.bad.drop:
            return
        if m.command in self.bad.refuse:
            self._ack(m, self.bad.refuse[m.command], gcs)
            return
        self._ack(m, self._execute(m.command, params), gcs)

    def _execute(self, command: int, p: tuple[float, ...]) -> int:
        R = mavlink
        if command == R.MAV_CMD_COMPONENT_ARM_DISARM:
            if p[0] == 0.0:
                self._set_armed(False)
                return R.MAV_RESULT_ACCEPTED
            if self.armed:
                return R.MAV_RESULT_ACCEPTED
            if self.flavour == "ardupilot":
                if self._t_ms < max(self.arm_refused_ms, self.prearm_ok_ms):
                    return R.MAV_RESULT_FAILED
            elif self.custom_mode == PX4_LAND or (self.custom_mode == PX4_OFFBOARD and not self._setpoint_live()):
                return R.MAV_RESULT_TEMPORARILY_REJECTED
            self._set_armed(True)
            return R.MAV_RESULT_ACCEPTED
        if command == R.MAV_CMD_DO_SET_MODE:
            if self.bad.ignore_mode_requests > 0:
                self.bad.ignore_mode_requests -= 1
                return R.MAV_RESULT_ACCEPTED
            if self.flavour == "ardupilot":
                mode = int(p[1])
                if mode not in (AP_STABILIZE, AP_GUIDED, AP_LAND, AP_GUIDED_NOGPS, 5):
                    return R.MAV_RESULT_FAILED
            else:
                mode = (int(p[1]) << 16) | (int(p[2]) << 24)
                if mode not in (PX4_OFFBOARD, PX4_LOITER, PX4_LAND, PX4_POSCTL) or mode in self.bad.refuse_modes:
                    return R.MAV_RESULT_DENIED
                if mode == PX4_OFFBOARD and self.armed and not self._setpoint_live():
                    return R.MAV_RESULT_TEMPORARILY_REJECTED
            self._set_mode(mode)
            return R.MAV_RESULT_ACCEPTED
        if command == R.MAV_CMD_NAV_LAND and self.flavour == "px4":
            self._set_mode(PX4_LAND)
            return R.MAV_RESULT_ACCEPTED
        if command == R.MAV_CMD_SET_MESSAGE_INTERVAL:
            msg_id, interval_us = int(p[0]), p[1]
            if msg_id == mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE and self.bad.no_landed_state:
                return R.MAV_RESULT_FAILED
            if msg_id not in _STREAMABLE and not (msg_id == MSG_EKF_STATUS_REPORT and self.flavour == "ardupilot"):
                return R.MAV_RESULT_FAILED
            if interval_us < 0:
                self.intervals.pop(msg_id, None)
            elif interval_us > 0:
                self.intervals[msg_id] = max(1, round(interval_us / 1000.0))
            return R.MAV_RESULT_ACCEPTED
        return R.MAV_RESULT_UNSUPPORTED

    def _setpoint_live(self) -> bool:
        return self._t_ms - self._last_valid_setpoint_ms <= self.params.get("COM_OF_LOSS_T", 1.0) * 1000.0


def gcs_command(port: int, command: int, params: tuple[float, ...], timeout_s: float = 2.0) -> int:
    """Send COMMAND_LONG from a second MAVLink client (sysid 255, compid 190) to the fake's
    GCS port and return the MAV_RESULT of its ACK."""
    mav = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    rx = mavlink.MAVLink(None)
    p = tuple(params) + (0.0,) * (7 - len(params))
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        s.sendto(mav.command_long_encode(1, 1, command, 0, *p).pack(mav), ("127.0.0.1", port))
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            ready, _, _ = select.select([s], [], [], 0.05)
            if not ready:
                continue
            for m in rx.parse_buffer(s.recv(65535)) or ():
                if m.get_msgId() == mavlink.MAVLINK_MSG_ID_COMMAND_ACK and m.command == command:
                    return m.result
    raise AssertionError(f"no COMMAND_ACK for command {command} from the fake autopilot")
