"""``mission analyze``: a run's metrics, live, from Zenoh telemetry alone.

Subscribes to ``uav/**`` and keeps, for one vehicle (``--sysid``), the companion's
step samples and events and the plant's truth samples (keys and schemas in
:mod:`companion.telemetry` and :mod:`sitl_plant.telemetry`). A *run* is a stretch
of step samples whose mission time ``t_mission_s`` increases, paired with the
``mission_start`` event whose ``t_boot_ms`` is nearest to the run's mission-time
origin (``t_boot_ms - 1000 t_mission_s`` of its first sample); the event gives the
measured window [warmup_s, warmup_s + duration_s). Each run gives two sets of
metrics, both those of :mod:`mission.metrics` over the same window against the
same reference and commands:

* ``metrics_estimate``: what the vehicle believes. The step samples become a
  :class:`mission.trace.Trace` (t = t_mission_s, x and r per channel from
  ``state`` and ``ref``, u = ``u``; rotor energy from the truth sample with the
  same ``t_boot_ms``, else null), so they equal the in-process metrics of the same
  samples exactly. On a real autopilot, or ``sitl-plant --profile px4``, ``state``
  is the autopilot's estimate, not the vehicle's true state.
* ``metrics_truth``: what the vehicle did. The plant's truth samples matched to
  the step samples by ``t_boot_ms`` (the plant publishes one per ATTITUDE it
  sends, with that ATTITUDE's stamp), x from ``position_m[2]`` and ``euler_rad``,
  r and u from the matched step samples. Null, with ``truth_error`` saying why,
  when no truth sample matches (a plant without ``--zenoh-truth``, a real
  autopilot); ``window.truth_matched`` counts the matched samples.

The rotor energy at the window's end is the truth at the first step sample past
the window or, when the flight stopped there, the first truth sample after its
last step.

Step samples need not be evenly spaced (PX4 sends ATTITUDE, the companion's tick,
at about 211 Hz with gaps of 8-16 ms when 250 Hz is asked): the metrics go by the
sample times, and the window is *complete* when telemetry delivered every sample
the companion sent for it, judged by seq numbers, not by a sample count: no seq
missing inside the window, the samples just outside it (when there are any) next
in seq, and where the run's data ends inside or at the window's edge, samples up
to within :data:`WINDOW_EDGE_S` of that edge (and, at the end, up to the
``last_step_seq`` of ``mission_end``). ``expected`` is the seq span of the
window's samples, ``max_gap_s`` the longest time between two of them.

Replaced ticks (the companion sent its safe command instead of the controller's,
e.g. for a stale state) are read defensively: a step sample whose ``replaced``
field is a non-empty string or true counts as replaced; ``mission_end`` carries
the companion's own counts per reason as ``replaced`` (an object of integer
counts, summed). ``replaced_ticks`` gives ``in_window`` and
``in_run`` (null when no sample carries the field: unknown) and ``reported``
(null when ``mission_end`` has no count or was not received).

Gaps are found by sequence number: step samples from 0 up to the highest seq seen
(or the ``last_step_seq`` of ``mission_end``), events from 0, truth samples from 0;
``late_start`` means the first numbers were never received. Missed events are
fetched from the companion's event history (a Zenoh get on the event key) when the
analysis starts. Malformed JSON, samples with missing or mistyped fields, keys
outside the documented ones and other vehicles' samples are counted, never fatal.

Every ``publish_period_s`` (1 s; less often when computing them takes over a fifth
of that, as for a long run at 1 kHz) the current run's metrics go out on
``uav/<sysid>/analysis/metrics``, a JSON object with the layout of ``--out``::

    {"sysid": 1, "final": false, "reason": null,
     "metrics_estimate": {"z": {...}, "roll": {...}} or null,   (the last run's, as in "runs")
     "metrics_truth": {"z": {...}, "roll": {...}} or null,
     "runs": [{"scenario", "controller", "warmup_s", "duration_s", "control_rate_hz",
               "t_mission_s",                      (latest sample's mission time)
               "window": {"start_s", "end_s", "samples", "expected", "missing", "first_s", "last_s",
                          "max_gap_s", "truth_matched", "complete"},
               "metrics_estimate": {"z": {"rms", "ss_error", "ss_abs_max", "energy", "control_tv",
                                          "settling_time_s", "overshoot", "rotor_energy_j"},
                                    "roll": {...}} or null,
               "metrics_error": null or "why there are no estimate metrics",
               "metrics_truth": {"z": {...}, "roll": {...}} or null,
               "truth_error": null or "why there are no truth metrics",
               "estimate_error_rms": {"z_m", "roll_rad", "samples"} or null,
               "replaced_ticks": {"in_window", "in_run", "reported"}}],
     "samples": {"step", "event", "truth"},
     "gaps": {"step": {"received", "first_seq", "last_seq", "expected_last_seq", "missing",
                       "missing_ranges": [[first, last], ...], "late_start", "duplicates"},
              "event": {...}, "truth": {...}},
     "bad_input": {"malformed_json", "bad_sample", "unknown_key", "other_sysid"}}

``final`` is true in the summary written at the end (``--out``), which holds every
run; ``reason`` says what ended the analysis (``mission_end``, ``signal``,
``timeout``). Non-finite metric values are written as null.

This module also holds the subscriber runtime that ``mission record`` and
``mission dashboard`` share (:class:`Lifetime`, :func:`open_waiting`,
:class:`TelemetryStream`).
"""

