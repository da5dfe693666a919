"""Statistics of the real-PX4 recordings, and the same statistics of what the plant sends.

One function computes each statistic, from the recordings and from the plant alike:
:func:`stream_timing` (ATTITUDE / LOCAL_POSITION_NED delivery) and :func:`error_stats`
(estimate minus truth). Readers for the recordings' files sit beside them.
"""

from __future__ import annotations

import os
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

PX4_SIH = Path(os.environ.get("REFERENCE_AUTOPILOTS", "/work/shared/reference-autopilots")) / "px4-sih"
"""The PX4 SITL (SIH) recordings (override the parent folder with $REFERENCE_AUTOPILOTS)."""
STEPS_MS = (4, 8, 12, 16)


@dataclass(frozen=True)
class StreamTiming:
    """Delivery of ATTITUDE and LOCAL_POSITION_NED, per second of ``time_boot_ms``."""

    attitude_hz: float
    step_share: dict[int, float]
    """Share of consecutive ATTITUDE stamps this many ms apart (4, 8, 12, 16)."""
    position_hz: float
    same_stamp_share: float
    """Share of ATTITUDE stamps that a LOCAL_POSITION_NED has too."""


def stream_timing(attitude_ms: Sequence[int], position_ms: Sequence[int]) -> StreamTiming:
    """The statistics of two stamp sequences (each at least two stamps, in order)."""
    att = np.asarray(attitude_ms, dtype=np.int64)
    pos = np.asarray(position_ms, dtype=np.int64)
    if len(att) < 2 or len(pos) < 2:
        raise ValueError(f"need two stamps of each at least, got {len(att)} ATTITUDE and {len(pos)} positions")
    steps = Counter(np.diff(att).tolist())
    n = len(att) - 1
    return StreamTiming(
        attitude_hz=n / ((att[-1] - att[0]) / 1000.0),
        step_share={s: steps.get(s, 0) / n for s in STEPS_MS},
        position_hz=(len(pos) - 1) / ((pos[-1] - pos[0]) / 1000.0),
        same_stamp_share=float(np.isin(att, pos).mean()),
    )


def position_ages(sequence: Sequence[tuple[str, int]]) -> dict[int, float]:
    """Share of ATTITUDE by the age [ms] of the newest LOCAL_POSITION_NED received before
    it (or in its datagram), from (type, time_boot_ms) in arrival order."""
    ages: Counter[int] = Counter()
    newest = None
    for kind, stamp in sequence:
        if kind == "LOCAL_POSITION_NED":
            newest = stamp
        elif kind == "ATTITUDE" and newest is not None:
            ages[stamp - newest] += 1
    n = sum(ages.values())
    if n == 0:
        raise ValueError("no ATTITUDE after a LOCAL_POSITION_NED")
    return {age: count / n for age, count in sorted(ages.items())}


def stamp_ms(msg: object) -> int:
    """A message's time_boot_ms, or its time_usec in ms."""
    t = getattr(msg, "time_boot_ms", None)
    return int(t) if t is not None else int(msg.time_usec) // 1000


def step_shares(stamps: Sequence[int]) -> dict[int, float]:
    """Share of each step [ms] between consecutive stamps."""
    steps = Counter(np.diff(np.asarray(stamps, dtype=np.int64)).tolist())
    n = sum(steps.values())
    return {s: c / n for s, c in sorted(steps.items())}


def tlog_sequence(path: Path, window: str,
                  types: Sequence[str] = ("ATTITUDE", "LOCAL_POSITION_NED")) -> list[tuple[str, int]]:
    """(type, stamp [ms]) of the messages of ``types`` in arrival order (``window`` as for
    :func:`tlog_stamps`)."""
    if window not in ("requested", "default", "all"):
        raise ValueError(f"window must be 'requested', 'default' or 'all', got {window!r}")
    os.environ["MAVLINK20"] = "1"
    from pymavlink import mavutil

    log = mavutil.mavlink_connection(str(path))
    out: list[tuple[str, int]] = []
    try:
        while (m := log.recv_match()) is not None:
            t = m.get_type()
            if t == "COMMAND_ACK":
                if window == "default":
                    break
                if m.command == 511 and window == "requested":
                    out = []
            elif t in types:
                out.append((t, stamp_ms(m)))
    finally:
        log.close()
    return out


