"""The Zenoh side of the wire: session configuration and a bounded background publisher.

Sessions
--------
:func:`session_config` builds every process's Zenoh configuration. With no endpoint
and no file, sessions are embedded peers with multicast scouting off and loopback
only: the companion listens on :data:`~mavwire.schema.COMPANION_ENDPOINT` (``tcp/127.0.0.1:7447``),
the plant on :data:`~mavwire.schema.PLANT_ENDPOINT` (``:7448``), ``mission dashboard`` on
:data:`~mavwire.schema.DASHBOARD_ENDPOINT` (``:7449``, where ``mission snapshot`` connects);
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

Publishing
----------
:class:`BackgroundPublisher` never lets the network touch the caller's loop: its
``offer()`` only puts the value on an in-memory queue (a few microseconds: the cost
of waking a thread, paid once per burst); a background thread, woken by the first
value of a burst, waits :data:`BURST_S`, then encodes the JSON of everything queued
meanwhile (:func:`encode`) and puts it on Zenoh, one value after the other: Zenoh
batches them into a few TCP writes, so every subscriber wakes once per burst, not
once per control tick. When ``queue_size`` droppable values are
waiting, a new one is dropped and counted (values of channels that are not droppable,
such as events, never are). Publishers should be declared with
``CongestionControl.BLOCK`` and reliable transport, so that no sample is lost while
the subscribers keep up on average: a burst waits in our queue, not in Zenoh's drop
path (whose ``DROP`` mode can itself wait up to ``wait_before_drop``, 1 ms by
default, inside put()). A subscriber that stalls for good holds the thread until
Zenoh closes that link (``wait_before_close``, 5 s by default); meanwhile the queue
fills, new samples are dropped, and the losses show up as missing seq numbers at the
subscribers. Every put carries Zenoh ``source_info`` (the publisher's id and a
per-channel count), by which the subscribers admit one publisher per key.
"""

from __future__ import annotations

import itertools
import json
import logging
import math
import queue
import re
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import orjson
import zenoh

from mavwire.errors import TelemetryError

log = logging.getLogger(__name__)

JSON_ENCODING = zenoh.Encoding.APPLICATION_JSON
DEFAULT_QUEUE_SIZE = 4096
"""Values that may wait for the publishing thread (~4 s at 1 kHz); beyond, new ones are dropped."""
BURST_S = 1e-2
"""How long the publishing thread waits after being woken before it encodes and puts [s]: the
values of that time go out as one burst (at 250 Hz in real time 2-3 samples, in lockstep tens)."""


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
    """JSON bytes of ``value`` (compact, UTF-8) and whether a non-finite float had to become null.

    orjson encodes (about 1 us for a truth sample, against 13 us for the standard library's
    encoder, paid for every sample of every channel); it writes a non-finite float as null
    without saying so, so a payload holding a null is checked again by the standard library,
    which refuses non-finite floats (nulls are rare: a missing setpoint, a vector without an
    estimate). What orjson cannot hold (an integer beyond 64 bits, a key that is not a
    string) is left to the standard library as well. Raises TypeError or ValueError for a
    value JSON cannot hold.
    """
    try:
        payload = orjson.dumps(value, default=_builtin)
    except orjson.JSONEncodeError:
        payload = None
    if payload is not None and b"null" not in payload:
        return payload, False
    try:
        text = json.dumps(value, allow_nan=False, default=_builtin)
    except ValueError:
        return json.dumps(_finite(json.loads(json.dumps(value, default=_builtin))), allow_nan=False).encode(), True
    return (payload if payload is not None else text.encode()), False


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
    Raises :class:`~mavwire.errors.TelemetryError` for an unreadable file or a malformed endpoint.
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


