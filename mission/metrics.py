"""Per-channel performance metrics of a run, from its sampled time series.

Inputs are the control-step samples of the measured window: time t_k [s], the
measured output x_k, the reference r_k and the command u_k actually sent (held
until the next sample, so integrals over u are exact sums). The samples need not
be evenly spaced: a real autopilot's stream comes with gaps (PX4's ATTITUDE at
about 211 Hz when 250 Hz is asked, steps of 4 to 16 ms), and every definition
below goes by the sample times, never by a sample count. Definitions:

=================  =============================================================
``rms``            sqrt( sum e_k^2 dt_k / T ), e = x - r, over the whole window
``ss_error``       signed mean of e over the last 20 % of the window (by time;
                   at least the last sample)
``ss_abs_max``     max |e| over that last 20 %
``energy``         integral of u^2 dt (how the paper's "Energy (J)" reads; its
                   unit is N^2 s for thrust, N^2 m^2 s for torque, not joules)
``control_tv``     total variation sum |u_k - u_(k-1)|, the chattering index
``settling_time_s`` time from the window start after which |e| stays within 2 %
                   of the reference's excursion max |r - x_0|; None if never, or
                   if the excursion is below 1e-3 (nothing to settle from)
``overshoot``      for a constant reference only: largest excursion past it in
                   the direction of travel, as a fraction of |r - x_0|; else None
                   (also for an excursion below 1e-3)
``rotor_energy_j`` mechanical energy the rotors delivered over the window,
                   integral of sum k_m Omega_i^3 dt [J], from the plant
=================  =============================================================

Sample weights dt_k are the gaps to the next sample, i.e. the zero-order hold the
command really had; the last sample holds until ``end_s``, the window's end,
when given (else for the previous gap). T is the sum of the weights.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import NamedTuple

METRIC_NAMES = ("rms", "ss_error", "ss_abs_max", "energy", "control_tv", "settling_time_s", "overshoot", "rotor_energy_j")


class MetricsError(ValueError):
    """The time series cannot be evaluated (too short, unequal lengths, not increasing)."""


class Metrics(NamedTuple):
    rms: float
    ss_error: float
    ss_abs_max: float
    energy: float
    control_tv: float
    settling_time_s: float | None
    overshoot: float | None
    rotor_energy_j: float | None

    def as_dict(self) -> dict[str, float | None]:
        return dict(self._asdict())


def _weights(t: Sequence[float], end_s: float | None) -> list[float]:
    gaps = [t[k + 1] - t[k] for k in range(len(t) - 1)]
    if any(g <= 0.0 for g in gaps):
        raise MetricsError("sample times must be strictly increasing")
    last = end_s - t[-1] if end_s is not None and end_s > t[-1] else gaps[-1]
    return gaps + [last]


def compute(
    t: Sequence[float],
    x: Sequence[float],
    r: Sequence[float],
    u: Sequence[float],
    rotor_energy_j: float | None = None,
    ss_fraction: float = 0.2,
    settle_band: float = 0.02,
    min_excursion: float = 1e-3,
    end_s: float | None = None,
) -> Metrics:
    """Metrics of one channel over the samples given (see the module docstring).

    ``t`` [s] strictly increasing, any spacing; ``end_s`` [s] the end of the
    window the samples cover (the last sample's hold ends there), None: unknown.
    """
    n = len(t)
    if n < 2:
        raise MetricsError(f"need at least 2 samples, got {n}")
    if not (len(x) == len(r) == len(u) == n):
        raise MetricsError(f"t, x, r, u must have equal lengths, got {n}, {len(x)}, {len(r)}, {len(u)}")
    w = _weights(t, end_s)
    e = [xi - ri for xi, ri in zip(x, r)]
    span = sum(w)
    rms = math.sqrt(sum(ei * ei * wi for ei, wi in zip(e, w)) / span)
    energy = sum(ui * ui * wi for ui, wi in zip(u, w))
    tv = sum(abs(u[k] - u[k - 1]) for k in range(1, n))

    t_ss = t[0] + (1.0 - ss_fraction) * (t[-1] + w[-1] - t[0])
    tail = [(ei, wi) for ti, ei, wi in zip(t, e, w) if ti >= t_ss] or [(e[-1], w[-1])]
    tail_w = sum(wi for _, wi in tail)
    ss_error = sum(ei * wi for ei, wi in tail) / tail_w
    ss_abs_max = max(abs(ei) for ei, _ in tail)

    excursion = max(abs(ri - x[0]) for ri in r)
    settling: float | None = None
    if excursion >= min_excursion:
        band = settle_band * excursion
        last_out = None
        for k in range(n - 1, -1, -1):
            if abs(e[k]) > band:
                last_out = k
                break
        if last_out is None:
            settling = 0.0
        elif last_out < n - 1:
            settling = t[last_out + 1] - t[0]

    overshoot: float | None = None
    if excursion >= min_excursion and all(ri == r[0] for ri in r):
        direction = 1.0 if r[0] > x[0] else -1.0
        overshoot = max(0.0, max((xi - r[0]) * direction for xi in x)) / excursion
    return Metrics(rms, ss_error, ss_abs_max, energy, tv, settling, overshoot, rotor_energy_j)
