"""A flight's sampled time series and the metrics of its measured window.

Both paths produce one: the in-process (ideal) runner directly, the full-stack
(sitl) runner from telemetry. One sample per control step, in mission time; the
steps need not be evenly spaced (on the sitl path with the px4 profile they follow
PX4's ATTITUDE stream, with gaps), and the metrics go by the sample times.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from mission import metrics

METRIC_CHANNELS = ("z", "roll")
_U_INDEX = {"z": 0, "roll": 1, "pitch": 2, "yaw": 3}
_EPS_S = 1e-6
"""Slack on sample times [s] at the window's edges."""


@dataclass
class Trace:
    """Columns of a flight, one row per control step.

    ``x``/``r`` hold the measured output and its reference per channel; ``u`` the
    command sent, U1 [N] and U2..U4 [N m]; ``rotor_energy_j`` the plant's
    cumulative rotor energy at each sample (None where unknown).
    """

    t: list[float] = field(default_factory=list)
    x: dict[str, list[float]] = field(default_factory=lambda: {c: [] for c in _U_INDEX})
    r: dict[str, list[float]] = field(default_factory=lambda: {c: [] for c in _U_INDEX})
    u: list[tuple[float, float, float, float]] = field(default_factory=list)
    rotor_energy_j: list[float | None] = field(default_factory=list)

    def append(self, t: float, x: dict[str, float], r: dict[str, float], u: tuple[float, float, float, float],
               rotor_energy_j: float | None) -> None:
        self.t.append(t)
        for c in _U_INDEX:
            self.x[c].append(x[c])
            self.r[c].append(r[c])
        self.u.append(u)
        self.rotor_energy_j.append(rotor_energy_j)

    def window(self, start_s: float, end_s: float) -> tuple[int, int]:
        """Index range [i0, i1) of the samples with start_s <= t < end_s (with 1 us slack)."""
        i0 = next((i for i, t in enumerate(self.t) if t >= start_s - _EPS_S), len(self.t))
        i1 = next((i for i, t in enumerate(self.t) if t >= end_s - _EPS_S), len(self.t))
        return i0, i1

    def metrics(self, start_s: float, end_s: float, rotor_energy_end_j: float | None = None) -> dict[str, metrics.Metrics]:
        """Metrics of the channels in :data:`METRIC_CHANNELS` over [start_s, end_s).

        The samples may come at any spacing. Each holds until the next one (its
        command was in force that long), the last until ``end_s``; when the first
        sample in the window comes after ``start_s``, the one before it (which was
        in force at ``start_s``) stands for the stretch up to it, so every
        integral covers the window's time exactly, whatever the sample times.

        The rotor energy over the window is the cumulative value at the first
        sample at or after ``end_s`` (or ``rotor_energy_end_j``) minus the value
        at the window's first sample.
        """
        i0, i1 = self.window(start_s, end_s)
        lead = 0 < i0 < len(self.t) and self.t[i0] > start_s + _EPS_S
        j0 = i0 - 1 if lead else i0
        if i1 - j0 < 2:
            raise metrics.MetricsError(f"window [{start_s}, {end_s}) s holds {i1 - i0} samples")
        e_end = self.rotor_energy_j[i1] if i1 < len(self.t) else rotor_energy_end_j
        e_start = self.rotor_energy_j[i0] if i0 < len(self.t) else None
        rotor = None if (e_end is None or e_start is None) else e_end - e_start
        t = ([start_s] if lead else []) + self.t[i0:i1]
        out = {}
        for c in METRIC_CHANNELS:
            k = _U_INDEX[c]
            out[c] = metrics.compute(t, self.x[c][j0:i1], self.r[c][j0:i1], [u[k] for u in self.u[j0:i1]], rotor,
                                     end_s=end_s)
        return out
