"""A subscriber killed mid-flight, another started late: the publisher goes on, the gap is reported."""

from __future__ import annotations

import json

import pytest

from tests.sitl.test_zenoh_flight import MISSION, PREFLIGHT_STEPS, free_port, procs, publisher_args, tcp, zenoh_args

__all__ = ["procs"]  # the fixture, shared with the flight tests


@pytest.mark.sitl
def test_killed_and_late_subscribers_leave_the_publisher_alone_and_report_the_gap(procs, tmp_path):
    tel, plant = free_port(), free_port()
    sub_eps = [tcp(tel), tcp(plant)]
    pub_out, late_out = tmp_path / "pub.json", tmp_path / "late.json"
    # 30 s: the first subscriber is killed at 12 s; the late one has 18 s of flight to start up in.
    pub = procs(publisher_args(250.0, pub_out, tel_listen=[tcp(tel)], plant_listen=[tcp(plant)],
                               plant_connect=[tcp(tel)], wait="analyze", progress=500, seconds=30.0), "publisher")
    first = procs(MISSION + ["analyze", "--timeout", "80"] + zenoh_args(sub_eps), "first analyze")
    pub.wait_line(r"^seq 3009$", 60)
    first.p.kill()  # SIGKILL: no goodbye on the link
    first.p.wait(5)
    late = procs(MISSION + ["analyze", "--out", str(late_out), "--until-mission-end", "--timeout", "80"]
                 + zenoh_args(sub_eps), "late analyze")
    pub.finish(80)
    late.finish(30)

    doc = json.loads(pub_out.read_text())
    n = doc["steps"]
    assert doc["stats"]["published"] == n and doc["stats"]["dropped"] == 0
    assert doc["step_call_us"]["p99"] < 100.0, doc["step_call_us"]  # step() only queues

    rep = json.loads(late_out.read_text())
    gaps = rep["gaps"]["step"]
    first_seq = gaps["first_seq"]
    assert first_seq > 3009 and gaps["late_start"]
    assert gaps["missing_ranges"] == [[0, first_seq - 1]] and gaps["missing"] == first_seq
    assert gaps["last_seq"] == n - 1 and gaps["received"] == n - first_seq
    # The events it missed came from the companion's history: it knows the run's window.
    assert rep["gaps"]["event"]["missing"] == 0 and rep["samples"]["event"] == 2
    (run,) = rep["runs"]
    assert run["scenario"] == "paper-roll-step" and run["window"]["start_s"] == 8.0
    window_first_seq = PREFLIGHT_STEPS + 8 * 250
    expected_in_window = n - PREFLIGHT_STEPS - 8 * 250
    assert not run["window"]["complete"]
    assert run["window"]["samples"] == expected_in_window - max(0, first_seq - window_first_seq)
    assert run["metrics_estimate"] is not None
