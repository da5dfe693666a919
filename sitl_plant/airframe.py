"""The airframe: physical parameters of the simulated quadrotor.

(The MAVLink parameter table that reads and sets them is :mod:`sitl_plant.parameters`.)

The default set is the "OS4" indoor quadrotor of S. Bouabdallah and R. Siegwart,
"Backstepping and sliding-mode techniques applied to an indoor micro quadrotor",
ICRA 2005 (and Bouabdallah's EPFL thesis, 2007), the parameter set most of the
sliding-mode quadrotor literature the paper builds on uses: m = 0.65 kg,
Ixx = Iyy = 7.5e-3 kg m^2, Izz = 1.3e-2 kg m^2, l = 0.23 m, thrust factor
b = 3.13e-5 N s^2, drag factor d = 7.5e-7 N m s^2, rotor inertia Jr = 6e-5 kg m^2.
The source gives no speed limit, motor time constant or airframe drag; we chose
omega_max = 400 rad/s (thrust-to-weight 3.1; hover is at 225.7 rad/s), a 20 ms
first-order motor lag (typical of small brushless motors with 8" propellers) and a
translational drag of 0.01 N s/m per axis (the K_d value common in that literature).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass

GRAVITY_M_S2 = 9.81


class ParameterError(ValueError):
    """A physical parameter is missing, unknown or out of its allowed range."""


@dataclass(frozen=True)
class QuadParams:
    """Rigid-body, rotor and airframe parameters (SI units).

    Rotor layout ("+" configuration, body frame x forward, y left, z up):
    rotor 1 front (+x), 2 right (-y), 3 rear (-x), 4 left (+y), each at
    ``arm_length_m`` from the centre of mass. Rotors 1 and 3 spin clockwise seen
    from above, 2 and 4 counter-clockwise, which is what the paper's yaw mixer (10)
    implies.
    """

    mass_kg: float = 0.65
    ixx_kg_m2: float = 7.5e-3
    iyy_kg_m2: float = 7.5e-3
    izz_kg_m2: float = 1.3e-2
    arm_length_m: float = 0.23
    kf_n_s2: float = 3.13e-5
    """Thrust coefficient: rotor thrust [N] = kf * Omega^2."""
    km_n_m_s2: float = 7.5e-7
    """Drag-torque coefficient: rotor reaction torque [N m] = km * Omega^2."""
    jr_kg_m2: float = 6.0e-5
    """Inertia of one rotor (motor bell and propeller) about its spin axis."""
    omega_max_rad_s: float = 400.0
    omega_min_rad_s: float = 0.0
    motor_tau_s: float = 0.02
    """First-order time constant of a rotor's speed response to its command."""
    drag_x_n_s_m: float = 0.01
    drag_y_n_s_m: float = 0.01
    drag_z_n_s_m: float = 0.01
    gravity_m_s2: float = GRAVITY_M_S2

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if not isinstance(value, (int, float)) or not math.isfinite(value):
                raise ParameterError(f"{f.name} must be a finite number, got {value!r}")
            lower_ok = value >= 0.0 if f.name in _MAY_BE_ZERO else value > 0.0
            if not lower_ok:
                bound = ">= 0" if f.name in _MAY_BE_ZERO else "> 0"
                raise ParameterError(f"{f.name} must be {bound}, got {value!r}")
        if self.omega_min_rad_s >= self.omega_max_rad_s:
            raise ParameterError(
                f"omega_min_rad_s ({self.omega_min_rad_s}) must be below "
                f"omega_max_rad_s ({self.omega_max_rad_s})"
            )
        if self.max_thrust_n <= self.mass_kg * self.gravity_m_s2:
            raise ParameterError(
                f"omega_max_rad_s={self.omega_max_rad_s} gives {self.max_thrust_n:.3f} N of "
                f"thrust, not enough to lift {self.mass_kg} kg"
            )

    @property
    def max_thrust_n(self) -> float:
        """Collective thrust with every rotor at ``omega_max_rad_s`` [N]."""
        return 4.0 * self.kf_n_s2 * self.omega_max_rad_s**2

    @property
    def hover_omega_rad_s(self) -> float:
        """Rotor speed at which four rotors carry the weight [rad/s]."""
        return math.sqrt(self.mass_kg * self.gravity_m_s2 / (4.0 * self.kf_n_s2))

    def with_uncertainty(self, fractions: Mapping[str, float]) -> QuadParams:
        """Return these parameters scaled by ``1 + fraction`` per named field.

        ``fractions`` maps field names to relative errors, e.g. ``{"mass_kg": 0.1}``
        makes the vehicle 10 % heavier. Fractions must be in (-1, 1).
        """
        changes: dict[str, float] = {}
        for name, frac in fractions.items():
            if name not in _FIELD_NAMES:
                raise ParameterError(f"unknown parameter {name!r} (known: {', '.join(sorted(_FIELD_NAMES))})")
            if not isinstance(frac, (int, float)) or not -1.0 < frac < 1.0:
                raise ParameterError(f"uncertainty for {name} must be a fraction in (-1, 1), got {frac!r}")
            changes[name] = getattr(self, name) * (1.0 + frac)
        return dataclasses.replace(self, **changes)

    def replace(self, **changes: float) -> QuadParams:
        """Return a copy with the given fields changed (validated again)."""
        unknown = set(changes) - _FIELD_NAMES
        if unknown:
            raise ParameterError(f"unknown parameter(s) {', '.join(sorted(unknown))}")
        return dataclasses.replace(self, **changes)


_MAY_BE_ZERO = {"omega_min_rad_s", "drag_x_n_s_m", "drag_y_n_s_m", "drag_z_n_s_m", "jr_kg_m2"}
_FIELD_NAMES = {f.name for f in dataclasses.fields(QuadParams)}
