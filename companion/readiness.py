"""Whether the autopilot is ready to fly, as each autopilot family reports it (pure: no I/O, no clock).

The companion flies only once it has a state (an ATTITUDE with a
LOCAL_POSITION_NED within the stale time) and the autopilot itself says it is
ready. :class:`Readiness` collects what the autopilot reports and
:meth:`Readiness.missing` names what is not ready yet:

Both families
    SYS_STATUS: every sensor of :data:`REQUIRED_SENSORS` (gyro, accelerometer,
    magnetometer, barometer, AHRS/estimator) that is present and enabled must be
    healthy; where the autopilot reports its pre-arm checks as a sensor
    (``MAV_SYS_STATUS_PREARM_CHECK`` present, as ArduPilot does), they must pass.
    When the autopilot accepted to stream SYS_STATUS, the first one is waited
    for; without it (refused) these checks are skipped.
PX4
    HEARTBEAT ``system_status`` BOOT or CALIBRATING (still starting) and CRITICAL
    or worse are not ready. UNINIT is logged but not waited on: PX4 reports it
    whenever an arming check fails, including the ones the companion's own
    streaming and mode change clear (OFFBOARD without setpoints, AUTO_LAND on the
    ground); the arm command's answer names any that remain. PX4 sends its
    arming-check STATUSTEXTs (``Preflight Fail: ...``) only to links that heard a
    GCS heartbeat; when they come, the latest is quoted.
ArduPilot
    EKF_STATUS_REPORT (ardupilotmega message 193): the flags of
    :data:`EKF_REQUIRED` (attitude, horizontal and vertical velocity, relative
    horizontal and absolute vertical position) must be set, and
    ``EKF_UNINITIALIZED`` clear (waited for like SYS_STATUS). ArduCopter streams LOCAL_POSITION_NED only once
    its EKF has a position, 40-47 s after boot in SITL. The latest ``PreArm: ...``
    STATUSTEXT is quoted while its pre-arm checks fail.
"""

from __future__ import annotations

from dataclasses import dataclass

SENSOR_NAMES = {
    0x1: "gyro", 0x2: "accelerometer", 0x4: "magnetometer", 0x8: "barometer", 0x20: "GPS",
    0x200000: "AHRS/estimator",
}
REQUIRED_SENSORS = 0x1 | 0x2 | 0x4 | 0x8 | 0x200000
"""MAV_SYS_STATUS_SENSOR bits that must be healthy when present and enabled."""
PREARM_CHECK = 0x10000000
"""MAV_SYS_STATUS_PREARM_CHECK."""

EKF_ATTITUDE, EKF_VELOCITY_HORIZ, EKF_VELOCITY_VERT = 1, 2, 4
EKF_POS_HORIZ_REL, EKF_POS_VERT_ABS, EKF_UNINITIALIZED = 8, 32, 1024
EKF_NAMES = {EKF_ATTITUDE: "attitude", EKF_VELOCITY_HORIZ: "horizontal velocity",
             EKF_VELOCITY_VERT: "vertical velocity", EKF_POS_HORIZ_REL: "horizontal position",
             EKF_POS_VERT_ABS: "vertical position"}
EKF_REQUIRED = EKF_ATTITUDE | EKF_VELOCITY_HORIZ | EKF_VELOCITY_VERT | EKF_POS_HORIZ_REL | EKF_POS_VERT_ABS

MAV_STATE_NAMES = {0: "UNINIT", 1: "BOOT", 2: "CALIBRATING", 3: "STANDBY", 4: "ACTIVE", 5: "CRITICAL",
                   6: "EMERGENCY", 7: "POWEROFF", 8: "FLIGHT_TERMINATION"}
_PX4_NOT_READY_STATES = {1, 2, 5, 6, 7, 8}
_ARMING_TEXT_PREFIXES = ("prearm:", "preflight fail", "arming denied", "arm check", "preflight check")


@dataclass
class Readiness:
    """What the autopilot ``family`` (``px4`` or ``ardupilot``) reported about its readiness."""

    family: str
    system_status: int | None = None
    sensors: tuple[int, int, int] | None = None
    """SYS_STATUS (present, enabled, health) bitmasks; None until one arrives."""
    ekf_flags: int | None = None
    """EKF_STATUS_REPORT flags; None until one arrives."""
    arming_text: str = ""
    """The latest pre-arm / arming-check STATUSTEXT."""
    expected: frozenset[str] = frozenset()
    """Messages the autopilot agreed to stream (``SYS_STATUS``, ``EKF_STATUS_REPORT``):
    not ready until the first one arrived."""

    def expect(self, message: str) -> None:
        """The autopilot accepted to stream ``message``: wait for it."""
        self.expected = self.expected | {message}

    def heartbeat(self, system_status: int) -> None:
        self.system_status = system_status

    def sys_status(self, present: int, enabled: int, health: int) -> None:
        self.sensors = (present, enabled, health)

    def ekf_status(self, flags: int) -> None:
        self.ekf_flags = flags

    def statustext(self, text: str) -> bool:
        """Keep ``text`` if it is an arming-check text; whether it was one."""
        if text.strip().lower().startswith(_ARMING_TEXT_PREFIXES):
            self.arming_text = text.strip()
            return True
        return False

    def missing(self, has_state: bool) -> list[str]:
        """What is not ready yet, each as a short phrase (empty: ready)."""
        out = []
        if not has_state:
            out.append("no LOCAL_POSITION_NED with an ATTITUDE yet (the autopilot streams a position only "
                       "once its estimator has one)")
        if self.family == "px4" and self.system_status in _PX4_NOT_READY_STATES:
            out.append(f"HEARTBEAT system_status {MAV_STATE_NAMES[self.system_status]}")
        for name, seen in (("SYS_STATUS", self.sensors), ("EKF_STATUS_REPORT", self.ekf_flags)):
            if name in self.expected and seen is None:
                out.append(f"no {name} yet")
        if self.ekf_flags is not None:
            f = self.ekf_flags
            lacking = [name for bit, name in EKF_NAMES.items() if EKF_REQUIRED & bit and not f & bit]
            if f & EKF_UNINITIALIZED:
                out.append("EKF not initialised")
            elif lacking:
                out.append(f"EKF has no good {', '.join(lacking)} (EKF_STATUS_REPORT flags 0x{f:x})")
        if self.sensors is not None:
            present, enabled, health = self.sensors
            bad = present & enabled & ~health & REQUIRED_SENSORS
            if bad:
                names = [n for bit, n in SENSOR_NAMES.items() if bad & bit]
                out.append(f"unhealthy {', '.join(names)} (SYS_STATUS)")
            if present & PREARM_CHECK and not health & PREARM_CHECK:
                why = f": {self.arming_text}" if self.arming_text else ""
                out.append(f"pre-arm checks failing{why}")
        return out

    def describe(self) -> str:
        """What was reported, for an error message."""
        parts = []
        if self.system_status is not None:
            parts.append(f"system_status {MAV_STATE_NAMES.get(self.system_status, self.system_status)}")
        parts.append("SYS_STATUS " + ("seen" if self.sensors is not None else "never seen"))
        if self.family == "ardupilot":
            parts.append("EKF_STATUS_REPORT " + (f"flags 0x{self.ekf_flags:x}" if self.ekf_flags is not None
                                                 else "never seen"))
        if self.arming_text:
            parts.append(f"last arming text {self.arming_text!r}")
        return ", ".join(parts)
