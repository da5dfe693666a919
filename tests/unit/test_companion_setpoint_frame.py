"""The companion's SET_ATTITUDE_TARGET frames are the bytes pymavlink's packer gives."""

from __future__ import annotations

import random

import pytest

from companion.mavlink_io import TYPE_MASK_RATES_THRUST, MavlinkCodec, mavlink

IDENTITY = (1.0, 0.0, 0.0, 0.0)


def _reference(ref: mavlink.MAVLink, t_ms: int, ts: int, tc: int, rates: tuple[float, float, float],
               thrust: float) -> bytes:
    frame = ref.set_attitude_target_encode(t_ms & 0xFFFFFFFF, ts, tc, TYPE_MASK_RATES_THRUST, IDENTITY, *rates,
                                           thrust).pack(ref)
    ref.seq = (ref.seq + 1) & 0xFF
    return frame


def test_frames_match_pymavlink_over_random_values_and_sequence_wrap() -> None:
    rng = random.Random(3)
    codec = MavlinkCodec(7, 191)
    ref = mavlink.MAVLink(None, srcSystem=7, srcComponent=191)
    specials = [0.0, -0.0, 1e-45, 1.0, -1.0, 3.4e38]
    for _ in range(2000):  # > 256 frames: the sequence number wraps several times
        t_ms = rng.choice([0, 1, 2**32 - 1, 2**32 + 5, rng.randrange(2**40)])
        ts, tc = rng.randrange(256), rng.randrange(256)
        rates = tuple(rng.choice(specials + [rng.uniform(-5.0, 5.0)]) for _ in range(3))
        thrust = rng.choice(specials + [rng.uniform(0.0, 1.0)])
        assert codec.set_attitude_target_rates(t_ms, ts, tc, rates, thrust) == _reference(ref, t_ms, ts, tc, rates,
                                                                                           thrust)


def test_all_zero_payload_is_trimmed_as_pymavlink_does() -> None:
    codec = MavlinkCodec(1, 1)
    ref = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    got = codec.set_attitude_target_rates(0, 0, 0, (0.0, 0.0, 0.0), 0.0)
    assert got == _reference(ref, 0, 0, 0, (0.0, 0.0, 0.0), 0.0)
    decoded = mavlink.MAVLink(None).decode(bytearray(got))
    assert decoded.type_mask == TYPE_MASK_RATES_THRUST and list(decoded.q) == list(IDENTITY)


def test_non_finite_setpoint_is_refused() -> None:
    with pytest.raises(ValueError, match="non-finite setpoint"):
        MavlinkCodec(1, 1).set_attitude_target_rates(0, 1, 1, (float("nan"), 0.0, 0.0), 0.5)
