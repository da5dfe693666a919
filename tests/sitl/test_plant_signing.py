"""A sitl-plant process started with --signing-key: forged control from another local port
has no effect; the key holder flies it."""

from __future__ import annotations

import time

import pytest

from sitl_plant.signing import unix_to_signing_time
from mavtest.link import MavClient, mavlink

pytestmark = pytest.mark.sitl
KEY = bytes(range(100, 132))


def sign(client: MavClient, key: bytes, link_id: int = 0) -> None:
    client.tx.signing.secret_key = key
    client.tx.signing.sign_outgoing = True
    client.tx.signing.link_id = link_id
    client.tx.signing.timestamp = unix_to_signing_time(time.time())


def test_forged_frames_have_no_effect_and_the_key_holder_flies(sitl_plant_factory, tmp_path) -> None:
    key_file = tmp_path / "key"
    key_file.write_text(KEY.hex() + "\n")
    with sitl_plant_factory("--signing-key", str(key_file), "--profile", "ideal", clock="realtime") as plant:
        api = plant.api
        api.rx.signing.secret_key = KEY  # pymavlink's own check of what the plant sends
        # The GCS client's unsigned HEARTBEAT is forwarded as it came (HEARTBEAT may be unsigned).
        api.rx.signing.allow_unsigned_callback = lambda mav, msg_id: msg_id == mavlink.MAVLINK_MSG_ID_HEARTBEAT
        hb = api.wait(lambda m: m.get_type() == "HEARTBEAT" and m.get_srcSystem() == 1)
        assert hb.get_signed(), "the plant signs what it sends"
        assert api.rx.signing.goodsig_count > 0 and api.rx.signing.badsig_count == 0
        # Attackers on other local ports: one unsigned, one with a wrong key; both aim at the plant's API port.
        for attacker_key in (None, bytes(32 * [9])):
            evil = MavClient(sysid=42, compid=1)
            evil.peer = api.peer
            if attacker_key:
                sign(evil, attacker_key)
            evil.send(mavlink.MAVLink_set_attitude_target_message(0, 1, 1, 128, [1, 0, 0, 0], 0, 0, 0, 0.9))
            for m in (mavlink.MAVLink_command_long_message(1, 1, 176, 0, 1, 6, 0, 0, 0, 0, 0),
                      mavlink.MAVLink_command_long_message(1, 1, 400, 0, 1, 21196, 0, 0, 0, 0, 0)):
                evil.send(m)
            evil.close()
        deadline = time.monotonic() + 1.5
        while time.monotonic() < deadline:
            for m in api.recv(deadline - time.monotonic()):
                assert m.get_type() != "COMMAND_ACK", "a forged command was answered"
                if m.get_type() == "HEARTBEAT":
                    assert not m.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        # The key holder: accepted.
        sign(api, KEY)
        api.setpoint(api.last_attitude_ms, 0.0)
        assert api.command(mavlink.MAV_CMD_DO_SET_MODE, 1, 6, 0).result == 0
        assert api.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == 0
        status = api.wait("SYS_STATUS", timeout=5.0)
        assert status.errors_count1 >= 5
        plant.stop()
        log = plant.log()
    assert "refused unsigned frame" in log and "refused bad signature frame" in log
