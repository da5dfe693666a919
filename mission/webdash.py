"""The dashboard's web page and its Foxglove subprotocol front (runtime).

``mission dashboard`` serves, on one thread with its own Tornado loop:

- a Bokeh server page (default ``http://127.0.0.1:8766/``) that works with no
  internet: BokehJS comes from the installed wheel through the server's own
  ``/static/`` route (no CDN, no build step). Per vehicle seen under ``uav/*`` (a selector lists them as they
  appear): altitude and roll with their references, U1 and U2..U4, the sliding
  variables ``s`` and ``xi`` of the four channels, the events (mode, arming,
  failsafe, stale state, the rest) as a timeline, link health of every vehicle
  and the live metrics of ``mission analyze`` when it runs. Pause freezes the
  plots (the data keeps coming in), the tools zoom and pan, the window selector
  sets how many seconds are shown, and the links download what is shown (that
  vehicle, that window) as CSV or as MCAP (the samples as received);
- the Foxglove WebSocket front (default ``ws://127.0.0.1:8765``): it accepts the
  ``foxglove.sdk.v1`` and ``foxglove.websocket.v1`` subprotocols (the same
  protocol under two names: Foxglove's app and SDK clients offer the first,
  Lichtblick, older Foxglove Studio and ``@foxglove/ws-protocol`` clients the
  second) and relays every frame both ways to the foxglove-sdk server, which
  listens on an ephemeral loopback port and speaks only ``foxglove.sdk.v1``.

Both are up before Zenoh is: a viewer opened first waits for data.

Time on the plots is the plant's time since boot [s] (``t_boot_ms`` / 1000),
which every step, truth sample and event carries.
"""

from __future__ import annotations

import asyncio
import collections
import csv
import html
import io
import logging
import math
import threading
import time
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from bokeh.core.properties import Float
from bokeh.model import DataModel
from tornado import web, websocket
from tornado.ioloop import IOLoop

from mission.analysis import replaced_count
from mission.intake import Admitted

if TYPE_CHECKING:
    from bokeh.application import Application
    from bokeh.document import Document
    from bokeh.server.server import Server
    from tornado.httpserver import HTTPServer

log = logging.getLogger(__name__)

SUBPROTOCOLS = ("foxglove.sdk.v1", "foxglove.websocket.v1")
"""The Foxglove WebSocket subprotocols the front accepts, preferred first."""
UPSTREAM_SUBPROTOCOL = "foxglove.sdk.v1"
"""What the foxglove-sdk server behind the front speaks."""

STEP_COLUMNS = ("seq", "t_s", "z_m", "z_ref_m", "roll_rad", "roll_ref_rad", "u1_n", "u2_n_m", "u3_n_m", "u4_n_m",
                "s_z", "xi_z", "s_roll", "xi_roll", "s_pitch", "xi_pitch", "s_yaw", "xi_yaw", "rx_ms")
"""One row per step sample: seq, plant time [s], state and reference (m, rad), U1 [N], U2..U4 [N m],
s and xi per channel, receive time (wall clock, ms since the Unix epoch)."""
CHANNELS = ("z", "roll", "pitch", "yaw")
KEEP_S = 120.0
"""Seconds of history kept per vehicle (plant time); the longest window the page offers."""
WINDOWS_S = (5.0, 10.0, 30.0, 60.0, 120.0)
"""Time windows the page offers [s]."""
DEFAULT_WINDOW_S = 30.0
MAX_EVENTS = 2000
"""Events kept per vehicle."""
RATE_SPAN_S = 2.0
"""Span of receive times over which rates are measured [s]."""
MAX_DRAWN = 1000
"""Points per line the page draws over its window (steps are thinned to one per window / MAX_DRAWN
seconds, plus the newest of each update)."""
UPDATE_MS = 100
"""How often at most each page's plots take the new samples [ms]."""
ACK_TIMEOUT_MS = 5000
"""How long a page's update waits for the browser to draw the previous one [ms]: a page streams
its next rows only once its browser has drawn the last ones, so a slow browser gets fewer, larger
updates of the newest state instead of a queue; after this long it streams anyway (a page whose
acknowledgement was lost must not stop)."""
SLOW_MS = 1000
"""How often each page refreshes its text (the readout of the newest step, the tables), its events and
its download links [ms]: a Div's new text lays out its root again, which costs the browser more than
the text is worth at the plots' rate."""
LANES = ("mode", "arming", "failsafe", "stale_state", "other")
"""Timeline lanes; every event kind not named goes to ``other``."""


def _num(v: Any) -> float:
    return float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) else math.nan


def step_row(step: dict[str, Any], rx_ms: float) -> tuple[float, ...]:
    """The :data:`STEP_COLUMNS` row of an admitted step sample (missing values as NaN)."""
    state, ref, ch, u = step.get("state") or {}, step.get("ref") or {}, step.get("channels") or {}, step.get("u") or []
    u = list(u) + [None] * (4 - len(u))

    def ref0(name: str) -> float:
        r = ref.get(name)
        return _num(r[0]) if isinstance(r, list) and r else math.nan

    internals = []
    for c in CHANNELS:
        d = ch.get(c) or {}
        internals += [_num(d.get("s")), _num(d.get("xi"))]
    return (float(step["seq"]), step["t_boot_ms"] / 1000.0, _num(state.get("z_m")), ref0("z"),
            _num(state.get("roll_rad")), ref0("roll"), *(_num(x) for x in u[:4]), *internals, rx_ms)


