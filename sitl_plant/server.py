"""The flight-controller emulator's runtime: links, clock, streams and message handling.

One thread, one loop: every physics step (1 ms of simulated time) the loop reads
what has arrived on every link, advances the autopilot and the vehicle, and sends
what is due. Clocks (see docs/protocol.md):

* ``realtime`` - step k runs at wall time ``t0 + k dt``;
* ``speedup`` - the same, N times faster;
* ``lockstep`` - after sending ATTITUDE on the API link (the first link), wait
  for the SET_ATTITUDE_TARGET that echoes its time_boot_ms, or for the wall-clock
  timeout, then go on at once. Before the first setpoint, and after a timeout,
  it runs in realtime. What the API link sends is handled in the order it was
  sent, each message at the tick whose answer follows it (while that tick waits),
  however the datagrams were grouped or timed: a run is a function of the seed
  and of the sequence of messages, not of the wall clock.
"""

from __future__ import annotations

import gc
import logging
import math
import os
import selectors
import struct
import time
from collections import deque
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from mavwire import cpu
from mavwire.codec import Encoder, InputStats, mavlink
from mavwire.errors import WireInputError
from mavwire.link import Endpoint, UdpLink
from mavwire.signing import KEY_LEN, Signer, store_key
from sitl_plant import autopilot as apm
from sitl_plant import frames, kernel, protocol, px4timing
from sitl_plant.airframe import ParameterError
from sitl_plant.autopilot import AttitudeTarget, Autopilot, CommandResult
from sitl_plant.disturbance import AXES, AxisModel, Sine, Sum, Turbulence, Wind
from sitl_plant.estimator import AttitudeEstimate, Estimator, PositionEstimate
from sitl_plant.faults import LinkFault, LinkFaults, RotorFault, SensorFault, SensorFaults, faults_of_link
from sitl_plant.mavlink_io import DatagramDecoder, MAVLinkMessage
from sitl_plant.messages import DEFAULT_RATES_HZ, IDEAL_RATES_HZ, REQUEST_ONLY, STREAMS, MessageFactory
from sitl_plant.parameters import BY_NAME, FAULT_PARAMS, INT32, LINK_FAULT_PARAMS, SIM_FIELDS, WIND_PARAMS, ParamTable
from sitl_plant.protocol import Deferred, MissionManager, PeerState
from sitl_plant.telemetry import truth_from_vehicle
from sitl_plant.vehicle import Vehicle

log = logging.getLogger(__name__)

PHYSICS_DT_S = 1e-3
ATTITUDE_ID = mavlink.MAVLINK_MSG_ID_ATTITUDE
LOCAL_POSITION_ID = mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED
COMPID = 1
PROFILES = ("px4", "ideal")
"""Realism profiles (docs/protocol.md): ``px4`` - PX4 SITL's stream timing, default streams
and an estimate with EKF2's error; ``ideal`` - exact stream grids and the truth."""
PX4_TOPIC_OF: dict[int, str] = {
    ATTITUDE_ID: px4timing.IMU, mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: px4timing.IMU,
    mavlink.MAVLINK_MSG_ID_HIGHRES_IMU: px4timing.IMU,
    LOCAL_POSITION_ID: px4timing.EKF, mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: px4timing.EKF,
    mavlink.MAVLINK_MSG_ID_ODOMETRY: px4timing.EKF,
}
"""Streams that send only when their uORB topic has a new sample (px4 profile)."""
ACK_STREAM = 0xACC
"""Second seed word of the COMMAND_ACK latency generator."""
PROTOCOL_VERSION_ID = 300
PROTOCOL_VERSION_CRC = 217
"""PROTOCOL_VERSION's id and CRC extra (the message is missing from pymavlink 2.4.50's dialects)."""
STATUSTEXT_LEN = 50
BROADCAST_COMMANDS = frozenset({mavlink.MAV_CMD_REQUEST_PROTOCOL_VERSION,
                                mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES})
"""Commands answered also when their target system is 0 (broadcast), as PX4 answers them."""
HEARTBEAT_PERIOD_MS = 1000
"""HEARTBEAT goes out at 1 Hz of (simulated) time on every link."""
SOCKET_BUFFER_BYTES = 1 << 20
"""Kernel receive and send buffer of every link's socket."""
DATAGRAM_BYTES = 1200
"""Frames queued for a link go out as one datagram until it would pass this size (within an Ethernet MTU)."""


class _RawFrame(NamedTuple):
    """A reply the dialect cannot build: its packed payload, packed into a frame when sent."""

    payload: bytes
    msg_id: int
    crc_extra: int


@dataclass
class PlantConfig:
    """Everything the runtime needs; the CLI builds it."""

    endpoints: Sequence[Endpoint]
    clock: str = "realtime"
    speedup: float = 1.0
    lockstep_timeout_s: float = 2.0
    lockstep_spin_s: float = 0.0
    """Lockstep: poll the API link this long without sleeping before blocking (0: always block)."""
    cpu: int | None = None
    """The CPU the simulation loop's thread runs on (:mod:`mavwire.cpu`; None: any)."""
    sysid: int = 1
    params: Mapping[str, float] = field(default_factory=dict)
    wind_axes: Mapping[str, AxisModel] = field(default_factory=dict)
    seed: int = 0
    profile: str = "px4"
    """Realism profile, one of :data:`PROFILES`."""
    faults: Sequence[LinkFault | SensorFault | RotorFault] = ()
    """Injected faults (:mod:`sitl_plant.faults`); none by default."""
    signing_key: bytes | None = None
    """MAVLink 2 signing key (32 bytes); None: signing off (anyone may command, as PX4 without a key)."""
    signing_key_file: str | Path | None = None
    """The key file ``signing_key`` came from: a key set by SETUP_SIGNING is stored there
    (atomically, mode 0600), as PX4 keeps its key; None: the new key is held in memory only."""


