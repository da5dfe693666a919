"""Telemetry the companion streams over Zenoh: keys, schemas, session, publisher.

This module owns the Zenoh key space of the stack. Every value is one JSON object
(Zenoh encoding ``application/json``, UTF-8), readable by a subscriber in any
language; floats are written with Python's shortest round-trip repr, so a reader
gets back exactly the value that was sent. JSON has no NaN or infinity: a
non-finite float is sent as ``null``.

Keys
----

=====================================  ===========================================
``uav/<sysid>/companion/step``         one per control step (publisher: companion)
``uav/<sysid>/companion/event``        events (companion); also a queryable that
                                       answers with the recent events (history)
``uav/<sysid>/plant/truth``            the plant's true state, one per control tick
                                       (``sitl_plant.telemetry``; off unless asked)
``uav/<sysid>/analysis/metrics``       live metrics, about 1 Hz (``mission analyze``)
``uav/<sysid>/dashboard/snapshot``     queryable: a PNG of the dashboard's plots
                                       (``mission dashboard``; encoding image/png)
=====================================  ===========================================

``uav/<sysid>/companion/step``, one per control step::

    {"seq": 0, "t_boot_ms": 12345, "t_mission_s": 0.004, "phase": "mission",
     "state": {"x_m", "y_m", "z_m", "vz_m_s", "roll_rad", "pitch_rad", "yaw_rad",
               "p_rad_s", "q_rad_s", "r_rad_s"},                  (paper frame: z up, FLU)
     "ref": {"z": [x, x_dot, x_ddot], "roll": [...], "pitch": [...], "yaw": [...]},
     "channels": {"z": {"e", "s", "s_dot", "xi", "omega", "u", "u_unsat"}, "roll": {...},
                  "pitch": {...}, "yaw": {...}},
     "u": [U1_n, U2_n_m, U3_n_m, U4_n_m],                        (after saturation, paper frame)
     "setpoint": {"time_boot_ms", "type_mask", "thrust", "rates_frd_rad_s": [p, q, r]},
     "timing": {"dt_s", "latency_us"}}

``seq`` counts the companion's control steps: 0 for the first sample it streams,
+1 per step, so a subscriber finds lost samples as missing numbers.
``t_boot_ms`` is the plant's time_boot_ms of the state the step computed from (the
clock shared with ``plant/truth``); ``t_mission_s`` is mission time [s] (``null``
before the mission starts); ``phase`` is the loop's phase name. Names in braces are
numbers: ``state`` in m, m/s, rad, rad/s; ``ref`` holds each channel's reference
and its first two derivatives; ``channels`` the controller's internals (error
``e = x - x_ref``, sliding variable ``s`` and ``s_dot``, the third-order variable
``xi``, the integral state ``omega``, the command ``u`` and ``u_unsat`` before
saturation, in N or N m); ``setpoint`` the SET_ATTITUDE_TARGET sent (``null`` when
none was sent that step; ``thrust`` normalised 0..1, rates FRD rad/s); ``timing``
the step's dt [s] and its state-to-setpoint latency [us].

``uav/<sysid>/companion/event``: mode changes, arming, failsafe, saturation, stale
state, mission start and end::

    {"seq": 3, "t_boot_ms": 12000, "kind": "mission_start", "detail": "...",
     "last_step_seq": 2999, ...}

Events have their own ``seq`` (0, 1, 2, ... per companion process).
``last_step_seq`` is the ``seq`` of the last step sample handed to the publisher
before the event (``null`` if none yet), so a subscriber can tell which step
samples precede an event and, on ``mission_end``, which is the last one to expect.
``mission_start`` events also carry ``scenario``, ``controller``, ``warmup_s``,
``duration_s`` and ``control_rate_hz`` so that a subscriber can compute the run's
metrics from telemetry alone, and ``liftoff_s`` (arm ACK to lift-off, s of
time_boot_ms) and ``liftoff_by`` (``landed_state`` or ``climb``); ``mission_end``
events carry ``steps`` (controller steps), ``ticks`` (mission ticks), ``replaced``
(replaced ticks by reason: ``stale``, ``nonfinite_state``, ``nonfinite_command``,
``gap``: ticks missing from a gap in the ATTITUDE stamps longer than the stale
time) and ``replaced_share`` (replaced / ticks); the measured window is mission time
[warmup_s, warmup_s + duration_s), and the event's ``t_boot_ms`` is the plant time
at which mission time is 0. A Zenoh ``get`` on the event key returns the
last :data:`EVENT_HISTORY` events (one reply each, consolidation NONE), so a
subscriber that starts late still learns the run's window.

Sessions
--------
:func:`session_config` builds every process's Zenoh configuration. With no endpoint
and no file, sessions are embedded peers with multicast scouting off and loopback
only: the companion listens on :data:`COMPANION_ENDPOINT` (``tcp/127.0.0.1:7447``),
the plant on :data:`PLANT_ENDPOINT` (``:7448``), ``mission dashboard`` on
:data:`DASHBOARD_ENDPOINT` (``:7449``, where ``mission snapshot`` connects);
subscribers connect to the companion and the plant and listen on an ephemeral
loopback port (peers then link directly through gossip). Given endpoints
(``--zenoh-connect``, ``--zenoh-listen``) replace those defaults. A session given
one ``--zenoh-connect`` endpoint and no ``--zenoh-listen`` is a Zenoh *client* of
what it connects to: that is how processes meet through a router (``zenohd``, or
any session in router mode) that they all connect to, since Zenoh 1.x routers do
not relay between peers. With several connect endpoints (e.g. a publisher
connecting to each subscriber's listener) the session is a peer linked to all of
them. A Zenoh JSON5 file (``--zenoh-config``) is the base for other deployments (TLS
with mutual authentication and access control: README, "Securing Zenoh"), merged with
those defaults: what the file leaves unset (mode, multicast scouting, endpoints) takes
them, and given endpoints override the file's.

Subscriber processes (``mission analyze``, ``record``, ``dashboard``) declare the
liveliness token ``uav/monitor/<role>/<zid>`` once subscribed;
:meth:`ZenohTelemetry.monitors` lists them.

Every sample :class:`ZenohTelemetry` puts carries Zenoh ``source_info`` (the
publisher's id: session zid and entity id, and a per-publisher count); the event
history's replies, which cannot, carry the zid as their attachment. Subscribers
admit one publisher per key by it (``mission.intake``).

Congestion policy
-----------------
:class:`ZenohTelemetry` never lets the network touch the control loop: ``step()``
and ``event()`` only put the caller's dict on an in-memory queue (a few
microseconds: the cost of waking a thread, paid once per burst); a background thread,
woken by the first sample of a burst, waits :data:`HANDOFF_DEFER_S`, then encodes the
JSON of everything queued meanwhile and puts it on Zenoh, one sample after the other:
Zenoh batches them into a few TCP writes, so every subscriber wakes once per burst,
not once per control step. When :data:`DEFAULT_QUEUE_SIZE` step samples are waiting, a
new one is dropped and counted (events are never dropped). The background thread
puts with ``CongestionControl.BLOCK`` and reliable transport, so no sample is lost
while the subscribers keep up on average: a burst waits in our queue, not in
Zenoh's drop path (whose ``DROP`` mode can itself wait up to ``wait_before_drop``,
1 ms by default, inside put()). A subscriber that stalls for good holds the thread
until Zenoh closes that link (``wait_before_close``, 5 s by default); meanwhile the
queue fills, new samples are dropped, and the losses show up as missing seq
numbers at the subscribers. Steps go at priority DATA (batched), events at
DATA_HIGH, sent at once (express).
"""