@dataclass(eq=False)
class Channel:
    """One Zenoh publisher fed by a :class:`BackgroundPublisher`, and what became of its values."""

    publisher: Any
    """The ``zenoh.Publisher`` the values are put on."""
    name: str
    """Used in log messages (``step``, ``event``, ``truth``)."""
    droppable: bool = True
    """Whether a value offered while the queue is full is dropped (else it is always queued)."""
    sn_field: str | None = None
    """The value's field that is its source_info sequence number (None: the channel's own count)."""
    on_published: Callable[[bytes], None] | None = None
    """Called from the publishing thread with the payload of every value put."""
    handed: int = 0
    """Values offered."""
    published: int = 0
    """Values put on Zenoh."""
    dropped: int = 0
    """Values dropped because the queue was full."""
    bad: int = 0
    """Values that could not be encoded or put (logged)."""
    non_finite: int = 0
    """Values put in which a non-finite float was sent as null."""
    _sn: Any = field(default_factory=itertools.count, repr=False)

    @property
    def unsent(self) -> int:
        """Values neither published, dropped nor bad: still queued (or being put)."""
        return self.handed - self.published - self.dropped - self.bad


class BackgroundPublisher:
    """Puts JSON values on Zenoh publishers from one background thread (see "Publishing" in
    the module docstring); :meth:`offer` never blocks its caller.

    ``name``: the thread's name; ``queue_size`` (>= 1): droppable values that may wait.
    """

    def __init__(self, name: str, queue_size: int = DEFAULT_QUEUE_SIZE) -> None:
        if queue_size < 1:
            raise ValueError(f"queue_size must be >= 1, got {queue_size}")
        # SimpleQueue: put() is C code that wakes the publishing thread only when it
        # waits, the cheapest hand-off between two threads in CPython.
        self._queue: queue.SimpleQueue[tuple[Channel, dict[str, Any]] | None] = queue.SimpleQueue()
        self._queue_size = queue_size
        self.queue_high_water = 0
        """Largest number of values waiting at once when a droppable one was offered."""
        self.closing = False
        self._bad = 0
        self._thread = threading.Thread(target=self._drain, name=name, daemon=True)
        self._thread.start()

    def offer(self, channel: Channel, value: dict[str, Any]) -> bool:
        """Queue ``value`` (which belongs to the publisher from then on) for ``channel``;
        False if it was dropped (queue full, or closing). Returns at once."""
        if self.closing:
            return False
        channel.handed += 1
        if channel.droppable:
            n = self._queue.qsize()
            if n >= self._queue_size:
                channel.dropped += 1
                return False
            if n >= self.queue_high_water:
                self.queue_high_water = n + 1
        self._queue.put((channel, value))
        return True

    def _drain(self) -> None:
        while (item := self._queue.get()) is not None:
            # Collect a burst: the caller's thread reaches its next wait before this thread
            # takes the interpreter, and this thread, Zenoh and the subscribers wake once
            # per burst instead of once per tick.
            time.sleep(BURST_S)
            while item is not None:
                self._publish(*item)
                try:
                    item = self._queue.get_nowait()
                except queue.Empty:
                    break
            if item is None:
                return

    def _publish(self, ch: Channel, value: dict[str, Any]) -> None:
        try:
            payload, replaced = encode(value)
            sn = value[ch.sn_field] if ch.sn_field is not None else next(ch._sn)
            ch.publisher.put(payload, source_info=zenoh.SourceInfo(ch.publisher.id, sn & 0xFFFFFFFF))
        except (TypeError, ValueError, zenoh.ZError) as exc:
            ch.bad += 1
            self._bad += 1
            if self._bad <= 10:
                log.warning("telemetry %s not published: %s", ch.name, exc)
            return
        ch.non_finite += replaced
        ch.published += 1
        if ch.on_published is not None:
            ch.on_published(payload)

    def close(self, flush_timeout_s: float = 2.0) -> bool:
        """Publish what is queued (for up to ``flush_timeout_s`` s) and stop the thread; False
        if it could not finish in that time (a subscriber that does not read holds it):
        then each channel's :attr:`Channel.unsent` counts what was left. Later offers are dropped."""
        if not self.closing:
            self.closing = True
            self._queue.put(None)
        self._thread.join(flush_timeout_s)
        return not self._thread.is_alive()
