"""MAVLink 2 codec shared by both ends of the wire: bytes <-> pymavlink messages (no I/O).

Uses pymavlink's generated ``common`` dialect directly, one parser and one encoder
per link, never mavutil's module globals. ``MAVLINK20`` must be set before the
dialect is imported, which this module does: import ``mavlink`` from here.

* :func:`split_v2` - a datagram of whole MAVLink 2 frames split by their length
  bytes (the fast path of both decoders; anything else goes to the full parser);
* :class:`FrameParser` - pymavlink's parser made robust for hostile input: what it
  cannot use is counted in :class:`InputStats` and dropped; on datagram links a
  partial frame left at the end of a datagram is dropped (and counted) too, so
  that it cannot swallow the next datagram;
* :class:`SeqStats` - the sequence numbers received from one sender: link loss;
* :class:`Encoder` - packs messages with the link's own sequence numbers, as
  pymavlink's ``send`` does (receivers count link loss from gaps in them), signed
  when given a :class:`~mavwire.signing.Signer`.

Drops are counted by class in :class:`InputStats`:

=================  =====================================================
``bad_frames``     CRC errors, bytes that are not MAVLink, bad prefixes
``truncated``      a frame cut off at the end of a datagram
``mavlink1``       MAVLink 1 frames (where only MAVLink 2 is spoken)
``unknown_id``     message ids the dialect does not know
``wrong_target``   commands, setpoints or parameter requests for another system
``invalid``        well-formed messages with unusable fields (NaN, out of range)
``unsigned``       signing on: unsigned frames other than HEARTBEAT / RADIO_STATUS
``bad_signature``  signing on: a signature not made with the key (forged, re-signed)
``replayed``       signing on: a timestamp not newer than its stream's last
=================  =====================================================
"""

from __future__ import annotations

import logging
import math
import os
import struct
from collections.abc import Sequence
from dataclasses import dataclass, fields
from typing import TypeAlias

os.environ["MAVLINK20"] = "1"

from pymavlink.dialects.v20 import common as mavlink  # noqa: E402  (MAVLINK20 must be set first)

from mavwire.signing import IFLAG_SIGNED, SIGNATURE_LEN, Signer  # noqa: E402

Message: TypeAlias = mavlink.MAVLink_message
log = logging.getLogger(__name__)

FRAME_OVERHEAD = 12
"""Bytes of an unsigned MAVLink 2 frame around its payload: 10 of header, 2 of CRC."""


def frame_msgid(frame: bytes | bytearray) -> int:
    """The 24-bit message id of a whole MAVLink 2 frame."""
    return frame[7] | frame[8] << 8 | frame[9] << 16


def split_v2(data: bytes | bytearray) -> list[bytes | bytearray] | None:
    """``data`` as whole MAVLink 2 frames (signed or not), split by their length bytes;
    None when it is anything else (bad prefix, unknown incompat flags, a cut frame)."""
    frames = []
    i, n = 0, len(data)
    while i < n:
        if n - i < FRAME_OVERHEAD or data[i] != mavlink.PROTOCOL_MARKER_V2 or data[i + 2] & ~IFLAG_SIGNED:
            return None
        end = i + FRAME_OVERHEAD + data[i + 1] + (SIGNATURE_LEN if data[i + 2] & IFLAG_SIGNED else 0)
        if end > n:
            return None
        frames.append(data[i:end])
        i = end
    return frames


@dataclass
class InputStats:
    """Incoming frames dropped, by class (see the module doc), and accepted."""

    bad_frames: int = 0
    truncated: int = 0
    mavlink1: int = 0
    unknown_id: int = 0
    wrong_target: int = 0
    invalid: int = 0
    unsigned: int = 0
    bad_signature: int = 0
    replayed: int = 0
    accepted: int = 0

    @property
    def dropped(self) -> int:
        return sum(getattr(self, f.name) for f in fields(self) if f.name != "accepted")

    def as_dict(self) -> dict[str, int]:
        return {f.name: getattr(self, f.name) for f in fields(self)}