from __future__ import annotations

import collections
import itertools
import json
import logging
import math
import queue
import re
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Protocol

import zenoh

log = logging.getLogger(__name__)

COMPANION_ENDPOINT = "tcp/127.0.0.1:7447"
"""Where the companion's session listens by default (loopback)."""
PLANT_ENDPOINT = "tcp/127.0.0.1:7448"
"""Where the plant's truth publisher listens by default (loopback)."""
DASHBOARD_ENDPOINT = "tcp/127.0.0.1:7449"
"""Where ``mission dashboard`` listens by default, so ``mission snapshot`` finds it."""
SUBSCRIBER_LISTEN = "tcp/127.0.0.1:0"
"""Default listen endpoint of the other subscribers: an ephemeral loopback port."""

EVENT_HISTORY = 256
"""How many recent events the companion keeps for late subscribers."""
DEFAULT_QUEUE_SIZE = 4096
"""Step samples that may wait for the publishing thread (~4 s at 1 kHz); beyond, new ones are dropped."""
HANDOFF_DEFER_S = 1e-2
"""How long the publishing thread waits after being woken before it encodes and puts [s]: the
samples of that time go out as one burst (at 250 Hz in real time 2-3 samples, in lockstep tens)."""

JSON_ENCODING = zenoh.Encoding.APPLICATION_JSON


