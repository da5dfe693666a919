"""Disturbance models: accelerations applied to the vehicle, per axis.

Axes are world x, y, z [m/s^2] and body roll, pitch, yaw [rad/s^2]. The paper's wind
is ``d(t) = 0.5 sin(pi t)`` on the altitude and roll axes (:func:`paper_wind`).

Every model is a pure function of time except :class:`Turbulence`, a first-order
Gauss-Markov process (the one-pole shaping filter of the Dryden model) that draws
from a seeded ``numpy.random.Generator`` and is held constant over a physics step,
so a step's RK4 stages see one value and a run is reproducible from its seed.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np

AXES = ("x", "y", "z", "roll", "pitch", "yaw")


class DisturbanceError(ValueError):
    """A disturbance specification is malformed."""


class AxisModel(Protocol):
    def value(self, t_s: float) -> float:
        """Acceleration at simulated time ``t_s``."""
        ...

    def advance(self, t_s: float, h_s: float) -> None:
        """Move internal state (if any) from ``t_s`` to ``t_s + h_s``."""
        ...


@dataclass(frozen=True)
class Constant:
    """A constant acceleration ``magnitude``."""

    magnitude: float

    def value(self, t_s: float) -> float:
        return self.magnitude

    def advance(self, t_s: float, h_s: float) -> None:
        return None


@dataclass(frozen=True)
class Sine:
    """``amplitude * sin(2 pi frequency_hz t + phase_rad) + offset``."""

    amplitude: float
    frequency_hz: float
    phase_rad: float = 0.0
    offset: float = 0.0

    def value(self, t_s: float) -> float:
        return self.amplitude * math.sin(2.0 * math.pi * self.frequency_hz * t_s + self.phase_rad) + self.offset

    def advance(self, t_s: float, h_s: float) -> None:
        return None


@dataclass(frozen=True)
class StepGust:
    """A gust of ``magnitude`` from ``start_s`` lasting ``duration_s``.

    With ``rise_s`` > 0 it ramps up and down with the (1 - cos) shape of the
    discrete-gust model over ``rise_s`` seconds at each end.
    """

    magnitude: float
    start_s: float
    duration_s: float
    rise_s: float = 0.0

    def __post_init__(self) -> None:
        if self.duration_s <= 0.0:
            raise DisturbanceError(f"gust duration_s must be > 0, got {self.duration_s}")
        if not 0.0 <= 2.0 * self.rise_s <= self.duration_s:
            raise DisturbanceError(f"gust rise_s must be in [0, duration_s/2], got {self.rise_s}")

    def value(self, t_s: float) -> float:
        tau = t_s - self.start_s
        if tau < 0.0 or tau >= self.duration_s:
            return 0.0
        edge = min(tau, self.duration_s - tau)
        if self.rise_s > 0.0 and edge < self.rise_s:
            return 0.5 * self.magnitude * (1.0 - math.cos(math.pi * edge / self.rise_s))
        return self.magnitude

    def advance(self, t_s: float, h_s: float) -> None:
        return None


class Turbulence:
    """Stationary first-order Gauss-Markov turbulence, std ``sigma``, correlation ``tau_s``.

    Exact discretisation: ``x' = a x + sigma sqrt(1 - a^2) n`` with
    ``a = exp(-h / tau_s)`` and ``n ~ N(0, 1)`` from ``rng``.
    """

    def __init__(self, sigma: float, tau_s: float, rng: np.random.Generator) -> None:
        if sigma < 0.0 or not math.isfinite(sigma):
            raise DisturbanceError(f"turbulence sigma must be >= 0, got {sigma}")
        if tau_s <= 0.0 or not math.isfinite(tau_s):
            raise DisturbanceError(f"turbulence tau_s must be > 0, got {tau_s}")
        self.sigma = sigma
        self.tau_s = tau_s
        self._rng = rng
        self._x = sigma * float(rng.standard_normal())

    def value(self, t_s: float) -> float:
        return self._x

    def advance(self, t_s: float, h_s: float) -> None:
        a = math.exp(-h_s / self.tau_s)
        self._x = a * self._x + self.sigma * math.sqrt(1.0 - a * a) * float(self._rng.standard_normal())


class Sum:
    """Several axis models on one axis, added (in their order)."""

    def __init__(self, models: Sequence[AxisModel]) -> None:
        self.models = list(models)

    def value(self, t_s: float) -> float:
        return sum(m.value(t_s) for m in self.models)

    def advance(self, t_s: float, h_s: float) -> None:
        for m in self.models:
            m.advance(t_s, h_s)


TERM_CONSTANT, TERM_SINE, TERM_GUST = 0, 1, 2
"""Kinds of the rows of :meth:`Wind.terms`."""


class Wind:
    """Per-axis disturbance accelerations (missing axes are zero)."""

    def __init__(self, axes: Mapping[str, AxisModel] | None = None) -> None:
        axes = dict(axes or {})
        unknown = set(axes) - set(AXES)
        if unknown:
            raise DisturbanceError(f"unknown wind axis {', '.join(sorted(unknown))} (axes: {', '.join(AXES)})")
        self.axes = axes
        self._active = [(AXES.index(name), model) for name, model in axes.items()]

    @property
    def is_calm(self) -> bool:
        return not self._active

    def accel(self, t_s: float) -> tuple[float, float, float, float, float, float]:
        """The six disturbance accelerations at ``t_s``."""
        out = [0.0] * 6
        for i, model in self._active:
            out[i] = model.value(t_s)
        return (out[0], out[1], out[2], out[3], out[4], out[5])

    def advance(self, t_s: float, h_s: float) -> None:
        for _, model in self._active:
            model.advance(t_s, h_s)

    def terms(self) -> np.ndarray | None:
        """The wind as rows ``(axis, models on the axis, kind, p1, p2, p3, p4)`` for a compiled
        evaluation (:func:`sitl_plant.kernel.wind_samples`), axis by axis in :attr:`axes`'
        order and, on an axis of a :class:`Sum`, in the sum's order. Kinds: ``TERM_CONSTANT``
        (magnitude), ``TERM_SINE`` (amplitude, frequency [Hz], phase [rad], offset),
        ``TERM_GUST`` (magnitude, start [s], duration [s], rise [s]). None when a model is not a
        pure function of time (:class:`Turbulence`, which draws as it advances) or not one of these."""
        rows: list[tuple[float, ...]] = []
        for axis, model in self._active:
            models = model.models if isinstance(model, Sum) else [model]
            for m in models:
                if type(m) is Constant:
                    rows.append((axis, len(models), TERM_CONSTANT, m.magnitude, 0.0, 0.0, 0.0))
                elif type(m) is Sine:
                    rows.append((axis, len(models), TERM_SINE, m.amplitude, m.frequency_hz, m.phase_rad, m.offset))
                elif type(m) is StepGust:
                    rows.append((axis, len(models), TERM_GUST, m.magnitude, m.start_s, m.duration_s, m.rise_s))
                else:
                    return None
        return np.array(rows, dtype=float).reshape(len(rows), 7)


def paper_wind(amplitude: float = 0.5) -> Wind:
    """The paper's wind: ``amplitude * sin(pi t)`` on altitude (m/s^2) and roll (rad/s^2)."""
    s = Sine(amplitude=amplitude, frequency_hz=0.5)
    return Wind({"z": s, "roll": s})


