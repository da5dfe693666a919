"""MAVLink 2 codec: bytes <-> typed pymavlink messages (no I/O).

Uses pymavlink's generated ``common`` dialect directly, one ``MAVLink`` instance
per link, never mavutil's module globals. ``MAVLINK20`` must be set before the
dialect is imported, which this module does.

Decoding is robust: a frame with a bad prefix, CRC, length or an unknown
message id is counted in :attr:`MavlinkCodec.bad_frames` and dropped; decoding
never raises. On datagram links a partial frame left at the end of a datagram
is dropped (and counted) too, so that it cannot swallow the next datagram.

On datagram links a datagram of whole MAVLink 2 frames takes a fast
path: frames are split by their length byte and decoded one by one
(pymavlink's ``decode``, CRC checked); a codec made with ``handled`` (the
session's: :data:`HANDLED`) skips the other message ids unread, which spares
decoding the autopilot's other streams every tick. Anything else goes through
pymavlink's parser.

ArduPilot's EKF_STATUS_REPORT (id 193) is not in ``common``: pymavlink hands it
over as an unknown message, and the codec decodes it itself (CRC checked with its
CRC extra, 71) as :class:`EkfStatusReport`; other unknown ids are dropped.

Every packed message takes the next sequence number, as pymavlink's ``send``
does (autopilots count link loss from gaps in it); the sequence numbers received
are counted per sender (:class:`SeqStats`: link loss seen from the companion).

Signing (companion.signing): with a key, outgoing frames are signed and incoming
ones checked before anything reads them.

Note on SET_ATTITUDE_TARGET: pymavlink 2.4.50's ``common`` has no ``thrust_body``
extension; ``thrust`` (normalised 0..1) is the field that exists and the one
PX4 and ArduPilot read unless ``type_mask`` bit 32 asks for ``thrust_body``.
"""

from __future__ import annotations

import logging
import math
import os
import struct
from dataclasses import dataclass

os.environ["MAVLINK20"] = "1"

from typing import Any  # noqa: E402

from pymavlink.dialects.v20 import common as mavlink  # noqa: E402  (needs MAVLINK20 first)

from companion import signing  # noqa: E402

log = logging.getLogger(__name__)

Message = mavlink.MAVLink_message

MSG_HEARTBEAT = mavlink.MAVLINK_MSG_ID_HEARTBEAT
MSG_ATTITUDE = mavlink.MAVLINK_MSG_ID_ATTITUDE
MSG_LOCAL_POSITION_NED = mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED
MSG_EXTENDED_SYS_STATE = mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE
MSG_COMMAND_ACK = mavlink.MAVLINK_MSG_ID_COMMAND_ACK
MSG_PARAM_VALUE = mavlink.MAVLINK_MSG_ID_PARAM_VALUE
MSG_STATUSTEXT = mavlink.MAVLINK_MSG_ID_STATUSTEXT
MSG_SYS_STATUS = mavlink.MAVLINK_MSG_ID_SYS_STATUS
MSG_EKF_STATUS_REPORT = 193
"""ArduPilot's EKF_STATUS_REPORT (ardupilotmega dialect, not in ``common``): see :class:`EkfStatusReport`."""
_EKF_STATUS_CRC_EXTRA = 71
_EKF_STATUS_PAYLOAD = struct.Struct("<fffffH")

TYPE_MASK_RATES_THRUST = mavlink.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE
"""SET_ATTITUDE_TARGET type_mask 128: attitude ignored, body rates and thrust used."""

HANDLED = frozenset({MSG_HEARTBEAT, MSG_ATTITUDE, MSG_LOCAL_POSITION_NED, MSG_EXTENDED_SYS_STATE, MSG_COMMAND_ACK,
                     MSG_PARAM_VALUE, MSG_STATUSTEXT, MSG_SYS_STATUS, MSG_EKF_STATUS_REPORT})
"""The message ids the companion reads; others are skipped on the fast path."""

_NO_ATTITUDE = (1.0, 0.0, 0.0, 0.0)
_SET_ATTITUDE_TARGET = mavlink.MAVLink_set_attitude_target_message
_HEADER_V2 = struct.Struct("<BBBBBBBHB")
_CRC = struct.Struct("<H")


