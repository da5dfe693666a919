"""HEARTBEAT: who the autopilot says it is, how often, and whether it forwards other components'."""

from __future__ import annotations

import pytest

from sitl_plant.probe import mavlink

MULTIROTORS = {mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_TYPE_HEXAROTOR, mavlink.MAV_TYPE_OCTOROTOR,
               mavlink.MAV_TYPE_TRICOPTER, mavlink.MAV_TYPE_COAXIAL, mavlink.MAV_TYPE_DODECAROTOR}


def _own(autopilot) -> dict:
    sysid, compid = autopilot.probe.target
    return autopilot.heartbeat()["api"]["components"][f"{sysid}/{compid}"]


@pytest.mark.conformance("heartbeat", path="heartbeat.api.components.*")
def test_heartbeat_names_a_multirotor_autopilot_with_custom_modes(autopilot):
    """HEARTBEAT of component 1: a multirotor, PX4 or ArduPilot, custom modes on, MAVLink 2."""
    hb = _own(autopilot)
    assert autopilot.probe.target[1] == mavlink.MAV_COMP_ID_AUTOPILOT1
    assert hb["type"] in MULTIROTORS, f"type {hb['type']}: not a multirotor"
    assert hb["autopilot"] in (mavlink.MAV_AUTOPILOT_PX4, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA), \
        f"autopilot {hb['autopilot']}: neither PX4 (12) nor ArduPilot (3)"
    assert hb["base_mode"] & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, f"base_mode {hb['base_mode']}: no custom mode"
    assert hb["mavlink_version"] == 3


@pytest.mark.conformance("heartbeat", path="heartbeat.*.rate_hz")
def test_heartbeat_comes_at_1_hz(autopilot):
    """HEARTBEAT at 1 Hz on every link: the median interval within 0.15 s of 1 s (on the autopilot's clock)."""
    probe = autopilot.probe
    for link in probe.links:
        times = [t for t, m in link.log if m.get_type() == "HEARTBEAT" and
                 (m.get_srcSystem(), m.get_srcComponent()) == probe.target]
        intervals = sorted(b - a for a, b in zip(times, times[1:]))
        assert len(intervals) >= 3, f"{link.name}: {len(times)} HEARTBEATs"
        median = intervals[len(intervals) // 2]
        assert abs(median - 1.0) <= 0.15, f"{link.name}: median interval {median:.3f} s"


@pytest.mark.conformance("heartbeat", path="heartbeat.gcs.components.*")
def test_heartbeats_of_other_components_are_forwarded(autopilot):
    """PX4 forwards the onboard client's HEARTBEAT to the GCS link and the GCS's to the API link."""
    autopilot.need("px4")
    if autopilot.probe.gcs is None:
        pytest.skip("needs a second link (--gcs)")
    hb = autopilot.heartbeat()
    assert "1/191" in hb["gcs"]["components"], sorted(hb["gcs"]["components"])
    assert "255/190" in hb["api"]["components"], sorted(hb["api"]["components"])
