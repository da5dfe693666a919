"""``mission tune``: gains for a declared uncertainty set, searched on the in-process path.

The uncertainty set (:class:`UncertaintySet`) is drawn at random, ``draws`` times, from
a seeded generator: the true mass and each inertia scaled by ``1 + f`` with ``f``
uniform in ``[-mass, mass]`` / ``[-inertia, inertia]``, and a sine wind on altitude and
roll with amplitude and frequency uniform in their ranges (the paper's wind is
amplitude 0.5 at 0.5 Hz). Every candidate is flown on every draw (the ideal path,
:func:`mission.inprocess.fly_ideal`), and judged on the scenario's primary channel:

* error: the ``quantile`` of the last-20 % max |e| over the draws (1 = the worst draw);
* chattering: the median control TV over the draws, as a fraction of conventional
  SMC's median on the same draws; a candidate above ``tv_budget`` is infeasible.

The search is a coordinate search over the logarithms of the tuned gains of the primary
channel (:data:`TUNED`), from the current gains, within a factor ``span`` of them: each
gain in turn is multiplied and divided by the step factor (2 at first); the first
change that improves the objective is kept, and when none does, the step factor is
square-rooted, until it is below 1.05 or ``max_evals`` candidates were flown. Feasible
beats infeasible; among infeasible candidates the smaller TV excess wins; among
feasible ones the smaller error. Gains the controller refuses are skipped. The result
is a local optimum, no more: what it claims is its measured error and TV on the draws.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import tomli_w

from companion import mission_file
from companion.control.common import GainError
from companion.control.flight import CONTROLLER_NAMES
from mission.inprocess import fly_ideal
from mission.scenario import SCENARIO_DIR, Scenario, ScenarioError, from_mapping

log = logging.getLogger(__name__)

TUNED: dict[str, tuple[str, ...]] = {
    "itsmc3": ("c2", "k1", "k2", "k3"),
    "itsmc3-paper": ("c2", "k1", "k2", "k3"),
    "smc": ("lam", "k"),
    "smc-bl": ("lam", "k", "boundary"),
    "pid": ("kp_outer", "kp", "ki", "kd"),
}
"""The gains searched per controller (the rest keep their values)."""

MIN_STEP_FACTOR = 1.05


class TuneError(ValueError):
    """Bad tuning input; the message names the option."""


@dataclass(frozen=True)
class UncertaintySet:
    """What the gains must hold under: relative vehicle errors and a sine wind (SI units)."""

    mass: float = 0.3
    """The true mass is the nominal times 1 + f, f uniform in [-mass, mass]."""
    inertia: float = 0.3
    """Each of I_xx, I_yy, I_zz likewise, independently."""
    wind_amplitude: tuple[float, float] = (0.0, 1.0)
    """Range of the sine wind's amplitude on altitude [m/s^2] and roll [rad/s^2]."""
    wind_frequency_hz: tuple[float, float] = (0.25, 1.0)

    def __post_init__(self) -> None:
        for name in ("mass", "inertia"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and 0.0 <= v < 1.0):
                raise TuneError(f"uncertainty {name} must be a fraction in [0, 1), got {v!r}")
        for name, lo_min in (("wind_amplitude", 0.0), ("wind_frequency_hz", 0.0)):
            lo, hi = getattr(self, name)
            if not (math.isfinite(lo) and math.isfinite(hi) and lo_min <= lo <= hi):
                raise TuneError(f"uncertainty {name} must be a range LO:HI with {lo_min:g} <= LO <= HI, got {lo}:{hi}")

    def draw(self, rng: np.random.Generator, n: int) -> list[dict[str, float]]:
        """``n`` draws, each ``{"mass", "ixx", "iyy", "izz", "amplitude", "frequency_hz"}``."""
        out = []
        for _ in range(n):
            m = rng.uniform(-self.mass, self.mass)
            ix, iy, iz = rng.uniform(-self.inertia, self.inertia, 3)
            a = rng.uniform(*self.wind_amplitude)
            f = rng.uniform(*self.wind_frequency_hz)
            out.append({"mass": float(m), "ixx": float(ix), "iyy": float(iy), "izz": float(iz),
                        "amplitude": float(a), "frequency_hz": float(f)})
        return out