class _Link:
    """A link and its per-link protocol state (mode, stream rates, codec)."""

    def __init__(self, endpoint: Endpoint, mode: str, sysid: int, stats: InputStats,
                 default_rates_hz: Mapping[int, float], signer: Signer | None = None, link_id: int = 0) -> None:
        self.io = UdpLink(endpoint, drop_foreign=False, buffer_bytes=SOCKET_BUFFER_BYTES, reuse_addr=True)
        self.mode = mode
        self.decoder = DatagramDecoder(stats, signer)
        self.encoder = Encoder(sysid, COMPID, signer, link_id, saturate=True)
        self.rates_hz: dict[int, float] = dict(default_rates_hz)
        self.scheduler: px4timing.LinkScheduler | None = None
        """px4 profile: this link's MAVLink main loop."""
        self.next_due_ms: dict[int, float] = {}
        self.grid_origin_ms = 0.0
        """Streams are due at origin + k * period (boot, or where lockstep engaged)."""
        self.next_any_ms = 0.0
        """No stream is due before this simulated time [ms]."""

        self._outbox: list[bytes] = []
        self._outbox_bytes = 0
        self.faults: LinkFaults | None = None
        """Injected faults of this link (None: none)."""
        self.last_sent = True
        """Whether the last flushed datagram went out (not dropped or held by a fault)."""
        self.clock_ms: Callable[[], float] = lambda: 0.0
        """The simulated time [ms] the faults run on."""

    def receive(self) -> list[bytes]:
        """The datagrams that have arrived (after this link's injected faults)."""
        data = self.io.receive()
        if self.faults is None:
            return data
        now = self.clock_ms()
        out = self.faults.release_inbound(now)
        for d in data:
            out += self.faults.inbound(d, now)
        return out

    def take_lost_inbound(self) -> list[bytes]:
        """Datagrams that arrived and were dropped by an injected fault since the last call."""
        if self.faults is None or not self.faults.inbound_side.lost:
            return []
        lost, self.faults.inbound_side.lost = self.faults.inbound_side.lost, []
        return lost

    def _send(self, data: bytes) -> None:
        if self.faults is None:
            self.io.send(data)
            self.last_sent = True
            return
        due = self.faults.outbound(data, self.clock_ms())
        self.faults.outbound_side.lost.clear()
        self.last_sent = any(d is data for d in due)
        for d in due:
            self.io.send(d)

    def release_held(self) -> list[bytes]:
        """Faults: send the held outgoing datagrams now due; the held incoming ones now due."""
        assert self.faults is not None
        now = self.clock_ms()
        for d in self.faults.release_outbound(now):
            self.io.send(d)
        return self.faults.release_inbound(now)

    def send(self, *msgs: MAVLinkMessage) -> None:
        """Send now, in one datagram (after whatever is queued)."""
        self.queue(*msgs)
        self.flush()

    def queue(self, *msgs: MAVLinkMessage) -> None:
        """Pack now (sequence numbers follow generation order), send with the next flush."""
        for m in msgs:
            frame = self.encoder.pack(m)
            self._outbox.append(frame)
            self._outbox_bytes += len(frame)
        if self._outbox_bytes > DATAGRAM_BYTES:
            self.flush()

    def send_frame(self, frame: bytes) -> None:
        """Send an already packed frame now, in a datagram of its own (what is queued stays queued)."""
        self._send(frame)

    def queue_frame(self, frame: bytes) -> None:
        """Queue an already packed frame (see :meth:`Encoder.pack_scalars`)."""
        self._outbox.append(frame)
        self._outbox_bytes += len(frame)

    def queue_stream(self, frame: bytes) -> None:
        """Queue a frame packed with this link's encoder as :meth:`queue` queues a message's: the
        datagram goes out once over ``DATAGRAM_BYTES``."""
        self._outbox.append(frame)
        self._outbox_bytes += len(frame)
        if self._outbox_bytes > DATAGRAM_BYTES:
            self.flush()

    def flush(self) -> None:
        if self._outbox:
            self._send(b"".join(self._outbox))
            self._outbox.clear()
            self._outbox_bytes = 0


