"""Scenario files (TOML): what to fly, on which vehicle, in which wind.

A scenario file holds (all tables but ``reference`` optional)::

    name = "paper-z-step"              # letters, digits, '-', '_'
    description = "..."
    primary_channel = "z"              # the channel the paper's table reports
    seed = 1                           # seeds every random draw (turbulence)

    [timing]
    warmup_s = 0.0                     # flown but not measured (take-off, settling)
    duration_s = 10.0                  # the measured window that follows
    control_rate_hz = 250.0
    physics_rate_hz = 1000.0           # a whole multiple of the control rate

    [vehicle]                          # nominal plant parameters (sitl_plant.params.QuadParams fields)
    mass_kg = 0.65
    [uncertainty]                      # true plant = nominal * (1 + fraction), per field
    mass_kg = 0.1
    [model]                            # the controller's belief (companion VehicleModel fields);
                                       # defaults follow the nominal vehicle
    [wind]                             # {preset = "paper"} or per axis, see sitl_plant.disturbance
    preset = "paper"

    [controller]
    name = "itsmc3"                    # default when the runner is not told otherwise
    [controller.gains.itsmc3.z]        # per controller and channel gain overrides
    k2 = 4.0

    [reference]                        # per channel, see companion.references
    z = [{kind = "step", at_s = 0.0, value = 5.0}]

Mission time starts when the vehicle, armed on the ground, begins the flight.
Every error names the file and the field.
"""

from __future__ import annotations

import dataclasses
import math
import re
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from companion.control.common import GainError
from companion.control.flight import CHANNELS, CONTROLLER_NAMES, FlightGains, VehicleModel
from companion.references import ChannelReference, ReferenceError, segments_from_list
from sitl_plant.disturbance import DisturbanceError, Wind, wind_from_mapping
from sitl_plant.params import ParameterError, QuadParams

SCENARIO_DIR = Path(__file__).parent / "scenarios"
PAPER_SCENARIOS = ("paper-z-step", "paper-z-sine", "paper-roll-step", "paper-roll-sine")


class ScenarioError(ValueError):
    """A scenario file is unreadable or invalid; the message names the file and field."""


@dataclass(frozen=True)
class Timing:
    warmup_s: float = 0.0
    duration_s: float = 10.0
    control_rate_hz: float = 250.0
    physics_rate_hz: float = 1000.0

    @property
    def physics_per_control(self) -> int:
        return round(self.physics_rate_hz / self.control_rate_hz)

    @property
    def total_s(self) -> float:
        return self.warmup_s + self.duration_s


@dataclass(frozen=True)
class Scenario:
    """A validated scenario. Build with :func:`load` or :func:`from_mapping`."""

    name: str
    source: str
    description: str
    primary_channel: str
    seed: int
    timing: Timing
    vehicle: QuadParams
    uncertainty: dict[str, float]
    model: VehicleModel
    wind_spec: dict[str, Any]
    controller: str
    gain_overrides: dict[str, dict[str, dict[str, object]]]
    references: dict[str, ChannelReference] = field(repr=False)
    raw: dict[str, Any] = field(repr=False, compare=False)

    @property
    def true_vehicle(self) -> QuadParams:
        """The plant as flown: nominal parameters with the uncertainty applied."""
        return self.vehicle.with_uncertainty(self.uncertainty)

    def make_wind(self, rng: np.random.Generator) -> Wind:
        return wind_from_mapping(self.wind_spec, rng)

    def gains(self, controller: str | None = None) -> FlightGains:
        name = controller or self.controller
        return FlightGains.default(name, self.gain_overrides.get(name))


