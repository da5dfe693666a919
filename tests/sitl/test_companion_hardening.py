"""Someone else on the network, a second controller, faults: the companion against a hostile
loopback (forged frames from other ports, a second companion, a restarted autopilot, a flight
envelope left, 30 % packet loss)."""

from __future__ import annotations

import select
import socket
import threading
from dataclasses import replace

import numpy as np
import pytest

from tests.sitl.conftest import FAST
from tests.sitl.fake_autopilot import PX4_LOITER, PX4_OFFBOARD, PX4_POSCTL, free_port, mavlink, wait_until

pytestmark = pytest.mark.sitl


def flying(fake, n: int = 20):
    return lambda: fake.armed and sum(1 for sp in fake.setpoints if sp.custom_mode == PX4_OFFBOARD
                                      and sp.thrust > 0.0) >= n


def udp_socket() -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    return s


def companion_port(fake) -> int:
    return int(fake.companion_endpoint.rsplit(":", 1)[1])


def test_forged_frames_from_another_port_have_no_effect(fake_autopilot, mission_file, companion):
    fake = fake_autopilot("px4")
    flight = companion(mission_file(1.5), fake)
    wait_until(flying(fake), what="the mission to start")
    forger = fake.encoder(1, 1)
    frames = [forger.heartbeat_encode(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, 1, PX4_POSCTL,
                                      mavlink.MAV_STATE_ACTIVE, 3).pack(forger),
              forger.heartbeat_encode(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, 1, PX4_LOITER,
                                      mavlink.MAV_STATE_ACTIVE, 3).pack(forger),
              forger.command_ack_encode(mavlink.MAV_CMD_DO_SET_MODE, 0, 0, 0, 1, 191).pack(forger),
              forger.attitude_encode(10**7, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0).pack(forger)]
    with udp_socket() as s:
        for _ in range(20):
            for f in frames:
                s.sendto(f, ("127.0.0.1", companion_port(fake)))
        report = flight.result()
        ready, _, _ = select.select([s], [], [], 0.2)
        assert not ready, "the companion answered the forger: its link was re-targeted"
    assert report.link["foreign_datagrams"] == 80
    assert report.steps > 0 and report.counters.out_of_order_attitude == 0
    modes = [d for k, _, d, _ in flight.sink.events if k == "mode"]
    assert "POSCTL" not in modes and "AUTO_LOITER" not in modes[modes.index("OFFBOARD"):]


def test_udpout_link_reads_its_peer_only(fake_autopilot, mission_file, companion):
    fake = fake_autopilot("px4", transport="udpin")
    flight = companion(mission_file(0.5), fake)
    wait_until(lambda: fake._peer is not None, what="the companion's first datagram")
    forger = fake.encoder(1, 1)
    hb = forger.heartbeat_encode(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, 1, PX4_POSCTL,
                                 mavlink.MAV_STATE_ACTIVE, 3).pack(forger)
    with udp_socket() as s:
        for _ in range(10):
            s.sendto(hb, fake._peer)
    report = flight.result()
    assert report.link["foreign_datagrams"] == 10


def test_two_companions_flying_the_same_vehicle_are_detected_and_both_stop(fake_autopilot, mission_file, companion):
    fake = fake_autopilot("px4", gcs_streams=True)
    gcs = f"udpout:127.0.0.1:{fake.gcs_port}"
    first = companion(mission_file(8.0), fake)
    second = companion(mission_file(8.0, extra='[controller]\nname = "pid"\n'), fake, endpoint=gcs)
    reasons = [first.aborted(timeout_s=20.0).reason, second.aborted(timeout_s=20.0).reason]
    assert any("another controller" in r or "armed by someone else" in r for r in reasons), reasons
    assert all("another controller" in r or "armed by someone else" in r or "left OFFBOARD for AUTO_LAND" in r
               for r in reasons), reasons
    wait_until(lambda: not fake.armed, what="the vehicle to land and disarm")
    assert fake.custom_mode != PX4_OFFBOARD


