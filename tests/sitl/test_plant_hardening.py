"""Hostile and extreme input to a Plant driven in-process through its decoder and handlers
(one loopback socket per link is opened but nothing is sent over it)."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest

from mavwire.codec import Encoder, mavlink
from mavwire.link import Endpoint
from mavwire.signing import Signer
from sitl_plant import dynamics as dyn
from sitl_plant.parameters import INT32, REAL32
from sitl_plant.server import Plant, PlantConfig

KEY = bytes(range(32))
ANY_PORT = Endpoint("udpin", "udpin:127.0.0.1:0", "127.0.0.1", 0)
"""A loopback link on a port the system picks."""


def make_plant(**config) -> Plant:
    config.setdefault("profile", "ideal")
    return Plant(PlantConfig(endpoints=[ANY_PORT], **config))


def feed(plant: Plant, frame: bytes, link: int = 0) -> None:
    lk = plant.links[link]
    for m in lk.decoder.decode(frame):
        plant._handle(lk, m)


class Sender:
    def __init__(self, sysid: int = 42, compid: int = 190, key: bytes | None = None) -> None:
        self.enc = Encoder(sysid, compid, Signer(key, time.time) if key else None)

    def __call__(self, msg) -> bytes:
        return self.enc.pack(msg)


def cmd(command: int, *p: float):
    p = list(p) + [0.0] * (7 - len(p))
    return mavlink.MAVLink_command_long_message(1, 1, command, 0, *p)


def setpoint(thrust: float = 0.5, mask: int = 128, rates=(0.0, 0.0, 0.0), q=(1.0, 0.0, 0.0, 0.0)):
    return mavlink.MAVLink_set_attitude_target_message(0, 1, 1, mask, list(q), *rates, thrust)


def test_every_message_packs_at_extreme_states() -> None:
    plant = make_plant()
    v = plant.vehicle
    for i, value in zip((dyn.X, dyn.Y, dyn.Z, dyn.VX, dyn.VY, dyn.VZ), (1e12, -1e12, 4e6, 400.0, -400.0, 400.0)):
        v.x[i] = value  # vertical speed above int16's 327 m/s in cm/s, positions beyond int32's degE7 / mm
    link = plant.links[0]
    for mid in list(plant.factory._builders):
        link.encoder.pack(plant.factory.build(mid))
    plant.close()


def test_forged_arm_and_mode_change_have_no_effect_with_signing() -> None:
    plant = make_plant(signing_key=KEY)
    for sender in (Sender(), Sender(key=bytes(32 * [7]))):
        feed(plant, sender(setpoint()))
        feed(plant, sender(cmd(mavlink.MAV_CMD_DO_SET_MODE, 1, 6, 0)))
        feed(plant, sender(cmd(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1, 21196)))
        feed(plant, sender(mavlink.MAVLink_param_set_message(1, 1, b"COM_OF_LOSS_T", 5.0, REAL32)))
    plant.ap.advance(100)
    assert not plant.ap.armed and plant.ap.nav_state != "OFFBOARD"
    assert plant.params["COM_OF_LOSS_T"] == 1.0
    assert plant.ap.counters.setpoints == 0
    assert plant.stats.unsigned == 4 and plant.stats.bad_signature == 4
    good = Sender(key=KEY)
    feed(plant, good(setpoint()))
    feed(plant, good(cmd(mavlink.MAV_CMD_DO_SET_MODE, 1, 6, 0)))
    feed(plant, good(cmd(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)))
    assert plant.ap.armed and plant.ap.nav_state == "OFFBOARD"
    plant.close()


def test_forged_disarm_in_flight_has_no_effect_with_signing() -> None:
    plant = make_plant(signing_key=KEY)
    good = Sender(key=KEY)
    feed(plant, good(setpoint()))
    feed(plant, good(cmd(mavlink.MAV_CMD_DO_SET_MODE, 1, 6, 0)))
    feed(plant, good(cmd(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)))
    frame = good(cmd(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 21196))
    feed(plant, Sender()(cmd(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 21196)))
    assert plant.ap.armed
    feed(plant, frame)
    assert not plant.ap.armed
    feed(plant, good(setpoint()))
    feed(plant, good(cmd(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)))
    feed(plant, frame)  # the same disarm again: a replay
    assert plant.ap.armed and plant.stats.replayed == 1
    plant.close()


def test_signed_plant_sends_signed_frames() -> None:
    plant = make_plant(signing_key=KEY)
    frame = plant.links[0].encoder.pack(plant.factory.heartbeat())
    ref = mavlink.MAVLink(None)
    ref.signing.secret_key = KEY
    ref.signing.timestamp = plant.signer.timestamp - 100
    assert ref.decode(bytearray(frame)).get_signed()
    plant.close()


def test_setup_signing_only_on_the_api_link_and_then_only_signed() -> None:
    plant = Plant(PlantConfig(endpoints=[ANY_PORT, ANY_PORT],
                              profile="ideal"))
    anyone = Sender()
    setup = mavlink.MAVLink_setup_signing_message(1, 1, list(KEY), 0)
    feed(plant, anyone(setup), link=1)
    assert plant.signer is None
    feed(plant, anyone(setup), link=0)
    assert plant.signer is not None and plant.signer.key == KEY
    feed(plant, anyone(mavlink.MAVLink_setup_signing_message(1, 1, [0] * 32, 0)), link=0)
    assert plant.signer is not None  # unsigned: refused
    feed(plant, Sender(key=KEY)(mavlink.MAVLink_setup_signing_message(1, 1, [0] * 32, 0)), link=0)
    assert plant.signer is None
    plant.close()


def test_setpoint_at_exactly_the_maximum_rate_is_accepted() -> None:
    plant = make_plant()
    r = float(np.float32(math.radians(plant.params["MC_YAWRATE_MAX"])))
    assert r > math.radians(plant.params["MC_YAWRATE_MAX"])  # float32(radians(200)) rounds up
    feed(plant, Sender()(setpoint(mask=128, rates=(0.0, 0.0, -r))))
    assert plant.ap.counters.setpoints == 1 and plant.ap.counters.bad_setpoints == 0
    plant.close()


def test_attitude_wins_over_rates_and_ignored_nan_is_ignored() -> None:
    plant = make_plant()
    feed(plant, Sender()(setpoint(mask=0, rates=(1.0, 0.0, 0.0))))
    assert plant.ap.sp.use_attitude and not plant.ap.sp.use_rates
    feed(plant, Sender()(setpoint(mask=128 | 4, rates=(0.1, 0.1, math.nan))))
    feed(plant, Sender()(setpoint(mask=1 | 2 | 4, rates=(math.nan, math.nan, math.nan))))
    feed(plant, Sender()(setpoint(mask=128 | 64, thrust=math.nan)))
    assert plant.ap.counters.bad_setpoints == 0 and plant.ap.counters.setpoints == 4
    plant.close()


@pytest.mark.parametrize("name,good,bad", [("COM_OF_LOSS_T", REAL32, INT32), ("COM_OBL_RC_ACT", INT32, REAL32)])
def test_param_set_of_the_wrong_type_is_refused(name: str, good: int, bad: int, caplog) -> None:
    plant = make_plant()
    before = plant.params[name]
    value = 3.0 if good == REAL32 else float(np.frombuffer(np.int32(3).tobytes(), np.float32)[0])
    feed(plant, Sender()(mavlink.MAVLink_param_set_message(1, 1, name.encode(), value, bad)))
    assert plant.params[name] == before and plant.stats.invalid == 1
    assert "types mismatch" in caplog.text or "the request says type" in caplog.text
    feed(plant, Sender()(mavlink.MAVLink_param_set_message(1, 1, name.encode(), value, good)))
    assert plant.params[name] == 3.0
    plant.close()


def test_faults_set_at_run_time_by_param_set() -> None:
    plant = make_plant()
    sender = Sender()
    feed(plant, sender(mavlink.MAVLink_param_set_message(1, 1, b"SIM_FLT_LOSS", 1.0, REAL32)))
    lk = plant.links[0]
    assert lk.faults is not None and lk.faults.outbound(b"x", 0.0) == []
    feed(plant, sender(mavlink.MAVLink_param_set_message(1, 1, b"SIM_FLT_LOSS", 0.0, REAL32)))
    assert lk.faults.outbound(b"x", 0.0) == [b"x"]
    rotor = float(np.frombuffer(np.int32(3).tobytes(), np.float32)[0])
    feed(plant, sender(mavlink.MAVLink_param_set_message(1, 1, b"SIM_FLT_ROT_EFF", 0.6, REAL32)))
    feed(plant, sender(mavlink.MAVLink_param_set_message(1, 1, b"SIM_FLT_ROTOR", rotor, INT32)))
    assert plant.vehicle.rotor_efficiency == pytest.approx((1.0, 1.0, 0.6, 1.0))
    assert plant.ap._kernel_prm[15:19] == pytest.approx([1.0, 1.0, 0.6, 1.0])
    plant.close()
