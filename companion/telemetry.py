"""The companion's telemetry publisher over Zenoh: step samples and events.

The keys and the values' schemas are :mod:`mavwire.schema`'s (``uav/<sysid>/companion/step``,
one per control step; ``uav/<sysid>/companion/event``, events, also a queryable that
answers with the recent events); the session's configuration and the background
publisher are :mod:`mavwire.zenoh_session`'s. By default the companion's session
listens on :data:`~mavwire.schema.COMPANION_ENDPOINT` (``tcp/127.0.0.1:7447``).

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
and ``event()`` only put the caller's dict on the background publisher's queue
(:class:`mavwire.zenoh_session.BackgroundPublisher`), which sends what came in
:data:`~mavwire.zenoh_session.BURST_S` as one burst. When
:data:`~mavwire.zenoh_session.DEFAULT_QUEUE_SIZE` step samples are waiting, a new one
is dropped and counted (events are never dropped). Steps go at priority DATA
(batched), events at DATA_HIGH, sent at once (express), both with
``CongestionControl.BLOCK`` and reliable transport.
"""

from __future__ import annotations

import collections
import itertools
import logging
import threading
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Protocol

import zenoh

from mavwire.schema import COMPANION_ENDPOINT, EVENT_HISTORY, event_key, step_key
from mavwire.zenoh_session import (
    DEFAULT_QUEUE_SIZE,
    JSON_ENCODING,
    BackgroundPublisher,
    Channel,
    open_session,
    session_config,
    zenoh_error_text,
)

log = logging.getLogger(__name__)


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

    ``connect``/``listen``/``config_file`` as :func:`mavwire.zenoh_session.session_config`;
    by default the session listens on :data:`~mavwire.schema.COMPANION_ENDPOINT`.
    ``queue_size``: step samples that may wait for the publishing thread; beyond, new
    ones are dropped and counted. Raises :class:`mavwire.errors.TelemetryError` if the
    session cannot be opened.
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
        step_pub = self._session.declare_publisher(
            step_key(sysid), encoding=JSON_ENCODING, congestion_control=zenoh.CongestionControl.BLOCK,
            priority=zenoh.Priority.DATA, express=False, reliability=zenoh.Reliability.RELIABLE)
        event_pub = self._session.declare_publisher(
            event_key(sysid), encoding=JSON_ENCODING, congestion_control=zenoh.CongestionControl.BLOCK,
            priority=zenoh.Priority.DATA_HIGH, express=True, reliability=zenoh.Reliability.RELIABLE)
        # Every sample names its publisher (Zenoh sends no source_info unless asked): subscribers
        # admit one publisher per key (mission.intake). Replies carry no source_info: the
        # history's replies carry the zid as their attachment instead.
        self._zid = str(self._session.info.zid())
        self._history: collections.deque[bytes] = collections.deque(maxlen=EVENT_HISTORY)
        self._steps = Channel(step_pub, "step")
        self._events = Channel(event_pub, "event", droppable=False, on_published=self._history.append)
        # A channel, not a Python callback: Zenoh's callback threads would keep the
        # interpreter from exiting if the session were never closed.
        self._queryable = self._session.declare_queryable(event_key(sysid), zenoh.handlers.FifoChannel(16),
                                                          complete=True)
        self._step_count = itertools.count()
        self._event_count = itertools.count()
        self._last_step_seq: int | None = None
        self._not_dict = self._unsent = 0
        self._closing = False
        self._publisher = BackgroundPublisher(f"zenoh-telemetry-{sysid}", queue_size)
        self._history_thread = threading.Thread(target=self._serve_history, name=f"zenoh-history-{sysid}",
                                                daemon=True)
        self._history_thread.start()
        log.info("telemetry on uav/%d/companion/{step,event} (zenoh id %s)", sysid, self._session.info.zid())

    # -- the loop's side: never blocks -------------------------------------------------
    def step(self, sample: dict[str, Any]) -> None:
        if self._closing:
            return
        if not isinstance(sample, dict):
            self._not_dict += 1
            return
        seq = sample.get("seq")
        if seq is None:
            seq = sample["seq"] = next(self._step_count)
        self._last_step_seq = seq
        self._publisher.offer(self._steps, sample)

    def event(self, kind: str, t_boot_ms: int, detail: str = "", **fields: Any) -> None:
        if self._closing:
            return
        fields.update(seq=next(self._event_count), t_boot_ms=t_boot_ms, kind=kind, detail=detail,
                      last_step_seq=self._last_step_seq)
        self._publisher.offer(self._events, fields)

    def _serve_history(self) -> None:
        key = event_key(self.sysid)
        for query in self._queryable:
            try:
                for payload in list(self._history):
                    query.reply(key, payload, encoding=JSON_ENCODING, attachment=self._zid)
            except zenoh.ZError as exc:
                log.warning("event history query not answered: %s", zenoh_error_text(exc))
            finally:
                # The final reply goes out when the query is dropped; held by the loop variable
                # until the next query came, it left every get waiting for its whole timeout.
                query.drop()

    # -- inspection and shutdown -------------------------------------------------------
    def stats(self) -> PublisherStats:
        """Counts so far; ``dropped`` includes what was still unsent at :meth:`close`."""
        st, ev = self._steps, self._events
        return PublisherStats(st.handed, st.published, st.dropped + self._unsent, ev.published,
                              st.bad + ev.bad + self._not_dict, st.non_finite + ev.non_finite,
                              self._publisher.queue_high_water)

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
        if not self._publisher.close(flush_timeout_s):
            self._unsent = max(0, self._steps.unsent)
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
