"""The conformance suite's command-line options, test order and report (a pytest plugin, pytest11).

Options are registered here rather than in the suite's conftest.py because pytest reads
the options of a conftest only from the paths on its command line, and
``--pyargs mavtest.conformance`` names a package, not a path.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, TypeGuard

import pytest

PACKAGE = "mavtest.conformance"
ORDER = ("test_heartbeat", "test_streams", "test_requests", "test_params", "test_signing", "test_arming",
         "test_offboard")
"""The modules in the order the recorded probe asked its questions (motion last)."""
CLOCK = pytest.StashKey[tuple[float, float]]()
"""(seconds of the autopilot's clock, seconds of wall time) the suite spent with the autopilot."""


def pytest_addoption(parser: pytest.Parser) -> None:
    group = parser.getgroup("conformance", "MAVLink autopilot conformance suite (mavtest.conformance)")
    group.addoption("--autopilot", metavar="ENDPOINT",
                    help="the autopilot's API link: udpin:HOST:PORT where it sends (PX4 SITL: udpin:127.0.0.1:14540)"
                         " or udpout:HOST:PORT where it listens")
    group.addoption("--gcs", metavar="ENDPOINT",
                    help="optional second link, spoken as a ground station (PX4 SITL: udpin:127.0.0.1:14550)")
    group.addoption("--allow-motion", action="store_true",
                    help="run the tests that arm the vehicle and fly it (takeoff, OFFBOARD, failsafe); "
                         "never on a vehicle that is not free to fly")
    group.addoption("--signing-key", metavar="FILE",
                    help="MAVLink 2 signing key the autopilot uses (32 raw bytes or 64 hex digits): sign "
                         "everything and run the signing tests")
    group.addoption("--conformance-report", metavar="PATH",
                    help="write the table of what holds to PATH (.json or .md)")
    group.addoption("--time-scale", type=float, default=1.0,
                    help="the autopilot's speed-up over real time (sitl-plant --clock speedup:N), > 0")
    group.addoption("--heartbeat-timeout", type=float, default=30.0, metavar="S",
                    help="how long to wait for the autopilot's first HEARTBEAT [s]")


def pytest_configure(config: pytest.Config) -> None:
    config.addinivalue_line("markers", "conformance(question, path): a conformance check: the question it asks "
                                       "and the probe path of its answer")
    report = config.getoption("--conformance-report")
    if report and Path(report).suffix not in (".json", ".md"):
        raise pytest.UsageError(f"--conformance-report must end in .json or .md, got {report!r}")
    scale = config.getoption("--time-scale")
    if not scale > 0:
        raise pytest.UsageError(f"--time-scale must be > 0, got {scale!r}")
    config.pluginmanager.register(Reporter(config), "mavtest-conformance-reporter")


@dataclass
class Row:
    """One check of the report: what was asked, of which probe path, and whether it held."""

    question: str
    check: str
    path: str
    outcome: str
    """``holds``, ``fails`` or ``skipped``."""
    detail: str
    test: str


def _is_conformance(item: pytest.Item) -> TypeGuard[pytest.Function]:
    return (isinstance(item, pytest.Function) and item.get_closest_marker("conformance") is not None
            and item.module.__name__.startswith(PACKAGE + "."))


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    def rank(item: pytest.Item) -> int:
        if not _is_conformance(item):
            return -1
        module = item.module.__name__.rsplit(".", 1)[-1]
        return ORDER.index(module) if module in ORDER else len(ORDER)

    items.sort(key=rank)  # stable: a module's tests keep their order


@pytest.hookimpl(wrapper=True)
def pytest_runtest_makereport(item: pytest.Item, call: pytest.CallInfo[None]) -> Any:
    report = yield
    if _is_conformance(item):
        marker = item.get_closest_marker("conformance")
        assert marker is not None  # _is_conformance found it
        report.user_properties.append(("conformance", (marker.args[0], marker.kwargs.get("path", ""),
                                                       (item.obj.__doc__ or item.name).strip().split("\n")[0])))
    return report


def markdown(rows: list[Row]) -> str:
    """The report as a markdown table."""
    lines = ["| question | check | probe path | outcome | detail |", "|---|---|---|---|---|"]
    for r in rows:
        cells = [r.question, r.check, f"`{r.path}`" if r.path else "", r.outcome, r.detail]
        lines.append("| " + " | ".join(c.replace("|", "\\|") for c in cells) + " |")
    return "\n".join(lines) + "\n"


class Reporter:
    """Collects a :class:`Row` per conformance test and prints (and writes) the table at the end."""

    def __init__(self, config: pytest.Config) -> None:
        self.config = config
        self.rows: list[Row] = []

    def pytest_runtest_logreport(self, report: pytest.TestReport) -> None:
        info = dict(report.user_properties).get("conformance")
        if not isinstance(info, tuple) or not (report.when == "call" or report.outcome != "passed"):
            return
        question, path, check = info
        if report.passed:
            outcome, detail = "holds", ""
        elif report.skipped:
            outcome = "skipped"
            detail = report.longrepr[2] if isinstance(report.longrepr, tuple) else str(report.longrepr)
            detail = detail.removeprefix("Skipped: ")
        else:
            outcome = "fails"
            crash = getattr(report.longrepr, "reprcrash", None)
            detail = crash.message if crash is not None else str(report.longrepr)
        self.rows.append(Row(question, check, path, outcome, " ".join(detail.split())[:400], report.nodeid))

    def pytest_terminal_summary(self, terminalreporter: Any) -> None:
        rows = self.rows
        if not rows:
            return
        tr = terminalreporter
        tr.write_sep("=", "autopilot conformance")
        width = max(len(r.check) for r in rows)
        for r in rows:
            tr.write_line(f"{r.outcome:8} {r.question:20} {r.check:{width}}  {r.detail[:120]}")
        tr.write_line(", ".join(f"{sum(r.outcome == k for r in rows)} {k}" for k in ("holds", "fails", "skipped")))
        if CLOCK in self.config.stash:
            ap_s, wall_s = self.config.stash[CLOCK]
            tr.write_line(f"the autopilot's clock advanced {ap_s:.1f} s in {wall_s:.1f} s of wall time")
        path = self.config.getoption("--conformance-report")
        if path:
            out = Path(path)
            text = json.dumps([asdict(r) for r in rows], indent=1) if out.suffix == ".json" else markdown(rows)
            out.write_text(text, encoding="utf-8")
            tr.write_line(f"conformance report: {out}")
