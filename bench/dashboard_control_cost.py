"""Whether the dashboard page slows the control loop: companion latency with the page open vs closed.

Per round, two real lockstep flights (``sitl-plant --clock lockstep`` and ``companion`` as processes,
the ideal profile, ``--seconds`` of mission) publish to a running ``mission dashboard``: one with no
page open, one with the page open in Debian's chromium (Playwright, ``executable_path``), in
alternating order so that drift in the machine's load falls on both. The figure is the companion's
own state-to-setpoint latency (p50 and p99 of every step, from its closing summary line). Printed:
the medians over rounds and the ratio open / closed. Requirement: within 10 % (ratio <= 1.10).

    python bench/dashboard_control_cost.py [--rounds 3] [--seconds 10]
"""

from __future__ import annotations

import argparse
import re
import socket
import statistics
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from mission.processes import ProcessGroup, free_port  # noqa: E402
from tests.sitl.webflight import start_dashboard, start_vehicle  # noqa: E402

CHROMIUM = "/usr/bin/chromium"
SUMMARY = re.compile(r"latency p50 (\d+) us p99 (\d+) us")


def flight(group: ProcessGroup, run_dir: Path, zport: int, seconds: float, name: str) -> tuple[float, float]:
    """Fly once; the companion's (p50, p99) latency [us]."""
    start_vehicle(group, run_dir / name, 1, f"tcp/127.0.0.1:{zport}", seconds)
    group.wait("companion1", 300.0)
    text = group.children["companion1"].log_path.read_text()
    group.stop("plant1")
    m = SUMMARY.search(text)
    if m is None:
        raise SystemExit(f"no latency summary in the companion's log:\n{text[-2000:]}")
    return float(m.group(1)), float(m.group(2))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--rounds", type=int, default=3, help="rounds of (closed, open) flights (default 3)")
    ap.add_argument("--seconds", type=float, default=10.0, help="mission seconds per flight (default 10)")
    args = ap.parse_args()
    from playwright.sync_api import sync_playwright

    zport, ws_port, web_port = (free_port(socket.SOCK_STREAM) for _ in range(3))
    results: dict[str, list[tuple[float, float]]] = {"closed": [], "open": []}
    with tempfile.TemporaryDirectory() as tmp, sync_playwright() as pw:
        root = Path(tmp)
        dash = start_dashboard(zport, ws_port, web_port, ROOT)
        try:
            browser = pw.chromium.launch(executable_path=CHROMIUM, args=["--no-sandbox"])
            for r in range(args.rounds):
                order = ("closed", "open") if r % 2 == 0 else ("open", "closed")
                for what in order:
                    page = None
                    if what == "open":
                        page = browser.new_page(viewport={"width": 1400, "height": 1600})
                        page.goto(f"http://127.0.0.1:{web_port}/", timeout=120_000)
                        page.wait_for_function("() => window.Bokeh && Bokeh.documents.length > 0", timeout=120_000)
                    with ProcessGroup(root) as group:
                        results[what].append(flight(group, root, zport, args.seconds, f"r{r}-{what}"))
                    if page is not None:
                        page.close()
                    print(f"round {r} {what}: p50 {results[what][-1][0]:.0f} us, p99 {results[what][-1][1]:.0f} us",
                          flush=True)
            browser.close()
        finally:
            dash.terminate()
            dash.wait(30)
    med = {w: (statistics.median(p[0] for p in v), statistics.median(p[1] for p in v)) for w, v in results.items()}
    ratio = (med["open"][0] / med["closed"][0], med["open"][1] / med["closed"][1])
    print(f"companion latency, median over {args.rounds} rounds: closed p50 {med['closed'][0]:.0f} us "
          f"p99 {med['closed'][1]:.0f} us; open p50 {med['open'][0]:.0f} us p99 {med['open'][1]:.0f} us")
    print(f"ratio open / closed: p50 {ratio[0]:.3f}, p99 {ratio[1]:.3f} (requirement <= 1.10)")
    return 0 if max(ratio) <= 1.10 else 1


if __name__ == "__main__":
    sys.exit(main())
