"""REQUEST_MESSAGE and the semantics of COMMAND_ACK: addressed, prompt, UNSUPPORTED, IN_PROGRESS."""

from __future__ import annotations

import math

import pytest

from sitl_plant.probe import API_ID, flatten, mavlink

FINAL = {mavlink.MAV_RESULT_ACCEPTED, mavlink.MAV_RESULT_TEMPORARILY_REJECTED, mavlink.MAV_RESULT_DENIED,
         mavlink.MAV_RESULT_UNSUPPORTED, mavlink.MAV_RESULT_FAILED}


def _acked(records: dict) -> dict[str, dict]:
    return {k: v for k, v in records.items() if isinstance(v, dict) and v.get("result") is not None}


@pytest.mark.conformance("REQUEST_MESSAGE", path="requests.REQUEST_MESSAGE(AUTOPILOT_VERSION)*")
def test_request_message_sends_the_message(autopilot):
    """REQUEST_MESSAGE(AUTOPILOT_VERSION), as COMMAND_LONG and as COMMAND_INT: ACCEPTED, then the message."""
    r = autopilot.requests()
    plain = r["REQUEST_MESSAGE(AUTOPILOT_VERSION)"]
    as_int = r["REQUEST_MESSAGE(AUTOPILOT_VERSION) as COMMAND_INT"]
    assert plain["result"] == mavlink.MAV_RESULT_ACCEPTED and plain["reply"] is not None, plain
    assert as_int["result"] == mavlink.MAV_RESULT_ACCEPTED and as_int["reply_seen"], as_int


@pytest.mark.conformance("REQUEST_MESSAGE", path="requests.REQUEST_MESSAGE(HOME_POSITION).result")
def test_request_message_home_position(autopilot):
    """REQUEST_MESSAGE(HOME_POSITION): ACCEPTED and a HOME_POSITION (once the autopilot has a home)."""
    rec = autopilot.requests()["REQUEST_MESSAGE(HOME_POSITION)"]
    if autopilot.family == "ardupilot" and rec["result"] != mavlink.MAV_RESULT_ACCEPTED \
            and not autopilot.probe.has_position():
        pytest.skip("ArduPilot has no home before its EKF has a position")
    assert rec["result"] == mavlink.MAV_RESULT_ACCEPTED, rec["result_name"]
    assert rec["reply"] is not None, "no HOME_POSITION after the ACK"


@pytest.mark.conformance("REQUEST_MESSAGE", path="requests.REQUEST_MESSAGE(HOME_POSITION).reply.*")
def test_home_position_is_an_estimate(autopilot):
    """PX4's home is its estimate at boot, off the local origin by the estimator's error (recorded: 0.27 m up)."""
    autopilot.need("px4")
    home = autopilot.requests()["REQUEST_MESSAGE(HOME_POSITION)"]["reply"]
    assert home is not None, "no HOME_POSITION"
    offset = math.dist((home["x"], home["y"], home["z"]), (0.0, 0.0, 0.0))
    assert offset >= 0.02, f"home {home['x']}, {home['y']}, {home['z']} m: exactly the origin, the truth"


@pytest.mark.conformance("REQUEST_MESSAGE", path="requests.REQUEST_MESSAGE(ID9999).*")
def test_request_of_an_unknown_message_is_refused(autopilot):
    """REQUEST_MESSAGE of a message id that does not exist: answered, not ACCEPTED (PX4: DENIED), nothing sent."""
    rec = autopilot.requests()["REQUEST_MESSAGE(ID9999)"]
    assert rec["result"] is not None, "no COMMAND_ACK"
    assert rec["result"] != mavlink.MAV_RESULT_ACCEPTED
    if autopilot.family == "px4":
        assert rec["result"] == mavlink.MAV_RESULT_DENIED, rec["result_name"]


@pytest.mark.conformance("ACK semantics", path="requests.unknown command 31010 (USER_1).*")
def test_unknown_command_is_unsupported(autopilot):
    """A command the autopilot does not know (31010, USER_1): COMMAND_ACK UNSUPPORTED."""
    rec = autopilot.requests()["unknown command 31010 (USER_1)"]
    assert rec["result"] == mavlink.MAV_RESULT_UNSUPPORTED, rec["result_name"]


@pytest.mark.conformance("ACK semantics", path="requests.*.target")
def test_acks_are_addressed_to_the_sender(autopilot):
    """Every COMMAND_ACK names the sender (target_system/component) and comes from the autopilot's component."""
    acked = _acked(autopilot.requests())
    assert len(acked) >= 10
    wrong = {k: (v["target"], v["ack_compid"]) for k, v in acked.items()
             if v["target"] != list(API_ID) or v["ack_compid"] != autopilot.probe.target[1]}
    assert not wrong, f"(target, sender compid): {wrong}"


@pytest.mark.conformance("ACK semantics", path="requests.*.latency_ms")
def test_acks_are_prompt(autopilot):
    """Every command answered within 0.5 s (PX4: 1-15 ms; a client retries after about 1 s)."""
    latencies = {k: v for k, v in flatten(autopilot.requests()).items() if k.endswith(".latency_ms") and v is not None}
    slow = {k: v for k, v in latencies.items() if v > 500.0}
    assert latencies and not slow, f"[ms]: {slow}"


@pytest.mark.conformance("ACK semantics", path="acks_all")
def test_in_progress_is_followed_by_a_final_ack(autopilot):
    """A command answered IN_PROGRESS gets a final result later (none seen: skipped)."""
    acks = autopilot.probe.acks
    pending = [(i, a) for i, a in enumerate(acks) if a[3] == mavlink.MAV_RESULT_IN_PROGRESS]
    if not pending:
        pytest.skip("no command was answered IN_PROGRESS")
    unfinished = [a for i, a in pending if not any(b[2] == a[2] and b[3] in FINAL for b in acks[i + 1:])]
    assert not unfinished, f"IN_PROGRESS without a final ACK (t, link, command, ...): {unfinished}"


@pytest.mark.conformance("ACK semantics", path="requests.TIMESYNC reply.*")
def test_timesync_is_answered(autopilot):
    """TIMESYNC with tc1 0: answered with the request's ts1 and the autopilot's clock in tc1."""
    reply = autopilot.requests()["TIMESYNC reply"]
    assert reply is not None, "no TIMESYNC answer"
    assert reply["ts1"] == 123456789 and reply["tc1"] > 0, reply
