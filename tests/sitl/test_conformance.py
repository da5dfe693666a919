"""The conformance suite (``pytest --pyargs mavtest.conformance``) against sitl-plant: under ``--profile
px4`` every check holds; under ``--profile ideal`` the checks that fail are exactly the rows of the
ideal profile's differences table in docs/protocol.md."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from sitl_plant.probe import documented_patterns
from mavtest.link import free_udp_port

pytestmark = pytest.mark.sitl

ROOT = Path(__file__).resolve().parents[2]
SPEEDUP = 4.0
SUITE_TIMEOUT_S = 300.0


def _start(profile: str, workdir: Path, full: bool) -> tuple[subprocess.Popen, subprocess.Popen, Path]:
    """A plant of ``profile`` on free loopback ports and the suite run against it, both started; ``full``:
    with a GCS link and signing too (else the API link alone, the cheaper run)."""
    api, gcs = free_udp_port(), free_udp_port()
    report = workdir / f"{profile}.json"
    plant_cmd = [sys.executable, "-m", "sitl_plant", "--mavlink", f"udpout:127.0.0.1:{api}",
                 "--clock", f"speedup:{SPEEDUP:g}", "--profile", profile]
    suite_cmd = [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "--pyargs", "mavtest.conformance",
                 "--autopilot", f"udpin:127.0.0.1:{api}", "--time-scale", f"{SPEEDUP:g}", "--allow-motion",
                 "--conformance-report", str(report)]
    if full:
        plant_cmd += ["--mavlink", f"udpout:127.0.0.1:{gcs}"]
        suite_cmd += ["--gcs", f"udpin:127.0.0.1:{gcs}"]
        key = workdir / "key.hex"
        key.write_text("5a" * 32 + "\n", encoding="ascii")
        plant_cmd += ["--signing-key", str(key)]
        suite_cmd += ["--signing-key", str(key)]
    plant = subprocess.Popen(plant_cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    suite = subprocess.Popen(suite_cmd, cwd=workdir, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    return plant, suite, report


@pytest.fixture(scope="module")
def reports(tmp_path_factory) -> dict[str, tuple[int, str, list[dict]]]:
    """Each profile's suite run (the two at once; px4 with a GCS link and signing): exit code, output, rows."""
    runs = {}
    try:
        for profile in ("px4", "ideal"):
            workdir = tmp_path_factory.mktemp(profile)
            runs[profile] = _start(profile, workdir, full=profile == "px4")
        out = {}
        for profile, (_, suite, report) in runs.items():
            text, _ = suite.communicate(timeout=SUITE_TIMEOUT_S)
            rows = json.loads(report.read_text(encoding="utf-8")) if report.exists() else []
            out[profile] = (suite.returncode, text, rows)
        return out
    finally:
        for plant, suite, _ in runs.values():
            for proc in (suite, plant):
                if proc.poll() is None:
                    proc.terminate()
                    proc.wait(timeout=10)


def test_every_check_holds_against_the_px4_profile(reports):
    code, text, rows = reports["px4"]
    assert code == 0, text[-4000:]
    outcomes = {r["test"]: r["outcome"] for r in rows}
    assert sum(o == "holds" for o in outcomes.values()) >= 35, outcomes
    signing = [r for r in rows if r["question"] == "signing"]
    assert signing and all(r["outcome"] == "holds" for r in signing), signing


def test_the_ideal_profile_fails_exactly_its_documented_differences(reports):
    code, text, rows = reports["ideal"]
    documented = set(documented_patterns((ROOT / "docs" / "protocol.md").read_text(encoding="utf-8"),
                                         "probe-differences-ideal"))
    failed = {r["path"] for r in rows if r["outcome"] == "fails"}
    assert code == 1, text[-4000:]
    assert failed == documented, (f"failing, undocumented: {sorted(failed - documented)}; documented, holding: "
                                  f"{sorted(documented - failed)}\n" + text[-4000:])
    assert all(r["outcome"] != "fails" or r["path"] for r in rows)
