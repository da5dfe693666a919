"""Reference segments: values and derivatives."""

import math

import pytest

from companion.references import ChannelReference, ReferenceError, segments_from_list


def ref(items, initial=0.0):
    return ChannelReference(segments_from_list(items, "reference.z"), initial)


def test_step_hold_ramp_and_sine_compose():
    r = ref([
        {"kind": "step", "at_s": 1.0, "value": 2.0},
        {"kind": "ramp", "at_s": 3.0, "value": 4.0, "duration_s": 2.0},
        {"kind": "hold", "at_s": 6.0},
        {"kind": "sine", "at_s": 7.0, "amplitude": 0.5, "frequency_hz": 0.25},
    ], initial=-1.0)
    assert r.at(0.5) == (-1.0, 0.0, 0.0)
    assert r.at(2.0) == (2.0, 0.0, 0.0)
    assert r.at(4.0) == pytest.approx((3.0, 1.0, 0.0))
    assert r.at(5.5) == (4.0, 0.0, 0.0)
    assert r.at(6.5) == (4.0, 0.0, 0.0)
    w = 2 * math.pi * 0.25
    x, v, a = r.at(8.0)
    assert x == pytest.approx(4.0 + 0.5 * math.sin(w))
    assert v == pytest.approx(0.5 * w * math.cos(w))
    assert a == pytest.approx(-0.5 * w * w * math.sin(w))


def test_sine_offset_defaults_to_the_value_it_starts_from():
    r = ref([{"kind": "step", "value": 5.0}, {"kind": "sine", "at_s": 2.0, "amplitude": 1.0, "frequency_hz": 1.0, "offset": 0.0}])
    assert r.at(2.25)[0] == pytest.approx(1.0)


@pytest.mark.parametrize(
    "items, message",
    [
        ([], r"reference\.z: expected a non-empty list"),
        ([{"kind": "jump", "value": 1.0}], r"reference\.z\[0\]\.kind must be one of"),
        ([{"kind": "step"}], r"reference\.z\[0\]: step needs value"),
        ([{"kind": "step", "value": "high"}], r"reference\.z\[0\]\.value must be a finite number"),
        ([{"kind": "ramp", "value": 1.0, "duration_s": 0.0}], r"duration_s must be > 0"),
        ([{"kind": "step", "value": 1.0, "speed": 2.0}], r"unknown field\(s\) speed"),
        ([{"kind": "step", "value": 1.0}, {"kind": "hold"}], r"two segments start at the same at_s"),
    ],
)
def test_bad_segments_name_the_place(items, message):
    with pytest.raises(ReferenceError, match=message):
        segments_from_list(items, "reference.z")
