"""``mission analyze``: a run's metrics, live, from Zenoh telemetry alone (the runtime).

Subscribes to ``uav/**``, feeds every sample to :class:`mission.analysis.Analysis`
(what the metrics are, how runs, windows, gaps and refusals are found: see there),
and every ``publish_period_s`` (1 s; less often when computing them takes over a
fifth of that, as for a long run at 1 kHz) puts the current run's document on
``uav/<sysid>/analysis/metrics`` (schema :data:`mavwire.schema.METRICS_SCHEMA`). At the
end it prints a summary and writes the final document (every run) to ``--out``.
Missed events are fetched from the companion's event history (a Zenoh get on the
event key) when the analysis starts.

This module also holds the subscriber runtime that ``mission record`` and
``mission dashboard`` share (:class:`Lifetime`, :func:`open_waiting`,
:class:`TelemetryStream`).
"""

from __future__ import annotations

import json
import logging
import signal
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TextIO

import zenoh

from mavwire import schema
from mavwire import zenoh_session as zs
from mavwire.errors import TelemetryError
from mission.analysis import Analysis, format_summary

log = logging.getLogger(__name__)

FIFO_CAPACITY = 1 << 15
"""Samples Zenoh buffers for a subscriber before it holds the link (lossless backpressure)."""


@dataclass(frozen=True)
class ZenohOptions:
    """``--zenoh-connect`` / ``--zenoh-listen`` endpoints and ``--zenoh-config`` file."""

    connect: tuple[str, ...] = ()
    listen: tuple[str, ...] = ()
    config_file: str | None = None

    def config(self, default_connect: Sequence[str] = (schema.COMPANION_ENDPOINT, schema.PLANT_ENDPOINT),
               default_listen: Sequence[str] = (schema.SUBSCRIBER_LISTEN,)) -> zenoh.Config:
        """A subscriber's session configuration; the defaults apply without endpoints or file."""
        return zs.session_config(self.connect, self.listen, self.config_file,
                                 default_connect=default_connect, default_listen=default_listen)


class Lifetime:
    """How long a subscriber command runs: until SIGINT/SIGTERM or ``timeout_s``.

    Use as a context manager; signal handlers are installed only in the main thread
    and restored on exit.
    """

    def __init__(self, timeout_s: float | None = None) -> None:
        self.timeout_s = timeout_s
        self._stop = threading.Event()
        self._start = time.monotonic()
        self._restore: list[tuple[int, Any]] = []

    def __enter__(self) -> Lifetime:
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                self._restore.append((sig, signal.signal(sig, lambda *_: self._stop.set())))
        return self

    def __exit__(self, *exc: object) -> None:
        for sig, handler in self._restore:
            signal.signal(sig, handler)

    def ended(self) -> str | None:
        """``"signal"`` or ``"timeout"`` once the command should stop, else None."""
        if self._stop.is_set():
            return "signal"
        if self.timeout_s is not None and time.monotonic() - self._start >= self.timeout_s:
            return "timeout"
        return None

    def sleep(self, seconds: float) -> str | None:
        """Wait ``seconds`` (less if a signal comes); returns :meth:`ended`."""
        self._stop.wait(seconds)
        return self.ended()

    def run(self, finished: Callable[[], bool] | None = None, tick: Callable[[], None] | None = None,
            tick_period_s: float = 1.0) -> str:
        """Block until the end, or ``finished()``; call ``tick()`` every period. Returns the reason.

        Reasons: ``"signal"``, ``"timeout"`` or ``"mission_end"`` (``finished()`` came true).
        """
        next_tick = time.monotonic() + tick_period_s
        while True:
            reason = self.ended()
            if reason is not None:
                return reason
            if finished is not None and finished():
                return "mission_end"
            if tick is not None and time.monotonic() >= next_tick:
                tick()
                next_tick = max(next_tick + tick_period_s, time.monotonic())
            self._stop.wait(0.05)


def open_waiting(conf: zenoh.Config, lifetime: Lifetime) -> zenoh.Session | None:
    """Open a session; a client whose endpoints are not up yet retries until ``lifetime`` ends (None).

    Raises :class:`mavwire.errors.TelemetryError` for any other failure.
    """
    client = conf.get_json("mode") == '"client"'
    waiting = False
    while True:
        try:
            return zs.open_session(conf)
        except TelemetryError as exc:
            if not client:
                raise
            if not waiting:
                log.warning("%s; retrying until it is up", exc)
                waiting = True
        if lifetime.sleep(0.5) is not None:
            return None


OnSample = Callable[[str, bytes, int, "str | None", bool], None]
"""``on_sample(key, payload, receive_time_ns, source, history)``, called on the stream's worker thread:
``source`` is the publisher's zid (None if the sample does not say), ``history`` true for a reply
from the companion's event history."""


def sample_source(sample: zenoh.Sample, history: bool = False) -> str | None:
    """The zid of a sample's publisher: its ``source_info``, else (a history reply) its attachment."""
    info = sample.source_info
    if info is not None:
        return str(info.source_id.zid)
    if history and sample.attachment is not None:
        try:
            return sample.attachment.to_bytes().decode("ascii")[:64] or None
        except UnicodeDecodeError:
            return None
    return None


