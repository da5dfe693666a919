"""The analysis of ``mission analyze`` fed samples directly (no sessions)."""

from __future__ import annotations

import json
import math

import pytest

from mission.analyze import Analysis, MissionEndWatch, SeqTracker
from mission.trace import Trace

RATE = 100.0
PRE = 5  # samples before the mission starts


def step(seq: int, t_boot_ms: int, t: float | None, z: float, roll: float, u: list[float]) -> dict:
    return {"seq": seq, "t_boot_ms": t_boot_ms, "t_mission_s": t, "phase": "mission" if t is not None else "preflight",
            "state": {"x_m": 0.0, "y_m": 0.0, "z_m": z, "vz_m_s": 0.0, "roll_rad": roll, "pitch_rad": 0.0,
                      "yaw_rad": 0.0, "p_rad_s": 0.0, "q_rad_s": 0.0, "r_rad_s": 0.0},
            "ref": {"z": [5.0, 0.0, 0.0], "roll": [-0.3 if (t or 0) > 1.0 else 0.0, 0.0, 0.0],
                    "pitch": [0.0, 0.0, 0.0], "yaw": [0.0, 0.0, 0.0]},
            "channels": {}, "u": u, "setpoint": None, "timing": {"dt_s": 0.01, "latency_us": 100.0}}


def flight(n: int = 400, boot0: int = 5000, first_seq: int = 0):
    """(messages as (key, payload), the Trace the same floats make in process, end energy)."""
    msgs, trace = [], Trace()
    period = round(1000 / RATE)
    for k in range(PRE):
        msgs.append(("uav/1/companion/step", step(first_seq + k, boot0 - (PRE - k) * period, None, 0.0, 0.0,
                                                  [6.4, 0.0, 0.0, 0.0])))
    start = {"seq": 0, "t_boot_ms": boot0, "kind": "mission_start", "detail": "", "last_step_seq": first_seq + PRE - 1,
             "scenario": "s", "controller": "c", "warmup_s": 1.0, "duration_s": 2.0, "control_rate_hz": RATE}
    msgs.append(("uav/1/companion/event", start))
    energy = 0.0
    for k in range(n):
        t = k / RATE
        z = 5.0 * (1.0 - math.exp(-t)) + 0.01 * math.sin(7.0 * t)
        roll = -0.3 * (1.0 - math.exp(-(t - 1.0) * 3.0)) if t > 1.0 else 0.0
        u = [6.4 + math.cos(t), 0.01 * math.sin(3 * t), 0.0, 0.0]
        s = step(first_seq + PRE + k, boot0 + k * period, t, z, roll, u)
        msgs.append(("uav/1/companion/step", s))
        msgs.append(("uav/1/plant/truth", {"seq": k, "t_boot_ms": boot0 + k * period, "position_m": [0, 0, z + 1e-3],
                                           "euler_rad": [roll, 0, 0], "rotor_energy_j": energy}))
        trace.append(t, {"z": z, "roll": roll, "pitch": 0.0, "yaw": 0.0},
                     {c: s["ref"][c][0] for c in ("z", "roll", "pitch", "yaw")}, tuple(u), energy)
        energy += 0.37 + 0.001 * k
    msgs.append(("uav/1/plant/truth", {"seq": n, "t_boot_ms": boot0 + n * period, "position_m": [0, 0, 0],
                                       "euler_rad": [0, 0, 0], "rotor_energy_j": energy}))
    msgs.append(("uav/1/companion/event", {"seq": 1, "t_boot_ms": boot0 + n * period, "kind": "mission_end",
                                           "detail": "", "last_step_seq": first_seq + PRE + n - 1}))
    return msgs, trace, energy


def feed(a: Analysis, msgs) -> None:
    for key, obj in msgs:
        a.feed(key, json.dumps(obj).encode())


def test_metrics_from_telemetry_equal_those_of_the_same_samples_in_process():
    msgs, trace, _ = flight()
    a = Analysis(1)
    feed(a, msgs)
    doc = a.document(final=True, reason="mission_end")
    (run,) = doc["runs"]
    expected = trace.metrics(1.0, 3.0)
    for ch in ("z", "roll"):
        assert run["metrics"][ch] == expected[ch].as_dict()  # the same floats through the same functions
    assert doc["metrics"] == run["metrics"]
    assert run["metrics"]["z"]["rotor_energy_j"] is not None
    assert run["window"] == {"start_s": 1.0, "end_s": 3.0, "samples": 200, "expected": 200, "missing": 0,
                             "complete": True}
    assert run["estimate_error_rms"]["z_m"] == pytest.approx(1e-3)
    assert doc["gaps"]["step"]["missing"] == 0 and doc["samples"] == {"step": 405, "event": 2, "truth": 401}
    assert a.end.done()


