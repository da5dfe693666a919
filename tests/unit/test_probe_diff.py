"""The probe diff: answers compared with tolerances, differences matched against the documented list."""

from __future__ import annotations

from pathlib import Path

import pytest

from sitl_plant.probe import Difference, compare, documented_patterns, mode_name, undocumented

ROOT = Path(__file__).resolve().parents[2]


def test_equal_answers_tolerated_numbers_and_ignored_logs_give_no_difference():
    ref = {"requests": {"X": {"result": 0, "latency_ms": 6.2, "label": None}}, "statustext_all": [[1.0, "gcs", 6, "a"]],
           "flight": {"takeoff modes (t from command)": [[0.1, "AUTO_LOITER", False], [6.8, "AUTO_LOITER", True]]},
           "heartbeat": {"api": {"rate_hz": 1.0}}}
    cand = {"requests": {"X": {"result": 0, "latency_ms": 17.0, "label": None}}, "statustext_all": [],
            "flight": {"takeoff modes (t from command)": [[0.0, "AUTO_LOITER", False], [7.9, "AUTO_LOITER", True]]},
            "heartbeat": {"api": {"rate_hz": 0.9}}}
    assert compare(ref, cand) == []


def test_a_changed_result_a_slow_ack_a_missing_answer_and_a_tab_are_told_apart():
    ref = {"r": {"result": 0, "latency_ms": 5.0, "reply": {"a": 1}}, "t": "Failsafe activated\t"}
    cand = {"r": {"result": 2, "latency_ms": 45.0}, "t": "Failsafe activated"}
    assert compare(ref, cand) == [Difference("r.latency_ms", 5.0, 45.0), Difference("r.reply.a", 1, "<missing>"),
                                  Difference("r.result", 0, 2)]


def test_only_differences_no_pattern_covers_are_undocumented():
    diffs = [Difference("params.PARAM_REQUEST_READ.X.index", 3, 4), Difference("sys_status.load", 156, 100)]
    assert undocumented(diffs, ["params.PARAM_REQUEST_READ.*.index"]) == [diffs[1]]


def test_the_documented_table_is_read_from_protocol_md():
    patterns = documented_patterns((ROOT / "docs" / "protocol.md").read_text(encoding="utf-8"))
    assert "default_rates_hz.*" in patterns and "sys_status.*" in patterns
    with pytest.raises(ValueError, match="probe-differences"):
        documented_patterns("no table here")


def test_px4_custom_modes_are_named():
    assert mode_name(393216) == "OFFBOARD" and mode_name(50593792) == "AUTO_LOITER" and mode_name(0) == "main0"
