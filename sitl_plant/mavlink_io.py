"""MAVLink 2 codec of the emulated autopilot: bytes <-> pymavlink messages (no sockets).

Uses pymavlink's generated ``common`` dialect directly (never mavutil's module
globals). Every datagram is parsed on its own, so a truncated frame cannot merge
with the next datagram. What cannot be used is dropped and counted by class:

=================  =====================================================
``bad_frames``     CRC errors, bytes that are not MAVLink, bad prefixes
``truncated``      a frame cut off at the end of a datagram
``mavlink1``       MAVLink 1 frames (the plant speaks MAVLink 2 only)
``unknown_id``     message ids the dialect does not know
``wrong_target``   commands, setpoints or parameter requests for another system
``invalid``        well-formed messages with unusable fields (NaN, out of range)
``unsigned``       signing on: unsigned frames other than HEARTBEAT / RADIO_STATUS
``bad_signature``  signing on: a signature not made with the key (forged, re-signed)
``replayed``       signing on: a timestamp not newer than its stream's last
=================  =====================================================

With a :class:`~sitl_plant.signing.Signer`, the encoder signs every frame and the
decoder passes only frames the signer accepts (see :mod:`sitl_plant.signing`).
"""

from __future__ import annotations

import logging
import math
import os
import struct
from dataclasses import dataclass, fields

os.environ["MAVLINK20"] = "1"

from pymavlink.dialects.v20 import common as mavlink  # noqa: E402  (MAVLINK20 must be set first)

from sitl_plant.signing import IFLAG_SIGNED, SIGNATURE_LEN, UNSIGNED_ALLOWED, Signer, Verdict  # noqa: E402

MAVLinkMessage = mavlink.MAVLink_message
log = logging.getLogger(__name__)


@dataclass
class InputStats:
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


class DatagramDecoder:
    """Decodes whole datagrams into messages, counting what it drops in ``stats``."""

    def __init__(self, stats: InputStats, signer: Signer | None = None) -> None:
        self.stats = stats
        self.signer = signer
        self._mav = mavlink.MAVLink(None)
        self._mav.robust_parsing = True

    def decode(self, data: bytes) -> list[MAVLinkMessage]:
        msgs = self._split_v2(data)
        if msgs is None:
            msgs = self._parse(data)
        out = []
        for m in msgs:
            t = m.get_type()
            if t == "BAD_DATA":
                self.stats.bad_frames += 1
            elif t.startswith("UNKNOWN"):
                self.stats.unknown_id += 1
            elif m.get_msgbuf()[0] != mavlink.PROTOCOL_MARKER_V2:
                self.stats.mavlink1 += 1
            elif self.signer is None or self._signature_ok(m):
                out.append(m)
        return out

    def _signature_ok(self, m: MAVLinkMessage) -> bool:
        assert self.signer is not None
        verdict = self.signer.verify(bytes(m.get_msgbuf()))
        if verdict is Verdict.OK or (verdict is Verdict.UNSIGNED and m.get_msgId() in UNSIGNED_ALLOWED):
            return True
        count = getattr(self.stats, verdict.value) + 1
        setattr(self.stats, verdict.value, count)
        if count & (count - 1) == 0:  # the 1st, 2nd, 4th, 8th...: a flood does not flood the log
            log.warning("refused %s frame (%s) from %d/%d (%d so far)", verdict.value.replace("_", " "), m.get_type(),
                        m.get_srcSystem(), m.get_srcComponent(), count)
        return False


    def _split_v2(self, data: bytes) -> list[MAVLinkMessage] | None:
        """Fast path: a datagram of whole MAVLink 2 frames, decoded frame by frame.

        Returns None when the datagram is anything else (then the full parser,
        which classifies the damage, takes it).
        """
        frames = []
        i, n = 0, len(data)
        while i < n:
            if n - i < 12 or data[i] != mavlink.PROTOCOL_MARKER_V2 or data[i + 2] & ~IFLAG_SIGNED:
                return None
            end = i + 12 + data[i + 1] + (SIGNATURE_LEN if data[i + 2] & IFLAG_SIGNED else 0)
            if end > n:
                return None
            frames.append(data[i:end])
            i = end
        out = []
        for f in frames:
            try:
                out.append(self._mav.decode(bytearray(f)))
            except Exception:  # noqa: BLE001 - bad CRC, unknown id: let the full parser count it
                return None
        return out

    def _parse(self, data: bytes) -> list[MAVLinkMessage]:
        mav = self._mav
        try:
            msgs = mav.parse_buffer(data) or []
        except Exception:  # noqa: BLE001 - pymavlink raises assorted errors on hostile input
            msgs = []
            self.stats.bad_frames += 1
        if mav.buf_len() > 0:
            self.stats.truncated += 1
        mav.buf = bytearray()
        mav.buf_index = 0
        mav.expected_length = mavlink.HEADER_LEN_V1 + 2
        return msgs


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


