"""MAVLink 2 message signing (codec layer: bytes in, bytes out; the clock is passed in).

The frame layout is the MAVLink 2 specification's (as pymavlink, PX4 and ArduPilot
implement it): a signed frame has bit 0x01 of ``incompat_flags`` set and 13 bytes
after its CRC: ``link_id`` (1 byte), a 48-bit ``timestamp`` in units of 10 us since
2015-01-01T00:00:00Z (little-endian), and the first 6 bytes of
``SHA-256(secret_key + frame_up_to_and_including_timestamp)``.

Checking follows the specification's rules with one ordering choice stricter than
pymavlink's ``check_signature``: the signature is verified *before* the stream's
timestamp is advanced, so a frame with a wrong signature and a timestamp far in the
future cannot poison a stream (and then make every genuine frame look replayed).

* A frame is accepted when its signature matches the key and its timestamp is newer
  than the last one accepted on its stream ``(link_id, sysid, compid)``; a stream seen
  for the first time is accepted if its timestamp is at most one minute behind the
  local timestamp.
* The local timestamp (used for what is sent) is the larger of the wall clock and
  the newest accepted timestamp, and grows by at least one per frame sent.
"""

from __future__ import annotations

import enum
import hashlib
import re
import struct
from collections.abc import Callable
from pathlib import Path

KEY_LEN = 32
SIGNATURE_LEN = 13
IFLAG_SIGNED = 0x01
EPOCH_UNIX_S = 1_420_070_400
"""2015-01-01T00:00:00Z as Unix time [s]: the signing timestamp's origin."""
NEW_STREAM_TOLERANCE = 60 * 100_000
"""A new stream may start at most one minute [10 us units] behind the local timestamp."""
UNSIGNED_ALLOWED = frozenset({0, 109})
"""Message ids accepted unsigned while signing is on: HEARTBEAT and RADIO_STATUS (the spec's allowlist)."""


class SigningError(ValueError):
    """A signing key is missing, unreadable or malformed."""


class Verdict(enum.Enum):
    OK = "ok"
    UNSIGNED = "unsigned"
    BAD_SIGNATURE = "bad_signature"
    REPLAYED = "replayed"


def parse_key(data: bytes, source: str = "key") -> bytes:
    """A 32-byte key from ``data``: exactly 32 raw bytes, or 64 hexadecimal digits (surrounding whitespace allowed)."""
    if len(data) == KEY_LEN:
        return bytes(data)
    text = data.strip()
    if re.fullmatch(rb"[0-9a-fA-F]{64}", text):
        return bytes.fromhex(text.decode("ascii"))
    raise SigningError(f"{source}: a signing key must be 32 raw bytes or 64 hex digits, got {len(data)} bytes "
                       "that are neither")


def load_key(path: str | Path) -> bytes:
    """The signing key stored in file ``path`` (see :func:`parse_key`)."""
    try:
        data = Path(path).read_bytes()
    except OSError as exc:
        raise SigningError(f"cannot read signing key {path}: {exc.strerror or exc}") from None
    return parse_key(data, str(path))


def unix_to_signing_time(unix_s: float) -> int:
    """Unix time [s] as a signing timestamp [10 us since 2015-01-01 UTC] (0 before that)."""
    return max(0, int((unix_s - EPOCH_UNIX_S) * 100_000))


def _signature(key: bytes, signed_part: bytes) -> bytes:
    return hashlib.sha256(key + signed_part).digest()[:6]


class Signer:
    """Signs outgoing and checks incoming frames with one key.

    ``clock`` returns Unix time [s] (the wall clock in the runtime; a fake in tests).
    Counters: ``accepted``, ``unsigned``, ``bad_signature``, ``replayed``.
    """

    def __init__(self, key: bytes, clock: Callable[[], float]) -> None:
        if len(key) != KEY_LEN:
            raise SigningError(f"a signing key has {KEY_LEN} bytes, got {len(key)}")
        self.key = bytes(key)
        self._clock = clock
        self.timestamp = unix_to_signing_time(clock())
        self.streams: dict[tuple[int, int, int], int] = {}
        """Newest accepted timestamp per (link_id, sysid, compid)."""

    def next_timestamp(self) -> int:
        """The timestamp of the next frame sent: monotonic, at least the wall clock."""
        self.timestamp = max(self.timestamp + 1, unix_to_signing_time(self._clock()))
        return self.timestamp

    def append_signature(self, frame_with_flag: bytes, link_id: int) -> bytes:
        """``frame_with_flag`` (a whole MAVLink 2 frame whose header has the signed flag, its CRC
        computed with it) followed by its signature block for ``link_id`` (0..255)."""
        ts = self.next_timestamp()
        head = frame_with_flag + struct.pack("<BQ", link_id & 0xFF, ts)[:7]
        return head + _signature(self.key, head)

    def verify(self, frame: bytes) -> Verdict:
        """Check one whole MAVLink 2 frame (CRC already checked); updates the stream on success."""
        if len(frame) < 12 + SIGNATURE_LEN or not frame[2] & IFLAG_SIGNED:
            return Verdict.UNSIGNED
        link_id = frame[-13]
        ts = int.from_bytes(frame[-12:-6], "little")
        if _signature(self.key, frame[:-6]) != frame[-6:]:
            return Verdict.BAD_SIGNATURE
        stream = (link_id, frame[5], frame[6])
        last = self.streams.get(stream)
        if last is not None and ts <= last:
            return Verdict.REPLAYED
        if last is None and ts + NEW_STREAM_TOLERANCE < self.timestamp:
            return Verdict.REPLAYED
        self.streams[stream] = ts
        self.timestamp = max(self.timestamp, ts)
        return Verdict.OK
