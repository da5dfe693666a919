"""Bad input to the companion's command line: missions outside their envelope, a mission file
that is not UTF-8, a host that does not resolve: exit 2 with the field or host named, nothing
flown."""

from __future__ import annotations

import re

import pytest

from companion import cli
from tests.sitl.fake_autopilot import free_port

pytestmark = pytest.mark.sitl

BASE = 'name = "m"\n[timing]\n{timing}\n[reference]\nz = [{{ kind = "step", value = {z} }}]\n{extra}'


def run(tmp_path, capsys, text: str | bytes, *extra_args: str) -> tuple[int, str]:
    path = tmp_path / "m.toml"
    if isinstance(text, bytes):
        path.write_bytes(text)
    else:
        path.write_text(text, encoding="utf-8")
    code = cli.main(["--connect", f"udpin:127.0.0.1:{free_port()}", "--mission", str(path), "--no-telemetry",
                     *extra_args])
    return code, capsys.readouterr().err


@pytest.mark.parametrize("timing, z, extra, message", [
    ("", "1e6", "", r"reference.z reaches 1e\+06 m, outside envelope.min_altitude_m/max_altitude_m \(-1..50 m\)"),
    ("control_rate_hz = 1e6", "1.0", "", r"timing.control_rate_hz = 1e\+06 is outside the envelope's 20..1000 Hz"),
    ("duration_s = 1e308", "1.0", "",
     r"timing.warmup_s \+ timing.duration_s = 1e\+308 s is longer than envelope.max_duration_s = 3600 s"),
    ("", "1.0", "ROLL", r"reference.roll reaches 1.2 rad, outside envelope.max_reference_angle_rad"),
    ("", "1.0", "[envelope]\nmax_tilt_rad = 2.0\n", r"envelope.max_tilt_rad must be below pi/2"),
    ("", "1.0", "[envelope]\nmax_speed = 2.0\n", r"envelope: unknown key\(s\) max_speed"),
    ("", "30.0", "[envelope]\nmax_altitude_m = 20.0\n", r"reference.z reaches 30 m"),
])
def test_missions_outside_the_envelope_are_refused_before_flying(tmp_path, capsys, timing, z, extra, message):
    text = BASE.format(timing=timing, z=z, extra="" if extra == "ROLL" else extra)
    if extra == "ROLL":
        text = text.replace("[reference]\n", '[reference]\nroll = [{ kind = "sine", amplitude = 1.2, frequency_hz = 0.5 }]\n')
    code, err = run(tmp_path, capsys, text)
    assert code == 2, err
    assert err.startswith("companion: ") and len(err.splitlines()) == 1
    assert re.search(message, err), err


def test_rate_option_outside_the_envelope_is_refused(tmp_path, capsys):
    code, err = run(tmp_path, capsys, BASE.format(timing="", z="1.0", extra=""), "--rate", "5000")
    assert code == 2 and "control_rate_hz = 5000 is outside the envelope" in err


def test_a_cpu_this_process_may_not_use_is_refused(tmp_path, capsys):
    code, err = run(tmp_path, capsys, BASE.format(timing="", z="1.0", extra=""), "--cpu", "4096")
    assert code == 2 and err.startswith("companion: --cpu 4096: not one of this process's CPUs (0"), err


def test_a_mission_file_that_is_not_utf8_is_bad_input(tmp_path, capsys):
    code, err = run(tmp_path, capsys, b'name = "caf\xe9"\n')
    assert code == 2
    assert err.strip().endswith("mission file is not UTF-8 text (byte 0xe9 at offset 11)")
    assert "Traceback" not in err


@pytest.mark.parametrize("endpoint", ["udpout:no-such-host.invalid:14540", "tcp:no-such-host.invalid:5760",
                                      "udpin:no-such-host.invalid:14540"])
def test_an_unresolvable_host_is_bad_input(tmp_path, capsys, endpoint):
    path = tmp_path / "m.toml"
    path.write_text(BASE.format(timing="", z="1.0", extra=""), encoding="utf-8")
    code = cli.main(["--connect", endpoint, "--mission", str(path), "--no-telemetry"])
    err = capsys.readouterr().err
    assert code == 2, err
    assert f"companion: {endpoint}: cannot resolve host 'no-such-host.invalid'" in err