from __future__ import annotations

import json
import logging
import math
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

import zenoh

from companion import telemetry as tm
from mission import metrics as mx
from mission.trace import METRIC_CHANNELS, Trace

log = logging.getLogger(__name__)

CHANNELS = ("z", "roll", "pitch", "yaw")
_STATE_NAMES = {"z": "z_m", "roll": "roll_rad", "pitch": "pitch_rad", "yaw": "yaw_rad"}
FIFO_CAPACITY = 1 << 15
"""Samples Zenoh buffers for a subscriber before it holds the link (lossless backpressure)."""
END_GRACE_S = 2.0
"""How long to wait after ``mission_end`` for the samples it announces [s]."""
MAX_RANGES = 20
"""Missing-seq ranges listed per stream (the count covers them all)."""
WINDOW_EDGE_S = 0.05
"""How far the first (last) sample may be from the window's start (end) where the run's data
begins (ends) there, for the window to count as complete [s]: longer than any gap of PX4's or
ArduPilot's ATTITUDE stream (16 ms), shorter than a lost stretch worth noticing."""

METRICS_SCHEMA: dict[str, Any] = {
    "$schema": "https://json-schema.org/draft/2020-12/schema",
    "title": "analysis.metrics",
    "type": "object",
    "properties": {"sysid": {"type": "integer"}, "final": {"type": "boolean"},
                   "reason": {"type": ["string", "null"]}, "metrics_estimate": {"type": ["object", "null"]},
                   "metrics_truth": {"type": ["object", "null"]},
                   "runs": {"type": "array"},
                   "samples": {"type": "object"}, "gaps": {"type": "object"}, "bad_input": {"type": "object"}},
}
"""The live metrics document (outline) as a JSON Schema, for MCAP and Foxglove channels."""


