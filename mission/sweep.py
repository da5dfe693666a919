"""Monte Carlo sweeps: many draws of a scenario's vehicle, wind and timing, every controller on each.

Pure (no I/O, no processes): distributions, the names a sweep can vary, per-draw
seeds, the scenario of one draw, success criteria and the sweep document. The
runtime (batches, Dask, progress, files) is :mod:`mission.sweep_run`.

Distributions (text, in the scenario's ``[sweep.vary]`` or on ``--vary``)::

    uniform(a, b)        a < b
    normal(mu, sigma)    sigma >= 0
    loguniform(a, b)     0 < a < b; log of the value uniform
    choice(a, b, ...)    one of the values, equally likely

Names that can be varied (the namespace):

``mass_kg``, ``ixx_kg_m2``, ``iyy_kg_m2``, ``izz_kg_m2``, ``arm_length_m``, ``kf_n_s2``, ``km_n_m_s2``,
``motor_tau_s``, ... (every :class:`sitl_plant.airframe.QuadParams` field)
    the field's entry of ``[uncertainty]``: a fraction in (-1, 1), the true
    vehicle is nominal * (1 + fraction); the controller's belief stays nominal.
    (The ideal path applies U1..U4 directly: rotor constants change only how
    the wrench maps to rotor speeds there, ``motor_tau_s`` only on the sitl path.)
``wind.FIELD``
    FIELD (``amplitude``, ``frequency_hz``, ``phase_rad``, ``offset``, ``magnitude``,
    ``start_s``, ``duration_s``, ``rise_s``, ``sigma``, ``tau_s``) of every wind axis
    whose model has it (the paper preset is its two sine axes, z and roll,
    0.5 Hz); an error if none has it;
``wind.AXIS.FIELD``
    FIELD of one axis (``x``, ``y``, ``z``, ``roll``, ``pitch``, ``yaw``), which the
    scenario's ``[wind]`` must declare (gusts and turbulence are varied where the
    scenario declares them);
``timing.control_rate_hz``
    the control rate (the physics rate must stay a whole multiple of it);
``control.latency_s``
    time from a measurement to its command taking effect [s], whole physics
    steps, at most one control period (ideal path only).

Seeds: draw K of a sweep with seed S draws its parameters from
``SeedSequence(S, spawn_key=(K, 0))`` (in the sorted order of the names) and
flies with the scenario seed ``SeedSequence(S, spawn_key=(K, 1)).generate_state(1)[0]``
(turbulence), so any draw can be reflown alone (``mission run FILE --draw K --seed S``).

The ``[sweep]`` table::

    [sweep]
    draws = 1000                       # default 100
    seed = 7                           # default: the scenario's seed
    controllers = ["itsmc3", "smc"]    # default: every controller
    [sweep.vary]
    mass_kg = "uniform(-0.3, 0.3)"
    "wind.amplitude" = "uniform(0, 1.0)"
    [sweep.criteria]                   # upper bounds; METRIC is the primary channel's,
    ss_abs_max = 5e-3                  # CHANNEL.METRIC (z, roll) names one
    "z.overshoot" = 0.02

A draw succeeds for a controller when its flight ended with finite metrics on
both channels and every criterion holds (a metric that is None, e.g. a settling
time that never came, fails its criterion).
"""

from __future__ import annotations

import copy
import dataclasses
import math
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from companion.control.flight import CONTROLLER_NAMES
from mission.metrics import METRIC_NAMES, Metrics
from mission.scenario import Scenario, ScenarioError, from_mapping
from mission.trace import METRIC_CHANNELS
from sitl_plant.airframe import QuadParams
from sitl_plant.disturbance import AXES

DEFAULT_DRAWS = 100
VEHICLE_NAMES = tuple(f.name for f in dataclasses.fields(QuadParams))
WIND_FIELDS = ("amplitude", "frequency_hz", "phase_rad", "offset", "magnitude", "start_s", "duration_s", "rise_s",
               "sigma", "tau_s")
OTHER_NAMES = ("timing.control_rate_hz", "control.latency_s")
_KIND_FIELDS = {
    "constant": ("magnitude",),
    "sine": ("amplitude", "frequency_hz", "phase_rad", "offset"),
    "gust": ("magnitude", "start_s", "duration_s", "rise_s"),
    "turbulence": ("sigma", "tau_s"),
}
_SWEEP_KEYS = {"draws", "seed", "controllers", "vary", "criteria"}
_DIST_RE = re.compile(r"^\s*([a-z]+)\s*\((.*)\)\s*$")


class SweepError(ScenarioError):
    """A sweep specification is invalid; the message names the field."""


