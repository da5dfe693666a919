"""Transports to the autopilot, chosen by a pymavlink-style endpoint string.

=============================  ================================================
``udpin:HOST:PORT``            bind HOST:PORT, answer the autopilot (PX4 SITL
                               sends its API link to 127.0.0.1:14540)
``udpout:HOST:PORT``           send to HOST:PORT, receive replies on the same socket
``tcp:HOST:PORT``              TCP client
``serial:DEVICE[:BAUD]``       serial port (pyserial), BAUD default 921600
=============================  ================================================

``udp:`` is accepted as pymavlink's alias of ``udpin:``. Where HOST is omitted
(``udpin:14540`` or ``udpin::14540``) it is 127.0.0.1: the defaults bind loopback
only, other interfaces only when named.

Every transport has the same tiny interface (:class:`Link`): ``send(bytes)``,
``recv(timeout_s)`` returning the bytes that arrived (a datagram, or whatever a
stream had) or None on timeout, ``pin()`` and ``close()``. Runtime layer: the only
module of the companion that opens sockets or devices.

One peer per UDP link: ``udpout`` talks to its address only; ``udpin`` answers
whoever sent last only until the session found its autopilot, then
:meth:`UdpLink.pin` fixes the address (ip, port) the autopilot's HEARTBEAT came
from. From then on (``udpout``: from the start) datagrams from any other address
are dropped unread and counted in ``foreign_datagrams``: no other local process
can re-target the replies or speak for the autopilot. TCP and serial links have
one peer by nature.
"""

from __future__ import annotations

import ipaddress
import logging
import select
import socket
from dataclasses import dataclass
from typing import Protocol

from companion.errors import InputError, LinkError

log = logging.getLogger(__name__)

DEFAULT_HOST = "127.0.0.1"
DEFAULT_BAUD = 921600
_MAX_DATAGRAM = 65535


@dataclass(frozen=True)
class Endpoint:
    """A parsed endpoint string."""

    kind: str
    """``udpin``, ``udpout``, ``tcp`` or ``serial``."""
    text: str
    """The string as given, used in messages."""
    host: str = ""
    port: int = 0
    device: str = ""
    baud: int = 0


class Link(Protocol):
    """What the session needs from a transport."""

    endpoint: Endpoint
    datagram: bool
    """True when each ``recv`` returns whole datagrams (UDP), False for streams."""
    foreign_datagrams: int
    """Datagrams dropped because they came from another address than the peer's."""

    def send(self, data: bytes) -> bool:
        """Send ``data``; False if it could not be sent now (no peer yet, buffer full)."""
        ...

    def recv(self, timeout_s: float) -> bytes | None:
        """Bytes that arrived within ``timeout_s`` [s] (>= 0), or None. Raises LinkError if the link is gone."""
        ...

    def pin(self) -> None:
        """Accept only the sender of the last received bytes from now on (UDP; no-op on streams)."""
        ...

    def close(self) -> None: ...


_KINDS = {"udpin": "udpin", "udp": "udpin", "udpout": "udpout", "tcp": "tcp", "serial": "serial"}
_FORMS = "udpin:HOST:PORT, udpout:HOST:PORT, tcp:HOST:PORT or serial:DEVICE[:BAUD]"


def _port(text: str, endpoint: str) -> int:
    if not text.isdigit() or not 1 <= int(text) <= 65535:
        raise InputError(f"{endpoint}: port must be a number in 1..65535, got {text!r}")
    return int(text)