@dataclass
class VehicleLive:
    """What the page shows of one vehicle: its rows, raw samples, events, health and metrics."""

    sysid: int
    rows: collections.deque[tuple[float, ...]] = field(default_factory=collections.deque)
    total: int = 0
    """Step rows added so far (pages stream the rows past the count they have)."""
    raw: collections.deque[tuple[str, bytes, int, float]] = field(default_factory=collections.deque)
    """(key, payload, receive ns, plant time s) of every admitted sample, for the MCAP download."""
    events: collections.deque[dict[str, Any]] = field(default_factory=lambda: collections.deque(maxlen=MAX_EVENTS))
    truth_rx: collections.deque[float] = field(default_factory=lambda: collections.deque(maxlen=8192))
    last_seq: int | None = None
    missing: int = 0
    """Step seq numbers skipped (samples dropped on the way)."""
    max_gap_ms: float = 0.0
    """Largest interval between two step samples' receive times [ms]."""
    replaced_live: dict[str, int] = field(default_factory=dict)
    """Replaced ticks by reason, from the companion's ``safety`` events (counts so far)."""
    replaced_final: int | None = None
    """Replaced ticks the last ``mission_end`` reported."""
    metrics: dict[str, Any] | None = None
    """The last live metrics document of ``mission analyze``."""
    restarts: int = 0
    """Times the plant time went backwards (a new run): the history was cleared."""


class LiveStore:
    """The last :data:`KEEP_S` seconds of every vehicle, filled from the Zenoh thread, read by pages.

    All methods are thread-safe.
    """

    def __init__(self, keep_s: float = KEEP_S) -> None:
        if not keep_s > 0:
            raise ValueError(f"keep_s must be > 0 s, got {keep_s!r}")
        self.keep_s = keep_s
        self._vehicles: dict[int, VehicleLive] = {}
        self._lock = threading.Lock()

    def add(self, got: Admitted, payload: bytes, t_rx_ns: int) -> None:
        """Take one admitted sample received at ``t_rx_ns`` (wall clock, ns since the Unix epoch)."""
        obj = got.value
        rx_ms = t_rx_ns / 1e6
        t_s = obj["t_boot_ms"] / 1000.0 if isinstance(obj.get("t_boot_ms"), int) else None
        with self._lock:
            v = self._vehicles.get(got.sysid)
            if v is None:
                v = self._vehicles[got.sysid] = VehicleLive(got.sysid)
            if got.topic == "companion/step":
                self._add_step(v, obj, rx_ms)
            elif got.topic == "companion/event":
                self._add_event(v, obj)
            elif got.topic == "plant/truth":
                v.truth_rx.append(rx_ms)
            elif got.topic == "analysis/metrics":
                v.metrics = obj
            v.raw.append((got.key, payload, t_rx_ns, t_s if t_s is not None else (v.rows[-1][1] if v.rows else 0.0)))
            self._trim(v)

    def _add_step(self, v: VehicleLive, obj: dict[str, Any], rx_ms: float) -> None:
        row = step_row(obj, rx_ms)
        if v.rows and row[1] < v.rows[-1][1]:  # plant time went back: a new run
            v.rows.clear()
            v.raw.clear()
            v.last_seq = None
            v.restarts += 1
        seq = obj["seq"]
        if v.last_seq is not None and seq > v.last_seq + 1:
            v.missing += seq - v.last_seq - 1
        v.last_seq = seq
        if v.rows:
            v.max_gap_ms = max(v.max_gap_ms, rx_ms - v.rows[-1][-1])
        v.rows.append(row)
        v.total += 1

    @staticmethod
    def _add_event(v: VehicleLive, obj: dict[str, Any]) -> None:
        if any(e.get("seq") == obj.get("seq") for e in v.events):
            return  # a history reply of an event already seen live
        v.events.append(obj)
        kind = obj.get("kind")
        if kind == "safety" and isinstance(obj.get("count"), int):
            what = str(obj.get("detail", "")).split(":", 1)[0] or "safety"
            v.replaced_live[what] = max(v.replaced_live.get(what, 0), obj["count"])
        elif kind == "mission_end":
            v.replaced_final = replaced_count(obj)

    def _trim(self, v: VehicleLive) -> None:
        if v.rows:
            oldest = v.rows[-1][1] - self.keep_s
            while v.rows and v.rows[0][1] < oldest:
                v.rows.popleft()
            while v.raw and v.raw[0][3] < oldest:
                v.raw.popleft()

    # -- reading -------------------------------------------------------------------
    def vehicles(self) -> list[int]:
        """The sysids seen so far, in order."""
        with self._lock:
            return sorted(self._vehicles)

    def rows_since(self, sysid: int, have: int, window_s: float) -> tuple[list[tuple[float, ...]], int]:
        """The rows of ``sysid`` added after the first ``have`` ones (at most the last ``window_s``
        seconds of them) and the new count. A page that has more than were ever added (a new run
        cleared the history) gets the whole window."""
        with self._lock:
            v = self._vehicles.get(sysid)
            if v is None:
                return [], 0
            new = v.total - have
            if new <= 0 and have <= v.total:
                return [], v.total
            rows = list(v.rows)[-new:] if 0 < new <= len(v.rows) else list(v.rows)
            total = v.total
        if rows:
            start = rows[-1][1] - window_s
            rows = [r for r in rows if r[1] >= start]
        return rows, total

    def window(self, sysid: int, window_s: float, until_s: float | None = None) -> list[tuple[float, ...]]:
        """The rows of ``sysid`` in the ``window_s`` seconds (plant time) ending at ``until_s``
        (default: the newest row)."""
        with self._lock:
            v = self._vehicles.get(sysid)
            rows = list(v.rows) if v is not None else []
        if not rows:
            return []
        end = rows[-1][1] if until_s is None else until_s
        return [r for r in rows if end - window_s <= r[1] <= end]

    def raw_window(self, sysid: int, window_s: float, until_s: float | None = None) -> list[tuple[str, bytes, int]]:
        """(key, payload, receive ns) of every sample of ``sysid`` in the window of :meth:`window`."""
        with self._lock:
            v = self._vehicles.get(sysid)
            raw = list(v.raw) if v is not None else []
            newest = v.rows[-1][1] if v is not None and v.rows else None
        if not raw:
            return []
        end = until_s if until_s is not None else (newest if newest is not None else raw[-1][3])
        return [(k, p, t) for k, p, t, ts in raw if end - window_s <= ts <= end]

    def events(self, sysid: int) -> list[dict[str, Any]]:
        with self._lock:
            v = self._vehicles.get(sysid)
            return list(v.events) if v is not None else []

    def metrics(self, sysid: int) -> dict[str, Any] | None:
        with self._lock:
            v = self._vehicles.get(sysid)
            return v.metrics if v is not None else None

    def health(self, now_ms: float | None = None) -> list[dict[str, Any]]:
        """Link health of every vehicle: step and truth rates [Hz] over the last :data:`RATE_SPAN_S`,
        the age of the newest step [s], missing (dropped) steps, the largest receive gap [ms] and
        replaced ticks (live from ``safety`` events; as reported by ``mission_end``)."""
        now_ms = time.time() * 1e3 if now_ms is None else now_ms
        out = []
        with self._lock:
            for sysid in sorted(self._vehicles):
                v = self._vehicles[sysid]
                since = now_ms - RATE_SPAN_S * 1e3
                n_step = 0
                for r in reversed(v.rows):
                    if r[-1] < since:
                        break
                    n_step += 1
                n_truth = sum(1 for t in v.truth_rx if t >= since)
                out.append({"sysid": sysid, "step_hz": n_step / RATE_SPAN_S, "truth_hz": n_truth / RATE_SPAN_S,
                            "age_s": (now_ms - v.rows[-1][-1]) / 1e3 if v.rows else None,
                            "steps": v.total, "missing": v.missing, "max_gap_ms": v.max_gap_ms,
                            "replaced_live": sum(v.replaced_live.values()), "replaced_final": v.replaced_final})
        return out


