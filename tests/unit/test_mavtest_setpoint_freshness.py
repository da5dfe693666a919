"""assert_setpoints_fresh on a recorded timeline, without a plant."""

import pytest

from mavtest.assertions import assert_setpoints_fresh


class _Timeline:
    """Stands in for a LinkTap: (arrival order, time_boot_ms) of ticks and of setpoints."""

    def __init__(self, ticks: list[tuple[int, int]], setpoints: list[tuple[int, int]]) -> None:
        self.ticks, self.setpoints = ticks, setpoints

    def timeline(self) -> tuple[list[tuple[int, int]], list[tuple[int, int]]]:
        return list(self.ticks), list(self.setpoints)


def test_the_largest_age_is_returned_when_within_the_limit() -> None:
    tap = _Timeline(ticks=[(1, 1000), (3, 1004), (5, 1008)], setpoints=[(0, 1000), (4, 1004)])
    assert assert_setpoints_fresh(tap, max_age_s=0.01) == pytest.approx(0.004)


def test_a_stale_setpoint_is_named_with_its_age_and_tick() -> None:
    tap = _Timeline(ticks=[(1, 1000), (3, 1020)], setpoints=[(0, 1000)])
    with pytest.raises(AssertionError, match=r"0\.020 s old at t=1\.020 s"):
        assert_setpoints_fresh(tap, max_age_s=0.01)


def test_a_negative_limit_is_refused_by_name() -> None:
    # Every setpoint is as new as its tick (age 0): before the check, the error report itself
    # failed (a TypeError on the missing tick time) instead of naming the bad limit.
    tap = _Timeline(ticks=[(1, 1000), (3, 1004)], setpoints=[(0, 1000), (2, 1004)])
    with pytest.raises(ValueError, match="max_age_s"):
        assert_setpoints_fresh(tap, max_age_s=-0.5)