class TelemetryStream:
    """A Zenoh session subscribed to ``key_expr``, handing every sample to ``on_sample``.

    Zenoh queues the samples (a FIFO of :data:`FIFO_CAPACITY`; when it is full Zenoh
    holds the link instead of dropping) and one worker thread hands them on, first
    the companion's recent events (a get on ``history`` when given), then the live
    samples (:meth:`fetch_history` asks again, for a subscriber that started before
    its link to the companion was up). Once subscribed, the session declares the
    liveliness token ``uav/monitor/<role>/<zid>``. The stream owns ``session`` (from
    :func:`open_waiting`) and closes it.
    """

    def __init__(self, role: str, session: zenoh.Session, on_sample: OnSample, key_expr: str = "uav/**",
                 history: str | None = None) -> None:
        self.session = session
        self._on_sample = on_sample
        self._history = history
        self._sub = self.session.declare_subscriber(key_expr, zenoh.handlers.FifoChannel(FIFO_CAPACITY))
        self._token = self.session.liveliness().declare_token(schema.monitor_key(role, str(self.session.info.zid())))
        self.errors = 0
        """Samples whose handler raised (logged; the stream goes on)."""
        self._thread = threading.Thread(target=self._work, name=f"{role}-rx", daemon=True)
        self._thread.start()
        log.info("%s subscribed to %s (zenoh id %s)", role, key_expr, self.session.info.zid())

    def _hand(self, sample: zenoh.Sample, history: bool = False) -> None:
        try:
            self._on_sample(str(sample.key_expr), sample.payload.to_bytes(), time.time_ns(),
                            sample_source(sample, history), history)
        except Exception:  # a handler bug must not stop the recording of everything else
            self.errors += 1
            if self.errors <= 10:
                log.exception("telemetry handler failed on %s", sample.key_expr)

    def fetch_history(self, timeout_s: float = 2.0) -> int:
        """Ask the companion for its recent events and hand them on; returns how many came."""
        if not self._history:
            return 0
        n = 0
        replies = self.session.get(self._history, target=zenoh.QueryTarget.ALL,
                                   consolidation=zenoh.ConsolidationMode.NONE, timeout=timeout_s)
        for reply in replies:
            if reply.ok is not None:
                self._hand(reply.ok, history=True)
                n += 1
        return n

    def _work(self) -> None:
        self.fetch_history()
        for sample in self._sub:
            self._hand(sample)

    def close(self, timeout_s: float = 5.0) -> None:
        """Stop receiving, hand on what is queued (up to ``timeout_s``), close the session."""
        self._token.undeclare()
        self._sub.undeclare()
        self._thread.join(timeout_s)
        self.session.close()


def run(sysid: int, options: ZenohOptions, out: Path | None = None, until_mission_end: bool = False,
        timeout_s: float | None = None, publish_period_s: float = 1.0, stdout: TextIO = sys.stdout) -> int:
    """``mission analyze``: subscribe, analyse, publish live metrics, summarise at the end."""
    analysis = Analysis(sysid)
    with Lifetime(timeout_s) as lifetime:
        session = open_waiting(options.config(), lifetime)
        if session is None:
            reason = lifetime.ended()
        else:
            stream = TelemetryStream("analyze", session,
                                     lambda key, payload, _t, src, hist: analysis.feed(key, payload, src, hist),
                                     history=schema.event_key(sysid))
            pub = session.declare_publisher(schema.metrics_key(sysid), encoding=zs.JSON_ENCODING,
                                            congestion_control=zenoh.CongestionControl.DROP)
            history_asks = 0
            next_live = 0.0

            def tick() -> None:
                nonlocal history_asks, next_live
                if history_asks < 10 and analysis.needs_history():
                    history_asks += 1
                    stream.fetch_history(timeout_s=0.5)
                start = time.monotonic()
                if start < next_live:
                    return
                payload, _ = zs.encode(analysis.document(final=False))
                pub.put(payload)
                # A long run's document takes a while: keep its share of the CPU under ~20 %.
                next_live = start + 5.0 * (time.monotonic() - start)

            print(f"analyzing uav/{sysid}; live metrics on {schema.metrics_key(sysid)}", file=stdout, flush=True)
            try:
                reason = lifetime.run(analysis.end.done if until_mission_end else None, tick, publish_period_s)
            finally:
                stream.close()
    doc = analysis.document(final=True, reason=reason)
    print(format_summary(doc), file=stdout, flush=True)
    if out is not None:
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(json.dumps(doc, indent=2, allow_nan=False) + "\n", encoding="utf-8")
        print(f"wrote {out}", file=stdout, flush=True)
    return 0


def options_from(connect: Sequence[str] | None, listen: Sequence[str] | None, config_file: str | None) -> ZenohOptions:
    """ZenohOptions from the command line's repeatable endpoint options."""
    return ZenohOptions(tuple(connect or ()), tuple(listen or ()), config_file)
