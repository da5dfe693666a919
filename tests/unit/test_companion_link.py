"""Endpoint strings: every accepted form, and clear errors naming the bad ones."""

import pytest

from mavwire.errors import WireInputError
from mavwire.link import DEFAULT_BAUD, parse_endpoint


@pytest.mark.parametrize("text, kind, host, port", [
    ("udpin:127.0.0.1:14540", "udpin", "127.0.0.1", 14540),
    ("udpin:0.0.0.0:14540", "udpin", "0.0.0.0", 14540),
    ("udpin::14540", "udpin", "127.0.0.1", 14540),
    ("udpin:14540", "udpin", "127.0.0.1", 14540),
    ("udp:127.0.0.1:14550", "udpin", "127.0.0.1", 14550),
    ("udpout:10.0.0.2:14555", "udpout", "10.0.0.2", 14555),
    ("udpout:[::1]:14555", "udpout", "::1", 14555),
    ("tcp:localhost:5760", "tcp", "localhost", 5760),
    ("tcp:5760", "tcp", "127.0.0.1", 5760),
])
def test_network_endpoints(text, kind, host, port):
    ep = parse_endpoint(text)
    assert (ep.kind, ep.host, ep.port, ep.text) == (kind, host, port, text)


def test_serial_endpoints_with_and_without_baud():
    ep = parse_endpoint("serial:/dev/ttyACM0:921600")
    assert (ep.kind, ep.device, ep.baud) == ("serial", "/dev/ttyACM0", 921600)
    ep = parse_endpoint("serial:/dev/ttyUSB1")
    assert (ep.device, ep.baud) == ("/dev/ttyUSB1", DEFAULT_BAUD)


@pytest.mark.parametrize("text, message", [
    ("14540", r"^14540: not an endpoint \(expected udpin:HOST:PORT"),
    ("udp-in:1.2.3.4:5", r"^udp-in:1.2.3.4:5: not an endpoint"),
    ("udpin:", r"^udpin:: not an endpoint"),
    ("udpin:127.0.0.1:port", r"^udpin:127.0.0.1:port: port must be a number in 1..65535, got 'port'"),
    ("tcp:127.0.0.1:0", r"port must be a number in 1..65535, got '0'"),
    ("udpin://127.0.0.1:14540", r"write udpin:HOST:PORT without '//'"),
    ("serial::57600", r"^serial::57600: serial endpoint needs a device"),
])
def test_malformed_endpoints_are_named(text, message):
    with pytest.raises(WireInputError, match=message):
        parse_endpoint(text)
