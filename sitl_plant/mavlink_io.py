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
=================  =====================================================
"""

from __future__ import annotations

import os
import struct
from dataclasses import dataclass, fields

os.environ["MAVLINK20"] = "1"

from pymavlink.dialects.v20 import common as mavlink  # noqa: E402  (MAVLINK20 must be set first)

MAVLinkMessage = mavlink.MAVLink_message


@dataclass
class InputStats:
    bad_frames: int = 0
    truncated: int = 0
    mavlink1: int = 0
    unknown_id: int = 0
    wrong_target: int = 0
    invalid: int = 0
    accepted: int = 0

    @property
    def dropped(self) -> int:
        return sum(getattr(self, f.name) for f in fields(self) if f.name != "accepted")

    def as_dict(self) -> dict[str, int]:
        return {f.name: getattr(self, f.name) for f in fields(self)}


class DatagramDecoder:
    """Decodes whole datagrams into messages, counting what it drops in ``stats``."""

    def __init__(self, stats: InputStats) -> None:
        self.stats = stats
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
            else:
                out.append(m)
        return out


    def _split_v2(self, data: bytes) -> list[MAVLinkMessage] | None:
        """Fast path: a datagram of whole, unsigned MAVLink 2 frames, decoded frame by frame.

        Returns None when the datagram is anything else (then the full parser,
        which classifies the damage, takes it).
        """
        frames = []
        i, n = 0, len(data)
        while i < n:
            if n - i < 12 or data[i] != mavlink.PROTOCOL_MARKER_V2 or data[i + 2] & 0x01:
                return None
            end = i + 12 + data[i + 1]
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


_HEADER_V2 = struct.Struct("<BBBBBBBHB")
_CRC = struct.Struct("<H")


class Encoder:
    """Packs messages from one system/component with its own sequence numbers."""

    def __init__(self, sysid: int, compid: int) -> None:
        self.mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)

    def pack(self, msg: MAVLinkMessage) -> bytes:
        buf = msg.pack(self.mav)
        self.mav.seq = (self.mav.seq + 1) & 0xFF
        return buf

    def pack_scalars(self, cls: type, *values: float) -> bytes:
        """The frame ``cls(*values).pack()`` would give, for a message of scalar fields only.

        ``values`` in wire order (``cls.ordered_fieldnames``). The same bytes as
        pymavlink's packer (MAVLink 2, trailing zeros trimmed, unsigned), without
        building the message object: the streams sent every control tick use it.
        """
        mav = self.mav
        payload = cls.unpacker.pack(*values)
        n = len(payload)
        while n > 1 and payload[n - 1] == 0:
            n -= 1
        payload = payload[:n]
        msg_id = cls.id
        head = _HEADER_V2.pack(mavlink.PROTOCOL_MARKER_V2, n, 0, 0, mav.seq, mav.srcSystem, mav.srcComponent,
                               msg_id & 0xFFFF, msg_id >> 16)
        crc = mavlink.x25crc(head[1:] + payload + bytes((cls.crc_extra,))).crc
        mav.seq = (mav.seq + 1) & 0xFF
        return head + payload + _CRC.pack(crc)

    def pack_payload(self, msg_id: int, crc_extra: int, payload: bytes) -> bytes:
        """A MAVLink 2 frame of an already packed payload, for messages the dialect lacks
        (e.g. PROTOCOL_VERSION, not in pymavlink 2.4.50's ``common``)."""
        mav = self.mav
        n = len(payload)
        while n > 1 and payload[n - 1] == 0:
            n -= 1
        payload = payload[:n]
        head = _HEADER_V2.pack(mavlink.PROTOCOL_MARKER_V2, n, 0, 0, mav.seq, mav.srcSystem, mav.srcComponent,
                               msg_id & 0xFFFF, msg_id >> 16)
        crc = mavlink.x25crc(head[1:] + payload + bytes((crc_extra,))).crc
        mav.seq = (mav.seq + 1) & 0xFF
        return head + payload + _CRC.pack(crc)
