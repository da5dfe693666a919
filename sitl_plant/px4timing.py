"""When PX4 SITL (SIH) sends each stream: its scheduling as a mechanism, not a histogram.

Pure: no I/O, no clock; the random draw (one per loop iteration) comes from the
Generator passed in.

The mechanism (PX4-Autopilot: ``src/modules/simulation/simulator_sih``,
``src/modules/ekf2``, ``src/modules/mavlink/mavlink_main.cpp`` and
``mavlink_stream.cpp``):

* SIH steps PX4's lockstep clock by one IMU period (4 ms, 250 Hz) at a time and
  publishes an IMU sample at each step; PX4's time, and every ``time_boot_ms``,
  therefore moves in 4 ms steps.
* EKF2 runs on each IMU sample: it publishes the attitude (its output predictor)
  for every sample and, every :data:`EKF_IMU_SAMPLES` samples (EKF2_PREDICT_US
  10 ms with 4 ms samples gives 2), the local position, odometry and global position.
* Each MAVLink instance is a thread whose main loop sleeps ``_main_loop_delay``
  (1.5 ms at SITL's data rates); in lockstep time that sleep ends at the next clock
  step, so the loop runs once per 4 ms step. The loop and EKF2 are woken by the same
  step, and which of them runs first is a race: with probability
  :data:`EKF_FIRST_PROBABILITY` EKF2 has already published this step's samples when
  the loop looks, otherwise the loop sees the previous step's.
  Streams earlier in the loop's pass miss the step's sample more often than later
  ones (:data:`SEEN_PROBABILITY`).
* Each stream (``MavlinkStream::update``) is due when the time since ``_last_sent``
  exceeds its interval less 30 % of the main-loop delay; a due stream whose uORB
  topic has no sample newer than the one it last sent sends nothing and stays due;
  after a send, ``_last_sent`` advances by one interval (or jumps to now when the
  send was more than 1.5 intervals late). A stream sent for the first time goes out
  at once.

Asked for 250 Hz, ATTITUDE therefore skips a sample whenever the loop saw the
previous step's sample and the next iteration sees its own step's (steps of 8 ms,
p(1-p) of the iterations), which gives 250 (1 - p(1 - p)) Hz; LOCAL_POSITION_NED
sends each estimator update (125 Hz), whose stamps are every second attitude
stamp. At 100 Hz the same rules give stamps 8 and 12 ms apart, at 30 Hz 24-40 ms,
and streams with no topic (GPS_RAW_INT at 8 Hz: 124 and 128 ms) land on the next
step after their interval.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Generic, TypeVar

import numpy as np

IMU_PERIOD_MS = 4
"""SIH's step (and IMU sample period) [ms]."""
EKF_IMU_SAMPLES = 2
"""IMU samples per EKF2 update (8 ms)."""
MAIN_LOOP_DELAY_US = 1500
"""The MAVLink main loop's sleep at SITL data rates (its lower limit, MAVLINK_MIN_INTERVAL) [us]."""
INTERVAL_TOLERANCE_US = (MAIN_LOOP_DELAY_US // 10) * 3
"""A stream is due this much before its interval has elapsed [us]."""
EKF_FIRST_PROBABILITY = 0.864
"""Probability that EKF2 has published a step's samples before the MAVLink loop of that
step looks. Fitted to the recordings: p (1 - p) / (1 - p (1 - p)) is the share of 8 ms
ATTITUDE steps at 250 Hz (13.1 % and 13.6 % recorded), and the conditional shares
(an 8 ms step after an 8 ms step: 12.1-12.5 % recorded, 11.9 % modelled; after a 4 ms
step: 13.1-13.9 % recorded, 13.6 % modelled) support an independent draw per step."""
SEEN_PROBABILITY: dict[int, float] = {32: 0.8, 31: 0.96, 105: 0.989}
"""Streams whose place in the loop's pass differs from ATTITUDE's: probability that they
see a step's sample. PX4 keeps its streams in configuration order, and the later a
stream comes in the pass the likelier EKF2 has published by then; one draw per
iteration decides for all (a stream that misses the sample means every stream before
it missed it too). LOCAL_POSITION_NED comes before ATTITUDE (it precedes it in the
recorded datagrams): fitted to the age of the newest position when an ATTITUDE arrives
at 250 Hz (0, 4 or 8 ms in 47 %, 49 % and 3.5 % of the recorded ATTITUDE).
ATTITUDE_QUATERNION and HIGHRES_IMU come later: fitted to their 4.0 % and 1.1 % of
stamps 4 ms off the 50 Hz grid. The rest (ODOMETRY: 32/40/24 ms at 30 Hz in 75/21/4 %
recorded) share ATTITUDE's."""

IMU = "imu"
"""Topic published per IMU sample (vehicle_attitude, sensor_combined)."""
EKF = "ekf"
"""Topic published per estimator update (vehicle_local_position, vehicle_odometry, ...)."""

S = TypeVar("S")


@dataclass(frozen=True, slots=True)
class Sample(Generic[S]):
    """One publication of a topic: generation (1, 2, ...), stamp [ms], payload."""

    generation: int
    t_ms: int
    data: S


class Topic(Generic[S]):
    """A uORB topic as a subscriber sees it: the newest two publications."""

    def __init__(self) -> None:
        self._last: Sample[S] | None = None
        self._before: Sample[S] | None = None

    def publish(self, t_ms: int, data: S) -> None:
        gen = self._last.generation + 1 if self._last is not None else 1
        self._before, self._last = self._last, Sample(gen, t_ms, data)

    @property
    def newest(self) -> Sample[S] | None:
        return self._last

    def visible(self, now_ms: int, current_step_visible: bool) -> Sample[S] | None:
        """The newest sample a reader sees at ``now_ms``: this step's only if it won the race."""
        last = self._last
        if last is not None and last.t_ms >= now_ms and not current_step_visible:
            return self._before
        return last


class StreamClock:
    """One stream's interval bookkeeping, as MavlinkStream::update keeps it."""

    __slots__ = ("interval_us", "last_sent_us", "generation")

    def __init__(self, interval_us: int) -> None:
        self.interval_us = interval_us
        self.last_sent_us: int | None = None
        self.generation = 0
        """Generation of the topic sample last sent (0: none)."""

    def due(self, t_us: int) -> bool:
        last = self.last_sent_us
        if last is None:
            return True
        if last > t_us:
            return False
        return t_us - last > self.interval_us - INTERVAL_TOLERANCE_US

    def sent(self, t_us: int) -> None:
        last = self.last_sent_us
        if last is None:
            self.last_sent_us = t_us
            return
        dt = t_us - last
        self.last_sent_us = last + self.interval_us if 1.5 * self.interval_us > dt else t_us


def interval_us(rate_hz: float) -> int:
    """PX4's stream interval for a configured rate [Hz] (> 0) [us]."""
    if not rate_hz > 0.0:
        raise ValueError(f"a stream rate must be > 0 Hz, got {rate_hz}")
    return int(1e6 / rate_hz)


class LinkScheduler:
    """One MAVLink instance's main loop: which streams go out at each iteration.

    ``topics`` maps a message id to the topic (:data:`IMU`, :data:`EKF`) it needs a new
    sample of; ids not in it (heartbeat-like status streams) send whenever due. A gated
    stream sees the sample of the iteration's own step with probability
    ``seen_probability[id]``, or ``default_seen_probability``.
    """

    def __init__(self, rng: np.random.Generator, topics: Mapping[int, str],
                 default_seen_probability: float = EKF_FIRST_PROBABILITY,
                 seen_probability: Mapping[int, float] = SEEN_PROBABILITY) -> None:
        for name, p in (("default_seen_probability", default_seen_probability),
                        *((f"seen_probability[{mid}]", q) for mid, q in seen_probability.items())):
            if not 0.0 <= p <= 1.0:
                raise ValueError(f"{name} must be in [0, 1], got {p}")
        self._rng = rng
        self._topics = topics
        self._p = default_seen_probability
        self._seen = dict(seen_probability)
        self._clocks: dict[int, StreamClock] = {}
        self._rates_seen: dict[int, float] | None = None
        self._plan: list[tuple[int, StreamClock, str | None, float]] = []
        """Per stream with a rate, in ``rates_hz`` order: id, clock, its topic, the probability it
        sees a step's sample. Rebuilt when the rates change (rarely: SET_MESSAGE_INTERVAL), not
        every iteration."""

    def _replan(self, rates_hz: Mapping[int, float]) -> None:
        clocks = self._clocks
        plan = []
        for mid, rate in rates_hz.items():
            if rate <= 0.0:
                clocks.pop(mid, None)
                continue
            iv = interval_us(rate)
            clock = clocks.get(mid)
            if clock is None:
                clock = clocks[mid] = StreamClock(iv)
            else:
                clock.interval_us = iv  # set_interval keeps _last_sent
            plan.append((mid, clock, self._topics.get(mid), self._seen.get(mid, self._p)))
        self._plan = plan
        self._rates_seen = dict(rates_hz)

    def iterate(self, now_ms: int, rates_hz: Mapping[int, float],
                topics: Mapping[str, Topic]) -> list[tuple[int, Sample | None]]:
        """One loop iteration at ``now_ms`` (a clock step): the streams to send, in
        ``rates_hz`` order, each with the topic sample it carries (None: no topic)."""
        published_at = float(self._rng.random())  # when, in this pass, EKF2's samples appear
        if rates_hz != self._rates_seen:
            self._replan(rates_hz)
        t_us = now_ms * 1000
        out: list[tuple[int, Sample | None]] = []
        for mid, clock, topic_name, p_seen in self._plan:
            last = clock.last_sent_us
            if last is not None and (last > t_us or t_us - last <= clock.interval_us - INTERVAL_TOLERANCE_US):
                continue  # not due (StreamClock.due, inlined: this loop runs for every stream at every step)
            sample = None
            if topic_name is not None:
                sample = topics[topic_name].visible(now_ms, published_at < p_seen)
                if sample is None or sample.generation <= clock.generation:
                    continue  # send() found no new sample: stays due
                clock.generation = sample.generation
            clock.sent(t_us)
            out.append((mid, sample))
        return out
