"""A plant run in this process at full speed, with a loopback client recording what it sends.

For tests of the plant's stream timing and fault injection over many simulated seconds:
no process to start, no lockstep round trips; the plant runs flat out on a ``speedup``
clock while a thread records what it sends.
"""

from __future__ import annotations

import socket
from typing import Any

from mavtest.link import mavlink
from mavwire.link import parse_endpoint
from sitl_plant.server import Plant, PlantConfig


class InProcessPlant:
    """``Plant`` on a ``speedup`` clock fast enough to run flat out; ``run`` records every
    message of the API link (and of a GCS link, with ``gcs=True``) and the truth at each
    API tick while it runs."""

    def __init__(self, gcs: bool = False, **config: Any) -> None:
        self.socks = []
        for _ in range(2 if gcs else 1):
            sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            sock.bind(("127.0.0.1", 0))
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
            self.socks.append(sock)
        self.sock = self.socks[0]
        config.setdefault("clock", "speedup")
        config.setdefault("speedup", 1e6)
        self.truth: list[dict[str, Any]] = []
        endpoints = [parse_endpoint(f"udpout:127.0.0.1:{s.getsockname()[1]}") for s in self.socks]
        self.plant = Plant(PlantConfig(endpoints=endpoints, **config), truth_sink=self.truth.append)
        self._plant_addr = ("127.0.0.1", self.plant.api.io.local_address[1])
        self._tx = mavlink.MAVLink(None, 255, 190)
        self.messages: list[Any] = []
        """API link."""
        self.gcs_messages: list[Any] = []
        self._later: list[tuple[int, bytes]] = []

    def command(self, cmd: int, *params: float, at_ms: int | None = None) -> None:
        """Send a COMMAND_LONG to the plant: now (handled at its first step), or right after
        the plant's first step at or past ``at_ms`` of simulated time (handled at the next one)."""
        p = list(params) + [0.0] * (7 - len(params))
        frame = mavlink.MAVLink_command_long_message(1, 1, cmd, 0, *p).pack(self._tx)
        self._tx.seq = (self._tx.seq + 1) & 0xFF
        if at_ms is None:
            self.sock.sendto(frame, self._plant_addr)
        else:
            self._later.append((at_ms, frame))

    def request(self, msg_id: int, hz: float, at_ms: int | None = None) -> None:
        self.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, 1e6 / hz, at_ms=at_ms)

    def run(self, seconds_sim: float) -> list[Any]:
        """Run the plant for ``seconds_sim`` of simulated time; the messages it sent, in order.

        Everything is read in the plant's own thread, between its steps (a loopback datagram is
        queued when sendto returns): a reader thread of its own fell behind a plant running flat
        out, the socket overflowed and whole streams came out short, more so the faster the plant."""
        sinks = [(self.messages, mavlink.MAVLink(None)), (self.gcs_messages, mavlink.MAVLink(None))]
        for sock in self.socks:
            sock.setblocking(False)

        def read() -> None:
            for sock, (out, parser) in zip(self.socks, sinks):
                while True:
                    try:
                        data = sock.recv(65536)
                    except BlockingIOError:
                        break
                    out.extend(parser.parse_buffer(data) or [])

        after_step = self.plant._after_step

        def after_step_then_read() -> None:
            after_step()
            read()
            while self._later and self.plant.time_ms >= self._later[0][0]:
                self.sock.sendto(self._later.pop(0)[1], self._plant_addr)

        self.plant._after_step = after_step_then_read  # type: ignore[method-assign]
        try:
            self.plant.run(max_steps=round(seconds_sim * 1000))
            read()
        finally:
            for sock in self.socks:
                sock.close()
        return self.messages

    def stamps(self, msg_type: str, after_ms: int = 0) -> list[int]:
        return [m.time_boot_ms for m in self.messages if m.get_type() == msg_type and m.time_boot_ms >= after_ms]