class TelemetryError(RuntimeError):
    """A Zenoh session cannot be configured or opened; the message says why."""


def step_key(sysid: int) -> str:
    return f"uav/{sysid}/companion/step"


def event_key(sysid: int) -> str:
    return f"uav/{sysid}/companion/event"


def truth_key(sysid: int) -> str:
    """The plant's truth key (defined again in ``sitl_plant.telemetry``, which cannot import this)."""
    return f"uav/{sysid}/plant/truth"


def metrics_key(sysid: int) -> str:
    return f"uav/{sysid}/analysis/metrics"


def snapshot_key(sysid: int) -> str:
    return f"uav/{sysid}/dashboard/snapshot"


def monitor_key(role: str, zid: str) -> str:
    """Liveliness token a subscriber process declares once its subscriptions are in place."""
    return f"uav/monitor/{role}/{zid}"


TOPICS = ("companion/step", "companion/event", "plant/truth", "analysis/metrics")
"""The data topics (key minus ``uav/<sysid>/``) published under ``uav/**``."""


def parse_key(key: str) -> tuple[int, str] | None:
    """``"uav/1/companion/step"`` -> ``(1, "companion/step")``; None for any other key."""
    parts = key.split("/")
    if len(parts) != 4 or parts[0] != "uav" or not parts[1].isdigit():
        return None
    topic = f"{parts[2]}/{parts[3]}"
    return (int(parts[1]), topic) if topic in TOPICS else None


# JSON Schemas (draft 2020-12) of the values, for MCAP and Foxglove channels.
_NUM = {"type": ["number", "null"]}
_INT = {"type": ["integer", "null"]}


def _obj(names: Sequence[str], item: dict[str, Any] = _NUM) -> dict[str, Any]:
    return {"type": "object", "properties": {n: item for n in names}}


def _vec(n: int) -> dict[str, Any]:
    return {"type": "array", "items": _NUM, "minItems": n, "maxItems": n}


_CHANNEL_NAMES = ("z", "roll", "pitch", "yaw")
STATE_FIELDS = ("x_m", "y_m", "z_m", "vz_m_s", "roll_rad", "pitch_rad", "yaw_rad", "p_rad_s", "q_rad_s", "r_rad_s")
CHANNEL_FIELDS = ("e", "s", "s_dot", "xi", "omega", "u", "u_unsat")

STEP_SCHEMA: dict[str, Any] = {
    "$schema": "https://json-schema.org/draft/2020-12/schema",
    "title": "companion.step",
    "type": "object",
    "properties": {
        "seq": {"type": "integer"},
        "t_boot_ms": {"type": "integer"},
        "t_mission_s": _NUM,
        "phase": {"type": "string"},
        "state": _obj(STATE_FIELDS),
        "ref": _obj(_CHANNEL_NAMES, _vec(3)),
        "channels": _obj(_CHANNEL_NAMES, _obj(CHANNEL_FIELDS)),
        "u": _vec(4),
        "setpoint": {"type": ["object", "null"], "properties": {
            "time_boot_ms": {"type": "integer"}, "type_mask": {"type": "integer"}, "thrust": _NUM,
            "rates_frd_rad_s": _vec(3)}},
        "timing": _obj(("dt_s", "latency_us")),
    },
    "required": ["seq", "t_boot_ms"],
}

EVENT_SCHEMA: dict[str, Any] = {
    "$schema": "https://json-schema.org/draft/2020-12/schema",
    "title": "companion.event",
    "type": "object",
    "properties": {
        "seq": {"type": "integer"},
        "t_boot_ms": {"type": "integer"},
        "kind": {"type": "string"},
        "detail": {"type": "string"},
        "last_step_seq": _INT,
        "scenario": {"type": "string"},
        "controller": {"type": "string"},
        "warmup_s": {"type": "number"},
        "duration_s": {"type": "number"},
        "control_rate_hz": {"type": "number"},
        "liftoff_s": {"type": ["number", "null"]},
        "liftoff_by": {"type": "string"},
        "steps": {"type": "integer"},
        "ticks": {"type": "integer"},
        "replaced": {"type": "object", "additionalProperties": {"type": "integer"}},
        "replaced_share": {"type": "number"},
    },
    "required": ["seq", "t_boot_ms", "kind"],
}


