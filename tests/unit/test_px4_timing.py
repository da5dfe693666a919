"""PX4's stream scheduling (sitl_plant.px4timing) against the recordings of real PX4 SITL."""

from __future__ import annotations

import numpy as np
import pytest

from sitl_plant.px4timing import EKF, IMU, LinkScheduler, StreamClock, Topic, interval_us
from tests.reference_stats import PX4_SIH, STEPS_MS, recorded_timing, stream_timing

needs_recordings = pytest.mark.skipif(not PX4_SIH.is_dir(), reason="reference recordings not available")
ATTITUDE, POSITION = 30, 32


def run(attitude_hz: float, position_hz: float, seconds: float, seed: int = 0) -> tuple[list[int], list[int]]:
    """Stamps a link would send with these two rates: SIH steps of 4 ms, EKF2 every 8 ms."""
    sched = LinkScheduler(np.random.default_rng(seed), {ATTITUDE: IMU, POSITION: EKF})
    topics = {IMU: Topic(), EKF: Topic()}
    att, pos = [], []
    for k in range(1, int(seconds * 250)):
        t = 4 * k
        topics[IMU].publish(t, None)
        if k % 2 == 0:
            topics[EKF].publish(t, None)
        for mid, sample in sched.iterate(t, {ATTITUDE: attitude_hz, POSITION: position_hz}, topics):
            (att if mid == ATTITUDE else pos).append(sample.t_ms)
    return att, pos


@needs_recordings
@pytest.mark.parametrize("name", ["paper-z-step", "paper-roll-step"])
def test_asked_for_250_hz_the_mechanism_gives_the_recorded_delivery(name):
    ref = recorded_timing(name, "requested")
    got = stream_timing(*run(250.0, 250.0, 60.0))
    assert got.attitude_hz == pytest.approx(ref.attitude_hz, rel=0.05)
    assert got.position_hz == pytest.approx(ref.position_hz, rel=0.05)
    for step in STEPS_MS:
        assert abs(got.step_share[step] - ref.step_share[step]) < 0.05, (step, got, ref)
    assert abs(got.same_stamp_share - ref.same_stamp_share) < 0.05


@needs_recordings
def test_at_the_default_rates_the_mechanism_gives_the_recorded_delivery():
    """Before the companion's request PX4 sent ATTITUDE at 100 Hz and LOCAL_POSITION_NED at 30 Hz."""
    ref = recorded_timing("paper-z-step", "default")
    got = stream_timing(*run(100.0, 30.0, 60.0))
    assert got.attitude_hz == pytest.approx(ref.attitude_hz, rel=0.05)
    assert got.position_hz == pytest.approx(ref.position_hz, rel=0.05)
    for step in STEPS_MS:
        assert abs(got.step_share[step] - ref.step_share[step]) < 0.05, (step, got, ref)
    assert abs(got.same_stamp_share - ref.same_stamp_share) < 0.05


def test_rates_the_clock_steps_can_carry_come_out_exact():
    for hz in (50.0, 125.0):
        att, _ = run(hz, 10.0, 20.0)
        assert stream_timing(att, [0, 1000]).attitude_hz == pytest.approx(hz, rel=0.01)


def test_a_stream_interval_just_above_two_steps_falls_to_one_send_per_two_steps():
    # 200 Hz (5 ms) is due after 4.55 ms: never at the 4 ms step, always at 8 ms.
    att, _ = run(200.0, 10.0, 20.0)
    assert set(np.diff(att)) <= {4, 8, 12}
    assert stream_timing(att, [0, 1000]).attitude_hz == pytest.approx(125.0, rel=0.05)


def test_same_seed_same_schedule():
    assert run(250.0, 250.0, 5.0, seed=3) == run(250.0, 250.0, 5.0, seed=3)
    assert run(250.0, 250.0, 5.0, seed=3) != run(250.0, 250.0, 5.0, seed=4)


def test_stream_clock_follows_mavlink_stream_update():
    c = StreamClock(interval_us(250.0))
    assert c.due(0)
    c.sent(0)
    assert not c.due(3500) and c.due(3600)  # 4000 us less 450 us of tolerance
    c.sent(4000)
    assert c.last_sent_us == 4000  # on time: advances by one interval
    c.sent(12000)
    assert c.last_sent_us == 12000  # more than 1.5 intervals late: restarts from now
    with pytest.raises(ValueError, match="> 0 Hz"):
        interval_us(0.0)