def parse_endpoint(text: str) -> Endpoint:
    """Parse an endpoint string (see the module doc); InputError names it when malformed."""
    kind, sep, rest = text.partition(":")
    if not sep or kind not in _KINDS or not rest:
        raise InputError(f"{text}: not an endpoint (expected {_FORMS})")
    kind = _KINDS[kind]
    if rest.startswith("//"):
        raise InputError(f"{text}: write {kind}:HOST:PORT without '//' (pymavlink style)")
    if kind == "serial":
        device, sep, baud_text = rest.rpartition(":")
        if not sep or not baud_text.isdigit():
            device, baud_text = rest, str(DEFAULT_BAUD)
        if not device:
            raise InputError(f"{text}: serial endpoint needs a device, e.g. serial:/dev/ttyACM0:921600")
        baud = int(baud_text)
        if baud <= 0:
            raise InputError(f"{text}: baud rate must be > 0, got {baud}")
        return Endpoint("serial", text, device=device, baud=baud)
    host, sep, port_text = rest.rpartition(":")
    if not sep:
        host, port_text = "", rest
    host = host.strip("[]") or DEFAULT_HOST
    port = _port(port_text, text)
    return Endpoint(kind, text, host=host, port=port)


def _is_loopback(host: str) -> bool:
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return host == "localhost"


def _readable(fileobj: object, timeout_s: float) -> bool:
    ready, _, _ = select.select([fileobj], [], [], max(0.0, timeout_s))
    return bool(ready)


class UdpLink:
    """UDP in either direction: ``udpin`` binds and answers the last sender until
    :meth:`pin`, ``udpout`` sends to a fixed address and receives on its own socket
    from that address only."""

    datagram = True

    def __init__(self, endpoint: Endpoint) -> None:
        self.endpoint = endpoint
        self.foreign_datagrams = 0
        self.foreign_senders: dict[str, int] = {}
        """``ip:port`` -> datagrams dropped from that address."""
        self._last_addr: tuple | None = None
        self._pinned = endpoint.kind == "udpout"
        family = socket.AF_INET6 if ":" in endpoint.host else socket.AF_INET
        self._sock = socket.socket(family, socket.SOCK_DGRAM)
        try:
            if endpoint.kind == "udpin":
                self._sock.bind((endpoint.host, endpoint.port))
                self._peer: tuple | None = None
            else:
                addr = socket.getaddrinfo(endpoint.host, endpoint.port, family, socket.SOCK_DGRAM)[0][4]
                self._sock.bind((endpoint.host if _is_loopback(endpoint.host) else "", 0))
                self._peer = addr
        except socket.gaierror as exc:
            self._sock.close()
            raise InputError(f"{endpoint.text}: cannot resolve host {endpoint.host!r}: {exc.strerror or exc}") from None
        except OSError as exc:
            self._sock.close()
            raise LinkError(f"{endpoint.text}: cannot open UDP socket: {exc.strerror or exc}") from None
        self._sock.setblocking(False)

    @property
    def local_address(self) -> tuple:
        """The socket's own (host, port)."""
        return self._sock.getsockname()

    def send(self, data: bytes) -> bool:
        if self._peer is None:
            return False
        try:
            self._sock.sendto(data, self._peer)
        except OSError as exc:
            log.debug("%s: send failed: %s", self.endpoint.text, exc)
            return False
        return True

    @property
    def peer(self) -> tuple | None:
        """The address replies go to (None until a udpin link heard anyone)."""
        return self._peer

    def pin(self) -> None:
        if self.endpoint.kind == "udpin" and not self._pinned and self._last_addr is not None:
            self._peer = self._last_addr
            self._pinned = True
            log.info("%s: autopilot at %s:%d; datagrams from other addresses are dropped", self.endpoint.text,
                     *self._peer[:2])

    def recv(self, timeout_s: float) -> bytes | None:
        try:
            data, addr = self._sock.recvfrom(_MAX_DATAGRAM)
        except BlockingIOError:
            if timeout_s <= 0.0 or not _readable(self._sock, timeout_s):
                return None
            try:
                data, addr = self._sock.recvfrom(_MAX_DATAGRAM)
            except (BlockingIOError, ConnectionRefusedError):
                return None
        except ConnectionRefusedError:
            return None
        except OSError as exc:
            raise LinkError(f"{self.endpoint.text}: receive failed: {exc.strerror or exc}") from None
        if self._pinned:
            if self._peer is None or addr[:2] != self._peer[:2]:
                self._foreign(addr)
                return None
        else:
            self._peer = self._last_addr = addr
        return data

    def _foreign(self, addr: tuple) -> None:
        self.foreign_datagrams += 1
        key = f"{addr[0]}:{addr[1]}"
        n = self.foreign_senders.get(key, 0)
        if n == 0:
            log.warning("%s: datagram from %s dropped: the autopilot is at %s:%d", self.endpoint.text, key,
                        *self._peer[:2])
        if len(self.foreign_senders) < 64 or key in self.foreign_senders:
            self.foreign_senders[key] = n + 1

    def close(self) -> None:
        self._sock.close()


