"""The plant's optional truth publisher over Zenoh (off unless asked for).

Key ``uav/<sysid>/plant/truth``, one JSON object per control tick (Zenoh encoding
``application/json``; floats in shortest round-trip form, non-finite ones as
``null``), in the paper's frame (world z up, body FLU)::

    {"seq": 0, "t_boot_ms": 12345,
     "position_m": [x, y, z], "velocity_m_s": [vx, vy, vz],
     "euler_rad": [roll, pitch, yaw], "rates_rad_s": [p, q, r],
     "rotors_rad_s": [w1, w2, w3, w4], "rotor_energy_j": 347.6,
     "wind": [ax, ay, az, alpha_roll, alpha_pitch, alpha_yaw],
     "armed": true, "mode": "OFFBOARD"}

``seq`` counts the truth samples this publisher sent (0, 1, 2, ...); ``t_boot_ms``
is the plant's time_boot_ms, the clock the companion's step samples carry, so a
subscriber aligns the two by it. ``rotor_energy_j`` is the cumulative mechanical
energy the rotors delivered since the plant started [J]; ``wind`` the disturbance
accelerations being applied: world x, y, z [m/s^2] then body roll, pitch, yaw
[rad/s^2]; ``mode`` the emulated autopilot's mode name.

Use :func:`truth_from_vehicle` (or :func:`truth_sample` from plain values) to build
the dict and :meth:`PlantTelemetry.truth` to publish it; ``truth()`` never blocks:
it queues the dict for a background thread that encodes and puts it (queue full:
the oldest sample is dropped and counted; puts use ``CongestionControl.BLOCK``).

The companion's ``companion.telemetry`` owns the key space and documents every key;
this package may not import it, so :func:`session_config` here repeats the
companion's in minimal form. By default the session is a peer with multicast
scouting off that listens on ``tcp/127.0.0.1:7448`` and connects to the companion's
``tcp/127.0.0.1:7447``; given endpoints or a JSON5 config file replace that.
"""

from __future__ import annotations

import collections
import json
import logging
import math
import threading
from collections.abc import Sequence
from typing import Any

import zenoh

from sitl_plant.vehicle import Vehicle

log = logging.getLogger(__name__)

LISTEN_DEFAULT = ("tcp/127.0.0.1:7448",)
CONNECT_DEFAULT = ("tcp/127.0.0.1:7447",)

TRUTH_SCHEMA: dict[str, Any] = {
    "$schema": "https://json-schema.org/draft/2020-12/schema",
    "title": "plant.truth",
    "type": "object",
    "properties": {
        "seq": {"type": "integer"},
        "t_boot_ms": {"type": "integer"},
        **{name: {"type": "array", "items": {"type": ["number", "null"]}, "minItems": n, "maxItems": n}
           for name, n in (("position_m", 3), ("velocity_m_s", 3), ("euler_rad", 3), ("rates_rad_s", 3),
                           ("rotors_rad_s", 4), ("wind", 6))},
        "rotor_energy_j": {"type": ["number", "null"]},
        "armed": {"type": "boolean"},
        "mode": {"type": "string"},
    },
    "required": ["t_boot_ms"],
}
"""The truth sample as a JSON Schema (draft 2020-12), for MCAP and Foxglove channels."""


def truth_key(sysid: int) -> str:
    return f"uav/{sysid}/plant/truth"


def truth_sample(
    t_boot_ms: int,
    position_m: Sequence[float],
    velocity_m_s: Sequence[float],
    euler_rad: Sequence[float],
    rates_rad_s: Sequence[float],
    rotors_rad_s: Sequence[float],
    rotor_energy_j: float,
    wind: Sequence[float],
    armed: bool,
    mode: str,
) -> dict[str, Any]:
    """The truth sample of the module docstring from plain values (paper frame, SI)."""
    return {
        "t_boot_ms": int(t_boot_ms),
        "position_m": [float(v) for v in position_m],
        "velocity_m_s": [float(v) for v in velocity_m_s],
        "euler_rad": [float(v) for v in euler_rad],
        "rates_rad_s": [float(v) for v in rates_rad_s],
        "rotors_rad_s": [float(v) for v in rotors_rad_s],
        "rotor_energy_j": float(rotor_energy_j),
        "wind": [float(v) for v in wind],
        "armed": bool(armed),
        "mode": str(mode),
    }


def truth_from_vehicle(v: Vehicle, t_boot_ms: int, armed: bool, mode: str) -> dict[str, Any]:
    """The truth sample of ``v`` now, with the wind it applies at its current time."""
    t0 = v.wind_start_s
    blowing = not v.wind.is_calm and t0 is not None and v.t_s >= t0
    wind = v.wind.accel(v.t_s - t0) if blowing else (0.0,) * 6
    return truth_sample(t_boot_ms, v.position_m, v.velocity_m_s, v.euler_rad, v.rates_rad_s,
                        v.rotor_speeds_rad_s, v.rotor_energy_j, wind, armed, mode)


