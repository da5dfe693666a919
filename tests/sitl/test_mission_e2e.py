"""mission through the full stack: plant, companion, analysis and recorder as separate processes."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from mcap.reader import make_reader

from mission import cli
from mission.metrics import METRIC_NAMES
from mission.processes import ProcessFailed, free_port
from mission.scenario import load
from mission.sitl import STEP_TOPIC, fly_sitl
from mission.trace import Trace
from tests.sitl.zenoh_router import ROUTER

pytestmark = pytest.mark.sitl

SHORT = """
name = "short-hop"
description = "A short altitude step under the paper's wind, for tests."
primary_channel = "z"
[timing]
warmup_s = 0.5
duration_s = 2.5
[wind]
preset = "paper"
[reference]
z = [{ kind = "step", at_s = 0.0, value = 1.0 }]
roll = [{ kind = "step", at_s = 1.0, value = -0.1 }]
"""


def scenario_file(tmp_path: Path, text: str = SHORT, name: str = "short.toml") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def test_a_short_scenario_flies_through_every_process_and_writes_its_results_twice_alike(tmp_path, capsys):
    src = scenario_file(tmp_path)
    args = ["run", str(src), "--path", "sitl", "--controller", "itsmc3"]
    out = tmp_path / "out"
    assert cli.main(args + ["--out", str(out)]) == 0  # the scenario's profile: px4, the default
    doc = json.loads((out / "results.json").read_text())
    runs = {r["channel"]: r for r in doc["runs"]}
    assert set(runs) == {"z", "roll"}
    for r in runs.values():
        assert (r["scenario"], r["controller"], r["path"], r["plant_profile"]) == ("short-hop", "itsmc3", "sitl", "px4")
        assert set(r["metrics_estimate"]) == set(r["metrics_truth"]) == set(METRIC_NAMES)
        assert not r["estimate_is_truth"] and r["ticks"]["complete"]
    # 3 s into a 1 m step (which 3-ITSMC's sliding dynamics close in about 4.8 s): well on the way.
    assert 0.0 < runs["z"]["metrics_estimate"]["ss_abs_max"] < 0.1
    assert 0.0 < runs["z"]["metrics_estimate"]["rotor_energy_j"] < 200.0
    # The plant's estimator is not the truth: what the vehicle believed and what it did differ.
    assert runs["z"]["metrics_truth"]["ss_error"] != runs["z"]["metrics_estimate"]["ss_error"]
    run_dir = out / "runs" / "short-hop-itsmc3"
    analysis = json.loads((run_dir / "metrics.json").read_text())
    with open(run_dir / "telemetry.mcap", "rb") as f:
        summary = make_reader(f).get_summary()
    topics = {c.topic: summary.statistics.channel_message_counts[c.id] for c in summary.channels.values()}
    assert topics[STEP_TOPIC] == analysis["gaps"]["step"]["received"]  # every sample recorded
    assert analysis["gaps"]["step"]["missing"] == 0
    assert (out / "report.md").exists() and (out / "fig-short-hop-sitl.png").stat().st_size > 10_000
    assert "short-hop: z channel, sitl path, px4 profile, truth" in capsys.readouterr().out
    # Lockstep: the same scenario and seed give the same bytes.
    assert cli.main(args + ["--out", str(tmp_path / "again")]) == 0
    assert (tmp_path / "again" / "results.json").read_bytes() == (out / "results.json").read_bytes()


def _trace_from_jsonl(path: Path) -> Trace:
    trace = Trace()
    for line in path.read_text().splitlines():
        s = json.loads(line)
        st, ref = s["state"], s["ref"]
        trace.append(s["t_mission_s"], {"z": st["z_m"], "roll": st["roll_rad"], "pitch": st["pitch_rad"],
                                        "yaw": st["yaw_rad"]}, {c: ref[c][0] for c in ref}, tuple(s["u"]), None)
    return trace


def test_the_analysis_of_telemetry_equals_the_companions_own_samples(tmp_path):
    scenario = load(scenario_file(tmp_path))
    run_dir = tmp_path / "run"
    result = fly_sitl(scenario, "itsmc3", run_dir, companion_trace=True)
    own = _trace_from_jsonl(run_dir / "trace.jsonl").metrics(scenario.timing.warmup_s, scenario.timing.total_s)
    for ch in ("z", "roll"):
        for name in METRIC_NAMES:
            if name == "rotor_energy_j":  # the plant's, not the companion's
                continue
            a, b = getattr(result.metrics_estimate[ch], name), getattr(own[ch], name)
            assert (a is None and b is None) or a == pytest.approx(b, rel=1e-9, abs=1e-12), (ch, name, a, b)
    analysis = json.loads((run_dir / "metrics.json").read_text())
    window = analysis["runs"][-1]["window"]
    assert window["complete"] and window["missing"] == 0




def test_the_same_flight_through_a_router(tmp_path):
    import socket

    port = free_port(socket.SOCK_STREAM)
    router = subprocess.Popen([sys.executable, "-c", ROUTER, str(port)], stdout=subprocess.PIPE, text=True)
    try:
        assert router.stdout.readline().strip() == "router up"
        scenario = load(scenario_file(tmp_path))
        result = fly_sitl(scenario, "itsmc3", tmp_path / "run", zenoh_router=f"tcp/127.0.0.1:{port}",
                          profile="ideal")
        assert 0.0 < result.metrics_estimate["z"].ss_abs_max < 0.1
        window = json.loads((tmp_path / "run" / "metrics.json").read_text())["runs"][-1]["window"]
        # The ideal profile streams at exactly the rate asked: 2.5 s at 250 Hz.
        assert window["complete"] and window["samples"] == window["expected"] == 625
    finally:
        router.send_signal(signal.SIGTERM)
        router.wait(timeout=10)
        router.stdout.close()


def test_killing_the_companion_fails_the_run_while_the_plants_failsafe_lands(tmp_path):
    long_hop = SHORT.replace("duration_s = 2.5", "duration_s = 30.0").replace('"short-hop"', '"long-hop"')
    scenario = load(scenario_file(tmp_path, long_hop, "long.toml"))
    groups = []
    outcome: dict[str, object] = {}

    def run() -> None:
        try:
            fly_sitl(scenario, "itsmc3", tmp_path / "run", on_group=lambda g: groups.append(g))
        except ProcessFailed as exc:
            outcome["error"] = exc

    t = threading.Thread(target=run)
    t.start()
    deadline = time.monotonic() + 60.0
    group = None
    while time.monotonic() < deadline:
        group = groups[0] if groups else None
        log = group.children.get("companion") if group else None
        if log is not None and "mission long-hop started" in log.log_path.read_text():
            break
        time.sleep(0.05)
    else:
        pytest.fail("the mission never started")
    time.sleep(0.5)  # mid-flight
    os.killpg(group.children["companion"].popen.pid, signal.SIGKILL)
    t.join(timeout=120.0)
    assert not t.is_alive()
    error = outcome["error"]
    assert isinstance(error, ProcessFailed) and error.name == "companion" and error.returncode == -signal.SIGKILL
    assert "the plant's failsafe landed and disarmed the vehicle" in str(error)
    plant_log = (tmp_path / "run" / "plant.log").read_text()
    assert "Failsafe activated" in plant_log and "offboard lost: Position" in plant_log  # descends in place
    assert "Disarmed by landing" in plant_log
    assert all(c.popen.poll() is not None for c in group.children.values())  # nothing left running


def test_a_broken_scenario_file_fails_before_any_process_starts(tmp_path, capsys):
    bad = scenario_file(tmp_path, SHORT.replace('value = 1.0', 'value = "high"'), "bad.toml")
    out = tmp_path / "out"
    assert cli.main(["run", str(bad), "--path", "sitl", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert str(bad) in err and "reference.z[0].value must be a finite number" in err
    assert not out.exists()


@pytest.mark.parametrize("rate_hz", [250.0, 1000.0])
def test_every_sample_of_a_60_s_lockstep_flight_reaches_analysis_and_recorder(tmp_path, rate_hz):
    from mission.scenario import from_mapping

    doc = {"name": "hover-60s", "timing": {"warmup_s": 0.0, "duration_s": 60.0, "control_rate_hz": rate_hz},
           "wind": {"preset": "paper"},
           "reference": {"z": [{"kind": "step", "at_s": 0.0, "value": 2.0}],
                         "roll": [{"kind": "sine", "at_s": 5.0, "amplitude": 0.1, "frequency_hz": 0.2}]}}
    run_dir = tmp_path / "run"
    fly_sitl(from_mapping(doc, "<60 s>"), "itsmc3", run_dir, profile="ideal")  # exactly rate_hz ticks
    expected = round(60.0 * rate_hz)
    analysis = json.loads((run_dir / "metrics.json").read_text())
    window = analysis["runs"][-1]["window"]
    assert window["samples"] == window["expected"] == expected and window["missing"] == 0
    assert analysis["gaps"]["step"]["missing"] == 0 and analysis["gaps"]["step"]["received"] == expected
    with open(run_dir / "telemetry.mcap", "rb") as f:
        summary = make_reader(f).get_summary()
    counts = {c.topic: summary.statistics.channel_message_counts[c.id] for c in summary.channels.values()}
    assert counts[STEP_TOPIC] == expected