def tlog_stamps(path: Path, window: str) -> dict[str, list[int]]:
    """``time_boot_ms`` of ATTITUDE and LOCAL_POSITION_NED in a tlog, per type.

    ``window``: ``"requested"`` - after the last SET_MESSAGE_INTERVAL acknowledgement
    (the rates the companion asked for in force); ``"default"`` - before the first
    acknowledgement of any command (PX4's default rates); ``"all"`` - the whole file.
    """
    out: dict[str, list[int]] = {"ATTITUDE": [], "LOCAL_POSITION_NED": []}
    for kind, stamp in tlog_sequence(path, window):
        out[kind].append(stamp)
    return out


def recorded_position_ages(name: str = "paper-z-step") -> dict[int, float]:
    """:func:`position_ages` of a recording with the companion's rates in force."""
    return position_ages(tlog_sequence(PX4_SIH / f"{name}-autopilot-to-companion.tlog", "requested"))


def recorded_timing(name: str = "paper-z-step", window: str = "requested") -> StreamTiming:
    """:func:`stream_timing` of a recording's autopilot-to-companion tlog."""
    s = tlog_stamps(PX4_SIH / f"{name}-autopilot-to-companion.tlog", window)
    return stream_timing(s["ATTITUDE"], s["LOCAL_POSITION_NED"])


@dataclass(frozen=True)
class ErrorStats:
    mean: float
    std: float
    corr_s: float
    """Lag at which the autocorrelation first falls below 1/e [s]."""


def error_stats(err: Sequence[float], dt_s: float) -> ErrorStats:
    """Mean, standard deviation and 1/e correlation time of an evenly sampled error."""
    x = np.asarray(err, dtype=float)
    if len(x) < 10:
        raise ValueError(f"need at least 10 samples, got {len(x)}")
    d = x - x.mean()
    n = len(d)
    f = np.fft.rfft(d, 2 * n)
    acf = np.fft.irfft(f * np.conj(f))[:n]
    acf /= acf[0]
    below = np.nonzero(acf < np.exp(-1.0))[0]
    corr = below[0] * dt_s if len(below) else n * dt_s
    return ErrorStats(float(x.mean()), float(x.std()), float(corr))


def recorded_altitude_error(names: Sequence[str] = ("paper-z-step", "paper-roll-step",
                                                    "px4-own-hold-and-attitude-step"),
                            min_alt_m: float = 0.3) -> ErrorStats:
    """In-flight (truth above ``min_alt_m``) altitude error of the estimate-vs-truth files:
    each statistic averaged over the files."""
    stats = []
    for name in names:
        d = np.genfromtxt(PX4_SIH / f"{name}-estimate-vs-truth.csv", delimiter=",", names=True)
        fl = d["z_up_truth_m"] > min_alt_m
        err = (d["z_up_estimate_m"] - d["z_up_truth_m"])[fl]
        stats.append(error_stats(err, float(np.median(np.diff(d["t_boot_s"])))))
    return ErrorStats(*(float(np.mean([getattr(s, f) for s in stats])) for f in ("mean", "std", "corr_s")))


def recorded_roll_error(names: Sequence[str] = ("paper-z-step", "paper-roll-step",
                                                "px4-own-hold-and-attitude-step")) -> ErrorStats:
    """Roll error of the estimate-vs-truth files, each statistic averaged over the files."""
    stats = []
    for name in names:
        d = np.genfromtxt(PX4_SIH / f"{name}-estimate-vs-truth.csv", delimiter=",", names=True)
        stats.append(error_stats(d["roll_estimate_rad"] - d["roll_truth_rad"],
                                 float(np.median(np.diff(d["t_boot_s"])))))
    return ErrorStats(*(float(np.mean([getattr(s, f) for s in stats])) for f in ("mean", "std", "corr_s")))