def axis_model_from_mapping(spec: Mapping[str, object], rng: np.random.Generator, where: str) -> AxisModel:
    """Build one axis model from a mapping such as ``{"kind": "sine", "amplitude": 0.5, ...}``.

    ``where`` names the place the mapping came from, for error messages.
    """
    kinds = {
        "constant": (Constant, {"magnitude"}, set()),
        "sine": (Sine, {"amplitude", "frequency_hz"}, {"phase_rad", "offset"}),
        "gust": (StepGust, {"magnitude", "start_s", "duration_s"}, {"rise_s"}),
        "turbulence": (Turbulence, {"sigma", "tau_s"}, set()),
    }
    kind = spec.get("kind")
    if kind not in kinds:
        raise DisturbanceError(f"{where}.kind must be one of {', '.join(kinds)}, got {kind!r}")
    cls, required, optional = kinds[kind]
    fields = {k: v for k, v in spec.items() if k != "kind"}
    missing = required - set(fields)
    if missing:
        raise DisturbanceError(f"{where}: {kind} needs {', '.join(sorted(missing))}")
    extra = set(fields) - required - optional
    if extra:
        raise DisturbanceError(f"{where}: unknown field(s) {', '.join(sorted(extra))} for {kind}")
    values: dict[str, float] = {}
    for k, v in fields.items():
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise DisturbanceError(f"{where}.{k} must be a finite number, got {v!r}")
        values[k] = float(v)
    if cls is Turbulence:
        return Turbulence(rng=rng, **values)
    return cls(**values)


