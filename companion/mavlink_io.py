"""MAVLink 2 codec: bytes <-> typed pymavlink messages (no I/O).

Uses pymavlink's generated ``common`` dialect directly, one ``MAVLink`` instance
per link, never mavutil's module globals. ``MAVLINK20`` must be set before the
dialect is imported, which this module does.

Decoding is robust: a frame with a bad prefix, CRC, length or an unknown
message id is counted in :attr:`MavlinkCodec.bad_frames` and dropped; decoding
never raises. On datagram links a partial frame left at the end of a datagram
is dropped (and counted) too, so that it cannot swallow the next datagram.

Note on SET_ATTITUDE_TARGET: pymavlink 2.4.50's ``common`` has no ``thrust_body``
extension; ``thrust`` (normalised 0..1) is the field that exists and the one
PX4 and ArduPilot read unless ``type_mask`` bit 32 asks for ``thrust_body``.
"""

from __future__ import annotations

import logging
import math
import os

os.environ["MAVLINK20"] = "1"

from pymavlink.dialects.v20 import common as mavlink  # noqa: E402  (needs MAVLINK20 first)

log = logging.getLogger(__name__)

Message = mavlink.MAVLink_message

MSG_HEARTBEAT = mavlink.MAVLINK_MSG_ID_HEARTBEAT
MSG_ATTITUDE = mavlink.MAVLINK_MSG_ID_ATTITUDE
MSG_LOCAL_POSITION_NED = mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED
MSG_EXTENDED_SYS_STATE = mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE
MSG_COMMAND_ACK = mavlink.MAVLINK_MSG_ID_COMMAND_ACK
MSG_PARAM_VALUE = mavlink.MAVLINK_MSG_ID_PARAM_VALUE
MSG_STATUSTEXT = mavlink.MAVLINK_MSG_ID_STATUSTEXT

TYPE_MASK_RATES_THRUST = mavlink.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE
"""SET_ATTITUDE_TARGET type_mask 128: attitude ignored, body rates and thrust used."""

_NO_ATTITUDE = (1.0, 0.0, 0.0, 0.0)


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


class MavlinkCodec:
    """Encoder and decoder of one link, sending as ``sysid``/``compid``."""

    def __init__(self, sysid: int, compid: int) -> None:
        if not (1 <= sysid <= 255 and 1 <= compid <= 255):
            raise ValueError(f"MAVLink ids must be in 1..255, got sysid {sysid}, compid {compid}")
        self.sysid = sysid
        self.compid = compid
        self._mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        self._mav.robust_parsing = True
        self.bad_frames = 0
        """Frames dropped since the codec was made."""

    # -- decoding -----------------------------------------------------------------

    def decode(self, data: bytes, datagram: bool) -> list[Message]:
        """The good messages in ``data``; bad frames are counted and dropped."""
        mav = self._mav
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
            else:
                out.append(m)
        if datagram and mav.buf_len():
            self.bad_frames += 1
            self._reset()
        return out

    def _reset(self) -> None:
        self._mav.buf = bytearray()
        self._mav.buf_index = 0
        self._mav.expected_length = mavlink.HEADER_LEN_V1 + 2

    # -- encoding -----------------------------------------------------------------

    def heartbeat(self, mav_type: int, autopilot: int, base_mode: int = 0, custom_mode: int = 0,
                  system_status: int = mavlink.MAV_STATE_ACTIVE) -> bytes:
        return self._mav.heartbeat_encode(mav_type, autopilot, base_mode, custom_mode, system_status, 3).pack(self._mav)

    def command_long(self, target_system: int, target_component: int, command: int,
                     params: tuple[float, ...], confirmation: int = 0) -> bytes:
        """COMMAND_LONG; ``params`` holds param1.. (missing ones are 0)."""
        p = tuple(params) + (0.0,) * (7 - len(params))
        return self._mav.command_long_encode(target_system, target_component, command, confirmation, *p).pack(self._mav)

    def param_request_read(self, target_system: int, target_component: int, name: str) -> bytes:
        return self._mav.param_request_read_encode(target_system, target_component, name.encode(), -1).pack(self._mav)

    def param_set(self, target_system: int, target_component: int, name: str, value: float, param_type: int) -> bytes:
        return self._mav.param_set_encode(target_system, target_component, name.encode(), value, param_type).pack(self._mav)

    def set_attitude_target_rates(self, time_boot_ms: int, target_system: int, target_component: int,
                                  rates_frd_rad_s: tuple[float, float, float], thrust: float) -> bytes:
        """SET_ATTITUDE_TARGET with type_mask 128: FRD body rates [rad/s] and ``thrust``
        (normalised 0..1); the ignored quaternion is sent as identity. Refuses
        non-finite values (ValueError): the caller must never get this far with them."""
        r0, r1, r2 = rates_frd_rad_s
        if not (math.isfinite(r0) and math.isfinite(r1) and math.isfinite(r2) and math.isfinite(thrust)):
            raise ValueError(f"non-finite setpoint: rates {rates_frd_rad_s}, thrust {thrust}")
        return self._mav.set_attitude_target_encode(
            time_boot_ms & 0xFFFFFFFF, target_system, target_component, TYPE_MASK_RATES_THRUST,
            _NO_ATTITUDE, r0, r1, r2, thrust).pack(self._mav)