def clamp_int_fields(msg: MAVLinkMessage) -> None:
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


def _wire_types(cls: type) -> list[str]:
    by_name = dict(zip(cls.fieldnames, cls.fieldtypes))
    return [by_name[n] for n in cls.ordered_fieldnames]


_HEADER_V2 = struct.Struct("<BBBBBBBHB")
_CRC = struct.Struct("<H")


class Encoder:
    """Packs messages from one system/component with its own sequence numbers.

    With a ``signer``, every frame is signed for ``link_id`` (the link's index).
    """

    def __init__(self, sysid: int, compid: int, signer: Signer | None = None, link_id: int = 0) -> None:
        self.mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        self.signer = signer
        self.link_id = link_id

    def pack(self, msg: MAVLinkMessage) -> bytes:
        """``msg`` as a frame; integer fields out of their type's range are clamped (:func:`clamp_int_fields`)."""
        try:
            buf = msg.pack(self.mav)
        except _PACK_ERRORS:
            clamp_int_fields(msg)
            buf = msg.pack(self.mav)
        self.mav.seq = (self.mav.seq + 1) & 0xFF
        if self.signer is None:
            return buf
        head = bytearray(buf[:-2])
        head[2] |= IFLAG_SIGNED
        return self._finish(bytes(head[:10]), bytes(head[10:]), msg.crc_extra)

    def pack_scalars(self, cls: type, *values: float) -> bytes:
        """The frame ``cls(*values).pack()`` would give, for a message of scalar fields only.

        ``values`` in wire order (``cls.ordered_fieldnames``). The same bytes as
        pymavlink's packer (MAVLink 2, trailing zeros trimmed), without building the
        message object: the streams sent every control tick use it.
        """
        try:
            payload = cls.unpacker.pack(*values)
        except _PACK_ERRORS:
            payload = cls.unpacker.pack(*(clamp_int(v, t) for v, t in zip(values, _wire_types(cls))))
        return self.pack_payload(cls.id, cls.crc_extra, payload)

    def pack_payload(self, msg_id: int, crc_extra: int, payload: bytes) -> bytes:
        """A MAVLink 2 frame of an already packed payload (also for messages the dialect lacks,
        e.g. PROTOCOL_VERSION, not in pymavlink 2.4.50's ``common``)."""
        mav = self.mav
        n = len(payload)
        while n > 1 and payload[n - 1] == 0:
            n -= 1
        payload = payload[:n]
        flags = IFLAG_SIGNED if self.signer is not None else 0
        head = _HEADER_V2.pack(mavlink.PROTOCOL_MARKER_V2, n, flags, 0, mav.seq, mav.srcSystem, mav.srcComponent,
                               msg_id & 0xFFFF, msg_id >> 16)
        mav.seq = (mav.seq + 1) & 0xFF
        return self._finish(head, payload, crc_extra)

    def _finish(self, head: bytes, payload: bytes, crc_extra: int) -> bytes:
        crc = mavlink.x25crc(head[1:] + payload + bytes((crc_extra,))).crc
        frame = head + payload + _CRC.pack(crc)
        if self.signer is not None:
            frame = self.signer.append_signature(frame, self.link_id)
        return frame
