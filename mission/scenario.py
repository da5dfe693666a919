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

    [vehicle]                          # nominal plant parameters (sitl_plant.airframe.QuadParams fields)
    mass_kg = 0.65
    [uncertainty]                      # true plant = nominal * (1 + fraction), per field
    mass_kg = 0.1
    [model]                            # the controller's belief (companion VehicleModel fields);
                                       # defaults follow the nominal vehicle
    [actuation]                        # torque_scale_n_m = [r, p, y]: the autopilot's
                                       # normalised torque 1 in N m; default from the vehicle
    [wind]                             # {preset = "paper"} or per axis, see sitl_plant.disturbance
    preset = "paper"

    [plant]                            # the full-stack (sitl) path only
    profile = "px4"                    # sitl-plant --profile: "px4" (PX4-like stream timing and
                                       # estimator, the default) or "ideal" (exact streams,
                                       # truth as the estimate)

    [sweep]                            # ``mission sweep`` only, see mission.sweep:
    draws = 100                        #   [sweep.vary] NAME = "uniform(-0.3, 0.3)", ...
                                       #   [sweep.criteria] ss_abs_max = 5e-3, ...
    [faults]                           # the full-stack path only: faults the plant injects,
    plant = ["link=api,dir=out,loss=0.1"]  # each in sitl-plant's --fault grammar (sitl_plant.faults)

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

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from companion import mission_file
from companion.control.flight import FlightGains, VehicleModel
from companion.mission_file import Mission, MissionFileError
from companion.references import ChannelReference
from mission.names import PAPER_SCENARIOS as PAPER_SCENARIOS  # re-exported: defined there for mission.cli's start
from mission.names import PLANT_PROFILES
from sitl_plant.airframe import ParameterError, QuadParams
from sitl_plant.allocation import torque_scale_n_m
from sitl_plant.disturbance import DisturbanceError, Wind, wind_from_mapping
from sitl_plant.faults import FaultError, LinkFault, SensorFault, parse_fault
from sitl_plant.vehicle import check_step

SCENARIO_DIR = Path(__file__).parent / "scenarios"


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
    """A validated scenario. Build with :func:`load` or :func:`from_mapping`.

    ``mission`` is the companion's part (controller, gains, model, references);
    ``companion_doc`` the document the companion flies: the scenario with the
    belief model and torque scale written out (derived from the nominal vehicle),
    so that the in-process and full-stack paths fly the same controller.
    """

    name: str
    source: str
    description: str
    primary_channel: str
    seed: int
    timing: Timing
    vehicle: QuadParams
    uncertainty: dict[str, float]
    wind_spec: dict[str, Any]
    mission: Mission = field(repr=False)
    companion_doc: dict[str, Any] = field(repr=False, compare=False)
    plant_profile: str = PLANT_PROFILES[0]
    """The realism profile the full-stack path flies (``sitl-plant --profile``)."""
    sweep_spec: dict[str, Any] = field(default_factory=dict, repr=False, compare=False)
    """The file's ``[sweep]`` table as written (validated by :mod:`mission.sweep`)."""
    doc: dict[str, Any] = field(default_factory=dict, repr=False, compare=False)
    """The document the scenario was built from (a sweep derives its draws' documents from it)."""
    plant_faults: tuple[str, ...] = ()
    """``sitl-plant --fault`` specifications of the full-stack path ([faults] plant)."""

    @property
    def true_vehicle(self) -> QuadParams:
        """The plant as flown: nominal parameters with the uncertainty applied."""
        return self.vehicle.with_uncertainty(self.uncertainty)

    @property
    def model(self) -> VehicleModel:
        return self.mission.model

    @property
    def controller(self) -> str:
        return self.mission.controller

    @property
    def references(self) -> dict[str, ChannelReference]:
        return self.mission.references

    def make_wind(self, rng: np.random.Generator) -> Wind:
        return wind_from_mapping(self.wind_spec, rng)

    def gains(self, controller: str | None = None) -> FlightGains:
        return self.mission.gains(controller)


def model_from_params(p: QuadParams, overrides: Mapping[str, object] | None = None) -> VehicleModel:
    """The controller's belief matching nominal plant parameters ``p``.

    Envelope: thrust between 2.5 % and 90 % of the rotors' maximum; roll and pitch
    torque up to l k_f Omega_hover^2 (half the differential thrust available at
    hover), yaw torque up to 2 k_m Omega_hover^2.
    """
    return VehicleModel(**_model_values(p, overrides))


