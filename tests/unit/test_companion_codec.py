"""The MAVLink codec: round trips, and bad frames counted and dropped, never fatal."""

import math

import pytest

from companion.mavlink_io import MavlinkCodec, command_name, mavlink, result_name


def autopilot_bytes(*msgs):
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    return b"".join(m.pack(mav) for m in msgs)


def attitude(t_ms=1000):
    return mavlink.MAVLink_attitude_message(t_ms, 0.1, 0.2, 0.3, 0.01, 0.02, 0.03)


def test_setpoint_encodes_rates_thrust_and_the_echoed_time():
    codec = MavlinkCodec(1, 191)
    data = codec.set_attitude_target_rates(123456, 1, 1, (0.1, -0.2, 0.3), 0.45)
    (msg,) = MavlinkCodec(1, 1).decode(data, datagram=True)
    assert msg.get_type() == "SET_ATTITUDE_TARGET"
    assert (msg.get_srcSystem(), msg.get_srcComponent()) == (1, 191)
    assert msg.time_boot_ms == 123456 and msg.type_mask == 128
    assert (msg.target_system, msg.target_component) == (1, 1)
    assert list(msg.q) == [1.0, 0.0, 0.0, 0.0]
    assert (msg.body_roll_rate, msg.body_pitch_rate, msg.body_yaw_rate) == pytest.approx((0.1, -0.2, 0.3))
    assert msg.thrust == pytest.approx(0.45)


@pytest.mark.parametrize("bad", [(math.nan, 0.0, 0.0, 0.5), (0.0, 0.0, 0.0, math.inf)])
def test_non_finite_setpoints_are_refused_before_the_wire(bad):
    with pytest.raises(ValueError, match="non-finite setpoint"):
        MavlinkCodec(1, 191).set_attitude_target_rates(1, 1, 1, bad[:3], bad[3])


def test_garbage_and_corrupt_frames_are_counted_and_dropped():
    codec = MavlinkCodec(1, 191)
    good = autopilot_bytes(attitude(1000))
    corrupt = bytearray(good)
    corrupt[12] ^= 0xFF  # payload byte: CRC no longer matches
    msgs = codec.decode(b"\x01\x02\x03" + bytes(corrupt) + good, datagram=False)
    assert [m.time_boot_ms for m in msgs] == [1000]
    assert codec.bad_frames == 2


def test_a_truncated_datagram_does_not_swallow_the_next_one():
    codec = MavlinkCodec(1, 191)
    good = autopilot_bytes(attitude(1000))
    assert codec.decode(good[:-5], datagram=True) == []
    assert codec.bad_frames == 1
    assert [m.time_boot_ms for m in codec.decode(good, datagram=True)] == [1000]


def test_a_stream_frame_split_across_reads_is_reassembled():
    codec = MavlinkCodec(1, 191)
    good = autopilot_bytes(attitude(7))
    assert codec.decode(good[:10], datagram=False) == []
    assert [m.time_boot_ms for m in codec.decode(good[10:], datagram=False)] == [7]
    assert codec.bad_frames == 0


def test_command_and_result_names():
    assert command_name(176) == "DO_SET_MODE" and command_name(400) == "COMPONENT_ARM_DISARM"
    assert result_name(1) == "TEMPORARILY_REJECTED" and result_name(99) == "result 99"


def test_ids_outside_mavlink_range_are_refused():
    with pytest.raises(ValueError, match="1..255"):
        MavlinkCodec(0, 191)


def test_packed_messages_take_consecutive_sequence_numbers():
    codec = MavlinkCodec(1, 191)
    frames = [codec.heartbeat(18, 8), codec.command_long(1, 1, 400, (1.0,)),
              codec.set_attitude_target_rates(5, 1, 1, (0.0, 0.0, 0.0), 0.3)]
    assert [f[4] for f in frames] == [0, 1, 2]  # byte 4 of a MAVLink 2 frame is its seq


def test_a_session_codec_decodes_only_what_the_companion_handles():
    from companion.mavlink_io import HANDLED

    tx = mavlink.MAVLink(None, 1, 1)
    datagram = (mavlink.MAVLink_highres_imu_message(1, *([0.0] * 13), 0, 0).pack(tx)
                + mavlink.MAVLink_attitude_message(7, 0.1, 0.0, 0.0, 0.0, 0.0, 0.0).pack(tx))
    msgs = MavlinkCodec(1, 191, HANDLED).decode(datagram, datagram=True)
    assert [m.get_type() for m in msgs] == ["ATTITUDE"]
    assert [m.get_type() for m in MavlinkCodec(1, 191).decode(datagram, datagram=True)] == ["HIGHRES_IMU", "ATTITUDE"]