class Plant:
    """The emulated autopilot and vehicle behind its MAVLink links."""

    def __init__(self, config: PlantConfig, truth_sink: Callable[[dict[str, Any]], None] | None = None) -> None:
        if not config.endpoints:
            raise ValueError("at least one --mavlink endpoint is needed")
        if config.profile not in PROFILES:
            raise ValueError(f"profile must be one of {', '.join(PROFILES)}, got {config.profile!r}")
        self.config = config
        self.sysid = config.sysid
        kernel.warm_up()
        self.params = ParamTable()
        self.params.set("MAV_SYS_ID", config.sysid)
        for name, value in config.params.items():
            self.params.set(name, value)
        self._rng = np.random.default_rng(config.seed)
        self.vehicle = Vehicle(self.params.vehicle(), self._wind(), dt_s=PHYSICS_DT_S, wind_start_s=None)
        self.ap = Autopilot(self.params, self.vehicle)
        self.stats = InputStats()
        self.px4 = config.profile == "px4"
        rates = DEFAULT_RATES_HZ if self.px4 else IDEAL_RATES_HZ
        modes = ["onboard" if i == 0 else "normal" for i in range(len(config.endpoints))]
        self.signer = Signer(config.signing_key, time.time) if config.signing_key is not None else None
        self.links = [_Link(ep, mode, config.sysid, self.stats, rates[mode], self.signer, link_id)
                      for link_id, (ep, mode) in enumerate(zip(config.endpoints, modes))]
        self.api = self.links[0]
        link_faults = [f for f in config.faults if isinstance(f, LinkFault)]
        for i, link in enumerate(self.links):
            mine = faults_of_link(link_faults, i)
            link.clock_ms = lambda: self.vehicle.t_s * 1000.0
            if mine:
                if config.clock == "lockstep" and i == 0 and any(f.delay_ms or f.jitter_ms or f.reorder for f in mine):
                    raise ValueError("fault: the API link cannot be delayed, jittered or reordered in lockstep "
                                     "(simulated time waits for its ticks and their answers); loss, duplication "
                                     "and outages can")
                link.faults = LinkFaults(mine, config.seed, i)
        unknown = [f.link for f in link_faults if f.link.isdigit() and int(f.link) >= len(self.links)]
        if unknown:
            raise ValueError(f"fault: no link {unknown[0]} (links 0..{len(self.links) - 1})")
        sensor_faults = [f for f in config.faults if isinstance(f, SensorFault)]
        if sensor_faults and config.profile != "px4":
            raise ValueError("sensor faults act on the estimate, which only the px4 profile sends")
        self._sensor_fault_specs = sensor_faults
        self.sensor_faults = SensorFaults(sensor_faults, config.seed) if sensor_faults else None
        self._rotor_faults = sorted((f for f in config.faults if isinstance(f, RotorFault)), key=lambda f: f.start_s)
        """Rotor faults still to come, by start time."""
        self.factory = MessageFactory(self.ap, config.sysid, self._error_counts)
        self.truth_sink = truth_sink
        self.estimator: Estimator | None = None
        """px4 profile: what the vehicle believes (the truth plus EKF2's error)."""
        self._topics: dict[str, px4timing.Topic] = {}
        self._truth_at: dict[int, dict[str, Any]] = {}
        """px4 profile: the truth at the newest two samples' instants, by time [ms]."""
        self._px4_origin_ms = 0
        self._px4_last_ms = -1
        if self.px4:
            self._px4_start(0)
        self._sel = selectors.DefaultSelector()
        for link in self.links:
            self._sel.register(link.io.sock, selectors.EVENT_READ, link)
        self._stop = False
        self._lockstep = False
        self._gate_ms: int | None = None
        self._api_echo_ms = -1
        self._api_inbox: deque[MAVLinkMessage] = deque()
        """API-link messages received and not handled yet (lockstep: they wait for their tick)."""
        self.lockstep_timeouts = 0
        self.lockstep_superseded = 0
        """Setpoints dropped in lockstep because they echoed a tick already answered."""
        self._wall0 = time.monotonic()
        self._next_heartbeat_ms = 0
        self._peers: dict[_Link, PeerState] = {link: PeerState() for link in self.links}
        self._deferred = Deferred()
        self._ack_rng = np.random.default_rng((config.seed, ACK_STREAM))
        """COMMAND_ACK latencies: a stream of its own, so that commands do not shift the wind's draws."""
        self.missions = MissionManager(config.sysid, COMPID)
        self._services_ms = 0.0
        self._statustext_id = 0

    # --- public -------------------------------------------------------------------
    def stop(self) -> None:
        """Ask the loop to finish after the current step (signal-safe)."""
        self._stop = True

    def run(self, max_steps: int | None = None) -> None:
        """Run until :meth:`stop` (or ``max_steps`` physics steps)."""
        log.info("plant up: sysid %d, clock %s, links %s", self.sysid, self.config.clock,
                 ", ".join(f"{lk.io.endpoint} ({lk.mode}, local {lk.io.local_address[1]})" for lk in self.links))
        steps = 0
        # The loop makes many short-lived, acyclic objects (messages): keep the
        # cyclic collector off the hot path (start-up objects frozen, rare gen-0 passes).
        gc.freeze()
        gc.set_threshold(50_000, 20, 20)
        try:
            with cpu.pinned(self.config.cpu):
                while not self._stop and (max_steps is None or steps < max_steps):
                    self._wait_for_next_step()
                    if self._stop:
                        break
                    n = self._steps_to_next_output() if self._lockstep else 1
                    if max_steps is not None:
                        n = min(n, max_steps - steps)
                    self.ap.advance(n)
                    steps += n
                    self._services()
                    self._after_step()
        finally:
            self.close()

    def close(self) -> None:
        for link in self.links:
            try:
                self._sel.unregister(link.io.sock)
            except (KeyError, ValueError):
                pass
            link.io.close()

    def fault_counts(self) -> dict[str, dict[str, int]]:
        """Datagrams each faulty link's injected faults dropped, duplicated and reordered, by link endpoint."""
        return {str(lk.io.endpoint): lk.faults.counts() for lk in self.links if lk.faults is not None}

    @property
    def time_ms(self) -> int:
        return round(self.vehicle.t_s * 1000.0)

    # --- clock ----------------------------------------------------------------------
    def _wait_for_next_step(self) -> None:
        if self._lockstep and self._gate_ms is not None:
            deadline = time.monotonic() + self.config.lockstep_timeout_s
            spin_until = time.perf_counter() + self.config.lockstep_spin_s
            api = self.api
            self._drain_api()  # what came after the previous tick's answer belongs to this tick
            while self._api_echo_ms < self._gate_ms and time.perf_counter() < spin_until:
                # Poll the API link without sleeping: the answer usually comes within
                # tens of microseconds, and a sleeping process costs a wake-up each tick.
                self._take(api, api.receive())
                self._lost_answers()
                if self._api_echo_ms < self._gate_ms:
                    os.sched_yield()
            while self._api_echo_ms < self._gate_ms and not self._stop:
                left = min(deadline - time.monotonic(), 0.1)  # short slices so a signal stops us promptly
                if deadline - time.monotonic() <= 0.0:
                    self.lockstep_timeouts += 1
                    log.warning("lockstep: no setpoint for t=%d ms within %.1f s; running in realtime",
                                self._gate_ms, self.config.lockstep_timeout_s)
                    self._lockstep = False
                    self._anchor_realtime()
                    break
                self._poll(left)
            self._gate_ms = None
            self._poll(0.0)
            return
        if self._lockstep:
            return  # between ticks nothing is awaited: input is read while the gate waits
        speed = self.config.speedup if self.config.clock == "speedup" else 1.0
        target = self._wall0 + (self.vehicle.t_s + PHYSICS_DT_S) / speed
        while not self._stop and not self._lockstep:
            left = target - time.monotonic()
            if left > 0.002:
                self._poll(left - 0.0015)  # epoll rounds its timeout up to whole milliseconds
            elif left > 0.0:
                self._poll(0.0)
                time.sleep(min(left, 0.0002))  # finish the wait with sub-millisecond sleeps
            else:
                self._poll(0.0)
                break

    def _steps_to_next_output(self) -> int:
        """Physics steps to run before the next send (>= 1), while lockstep is engaged.

        Nothing arrives between ticks, so the loop runs straight to the next API
        tick (or heartbeat). Other streams due meanwhile go out at that tick, with
        its timestamp: up to one control period late, as a MAVLink loop running at
        the control rate would send them.
        """
        now = self.time_ms
        if self.px4:
            # The MAVLink loop runs once per SIH step; whether it sends ATTITUDE there is
            # decided when it runs (a step without one simply leads to the next).
            period = px4timing.IMU_PERIOD_MS
            tick = float(now + period - (now - self._px4_origin_ms) % period)
        else:
            tick = self.api.next_due_ms.get(ATTITUDE_ID, math.inf)
        nxt = min(tick, float(self._next_heartbeat_ms))
        return max(1, math.ceil(nxt - now - 1e-9)) if math.isfinite(nxt) else 1

    def _anchor_realtime(self) -> None:
        speed = self.config.speedup if self.config.clock == "speedup" else 1.0
        self._wall0 = time.monotonic() - self.vehicle.t_s / speed

    # --- input ----------------------------------------------------------------------
    def _poll(self, timeout: float) -> None:
        self._drain_api()
        for key, _ in self._sel.select(timeout):
            link: _Link = key.data
            self._take(link, link.receive())
            if link is self.api and self._lockstep:
                self._lost_answers()

    def _take(self, link: _Link, datagrams: list[bytes]) -> None:
        """Decode and handle datagrams received on ``link`` (the API link's through its inbox)."""
        if link is not self.api:
            for data in datagrams:
                for msg in link.decoder.decode(data):
                    self._handle(link, msg)
            return
        for data in datagrams:
            self._api_inbox.extend(link.decoder.decode(data))
        self._drain_api()

    def _drain_api(self) -> None:
        """Handle the API link's messages in the order they were sent. In lockstep only while a
        tick waits for its answer, up to that answer: whatever a client sends after it (in the
        same datagram or a later one, at once or a while later) is handled at the next tick."""
        inbox = self._api_inbox
        while inbox and not (self._lockstep and (self._gate_ms is None or self._api_echo_ms >= self._gate_ms)):
            self._handle(self.api, inbox.popleft())

    def _handle(self, link: _Link, msg: MAVLinkMessage) -> None:
        if msg.get_srcSystem() == self.sysid and msg.get_srcComponent() == COMPID:
            return  # our own echo
        t = msg.get_type()
        if t == "HEARTBEAT" and msg.type == mavlink.MAV_TYPE_GCS:
            self._peers[link].gcs_heard = True
        if len(self.links) > 1 and self._forwardable(msg):
            # At once, in a datagram of its own: what another program sends, whenever it
            # sends it, never changes how the plant's own messages are grouped.
            frame = bytes(msg.get_msgbuf())
            for other in self.links:
                if other is not link:
                    other.send_frame(frame)
        handler = self._handlers.get(t)
        if handler is None:
            return  # e.g. a GCS HEARTBEAT: nothing to answer
        try:
            handler(self, link, msg)
        except Exception:  # noqa: BLE001 - no message may stop the vehicle
            self.stats.invalid += 1
            log.exception("dropped a %s that could not be handled", t)

    def _forwardable(self, msg: MAVLinkMessage) -> bool:
        """PX4's forwarding rule: everything from another component that is not addressed to us alone.

        A message is forwarded once, to the other links, never back to the link it came
        from; our own messages are never forwarded (their echo is dropped above), so
        two links of this plant cannot make a loop.
        """
        ts = getattr(msg, "target_system", 0)
        tc = getattr(msg, "target_component", 0)
        return not (ts == self.sysid and tc == COMPID)

    def _target_ok(self, msg: MAVLinkMessage, allow_broadcast: bool) -> bool:
        ts, tc = msg.target_system, msg.target_component
        ok = (ts == self.sysid or (allow_broadcast and ts == 0)) and tc in (COMPID, 0)
        if not ok:
            self.stats.wrong_target += 1
        return ok

    def _on_set_attitude_target(self, link: _Link, msg: MAVLinkMessage) -> None:
        if not self._target_ok(msg, allow_broadcast=True):
            return
        if link is self.api:
            if self._lockstep and msg.time_boot_ms <= self._api_echo_ms:
                # Lockstep: the first answer to a tick is the one in force for the steps
                # that follow it; a later one echoing an answered tick (a companion's
                # wall-clock watchdog, say) would make the run depend on timing.
                self.lockstep_superseded += 1
                return
            if self.config.clock == "lockstep" and not self._lockstep and self._api_streams_attitude():
                self._lockstep = True
                self._rephase()
                log.info("lockstep engaged at t=%d ms", self.time_ms)
            self._api_echo_ms = max(self._api_echo_ms, msg.time_boot_ms)
        sp = AttitudeTarget(msg.type_mask, tuple(msg.q), (msg.body_roll_rate, msg.body_pitch_rate, msg.body_yaw_rate),
                            msg.thrust)
        if self.ap.attitude_target(sp, self.vehicle.t_s):
            self.stats.accepted += 1
        else:
            self.stats.invalid += 1

    def _rephase(self) -> None:
        """Restart every stream's grid and the heartbeat at this instant.

        Lockstep engages at a wall-clock-dependent simulated time; from here on
        everything a companion sees is timed relative to this instant, so the same
        companion gets the same run whenever it connected.
        """
        now = float(self.time_ms)
        for link in self.links:
            link.grid_origin_ms = now
            link.next_due_ms = {mid: now for mid, rate in link.rates_hz.items() if rate > 0.0}
            link.next_any_ms = now
        self._next_heartbeat_ms = self.time_ms
        for link in self.links:
            if link.faults is not None:
                link.faults.restart()
        # Answers to commands handled before (at a wall-clock-dependent distance) leave now.
        self._deferred.bring_forward(now)
        if self.px4:
            self._px4_start(self.time_ms)
            # The streams carry only the lockstep run's samples: every tick is newer than
            # the states the client answered before, so each one waits for its answer.
            self._topics = {px4timing.IMU: px4timing.Topic(), px4timing.EKF: px4timing.Topic()}

    def _px4_start(self, origin_ms: int) -> None:
        """(Re)start the px4 profile's clock steps, MAVLink loops and estimator at ``origin_ms``.

        Their random draws come from children of the plant's seed (the wind keeps the
        seed's own stream), drawn afresh here, so what follows depends only on the seed.
        """
        children = px4_seed_sequences(self.config.seed, len(self.links))
        self.estimator = Estimator(np.random.default_rng(children[0]))
        for link, child in zip(self.links, children[1:]):
            link.scheduler = px4timing.LinkScheduler(np.random.default_rng(child), PX4_TOPIC_OF)
        self._topics = {px4timing.IMU: px4timing.Topic(), px4timing.EKF: px4timing.Topic()}
        self._px4_origin_ms = origin_ms
        self._px4_last_ms = origin_ms  # the MAVLink loops first run one step later
        self._publish_samples(origin_ms)
        self._newest_estimate()

    def _api_streams_attitude(self) -> bool:
        return self.api.rates_hz.get(ATTITUDE_ID, 0.0) > 0.0

    def _on_command_long(self, link: _Link, msg: MAVLinkMessage) -> None:
        p = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7)
        self._command(link, msg, msg.command, p)

    def _on_command_int(self, link: _Link, msg: MAVLinkMessage) -> None:
        p = (msg.param1, msg.param2, msg.param3, msg.param4, float(msg.x), float(msg.y), msg.z)
        self._command(link, msg, msg.command, p)

    def _command(self, link: _Link, msg: MAVLinkMessage, cmd: int, p: tuple[float, ...]) -> None:
        if not self._target_ok(msg, allow_broadcast=cmd in BROADCAST_COMMANDS):
            return
        now = self.vehicle.t_s
        replies: list[MAVLinkMessage] = []
        if cmd == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
            res = self.ap.arm_disarm(p[0], p[1], now)
        elif cmd == mavlink.MAV_CMD_DO_SET_MODE:
            res = self.ap.set_mode(p[0], p[1], p[2], now)
        elif cmd == mavlink.MAV_CMD_NAV_LAND:
            res = self.ap.land(now)
        elif cmd == mavlink.MAV_CMD_NAV_TAKEOFF:
            res = self.ap.takeoff(now)
        elif cmd == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
            res = CommandResult(self._set_interval(link, p[0], p[1]))
        elif cmd == mavlink.MAV_CMD_REQUEST_MESSAGE:
            res = CommandResult(self._request_message(link, p[0], replies))
        elif cmd == mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            res = CommandResult(self._request_message(link, float(mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION), replies))
        elif cmd == mavlink.MAV_CMD_GET_HOME_POSITION:
            res = CommandResult(self._request_message(link, float(mavlink.MAVLINK_MSG_ID_HOME_POSITION), replies))
        elif cmd == mavlink.MAV_CMD_GET_MESSAGE_INTERVAL:
            res = CommandResult(self._get_interval(link, p[0], replies))
        elif cmd == mavlink.MAV_CMD_REQUEST_PROTOCOL_VERSION:
            res = CommandResult(self._request_message(link, float(PROTOCOL_VERSION_ID), replies))
        else:
            res = CommandResult(apm.UNSUPPORTED)
        if res.result != apm.ACCEPTED:
            denied_arming = res.result == apm.TEMPORARILY_REJECTED and cmd == mavlink.MAV_CMD_COMPONENT_ARM_DISARM
            log.info("command %d from %d/%d: result %d%s", cmd, msg.get_srcSystem(), msg.get_srcComponent(), res.result,
                     f" ({self.ap.denial_reason})" if denied_arming else "")
        for sev, text in res.texts:
            self._statustext(sev, text)
        replies.append(mavlink.MAVLink_command_ack_message(cmd, res.result, 0, 0, msg.get_srcSystem(),
                                                           msg.get_srcComponent()))
        # As PX4: the answer leaves a few milliseconds (of simulated time) later.
        delay_ms = protocol.ack_delay_ms(cmd, self._ack_rng)
        self._deferred.schedule(self.time_ms + delay_ms, link, *replies)

    def _set_interval(self, link: _Link, msg_id: float, interval_us: float) -> int:
        if not (math.isfinite(msg_id) and math.isfinite(interval_us)):
            return apm.FAILED
        mid = int(round(msg_id))
        if mid not in STREAMS:
            return apm.FAILED
        if interval_us < 0:
            link.rates_hz[mid] = 0.0
        elif interval_us == 0:
            link.rates_hz[mid] = DEFAULT_RATES_HZ[link.mode].get(mid, 0.0)
        else:
            link.rates_hz[mid] = min(1e6 / interval_us, 1.0 / PHYSICS_DT_S)
        link.next_due_ms.pop(mid, None)
        link.next_any_ms = 0.0
        log.info("%s: %s at %.4g Hz", link.io.endpoint, STREAMS[mid], link.rates_hz[mid])
        return apm.ACCEPTED

    def _request_message(self, link: _Link, msg_id: float, replies: list) -> int:
        """REQUEST_MESSAGE: the message goes into ``replies`` (sent before the ACK)."""
        if not math.isfinite(msg_id):
            return apm.DENIED
        mid = int(round(msg_id))
        if mid == 0:
            replies.append(self.factory.heartbeat())
            return apm.ACCEPTED
        if mid == PROTOCOL_VERSION_ID:
            replies.append(_RawFrame(self.factory.protocol_version_payload(), PROTOCOL_VERSION_ID, PROTOCOL_VERSION_CRC))
            return apm.ACCEPTED
        if not self.factory.can_build(mid) or (mid not in STREAMS and mid not in REQUEST_ONLY):
            return apm.DENIED
        replies.append(self.factory.build(mid))
        return apm.ACCEPTED

    def _get_interval(self, link: _Link, msg_id: float, replies: list) -> int:
        """GET_MESSAGE_INTERVAL as PX4: MESSAGE_INTERVAL with the link's interval [us] (0: not streamed)."""
        if not math.isfinite(msg_id) or not 0 <= msg_id <= 0xFFFF:
            return apm.DENIED
        mid = int(round(msg_id))
        if mid == mavlink.MAVLINK_MSG_ID_HEARTBEAT:
            interval = 1_000_000
        else:
            rate = link.rates_hz.get(mid, 0.0)
            interval = round(1e6 / rate) if rate > 0.0 else 0
        replies.append(mavlink.MAVLink_message_interval_message(mid, interval))
        return apm.ACCEPTED

    def _on_timesync(self, link: _Link, msg: MAVLinkMessage) -> None:
        if msg.tc1 != 0:
            return
        # pymavlink 2.4.50's TIMESYNC has no target fields (newer dialects add them).
        link.send(mavlink.MAVLink_timesync_message(round(self.vehicle.t_s * 1e9), msg.ts1))

    # --- parameters -------------------------------------------------------------------
    def _param_value(self, name: str) -> MAVLinkMessage:
        spec = BY_NAME[name]
        value = self.params[name]
        if spec.kind == INT32:
            value = struct.unpack("<f", struct.pack("<i", int(value)))[0]
        return mavlink.MAVLink_param_value_message(name.encode(), value, spec.kind, len(self.params.names),
                                                   self.params.index(name))

    def _param_target_ok(self, msg: MAVLinkMessage) -> bool:
        return self._target_ok(msg, allow_broadcast=False)

    def _on_param_request_list(self, link: _Link, msg: MAVLinkMessage) -> None:
        # Streamed a few per step by :meth:`_services`; a new request restarts the link's transfer (as PX4).
        if self._param_target_ok(msg):
            self._peers[link].params.restart()

    def _on_param_request_read(self, link: _Link, msg: MAVLinkMessage) -> None:
        if not self._param_target_ok(msg):
            return
        if msg.param_index >= 0:
            if msg.param_index >= len(self.params.names):
                log.warning("unknown param index %d", msg.param_index)
                return
            name = self.params.names[msg.param_index]
        else:
            name = _param_name(msg.param_id)
            if name not in self.params:
                log.warning("unknown param: %s", name)
                return
        link.send(self._param_value(name))

    def _on_param_set(self, link: _Link, msg: MAVLinkMessage) -> None:
        if not self._param_target_ok(msg):
            return
        name = _param_name(msg.param_id)
        spec = BY_NAME.get(name)
        if spec is None:
            log.warning("unknown param: %s", name)
            return
        if msg.param_type != spec.kind:
            # As PX4's mavlink_parameters: a type other than the parameter's is refused, nothing echoed.
            self.stats.invalid += 1
            log.warning("PARAM_SET refused: %s is %s, the request says type %d", name,
                        "INT32 (6)" if spec.kind == INT32 else "REAL32 (9)", msg.param_type)
            self._statustext(apm.CRITICAL, f"[pm] param types mismatch param: {name}")
            return
        value = msg.param_value
        if spec.kind == INT32:
            value = float(struct.unpack("<i", struct.pack("<f", value))[0])
        try:
            self.params.set(name, value)
        except ParameterError as exc:
            self.stats.invalid += 1
            log.warning("PARAM_SET refused: %s", exc)
            self._statustext(apm.WARNING, str(exc))
        else:
            self._param_changed(name)
        # Echo the value now in force (the old one if refused), as PX4 does.
        self.links_send_all(self._param_value(name))

    def _on_setup_signing(self, link: _Link, msg: MAVLinkMessage) -> None:
        """SETUP_SIGNING, accepted only from the API link, and, once a key is set, only signed
        with it (the decoder has already refused anything else). An all-zero key with
        initial_timestamp 0 turns signing off. See docs/protocol.md, "Signing"."""
        if not self._target_ok(msg, allow_broadcast=False):
            return
        if link is not self.api:
            self.stats.invalid += 1
            log.warning("SETUP_SIGNING refused: only accepted on the API link (%s), came on %s",
                        self.api.io.endpoint, link.io.endpoint)
            return
        key = bytes(msg.secret_key)
        if len(key) != KEY_LEN:
            key = key.ljust(KEY_LEN, b"\x00")[:KEY_LEN]
        if not any(key) and msg.initial_timestamp == 0:
            self._set_signer(None)
            log.warning("signing turned off by SETUP_SIGNING from %d/%d", msg.get_srcSystem(), msg.get_srcComponent())
            return
        signer = Signer(key, time.time)
        signer.timestamp = max(signer.timestamp, msg.initial_timestamp)
        self._set_signer(signer)
        log.info("signing key set by SETUP_SIGNING from %d/%d", msg.get_srcSystem(), msg.get_srcComponent())
        path = self.config.signing_key_file
        if path is not None:
            try:
                store_key(path, key)
            except WireInputError as exc:
                log.error("%s; the new key is in force until the plant stops", exc)
            else:
                log.info("signing key stored in %s", path)

    def _set_signer(self, signer: Signer | None) -> None:
        self.signer = signer
        for lk in self.links:
            lk.decoder.signer = signer
            lk.encoder.signer = signer

    def links_send_all(self, msg: MAVLinkMessage) -> None:
        for link in self.links:
            link.send(msg)

    def _param_changed(self, name: str) -> None:
        if name in SIM_FIELDS:
            self.vehicle.params = self.params.vehicle()
        if name in WIND_PARAMS:
            self.vehicle.wind = self._wind()
        if name in FAULT_PARAMS:
            self._runtime_faults(name)
        self.ap.params_changed()
        log.info("param %s = %g", name, self.params[name])

    def _runtime_faults(self, name: str) -> None:
        """Apply the SIM_FLT_* parameters (docs/protocol.md, Faults)."""
        p = self.params
        if name in LINK_FAULT_PARAMS:
            loss, dup, reorder, delay, jitter = (p[n] for n in LINK_FAULT_PARAMS)
            fault = LinkFault("all", "out", loss=loss, dup=dup, reorder=reorder, delay_ms=delay, jitter_ms=jitter)
            # In lockstep the API link takes loss and duplication only, as with --fault: simulated
            # time waits for its ticks and their answers, so a held datagram would stall it.
            api_fault = replace(fault, reorder=0.0, delay_ms=0.0, jitter_ms=0.0) \
                if self.config.clock == "lockstep" else fault
            if api_fault != fault and name in ("SIM_FLT_REORDER", "SIM_FLT_DELAY", "SIM_FLT_JITTER") and p[name]:
                log.warning("%s applies to the GCS links only: the API link cannot be delayed, jittered or "
                            "reordered in lockstep", name)
            for i, link in enumerate(self.links):
                mine = api_fault if i == 0 else fault
                active = mine.loss > 0.0 or mine.dup > 0.0 or mine.reorder > 0.0 or mine.delay_ms > 0.0 \
                    or mine.jitter_ms > 0.0
                if link.faults is None:
                    if not active:
                        continue
                    link.faults = LinkFaults([], self.config.seed, i)
                link.faults.set_runtime(mine if active else None)
        elif name in ("SIM_FLT_ROTOR", "SIM_FLT_ROT_EFF"):
            rotor = int(p["SIM_FLT_ROTOR"])
            eff = [1.0, 1.0, 1.0, 1.0]
            if rotor:
                eff[rotor - 1] = p["SIM_FLT_ROT_EFF"]
            self.vehicle.rotor_efficiency = (eff[0], eff[1], eff[2], eff[3])
        elif name == "SIM_FLT_POS_B":
            if not self.px4:
                log.warning("SIM_FLT_POS_B acts on the estimate, which the ideal profile does not send")
            bias = p["SIM_FLT_POS_B"]
            specs = list(self._sensor_fault_specs)
            if bias != 0.0:
                specs.append(SensorFault("bias", self.vehicle.t_s, bias_m=(bias, 0.0, 0.0)))
            self.sensor_faults = SensorFaults(specs, self.config.seed) if specs else None

    def _wind(self) -> Wind:
        """The wind of the command line plus the sine and turbulence of the SIM_WIND/TURB parameters."""
        return wind_from_params(self.params, self.config.wind_axes, self._rng)

    def _on_mission(self, link: _Link, msg: MAVLinkMessage) -> None:
        if not self.missions.for_us(msg):
            self.stats.wrong_target += 1
            return
        self.missions.handle(link, msg, float(self.time_ms), link.queue, self._statustext)
        if not self._lockstep:
            link.flush()

    def _services(self) -> None:
        """Once per loop, after the physics: replies now due, parameter streams, mission timeouts."""
        now = float(self.time_ms)
        elapsed = now - self._services_ms
        self._services_ms = now
        if not self.px4:
            self._send_deferred(now)  # the px4 profile's go out in the MAVLink loop (_after_step_px4)
        while self._rotor_faults and self.vehicle.t_s >= self._rotor_faults[0].start_s - 1e-9:
            f = self._rotor_faults.pop(0)
            eff = list(self.vehicle.rotor_efficiency)
            eff[f.rotor - 1] = f.efficiency
            self.vehicle.rotor_efficiency = (eff[0], eff[1], eff[2], eff[3])
            self.ap.params_changed()  # the compiled path reads the efficiencies with the parameters
            log.warning("fault: rotor %d at %.0f %% efficiency from t=%.3f s", f.rotor, 100 * f.efficiency,
                        self.vehicle.t_s)
        for link in self.links:
            if link.faults is not None:
                self._take(link, link.release_held())
        names = self.params.names
        for link, peer in self._peers.items():
            for i in peer.params.take(elapsed, len(names)):
                link.queue(self._param_value(names[i]))
            self.missions.step(link, now, link.queue, self._statustext)

    def _send_deferred(self, now_ms: float) -> None:
        """Queue the replies due at ``now_ms`` on their links."""
        for link, msgs in self._deferred.due(now_ms):
            for m in msgs:
                if isinstance(m, _RawFrame):
                    link.queue_frame(link.encoder.pack_payload(m.msg_id, m.crc_extra, m.payload))
                else:
                    link.queue(m)

    _handlers: dict[str, Callable[[Plant, _Link, MAVLinkMessage], None]] = {
        "SET_ATTITUDE_TARGET": _on_set_attitude_target,
        "COMMAND_LONG": _on_command_long,
        "COMMAND_INT": _on_command_int,
        "TIMESYNC": _on_timesync,
        "PARAM_REQUEST_LIST": _on_param_request_list,
        "PARAM_REQUEST_READ": _on_param_request_read,
        "PARAM_SET": _on_param_set,
        "MISSION_REQUEST_LIST": _on_mission,
        "MISSION_REQUEST_INT": _on_mission,
        "MISSION_REQUEST": _on_mission,
        "MISSION_ACK": _on_mission,
        "MISSION_COUNT": _on_mission,
        "MISSION_ITEM_INT": _on_mission,
        "MISSION_ITEM": _on_mission,
        "MISSION_CLEAR_ALL": _on_mission,
        "SETUP_SIGNING": _on_setup_signing,
    }

    # --- output -------------------------------------------------------------------------
    def _statustext(self, severity: int, text: str) -> None:
        """As PX4: only to links that have heard a GCS HEARTBEAT; texts over 50 characters in chunks."""
        log.info("STATUSTEXT %d: %s", severity, text)
        if text == "Failsafe activated" and self.ap.failure_reason:
            log.warning("failsafe: %s", self.ap.failure_reason)
        if len(text) > STATUSTEXT_LEN:
            self._statustext_id = self._statustext_id % 0xFFFF + 1
            msgs = self.factory.statustext_chunks(severity, text, self._statustext_id)
        else:
            msgs = [self.factory.statustext(severity, text)]
        for link, peer in self._peers.items():
            if peer.gcs_heard:
                link.queue(*msgs)
                if not self._lockstep:  # lockstep: with the next tick, as everything said between ticks
                    link.flush()

    def _error_counts(self) -> tuple[int, int, int, int, int]:
        s = self.stats
        return (s.dropped, s.bad_frames + s.truncated + s.unsigned + s.bad_signature + s.replayed,
                s.mavlink1 + s.unknown_id, s.wrong_target, s.invalid)

    def _texts_and_heartbeat(self) -> int:
        """Send the autopilot's new texts and queue the 1 Hz HEARTBEAT when due; the time [ms]."""
        for sev, text in self.ap.take_texts():
            self._statustext(sev, text)
        now = self.time_ms
        if now >= self._next_heartbeat_ms:
            self._next_heartbeat_ms = now + HEARTBEAT_PERIOD_MS
            for link in self.links:
                link.queue(self.factory.heartbeat())
        return now

    def _after_step(self) -> None:
        """Send what is due at this step. In lockstep, messages due between ticks are
        generated on time but travel with the next tick's datagram (one send per tick)."""
        if self.px4:
            self._after_step_px4()
            return
        now = self._texts_and_heartbeat()
        tick = False
        for link in self.links:
            if now < link.next_any_ms - 1e-9:
                continue
            attitude_due = False
            for mid, rate in link.rates_hz.items():
                if rate <= 0.0:
                    continue
                nxt = link.next_due_ms.get(mid)
                if nxt is None or now >= nxt - 1e-9:
                    # Each stream runs on a grid of its period from the link's origin, so
                    # streams of one rate share their time_boot_ms (a companion pairs them by it).
                    period = 1000.0 / rate
                    o = link.grid_origin_ms
                    link.next_due_ms[mid] = o + (math.floor((now - o) / period + 1e-9) + 1) * period
                    if mid == ATTITUDE_ID:
                        attitude_due = True
                    elif mid == LOCAL_POSITION_ID:
                        link.queue_frame(link.encoder.pack_scalars(
                            mavlink.MAVLink_local_position_ned_message, *self.factory.local_position_ned_fields()))
                    else:
                        link.queue_stream(self.factory.frame(mid, link.encoder))
            link.next_any_ms = min((t for m, t in link.next_due_ms.items() if link.rates_hz.get(m, 0.0) > 0.0),
                                   default=math.inf)
            if attitude_due:  # last: the tick of the step
                link.queue_frame(link.encoder.pack_scalars(mavlink.MAVLink_attitude_message,
                                                           *self.factory.attitude_fields()))
                tick = tick or link is self.api
        if tick and self.truth_sink is not None:
            self.truth_sink(self.truth())
        if tick and self._lockstep:
            self._gate_ms = now
        if tick or not self._lockstep:
            self._flush_all()

    def _flush_all(self) -> None:
        """Send every link's datagram. Lockstep: when an injected fault lost the API link's
        tick, nobody will answer it, so simulated time goes on without waiting (as many
        steps as a companion that saw it would have waited: none of wall time)."""
        for link in self.links:
            link.flush()
        if self._gate_ms is not None and self.api.faults is not None and not self.api.last_sent:
            self._gate_ms = None

    def _lost_answers(self) -> None:
        """Lockstep: a setpoint that arrived but was lost to an injected fault still answered
        its tick (the companion sent it): the gate opens, the setpoint is not applied."""
        for data in self.api.take_lost_inbound():
            for m in _SCRATCH.decode(data):
                if m.get_type() == "SET_ATTITUDE_TARGET":
                    self._api_echo_ms = max(self._api_echo_ms, m.time_boot_ms)

    def _publish_samples(self, now: int) -> None:
        """This SIH step's samples: the IMU's attitude estimate, every EKF2 update's position."""
        v = self.vehicle
        est = self.estimator
        assert est is not None
        att = est.attitude(now, frames.flip_euler(v.euler_rad), frames.flip_vector(v.rates_rad_s))
        self._topics[px4timing.IMU].publish(now, att)
        step = (now - self._px4_origin_ms) // px4timing.IMU_PERIOD_MS
        if step % px4timing.EKF_IMU_SAMPLES == 0:
            pos = est.position(now, frames.flip_vector(v.position_m), frames.flip_vector(v.velocity_m_s),
                               self.ap.landed)
            if self.sensor_faults is not None:
                pos = self.sensor_faults.apply(pos)
            self._topics[px4timing.EKF].publish(now, pos)
            self.ap.navigation_estimate(pos.position_m, pos.velocity_m_s)
        if self.truth_sink is not None:
            self._truth_at = {t: sample for t, sample in self._truth_at.items() if t >= now - px4timing.IMU_PERIOD_MS}
            self._truth_at[now] = self.truth()

    def _newest_estimate(self) -> None:
        f = self.factory
        att = self._topics[px4timing.IMU].newest
        pos = self._topics[px4timing.EKF].newest
        f.att = att.data if att is not None else None
        f.pos = pos.data if pos is not None else None

    def _after_step_px4(self) -> None:
        """The px4 profile's sending: each link's MAVLink loop once per SIH step (see
        :mod:`sitl_plant.px4timing`), stamps those of the samples sent."""
        now = self._texts_and_heartbeat()
        tick_ms: int | None = None
        if now > self._px4_last_ms and (now - self._px4_origin_ms) % px4timing.IMU_PERIOD_MS == 0:
            self._px4_last_ms = now
            self._publish_samples(now)
            # PX4's MAVLink loop sends the command answers due by now, before its streams:
            # an answer leaves in the datagram of the first loop iteration at or after it is due.
            self._send_deferred(float(now))
            f = self.factory
            self._newest_estimate()
            newest_att, newest_pos = f.att, f.pos
            for link in self.links:
                assert link.scheduler is not None
                attitude: tuple[int, float, float, float, float, float, float] | None = None
                for mid, sample in link.scheduler.iterate(now, link.rates_hz, self._topics):
                    # Each message carries the newest samples, but for the one its stream was sent for.
                    f.att, f.pos = newest_att, newest_pos
                    if sample is not None:
                        if isinstance(sample.data, AttitudeEstimate):
                            f.att = sample.data
                        elif isinstance(sample.data, PositionEstimate):
                            f.pos = sample.data
                    if mid == ATTITUDE_ID:
                        attitude = f.attitude_fields()
                        if link is self.api:
                            tick_ms = f.att.t_ms if f.att is not None else now
                    elif mid == LOCAL_POSITION_ID:
                        link.queue_frame(link.encoder.pack_scalars(
                            mavlink.MAVLink_local_position_ned_message, *f.local_position_ned_fields()))
                    else:
                        link.queue_stream(f.frame(mid, link.encoder))
                if attitude is not None:  # last: the tick of the step
                    link.queue_frame(link.encoder.pack_scalars(mavlink.MAVLink_attitude_message, *attitude))
            self._newest_estimate()  # what a request between steps gets
        tick = tick_ms is not None
        if tick_ms is not None and self.truth_sink is not None:
            # The truth at the instant of the state the tick carries (it may be the previous step's).
            self.truth_sink(self._truth_at.get(tick_ms) or self.truth())
        if tick and self._lockstep:
            self._gate_ms = tick_ms
        if tick or not self._lockstep:
            self._flush_all()

    def truth(self) -> dict[str, Any]:
        """The true state for analysis (paper frame), one sample (schema: :mod:`sitl_plant.telemetry`)."""
        return truth_from_vehicle(self.vehicle, self.time_ms, self.ap.armed, self.ap.nav_state)


