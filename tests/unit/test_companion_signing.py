"""MAVLink 2 signing on the companion's side: key files, and the checks of incoming frames
(pymavlink signs the frames, as an autopilot would)."""

from __future__ import annotations

import time

import pytest

from companion.mavlink_io import MSG_ATTITUDE, MSG_HEARTBEAT, MavlinkCodec, mavlink
from mavwire import signing
from mavwire.errors import WireInputError

KEY = bytes(range(32))
OTHER = bytes(range(1, 33))


def signer(key: bytes, timestamp: int | None = None, link_id: int = 0) -> mavlink.MAVLink:
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    mav.signing.secret_key = key
    mav.signing.sign_outgoing = True
    mav.signing.link_id = link_id
    mav.signing.timestamp = signing.unix_to_signing_time(time.time()) if timestamp is None else timestamp
    return mav


def attitude(mav: mavlink.MAVLink, t_ms: int = 1) -> bytes:
    return mav.attitude_encode(t_ms, 0.1, 0.0, 0.0, 0.0, 0.0, 0.0).pack(mav)


def heartbeat(mav: mavlink.MAVLink) -> bytes:
    return mav.heartbeat_encode(2, 12, 1, 0, 4, 3).pack(mav)


def test_key_files_raw_or_hex(tmp_path):
    raw = tmp_path / "raw.key"
    raw.write_bytes(KEY)
    hexed = tmp_path / "hex.key"
    hexed.write_text(KEY.hex() + "\n")
    assert signing.load_key(raw) == signing.load_key(hexed) == KEY


@pytest.mark.parametrize("content", [b"short", b"zz" * 32, bytes(33)])
def test_bad_key_files_are_named(tmp_path, content):
    path = tmp_path / "bad.key"
    path.write_bytes(content)
    with pytest.raises(WireInputError, match=r"bad.key: a signing key file holds 32 raw bytes or 64 hexadecimal"):
        signing.load_key(path)


def test_missing_key_file_is_named(tmp_path):
    with pytest.raises(WireInputError, match=r"nokey: cannot read the signing key"):
        signing.load_key(tmp_path / "nokey")


def test_signed_frames_are_accepted_and_marked():
    codec = MavlinkCodec(1, 191, signing_key=KEY)
    msgs = codec.decode(attitude(signer(KEY)), datagram=True)
    assert [m.get_msgId() for m in msgs] == [MSG_ATTITUDE] and msgs[0].get_signed()
    assert codec.verifier.counts.refused == 0


def test_unsigned_foreign_key_and_replayed_frames_are_refused_and_counted():
    codec = MavlinkCodec(1, 191, signing_key=KEY)
    good = signer(KEY)
    first = attitude(good)
    assert codec.decode(first, datagram=True)
    unsigned = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    assert codec.decode(attitude(unsigned), datagram=True) == []
    assert codec.decode(attitude(signer(OTHER)), datagram=True) == []
    assert codec.decode(first, datagram=True) == []          # the same frame again
    assert codec.decode(first, datagram=False) == []         # and through the stream parser
    c = codec.verifier.counts
    assert (c.unsigned, c.bad_signature, c.replayed) == (1, 1, 2)
    assert codec.decode(attitude(good, 2), datagram=True)    # the real stream goes on


def test_unsigned_heartbeat_passes_marked_unsigned():
    codec = MavlinkCodec(1, 191, signing_key=KEY)
    msgs = codec.decode(heartbeat(mavlink.MAVLink(None, srcSystem=1, srcComponent=1)), datagram=True)
    assert [m.get_msgId() for m in msgs] == [MSG_HEARTBEAT] and not msgs[0].get_signed()
    assert codec.verifier.counts.unsigned_allowed == 1


def test_a_forged_far_future_timestamp_cannot_lock_out_the_real_stream():
    codec = MavlinkCodec(1, 191, signing_key=KEY)
    forged = bytearray(attitude(signer(OTHER, timestamp=signing.unix_to_signing_time(time.time()) + 10**12)))
    assert codec.decode(bytes(forged), datagram=True) == []
    assert codec.decode(attitude(signer(KEY)), datagram=True)


def test_an_old_recording_is_refused_as_a_new_stream():
    codec = MavlinkCodec(1, 191, signing_key=KEY)
    old = attitude(signer(KEY, timestamp=signing.unix_to_signing_time(time.time()) - 3600 * 100_000))
    assert codec.decode(old, datagram=True) == []
    assert codec.verifier.counts.replayed == 1


def test_outgoing_frames_are_signed_with_the_key_and_increasing_timestamps():
    codec = MavlinkCodec(1, 191, signing_key=KEY, link_id=7)
    rx = mavlink.MAVLink(None)
    rx.signing.secret_key = KEY
    frames = [codec.heartbeat(18, 8) for _ in range(3)]
    stamps = [int.from_bytes(f[-12:-6], "little") for f in frames]
    assert all(f[2] & 0x01 and f[-13] == 7 for f in frames)
    assert stamps == sorted(set(stamps))
    now = signing.unix_to_signing_time(time.time())
    assert abs(stamps[0] - now) < 100_000  # within 1 s of now, 10 us units since 2015
    for f in frames:
        assert rx.decode(bytearray(f)).get_signed()
