"""Loopback MAVLink clients of a plant, a recorder of their traffic, and free ports.

A :class:`MavClient` is one UDP socket on 127.0.0.1 that the plant sends a link to (its
``udpout`` target). It keeps the newest message of each type, follows the plant's
simulated clock from the ``time_boot_ms`` of what it receives, and writes every frame
it receives or sends to a :class:`Tlog` when it has one.
"""

from __future__ import annotations

import os
import socket
import struct
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

os.environ["MAVLINK20"] = "1"
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from sitl_plant.parameters import BY_NAME  # noqa: E402

Predicate = Callable[[Any], bool]

PX4_MODES: dict[str, tuple[int, int]] = {
    "MANUAL": (1, 0), "ALTCTL": (2, 0), "POSCTL": (3, 0), "AUTO_TAKEOFF": (4, 2), "AUTO_LOITER": (4, 3),
    "AUTO_MISSION": (4, 4), "AUTO_RTL": (4, 5), "AUTO_LAND": (4, 6), "ACRO": (5, 0), "OFFBOARD": (6, 0),
    "STABILIZED": (7, 0),
}
"""PX4's mode names and their (main, sub) mode, as HEARTBEAT.custom_mode carries them."""
_PX4_BY_MAIN_SUB = {v: k for k, v in PX4_MODES.items()}