def model_from_params(p: QuadParams, overrides: Mapping[str, object] | None = None) -> VehicleModel:
    """The controller's belief matching nominal plant parameters ``p``.

    Envelope: thrust between 2.5 % and 90 % of the rotors' maximum; roll and pitch
    torque up to l k_f Omega_hover^2 (half the differential thrust available at
    hover), yaw torque up to 2 k_m Omega_hover^2.
    """
    t_max = p.max_thrust_n
    w_hover = p.hover_omega_rad_s**2
    values: dict[str, object] = dict(
        mass_kg=p.mass_kg,
        ixx_kg_m2=p.ixx_kg_m2,
        iyy_kg_m2=p.iyy_kg_m2,
        izz_kg_m2=p.izz_kg_m2,
        arm_length_m=p.arm_length_m,
        kf_n_s2=p.kf_n_s2,
        km_n_m_s2=p.km_n_m_s2,
        jr_kg_m2=p.jr_kg_m2,
        drag_z_n_s_m=p.drag_z_n_s_m,
        gravity_m_s2=p.gravity_m_s2,
        thrust_min_n=0.025 * t_max,
        thrust_max_n=0.9 * t_max,
        torque_max_roll_n_m=p.arm_length_m * p.kf_n_s2 * w_hover,
        torque_max_pitch_n_m=p.arm_length_m * p.kf_n_s2 * w_hover,
        torque_max_yaw_n_m=2.0 * p.km_n_m_s2 * w_hover,
    )
    values.update(overrides or {})
    return VehicleModel(**values)


def _table(doc: Mapping[str, Any], key: str, where: str) -> dict[str, Any]:
    value = doc.get(key, {})
    if not isinstance(value, Mapping):
        raise ScenarioError(f"{where}: [{key}] must be a table")
    return dict(value)


def _number(value: object, where: str, positive: bool = False, allow_zero: bool = True) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ScenarioError(f"{where} must be a finite number, got {value!r}")
    if positive and (value < 0.0 or (value == 0.0 and not allow_zero)):
        raise ScenarioError(f"{where} must be {'>= 0' if allow_zero else '> 0'}, got {value!r}")
    return float(value)


