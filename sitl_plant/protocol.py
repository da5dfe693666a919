"""PX4's MAVLink micro-services as the plant's runtime uses them (codec layer: no sockets, no clock).

Time is simulated time in milliseconds, handed in by the caller, so that a
lockstep run stays deterministic. What is here:

* :class:`Deferred` - replies due at a later simulated time (COMMAND_ACK latency);
* :func:`ack_delay_ms` - when PX4 would answer a command;
* :class:`ParamStream` - PARAM_REQUEST_LIST answered a few parameters per step;
* :class:`MissionManager` - the mission protocol (missions, fences, rally points:
  download, upload, clear) after PX4's ``mavlink_mission.cpp``, items stored but
  never flown;
* :class:`PeerState` - what the plant knows of the far end of one link.
"""

from __future__ import annotations

import heapq
import itertools
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from sitl_plant.mavlink_io import MAVLinkMessage, mavlink

COMMANDER_PERIOD_MS = 10.0
"""PX4's commander handles commands in its 100 Hz cycle."""
ACK_JITTER_MS = (2.0, 8.0)
"""Uniform delay from the handling module to the wire (uORB, the mavlink module's send loop) [ms]."""
MAVLINK_HANDLED = frozenset({
    mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAV_CMD_GET_MESSAGE_INTERVAL, mavlink.MAV_CMD_REQUEST_MESSAGE,
    mavlink.MAV_CMD_REQUEST_PROTOCOL_VERSION, mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES,
})
"""Commands PX4's mavlink module answers itself (no commander cycle to wait for)."""

PARAMS_PER_MS = 1.0
"""PARAM_REQUEST_LIST pace: the recorded PX4 sent 897 parameters in 0.87 s."""
PARAM_BURST = 20
"""At most this many PARAM_VALUEs per step, as PX4's parameter manager sends per loop on UDP."""

MISSION_RETRY_MS = 250.0
"""PX4 re-sends a MISSION_REQUEST after this long without the item (MAVLINK_MISSION_RETRY_TIMEOUT_DEFAULT)."""
MISSION_TIMEOUT_MS = 5000.0
"""A transfer with no message from the partner for this long ends with "Operation timeout"."""
MISSION_MAX_ITEMS = {mavlink.MAV_MISSION_TYPE_MISSION: 500, mavlink.MAV_MISSION_TYPE_FENCE: 64,
                     mavlink.MAV_MISSION_TYPE_RALLY: 5}
"""Items PX4's dataman holds per mission type (more are refused with MAV_MISSION_NO_SPACE)."""
MISSION_PLANNER_COMPID = 190
MISSION_FRAMES = frozenset({
    mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT, mavlink.MAV_FRAME_GLOBAL_INT,
    mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT,
    mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT, mavlink.MAV_FRAME_MISSION,
})
"""Frames PX4 accepts in mission items; others are refused with MAV_MISSION_UNSUPPORTED_FRAME."""


def ack_delay_ms(command: int, rng: np.random.Generator) -> float:
    """How long after its arrival PX4 answers ``command`` [ms of simulated time].

    Commander commands wait for the commander's next 10 ms cycle, whose phase
    is uniform (drawn, not taken from the clock, so that a lockstep run does not
    depend on the instant lockstep engaged); every answer then takes 2-8 ms to
    reach the wire. Together: 2-18 ms, as recorded (the probe saw 1-15 ms).
    ``rng`` is a seeded generator of its own, so replies do not shift the
    disturbance's random stream.
    """
    delay = float(rng.uniform(*ACK_JITTER_MS))
    if command not in MAVLINK_HANDLED:
        delay += float(rng.uniform(0.0, COMMANDER_PERIOD_MS))
    return delay


