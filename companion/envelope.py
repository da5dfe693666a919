"""The flight envelope: what a mission may ask and where the vehicle may go (pure math).

Declared in the mission file's ``[envelope]`` table; every field has a default::

    [envelope]
    max_altitude_m = 50.0          # highest z (above the local origin) [m]
    min_altitude_m = -1.0          # lowest z [m] (below the origin: a take-off from a slope)
    max_speed_m_s = 50.0           # speed (norm of the NED velocity) [m/s]
    max_tilt_rad = 1.05            # tilt (angle of body z from world z) [rad], < pi/2
    max_rate_rad_s = 6.0           # any measured body rate [rad/s]
    max_reference_angle_rad = 0.7  # largest roll / pitch reference [rad]
    max_reference_yaw_rad = 6.3    # largest |yaw| reference [rad]
    min_control_rate_hz = 20.0     # control rate range [Hz]
    max_control_rate_hz = 1000.0
    max_duration_s = 3600.0        # warm-up plus measured window [s]

Before flying (:func:`check_mission`): the references (every segment's extremes,
within the mission's time), the control rate and the duration must lie inside;
the error names the field. In flight (:func:`violation`): a state outside the
envelope is named, and the companion lands (exit 1).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

from companion.frames import PaperMeasurement
from companion.references import ChannelReference

ENVELOPE_FIELDS = ("max_altitude_m", "min_altitude_m", "max_speed_m_s", "max_tilt_rad", "max_rate_rad_s",
                   "max_reference_angle_rad", "max_reference_yaw_rad", "min_control_rate_hz",
                   "max_control_rate_hz", "max_duration_s")


class EnvelopeError(ValueError):
    """An envelope or a mission outside it; the message names the field."""


@dataclass(frozen=True)
class Envelope:
    """Limits of a flight (see the module doc for units and defaults)."""

    max_altitude_m: float = 50.0
    min_altitude_m: float = -1.0
    max_speed_m_s: float = 50.0
    max_tilt_rad: float = 1.05
    max_rate_rad_s: float = 6.0
    max_reference_angle_rad: float = 0.7
    max_reference_yaw_rad: float = 6.3
    min_control_rate_hz: float = 20.0
    max_control_rate_hz: float = 1000.0
    max_duration_s: float = 3600.0

    def __post_init__(self) -> None:
        for f in ENVELOPE_FIELDS:
            v = getattr(self, f)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise EnvelopeError(f"envelope.{f} must be a finite number, got {v!r}")
            if f != "min_altitude_m" and v <= 0.0:
                raise EnvelopeError(f"envelope.{f} must be > 0, got {v!r}")
        if self.min_altitude_m >= self.max_altitude_m:
            raise EnvelopeError(f"envelope.min_altitude_m ({self.min_altitude_m:g}) must be below "
                                f"max_altitude_m ({self.max_altitude_m:g})")
        if self.max_tilt_rad >= math.pi / 2:
            raise EnvelopeError(f"envelope.max_tilt_rad must be below pi/2, got {self.max_tilt_rad!r}")
        if self.min_control_rate_hz > self.max_control_rate_hz:
            raise EnvelopeError("envelope.min_control_rate_hz must not exceed max_control_rate_hz")


def from_mapping(doc: Mapping[str, object]) -> Envelope:
    """An Envelope from the mission file's ``[envelope]`` table (EnvelopeError naming the field)."""
    unknown = set(doc) - set(ENVELOPE_FIELDS)
    if unknown:
        raise EnvelopeError(f"envelope: unknown key(s) {', '.join(sorted(unknown))} "
                            f"(known: {', '.join(ENVELOPE_FIELDS)})")
    return Envelope(**doc)  # type: ignore[arg-type]


def reference_range(ref: ChannelReference, total_s: float) -> tuple[float, float]:
    """Lowest and highest value ``ref`` takes in mission time 0..``total_s`` [channel units]."""
    lo = hi = ref.at(0.0).x
    segs = ref.segments
    for i, seg in enumerate(segs):
        if seg.at_s > total_s:
            break
        start = ref.at(seg.at_s).x
        end_s = min(segs[i + 1].at_s if i + 1 < len(segs) else total_s, total_s)
        values = [start, ref.at(end_s).x]
        if seg.kind == "sine":
            off = ref.start_value(i) if seg.offset is None else seg.offset
            values += [off + abs(seg.amplitude), off - abs(seg.amplitude)]
        elif seg.kind in ("step", "ramp"):
            values.append(seg.value)
        lo, hi = min(lo, *values), max(hi, *values)
    return lo, hi


def check_mission(env: Envelope, references: Mapping[str, ChannelReference], control_rate_hz: float,
                  total_s: float) -> None:
    """EnvelopeError naming the first field of the mission outside ``env``."""
    if not env.min_control_rate_hz <= control_rate_hz <= env.max_control_rate_hz:
        raise EnvelopeError(f"timing.control_rate_hz = {control_rate_hz:g} is outside the envelope's "
                            f"{env.min_control_rate_hz:g}..{env.max_control_rate_hz:g} Hz")
    if total_s > env.max_duration_s:
        raise EnvelopeError(f"timing.warmup_s + timing.duration_s = {total_s:g} s is longer than "
                            f"envelope.max_duration_s = {env.max_duration_s:g} s")
    limits = {"z": (env.min_altitude_m, env.max_altitude_m, "envelope.min_altitude_m/max_altitude_m", "m"),
              "roll": (-env.max_reference_angle_rad, env.max_reference_angle_rad, "envelope.max_reference_angle_rad",
                       "rad"),
              "pitch": (-env.max_reference_angle_rad, env.max_reference_angle_rad,
                        "envelope.max_reference_angle_rad", "rad"),
              "yaw": (-env.max_reference_yaw_rad, env.max_reference_yaw_rad, "envelope.max_reference_yaw_rad", "rad")}
    for ch, ref in references.items():
        lo_lim, hi_lim, name, unit = limits[ch]
        lo, hi = reference_range(ref, total_s)
        if lo < lo_lim or hi > hi_lim:
            raise EnvelopeError(f"reference.{ch} reaches {hi if hi > hi_lim else lo:g} {unit}, outside "
                                f"{name} ({lo_lim:g}..{hi_lim:g} {unit})")


def violation(env: Envelope, m: PaperMeasurement) -> str:
    """'' while the state ``m`` is inside ``env``, else what left it (finite values expected)."""
    if m.z_m > env.max_altitude_m:
        return f"altitude {m.z_m:.2f} m above envelope.max_altitude_m {env.max_altitude_m:g} m"
    if m.z_m < env.min_altitude_m:
        return f"altitude {m.z_m:.2f} m below envelope.min_altitude_m {env.min_altitude_m:g} m"
    speed = math.sqrt(m.vx_m_s * m.vx_m_s + m.vy_m_s * m.vy_m_s + m.vz_m_s * m.vz_m_s)
    if speed > env.max_speed_m_s:
        return f"speed {speed:.2f} m/s above envelope.max_speed_m_s {env.max_speed_m_s:g} m/s"
    tilt = math.acos(max(-1.0, min(1.0, math.cos(m.roll_rad) * math.cos(m.pitch_rad))))
    if tilt > env.max_tilt_rad:
        return f"tilt {tilt:.3f} rad above envelope.max_tilt_rad {env.max_tilt_rad:g} rad"
    rate = max(abs(m.p_rad_s), abs(m.q_rad_s), abs(m.r_rad_s))
    if rate > env.max_rate_rad_s:
        return f"body rate {rate:.2f} rad/s above envelope.max_rate_rad_s {env.max_rate_rad_s:g} rad/s"
    return ""
