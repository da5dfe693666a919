"""Reference trajectories per channel, built from scenario segments.

A channel's reference is a list of segments in mission time, each starting at
``at_s`` and lasting until the next one starts:

* ``step``  {at_s, value}: jump to ``value`` and stay;
* ``hold``  {at_s}: keep the value the reference had at ``at_s``;
* ``ramp``  {at_s, value, duration_s}: go linearly to ``value`` in ``duration_s``, then stay;
* ``sine``  {at_s, amplitude, frequency_hz, phase_rad = 0, offset = value at at_s}:
  ``offset + amplitude sin(2 pi frequency_hz (t - at_s) + phase_rad)``.

Each evaluation returns the value and its first two time derivatives (a step has
zero derivatives; its jump is the controller's business). Units are the channel's:
m for ``z``, rad for ``roll``, ``pitch``, ``yaw``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

from companion.control.common import Reference


class ReferenceError(ValueError):
    """A reference segment is malformed; the message names where."""


@dataclass(frozen=True)
class Segment:
    kind: str
    at_s: float
    value: float = 0.0
    duration_s: float = 0.0
    amplitude: float = 0.0
    frequency_hz: float = 0.0
    phase_rad: float = 0.0
    offset: float | None = None


_FIELDS = {
    "step": ({"value"}, set()),
    "hold": (set(), set()),
    "ramp": ({"value", "duration_s"}, set()),
    "sine": ({"amplitude", "frequency_hz"}, {"phase_rad", "offset"}),
}


class ChannelReference:
    """Piecewise reference of one channel; ``initial`` is its value before any segment."""

    def __init__(self, segments: Sequence[Segment], initial: float = 0.0) -> None:
        self.segments = sorted(segments, key=lambda s: s.at_s)
        self.initial = initial
        # Value each segment starts from (the previous one's value at its start).
        self._start_values: list[float] = []
        prev = initial
        for i, seg in enumerate(self.segments):
            if i:
                prev = self._eval(i - 1, seg.at_s).x
            self._start_values.append(prev)

    def _eval(self, i: int, t: float) -> Reference:
        seg = self.segments[i]
        x0 = self._start_values[i]
        tau = t - seg.at_s
        if seg.kind == "step":
            return Reference(seg.value)
        if seg.kind == "hold":
            return Reference(x0)
        if seg.kind == "ramp":
            if tau >= seg.duration_s:
                return Reference(seg.value)
            slope = (seg.value - x0) / seg.duration_s
            return Reference(x0 + slope * tau, slope)
        w = 2.0 * math.pi * seg.frequency_hz
        off = x0 if seg.offset is None else seg.offset
        arg = w * tau + seg.phase_rad
        a = seg.amplitude
        return Reference(off + a * math.sin(arg), a * w * math.cos(arg), -a * w * w * math.sin(arg))

    def start_value(self, i: int) -> float:
        """The value segment ``i`` starts from (the previous segment's at its start)."""
        return self._start_values[i]

    def at(self, t_s: float) -> Reference:
        """The reference at mission time ``t_s``."""
        i = len(self.segments) - 1
        while i >= 0 and self.segments[i].at_s > t_s:
            i -= 1
        if i < 0:
            return Reference(self.initial)
        return self._eval(i, t_s)


def segments_from_list(items: object, where: str) -> list[Segment]:
    """Validate a list of segment tables, naming ``where`` (e.g. ``reference.z``) in errors."""
    if not isinstance(items, list) or not items:
        raise ReferenceError(f"{where}: expected a non-empty list of segments")
    out = []
    for n, item in enumerate(items):
        here = f"{where}[{n}]"
        if not isinstance(item, Mapping):
            raise ReferenceError(f"{here}: a segment must be a table with a 'kind'")
        kind = item.get("kind")
        if kind not in _FIELDS:
            raise ReferenceError(f"{here}.kind must be one of {', '.join(_FIELDS)}, got {kind!r}")
        required, optional = _FIELDS[kind]
        fields = {k: v for k, v in item.items() if k != "kind"}
        fields.setdefault("at_s", 0.0)
        missing = required - set(fields)
        if missing:
            raise ReferenceError(f"{here}: {kind} needs {', '.join(sorted(missing))}")
        extra = set(fields) - required - optional - {"at_s"}
        if extra:
            raise ReferenceError(f"{here}: unknown field(s) {', '.join(sorted(extra))} for {kind}")
        for k, v in fields.items():
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ReferenceError(f"{here}.{k} must be a finite number, got {v!r}")
        if fields["at_s"] < 0.0:
            raise ReferenceError(f"{here}.at_s must be >= 0, got {fields['at_s']}")
        if kind == "ramp" and fields["duration_s"] <= 0.0:
            raise ReferenceError(f"{here}.duration_s must be > 0, got {fields['duration_s']}")
        if kind == "sine" and fields["frequency_hz"] <= 0.0:
            raise ReferenceError(f"{here}.frequency_hz must be > 0, got {fields['frequency_hz']}")
        out.append(Segment(kind=kind, **{k: float(v) for k, v in fields.items()}))
    starts = [s.at_s for s in out]
    if len(set(starts)) != len(starts):
        raise ReferenceError(f"{where}: two segments start at the same at_s")
    return out
