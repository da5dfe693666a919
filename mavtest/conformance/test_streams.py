"""Streams and rates: what comes unasked, and what SET_MESSAGE_INTERVAL makes of it."""

from __future__ import annotations

import pytest

from sitl_plant.probe import compare, mavlink

STATE_AND_HEALTH = ("ATTITUDE", "ATTITUDE_QUATERNION", "LOCAL_POSITION_NED", "ODOMETRY", "GLOBAL_POSITION_INT",
                    "GPS_RAW_INT", "HIGHRES_IMU", "ALTITUDE", "VFR_HUD", "SYS_STATUS", "EXTENDED_SYS_STATE",
                    "BATTERY_STATUS", "ESTIMATOR_STATUS", "TIMESYNC", "HOME_POSITION")
"""PX4's default onboard streams a companion reads its vehicle's state and health from."""
ASKED_HZ = {"ATTITUDE": 250.0, "LOCAL_POSITION_NED": 250.0, "EXTENDED_SYS_STATE": 50.0}


@pytest.mark.conformance("streams", path="default_rates_hz.*")
def test_default_streams(autopilot, px4_reference):
    """PX4: the state and health streams at its default onboard rates (10 %); ArduPilot: none until asked."""
    api = autopilot.default_rates()["api"]
    if autopilot.family == "ardupilot":
        unasked = {k: v for k, v in api.items() if k in ("ATTITUDE", "LOCAL_POSITION_NED")}
        assert not unasked, f"streamed before SET_MESSAGE_INTERVAL: {unasked}"
        return
    autopilot.need("px4")
    ref = px4_reference["default_rates_hz"]["api"]
    wrong = {}
    for name in STATE_AND_HEALTH:
        want, got = ref[name], api.get(name, 0.0)
        ok = got > 0.0 if want <= 1.0 else abs(got - want) <= 0.1 * want  # <= 1 Hz: a 5 s window's count
        if not ok:
            wrong[name] = (want, got)
    assert not wrong, f"(PX4's rate, this one's) [Hz]: {wrong}"


@pytest.mark.conformance("SET_MESSAGE_INTERVAL", path="requests.SET_MESSAGE_INTERVAL(*")
def test_set_message_interval_is_accepted(autopilot):
    """SET_MESSAGE_INTERVAL for ATTITUDE and LOCAL_POSITION_NED at 250 Hz and EXTENDED_SYS_STATE at 50 Hz: ACCEPTED."""
    r = autopilot.requests()
    for key in ("ATTITUDE,250Hz", "LOCAL_POSITION_NED,250Hz", "EXTENDED_SYS_STATE,50Hz"):
        rec = r[f"SET_MESSAGE_INTERVAL({key})"]
        assert rec["result"] == mavlink.MAV_RESULT_ACCEPTED, f"{key}: {rec['result_name']}"


@pytest.mark.conformance("SET_MESSAGE_INTERVAL", path="requests.rates_after_set_interval_hz.*")
def test_rates_after_set_message_interval(autopilot, px4_reference):
    """The rates that come when asked: PX4's (ATTITUDE ~219 Hz, LOCAL_POSITION_NED ~123 Hz, 5 %); ArduPilot's (as asked)."""
    got = autopilot.requests()["rates_after_set_interval_hz"]
    if autopilot.family == "px4":
        diffs = compare({"requests": {"rates_after_set_interval_hz": px4_reference["requests"]
                                      ["rates_after_set_interval_hz"]}},
                        {"requests": {"rates_after_set_interval_hz": got}})
        assert not diffs, "; ".join(map(str, diffs))
    elif autopilot.family == "ardupilot":
        wrong = {k: v for k, v in got.items() if abs(v - ASKED_HZ[k]) > 0.05 * ASKED_HZ[k]}
        assert not wrong, f"asked {ASKED_HZ}, got {got}"
    else:
        wrong = {k: v for k, v in got.items() if not 0.45 * ASKED_HZ[k] <= v <= 1.05 * ASKED_HZ[k]}
        assert not wrong, f"asked {ASKED_HZ}, got {got}"


def _same_stamp_share(pairing: dict) -> float:
    total = pairing["paired"] + pairing["stale"]
    return pairing["age_ms_hist"].get("0", 0) / total if total else 0.0


