"""A Zenoh port already taken is a clear error, never telemetry silently off."""

from __future__ import annotations

import socket

import pytest

from companion import cli
from companion import telemetry as tm

pytestmark = pytest.mark.sitl


@pytest.fixture
def taken_port():
    """A loopback TCP port some other process listens on."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        yield s.getsockname()[1]


def test_the_companion_does_not_fly_without_telemetry_when_its_default_port_is_taken(taken_port, monkeypatch,
                                                                                     tmp_path, capsys):
    monkeypatch.setattr(tm, "COMPANION_ENDPOINT", f"tcp/127.0.0.1:{taken_port}")  # the default, taken
    mission = tmp_path / "m.toml"
    mission.write_text('name = "short"\n[timing]\nwarmup_s = 0.0\nduration_s = 0.3\n'
                       '[reference]\nz = [{ kind = "step", at_s = 0.0, value = 1.0 }]\n', encoding="utf-8")
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as udp:
        udp.bind(("127.0.0.1", 0))
        free_udp = udp.getsockname()[1]
    rc = cli.main(["--connect", f"udpin:127.0.0.1:{free_udp}", "--mission", str(mission)])
    err = capsys.readouterr().err
    assert rc == cli.EXIT_INPUT
    assert f"tcp/127.0.0.1:{taken_port}" in err and "in use" in err and "--no-telemetry" in err
    assert "\n" not in err.strip()  # one line, no traceback


def test_subscribers_and_the_plant_name_the_taken_port(taken_port, capsys):
    from mission import cli as mission_cli
    from sitl_plant.telemetry import PlantTelemetry
    from tests.sitl.test_zenoh_flight import free_port

    rc = mission_cli.main(["dashboard", "--port", str(free_port()), "--web-port", str(free_port()),
                           "--zenoh-listen", f"tcp/127.0.0.1:{taken_port}", "--timeout", "5"])
    err = capsys.readouterr().err
    assert rc == 2 and f"tcp/127.0.0.1:{taken_port}" in err and "in use" in err
    with pytest.raises(RuntimeError, match=rf"tcp/127\.0\.0\.1:{taken_port}.*in use"):
        PlantTelemetry(1, listen=[f"tcp/127.0.0.1:{taken_port}"])