class TcpLink:
    """TCP client."""

    datagram = False
    foreign_datagrams = 0

    def pin(self) -> None:
        """One peer by nature."""

    def __init__(self, endpoint: Endpoint, connect_timeout_s: float = 5.0) -> None:
        self.endpoint = endpoint
        try:
            self._sock = socket.create_connection((endpoint.host, endpoint.port), timeout=connect_timeout_s)
        except socket.gaierror as exc:
            raise InputError(f"{endpoint.text}: cannot resolve host {endpoint.host!r}: {exc.strerror or exc}") from None
        except OSError as exc:
            raise LinkError(f"{endpoint.text}: cannot connect: {exc.strerror or exc}") from None
        self._sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self._sock.settimeout(1.0)  # bounds a blocked send; receives wait in select()

    def send(self, data: bytes) -> bool:
        try:
            self._sock.sendall(data)
        except OSError as exc:
            log.debug("%s: send failed: %s", self.endpoint.text, exc)
            return False
        return True

    def recv(self, timeout_s: float) -> bytes | None:
        if not _readable(self._sock, timeout_s):
            return None
        try:
            data = self._sock.recv(_MAX_DATAGRAM)
        except OSError as exc:
            raise LinkError(f"{self.endpoint.text}: receive failed: {exc.strerror or exc}") from None
        if not data:
            raise LinkError(f"{self.endpoint.text}: connection closed by the autopilot")
        return data

    def close(self) -> None:
        self._sock.close()


class SerialLink:
    """Serial port through pyserial (POSIX: waits with select on its descriptor)."""

    datagram = False
    foreign_datagrams = 0

    def pin(self) -> None:
        """One peer by nature."""

    def __init__(self, endpoint: Endpoint) -> None:
        try:
            import serial  # pyserial; imported here so that UDP-only use does not need it
        except ImportError:
            raise LinkError(f"{endpoint.text}: serial endpoints need the pyserial package "
                            "(pip install pyserial)") from None

        self.endpoint = endpoint
        self._error = serial.SerialException
        try:
            self._port = serial.Serial(port=endpoint.device, baudrate=endpoint.baud, timeout=0, write_timeout=1.0)
        except (serial.SerialException, ValueError, OSError) as exc:
            raise LinkError(f"{endpoint.text}: cannot open serial port: {exc}") from None

    def send(self, data: bytes) -> bool:
        try:
            self._port.write(data)
        except (self._error, OSError) as exc:
            log.debug("%s: send failed: %s", self.endpoint.text, exc)
            return False
        return True

    def recv(self, timeout_s: float) -> bytes | None:
        try:
            if not _readable(self._port, timeout_s):
                return None
            return self._port.read(self._port.in_waiting or 1) or None
        except (self._error, OSError) as exc:
            raise LinkError(f"{self.endpoint.text}: serial port failed: {exc}") from None

    def close(self) -> None:
        self._port.close()


def open_link(endpoint: str | Endpoint) -> Link:
    """Open the transport an endpoint string names. InputError if malformed or its host
    cannot be resolved, LinkError if it cannot open."""
    ep = parse_endpoint(endpoint) if isinstance(endpoint, str) else endpoint
    if ep.kind in ("udpin", "udpout"):
        return UdpLink(ep)
    if ep.kind == "tcp":
        return TcpLink(ep)
    return SerialLink(ep)
