"""MAVLink 2 message signing (codec layer: bytes in, bytes out; the clock is passed in).

As the MAVLink 2 signing spec, pymavlink, PX4 v1.18 and ArduPilot do it:

* the key is 32 bytes, shared by both ends (a key file holds the 32 raw bytes, or
  64 hexadecimal characters, surrounding whitespace ignored);
* a signed frame has bit 0x01 of ``incompat_flags`` set and 13 bytes after its CRC:
  ``link_id`` (1 byte), a 48-bit ``timestamp`` in units of 10 us since
  2015-01-01T00:00:00Z (little-endian), and the first 6 bytes of
  ``SHA-256(secret_key + frame_up_to_and_including_timestamp)``;
* an incoming signed frame is accepted only if its signature is the key's
  (otherwise: ``bad_signature``, a frame signed with another key or altered) and its
  timestamp is later than the last one accepted on its stream
  ``(link_id, sysid, compid)``; a stream seen for the first time is accepted if its
  timestamp is at most one minute behind the local timestamp (otherwise:
  ``replayed``);
* an unsigned frame is refused (``unsigned``) except HEARTBEAT and RADIO_STATUS, the
  spec's allowlist (:attr:`Verdict.UNSIGNED_ALLOWED`: passed on, marked unsigned).

Checking has one ordering choice stricter than pymavlink's ``check_signature``: the
signature is verified *before* the stream's timestamp is advanced, so a frame with a
wrong signature and a timestamp far in the future cannot poison a stream (and then
make every genuine frame look replayed).

The local timestamp (used for what is sent) is the larger of the wall clock and the
newest accepted timestamp, and grows by at least one per frame sent.
"""

from __future__ import annotations

import contextlib
import enum
import hashlib
import os
import re
import struct
import tempfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from mavwire.errors import WireInputError

KEY_LEN = 32
SIGNATURE_LEN = 13
IFLAG_SIGNED = 0x01
EPOCH_UNIX_S = 1_420_070_400
"""2015-01-01T00:00:00Z as Unix time [s]: the signing timestamp's origin."""
NEW_STREAM_TOLERANCE = 60 * 100_000
"""A new stream may start at most one minute [10 us units] behind the local timestamp."""
UNSIGNED_ALLOWED = frozenset({0, 109})
"""Message ids accepted unsigned while signing is on: HEARTBEAT and RADIO_STATUS (the spec's allowlist)."""


class Verdict(enum.Enum):
    """What :meth:`Signer.check` found; the value is the counter's name."""

    OK = "ok"
    UNSIGNED_ALLOWED = "unsigned_allowed"
    UNSIGNED = "unsigned"
    BAD_SIGNATURE = "bad_signature"
    REPLAYED = "replayed"

    @property
    def accepted(self) -> bool:
        """Whether the frame may be passed on (signed with the key, or allowlisted unsigned)."""
        return self is Verdict.OK or self is Verdict.UNSIGNED_ALLOWED


@dataclass
class SigningCounts:
    """Incoming frames refused, by reason, and unsigned frames passed on (allowlist)."""

    unsigned: int = 0
    bad_signature: int = 0
    replayed: int = 0
    unsigned_allowed: int = 0

    @property
    def refused(self) -> int:
        return self.unsigned + self.bad_signature + self.replayed

    def as_dict(self) -> dict[str, int]:
        return {"unsigned": self.unsigned, "bad_signature": self.bad_signature, "replayed": self.replayed,
                "unsigned_allowed": self.unsigned_allowed}


def parse_key(data: bytes, source: str = "key") -> bytes:
    """A 32-byte key from a key file's contents ``data``: exactly 32 raw bytes, or 64
    hexadecimal digits (surrounding whitespace allowed); WireInputError naming ``source``."""
    if len(data) == KEY_LEN:
        return bytes(data)
    text = data.strip()
    if re.fullmatch(rb"[0-9a-fA-F]{64}", text):
        return bytes.fromhex(text.decode("ascii"))
    raise WireInputError(f"{source}: a signing key file holds 32 raw bytes or 64 hexadecimal characters "
                         f"(got {len(data)} bytes)")


