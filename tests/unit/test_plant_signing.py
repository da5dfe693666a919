"""MAVLink 2 signing in the plant's codec: keys, signing, and what the decoder refuses."""

from __future__ import annotations

import pytest

from mavwire.codec import Encoder, InputStats, mavlink
from mavwire.errors import WireInputError
from mavwire.signing import EPOCH_UNIX_S, Signer, parse_key, unix_to_signing_time
from sitl_plant.mavlink_io import DatagramDecoder

KEY = bytes(range(32))
OTHER = bytes(range(1, 33))
NOW = EPOCH_UNIX_S + 365 * 86400.0


class Clock:
    def __init__(self, t: float = NOW) -> None:
        self.t = t

    def __call__(self) -> float:
        return self.t


def arm() -> mavlink.MAVLink_command_long_message:
    return mavlink.MAVLink_command_long_message(1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)


def test_key_formats() -> None:
    assert parse_key(KEY) == KEY
    assert parse_key(KEY.hex().encode() + b"\n") == KEY
    with pytest.raises(WireInputError, match="32 raw bytes or 64 hex"):
        parse_key(b"too short")
    with pytest.raises(WireInputError, match="32 raw bytes or 64 hex"):
        parse_key(b"z" * 64)


def test_timestamp_units_and_monotonic() -> None:
    assert unix_to_signing_time(EPOCH_UNIX_S + 1.0) == 100_000
    clock = Clock()
    s = Signer(KEY, clock)
    a = s.next_timestamp()
    clock.t -= 10.0  # the wall clock steps back: timestamps still grow
    assert s.next_timestamp() == a + 1


def test_signed_frames_round_trip_and_pymavlink_accepts_them() -> None:
    signer = Signer(KEY, Clock())
    frame = Encoder(1, 1, signer, link_id=3).pack(arm())
    assert frame[2] & 1 and frame[-13] == 3
    stats = InputStats()
    msgs = DatagramDecoder(stats, Signer(KEY, Clock())).decode(frame)
    assert [m.get_type() for m in msgs] == ["COMMAND_LONG"]
    # The reference implementation checks the same signature.
    ref = mavlink.MAVLink(None)
    ref.signing.secret_key = KEY
    ref.signing.timestamp = unix_to_signing_time(NOW) - 10
    assert ref.decode(bytearray(frame)).get_signed()


def test_scalar_and_payload_frames_are_signed_too() -> None:
    enc = Encoder(1, 1, Signer(KEY, Clock()))
    frame = enc.pack_scalars(mavlink.MAVLink_attitude_message, 10, 0.1, 0.2, 0.3, 0.0, 0.0, 0.0)
    assert [m.get_type() for m in DatagramDecoder(InputStats(), Signer(KEY, Clock())).decode(frame)] == ["ATTITUDE"]


def test_refusals_are_counted() -> None:
    stats = InputStats()
    dec = DatagramDecoder(stats, Signer(KEY, Clock()))
    unsigned = Encoder(42, 1).pack(arm())
    forged = Encoder(42, 1, Signer(OTHER, Clock())).pack(arm())
    good = Encoder(42, 1, Signer(KEY, Clock())).pack(arm())
    assert dec.decode(unsigned) == [] and stats.unsigned == 1
    assert dec.decode(forged) == [] and stats.bad_signature == 1
    assert len(dec.decode(good)) == 1
    assert dec.decode(good) == [] and stats.replayed == 1
    heartbeat = Encoder(42, 1).pack(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3))
    assert [m.get_type() for m in dec.decode(heartbeat)] == ["HEARTBEAT"]
    assert stats.dropped == 3


def test_a_forged_future_timestamp_does_not_poison_the_stream() -> None:
    stats = InputStats()
    clock = Clock()
    dec = DatagramDecoder(stats, Signer(KEY, clock))
    future = Clock(NOW + 1e6)
    forged = Encoder(42, 1, Signer(OTHER, future)).pack(arm())
    assert dec.decode(forged) == []
    assert len(dec.decode(Encoder(42, 1, Signer(KEY, clock)).pack(arm()))) == 1


def test_an_old_new_stream_is_refused() -> None:
    stats = InputStats()
    dec = DatagramDecoder(stats, Signer(KEY, Clock()))
    old = Encoder(42, 1, Signer(KEY, Clock(NOW - 120.0))).pack(arm())
    assert dec.decode(old) == [] and stats.replayed == 1


def test_without_a_key_signed_frames_are_read() -> None:
    frame = Encoder(42, 1, Signer(OTHER, Clock())).pack(arm())
    assert [m.get_type() for m in DatagramDecoder(InputStats()).decode(frame)] == ["COMMAND_LONG"]


def test_out_of_range_integers_are_clamped_when_packed() -> None:
    enc = Encoder(1, 1, saturate=True)
    msg = mavlink.MAVLink_global_position_int_message(0, 0, 0, 0, 0, 40000.0, -1e9, float("nan"), 70000)
    out = DatagramDecoder(InputStats()).decode(enc.pack(msg))[0]
    assert (out.vx, out.vy, out.vz, out.hdg) == (32767, -32768, 0, 65535)
    frame = enc.pack_scalars(mavlink.MAVLink_local_position_ned_message, -5, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    assert DatagramDecoder(InputStats()).decode(frame)[0].time_boot_ms == 0


def test_floats_beyond_float32_become_infinite_when_packed() -> None:
    enc = Encoder(1, 1, saturate=True)
    frame = enc.pack_scalars(mavlink.MAVLink_local_position_ned_message, 1, -1e51, 3e50, 0.0, 0.0, 0.0, 0.0)
    out = DatagramDecoder(InputStats()).decode(frame)[0]
    assert out.x == float("-inf") and out.y == float("inf")
    msg = mavlink.MAVLink_vfr_hud_message(1e300, 0.0, 0, 0, 0.0, 0.0)
    assert DatagramDecoder(InputStats()).decode(enc.pack(msg))[0].airspeed == float("inf")
