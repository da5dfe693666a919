"""A conformance probe of a PX4-like autopilot over MAVLink, and the diff of two probes (runtime layer).

The probe asks an autopilot the questions that make up
``reference-autopilots/px4-sih/probe.json`` (recorded from a real PX4 SITL) and
writes the answers in the same layout, so that the answers of any autopilot -
``sitl-plant``, PX4 SITL, a real vehicle - can be set side by side with PX4's by
:func:`compare`. It listens on two links, as PX4 SITL's API and GCS clients do:
the API client speaks as an onboard controller (1/191), the GCS client as a
ground station (255/190).

Durations are measured on the autopilot's clock (the newest ``time_boot_ms``
heard on the API link), so the probe gives the same answers whether the
autopilot runs in real time or faster, and however loaded the machine is. So are
ACK latencies (see :meth:`Probe.command`): from the autopilot's TIMESYNC answer
to a request sent in the command's datagram (when it read the command) to the
newest ``time_boot_ms`` that came with the ACK (when it sent the answer); an
autopilot that answers neither is timed on the wall clock, scaled by
``time_scale`` (its speed-up).

Use::

    python -m sitl_plant.probe --api udpin:127.0.0.1:14540 --gcs udpin:127.0.0.1:14550 --out probe.json
    python -m sitl_plant.probe --diff reference.json probe.json

Library use: ``Probe(api_port, gcs_port).run()`` returns the probe as a dict;
:func:`compare` lists the :class:`Difference`\\ s of two probes; a conformance suite
passes its own documented exceptions to :func:`undocumented`.
"""

from __future__ import annotations

import argparse
import fnmatch
import gc
import json
import logging
import math
import os
import re
import select
import struct
import sys
import time
from collections import Counter
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

os.environ["MAVLINK20"] = "1"
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402
from pymavlink.mavutil import mode_mapping_acm  # noqa: E402

from mavwire.link import Endpoint, UdpLink, parse_endpoint  # noqa: E402
from mavwire.signing import unix_to_signing_time  # noqa: E402

log = logging.getLogger(__name__)

API_ID = (1, 191)
GCS_ID = (255, 190)
NAN = float("nan")
MODE_NAMES = {(1, 0): "MANUAL", (2, 0): "ALTCTL", (3, 0): "POSCTL", (4, 1): "AUTO_READY", (4, 2): "AUTO_TAKEOFF",
              (4, 3): "AUTO_LOITER", (4, 4): "AUTO_MISSION", (4, 5): "AUTO_RTL", (4, 6): "AUTO_LAND",
              (5, 0): "ACRO", (6, 0): "OFFBOARD", (7, 0): "STABILIZED"}
WATCHED = {"TIMESYNC", "AUTOPILOT_VERSION", "HOME_POSITION", "CURRENT_MODE", "AVAILABLE_MODES", "MESSAGE_INTERVAL",
           "MISSION_COUNT", "MISSION_ACK", "MISSION_REQUEST_INT", "PROTOCOL_VERSION"}
"""Non-stream messages kept in ``watch_all``."""
PARAMS_READ = ("MPC_THR_HOVER", "COM_OF_LOSS_T", "COM_OBL_RC_ACT", "NAV_RCL_ACT", "COM_FAIL_ACT_T", "MC_ROLLRATE_P",
               "MC_ROLLRATE_MAX", "MC_RR_INT_LIM", "MC_ROLLRATE_K", "MAV_SYS_ID", "COM_DISARM_LAND", "NOT_A_PARAM")
PARAMS_READ_ARDUPILOT = ("MOT_THST_HOVER", "GUID_TIMEOUT", "GUID_OPTIONS", "ATC_RAT_RLL_P", "ATC_ANGLE_BOOST",
                         "DISARM_DELAY", "MAV_SYSID", "SYSID_THISMAV", "NOT_A_PARAM")
"""Parameters the companion reads from ArduCopter and its system id (MAV_SYSID from 4.7, SYSID_THISMAV
before), asked as PARAMS_READ is of PX4."""
ACM_MODE_NUMBERS = {name: number for number, name in mode_mapping_acm.items()}
"""ArduCopter's custom modes' numbers by name (pymavlink's table, which maps number to name)."""
WALL_MARGIN = 10.0
"""A wait for N seconds of the autopilot's clock gives up after N / time_scale * WALL_MARGIN wall seconds
(its clock stopped): an autopilot on a loaded machine may run ten times slower than its time_scale."""
RESULT_NAMES = {v.name: k for k, v in mavlink.enums["MAV_RESULT"].items()}


class ProbeError(RuntimeError):
    """The autopilot did not answer what the probe needs to go on (no HEARTBEAT, say)."""


