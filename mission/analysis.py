"""A run's metrics from telemetry alone: the analysis of ``mission analyze`` (pure: no I/O).

:class:`Analysis` is fed the samples received on ``uav/**`` and keeps, for one vehicle, the companion's
step samples and events and the plant's truth samples (keys and schemas in
:mod:`mavwire.schema`). A *run* is a stretch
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
``late_start`` means the first numbers were never received. When events are missing
(:meth:`Analysis.needs_history`), the runtime asks the companion's event history for
them.

Every sample first passes :class:`mission.intake.Intake`: schema, finite ranges,
one publisher per key (the first seen), seq rising per key; what it refuses is
counted by reason in ``refused`` (and logged), never fatal; samples of other
vehicles are counted in ``other_sysid``.

Memory stays bounded however long the flight: the metrics are computed as the
samples come (:mod:`mission.streaming`), nothing is kept per sample. A step sample
waits for the plant's truth sample with its ``t_boot_ms`` (or a later one: while
truth samples come, however late, so that which truth a step is paired with does not
depend on which publisher lags; with none ever received, up to
:data:`TRUTH_WAIT_MS` of plant time), so the live document lags that much; seq gaps
are kept as ranges; of the events only ``mission_start`` and ``mission_end`` are
kept, the others are counted.

The analysis document (``--out``, and the live one ``mission analyze`` publishes on
``uav/<sysid>/analysis/metrics``), a JSON object::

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
     "refused": {"too_large", "unknown_key", "malformed_json", "not_object", "schema", "out_of_range",
                 "foreign_publisher", "seq_not_increasing"},
     "other_sysid": 0}

``final`` is true in the summary written at the end (``--out``), which holds every
run; ``reason`` says what ended the analysis (``mission_end``, ``signal``,
``timeout``). Non-finite metric values are written as null.
"""

from __future__ import annotations

import bisect
import collections
import math
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from mavwire import schema
from mission import metrics as mx
from mission.intake import Intake
from mission.streaming import Sample, TraceWindow
from mission.trace import METRIC_CHANNELS

CHANNELS = ("z", "roll", "pitch", "yaw")
_STATE_NAMES = {"z": "z_m", "roll": "roll_rad", "pitch": "pitch_rad", "yaw": "yaw_rad"}
END_GRACE_S = 2.0
"""How long to wait after ``mission_end`` for the samples it announces [s]."""
MAX_RANGES = 20
"""Missing-seq ranges listed per stream (the count covers them all)."""
WINDOW_EDGE_S = 0.05
"""How far the first (last) sample may be from the window's start (end) where the run's data
begins (ends) there, for the window to count as complete [s]: longer than any gap of PX4's or
ArduPilot's ATTITUDE stream (16 ms), shorter than a lost stretch worth noticing."""
TRUTH_WAIT_MS = 2000
"""How long (plant time) a step sample waits for the truth sample with its t_boot_ms [ms]."""
MAX_WAITING = 1 << 14
"""Step samples (and recent truth samples) kept while they wait for each other."""
MAX_UNPAIRED = 1 << 16
"""Samples a run holds while its mission_start has not come (4.4 min at 250 Hz); older ones are dropped
and the window is then incomplete."""
RUN_EVENT_KINDS = frozenset({"mission_start", "mission_end"})
"""The events kept (the runs' edges and reports); the others are only counted, so memory stays
flat however many a flight has (3-ITSMC's saturation events: about 9,400 an hour)."""
MAX_EVENTS = 10_000
"""Events of :data:`RUN_EVENT_KINDS` kept (a flight has two); beyond, they are refused as too_large."""


