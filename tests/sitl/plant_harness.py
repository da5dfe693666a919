"""A ``sitl-plant`` process and pymavlink clients on loopback, for protocol tests."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable

os.environ["MAVLINK20"] = "1"
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

Predicate = Callable[[object], bool]


def free_udp_port() -> int:
    """A UDP port on 127.0.0.1 that nothing is bound to right now."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class MavClient:
    """A UDP endpoint the plant sends to (its ``udpout`` target), speaking as ``sysid``/``compid``."""

    def __init__(self, sysid: int = 1, compid: int = 191) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.port = self.sock.getsockname()[1]
        self.peer: tuple[str, int] | None = None
        self.rx = mavlink.MAVLink(None)
        self.tx = mavlink.MAVLink(None, sysid, compid)
        self.seen: list = []
        self.last_attitude_ms = -1
        """time_boot_ms of the newest ATTITUDE received (in lockstep: the tick the plant waits on)."""
        self.lockstep = False
        """The plant runs in lockstep: while waiting for an ACK, answer each tick with the last setpoint
        (as the companion does), since the ACK leaves only after simulated time moves on."""
        self._last_setpoint: tuple | None = None
        self.answered_ms = -1
        """The newest time_boot_ms a setpoint was sent for."""

    def recv(self, timeout: float) -> list:
        """Messages of one datagram (empty on timeout)."""
        self.sock.settimeout(max(timeout, 1e-4))
        try:
            data, self.peer = self.sock.recvfrom(65536)
        except (TimeoutError, socket.timeout):
            return []
        msgs = self.rx.parse_buffer(data) or []
        for m in msgs:
            if m.get_type() == "ATTITUDE":
                self.last_attitude_ms = max(self.last_attitude_ms, m.time_boot_ms)
        self.seen.extend(msgs)
        del self.seen[:-200]
        return msgs

    def wait(self, pred: str | Predicate, timeout: float = 10.0):
        """The first message matching ``pred`` (a type name or a predicate)."""
        match = (lambda m: m.get_type() == pred) if isinstance(pred, str) else pred
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            for m in self.recv(end - time.monotonic()):
                if match(m):
                    return m
        raise AssertionError(f"no message matching {pred!r} within {timeout} s; last seen: "
                             f"{sorted({m.get_type() for m in self.seen})}")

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
        out = []
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            out.extend(self.recv(end - time.monotonic()))
        return out

    def send(self, msg) -> None:
        assert self.peer is not None, "the plant has not sent anything yet"
        self.send_raw(msg.pack(self.tx))
        self.tx.seq = (self.tx.seq + 1) & 0xFF

    def send_raw(self, data: bytes) -> None:
        assert self.peer is not None
        self.sock.sendto(data, self.peer)

    def command(self, cmd: int, *params: float, target: tuple[int, int] = (1, 1), timeout: float = 5.0):
        """Send COMMAND_LONG and return its COMMAND_ACK."""
        p = list(params) + [0.0] * (7 - len(params))
        self.send(mavlink.MAVLink_command_long_message(target[0], target[1], cmd, 0, *p))
        answered = self.last_attitude_ms

        def ack_or_tick(m) -> bool:
            nonlocal answered
            if self.lockstep and self._last_setpoint is not None and m.get_type() == "ATTITUDE" \
                    and m.time_boot_ms > answered:
                answered = m.time_boot_ms
                self.setpoint(m.time_boot_ms, *self._last_setpoint)
            return m.get_type() == "COMMAND_ACK" and m.command == cmd

        ack = self.wait(ack_or_tick, timeout)
        if self.lockstep and self._last_setpoint is not None and self.last_attitude_ms > answered:
            # A tick that travelled in the ACK's datagram, behind it: the plant waits on it.
            self.setpoint(self.last_attitude_ms, *self._last_setpoint)
        return ack

    def next_tick(self, timeout: float = 10.0) -> int:
        """time_boot_ms of the first ATTITUDE not answered yet (in lockstep: the one the plant waits on)."""
        if self.last_attitude_ms > self.answered_ms:
            return self.last_attitude_ms
        return self.wait(lambda m: m.get_type() == "ATTITUDE" and m.time_boot_ms > self.answered_ms,
                         timeout).time_boot_ms

    def setpoint(self, time_boot_ms: int, thrust: float, rates=(0.0, 0.0, 0.0), mask: int = 128,
                 q=(1.0, 0.0, 0.0, 0.0), target: tuple[int, int] = (1, 1)) -> None:
        self._last_setpoint = (thrust, rates, mask, q, target)
        self.answered_ms = max(self.answered_ms, time_boot_ms)
        self.send(mavlink.MAVLink_set_attitude_target_message(
            time_boot_ms, target[0], target[1], mask, list(q), rates[0], rates[1], rates[2], thrust))

    def heartbeat(self, mav_type: int = mavlink.MAV_TYPE_GCS) -> None:
        """Announce this client (a GCS by default: the plant then sends it STATUSTEXT, as PX4 does)."""
        self.send(mavlink.MAVLink_heartbeat_message(mav_type, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3))

    def close(self) -> None:
        self.sock.close()


