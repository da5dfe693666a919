"""The plant's MAVLink micro-services without sockets: ACK delays, parameter streams, missions, MPC_THR_HOVER."""

from __future__ import annotations

import numpy as np
import pytest

from mavwire.codec import mavlink
from sitl_plant.parameters import ParamTable
from sitl_plant.protocol import MISSION_MAX_ITEMS, MissionManager, ParamStream, ack_delay_ms


def test_ack_delays_are_2_to_18_ms_waiting_for_the_commander_and_seeded():
    rng = np.random.default_rng(3)
    commander = [ack_delay_ms(mavlink.MAV_CMD_DO_SET_MODE, rng) for _ in range(400)]
    mavlink_module = [ack_delay_ms(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, rng) for _ in range(400)]
    assert 2.0 <= min(commander) and max(commander) <= 18.0 and max(commander) > 14.0
    assert 2.0 <= min(mavlink_module) and max(mavlink_module) <= 8.0
    again = np.random.default_rng(3)
    assert [ack_delay_ms(mavlink.MAV_CMD_DO_SET_MODE, again) for _ in range(400)] == commander


def test_a_parameter_list_goes_out_a_few_per_step_and_a_new_request_restarts_it():
    s = ParamStream()
    assert list(s.take(1.0, 76)) == []  # idle
    s.restart()
    sent = [list(s.take(1.0, 76)) for _ in range(3)]
    assert sent == [[0], [1], [2]]  # one per millisecond of simulated time
    assert len(s.take(100.0, 76)) == 20  # never more than a burst at once
    s.restart()
    got = []
    while s.next_index is not None:
        got += list(s.take(4.0, 76))
    assert got == list(range(76))


def test_mpc_thr_hover_follows_the_airframe_unless_configured():
    derived = ParamTable()
    hover = derived["MPC_THR_HOVER"]
    derived.set("SIM_MASS", 0.8)
    assert derived["MPC_THR_HOVER"] == pytest.approx(hover * 0.8 / 0.65)
    for order in (("MPC_THR_HOVER", "SIM_MASS"), ("SIM_MASS", "MPC_THR_HOVER")):
        t = ParamTable()
        for name in order:
            t.set(name, 0.5 if name == "MPC_THR_HOVER" else 0.8)
        t.set("SIM_KF", 3.5e-5)
        assert t["MPC_THR_HOVER"] == 0.5  # the configured value wins, as PX4's is configured


class Wire:
    """Collects what the mission manager sends and says."""

    def __init__(self) -> None:
        self.sent: list = []
        self.said: list[str] = []

    def send(self, m) -> None:
        self.sent.append(m)

    def say(self, severity: int, text: str) -> None:
        self.said.append(text)

    def last(self, kind: str):
        return [m for m in self.sent if m.get_type() == kind][-1]


def gcs(msg):
    msg._header = mavlink.MAVLink_header(msg.id, srcSystem=255, srcComponent=190)
    return msg


def item(seq: int, frame: int = mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, mission_type: int = 0):
    return gcs(mavlink.MAVLink_mission_item_int_message(1, 1, seq, frame, mavlink.MAV_CMD_NAV_WAYPOINT, 0, 1, 0, 0, 0,
                                                        0, 473977000 + seq, 85456000, 10.0, mission_type))


def test_mission_upload_requests_each_item_again_out_of_sequence_and_stores_them():
    mm, w = MissionManager(1, 1), Wire()
    mm.handle("gcs", gcs(mavlink.MAVLink_mission_count_message(1, 1, 3, 0)), 0.0, w.send, w.say)
    assert w.last("MISSION_REQUEST_INT").seq == 0
    mm.handle("gcs", item(0), 10.0, w.send, w.say)
    mm.handle("gcs", item(2), 20.0, w.send, w.say)  # skipped one: asked for 1 again
    assert [m.seq for m in w.sent if m.get_type() == "MISSION_REQUEST_INT"] == [0, 1, 1]
    mm.step("gcs", 400.0, w.send, w.say)  # no item for 250 ms: the request is sent again
    assert w.last("MISSION_REQUEST_INT").seq == 1
    mm.handle("gcs", item(1), 410.0, w.send, w.say)
    mm.handle("gcs", item(2), 420.0, w.send, w.say)
    ack = w.last("MISSION_ACK")
    assert (ack.type, ack.target_system, ack.target_component) == (mavlink.MAV_MISSION_ACCEPTED, 255, 190)
    assert [it.x for it in mm.store[0]] == [473977000, 473977001, 473977002]
    mm.handle("gcs", item(2), 430.0, w.send, w.say)  # our ACK was lost: the last item again gets it again
    assert len([m for m in w.sent if m.get_type() == "MISSION_ACK"]) == 2 and not w.said


@pytest.mark.parametrize("first, result", [
    (lambda: mavlink.MAVLink_mission_count_message(1, 1, MISSION_MAX_ITEMS[0] + 1, 0), mavlink.MAV_MISSION_NO_SPACE),
    (lambda: mavlink.MAVLink_mission_count_message(1, 1, 1, 7), mavlink.MAV_MISSION_UNSUPPORTED),
    (lambda: item(0), mavlink.MAV_MISSION_ERROR),  # an item without a transfer
])
def test_mission_uploads_that_px4_refuses_are_refused_with_its_result(first, result):
    mm, w = MissionManager(1, 1), Wire()
    mm.handle("gcs", gcs(first()), 0.0, w.send, w.say)
    assert w.last("MISSION_ACK").type == result and mm.store[0] == []


def test_a_local_frame_is_refused_and_the_old_mission_kept():
    mm, w = MissionManager(1, 1), Wire()
    mm.handle("gcs", gcs(mavlink.MAVLink_mission_count_message(1, 1, 1, 0)), 0.0, w.send, w.say)
    mm.handle("gcs", item(0), 1.0, w.send, w.say)
    mm.handle("gcs", gcs(mavlink.MAVLink_mission_count_message(1, 1, 1, 0)), 2.0, w.send, w.say)
    mm.handle("gcs", item(0, frame=mavlink.MAV_FRAME_LOCAL_NED), 3.0, w.send, w.say)
    assert w.last("MISSION_ACK").type == mavlink.MAV_MISSION_UNSUPPORTED_FRAME and len(mm.store[0]) == 1


def test_a_download_without_its_ack_times_out_after_5_s_as_px4_says():
    mm, w = MissionManager(1, 1), Wire()
    mm.handle("gcs", gcs(mavlink.MAVLink_mission_request_list_message(1, 0, 0)), 0.0, w.send, w.say)
    assert w.last("MISSION_COUNT").count == 0
    mm.step("gcs", 4999.0, w.send, w.say)
    assert w.said == []
    mm.step("gcs", 5001.0, w.send, w.say)
    assert w.said == ["Operation timeout"]
    mm.handle("gcs", gcs(mavlink.MAVLink_mission_clear_all_message(1, 1, mavlink.MAV_MISSION_TYPE_ALL)), 6000.0,
              w.send, w.say)
    assert w.last("MISSION_ACK").type == mavlink.MAV_MISSION_ACCEPTED


def test_mission_messages_for_another_system_are_not_ours():
    mm = MissionManager(1, 1)
    assert mm.for_us(mavlink.MAVLink_mission_count_message(1, 190, 1, 0))
    assert not mm.for_us(mavlink.MAVLink_mission_count_message(2, 1, 1, 0))
    assert not mm.for_us(mavlink.MAVLink_mission_count_message(1, 50, 1, 0))