def test_a_second_companion_finding_the_vehicle_flying_leaves_it_alone(fake_autopilot, mission_file,
                                                                              companion):
    fake = fake_autopilot("px4", gcs_streams=True)
    first = companion(mission_file(8.0), fake)
    wait_until(flying(fake), what="the first mission to start")
    second = companion(mission_file(8.0), fake, endpoint=f"udpout:127.0.0.1:{fake.gcs_port}")
    err = second.aborted(timeout_s=20.0)
    assert err.reason == ("the vehicle is armed already: another controller or a pilot flies it; not touching it")
    assert not err.landed
    first.result(timeout_s=20.0)  # untouched by the second one: it completes


def test_a_command_ack_for_a_command_never_sent_is_a_second_controller(fake_autopilot, mission_file, companion):
    fake = fake_autopilot("px4")
    flight = companion(mission_file(5.0), fake)
    wait_until(flying(fake), what="the mission to start")
    fake.send_message(fake._mav.command_ack_encode(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 1, 191))
    err = flight.aborted()
    assert "acknowledged NAV_TAKEOFF" in err.reason and "never sent" in err.reason and err.landed


def test_another_onboard_controller_forwarded_by_the_autopilot_is_detected(fake_autopilot, mission_file, companion):
    fake = fake_autopilot("px4")
    flight = companion(mission_file(5.0), fake)
    wait_until(flying(fake), what="the mission to start")
    other = fake.encoder(1, 192)
    fake.call_soon(lambda: fake.send_bytes(other.heartbeat_encode(
        mavlink.MAV_TYPE_ONBOARD_CONTROLLER, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 4, 3).pack(other)))
    err = flight.aborted()
    assert "HEARTBEAT of another onboard controller (sysid 1 compid 192)" in err.reason and err.landed


def test_setpoints_of_another_component_forwarded_by_the_autopilot_are_detected(fake_autopilot, mission_file,
                                                                               companion):
    fake = fake_autopilot("px4")
    flight = companion(mission_file(5.0), fake)
    wait_until(flying(fake), what="the mission to start")
    other = fake.encoder(2, 191)
    fake.call_soon(lambda: fake.send_bytes(other.set_attitude_target_encode(
        0, 1, 1, 128, (1.0, 0.0, 0.0, 0.0), 0.0, 0.0, 0.0, 0.9).pack(other)))
    err = flight.aborted()
    assert "SET_ATTITUDE_TARGET from sysid 2 compid 191" in err.reason and err.landed


def test_a_ground_stations_forwarded_command_is_not_a_second_controller(fake_autopilot, mission_file, companion):
    fake = fake_autopilot("px4")
    flight = companion(mission_file(1.0), fake)
    wait_until(flying(fake), what="the mission to start")
    gcs = fake.encoder(255, 190)
    fake.call_soon(lambda: fake.send_bytes(gcs.heartbeat_encode(
        mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 4, 3).pack(gcs)))
    fake.call_soon(lambda: fake.send_bytes(gcs.command_long_encode(
        1, 1, mavlink.MAV_CMD_REQUEST_MESSAGE, 0, 33, 0, 0, 0, 0, 0, 0).pack(gcs)))
    report = flight.result()
    assert report.link["other_components"] == 2


def test_restarted_autopilot_is_noticed(fake_autopilot, mission_file, companion):
    fake = fake_autopilot("px4")
    flight = companion(mission_file(8.0), fake)
    wait_until(lambda: flying(fake)() and fake.sim_ms > 2500, what="the mission to run 2.5 s")
    fake.reboot()
    err = flight.aborted()
    assert err.reason.startswith("the autopilot restarted: its time_boot_ms went back"), err.reason
    assert err.reason.endswith("stopped commanding")


