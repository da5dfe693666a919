"""The emulated autopilot's decoder: datagrams -> pymavlink messages (no sockets).

Built on :mod:`mavwire.codec` (frame splitting, the robust parser, drop counting;
encoding is :class:`mavwire.codec.Encoder`). Every datagram is parsed on its own, so
a truncated frame cannot merge with the next datagram. What cannot be used is
dropped and counted by class in :class:`~mavwire.codec.InputStats`; the plant speaks
MAVLink 2 only, so MAVLink 1 frames are dropped (``mavlink1``).

With a :class:`~mavwire.signing.Signer`, the decoder passes only frames the signer
accepts (see :mod:`mavwire.signing`).
"""

from __future__ import annotations

import logging

from mavwire.codec import FrameParser, InputStats, Message, mavlink, split_v2
from mavwire.signing import Signer

MAVLinkMessage = Message
log = logging.getLogger(__name__)


class DatagramDecoder:
    """Decodes whole datagrams into messages, counting what it drops in ``stats``."""

    def __init__(self, stats: InputStats, signer: Signer | None = None) -> None:
        self.stats = stats
        self.signer = signer
        self._parser = FrameParser(stats, datagram=True)

    def decode(self, data: bytes) -> list[MAVLinkMessage]:
        msgs = self._split_v2(data)
        if msgs is None:
            msgs = self._parser.parse(data)
        out = []
        for m in msgs:
            if isinstance(m, mavlink.MAVLink_unknown):
                self.stats.unknown_id += 1
            elif m.get_msgbuf()[0] != mavlink.PROTOCOL_MARKER_V2:
                self.stats.mavlink1 += 1
            elif self.signer is None or self._signature_ok(m):
                out.append(m)
        return out

    def _signature_ok(self, m: MAVLinkMessage) -> bool:
        assert self.signer is not None
        verdict = self.signer.check(m.get_msgbuf())
        if verdict.accepted:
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
        frames = split_v2(data)
        if frames is None:
            return None
        out = []
        for f in frames:
            try:
                out.append(self._parser.decode(f))
            except Exception:  # noqa: BLE001 - bad CRC, unknown id: let the full parser count it
                return None
        return out
