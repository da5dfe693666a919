"""The metrics of :mod:`mission.metrics`, computed one sample at a time in bounded memory.

:class:`ChannelStream` gives what ``metrics.compute`` gives for the same samples
(the same sums in the same order, so the same floats; only when the last sample is in
the first half of the window and one lies within 1e-9 s of the steady-state threshold
may that one be accounted out of order), without keeping them: running sums for RMS,
energy and total variation; for the steady state, whose window (the last 20 % up to
the window's end) is fixed once the first sample is known, running sums and the
maximum; for the settling time, the samples that could still be the last one
outside the 2 % band (strict suffix maxima of |e| above the band so far, which only
grows). That list is the only state that grows with the samples: it holds the
stretches where |e| is above the band and falls monotonically, never the steady
state. :class:`TraceWindow` is ``Trace.metrics`` for one measured window of a run
in the same way.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from mission import metrics
from mission.trace import METRIC_CHANNELS

_EPS_S = 1e-6
"""Slack on sample times at the window's edges [s] (as ``mission.trace``)."""
_U_INDEX = {"z": 0, "roll": 1, "pitch": 2, "yaw": 3}


def _pymax(current: float | None, v: float) -> float:
    """One step of Python's ``max`` over a sequence (keeps the first unless a later one is greater)."""
    return v if current is None or v > current else current


class ChannelStream:
    """``metrics.compute`` of one channel, fed sample by sample; ``end_s`` the window's end [s]."""

    def __init__(self, end_s: float, ss_fraction: float = 0.2, settle_band: float = 0.02,
                 min_excursion: float = 1e-3) -> None:
        self.end_s = end_s
        self.ss_fraction, self.settle_band, self.min_excursion = ss_fraction, settle_band, min_excursion
        self.n = 0
        self.error: str | None = None
        self._t0 = self._x0 = self._r0 = 0.0
        self._t_ss = 0.0
        self._last: tuple[float, float, float] | None = None  # (t, e, u) of the newest sample
        self._gap = 0.0  # the newest sample's gap to the one before
        self._sq = self._span = self._energy = self._tv = 0.0
        self._tail_sum = self._tail_w = 0.0
        self._tail_max: float | None = None
        self._near: list[tuple[float, float, float]] = []  # (t, e, w) within 1e-9 s of the threshold
        self._excursion: float | None = None
        self._r_const = True
        self._over: float | None = None
        self._direction = 1.0
        self._outside: list[tuple[float, float]] = []  # (|e|, t of the next sample), |e| decreasing

    def add(self, t: float, x: float, r: float, u: float) -> None:
        """The next sample: time [s] (increasing), output, reference and command."""
        e = x - r
        if self.n == 0:
            self._t0, self._x0, self._r0 = t, x, r
            self._t_ss = t + (1.0 - self.ss_fraction) * (self.end_s - t)
            self._direction = 1.0 if r > x else -1.0
        else:
            assert self._last is not None  # set by the samples before
            lt, le, lu = self._last
            gap = t - lt
            if not gap > 0.0:
                self.error = "sample times must be strictly increasing"
            self._settle(le, lt, gap, t)
            self._tv += abs(u - lu)
            self._gap = gap
        self.n += 1
        self._excursion = _pymax(self._excursion, abs(r - self._x0))
        self._r_const = self._r_const and r == self._r0
        self._over = _pymax(self._over, (x - self._r0) * self._direction)
        band = self.settle_band * self._excursion
        while self._outside and self._outside[-1][0] <= band:
            self._outside.pop()
        self._last = (t, e, u)

    def _settle(self, e: float, t: float, w: float, t_next: float) -> None:
        """Account a sample whose weight (the gap to the next one) is now known."""
        self._sq += e * e * w
        self._span += w
        assert self._last is not None and self._excursion is not None  # set by the sample settled here
        lu = self._last[2]
        self._energy += lu * lu * w
        self._tail(t, e, w)
        a = abs(e)
        if a > self.settle_band * self._excursion:  # False for NaN
            while self._outside and self._outside[-1][0] <= a:
                self._outside.pop()
            self._outside.append((a, t_next))

    def _tail(self, t: float, e: float, w: float) -> None:
        if abs(t - self._t_ss) <= 1e-9 * max(1.0, abs(self.end_s)):
            self._near.append((t, e, w))
        if t >= self._t_ss:
            self._tail_sum += e * w
            self._tail_w += w
            self._tail_max = _pymax(self._tail_max, abs(e))

    def result(self, rotor_energy_j: float | None = None) -> metrics.Metrics:
        """The metrics so far, as if the newest sample were the last. Raises MetricsError."""
        if self.n < 2:
            raise metrics.MetricsError(f"need at least 2 samples, got {self.n}")
        if self.error:
            raise metrics.MetricsError(self.error)
        assert self._last is not None  # n >= 2
        lt, le, lu = self._last
        w = self.end_s - lt if self.end_s > lt else self._gap
        sq, span, energy = self._sq + le * le * w, self._span + w, self._energy + lu * lu * w
        rms = math.sqrt(sq / span)
        t_ss = self._t0 + (1.0 - self.ss_fraction) * (lt + w - self._t0)
        tail_sum, tail_w, tail_max = self._tail_sum, self._tail_w, self._tail_max
        # The threshold was taken as t0 + 0.8 (end_s - t0); compute's is exactly that unless the last
        # sample is in the window's first half (then end_s - t_last may round): correct the samples
        # at the threshold whose side differs.
        for t, e, wk in self._near:
            if (t >= t_ss) != (t >= self._t_ss):
                sign = 1.0 if t >= t_ss else -1.0
                tail_sum += sign * e * wk
                tail_w += sign * wk
                if sign > 0:
                    tail_max = _pymax(tail_max, abs(e))
        if lt >= t_ss:
            tail_sum += le * w
            tail_w += w
            tail_max = _pymax(tail_max, abs(le))
        if tail_max is None:  # no sample in the last 20 %: the last one stands for it
            tail_sum, tail_w, tail_max = le * w, w, abs(le)
        excursion, over = self._excursion, self._over
        assert excursion is not None and over is not None  # both set by the first sample
        settling: float | None = None
        overshoot: float | None = None
        if excursion >= self.min_excursion:
            band = self.settle_band * excursion
            if abs(le) > band:
                settling = None
            else:
                outside = [o for o in self._outside if o[0] > band]
                settling = outside[-1][1] - self._t0 if outside else 0.0
            if self._r_const:
                overshoot = max(0.0, over) / excursion
        return metrics.Metrics(rms, tail_sum / tail_w, tail_max, energy, self._tv, settling, overshoot,
                               rotor_energy_j)


