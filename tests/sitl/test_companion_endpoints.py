"""Every endpoint kind carries a whole mission; endpoints that cannot open say which and why."""

from __future__ import annotations

import socket

import pytest

from mavwire.errors import LinkError
from mavwire.link import open_link
from tests.sitl.fake_autopilot import PX4_LAND, free_port

pytestmark = pytest.mark.sitl


@pytest.mark.parametrize("transport, kind", [("udpout", "udpin:"), ("udpin", "udpout:"), ("tcp", "tcp:"),
                                             ("pty", "serial:")])
def test_a_mission_flies_over_each_endpoint_kind(fake_autopilot, mission_file, companion, transport, kind):
    fake = fake_autopilot("px4", transport=transport)
    assert fake.companion_endpoint.startswith(kind)
    report = companion(mission_file(0.2), fake).result()
    assert report.steps == 50 and report.bad_frames == 0
    assert fake.companion_ids == (1, 191)
    assert fake.mode_history[-1][1] == PX4_LAND and not fake.armed


def test_endpoints_that_cannot_open_name_themselves():
    port = free_port()
    with pytest.raises(LinkError, match=rf"^tcp:127.0.0.1:{port}: cannot connect"):
        open_link(f"tcp:127.0.0.1:{port}")
    with pytest.raises(LinkError, match=r"^serial:/dev/nonexistent-tty:57600: cannot open serial port"):
        open_link("serial:/dev/nonexistent-tty:57600")
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as busy:
        busy.bind(("127.0.0.1", 0))
        taken = busy.getsockname()[1]
        with pytest.raises(LinkError, match=rf"^udpin:127.0.0.1:{taken}: cannot open UDP socket"):
            open_link(f"udpin:127.0.0.1:{taken}")


def test_udpin_answers_the_last_sender_and_binds_loopback_by_default():
    link = open_link(f"udpin::{free_port()}")
    try:
        host, port = link.local_address
        assert host == "127.0.0.1"
        assert not link.send(b"x"), "nobody has talked to a udpin link yet"
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as peer:
            peer.bind(("127.0.0.1", 0))
            peer.settimeout(2.0)
            peer.sendto(b"hello", ("127.0.0.1", port))
            assert link.recv(2.0) == b"hello"
            assert link.send(b"back")
            assert peer.recv(100) == b"back"
        assert link.recv(0.0) is None
    finally:
        link.close()