class MissionEndWatch:
    """Tells when a run is over: ``mission_end`` seen and what it announces arrived.

    That is the step sample ``last_step_seq`` and, if the plant publishes its truth,
    a truth sample at or after the event's ``t_boot_ms`` (the two come from different
    processes, so either may lag, by any time); once ``grace_s`` passed after the event
    without any new step or truth sample, the run is over anyway.
    """

    def __init__(self, grace_s: float = END_GRACE_S) -> None:
        self.grace_s = grace_s
        self._end_at: float | None = None
        self._end_boot_ms: int | None = None
        self._last_step: int | None = None
        self._max_step = -1
        self._max_truth_ms: int | None = None
        self._progress_at = 0.0
        """When the newest step or truth sample came (from the event on) [s, monotonic]."""

    def note_event(self, event: dict[str, Any]) -> None:
        if event.get("kind") == "mission_end" and self._end_at is None:
            self._end_at = self._progress_at = time.monotonic()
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
            self._progress_at = time.monotonic()

    def note_truth(self, t_boot_ms: int) -> None:
        if self._max_truth_ms is None or t_boot_ms > self._max_truth_ms:
            self._max_truth_ms = t_boot_ms
            self._progress_at = time.monotonic()

    def done(self) -> bool:
        if self._end_at is None:
            return False
        steps_in = self._last_step is None or self._max_step >= self._last_step
        truth_in = (self._max_truth_ms is None or self._end_boot_ms is None
                    or self._max_truth_ms >= self._end_boot_ms)
        return (steps_in and truth_in) or time.monotonic() - max(self._end_at, self._progress_at) > self.grace_s


def _num(v: Any) -> float:
    """A JSON number (already validated by the intake) as float; null (non-finite on the wire) as NaN."""
    return math.nan if v is None else float(v)


