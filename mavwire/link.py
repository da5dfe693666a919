"""MAVLink transports, chosen by a pymavlink-style endpoint string (runtime layer).

=============================  ================================================
``udpin:HOST:PORT``            bind HOST:PORT, answer the last sender (the companion
                               listens where PX4 SITL sends its API link,
                               127.0.0.1:14540)
``udpout:HOST:PORT``           send to HOST:PORT from an ephemeral local port on
                               the same interface, receive replies on that socket
                               (PX4 SITL's "-o" links: the API link to 14540, the
                               GCS link to 14550)
``tcp:HOST:PORT``              TCP client
``serial:DEVICE[:BAUD]``       serial port (pyserial), BAUD default 921600
=============================  ================================================

``udp:`` is accepted as pymavlink's alias of ``udpin:``. Where HOST is omitted
(``udpin:14540`` or ``udpin::14540``) it is 127.0.0.1: the defaults bind loopback
only, other interfaces only when named.

Every transport has the same tiny interface (:class:`Link`): ``send(bytes)``,
``recv(timeout_s)`` returning the bytes that arrived (a datagram, or whatever a
stream had) or None on timeout, ``pin()`` and ``close()``. The only module of the
companion and the plant that opens MAVLink sockets or devices.

One peer per UDP link (``drop_foreign``, the companion's choice): ``udpout`` talks
to its address only; ``udpin`` answers whoever sent last only until the session
found its autopilot, then :meth:`UdpLink.pin` fixes the address (ip, port) the
autopilot's HEARTBEAT came from. From then on (``udpout``: from the start)
datagrams from any other address are dropped unread and counted in
``foreign_datagrams``: no other local process can re-target the replies or speak
for the autopilot. TCP and serial links have one peer by nature. Without
``drop_foreign`` (the emulated autopilot, which answers any client as PX4 does) a
``udpin`` link answers the last sender and a ``udpout`` link hears anyone.
"""

from __future__ import annotations

import ipaddress
import logging
import select
import socket
from dataclasses import dataclass
from typing import Protocol

from mavwire.errors import LinkError, WireInputError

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

    def __str__(self) -> str:
        return self.text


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
_UDP_FORMS = "udpin:HOST:PORT or udpout:HOST:PORT"


def _port(text: str, endpoint: str) -> int:
    if not text.isdigit() or not 1 <= int(text) <= 65535:
        raise WireInputError(f"{endpoint}: port must be a number in 1..65535, got {text!r}")
    return int(text)


def parse_endpoint(text: str, udp_only: bool = False) -> Endpoint:
    """Parse an endpoint string (see the module doc); WireInputError names it when malformed.
    ``udp_only``: ``tcp:`` and ``serial:`` are refused too."""
    kind, sep, rest = text.partition(":")
    if not sep or kind not in _KINDS or not rest:
        raise WireInputError(f"{text}: not an endpoint (expected {_UDP_FORMS if udp_only else _FORMS})")
    kind = _KINDS[kind]
    if udp_only and kind not in ("udpin", "udpout"):
        raise WireInputError(f"{text}: not a UDP endpoint (expected {_UDP_FORMS})")
    if rest.startswith("//"):
        raise WireInputError(f"{text}: write {kind}:HOST:PORT without '//' (pymavlink style)")
    if kind == "serial":
        device, sep, baud_text = rest.rpartition(":")
        if not sep or not baud_text.isdigit():
            device, baud_text = rest, str(DEFAULT_BAUD)
        if not device:
            raise WireInputError(f"{text}: serial endpoint needs a device, e.g. serial:/dev/ttyACM0:921600")
        baud = int(baud_text)
        if baud <= 0:
            raise WireInputError(f"{text}: baud rate must be > 0, got {baud}")
        return Endpoint("serial", text, device=device, baud=baud)
    host, sep, port_text = rest.rpartition(":")
    if not sep:
        host, port_text = "", rest
    host = host.strip("[]") or DEFAULT_HOST
    port = _port(port_text, text)
    return Endpoint(kind, text, host=host, port=port)


class _HasFileno(Protocol):
    def fileno(self) -> int: ...


def _readable(fileobj: _HasFileno, timeout_s: float) -> bool:
    ready, _, _ = select.select([fileobj], [], [], max(0.0, timeout_s))
    return bool(ready)


def _bind_host(host: str) -> str:
    """Where a ``udpout`` socket binds: the loopback interface for a loopback or unspecified
    host (0.0.0.0 is reached over loopback), else any."""
    try:
        addr = ipaddress.ip_address(host)
    except ValueError:
        return host if host == "localhost" else ""
    if addr.is_unspecified:
        return "::1" if addr.version == 6 else "127.0.0.1"
    return host if addr.is_loopback else ""


