"""``mission dashboard``: live telemetry in Foxglove, and PNG snapshots of the same plots.

Relays every sample under ``uav/**`` to a Foxglove WebSocket server (foxglove-sdk,
``ws://127.0.0.1:8765`` by default) as JSON channels with JSON Schemas:

===============================  ==================================================
``/uav/<sysid>/altitude``        ``{"t_boot_ms", "t_mission_s", "z_m", "z_ref_m"}``
``/uav/<sysid>/roll``            ``{"t_boot_ms", "t_mission_s", "roll_rad", "roll_ref_rad"}``
``/uav/<sysid>/u``               ``{"t_boot_ms", "t_mission_s", "u1_n", "u2_n_m", "u3_n_m", "u4_n_m"}``
``/`` + key                      every Zenoh sample as received, e.g. ``/uav/1/companion/step``
===============================  ==================================================

Only samples that :class:`mission.intake.Intake` admits (schema, finite ranges, one
publisher per key, seq rising) are relayed and plotted; the refused ones are counted
by reason. The first three come from each step sample (state, reference and ``u``); log times
are receive times. In the Foxglove app: open a connection, "Foxglove WebSocket",
``ws://127.0.0.1:8765``; add a Plot panel with the series ``/uav/1/altitude.z_m`` and
``/uav/1/altitude.z_ref_m`` (likewise ``/uav/1/roll.roll_rad``, ``.roll_ref_rad`` and
``/uav/1/u.u1_n`` ... ``.u4_n_m``).

Snapshots (for those without the app): the dashboard keeps the last ``window_s``
seconds of each vehicle and renders altitude vs reference, roll vs reference, U1
and U2..U4 with matplotlib (Agg) into a PNG: on a Zenoh get on
``uav/<sysid>/dashboard/snapshot`` (reply encoding ``image/png``; ``mission snapshot``
is the client), and on SIGUSR1 into the ``--snapshot`` file.
"""

from __future__ import annotations

import collections
import io
import logging
import os
import signal
import sys
import threading
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any, TextIO
from urllib.parse import quote

import foxglove
import zenoh
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from mavwire import schema
from mavwire import zenoh_session as zs
from mavwire.errors import TelemetryError
from mission import webdash
from mission.analyze import Lifetime, TelemetryStream, ZenohOptions, open_waiting
from mission.intake import Intake
from mission.record import schema_for

log = logging.getLogger(__name__)

WINDOW_S = 30.0
"""Seconds of history each vehicle keeps for snapshots."""
MAX_POINTS = 4000
"""Points per line in a snapshot (longer series are decimated)."""
SERIES = ("t", "z_m", "z_ref_m", "roll_rad", "roll_ref_rad", "u1_n", "u2_n_m", "u3_n_m", "u4_n_m")


def _schema(title: str, names: Sequence[str]) -> dict[str, Any]:
    props: dict[str, Any] = {"t_boot_ms": {"type": "integer"}, "t_mission_s": {"type": ["number", "null"]}}
    props.update({n: {"type": ["number", "null"]} for n in names})
    return {"title": title, "type": "object", "properties": props}


PLOT_CHANNELS: dict[str, dict[str, Any]] = {
    "altitude": _schema("dashboard.altitude", ("z_m", "z_ref_m")),
    "roll": _schema("dashboard.roll", ("roll_rad", "roll_ref_rad")),
    "u": _schema("dashboard.u", ("u1_n", "u2_n_m", "u3_n_m", "u4_n_m")),
}


def plot_messages(step: dict[str, Any]) -> dict[str, dict[str, Any]]:
    """The altitude, roll and u messages of one step sample (raises KeyError/TypeError/IndexError)."""
    state, ref, u = step["state"], step["ref"], step["u"]
    base = {"t_boot_ms": step["t_boot_ms"], "t_mission_s": step.get("t_mission_s")}
    return {
        "altitude": {**base, "z_m": state["z_m"], "z_ref_m": ref["z"][0]},
        "roll": {**base, "roll_rad": state["roll_rad"], "roll_ref_rad": ref["roll"][0]},
        "u": {**base, "u1_n": u[0], "u2_n_m": u[1], "u3_n_m": u[2], "u4_n_m": u[3]},
    }


