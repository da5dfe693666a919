"""``mission dashboard``'s web page in a real browser (Debian's chromium via Playwright) during real
lockstep flights: the plots advance, the values shown are the telemetry's, the downloads hold what is
shown, a second vehicle appears; a screenshot is kept in the test's tmp path."""

from __future__ import annotations

import json
import os
import shutil
import socket
import statistics
import time

import pytest

from mission.processes import ProcessGroup, free_port
from tests.sitl.test_zenoh_flight import MISSION, procs, tcp, zenoh_args
from tests.sitl.webflight import start_vehicle

__all__ = ["procs"]

CHROMIUM = "/usr/bin/chromium"

pytestmark = pytest.mark.sitl


def _browser_or_skip():
    """Playwright's sync API, or a skip outside CI when chromium or playwright is missing (CI installs both)."""
    missing = [what for what, ok in (("chromium", os.path.exists(CHROMIUM)),
                                     ("playwright", shutil.which("playwright") is not None
                                      or _importable("playwright"))) if not ok]
    if missing:
        if os.environ.get("CI"):
            pytest.fail(f"{' and '.join(missing)} missing: the test command installs them")
        pytest.skip(f"{' and '.join(missing)} not installed (apt-get install -y chromium; pip install -e '.[test]')")
    from playwright.sync_api import sync_playwright
    return sync_playwright


def _importable(name: str) -> bool:
    import importlib.util
    return importlib.util.find_spec(name) is not None


JS_STATE = """() => {
  const doc = Bokeh.documents[0];
  if (!doc) return null;
  const src = doc.get_model_by_name('steps'), sel = doc.get_model_by_name('vehicle');
  const d = src.data, n = d.seq.length;
  const last = n ? Object.fromEntries(Object.keys(d).map(k => [k, d[k][n - 1]])) : null;
  const increasing = d.t_s.every((t, i) => i == 0 || t > d.t_s[i - 1]);
  return {n, last, increasing, vehicle: sel.value, options: sel.options, readout: doc.get_model_by_name('readout').text,
          health: doc.get_model_by_name('health').text, downloads: doc.get_model_by_name('downloads').text,
          drawn: (window.dash_drawn || []).length};
}"""


def _wait(page, predicate, what: str, timeout_s: float = 30.0, errors: list[str] | None = None):
    deadline = time.monotonic() + timeout_s
    while True:
        st = page.evaluate(JS_STATE)
        if st is not None and predicate(st):
            return st
        assert time.monotonic() < deadline, (f"page: {what} not seen within {timeout_s:g} s; "
                                                 f"errors in the page: {errors}; last state {st}")
        page.wait_for_timeout(100)


def _set(page, model: str, prop: str, value) -> None:
    """Set a widget's property in the page, as its control does (the change goes to the server)."""
    page.evaluate("([m, p, v]) => { Bokeh.documents[0].get_model_by_name(m)[p] = v; }", [model, prop, value])


def _trace_sample(path, seq: int, timeout_s: float = 20.0) -> dict:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        for line in path.read_text().splitlines():
            if line.endswith("}") and f'"seq": {seq},' in line:
                obj = json.loads(line)
                if obj["seq"] == seq:
                    return obj
        time.sleep(0.1)
    raise AssertionError(f"seq {seq} not in {path}")