class UdpLink:
    """UDP in either direction: ``udpin`` binds and answers the last sender (until
    :meth:`pin`), ``udpout`` sends to a fixed address and receives on its own socket
    (from that address only, with ``drop_foreign``).

    ``buffer_bytes``: the socket's kernel receive and send buffers (None: the system's);
    ``reuse_addr``: a ``udpin`` socket binds with SO_REUSEADDR. Sends never block: one
    the kernel cannot take now is dropped and counted in :attr:`send_drops`.
    """

    datagram = True

    def __init__(self, endpoint: Endpoint, *, drop_foreign: bool = True, buffer_bytes: int | None = None,
                 reuse_addr: bool = False) -> None:
        if endpoint.kind not in ("udpin", "udpout"):
            raise WireInputError(f"{endpoint.text}: not a UDP endpoint (expected {_UDP_FORMS})")
        self.endpoint = endpoint
        self.drop_foreign = drop_foreign
        self.foreign_datagrams = 0
        self.foreign_senders: dict[str, int] = {}
        """``ip:port`` -> datagrams dropped from that address."""
        self.send_drops = 0
        """Datagrams the kernel did not take (buffer full, send error)."""
        self._last_addr: tuple | None = None
        self._pinned = endpoint.kind == "udpout"
        family = socket.AF_INET6 if ":" in endpoint.host else socket.AF_INET
        self.sock = socket.socket(family, socket.SOCK_DGRAM)
        try:
            if buffer_bytes is not None:
                self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, buffer_bytes)
                self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, buffer_bytes)
            if endpoint.kind == "udpin":
                if reuse_addr:
                    self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
                self.sock.bind((endpoint.host, endpoint.port))
                self._peer: tuple | None = None
            else:
                addr = socket.getaddrinfo(endpoint.host, endpoint.port, family, socket.SOCK_DGRAM)[0][4]
                self.sock.bind((_bind_host(endpoint.host), 0))
                self._peer = addr
        except socket.gaierror as exc:
            self.sock.close()
            raise WireInputError(f"{endpoint.text}: cannot resolve host {endpoint.host!r}: "
                                 f"{exc.strerror or exc}") from None
        except OSError as exc:
            self.sock.close()
            raise LinkError(f"{endpoint.text}: cannot open UDP socket: {exc.strerror or exc}") from None
        self.sock.setblocking(False)

    def fileno(self) -> int:
        return self.sock.fileno()

    @property
    def local_address(self) -> tuple:
        """The socket's own (host, port)."""
        return self.sock.getsockname()

    def send(self, data: bytes) -> bool:
        """Send ``data`` to the peer; False if there is none yet, nobody listens (ICMP port
        unreachable: datagrams are fire and forget) or the kernel did not take it
        (counted in :attr:`send_drops`). Empty ``data`` sends nothing."""
        if self._peer is None:
            return False
        if not data:
            return True
        try:
            self.sock.sendto(data, self._peer)
        except ConnectionRefusedError:
            return False
        except OSError as exc:
            self.send_drops += 1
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
            data, addr = self.sock.recvfrom(_MAX_DATAGRAM)
        except BlockingIOError:
            if timeout_s <= 0.0 or not _readable(self.sock, timeout_s):
                return None
            try:
                data, addr = self.sock.recvfrom(_MAX_DATAGRAM)
            except (BlockingIOError, ConnectionRefusedError):
                return None
        except ConnectionRefusedError:
            return None
        except OSError as exc:
            raise LinkError(f"{self.endpoint.text}: receive failed: {exc.strerror or exc}") from None
        return data if self._admit(addr) else None

    def receive(self) -> list[bytes]:
        """Every datagram waiting on the socket, admitted as :meth:`recv` does (never blocks)."""
        out: list[bytes] = []
        while True:
            try:
                data, addr = self.sock.recvfrom(_MAX_DATAGRAM)
            except (BlockingIOError, InterruptedError):
                return out
            except ConnectionRefusedError:
                continue  # ICMP from an absent peer: nothing to read
            except OSError as exc:
                raise LinkError(f"{self.endpoint.text}: receive failed: {exc.strerror or exc}") from None
            if self._admit(addr):
                out.append(data)

    def _admit(self, addr: tuple) -> bool:
        """Whether a datagram from ``addr`` is read; the peer follows it on an unpinned udpin link."""
        if not self._pinned:
            self._peer = self._last_addr = addr
        elif self.drop_foreign and (self._peer is None or addr[:2] != self._peer[:2]):
            self._foreign(addr)
            return False
        return True

    def _foreign(self, addr: tuple) -> None:
        self.foreign_datagrams += 1
        key = f"{addr[0]}:{addr[1]}"
        n = self.foreign_senders.get(key, 0)
        if n == 0:
            assert self._peer is not None  # only pinned links drop datagrams, and a pinned link has its peer
            log.warning("%s: datagram from %s dropped: the autopilot is at %s:%d", self.endpoint.text, key,
                        *self._peer[:2])
        if len(self.foreign_senders) < 64 or key in self.foreign_senders:
            self.foreign_senders[key] = n + 1

    def close(self) -> None:
        self.sock.close()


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
            raise WireInputError(f"{endpoint.text}: cannot resolve host {endpoint.host!r}: "
                                 f"{exc.strerror or exc}") from None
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
    """Open the transport an endpoint string names. WireInputError if malformed or its host
    cannot be resolved, LinkError if it cannot open."""
    ep = parse_endpoint(endpoint) if isinstance(endpoint, str) else endpoint
    if ep.kind in ("udpin", "udpout"):
        return UdpLink(ep)
    if ep.kind == "tcp":
        return TcpLink(ep)
    return SerialLink(ep)
