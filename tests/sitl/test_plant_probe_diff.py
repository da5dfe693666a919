"""The recorded PX4 probe's questions asked of sitl-plant: PX4's answers, or a documented difference."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from sitl_plant import probe as px4_probe
from tests.sitl.plant_harness import free_udp_port

pytestmark = pytest.mark.sitl

ROOT = Path(__file__).resolve().parents[2]
REFERENCE = ROOT / "tests" / "data" / "px4-sih-probe.json"
"""The recorded PX4's probe, less its logs (see tests/data/README.md)."""
SPEEDUP = 2.0


@pytest.fixture(scope="module")
def plant_probe():
    """The probe of a plant running twice as fast as real time (the probe times on the plant's clock)."""
    api, gcs = free_udp_port(), free_udp_port()
    plant = subprocess.Popen([sys.executable, "-m", "sitl_plant", "--mavlink", f"udpout:127.0.0.1:{api}",
                              "--mavlink", f"udpout:127.0.0.1:{gcs}", "--clock", f"speedup:{SPEEDUP:g}"],
                             stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    p = px4_probe.Probe(api, gcs, time_scale=SPEEDUP)
    try:
        yield p.run()
    finally:
        p.close()
        plant.terminate()
        plant.wait(timeout=10)


def reference() -> dict:
    return json.loads(REFERENCE.read_text(encoding="utf-8"))


def test_every_answer_is_px4s_or_a_documented_difference(plant_probe):
    diffs = px4_probe.compare(reference(), plant_probe)
    patterns = px4_probe.documented_patterns((ROOT / "docs" / "protocol.md").read_text(encoding="utf-8"))
    left = px4_probe.undocumented(diffs, patterns)
    assert not left, "differences from PX4 not listed in docs/protocol.md:\n" + "\n".join(map(str, left))


def test_the_protocol_answers_are_px4s_exactly(plant_probe):
    """The ground sequence, the failsafe's course and every command's result, without any exception."""
    ref = reference()
    diffs = px4_probe.compare({k: ref[k] for k in ("ground_commands", "heartbeat")},
                              {k: plant_probe[k] for k in ("ground_commands", "heartbeat")})
    assert [str(d) for d in diffs if not d.path.endswith("rate_hz")] == []
    stop = "after setpoints stop: (t_s, mode, armed, system_status)"
    assert [e[1:] for e in plant_probe["flight"][stop]] == [e[1:] for e in ref["flight"][stop]]
    texts = "after setpoints stop: statustext"
    assert [(s, t) for _, s, t in plant_probe["flight"][texts]] == [(s, t.rstrip("\t")) for _, s, t in
                                                                   ref["flight"][texts]]
    results = {k: v["result"] for k, v in plant_probe["requests"].items() if isinstance(v, dict) and "result" in v}
    expected = {k: v["result"] for k, v in ref["requests"].items() if isinstance(v, dict) and "result" in v}
    documented = {"REQUEST_MESSAGE(COMPONENT_METADATA)", "REQUEST_MESSAGE(COMPONENT_INFORMATION)",
                  "REQUEST_MESSAGE(AVAILABLE_MODES)", "SET_MESSAGE_INTERVAL(AUTOPILOT_VERSION,1Hz)"}
    assert {k: r for k, r in results.items() if k not in documented} == \
        {k: r for k, r in expected.items() if k not in documented}