def mode_name(custom_mode: int) -> str:
    """PX4's custom mode as a navigation-state name (``main<N>`` when unknown)."""
    main, sub = (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF
    return MODE_NAMES.get((main, sub)) or MODE_NAMES.get((main, 0)) or f"main{main}"


def ardupilot_mode_name(custom_mode: int) -> str:
    """ArduCopter's custom mode as its name (``mode<N>`` when unknown)."""
    return mode_mapping_acm.get(custom_mode, f"mode{custom_mode}")


def _fields(msg: Any) -> dict[str, Any]:
    out = {}
    for name in msg.get_fieldnames():
        v = getattr(msg, name)
        if isinstance(v, bytes):
            v = v.decode(errors="replace").rstrip("\x00")
        elif isinstance(v, (list, tuple)):
            v = list(v)
        out[name] = v
    return out


class _Link:
    """One of the probe's clients: a UDP endpoint (``udpin:`` where the autopilot sends, or ``udpout:``
    to where it listens), its codecs, and the log of what it heard."""

    def __init__(self, name: str, endpoint: int | str, ident: tuple[int, int], mav_type: int,
                 signing_key: bytes | None = None, link_id: int = 0) -> None:
        self.name = name
        self.endpoint: Endpoint = (Endpoint("udpin", f"udpin:127.0.0.1:{endpoint}", "127.0.0.1", endpoint)
                                   if isinstance(endpoint, int) else parse_endpoint(endpoint, udp_only=True))
        self.udp = UdpLink(self.endpoint, drop_foreign=False, buffer_bytes=1 << 20, reuse_addr=True)
        self.sock = self.udp.sock
        self.ident = ident
        self.rx = mavlink.MAVLink(None)
        self.rx.robust_parsing = True
        self.tx = mavlink.MAVLink(None, ident[0], ident[1])
        if signing_key is not None:
            for codec in (self.rx, self.tx):
                codec.signing.secret_key = signing_key
                codec.signing.link_id = link_id
                codec.signing.timestamp = unix_to_signing_time(time.time())
            self.tx.signing.sign_outgoing = True
            self.rx.signing.allow_unsigned_callback = lambda _mav, _msg_id: True  # counted, not dropped
        self.mav_type = mav_type
        self.next_heartbeat = 0.0
        self.log: list[tuple[float, Any]] = []

    @property
    def peer(self) -> tuple[str, int] | None:
        return self.udp.peer

    def send(self, *msgs: Any) -> None:
        """Send ``msgs`` in one datagram (nothing before the autopilot has been heard on a ``udpin:`` link)."""
        self.send_with(self.tx, *msgs)

    def send_with(self, codec: Any, *msgs: Any) -> None:
        """Send ``msgs`` in one datagram, packed (and signed or not) by ``codec`` instead of the link's own."""
        frames = []
        for msg in msgs:
            frames.append(msg.pack(codec))
            codec.seq = (codec.seq + 1) & 0xFF
        self.udp.send(b"".join(frames))

    def close(self) -> None:
        self.sock.close()


class Probe:
    """The probe's two clients on ``api`` and ``gcs`` (a port on 127.0.0.1 where the autopilot sends, or
    an endpoint string ``udpin:HOST:PORT`` / ``udpout:HOST:PORT``; ``gcs`` None: the API link alone), and
    the questions of ``probe.json``, each a method, asked in its order by :meth:`run`.

    ``time_scale`` is the autopilot's speed-up over real time (> 0); ``hb_timeout_s`` how long
    :meth:`connect` waits for its HEARTBEAT [s]; ``signing_key`` (32 bytes) signs every frame sent and
    checks every frame heard (unsigned and badly signed frames are kept, and counted by
    :meth:`signing`)."""

    def __init__(self, api: int | str, gcs: int | str | None, time_scale: float = 1.0, hb_timeout_s: float = 30.0,
                 signing_key: bytes | None = None) -> None:
        if not time_scale > 0:
            raise ValueError(f"time_scale must be > 0, got {time_scale!r}")
        if signing_key is not None and len(signing_key) != 32:
            raise ValueError(f"signing_key must be 32 bytes, got {len(signing_key)}")
        self.signing_key = signing_key
        self.api = _Link("api", api, API_ID, mavlink.MAV_TYPE_ONBOARD_CONTROLLER, signing_key, 0)
        try:
            self.gcs = (_Link("gcs", gcs, GCS_ID, mavlink.MAV_TYPE_GCS, signing_key, 1) if gcs is not None
                        else None)
        except Exception:
            self.api.close()
            raise
        self.links = (self.api, self.gcs) if self.gcs is not None else (self.api,)
        self.scale = time_scale
        self.hb_timeout_s = hb_timeout_s
        self.target: tuple[int, int] | None = None
        self.autopilot: int | None = None
        """HEARTBEAT.autopilot of the target (MAV_AUTOPILOT_PX4, MAV_AUTOPILOT_ARDUPILOTMEGA, ...)."""
        self.ap_ms = -1.0
        self.t0 = time.monotonic()
        self.hb_state: dict[str, Any] = {}
        self.landed_state = 0
        self.statustexts: list[list[Any]] = []
        self.acks: list[list[Any]] = []
        self.watch: list[list[Any]] = []
        self.stream: tuple[int, float, tuple[float, float, float, float]] | None = None
        """The setpoint stream in force: (type_mask, thrust, q), sent at 50 Hz of autopilot time."""
        self._stream_next_ms = 0.0
        self._listeners: list[Callable[[_Link, Any], None]] = []
        self.matched_at = 0.0
        """Wall time at which :meth:`wait_for` last found its message."""
        self._rx_at = 0.0
        self._rx_stamp_ms: float | None = None
        self._timesync_marker = 0x5EED0000
        self._ap_origin: tuple[float, float] | None = None
        """(first time_boot_ms heard, the probe's time then [s])."""
        self.frames_signed: Counter[bool] = Counter()
        """The target's messages by whether they carried a valid signature with ``signing_key``."""

    @property
    def ardupilot(self) -> bool:
        """Whether the target says it is ArduPilot (its modes, parameters and answers are then ArduPilot's)."""
        return self.autopilot == mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA

    def mode_of(self, custom_mode: int) -> str:
        """The target's custom mode as a name, in its own autopilot's numbering."""
        return ardupilot_mode_name(custom_mode) if self.ardupilot else mode_name(custom_mode)

    # -- time and input --------------------------------------------------------------
    def now_s(self) -> float:
        """Seconds since the probe started on the autopilot's clock (its newest ``time_boot_ms`` on the
        API link, from the first one on; before it, wall time scaled by ``time_scale``)."""
        if self._ap_origin is None:
            return (time.monotonic() - self.t0) * self.scale
        return self._ap_origin[1] + (self.ap_ms - self._ap_origin[0]) / 1000.0

    def pump(self, wall_s: float) -> None:
        """Receive and dispatch for ``wall_s`` wall seconds; heartbeats and setpoints go out meanwhile."""
        end = time.monotonic() + wall_s
        while True:
            now = time.monotonic()
            for link in self.links:
                if now >= link.next_heartbeat and link.peer is not None:
                    link.send(mavlink.MAVLink_heartbeat_message(link.mav_type, mavlink.MAV_AUTOPILOT_INVALID,
                                                                0, 0, 0, 3))
                    link.next_heartbeat = now + 1.0 / self.scale
            left = end - now
            ready, _, _ = select.select([lk.sock for lk in self.links], [], [], max(0.0, min(left, 0.005)))
            for link in self.links:
                if link.sock in ready:
                    self._receive(link)
            if left <= 0:
                return

    def _receive(self, link: _Link) -> None:
        for data in link.udp.receive():
            self._rx_at = time.monotonic()
            msgs = self._parse(link, data)
            stamps = [s for m in msgs if (s := self._stamp_ms(m)) is not None]
            self._rx_stamp_ms = max(stamps) if stamps else None
            for msg in msgs:
                self._dispatch(link, msg)

    def _stamp_ms(self, m: Any) -> float | None:
        """The autopilot's clock in one of its messages (``time_boot_ms``, or ``time_usec`` since
        boot) [ms]; None for other senders' messages and messages without a stamp."""
        if self.target is None or not self._ours(m) or m.get_type() in ("SYSTEM_TIME", "HOME_POSITION"):
            return None  # SYSTEM_TIME's time_unix_usec is not since boot; HOME_POSITION's stamp is old
        if hasattr(m, "time_boot_ms"):
            return float(m.time_boot_ms)
        if hasattr(m, "time_usec"):
            return m.time_usec / 1000.0
        return None

    @staticmethod
    def _parse(link: _Link, data: bytes) -> list[Any]:
        """Every message of one datagram (pymavlink's ``parse_buffer`` stops at the first
        position that yields no message, leaving the rest for the next datagram)."""
        rx = link.rx
        msgs = []
        m = rx.parse_char(data)
        while True:
            if m is not None:
                msgs.append(m)
            left = rx.buf_len()
            if left == 0:
                return msgs
            m = rx.parse_char(b"")
            if m is None and rx.buf_len() == left:
                return msgs  # an incomplete frame: it waits for more bytes

    def _dispatch(self, link: _Link, msg: Any) -> None:
        t = msg.get_type()
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        now = self.now_s()
        if t.startswith("UNKNOWN") or t == "BAD_DATA":  # not in the dialect (e.g. PROTOCOL_VERSION): noted only
            self.watch.append([round(now, 3), link.name, t, {}])
            return
        link.log.append((now, msg))
        if t == "HEARTBEAT" and self.target is None and src[1] == 1 and msg.autopilot != mavlink.MAV_AUTOPILOT_INVALID:
            self.target = src
            self.autopilot = msg.autopilot
        ours = src == self.target
        if ours and self.signing_key is not None:
            self.frames_signed[msg.get_signed()] += 1
        if ours and link is self.api and hasattr(msg, "time_boot_ms") and t != "SET_ATTITUDE_TARGET":
            if self._ap_origin is None:
                self._ap_origin = (float(msg.time_boot_ms), now)
            self.ap_ms = max(self.ap_ms, float(msg.time_boot_ms))
            if self.stream is not None and self.ap_ms >= self._stream_next_ms:
                assert self.target is not None  # ``ours``: the message came from the target
                mask, thrust, q = self.stream
                self.api.send(mavlink.MAVLink_set_attitude_target_message(
                    int(self.ap_ms), self.target[0], self.target[1], mask, list(q), 0.0, 0.0, 0.0, thrust))
                self._stream_next_ms = self.ap_ms + 20.0
        if ours and t == "HEARTBEAT" and link is self.api:
            self.hb_state = {"mode": self.mode_of(msg.custom_mode), "armed": bool(msg.base_mode & 128),
                             "base_mode": msg.base_mode, "system_status": msg.system_status, "t": now}
        elif ours and t == "EXTENDED_SYS_STATE" and link is self.api:
            self.landed_state = msg.landed_state
        elif t == "STATUSTEXT":
            self.statustexts.append([round(now, 3), link.name, msg.severity, _fields(msg)["text"]])
        elif t == "COMMAND_ACK":
            self.acks.append([now, link.name, msg.command, msg.result, msg.progress, msg.result_param2,
                              msg.target_system, msg.target_component, src[1]])
        if t in WATCHED and ours:
            self.watch.append([round(now, 3), link.name, t, _fields(msg)])
        for fn in self._listeners:
            fn(link, msg)

    def wait_ap(self, seconds: float) -> None:
        """Wait ``seconds`` of the autopilot's clock (of wall time, scaled, until it streams a stamp)."""
        start = self.ap_ms
        if start < 0:
            self.pump(seconds / self.scale)
            return
        wall_end = time.monotonic() + seconds / self.scale * WALL_MARGIN + 1.0  # in case its clock stops
        while time.monotonic() < wall_end and self.ap_ms - start < seconds * 1000.0:
            self.pump(0.005)

    def wait_for(self, link: _Link, pred: Callable[[Any], bool], seconds: float) -> Any | None:
        """The first message on ``link`` (from now) that ``pred`` accepts, within ``seconds`` of autopilot time."""
        got: list[Any] = []

        def listen(lk: _Link, m: Any) -> None:
            if lk is link and not got and pred(m):
                got.append(m)
                self.matched_at = self._rx_at

        self._listeners.append(listen)
        try:
            start, wall_end = self.ap_ms, time.monotonic() + seconds / self.scale * WALL_MARGIN + 0.5
            while not got and time.monotonic() < wall_end:
                self.pump(0.005)
                if start >= 0 and self.ap_ms - start >= seconds * 1000.0:
                    break
        finally:
            self._listeners.remove(listen)
        return got[0] if got else None

    def _ours(self, m: Any) -> bool:
        return (m.get_srcSystem(), m.get_srcComponent()) == self.target

    # -- questions ----------------------------------------------------------------------
    def command(self, cmd: int, *params: float, use_int: bool = False, link: _Link | None = None,
                timeout_s: float = 3.0) -> dict[str, Any]:
        """Send a command; its ACK as a record (result, target, latency ...; ``None`` fields if no ACK within
        ``timeout_s`` of autopilot time).

        The latency is measured on the autopilot's clock, so that neither the machine's
        load nor the probe's own pauses enter it: a TIMESYNC request (tc1 0) goes in
        the command's datagram, and the autopilot's answer (tc1: its clock when it read
        the datagram [ns]) starts the latency; the newest stamp in the ACK's datagram
        (or, when the ACK travelled alone, the first stamp after it) ends it. Stamps
        are those of the samples sent, so the end is known to about one sample period
        (4 ms on PX4 SITL). An autopilot that answers no TIMESYNC is timed on the wall
        clock (send to the ACK's datagram, scaled by ``time_scale``, the garbage
        collector off meanwhile).
        """
        link = link or self.api
        assert self.target is not None
        p = list(params) + [0.0] * (7 - len(params))
        if use_int:
            msg = mavlink.MAVLink_command_int_message(self.target[0], self.target[1], 0, cmd, 0, 0, p[0], p[1], p[2],
                                                      p[3], int(p[4]), int(p[5]), p[6])
        else:
            msg = mavlink.MAVLink_command_long_message(self.target[0], self.target[1], cmd, 0, *p)
        self._timesync_marker += 1
        marker = self._timesync_marker
        read_at: list[float] = []
        acks: list[Any] = []
        sent_at: list[float] = []
        """The ACK's datagram's newest stamp, or the first stamp after the ACK [ms]."""

        def listen(lk: _Link, m: Any) -> None:
            if lk is not link or not self._ours(m):
                return
            if m.get_type() == "TIMESYNC" and m.tc1 != 0 and m.ts1 == marker:
                read_at.append(m.tc1 / 1e6)
            elif not acks:
                if m.get_type() == "COMMAND_ACK" and m.command == cmd:
                    acks.append(m)
                    self.matched_at = self._rx_at
                    if self._rx_stamp_ms is not None:
                        sent_at.append(self._rx_stamp_ms)
            elif not sent_at and (stamp := self._stamp_ms(m)) is not None:
                sent_at.append(stamp)

        self._listeners.append(listen)
        collecting = gc.isenabled()
        gc.disable()
        try:
            sent = time.monotonic()
            link.send(mavlink.MAVLink_timesync_message(0, marker), msg)
            start, wall_end = self.ap_ms, time.monotonic() + timeout_s / self.scale * WALL_MARGIN + 0.5
            while not (acks and (sent_at or not read_at)) and time.monotonic() < wall_end:
                self.pump(0.002)
                if not acks and start >= 0 and self.ap_ms - start >= timeout_s * 1000.0:
                    break
        finally:
            self._listeners.remove(listen)
            if collecting:
                gc.enable()
        if not acks:
            return {"result": None, "result_name": None, "latency_ms": None, "label": None}
        ack = acks[0]
        if read_at and sent_at:
            latency = sent_at[0] - read_at[0]
        else:
            latency = (self.matched_at - sent) * 1000.0 * self.scale
        name = mavlink.enums["MAV_RESULT"][ack.result].name if ack.result in mavlink.enums["MAV_RESULT"] else None
        return {"result": ack.result, "result_name": name, "progress": ack.progress, "result_param2": ack.result_param2,
                "target": [ack.target_system, ack.target_component], "ack_compid": ack.get_srcComponent(),
                "latency_ms": round(latency, 1), "label": None}

    def _with_reply(self, record: dict[str, Any], link: _Link, start: int, reply_type: str | None,
                    baseline: set[str], settle_s: float = 0.5) -> dict[str, Any]:
        self.wait_ap(settle_s)
        after = [m for _, m in link.log[start:] if self._ours(m)]
        replies = [_fields(m) for m in after if m.get_type() == reply_type] if reply_type else []
        record["reply"] = (replies if reply_type == "AVAILABLE_MODES" else (replies[0] if replies else None))
        # TIMESYNC answers the probe's own clock requests (see :meth:`command`).
        record["other_msgs_after"] = sorted({m.get_type() for m in after} - baseline
                                            - {"COMMAND_ACK", "STATUSTEXT", "TIMESYNC"})
        return record

    def request(self, msg_id: int, reply_type: str | None, baseline: set[str], use_int: bool = False,
                cmd: int = mavlink.MAV_CMD_REQUEST_MESSAGE) -> dict[str, Any]:
        start = len(self.api.log)
        rec = self.command(cmd, float(msg_id), use_int=use_int)
        return self._with_reply(rec, self.api, start, reply_type, baseline)

    def rates(self, link: _Link, seconds: float) -> dict[str, float]:
        """Messages per second of autopilot time on ``link``, by type (other components' HEARTBEAT as HEARTBEAT@s/c)."""
        return self._rates((link,), seconds)[link.name]

    def _rates(self, links: Sequence[_Link], seconds: float) -> dict[str, dict[str, float]]:
        """:meth:`rates` of several links over one window of ``seconds`` of autopilot time."""
        starts, ap0 = [len(link.log) for link in links], self.ap_ms
        self.wait_ap(seconds)
        span = (self.ap_ms - ap0) / 1000.0 if ap0 >= 0 else seconds
        out = {}
        for link, start in zip(links, starts):
            counts: Counter[str] = Counter()
            for _, m in link.log[start:]:
                t = m.get_type()
                if self._ours(m):
                    counts[t] += 1
                elif t == "HEARTBEAT":
                    counts[f"HEARTBEAT@{m.get_srcSystem()}/{m.get_srcComponent()}"] += 1
            out[link.name] = {k: round(v / span, 1) for k, v in sorted(counts.items())}
        return out

    def heartbeat_now(self, after_s: float = 0.1) -> dict[str, Any]:
        """The autopilot's state from its next HEARTBEAT at least ``after_s`` of autopilot time from now."""
        self.wait_ap(after_s)
        hb = self.wait_for(self.api, lambda m: m.get_type() == "HEARTBEAT" and self._ours(m), 3.0)
        if hb is None:
            return {"mode": None, "armed": None, "base_mode": None, "system_status": None}
        return {"mode": self.mode_of(hb.custom_mode), "armed": bool(hb.base_mode & 128), "base_mode": hb.base_mode,
                "system_status": hb.system_status}

    def read_param(self, name: str) -> dict[str, Any] | None:
        assert self.target is not None
        self.api.send(mavlink.MAVLink_param_request_read_message(self.target[0], self.target[1], name.encode(), -1))
        pv = self.wait_for(self.api, lambda m: m.get_type() == "PARAM_VALUE" and _fields(m)["param_id"] == name
                           and self._ours(m), 1.0)
        if pv is None:
            return None
        return {"value": self._param_value(pv), "type": pv.param_type, "index": pv.param_index, "count": pv.param_count}

    def _param_value(self, pv: Any) -> Any:
        """A PARAM_VALUE's value: the float, or for an INT32 from PX4 both readings of its float field."""
        if pv.param_type == mavlink.MAV_PARAM_TYPE_INT32 and not self.ardupilot:
            return {"raw_float": pv.param_value,
                    "bytewise_int": struct.unpack("<i", struct.pack("<f", pv.param_value))[0]}
        return pv.param_value

    def _param_float(self, value: float, param_type: int) -> float:
        """``value`` as the float field of PARAM_SET: INT32 bytewise for PX4, a float cast for ArduPilot."""
        if param_type == mavlink.MAV_PARAM_TYPE_INT32 and not self.ardupilot:
            return struct.unpack("<f", struct.pack("<i", int(value)))[0]
        return float(value)

    def set_param(self, name: str, value: float) -> dict[str, Any]:
        """PARAM_SET of ``name`` to ``value`` (in the parameter's own type, as read first): the value before,
        the PARAM_VALUE echo's (None if none came within 1 s) and a fresh read's afterwards."""
        assert self.target is not None
        before = self.read_param(name)
        if before is None:
            return {"before": None, "echo": None, "readback": None}
        ptype = before["type"]
        self.api.send(mavlink.MAVLink_param_set_message(self.target[0], self.target[1], name.encode(),
                                                        self._param_float(value, ptype), ptype))
        echo = self.wait_for(self.api, lambda m: m.get_type() == "PARAM_VALUE" and _fields(m)["param_id"] == name
                             and self._ours(m), 1.0)
        after = self.read_param(name)
        return {"before": before["value"], "type": ptype,
                "echo": None if echo is None else self._param_value(echo),
                "readback": None if after is None else after["value"]}

    def signing(self) -> dict[str, Any]:
        """With ``signing_key``: REQUEST_MESSAGE(AUTOPILOT_VERSION) sent signed, unsigned and signed with
        another key (each its ACK's record, result None when unanswered), whether the signed one's ACK
        carried a valid signature, and how many of the target's messages did (``signed`` / ``unsigned``)."""
        assert self.target is not None and self.signing_key is not None
        out: dict[str, Any] = {}
        version = float(mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
        acks_signed: list[bool] = []

        def listen(lk: _Link, m: Any) -> None:
            if lk is self.api and m.get_type() == "COMMAND_ACK" and self._ours(m):
                acks_signed.append(m.get_signed())

        self._listeners.append(listen)
        try:
            out["signed command"] = self.command(mavlink.MAV_CMD_REQUEST_MESSAGE, version)
        finally:
            self._listeners.remove(listen)
        out["signed command"]["ack_signed"] = bool(acks_signed) and acks_signed[0]
        plain = mavlink.MAVLink(None, *self.api.ident)
        forger = mavlink.MAVLink(None, *self.api.ident)
        forger.signing.secret_key = bytes(b ^ 0xFF for b in self.signing_key)
        forger.signing.timestamp = unix_to_signing_time(time.time())
        forger.signing.sign_outgoing = True
        for key, codec in (("unsigned command", plain), ("command signed with another key", forger)):
            tx, self.api.tx = self.api.tx, codec
            try:
                out[key] = self.command(mavlink.MAV_CMD_REQUEST_MESSAGE, version, timeout_s=1.0)
            finally:
                self.api.tx = tx
        out["frames"] = {"signed": self.frames_signed[True], "unsigned": self.frames_signed[False]}
        return out

    def _set_mode_confirmed(self, mode: str, seconds: float) -> dict[str, Any]:
        """DO_SET_MODE to ArduCopter's ``mode``, repeated each second until HEARTBEAT shows it (ArduCopter can
        ignore it early after boot) or ``seconds`` of autopilot time pass: the last ACK and the mode seen."""
        number = ACM_MODE_NUMBERS[mode]
        start, rec = self.now_s(), {}
        while self.now_s() - start < seconds:
            rec = self.command(mavlink.MAV_CMD_DO_SET_MODE, 1, number)
            if self.heartbeat_now()["mode"] == mode:
                break
            self.wait_ap(1.0)
        return {**rec, "mode_seen": self.hb_state.get("mode")}

    def _arm_until(self, seconds: float) -> dict[str, Any]:
        """ARM repeated each 2 s until ACCEPTED (ArduCopter refuses while its sensors settle) or ``seconds``
        of autopilot time pass: the last ACK, the refusals before it, and whether HEARTBEAT shows it armed."""
        start, refused, rec = self.now_s(), 0, {}
        while self.now_s() - start < seconds:
            rec = self.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
            if rec["result"] == mavlink.MAV_RESULT_ACCEPTED:
                break
            refused += 1
            self.wait_ap(2.0)
        return {**rec, "refused_before": refused, "armed_seen": self.heartbeat_now()["armed"]}

    def guided_nogps(self, arm_wait_s: float = 30.0) -> dict[str, Any]:
        """ArduCopter's counterpart of OFFBOARD on the ground (arms the vehicle, thrust stays at a descent):
        GUIDED_NOGPS entered while disarmed, armed in it, level attitude targets (type_mask 7, thrust 0: a
        descent rate, so it stays on the ground) for 1 s, then none: the (t_s, mode, armed) changes for
        GUID_TIMEOUT + 2 s, then DISARM."""
        out: dict[str, Any] = {"0 boot mode": self.heartbeat_now()}
        out["1 DO_SET_MODE GUIDED_NOGPS, disarmed"] = self._set_mode_confirmed("GUIDED_NOGPS", 10.0)
        out["2 ARM in GUIDED_NOGPS"] = self._arm_until(arm_wait_s)
        self.stream = (7, 0.0, (1.0, 0.0, 0.0, 0.0))
        self.wait_ap(1.0)
        self.stream = None
        timeout = self.read_param("GUID_TIMEOUT")
        watch_s = (float(timeout["value"]) if timeout else 3.0) + 2.0
        out["3 after setpoints stop: (t_s, mode, armed)"] = self._track(
            watch_s, lambda: (self.hb_state["mode"], self.hb_state["armed"]))
        out["4 DISARM"] = self.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0)
        out["4 -> heartbeat"] = self.heartbeat_now()
        return out

    def has_position(self) -> bool:
        """Whether the target has sent a LOCAL_POSITION_NED (PX4 and ArduCopter send none without an estimate)."""
        return any(m.get_type() == "LOCAL_POSITION_NED" and self._ours(m) for _, m in self.api.log)

    def arm_without_position(self) -> dict[str, Any]:
        """ARM in a mode that needs a position (PX4 Hold, ArduCopter LOITER) while the autopilot has none:
        the ACK, and whether HEARTBEAT then shows it armed (it is disarmed again if so)."""
        if self.ardupilot:
            mode = self._set_mode_confirmed("LOITER", 5.0)
        else:
            mode = self.command(mavlink.MAV_CMD_DO_SET_MODE, 1, 4, 3)
        rec = self.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        armed = self.heartbeat_now()["armed"]
        if armed:
            self.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0)
        return {"mode": mode, "arm": rec, "armed_seen": armed}

    # -- the probe, one section at a time -----------------------------------------------------
    def connect(self) -> dict[str, float]:
        """Wait for the autopilot's HEARTBEAT on every link, then 1 s more (so that each side hears the
        other's: forwarding); the time of the first on each link [s of the probe's clock]."""
        first: dict[str, float] = {}
        end = time.monotonic() + self.hb_timeout_s
        while len(first) < len(self.links) and time.monotonic() < end:
            self.pump(0.01)
            for link in self.links:
                # The autopilot's own: a plant forwards other components' HEARTBEATs between links,
                # and the first to arrive on a link can be our other link's, forwarded.
                if link.name not in first and self.target is not None and any(
                        m.get_type() == "HEARTBEAT" and self._ours(m) for _, m in link.log):
                    first[link.name] = self.now_s()
        if self.target is None or len(first) < len(self.links):
            raise ProbeError(f"no autopilot HEARTBEAT on {' and '.join(lk.name for lk in self.links)} within "
                             f"{self.hb_timeout_s:g} s (heard on: {', '.join(first) or 'none'})")
        self.wait_ap(1.0)
        return first

    def default_rates(self, seconds: float = 5.0) -> dict[str, dict[str, float]]:
        """Each link's stream rates before anything is asked [Hz, by type] over the same ``seconds`` of
        autopilot time."""
        return self._rates(self.links, seconds)

    def heartbeats(self, default_rates: Mapping[str, Mapping[str, float]]) -> dict[str, Any]:
        """Per link: the first HEARTBEAT of every component heard (by ``sysid/compid``) and the target's rate."""
        out: dict[str, Any] = {}
        for link in self.links:
            comps: dict[str, Any] = {}
            for _, m in link.log:
                if m.get_type() == "HEARTBEAT":
                    key = f"{m.get_srcSystem()}/{m.get_srcComponent()}"
                    comps.setdefault(key, {"type": m.type, "autopilot": m.autopilot, "base_mode": m.base_mode,
                                           "custom_mode": m.custom_mode, "mode": self.mode_of(m.custom_mode),
                                           "system_status": m.system_status, "mavlink_version": m.mavlink_version})
            out[link.name] = {"components": comps, "rate_hz": default_rates[link.name].get("HEARTBEAT", 0.0)}
        return out

    def sys_status(self) -> dict[str, Any]:
        """The newest SYS_STATUS's health fields (``ready``: whether it sets the pre-arm bit); {} if none came."""
        sys_status = next((m for _, m in reversed(self.api.log) if m.get_type() == "SYS_STATUS" and self._ours(m)),
                          None)
        if sys_status is None:
            return {}
        health = sys_status.onboard_control_sensors_health
        return {"ready": {"how": "prearm healthy" if health & 0x10000000 else "no prearm bit in SYS_STATUS"},
                "sys_status": {k: getattr(sys_status, k) for k in (
                    "onboard_control_sensors_present", "onboard_control_sensors_enabled",
                    "onboard_control_sensors_health", "load", "voltage_battery", "battery_remaining",
                    "errors_comm")}}

    def run(self) -> dict[str, Any]:
        """Ask every question; the answers in ``probe.json``'s layout."""
        out: dict[str, Any] = {"t_start_wall": time.time()}
        out["first_hb_s"] = self.connect()
        out["default_rates_hz"] = self.default_rates()
        baseline = {name: {k for k in rates if "@" not in k} for name, rates in out["default_rates_hz"].items()}
        out["heartbeat"] = self.heartbeats(out["default_rates_hz"])
        out.update(self.sys_status())
        out["requests"] = self.requests(baseline)
        out["params"] = self.params()
        out["ground_commands"] = self.ground()
        out["flight"] = self.flight()
        out["statustext_all"] = self.statustexts
        out["acks_all"] = self.acks
        out["watch_all"] = self.watch
        return out

    def requests(self, baseline: Mapping[str, set[str]]) -> dict[str, Any]:
        """REQUEST_MESSAGE, SET_MESSAGE_INTERVAL (and the rates it gives), GET_MESSAGE_INTERVAL, an unknown
        command, TIMESYNC, the mission list and an unknown parameter name on the GCS link (on the API
        link when there is none). ``baseline``: each link's default stream types, not counted as replies."""
        b = baseline["api"]
        gcs = self.gcs or self.api
        r: dict[str, Any] = {}
        r["REQUEST_MESSAGE(AUTOPILOT_VERSION)"] = self.request(148, "AUTOPILOT_VERSION", b)
        r["REQUEST_MESSAGE(AUTOPILOT_VERSION)"].pop("other_msgs_after")
        for key, kwargs in (("REQUEST_MESSAGE(AUTOPILOT_VERSION) as COMMAND_INT", {"use_int": True}),
                            ("REQUEST_AUTOPILOT_CAPABILITIES(520)", {"cmd": 520})):
            msg_id = 1 if "520" in key else 148
            rec = self.request(msg_id, "AUTOPILOT_VERSION", b, **kwargs)
            rec["reply_seen"] = rec.pop("reply") is not None
            rec.pop("other_msgs_after")
            r[key] = rec
        for name, mid, reply in (("PROTOCOL_VERSION", 300, "PROTOCOL_VERSION"), ("COMPONENT_METADATA", 397, None),
                                 ("COMPONENT_INFORMATION", 395, "COMPONENT_INFORMATION"),
                                 ("AVAILABLE_MODES", 435, "AVAILABLE_MODES"), ("HOME_POSITION", 242, "HOME_POSITION"),
                                 ("ID9999", 9999, None)):
            r[f"REQUEST_MESSAGE({name})"] = self.request(mid, reply, b)
        rec = self.request(1, "PROTOCOL_VERSION", b, cmd=519)
        rec["reply_seen"] = rec.pop("reply") is not None
        rec.pop("other_msgs_after")
        r["REQUEST_PROTOCOL_VERSION(519)"] = rec
        r["GET_MESSAGE_INTERVAL(ATTITUDE)"] = self.request(30, "MESSAGE_INTERVAL", b, cmd=510)
        rec = self.request(1, None, b, cmd=519)
        rec.pop("reply")
        r["REQUEST_PROTOCOL_VERSION(519) again"] = rec
        interval = mavlink.MAV_CMD_SET_MESSAGE_INTERVAL
        r["SET_MESSAGE_INTERVAL(ATTITUDE,250Hz)"] = self.command(interval, 30, 4000)
        r["SET_MESSAGE_INTERVAL(LOCAL_POSITION_NED,250Hz)"] = self.command(interval, 32, 4000)
        r["SET_MESSAGE_INTERVAL(EXTENDED_SYS_STATE,50Hz)"] = self.command(interval, 245, 20000)
        start = len(self.api.log)
        rates = self.rates(self.api, 4.0)
        r["rates_after_set_interval_hz"] = {k: rates.get(k, 0.0) for k in ("ATTITUDE", "LOCAL_POSITION_NED",
                                                                            "EXTENDED_SYS_STATE")}
        r["time_boot_ms_pairing(companion rule, 250 Hz)"], r["ATTITUDE time_boot_ms steps"] = \
            _pairing([m for _, m in self.api.log[start:] if self._ours(m)])
        r["SET_MESSAGE_INTERVAL(HEARTBEAT,10Hz)"] = self.command(interval, 0, 100000)
        r["SET_MESSAGE_INTERVAL(AUTOPILOT_VERSION,1Hz)"] = self.command(interval, 148, 1000000)
        r["SET_MESSAGE_INTERVAL(ID9999,1Hz)"] = self.command(interval, 9999, 1000000)
        r["SET_MESSAGE_INTERVAL(ATTITUDE,-1 stop)"] = self.command(interval, 30, -1)
        self.wait_ap(0.3)
        r["ATTITUDE_rate_after_stop_hz"] = self.rates(self.api, 2.0).get("ATTITUDE", 0.0)
        r["SET_MESSAGE_INTERVAL(ATTITUDE,0 default)"] = self.command(interval, 30, 0)
        self.wait_ap(0.3)
        r["ATTITUDE_rate_after_default_hz"] = self.rates(self.api, 2.0).get("ATTITUDE", 0.0)
        r["unknown command 31010 (USER_1)"] = self.command(31010)
        assert self.target is not None
        self.api.send(mavlink.MAVLink_timesync_message(0, 123456789))
        ts = self.wait_for(self.api, lambda m: m.get_type() == "TIMESYNC" and m.ts1 == 123456789 and self._ours(m), 2.0)
        r["TIMESYNC reply"] = {"tc1": ts.tc1, "ts1": ts.ts1} if ts is not None else None
        start = len(gcs.log)
        gcs.send(mavlink.MAVLink_mission_request_list_message(self.target[0], 0, 0))
        count = self.wait_for(gcs, lambda m: m.get_type() == "MISSION_COUNT" and self._ours(m), 2.0)
        r["MISSION_REQUEST_LIST(mission) reply"] = (
            {k: getattr(count, k) for k in ("target_system", "target_component", "count", "mission_type")}
            if count is not None else None)
        r["MISSION_REQUEST_LIST other_msgs_after(gcs)"] = self._with_reply({}, gcs, start, None,
                                                                           baseline[gcs.name])["other_msgs_after"]
        start = len(gcs.log)
        gcs.send(mavlink.MAVLink_param_request_read_message(self.target[0], self.target[1], b"NOT_A_PARAM", -1))
        r["PARAM_REQUEST_READ(unknown name) other_msgs_after(gcs)"] = self._with_reply(
            {}, gcs, start, None, baseline[gcs.name], settle_s=1.0)["other_msgs_after"]
        return r

    def params(self, names: Sequence[str] | None = None) -> dict[str, Any]:
        """PARAM_REQUEST_LIST (what came, how fast) and PARAM_REQUEST_READ of each of ``names`` (default: the
        autopilot's own, PARAMS_READ or PARAMS_READ_ARDUPILOT; an unknown one answers None)."""
        assert self.target is not None
        names = names if names is not None else (PARAMS_READ_ARDUPILOT if self.ardupilot else PARAMS_READ)
        got: list[tuple[float, Any]] = []

        def listen(lk: _Link, m: Any) -> None:
            if lk is self.api and m.get_type() == "PARAM_VALUE" and self._ours(m):
                got.append((self.now_s(), m))

        self._listeners.append(listen)
        try:
            self.api.send(mavlink.MAVLink_param_request_list_message(self.target[0], self.target[1]))
            while True:
                n = len(got)
                self.wait_ap(1.0)
                if len(got) == n:
                    break
        finally:
            self._listeners.remove(listen)
        listed = {_fields(m)["param_id"]: m for _, m in got}
        listing = {"param_count_field": sorted({m.param_count for _, m in got}), "unique_received": len(listed),
                   "messages_received": len(got),
                   "duration_s": round(got[-1][0] - got[0][0], 2) if got else 0.0,
                   "int_typed": sum(1 for m in listed.values() if m.param_type == mavlink.MAV_PARAM_TYPE_INT32),
                   "float_typed": sum(1 for m in listed.values() if m.param_type == mavlink.MAV_PARAM_TYPE_REAL32)}
        return {"PARAM_REQUEST_LIST": listing, "PARAM_REQUEST_READ": {n: self.read_param(n) for n in names}}

    def ground(self) -> dict[str, Any]:
        """PX4's ground sequence: mode changes and arming, with and without setpoints (arms the vehicle)."""
        g: dict[str, Any] = {"0 boot mode": self.heartbeat_now()}
        mode, arm, takeoff, land = (mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_CMD_COMPONENT_ARM_DISARM,
                                    mavlink.MAV_CMD_NAV_TAKEOFF, mavlink.MAV_CMD_NAV_LAND)
        offboard, hold = (1, 6, 0), (1, 4, 3)
        steps: list[tuple[str, tuple[Any, ...], bool]] = [
            ("1 DO_SET_MODE OFFBOARD, disarmed, no setpoints", (mode, *offboard), True),
            ("2 DO_SET_MODE Hold", (mode, *hold), True),
            ("3 ARM in Hold on ground", (arm, 1), True),
            ("4 ARM again (already armed)", (arm, 1), False),
            ("5 DISARM", (arm, 0), True),
            ("6 DISARM again (already disarmed)", (arm, 0), False),
            ("7 NAV_TAKEOFF disarmed", (takeoff, 0, 0, 0, NAN, NAN, NAN, NAN), True),
            ("8 NAV_LAND disarmed on ground", (land, 0, 0, 0, NAN, NAN, NAN, NAN), True),
            ("9 DO_SET_MODE Hold", (mode, *hold), False),
        ]
        for key, cmd, hb in steps:
            g[key] = self.command(*cmd)
            if hb:
                g[f"{key.split()[0]} -> heartbeat"] = self.heartbeat_now()
        self.stream = (128, 0.0, (1.0, 0.0, 0.0, 0.0))  # rate setpoints, thrust 0
        self.wait_ap(1.5)
        g["10 DO_SET_MODE OFFBOARD, disarmed, after 1.5 s of rate setpoints (50 Hz)"] = self.command(mode, *offboard)
        g["10 -> heartbeat"] = self.heartbeat_now()
        g["11 ARM in OFFBOARD with setpoints (thrust 0)"] = self.command(arm, 1)
        g["11 -> heartbeat"] = self.heartbeat_now()
        g["12 DISARM"] = self.command(arm, 0)
        self.stream = None
        self.wait_ap(2.5)
        g["12 -> heartbeat (stream stopped 2.5 s, disarmed)"] = self.heartbeat_now(0.0)
        g["13 ARM in OFFBOARD, stream stopped"] = self.command(arm, 1)
        g["13 -> heartbeat"] = self.heartbeat_now()
        g["14 DO_SET_MODE Hold"] = self.command(mode, *hold)
        g["14 -> heartbeat"] = self.heartbeat_now()
        return g

    def _altitude(self) -> float | None:
        lpn = next((m for _, m in reversed(self.api.log) if m.get_type() == "LOCAL_POSITION_NED" and self._ours(m)),
                   None)
        return None if lpn is None else -lpn.z

    def _track(self, seconds: float, fields: Callable[[], tuple[Any, ...]], stop: Callable[[], bool] | None = None,
               alt: list[float] | None = None) -> list[list[Any]]:
        """``fields()`` sampled each heartbeat over ``seconds`` of autopilot time, kept when it changes."""
        t0, out, last = self.now_s(), [], None
        start = self.ap_ms
        while self.ap_ms - start < seconds * 1000.0:
            self.pump(0.02)
            if self.hb_state:
                cur = fields()
                if cur != last:
                    out.append([round(self.now_s() - t0, 2), *cur])
                    last = cur
            if alt is not None:
                a = self._altitude()
                if a is not None:
                    alt.append(a)
            if stop is not None and stop():
                break
        return out

    def flight(self) -> dict[str, Any]:
        """PX4's flight: takeoff, OFFBOARD in the air, the setpoints stop (the failsafe), the landing."""
        f: dict[str, Any] = {}
        arm, mode = mavlink.MAV_CMD_COMPONENT_ARM_DISARM, mavlink.MAV_CMD_DO_SET_MODE
        hover_rec = self.read_param("MPC_THR_HOVER")
        hover = float(hover_rec["value"]) if hover_rec else 0.5
        f["ARM in Hold"] = self.command(arm, 1)
        f["NAV_TAKEOFF armed"] = self.command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, NAN, NAN, NAN, NAN)
        alts: list[float] = []
        seen_takeoff = [False]

        def takeoff_done() -> bool:
            seen_takeoff[0] = seen_takeoff[0] or self.hb_state.get("mode") == "AUTO_TAKEOFF"
            return seen_takeoff[0] and self.hb_state.get("mode") == "AUTO_LOITER"

        f["takeoff modes (t from command)"] = self._track(
            20.0, lambda: (self.hb_state["mode"], self.hb_state["armed"]), takeoff_done, alts)
        f["takeoff alt_max_m"] = round(max(alts), 2) if alts else None
        self.stream = (7, hover, (1.0, 0.0, 0.0, 0.0))  # attitude + thrust, body rates ignored
        self.wait_ap(1.0)
        f["DO_SET_MODE OFFBOARD in the air (attitude+thrust setpoints)"] = self.command(mode, 1, 6, 0)
        f["-> heartbeat"] = self.heartbeat_now()
        self.wait_ap(1.0)
        self.stream = None
        n_texts = len(self.statustexts)
        t_stop = self.now_s()
        f["after setpoints stop: (t_s, mode, armed, system_status)"] = self._track(
            16.0, lambda: (self.hb_state["mode"], self.hb_state["armed"], self.hb_state["system_status"]))
        f["after setpoints stop: statustext"] = [[round(t - t_stop, 2), sev, text]
                                                 for t, _, sev, text in self.statustexts[n_texts:]]
        alt = self._altitude()
        f["alt_m at +16 s"] = round(alt, 2) if alt is not None else None
        f["NAV_LAND in the air"] = self.command(mavlink.MAV_CMD_NAV_LAND, 0, 0, 0, NAN, NAN, NAN, NAN)
        self.wait_ap(0.05)
        f["after NAV_LAND: (t_s, mode, armed, landed_state)"] = [
            [0.05, self.hb_state.get("mode"), self.hb_state.get("armed"), self.landed_state]]
        return f

    def close(self) -> None:
        for link in self.links:
            link.close()