class EkfStatusReport(mavlink.MAVLink_message):
    """ArduPilot's EKF_STATUS_REPORT (id 193), decoded by this codec although the ``common``
    dialect does not define it: ``flags`` (EKF_STATUS_FLAGS bitmask) and the variances
    (velocity, horizontal and vertical position, compass, terrain altitude; 0..1 of the
    EKF's innovation limits)."""

    def __init__(self, header: Any, flags: int, variances: tuple[float, ...]) -> None:
        super().__init__(MSG_EKF_STATUS_REPORT, "EKF_STATUS_REPORT")
        self._header = header
        self._fieldnames = ["flags", "velocity_variance", "pos_horiz_variance", "pos_vert_variance",
                            "compass_variance", "terrain_alt_variance"]
        self.flags = flags
        (self.velocity_variance, self.pos_horiz_variance, self.pos_vert_variance, self.compass_variance,
         self.terrain_alt_variance) = variances


def _ekf_status_report(frame: bytes | bytearray) -> EkfStatusReport | None:
    """An EKF_STATUS_REPORT from a whole unsigned or signed MAVLink 2 frame; None if the
    frame is not one or its CRC is wrong."""
    if len(frame) < 12 or frame[0] != mavlink.PROTOCOL_MARKER_V2:
        return None
    mlen = frame[1]
    if (frame[7] | frame[8] << 8 | frame[9] << 16) != MSG_EKF_STATUS_REPORT or len(frame) < 12 + mlen:
        return None
    crcbuf = bytearray(frame[1:10 + mlen])
    crcbuf.append(_EKF_STATUS_CRC_EXTRA)
    if mavlink.x25crc(crcbuf).crc != (frame[10 + mlen] | frame[11 + mlen] << 8):
        return None
    payload = bytes(frame[10:10 + mlen]).ljust(_EKF_STATUS_PAYLOAD.size, b"\0")[:_EKF_STATUS_PAYLOAD.size]
    *variances, flags = _EKF_STATUS_PAYLOAD.unpack(payload)
    header = mavlink.MAVLink_header(MSG_EKF_STATUS_REPORT, frame[2], frame[3], mlen, frame[4], frame[5], frame[6])
    return EkfStatusReport(header, flags, tuple(variances))


def result_name(result: int) -> str:
    """MAV_RESULT value -> its name without prefix (``TEMPORARILY_REJECTED``)."""
    entry = mavlink.enums["MAV_RESULT"].get(result)
    return entry.name.removeprefix("MAV_RESULT_") if entry else f"result {result}"


def command_name(command: int) -> str:
    """MAV_CMD value -> its short name (``DO_SET_MODE``)."""
    entry = mavlink.enums["MAV_CMD"].get(command)
    if entry is None:
        return f"command {command}"
    return entry.name.removeprefix("MAV_CMD_")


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


