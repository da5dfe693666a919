"""The analysis of ``mission analyze`` fed samples directly (no sessions)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from mission.analysis import Analysis, MissionEndWatch, SeqTracker, format_summary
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


def flight(n: int = 400, boot0: int = 5000, first_seq: int = 0, steps_ms=None, rate: float = RATE,
           truth_dz: float = 1e-3, replaced=None, end_extra=None):
    """(messages as (key, payload), the Trace the same floats make in process, end energy).

    ``steps_ms``: the gaps between ticks [ms] (default: the period of ``rate``); ``truth_dz``: how far the
    true altitude is above the estimate [m]; ``replaced``: seqs of mission samples flagged as replaced
    (every sample then carries the ``replaced`` field); ``end_extra``: fields added to mission_end.
    """
    msgs, trace = [], Trace()
    period = round(1000 / rate)
    steps_ms = list(steps_ms) if steps_ms is not None else [period] * n
    for k in range(PRE):
        msgs.append(("uav/1/companion/step", step(first_seq + k, boot0 - (PRE - k) * period, None, 0.0, 0.0,
                                                  [6.4, 0.0, 0.0, 0.0])))
    start = {"seq": 0, "t_boot_ms": boot0, "kind": "mission_start", "detail": "", "last_step_seq": first_seq + PRE - 1,
             "scenario": "s", "controller": "c", "warmup_s": 1.0, "duration_s": 2.0, "control_rate_hz": rate}
    msgs.append(("uav/1/companion/event", start))
    energy = 0.0
    boot = boot0
    for k in range(n):
        t = (boot - boot0) / 1000.0
        z = 5.0 * (1.0 - math.exp(-t)) + 0.01 * math.sin(7.0 * t)
        roll = -0.3 * (1.0 - math.exp(-(t - 1.0) * 3.0)) if t > 1.0 else 0.0
        u = [6.4 + math.cos(t), 0.01 * math.sin(3 * t), 0.0, 0.0]
        s = step(first_seq + PRE + k, boot, t, z, roll, u)
        if replaced is not None:
            s["replaced"] = "stale" if s["seq"] in replaced else None
        msgs.append(("uav/1/companion/step", s))
        msgs.append(("uav/1/plant/truth", {"seq": k, "t_boot_ms": boot, "position_m": [0, 0, z + truth_dz],
                                           "euler_rad": [roll, 0, 0], "rotor_energy_j": energy}))
        trace.append(t, {"z": z, "roll": roll, "pitch": 0.0, "yaw": 0.0},
                     {c: s["ref"][c][0] for c in ("z", "roll", "pitch", "yaw")}, tuple(u), energy)
        energy += 0.37 + 0.001 * k
        boot += steps_ms[k]
    msgs.append(("uav/1/plant/truth", {"seq": n, "t_boot_ms": boot, "position_m": [0, 0, 0],
                                       "euler_rad": [0, 0, 0], "rotor_energy_j": energy}))
    msgs.append(("uav/1/companion/event", {"seq": 1, "t_boot_ms": boot, "kind": "mission_end",
                                           "detail": "", "last_step_seq": first_seq + PRE + n - 1,
                                           **(end_extra or {})}))
    return msgs, trace, energy


def truth_trace(trace: Trace, dz: float = 1e-3) -> Trace:
    """The in-process Trace of the truth that :func:`flight` publishes beside ``trace``."""
    out = Trace()
    for k, t in enumerate(trace.t):
        x = {c: trace.x[c][k] for c in trace.x}
        x["z"] += dz
        out.append(t, x, {c: trace.r[c][k] for c in trace.r}, trace.u[k], trace.rotor_energy_j[k])
    return out


def px4_like_steps_ms(n: int, seed: int = 3) -> list[int]:
    """Tick gaps as PX4 delivers ATTITUDE when 250 Hz is asked: 4 ms mostly, 8, 12, 16 ms now and then."""
    rng = np.random.default_rng(seed)
    return [int(v) for v in rng.choice([4, 8, 12, 16], size=n, p=[0.84, 0.14, 0.014, 0.006])]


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
    truth = truth_trace(trace).metrics(1.0, 3.0)
    for ch in ("z", "roll"):
        assert run["metrics_estimate"][ch] == expected[ch].as_dict()  # the same floats through the same functions
        assert run["metrics_truth"][ch] == truth[ch].as_dict()
    assert doc["metrics_estimate"] == run["metrics_estimate"] and doc["metrics_truth"] == run["metrics_truth"]
    # The truth flew 1 mm above the estimate: its error is offset by that, the commands are the same.
    assert run["metrics_truth"]["z"]["ss_error"] == pytest.approx(run["metrics_estimate"]["z"]["ss_error"] + 1e-3)
    assert run["metrics_truth"]["z"]["energy"] == run["metrics_estimate"]["z"]["energy"]
    assert run["metrics_estimate"]["z"]["rotor_energy_j"] is not None
    assert run["window"] == {"start_s": 1.0, "end_s": 3.0, "samples": 200, "expected": 200, "missing": 0,
                             "first_s": 1.0, "last_s": 2.99, "max_gap_s": pytest.approx(0.01), "truth_matched": 200,
                             "complete": True}
    assert run["truth_error"] is None and run["metrics_error"] is None
    assert run["replaced_ticks"] == {"in_window": None, "in_run": None, "reported": None}  # nobody said: unknown
    assert run["estimate_error_rms"]["z_m"] == pytest.approx(1e-3)
    assert doc["gaps"]["step"]["missing"] == 0 and doc["samples"] == {"step": 405, "event": 2, "truth": 401}
    assert a.end.done()


def test_a_flight_that_stops_at_the_window_end_takes_the_last_truth_for_the_energy():
    msgs, trace, energy = flight(n=300)  # window [1, 3) s ends with the data
    a = Analysis(1)
    feed(a, msgs)
    (run,) = a.document(final=True)["runs"]
    assert run["metrics_estimate"]["z"]["rotor_energy_j"] == trace.metrics(1.0, 3.0, energy)["z"].rotor_energy_j
    assert run["window"]["complete"]  # the data ends at the window's end, with mission_end's last_step_seq


def test_gaps_duplicates_and_late_start_are_reported_by_seq():
    msgs, _, _ = flight()
    a = Analysis(1)
    steps = [m for m in msgs if m[0].endswith("step")]
    lost = {s["seq"] for _, s in steps[:20]} | {150, 151, 152}
    feed(a, [m for m in msgs if not (m[0].endswith("step") and m[1]["seq"] in lost)])
    feed(a, [steps[300]])  # a step again: on one publisher's in-order stream, a replay
    doc = a.document(final=True)
    g = doc["gaps"]["step"]
    assert g["late_start"] and g["first_seq"] == 20 and g["missing"] == 23
    assert g["missing_ranges"] == [[0, 19], [150, 152]] and doc["refused"]["seq_not_increasing"] == 1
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
    assert doc["refused"] == {"too_large": 0, "unknown_key": 2, "malformed_json": 1, "not_object": 1, "schema": 5,
                              "out_of_range": 0, "foreign_publisher": 0, "seq_not_increasing": 0}
    assert doc["other_sysid"] == 0  # uav/2's sample was refused first: not a valid step
    assert doc["samples"]["step"] == PRE + 50


def test_null_values_give_null_metrics_not_a_crash():
    msgs, _, _ = flight()
    for key, obj in msgs:
        if key.endswith("step") and obj["seq"] == 200:
            obj["u"][0] = None
    a = Analysis(1)
    feed(a, msgs)
    m = a.document(final=True)["runs"][0]["metrics_estimate"]["z"]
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
    events = [m for m in first + second if m[0].endswith("event")]
    feed(a, [m for m in first + second if not m[0].endswith("event")] + events)  # events late: paired all the same
    runs = a.document(final=True)["runs"]
    assert [r["scenario"] for r in runs] == ["s", "second"]
    assert runs[1]["metrics_estimate"]["z"] == trace2.metrics(1.0, 3.0)["z"].as_dict()

    a = Analysis(1)
    feed(a, [m for m in first if not m[0].endswith("event")])
    (run,) = a.document(final=True)["runs"]
    assert run["metrics_estimate"] is None and "mission_start" in run["metrics_error"]
    assert run["metrics_truth"] is None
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


def test_a_px4_like_irregular_stream_is_complete_by_seq_not_by_a_sample_count():
    steps_ms = px4_like_steps_ms(900)
    msgs, trace, _ = flight(n=900, steps_ms=steps_ms, rate=250.0)
    a = Analysis(1)
    feed(a, msgs)
    (run,) = a.document(final=True)["runs"]
    w = run["window"]
    in_window = sum(1 for t in trace.t if 1.0 - 1e-6 <= t < 3.0 - 1e-6)
    assert w["samples"] == w["expected"] == in_window < 0.9 * 2.0 * 250.0  # ~211 Hz, not the 250 asked
    assert w["missing"] == 0 and w["complete"] and w["truth_matched"] == in_window
    assert 0.008 <= w["max_gap_s"] <= 0.016 + 1e-9
    expected, truth = trace.metrics(1.0, 3.0), truth_trace(trace).metrics(1.0, 3.0)
    for ch in ("z", "roll"):
        assert run["metrics_estimate"][ch] == expected[ch].as_dict()
        assert run["metrics_truth"][ch] == truth[ch].as_dict()


def test_a_sample_lost_just_inside_the_window_edge_makes_it_incomplete():
    msgs, _, _ = flight()
    first_in_window = PRE + 100  # t = 1.0 s
    a = Analysis(1)
    feed(a, [m for m in msgs if not (m[0].endswith("step") and m[1]["seq"] == first_in_window)])
    w = a.document(final=True)["runs"][0]["window"]
    assert w["missing"] == 0 and w["samples"] == w["expected"] == 199  # nothing missing between its samples...
    assert not w["complete"]  # ...but the one before them is not the seq before theirs


def test_a_flight_that_stopped_inside_the_window_is_incomplete():
    msgs, _, _ = flight()
    a = Analysis(1)
    # The companion died at t = 2.5 s: no samples after, no mission_end.
    feed(a, [m for m in msgs if not (m[0].endswith("step") and m[1]["seq"] >= PRE + 250)
             and m[1].get("kind") != "mission_end"])
    run = a.document(final=True)["runs"][0]
    assert run["window"]["last_s"] == pytest.approx(2.49) and not run["window"]["complete"]
    assert run["metrics_estimate"] is not None  # metrics of what there is, marked incomplete


def test_truth_matched_by_t_boot_ms_and_its_absence_explained():
    msgs, _, _ = flight()
    a = Analysis(1)
    feed(a, [m for m in msgs if not (m[0].endswith("truth") and m[1]["seq"] % 3 == 0)])
    run = a.document(final=True)["runs"][0]
    assert 0 < run["window"]["truth_matched"] < run["window"]["samples"]
    assert run["metrics_truth"] is not None and run["estimate_error_rms"]["samples"] == run["window"]["truth_matched"]

    a = Analysis(1)
    feed(a, [m for m in msgs if not m[0].endswith("truth")])
    run = a.document(final=True)["runs"][0]
    assert run["metrics_estimate"] is not None and run["metrics_truth"] is None
    assert "--zenoh-truth" in run["truth_error"] and run["estimate_error_rms"] is None
    assert run["window"]["truth_matched"] == 0 and run["window"]["complete"]


def test_replaced_ticks_are_counted_from_the_samples_flags_and_mission_ends_count():
    flagged = {PRE + 10, PRE + 150, PRE + 151}  # one in the warm-up, two in the window [1, 3) s
    msgs, _, _ = flight(replaced=flagged, end_extra={"replaced": {"stale": 3, "nonfinite_state": 1}})
    a = Analysis(1)
    feed(a, msgs)
    run = a.document(final=True)["runs"][0]
    assert run["replaced_ticks"] == {"in_window": 2, "in_run": 3, "reported": 4}
    assert "replaced ticks: 2 in window, 3 in run, 4 reported" in format_summary(a.document(final=True))

    msgs, _, _ = flight(end_extra={"replaced": {}})
    a = Analysis(1)
    feed(a, msgs)
    assert a.document(final=True)["runs"][0]["replaced_ticks"] == {"in_window": None, "in_run": None, "reported": 0}

    msgs, _, _ = flight(end_extra={"replaced": "many"})  # not a count: unknown, not fatal
    a = Analysis(1)
    feed(a, msgs)
    assert a.document(final=True)["runs"][0]["replaced_ticks"]["reported"] is None


def test_the_summary_names_estimate_truth_and_what_is_missing():
    msgs, _, _ = flight()
    a = Analysis(1)
    feed(a, msgs)
    text = format_summary(a.document(final=True, reason="mission_end"))
    assert "window 1..3 s: 200/200 samples, complete, longest gap 10 ms" in text
    assert "  estimate z     rms " in text and "  truth    roll  rms " in text
    assert "replaced ticks: unknown (not reported)" in text

    a = Analysis(1)
    feed(a, [m for m in msgs if not m[0].endswith("event")])  # no mission_start: no window
    text = format_summary(a.document(final=True, reason="timeout"))
    assert "estimate: no metrics: no mission_start event received" in text
    assert "truth: no metrics: no mission_start event received" in text
