"""The companion's part of a scenario file (TOML).

What the companion reads (everything else a scenario holds is the plant's or
the mission runner's and is accepted and ignored: ``description``,
``primary_channel``, ``seed``, ``[vehicle]``, ``[uncertainty]``, ``[wind]``,
``timing.physics_rate_hz``)::

    name = "paper-z-step"              # letters, digits, '-', '_'

    [timing]
    warmup_s = 0.0                     # flown, not measured           (>= 0, default 0)
    duration_s = 10.0                  # measured window that follows  (> 0, default 10)
    control_rate_hz = 250.0            # control rate                  (> 0, default 250)
    stale_s = 0.1                      # a position further than this from the ATTITUDE's
                                       # time_boot_ms makes a tick stale (> 0, default 0.1)

    [controller]
    name = "itsmc3"                    # default controller
    [controller.gains.itsmc3.z]        # per controller and channel gain overrides
    k2 = 4.0

    [model]                            # companion VehicleModel fields; VehicleModel's
    mass_kg = 0.65                     # defaults where absent

    [actuation]                        # physical torque [N m] of the autopilot's
    torque_scale_n_m = [1.152, 1.152, 0.120]   # normalised torque 1 (roll, pitch, yaw)

    [identification]                   # online identification (companion.identification)
    enabled = true                     # false: fly the model as given, learn nothing
    thrust = true                      # thrust per unit command from hover
    effectiveness = false              # control effectiveness per axis (opt-in)

    [reference]                        # per channel, see companion.references; z required
    z = [{kind = "step", at_s = 0.0, value = 5.0}]

    [envelope]                         # flight envelope, companion.envelope (defaults there):
    max_altitude_m = 50.0              # the mission is refused before flying when its
                                       # references, control rate or duration leave it,
                                       # and landed when the vehicle leaves it in flight

Without ``[model]`` the companion flies VehicleModel's defaults (the paper's
0.65 kg quad) and says so loudly where the autopilot's parameters contradict
them (``companion.vehicle_check``); ``Mission.model_given`` tells the two apart.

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

from companion import envelope as envelope_mod
from companion.control.common import GainError
from companion.control.flight import AUTOPILOTS, CHANNELS, CONTROLLER_NAMES, FlightGains, VehicleModel
from companion.envelope import EnvelopeError
from companion.errors import InputError
from companion.identification import IdentificationConfig, IdentificationError
from companion.references import ChannelReference, ReferenceError, segments_from_list

DEFAULT_TORQUE_SCALE_N_M = (1.152, 1.152, 0.120)
"""Normalised-torque scale of the emulated vehicle (roll, pitch, yaw) [N m]."""

_TOP_KEYS = {"name", "description", "primary_channel", "seed", "timing", "vehicle", "uncertainty", "model",
             "wind", "controller", "reference", "actuation", "identification", "envelope"}
_TIMING_KEYS = {"warmup_s", "duration_s", "control_rate_hz", "physics_rate_hz", "stale_s"}


class MissionFileError(InputError):
    """A mission file is unreadable or invalid; the message names the file and field."""


@dataclass(frozen=True)
class MissionTiming:
    warmup_s: float = 0.0
    """Flown but not measured [s] (>= 0)."""
    duration_s: float = 10.0
    """Measured window after the warm-up [s] (> 0)."""
    control_rate_hz: float = 250.0
    stale_s: float = 0.1
    """A tick whose position is further than this [s of time_boot_ms] from its ATTITUDE is stale (> 0)."""

    @property
    def total_s(self) -> float:
        """Mission time flown before landing [s]."""
        return self.warmup_s + self.duration_s


@dataclass(frozen=True)
class Mission:
    """A validated mission as the companion flies it. Build with :func:`load` or :func:`from_mapping`."""

    name: str
    source: str
    timing: MissionTiming
    controller: str
    gain_overrides: dict[str, dict[str, dict[str, object]]]
    model: VehicleModel
    torque_scale_n_m: tuple[float, float, float]
    references: dict[str, ChannelReference] = field(repr=False)
    model_given: bool = False
    """Whether the file has a ``[model]`` (else ``model`` is VehicleModel's defaults)."""
    identification: IdentificationConfig = IdentificationConfig()
    envelope: envelope_mod.Envelope = envelope_mod.Envelope()

    def gains(self, controller: str | None = None, autopilot: str = "px4") -> FlightGains:
        """Gains of ``controller`` (default: the file's) for the ``autopilot``'s actuation path
        (``px4`` or ``ardupilot``, :data:`companion.control.flight.AUTOPILOTS`), with the
        file's overrides on top (the same overrides for either path)."""
        name = controller or self.controller
        return FlightGains.default(name, self.gain_overrides.get(name), autopilot)


def _table(doc: Mapping[str, Any], key: str, where: str) -> dict[str, Any]:
    value = doc.get(key, {})
    if not isinstance(value, Mapping):
        raise MissionFileError(f"{where}: [{key}] must be a table")
    return dict(value)


def _number(value: object, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise MissionFileError(f"{where} must be a finite number, got {value!r}")
    return float(value)


def _timing(doc: Mapping[str, Any], where: str) -> MissionTiming:
    t = _table(doc, "timing", where)
    unknown = set(t) - _TIMING_KEYS
    if unknown:
        raise MissionFileError(f"{where}: timing: unknown key(s) {', '.join(sorted(unknown))}")
    values = {}
    for key in ("warmup_s", "duration_s", "control_rate_hz", "stale_s"):
        if key in t:
            v = _number(t[key], f"{where}: timing.{key}")
            if v < 0.0 or (v == 0.0 and key != "warmup_s"):
                raise MissionFileError(f"{where}: timing.{key} must be {'>= 0' if key == 'warmup_s' else '> 0'}, got {v!r}")
            values[key] = v
    return MissionTiming(**values)


def _controller(doc: Mapping[str, Any], where: str) -> tuple[str, dict[str, dict[str, dict[str, object]]]]:
    c = _table(doc, "controller", where)
    if set(c) - {"name", "gains"}:
        raise MissionFileError(f"{where}: controller: unknown key(s) {', '.join(sorted(set(c) - {'name', 'gains'}))}")
    name = c.get("name", "itsmc3")
    if name not in CONTROLLER_NAMES:
        raise MissionFileError(f"{where}: controller.name must be one of {', '.join(CONTROLLER_NAMES)}, got {name!r}")
    gains_doc = c.get("gains", {})
    if not isinstance(gains_doc, Mapping):
        raise MissionFileError(f"{where}: controller.gains must be a table")
    overrides: dict[str, dict[str, dict[str, object]]] = {}
    for cname, per_channel in gains_doc.items():
        if cname not in CONTROLLER_NAMES:
            raise MissionFileError(f"{where}: controller.gains.{cname}: unknown controller (known: {', '.join(CONTROLLER_NAMES)})")
        if not isinstance(per_channel, Mapping) or not all(isinstance(v, Mapping) for v in per_channel.values()):
            raise MissionFileError(f"{where}: controller.gains.{cname} must hold one table per channel")
        overrides[cname] = {ch: dict(v) for ch, v in per_channel.items()}
        try:
            for autopilot in AUTOPILOTS:
                FlightGains.default(cname, overrides[cname], autopilot)
        except GainError as exc:
            raise MissionFileError(f"{where}: controller.gains.{cname}: {exc}") from None
    return name, overrides


def _model(doc: Mapping[str, Any], where: str) -> VehicleModel:
    m = _table(doc, "model", where)
    known = {f.name for f in dataclasses.fields(VehicleModel)}
    unknown = set(m) - known
    if unknown:
        raise MissionFileError(f"{where}: model: unknown field(s) {', '.join(sorted(unknown))} "
                               f"(VehicleModel fields: {', '.join(sorted(known))})")
    try:
        return VehicleModel(**m)
    except GainError as exc:
        raise MissionFileError(f"{where}: model: {exc}") from None


def _actuation(doc: Mapping[str, Any], where: str) -> tuple[float, float, float]:
    a = _table(doc, "actuation", where)
    if set(a) - {"torque_scale_n_m"}:
        raise MissionFileError(f"{where}: actuation: unknown key(s) {', '.join(sorted(set(a) - {'torque_scale_n_m'}))}")
    scale = a.get("torque_scale_n_m", DEFAULT_TORQUE_SCALE_N_M)
    if not isinstance(scale, (list, tuple)) or len(scale) != 3:
        raise MissionFileError(f"{where}: actuation.torque_scale_n_m must be three numbers [roll, pitch, yaw], got {scale!r}")
    values = tuple(_number(v, f"{where}: actuation.torque_scale_n_m[{i}]") for i, v in enumerate(scale))
    if any(v <= 0.0 for v in values):
        raise MissionFileError(f"{where}: actuation.torque_scale_n_m must be > 0, got {list(values)}")
    return values  # type: ignore[return-value]


def _identification(doc: Mapping[str, Any], where: str) -> IdentificationConfig:
    t = _table(doc, "identification", where)
    known = {"enabled", "thrust", "effectiveness"}
    if set(t) - known:
        raise MissionFileError(f"{where}: identification: unknown key(s) {', '.join(sorted(set(t) - known))} "
                               f"(known: {', '.join(sorted(known))})")
    for key, value in t.items():
        if not isinstance(value, bool):
            raise MissionFileError(f"{where}: identification.{key} must be true or false, got {value!r}")
    try:
        return IdentificationConfig(**t)
    except IdentificationError as exc:
        raise MissionFileError(f"{where}: {exc}") from None


def _references(doc: Mapping[str, Any], where: str) -> dict[str, ChannelReference]:
    refs_doc = _table(doc, "reference", where)
    if "z" not in refs_doc:
        raise MissionFileError(f"{where}: reference.z is required")
    unknown = set(refs_doc) - set(CHANNELS)
    if unknown:
        raise MissionFileError(f"{where}: reference: unknown channel(s) {', '.join(sorted(unknown))} "
                               f"(channels: {', '.join(CHANNELS)})")
    out: dict[str, ChannelReference] = {}
    for ch in CHANNELS:
        try:
            segs = segments_from_list(refs_doc[ch], f"reference.{ch}") if ch in refs_doc else []
        except ReferenceError as exc:
            raise MissionFileError(f"{where}: {exc}") from None
        out[ch] = ChannelReference(segs)
    return out


def _envelope(doc: Mapping[str, Any], where: str) -> envelope_mod.Envelope:
    try:
        return envelope_mod.from_mapping(_table(doc, "envelope", where))
    except (EnvelopeError, TypeError) as exc:
        raise MissionFileError(f"{where}: {exc}") from None


def from_mapping(doc: Mapping[str, Any], source: str = "<mission>") -> Mission:
    """Validate a parsed mission document; ``source`` names it in errors."""
    unknown = set(doc) - _TOP_KEYS
    if unknown:
        raise MissionFileError(f"{source}: unknown key(s) {', '.join(sorted(unknown))}")
    name = doc.get("name")
    if not isinstance(name, str) or not re.fullmatch(r"[A-Za-z0-9_-]+", name):
        raise MissionFileError(f"{source}: name must be a string of letters, digits, '-' or '_', got {name!r}")
    controller, overrides = _controller(doc, source)
    timing = _timing(doc, source)
    references = _references(doc, source)
    env = _envelope(doc, source)
    try:
        envelope_mod.check_mission(env, references, timing.control_rate_hz, timing.total_s)
    except EnvelopeError as exc:
        raise MissionFileError(f"{source}: {exc}") from None
    return Mission(
        name=name,
        source=source,
        timing=timing,
        controller=controller,
        gain_overrides=overrides,
        model=_model(doc, source),
        torque_scale_n_m=_actuation(doc, source),
        references=references,
        model_given="model" in doc,
        identification=_identification(doc, source),
        envelope=env,
    )


def read_toml(path: str | Path, what: str = "mission file") -> dict[str, Any]:
    """The TOML document in ``path``; MissionFileError naming the file (and ``what`` it is) otherwise."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise MissionFileError(f"{path}: cannot read {what}: {exc.strerror or exc}") from None
    except UnicodeDecodeError as exc:
        raise MissionFileError(f"{path}: {what} is not UTF-8 text (byte {exc.object[exc.start]:#04x} at "
                               f"offset {exc.start})") from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise MissionFileError(f"{path}: not valid TOML: {exc}") from None


def load(path: str | Path) -> Mission:
    """Read and validate a mission file."""
    return from_mapping(read_toml(path), source=str(path))
