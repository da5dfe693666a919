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
[rad/s^2] (zeros while the air is calm); ``mode`` the emulated autopilot's mode name.

Once per control tick, when the tick's ATTITUDE goes out, the plant calls
``telemetry.truth(truth_from_vehicle(vehicle, time_boot_ms, armed, mode))`` with
that ATTITUDE's time_boot_ms (or builds the dict from plain values with
:func:`truth_sample`). ``truth()`` never blocks: it queues the dict, which belongs
to the publisher from then on, for a background thread that encodes and puts it
(queue full: the new sample is dropped and counted; puts use
``CongestionControl.BLOCK``, as the companion's publisher does). Every put carries
Zenoh ``source_info`` (the publisher's id and the sample's ``seq``), by which the
subscribers admit one publisher per key.

The companion's ``companion.telemetry`` owns the key space and documents every key;
this package may not import it, so :func:`session_config` here repeats the
companion's in minimal form. By default the session is a peer with multicast
scouting off that listens on ``tcp/127.0.0.1:7448`` and connects to the companion's
``tcp/127.0.0.1:7447``; a JSON5 config file is merged with that (what it leaves unset
takes the defaults) and given endpoints replace the file's.
"""

from __future__ import annotations

import json
import logging
import math
import queue
import threading
import time
from collections.abc import Sequence
from typing import Any

import zenoh

from sitl_plant.vehicle import Vehicle

log = logging.getLogger(__name__)

BURST_S = 1e-2
"""How long the publishing thread waits after being woken before it encodes and puts [s]: the
samples of that time go out as one burst, so the subscribers wake once per burst, not per tick."""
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
    return truth_sample(t_boot_ms, v.position_m, v.velocity_m_s, v.euler_rad, v.rates_rad_s,
                        v.rotor_speeds_rad_s, v.rotor_energy_j, v.wind_now, armed, mode)


def _finite(v: Any) -> Any:
    return None if isinstance(v, float) and not math.isfinite(v) else v


def _encode(value: dict[str, Any]) -> bytes:
    """JSON bytes of a (flat) truth sample, non-finite floats as null."""
    try:
        return json.dumps(value, allow_nan=False).encode()
    except ValueError:
        clean = {k: [_finite(x) for x in v] if isinstance(v, list) else _finite(v) for k, v in value.items()}
        return json.dumps(clean, allow_nan=False).encode()


_ZENOH_DEFAULT_LISTEN = zenoh.Config().get_json("listen/endpoints")


def session_config(connect: Sequence[str] = (), listen: Sequence[str] = (),
                   config_file: str | None = None) -> zenoh.Config:
    """As ``companion.telemetry.session_config`` with the plant's loopback defaults.

    The file is the base; what it leaves unset (mode, multicast scouting, endpoints)
    takes the defaults; given endpoints override the file's.
    Raises ValueError for an unreadable file or a malformed endpoint.
    """
    try:
        conf = zenoh.Config.from_file(str(config_file)) if config_file else zenoh.Config()
        if conf.get_json("mode") == "null":
            conf.insert_json5("mode", '"client"' if len(connect) == 1 and not listen else '"peer"')
        if conf.get_json("scouting/multicast/enabled") == "null":
            conf.insert_json5("scouting/multicast/enabled", "false")
        file_endpoints = bool(config_file) and (conf.get_json("listen/endpoints") != _ZENOH_DEFAULT_LISTEN
                                                or json.loads(conf.get_json("connect/endpoints")) != [])
        if connect or listen or not file_endpoints:
            use_defaults = not (connect or listen)
            conf.insert_json5("connect/endpoints", json.dumps(list(CONNECT_DEFAULT if use_defaults else connect)))
            conf.insert_json5("listen/endpoints", json.dumps(list(LISTEN_DEFAULT if use_defaults else listen)))
    except zenoh.ZError as exc:
        raise ValueError(f"zenoh config: {str(exc).split(' at /', 1)[0]}") from exc
    return conf


class PlantTelemetry:
    """Publishes truth samples on ``uav/<sysid>/plant/truth`` without blocking the caller.

    Raises ValueError for a bad configuration and RuntimeError if the session
    cannot be opened. ``queue_size``: samples that may wait for the publishing
    thread; beyond, new ones are dropped and counted.
    """

    def __init__(self, sysid: int, connect: Sequence[str] = (), listen: Sequence[str] = (),
                 config_file: str | None = None, queue_size: int = 4096) -> None:
        conf = session_config(connect, listen, config_file)
        try:
            self._session = zenoh.open(conf)
        except zenoh.ZError as exc:
            text = str(exc).split(' at /', 1)[0]
            if "in use" in text:
                text += " (another process listens there: stop it, or choose another endpoint with --zenoh-listen)"
            raise RuntimeError(f"cannot open zenoh session: {text}") from exc
        self._pub = self._session.declare_publisher(
            truth_key(sysid), encoding=zenoh.Encoding.APPLICATION_JSON,
            congestion_control=zenoh.CongestionControl.BLOCK, reliability=zenoh.Reliability.RELIABLE)
        self._queue: queue.SimpleQueue[dict[str, Any] | None] = queue.SimpleQueue()
        self._queue_size = queue_size
        self._seq = 0
        self._closing = False
        self.published = 0
        """Samples put on Zenoh."""
        self.dropped = 0
        """Samples dropped: the queue was full, or they were still unsent at close."""
        self.bad = 0
        """Samples that could not be encoded or put."""
        self._thread = threading.Thread(target=self._drain, name="plant-truth", daemon=True)
        self._thread.start()
        log.info("truth telemetry on %s", truth_key(sysid))

    def truth(self, sample: dict[str, Any]) -> None:
        """Queue one truth sample (it gets the next ``seq``); returns at once."""
        if self._closing:
            return
        sample["seq"] = self._seq
        self._seq += 1
        if self._queue.qsize() >= self._queue_size:
            self.dropped += 1
            return
        self._queue.put(sample)

    def _drain(self) -> None:
        while (sample := self._queue.get()) is not None:
            time.sleep(BURST_S)  # collect a burst, as the companion's publisher does
            while sample is not None:
                try:
                    self._pub.put(_encode(sample), source_info=zenoh.SourceInfo(self._pub.id, sample["seq"] & 0xFFFFFFFF))
                    self.published += 1
                except (TypeError, ValueError, zenoh.ZError) as exc:
                    self.bad += 1
                    log.warning("truth sample not published: %s", exc)
                try:
                    sample = self._queue.get_nowait()
                except queue.Empty:
                    break
            if sample is None:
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
        self._queue.put(None)
        self._thread.join(flush_timeout_s)
        if self._thread.is_alive():
            self.dropped = self._seq - self.published - self.bad
        log.info("truth telemetry closed: %d published, %d dropped, %d bad", self.published, self.dropped, self.bad)
        self._session.close()