def test_a_flight_that_stops_at_the_window_end_takes_the_last_truth_for_the_energy():
    msgs, trace, energy = flight(n=300)  # window [1, 3) s ends with the data
    a = Analysis(1)
    feed(a, msgs)
    (run,) = a.document(final=True)["runs"]
    assert run["metrics"]["z"]["rotor_energy_j"] == trace.metrics(1.0, 3.0, energy)["z"].rotor_energy_j


def test_gaps_duplicates_and_late_start_are_reported_by_seq():
    msgs, _, _ = flight()
    a = Analysis(1)
    steps = [m for m in msgs if m[0].endswith("step")]
    lost = {s["seq"] for _, s in steps[:20]} | {150, 151, 152}
    feed(a, [m for m in msgs if not (m[0].endswith("step") and m[1]["seq"] in lost)])
    feed(a, [steps[300]])
    g = a.document(final=True)["gaps"]["step"]
    assert g["late_start"] and g["first_seq"] == 20 and g["missing"] == 23
    assert g["missing_ranges"] == [[0, 19], [150, 152]] and g["duplicates"] == 1
    run = a.document(final=True)["runs"][0]
    assert run["window"]["missing"] == 3 and not run["window"]["complete"]


def test_the_end_of_the_stream_counts_as_missing_when_mission_end_announces_more():
    msgs, _, _ = flight()
    a = Analysis(1)
    feed(a, [m for m in msgs if not (m[0].endswith("step") and m[1]["seq"] >= 400)])
    g = a.document(final=True)["gaps"]["step"]
    assert g["last_seq"] == 399 and g["expected_last_seq"] == 404 and g["missing_ranges"] == [[400, 404]]


def test_bad_input_is_counted_never_fatal():
    msgs, _, _ = flight(n=50)
    a = Analysis(1)
    a.feed("uav/1/companion/step", b"{not json")
    a.feed("uav/1/companion/step", b"[1, 2]")
    a.feed("uav/1/companion/step", json.dumps({"seq": 1}).encode())
    a.feed("uav/1/companion/event", json.dumps({"seq": "x", "t_boot_ms": 1, "kind": "k"}).encode())
    a.feed("uav/1/plant/truth", json.dumps({"t_boot_ms": 1.5, "rotor_energy_j": 1}).encode())
    a.feed("uav/1/companion/steps", b"{}")
    a.feed("telemetry/1/x", b"{}")
    a.feed("uav/2/companion/step", b"{}")
    a.feed("uav/1/analysis/metrics", b"{}")
    feed(a, msgs)
    doc = a.document(final=True)
    assert doc["bad_input"] == {"malformed_json": 2, "bad_sample": 3, "unknown_key": 2, "other_sysid": 1}
    assert doc["samples"]["step"] == PRE + 50


def test_null_values_give_null_metrics_not_a_crash():
    msgs, _, _ = flight()
    for key, obj in msgs:
        if key.endswith("step") and obj["seq"] == 200:
            obj["u"][0] = None
    a = Analysis(1)
    feed(a, msgs)
    m = a.document(final=True)["runs"][0]["metrics"]["z"]
    assert m["energy"] is None and m["rms"] is not None


def test_runs_pair_with_their_mission_start_and_missing_windows_are_explained():
    first, _, _ = flight(n=400, boot0=5000)
    second, trace2, _ = flight(n=400, boot0=20000, first_seq=405)
    for key, obj in second:
        if key.endswith("event"):
            obj["seq"] += 2
            obj["scenario"] = "second"
        elif key.endswith("truth"):
            obj["seq"] += 401
    a = Analysis(1)
    feed(a, second + first)  # order of arrival does not matter
    runs = a.document(final=True)["runs"]
    assert [r["scenario"] for r in runs] == ["s", "second"]
    assert runs[1]["metrics"]["z"] == trace2.metrics(1.0, 3.0)["z"].as_dict()

    a = Analysis(1)
    feed(a, [m for m in first if not m[0].endswith("event")])
    (run,) = a.document(final=True)["runs"]
    assert run["metrics"] is None and "mission_start" in run["metrics_error"]
    assert a.needs_history()


def test_seq_tracker_and_mission_end_watch():
    t = SeqTracker()
    for s in (2, 3, 3, 7):
        t.add(s)
    r = t.report(expected_last=9)
    assert r["missing_ranges"] == [[0, 1], [4, 6], [8, 9]] and r["missing"] == 7 and r["duplicates"] == 1
    assert SeqTracker().report()["missing"] == 0

    w = MissionEndWatch(grace_s=60.0)
    w.note_step(10)
    w.note_truth(900)
    assert not w.done()
    w.note_event({"kind": "mission_end", "t_boot_ms": 1000, "last_step_seq": 12})
    assert not w.done()
    w.note_step(12)
    assert not w.done()  # the plant's truth has not caught up with the end yet
    w.note_truth(1000)
    assert w.done() and w.last_step_seq == 12