def _finite(obj: Any) -> Any:
    """``obj`` with every non-finite float replaced by None."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _finite(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_finite(v) for v in obj]
    return obj


def _builtin(obj: Any) -> Any:
    """JSON fallback for numpy scalars and arrays (anything with ``tolist``)."""
    if hasattr(obj, "tolist"):
        return obj.tolist()
    raise TypeError(f"{type(obj).__name__} is not JSON serialisable")


def encode(value: dict[str, Any]) -> tuple[bytes, bool]:
    """JSON bytes of ``value`` and whether a non-finite float had to become null.

    Raises TypeError or ValueError for a value JSON cannot hold.
    """
    try:
        return json.dumps(value, allow_nan=False, default=_builtin).encode(), False
    except ValueError:
        return json.dumps(_finite(json.loads(json.dumps(value, default=_builtin))), allow_nan=False).encode(), True


def zenoh_error_text(exc: BaseException) -> str:
    """Zenoh's error message without the Rust wrapping and source locations it adds."""
    text = str(exc)
    inner = re.search(r'msg: "(.*?)(?: at /[^"]*)?"', text)
    if inner:
        text = inner.group(1)
    return text.split(" at /", 1)[0].strip() or type(exc).__name__


_ZENOH_DEFAULT_LISTEN = zenoh.Config().get_json("listen/endpoints")
"""Zenoh's own listen endpoints, which a file leaves in place when it says nothing about them."""


def _file_sets_endpoints(conf: zenoh.Config) -> bool:
    return (conf.get_json("listen/endpoints") != _ZENOH_DEFAULT_LISTEN
            or json.loads(conf.get_json("connect/endpoints")) != [])


def session_config(
    connect: Sequence[str] = (),
    listen: Sequence[str] = (),
    config_file: str | None = None,
    *,
    default_connect: Sequence[str] = (),
    default_listen: Sequence[str] = (),
) -> zenoh.Config:
    """The Zenoh configuration of one process (see "Sessions" in the module docstring).

    ``config_file`` (Zenoh JSON5, e.g. TLS and access control) is the base, merged with
    the loopback defaults: what it leaves unset takes them. Mode: the file's, else a
    client when the session only connects, to one endpoint (one ``connect``, no
    ``listen``; it then reaches everything through the session it connects to, a
    router or a peer: Zenoh routers do not relay between peers), else a peer.
    Multicast scouting: the file's, else off. Endpoints: ``connect`` and ``listen``
    when either is given (exactly those), else the file's when it sets any, else the
    role's defaults (``default_connect`` / ``default_listen``).
    Raises :class:`TelemetryError` for an unreadable file or a malformed endpoint.
    """
    try:
        conf = zenoh.Config.from_file(str(config_file)) if config_file else zenoh.Config()
        if conf.get_json("mode") == "null":
            conf.insert_json5("mode", '"client"' if len(connect) == 1 and not listen else '"peer"')
        if conf.get_json("scouting/multicast/enabled") == "null":
            conf.insert_json5("scouting/multicast/enabled", "false")
    except zenoh.ZError as exc:
        raise TelemetryError(f"zenoh config {config_file}: {zenoh_error_text(exc)}") from exc
    if connect or listen:
        endpoints = {"connect": list(connect), "listen": list(listen)}
    elif not (config_file and _file_sets_endpoints(conf)):
        endpoints = {"connect": list(default_connect), "listen": list(default_listen)}
    else:
        return conf
    for what, eps in endpoints.items():
        try:
            conf.insert_json5(f"{what}/endpoints", json.dumps(eps))
        except zenoh.ZError as exc:
            raise TelemetryError(f"zenoh {what} endpoints {eps}: {zenoh_error_text(exc)}") from exc
    return conf


def open_session(conf: zenoh.Config) -> zenoh.Session:
    """Open a session, turning Zenoh's errors (port in use, bad config) into TelemetryError."""
    try:
        return zenoh.open(conf)
    except zenoh.ZError as exc:
        text = zenoh_error_text(exc)
        if "in use" in text:
            text += " (another process listens there: stop it, or choose another endpoint with --zenoh-listen)"
        raise TelemetryError(f"cannot open zenoh session: {text}") from exc


class TelemetrySink(Protocol):
    """Where the control loop hands its samples. Must never block the caller."""

    def step(self, sample: dict[str, Any]) -> None: ...

    def event(self, kind: str, t_boot_ms: int, detail: str = "", **fields: Any) -> None: ...

    def close(self) -> None: ...