@dataclass(frozen=True)
class Distribution:
    """One of ``uniform``, ``normal``, ``loguniform``, ``choice`` with its arguments."""

    kind: str
    args: tuple[float, ...]

    def sample(self, rng: np.random.Generator) -> float:
        """One value drawn with ``rng``."""
        a = self.args
        if self.kind == "uniform":
            return float(rng.uniform(a[0], a[1]))
        if self.kind == "normal":
            return float(rng.normal(a[0], a[1]))
        if self.kind == "loguniform":
            return float(math.exp(rng.uniform(math.log(a[0]), math.log(a[1]))))
        return float(a[int(rng.integers(len(a)))])

    def __str__(self) -> str:
        return f"{self.kind}({', '.join(repr(v) for v in self.args)})"


def parse_distribution(text: object, where: str) -> Distribution:
    """Parse ``uniform(a, b)``, ``normal(mu, sigma)``, ``loguniform(a, b)`` or ``choice(a, ...)``;
    errors name ``where``."""
    if not isinstance(text, str):
        raise SweepError(f"{where}: a distribution must be a string such as 'uniform(-0.3, 0.3)', got {text!r}")
    m = _DIST_RE.match(text)
    if not m:
        raise SweepError(f"{where}: {text!r} is not a distribution (uniform(a, b), normal(mu, sigma), "
                         "loguniform(a, b) or choice(a, b, ...))")
    kind, inner = m.group(1), m.group(2)
    try:
        args = tuple(float(v) for v in inner.split(",")) if inner.strip() else ()
    except ValueError:
        raise SweepError(f"{where}: {text!r}: the arguments must be numbers") from None
    if any(not math.isfinite(v) for v in args):
        raise SweepError(f"{where}: {text!r}: the arguments must be finite")
    if kind in ("uniform", "normal", "loguniform"):
        if len(args) != 2:
            raise SweepError(f"{where}: {kind} takes 2 numbers, got {len(args)} in {text!r}")
        if kind == "uniform" and not args[0] < args[1]:
            raise SweepError(f"{where}: uniform(a, b) needs a < b, got {text!r}")
        if kind == "normal" and args[1] < 0.0:
            raise SweepError(f"{where}: normal(mu, sigma) needs sigma >= 0, got {text!r}")
        if kind == "loguniform" and not 0.0 < args[0] < args[1]:
            raise SweepError(f"{where}: loguniform(a, b) needs 0 < a < b, got {text!r}")
    elif kind == "choice":
        if not args:
            raise SweepError(f"{where}: choice needs at least one value, got {text!r}")
    else:
        raise SweepError(f"{where}: unknown distribution {kind!r} (known: uniform, normal, loguniform, choice)")
    return Distribution(kind, args)


def check_name(name: str, where: str) -> None:
    """Raise :class:`SweepError` unless ``name`` is in the namespace (see the module docstring)."""
    if name in VEHICLE_NAMES or name in OTHER_NAMES:
        return
    parts = name.split(".")
    if parts[0] == "wind" and len(parts) == 2 and parts[1] in WIND_FIELDS:
        return
    if parts[0] == "wind" and len(parts) == 3 and parts[1] in AXES and parts[2] in WIND_FIELDS:
        return
    raise SweepError(f"{where}: unknown name {name!r} (vary a vehicle field such as mass_kg "
                     f"({', '.join(VEHICLE_NAMES)}), wind.FIELD or wind.AXIS.FIELD (fields: {', '.join(WIND_FIELDS)}; "
                     f"axes: {', '.join(AXES)}), {' or '.join(OTHER_NAMES)})")


def parse_vary_option(text: str) -> tuple[str, Distribution]:
    """``NAME=DIST`` from the command line (``--vary mass_kg=uniform(-0.3,0.3)``)."""
    name, eq, dist = text.partition("=")
    name = name.strip()
    if not eq or not name:
        raise SweepError(f"--vary {text!r}: expected NAME=DIST, e.g. mass_kg=uniform(-0.3,0.3)")
    check_name(name, f"--vary {name}")
    return name, parse_distribution(dist, f"--vary {name}")


def _criterion_key(key: str, primary: str, where: str) -> str:
    channel, dot, metric = key.rpartition(".")
    if not dot:
        channel = primary
    if channel not in METRIC_CHANNELS or metric not in METRIC_NAMES:
        raise SweepError(f"{where}: unknown criterion {key!r} (METRIC or CHANNEL.METRIC; channels: "
                         f"{', '.join(METRIC_CHANNELS)}; metrics: {', '.join(METRIC_NAMES)})")
    return f"{channel}.{metric}"