def _pairing(msgs: Sequence[Any]) -> tuple[dict[str, Any], dict[str, int]]:
    """The companion's pairing rule at 250 Hz: an ATTITUDE pairs with the newest LOCAL_POSITION_NED
    no older than 1.5 periods (6 ms); histogram of the position's age and of ATTITUDE's stamp steps."""
    newest_pos, paired, stale, last_att = None, 0, 0, None
    ages: Counter[str] = Counter()
    steps: Counter[str] = Counter()
    for m in msgs:
        t = m.get_type()
        if t == "LOCAL_POSITION_NED":
            newest_pos = m.time_boot_ms
        elif t == "ATTITUDE":
            if last_att is not None and m.time_boot_ms > last_att:
                steps[str(m.time_boot_ms - last_att)] += 1
            last_att = m.time_boot_ms
            if newest_pos is not None and 0 <= m.time_boot_ms - newest_pos <= 6:
                paired += 1
                ages[str(m.time_boot_ms - newest_pos)] += 1
            else:
                stale += 1
    return ({"paired": paired, "stale": stale, "age_ms_hist": dict(sorted(ages.items(), key=lambda kv: int(kv[0])))},
            dict(sorted(steps.items(), key=lambda kv: int(kv[0]))))


# -- the diff ------------------------------------------------------------------------------------
IGNORED = ("t_start_wall", "first_hb_s.*", "ready.*", "statustext_all*", "acks_all*", "watch_all*", "*.label",
           "requests.TIMESYNC reply.tc1")
