"""What every telemetry subscriber admits: schema, finite ranges, one publisher per key, rising seq.

``mission analyze``, ``mission record`` and ``mission dashboard`` hand every Zenoh
sample to one :class:`Intake` before they use it. A sample is *admitted* when all of
these hold, else it is *refused* and counted under the first reason that applies:

==========================  =========================================================
``too_large``               payload over :data:`MAX_PAYLOAD_BYTES`
``unknown_key``             not ``uav/<sysid>/<topic>`` with a documented topic
                            (:data:`mavwire.schema.TOPICS`) and sysid 0..255
``malformed_json``          not UTF-8 JSON, or nested deeper than :data:`MAX_DEPTH`
``not_object``              JSON, but not an object
``schema``                  a field of the key's schema (README's key table,
                            :mod:`mavwire.schema`)
                            missing or of the wrong type
``out_of_range``            a number not finite (``NaN``/``Infinity`` tokens) or
                            outside its range: counters (``seq``, ``t_boot_ms``, ...)
                            integers in 0..2^53 (``t_boot_ms`` 0..2^32-1, MAVLink's
                            ``uint32``), ``warmup_s``/``duration_s`` in
                            0..:data:`MAX_DURATION_S`, ``control_rate_hz`` in
                            (0, :data:`MAX_RATE_HZ`], ``t_mission_s`` within
                            +-:data:`MAX_TIME_S`, any other number within
                            +-:data:`MAX_ABS_VALUE`
``foreign_publisher``       another publisher than the one that owns the key's
                            component (below)
``seq_not_increasing``      a live sample whose ``seq`` is not above the last admitted
                            live one of its key
==========================  =========================================================

``null`` stays allowed where the schema allows it (a non-finite value on the wire).

One publisher per component: the first admitted sample on any key of
``uav/<sysid>/<component>/...`` (``companion``, ``plant``, ``analysis``) makes its
publisher the owner of that component for the subscriber's lifetime. The publisher
is the Zenoh id (zid) in the sample's ``source_info``, which this stack's publishers
attach to every sample (Zenoh sends none by default); the companion's event-history
replies, which Zenoh gives no ``source_info``, carry the zid as their attachment. A
sample with neither counts as from an anonymous publisher (one identity). The first
publisher wins: a subscriber that starts before the vehicle's companion and hears a
forger first refuses the companion (and says so in its counts). The zid is declared
by the sender, so this stops mistakes and casual forgery, not an attacker who copies
the companion's zid: for that, Zenoh's mTLS and access control (README, "Securing
Zenoh") keep other processes from publishing at all.

Events from the history (a get on the event key) may arrive after later live ones:
they are admitted once each (a repeat counts as a duplicate, not a refusal) without
the rising-seq test.
"""

from __future__ import annotations

import json
import logging
import math
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import orjson

from mavwire import schema

log = logging.getLogger(__name__)

MAX_PAYLOAD_BYTES = 1 << 20
"""Largest payload admitted [bytes] (a step sample is about 1.5 kB)."""
MAX_DEPTH = 6
"""Deepest nesting of arrays and objects admitted (step samples nest 3 deep)."""
MAX_SYSID = 255
MAX_COUNTER = 1 << 53
"""Largest ``seq``-like integer (exact in every JSON reader)."""
MAX_T_BOOT_MS = (1 << 32) - 1
MAX_DURATION_S = 1e6
"""Longest ``warmup_s`` / ``duration_s`` admitted [s] (11.6 days)."""
MAX_TIME_S = 1e7
"""Largest ``|t_mission_s|`` admitted [s]."""
MAX_RATE_HZ = 1e5
MAX_ABS_VALUE = 1e9
"""Largest magnitude of any other number (m, m/s, rad, N, J, us, ...): far beyond any value of a
flight, far enough from float overflow that sums, squares and plots of it stay finite."""

REASONS = ("too_large", "unknown_key", "malformed_json", "not_object", "schema", "out_of_range",
           "foreign_publisher", "seq_not_increasing")
"""Refusal reasons, in the order they are tested."""

COUNTERS = frozenset(("seq", "last_step_seq", "steps", "ticks", "time_boot_ms", "type_mask"))
"""Integer fields checked as counters (0..MAX_COUNTER), wherever they occur."""


class Refused(ValueError):
    """A sample is not admitted; ``reason`` is one of :data:`REASONS`."""

    def __init__(self, reason: str, why: str) -> None:
        super().__init__(why)
        self.reason = reason


