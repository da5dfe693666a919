"""MAVLink 2 message signing on the companion's side (codec layer, no I/O but the key file).

As the MAVLink 2 signing spec, PX4 v1.18 and ArduPilot do it:

* the key is 32 bytes, shared with the autopilot (``--signing-key FILE``: the file
  holds the 32 raw bytes, or 64 hexadecimal characters, surrounding whitespace
  ignored);
* every outgoing frame is signed: ``link_id`` (one byte), a 48-bit timestamp in
  10 us units since 2015-01-01 00:00 UTC that never repeats or goes back on a link,
  and the first 6 bytes of SHA-256(key + header + payload + CRC + link_id + timestamp);
* an incoming signed frame is accepted only if its signature is the key's
  (otherwise: ``bad_signature``, a frame signed with another key or altered) and
  its timestamp is later than the last one accepted from the same
  (link_id, sysid, compid) stream, and a new stream's no more than 60 s behind the
  newest timestamp seen (otherwise: ``replayed``);
* an unsigned frame is refused (``unsigned``) except HEARTBEAT and RADIO_STATUS,
  the spec's allowlist, which are passed on marked unsigned: the session never acts
  on them (see companion.session).

The order matters where pymavlink's own check has it the other way round: the
signature is verified before the stream's timestamp is advanced, so a forged frame
with a far-future timestamp cannot lock out the real stream.
"""

from __future__ import annotations

import hashlib
import time
from dataclasses import dataclass, field
from pathlib import Path

from companion.errors import InputError

KEY_BYTES = 32
SIGNATURE_BLOCK_BYTES = 13
EPOCH_2015_UNIX_S = 1420070400
"""2015-01-01 00:00:00 UTC as a Unix time [s]."""
NEW_STREAM_MAX_BEHIND = 60 * 100_000
"""A new stream's first timestamp may be this far behind the newest one seen [10 us] (60 s)."""
UNSIGNED_ALLOWED = frozenset({0, 109})
"""HEARTBEAT (0) and RADIO_STATUS (109): accepted unsigned, as the spec allows."""


def key_from_bytes(data: bytes, source: str) -> bytes:
    """The 32-byte key in a key file's contents (raw, or 64 hex characters); InputError naming ``source``."""
    text = data.strip()
    if len(data) == KEY_BYTES:
        return bytes(data)
    if len(text) == 2 * KEY_BYTES:
        try:
            return bytes.fromhex(text.decode("ascii"))
        except (UnicodeDecodeError, ValueError):
            pass
    raise InputError(f"{source}: a signing key file holds 32 raw bytes or 64 hexadecimal characters "
                     f"(got {len(data)} bytes)")


def load_key(path: str | Path) -> bytes:
    """Read a signing key file (see :func:`key_from_bytes`)."""
    try:
        data = Path(path).read_bytes()
    except OSError as exc:
        raise InputError(f"{path}: cannot read the signing key: {exc.strerror or exc}") from None
    return key_from_bytes(data, str(path))


def now_timestamp(unix_s: float | None = None) -> int:
    """A signing timestamp [10 us since 2015-01-01 UTC] for ``unix_s`` (default: now)."""
    t = time.time() if unix_s is None else unix_s
    return max(0, int((t - EPOCH_2015_UNIX_S) * 100_000))


def signature(key: bytes, frame_without_signature: bytes, link_id: int, timestamp: int) -> bytes:
    """The 6-byte signature of a MAVLink 2 frame (header to CRC) for ``link_id`` and ``timestamp``."""
    h = hashlib.sha256()
    h.update(key)
    h.update(frame_without_signature)
    h.update(bytes((link_id,)))
    h.update(timestamp.to_bytes(6, "little"))
    return h.digest()[:6]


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


@dataclass
class Verifier:
    """Checks incoming frames against one key (see the module doc)."""

    key: bytes
    counts: SigningCounts = field(default_factory=SigningCounts)
    newest: int = 0
    """Newest accepted timestamp [10 us since 2015]."""
    streams: dict[tuple[int, int, int], int] = field(default_factory=dict)

    def check(self, frame: bytes | bytearray) -> bool | None:
        """For one whole MAVLink 2 frame: True (signed with the key, fresh), None (unsigned
        but allowlisted: pass on, marked unsigned) or False (refused, counted)."""
        msgid = frame[7] | frame[8] << 8 | frame[9] << 16
        if not frame[2] & 0x01:
            if msgid in UNSIGNED_ALLOWED:
                self.counts.unsigned_allowed += 1
                return None
            self.counts.unsigned += 1
            return False
        if len(frame) < 12 + frame[1] + SIGNATURE_BLOCK_BYTES:
            self.counts.bad_signature += 1
            return False
        body = bytes(frame[:-SIGNATURE_BLOCK_BYTES])
        link_id = frame[-13]
        timestamp = int.from_bytes(frame[-12:-6], "little")
        if signature(self.key, body, link_id, timestamp) != bytes(frame[-6:]):
            self.counts.bad_signature += 1
            return False
        stream = (link_id, frame[5], frame[6])
        last = self.streams.get(stream)
        if (last is not None and timestamp <= last) or (last is None and timestamp + NEW_STREAM_MAX_BEHIND < self.newest):
            self.counts.replayed += 1
            return False
        self.streams[stream] = timestamp
        self.newest = max(self.newest, timestamp)
        return True
