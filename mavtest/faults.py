"""Faults for a test's plant, in the plant's own grammar (``sitl-plant --fault`` and ``--wind``).

Each function returns a specification string, checked by the plant's parser here so a bad
one fails in the test that wrote it, naming what was wrong. Times are simulated seconds
since the plant booted (faults) or since it armed (wind). Pass the results as ``faults=``
or ``wind=`` to the ``sitl_plant`` marker or factory; faults that change while a test runs
go through :meth:`mavtest.plant.PlantProcess.set_fault`.
"""

from __future__ import annotations

import numpy as np

from sitl_plant.disturbance import parse_wind_spec
from sitl_plant.faults import parse_fault


def _fmt(value: float) -> str:
    return f"{value:g}"


def link(which: str = "api", direction: str = "both", loss: float = 0.0, dup: float = 0.0, reorder: float = 0.0,
         delay_ms: float = 0.0, jitter_ms: float = 0.0, outage: tuple[float, float] | None = None,
         seed: int | None = None) -> str:
    """A link fault: ``which`` api, gcs, all or a link index; ``direction`` in, out or both;
    probabilities ``loss``, ``dup`` (duplication), ``reorder`` in [0, 1]; ``delay_ms`` and
    ``jitter_ms`` [simulated ms]; ``outage`` (start, duration) [simulated s]; ``seed`` of its draws."""
    parts = [f"link={which}", f"dir={direction}"]
    for key, value in (("loss", loss), ("dup", dup), ("reorder", reorder), ("delay_ms", delay_ms),
                       ("jitter_ms", jitter_ms)):
        if value:
            parts.append(f"{key}={_fmt(value)}")
    if outage is not None:
        parts.append(f"outage={_fmt(outage[0])}:{_fmt(outage[1])}")
    if seed is not None:
        parts.append(f"seed={seed}")
    spec = ",".join(parts)
    parse_fault(spec)
    return spec


def outage(start_s: float, duration_s: float, which: str = "api") -> str:
    """Link ``which`` (api, gcs, all or an index) carries nothing, either way, for ``duration_s``
    from ``start_s`` [simulated s since boot]."""
    return link(which, "both", outage=(start_s, duration_s))


def sensor(mode: str = "bias", start_s: float = 0.0, duration_s: float | None = None,
           bias_m: tuple[float, float, float] = (0.0, 0.0, 0.0), sigma_m: float = 0.0, seed: int | None = None) -> str:
    """A fault of the reported position estimate (px4 profile): ``mode`` frozen, bias (``bias_m``,
    NED [m]) or noise (``sigma_m`` [m] per axis), from ``start_s`` for ``duration_s`` (None: to the end)."""
    parts = ["sensor=position", f"mode={mode}", f"start_s={_fmt(start_s)}"]
    if duration_s is not None:
        parts.append(f"duration_s={_fmt(duration_s)}")
    if any(bias_m):
        parts.append("bias_m=" + ":".join(_fmt(b) for b in bias_m))
    if sigma_m:
        parts.append(f"sigma_m={_fmt(sigma_m)}")
    if seed is not None:
        parts.append(f"seed={seed}")
    spec = ",".join(parts)
    parse_fault(spec)
    return spec


def rotor(number: int, efficiency: float, start_s: float = 0.0) -> str:
    """Rotor ``number`` (1..4, numbering of :mod:`sitl_plant.dynamics`) gives ``efficiency`` (0..1)
    of its thrust and torque from ``start_s`` [simulated s since boot]."""
    spec = f"rotor={number},efficiency={_fmt(efficiency)},start_s={_fmt(start_s)}"
    parse_fault(spec)
    return spec


def gust(axis: str, magnitude: float, start_s: float, duration_s: float, rise_s: float = 0.0) -> str:
    """A ``--wind`` spec of one gust on ``axis`` (x y z roll pitch yaw): ``magnitude`` [m/s^2 or
    rad/s^2] from ``start_s`` for ``duration_s`` [simulated s since arming], ramped over ``rise_s``.
    Join several with commas."""
    spec = f"{axis}=gust:{_fmt(magnitude)}:{_fmt(start_s)}:{_fmt(duration_s)}:{_fmt(rise_s)}"
    parse_wind_spec(spec, np.random.default_rng(0))
    return spec
