"""MAVLink 2 signing with the key given by --signing-key: signed commands answered, others not."""

from __future__ import annotations

import pytest

from sitl_plant.probe import mavlink


@pytest.mark.conformance("signing", path="signing.signed command")
def test_a_signed_command_is_answered_signed(autopilot):
    """A command signed with the key: ACCEPTED, and the ACK carries a valid signature."""
    rec = autopilot.signing()["signed command"]
    assert rec["result"] == mavlink.MAV_RESULT_ACCEPTED, rec["result_name"]
    assert rec["ack_signed"], "the COMMAND_ACK was not signed with the key"


@pytest.mark.conformance("signing", path="signing.unsigned command")
def test_an_unsigned_command_is_ignored(autopilot):
    """The same command unsigned: no answer."""
    rec = autopilot.signing()["unsigned command"]
    assert rec["result"] is None, f"answered {rec['result_name']}"


@pytest.mark.conformance("signing", path="signing.command signed with another key")
def test_a_command_signed_with_another_key_is_ignored(autopilot):
    """The same command signed with another key: no answer."""
    rec = autopilot.signing()["command signed with another key"]
    assert rec["result"] is None, f"answered {rec['result_name']}"


@pytest.mark.conformance("signing", path="signing.frames")
def test_the_autopilot_signs_what_it_sends(autopilot):
    """Every message the autopilot sent since the suite started carries a valid signature with the key."""
    frames = autopilot.signing()["frames"]
    assert frames["signed"] > 0 and frames["unsigned"] == 0, frames