def _encode(value: dict[str, Any]) -> bytes:
    try:
        return json.dumps(value, allow_nan=False).encode()
    except ValueError:
        clean = {k: ([None if isinstance(x, float) and not math.isfinite(x) else x for x in v]
                     if isinstance(v, list) else (None if isinstance(v, float) and not math.isfinite(v) else v))
                 for k, v in value.items()}
        return json.dumps(clean, allow_nan=False).encode()


def session_config(connect: Sequence[str] = (), listen: Sequence[str] = (),
                   config_file: str | None = None) -> zenoh.Config:
    """Peer, multicast scouting off, the plant's loopback defaults; or the file/endpoints given.

    Raises ValueError for an unreadable file or a malformed endpoint.
    """
    try:
        if config_file:
            conf = zenoh.Config.from_file(str(config_file))
        else:
            conf = zenoh.Config()
            conf.insert_json5("mode", '"peer"')
            conf.insert_json5("scouting/multicast/enabled", "false")
        if connect or listen or not config_file:
            use_defaults = not (connect or listen)
            conf.insert_json5("connect/endpoints", json.dumps(list(CONNECT_DEFAULT if use_defaults else connect)))
            conf.insert_json5("listen/endpoints", json.dumps(list(LISTEN_DEFAULT if use_defaults else listen)))
    except zenoh.ZError as exc:
        raise ValueError(f"zenoh config: {str(exc).split(' at /', 1)[0]}") from exc
    return conf


class PlantTelemetry:
    """Publishes truth samples on ``uav/<sysid>/plant/truth`` without blocking the caller.

    Raises ValueError for a bad configuration and RuntimeError if the session
    cannot be opened. ``queue_size``: samples held before the oldest is dropped.
    """

    def __init__(self, sysid: int, connect: Sequence[str] = (), listen: Sequence[str] = (),
                 config_file: str | None = None, queue_size: int = 4096) -> None:
        conf = session_config(connect, listen, config_file)
        try:
            self._session = zenoh.open(conf)
        except zenoh.ZError as exc:
            raise RuntimeError(f"cannot open zenoh session: {str(exc).split(' at /', 1)[0]}") from exc
        self._pub = self._session.declare_publisher(
            truth_key(sysid), encoding=zenoh.Encoding.APPLICATION_JSON,
            congestion_control=zenoh.CongestionControl.BLOCK, reliability=zenoh.Reliability.RELIABLE)
        self._queue: collections.deque[dict[str, Any]] = collections.deque(maxlen=queue_size)
        self._seq = 0
        self.published = 0
        """Samples put on Zenoh."""
        self.bad = 0
        """Samples that could not be encoded or put."""
        self._wake = threading.Event()
        self._closing = False
        self._thread = threading.Thread(target=self._drain, name="plant-truth", daemon=True)
        self._thread.start()
        log.info("truth telemetry on %s", truth_key(sysid))

    @property
    def dropped(self) -> int:
        """Samples lost to queue overflow (or still queued when closed)."""
        return self._seq - self.published - self.bad - len(self._queue)

    def truth(self, sample: dict[str, Any]) -> None:
        """Queue one truth sample (it gets the next ``seq``); returns at once."""
        if self._closing:
            return
        sample["seq"] = self._seq
        self._seq += 1
        self._queue.append(sample)
        if not self._wake.is_set():
            self._wake.set()

    def _drain(self) -> None:
        while True:
            self._wake.wait()
            self._wake.clear()
            while self._queue:
                try:
                    self._pub.put(_encode(self._queue.popleft()))
                    self.published += 1
                except (TypeError, ValueError, zenoh.ZError) as exc:
                    self.bad += 1
                    log.warning("truth sample not published: %s", exc)
            if self._closing:
                return

    def monitors(self, timeout_s: float = 1.0) -> list[str]:
        """Liveliness keys ``uav/monitor/<role>/<zid>`` of the subscriber processes this session reaches."""
        replies = self._session.liveliness().get("uav/monitor/**", timeout=timeout_s)
        return sorted(str(r.ok.key_expr) for r in replies if r.ok is not None)

    def close(self, flush_timeout_s: float = 2.0) -> None:
        """Publish what is queued (for up to ``flush_timeout_s`` s), then close the session."""
        if self._closing:
            return
        self._closing = True
        self._wake.set()
        self._thread.join(flush_timeout_s)
        self._queue.clear()
        log.info("truth telemetry closed: %d published, %d dropped, %d bad", self.published, self.dropped, self.bad)
        self._session.close()