def csv_bytes(rows: Iterable[tuple[float, ...]]) -> bytes:
    """The rows as CSV with a header of :data:`STEP_COLUMNS` (NaN written as an empty field)."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(STEP_COLUMNS)
    for r in rows:
        w.writerow([int(r[0]), *("" if math.isnan(x) else repr(x) for x in r[1:])])
    return buf.getvalue().encode()


def mcap_bytes(samples: Iterable[tuple[str, bytes, int]]) -> bytes:
    """An MCAP file of (key, payload, receive ns) samples, channels as ``mission record`` writes them."""
    from mission.record import McapRecorder

    buf = io.BytesIO()
    rec = McapRecorder(buf)
    for key, payload, t_ns in samples:
        rec.write(key, payload, t_ns)
    rec.finish()
    return buf.getvalue()


# ---------------------------------------------------------------------------------
# Foxglove front: both subprotocols, relayed to the foxglove-sdk server
# ---------------------------------------------------------------------------------
class FoxgloveFront(websocket.WebSocketHandler):
    """One viewer's connection, relayed frame by frame to the foxglove-sdk server at ``upstream``."""

    def initialize(self, upstream: str) -> None:
        self._upstream_url = upstream
        self._upstream: websocket.WebSocketClientConnection | None = None

    def check_origin(self, origin: str) -> bool:
        return True  # the Foxglove app runs in a browser page of its own origin; access is by address

    async def get(self, *args: Any, **kwargs: Any) -> None:
        offered = [p.strip() for p in self.request.headers.get("Sec-WebSocket-Protocol", "").split(",") if p.strip()]
        if not any(p in SUBPROTOCOLS for p in offered):
            self.set_status(400)
            self.finish(f"Foxglove WebSocket: offer one of the subprotocols {', '.join(SUBPROTOCOLS)}; "
                        f"offered: {', '.join(offered) or 'none'}\n")
            return
        await super().get(*args, **kwargs)

    def select_subprotocol(self, subprotocols: list[str]) -> str | None:
        for p in SUBPROTOCOLS:
            if p in subprotocols:
                return p
        return None

    async def open(self, *args: str, **kwargs: str) -> None:
        try:
            self._upstream = await websocket.websocket_connect(self._upstream_url, subprotocols=[UPSTREAM_SUBPROTOCOL],
                                                               max_message_size=1 << 26)
        except OSError as exc:
            log.warning("Foxglove front: the relay at %s refused: %s", self._upstream_url, exc)
            self.close(1011, "relay unavailable")
            return
        IOLoop.current().add_callback(self._pump, self._upstream)

    async def _pump(self, up: websocket.WebSocketClientConnection) -> None:
        while True:
            msg = await up.read_message()
            if msg is None:
                break
            try:
                await self.write_message(msg, binary=isinstance(msg, bytes))
            except websocket.WebSocketClosedError:
                break
        up.close()
        if self.ws_connection is not None:
            self.close()

    async def on_message(self, message: str | bytes) -> None:
        if self._upstream is not None:
            await self._upstream.write_message(message, binary=isinstance(message, bytes))

    def on_close(self) -> None:
        if self._upstream is not None:
            self._upstream.close()


