"""Compiled wind samples for the fused steps of :mod:`sitl_plant.kernel` (numba).

The reference is :meth:`sitl_plant.vehicle.Vehicle._wind_sample`: per physics step
the disturbance at its start, middle and end (:meth:`sitl_plant.disturbance.Wind.accel`
at ``tw``, ``tw + 0.5 h`` and ``tw + h``, ``tw`` the wind clock). For a wind that is a
pure function of time (constants, sines, gusts and their sums; see
:meth:`~sitl_plant.disturbance.Wind.terms`), :func:`wind_samples` computes the samples
of several steps in one call, with the reference's operations in its order (the same
floats: tests compare them). Evaluated in Python, the four steps of a control tick
took 20 us of the plant's tick under the paper's wind; here about 2 us. A wind with
turbulence keeps the reference path, which draws its random numbers step by step.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from sitl_plant import kernel
from sitl_plant.disturbance import TERM_CONSTANT, TERM_SINE


def _term(kind: float, p1: float, p2: float, p3: float, p4: float, t: float) -> float:
    """One model's value at ``t`` (as :class:`~sitl_plant.disturbance.Constant`, ``Sine``, ``StepGust``)."""
    if kind == TERM_CONSTANT:
        return p1
    if kind == TERM_SINE:
        return p1 * math.sin(2.0 * math.pi * p2 * t + p3) + p4
    tau = t - p2
    if tau < 0.0 or tau >= p3:
        return 0.0
    edge = p3 - tau if p3 - tau < tau else tau  # Python's min(tau, p3 - tau)
    if p4 > 0.0 and edge < p4:
        return 0.5 * p1 * (1.0 - math.cos(math.pi * edge / p4))
    return p1


def _accel(terms: Any, t: float, out: Any) -> None:
    """The six accelerations at ``t`` into ``out`` (6,): :meth:`Wind.accel` (a sum as Python's ``sum``)."""
    for a in range(6):
        out[a] = 0.0
    i = 0
    n = terms.shape[0]
    while i < n:
        axis = int(terms[i, 0])
        count = int(terms[i, 1])
        if count == 1:
            out[axis] = _term(terms[i, 2], terms[i, 3], terms[i, 4], terms[i, 5], terms[i, 6], t)
        else:
            acc = 0.0
            for j in range(i, i + count):
                acc += _term(terms[j, 2], terms[j, 3], terms[j, 4], terms[j, 5], terms[j, 6], t)
            out[axis] = acc
        i += count


def _wind_samples(terms: Any, k0: int, h: float, out: Any) -> None:
    """Fill ``out`` (n, 3, 6) with the samples of the steps whose wind clock count starts at
    ``k0`` (negative: before the wind starts, calm), ``h`` the step [s]."""
    for j in range(out.shape[0]):
        k = k0 + j
        if k < 0:
            for s in range(3):
                for a in range(6):
                    out[j, s, a] = 0.0
            continue
        tw = k * h
        _accel(terms, tw, out[j, 0])
        _accel(terms, tw + 0.5 * h, out[j, 1])
        _accel(terms, tw + h, out[j, 2])


wind_samples: Any
"""``wind_samples(terms, k0, h, out)``: the compiled :func:`_wind_samples` (None without numba)."""

if kernel.njit is not None:
    _term = kernel.njit(cache=True)(_term)
    _accel = kernel.njit(cache=True)(_accel)
    wind_samples = kernel.njit(cache=True)(_wind_samples)
else:  # pragma: no cover - exercised by the pure-Python test run
    wind_samples = None


def warm_up() -> None:
    """Compile (or load from numba's cache) before flying."""
    if wind_samples is not None:
        wind_samples(np.array([[0.0, 1.0, 1.0, 0.5, 0.5, 0.0, 0.0]]), 0, 1e-3, np.empty((1, 3, 6)))