class PlantProcess:
    """``python -m sitl_plant`` with an API client and a GCS client; a context manager."""

    def __init__(self, *args: str, gcs: bool = True, api_port: int | None = None, gcs_port: int | None = None) -> None:
        """``api_port``/``gcs_port`` point a link at another program (no client of ours there)."""
        self.api = MavClient() if api_port is None else None
        self.gcs = MavClient(sysid=255, compid=190) if gcs and gcs_port is None else None
        cmd = [sys.executable, "-m", "sitl_plant", "--mavlink",
               f"udpout:127.0.0.1:{api_port if api_port is not None else self.api.port}"]
        if gcs or gcs_port is not None:
            cmd += ["--mavlink", f"udpout:127.0.0.1:{gcs_port if gcs_port is not None else self.gcs.port}"]
        self._log = tempfile.TemporaryFile(mode="w+")
        self.proc = subprocess.Popen(cmd + list(args), stderr=self._log, stdout=subprocess.DEVNULL)
        if self.api is not None:
            self.api.lockstep = "lockstep" in args

    def __enter__(self) -> PlantProcess:
        """Wait for the plant's HEARTBEAT on every link; the GCS client then announces itself as a GCS."""
        try:
            for client in (self.api, self.gcs):
                if client is not None:
                    client.wait("HEARTBEAT", timeout=30.0)
            if self.gcs is not None:
                self.gcs.heartbeat()
        except AssertionError:
            self.__exit__(None, None, None)
            raise
        return self

    def log(self) -> str:
        self._log.seek(0)
        return self._log.read()

    def stop(self) -> int:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        return self.proc.returncode

    def __exit__(self, *exc: object) -> None:
        self.stop()
        for client in (self.api, self.gcs):
            if client is not None:
                client.close()
        self._log.close()

    # Common sequences -----------------------------------------------------------------
    def stream_attitude(self, hz: float = 250.0) -> None:
        for mid in (mavlink.MAVLINK_MSG_ID_ATTITUDE, mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED):
            assert self.api.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mid, 1e6 / hz).result == 0

    def offboard_and_arm(self, thrust: float = 0.0) -> int:
        """Stream one setpoint, switch to OFFBOARD, arm; returns the time_boot_ms of the newest
        state seen when arming was acknowledged (in lockstep: the tick at which the plant armed)."""
        api = self.api
        api.wait("ATTITUDE")
        if not api.lockstep:
            api.setpoint(api.last_attitude_ms, thrust)
            assert api.command(mavlink.MAV_CMD_DO_SET_MODE, 1, 6, 0).result == 0
            assert api.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == 0
            return api.last_attitude_ms
        # Lockstep, as a companion does it: each command goes out just before the answer to a tick,
        # so the plant handles it at that tick; every tick received is answered. The run is then the
        # same whatever the wall-clock timing (which datagram an ACK shares with which tick).
        # The first setpoint alone: lockstep starts there, so no command is read before it.
        tick = api.next_tick()
        api.setpoint(tick, thrust)
        for cmd, params in ((mavlink.MAV_CMD_DO_SET_MODE, (1, 6, 0)), (mavlink.MAV_CMD_COMPONENT_ARM_DISARM, (1,))):
            p = list(params) + [0.0] * (7 - len(params))
            api.send(mavlink.MAVLink_command_long_message(1, 1, cmd, 0, *p))
            api.setpoint(tick, thrust)
            sent_at, ack = tick, None
            while True:
                msgs = api.recv(5.0)
                assert msgs, "the plant went silent"
                ack = ack or next((m for m in msgs if m.get_type() == "COMMAND_ACK" and m.command == cmd), None)
                ticks = [m.time_boot_ms for m in msgs if m.get_type() == "ATTITUDE"]
                if ticks:
                    tick = ticks[-1]
                    api.setpoint(tick, thrust)
                    if ack is not None:
                        break
            assert ack.result == 0, f"command {cmd}: result {ack.result}"
        return sent_at

    def fly(self, seconds_sim: float, thrust: float, rates=(0.0, 0.0, 0.0)) -> object:
        """Answer every ATTITUDE with a setpoint for ``seconds_sim`` of simulated time; returns the last ATTITUDE."""
        api = self.api
        start = api.last_attitude_ms
        api.setpoint(start, thrust, rates)
        while True:
            last = api.wait("ATTITUDE")
            api.setpoint(last.time_boot_ms, thrust, rates)
            if last.time_boot_ms - start >= seconds_sim * 1000.0:
                return last