SF_ALT_LAGS_S = (0.008, 0.08, 1.0)
"""Lags of the altitude error's structure function compared with the recordings [s]."""
SF_ROLL_LAGS_S = (0.008, 0.04, 0.08, 0.2, 1.0)
"""Lags of the roll error's structure function compared with the recordings [s]."""


@dataclass(frozen=True)
class Roughness:
    """High-frequency statistics of the estimate's error (what the vehicle is made to follow)."""

    alt_sf_m: dict[float, float]
    """Altitude error's structure function: std of e(t + lag) - e(t) [m], per lag [s]."""
    vz_diff_std_m_s: float
    """Std of the vertical velocity error's step-to-step change [m/s]."""
    roll_sf_rad: dict[float, float]
    """Roll error's structure function [rad], per lag [s]."""


def structure_function(err: Sequence[float], dt_s: float, lags_s: Sequence[float]) -> dict[float, float]:
    """Std of ``err[i + k] - err[i]`` for each lag (``k`` = lag / dt, rounded, at least 1)
    of an evenly sampled error; the record must be longer than the longest lag."""
    x = np.asarray(err, dtype=float)
    out = {}
    for lag in lags_s:
        k = max(1, round(lag / dt_s))
        if k >= len(x) - 1:
            raise ValueError(f"lag {lag} s is not shorter than the record ({len(x)} samples of {dt_s} s)")
        out[lag] = float(np.std(x[k:] - x[:-k]))
    return out


def roughness(alt_err_m: Sequence[float], vz_err_m_s: Sequence[float], roll_err_rad: Sequence[float],
              dt_s: float) -> Roughness:
    """:class:`Roughness` of evenly sampled altitude, vertical velocity and roll errors."""
    return Roughness(structure_function(alt_err_m, dt_s, SF_ALT_LAGS_S),
                     float(np.std(np.diff(np.asarray(vz_err_m_s, dtype=float)))),
                     structure_function(roll_err_rad, dt_s, SF_ROLL_LAGS_S))


def recorded_roughness(names: Sequence[str] = ("paper-z-step", "paper-roll-step",
                                               "px4-own-hold-and-attitude-step"),
                       min_alt_m: float = 0.3) -> Roughness:
    """:func:`roughness` of the estimate-vs-truth files, each statistic averaged over the
    files. Altitude and vertical velocity from the first to the last sample in flight
    (truth above ``min_alt_m``); the true vertical velocity is the truth's central
    difference (SIH's truth is smooth at 8 ms)."""
    per_file = []
    for name in names:
        d = np.genfromtxt(PX4_SIH / f"{name}-estimate-vs-truth.csv", delimiter=",", names=True)
        t = d["t_boot_s"]
        air = np.nonzero(d["z_up_truth_m"] > min_alt_m)[0]
        fl = slice(air[0], air[-1] + 1)
        alt = d["z_up_estimate_m"] - d["z_up_truth_m"]
        vz = -d["vz_ned_estimate_m_s"] - np.gradient(d["z_up_truth_m"], t)
        per_file.append(roughness(alt[fl], vz[fl], d["roll_estimate_rad"] - d["roll_truth_rad"],
                                  float(np.median(np.diff(t)))))
    return Roughness({lag: float(np.mean([r.alt_sf_m[lag] for r in per_file])) for lag in SF_ALT_LAGS_S},
                     float(np.mean([r.vz_diff_std_m_s for r in per_file])),
                     {lag: float(np.mean([r.roll_sf_rad[lag] for r in per_file])) for lag in SF_ROLL_LAGS_S})
