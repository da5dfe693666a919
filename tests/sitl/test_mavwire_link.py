"""The shared UDP link on loopback: whom a ``udpout`` link hears, as the companion and the plant use it."""

from __future__ import annotations

import socket
import time

import pytest

from mavwire.link import UdpLink, parse_endpoint

pytestmark = pytest.mark.sitl


def _client() -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    s.settimeout(2.0)
    return s


@pytest.mark.parametrize("drop_foreign", [True, False])
def test_a_udpout_link_hears_only_its_peer_unless_told_otherwise(drop_foreign):
    peer, other = _client(), _client()
    link = UdpLink(parse_endpoint(f"udpout:127.0.0.1:{peer.getsockname()[1]}"), drop_foreign=drop_foreign)
    try:
        assert link.send(b"hello")
        assert peer.recvfrom(100)[0] == b"hello"
        addr = link.local_address
        other.sendto(b"foreign", addr)
        peer.sendto(b"peer", addr)
        got: list[bytes] = []
        deadline = time.monotonic() + 5.0
        while len(got) + link.foreign_datagrams < 2 and time.monotonic() < deadline:
            data = link.recv(0.5)
            if data is not None:
                got.append(data)
        assert got == ([b"peer"] if drop_foreign else [b"foreign", b"peer"])
        assert link.foreign_datagrams == (1 if drop_foreign else 0)
    finally:
        link.close()
        peer.close()
        other.close()
