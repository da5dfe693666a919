"""The parameter protocol: the list, a read by name, an unknown name, a set and its read back."""

from __future__ import annotations

import pytest

from sitl_plant.probe import mavlink

SETTABLE = {"px4": "COM_OF_LOSS_T", "ardupilot": "GUID_TIMEOUT"}
"""A float parameter each family has, harmless to change for a moment on the ground [s]."""
SYSID = {"px4": ("MAV_SYS_ID",), "ardupilot": ("MAV_SYSID", "SYSID_THISMAV")}


@pytest.mark.conformance("parameters", path="params.PARAM_REQUEST_LIST.*")
def test_param_list_is_complete(autopilot):
    """PARAM_REQUEST_LIST: every parameter once, one param_count, as many as it says."""
    listing = autopilot.params()["PARAM_REQUEST_LIST"]
    assert len(listing["param_count_field"]) == 1, f"param_count varies: {listing['param_count_field']}"
    assert listing["unique_received"] == listing["param_count_field"][0], listing


@pytest.mark.conformance("parameters", path="params.PARAM_REQUEST_READ.*")
def test_params_read_by_name(autopilot):
    """PARAM_REQUEST_READ by name: the parameters a companion reads are there, each with the list's count."""
    read = autopilot.params()["PARAM_REQUEST_READ"]
    count = autopilot.params()["PARAM_REQUEST_LIST"]["param_count_field"]
    aliases = set(SYSID.get(autopilot.family, ()))
    missing = [n for n, v in read.items() if v is None and n != "NOT_A_PARAM" and n not in aliases]
    if aliases:
        assert any(read.get(n) is not None for n in aliases), f"none of {sorted(aliases)}"
    assert not missing, f"unanswered: {missing}"
    wrong = {n: v["count"] for n, v in read.items() if v is not None and [v["count"]] != count}
    assert not wrong, f"param_count {wrong}, the list's {count}"


@pytest.mark.conformance("parameters", path="params.PARAM_REQUEST_READ.MAV_SYS_ID.value.*")
def test_integer_params_are_encoded_as_the_family_does(autopilot):
    """The system id parameter reads as the HEARTBEAT's sysid: PX4 bytewise in the float, ArduPilot as a float."""
    autopilot.need("px4", "ardupilot")
    read = autopilot.params()["PARAM_REQUEST_READ"]
    name = next((n for n in SYSID[autopilot.family] if read.get(n) is not None), None)
    assert name is not None, f"none of {SYSID[autopilot.family]}"
    value = read[name]["value"]
    got = value["bytewise_int"] if autopilot.family == "px4" else value
    assert got == autopilot.probe.target[0], f"{name} = {value}"


@pytest.mark.conformance("parameters", path="params.PARAM_REQUEST_READ.NOT_A_PARAM")
def test_unknown_param_name_is_not_answered(autopilot):
    """PARAM_REQUEST_READ of a name that does not exist: no PARAM_VALUE."""
    assert autopilot.params()["PARAM_REQUEST_READ"]["NOT_A_PARAM"] is None


@pytest.mark.conformance("parameters", path="")
def test_param_set_is_echoed_and_read_back(autopilot):
    """PARAM_SET: echoed by PARAM_VALUE with the new value, which a read then gives (restored afterwards)."""
    autopilot.need("px4", "ardupilot")
    name = SETTABLE[autopilot.family]
    probe = autopilot.probe
    first = autopilot.answer("param_set", lambda: probe.set_param(name, (probe.read_param(name) or {"value": 0.0})
                                                                  ["value"] + 0.5))
    assert first["before"] is not None, f"{name} cannot be read"
    try:
        want = first["before"] + 0.5
        assert first["echo"] == pytest.approx(want), f"echo {first['echo']}, sent {want}"
        assert first["readback"] == pytest.approx(want), f"read back {first['readback']}, sent {want}"
        assert first["type"] == mavlink.MAV_PARAM_TYPE_REAL32
    finally:
        restored = autopilot.answer("param_restore", lambda: probe.set_param(name, first["before"]))
    assert restored["readback"] == pytest.approx(first["before"]), f"{name} not restored: {restored}"
