"""MAVLink 2 signing between the companion and a scripted autopilot that signs as PX4 v1.18 and
ArduPilot do (pymavlink on its side): a flight with signing, and 0 effects from unsigned,
foreign-key and replayed frames sent from the autopilot's own address."""

from __future__ import annotations

import re
import time

import pytest

from mavwire import signing
from tests.sitl.fake_autopilot import PX4_OFFBOARD, PX4_POSCTL, mavlink, wait_until

pytestmark = pytest.mark.sitl

KEY = bytes.fromhex("5a" * 16 + "c3" * 16)
OTHER_KEY = bytes(32)


def flying(fake, n: int = 20):
    return lambda: fake.armed and sum(1 for sp in fake.setpoints if sp.custom_mode == PX4_OFFBOARD
                                      and sp.thrust > 0.0) >= n


def test_a_signed_flight_completes_and_the_autopilot_accepts_every_frame(fake_autopilot, mission_file, companion):
    fake = fake_autopilot("px4", signing_key=KEY)
    report = companion(mission_file(0.5), fake, signing_key=KEY).result()
    assert report.steps > 0 and fake.rejected_frames == 0 and fake.heartbeats_received > 0
    assert report.link["signing"]["bad_signature"] == report.link["signing"]["replayed"] == 0


def test_unsigned_foreign_key_and_replayed_frames_have_no_effect(fake_autopilot, mission_file, companion):
    fake = fake_autopilot("px4", signing_key=KEY)
    flight = companion(mission_file(2.0), fake, signing_key=KEY)
    wait_until(flying(fake), what="the mission to start")
    plain = fake.encoder(1, 1)
    foreign = fake.encoder(1, 1)
    foreign.signing.secret_key = OTHER_KEY
    foreign.signing.sign_outgoing = True
    foreign.signing.timestamp = signing.unix_to_signing_time(time.time()) + 10**9

    def hold(mav):
        return mav.heartbeat_encode(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, 1, PX4_POSCTL,
                                    mavlink.MAV_STATE_ACTIVE, 3).pack(mav)

    def forged_ack(mav):
        return mav.command_ack_encode(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 1, 191).pack(mav)

    replay = fake.last_frames[mavlink.MAVLINK_MSG_ID_HEARTBEAT]
    for _ in range(5):  # from the autopilot's own address: the pinning does not stop these
        fake.call_soon(lambda: fake.send_bytes(hold(plain)))
        fake.call_soon(lambda: fake.send_bytes(forged_ack(plain)))
        fake.call_soon(lambda: fake.send_bytes(hold(foreign)))
        fake.call_soon(lambda: fake.send_bytes(forged_ack(foreign)))
        fake.call_soon(lambda: fake.send_bytes(replay))
    report = flight.result()
    counts = report.link["signing"]
    assert counts["ignored_unsigned"] >= 5  # the unsigned HEARTBEATs: passed by the spec's allowlist, never used
    assert counts["unsigned"] >= 5          # the unsigned COMMAND_ACKs
    assert counts["bad_signature"] == 10
    assert counts["replayed"] >= 5
    assert "POSCTL" not in [d for k, _, d, _ in flight.sink.events if k == "mode"]


def test_the_companion_refuses_an_autopilot_that_does_not_sign(fake_autopilot, mission_file, companion):
    fake = fake_autopilot("px4")
    flight = companion(mission_file(0.5), fake, signing_key=KEY)
    err = flight.aborted()
    assert re.match(r"no signed autopilot HEARTBEAT .* \(\d+ unsigned frame\(s\) ignored, \d+ refused", err.reason)
    assert fake.setpoints == [] and fake.commands == []


def test_signing_key_file_errors_exit_2(tmp_path, capsys, mission_file):
    from companion import cli

    key = tmp_path / "k"
    key.write_bytes(b"not a key")
    mission = tmp_path / "m.toml"
    mission.write_text('name = "m"\n[reference]\nz = [{ kind = "step", value = 1.0 }]\n')
    assert cli.main(["--mission", str(mission), "--signing-key", str(key), "--no-telemetry"]) == 2
    assert "a signing key file holds 32 raw bytes or 64 hexadecimal characters" in capsys.readouterr().err