def px4_seed_sequences(seed: int, n_links: int) -> list[np.random.SeedSequence]:
    """The px4 profile's random streams for plant seed ``seed``: the estimator's first, then
    one per link (its MAVLink loop's race). Children of ``SeedSequence(seed)``, so the wind,
    which draws from the seed itself, is the same in both profiles."""
    return np.random.SeedSequence(seed).spawn(1 + n_links)


_SCRATCH = DatagramDecoder(InputStats())
"""Reads lost datagrams for the lockstep gate only (nothing it decodes is acted on)."""


def _param_name(raw: object) -> str:
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", "replace")
    return str(raw).split("\x00", 1)[0]


def wind_from_params(params: ParamTable, base: Mapping[str, AxisModel], rng: np.random.Generator) -> Wind:
    """``base`` (from ``--wind``) plus the SIM_WIND_* sine and the SIM_TURB_* turbulence."""
    per_axis: dict[str, list[AxisModel]] = {a: [m] for a, m in base.items()}
    amp = params["SIM_WIND_AMP"]
    if amp > 0.0:
        sine = Sine(amp, params["SIM_WIND_FREQ"])
        for i, axis in enumerate(AXES):
            if int(params["SIM_WIND_AXES"]) & (1 << i):
                per_axis.setdefault(axis, []).append(sine)
    sigma = params["SIM_TURB_SIG"]
    if sigma > 0.0:
        for i, axis in enumerate(AXES):
            if int(params["SIM_TURB_AXES"]) & (1 << i):
                per_axis.setdefault(axis, []).append(Turbulence(sigma, params["SIM_TURB_TAU"], rng))
    return Wind({a: (ms[0] if len(ms) == 1 else Sum(ms)) for a, ms in per_axis.items()})
