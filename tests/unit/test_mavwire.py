"""The shared wire layer: frames as pymavlink makes them, signing, drop counts, endpoints."""

from __future__ import annotations

import math
import struct

import pytest

from companion.mavlink_io import MavlinkCodec
from mavwire.codec import Encoder, FrameParser, InputStats, mavlink, message_from_wire, split_v2
from mavwire.errors import WireInputError
from mavwire.link import parse_endpoint
from mavwire.signing import Signer, Verdict, unix_to_signing_time
from sitl_plant.mavlink_io import DatagramDecoder

KEY = bytes(range(32))
NOW = 1.7e9


def _pymavlink(signed_at: int | None = None, link_id: int = 0) -> mavlink.MAVLink:
    mav = mavlink.MAVLink(None, srcSystem=42, srcComponent=191)
    if signed_at is not None:
        mav.signing.secret_key = KEY
        mav.signing.sign_outgoing = True
        mav.signing.link_id = link_id
        mav.signing.timestamp = signed_at
    return mav


def _setpoint(mav: mavlink.MAVLink) -> bytes:
    msg = mav.set_attitude_target_encode(1234, 1, 1, 128, (1.0, 0.0, 0.0, 0.0), 0.1, -0.2, 0.3, 0.55)
    buf = msg.pack(mav)
    mav.seq = (mav.seq + 1) & 0xFF
    return buf


def test_frames_are_pymavlinks_bytes_unsigned_and_signed():
    codec = MavlinkCodec(42, 191)
    ref = _pymavlink()
    for _ in range(300):  # across the sequence number's wrap
        assert codec.set_attitude_target_rates(1234, 1, 1, (0.1, -0.2, 0.3), 0.55) == _setpoint(ref)
    enc = Encoder(42, 191, Signer(KEY, lambda: NOW), link_id=7)
    ref = _pymavlink(signed_at=unix_to_signing_time(NOW) + 1, link_id=7)
    for _ in range(3):  # the timestamp grows by one per frame at a standing clock, as pymavlink's
        msg = mavlink.MAVLink_set_attitude_target_message(1234, 1, 1, 128, (1.0, 0.0, 0.0, 0.0), 0.1, -0.2, 0.3, 0.55)
        assert enc.pack(msg) == _setpoint(ref)


def test_an_out_of_range_field_raises_unless_the_encoder_saturates():
    msg = mavlink.MAVLink_global_position_int_message(0, 0, 0, 0, 0, 40000.0, 0, 0, 0)
    with pytest.raises(struct.error):
        Encoder(1, 1).pack(msg)
    assert DatagramDecoder(InputStats()).decode(Encoder(1, 1, saturate=True).pack(msg))[0].vx == 32767


def test_pack_scalars_clamps_array_values_by_their_own_type():
    """ODOMETRY's values out of range in its arrays and in the uint8/int8 fields after them."""
    cls = mavlink.MAVLink_odometry_message
    values = (2**70, 1.0, 2.0, 3.0, 1e40, -1e40, math.nan, 0.5, 4.0, 5.0, 6.0, 0.1, 0.2, 0.3,
              *([1e39] * 21), *([-1e39] * 21), 300, -4, 2.6, 999, -200)
    a, b = Encoder(1, 1, saturate=True), Encoder(1, 1, saturate=True)
    assert a.pack_scalars(cls, *values) == b.pack(message_from_wire(cls, values))
    msg = DatagramDecoder(InputStats()).decode(a.pack_scalars(cls, *values))[0]
    assert msg.time_usec == 2**64 - 1 and msg.q[:2] == [math.inf, -math.inf]
    assert msg.pose_covariance == [math.inf] * 21 and msg.velocity_covariance == [-math.inf] * 21
    assert (msg.frame_id, msg.child_frame_id, msg.reset_counter, msg.estimator_type, msg.quality) == (255, 0, 3, 255,
                                                                                                        -128)