class History:
    """The last ``window_s`` seconds of one vehicle's plotted series."""

    def __init__(self, window_s: float = WINDOW_S) -> None:
        self.window_s = window_s
        self._rows: collections.deque[tuple[float, ...]] = collections.deque()
        self._lock = threading.Lock()

    def add(self, msgs: dict[str, dict[str, Any]]) -> None:
        a, r, u = msgs["altitude"], msgs["roll"], msgs["u"]
        t = a["t_mission_s"] if a["t_mission_s"] is not None else a["t_boot_ms"] / 1000.0
        raw = (t, a["z_m"], a["z_ref_m"], r["roll_rad"], r["roll_ref_rad"], u["u1_n"], u["u2_n_m"], u["u3_n_m"],
               u["u4_n_m"])
        row = tuple(float("nan") if v is None else float(v) for v in raw)
        with self._lock:
            if self._rows and t < self._rows[-1][0]:
                self._rows.clear()  # mission time restarted: a new run
            self._rows.append(row)
            while self._rows and self._rows[0][0] < t - self.window_s:
                self._rows.popleft()

    def columns(self) -> dict[str, list[float]]:
        with self._lock:
            rows = list(self._rows)
        step = max(1, len(rows) // MAX_POINTS)
        rows = rows[::step]
        return {name: [row[i] for row in rows] for i, name in enumerate(SERIES)}


def render_png(cols: dict[str, list[float]], title: str) -> bytes:
    """Altitude, roll, U1 and U2..U4 against time, as PNG bytes."""
    fig = Figure(figsize=(9, 9), dpi=90)
    FigureCanvasAgg(fig)
    axes = fig.subplots(4, 1, sharex=True)
    t = cols["t"]
    panels = (
        (("z_m", "z"), ("z_ref_m", "z ref")), (("roll_rad", "roll"), ("roll_ref_rad", "roll ref")),
        (("u1_n", "U1"),), (("u2_n_m", "U2"), ("u3_n_m", "U3"), ("u4_n_m", "U4")),
    )
    labels = ("altitude [m]", "roll [rad]", "U1 [N]", "U2..U4 [N m]")
    for ax, lines, ylabel in zip(axes, panels, labels):
        for name, label in lines:
            ax.plot(t, cols[name], label=label, linestyle="--" if "ref" in name else "-")
        ax.set_ylabel(ylabel)
        ax.grid(True, alpha=0.3)
        ax.legend(loc="upper right", fontsize="small")
    axes[-1].set_xlabel("mission time [s]")
    axes[0].set_title(title)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    return buf.getvalue()


class Dashboard:
    """Relays samples to Foxglove channels, feeds the web page and keeps the history the snapshots show.

    The foxglove-sdk server listens on an ephemeral loopback port behind the Foxglove front
    on ``host:port`` (both subprotocols, :mod:`mission.webdash`); the page is on
    ``host:web_port``. Both are up when the constructor returns. Raises RuntimeError if a
    server cannot start.
    """

    def __init__(self, host: str = "127.0.0.1", port: int = 8765, window_s: float = WINDOW_S,
                 web_port: int = 8766) -> None:
        self._ctx = foxglove.Context()
        self.server = foxglove.start_server(name="itsmc-sitl", host="127.0.0.1", port=0, context=self._ctx)
        self.store = webdash.LiveStore()
        try:
            self.web = webdash.WebFront(self.store, host, web_port, port, self.server.port)
        except RuntimeError:
            self.server.stop()
            raise
        self.window_s = window_s
        self._channels: dict[str, foxglove.Channel] = {}
        self.history: dict[int, History] = {}
        self.relayed = 0
        self.intake = Intake("dashboard")
        """What was refused (not relayed, not plotted), by reason."""

    def app_url(self) -> str:
        """The Foxglove app's address that opens this dashboard's WebSocket."""
        return "https://app.foxglove.dev?ds=foxglove-websocket&ds.url=" + quote(self.web.foxglove_url, safe="")

    def _channel(self, topic: str, schema: dict[str, Any]) -> foxglove.Channel:
        ch = self._channels.get(topic)
        if ch is None:
            ch = self._channels[topic] = foxglove.Channel(topic, schema=schema, context=self._ctx)
        return ch

    def on_sample(self, key: str, payload: bytes, t_rx_ns: int, source: str | None = None,
                  history: bool = False) -> None:
        """Relay one sample from publisher ``source`` if the intake admits it."""
        got = self.intake.admit(key, payload, source, history)
        if got is None:
            return
        name, schema = schema_for(key)
        self._channel("/" + key, {**schema, "title": name}).log(payload, log_time=t_rx_ns)
        self.relayed += 1
        self.store.add(got, payload, t_rx_ns)
        if got.topic != "companion/step":
            return
        msgs = plot_messages(got.value)
        self.history.setdefault(got.sysid, History(self.window_s)).add(msgs)
        for chan, msg in msgs.items():
            ch = self._channel(f"/uav/{got.sysid}/{chan}", PLOT_CHANNELS[chan])
            if ch.has_sinks():
                ch.log(msg, log_time=t_rx_ns)

    def snapshot(self, sysid: int) -> bytes | None:
        """PNG of vehicle ``sysid``'s plots, None if it has sent no step sample."""
        h = self.history.get(sysid)
        if h is None:
            return None
        return render_png(h.columns(), f"uav/{sysid}: last {self.window_s:g} s")

    def answer(self, query: zenoh.Query) -> None:
        """Reply to a get on ``uav/<sysid>/dashboard/snapshot`` with the PNG (or an error saying why not)."""
        key = str(query.key_expr)
        parsed = key.split("/")
        if len(parsed) != 4 or not parsed[1].isdigit():
            query.reply_err(f"not a snapshot key: {key}".encode())
            return
        try:
            png = self.snapshot(int(parsed[1]))
        except Exception as exc:  # a plot that cannot be drawn must not stop the next snapshots
            log.exception("snapshot of %s failed", key)
            query.reply_err(f"snapshot failed: {type(exc).__name__}: {exc}"[:500].encode())
            return
        if png is None:
            query.reply_err(f"no step samples from uav/{parsed[1]} yet".encode())
            return
        query.reply(key, png, encoding=zenoh.Encoding.IMAGE_PNG)

    def serve(self, queryable: zenoh.Queryable) -> None:
        """Answer snapshot queries until ``queryable`` is undeclared."""
        for query in queryable:
            try:
                self.answer(query)
            except zenoh.ZError as exc:
                log.warning("snapshot query not answered: %s", zs.zenoh_error_text(exc))
            except Exception:  # this thread must outlive any one query
                log.exception("snapshot query not answered")
            finally:
                query.drop()  # sends the final reply now, not when the next query comes

    def stop(self) -> None:
        self.web.stop()
        self.server.stop()


def run(options: ZenohOptions, host: str = "127.0.0.1", port: int = 8765, snapshot: Path | None = None,
        sysid: int = 1, timeout_s: float | None = None, stdout: TextIO = sys.stdout, web_port: int = 8766) -> int:
    """``mission dashboard``: serve until a signal (or the timeout); SIGUSR1 writes ``snapshot``.

    The page (``host:web_port``) and the Foxglove WebSocket (``host:port``) are up before the
    Zenoh session: a viewer opened first waits for data.
    """
    config = options.config(default_listen=(schema.DASHBOARD_ENDPOINT,))  # bad options: no server started
    with Lifetime(timeout_s) as lifetime:
        try:
            dash = Dashboard(host, port, web_port=web_port)
        except (RuntimeError, OSError) as exc:
            raise TelemetryError(f"cannot start the dashboard's servers on {host} (WebSocket {port}, "
                                 f"page {web_port}): {exc}") from exc
        print(f"Foxglove WebSocket server on {dash.web.foxglove_url}\n"
              f"open in the Foxglove app: {dash.app_url()}\n"
              f"web page on {dash.web.url}", file=stdout, flush=True)
        try:
            session = open_waiting(config, lifetime)
        except BaseException:
            dash.stop()
            raise
        if session is None:
            dash.stop()
            print(f"dashboard stopped ({lifetime.ended()}) before Zenoh connected", file=stdout, flush=True)
            return 0
        stream = TelemetryStream("dashboard", session, dash.on_sample, history="uav/*/companion/event")
        # Queries through a channel served by a thread of ours (a Zenoh callback thread would
        # run matplotlib outside our control and keep the interpreter alive at exit).
        queryable = session.declare_queryable("uav/*/dashboard/snapshot", zenoh.handlers.FifoChannel(8))
        server = threading.Thread(target=dash.serve, args=(queryable,), name="snapshot", daemon=True)
        server.start()
        wanted = threading.Event()
        previous = None
        if snapshot is not None and threading.current_thread() is threading.main_thread():
            previous = signal.signal(signal.SIGUSR1, lambda *_: wanted.set())

        def tick() -> None:
            if not wanted.is_set():
                return
            wanted.clear()
            assert snapshot is not None  # only a snapshot path installs the handler that sets ``wanted``
            png = dash.snapshot(sysid)
            if png is None:
                log.warning("snapshot requested, but no step samples from uav/%d yet", sysid)
                return
            snapshot.write_bytes(png)
            print(f"wrote {snapshot}", file=stdout, flush=True)

        print("PNG snapshots: mission snapshot --sysid N --out FILE.png"
              + (f", or kill -USR1 {os.getpid()} for {snapshot}" if snapshot is not None else ""), file=stdout,
              flush=True)
        try:
            reason = lifetime.run(None, tick, 0.2)
        finally:
            if previous is not None:
                signal.signal(signal.SIGUSR1, previous)
            queryable.undeclare()
            server.join(10.0)
            stream.close()
            dash.stop()
    refused = {k: v for k, v in dash.intake.counts().items() if v}
    print(f"dashboard stopped ({reason}): {dash.relayed} samples relayed, refused "
          + (", ".join(f"{v} {k}" for k, v in refused.items()) if refused else "none"), file=stdout, flush=True)
    return 0


def fetch_snapshot(options: ZenohOptions, sysid: int, out: Path, timeout_s: float = 5.0,
                   stdout: TextIO = sys.stdout) -> int:
    """``mission snapshot``: ask a running dashboard for a PNG; retried until ``timeout_s``.

    By default connects to the dashboard's :data:`mavwire.schema.DASHBOARD_ENDPOINT`.
    Raises TelemetryError if no dashboard answers with a PNG.
    """
    session = zs.open_session(options.config(default_connect=(schema.DASHBOARD_ENDPOINT,), default_listen=()))
    key = schema.snapshot_key(sysid)
    deadline = time.monotonic() + timeout_s
    errors: list[str] = []
    try:
        while time.monotonic() < deadline:
            # One get may wait for the rest of the time: drawing the plots takes a second or more.
            for reply in session.get(key, timeout=max(0.1, deadline - time.monotonic())):
                if reply.ok is not None:
                    out.parent.mkdir(parents=True, exist_ok=True)
                    out.write_bytes(reply.ok.payload.to_bytes())
                    print(f"wrote {out}", file=stdout, flush=True)
                    return 0
                assert reply.err is not None  # a reply is either ok or an error
                errors.append(reply.err.payload.to_bytes().decode(errors="replace"))
            if errors:
                break
            time.sleep(0.1)  # the link or the dashboard's queryable may not be up yet
    finally:
        session.close()
    raise TelemetryError(f"no snapshot on {key}: " + ("; ".join(errors) if errors
                                                          else f"no dashboard answered within {timeout_s:g} s"))