# ---------------------------------------------------------------------------------
# Subscriber runtime, shared by analyze, record and dashboard
# ---------------------------------------------------------------------------------
@dataclass(frozen=True)
class ZenohOptions:
    """``--zenoh-connect`` / ``--zenoh-listen`` endpoints and ``--zenoh-config`` file."""

    connect: tuple[str, ...] = ()
    listen: tuple[str, ...] = ()
    config_file: str | None = None

    def config(self, default_connect: Sequence[str] = (tm.COMPANION_ENDPOINT, tm.PLANT_ENDPOINT),
               default_listen: Sequence[str] = (tm.SUBSCRIBER_LISTEN,)) -> zenoh.Config:
        """A subscriber's session configuration; the defaults apply without endpoints or file."""
        return tm.session_config(self.connect, self.listen, self.config_file,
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

    Raises :class:`companion.telemetry.TelemetryError` for any other failure.
    """
    client = conf.get_json("mode") == '"client"'
    waiting = False
    while True:
        try:
            return tm.open_session(conf)
        except tm.TelemetryError as exc:
            if not client:
                raise
            if not waiting:
                log.warning("%s; retrying until it is up", exc)
                waiting = True
        if lifetime.sleep(0.5) is not None:
            return None


OnSample = Callable[[str, bytes, int], None]
"""``on_sample(key, payload, receive_time_ns)``, called on the stream's worker thread."""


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
        self._token = self.session.liveliness().declare_token(tm.monitor_key(role, str(self.session.info.zid())))
        self.errors = 0
        """Samples whose handler raised (logged; the stream goes on)."""
        self._thread = threading.Thread(target=self._work, name=f"{role}-rx", daemon=True)
        self._thread.start()
        log.info("%s subscribed to %s (zenoh id %s)", role, key_expr, self.session.info.zid())

    def _hand(self, sample: zenoh.Sample) -> None:
        try:
            self._on_sample(str(sample.key_expr), sample.payload.to_bytes(), time.time_ns())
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
                self._hand(reply.ok)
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


class MissionEndWatch:
    """Tells when a run is over: ``mission_end`` seen and what it announces arrived.

    That is the step sample ``last_step_seq`` and, if the plant publishes its truth,
    a truth sample at or after the event's ``t_boot_ms`` (the two come from different
    processes, so either may lag); after ``grace_s`` without them, the run is over
    anyway.
    """

    def __init__(self, grace_s: float = END_GRACE_S) -> None:
        self.grace_s = grace_s
        self._end_at: float | None = None
        self._end_boot_ms: int | None = None
        self._last_step: int | None = None
        self._max_step = -1
        self._max_truth_ms: int | None = None

    def note_event(self, event: dict[str, Any]) -> None:
        if event.get("kind") == "mission_end" and self._end_at is None:
            self._end_at = time.monotonic()
            last, boot = event.get("last_step_seq"), event.get("t_boot_ms")
            self._last_step = last if isinstance(last, int) else None
            self._end_boot_ms = boot if isinstance(boot, int) else None

    @property
    def last_step_seq(self) -> int | None:
        """The ``last_step_seq`` announced by ``mission_end`` (None before it or if absent)."""
        return self._last_step

    def note_step(self, seq: int) -> None:
        if seq > self._max_step:
            self._max_step = seq

    def note_truth(self, t_boot_ms: int) -> None:
        if self._max_truth_ms is None or t_boot_ms > self._max_truth_ms:
            self._max_truth_ms = t_boot_ms

    def done(self) -> bool:
        if self._end_at is None:
            return False
        steps_in = self._last_step is None or self._max_step >= self._last_step
        truth_in = (self._max_truth_ms is None or self._end_boot_ms is None
                    or self._max_truth_ms >= self._end_boot_ms)
        return (steps_in and truth_in) or time.monotonic() - self._end_at > self.grace_s


# ---------------------------------------------------------------------------------
# Analysis (pure: no sessions)
# ---------------------------------------------------------------------------------
class BadSample(ValueError):
    """A sample lacks a field or has one of the wrong type."""


def _int(v: Any, name: str) -> int:
    if isinstance(v, bool) or not isinstance(v, int):
        raise BadSample(f"{name} must be an integer")
    return v


def _num(v: Any, name: str) -> float:
    """A JSON number as float; null (a non-finite value on the wire) as NaN."""
    if v is None:
        return math.nan
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise BadSample(f"{name} must be a number")
    return float(v)


def _real(v: Any, name: str) -> float:
    """A JSON number that must be present (not null)."""
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise BadSample(f"{name} must be a number")
    return float(v)


def _field(obj: dict[str, Any], name: str) -> Any:
    try:
        return obj[name]
    except (KeyError, TypeError):
        raise BadSample(f"missing {name}") from None


class SeqTracker:
    """Which sequence numbers of a stream arrived, for gap reports."""

    def __init__(self) -> None:
        self.seen: set[int] = set()
        self.duplicates = 0

    def add(self, seq: int) -> bool:
        """Record ``seq``; False if it was already seen."""
        if seq in self.seen:
            self.duplicates += 1
            return False
        self.seen.add(seq)
        return True

    def report(self, expected_last: int | None = None) -> dict[str, Any]:
        """Missing numbers from 0 to the highest seen (or ``expected_last``, if higher)."""
        if not self.seen:
            last = expected_last
            missing = 0 if last is None else last + 1
            ranges = [] if last is None else [[0, last]]
            return {"received": 0, "first_seq": None, "last_seq": None, "expected_last_seq": last,
                    "missing": missing, "missing_ranges": ranges, "late_start": last is not None,
                    "duplicates": self.duplicates}
        seqs = sorted(self.seen)
        last = max(seqs[-1], expected_last if expected_last is not None else -1)
        ranges: list[list[int]] = []
        prev = -1
        for s in seqs + ([last + 1] if last > seqs[-1] else []):
            if s > prev + 1:
                ranges.append([prev + 1, s - 1])
            prev = s
        missing = sum(b - a + 1 for a, b in ranges)
        return {"received": len(seqs), "first_seq": seqs[0], "last_seq": seqs[-1], "expected_last_seq": last,
                "missing": missing, "missing_ranges": ranges[:MAX_RANGES], "late_start": seqs[0] > 0,
                "duplicates": self.duplicates}


@dataclass
class StepRow:
    """What the analysis keeps of a step sample: x and r per channel, u = U1..U4.

    ``replaced``: the sample says the controller's setpoint was replaced (None: it
    does not say).
    """

    seq: int
    t_boot_ms: int
    t_mission_s: float | None
    x: dict[str, float]
    r: dict[str, float]
    u: tuple[float, float, float, float]
    replaced: bool | None = None


@dataclass
class TruthRow:
    """What the analysis keeps of a truth sample: the plant's cumulative rotor energy [J], the true
    altitude [m, z up] and Euler angles [rad] (roll, pitch, yaw)."""

    rotor_energy_j: float
    z_m: float
    roll_rad: float
    pitch_rad: float = math.nan
    yaw_rad: float = math.nan

    @property
    def x(self) -> dict[str, float]:
        """The true outputs per channel, as a Trace takes them."""
        return {"z": self.z_m, "roll": self.roll_rad, "pitch": self.pitch_rad, "yaw": self.yaw_rad}


def step_row(obj: dict[str, Any]) -> StepRow:
    """The fields of a step sample the analysis uses; raises BadSample."""
    state, ref = _field(obj, "state"), _field(obj, "ref")
    u = _field(obj, "u")
    if not isinstance(u, list) or len(u) != 4:
        raise BadSample("u must be a list of 4 numbers")
    t = obj.get("t_mission_s")
    x, r = {}, {}
    for c in CHANNELS:
        x[c] = _num(_field(state, _STATE_NAMES[c]), f"state.{_STATE_NAMES[c]}")
        rc = _field(ref, c)
        if not isinstance(rc, list) or not rc:
            raise BadSample(f"ref.{c} must be [x, x_dot, x_ddot]")
        r[c] = _num(rc[0], f"ref.{c}")
    return StepRow(_int(_field(obj, "seq"), "seq"), _int(_field(obj, "t_boot_ms"), "t_boot_ms"),
                 None if t is None else _num(t, "t_mission_s"), x, r,
                 (_num(u[0], "u"), _num(u[1], "u"), _num(u[2], "u"), _num(u[3], "u")),
                 _replaced_flag(obj))


def _replaced_flag(obj: dict[str, Any]) -> bool | None:
    """Whether a step sample says its setpoint was replaced; None if it has no ``replaced`` field."""
    if "replaced" not in obj:
        return None
    v = obj["replaced"]
    return v is True or (isinstance(v, str) and v != "")


def replaced_count(event: dict[str, Any] | None) -> int | None:
    """The replaced-tick count a ``mission_end`` event carries (``replaced``: the companion's
    counts per reason, summed; an empty object is 0); None if it carries none or a malformed one."""
    if event is None:
        return None
    v = event.get("replaced")
    if isinstance(v, dict) and all(isinstance(n, int) and not isinstance(n, bool) and n >= 0 for n in v.values()):
        return sum(v.values())
    return None
    v = event.get("replaced_ticks")
    if isinstance(v, bool):
        return None
    if isinstance(v, int) and v >= 0:
        return v
    if isinstance(v, dict) and v and all(isinstance(n, int) and not isinstance(n, bool) and n >= 0
                                         for n in v.values()):
        return sum(v.values())
    return None


def _vec3(obj: dict[str, Any], name: str) -> list[Any]:
    v = _field(obj, name)
    if not isinstance(v, list) or len(v) != 3:
        raise BadSample(f"{name} must be a list of 3 numbers")
    return v


@dataclass
class RunData:
    """One run: its ``mission_start`` event (None if never seen), its step samples in seq order and
    its ``mission_end`` event (the next one after the start, by event seq; None if not seen)."""

    start: dict[str, Any] | None
    steps: list[StepRow] = field(default_factory=list)
    end: dict[str, Any] | None = None


class Analysis:
    """The state of ``mission analyze`` for one vehicle; feed it samples, ask for documents.

    Thread-safe: ``feed`` may run on a receiving thread while another asks for
    :meth:`document`.
    """

    def __init__(self, sysid: int) -> None:
        self.sysid = sysid
        self._lock = threading.Lock()
        self._steps: dict[int, StepRow] = {}
        self._events: dict[int, dict[str, Any]] = {}
        self._truth: dict[int, TruthRow] = {}
        self.step_seqs, self.event_seqs, self.truth_seqs = SeqTracker(), SeqTracker(), SeqTracker()
        self.bad = {"malformed_json": 0, "bad_sample": 0, "unknown_key": 0, "other_sysid": 0}
        self.end = MissionEndWatch()
        self._in_mission = False

    # -- input ---------------------------------------------------------------------
    def feed(self, key: str, payload: bytes) -> None:
        """Take one sample as received on ``key``."""
        parsed = tm.parse_key(key)
        if parsed is None:
            self.bad["unknown_key"] += 1
            return
        sysid, topic = parsed
        if sysid != self.sysid:
            self.bad["other_sysid"] += 1
            return
        if topic == "analysis/metrics":
            return
        try:
            obj = json.loads(payload)
        except (ValueError, UnicodeDecodeError):
            self.bad["malformed_json"] += 1
            return
        if not isinstance(obj, dict):
            self.bad["malformed_json"] += 1
            return
        try:
            with self._lock:
                if topic == "companion/step":
                    self._add_step(obj)
                elif topic == "companion/event":
                    self._add_event(obj)
                else:
                    self._add_truth(obj)
        except BadSample as exc:
            self.bad["bad_sample"] += 1
            if self.bad["bad_sample"] <= 10:
                log.warning("bad %s sample: %s", topic, exc)

    def _add_step(self, obj: dict[str, Any]) -> None:
        row = step_row(obj)
        if self.step_seqs.add(row.seq):
            self._steps[row.seq] = row
            self.end.note_step(row.seq)
            self._in_mission = self._in_mission or row.t_mission_s is not None

    def needs_history(self) -> bool:
        """Whether events are missing: a gap in their seq, or mission samples without mission_start."""
        with self._lock:
            seen = self.event_seqs.seen
            gap = bool(seen) and len(seen) != max(seen) + 1
            orphan = self._in_mission and not any(e.get("kind") == "mission_start" for e in self._events.values())
        return gap or orphan

    def _add_event(self, obj: dict[str, Any]) -> None:
        seq = _int(_field(obj, "seq"), "seq")
        _int(_field(obj, "t_boot_ms"), "t_boot_ms")
        if not isinstance(_field(obj, "kind"), str):
            raise BadSample("kind must be a string")
        if obj["kind"] == "mission_start":
            for name in ("warmup_s", "duration_s"):
                _real(_field(obj, name), name)
        if self.event_seqs.add(seq):
            self._events[seq] = obj
            self.end.note_event(obj)

    def _add_truth(self, obj: dict[str, Any]) -> None:
        t_boot = _int(_field(obj, "t_boot_ms"), "t_boot_ms")
        euler = _vec3(obj, "euler_rad")
        row = TruthRow(_num(_field(obj, "rotor_energy_j"), "rotor_energy_j"),
                       _num(_vec3(obj, "position_m")[2], "position_m"), _num(euler[0], "euler_rad"),
                       _num(euler[1], "euler_rad"), _num(euler[2], "euler_rad"))
        seq = obj.get("seq")
        if seq is None or self.truth_seqs.add(_int(seq, "seq")):
            self._truth[t_boot] = row
            self.end.note_truth(t_boot)

    # -- runs ----------------------------------------------------------------------
    def runs(self) -> list[RunData]:
        """The runs received so far (see the module docstring), in order."""
        with self._lock:
            steps = [self._steps[s] for s in sorted(self._steps)]
            events = [e for _, e in sorted(self._events.items())]
        starts = [e for e in events if e.get("kind") == "mission_start"]
        segments: list[list[StepRow]] = []
        prev_t: float | None = None
        for row in steps:
            t = row.t_mission_s
            if t is None or math.isnan(t):
                prev_t = None
                continue
            if prev_t is None or t <= prev_t:
                segments.append([])
            segments[-1].append(row)
            prev_t = t
        runs = [RunData(None, seg) for seg in segments]
        for start in starts:
            free = [r for r in runs if r.start is None]
            if not free:
                runs.append(RunData(start))
                continue
            best = min(free, key=lambda r: abs(_origin_ms(r.steps[0]) - start["t_boot_ms"]))
            best.start = start
        for run in runs:
            if run.start is not None:
                run.end = _end_of(events, run.start)
        runs.sort(key=lambda r: r.steps[0].seq if r.steps else math.inf)
        return runs

    def _truth_copy(self) -> dict[int, TruthRow]:
        with self._lock:
            return dict(self._truth)

    def run_result(self, run: RunData, truth: dict[int, TruthRow] | None = None) -> dict[str, Any]:
        """A run's entry of the document: window, metrics of the estimate and of the truth, replaced ticks."""
        truth = self._truth_copy() if truth is None else truth
        start = run.start or {}
        out: dict[str, Any] = {k: start.get(k) for k in ("scenario", "controller", "warmup_s", "duration_s",
                                                         "control_rate_hz")}
        out["t_mission_s"] = run.steps[-1].t_mission_s if run.steps else None
        out.update(window=None, metrics_estimate=None, metrics_error=None, metrics_truth=None, truth_error=None,
                   estimate_error_rms=None)
        flagged = [r.replaced for r in run.steps if r.replaced is not None]
        out["replaced_ticks"] = {"in_window": None, "in_run": sum(flagged) if flagged else None,
                                 "reported": replaced_count(run.end)}
        if run.start is None:
            why = "no mission_start event received: the measured window is unknown"
            out["metrics_error"] = out["truth_error"] = why
            return out
        t0 = float(start["warmup_s"])
        t1 = t0 + float(start["duration_s"])
        trace = trace_of(run.steps, truth)
        i0, i1 = trace.window(t0, t1)
        rows = run.steps[i0:i1]
        end_seq = run.end.get("last_step_seq") if run.end is not None else None
        out["window"] = window_report(run.steps, i0, i1, t0, t1, end_seq if isinstance(end_seq, int) else None)
        matched = [row for row in rows if row.t_boot_ms in truth]
        out["window"]["truth_matched"] = len(matched)
        in_window = [r.replaced for r in rows if r.replaced is not None]
        out["replaced_ticks"]["in_window"] = sum(in_window) if in_window else None
        end_energy = None
        if i1 == len(run.steps) and rows:
            last_ms = rows[-1].t_boot_ms
            after = [t for t in truth if t > last_ms]
            end_energy = truth[min(after)].rotor_energy_j if after else None
        try:
            out["metrics_estimate"] = _metrics_doc(trace.metrics(t0, t1, rotor_energy_end_j=end_energy))
        except mx.MetricsError as exc:
            out["metrics_error"] = str(exc)
        if not matched:
            out["truth_error"] = ("no truth sample has the t_boot_ms of a step sample in the window "
                                  "(the plant publishes its truth with --zenoh-truth; a real autopilot has none)")
        else:
            try:
                out["metrics_truth"] = _metrics_doc(truth_trace_of(run.steps, truth).metrics(
                    t0, t1, rotor_energy_end_j=end_energy))
            except mx.MetricsError as exc:
                out["truth_error"] = str(exc)
            n = len(matched)
            pairs = [(row, truth[row.t_boot_ms]) for row in matched]
            out["estimate_error_rms"] = {
                "z_m": _finite(math.sqrt(sum((r.x["z"] - t.z_m) ** 2 for r, t in pairs) / n)),
                "roll_rad": _finite(math.sqrt(sum((r.x["roll"] - t.roll_rad) ** 2 for r, t in pairs) / n)),
                "samples": n}
        return out

    # -- documents -----------------------------------------------------------------
    def document(self, final: bool, reason: str | None = None) -> dict[str, Any]:
        """The ``--out`` document (``final``: every run) or the live one (the latest run)."""
        runs = self.runs()
        truth = self._truth_copy()
        chosen = runs if final else runs[-1:]
        with self._lock:
            last = self.end.last_step_seq
            counts = {"step": len(self._steps), "event": len(self._events), "truth": len(self._truth)}
            gaps = {"step": self.step_seqs.report(last), "event": self.event_seqs.report(),
                    "truth": self.truth_seqs.report()}
            bad = dict(self.bad)
        results = [self.run_result(r, truth) for r in chosen]
        return {"sysid": self.sysid, "final": final, "reason": reason,
                "metrics_estimate": results[-1]["metrics_estimate"] if results else None,
                "metrics_truth": results[-1]["metrics_truth"] if results else None, "runs": results,
                "samples": counts, "gaps": gaps, "bad_input": bad}


def _origin_ms(row: StepRow) -> float:
    """The plant time [ms] at which the run of ``row`` had mission time 0."""
    return row.t_boot_ms - 1000.0 * row.t_mission_s


def _end_of(events: Sequence[dict[str, Any]], start: dict[str, Any]) -> dict[str, Any] | None:
    """The ``mission_end`` that follows ``start`` in ``events`` (in seq order) before another mission_start."""
    for e in events[events.index(start) + 1:]:
        if e.get("kind") == "mission_start":
            return None
        if e.get("kind") == "mission_end":
            return e
    return None


def window_report(steps: Sequence[StepRow], i0: int, i1: int, start_s: float, end_s: float,
                  end_seq: int | None) -> dict[str, Any]:
    """The ``window`` entry for the samples ``steps[i0:i1]`` of [start_s, end_s) (see the module docstring).

    ``end_seq``: the ``last_step_seq`` of the run's ``mission_end`` (None if unknown).
    """
    rows = steps[i0:i1]
    out: dict[str, Any] = {"start_s": start_s, "end_s": end_s, "samples": len(rows), "expected": None,
                           "missing": 0, "first_s": None, "last_s": None, "max_gap_s": None, "truth_matched": 0,
                           "complete": False}
    if not rows:
        return out
    first, last = rows[0], rows[-1]
    expected = last.seq - first.seq + 1
    times = [r.t_mission_s for r in rows]
    gaps = [b - a for a, b in zip(times, times[1:])]
    if i0 > 0:
        head = steps[i0 - 1].seq == first.seq - 1
    else:
        head = first.t_mission_s - start_s <= WINDOW_EDGE_S
    if i1 < len(steps):
        tail = steps[i1].seq == last.seq + 1
    else:
        tail = end_s - last.t_mission_s <= WINDOW_EDGE_S and (end_seq is None or end_seq == last.seq)
    out.update(expected=expected, missing=expected - len(rows), first_s=first.t_mission_s, last_s=last.t_mission_s,
               max_gap_s=max(gaps) if gaps else None, complete=expected == len(rows) and head and tail)
    return out


def trace_of(steps: Iterable[StepRow], truth: dict[int, TruthRow]) -> Trace:
    """The Trace of a run's step samples (rotor energy from the truth at the same t_boot_ms)."""
    trace = Trace()
    for row in steps:
        e = truth.get(row.t_boot_ms)
        trace.append(row.t_mission_s, row.x, row.r, row.u, e.rotor_energy_j if e is not None else None)
    return trace


def truth_trace_of(steps: Iterable[StepRow], truth: dict[int, TruthRow]) -> Trace:
    """The Trace of the truth at a run's step samples: x from the truth sample with the same t_boot_ms,
    r and u from the step sample; steps without a matching truth sample are left out."""
    trace = Trace()
    for row in steps:
        e = truth.get(row.t_boot_ms)
        if e is not None:
            trace.append(row.t_mission_s, e.x, row.r, row.u, e.rotor_energy_j)
    return trace


def _metrics_doc(m: dict[str, mx.Metrics]) -> dict[str, dict[str, float | None]]:
    return {c: {k: _finite(v) for k, v in m[c].as_dict().items()} for c in METRIC_CHANNELS}


def _finite(v: float | None) -> float | None:
    return v if v is None or math.isfinite(v) else None


def _g(v: float | None) -> str:
    return "-" if v is None else f"{v:.6g}"


def format_summary(doc: dict[str, Any]) -> str:
    """The human-readable end-of-analysis summary."""
    lines = [f"analysis of uav/{doc['sysid']} (ended by {doc['reason']}): "
             + ", ".join(f"{n} {k}" for k, n in doc["samples"].items()) + " samples"]
    for run in doc["runs"]:
        w = run["window"]
        head = f"run {run['scenario'] or '?'} / {run['controller'] or '?'}"
        if w is not None:
            exp = f"/{w['expected']}" if w["expected"] is not None else ""
            head += (f", window {w['start_s']:g}..{w['end_s']:g} s: {w['samples']}{exp} samples"
                     f"{', complete' if w['complete'] else ', INCOMPLETE'}")
        if w is not None and w["max_gap_s"] is not None:
            head += f", longest gap {1000.0 * w['max_gap_s']:.0f} ms"
        lines.append(head)
        rep = run["replaced_ticks"]
        known = {k: v for k, v in rep.items() if v is not None}
        lines.append("  replaced ticks: " + (", ".join(f"{v} {k.replace('_', ' ')}" for k, v in known.items())
                                             if known else "unknown (not reported)"))
        for label, key, error in (("estimate", "metrics_estimate", "metrics_error"),
                                  ("truth", "metrics_truth", "truth_error")):
            if run[key] is None:
                lines.append(f"  {label}: no metrics: {run[error]}")
                continue
            for ch, m in run[key].items():
                lines.append(f"  {label:8s} {ch:5s} " + "  ".join(f"{k} {_g(v)}" for k, v in m.items()))
        est = run["estimate_error_rms"]
        if est is not None:
            lines.append(f"  estimate vs truth rms: z {_g(est['z_m'])} m, roll {_g(est['roll_rad'])} rad "
                         f"({est['samples']} samples)")
    for stream, g in doc["gaps"].items():
        if g["received"] == 0 and g["missing"] == 0:
            continue
        text = f"gaps {stream}: {g['missing']} missing of seq 0..{g['expected_last_seq']}"
        if g["missing"]:
            text += " (" + ", ".join(f"{a}..{b}" for a, b in g["missing_ranges"]) + ")"
        if g["late_start"]:
            text += ", late start"
        if g["duplicates"]:
            text += f", {g['duplicates']} duplicates"
        lines.append(text)
    bad = {k: v for k, v in doc["bad_input"].items() if v}
    lines.append("bad input: " + (", ".join(f"{v} {k}" for k, v in bad.items()) if bad else "none"))
    return "\n".join(lines)


# ---------------------------------------------------------------------------------
# The command
# ---------------------------------------------------------------------------------
def run(sysid: int, options: ZenohOptions, out: Path | None = None, until_mission_end: bool = False,
        timeout_s: float | None = None, publish_period_s: float = 1.0, stdout: TextIO = sys.stdout) -> int:
    """``mission analyze``: subscribe, analyse, publish live metrics, summarise at the end."""
    analysis = Analysis(sysid)
    with Lifetime(timeout_s) as lifetime:
        session = open_waiting(options.config(), lifetime)
        if session is None:
            reason = lifetime.ended()
        else:
            stream = TelemetryStream("analyze", session, lambda key, payload, _t: analysis.feed(key, payload),
                                     history=tm.event_key(sysid))
            pub = session.declare_publisher(tm.metrics_key(sysid), encoding=tm.JSON_ENCODING,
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
                payload, _ = tm.encode(analysis.document(final=False))
                pub.put(payload)
                # A long run's document takes a while: keep its share of the CPU under ~20 %.
                next_live = start + 5.0 * (time.monotonic() - start)

            print(f"analyzing uav/{sysid}; live metrics on {tm.metrics_key(sysid)}", file=stdout, flush=True)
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
