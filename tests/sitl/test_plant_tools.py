"""Outside tools fly and watch sitl-plant as they would PX4 SITL: MAVSDK on the API link, MAVProxy on the GCS link."""

from __future__ import annotations

import importlib.util
import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

from mavtest.link import free_udp_port, mavlink

pytestmark = pytest.mark.sitl
HERE = Path(__file__).parent
# Installed beside this interpreter even when its virtualenv is not activated (as in CI).
MAVPROXY = shutil.which("mavproxy.py", path=os.pathsep.join([str(Path(sys.executable).parent),
                                                             os.environ.get("PATH", "")]))


@pytest.mark.skipif(importlib.util.find_spec("mavsdk") is None, reason="the mavsdk package is not installed")
def test_mavsdk_discovers_reads_telemetry_arms_and_climbs_in_offboard(sitl_plant_factory):
    port = free_udp_port()
    with sitl_plant_factory(api_port=port, clock="realtime") as plant:
        run = subprocess.run(
            [sys.executable, str(HERE / "mavsdk_offboard_climb.py"), "--url", f"udpin://127.0.0.1:{port}",
             "--climb-m", "1.0", "--timeout", "30"],
            capture_output=True, text=True, timeout=120)
        assert run.returncode == 0, run.stderr[-2000:]
        seen = json.loads(run.stdout.strip().splitlines()[-1])
        assert seen["armed"] is True
        assert seen["mode_before"] in ("3", "FlightMode.HOLD", "HOLD")  # MAVSDK decodes PX4 Hold
        assert seen["mode"] in ("7", "FlightMode.OFFBOARD", "OFFBOARD")
        assert seen["start_down_m"] - seen["top_down_m"] >= 1.0
        assert abs(seen["roll_deg"]) < 3.0  # level, within the px4 profile's attitude-estimate error (~0.9 deg std)
        plant.stop()
        assert "Armed by external command" in plant.log()


@pytest.mark.skipif(MAVPROXY is None, reason="MAVProxy (mavproxy.py) is not installed")
def test_mavproxy_on_the_gcs_link_sees_the_vehicle_its_mode_and_arming(sitl_plant_factory, tmp_path):
    port = free_udp_port()
    mavproxy = subprocess.Popen(
        [MAVPROXY, "--master", f"udpin:127.0.0.1:{port}", "--daemon", "--non-interactive",
         "--state-basedir", str(tmp_path)],
        cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    out: list[str] = []

    def wait_for(text: str, timeout: float = 30.0) -> None:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            line = mavproxy.stdout.readline()
            if not line:
                break
            out.append(line)
            if text in line:
                return
        raise AssertionError(f"MAVProxy never printed {text!r}; it printed: {''.join(out)[-1500:]}")

    try:
        with sitl_plant_factory(gcs_port=port, clock="realtime") as plant:
            wait_for("online system 1")
            wait_for("Mode LOITER")  # MAVProxy's name for PX4's Hold
            assert plant.api.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == 0
            wait_for("ARMED")
            assert plant.api.command(mavlink.MAV_CMD_NAV_LAND).result == 0
            wait_for("Mode LAND")
    finally:
        mavproxy.terminate()
        try:
            mavproxy.wait(timeout=10)
        except subprocess.TimeoutExpired:
            mavproxy.kill()
            mavproxy.wait()
        mavproxy.stdout.close()
    assert (tmp_path / "mav.tlog").exists()
