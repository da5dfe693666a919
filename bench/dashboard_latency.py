"""The dashboard page under load: publish -> drawn latency with 4 vehicles at 250 Hz.

``mission dashboard`` runs as its own process on loopback; this process publishes the step
samples of ``--vehicles`` vehicles at ``--rate`` Hz each through ``companion.telemetry``'s
ZenohTelemetry (one publisher per vehicle, as each companion has, all connecting to the
dashboard's Zenoh listener), noting the wall time each sample is handed to its publisher.
Debian's chromium (Playwright, ``executable_path=/usr/bin/chromium``) opens the page; the page
notes, per new newest point, its seq and the wall time of the start of the animation frame after
the one that painted it (``window.dash_drawn``); latency = that time - hand-off time of that seq
(same clock, same machine). The page shows one vehicle at a time, the selected one (every vehicle is received,
kept and counted in its link health table); ``--cycle`` switches through them.

Requirement: p95 <= 200 ms. Also printed: the machine's load average, and the CPU time the
browser and the dashboard took while the vehicles published (per drawn frame for the browser), so
that a figure measured on a loaded machine can be told from one the page itself causes.

    python bench/dashboard_latency.py [--seconds 20] [--vehicles 4] [--rate 250]
"""

from __future__ import annotations

import argparse
import os
import re
import socket
import statistics
import subprocess
import sys
import threading
import time
from pathlib import Path

import psutil  # noqa: E402  (dask's dependency, installed with the test extra)

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from companion.control import flight  # noqa: E402
from companion.control.common import Reference  # noqa: E402
from companion.telemetry import ZenohTelemetry  # noqa: E402
from mission.processes import free_port  # noqa: E402
from tests.sitl.test_zenoh_flight import step_sample  # noqa: E402
from tests.sitl.webflight import start_dashboard  # noqa: E402

CHROMIUM = "/usr/bin/chromium"


def publish(tel: ZenohTelemetry, rate_hz: float, seconds: float, sent: dict[int, float], stop: threading.Event) -> None:
    """Publish a climbing, rolling vehicle's steps at ``rate_hz`` for ``seconds``; ``sent[seq]``: wall ms."""
    gains = flight.FlightGains.default("itsmc3")
    ref = flight.FlightReference(Reference(5.0), Reference(-0.3))
    period = 1.0 / rate_hz
    t0 = time.monotonic()
    k = 0
    while not stop.is_set() and k < seconds * rate_hz:
        meas = flight.VehicleState(5.0 * k / 2500.0, 0.1, -0.3 * (k % 500) / 500.0, 0.0, 0.0, 0.0, 0.0, 0.0)
        cmd, _ = flight.step(gains, flight.VehicleModel(), flight.initial_state(gains), meas, ref, period)
        sample = step_sample(k, 1000 + round(1000 * k * period), k * period, "mission", meas, ref, cmd, period, 150.0)
        sent[k] = time.time() * 1e3
        tel.step(sample)
        k += 1
        delay = t0 + k * period - time.monotonic()
        if delay > 0:
            time.sleep(delay)


def cpu_s(procs: list[psutil.Process]) -> float:
    """User + system CPU time of ``procs`` so far [s] (a process gone counts 0)."""
    total = 0.0
    for p in procs:
        try:
            t = p.cpu_times()
            total += t.user + t.system
        except psutil.NoSuchProcess:
            pass
    return total


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seconds", type=float, default=20.0, help="publishing time [s] (default 20)")
    ap.add_argument("--vehicles", type=int, default=4, help="vehicles publishing at once (default 4)")
    ap.add_argument("--rate", type=float, default=250.0, help="steps per second per vehicle (default 250)")
    args = ap.parse_args()
    from playwright.sync_api import sync_playwright

    zport, ws_port, web_port = (free_port(socket.SOCK_STREAM) for _ in range(3))
    dash = start_dashboard(zport, ws_port, web_port, ROOT)
    try:
        tels = [ZenohTelemetry(n + 1, connect=[f"tcp/127.0.0.1:{zport}"]) for n in range(args.vehicles)]
        sent: list[dict[int, float]] = [{} for _ in tels]
        stop = threading.Event()
        with sync_playwright() as pw:
            browser = pw.chromium.launch(executable_path=CHROMIUM, args=["--no-sandbox"])
            page = browser.new_page(viewport={"width": 1400, "height": 1600})
            page.goto(f"http://127.0.0.1:{web_port}/", timeout=120_000)
            page.wait_for_function("() => window.Bokeh && Bokeh.documents.length > 0", timeout=120_000)
            threads = [threading.Thread(target=publish, args=(t, args.rate, args.seconds, s, stop), daemon=True)
                       for t, s in zip(tels, sent)]
            browser_procs = [p for p in psutil.Process().children(recursive=True) if "chrom" in p.name()]
            dash_proc = [psutil.Process(dash.pid)]
            load0, cpu0, dcpu0, t0 = os.getloadavg(), cpu_s(browser_procs), cpu_s(dash_proc), time.monotonic()
            for t in threads:
                t.start()
            for t in threads:
                t.join()
            wall = time.monotonic() - t0
            cpu_browser, cpu_dash = cpu_s(browser_procs) - cpu0, cpu_s(dash_proc) - dcpu0
            load1 = os.getloadavg()
            page.wait_for_timeout(1000)
            drawn = page.evaluate("() => window.dash_drawn || []")
            health = page.evaluate("() => Bokeh.documents[0].get_model_by_name('health').text")
            page.close()
            browser.close()
        for t in tels:
            t.close()
    finally:
        stop.set()
        dash.terminate()
        try:
            dash.wait(30)
        except subprocess.TimeoutExpired:
            dash.kill()
            dash.wait()
            print("the dashboard did not stop within 30 s of SIGTERM: killed", file=sys.stderr)
    lat = [now - sent[int(v) - 1][int(seq)] for v, seq, now, _ in drawn if v and int(seq) in sent[int(v) - 1]]
    rx = [d[3] for d in drawn]
    print(f"load average (1 min) {load0[0]:.1f} before, {load1[0]:.1f} after, on {os.cpu_count()} CPUs; "
          f"over {wall:.1f} s: browser CPU {cpu_browser:.1f} s ({1e3 * cpu_browser / max(1, len(lat)):.0f} ms "
          f"per frame drawn), dashboard CPU {cpu_dash:.1f} s")
    if len(lat) < 5:
        print(f"only {len(lat)} frames drawn: no figure")
        return 1
    q = statistics.quantiles(lat, n=100)
    print(f"{args.vehicles} vehicles x {args.rate:g} Hz for {args.seconds:g} s; {len(lat)} frames of vehicle 1 drawn")
    print(f"publish -> drawn [ms]: p50 {q[49]:.0f}  p95 {q[94]:.0f}  p99 {q[98]:.0f}  max {max(lat):.0f}")
    print(f"dashboard receive -> drawn [ms]: p50 {statistics.median(rx):.0f}  p95 {statistics.quantiles(rx, n=20)[-1]:.0f}")
    print(re.sub(r"<[^>]+>", " ", health.replace("</tr>", "\n")))
    return 0 if q[94] <= 200.0 else 1


if __name__ == "__main__":
    sys.exit(main())
