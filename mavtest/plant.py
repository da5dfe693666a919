"""A ``sitl-plant`` process on free loopback ports with pymavlink clients on its links.

:class:`PlantProcess` starts ``python -m sitl_plant`` with an API client and a GCS client
(:class:`~mavtest.link.MavClient`), records their traffic to a tlog, and offers the
lockstep clock as test time: :meth:`PlantProcess.step` answers N ticks,
:meth:`PlantProcess.run_until` answers ticks until a condition holds or a deadline of
simulated time passes. Run-time faults go through the plant's SIM_FLT_* parameters
(:meth:`PlantProcess.set_fault`); faults scheduled in simulated time, through its
``--fault`` grammar (:mod:`mavtest.faults`).
"""

from __future__ import annotations

import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import IO, Any

from mavtest.link import MavClient, Tlog, mavlink
from mavtest.tap import LinkTap
from mission.forkserver import ForkedProcess, Forkserver
from sitl_plant.parameters import BY_NAME


def plant_args(profile: str | None = None, clock: str | None = None, seed: int | None = None,
               params: Mapping[str, float] | None = None, wind: str | None = None,
               faults: Sequence[str] = (), signing_key: Path | None = None,
               lockstep_timeout: float | None = None) -> list[str]:
    """``sitl-plant`` command-line options of the given choices (None: the plant's default).

    ``profile``: px4 or ideal; ``clock``: realtime, lockstep or speedup:N; ``seed``: every random
    draw's; ``params``: NAME -> value set at boot; ``wind``: a ``--wind`` SPEC; ``faults``:
    ``--fault`` specs (see :mod:`mavtest.faults`); ``signing_key``: a key file;
    ``lockstep_timeout``: wall seconds the lockstep clock waits for an answer before it runs on
    in realtime (until the next answer).
    """
    out: list[str] = []
    if profile is not None:
        out += ["--profile", profile]
    if clock is not None:
        out += ["--clock", clock]
    if seed is not None:
        out += ["--seed", str(int(seed))]
    for name, value in (params or {}).items():
        out += ["--set", f"{name}={value}"]
    if wind is not None:
        out += ["--wind", wind]
    for spec in faults:
        out += ["--fault", spec]
    if signing_key is not None:
        out += ["--signing-key", str(signing_key)]
    if lockstep_timeout is not None:
        out += ["--lockstep-timeout", str(lockstep_timeout)]
    return out