def load_key(path: str | Path) -> bytes:
    """The signing key stored in file ``path`` (see :func:`parse_key`)."""
    try:
        data = Path(path).read_bytes()
    except OSError as exc:
        raise WireInputError(f"{path}: cannot read the signing key: {exc.strerror or exc}") from None
    return parse_key(data, str(path))


def store_key(path: str | Path, key: bytes) -> None:
    """Write ``key`` (32 bytes) to key file ``path`` atomically: into a new file of mode 0600 in
    the same directory, flushed to disk, then renamed over ``path``, so the file always holds
    either the old key or the new one, whole, readable by its owner only. Kept in the file's
    present form (64 hexadecimal characters and a newline if it holds them, else 32 raw
    bytes). WireInputError naming ``path`` when it cannot be written (the old file stays)."""
    if len(key) != KEY_LEN:
        raise WireInputError(f"a signing key has {KEY_LEN} bytes, got {len(key)}")
    path = Path(path)
    try:
        old = path.read_bytes()
    except OSError:
        old = b""
    data = (key.hex() + "\n").encode("ascii") if len(old) != KEY_LEN and old.strip() else bytes(key)
    tmp = None
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
        with os.fdopen(fd, "wb") as f:
            os.fchmod(f.fileno(), 0o600)
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
        tmp = None
        dir_fd = os.open(path.parent, os.O_RDONLY)
        try:
            os.fsync(dir_fd)
        finally:
            os.close(dir_fd)
    except OSError as exc:
        raise WireInputError(f"{path}: cannot store the signing key: {exc.strerror or exc}") from None
    finally:
        if tmp is not None:
            with contextlib.suppress(OSError):
                os.unlink(tmp)


def unix_to_signing_time(unix_s: float) -> int:
    """Unix time [s] as a signing timestamp [10 us since 2015-01-01 UTC] (0 before that)."""
    return max(0, int((unix_s - EPOCH_UNIX_S) * 100_000))


def _signature(key: bytes, signed_part: bytes) -> bytes:
    return hashlib.sha256(key + signed_part).digest()[:6]


class Signer:
    """Signs outgoing and checks incoming frames with one key.

    ``clock`` returns Unix time [s] (the wall clock in the runtime; a fake in tests).
    :attr:`counts` holds what :meth:`check` refused or let through unsigned.
    """

    def __init__(self, key: bytes, clock: Callable[[], float]) -> None:
        if len(key) != KEY_LEN:
            raise WireInputError(f"a signing key has {KEY_LEN} bytes, got {len(key)}")
        self.key = bytes(key)
        self._clock = clock
        self.timestamp = unix_to_signing_time(clock())
        """The local timestamp [10 us since 2015]: the last one sent, or newer."""
        self.streams: dict[tuple[int, int, int], int] = {}
        """Newest accepted timestamp per (link_id, sysid, compid)."""
        self.counts = SigningCounts()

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

    def verify(self, frame: bytes | bytearray) -> Verdict:
        """Check one whole MAVLink 2 frame (CRC already checked) against the key: OK, UNSIGNED,
        BAD_SIGNATURE or REPLAYED; updates the stream on success. Counts nothing."""
        if not frame[2] & IFLAG_SIGNED:
            return Verdict.UNSIGNED
        if len(frame) < 12 + frame[1] + SIGNATURE_LEN:
            return Verdict.BAD_SIGNATURE
        link_id = frame[-13]
        ts = int.from_bytes(frame[-12:-6], "little")
        if _signature(self.key, bytes(frame[:-6])) != frame[-6:]:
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

    def check(self, frame: bytes | bytearray) -> Verdict:
        """:meth:`verify` with the allowlist applied (UNSIGNED_ALLOWED for an unsigned HEARTBEAT
        or RADIO_STATUS) and the result counted in :attr:`counts` (OK is not counted)."""
        verdict = self.verify(frame)
        if verdict is Verdict.UNSIGNED and (frame[7] | frame[8] << 8 | frame[9] << 16) in UNSIGNED_ALLOWED:
            verdict = Verdict.UNSIGNED_ALLOWED
        if verdict is not Verdict.OK:
            setattr(self.counts, verdict.value, getattr(self.counts, verdict.value) + 1)
        return verdict