def _is_int(v: Any) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _is_num(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


_NAMED_RANGES = COUNTERS | {"t_boot_ms", "warmup_s", "duration_s", "control_rate_hz", "t_mission_s"}
"""Names whose numbers have a range of their own; any other number is within +-MAX_ABS_VALUE."""


def _check_numbers(v: Any, name: str, depth: int = 0) -> None:
    """Every number under ``v`` finite and within its range (see the module docstring)."""
    if depth > MAX_DEPTH:
        raise Refused("malformed_json", f"nested deeper than {MAX_DEPTH}")
    # The common case first, in the loops: a float of no named range within +-MAX_ABS_VALUE
    # (a NaN or an infinity fails the comparison and takes the full check).
    if isinstance(v, dict):
        leaf_ok = depth + 1 <= MAX_DEPTH
        for k, item in v.items():
            if not (leaf_ok and type(item) is float and -MAX_ABS_VALUE <= item <= MAX_ABS_VALUE
                    and k not in _NAMED_RANGES):
                _check_numbers(item, k, depth + 1)
    elif isinstance(v, list):
        fast = depth + 1 <= MAX_DEPTH and name not in _NAMED_RANGES
        for item in v:
            if not (fast and type(item) is float and -MAX_ABS_VALUE <= item <= MAX_ABS_VALUE):
                _check_numbers(item, name, depth + 1)
    elif isinstance(v, bool) or v is None or isinstance(v, str):
        return
    elif isinstance(v, float) and not math.isfinite(v):
        raise Refused("out_of_range", f"{name} is not finite")
    elif name in COUNTERS:
        if not _is_int(v) or not 0 <= v <= MAX_COUNTER:
            raise Refused("out_of_range", f"{name} must be an integer in 0..{MAX_COUNTER}, got {v!r}")
    elif name == "t_boot_ms":
        if not _is_int(v) or not 0 <= v <= MAX_T_BOOT_MS:
            raise Refused("out_of_range", f"t_boot_ms must be an integer in 0..{MAX_T_BOOT_MS}, got {v!r}")
    elif name in ("warmup_s", "duration_s"):
        if not 0.0 <= v <= MAX_DURATION_S:
            raise Refused("out_of_range", f"{name} must be in 0..{MAX_DURATION_S:g} s, got {v!r}")
    elif name == "control_rate_hz":
        if not 0.0 < v <= MAX_RATE_HZ:
            raise Refused("out_of_range", f"control_rate_hz must be in (0, {MAX_RATE_HZ:g}], got {v!r}")
    elif name == "t_mission_s":
        if not abs(v) <= MAX_TIME_S:
            raise Refused("out_of_range", f"t_mission_s must be within +-{MAX_TIME_S:g} s, got {v!r}")
    elif not abs(v) <= MAX_ABS_VALUE:
        raise Refused("out_of_range", f"{name} must be within +-{MAX_ABS_VALUE:g}, got {v!r}")


# -- schemas ---------------------------------------------------------------------------
_ABSENT = object()
"""What a missing field reads as (the validators run on every sample: one lookup per field)."""


def _need(obj: dict[str, Any], name: str) -> Any:
    v = obj.get(name, _ABSENT)
    if v is _ABSENT:
        raise Refused("schema", f"missing {name}")
    return v


def _int_field(obj: dict[str, Any], name: str, required: bool = True, nullable: bool = False) -> None:
    v = obj.get(name, _ABSENT)
    if v is _ABSENT:
        if required:
            raise Refused("schema", f"missing {name}")
        return
    if not (type(v) is int or _is_int(v) or (nullable and v is None)):
        raise Refused("schema", f"{name} must be an integer")


def _num_field(obj: dict[str, Any], name: str, required: bool = True, nullable: bool = True) -> None:
    v = obj.get(name, _ABSENT)
    if v is _ABSENT:
        if required:
            raise Refused("schema", f"missing {name}")
        return
    if not (type(v) is float or _is_num(v) or (nullable and v is None)):
        raise Refused("schema", f"{name} must be a number" + (" or null" if nullable else ""))


def _str_field(obj: dict[str, Any], name: str, required: bool = True) -> None:
    v = obj.get(name, _ABSENT)
    if v is _ABSENT:
        if required:
            raise Refused("schema", f"missing {name}")
        return
    if not isinstance(v, str):
        raise Refused("schema", f"{name} must be a string")


def _numbers_obj(obj: dict[str, Any], name: str, fields: tuple[str, ...], required: bool = True) -> None:
    v = obj.get(name, _ABSENT)
    if v is _ABSENT:
        if required:
            raise Refused("schema", f"missing {name}")
        return
    if not isinstance(v, dict):
        raise Refused("schema", f"{name} must be an object")
    for f in fields:
        x = v.get(f, _ABSENT)
        if type(x) is float:
            continue
        if x is _ABSENT:
            raise Refused("schema", f"missing {name}.{f}")
        if not (_is_num(x) or x is None):
            raise Refused("schema", f"{f} must be a number or null")


def _vector(obj: dict[str, Any], name: str, n: int, required: bool = True) -> None:
    v = obj.get(name, _ABSENT)
    if v is _ABSENT:
        if required:
            raise Refused("schema", f"missing {name}")
        return
    if isinstance(v, list) and len(v) == n:
        for x in v:
            if not (type(x) is float or _is_num(x) or x is None):
                break
        else:
            return
    raise Refused("schema", f"{name} must be a list of {n} numbers or nulls")


_CHANNELS = ("z", "roll", "pitch", "yaw")


def _step(obj: dict[str, Any]) -> None:
    _int_field(obj, "seq")
    _int_field(obj, "t_boot_ms")
    _num_field(obj, "t_mission_s", required=False)
    _str_field(obj, "phase", required=False)
    _numbers_obj(obj, "state", schema.STATE_FIELDS)
    ref = _need(obj, "ref")
    if not isinstance(ref, dict):
        raise Refused("schema", "ref must be an object")
    for c in _CHANNELS:
        _vector(ref, c, 3)
    _vector(obj, "u", 4)
    channels = obj.get("channels")
    if channels is not None:
        if not isinstance(channels, dict) or not all(isinstance(v, dict) for v in channels.values()):
            raise Refused("schema", "channels must be an object of objects")
        for c, v in channels.items():
            for f, x in v.items():
                if not (_is_num(x) or x is None):
                    raise Refused("schema", f"channels.{c}.{f} must be a number or null")
    sp = obj.get("setpoint")
    if sp is not None:
        if not isinstance(sp, dict):
            raise Refused("schema", "setpoint must be an object or null")
        _int_field(sp, "time_boot_ms", required=False)
        _int_field(sp, "type_mask", required=False)
        _num_field(sp, "thrust", required=False)
        _vector(sp, "rates_frd_rad_s", 3, required=False)
    timing = obj.get("timing")
    if timing is not None:
        if not isinstance(timing, dict):
            raise Refused("schema", "timing must be an object")
        _num_field(timing, "dt_s", required=False)
        _num_field(timing, "latency_us", required=False)
    rep = obj.get("replaced")
    if rep is not None and not isinstance(rep, (str, bool)):
        raise Refused("schema", "replaced must be a string, a boolean or null")


def _event(obj: dict[str, Any]) -> None:
    _int_field(obj, "seq")
    _int_field(obj, "t_boot_ms")
    _str_field(obj, "kind")
    _str_field(obj, "detail", required=False)
    _int_field(obj, "last_step_seq", required=False, nullable=True)
    for name in ("scenario", "controller", "liftoff_by"):
        _str_field(obj, name, required=False)
    if obj["kind"] == "mission_start":
        _num_field(obj, "warmup_s", nullable=False)
        _num_field(obj, "duration_s", nullable=False)
        _num_field(obj, "control_rate_hz", required=False, nullable=False)
    _num_field(obj, "liftoff_s", required=False)
    _int_field(obj, "steps", required=False)
    _int_field(obj, "ticks", required=False)
    _num_field(obj, "replaced_share", required=False)
    rep = obj.get("replaced")
    if rep is not None and not (isinstance(rep, dict) and all(_is_int(v) for v in rep.values())):
        raise Refused("schema", "replaced must be an object of integer counts")


def _truth(obj: dict[str, Any]) -> None:
    _int_field(obj, "seq")
    _int_field(obj, "t_boot_ms")
    _vector(obj, "position_m", 3)
    _vector(obj, "euler_rad", 3)
    _num_field(obj, "rotor_energy_j")
    for name, n in (("velocity_m_s", 3), ("rates_rad_s", 3), ("rotors_rad_s", 4), ("wind", 6)):
        _vector(obj, name, n, required=False)
    if "armed" in obj and not isinstance(obj["armed"], bool):
        raise Refused("schema", "armed must be a boolean")
    _str_field(obj, "mode", required=False)


def _metrics(obj: dict[str, Any]) -> None:
    _int_field(obj, "sysid")
    if not isinstance(_need(obj, "final"), bool):
        raise Refused("schema", "final must be a boolean")


VALIDATORS: dict[str, Callable[[dict[str, Any]], None]] = {
    "companion/step": _step, "companion/event": _event, "plant/truth": _truth, "analysis/metrics": _metrics}
"""Schema check per topic (of :data:`mavwire.schema.TOPIC_SCHEMAS`); raises :class:`Refused`."""


def parse_key(key: str) -> tuple[int, str] | None:
    """``(sysid, topic)`` of a documented key with sysid 0..255, else None."""
    parsed = schema.parse_key(key)
    if parsed is None or parsed[0] > MAX_SYSID or key.split("/")[1] != str(parsed[0]):
        return None
    return parsed


def _loads_exactly(payload: bytes) -> Any:
    """The JSON value of ``payload`` by the standard library's reader (the reference)."""
    try:
        return json.loads(payload)
    except (ValueError, UnicodeDecodeError, RecursionError) as exc:
        raise Refused("malformed_json", f"not JSON: {str(exc)[:80]}") from None


def _check(topic: str, obj: Any) -> None:
    if not isinstance(obj, dict):
        raise Refused("not_object", f"a JSON {type(obj).__name__}, not an object")
    VALIDATORS[topic](obj)
    _check_numbers(obj, "")


def decode(key: str, payload: bytes) -> tuple[int, str, dict[str, Any]]:
    """``(sysid, topic, value)`` of one sample if its key, JSON, schema and ranges are valid.

    Raises :class:`Refused`. Publisher and seq are :class:`Intake`'s business.
    """
    if len(payload) > MAX_PAYLOAD_BYTES:
        raise Refused("too_large", f"payload of {len(payload)} bytes (limit {MAX_PAYLOAD_BYTES})")
    parsed = parse_key(key)
    if parsed is None:
        raise Refused("unknown_key", f"not a telemetry key: {key[:120]!r}")
    # orjson reads (about 5x faster than the standard library, paid for every sample by every
    # subscriber). Where the two readers differ, the sample is refused on orjson's reading: it
    # refuses NaN and Infinity tokens, lone surrogates and a byte order mark, and reads an
    # integer beyond 64 bits as a float beyond MAX_ABS_VALUE. A refused sample is read again by
    # the standard library and checked again, so that what is admitted and why a sample is
    # refused do not depend on the reader.
    try:
        obj = orjson.loads(payload)
        _check(parsed[1], obj)
    except (orjson.JSONDecodeError, Refused):
        obj = _loads_exactly(payload)
        _check(parsed[1], obj)
    return parsed[0], parsed[1], obj


@dataclass(frozen=True)
class Admitted:
    """A sample that passed :meth:`Intake.admit`."""

    key: str
    sysid: int
    topic: str
    value: dict[str, Any]
    source: str | None
    """The publisher's zid (None: anonymous)."""


class Intake:
    """One subscriber's gate (see the module docstring): admits samples, counts what it refuses.

    Not thread-safe: call :meth:`admit` from one thread (the stream's worker).
    """

    def __init__(self, role: str) -> None:
        self.role = role
        self.refused: Counter[str] = Counter({r: 0 for r in REASONS})
        """Refused samples by reason."""
        self.duplicates: Counter[str] = Counter()
        """Events received more than once (live and from the history), by topic."""
        self.admitted = 0
        self._owner: dict[tuple[int, str], str | None] = {}
        self._last_seq: dict[str, int] = {}
        self._events_seen: dict[str, set[int]] = {}

    def refuse(self, reason: str, why: str, key: str) -> None:
        """Count one refusal (the first ten of each reason are logged)."""
        self.refused[reason] += 1
        if self.refused[reason] <= 10:
            log.warning("%s refused a sample on %.120s (%s): %s", self.role, key, reason, why)

    def admit(self, key: str, payload: bytes, source: str | None = None, history: bool = False) -> Admitted | None:
        """The sample, validated, or None (refused and counted, or a duplicate event)."""
        try:
            sysid, topic, obj = decode(key, payload)
        except Refused as exc:
            self.refuse(exc.reason, str(exc), key)
            return None
        component = topic.split("/")[0]
        owner_key = (sysid, component)
        if owner_key not in self._owner:
            self._owner[owner_key] = source
            log.info("%s: uav/%d/%s/** published by %s", self.role, sysid, component, source or "an anonymous publisher")
        elif self._owner[owner_key] != source:
            self.refuse("foreign_publisher", f"from {source or 'an anonymous publisher'}, the key's publisher is "
                        f"{self._owner[owner_key] or 'anonymous'}", key)
            return None
        seq = obj.get("seq")
        if seq is not None:
            seen = self._events_seen.setdefault(key, set()) if topic == "companion/event" else None
            if seen is not None and seq in seen:
                self.duplicates[topic] += 1
                return None
            last = self._last_seq.get(key)
            if not history:
                if last is not None and seq <= last:
                    self.refuse("seq_not_increasing", f"seq {seq} after {last}", key)
                    return None
                self._last_seq[key] = seq
            if seen is not None:
                seen.add(seq)
        self.admitted += 1
        return Admitted(key, sysid, topic, obj, source)

    def counts(self) -> dict[str, int]:
        """Refusals by reason (every reason, zeros included)."""
        return {r: self.refused[r] for r in REASONS}