def _model_values(p: QuadParams, overrides: Mapping[str, object] | None) -> dict[str, Any]:
    t_max = p.max_thrust_n
    w_hover = p.hover_omega_rad_s**2
    values: dict[str, Any] = dict(  # VehicleModel checks every value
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
    return values


def _table(doc: Mapping[str, Any], key: str, where: str) -> dict[str, Any]:
    value = doc.get(key, {})
    if not isinstance(value, Mapping):
        raise ScenarioError(f"{where}: [{key}] must be a table")
    return dict(value)


def from_mapping(doc: Mapping[str, Any], source: str = "<scenario>") -> Scenario:
    """Validate a parsed scenario document; ``source`` names it in errors."""
    where = source
    description = doc.get("description", "")
    if not isinstance(description, str):
        raise ScenarioError(f"{where}: description must be a string")
    primary = doc.get("primary_channel", "z")
    if primary not in ("z", "roll"):
        raise ScenarioError(f"{where}: primary_channel must be 'z' or 'roll', got {primary!r}")
    seed = doc.get("seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ScenarioError(f"{where}: seed must be a non-negative integer, got {seed!r}")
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
    wind_spec = _table(doc, "wind", where)
    try:
        wind_from_mapping(wind_spec, np.random.default_rng(seed))
    except DisturbanceError as exc:
        raise ScenarioError(f"{where}: {exc}") from None

    profile = _plant_profile(_table(doc, "plant", where), where)
    sweep_spec = _table(doc, "sweep", where)
    plant_faults = _plant_faults(_table(doc, "faults", where), profile, where)

    # The companion's part, with the belief derived from the nominal vehicle made explicit.
    companion_doc = {k: v for k, v in doc.items() if k not in ("plant", "sweep", "faults")}
    companion_doc["model"] = _model_values(vehicle, _table(doc, "model", where))
    actuation = _table(doc, "actuation", where)
    actuation.setdefault("torque_scale_n_m", list(torque_scale_n_m(vehicle)))
    companion_doc["actuation"] = actuation
    try:
        mission = mission_file.from_mapping(companion_doc, source)
    except MissionFileError as exc:
        raise ScenarioError(str(exc)) from None

    physics = _table(doc, "timing", where).get("physics_rate_hz", 1000.0)
    if isinstance(physics, bool) or not isinstance(physics, (int, float)) or not math.isfinite(physics) \
            or physics < 100.0:
        raise ScenarioError(f"{where}: timing.physics_rate_hz must be a number >= 100, got {physics!r}")
    mt = mission.timing
    timing = Timing(mt.warmup_s, mt.duration_s, mt.control_rate_hz, float(physics))
    ratio = timing.physics_rate_hz / timing.control_rate_hz
    if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
        raise ScenarioError(f"{where}: timing.physics_rate_hz must be a whole multiple of timing.control_rate_hz")
    for name, params in (("vehicle", vehicle), ("vehicle with uncertainty", vehicle.with_uncertainty(uncertainty))):
        try:
            check_step(params, 1.0 / timing.physics_rate_hz)
        except ParameterError as exc:
            raise ScenarioError(f"{where}: {name}: {exc} (raise vehicle.motor_tau_s or timing.physics_rate_hz)") \
                from None

    return Scenario(
        name=mission.name,
        source=source,
        description=description,
        primary_channel=primary,
        seed=seed,
        timing=timing,
        vehicle=vehicle,
        uncertainty={k: float(v) for k, v in uncertainty.items()},
        wind_spec=wind_spec,
        mission=mission,
        companion_doc=companion_doc,
        plant_profile=profile,
        sweep_spec=sweep_spec,
        doc=dict(doc),
        plant_faults=plant_faults,
    )


def _plant_faults(faults: dict[str, Any], profile: str, where: str) -> tuple[str, ...]:
    """[faults] plant: a list of ``sitl-plant --fault`` strings, each checked as the plant will
    (the full-stack path runs in lockstep, so the API link cannot be delayed)."""
    unknown = set(faults) - {"plant"}
    if unknown:
        raise ScenarioError(f"{where}: faults: unknown key(s) {', '.join(sorted(unknown))} (known: plant)")
    specs = faults.get("plant", [])
    if not isinstance(specs, list) or not all(isinstance(f, str) for f in specs):
        raise ScenarioError(f"{where}: faults.plant must be a list of strings, got {specs!r}")
    for spec in specs:
        try:
            f = parse_fault(spec)
        except FaultError as exc:
            raise ScenarioError(f"{where}: faults.plant: {exc}") from None
        if isinstance(f, LinkFault) and f.link in ("api", "all", "0") and (f.delay_ms or f.jitter_ms or f.reorder):
            raise ScenarioError(f"{where}: faults.plant: {spec!r}: the API link cannot be delayed, jittered or "
                                "reordered in lockstep (loss, duplication and outages can)")
        if isinstance(f, SensorFault) and profile != "px4":
            raise ScenarioError(f"{where}: faults.plant: {spec!r}: sensor faults need plant.profile 'px4'")
    return tuple(specs)


def _plant_profile(plant: dict[str, Any], where: str) -> str:
    unknown = set(plant) - {"profile"}
    if unknown:
        raise ScenarioError(f"{where}: plant: unknown key(s) {', '.join(sorted(unknown))} (known: profile)")
    profile = plant.get("profile", PLANT_PROFILES[0])
    if profile not in PLANT_PROFILES:
        raise ScenarioError(f"{where}: plant.profile must be one of {', '.join(map(repr, PLANT_PROFILES))}, "
                            f"got {profile!r}")
    return profile


def load(path: str | Path) -> Scenario:
    """Read and validate a scenario file."""
    try:
        doc = mission_file.read_toml(path, "scenario file")
    except MissionFileError as exc:
        raise ScenarioError(str(exc)) from None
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
