"""A recording relay on one plant link, between the plant and a program under test.

The plant sends the link to :attr:`LinkTap.port`; the tap passes every datagram on to the
program listening on ``udpin:127.0.0.1:PROGRAM_PORT`` (:attr:`LinkTap.program_endpoint`)
and the program's answers back to the plant, unchanged, from a thread. It records each
frame to the test's tlog and keeps the plant's ticks (ATTITUDE) and the program's setpoints
(SET_ATTITUDE_TARGET) in arrival order, for :func:`mavtest.assertions.assert_setpoints_fresh`.
"""

from __future__ import annotations

import selectors
import socket
import threading

from mavtest.link import Tlog, free_udp_port, mavlink


_SCRATCH = mavlink.MAVLink(None)
"""Reads the plant's tick stamps while an outage lasts (used by the relay thread only)."""


class LinkTap:
    """A relay of one link; a context manager (``close`` stops its thread)."""

    def __init__(self, tlog: Tlog | None = None) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        self.port = self.sock.getsockname()[1]
        """Where the plant sends this link."""
        self.program_port = free_udp_port()
        self.program_endpoint = f"udpin:127.0.0.1:{self.program_port}"
        """The endpoint the program under test listens on (e.g. ``companion --connect``)."""
        self.tlog = tlog
        """Where every relayed frame is written (None: nowhere); may be set once the test's tlog exists."""
        self._plant: tuple[str, int] | None = None
        self._from_plant = mavlink.MAVLink(None)
        self._from_program = mavlink.MAVLink(None)
        self._lock = threading.Lock()
        self._order = 0
        self._ticks: list[tuple[int, int]] = []
        self._setpoints: list[tuple[int, int]] = []
        self.relayed = 0
        self.dropped = 0
        self._outage_s: float | None = None
        """An outage asked for, not begun yet (it begins at the next tick of the plant's)."""
        self._outage_end_ms: float | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="mavtest-tap", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        program = ("127.0.0.1", self.program_port)
        sel = selectors.DefaultSelector()
        sel.register(self.sock, selectors.EVENT_READ)
        while not self._stop.is_set():
            if not sel.select(0.1):
                continue
            try:
                data, addr = self.sock.recvfrom(65536)
            except OSError:
                return
            from_program = addr == program
            if not from_program:
                self._plant = addr
            dest = self._plant if from_program else program
            if self._in_outage(data, from_program):
                self.dropped += 1
                dest = None
            if dest is not None:
                try:
                    self.sock.sendto(data, dest)
                    self.relayed += 1
                except OSError:
                    pass  # the program is not listening yet: as if the datagram were lost on the way
            self._record(data, from_program)

    def outage(self, duration_s: float) -> None:
        """Carry nothing either way for ``duration_s`` [simulated s] from the plant's next tick on
        (a link lost at run time; the plant's clock, as the ticks it sends meanwhile show, ends it)."""
        if not duration_s > 0:
            raise ValueError(f"outage: duration_s must be > 0 s, got {duration_s}")
        with self._lock:
            self._outage_s = float(duration_s)

    @property
    def in_outage(self) -> bool:
        with self._lock:
            return self._outage_s is not None or self._outage_end_ms is not None

    def _in_outage(self, data: bytes, from_program: bool) -> bool:
        with self._lock:
            if self._outage_s is None and self._outage_end_ms is None:
                return False
            if from_program:
                return self._outage_end_ms is not None
            stamps = [m.time_boot_ms for m in _SCRATCH.parse_buffer(data) or []
                      if m.get_type() == "ATTITUDE" and m.get_srcComponent() == 1]
            if not stamps:
                return self._outage_end_ms is not None
            if self._outage_s is not None:
                self._outage_end_ms = stamps[0] + self._outage_s * 1000.0
                self._outage_s = None
            if stamps[-1] >= self._outage_end_ms:
                self._outage_end_ms = None
                return False
            return True

    def _record(self, data: bytes, from_program: bool) -> None:
        parser = self._from_program if from_program else self._from_plant
        for m in parser.parse_buffer(data) or []:
            if self.tlog is not None:
                self.tlog.write(bytes(m.get_msgbuf()))
            t = m.get_type()
            with self._lock:
                self._order += 1
                if t == "ATTITUDE" and not from_program:
                    self._ticks.append((self._order, m.time_boot_ms))
                elif t == "SET_ATTITUDE_TARGET" and from_program:
                    self._setpoints.append((self._order, m.time_boot_ms))

    def timeline(self) -> tuple[list[tuple[int, int]], list[tuple[int, int]]]:
        """(ticks, setpoints) so far: (arrival order, time_boot_ms [ms]) of each ATTITUDE from the
        plant and each SET_ATTITUDE_TARGET from the program."""
        with self._lock:
            return list(self._ticks), list(self._setpoints)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(5.0)
        self.sock.close()

    def __enter__(self) -> LinkTap:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