def _bound(value: object, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise SweepError(f"{where} must be a finite number (an upper bound), got {value!r}")
    return float(value)


def parse_criterion_option(text: str, primary: str) -> tuple[str, float]:
    """``NAME=VALUE`` from the command line (``--criterion ss_abs_max=5e-3``)."""
    name, eq, value = text.partition("=")
    if not eq:
        raise SweepError(f"--criterion {text!r}: expected METRIC=BOUND or CHANNEL.METRIC=BOUND")
    key = _criterion_key(name.strip(), primary, f"--criterion {name.strip()}")
    try:
        return key, _bound(float(value), f"--criterion {name.strip()}")
    except ValueError:
        raise SweepError(f"--criterion {name.strip()} must be a number, got {value!r}") from None


@dataclass(frozen=True)
class SweepSpec:
    """What a sweep draws and how it judges: validated, CLI options merged over the file."""

    draws: int
    seed: int
    controllers: tuple[str, ...]
    vary: dict[str, Distribution] = field(default_factory=dict)
    criteria: dict[str, float] = field(default_factory=dict)
    """``CHANNEL.METRIC`` -> upper bound."""


def spec_from(scenario: Scenario, draws: int | None = None, seed: int | None = None,
              controllers: Sequence[str] | None = None, vary: Sequence[tuple[str, Distribution]] = (),
              criteria: Sequence[tuple[str, float]] = ()) -> SweepSpec:
    """The sweep of ``scenario``'s ``[sweep]`` table with the given options over it (errors name the field)."""
    where = f"{scenario.source}: sweep"
    table = dict(scenario.sweep_spec)
    unknown = set(table) - _SWEEP_KEYS
    if unknown:
        raise SweepError(f"{where}: unknown key(s) {', '.join(sorted(unknown))} (known: {', '.join(sorted(_SWEEP_KEYS))})")
    n = table.get("draws", DEFAULT_DRAWS) if draws is None else draws
    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        raise SweepError(f"{where}.draws (or --draws) must be an integer >= 1, got {n!r}")
    s = table.get("seed", scenario.seed) if seed is None else seed
    if isinstance(s, bool) or not isinstance(s, int) or s < 0:
        raise SweepError(f"{where}.seed (or --seed) must be a non-negative integer, got {s!r}")
    names = list(controllers) if controllers else table.get("controllers", list(CONTROLLER_NAMES))
    if not isinstance(names, list) or not names or any(c not in CONTROLLER_NAMES for c in names):
        raise SweepError(f"{where}.controllers (or --controller) must name controllers among "
                         f"{', '.join(CONTROLLER_NAMES)}, got {names!r}")
    out_vary: dict[str, Distribution] = {}
    vt = table.get("vary", {})
    if not isinstance(vt, Mapping):
        raise SweepError(f"{where}.vary must be a table of NAME = \"DIST\"")
    for name, text in _flatten(vt).items():
        check_name(name, f"{where}.vary.{name}")
        out_vary[name] = parse_distribution(text, f"{where}.vary.{name}")
    out_vary.update(dict(vary))
    ct = table.get("criteria", {})
    if not isinstance(ct, Mapping):
        raise SweepError(f"{where}.criteria must be a table of METRIC = BOUND")
    out_crit: dict[str, float] = {}
    for key, value in _flatten(ct).items():
        out_crit[_criterion_key(key, scenario.primary_channel, f"{where}.criteria.{key}")] = \
            _bound(value, f"{where}.criteria.{key}")
    out_crit.update(dict(criteria))
    return SweepSpec(int(n), int(s), tuple(dict.fromkeys(names)), dict(sorted(out_vary.items())),
                     dict(sorted(out_crit.items())))


def _flatten(table: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """Dotted keys of nested tables (TOML ``[sweep.vary.wind]`` or ``"wind.amplitude" = ...``)."""
    out: dict[str, Any] = {}
    for k, v in table.items():
        if isinstance(v, Mapping):
            out.update(_flatten(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


# ----------------------------------------------------------------------------- draws
def parameter_seed_sequence(seed: int, index: int) -> np.random.SeedSequence:
    """The seed sequence draw ``index`` of a sweep seeded ``seed`` draws its parameters from."""
    return np.random.SeedSequence(seed, spawn_key=(index, 0))


def flight_seed(seed: int, index: int) -> int:
    """The scenario seed (turbulence) draw ``index`` flies with."""
    return int(np.random.SeedSequence(seed, spawn_key=(index, 1)).generate_state(1)[0])


def draw_parameters(spec: SweepSpec, index: int) -> dict[str, float]:
    """The values of draw ``index``: one per varied name, drawn in sorted name order."""
    if not isinstance(index, int) or index < 0:
        raise SweepError(f"draw index must be a non-negative integer, got {index!r}")
    rng = np.random.default_rng(parameter_seed_sequence(spec.seed, index))
    return {name: spec.vary[name].sample(rng) for name in sorted(spec.vary)}


def _explicit_wind(spec: Mapping[str, Any]) -> dict[str, Any]:
    """A [wind] table with the paper preset written out as its two sine axes."""
    spec = copy.deepcopy(dict(spec))
    if "preset" in spec:
        amp = float(spec.get("amplitude", 0.5))
        sine = {"kind": "sine", "amplitude": amp, "frequency_hz": 0.5}
        return {"z": dict(sine), "roll": dict(sine)}
    return spec


def draw_document(scenario: Scenario, params: Mapping[str, float], seed: int) -> tuple[dict[str, Any], float]:
    """The scenario document of a draw with values ``params`` and flight seed ``seed``, and its latency [s]."""
    doc = copy.deepcopy(scenario.doc)
    doc.pop("sweep", None)
    doc["seed"] = seed
    latency = 0.0
    unc = dict(doc.get("uncertainty", {}))
    wind = _explicit_wind(doc.get("wind", {}))
    for name, value in params.items():
        if name in VEHICLE_NAMES:
            unc[name] = value
        elif name == "timing.control_rate_hz":
            doc["timing"] = {**doc.get("timing", {}), "control_rate_hz": value}
        elif name == "control.latency_s":
            latency = value
        else:
            parts = name.split(".")
            fld = parts[-1]
            axes = [parts[1]] if len(parts) == 3 else [a for a in wind if fld in _KIND_FIELDS.get(wind[a].get("kind"), ())]
            for axis in axes:
                model = wind.get(axis)
                if not isinstance(model, dict) or fld not in _KIND_FIELDS.get(model.get("kind", ""), ()):
                    raise SweepError(f"{scenario.source}: cannot vary {name}: the [wind] has no {axis} axis with "
                                     f"{fld}")
                model[fld] = value
            if not axes:
                raise SweepError(f"{scenario.source}: cannot vary {name}: no axis of the [wind] has {fld}")
    if unc:
        doc["uncertainty"] = unc
    if "wind" in doc or wind:
        doc["wind"] = wind
    return doc, latency


def draw_scenario(scenario: Scenario, spec: SweepSpec, index: int) -> tuple[Scenario, dict[str, float], float]:
    """Draw ``index`` of ``spec`` on ``scenario``: its scenario, parameter values and latency [s]."""
    params = draw_parameters(spec, index)
    doc, latency = draw_document(scenario, params, flight_seed(spec.seed, index))
    try:
        drawn = from_mapping(doc, source=f"{scenario.source} (draw {index})")
    except ScenarioError as exc:
        raise SweepError(f"draw {index} with {params}: {exc}") from None
    return drawn, params, latency


# ----------------------------------------------------------------------------- judging
def clean(v: float | None) -> float | None:
    """A metric value for JSON: None for None and non-finite values."""
    return None if v is None or not math.isfinite(v) else float(v)


def judge(metrics: Mapping[str, Mapping[str, float | None]], criteria: Mapping[str, float]) -> list[str]:
    """The criteria a flight's metrics (as :func:`metrics_document` gives them) fail (empty: success);
    ``finite`` when a channel diverged."""
    failed = []
    if any(metrics[ch]["rms"] is None for ch in METRIC_CHANNELS):
        failed.append("finite")
    for key, bound in criteria.items():
        ch, metric = key.split(".")
        v = metrics[ch][metric]
        if v is None or v > bound:
            failed.append(key)
    return failed


def metrics_document(metrics: Mapping[str, Metrics]) -> dict[str, dict[str, float | None]]:
    return {ch: {k: clean(v) for k, v in metrics[ch]._asdict().items()} for ch in METRIC_CHANNELS}


def _median(values: list[float]) -> float | None:
    return float(np.median(values)) if values else None


def sweep_document(scenario: Scenario, spec: SweepSpec, path: str, profile: str | None,
                   draws: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """The sweep.json document; ``draws`` sorted by index, each with ``controllers`` filled in."""
    summary: dict[str, Any] = {}
    primary = scenario.primary_channel
    for c in spec.controllers:
        ok = sum(1 for d in draws if d["controllers"][c]["success"])
        med = {}
        for metric in ("ss_abs_max", "rms", "settling_time_s", "control_tv", "energy"):
            vals = [d["controllers"][c]["metrics"][primary][metric] for d in draws]
            med[metric] = _median([v for v in vals if v is not None])
        summary[c] = {"successes": ok, "success_rate": ok / len(draws) if draws else None,
                      f"median_{primary}": med}
    return {
        "scenario": scenario.name,
        "primary_channel": primary,
        "path": path,
        "plant_profile": profile,
        "seed": spec.seed,
        "draws": spec.draws,
        "controllers": list(spec.controllers),
        "vary": {k: str(v) for k, v in spec.vary.items()},
        "criteria": dict(spec.criteria),
        "summary": summary,
        "results": list(draws),
    }
