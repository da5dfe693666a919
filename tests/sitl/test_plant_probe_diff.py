"""The recorded PX4 probe's questions asked of sitl-plant: PX4's answers, or a documented difference."""

from __future__ import annotations

import fnmatch
import json
from pathlib import Path

import pytest

from mavtest.link import free_udp_port
from mavtest.plant import PlantProcess
from sitl_plant import probe as px4_probe
from sitl_plant.messages import host_os_version

pytestmark = pytest.mark.sitl

ROOT = Path(__file__).resolve().parents[2]
REFERENCE = ROOT / "mavtest" / "conformance" / "px4-sih-probe.json"
"""The recorded PX4's probe, less its logs (see mavtest/conformance/__init__.py)."""
SPEEDUP = 4.0


@pytest.fixture(scope="module", params=["px4", "ideal"])
def plant_probe(request):
    """The probe of a plant (each realism profile) running four times as fast as real time; the probe
    times everything, ACK latencies too, on the plant's clock, so the machine's load does not enter."""
    api, gcs = free_udp_port(), free_udp_port()
    with PlantProcess("--clock", f"speedup:{SPEEDUP:g}", "--profile", request.param, api_port=api, gcs_port=gcs):
        p = px4_probe.Probe(api, gcs, time_scale=SPEEDUP)
        try:
            yield p.run()
        finally:
            p.close()


def reference() -> dict:
    return json.loads(REFERENCE.read_text(encoding="utf-8"))


def test_every_answer_is_px4s_or_a_documented_difference(plant_probe, request):
    """px4 profile: the probe table's rows; ideal profile: those and the profile's own rows, each of them met."""
    profile = request.node.callspec.params["plant_probe"]
    diffs = px4_probe.compare(reference(), plant_probe)
    doc = (ROOT / "docs" / "protocol.md").read_text(encoding="utf-8")
    patterns = px4_probe.documented_patterns(doc)
    if profile == "ideal":
        ideal = px4_probe.documented_patterns(doc, "probe-differences-ideal")
        unmet = [p for p in ideal if not any(fnmatch.fnmatchcase(d.path, p) for d in diffs)]
        assert not unmet, f"documented ideal-profile differences the probe did not find: {unmet}"
        patterns += ideal
    left = px4_probe.undocumented(diffs, patterns)
    assert not left, "differences from PX4 not listed in docs/protocol.md:\n" + "\n".join(map(str, left))
    # The documented difference of os_sw_version holds: it is this machine's kernel, as in PX4 SITL.
    assert plant_probe["requests"]["REQUEST_MESSAGE(AUTOPILOT_VERSION)"]["reply"]["os_sw_version"] == host_os_version()


def test_ack_latency_is_the_plants_simulated_delay(plant_probe):
    """Measured on the plant's clock: within the 2-18 ms drawn plus the stamps' 4 ms, whatever the load."""
    latencies = [v for k, v in px4_probe.flatten(plant_probe).items() if k.endswith(".latency_ms") and v is not None]
    assert len(latencies) > 30
    assert all(-4.0 <= x <= 30.0 for x in latencies), sorted(latencies)
    assert 4.0 <= sorted(latencies)[len(latencies) // 2] <= 16.0, sorted(latencies)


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