@dataclass(frozen=True)
class Evaluation:
    gains: dict[str, float]
    error: float
    """The quantile of the last-20 % max |e| over the draws (channel units)."""
    tv_ratio: float
    """Median control TV over the draws / SMC's median on the same draws."""

    def key(self, tv_budget: float) -> tuple[int, float]:
        excess = self.tv_ratio - tv_budget
        return (1, excess) if excess > 0.0 else (0, self.error)


@dataclass(frozen=True)
class TuneResult:
    controller: str
    channel: str
    start: Evaluation
    best: Evaluation
    evaluations: int
    smc_tv_median: float
    history: list[Evaluation]

    def snippet(self) -> str:
        """The best gains as a scenario-file table ``[controller.gains.<name>.<channel>]``."""
        return tomli_w.dumps({"controller": {"gains": {self.controller: {self.channel: self.best.gains}}}})


def read_document(name_or_path: str) -> tuple[dict[str, Any], str]:
    """A scenario file's parsed document and its source (a bundled name or a path)."""
    candidate = SCENARIO_DIR / f"{name_or_path}.toml"
    path = candidate if candidate.is_file() else Path(name_or_path)
    if not path.is_file():
        raise ScenarioError(f"{name_or_path}: no such scenario file or bundled scenario")
    try:
        return dict(mission_file.read_toml(path, "scenario file")), str(path)
    except mission_file.MissionFileError as exc:
        raise ScenarioError(str(exc)) from None


def drawn_scenario(doc: Mapping[str, Any], source: str, draw: Mapping[str, float],
                   controller: str, channel: str, gains: Mapping[str, float]) -> Scenario:
    """``doc`` with the vehicle errors and wind of ``draw`` and ``gains`` on ``channel``."""
    d = {k: v for k, v in doc.items()}
    unc = dict(d.get("uncertainty", {}))
    unc.update({"mass_kg": draw["mass"], "ixx_kg_m2": draw["ixx"], "iyy_kg_m2": draw["iyy"],
                "izz_kg_m2": draw["izz"]})
    d["uncertainty"] = {k: v for k, v in unc.items() if v != 0.0}
    a, f = draw["amplitude"], draw["frequency_hz"]
    d["wind"] = {ax: {"kind": "sine", "amplitude": a, "frequency_hz": f} for ax in ("z", "roll")} if a > 0.0 else {}
    ctl = dict(d.get("controller", {}))
    all_gains = {k: dict(v) for k, v in dict(ctl.get("gains", {})).items()}
    per_channel = {k: dict(v) for k, v in all_gains.get(controller, {}).items()}
    per_channel[channel] = {**per_channel.get(channel, {}), **gains}
    all_gains[controller] = per_channel
    ctl["gains"] = all_gains
    d["controller"] = ctl
    return from_mapping(d, source)


def _fly_all(doc: Mapping[str, Any], source: str, draws: list[dict[str, float]], controller: str, channel: str,
             gains: Mapping[str, float]) -> tuple[list[float], list[float]]:
    errors, tvs = [], []
    for draw in draws:
        s = drawn_scenario(doc, source, draw, controller, channel, gains)
        m = fly_ideal(s, controller).metrics_estimate[channel]
        errors.append(m.ss_abs_max)
        tvs.append(m.control_tv)
    return errors, tvs


