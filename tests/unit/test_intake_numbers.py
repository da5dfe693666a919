"""The intake's number check: the fast path for plain floats refuses exactly what the full check does."""

from __future__ import annotations

import math

import pytest

from mission.intake import MAX_ABS_VALUE, MAX_DEPTH, MAX_TIME_S, Refused, _check_numbers


@pytest.mark.parametrize("value", [0.0, -0.0, 1.5, MAX_ABS_VALUE, -MAX_ABS_VALUE])
def test_plain_floats_within_bounds_pass_in_objects_and_lists(value: float) -> None:
    _check_numbers({"a": value, "b": [value, value]}, "")


@pytest.mark.parametrize("value, why", [(math.nan, "a is not finite"), (math.inf, "a is not finite"),
                                        (-math.inf, "a is not finite"),
                                        (MAX_ABS_VALUE * 1.0001, "a must be within")])
def test_non_finite_or_too_large_floats_are_refused_in_objects_and_lists(value: float, why: str) -> None:
    for doc in ({"a": value}, {"a": [0.0, value]}):
        with pytest.raises(Refused, match=why):
            _check_numbers(doc, "")


def test_named_ranges_are_checked_although_the_float_is_within_the_general_bound() -> None:
    beyond = MAX_TIME_S * 2.0
    assert beyond < MAX_ABS_VALUE
    with pytest.raises(Refused, match="t_mission_s must be within"):
        _check_numbers({"t_mission_s": beyond}, "")
    with pytest.raises(Refused, match="duration_s must be in"):
        _check_numbers({"duration_s": [1.0, -1.0]}, "")
    with pytest.raises(Refused, match="seq must be an integer"):
        _check_numbers({"seq": 1.0}, "")


def _nested(depth: int, as_list: bool) -> object:
    doc: object = 1.0
    for _ in range(depth):
        doc = [doc] if as_list else {"a": doc}
    return doc


@pytest.mark.parametrize("as_list", [True, False])
def test_a_float_nested_too_deep_is_refused(as_list: bool) -> None:
    _check_numbers(_nested(MAX_DEPTH, as_list), "")
    with pytest.raises(Refused, match="nested deeper"):
        _check_numbers(_nested(MAX_DEPTH + 1, as_list), "")