class MavlinkCodec:
    """Encoder and decoder of one link, sending as ``sysid``/``compid``.

    With ``signing_key`` (32 bytes, companion.signing) every packed frame is signed
    with ``link_id`` and a timestamp from the wall clock, and every received frame is
    checked (:attr:`verifier`): refused ones are dropped and counted there; the
    allowlisted unsigned ones (HEARTBEAT, RADIO_STATUS) are passed on with
    ``get_signed()`` False. Sequence numbers are counted per sender in
    :attr:`seq_stats` (frames refused by signing are not).
    """

    def __init__(self, sysid: int, compid: int, handled: frozenset[int] | None = None,
                 signing_key: bytes | None = None, link_id: int = 0) -> None:
        """``handled``: the message ids the fast path decodes (None: every id)."""
        if not (1 <= sysid <= 255 and 1 <= compid <= 255):
            raise ValueError(f"MAVLink ids must be in 1..255, got sysid {sysid}, compid {compid}")
        if not 0 <= link_id <= 255:
            raise ValueError(f"signing link id must be in 0..255, got {link_id}")
        self.sysid = sysid
        self.compid = compid
        self._mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        self._rx = mavlink.MAVLink(None)
        self._rx.robust_parsing = True
        self.handled = handled
        self.bad_frames = 0
        """Frames dropped since the codec was made."""
        self.seq_stats: dict[tuple[int, int], SeqStats] = {}
        self.verifier: signing.Verifier | None = None
        if signing_key is not None:
            if len(signing_key) != signing.KEY_BYTES:
                raise ValueError(f"a signing key has {signing.KEY_BYTES} bytes, got {len(signing_key)}")
            self.verifier = signing.Verifier(signing_key, newest=signing.now_timestamp())
            sig = self._mav.signing
            sig.secret_key = signing_key
            sig.sign_outgoing = True
            sig.link_id = link_id
            sig.timestamp = signing.now_timestamp()

    @property
    def signing(self) -> bool:
        return self.verifier is not None

    def _accept(self, frame: bytes | bytearray) -> bool | None:
        """Signing check of one frame (True without a key) and its sequence number counted
        when accepted; None: allowlisted unsigned frame."""
        v = self.verifier
        ok = True if v is None else v.check(frame)
        if ok is not False:
            src = (frame[5], frame[6])
            st = self.seq_stats.get(src)
            if st is None:
                if len(self.seq_stats) >= 64:
                    return ok
                st = self.seq_stats[src] = SeqStats()
            st.seen(frame[4])
        return ok

    # -- decoding -----------------------------------------------------------------

    def decode(self, data: bytes, datagram: bool) -> list[Message]:
        """The good messages in ``data`` (on the fast path, those ``handled``);
        bad frames are counted and dropped."""
        if datagram:
            fast = self._split_v2(data)
            if fast is not None:
                return fast
        mav = self._rx
        out: list[Message] = []
        try:
            msgs = mav.parse_buffer(data) or ()
        except Exception as exc:  # pymavlink raises assorted errors on hostile input
            log.debug("undecodable bytes dropped: %s", exc)
            self.bad_frames += 1
            self._reset()
            return out
        for m in msgs:
            if isinstance(m, mavlink.MAVLink_bad_data):
                self.bad_frames += 1
                continue
            buf = m.get_msgbuf()
            if len(buf) < 12 or buf[0] != mavlink.PROTOCOL_MARKER_V2:
                if self.verifier is not None:
                    self.verifier.counts.unsigned += 1  # MAVLink 1 cannot be signed
                    continue
                if not isinstance(m, mavlink.MAVLink_unknown):
                    out.append(m)
                continue
            ok = self._accept(buf)
            if ok is False:
                continue
            if isinstance(m, mavlink.MAVLink_unknown):
                ekf = _ekf_status_report(m.data)
                if ekf is not None:
                    ekf._signed = ok is True and self.verifier is not None
                    out.append(ekf)
                elif m.data[7] == MSG_EKF_STATUS_REPORT:
                    self.bad_frames += 1  # an EKF_STATUS_REPORT with a bad CRC
            else:
                m._signed = ok is True and self.verifier is not None
                out.append(m)
        if datagram and mav.buf_len():
            self.bad_frames += 1
            self._reset()
        return out

    def _split_v2(self, data: bytes) -> list[Message] | None:
        """Whole unsigned MAVLink 2 frames, the handled ids decoded; None for anything else."""
        frames = []
        i, n = 0, len(data)
        while i < n:
            if n - i < 12 or data[i] != mavlink.PROTOCOL_MARKER_V2 or data[i + 2] & 0xFE:
                return None
            end = i + 12 + data[i + 1] + (signing.SIGNATURE_BLOCK_BYTES if data[i + 2] & 0x01 else 0)
            if end > n:
                return None
            frames.append(data[i:end])
            i = end
        decoded: list[Message | None] = []
        for f in frames:
            if self.handled is not None and (f[7] | f[8] << 8 | f[9] << 16) not in self.handled:
                decoded.append(None)
                continue
            if f[7] == MSG_EKF_STATUS_REPORT and not f[8] and not f[9]:
                m = _ekf_status_report(f)
                if m is None:
                    return None
                decoded.append(m)
                continue
            try:
                decoded.append(self._rx.decode(bytearray(f)))
            except Exception:  # noqa: BLE001 - e.g. a bad CRC: the full parser counts it
                return None
        out = []
        for f, m in zip(frames, decoded):
            ok = self._accept(f)
            if m is not None and ok is not False:
                m._signed = ok is True and self.verifier is not None
                out.append(m)
        return out

    def _pack(self, msg: Message) -> bytes:
        mav = self._mav
        if self.verifier is not None:
            # Signing timestamp: the clock, never back, never below the newest one received.
            sig = mav.signing
            sig.timestamp = max(sig.timestamp, signing.now_timestamp(), self.verifier.newest)
        buf = msg.pack(mav)
        mav.seq = (mav.seq + 1) & 0xFF
        return buf

    def _reset(self) -> None:
        self._rx.buf = bytearray()
        self._rx.buf_index = 0
        self._rx.expected_length = mavlink.HEADER_LEN_V1 + 2

    # -- encoding -----------------------------------------------------------------

    def heartbeat(self, mav_type: int, autopilot: int, base_mode: int = 0, custom_mode: int = 0,
                  system_status: int = mavlink.MAV_STATE_ACTIVE) -> bytes:
        return self._pack(self._mav.heartbeat_encode(mav_type, autopilot, base_mode, custom_mode, system_status, 3))

    def command_long(self, target_system: int, target_component: int, command: int,
                     params: tuple[float, ...], confirmation: int = 0) -> bytes:
        """COMMAND_LONG; ``params`` holds param1.. (missing ones are 0)."""
        p = tuple(params) + (0.0,) * (7 - len(params))
        return self._pack(self._mav.command_long_encode(target_system, target_component, command, confirmation, *p))

    def param_request_read(self, target_system: int, target_component: int, name: str) -> bytes:
        return self._pack(self._mav.param_request_read_encode(target_system, target_component, name.encode(), -1))

    def param_set(self, target_system: int, target_component: int, name: str, value: float, param_type: int) -> bytes:
        return self._pack(self._mav.param_set_encode(target_system, target_component, name.encode(), value, param_type))

    def set_attitude_target_rates(self, time_boot_ms: int, target_system: int, target_component: int,
                                  rates_frd_rad_s: tuple[float, float, float], thrust: float) -> bytes:
        """SET_ATTITUDE_TARGET with type_mask 128: FRD body rates [rad/s] and ``thrust``
        (normalised 0..1); the ignored quaternion is sent as identity. Refuses
        non-finite values (ValueError): the caller must never get this far with them."""
        r0, r1, r2 = rates_frd_rad_s
        if not (math.isfinite(r0) and math.isfinite(r1) and math.isfinite(r2) and math.isfinite(thrust)):
            raise ValueError(f"non-finite setpoint: rates {rates_frd_rad_s}, thrust {thrust}")
        if self.verifier is not None:
            return self._pack(self._mav.set_attitude_target_encode(
                time_boot_ms & 0xFFFFFFFF, target_system, target_component, TYPE_MASK_RATES_THRUST,
                _NO_ATTITUDE, r0, r1, r2, thrust))
        # Unsigned, every control tick: the bytes pymavlink's packer gives (MAVLink 2, trailing
        # zeros trimmed), without building the message object.
        cls = _SET_ATTITUDE_TARGET
        payload = cls.unpacker.pack(time_boot_ms & 0xFFFFFFFF, *_NO_ATTITUDE, r0, r1, r2, thrust, target_system,
                                    target_component, TYPE_MASK_RATES_THRUST)
        n = len(payload)
        while n > 1 and payload[n - 1] == 0:
            n -= 1
        mav = self._mav
        frame = _HEADER_V2.pack(mavlink.PROTOCOL_MARKER_V2, n, 0, 0, mav.seq, mav.srcSystem, mav.srcComponent,
                                cls.id & 0xFFFF, cls.id >> 16) + payload[:n]
        mav.seq = (mav.seq + 1) & 0xFF
        return frame + _CRC.pack(mavlink.x25crc(frame[1:] + bytes((cls.crc_extra,))).crc)