@pytest.mark.conformance("streams", path="requests.time_boot_ms_pairing(companion rule, 250 Hz).*")
def test_attitude_and_position_stamps(autopilot, px4_reference):
    """At 250 Hz: PX4 gives a same-stamp position to about half the ATTITUDEs (15 %); ArduPilot to all (99 %)."""
    key = "time_boot_ms_pairing(companion rule, 250 Hz)"
    got = _same_stamp_share(autopilot.requests()[key])
    if autopilot.family == "ardupilot":
        assert got >= 0.99, f"{got:.3f} of ATTITUDE have a LOCAL_POSITION_NED of the same stamp"
        return
    autopilot.need("px4")
    want = _same_stamp_share(px4_reference["requests"][key])
    assert abs(got - want) <= 0.15, f"{got:.3f} of ATTITUDE have a same-stamp position (PX4: {want:.3f})"


@pytest.mark.conformance("streams", path="requests.ATTITUDE time_boot_ms steps.*")
def test_attitude_stamp_steps(autopilot, px4_reference):
    """At 250 Hz: PX4's ATTITUDE stamps step by 4 ms with 8 ms gaps (share within 6 % of its); ArduPilot's by 2-5 ms."""
    steps = {int(k): n for k, n in autopilot.requests()["ATTITUDE time_boot_ms steps"].items()}
    assert steps, "no ATTITUDE stamps"
    if autopilot.family == "ardupilot":
        assert max(steps) <= 8, f"steps [ms]: {steps}"
        return
    autopilot.need("px4")
    ref = {int(k): n for k, n in px4_reference["requests"]["ATTITUDE time_boot_ms steps"].items()}

    def long_share(hist: dict[int, int]) -> float:
        return sum(n for k, n in hist.items() if k > 4) / sum(hist.values())

    assert all(k % 4 == 0 for k in steps), f"steps not on PX4's 4 ms grid: {steps}"
    assert abs(long_share(steps) - long_share(ref)) <= 0.06, \
        f"share of steps over 4 ms {long_share(steps):.3f} (PX4: {long_share(ref):.3f}); steps {steps}"


@pytest.mark.conformance("SET_MESSAGE_INTERVAL", path="requests.ATTITUDE_rate_after_*")
def test_interval_stop_and_default(autopilot, px4_reference):
    """Interval -1 stops ATTITUDE; 0 brings its default rate back (PX4: 99 Hz, 10 %)."""
    r = autopilot.requests()
    for key in ("ATTITUDE,-1 stop", "ATTITUDE,0 default"):
        assert r[f"SET_MESSAGE_INTERVAL({key})"]["result"] == mavlink.MAV_RESULT_ACCEPTED, key
    assert r["ATTITUDE_rate_after_stop_hz"] == 0.0
    if autopilot.family == "px4":
        want = px4_reference["requests"]["ATTITUDE_rate_after_default_hz"]
        assert abs(r["ATTITUDE_rate_after_default_hz"] - want) <= 0.1 * want, r["ATTITUDE_rate_after_default_hz"]


@pytest.mark.conformance("SET_MESSAGE_INTERVAL", path="requests.SET_MESSAGE_INTERVAL(ID9999,1Hz).*")
def test_interval_of_an_unknown_message_is_refused(autopilot):
    """SET_MESSAGE_INTERVAL of a message id that does not exist: answered, not ACCEPTED (PX4: FAILED)."""
    rec = autopilot.requests()["SET_MESSAGE_INTERVAL(ID9999,1Hz)"]
    assert rec["result"] is not None, "no COMMAND_ACK"
    assert rec["result"] != mavlink.MAV_RESULT_ACCEPTED


@pytest.mark.conformance("SET_MESSAGE_INTERVAL", path="requests.GET_MESSAGE_INTERVAL(ATTITUDE).*")
def test_get_message_interval(autopilot):
    """GET_MESSAGE_INTERVAL(ATTITUDE): ACCEPTED and a MESSAGE_INTERVAL for message 30."""
    autopilot.need("px4")
    rec = autopilot.requests()["GET_MESSAGE_INTERVAL(ATTITUDE)"]
    assert rec["result"] == mavlink.MAV_RESULT_ACCEPTED, rec["result_name"]
    assert rec["reply"] is not None and rec["reply"]["message_id"] == 30, rec["reply"]
