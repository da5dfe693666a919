"""A real lockstep flight for the dashboard tests: ``sitl-plant --clock lockstep`` and ``companion``
as processes on loopback, publishing to the Zenoh endpoints given."""

from __future__ import annotations

import socket
import subprocess
import sys
from pathlib import Path

import tomli_w

from mission.processes import ProcessGroup, free_port
from mission.scenario import from_mapping
from mission.sitl import plant_command


def scenario(duration_s: float):
    """A hover at 1.5 m with a roll sine, ``duration_s`` of mission after a 0.5 s warm-up."""
    return from_mapping({"name": "dash-hover", "timing": {"warmup_s": 0.5, "duration_s": duration_s},
                         "reference": {"z": [{"kind": "step", "at_s": 0.0, "value": 1.5}],
                                       "roll": [{"kind": "sine", "at_s": 0.5, "amplitude": 0.1,
                                                 "frequency_hz": 0.5}]}}, "<dash-hover>")


def start_vehicle(group: ProcessGroup, run_dir: Path, sysid: int, zenoh_connect: str, duration_s: float) -> Path:
    """Start vehicle ``sysid`` (plant then companion) in ``group``; returns the companion's trace file
    (its step samples as JSON lines, written as it flies)."""
    s = scenario(duration_s)
    run_dir.mkdir(parents=True, exist_ok=True)
    mission_path = run_dir / f"mission{sysid}.toml"
    mission_path.write_text(tomli_w.dumps(s.companion_doc), encoding="utf-8")
    trace = run_dir / f"trace{sysid}.jsonl"
    api = free_port(socket.SOCK_DGRAM)
    z = ["--zenoh-connect", zenoh_connect]
    # The plant first (on a loaded machine it may take longer to start than the companion waits for
    # a HEARTBEAT); in lockstep its clock waits for the companion's answers.
    group.start(f"plant{sysid}", plant_command(s, api, "ideal", z) + ["--sysid", str(sysid)])
    group.wait_for_log(f"plant{sysid}", "plant up:", 120.0)
    group.start(f"companion{sysid}", [sys.executable, "-m", "companion", "--connect", f"udpin:127.0.0.1:{api}",
                                      "--mission", str(mission_path), "--sysid", str(sysid), "--trace", str(trace), "-v",
                                      *z], expect_exit=True, stop_first=True, stop_grace_s=10.0)
    return trace


def start_dashboard(zport: int, ws_port: int, web_port: int, cwd: Path) -> subprocess.Popen:
    """``mission dashboard`` listening for Zenoh on ``zport`` (TCP, loopback), its Foxglove front on
    ``ws_port`` and its page on ``web_port``, returned once it has subscribed (Zenoh is up); the
    caller stops it."""
    dash = subprocess.Popen([sys.executable, "-m", "mission", "dashboard", "--port", str(ws_port), "--web-port",
                             str(web_port), "--zenoh-listen", f"tcp/127.0.0.1:{zport}"], cwd=cwd,
                            stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    assert dash.stdout is not None
    for line in dash.stdout:
        if line.startswith("PNG snapshots"):  # subscribed: Zenoh is up
            break
    return dash