# ---------------------------------------------------------------------------------
# Downloads
# ---------------------------------------------------------------------------------
def _window_args(handler: web.RequestHandler) -> tuple[float, float | None]:
    try:
        window_s = float(handler.get_query_argument("window_s", str(DEFAULT_WINDOW_S)))
        until = handler.get_query_argument("until_s", "")
        until_s = float(until) if until else None
    except ValueError as exc:
        raise web.HTTPError(400, reason=f"window_s and until_s must be numbers of seconds: {exc}") from None
    if not (math.isfinite(window_s) and window_s > 0) or (until_s is not None and not math.isfinite(until_s)):
        raise web.HTTPError(400, reason="window_s must be > 0 and until_s finite")
    return window_s, until_s


class DownloadHandler(web.RequestHandler):
    """``GET /download/<sysid>.csv|mcap?window_s=S&until_s=T``: what the page shows, as a file."""

    def initialize(self, store: LiveStore) -> None:
        self.store = store

    async def get(self, sysid: str, fmt: str) -> None:
        window_s, until_s = _window_args(self)
        n = int(sysid)
        if n not in self.store.vehicles():
            raise web.HTTPError(404, reason=f"no samples from uav/{n}")
        # Built on a worker thread: the loop keeps serving the pages (an MCAP of 120 s of four
        # vehicles takes seconds to write).
        body = await IOLoop.current().run_in_executor(None, self._build, n, fmt, window_s, until_s)
        ctype = "text/csv" if fmt == "csv" else "application/octet-stream"
        self.set_header("Content-Type", ctype)
        self.set_header("Content-Disposition", f'attachment; filename="uav{n}-last{window_s:g}s.{fmt}"')
        self.finish(body)

    def _build(self, n: int, fmt: str, window_s: float, until_s: float | None) -> bytes:
        if fmt == "csv":
            return csv_bytes(self.store.window(n, window_s, until_s))
        return mcap_bytes(self.store.raw_window(n, window_s, until_s))


# ---------------------------------------------------------------------------------
# The page
# ---------------------------------------------------------------------------------
_DRAWN_JS = """
const drawn = window.dash_drawn = [];
let last = null, painted = null;
function frame() {
    const now = Date.now();
    if (painted !== null) {  // the previous frame painted these rows: they are on the screen now
        const [v, seq, rx] = painted;
        drawn.push([v, seq, now, now - rx]);
        if (drawn.length > 20000) drawn.splice(0, 10000);
        ack.drawn_rx_ms = rx;
        painted = null;
    }
    const seq = source.data.seq, n = seq.length;
    if (n && seq[n - 1] !== last) {  // new rows: the plots paint them in this frame
        last = seq[n - 1];
        painted = [vehicle.value, last, source.data.rx_ms[n - 1]];
    }
    requestAnimationFrame(frame);
}
requestAnimationFrame(frame);
"""
"""Notes in ``window.dash_drawn``, for tests and the bench, [vehicle, newest seq, wall ms, ms since the
dashboard received that sample] for every new newest point, at the start of the animation frame after
the one that painted it (the plots paint in the first frame after new rows arrive), and then tells
the server (:class:`PageAck`) the receive time of that row."""


_STYLESHEETS_JS = """
const sheet = Bokeh.require("core/dom").InlineStyleSheet;
const update = sheet && sheet.prototype._update;
const rounded = (css) => css.replace(/-?\\d+(\\.\\d+)?(e-?\\d+)?/g, (x) => (+x).toFixed(3));
if (typeof update === "function") {
    sheet.prototype._update = function (css) {
        const now = this.el.textContent;
        if (now !== css && rounded(now) !== rounded(css)) update.call(this, css);
    };
}
"""
"""Keeps BokehJS from rewriting a style sheet with the text it already has, to a thousandth of a pixel.
Every renderer of a plot writes its position as a style sheet on every paint (the same text while the
plot keeps its size, but for rounding: a width of 1305 px comes as ``1304.9999999999998px`` on one
paint and ``1305px`` on the next), and then reads its colours from the computed style: each write
made the browser compute the styles of the page again, for every renderer of every plot on every
update (a fifth of the page's main-thread time)."""

