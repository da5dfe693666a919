"""The companion's wait for the autopilot's first HEARTBEAT is set on its command line (the
mission runner gives a plant slow to start under load as long as its other start-ups)."""

from __future__ import annotations

import time

import pytest

from companion import cli
from tests.sitl.fake_autopilot import free_port

pytestmark = pytest.mark.sitl


@pytest.mark.parametrize("wait_s", [0.3, 1.2])
def test_heartbeat_timeout_option_sets_how_long_the_companion_waits(tmp_path, capsys, wait_s):
    path = tmp_path / "m.toml"
    path.write_text('name = "m"\n[reference]\nz = [{ kind = "step", value = 1.0 }]\n', encoding="utf-8")
    endpoint = f"udpin:127.0.0.1:{free_port()}"
    t0 = time.monotonic()
    code = cli.main(["--connect", endpoint, "--mission", str(path), "--no-telemetry",
                     "--heartbeat-timeout", str(wait_s)])
    waited = time.monotonic() - t0
    err = capsys.readouterr().err
    assert code != 0
    assert f"no autopilot HEARTBEAT on {endpoint} within {wait_s:g} s" in err
    assert waited >= wait_s


def test_heartbeat_timeout_must_be_a_positive_time(tmp_path, capsys):
    with pytest.raises(SystemExit) as exc:
        cli.main(["--mission", str(tmp_path / "m.toml"), "--heartbeat-timeout", "-1"])
    assert exc.value.code == 2
    assert "--heartbeat-timeout" in capsys.readouterr().err