class SeqTracker:
    """Which sequence numbers of a stream arrived, for gap reports, as ranges of consecutive numbers.

    Memory grows with the number of gaps, not of samples (a stream in order adds none).
    """

    def __init__(self) -> None:
        self._ranges: list[list[int]] = []  # sorted, disjoint, not adjacent: [first, last]
        self.count = 0
        self.duplicates = 0

    def add(self, seq: int) -> bool:
        """Record ``seq``; False if it was already seen."""
        r = self._ranges
        if r and seq == r[-1][1] + 1:  # the usual case: the next one
            r[-1][1] = seq
            self.count += 1
            return True
        i = bisect.bisect_right(r, [seq, math.inf])  # ranges starting at or before seq: r[:i]
        if i and r[i - 1][1] >= seq:
            self.duplicates += 1
            return False
        self.count += 1
        joins_left = bool(i) and r[i - 1][1] == seq - 1
        joins_right = i < len(r) and r[i][0] == seq + 1
        if joins_left and joins_right:
            r[i - 1][1] = r[i][1]
            del r[i]
        elif joins_left:
            r[i - 1][1] = seq
        elif joins_right:
            r[i][0] = seq
        else:
            r.insert(i, [seq, seq])
        return True

    @property
    def first(self) -> int | None:
        return self._ranges[0][0] if self._ranges else None

    @property
    def last(self) -> int | None:
        return self._ranges[-1][1] if self._ranges else None

    def has_gap(self) -> bool:
        """Whether a number between 0 and the highest seen is missing."""
        return bool(self._ranges) and (len(self._ranges) > 1 or self._ranges[0][0] != 0)

    def report(self, expected_last: int | None = None) -> dict[str, Any]:
        """Missing numbers from 0 to the highest seen (or ``expected_last``, if higher)."""
        if not self._ranges:
            last = expected_last
            missing = 0 if last is None else last + 1
            ranges = [] if last is None else [[0, last]]
            return {"received": 0, "first_seq": None, "last_seq": None, "expected_last_seq": last,
                    "missing": missing, "missing_ranges": ranges, "late_start": last is not None,
                    "duplicates": self.duplicates}
        first, top = self._ranges[0][0], self._ranges[-1][1]
        last = max(top, expected_last if expected_last is not None else -1)
        holes: list[list[int]] = []
        prev = -1
        for a, b in self._ranges + ([[last + 1, last + 1]] if last > top else []):
            if a > prev + 1:
                holes.append([prev + 1, a - 1])
            prev = b
        missing = sum(b - a + 1 for a, b in holes)
        return {"received": self.count, "first_seq": first, "last_seq": top, "expected_last_seq": last,
                "missing": missing, "missing_ranges": holes[:MAX_RANGES], "late_start": first > 0,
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
    """The fields of a step sample (admitted by :mod:`mission.intake`) the analysis uses."""
    state, ref, u = obj["state"], obj["ref"], obj["u"]
    t = obj.get("t_mission_s")
    x = {c: _num(state[_STATE_NAMES[c]]) for c in CHANNELS}
    r = {c: _num(ref[c][0]) for c in CHANNELS}
    return StepRow(obj["seq"], obj["t_boot_ms"], None if t is None else float(t), x, r,
                   (_num(u[0]), _num(u[1]), _num(u[2]), _num(u[3])), _replaced_flag(obj))


def truth_row(obj: dict[str, Any]) -> TruthRow:
    """The fields of a truth sample (admitted by :mod:`mission.intake`) the analysis uses."""
    euler = obj["euler_rad"]
    return TruthRow(_num(obj["rotor_energy_j"]), _num(obj["position_m"][2]), _num(euler[0]), _num(euler[1]),
                    _num(euler[2]))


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


class RunStream:
    """One run, analysed as its samples come: its ``mission_start`` (None until paired), its window's
    streaming metrics of the estimate and of the truth, and counts. Memory does not grow with the
    run's length (see :mod:`mission.streaming`), except for the samples of a run whose
    ``mission_start`` has not come yet (up to :data:`MAX_UNPAIRED` are held for it)."""

    def __init__(self, first: StepRow) -> None:
        self.origin_ms = _origin_ms(first)
        self.first_seq = first.seq
        self.start: dict[str, Any] | None = None
        self.held: collections.deque[tuple[StepRow, TruthRow | None]] = collections.deque()
        self.dropped = 0
        """Samples dropped from ``held`` while the run had no mission_start."""
        self.t_mission_s: float | None = None
        self.replaced_in_run: int | None = None
        self.replaced_in_window: int | None = None
        self.est: TraceWindow | None = None
        self.tru: TraceWindow | None = None
        self.truth_matched = 0
        self.err_sq = {"z": 0.0, "roll": 0.0}
        self.end_energy_after_ms: int | None = None
        """t_boot_ms of the window's last sample while no sample past the window came."""
        self.end_energy_j: float | None = None
        """The first truth's energy after that (the window's end energy when the flight stopped there)."""

    def add(self, row: StepRow, truth: TruthRow | None) -> None:
        self.t_mission_s = row.t_mission_s
        if row.replaced is not None:
            self.replaced_in_run = (self.replaced_in_run or 0) + row.replaced
        if self.est is None:
            self.held.append((row, truth))
            if len(self.held) > MAX_UNPAIRED:
                self.held.popleft()
                self.dropped += 1
            return
        self._window(row, truth)

    def pair(self, start: dict[str, Any]) -> None:
        """Give the run its mission_start: the window is known, the held samples go into it."""
        self.start = start
        t0 = float(start["warmup_s"])
        t1 = t0 + float(start["duration_s"])
        self.est, self.tru = TraceWindow(t0, t1), TraceWindow(t0, t1)
        while self.held:
            self._window(*self.held.popleft())

    def _window(self, row: StepRow, truth: TruthRow | None) -> None:
        assert self.est is not None and self.tru is not None
        energy = truth.rotor_energy_j if truth is not None else None
        t = row.t_mission_s
        assert t is not None  # a run's rows are mission rows (Analysis._to_run)
        where = self.est.add(Sample(t, row.x, row.r, row.u, energy, row.seq, row.t_boot_ms))
        if truth is not None:
            self.tru.add(Sample(t, truth.x, row.r, row.u, energy, row.seq, row.t_boot_ms))
        if where == "in":
            if row.replaced is not None:
                self.replaced_in_window = (self.replaced_in_window or 0) + row.replaced
            self.end_energy_after_ms, self.end_energy_j = row.t_boot_ms, None
            if truth is not None:
                self.truth_matched += 1
                self.err_sq["z"] += (row.x["z"] - truth.z_m) ** 2
                self.err_sq["roll"] += (row.x["roll"] - truth.roll_rad) ** 2
        elif where == "after":
            self.end_energy_after_ms = None

    def note_truth(self, t_boot_ms: int, row: TruthRow) -> None:
        """A truth sample came: the first after the window's last sample gives the end energy."""
        if self.end_energy_after_ms is not None and self.end_energy_j is None and t_boot_ms > self.end_energy_after_ms:
            self.end_energy_j = row.rotor_energy_j


class Analysis:
    """The state of ``mission analyze`` for one vehicle; feed it samples, ask for documents.

    Every sample first goes through a :class:`mission.intake.Intake` (schema, ranges, one
    publisher per key, rising seq; refusals counted). Step samples then wait (at most
    :data:`MAX_WAITING` samples; :data:`TRUTH_WAIT_MS` of plant time while no truth came at all)
    for the plant's truth sample with their ``t_boot_ms``, and go into their run's streaming metrics: memory
    stays bounded however long the flight. Thread-safe: ``feed`` may run on a receiving
    thread while another asks for :meth:`document`.
    """

    def __init__(self, sysid: int) -> None:
        self.sysid = sysid
        self.intake = Intake("analyze")
        self._lock = threading.Lock()
        self._events: dict[int, dict[str, Any]] = {}
        self.step_seqs, self.event_seqs, self.truth_seqs = SeqTracker(), SeqTracker(), SeqTracker()
        self.other_sysid = 0
        self.end = MissionEndWatch()
        self._in_mission = False
        self._waiting: collections.deque[StepRow] = collections.deque()
        self._truth: dict[int, TruthRow] = {}  # recent truth samples by t_boot_ms, oldest first
        self._truth_max_ms: int | None = None
        self._step_max_ms: int | None = None
        self._runs: list[RunStream] = []
        self._unpaired: list[dict[str, Any]] = []  # mission_start events without a run yet
        self._prev_t: float | None = None

    # -- input ---------------------------------------------------------------------
    def feed(self, key: str, payload: bytes, source: str | None = None, history: bool = False) -> None:
        """Take one sample as received on ``key`` from publisher ``source`` (a zid; None: not said)."""
        with self._lock:
            got = self.intake.admit(key, payload, source, history)
            if got is None:
                return
            if got.sysid != self.sysid:
                self.other_sysid += 1
                return
            if got.topic == "companion/step":
                self._add_step(step_row(got.value))
            elif got.topic == "companion/event":
                self._add_event(got.value)
            elif got.topic == "plant/truth":
                self._add_truth(got.value)

    def _add_step(self, row: StepRow) -> None:
        self.step_seqs.add(row.seq)
        self.end.note_step(row.seq)
        self._in_mission = self._in_mission or row.t_mission_s is not None
        self._step_max_ms = row.t_boot_ms if self._step_max_ms is None else max(self._step_max_ms, row.t_boot_ms)
        self._waiting.append(row)
        self._settle()

    def _add_truth(self, obj: dict[str, Any]) -> None:
        t_boot = obj["t_boot_ms"]
        if not self.truth_seqs.add(obj["seq"]):
            return
        row = truth_row(obj)
        self._truth.pop(t_boot, None)
        self._truth[t_boot] = row
        self._truth_max_ms = t_boot if self._truth_max_ms is None else max(self._truth_max_ms, t_boot)
        self.end.note_truth(t_boot)
        for run in self._runs[-2:]:
            run.note_truth(t_boot, row)
        self._settle()
        # Keep the truth as long as a step may still need it: the steps come in t_boot_ms order,
        # as late as the companion's telemetry lags (before the first one, up to MAX_WAITING).
        oldest = self._waiting[0].t_boot_ms if self._waiting else self._step_max_ms
        while len(self._truth) > MAX_WAITING or (
                oldest is not None and self._truth and next(iter(self._truth)) < oldest - TRUTH_WAIT_MS):
            del self._truth[next(iter(self._truth))]

    def _settle(self, everything: bool = False) -> None:
        """Hand on the waiting steps whose truth came, or cannot come any more: a later one came
        (however late: the pairing must not depend on how the two publishers' delays compare),
        or none ever did and the steps have run :data:`TRUTH_WAIT_MS` ahead."""
        w = self._waiting
        while w:
            row = w[0]
            truth_max = self._truth_max_ms
            if not (everything or len(w) > MAX_WAITING
                    or (truth_max is not None and truth_max >= row.t_boot_ms)
                    or (truth_max is None and w[-1].t_boot_ms - row.t_boot_ms > TRUTH_WAIT_MS)):
                return
            w.popleft()
            self._to_run(row, self._truth.get(row.t_boot_ms))

    def _to_run(self, row: StepRow, truth: TruthRow | None) -> None:
        t = row.t_mission_s
        if t is None or math.isnan(t):
            self._prev_t = None
            return
        if self._prev_t is None or t <= self._prev_t:
            run = RunStream(row)
            self._runs.append(run)
            if self._unpaired:
                start = min(self._unpaired, key=lambda s: abs(run.origin_ms - s["t_boot_ms"]))
                self._unpaired.remove(start)
                run.pair(start)
        self._prev_t = t
        self._runs[-1].add(row, truth)
        self._fill_end_energy(self._runs[-1])

    def _fill_end_energy(self, run: RunStream) -> None:
        """The first truth after the window's last sample, if it came already (else note_truth finds it)."""
        if run.end_energy_after_ms is None or run.end_energy_j is not None:
            return
        found = None
        for k in reversed(self._truth):
            if k <= run.end_energy_after_ms:
                break
            found = k
        if found is not None:
            run.end_energy_j = self._truth[found].rotor_energy_j

    def needs_history(self) -> bool:
        """Whether events are missing: a gap in their seq, or mission samples without mission_start."""
        with self._lock:
            orphan = self._in_mission and not any(e.get("kind") == "mission_start" for e in self._events.values())
            return self.event_seqs.has_gap() or orphan

    def _add_event(self, obj: dict[str, Any]) -> None:
        if not self.event_seqs.add(obj["seq"]):
            return
        if obj["kind"] not in RUN_EVENT_KINDS:
            return
        if len(self._events) >= MAX_EVENTS:
            self.intake.refuse("too_large", f"more than {MAX_EVENTS} events", schema.event_key(self.sysid))
            return
        self._events[obj["seq"]] = obj
        self.end.note_event(obj)
        if obj["kind"] == "mission_start":
            free = [r for r in self._runs if r.start is None]
            if free:
                run = min(free, key=lambda r: abs(r.origin_ms - obj["t_boot_ms"]))
                run.pair(obj)
                self._fill_end_energy(run)
            else:
                self._unpaired.append(obj)

    # -- runs ----------------------------------------------------------------------
    def run_result(self, run: RunStream | None, events: Sequence[dict[str, Any]],
                   start: dict[str, Any] | None = None) -> dict[str, Any]:
        """A run's entry of the document: window, metrics of the estimate and of the truth, replaced ticks.

        ``run`` None: a mission_start (``start``) without samples.
        """
        start = run.start if run is not None else start
        end = _end_of(events, start) if start is not None else None
        src = start or {}
        out: dict[str, Any] = {k: src.get(k) for k in ("scenario", "controller", "warmup_s", "duration_s",
                                                       "control_rate_hz")}
        out["t_mission_s"] = run.t_mission_s if run is not None else None
        out.update(window=None, metrics_estimate=None, metrics_error=None, metrics_truth=None, truth_error=None,
                   estimate_error_rms=None)
        out["replaced_ticks"] = {"in_window": None, "in_run": run.replaced_in_run if run is not None else None,
                                 "reported": replaced_count(end)}
        if start is None:
            why = "no mission_start event received: the measured window is unknown"
            out["metrics_error"] = out["truth_error"] = why
            return out
        t0 = float(start["warmup_s"])
        t1 = t0 + float(start["duration_s"])
        if run is None or run.est is None or run.tru is None:
            out["window"] = window_report(None, t0, t1, None)
            out["metrics_error"] = f"window [{t0}, {t1}) s holds 0 samples"
            out["truth_error"] = "no step sample in the window"
            return out
        end_seq = end.get("last_step_seq") if end is not None else None
        out["window"] = window_report(run.est, t0, t1, end_seq if isinstance(end_seq, int) else None)
        out["window"]["truth_matched"] = run.truth_matched
        if run.dropped:
            out["window"]["complete"] = False
        out["replaced_ticks"]["in_window"] = run.replaced_in_window
        end_energy = run.end_energy_j if run.est.after is None and run.est.count else None
        try:
            out["metrics_estimate"] = _metrics_doc(run.est.metrics(end_energy))
        except mx.MetricsError as exc:
            out["metrics_error"] = str(exc)
        if not run.truth_matched:
            out["truth_error"] = ("no truth sample has the t_boot_ms of a step sample in the window "
                                  "(the plant publishes its truth with --zenoh-truth; a real autopilot has none)")
        else:
            try:
                out["metrics_truth"] = _metrics_doc(run.tru.metrics(end_energy))
            except mx.MetricsError as exc:
                out["truth_error"] = str(exc)
            n = run.truth_matched
            out["estimate_error_rms"] = {"z_m": _finite(math.sqrt(run.err_sq["z"] / n)),
                                         "roll_rad": _finite(math.sqrt(run.err_sq["roll"] / n)), "samples": n}
        return out

    # -- documents -----------------------------------------------------------------
    def document(self, final: bool, reason: str | None = None) -> dict[str, Any]:
        """The ``--out`` document (``final``: every run) or the live one (the latest run)."""
        with self._lock:
            if final:
                self._settle(everything=True)
            events = [e for _, e in sorted(self._events.items())]
            entries: list[tuple[float, RunStream | None, dict[str, Any] | None]] = [
                (r.first_seq, r, None) for r in self._runs] + [(math.inf, None, s) for s in self._unpaired]
            entries.sort(key=lambda e: e[0])
            chosen = entries if final else entries[-1:]
            results = [self.run_result(r, events, s) for _, r, s in chosen]
            last = self.end.last_step_seq
            counts = {"step": self.step_seqs.count, "event": self.event_seqs.count, "truth": self.truth_seqs.count}
            gaps = {"step": self.step_seqs.report(last), "event": self.event_seqs.report(),
                    "truth": self.truth_seqs.report()}
            gaps["event"]["duplicates"] += self.intake.duplicates["companion/event"]
            refused = self.intake.counts()
        return {"sysid": self.sysid, "final": final, "reason": reason,
                "metrics_estimate": results[-1]["metrics_estimate"] if results else None,
                "metrics_truth": results[-1]["metrics_truth"] if results else None, "runs": results,
                "samples": counts, "gaps": gaps, "refused": refused, "other_sysid": self.other_sysid}


def _origin_ms(row: StepRow) -> float:
    """The plant time [ms] at which the run of ``row`` (a mission row) had mission time 0."""
    assert row.t_mission_s is not None
    return row.t_boot_ms - 1000.0 * row.t_mission_s


def _end_of(events: Sequence[dict[str, Any]], start: dict[str, Any]) -> dict[str, Any] | None:
    """The ``mission_end`` that follows ``start`` in ``events`` (in seq order) before another mission_start."""
    if start not in events:
        return None
    for e in events[events.index(start) + 1:]:
        if e.get("kind") == "mission_start":
            return None
        if e.get("kind") == "mission_end":
            return e
    return None


def window_report(w: TraceWindow | None, start_s: float, end_s: float, end_seq: int | None) -> dict[str, Any]:
    """The ``window`` entry of a run's window (see the module docstring).

    ``end_seq``: the ``last_step_seq`` of the run's ``mission_end`` (None if unknown).
    """
    out: dict[str, Any] = {"start_s": start_s, "end_s": end_s, "samples": 0, "expected": None,
                           "missing": 0, "first_s": None, "last_s": None, "max_gap_s": None, "truth_matched": 0,
                           "complete": False}
    if w is None or w.first is None or w.last is None:
        return out
    first, last = w.first, w.last
    expected = last.seq - first.seq + 1
    if w.before is not None:
        head = w.before.seq == first.seq - 1
    else:
        head = first.t - start_s <= WINDOW_EDGE_S
    if w.after is not None:
        tail = w.after.seq == last.seq + 1
    else:
        tail = end_s - last.t <= WINDOW_EDGE_S and (end_seq is None or end_seq == last.seq)
    out.update(samples=w.count, expected=expected, missing=expected - w.count, first_s=first.t, last_s=last.t,
               max_gap_s=w.max_gap_s, complete=expected == w.count and head and tail)
    return out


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
    bad = {k: v for k, v in doc["refused"].items() if v}
    lines.append("refused: " + (", ".join(f"{v} {k}" for k, v in bad.items()) if bad else "none")
                 + (f"; {doc['other_sysid']} samples of other vehicles" if doc["other_sysid"] else ""))
    return "\n".join(lines)