class FrameParser:
    """pymavlink's parser of one link, robust: BAD_DATA and parser errors are counted in
    ``stats.bad_frames`` and dropped, never raised.

    ``datagram``: every call holds whole datagrams; a frame left unfinished at the end
    of one is counted in ``stats.truncated`` and dropped. Otherwise (a byte stream) a
    frame may span calls.
    """

    def __init__(self, stats: InputStats, datagram: bool = True) -> None:
        self.stats = stats
        self.datagram = datagram
        self.mav = mavlink.MAVLink(None)
        self.mav.robust_parsing = True

    def parse(self, data: bytes | bytearray) -> list[Message]:
        """The messages in ``data`` (unknown ids and MAVLink 1 included: the caller sorts them)."""
        mav = self.mav
        try:
            msgs = mav.parse_buffer(data) or []
        except Exception as exc:  # noqa: BLE001 - pymavlink raises assorted errors on hostile input
            log.debug("undecodable bytes dropped: %s", exc)
            self.stats.bad_frames += 1
            msgs = []
            if not self.datagram:
                self.reset()
        if self.datagram:
            if mav.buf_len() > 0:
                self.stats.truncated += 1
            self.reset()
        out = []
        for m in msgs:
            if isinstance(m, mavlink.MAVLink_bad_data):
                self.stats.bad_frames += 1
            else:
                out.append(m)
        return out

    def decode(self, frame: bytes | bytearray) -> Message:
        """One whole frame decoded (CRC checked); raises on anything wrong with it."""
        return self.mav.decode(bytearray(frame))

    def reset(self) -> None:
        """Forget any partial frame."""
        mav = self.mav
        mav.buf = bytearray()
        mav.buf_index = 0
        mav.expected_length = mavlink.HEADER_LEN_V1 + 2


@dataclass
class SeqStats:
    """MAVLink sequence numbers of one sender (sysid, compid): frames received and lost."""

    received: int = 0
    lost: int = 0
    """Frames missing from gaps in the sequence numbers (a jump of 1..127)."""
    late: int = 0
    """Frames whose number is behind the last one (reordered or duplicated)."""
    last: int = -1

    def seen(self, seq: int) -> None:
        self.received += 1
        if self.last >= 0:
            d = (seq - self.last) & 0xFF
            if d == 0 or d >= 128:
                self.late += 1
                return
            self.lost += d - 1
        self.last = seq

    @property
    def loss_share(self) -> float:
        """Lost / (received + lost), 0 without frames."""
        n = self.received + self.lost
        return self.lost / n if n else 0.0


_INT_RANGES: dict[str, tuple[int, int]] = {
    f"{u}int{b}_t": ((0, (1 << b) - 1) if u else (-(1 << (b - 1)), (1 << (b - 1)) - 1))
    for u in ("", "u") for b in (8, 16, 32, 64)
}
_PACK_ERRORS = (struct.error, TypeError, ValueError, OverflowError)


_FLT_MAX = 3.4028234663852886e38


def clamp_int(value: object, ftype: str) -> object:
    """``value`` rounded and clamped to the range of MAVLink integer type ``ftype`` (NaN gives 0);
    a ``float`` beyond float32's range becomes +-inf (as a C cast makes it); other types unchanged."""
    if ftype == "float":
        if isinstance(value, (int, float)) and math.isfinite(value) and abs(value) > _FLT_MAX:
            return math.copysign(math.inf, value)
        return value
    lo_hi = _INT_RANGES.get(ftype)
    if lo_hi is None or not isinstance(value, (int, float)):
        return value
    if not math.isfinite(value):
        return 0
    return max(lo_hi[0], min(lo_hi[1], round(value)))


def clamp_int_fields(msg: Message) -> None:
    """Clamp every integer field (and integer array) of ``msg`` to its wire type, in place
    (and floats beyond float32's range to +-inf).

    The plant never fails to send a message because a value left its field's range
    (a vertical speed above 327 m/s in GLOBAL_POSITION_INT's int16 cm/s, say): the
    field saturates, as PX4's own conversions do.
    """
    for name, ftype in zip(msg.fieldnames, msg.fieldtypes):
        if ftype not in _INT_RANGES and ftype != "float":
            continue
        v = getattr(msg, name)
        if isinstance(v, (list, tuple)):
            setattr(msg, name, [clamp_int(x, ftype) for x in v])
        else:
            setattr(msg, name, clamp_int(v, ftype))


_WIRE_LAYOUTS: dict[type[Message], tuple[tuple[tuple[str, int], ...], tuple[str, ...]]] = {}


def _wire_layout(cls: type[Message]) -> tuple[tuple[tuple[str, int], ...], tuple[str, ...]]:
    """The packed values of ``cls`` in wire order: per field its name and count of values (an
    array's length; 0 for a scalar and for a ``char`` array, packed as one ``bytes``), and the
    MAVLink type of each value, arrays flattened."""
    layout = _WIRE_LAYOUTS.get(cls)
    if layout is None:
        by_name = dict(zip(cls.fieldnames, cls.fieldtypes))
        counts = tuple((name, 0 if by_name[name] == "char" else n)
                       for name, n in zip(cls.ordered_fieldnames, cls.array_lengths))
        types = tuple(by_name[name] for name, n in counts for _ in range(n or 1))
        layout = _WIRE_LAYOUTS[cls] = (counts, types)
    return layout


