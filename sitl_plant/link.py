"""UDP links of the emulated autopilot, from pymavlink-style endpoint strings (runtime).

* ``udpout:HOST:PORT`` - send to HOST:PORT from an ephemeral local port on the
  same interface, and answer whoever talks to that port (PX4 SITL's "-o" links:
  the API link to 14540, the GCS link to 14550).
* ``udpin:HOST:PORT`` - bind HOST:PORT and answer the last sender.

HOST defaults to 127.0.0.1; other interfaces are used only when named.
"""

from __future__ import annotations

import logging
import re
import socket
from typing import NamedTuple

log = logging.getLogger(__name__)


class EndpointError(ValueError):
    """An endpoint string is malformed or the socket cannot be opened."""


class Endpoint(NamedTuple):
    kind: str
    host: str
    port: int

    def __str__(self) -> str:
        return f"{self.kind}:{self.host}:{self.port}"


_ENDPOINT = re.compile(r"^(udpin|udpout|udp):(?:([^:]*):)?(\d{1,5})$")


def parse_endpoint(text: str) -> Endpoint:
    """Parse ``udpin:HOST:PORT`` / ``udpout:HOST:PORT`` (``udp:`` is ``udpin:``)."""
    m = _ENDPOINT.match(text.strip())
    if not m:
        raise EndpointError(f"bad endpoint {text!r}: expected udpout:HOST:PORT or udpin:HOST:PORT")
    kind = "udpin" if m.group(1) == "udp" else m.group(1)
    port = int(m.group(3))
    if not 0 < port < 65536:
        raise EndpointError(f"bad endpoint {text!r}: port must be 1..65535")
    return Endpoint(kind, m.group(2) or "127.0.0.1", port)


class UdpLink:
    """One datagram socket; non-blocking; sends are dropped (and counted) when the kernel buffer is full."""

    def __init__(self, endpoint: Endpoint) -> None:
        self.endpoint = endpoint
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 1 << 20)
        try:
            if endpoint.kind == "udpin":
                self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
                self.sock.bind((endpoint.host, endpoint.port))
                self.peer: tuple[str, int] | None = None
                self.fixed_peer = False
            else:
                self.sock.bind((endpoint.host if endpoint.host != "0.0.0.0" else "127.0.0.1", 0))
                self.peer = (endpoint.host, endpoint.port)
                self.fixed_peer = True
        except OSError as exc:
            self.sock.close()
            raise EndpointError(f"cannot open {endpoint}: {exc.strerror or exc}") from None
        self.sock.setblocking(False)
        self.send_drops = 0

    def fileno(self) -> int:
        return self.sock.fileno()

    @property
    def local_address(self) -> tuple[str, int]:
        return self.sock.getsockname()

    def receive(self) -> list[bytes]:
        """Every datagram waiting on the socket (never blocks)."""
        out = []
        while True:
            try:
                data, addr = self.sock.recvfrom(65536)
            except (BlockingIOError, InterruptedError):
                return out
            except ConnectionRefusedError:
                continue  # ICMP from an absent peer: nothing to read
            if not self.fixed_peer:
                self.peer = addr
            out.append(data)

    def send(self, data: bytes) -> None:
        if self.peer is None or not data:
            return
        try:
            self.sock.sendto(data, self.peer)
        except (BlockingIOError, InterruptedError):
            self.send_drops += 1
        except ConnectionRefusedError:
            pass  # nobody listening yet: datagrams are fire and forget
        except OSError as exc:
            self.send_drops += 1
            log.debug("send on %s failed: %s", self.endpoint, exc)

    def close(self) -> None:
        self.sock.close()