"""Paths that are logs or clocks, not answers."""
LATENCY_MS = (-4.0, 30.0)
"""A COMMAND_ACK latency within this range [ms] counts as PX4's (the recording: 0.9 to 15.2 ms on the
wall clock). Measured on the autopilot's clock (:meth:`Probe.command`), the end is a sample stamp: up
to one sample period (4 ms) before the ACK left, or, for an ACK that travelled alone, up to two after."""
TOLERANCES: tuple[tuple[str, float, float], ...] = (
    # (path pattern, absolute tolerance, relative tolerance)
    ("heartbeat.*.rate_hz", 0.15, 0.0),
    ("default_rates_hz.*", 0.0, 0.1),
    ("requests.rates_after_set_interval_hz.*", 0.0, 0.05),
    ("requests.ATTITUDE_rate_after_*", 0.0, 0.1),
    ("flight.takeoff modes (t from command).*.0", 1.5, 0.0),
    ("flight.after setpoints stop: (t_s, mode, armed, system_status).*.0", 1.5, 0.0),
    ("flight.after setpoints stop: statustext.*.0", 1.5, 0.0),
    ("flight.takeoff alt_max_m", 0.3, 0.0),
    ("flight.alt_m at +16 s", 0.3, 0.0),
    ("params.PARAM_REQUEST_LIST.duration_s", 0.0, 0.25),
)