def message_from_wire(cls: type[Message], values: Sequence[object]) -> Message:
    """The message ``cls`` of ``values``, its field values in wire order (``cls.ordered_fieldnames``)
    with arrays flattened: what :meth:`Encoder.pack_scalars` takes, as a message object.

    Raises ValueError when ``values`` is not one value per packed value of ``cls``.
    """
    counts, types = _wire_layout(cls)
    if len(values) != len(types):
        raise ValueError(f"{cls.msgname}: {len(values)} values for {len(types)}")
    kwargs: dict[str, object] = {}
    i = 0
    for name, n in counts:
        if n:
            kwargs[name] = list(values[i:i + n])
            i += n
        else:
            kwargs[name] = values[i]
            i += 1
    return cls(**kwargs)


_HEADER_V2 = struct.Struct("<BBBBBBBHB")
_CRC = struct.Struct("<H")
_MCRF4XX = mavlink.mcrf4xx
"""The frame CRC (CRC-16/MCRF4XX, from 0xFFFF) of the compiled ``fastcrc`` that pymavlink uses; None without it."""


class Encoder:
    """Packs messages from one system/component with its own sequence numbers.

    With a ``signer``, every frame is signed for ``link_id`` (the link's index, 0..255).
    ``saturate``: a field out of its wire type's range is clamped
    (:func:`clamp_int_fields`) instead of raising pymavlink's packing error.
    """

    def __init__(self, sysid: int, compid: int, signer: Signer | None = None, link_id: int = 0,
                 saturate: bool = False) -> None:
        self.mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        self.signer = signer
        self.link_id = link_id
        self.saturate = saturate

    def pack(self, msg: Message) -> bytes:
        """``msg`` as a frame, with the next sequence number."""
        try:
            buf = msg.pack(self.mav)
        except _PACK_ERRORS:
            if not self.saturate:
                raise
            clamp_int_fields(msg)
            buf = msg.pack(self.mav)
        self.mav.seq = (self.mav.seq + 1) & 0xFF
        if self.signer is None:
            return buf
        head = bytearray(buf[:-2])
        head[2] |= IFLAG_SIGNED
        return self._finish(bytes(head[:10]), bytes(head[10:]), msg.crc_extra)

    def pack_scalars(self, cls: type[Message], *values: float) -> bytes:
        """The frame :meth:`pack` gives for ``message_from_wire(cls, values)``, without building
        the message object: the streams sent every control tick use it.

        ``values`` in wire order (``cls.ordered_fieldnames``), arrays flattened (ODOMETRY's
        ``q`` as its 4 values in place). The same bytes as pymavlink's packer (MAVLink 2,
        trailing zeros trimmed), saturated alike (:func:`clamp_int` of every value when
        one is out of its type's range and ``saturate`` is set).
        """
        try:
            payload = cls.unpacker.pack(*values)
        except _PACK_ERRORS:
            if not self.saturate:
                raise
            payload = cls.unpacker.pack(*(clamp_int(v, t) for v, t in zip(values, _wire_layout(cls)[1])))
        return self.pack_payload(cls.id, cls.crc_extra, payload)

    def pack_payload(self, msg_id: int, crc_extra: int, payload: bytes) -> bytes:
        """A MAVLink 2 frame of an already packed payload (also for messages the dialect lacks,
        e.g. PROTOCOL_VERSION, not in pymavlink 2.4.50's ``common``)."""
        mav = self.mav
        payload = payload.rstrip(b"\0") or payload[:1]  # MAVLink 2 trims trailing zeros, keeping one byte
        flags = IFLAG_SIGNED if self.signer is not None else 0
        head = _HEADER_V2.pack(mavlink.PROTOCOL_MARKER_V2, len(payload), flags, 0, mav.seq, mav.srcSystem,
                               mav.srcComponent, msg_id & 0xFFFF, msg_id >> 16)
        mav.seq = (mav.seq + 1) & 0xFF
        return self._finish(head, payload, crc_extra)

    def _finish(self, head: bytes, payload: bytes, crc_extra: int) -> bytes:
        crc_data = head[1:] + payload + bytes((crc_extra,))
        crc = _MCRF4XX(crc_data, 0xFFFF) if _MCRF4XX is not None else mavlink.x25crc(crc_data).crc
        frame = head + payload + _CRC.pack(crc)
        if self.signer is not None:
            frame = self.signer.append_signature(frame, self.link_id)
        return frame