@dataclass(frozen=True)
class Sample:
    """One control step of a trace: mission time [s], outputs and references per channel, U1..U4, the
    plant's cumulative rotor energy [J] (None: unknown), and the step's seq and t_boot_ms."""

    t: float
    x: dict[str, float]
    r: dict[str, float]
    u: tuple[float, float, float, float]
    rotor_energy_j: float | None
    seq: int = 0
    t_boot_ms: int = 0


class TraceWindow:
    """``Trace.metrics(start_s, end_s)`` of a run's samples, fed in time order, in bounded memory.

    Keeps the sample before the window (it stands for the stretch up to the first
    one inside, as in ``Trace.metrics``), the window's first and last samples, the
    first one at or after its end, and a :class:`ChannelStream` per metric channel.
    """

    def __init__(self, start_s: float, end_s: float) -> None:
        self.start_s, self.end_s = start_s, end_s
        self.before: Sample | None = None
        self.first: Sample | None = None
        self.last: Sample | None = None
        self.after: Sample | None = None
        self.count = 0
        """Samples inside the window."""
        self.max_gap_s: float | None = None
        self.lead = False
        self._channels = {c: ChannelStream(end_s) for c in METRIC_CHANNELS}

    def add(self, s: Sample) -> str:
        """Take the run's next sample; returns where it fell: ``before``, ``in``, ``after`` or ``past``."""
        if self.after is not None:
            return "past"
        if s.t < self.start_s - _EPS_S:
            self.before = s
            return "before"
        if s.t >= self.end_s - _EPS_S:
            self.after = s
            return "after"
        if self.first is None:
            self.first = s
            self.lead = self.before is not None and s.t > self.start_s + _EPS_S
            if self.before is not None and self.lead:
                self._feed(self.before, self.start_s)
        else:
            assert self.last is not None  # set with self.first
            gap = s.t - self.last.t
            self.max_gap_s = _pymax(self.max_gap_s, gap)
        self._feed(s, s.t)
        self.last = s
        self.count += 1
        return "in"

    def _feed(self, s: Sample, t: float) -> None:
        for c, ch in self._channels.items():
            ch.add(t, s.x[c], s.r[c], s.u[_U_INDEX[c]])

    def metrics(self, rotor_energy_end_j: float | None = None) -> dict[str, metrics.Metrics]:
        """The window's metrics so far (see ``Trace.metrics``); raises MetricsError."""
        if self.count + self.lead < 2:
            raise metrics.MetricsError(f"window [{self.start_s}, {self.end_s}) s holds {self.count} samples")
        e_end = self.after.rotor_energy_j if self.after is not None else rotor_energy_end_j
        e_start = self.first.rotor_energy_j if self.first is not None else None
        rotor = None if (e_end is None or e_start is None) else e_end - e_start
        return {c: ch.result(rotor) for c, ch in self._channels.items()}
