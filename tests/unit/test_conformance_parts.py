"""The conformance suite's parts without an autopilot: the report table, the probe's argument checks, modes."""

from __future__ import annotations

import pytest

from mavtest.conformance.plugin import Row, markdown
from sitl_plant.probe import Probe, ardupilot_mode_name, mode_name


def test_the_report_is_a_markdown_table_with_its_cells_escaped():
    rows = [Row("streams", "rates | as asked", "default_rates_hz.*", "fails", "ATTITUDE 250 | 219", "t::a"),
            Row("signing", "signed", "", "skipped", "no --signing-key given", "t::b")]
    lines = markdown(rows).splitlines()
    assert lines[0] == "| question | check | probe path | outcome | detail |"
    assert lines[2] == "| streams | rates \\| as asked | `default_rates_hz.*` | fails | ATTITUDE 250 \\| 219 |"
    assert lines[3] == "| signing | signed |  | skipped | no --signing-key given |"


def test_the_probe_names_what_is_wrong_with_its_arguments():
    with pytest.raises(ValueError, match="time_scale must be > 0"):
        Probe("udpin:127.0.0.1:1", None, time_scale=0.0)
    with pytest.raises(ValueError, match="signing_key must be 32 bytes, got 3"):
        Probe("udpin:127.0.0.1:1", None, signing_key=b"abc")


def test_modes_are_named_in_each_familys_numbering():
    assert ardupilot_mode_name(20) == "GUIDED_NOGPS" and ardupilot_mode_name(4) == "GUIDED"
    assert ardupilot_mode_name(99) == "mode99"
    assert mode_name(6 << 16) == "OFFBOARD"