@dataclass(frozen=True)
class Difference:
    """One answer that differs: where (a dotted path into the probe), PX4's and the other's value."""

    path: str
    reference: Any
    candidate: Any

    def __str__(self) -> str:
        return f"{self.path}: reference {self.reference!r}, candidate {self.candidate!r}"


_MISSING = "<missing>"


def flatten(doc: Any, prefix: str = "") -> dict[str, Any]:
    """A probe (or any part of one) as {dotted path: value}, the paths :func:`compare` reports."""
    if isinstance(doc, Mapping):
        if not doc:
            return {prefix: {}}
        out: dict[str, Any] = {}
        for k, v in doc.items():
            out.update(flatten(v, f"{prefix}.{k}" if prefix else str(k)))
        return out
    if isinstance(doc, list):
        if not doc:
            return {prefix: []}
        out = {}
        for i, v in enumerate(doc):
            out.update(flatten(v, f"{prefix}.{i}"))
        return out
    return {prefix: doc}


def _normalise(v: Any) -> Any:
    if isinstance(v, str):
        return v.rstrip("\t")  # PX4's event-rendered texts end in a tab
    if isinstance(v, bool) or v is None:
        return v
    if isinstance(v, float) and math.isnan(v):
        return "nan"
    return v


def _same(path: str, a: Any, b: Any) -> bool:
    a, b = _normalise(a), _normalise(b)
    if path.endswith(".latency_ms") and isinstance(b, (int, float)) and not isinstance(b, bool):
        return LATENCY_MS[0] <= b <= LATENCY_MS[1]
    if a == b:
        return True
    numeric = all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in (a, b))
    if numeric:
        for pattern, abs_tol, rel_tol in TOLERANCES:
            if fnmatch.fnmatchcase(path, pattern):
                return abs(a - b) <= abs_tol + rel_tol * abs(a)
    return False