@pytest.mark.parametrize("tc1, ts1", [(0, 0), (0, 1), (1, 0), (-1, 0), (1 << 40, 0), (0, 1 << 56)])
@pytest.mark.parametrize("signed", [False, True])
def test_pack_scalars_trims_trailing_zeros_as_pymavlink_down_to_one_byte(tc1, ts1, signed):
    def encoder() -> Encoder:
        return Encoder(1, 1, Signer(KEY, lambda: NOW) if signed else None)

    cls = mavlink.MAVLink_timesync_message
    frame = encoder().pack_scalars(cls, tc1, ts1)
    assert frame == encoder().pack(cls(tc1, ts1))
    assert frame[1] == max(1, len(cls.unpacker.pack(tc1, ts1).rstrip(b"\0")))


def test_message_from_wire_regroups_arrays_and_keeps_char_arrays_whole():
    q = (0.5, 0.5, -0.5, 0.5)
    m = message_from_wire(mavlink.MAVLink_attitude_target_message, (7, *q, 0.1, 0.2, 0.3, 0.6, 4))
    assert (m.time_boot_ms, m.q, m.body_roll_rate, m.body_yaw_rate, m.thrust, m.type_mask) == (7, list(q), 0.1, 0.3,
                                                                                                0.6, 4)
    text = message_from_wire(mavlink.MAVLink_statustext_message, (6, b"hello", 9, 2))
    assert (text.severity, text.id, text.chunk_seq) == (6, 9, 2)
    assert Encoder(1, 1).pack(text) == Encoder(1, 1).pack(mavlink.MAVLink_statustext_message(6, b"hello", 9, 2))
    with pytest.raises(ValueError, match="ATTITUDE_TARGET: 8 values for 10"):
        message_from_wire(mavlink.MAVLink_attitude_target_message, (7, *q, 0.1, 0.2, 0.3))


def test_signing_verdicts_and_counts():
    signer = Signer(KEY, lambda: NOW)
    good = Encoder(42, 1, Signer(KEY, lambda: NOW)).pack(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3))
    plain = Encoder(42, 1)
    heartbeat = plain.pack(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3))
    command = plain.pack(mavlink.MAVLink_command_long_message(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0))
    assert [signer.check(f) for f in (good, good, heartbeat, command)] == [
        Verdict.OK, Verdict.REPLAYED, Verdict.UNSIGNED_ALLOWED, Verdict.UNSIGNED]
    forged = bytearray(good)
    forged[-1] ^= 1
    assert signer.check(forged) is Verdict.BAD_SIGNATURE
    assert signer.counts.as_dict() == {"unsigned": 1, "bad_signature": 1, "replayed": 1, "unsigned_allowed": 1}
    assert signer.counts.refused == 3


def test_the_parser_counts_bad_and_cut_frames_and_keeps_a_stream_s_partial_frame():
    frame = Encoder(1, 1).pack(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3))
    assert split_v2(frame + frame) == [frame, frame] and split_v2(frame[:-1]) is None
    stats = InputStats()
    datagrams = FrameParser(stats, datagram=True)
    assert datagrams.parse(frame[:-3]) == [] and stats.truncated == 1
    assert [m.get_type() for m in datagrams.parse(frame)] == ["HEARTBEAT"]
    bad = bytearray(frame)
    bad[-1] ^= 0xFF
    assert datagrams.parse(bytes(bad)) == [] and stats.bad_frames == 1
    stream = FrameParser(InputStats(), datagram=False)
    assert stream.parse(frame[:5]) == [] and [m.get_type() for m in stream.parse(frame[5:])] == ["HEARTBEAT"]


def test_the_plant_refuses_endpoints_that_are_not_udp():
    with pytest.raises(WireInputError, match=r"^tcp:127.0.0.1:5760: not a UDP endpoint"):
        parse_endpoint("tcp:127.0.0.1:5760", udp_only=True)
    assert parse_endpoint("udp:14540").kind == "udpin" and str(parse_endpoint("udpout::9")) == "udpout::9"
