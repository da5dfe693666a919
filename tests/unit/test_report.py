"""results.json and report.md: the estimate and the truth side by side, per path and plant profile."""

from __future__ import annotations

import json
import math

import pytest

from mission import report
from mission.inprocess import RunResult, Ticks
from mission.trace import Trace


def _trace(offset_m: float = 0.0, scale: float = 1.0) -> Trace:
    """2 s of a 1 m step at PX4-like irregular steps (4 ms, every fifth 8 ms)."""
    trace = Trace()
    t, k = 0.0, 0
    while t < 2.0:
        z = 1.0 - math.exp(-3.0 * t) + offset_m
        trace.append(t, {"z": z, "roll": 0.001 * math.sin(t), "pitch": 0.0, "yaw": 0.0},
                     {"z": 1.0, "roll": 0.0, "pitch": 0.0, "yaw": 0.0},
                     (6.4 + scale * math.cos(5.0 * t), scale * 0.01 * math.sin(9.0 * t), 0.0, 0.0), 10.0 * t)
        k += 1
        t = round(t + (0.008 if k % 5 == 0 else 0.004), 6)
    return trace


def _run(controller: str, path: str, profile: str | None, truth: bool = True, replaced: int | None = 0,
         scale: float = 1.0) -> RunResult:
    est = _trace(scale=scale)
    m = est.metrics(0.0, 2.0)
    mt = _trace(offset_m=-0.2, scale=scale).metrics(0.0, 2.0) if truth else None
    if path == "ideal":
        mt = m
    return RunResult("short", controller, path, est, m, mt, 0.0, Ticks(len(est.t), replaced, True), profile)


RUNS = [
    _run("itsmc3", "sitl", "px4", replaced=3),
    _run("smc", "sitl", "px4", scale=30.0),
    _run("itsmc3", "sitl", "ideal"),
    _run("itsmc3", "ideal", None),
]


def test_results_give_the_estimate_and_the_truth_labelled_per_path_and_profile():
    doc = report.results_document(RUNS)
    assert json.dumps(doc) == json.dumps(report.results_document(list(reversed(RUNS))))  # a stable order
    rows = {(r["path"], r["plant_profile"], r["controller"], r["channel"]): r for r in doc["runs"]}
    px4 = rows["sitl", "px4", "itsmc3", "z"]
    assert not px4["estimate_is_truth"] and px4["ticks"] == {"samples": len(RUNS[0].trace.t), "replaced": 3,
                                                              "complete": True}
    # The truth flew 0.2 m below what the vehicle believed: its steady-state error shows it, the estimate's not.
    assert abs(px4["metrics_estimate"]["ss_error"]) < 0.01
    assert px4["metrics_truth"]["ss_error"] - px4["metrics_estimate"]["ss_error"] == pytest.approx(-0.2)
    assert px4["metrics_truth"]["energy"] == px4["metrics_estimate"]["energy"]  # the same commands
    ideal = rows["ideal", None, "itsmc3", "z"]
    assert ideal["estimate_is_truth"] and ideal["metrics_truth"] == ideal["metrics_estimate"]
    assert ("sitl", "ideal", "itsmc3", "roll") in rows


def test_a_run_without_truth_says_so():
    run = _run("itsmc3", "sitl", "px4", truth=False, replaced=None)
    (row, _) = report.results_document([run])["runs"]
    assert row["metrics_truth"] is None and row["ticks"]["replaced"] is None
    md = report.markdown_report([run], {"short": "z"}, {})
    assert "estimate (what the vehicle believed" in md and "truth (the plant's true state" not in md


def test_report_tables_are_labelled_estimate_and_truth_per_path_and_profile():
    md = report.markdown_report(RUNS, {"short": "z"}, {})
    for caption in ("Ours, sitl path, px4 profile, estimate (what the vehicle believed",
                    "Ours, sitl path, px4 profile, truth (the plant's true state at the same steps):",
                    "Ours, sitl path, ideal profile, estimate", "Ours, sitl path, ideal profile, truth",
                    "Ours, ideal path (the controller reads the exact state: estimate = truth):"):
        assert caption in md, caption
    assert md.count("ideal path") >= 1 and "ideal path, truth" not in md
    assert "| steps | replaced |" in md
    checks = report.checks_table(RUNS, {"short": "z"})
    replaced = [r for r in checks if r[0] == "replaced ticks, short"]
    assert replaced == [["replaced ticks, short", "sitl path, px4 profile", "3", "0", "NOT met"],
                        ["replaced ticks, short", "sitl path, ideal profile", "0", "0", "met"]]
    console = report.console_tables(RUNS, {"short": "z"})
    assert "short: z channel, sitl path, px4 profile, truth" in console
