"""Fault injection: link faults (loss, delay, jitter, reordering, duplication, outages)
and position-estimate faults (frozen, biased, noisy), on the simulated clock.

Pure logic (no sockets, no wall clock): the runtime passes datagrams and the simulated
time in. Every draw comes from a ``numpy.random.Generator`` seeded from the plant's
seed (or the fault's own ``seed``), one per fault, so a lockstep run repeats bit for bit.

Grammar of a fault (``sitl-plant --fault SPEC``, repeatable; docs/protocol.md, "Faults")::

    link=api|gcs|all|N[,dir=in|out|both][,loss=P][,dup=P][,reorder=P][,delay_ms=D][,jitter_ms=J]
        [,outage=START_S:DURATION_S][,seed=N]
    sensor=position[,mode=frozen|bias|noise][,start_s=S][,duration_s=S][,bias_m=X:Y:Z][,sigma_m=S][,seed=N]
    rotor=1|2|3|4,efficiency=E[,start_s=S]

Probabilities are in [0, 1]; delays in simulated milliseconds (a datagram is held until
the simulated clock reaches its due time); ``reorder`` holds a datagram until the next
one of its direction has gone (the two swap places); an outage drops everything in
its window of simulated time. Sensor faults act on the position estimate the plant
reports (LOCAL_POSITION_NED, GLOBAL_POSITION_INT, ODOMETRY, ALTITUDE, VFR_HUD): ``frozen``
repeats the last sample before ``start_s`` (with fresh timestamps), ``bias`` adds
``bias_m`` (NED) to the position, ``noise`` adds white noise of ``sigma_m`` per axis.
A rotor fault scales that rotor's thrust and drag torque by ``efficiency`` (in [0, 1])
from ``start_s`` on (rotor numbering: :mod:`sitl_plant.dynamics`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import numpy as np

from sitl_plant.estimator import PositionEstimate

FAULT_STREAM = 0xFA17
"""Seed word of the fault generators (their draws never shift the wind's or the estimator's)."""


class FaultError(ValueError):
    """A fault specification is malformed or out of range."""


@dataclass(frozen=True)
class LinkFault:
    """Faults of one link (``link``: 'api', 'gcs', 'all' or a link index) in direction ``dir``."""

    link: str
    dir: str = "both"
    loss: float = 0.0
    dup: float = 0.0
    reorder: float = 0.0
    delay_ms: float = 0.0
    jitter_ms: float = 0.0
    outage_s: tuple[float, float] | None = None
    """(start, duration) [s of simulated time]."""
    seed: int | None = None


@dataclass(frozen=True)
class SensorFault:
    """A fault of the position estimate from ``start_s`` for ``duration_s`` (inf: to the end)."""

    mode: str = "bias"
    start_s: float = 0.0
    duration_s: float = math.inf
    bias_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    sigma_m: float = 0.0
    seed: int | None = None

    def active(self, t_s: float) -> bool:
        return self.start_s <= t_s < self.start_s + self.duration_s


@dataclass(frozen=True)
class RotorFault:
    """Rotor ``rotor`` (1..4) gives ``efficiency`` of its nominal thrust and torque from ``start_s``."""

    rotor: int
    efficiency: float
    start_s: float = 0.0


_ROTOR_KEYS = {"efficiency", "start_s"}
_LINK_KEYS = {"dir", "loss", "dup", "reorder", "delay_ms", "jitter_ms", "outage", "seed"}
_SENSOR_KEYS = {"mode", "start_s", "duration_s", "bias_m", "sigma_m", "seed"}


def _number(spec: str, key: str, text: str, lo: float = 0.0, hi: float = math.inf) -> float:
    try:
        value = float(text)
    except ValueError:
        raise FaultError(f"fault {spec!r}: {key} needs a number, got {text!r}") from None
    if not (math.isfinite(value) or (hi == math.inf and value == math.inf)) or not lo <= value <= hi:
        raise FaultError(f"fault {spec!r}: {key} must be in [{lo:g}, {hi:g}], got {text}")
    return value


def _seed(spec: str, text: str) -> int:
    if not text.isdigit():
        raise FaultError(f"fault {spec!r}: seed needs a non-negative integer, got {text!r}")
    return int(text)


def parse_fault(spec: str) -> LinkFault | SensorFault | RotorFault:
    """One fault from its text (see the module docstring); raises :class:`FaultError` naming what is wrong."""
    items = [p.strip() for p in spec.split(",") if p.strip()]
    pairs = []
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not value:
            raise FaultError(f"fault {spec!r}: expected KEY=VALUE, got {item!r}")
        pairs.append((key.strip(), value.strip()))
    if not pairs or pairs[0][0] not in ("link", "sensor", "rotor"):
        raise FaultError(f"fault {spec!r}: must start with link=api|gcs|all|N, sensor=position or rotor=1..4")
    head, target = pairs[0]
    keys = {"link": _LINK_KEYS, "sensor": _SENSOR_KEYS, "rotor": _ROTOR_KEYS}[head]
    seen = set()
    for key, _ in pairs[1:]:
        if key not in keys:
            raise FaultError(f"fault {spec!r}: unknown key {key!r} for {head} faults (known: {', '.join(sorted(keys))})")
        if key in seen:
            raise FaultError(f"fault {spec!r}: {key} given twice")
        seen.add(key)
    kv = dict(pairs[1:])
    if head == "link":
        if target not in ("api", "gcs", "all") and not target.isdigit():
            raise FaultError(f"fault {spec!r}: link must be api, gcs, all or a link index, got {target!r}")
        direction = kv.get("dir", "both")
        if direction not in ("in", "out", "both"):
            raise FaultError(f"fault {spec!r}: dir must be in, out or both, got {direction!r}")
        outage = None
        if "outage" in kv:
            start, sep, dur = kv["outage"].partition(":")
            if not sep:
                raise FaultError(f"fault {spec!r}: outage must be START_S:DURATION_S, got {kv['outage']!r}")
            outage = (_number(spec, "outage start", start), _number(spec, "outage duration", dur))
        return LinkFault(
            link=target, dir=direction,
            loss=_number(spec, "loss", kv.get("loss", "0"), 0.0, 1.0),
            dup=_number(spec, "dup", kv.get("dup", "0"), 0.0, 1.0),
            reorder=_number(spec, "reorder", kv.get("reorder", "0"), 0.0, 1.0),
            delay_ms=_number(spec, "delay_ms", kv.get("delay_ms", "0"), 0.0, 60_000.0),
            jitter_ms=_number(spec, "jitter_ms", kv.get("jitter_ms", "0"), 0.0, 60_000.0),
            outage_s=outage, seed=_seed(spec, kv["seed"]) if "seed" in kv else None)
    if head == "rotor":
        if target not in ("1", "2", "3", "4"):
            raise FaultError(f"fault {spec!r}: rotor must be 1, 2, 3 or 4, got {target!r}")
        if "efficiency" not in kv:
            raise FaultError(f"fault {spec!r}: a rotor fault needs efficiency=E (0..1)")
        return RotorFault(int(target), _number(spec, "efficiency", kv["efficiency"], 0.0, 1.0),
                          _number(spec, "start_s", kv.get("start_s", "0")))
    if target != "position":
        raise FaultError(f"fault {spec!r}: the only sensor is position (the reported position estimate), "
                         f"got {target!r}")
    mode = kv.get("mode", "bias")
    if mode not in ("frozen", "bias", "noise"):
        raise FaultError(f"fault {spec!r}: mode must be frozen, bias or noise, got {mode!r}")
    bias = (0.0, 0.0, 0.0)
    if "bias_m" in kv:
        parts = kv["bias_m"].split(":")
        if len(parts) != 3:
            raise FaultError(f"fault {spec!r}: bias_m must be X:Y:Z (NED, m), got {kv['bias_m']!r}")
        bx, by, bz = (_number(spec, "bias_m", p, -1e4, 1e4) for p in parts)
        bias = (bx, by, bz)
    return SensorFault(
        mode=mode, start_s=_number(spec, "start_s", kv.get("start_s", "0")),
        duration_s=_number(spec, "duration_s", kv.get("duration_s", "inf")), bias_m=bias,
        sigma_m=_number(spec, "sigma_m", kv.get("sigma_m", "0"), 0.0, 1e4),
        seed=_seed(spec, kv["seed"]) if "seed" in kv else None)


def faults_of_link(faults: Sequence[LinkFault], index: int) -> list[LinkFault]:
    """The faults that apply to link ``index`` (0 is the API link, the others GCS links)."""
    names = {"all", str(index), "api" if index == 0 else "gcs"}
    return [f for f in faults if f.link in names]


def _rng(seed: int | None, plant_seed: int, *words: int) -> np.random.Generator:
    return np.random.default_rng((plant_seed if seed is None else seed, FAULT_STREAM, *words))


@dataclass
class _Direction:
    """One direction of a faulty link: held datagrams and the draws deciding their fate."""

    faults: list[LinkFault]
    rngs: list[np.random.Generator]
    held: list[tuple[float, int, bytes]] = field(default_factory=list)
    """(due time [ms], arrival order, datagram)."""
    swap: bytes | None = None
    order: int = 0
    dropped: int = 0
    duplicated: int = 0
    reordered: int = 0
    lost: list[bytes] = field(default_factory=list)
    """Datagrams dropped since the owner last cleared this (lockstep reads the answers among them)."""

    def offer(self, data: bytes, now_ms: float) -> None:
        copies = [data]
        due = now_ms
        for f, rng in zip(self.faults, self.rngs):
            # A fixed number of draws per fault and datagram, whatever the outcome, so one
            # fault's settings never shift another's draws.
            u_loss, u_dup, u_reorder, u_jitter = rng.random(4)
            if (f.outage_s is not None and f.outage_s[0] * 1e3 <= now_ms < (f.outage_s[0] + f.outage_s[1]) * 1e3) \
                    or u_loss < f.loss:
                self.dropped += 1
                self.lost.append(data)
                return
            if u_dup < f.dup:
                copies.append(data)
                self.duplicated += 1
            due += f.delay_ms + f.jitter_ms * u_jitter
            if u_reorder < f.reorder and self.swap is None:
                self.swap = data
                self.reordered += 1
                return
        for c in copies:
            self._hold(due, c)
        if self.swap is not None:
            self._hold(due, self.swap)
            self.swap = None

    def _hold(self, due: float, data: bytes) -> None:
        self.held.append((due, self.order, data))
        self.order += 1

    def release(self, now_ms: float) -> list[bytes]:
        """Datagrams due by ``now_ms``, in due order (ties: arrival order)."""
        if not self.held:
            return []
        ready = sorted(h for h in self.held if h[0] <= now_ms)
        if ready:
            self.held = [h for h in self.held if h[0] > now_ms]
        return [h[2] for h in ready]


class LinkFaults:
    """The faults of one link, both directions: datagrams go in with :meth:`inbound` /
    :meth:`outbound` and come out of the ``release_*`` methods when due."""

    def __init__(self, faults: Sequence[LinkFault], plant_seed: int, link_index: int) -> None:
        self._args = (plant_seed, link_index)

        def side(direction: str, word: int) -> _Direction:
            fs = [f for f in faults if f.dir in (direction, "both")]
            return _Direction(fs, [_rng(f.seed, plant_seed, link_index, word, i) for i, f in enumerate(fs)])

        self.inbound_side = side("in", 0)
        self.outbound_side = side("out", 1)
        self._fixed = len(self.outbound_side.faults)
        self._runtime_rng = _rng(None, plant_seed, link_index, 2)

    def restart(self) -> None:
        """Draw afresh from the seeds (lockstep engaging: what follows depends on the seed alone)."""
        seed, index = self._args
        for word, side in ((0, self.inbound_side), (1, self.outbound_side)):
            n = self._fixed if side is self.outbound_side else len(side.faults)
            side.rngs[:n] = [_rng(f.seed, seed, index, word, i) for i, f in enumerate(side.faults[:n])]
        self._runtime_rng = _rng(None, seed, index, 2)
        if len(self.outbound_side.rngs) > self._fixed:
            self.outbound_side.rngs[self._fixed] = self._runtime_rng

    def set_runtime(self, fault: LinkFault | None) -> None:
        """Replace the outgoing fault set at run time (SIM_FLT_* parameters); held datagrams stay held."""
        side = self.outbound_side
        del side.faults[self._fixed:], side.rngs[self._fixed:]
        if fault is not None:
            side.faults.append(fault)
            side.rngs.append(self._runtime_rng)

    def inbound(self, data: bytes, now_ms: float) -> list[bytes]:
        """A datagram received at ``now_ms``; returns what is due now."""
        self.inbound_side.offer(data, now_ms)
        return self.inbound_side.release(now_ms)

    def outbound(self, data: bytes, now_ms: float) -> list[bytes]:
        """A datagram to send at ``now_ms``; returns what is due to go now."""
        self.outbound_side.offer(data, now_ms)
        return self.outbound_side.release(now_ms)

    def release_inbound(self, now_ms: float) -> list[bytes]:
        return self.inbound_side.release(now_ms)

    def release_outbound(self, now_ms: float) -> list[bytes]:
        return self.outbound_side.release(now_ms)

    def counts(self) -> dict[str, int]:
        out = {}
        for name, d in (("in", self.inbound_side), ("out", self.outbound_side)):
            out.update({f"{name}_dropped": d.dropped, f"{name}_duplicated": d.duplicated,
                        f"{name}_reordered": d.reordered})
        return out


class SensorFaults:
    """Applies :class:`SensorFault` s to the position estimate samples, in order."""

    def __init__(self, faults: Sequence[SensorFault], plant_seed: int) -> None:
        self.faults = list(faults)
        self._rngs = [_rng(f.seed, plant_seed, 0x5E, i) for i, f in enumerate(self.faults)]
        self._last_good: PositionEstimate | None = None

    def apply(self, sample: PositionEstimate) -> PositionEstimate:
        t_s = sample.t_ms / 1000.0
        out = sample
        frozen = False
        for f, rng in zip(self.faults, self._rngs):
            if not f.active(t_s):
                continue
            if f.mode == "frozen" and self._last_good is not None:
                out = replace(self._last_good, t_ms=sample.t_ms)
                frozen = True
            elif f.mode == "bias":
                (x, y, z), (bx, by, bz) = out.position_m, f.bias_m
                out = replace(out, position_m=(x + bx, y + by, z + bz))
            elif f.mode == "noise":
                n = rng.normal(0.0, f.sigma_m, 3) if f.sigma_m > 0.0 else (0.0, 0.0, 0.0)
                x, y, z = out.position_m
                out = replace(out, position_m=(x + float(n[0]), y + float(n[1]), z + float(n[2])))
        if not frozen and not any(f.mode == "frozen" and f.active(t_s) for f in self.faults):
            self._last_good = sample
        return out