def free_udp_port() -> int:
    """A UDP port on 127.0.0.1 that nothing is bound to right now."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def px4_mode(custom_mode: int) -> str:
    """The PX4 mode name of a HEARTBEAT's ``custom_mode`` (``main<<16 | sub<<24``), or ``MODE(main,sub)``."""
    main, sub = (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF
    if main != 4:
        sub = 0
    return _PX4_BY_MAIN_SUB.get((main, sub), f"MODE({main},{sub})")


class Tlog:
    """A MAVLink telemetry log (``.tlog``: each frame after its 8-byte big-endian wall time in
    microseconds), as MAVProxy and QGroundControl write and ``mavlogdump.py`` reads. Thread-safe."""

    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        self._file = open(self.path, "wb")  # noqa: SIM115 (closed by close())
        self._lock = threading.Lock()
        self.frames = 0

    def write(self, frame: bytes) -> None:
        with self._lock:
            if self._file.closed:
                return
            self._file.write(struct.pack(">Q", int(time.time() * 1e6)) + frame)
            self.frames += 1

    def close(self) -> None:
        with self._lock:
            self._file.close()


class MavClient:
    """A UDP endpoint the plant sends to (its ``udpout`` target), speaking as ``sysid``/``compid``."""

    def __init__(self, sysid: int = 1, compid: int = 191, tlog: Tlog | None = None) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.port = self.sock.getsockname()[1]
        self.peer: tuple[str, int] | None = None
        self.tlog = tlog
        self.rx = mavlink.MAVLink(None)
        self.tx = mavlink.MAVLink(None, sysid, compid)
        self.seen: list = []
        self.last: dict[str, Any] = {}
        """The newest message of each type received from the autopilot (component 1)."""
        self.sim_ms = -1
        """The newest ``time_boot_ms`` received in any message: the plant's simulated clock as this link sees it."""
        self.last_attitude_ms = -1
        """time_boot_ms of the newest ATTITUDE received (in lockstep: the tick the plant waits on)."""
        self.lockstep = False
        """The plant runs in lockstep: while waiting, answer each tick with the last setpoint
        (as the companion does), since answers let simulated time move on."""
        self._last_setpoint: tuple | None = None
        self.answered_ms = -1
        """The newest time_boot_ms a setpoint was sent for."""

    # --- receiving ---------------------------------------------------------------------
    def recv(self, timeout: float) -> list:
        """Messages of one datagram (empty on timeout)."""
        self.sock.settimeout(max(timeout, 1e-4))
        try:
            data, self.peer = self.sock.recvfrom(65536)
        except (TimeoutError, socket.timeout):
            return []
        msgs = self.rx.parse_buffer(data) or []
        for m in msgs:
            t = m.get_type()
            if m.get_srcComponent() == mavlink.MAV_COMP_ID_AUTOPILOT1:
                # The autopilot's own (a plant forwards other components' messages between links).
                self.last[t] = m
                stamp = getattr(m, "time_boot_ms", None)
                if isinstance(stamp, int):
                    self.sim_ms = max(self.sim_ms, stamp)
            if t == "ATTITUDE":
                self.last_attitude_ms = max(self.last_attitude_ms, m.time_boot_ms)
            if self.tlog is not None:
                self.tlog.write(bytes(m.get_msgbuf()))
        self.seen.extend(msgs)
        del self.seen[:-200]
        return msgs

    def _answer_ticks(self, msgs: list) -> None:
        """Lockstep: answer every new tick among ``msgs`` with the last setpoint (when there is one)."""
        if not self.lockstep or self._last_setpoint is None:
            return
        for m in msgs:
            if m.get_type() == "ATTITUDE" and m.time_boot_ms > self.answered_ms:
                self.setpoint(m.time_boot_ms, *self._last_setpoint)

    def wait(self, pred: str | Predicate, timeout: float = 10.0, answer: bool = False):
        """The first message matching ``pred`` (a type name or a predicate) within ``timeout`` wall seconds.
        ``answer``: in lockstep, answer every tick received meanwhile with the last setpoint."""
        match = (lambda m: m.get_type() == pred) if isinstance(pred, str) else pred
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            msgs = self.recv(end - time.monotonic())
            found = next((m for m in msgs if match(m)), None)
            if answer:
                self._answer_ticks(msgs)
            if found is not None:
                return found
        raise AssertionError(f"no message matching {pred!r} within {timeout} s; last seen: "
                             f"{sorted({m.get_type() for m in self.seen})}")

    def until(self, pred: str | Predicate, within_s: float, wall_timeout_s: float = 120.0):
        """The first message matching ``pred`` within ``within_s`` of simulated time from now (the
        newest ``time_boot_ms`` seen). Simulated time is the deadline; ``wall_timeout_s`` only guards
        against a plant that went silent. In lockstep, ticks are answered with the last setpoint."""
        if within_s < 0:
            raise ValueError(f"within_s must be >= 0 s, got {within_s}")
        match = (lambda m: m.get_type() == pred) if isinstance(pred, str) else pred
        start = self.sim_ms
        deadline_ms = start + within_s * 1000.0
        end = time.monotonic() + wall_timeout_s
        now = start
        while time.monotonic() < end:
            msgs = self.recv(min(1.0, end - time.monotonic()))
            found = None
            for m in msgs:  # in order: what came after the deadline does not count
                stamp = getattr(m, "time_boot_ms", None)
                if isinstance(stamp, int) and m.get_srcComponent() == mavlink.MAV_COMP_ID_AUTOPILOT1:
                    now = max(now, stamp)
                if now > deadline_ms:
                    break
                if match(m):
                    found = m
                    break
            self._answer_ticks(msgs)
            if found is not None:
                return found
            if now > deadline_ms:
                raise AssertionError(f"no message matching {pred!r} within {within_s} s of simulated time "
                                     f"(t={start / 1e3:.3f}..{now / 1e3:.3f} s)")
        raise AssertionError(f"the plant sent nothing matching {pred!r} within {wall_timeout_s} s of wall time "
                             f"(simulated time stood at {self.sim_ms / 1e3:.3f} s)")

    def drain(self) -> None:
        """Discard whatever is queued on the socket."""
        self.sock.setblocking(False)
        try:
            while True:
                self.sock.recv(65536)
        except BlockingIOError:
            pass
        finally:
            self.sock.setblocking(True)

    def texts(self) -> list[str]:
        """STATUSTEXTs received so far (the most recent 200 messages are kept)."""
        return [m.text for m in self.seen if m.get_type() == "STATUSTEXT"]

    def collect(self, seconds: float) -> list:
        """Everything received in ``seconds`` of wall time (for realtime plants)."""
        out = []
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            out.extend(self.recv(end - time.monotonic()))
        return out

    # --- state ---------------------------------------------------------------------------
    @property
    def mode(self) -> str | None:
        """The PX4 mode of the newest HEARTBEAT (None before one came)."""
        hb = self.last.get("HEARTBEAT")
        return None if hb is None else px4_mode(hb.custom_mode)

    @property
    def armed(self) -> bool:
        hb = self.last.get("HEARTBEAT")
        return hb is not None and bool(hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)

    @property
    def last_setpoint(self) -> tuple | None:
        """(thrust, rates, mask, q, target) of the last setpoint sent, None before one."""
        return self._last_setpoint

    # --- sending ---------------------------------------------------------------------------
    def send(self, msg) -> None:
        assert self.peer is not None, "the plant has not sent anything yet"
        self.send_raw(msg.pack(self.tx))
        self.tx.seq = (self.tx.seq + 1) & 0xFF

    def send_raw(self, data: bytes) -> None:
        assert self.peer is not None, "the plant has not sent anything yet"
        if self.tlog is not None:
            self.tlog.write(data)
        self.sock.sendto(data, self.peer)

    def command(self, cmd: int, *params: float, target: tuple[int, int] = (1, 1), timeout: float = 5.0):
        """Send COMMAND_LONG and return its COMMAND_ACK."""
        p = list(params) + [0.0] * (7 - len(params))
        self.send(mavlink.MAVLink_command_long_message(target[0], target[1], cmd, 0, *p))
        ack = self.wait(lambda m: m.get_type() == "COMMAND_ACK" and m.command == cmd, timeout, answer=True)
        if self.lockstep and self._last_setpoint is not None and self.last_attitude_ms > self.answered_ms:
            # A tick that travelled in the ACK's datagram, behind it: the plant waits on it.
            self.setpoint(self.last_attitude_ms, *self._last_setpoint)
        return ack

    def set_param(self, name: str, value: float, timeout: float = 5.0) -> float:
        """PARAM_SET ``name`` and return the value the plant's PARAM_VALUE reports. The type is
        the plant's for that parameter (INT32 ones go bytewise, as PX4 expects), REAL32 otherwise."""
        kind = BY_NAME[name].kind if name in BY_NAME else mavlink.MAV_PARAM_TYPE_REAL32
        wire = struct.unpack("<f", struct.pack("<i", int(value)))[0] if kind == mavlink.MAV_PARAM_TYPE_INT32 \
            else float(value)
        self.send(mavlink.MAVLink_param_set_message(1, 1, name.encode(), wire, kind))
        echo = self.wait(lambda m: m.get_type() == "PARAM_VALUE" and m.param_id == name, timeout, answer=True)
        if echo.param_type == mavlink.MAV_PARAM_TYPE_INT32:
            return float(struct.unpack("<i", struct.pack("<f", echo.param_value))[0])
        return echo.param_value

    def next_tick(self, timeout: float = 10.0) -> int:
        """time_boot_ms of the first ATTITUDE not answered yet (in lockstep: the one the plant waits on)."""
        if self.last_attitude_ms > self.answered_ms:
            return self.last_attitude_ms
        return self.wait(lambda m: m.get_type() == "ATTITUDE" and m.time_boot_ms > self.answered_ms,
                         timeout).time_boot_ms

    def setpoint(self, time_boot_ms: int, thrust: float, rates=(0.0, 0.0, 0.0), mask: int = 128,
                 q=(1.0, 0.0, 0.0, 0.0), target: tuple[int, int] = (1, 1)) -> None:
        """SET_ATTITUDE_TARGET answering the tick ``time_boot_ms``: ``thrust`` 0..1, body ``rates``
        [rad/s, FRD], ``mask`` PX4's type_mask (128: ignore the attitude ``q``)."""
        self._last_setpoint = (thrust, rates, mask, q, target)
        self.answered_ms = max(self.answered_ms, time_boot_ms)
        self.send(mavlink.MAVLink_set_attitude_target_message(
            time_boot_ms, target[0], target[1], mask, list(q), rates[0], rates[1], rates[2], thrust))

    def heartbeat(self, mav_type: int = mavlink.MAV_TYPE_GCS) -> None:
        """Announce this client (a GCS by default: the plant then sends it STATUSTEXT, as PX4 does)."""
        self.send(mavlink.MAVLink_heartbeat_message(mav_type, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3))

    def close(self) -> None:
        self.sock.close()