class NullTelemetry:
    """A sink that drops everything (telemetry off)."""

    def step(self, sample: dict[str, Any]) -> None:
        return None

    def event(self, kind: str, t_boot_ms: int, detail: str = "", **fields: Any) -> None:
        return None

    def close(self) -> None:
        return None


@dataclass(frozen=True)
class PublisherStats:
    """What a publisher did with the samples it was handed."""

    handed: int
    """Step samples handed to ``step()``."""
    published: int
    """Step samples put on Zenoh."""
    dropped: int
    """Step samples dropped: the queue was full, or they were still unsent at close."""
    events: int
    """Events put on Zenoh."""
    bad: int
    """Samples or events that could not be encoded or put (logged)."""
    non_finite: int
    """Samples in which a non-finite float was sent as null."""
    queue_high_water: int
    """Largest number of samples waiting at once."""


class ZenohTelemetry:
    """A :class:`TelemetrySink` that publishes on ``uav/<sysid>/companion/{step,event}``.

    ``step()`` and ``event()`` return at once (see "Congestion policy" in the module
    docstring); call them after the step's setpoint has gone out. The dict handed to
    ``step()`` belongs to the publisher from then on and must not be changed by the
    caller. A sample without ``seq`` gets the publisher's own step count. Event
    ``fields`` may not reuse the names ``seq``, ``t_boot_ms``, ``kind``, ``detail`` or
    ``last_step_seq`` (those win).

    ``connect``/``listen``/``config_file`` as :func:`session_config`; by default the
    session listens on :data:`COMPANION_ENDPOINT`. ``queue_size``: step samples that
    may wait for the publishing thread; beyond, new ones are dropped and counted.
    Raises :class:`TelemetryError` if the session cannot be opened.
    """

    def __init__(
        self,
        sysid: int,
        connect: Sequence[str] = (),
        listen: Sequence[str] = (),
        config_file: str | None = None,
        queue_size: int = DEFAULT_QUEUE_SIZE,
    ) -> None:
        if queue_size < 1:
            raise ValueError(f"queue_size must be >= 1, got {queue_size}")
        self.sysid = sysid
        conf = session_config(connect, listen, config_file, default_listen=(COMPANION_ENDPOINT,))
        self._session = open_session(conf)
        self._step_pub = self._session.declare_publisher(
            step_key(sysid), encoding=JSON_ENCODING, congestion_control=zenoh.CongestionControl.BLOCK,
            priority=zenoh.Priority.DATA, express=False, reliability=zenoh.Reliability.RELIABLE)
        self._event_pub = self._session.declare_publisher(
            event_key(sysid), encoding=JSON_ENCODING, congestion_control=zenoh.CongestionControl.BLOCK,
            priority=zenoh.Priority.DATA_HIGH, express=True, reliability=zenoh.Reliability.RELIABLE)
        # Every sample names its publisher (Zenoh sends no source_info unless asked): subscribers
        # admit one publisher per key (mission.intake). Replies carry no source_info: the
        # history's replies carry the zid as their attachment instead.
        self._zid = str(self._session.info.zid())
        self._step_sn, self._event_sn = itertools.count(), itertools.count()
        self._history: collections.deque[bytes] = collections.deque(maxlen=EVENT_HISTORY)
        # A channel, not a Python callback: Zenoh's callback threads would keep the
        # interpreter from exiting if the session were never closed.
        self._queryable = self._session.declare_queryable(event_key(sysid), zenoh.handlers.FifoChannel(16),
                                                          complete=True)
        # SimpleQueue: put() is C code that wakes the publishing thread only when it
        # waits, the cheapest hand-off between two threads in CPython.
        self._queue: queue.SimpleQueue[tuple[bool, dict[str, Any]] | None] = queue.SimpleQueue()
        self._queue_size = queue_size
        self._step_count = itertools.count()
        self._event_count = itertools.count()
        self._last_step_seq: int | None = None
        self._handed = self._overflow = self._published = self._n_events = self._bad = self._bad_steps = 0
        self._non_finite = self._high = self._unsent = 0
        self._closing = False
        self._thread = threading.Thread(target=self._drain, name=f"zenoh-telemetry-{sysid}", daemon=True)
        self._thread.start()
        self._history_thread = threading.Thread(target=self._serve_history, name=f"zenoh-history-{sysid}",
                                                daemon=True)
        self._history_thread.start()
        log.info("telemetry on uav/%d/companion/{step,event} (zenoh id %s)", sysid, self._session.info.zid())

    # -- the loop's side: never blocks -------------------------------------------------
    def step(self, sample: dict[str, Any]) -> None:
        if self._closing:
            return
        if not isinstance(sample, dict):
            self._bad += 1
            return
        seq = sample.get("seq")
        if seq is None:
            seq = sample["seq"] = next(self._step_count)
        self._last_step_seq = seq
        self._handed += 1
        n = self._queue.qsize()
        if n >= self._queue_size:
            self._overflow += 1
            return
        if n >= self._high:
            self._high = n + 1
        self._queue.put((False, sample))

    def event(self, kind: str, t_boot_ms: int, detail: str = "", **fields: Any) -> None:
        if self._closing:
            return
        fields.update(seq=next(self._event_count), t_boot_ms=t_boot_ms, kind=kind, detail=detail,
                      last_step_seq=self._last_step_seq)
        self._queue.put((True, fields))

    # -- the publishing thread ---------------------------------------------------------
    def _drain(self) -> None:
        while (item := self._queue.get()) is not None:
            # Collect a burst: the loop thread reaches its next wait before this thread
            # takes the interpreter, and this thread, Zenoh and the subscribers wake once
            # per burst instead of once per step.
            time.sleep(HANDOFF_DEFER_S)
            while item is not None:
                self._publish(*item)
                try:
                    item = self._queue.get_nowait()
                except queue.Empty:
                    break
            if item is None:
                return

    def _publish(self, is_event: bool, value: dict[str, Any]) -> None:
        try:
            payload, replaced = encode(value)
            pub, sn = (self._event_pub, self._event_sn) if is_event else (self._step_pub, self._step_sn)
            pub.put(payload, source_info=zenoh.SourceInfo(pub.id, next(sn) & 0xFFFFFFFF))
        except (TypeError, ValueError, zenoh.ZError) as exc:
            self._bad += 1
            self._bad_steps += not is_event
            if self._bad <= 10:
                log.warning("telemetry %s not published: %s", "event" if is_event else "step", exc)
            return
        self._non_finite += replaced
        if is_event:
            self._n_events += 1
            self._history.append(payload)
        else:
            self._published += 1

    def _serve_history(self) -> None:
        key = event_key(self.sysid)
        for query in self._queryable:
            try:
                for payload in list(self._history):
                    query.reply(key, payload, encoding=JSON_ENCODING, attachment=self._zid)
            except zenoh.ZError as exc:
                log.warning("event history query not answered: %s", zenoh_error_text(exc))

    # -- inspection and shutdown -------------------------------------------------------
    def stats(self) -> PublisherStats:
        """Counts so far; ``dropped`` includes what was still unsent at :meth:`close`."""
        return PublisherStats(self._handed, self._published, self._overflow + self._unsent, self._n_events,
                              self._bad, self._non_finite, self._high)

    def monitors(self, timeout_s: float = 1.0) -> list[str]:
        """Keys of the subscriber processes (``mission analyze``/``record``/``dashboard``) alive now."""
        replies = self._session.liveliness().get("uav/monitor/**", timeout=timeout_s)
        return sorted(str(r.ok.key_expr) for r in replies if r.ok is not None)

    def close(self, flush_timeout_s: float = 2.0) -> None:
        """Publish what is queued (for up to ``flush_timeout_s`` s), then close the session.

        Whatever is still unsent after that (a subscriber that does not read holds the
        publishing thread) is counted as dropped.
        """
        if self._closing:
            return
        self._closing = True
        self._queue.put(None)
        self._thread.join(flush_timeout_s)
        if self._thread.is_alive():
            self._unsent = max(0, self._handed - self._overflow - self._published - self._bad_steps)
            log.warning("telemetry: %d step samples unsent at close (a subscriber is not reading)", self._unsent)
        s = self.stats()
        log.info("telemetry closed: %d steps published, %d dropped, %d events, %d bad, %d with non-finite values, "
                 "queue high water %d", s.published, s.dropped, s.events, s.bad, s.non_finite, s.queue_high_water)
        self._queryable.undeclare()
        self._history_thread.join(flush_timeout_s)  # not left inside Zenoh when the interpreter exits
        self._session.close()

    def __enter__(self) -> ZenohTelemetry:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
