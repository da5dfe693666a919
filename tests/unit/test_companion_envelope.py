"""The flight envelope: reference extremes, mission checks and in-flight violations."""

from __future__ import annotations

import math

import pytest

from companion import envelope
from companion.envelope import Envelope, EnvelopeError
from companion.frames import PaperMeasurement
from companion.references import ChannelReference, segments_from_list
from mavwire.codec import SeqStats


def ref(*segments: dict) -> ChannelReference:
    return ChannelReference(segments_from_list(list(segments), "reference.z"))


def state(**kw: float) -> PaperMeasurement:
    base = dict(x_m=0.0, y_m=0.0, z_m=1.0, vx_m_s=0.0, vy_m_s=0.0, vz_m_s=0.0, roll_rad=0.0, pitch_rad=0.0,
                yaw_rad=0.0, p_rad_s=0.0, q_rad_s=0.0, r_rad_s=0.0)
    base.update(kw)
    return PaperMeasurement(**base)


def test_reference_range_covers_steps_ramps_and_sines_within_the_mission():
    r = ref({"kind": "step", "at_s": 0.0, "value": 5.0}, {"kind": "sine", "at_s": 8.0, "amplitude": 1.0,
                                                           "frequency_hz": 0.2})
    assert envelope.reference_range(r, 18.0) == (4.0, 6.0)
    assert envelope.reference_range(r, 5.0) == (5.0, 5.0)  # the sine starts after the mission ends
    ramp = ref({"kind": "ramp", "at_s": 1.0, "value": -3.0, "duration_s": 2.0})
    assert envelope.reference_range(ramp, 10.0) == (-3.0, 0.0)


def test_check_mission_names_the_field():
    refs = {"z": ref({"kind": "step", "value": 60.0})}
    with pytest.raises(EnvelopeError, match=r"reference.z reaches 60 m"):
        envelope.check_mission(Envelope(), refs, 250.0, 10.0)
    ok = {"z": ref({"kind": "step", "value": 5.0})}
    envelope.check_mission(Envelope(), ok, 250.0, 10.0)
    with pytest.raises(EnvelopeError, match=r"control_rate_hz = 5 is outside"):
        envelope.check_mission(Envelope(), ok, 5.0, 10.0)
    with pytest.raises(EnvelopeError, match=r"longer than envelope.max_duration_s"):
        envelope.check_mission(Envelope(), ok, 250.0, math.inf)


@pytest.mark.parametrize("fields, message", [
    ({"z_m": 51.0}, "altitude 51.00 m above envelope.max_altitude_m 50 m"),
    ({"z_m": -2.0}, "altitude -2.00 m below envelope.min_altitude_m -1 m"),
    ({"vx_m_s": 40.0, "vz_m_s": 40.0}, "speed 56.57 m/s above envelope.max_speed_m_s 50 m/s"),
    ({"roll_rad": 0.8, "pitch_rad": 0.8}, "tilt 1.064 rad above envelope.max_tilt_rad 1.05 rad"),
    ({"q_rad_s": -7.0}, "body rate 7.00 rad/s above envelope.max_rate_rad_s 6 rad/s"),
    ({}, ""),
])
def test_violations_are_named(fields, message):
    assert envelope.violation(Envelope(), state(**fields)) == message


@pytest.mark.parametrize("doc, message", [
    ({"max_altitude_m": math.nan}, "envelope.max_altitude_m must be a finite number"),
    ({"max_speed_m_s": 0.0}, "envelope.max_speed_m_s must be > 0"),
    ({"min_altitude_m": 60.0}, "must be below max_altitude_m"),
    ({"min_control_rate_hz": 500.0, "max_control_rate_hz": 100.0}, "must not exceed"),
    ({"max_speed": 1.0}, "unknown key"),
])
def test_bad_envelopes_are_named(doc, message):
    with pytest.raises(EnvelopeError, match=message):
        envelope.from_mapping(doc)


def test_sequence_numbers_count_loss_and_late_frames_with_wraparound():
    st = SeqStats()
    for seq in [250, 251, 253, 254, 0, 3, 2, 3]:
        st.seen(seq)
    assert (st.received, st.lost, st.late) == (8, 1 + 1 + 2, 2)
    assert st.loss_share == pytest.approx(4 / 12)
