"""A flight's sampled time series and the metrics of its measured window.

Both paths produce one: the in-process (ideal) runner directly, the full-stack
(sitl) runner from telemetry. One sample per control step, in mission time.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from mission import metrics

METRIC_CHANNELS = ("z", "roll")
_U_INDEX = {"z": 0, "roll": 1, "pitch": 2, "yaw": 3}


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
        eps = 1e-6
        i0 = next((i for i, t in enumerate(self.t) if t >= start_s - eps), len(self.t))
        i1 = next((i for i, t in enumerate(self.t) if t >= end_s - eps), len(self.t))
        return i0, i1

    def metrics(self, start_s: float, end_s: float, rotor_energy_end_j: float | None = None) -> dict[str, metrics.Metrics]:
        """Metrics of the channels in :data:`METRIC_CHANNELS` over [start_s, end_s).

        The rotor energy over the window is the cumulative value at the first
        sample at or after ``end_s`` (or ``rotor_energy_end_j``) minus the value
        at the window's first sample.
        """
        i0, i1 = self.window(start_s, end_s)
        if i1 - i0 < 2:
            raise metrics.MetricsError(f"window [{start_s}, {end_s}) s holds {i1 - i0} samples")
        e_end = self.rotor_energy_j[i1] if i1 < len(self.t) else rotor_energy_end_j
        e_start = self.rotor_energy_j[i0]
        rotor = None if (e_end is None or e_start is None) else e_end - e_start
        t = self.t[i0:i1]
        out = {}
        for c in METRIC_CHANNELS:
            k = _U_INDEX[c]
            out[c] = metrics.compute(t, self.x[c][i0:i1], self.r[c][i0:i1], [u[k] for u in self.u[i0:i1]], rotor)
        return out