def compare(reference: Mapping[str, Any], candidate: Mapping[str, Any]) -> list[Difference]:
    """Every answer of ``candidate`` that differs from ``reference`` (both in ``probe.json``'s layout)."""
    ra, ca = flatten(reference), flatten(candidate)
    out = []
    for path in sorted(set(ra) | set(ca)):
        if any(fnmatch.fnmatchcase(path, p) for p in IGNORED):
            continue
        a, b = ra.get(path, _MISSING), ca.get(path, _MISSING)
        if not _same(path, a, b):
            out.append(Difference(path, a, b))
    return out


def undocumented(differences: Iterable[Difference], documented: Iterable[str]) -> list[Difference]:
    """The differences no documented path pattern (fnmatch, e.g. ``params.*.index``) covers."""
    patterns = list(documented)
    return [d for d in differences if not any(fnmatch.fnmatchcase(d.path, p) for p in patterns)]


_ROW = re.compile(r"^\|\s*`([^`]+)`\s*\|")


def documented_patterns(markdown: str, table: str = "probe-differences") -> list[str]:
    """The path patterns of the differences table between ``<!-- {table}:start -->`` and ``:end -->``."""
    m = re.search(rf"<!-- {re.escape(table)}:start -->(.*?)<!-- {re.escape(table)}:end -->", markdown, re.S)
    if m is None:
        raise ValueError(f"no <!-- {table}:start --> ... :end --> table found")
    return [row.group(1) for line in m.group(1).splitlines() if (row := _ROW.match(line.strip()))]


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m sitl_plant.probe", description=__doc__.split("\n\n")[0])
    p.add_argument("--api", default="udpin:127.0.0.1:14540", help="where the autopilot's API link sends")
    p.add_argument("--gcs", default="udpin:127.0.0.1:14550", help="where the autopilot's GCS link sends")
    p.add_argument("--time-scale", type=float, default=1.0, help="the autopilot's speed-up (for ACK latencies)")
    p.add_argument("--out", help="write the probe here (default: stdout)")
    p.add_argument("--diff", nargs=2, metavar=("REFERENCE", "CANDIDATE"), help="compare two probe files instead")
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    try:
        if args.diff:
            ref, cand = (json.loads(open(f, encoding="utf-8").read()) for f in args.diff)
            for d in compare(ref, cand):
                print(d)
            return 0
        probe = Probe(args.api, args.gcs, args.time_scale)
        try:
            result = probe.run()
        finally:
            probe.close()
    except (ValueError, OSError, ProbeError) as exc:
        print(f"probe: {exc}", file=sys.stderr)
        return 2
    text = json.dumps(result, indent=1, default=str)
    if args.out:
        with open(args.out, "w", encoding="utf-8") as f:
            f.write(text)
    else:
        print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
