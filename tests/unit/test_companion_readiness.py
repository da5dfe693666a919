"""Readiness as each autopilot family reports it (no sockets), and EKF_STATUS_REPORT decoding."""

import os

os.environ["MAVLINK20"] = "1"
from pymavlink.dialects.v20 import ardupilotmega  # noqa: E402
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from companion.mavlink_io import HANDLED, MSG_EKF_STATUS_REPORT, MavlinkCodec  # noqa: E402
from companion.readiness import EKF_REQUIRED, PREARM_CHECK, Readiness  # noqa: E402

SENSORS = 0x1 | 0x2 | 0x4 | 0x8 | 0x20 | 0x200000


def test_a_state_is_always_needed():
    r = Readiness("px4")
    assert r.missing(has_state=False)[0].startswith("no LOCAL_POSITION_NED with an ATTITUDE")
    assert r.missing(has_state=True) == []


def test_px4_waits_while_booting_and_for_unhealthy_sensors_but_not_for_uninit():
    r = Readiness("px4")
    r.heartbeat(mavlink.MAV_STATE_BOOT)
    assert r.missing(True) == ["HEARTBEAT system_status BOOT"]
    r.heartbeat(mavlink.MAV_STATE_UNINIT)  # PX4: some arming check fails, maybe one the companion clears
    assert r.missing(True) == []
    r.sys_status(SENSORS, SENSORS, SENSORS & ~0x8)
    assert r.missing(True) == ["unhealthy barometer (SYS_STATUS)"]
    r.sys_status(SENSORS & ~0x8, SENSORS, SENSORS & ~0x8)  # not present: not required
    assert r.missing(True) == []


def test_ardupilot_waits_for_its_ekf_and_its_pre_arm_checks_quoting_the_text():
    r = Readiness("ardupilot")
    r.expect("EKF_STATUS_REPORT")
    r.expect("SYS_STATUS")
    assert r.missing(True) == ["no SYS_STATUS yet", "no EKF_STATUS_REPORT yet"]
    r.ekf_status(0x1 | 0x4 | 0x20 | 0x80)
    r.sys_status(SENSORS | PREARM_CHECK, SENSORS | PREARM_CHECK, SENSORS)
    assert r.statustext("PreArm: Need Position Estimate") and not r.statustext("EKF3 IMU0 is using GPS")
    assert r.missing(True) == [
        "EKF has no good horizontal velocity, horizontal position (EKF_STATUS_REPORT flags 0xa5)",
        "pre-arm checks failing: PreArm: Need Position Estimate"]
    r.ekf_status(EKF_REQUIRED | 1024)
    assert r.missing(True)[0] == "EKF not initialised"
    r.ekf_status(EKF_REQUIRED)
    r.sys_status(SENSORS | PREARM_CHECK, SENSORS | PREARM_CHECK, SENSORS | PREARM_CHECK)
    assert r.missing(True) == []
    assert "last arming text 'PreArm: Need Position Estimate'" in r.describe()


def test_the_codec_decodes_ardupilots_ekf_status_report_and_counts_a_corrupt_one():
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    frame = ardupilotmega.MAVLink_ekf_status_report_message(0x33F, 0.1, 0.2, 0.3, 0.4, 0.0).pack(mav)
    hb = mav.heartbeat_encode(2, 3, 0, 0, 3, 3).pack(mav)
    for datagram in (True, False):
        codec = MavlinkCodec(1, 191, HANDLED)
        msgs = codec.decode(frame + hb, datagram)
        assert [m.get_msgId() for m in msgs] == [MSG_EKF_STATUS_REPORT, mavlink.MAVLINK_MSG_ID_HEARTBEAT]
        ekf = msgs[0]
        assert ekf.flags == 0x33F and (ekf.get_srcSystem(), ekf.get_srcComponent()) == (1, 1)
        assert abs(ekf.pos_vert_variance - 0.3) < 1e-6 and codec.bad_frames == 0
    bad = bytearray(frame)
    bad[12] ^= 0x40
    codec = MavlinkCodec(1, 191, HANDLED)
    assert codec.decode(bytes(bad), True) == [] and codec.bad_frames == 1