class PlantProcess:
    """``python -m sitl_plant`` with an API client and a GCS client; a context manager.

    The API link goes to :attr:`api` (or to ``api_port``, another program's), the GCS link to
    :attr:`gcs` (or to ``gcs_port``), and one more GCS link to each of ``extra_ports``. Every
    frame our clients receive or send is written to ``tlog`` when given.
    """

    def __init__(self, *args: str, gcs: bool = True, api_port: int | None = None, gcs_port: int | None = None,
                 extra_ports: Sequence[int] = (), tlog: Path | None = None, forkserver: Forkserver | None = None) -> None:
        """``args``: further ``sitl-plant`` options (see :func:`plant_args`); ``forkserver``: fork the
        plant from it instead of starting a new interpreter (:mod:`mission.forkserver`)."""
        self.args = list(args)
        self.tlog = Tlog(tlog) if tlog is not None else None
        self.api = MavClient(tlog=self.tlog) if api_port is None else None
        self.gcs = MavClient(sysid=255, compid=190, tlog=self.tlog) if gcs and gcs_port is None else None
        if self.api is not None:
            api_port = self.api.port
        if self.gcs is not None:
            gcs_port = self.gcs.port
        assert api_port is not None  # given, or our client's
        self.api_port = api_port
        cmd = [sys.executable, "-m", "sitl_plant", "--mavlink", f"udpout:127.0.0.1:{self.api_port}"]
        if gcs_port is not None:
            cmd += ["--mavlink", f"udpout:127.0.0.1:{gcs_port}"]
        for port in extra_ports:
            cmd += ["--mavlink", f"udpout:127.0.0.1:{port}"]
        self._log = tempfile.NamedTemporaryFile(mode="w+", prefix="sitl-plant-", suffix=".log")  # noqa: SIM115
        if forkserver is not None:
            self.proc: subprocess.Popen | ForkedProcess = forkserver.start("sitl_plant", cmd[3:] + self.args, None,
                                                                           Path(self._log.name))
        else:
            self.proc = subprocess.Popen(cmd + self.args, stderr=self._log, stdout=subprocess.DEVNULL)
        self.lockstep = "lockstep" in self.args or any(a == "--clock=lockstep" for a in self.args)
        if self.api is not None:
            self.api.lockstep = self.lockstep
        self.tap: LinkTap | None = None
        """The relay the API link goes through to a program of the test's (plugin: ``tap=True``)."""
        self.mavlink_connection: Any = None
        """The plugin's pymavlink connection to this plant (the ``mavlink`` fixture), if any."""
        self._entered = False
        self._children: list[tuple[subprocess.Popen, IO[str]]] = []

    def __enter__(self) -> PlantProcess:
        """Wait for the plant's HEARTBEAT on every link of ours; the GCS client then announces itself
        as a GCS. Entering a started plant again returns it as it is."""
        if self._entered:
            return self
        for client in (self.api, self.gcs):
            if client is None:
                continue
            end = time.monotonic() + 30.0
            while True:
                try:
                    client.wait("HEARTBEAT", timeout=0.5)
                    break
                except AssertionError:
                    if self.proc.poll() is not None or time.monotonic() > end:
                        log = self.log()
                        self.close()
                        raise AssertionError(f"the plant sent no HEARTBEAT (exit status {self.proc.returncode}); "
                                             f"its log:\n{log[-2000:]}") from None
        if self.gcs is not None:
            self.gcs.heartbeat()
        self._entered = True
        return self

    def log(self) -> str:
        """What the plant wrote to stderr so far."""
        if self._log.closed:
            return ""
        self._log.seek(0)
        return self._log.read()

    def stop(self) -> int:
        """Stop the plant (SIGTERM, then SIGKILL after 10 s) and reap it; its exit status."""
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        return self.proc.wait()  # reaped: its exit status at once

    def __exit__(self, *exc: object) -> None:
        self.close()

    def spawn(self, args: Sequence[str], log: Path | None = None) -> subprocess.Popen:
        """Start a program of the test's (e.g. a companion pointed at this plant); its stdout and
        stderr go to ``log`` (default: beside the tlog). It is stopped (SIGTERM, then SIGKILL after
        10 s) and reaped before the plant when the plant closes."""
        if log is None:
            base = self.tlog.path if self.tlog is not None else Path(tempfile.mkdtemp()) / "plant"
            log = base.with_name(f"{base.stem}.child{len(self._children)}.log")
        out = open(log, "w")  # noqa: SIM115 (closed in close())
        child = subprocess.Popen(list(args), stdout=out, stderr=subprocess.STDOUT)
        self._children.append((child, out))
        return child

    def close(self) -> None:
        """Stop the programs started with :meth:`spawn`, then the plant; close our clients and the tlog."""
        for child, out in self._children:
            if child.poll() is None:
                child.terminate()
                try:
                    child.wait(timeout=10)
                except subprocess.TimeoutExpired:
                    child.kill()
                    child.wait()
            out.close()
        self.stop()
        for client in (self.api, self.gcs):
            if client is not None:
                client.close()
        if self.tlog is not None:
            self.tlog.close()
        self._log.close()

    def _our_api(self) -> MavClient:
        """The API client, for the methods that talk on the API link themselves."""
        assert self.api is not None, "the API link goes to another program (api_port), not to a client of ours"
        return self.api

    # --- commands ------------------------------------------------------------------------
    def set_param(self, name: str, value: float) -> float:
        """Set a plant parameter at run time over the API link (the GCS link without one); the value
        the plant reports back."""
        client = self.api or self.gcs
        assert client is not None, "the plant has no link of ours to set a parameter on"
        return client.set_param(name, value)

    def set_fault(self, loss: float | None = None, delay_ms: float | None = None,
                  rotor: int | None = None, efficiency: float | None = None,
                  position_bias_m: float | None = None, jitter_ms: float | None = None,
                  reorder: float | None = None, dup: float | None = None) -> None:
        """Change the run-time faults now (the plant's SIM_FLT_* parameters, docs/protocol.md, Faults):
        on every link's outgoing datagrams ``loss`` 0..1, ``dup`` (duplication) 0..1, ``reorder``
        0..1 (held until the next one has gone), ``delay_ms`` plus a uniform 0..``jitter_ms``
        [simulated ms] (in lockstep not on the API link); ``rotor`` 1..4 (0: none) at
        ``efficiency`` 0..1; ``position_bias_m`` north bias of the reported position estimate [m].
        Arguments left None stay as they are; a value outside the parameter's range raises
        ValueError naming it before anything is sent."""
        sets = [(name, value) for name, value in (
            ("SIM_FLT_LOSS", loss), ("SIM_FLT_DUP", dup), ("SIM_FLT_REORDER", reorder), ("SIM_FLT_DELAY", delay_ms),
            ("SIM_FLT_JITTER", jitter_ms), ("SIM_FLT_ROTOR", rotor), ("SIM_FLT_ROT_EFF", efficiency),
            ("SIM_FLT_POS_B", position_bias_m)) if value is not None]
        for name, value in sets:
            spec = BY_NAME[name]
            if not (isinstance(value, (int, float)) and spec.lo <= value <= spec.hi):
                raise ValueError(f"{name}: {value!r} is outside [{spec.lo:g}, {spec.hi:g}] ({spec.doc})")
        for name, value in sets:
            self.set_param(name, value)

    # --- common sequences -----------------------------------------------------------------
    def stream_attitude(self, hz: float = 250.0) -> None:
        """Ask for ATTITUDE and LOCAL_POSITION_NED at ``hz`` on the API link."""
        for mid in (mavlink.MAVLINK_MSG_ID_ATTITUDE, mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED):
            assert self._our_api().command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mid, 1e6 / hz).result == 0

    def offboard_and_arm(self, thrust: float = 0.0) -> int:
        """Stream one setpoint, switch to OFFBOARD, arm; returns the time_boot_ms of the newest
        state seen when arming was acknowledged (in lockstep: the tick at which the plant armed)."""
        api = self._our_api()
        api.wait("ATTITUDE")
        if not api.lockstep:
            api.setpoint(api.last_attitude_ms, thrust)
            assert api.command(mavlink.MAV_CMD_DO_SET_MODE, 1, 6, 0).result == 0
            assert api.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == 0
            return api.last_attitude_ms
        # Lockstep, as a companion does it: each command goes out just before the answer to a tick,
        # so the plant handles it at that tick; every tick received is answered. The run is then the
        # same whatever the wall-clock timing (which datagram an ACK shares with which tick).
        tick = api.next_tick()
        sent_at = tick
        for cmd, params in ((mavlink.MAV_CMD_DO_SET_MODE, (1, 6, 0)), (mavlink.MAV_CMD_COMPONENT_ARM_DISARM, (1,))):
            p = list(params) + [0.0] * (7 - len(params))
            api.send(mavlink.MAVLink_command_long_message(1, 1, cmd, 0, *p))
            api.setpoint(tick, thrust)
            sent_at, ack = tick, None
            while True:
                msgs = api.recv(5.0)
                assert msgs, "the plant went silent"
                ack = ack or next((m for m in msgs if m.get_type() == "COMMAND_ACK" and m.command == cmd), None)
                ticks = [m.time_boot_ms for m in msgs if m.get_type() == "ATTITUDE"]
                if ticks:
                    tick = ticks[-1]
                    api.setpoint(tick, thrust)
                    if ack is not None:
                        break
            assert ack.result == 0, f"command {cmd}: result {ack.result}"
        return sent_at

    # --- time control (lockstep) ---------------------------------------------------------------
    @property
    def time_s(self) -> float:
        """The plant's simulated time as the API link last saw it [s]."""
        return max(self._our_api().sim_ms, 0) / 1000.0

    def step(self, ticks: int = 1, thrust: float | None = None, rates=(0.0, 0.0, 0.0)) -> object:
        """Answer the next ``ticks`` ATTITUDE ticks (>= 1) with a setpoint of ``thrust`` (0..1; None:
        the last setpoint sent) and body ``rates`` [rad/s, FRD]; returns the last ATTITUDE. In
        lockstep, simulated time moves only as far as these answers let it."""
        if ticks < 1:
            raise ValueError(f"ticks must be >= 1, got {ticks}")
        api = self._our_api()
        if thrust is None:
            if api.last_setpoint is None:
                raise ValueError("step: no setpoint sent yet, give thrust")
            thrust, rates = api.last_setpoint[0], api.last_setpoint[1]
        last = None
        for _ in range(ticks):
            last = api.wait(lambda m: m.get_type() == "ATTITUDE" and m.time_boot_ms > api.answered_ms)
            api.setpoint(last.time_boot_ms, thrust, rates)
        return last

    def run_until(self, condition: Callable[[PlantProcess], bool], within_s: float, thrust: float | None = None,
                  rates=(0.0, 0.0, 0.0), what: str = "the condition") -> float:
        """Answer ticks (as :meth:`step`) until ``condition(self)`` holds; raises AssertionError naming
        ``what`` when ``within_s`` of simulated time pass first. Returns the simulated time [s] at
        which it held."""
        start = self.time_s
        while not condition(self):
            if self.time_s - start > within_s:
                raise AssertionError(f"{what} did not hold within {within_s} s of simulated time "
                                     f"(t={start:.3f}..{self.time_s:.3f} s)")
            self.step(1, thrust, rates)
        return self.time_s

    def fly(self, seconds_sim: float, thrust: float, rates=(0.0, 0.0, 0.0)) -> object:
        """Answer every ATTITUDE with a setpoint for ``seconds_sim`` of simulated time; returns the last ATTITUDE."""
        api = self._our_api()
        start = api.last_attitude_ms
        api.setpoint(start, thrust, rates)
        while True:
            last = api.wait("ATTITUDE")
            api.setpoint(last.time_boot_ms, thrust, rates)
            if last.time_boot_ms - start >= seconds_sim * 1000.0:
                return last