def test_the_page_follows_two_real_flights_in_chromium(procs, tmp_path):
    sync_playwright = _browser_or_skip()
    zport, ws_port, web_port = (free_port(socket.SOCK_STREAM) for _ in range(3))
    dash = procs(MISSION + ["dashboard", "--port", str(ws_port), "--web-port", str(web_port)]
                 + zenoh_args(listen=[tcp(zport)]), "dashboard")
    dash.wait_line(r"^web page on http://127\.0\.0\.1:\d+/$", 60)
    dash.wait_line(r"^PNG snapshots", 30)  # subscribed: the vehicles can connect
    url = f"http://127.0.0.1:{web_port}/"
    with ProcessGroup(tmp_path) as group, sync_playwright() as pw:
        # The page first, waiting for data (BokehJS from the dashboard's own /static/ route).
        browser = pw.chromium.launch(executable_path=CHROMIUM, args=["--no-sandbox"])
        page = browser.new_page(viewport={"width": 1400, "height": 2000})
        requests: list[str] = []
        page.on("request", lambda r: requests.append(r.url))
        errors: list[str] = []
        page.on("pageerror", lambda e: errors.append(str(e)))
        page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
        page.goto(url, timeout=120_000)
        page.wait_for_function("() => window.Bokeh && Bokeh.documents.length > 0", timeout=120_000)
        assert "waiting for telemetry" in page.evaluate(JS_STATE)["readout"]
        # Long enough to be flying still when the plots resume below (lockstep runs faster than real
        # time: 20 s of mission were over in 8 s here).
        trace1 = start_vehicle(group, tmp_path / "uav1", 1, tcp(zport), duration_s=90.0)

        first = _wait(page, lambda s: s["n"] > 50 and s["vehicle"] == "1", "vehicle 1's steps", 60)
        later = _wait(page, lambda s: s["last"]["t_s"] > first["last"]["t_s"] + 0.5, "the plots advancing")
        assert later["last"]["seq"] > first["last"]["seq"]

        # What the page shows is what the companion sent, to the last bit.
        shown = later["last"]
        sent = _trace_sample(trace1, int(shown["seq"]))
        assert shown["t_s"] == sent["t_boot_ms"] / 1000.0
        assert (shown["z_m"], shown["z_ref_m"]) == (sent["state"]["z_m"], sent["ref"]["z"][0])
        assert (shown["roll_rad"], shown["roll_ref_rad"]) == (sent["state"]["roll_rad"], sent["ref"]["roll"][0])
        assert [shown[k] for k in ("u1_n", "u2_n_m", "u3_n_m", "u4_n_m")] == sent["u"]
        assert (shown["s_z"], shown["xi_roll"]) == (sent["channels"]["z"]["s"], sent["channels"]["roll"]["xi"])
        readout = later["readout"]
        text_seq = int(readout.split("seq=")[1].split("<")[0])
        text_z = float(readout.split("z_m=")[1].split("<")[0])
        assert text_z == _trace_sample(trace1, text_seq)["state"]["z_m"]

        # The downloads hold what is shown: the window of the vehicle shown, up to its newest step.
        shown_now = page.evaluate(JS_STATE)
        csv_href = shown_now["downloads"].split("href='")[1].split("'")[0]
        mcap_href = shown_now["downloads"].split("href='")[2].split("'")[0]
        csv = page.request.get(url.rstrip("/") + csv_href)
        assert csv.ok and csv.headers["content-type"].startswith("text/csv")
        lines = csv.text().splitlines()
        assert lines[0].startswith("seq,t_s,z_m,z_ref_m,roll_rad")
        assert int(lines[-1].split(",")[0]) >= int(shown_now["last"]["seq"])
        mcap = page.request.get(url.rstrip("/") + mcap_href)
        assert mcap.ok and mcap.body().startswith(b"\x89MCAP0\r\n")

        # A click on a legend entry hides its line, a second click shows it again.
        z_visible = "() => Bokeh.documents[0].get_model_by_name('line_z_m').visible"
        entry = page.locator(".bk-item").filter(has_text="z").first  # the altitude plot's first: z
        for visible in (False, True):
            entry.click()
            page.wait_for_function(f"() => ({z_visible})() === {str(visible).lower()}", timeout=10_000)
        assert _wait(page, lambda s: True, "the page")["increasing"]

        # Pause freezes the plots and the links point at what is frozen; resume follows again.
        _set(page, "pause", "active", True)
        paused = _wait(page, lambda s: "until_s=" in s["downloads"], "the links of the paused view")
        page.wait_for_timeout(1000)  # vehicle 1 flies on meanwhile
        assert page.evaluate(JS_STATE)["last"]["seq"] == paused["last"]["seq"]
        _set(page, "pause", "active", False)
        _wait(page, lambda s: s["n"] and s["last"]["seq"] > paused["last"]["seq"] and "until_s=" not in s["downloads"],
              "the plots following again")  # resumed, the plots start afresh from the window

        # A second vehicle appears in the selector when it starts, and can be shown (its rows alone).
        start_vehicle(group, tmp_path / "uav2", 2, tcp(zport), duration_s=5.0)
        _wait(page, lambda s: "2" in s["options"], "vehicle 2 in the selector", 60, errors)
        _set(page, "vehicle", "value", "2")
        shown2 = _wait(page, lambda s: s["vehicle"] == "2" and s["n"] > 20 and "uav/2" in s["readout"],
                       "vehicle 2's steps")
        assert shown2["increasing"], "the page shows rows of vehicle 1 with vehicle 2's"

        # Receive -> drawn latency, in the browser's clock (the page's own rx stamps): printed, not
        # asserted; its requirement (p95 <= 200 ms) is checked by bench/dashboard_latency.py.
        lat = page.evaluate("() => (window.dash_drawn || []).map(d => d[3])")
        assert len(lat) >= 10  # a slow browser draws fewer, larger updates (each the newest rows)
        p95 = statistics.quantiles(lat, n=20)[-1]
        print(f"receive -> drawn: p50 {statistics.median(lat):.0f} ms, p95 {p95:.0f} ms over {len(lat)} frames")

        shot = tmp_path / "dashboard.png"
        page.screenshot(path=str(shot), full_page=True)
        print(f"screenshot: {shot}")
        assert shot.stat().st_size > 20_000
        page.close()
        browser.close()
    outside = [u for u in requests if not u.startswith(("http://127.0.0.1", "ws://127.0.0.1", "data:", "blob:"))]
    assert not outside, f"the page fetched from outside: {outside[:5]}"