def tune(
    doc: Mapping[str, Any],
    source: str,
    controller: str = "itsmc3",
    draws: int = 20,
    quantile: float = 1.0,
    tv_budget: float = 0.05,
    seed: int = 0,
    uncertainty: UncertaintySet = UncertaintySet(),
    max_evals: int = 60,
    span: float = 4.0,
    progress: Callable[[str], None] | None = None,
) -> TuneResult:
    """Search the primary channel's :data:`TUNED` gains of ``controller`` (module docstring)."""
    if controller not in TUNED:
        raise TuneError(f"--controller must be one of {', '.join(CONTROLLER_NAMES)}, got {controller!r}")
    if isinstance(draws, bool) or not isinstance(draws, int) or draws < 1:
        raise TuneError(f"--draws must be an integer >= 1, got {draws!r}")
    if not 0.0 < quantile <= 1.0:
        raise TuneError(f"--quantile must be in (0, 1], got {quantile!r}")
    if not (math.isfinite(tv_budget) and tv_budget > 0.0):
        raise TuneError(f"--tv-budget must be a number > 0 (a fraction of SMC's TV), got {tv_budget!r}")
    if max_evals < 1:
        raise TuneError(f"max_evals must be >= 1, got {max_evals!r}")
    if not span > 1.0:
        raise TuneError(f"span must be > 1, got {span!r}")
    say = progress or (lambda text: None)
    base = from_mapping(doc, source)
    channel = base.primary_channel
    current = dataclasses.asdict(getattr(base.gains(controller), channel))
    names = TUNED[controller]
    start_vals = {n: float(current[n]) for n in names}
    if any(v <= 0.0 for v in start_vals.values()):
        names = tuple(n for n in names if start_vals[n] > 0.0)  # a gain at 0 (a boundary layer off) stays off
        start_vals = {n: start_vals[n] for n in names}
    sample = uncertainty.draw(np.random.default_rng(seed), draws)
    _, smc_tvs = _fly_all(doc, source, sample, "smc", channel, {})
    smc_tv = float(np.median(smc_tvs))
    if smc_tv <= 0.0:
        raise TuneError("SMC's control TV on the draws is 0: no chattering budget can be formed")

    history: list[Evaluation] = []

    def evaluate(vals: dict[str, float]) -> Evaluation | None:
        try:
            errors, tvs = _fly_all(doc, source, sample, controller, channel, vals)
        except (GainError, ScenarioError):
            return None
        ev = Evaluation(dict(vals), float(np.quantile(errors, quantile, method="higher")),
                        float(np.median(tvs)) / smc_tv)
        history.append(ev)
        say(f"[{len(history)}] {', '.join(f'{k}={v:.4g}' for k, v in vals.items())}: error {ev.error:.3g}, "
            f"TV {100 * ev.tv_ratio:.2f} % of SMC's")
        return ev

    start = evaluate(start_vals)
    if start is None:
        raise TuneError(f"the scenario's own {controller} gains on {channel} are refused")
    best = start
    x0 = {n: math.log(v) for n, v in start_vals.items()}
    log_span = math.log(span)
    factor = 2.0
    while factor >= MIN_STEP_FACTOR and len(history) < max_evals:
        improved = False
        for n in names:
            for direction in (1.0, -1.0):
                if len(history) >= max_evals:
                    break
                x = math.log(best.gains[n]) + direction * math.log(factor)
                if abs(x - x0[n]) > log_span + 1e-12:
                    continue
                cand = evaluate({**best.gains, n: math.exp(x)})
                if cand is not None and cand.key(tv_budget) < best.key(tv_budget):
                    best, improved = cand, True
                    break
        if not improved:
            factor = math.sqrt(factor)
    return TuneResult(controller, channel, start, best, len(history), smc_tv, history)


def write(result: TuneResult, out_dir: Path) -> Path:
    """Write ``gains.toml`` (the snippet) and ``tune.json`` (every candidate) into ``out_dir``."""
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / "gains.toml"
    path.write_text(result.snippet(), encoding="utf-8")
    doc = {"controller": result.controller, "channel": result.channel, "smc_tv_median": result.smc_tv_median,
           "start": dataclasses.asdict(result.start), "best": dataclasses.asdict(result.best),
           "history": [dataclasses.asdict(e) for e in result.history]}
    (out_dir / "tune.json").write_text(json.dumps(doc, indent=1) + "\n", encoding="utf-8")
    return path


def parse_range(text: str, what: str) -> tuple[float, float]:
    """``LO:HI`` -> (lo, hi); errors name ``what``."""
    lo, sep, hi = text.partition(":")
    try:
        return (float(lo), float(hi)) if sep else (float(lo), float(lo))
    except ValueError:
        raise TuneError(f"{what} must be LO:HI, got {text!r}") from None