def test_an_autopilot_restarted_on_another_port_is_named_when_the_old_one_is_lost(fake_autopilot, mission_file,
                                                                                  companion):
    fake = fake_autopilot("px4")
    flight = companion(mission_file(8.0), fake, stale_timeout_s=3.0)
    wait_until(flying(fake), what="the mission to start")
    fake.close()
    again = fake_autopilot("px4")
    again._peer = ("127.0.0.1", companion_port(fake))  # the new process sends from a new port
    err = flight.aborted()
    assert err.reason.startswith("autopilot lost: nothing from it for"), err.reason
    assert "came from other addresses (127.0.0.1:" in err.reason and "the autopilot restarted elsewhere" in err.reason
    assert again.setpoints == [] and again.commands == []


def test_leaving_the_envelope_in_flight_lands(fake_autopilot, mission_file, companion):
    fake = fake_autopilot("px4")
    flight = companion(mission_file(5.0, extra="[envelope]\nmax_altitude_m = 20.0\n"), fake)
    wait_until(flying(fake), what="the mission to start")
    fake.position_ned[2] = -25.0
    err = flight.aborted()
    assert err.reason.startswith("left the flight envelope: altitude 25.00 m above envelope.max_altitude_m 20 m")
    assert err.landed
    assert "envelope" in flight.sink.kinds()


class LossyRelay:
    """UDP relay on loopback between the fake autopilot (which sends to ``port``) and the
    companion (at ``companion_port``), dropping each datagram with probability ``loss`` (seeded)."""

    def __init__(self, port: int, loss: float, seed: int) -> None:
        self.companion_port = free_port()
        self.loss = loss
        self.rng = np.random.default_rng(seed)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", port))
        self.fake_addr = None
        self.dropped = [0, 0]
        self.passed = [0, 0]
        self.running = True
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        comp = ("127.0.0.1", self.companion_port)
        while self.running:
            ready, _, _ = select.select([self.sock], [], [], 0.05)
            if not ready:
                continue
            try:
                data, addr = self.sock.recvfrom(65535)
            except OSError:
                continue
            to_companion = addr != comp
            if to_companion:
                self.fake_addr = addr
            d = 0 if to_companion else 1
            if self.rng.random() < self.loss:
                self.dropped[d] += 1
                continue
            self.passed[d] += 1
            dest = comp if to_companion else self.fake_addr
            if dest is not None:
                try:
                    self.sock.sendto(data, dest)
                except OSError:
                    pass

    def close(self) -> None:
        self.running = False
        self.thread.join(2.0)
        self.sock.close()


TRUE_LOSS_REASONS = ("no COMMAND_ACK", "did not answer PARAM_REQUEST_READ", "no fresh ATTITUDE", "not confirm")


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_thirty_percent_loss_completes_or_aborts_for_a_true_reason_and_reports_the_loss(
        fake_autopilot, mission_file, companion, seed):
    fake = fake_autopilot("px4")
    fake.intervals[mavlink.MAVLINK_MSG_ID_ATTITUDE] = 4
    relay = LossyRelay(companion_port(fake), 0.3, seed)
    try:
        timeouts = replace(FAST, command_attempts=10, param_attempts=10, heartbeat_silence_s=5.0)
        flight = companion(mission_file(2.0), fake, endpoint=f"udpin:127.0.0.1:{relay.companion_port}",
                           timeouts=timeouts, stale_timeout_s=1.0, max_replaced_share=1.0)
        try:
            report = flight.result(timeout_s=40.0)
        except Exception as exc:  # noqa: BLE001 - an abort must name a true reason
            reason = getattr(exc, "reason", str(exc))
            assert any(r in reason for r in TRUE_LOSS_REASONS), reason
            assert "HEARTBEAT lost" not in reason
            return
    finally:
        relay.close()
    assert 0.2 < report.link["loss_share"] < 0.4, report.link
    assert report.link["lost"] > 0 and report.missing_ticks > 0
    end = [f for k, _, _, f in flight.sink.events if k == "mission_end"][0]
    assert end["missing_ticks"] == report.missing_ticks > 0
    assert end["link"]["lost"] > 0
