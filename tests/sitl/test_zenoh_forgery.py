"""Another session on the machine publishing on ``uav/**``, or values no flight has: the subscriber
processes refuse them and go on."""

from __future__ import annotations

import json
import signal
import subprocess
import time

import pytest
import zenoh

from companion import telemetry as tm
from mavwire import schema
from mavwire import zenoh_session as zs
from tests.sitl.test_zenoh_flight import MISSION, ROOT, free_port, procs, read_mcap_steps, tcp, zenoh_args
from tests.sitl.test_zenoh_tls import _flight_samples

__all__ = ["procs"]

pytestmark = pytest.mark.sitl


def test_a_forged_run_and_a_forged_mission_end_neither_stop_nor_enter_analysis_and_recording(procs, closing, tmp_path):
    tel_port, ana_port, rec_port = free_port(), free_port(), free_port()
    tel = closing(tm.ZenohTelemetry(1, listen=[tcp(tel_port)]))
    out, mcap = tmp_path / "analysis.json", tmp_path / "flight.mcap"
    ana = procs(MISSION + ["analyze", "--until-mission-end", "--out", str(out), "--timeout", "90"]
                + zenoh_args([tcp(tel_port)], [tcp(ana_port)]), "analyze")
    rec = procs(MISSION + ["record", "--until-mission-end", "--out", str(mcap), "--timeout", "90"]
                + zenoh_args([tcp(tel_port)], [tcp(rec_port)]), "record")
    ana.wait_line(r"^analyzing uav/1", 30)
    rec.wait_line(r"^recording", 30)
    deadline = time.monotonic() + 30
    while not all(any(f"/{r}/" in k for k in tel.monitors(0.5)) for r in ("analyze", "record")):
        assert time.monotonic() < deadline, "subscribers did not appear"
    # The forger reaches both subscribers directly, as any local process can.
    forger = closing(zs.open_session(zs.session_config([tcp(ana_port), tcp(rec_port)])))
    n, forged_n = 400, 0
    tel.event("mission_start", 1000, scenario="real", controller="itsmc3", warmup_s=0.4, duration_s=0.8,
              control_rate_hz=250.0)
    for k, sample in enumerate(_flight_samples(n)):
        tel.step(sample)
        if k == 150:  # mid-flight: a whole forged run, then its end
            time.sleep(0.2)
            pub = forger.declare_publisher(schema.step_key(1))
            forger.put(schema.event_key(1), json.dumps({"seq": 0, "t_boot_ms": 90_000, "kind": "mission_start",
                                                    "detail": "", "scenario": "forged", "controller": "x",
                                                    "warmup_s": 0.0, "duration_s": 0.2, "control_rate_hz": 250.0}))
            for j, fake in enumerate(_flight_samples(60)):
                fake.update(t_boot_ms=90_000 + 4 * j)
                pub.put(json.dumps(fake), source_info=zenoh.SourceInfo(pub.id, j))  # names itself: still another
                forged_n += 1
            forger.put(schema.event_key(1), json.dumps({"seq": 1, "t_boot_ms": 90_240, "kind": "mission_end",
                                                    "detail": "", "last_step_seq": 59}))
            time.sleep(1.0)  # what used to end both subscribers has arrived
            assert ana.p.poll() is None and rec.p.poll() is None
        time.sleep(0.002)
    tel.event("mission_end", 1000 + 4 * n, last_step_seq=n - 1)
    assert ana.finish(60) == 0 and rec.finish(60) == 0
    doc = json.loads(out.read_text())
    (run,) = doc["runs"]
    assert run["scenario"] == "real" and run["window"]["complete"]
    assert doc["samples"] == {"step": n, "event": 2, "truth": 0}
    assert doc["refused"]["foreign_publisher"] == forged_n + 2
    seqs, counts, _ = read_mcap_steps(mcap)
    assert seqs == list(range(n)) and counts["/uav/1/companion/event"] == 2
    assert any(f"{forged_n + 2} foreign_publisher" in line for line in rec.lines)


def test_huge_values_leave_the_dashboards_snapshots_working(procs, closing, tmp_path):
    tel_port, dash_zenoh, ws_port, web_port = free_port(), free_port(), free_port(), free_port()
    tel = closing(tm.ZenohTelemetry(1, listen=[tcp(tel_port)]))
    dash = procs(MISSION + ["dashboard", "--port", str(ws_port), "--web-port", str(web_port)]
                 + zenoh_args([tcp(tel_port)], [tcp(dash_zenoh)]), "dashboard")
    dash.wait_line(r"^Foxglove WebSocket server on ws://127\.0\.0\.1:\d+$", 20)
    deadline = time.monotonic() + 30
    while not any("/dashboard/" in k for k in tel.monitors(0.5)):
        assert time.monotonic() < deadline, "the dashboard did not appear"
    for k, sample in enumerate(_flight_samples(200)):
        if k in (50, 51):
            sample["state"]["z_m"] = 1e308 if k == 50 else -1e308
        tel.step(sample)
        time.sleep(0.001)
    for i in range(2):  # the snapshot thread is still there for the second one
        out = tmp_path / f"snap{i}.png"
        snap = subprocess.run(MISSION + ["snapshot", "--out", str(out), "--timeout", "15"]
                              + zenoh_args([tcp(dash_zenoh)]), cwd=ROOT, capture_output=True, text=True, timeout=60)
        assert snap.returncode == 0, snap.stderr
        assert out.read_bytes().startswith(b"\x89PNG")
    dash.p.send_signal(signal.SIGTERM)
    dash.finish(20)
    assert any("refused 2 out_of_range" in line for line in dash.lines)