_CSS_VALUES_JS = """
const visual = Bokeh.require("core/visuals/visual").VisualProperties;
const values = new WeakMap();  // element -> Map(custom property name -> value)
visual.prototype._get_css_value = function (name) {
    let known = values.get(this.obj.el);
    if (known === undefined) values.set(this.obj.el, known = new Map());
    const prop = `${this.css_prefix}${name}`;
    let value = known.get(prop);
    if (value === undefined) known.set(prop, value = getComputedStyle(this.obj.el).getPropertyValue(prop));
    return value;
};
const plot = Bokeh.require("models/plots/plot_canvas").PlotView.prototype;
const font_size = Object.getOwnPropertyDescriptor(plot, "base_font_size").get;
const font_sizes = new WeakMap();  // element -> its font size [px] (null: not in px)
Object.defineProperty(plot, "base_font_size", {configurable: true, get() {
    if (!font_sizes.has(this.el)) font_sizes.set(this.el, font_size.call(this));
    return font_sizes.get(this.el);
}});
"""
"""Reads each ``--bk-*`` custom property of an element, and each plot's font size, once. BokehJS looks
up a CSS custom property (``--bk-text-color``, ``--bk-line-width``, ...) in the computed style of the
view's element before every colour, width and font it uses, and a plot's font size before measuring
each group of labels; each lookup after a change to the page recomputes the page's styles: a plot's
repaint did it for every tick label, title and legend entry (the largest single cost of a frame, with
the tick labels' measuring). The page sets no such property and no font size changes while it is open,
so the first answer (no custom value: the model's own; 12 px, read in the page) stays right."""

_KEYS_JS = """
for (const [key, drawn] of pairs) {
    key.connect(key.properties.visible.change, () => { drawn.visible = key.visible; });
}
"""
"""Shows and hides each plotted line with its legend key (a click on the key toggles the key)."""


class PageAck(DataModel):
    """What a page's browser has drawn, set by the page (:data:`_DRAWN_JS`) and read by the server."""

    drawn_rx_ms = Float(default=-1.0, help="receive time of the newest row drawn (ms since the Unix epoch; -1: none)")


def _fmt(v: Any, digits: int = 4) -> str:
    """``v`` as HTML text: floats to ``digits`` significant digits, None and non-finite as "-"."""
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "-"
    if isinstance(v, float):
        return f"{v:.{digits}g}"
    return html.escape(str(v)[:80])


def _health_html(rows: list[dict[str, Any]]) -> str:
    head = ("<tr><th>uav</th><th>step Hz</th><th>truth Hz</th><th>last [s ago]</th><th>steps</th>"
            "<th>dropped</th><th>max gap [ms]</th><th>replaced (live / at end)</th></tr>")
    body = "".join(
        f"<tr><td>{h['sysid']}</td><td>{h['step_hz']:.0f}</td><td>{h['truth_hz']:.0f}</td>"
        f"<td>{_fmt(h['age_s'], 2)}</td><td>{h['steps']}</td><td>{h['missing']}</td>"
        f"<td>{h['max_gap_ms']:.0f}</td><td>{h['replaced_live']} / {_fmt(h['replaced_final'])}</td></tr>"
        for h in rows)
    return f"<b>Link health</b><table class='dash'>{head}{body}</table>"


def _metrics_html(doc: dict[str, Any] | None) -> str:
    """The metrics table of a live metrics document (admitted, so only ``sysid`` and ``final`` are
    checked: anything else of another shape shows as "-", and every name and value is escaped)."""
    if doc is None:
        return "<b>Metrics</b>: no <code>mission analyze</code> running for this vehicle"
    est = doc.get("metrics_estimate")
    est = {ch: m for ch, m in est.items() if isinstance(m, dict)} if isinstance(est, dict) else {}
    if not est:
        return f"<b>Metrics</b>: none yet ({_fmt(doc.get('reason'))})"
    names = sorted({k for m in est.values() for k in m})[:20]
    head = "<tr><th>channel</th>" + "".join(f"<th>{_fmt(n)}</th>" for n in names) + "</tr>"
    body = "".join(f"<tr><td>{_fmt(ch)}</td>" + "".join(f"<td>{_fmt(m.get(n))}</td>" for n in names) + "</tr>"
                   for ch, m in est.items())
    return (f"<b>Metrics</b> (estimate, {'final' if doc.get('final') else 'live'})"
            f"<table class='dash'>{head}{body}</table>")