class Deferred:
    """Messages to send on a link at a later simulated time, in the order they were scheduled."""

    def __init__(self) -> None:
        self._heap: list[tuple[float, int, Any, tuple[MAVLinkMessage, ...]]] = []
        self._seq = itertools.count()

    def schedule(self, due_ms: float, link: Any, *msgs: MAVLinkMessage) -> None:
        heapq.heappush(self._heap, (due_ms, next(self._seq), link, msgs))

    def due(self, now_ms: float) -> list[tuple[Any, tuple[MAVLinkMessage, ...]]]:
        """Everything due at ``now_ms`` (removed), oldest first."""
        out = []
        while self._heap and self._heap[0][0] <= now_ms + 1e-9:
            _, _, link, msgs = heapq.heappop(self._heap)
            out.append((link, msgs))
        return out

    def bring_forward(self, now_ms: float) -> None:
        """Make everything due later than ``now_ms`` [ms] due at ``now_ms``, in the order scheduled."""
        self._heap = [(min(due, now_ms), seq, link, msgs) for due, seq, link, msgs in self._heap]
        heapq.heapify(self._heap)

    def __len__(self) -> int:
        return len(self._heap)


@dataclass
class ParamStream:
    """One link's PARAM_REQUEST_LIST transfer: the next index to send (None: idle)."""

    next_index: int | None = None
    budget: float = 0.0

    def restart(self) -> None:
        """A (new) request: start again from the first parameter, as PX4 does."""
        self.next_index = 0
        self.budget = 0.0

    def take(self, elapsed_ms: float, count: int) -> range:
        """Indices to send now, ``elapsed_ms`` after the last call, of ``count`` parameters."""
        if self.next_index is None:
            return range(0)
        self.budget = min(self.budget + elapsed_ms * PARAMS_PER_MS, float(PARAM_BURST))
        n = min(int(self.budget), count - self.next_index)
        start = self.next_index
        self.budget -= n
        self.next_index += n
        if self.next_index >= count:
            self.next_index = None
        return range(start, start + n)


@dataclass
class MissionItem:
    """One stored item of MISSION_ITEM_INT (lat/lon in 1e-7 degrees, or local units in MAV_FRAME_MISSION)."""

    frame: int
    command: int
    autocontinue: int
    params: tuple[float, float, float, float]
    x: int
    y: int
    z: float


_IDLE, _SENDLIST, _GETLIST = "idle", "sendlist", "getlist"


@dataclass
class _Transfer:
    state: str = _IDLE
    mission_type: int = 0
    partner: tuple[int, int] = (0, 0)
    seq: int = 0
    count: int = 0
    items: list[MissionItem] = field(default_factory=list)
    last_recv_ms: float = 0.0
    last_sent_ms: float = 0.0


Send = Callable[[MAVLinkMessage], None]
Say = Callable[[int, str], None]