def wind_from_mapping(spec: Mapping[str, object], rng: np.random.Generator, where: str = "wind") -> Wind:
    """Build a :class:`Wind` from ``{"preset": "paper"}`` or ``{axis: {"kind": ..., ...}}``.

    The preset takes an optional ``amplitude`` (default 0.5); ``{}`` is calm.
    """
    spec = dict(spec)
    if "preset" in spec:
        preset = spec.pop("preset")
        if preset != "paper":
            raise DisturbanceError(f"{where}.preset must be 'paper', got {preset!r}")
        amplitude = spec.pop("amplitude", 0.5)
        if spec:
            raise DisturbanceError(f"{where}: preset takes only 'amplitude', also got {', '.join(sorted(spec))}")
        if isinstance(amplitude, bool) or not isinstance(amplitude, (int, float)):
            raise DisturbanceError(f"{where}.amplitude must be a number, got {amplitude!r}")
        return paper_wind(float(amplitude))
    axes: dict[str, AxisModel] = {}
    for axis, sub in spec.items():
        if axis not in AXES:
            raise DisturbanceError(f"{where}: unknown axis {axis!r} (axes: {', '.join(AXES)})")
        if not isinstance(sub, Mapping):
            raise DisturbanceError(f"{where}.{axis} must be a table with a 'kind'")
        axes[axis] = axis_model_from_mapping(sub, rng, f"{where}.{axis}")
    return Wind(axes)


def parse_wind_spec(text: str, rng: np.random.Generator) -> Wind:
    """Parse a command-line wind spec.

    ``paper`` or ``paper:AMPLITUDE`` for the paper's wind; otherwise a comma list of
    ``AXIS=KIND:ARG:ARG...`` with the arguments in the order of the model's fields:
    ``constant:MAG``, ``sine:AMP:FREQ_HZ[:PHASE_RAD[:OFFSET]]``,
    ``gust:MAG:START_S:DURATION_S[:RISE_S]``, ``turbulence:SIGMA:TAU_S``.
    ``none`` is calm. Example: ``z=sine:0.5:0.5,roll=turbulence:0.1:0.3``.
    """
    text = text.strip()
    if text in ("", "none", "calm"):
        return Wind()
    head, _, arg = text.partition(":")
    if head == "paper":
        try:
            return paper_wind(float(arg) if arg else 0.5)
        except ValueError:
            raise DisturbanceError(f"wind 'paper:AMPLITUDE' needs a number, got {arg!r}") from None
    order = {
        "constant": ["magnitude"],
        "sine": ["amplitude", "frequency_hz", "phase_rad", "offset"],
        "gust": ["magnitude", "start_s", "duration_s", "rise_s"],
        "turbulence": ["sigma", "tau_s"],
    }
    spec: dict[str, object] = {}
    for item in text.split(","):
        axis, eq, rest = item.partition("=")
        if not eq:
            raise DisturbanceError(f"wind item {item!r} must look like AXIS=KIND:ARGS")
        kind, *args = rest.split(":")
        names = order.get(kind)
        if names is None:
            raise DisturbanceError(f"wind item {item!r}: kind must be one of {', '.join(order)}")
        if len(args) > len(names):
            raise DisturbanceError(f"wind item {item!r}: {kind} takes at most {len(names)} numbers")
        try:
            sub: dict[str, object] = {"kind": kind, **{n: float(a) for n, a in zip(names, args)}}
        except ValueError:
            raise DisturbanceError(f"wind item {item!r}: arguments must be numbers") from None
        spec[axis.strip()] = sub
    return wind_from_mapping(spec, rng, where="--wind")
