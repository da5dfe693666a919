"""The plant's optional truth publisher over Zenoh (off unless asked for).

Key ``uav/<sysid>/plant/truth``, one JSON object per control tick: the sample and
its schema are :mod:`mavwire.schema`'s (the true state in the paper's frame, world z
up, body FLU).

Once per control tick, when the tick's ATTITUDE goes out, the plant calls
``telemetry.truth(truth_from_vehicle(vehicle, time_boot_ms, armed, mode))`` with
that ATTITUDE's time_boot_ms (or builds the dict from plain values with
:func:`truth_sample`). ``truth()`` never blocks: it queues the dict, which belongs
to the publisher from then on, for a background thread that encodes and puts the
samples of each :data:`~mavwire.zenoh_session.BURST_S` as one burst (queue full: the new sample is dropped and counted; puts use
``CongestionControl.BLOCK``, as the companion's publisher does). Every put carries
Zenoh ``source_info`` (the publisher's id and the sample's ``seq``), by which the
subscribers admit one publisher per key.

The session is configured by :func:`mavwire.zenoh_session.session_config`: by default
a peer with multicast scouting off that listens on
:data:`~mavwire.schema.PLANT_ENDPOINT` (``tcp/127.0.0.1:7448``) and connects to the
companion's :data:`~mavwire.schema.COMPANION_ENDPOINT` (``tcp/127.0.0.1:7447``); a
JSON5 config file is merged with that (what it leaves unset takes the defaults) and
given endpoints replace the file's.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from typing import Any

import zenoh

from mavwire.schema import COMPANION_ENDPOINT, PLANT_ENDPOINT, truth_key
from mavwire.zenoh_session import (
    DEFAULT_QUEUE_SIZE,
    JSON_ENCODING,
    BackgroundPublisher,
    Channel,
    open_session,
)
from mavwire.zenoh_session import session_config as wire_session_config
from sitl_plant.vehicle import Vehicle

log = logging.getLogger(__name__)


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
    """The truth sample (:mod:`mavwire.schema`, ``plant/truth``) from plain values (paper frame, SI)."""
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


def session_config(connect: Sequence[str] = (), listen: Sequence[str] = (),
                   config_file: str | None = None) -> zenoh.Config:
    """:func:`mavwire.zenoh_session.session_config` with the plant's loopback defaults (listen
    on :data:`~mavwire.schema.PLANT_ENDPOINT`, connect to the companion's
    :data:`~mavwire.schema.COMPANION_ENDPOINT`). Raises TelemetryError as that does."""
    return wire_session_config(connect, listen, config_file, default_connect=(COMPANION_ENDPOINT,),
                               default_listen=(PLANT_ENDPOINT,))


class PlantTelemetry:
    """Publishes truth samples on ``uav/<sysid>/plant/truth`` without blocking the caller.

    Raises :class:`mavwire.errors.TelemetryError` for a bad configuration or if the
    session cannot be opened. ``queue_size``: samples that may wait for the publishing
    thread; beyond, new ones are dropped and counted.
    """

    def __init__(self, sysid: int, connect: Sequence[str] = (), listen: Sequence[str] = (),
                 config_file: str | None = None, queue_size: int = DEFAULT_QUEUE_SIZE) -> None:
        self._session = open_session(session_config(connect, listen, config_file))
        pub = self._session.declare_publisher(
            truth_key(sysid), encoding=JSON_ENCODING,
            congestion_control=zenoh.CongestionControl.BLOCK, reliability=zenoh.Reliability.RELIABLE)
        self._channel = Channel(pub, "truth", sn_field="seq")
        self._seq = 0
        self._publisher = BackgroundPublisher("plant-truth", queue_size)
        log.info("truth telemetry on %s", truth_key(sysid))

    @property
    def published(self) -> int:
        """Samples put on Zenoh."""
        return self._channel.published

    @property
    def dropped(self) -> int:
        """Samples dropped: the queue was full, or they were still unsent at close."""
        ch = self._channel
        return ch.dropped + (max(0, ch.unsent) if self._publisher.closing else 0)

    @property
    def bad(self) -> int:
        """Samples that could not be encoded or put."""
        return self._channel.bad

    def truth(self, sample: dict[str, Any]) -> None:
        """Queue one truth sample (it gets the next ``seq``); returns at once."""
        if self._publisher.closing:
            return
        sample["seq"] = self._seq
        self._seq += 1
        self._publisher.offer(self._channel, sample)

    def monitors(self, timeout_s: float = 1.0) -> list[str]:
        """Liveliness keys ``uav/monitor/<role>/<zid>`` of the subscriber processes this session reaches."""
        replies = self._session.liveliness().get("uav/monitor/**", timeout=timeout_s)
        return sorted(str(r.ok.key_expr) for r in replies if r.ok is not None)

    def close(self, flush_timeout_s: float = 2.0) -> None:
        """Publish what is queued (for up to ``flush_timeout_s`` s), then close the session."""
        if self._publisher.closing:
            return
        self._publisher.close(flush_timeout_s)
        log.info("truth telemetry closed: %d published, %d dropped, %d bad", self.published, self.dropped, self.bad)
        self._session.close()