class MissionManager:
    """Stored missions (by MAV_MISSION_TYPE) and one transfer per link, after PX4's mission manager."""

    def __init__(self, sysid: int, compid: int) -> None:
        self.sysid = sysid
        self.compid = compid
        self.store: dict[int, list[MissionItem]] = {t: [] for t in MISSION_MAX_ITEMS}
        self._transfers: dict[Any, _Transfer] = {}

    def _for(self, link: Any) -> _Transfer:
        return self._transfers.setdefault(link, _Transfer())

    def for_us(self, msg: MAVLinkMessage) -> bool:
        """PX4's check: our system, and our component, the mission planner's or all."""
        return msg.target_system == self.sysid and msg.target_component in (self.compid, MISSION_PLANNER_COMPID, 0)

    def handle(self, link: Any, msg: MAVLinkMessage, now_ms: float, send: Send, say: Say) -> None:
        """Take one mission-protocol message received on ``link``; answers go to ``send``."""
        t = self._for(link)
        kind = msg.get_type()
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        if kind == "MISSION_REQUEST_LIST":
            self._request_list(t, msg, src, now_ms, send, say)
        elif kind in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
            self._request_item(t, msg, src, now_ms, send, say)
        elif kind == "MISSION_ACK":
            if src == t.partner and t.state == _SENDLIST and msg.mission_type == t.mission_type:
                t.state = _IDLE
        elif kind == "MISSION_COUNT":
            self._count(t, msg, src, now_ms, send, say)
        elif kind in ("MISSION_ITEM_INT", "MISSION_ITEM"):
            self._item(t, msg, src, now_ms, send, say)
        elif kind == "MISSION_CLEAR_ALL":
            if t.state != _IDLE:
                say(2, "WPM: IGN CLEAR CMD: Busy")
                return
            types = list(self.store) if msg.mission_type == mavlink.MAV_MISSION_TYPE_ALL else [msg.mission_type]
            if not all(mt in self.store for mt in types):
                send(self._ack(src, mavlink.MAV_MISSION_UNSUPPORTED, msg.mission_type))
                return
            for mt in types:
                self.store[mt] = []
            send(self._ack(src, mavlink.MAV_MISSION_ACCEPTED, msg.mission_type))

    def step(self, link: Any, now_ms: float, send: Send, say: Say) -> None:
        """Retries and timeouts of ``link``'s transfer at simulated time ``now_ms``."""
        t = self._transfers.get(link)
        if t is None or t.state == _IDLE:
            return
        if t.state == _GETLIST and now_ms - t.last_sent_ms > MISSION_RETRY_MS and \
                now_ms - t.last_recv_ms <= MISSION_TIMEOUT_MS:
            send(self._request(t, now_ms))
        elif now_ms - t.last_recv_ms > MISSION_TIMEOUT_MS:
            say(2, "Operation timeout")
            t.state = _IDLE

    # -- the protocol's steps -----------------------------------------------------------
    def _ack(self, to: tuple[int, int], result: int, mission_type: int) -> MAVLinkMessage:
        return mavlink.MAVLink_mission_ack_message(to[0], to[1], result, mission_type)

    def _request(self, t: _Transfer, now_ms: float) -> MAVLinkMessage:
        t.last_sent_ms = now_ms
        return mavlink.MAVLink_mission_request_int_message(t.partner[0], t.partner[1], t.seq, t.mission_type)

    def _request_list(self, t: _Transfer, msg: MAVLinkMessage, src: tuple[int, int], now_ms: float, send: Send,
                      say: Say) -> None:
        mt = msg.mission_type
        if mt not in self.store:
            send(self._ack(src, mavlink.MAV_MISSION_UNSUPPORTED, mt))
            return
        if t.state == _SENDLIST and t.seq == t.count:
            t.state = _IDLE  # all sent, the ACK never came: a new download may start
        if t.state == _IDLE or (t.state == _SENDLIST and t.mission_type == mt):
            items = self.store[mt]
            t.state, t.mission_type, t.partner, t.seq, t.count = _SENDLIST, mt, src, 0, len(items)
            t.last_recv_ms = now_ms
            send(mavlink.MAVLink_mission_count_message(src[0], src[1], len(items), mt))
        else:
            say(6, "Mission download request ignored, already active")

    def _request_item(self, t: _Transfer, msg: MAVLinkMessage, src: tuple[int, int], now_ms: float, send: Send,
                      say: Say) -> None:
        if src != t.partner:
            say(2, "WPM: REJ. CMD: partner id mismatch")
            return
        if t.state != _SENDLIST or msg.mission_type != t.mission_type:
            return  # PX4 ignores requests without a transfer
        t.last_recv_ms = now_ms
        if msg.seq == t.seq and t.seq < t.count:
            t.seq += 1
        elif msg.seq != t.seq - 1:
            t.state = _IDLE
            send(self._ack(src, mavlink.MAV_MISSION_ERROR, t.mission_type))
            say(2, "WPM: REJ. CMD: Req. WP was unexpected")
            return
        it = self.store[t.mission_type][msg.seq]
        send(mavlink.MAVLink_mission_item_int_message(
            src[0], src[1], msg.seq, it.frame, it.command, 0, it.autocontinue, *it.params, it.x, it.y, it.z,
            t.mission_type))

    def _count(self, t: _Transfer, msg: MAVLinkMessage, src: tuple[int, int], now_ms: float, send: Send,
               say: Say) -> None:
        mt = msg.mission_type
        if t.state == _GETLIST:
            t.last_recv_ms = now_ms
            if t.seq == 0:
                send(self._request(t, now_ms))  # our first request was lost: ask again
            else:
                say(2, "WPM: REJ. CMD: Busy")
                send(self._ack(src, mavlink.MAV_MISSION_ERROR, mt))
            return
        if t.state != _IDLE:
            say(2, "WPM: IGN MISSION_COUNT: Busy")
            send(self._ack(src, mavlink.MAV_MISSION_ERROR, mt))
            return
        if mt not in self.store:
            send(self._ack(src, mavlink.MAV_MISSION_UNSUPPORTED, mt))
            return
        if msg.count > MISSION_MAX_ITEMS[mt]:
            send(self._ack(src, mavlink.MAV_MISSION_NO_SPACE, mt))
            return
        if msg.count == 0:
            self.store[mt] = []
            send(self._ack(src, mavlink.MAV_MISSION_ACCEPTED, mt))
            return
        t.state, t.mission_type, t.partner, t.seq, t.count, t.items = _GETLIST, mt, src, 0, msg.count, []
        t.last_recv_ms = now_ms
        send(self._request(t, now_ms))

    def _item(self, t: _Transfer, msg: MAVLinkMessage, src: tuple[int, int], now_ms: float, send: Send,
              say: Say) -> None:
        if t.state == _IDLE:
            if src == t.partner and t.count > 0 and msg.seq == t.count - 1 and t.seq == t.count:
                send(self._ack(src, mavlink.MAV_MISSION_ACCEPTED, msg.mission_type))  # our ACK was lost
            else:
                say(2, "IGN MISSION_ITEM: No transfer")
                send(self._ack(src, mavlink.MAV_MISSION_ERROR, msg.mission_type))
            return
        if t.state != _GETLIST:
            say(2, "IGN MISSION_ITEM: Busy")
            send(self._ack(src, mavlink.MAV_MISSION_ERROR, msg.mission_type))
            return
        if msg.mission_type != t.mission_type:
            send(self._ack(src, mavlink.MAV_MISSION_ERROR, msg.mission_type))
            return
        t.last_recv_ms = now_ms
        if msg.seq != t.seq:
            send(self._request(t, now_ms))  # not the one asked for: ask again
            return
        if msg.frame not in MISSION_FRAMES:
            t.state = _IDLE
            send(self._ack(src, mavlink.MAV_MISSION_UNSUPPORTED_FRAME, t.mission_type))
            return
        values = (msg.param1, msg.param2, msg.param3, msg.param4, float(msg.z))
        if not all(math.isfinite(v) or math.isnan(v) for v in values):
            t.state = _IDLE
            send(self._ack(src, mavlink.MAV_MISSION_INVALID, t.mission_type))
            return
        if msg.get_type() == "MISSION_ITEM":  # float lat/lon (deprecated): stored as 1e-7 degrees
            x, y = round(msg.x * 1e7), round(msg.y * 1e7)
        else:
            x, y = msg.x, msg.y
        t.items.append(MissionItem(msg.frame, msg.command, msg.autocontinue,
                                   (msg.param1, msg.param2, msg.param3, msg.param4), x, y, msg.z))
        t.seq += 1
        if t.seq < t.count:
            send(self._request(t, now_ms))
            return
        self.store[t.mission_type] = t.items
        t.items = []
        t.state = _IDLE
        send(self._ack(src, mavlink.MAV_MISSION_ACCEPTED, t.mission_type))


@dataclass
class PeerState:
    """What the plant knows of whoever is at the far end of one link."""

    gcs_heard: bool = False
    """A MAV_TYPE_GCS HEARTBEAT arrived on this link: PX4 then sends it STATUSTEXT."""
    params: ParamStream = field(default_factory=ParamStream)