def from_mapping(doc: Mapping[str, Any], source: str = "<scenario>") -> Scenario:
    """Validate a parsed scenario document; ``source`` names it in errors."""
    where = source
    known = {"name", "description", "primary_channel", "seed", "timing", "vehicle", "uncertainty",
             "model", "wind", "controller", "reference"}
    unknown = set(doc) - known
    if unknown:
        raise ScenarioError(f"{where}: unknown key(s) {', '.join(sorted(unknown))}")
    name = doc.get("name")
    if not isinstance(name, str) or not re.fullmatch(r"[A-Za-z0-9_-]+", name):
        raise ScenarioError(f"{where}: name must be a string of letters, digits, '-' or '_', got {name!r}")
    description = doc.get("description", "")
    if not isinstance(description, str):
        raise ScenarioError(f"{where}: description must be a string")
    primary = doc.get("primary_channel", "z")
    if primary not in ("z", "roll"):
        raise ScenarioError(f"{where}: primary_channel must be 'z' or 'roll', got {primary!r}")
    seed = doc.get("seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ScenarioError(f"{where}: seed must be a non-negative integer, got {seed!r}")

    t = _table(doc, "timing", where)
    t_known = {f.name for f in dataclasses.fields(Timing)}
    if set(t) - t_known:
        raise ScenarioError(f"{where}: timing: unknown key(s) {', '.join(sorted(set(t) - t_known))}")
    timing = Timing(**{k: _number(v, f"{where}: timing.{k}", positive=True, allow_zero=(k == "warmup_s"))
                       for k, v in t.items()})
    ratio = timing.physics_rate_hz / timing.control_rate_hz
    if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
        raise ScenarioError(f"{where}: timing.physics_rate_hz must be a whole multiple of timing.control_rate_hz")
    if timing.physics_rate_hz < 100.0:
        raise ScenarioError(f"{where}: timing.physics_rate_hz must be >= 100 Hz")

    try:
        vehicle = QuadParams(**_table(doc, "vehicle", where))
    except TypeError as exc:
        raise ScenarioError(f"{where}: vehicle: {exc}") from None
    except ParameterError as exc:
        raise ScenarioError(f"{where}: vehicle.{exc}") from None
    uncertainty = _table(doc, "uncertainty", where)
    try:
        vehicle.with_uncertainty(uncertainty)
    except ParameterError as exc:
        raise ScenarioError(f"{where}: uncertainty: {exc}") from None
    try:
        model = model_from_params(vehicle, _table(doc, "model", where))
    except TypeError as exc:
        raise ScenarioError(f"{where}: model: {exc}") from None
    except GainError as exc:
        raise ScenarioError(f"{where}: model: {exc}") from None

    wind_spec = _table(doc, "wind", where)
    try:
        wind_from_mapping(wind_spec, np.random.default_rng(seed))
    except DisturbanceError as exc:
        raise ScenarioError(f"{where}: {exc}") from None

    c = _table(doc, "controller", where)
    if set(c) - {"name", "gains"}:
        raise ScenarioError(f"{where}: controller: unknown key(s) {', '.join(sorted(set(c) - {'name', 'gains'}))}")
    controller = c.get("name", "itsmc3")
    if controller not in CONTROLLER_NAMES:
        raise ScenarioError(f"{where}: controller.name must be one of {', '.join(CONTROLLER_NAMES)}, got {controller!r}")
    gains_doc = c.get("gains", {})
    if not isinstance(gains_doc, Mapping):
        raise ScenarioError(f"{where}: controller.gains must be a table")
    overrides: dict[str, dict[str, dict[str, object]]] = {}
    for cname, per_channel in gains_doc.items():
        if cname not in CONTROLLER_NAMES:
            raise ScenarioError(f"{where}: controller.gains.{cname}: unknown controller (known: {', '.join(CONTROLLER_NAMES)})")
        if not isinstance(per_channel, Mapping) or not all(isinstance(v, Mapping) for v in per_channel.values()):
            raise ScenarioError(f"{where}: controller.gains.{cname} must hold one table per channel")
        overrides[cname] = {ch: dict(v) for ch, v in per_channel.items()}
        try:
            FlightGains.default(cname, overrides[cname])
        except GainError as exc:
            raise ScenarioError(f"{where}: controller.gains.{cname}: {exc}") from None

    refs_doc = _table(doc, "reference", where)
    if "z" not in refs_doc:
        raise ScenarioError(f"{where}: reference.z is required")
    unknown_ch = set(refs_doc) - set(CHANNELS)
    if unknown_ch:
        raise ScenarioError(f"{where}: reference: unknown channel(s) {', '.join(sorted(unknown_ch))} (channels: {', '.join(CHANNELS)})")
    references: dict[str, ChannelReference] = {}
    for ch in CHANNELS:
        try:
            segs = segments_from_list(refs_doc[ch], f"reference.{ch}") if ch in refs_doc else []
        except ReferenceError as exc:
            raise ScenarioError(f"{where}: {exc}") from None
        references[ch] = ChannelReference(segs)

    return Scenario(
        name=name,
        source=source,
        description=description,
        primary_channel=primary,
        seed=seed,
        timing=timing,
        vehicle=vehicle,
        uncertainty={k: float(v) for k, v in uncertainty.items()},
        model=model,
        wind_spec=wind_spec,
        controller=controller,
        gain_overrides=overrides,
        references=references,
        raw=dict(doc),
    )


def load(path: str | Path) -> Scenario:
    """Read and validate a scenario file."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise ScenarioError(f"{path}: cannot read scenario file: {exc.strerror or exc}") from None
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{path}: not valid TOML: {exc}") from None
    return from_mapping(doc, source=str(path))


def bundled() -> list[Path]:
    """The scenario files shipped with the package, sorted by name."""
    return sorted(SCENARIO_DIR.glob("*.toml"))


def find(name_or_path: str) -> Scenario:
    """Load a bundled scenario by name, or any scenario file by path."""
    candidate = SCENARIO_DIR / f"{name_or_path}.toml"
    if candidate.is_file():
        return load(candidate)
    path = Path(name_or_path)
    if path.is_file():
        return load(path)
    names = ", ".join(p.stem for p in bundled())
    raise ScenarioError(f"{name_or_path}: no such scenario file or bundled scenario (bundled: {names})")
