"""Does the autopilot's vehicle look like the model the companion flies? (pure)

Used when the mission has no ``[model]``: the companion then flies VehicleModel's
defaults (the paper's 0.65 kg quad, thrust up to 18 N, 7.5e-3 kg m^2 roll inertia),
and a different vehicle behind the autopilot makes every gain wrong (a 3 kg quad
has about half the roll authority per N m the model assumes). What the autopilot
tells about its vehicle:

* the hover thrust (MPC_THR_HOVER, MOT_THST_HOVER) is weight / full thrust; the
  model's is ``mass_kg * g / thrust_max_n`` (0.354 by default);
* PX4's simulator-in-hardware airframe: SIH_MASS, SIH_IXX, SIH_IYY, SIH_IZZ;
* the rotor count: PX4 CA_ROTOR_COUNT, ArduPilot FRAME_CLASS (1 = quad).

Each disagreement beyond a factor (``HOVER_RATIO``, ``MASS_RATIO``,
``INERTIA_RATIO``) is one sentence naming the parameter, its value and the
model's. ArduPilot tells neither mass nor inertia: there the in-flight
identification (``companion.identification``) is what shows the difference.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

from companion.control.flight import VehicleModel

HOVER_RATIO = 1.25
"""Hover thrusts differing by more than this factor contradict the model."""
MASS_RATIO = 1.25
INERTIA_RATIO = 1.5
NOT_READ = math.nan
"""Default of a probed parameter: absent on this autopilot, nothing to compare."""

_PROBES = {
    "px4": {"SIH_MASS": NOT_READ, "SIH_IXX": NOT_READ, "SIH_IYY": NOT_READ, "SIH_IZZ": NOT_READ,
            "CA_ROTOR_COUNT": NOT_READ},
    "ardupilot": {"FRAME_CLASS": NOT_READ},
}
_FRAME_CLASSES = {1: "quad", 2: "hexa", 3: "octa", 4: "octaquad", 5: "Y6", 7: "tri", 10: "single", 11: "coax",
                  12: "bicopter", 13: "heli dual", 14: "dodecahexa", 15: "deca"}


def probe_params(autopilot: str) -> dict[str, float]:
    """Parameters worth reading on ``autopilot`` (``px4``/``ardupilot``), NaN: no default."""
    return dict(_PROBES.get(autopilot, {}))


def _off(a: float, b: float, factor: float) -> bool:
    return a > b * factor or b > a * factor


def contradictions(model: VehicleModel, autopilot: str, params: Mapping[str, float], hover_param: str) -> list[str]:
    """Where ``params`` (read from the autopilot; NaN or absent: unknown) contradict ``model``."""
    out = []
    g = model.gravity_m_s2
    hover = params.get(hover_param, NOT_READ)
    model_hover = model.mass_kg * g / model.thrust_max_n
    if math.isfinite(hover) and 0.0 < hover < 1.0 and _off(hover, model_hover, HOVER_RATIO):
        out.append(f"{hover_param}={hover:.3g} means full thrust is {1.0 / hover:.2f} x the weight, "
                   f"the model ({model.mass_kg:g} kg, thrust_max_n {model.thrust_max_n:g} N) has {1.0 / model_hover:.2f}")
    mass = params.get("SIH_MASS", NOT_READ)
    if math.isfinite(mass) and mass > 0.0 and _off(mass, model.mass_kg, MASS_RATIO):
        out.append(f"SIH_MASS={mass:g} kg, the model has mass_kg {model.mass_kg:g}")
    for name, mine in (("SIH_IXX", model.ixx_kg_m2), ("SIH_IYY", model.iyy_kg_m2), ("SIH_IZZ", model.izz_kg_m2)):
        v = params.get(name, NOT_READ)
        if math.isfinite(v) and v > 0.0 and _off(v, mine, INERTIA_RATIO):
            out.append(f"{name}={v:g} kg m^2, the model has {name[4:].lower()}_kg_m2 {mine:g} "
                       f"(authority off by {v / mine:.2g} x)")
    rotors = params.get("CA_ROTOR_COUNT", NOT_READ)
    if math.isfinite(rotors) and rotors > 0 and int(rotors) != 4:
        out.append(f"CA_ROTOR_COUNT={int(rotors)}, the model is a quadrotor")
    frame = params.get("FRAME_CLASS", NOT_READ)
    if math.isfinite(frame) and int(frame) not in (0, 1):
        out.append(f"FRAME_CLASS={int(frame)} ({_FRAME_CLASSES.get(int(frame), 'not a quad')}), the model is a quadrotor")
    return out