def _readout_html(row: tuple[float, ...] | None, sysid: int | None) -> str:
    if row is None:
        return "waiting for telemetry under uav/* ..." if sysid is None else f"uav/{sysid}: no step yet"
    vals = dict(zip(STEP_COLUMNS, row))
    items = [("seq", str(int(vals["seq"]))), ("t [s]", f"{vals['t_s']:.3f}")]
    items += [(n, repr(vals[n])) for n in ("z_m", "z_ref_m", "roll_rad", "roll_ref_rad", "u1_n")]
    return f"<b>uav/{sysid}</b> " + " ".join(f"<span class='{k.split()[0]}'>{k}={v}</span>" for k, v in items)


def _links_html(sysid: int, window_s: float, until_s: float | None) -> str:
    q = f"window_s={window_s:g}" + (f"&until_s={until_s!r}" if until_s is not None else "")
    return (f"download what is shown: <a href='/download/{sysid}.csv?{q}' download>CSV</a> · "
            f"<a href='/download/{sysid}.mcap?{q}' download>MCAP</a>")


_STYLE = ("<style>table.dash{border-collapse:collapse;font:12px monospace}"
          "table.dash td,table.dash th{border:1px solid #ccc;padding:1px 6px;text-align:right}</style>")


def make_app(store: LiveStore, foxglove_url: str) -> Application:
    """The Bokeh application of the page, reading ``store``."""
    from bokeh.application import Application
    from bokeh.application.handlers.function import FunctionHandler
    from bokeh.layouts import column, row
    from bokeh.models import ColumnDataSource, CustomJS, DataRange1d, FactorRange, HoverTool
    from bokeh.models.annotations import Legend, LegendItem
    from bokeh.models.widgets import Div, Select, Toggle
    from bokeh.palettes import Category10_4
    from bokeh.plotting import figure

    def build(doc: Document) -> None:
        state: dict[str, Any] = {"sysid": None, "have": 0, "until_s": None, "kept_t": -math.inf, "slow_at": 0.0,
                                 "sent_rx": None, "sent_at": 0.0, "newest": None}
        ack = PageAck(name="ack")
        def empty() -> dict[str, list[Any]]:
            return {c: [] for c in STEP_COLUMNS}  # new lists: streaming extends the source's lists in place

        source = ColumnDataSource(empty(), name="steps")
        events = ColumnDataSource({"t_s": [], "lane": [], "kind": [], "detail": []}, name="events")
        vehicle = Select(title="vehicle", options=[], value="", name="vehicle", width=120)
        window_options: list[str | tuple[Any, str]] = [f"{w:g}" for w in WINDOWS_S]
        window = Select(title="window [s]", options=window_options, value=f"{DEFAULT_WINDOW_S:g}",
                        name="window", width=100)
        pause = Toggle(label="pause", button_type="default", name="pause", width=90)
        readout = Div(text=_readout_html(None, None), name="readout", width=900)
        health = Div(text=_health_html([]), name="health", width=900)
        metrics = Div(text=_metrics_html(None), name="metrics", width=900)
        links = Div(text="", name="downloads", width=600)
        x_range = DataRange1d(follow="end", follow_interval=DEFAULT_WINDOW_S, range_padding=0, only_visible=True)
        tools = "xpan,xwheel_zoom,box_zoom,reset,save"

        def fig(title: str, ylabel: str, height: int = 180):
            f = figure(title=title, height=height, sizing_mode="stretch_width", x_range=x_range, tools=tools,
                       y_axis_label=ylabel, output_backend="canvas")
            f.toolbar.logo = None
            return f

        # The legends' glyphs come from key lines of a source that never changes (one row of NaN, which
        # draws nothing in the plot: a legend draws a key with its first row), each showing and hiding
        # its plotted line (_KEYS_JS): a legend redraws all its entries whenever anything its
        # renderers refer to changes, and naming the plotted lines would redraw them on every update.
        keys = ColumnDataSource({c: [math.nan] for c in STEP_COLUMNS}, name="legend_keys")
        legends: dict[Any, list[LegendItem]] = {}
        key_pairs: list[list[Any]] = []

        def line(f: Any, column: str, label: str, color: str, dash: str = "solid") -> None:
            drawn = f.line("t_s", column, source=source, color=color, line_dash=dash, name=f"line_{column}")
            key = f.line("t_s", column, source=keys, color=color, line_dash=dash)
            key_pairs.append([key, drawn])
            legends.setdefault(f, []).append(LegendItem(label=label, renderers=[key]))

        alt = fig("altitude", "z [m]")
        line(alt, "z_m", "z", Category10_4[0])
        line(alt, "z_ref_m", "z ref", "black", "dashed")
        rol = fig("roll", "roll [rad]")
        line(rol, "roll_rad", "roll", Category10_4[1])
        line(rol, "roll_ref_rad", "roll ref", "black", "dashed")
        u1 = fig("U1", "U1 [N]", 150)
        line(u1, "u1_n", "U1", Category10_4[0])
        u24 = fig("U2..U4", "[N m]", 150)
        for i, name in enumerate(("u2_n_m", "u3_n_m", "u4_n_m")):
            line(u24, name, f"U{i + 2}", Category10_4[i + 1])
        s_fig = fig("sliding variable s", "s", 150)
        xi_fig = fig("third-order variable xi", "xi", 150)
        for i, c in enumerate(CHANNELS):
            line(s_fig, f"s_{c}", c, Category10_4[i])
            line(xi_fig, f"xi_{c}", c, Category10_4[i])
        for f, items in legends.items():
            f.add_layout(Legend(items=items, location="top_left", click_policy="hide", background_fill_alpha=0.5))
        timeline = figure(title="events", height=170, sizing_mode="stretch_width", x_range=x_range,
                          y_range=FactorRange(factors=list(reversed(LANES))), tools=tools)
        timeline.toolbar.logo = None
        timeline.scatter("t_s", "lane", source=events, size=9, marker="diamond", color=Category10_4[3])
        timeline.add_tools(HoverTool(tooltips=[("t [s]", "@t_s{0.000}"), ("kind", "@kind"), ("detail", "@detail")]))
        doc.js_on_event("document_ready", CustomJS(args={"source": source, "vehicle": vehicle, "ack": ack},
                                                          code=_DRAWN_JS))
        doc.js_on_event("document_ready", CustomJS(args={"pairs": key_pairs}, code=_KEYS_JS))
        doc.js_on_event("document_ready", CustomJS(code=_STYLESHEETS_JS))
        doc.js_on_event("document_ready", CustomJS(code=_CSS_VALUES_JS))

        def window_s() -> float:
            return float(window.value)

        def reset_view() -> None:
            state["have"] = 0
            state["kept_t"] = -math.inf
            state["slow_at"] = 0.0
            state["sent_rx"] = None
            state["newest"] = None
            source.data = empty()
            events.data = {"t_s": [], "lane": [], "kind": [], "detail": []}

        def on_vehicle(attr: str, old: str, new: str) -> None:
            state["sysid"] = int(new) if new else None
            reset_view()
            update()

        def on_window(attr: str, old: str, new: str) -> None:
            x_range.follow_interval = window_s()
            reset_view()
            update()

        def on_pause(attr: str, old: bool, new: bool) -> None:
            pause.label = "resume" if new else "pause"
            if new:
                rows = source.data["t_s"]
                state["until_s"] = rows[-1] if len(rows) else None
                if state["sysid"] is not None and state["until_s"] is not None:
                    links.text = _links_html(state["sysid"], window_s(), state["until_s"])
            else:
                state["until_s"] = None
                reset_view()
                update()

        vehicle.on_change("value", on_vehicle)
        window.on_change("value", on_window)
        pause.on_change("active", on_pause)

        def on_drawn(attr: str, old: float, new: float) -> None:
            # The browser has drawn the last rows: the next ones go at once, or UPDATE_MS after the
            # last ones went, rather than at the next tick of the periodic update.
            if new == state["sent_rx"]:
                wait_ms = (state["sent_at"] - time.monotonic()) * 1e3 + UPDATE_MS
                if wait_ms <= 0:
                    update()
                else:
                    doc.add_timeout_callback(update, wait_ms)

        ack.on_change("drawn_rx_ms", on_drawn)

        def update() -> None:
            seen: list[str | tuple[Any, str]] = [str(s) for s in store.vehicles()]
            if seen != vehicle.options:
                vehicle.options = seen
            if state["sysid"] is None and seen:
                vehicle.value = seen[0]  # on_vehicle runs and updates
                return
            now = time.monotonic()
            sysid = state["sysid"]
            stream_rows(now, sysid)
            if now >= state["slow_at"]:  # the text, events and links: once per SLOW_MS, after the rows
                state["slow_at"] = now + SLOW_MS / 1e3  # (the readout shows the newest step streamed)
                health.text = _health_html(store.health())
                if sysid is not None and not pause.active:
                    refresh_slow(sysid)

        def stream_rows(now: float, sysid: int | None) -> None:
            if sysid is None or pause.active or now < state["sent_at"] + UPDATE_MS / 1e3:
                return  # at most one update of the plots per UPDATE_MS
            if (state["sent_rx"] is not None and ack.drawn_rx_ms != state["sent_rx"]
                    and now < state["sent_at"] + ACK_TIMEOUT_MS / 1e3):
                return  # the browser has not drawn the last update yet: the rows wait for the next
            w = window_s()
            rows, total = store.rows_since(sysid, state["have"], w)
            if total < state["have"]:  # a new run cleared the vehicle's history
                reset_view()
                rows, total = store.rows_since(sysid, 0, w)
            state["have"] = total
            if rows:
                # At most MAX_DRAWN points per window: one per w / MAX_DRAWN seconds of plant time,
                # and the newest of each update.
                spacing = w / MAX_DRAWN
                keep = []
                for r in rows[:-1]:
                    if r[1] >= state["kept_t"] + spacing:
                        keep.append(r)
                        state["kept_t"] = r[1]
                keep.append(rows[-1])
                state["kept_t"] = rows[-1][1]
                cols: dict[str, Any] = {c: [r[i] for r in keep] for i, c in enumerate(STEP_COLUMNS)}
                source.stream(cols, rollover=MAX_DRAWN + int(w * 1e3 / UPDATE_MS) + 10)
                if state["newest"] is None:  # the view's first rows: the readout shows them at once
                    readout.text = _readout_html(rows[-1], sysid)
                state["sent_rx"], state["sent_at"], state["newest"] = rows[-1][-1], now, rows[-1]

        def refresh_slow(sysid: int) -> None:
            readout.text = _readout_html(state["newest"], sysid)
            links.text = _links_html(sysid, window_s(), None)
            evs = store.events(sysid)
            if len(evs) != len(events.data["t_s"]):
                events.data = {"t_s": [e["t_boot_ms"] / 1000.0 for e in evs],
                               "lane": [e["kind"] if e.get("kind") in LANES else "other" for e in evs],
                               "kind": [str(e.get("kind")) for e in evs], "detail": [str(e.get("detail")) for e in evs]}
            metrics.text = _metrics_html(store.metrics(sysid))

        head = Div(text=f"{_STYLE}<b>itsmc-sitl live telemetry</b> · plant time [s] on x · "
                        f"Foxglove WebSocket: <code>{foxglove_url}</code>", sizing_mode="stretch_width")
        # Roots of their own for what changes as text and for each plot: a change of size in a root
        # (a Div's new text, a plot's axis whose tick labels got wider) lays out and redraws everything
        # in that root again; with one root for all, every readout and every new y range of one plot
        # would lay out and redraw all seven plots.
        for root in (column(head, row(vehicle, window, pause, links), sizing_mode="stretch_width"), readout,
                     alt, rol, u1, u24, s_fig, xi_fig, timeline, health, metrics, ack):
            doc.add_root(root)
        doc.title = "itsmc-sitl dashboard"
        doc.add_periodic_callback(update, UPDATE_MS)

    return Application(FunctionHandler(build))


# ---------------------------------------------------------------------------------
# The server thread
# ---------------------------------------------------------------------------------
class WebFront:
    """The page on ``host:web_port`` and the Foxglove front on ``host:ws_port``, on a thread of their own.

    ``upstream_port``: where the foxglove-sdk server listens (loopback). Raises RuntimeError
    if a port cannot be bound.
    """

    def __init__(self, store: LiveStore, host: str, web_port: int, ws_port: int, upstream_port: int) -> None:
        self.store = store
        self.host = host
        self._ready = threading.Event()
        self._error: BaseException | None = None
        self._loop: IOLoop | None = None
        self._server: Server | None = None
        self._fox: HTTPServer | None = None
        self.web_port = web_port
        self.ws_port = ws_port
        self._upstream = f"ws://127.0.0.1:{upstream_port}/"
        self._thread = threading.Thread(target=self._run, name="dashboard-web", daemon=True)
        self._thread.start()
        self._ready.wait(30.0)
        if self._error is not None:
            raise RuntimeError(str(self._error)) from self._error
        if not self._ready.is_set():
            raise RuntimeError("the dashboard's web server did not start within 30 s")

    @property
    def url(self) -> str:
        return f"http://{self.host}:{self.web_port}/"

    @property
    def foxglove_url(self) -> str:
        return f"ws://{self.host}:{self.ws_port}"

    def _run(self) -> None:
        from bokeh.server.server import Server
        from bokeh.settings import settings
        from tornado.httpserver import HTTPServer
        from tornado.netutil import bind_sockets

        asyncio.set_event_loop(asyncio.new_event_loop())
        try:
            self._loop = IOLoop.current()
            fox_sockets = bind_sockets(self.ws_port, self.host)
            self.ws_port = fox_sockets[0].getsockname()[1]
            fox = self._fox = HTTPServer(web.Application([(r"/.*", FoxgloveFront, {"upstream": self._upstream})]))
            fox.add_sockets(fox_sockets)
            settings.resources.set_value("server")  # BokehJS from this server's /static/: no CDN, no internet
            origins = [f"{self.host}:{self.web_port}"]
            if self.host in ("127.0.0.1", "localhost"):
                origins += [f"127.0.0.1:{self.web_port}", f"localhost:{self.web_port}"]
            server = self._server = Server({"/": make_app(self.store, self.foxglove_url)}, io_loop=self._loop,
                                  address=self.host, port=self.web_port, allow_websocket_origin=origins,
                                  extra_patterns=[(r"/download/(\d+)\.(csv|mcap)", DownloadHandler,
                                                   {"store": self.store})],
                                  keep_alive_milliseconds=10_000, check_unused_sessions_milliseconds=5_000,
                                  unused_session_lifetime_milliseconds=10_000)
            assert server.port is not None  # bound above (port 0: the one the system chose)
            self.web_port = server.port
            server.start()
        except Exception as exc:  # reported to the constructor, which raises it
            self._error = exc
            self._ready.set()
            return
        self._ready.set()
        self._loop.start()
        self._loop.close(all_fds=False)

    def stop(self, timeout_s: float = 10.0) -> None:
        """Stop both servers and the thread."""
        loop = self._loop
        if loop is None or not self._thread.is_alive():
            return

        def shutdown() -> None:
            if self._fox is not None:
                self._fox.stop()
            if self._server is not None:
                self._server.stop()
            loop.stop()

        loop.add_callback(shutdown)
        self._thread.join(timeout_s)

