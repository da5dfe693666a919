"""Default gains follow the autopilot's actuation path: PX4's rate loop (and the ideal path)
flies the robust attitude set, ArduCopter's attitude-command path the paper-wind set."""

import pytest

from companion.autopilots import ARDUPILOT, PX4
from companion.control.common import GainError
from companion.control.flight import FlightGains
from companion.mission_file import MissionFileError, from_mapping
from companion.tick import Counters, FlightComputer

DOC = {"name": "t", "reference": {"z": [{"kind": "step", "value": 5.0}]}, "identification": {"enabled": False}}


def computer(autopilot, mission):
    params = dict(autopilot.optional_params)
    return FlightComputer(mission, None, 0.35, autopilot.actuation(params, mission.torque_scale_n_m), Counters())


def test_px4_and_ardupilot_fly_different_attitude_defaults_and_the_same_altitude_gains():
    mission = from_mapping(DOC)
    px4, ardupilot = computer(PX4, mission).gains, computer(ARDUPILOT, mission).gains
    assert px4 == FlightGains.default("itsmc3") == mission.gains()
    assert ardupilot == FlightGains.default("itsmc3", autopilot="ardupilot")
    assert px4.z == ardupilot.z
    for ch in ("roll", "pitch"):
        # PX4's rate loop takes the faster set that holds the declared uncertainty (k2 = 10);
        # ArduCopter's longer attitude path the slower paper-wind set.
        assert getattr(px4, ch).k2 > getattr(ardupilot, ch).k2
        assert getattr(px4, ch).c2 > getattr(ardupilot, ch).c2
    # Yaw through PX4 (a twelfth of roll's authority, its torque low-passed at 2 Hz): the
    # attitude set slowed down (docs/controller-derivation.md, "The yaw channel").
    assert px4.yaw.k2 < px4.roll.k2 and px4.yaw.c2 < px4.roll.c2


def test_a_files_overrides_apply_on_top_of_either_autopilots_defaults():
    mission = from_mapping({**DOC, "controller": {"gains": {"itsmc3": {"roll": {"k3": 0.9}}}}})
    for autopilot in (PX4, ARDUPILOT):
        gains = computer(autopilot, mission).gains
        assert gains.roll.k3 == 0.9
        assert gains.roll.k2 == FlightGains.default("itsmc3", autopilot=autopilot.name).roll.k2


def test_baselines_have_one_set_for_both_autopilots():
    for name in ("smc", "smc-bl", "pid"):
        assert FlightGains.default(name, autopilot="ardupilot") == FlightGains.default(name)


def test_an_unknown_autopilot_is_refused_by_name():
    with pytest.raises(GainError, match="unknown autopilot 'inav'"):
        FlightGains.default("itsmc3", autopilot="inav")


def test_an_override_refused_on_either_path_names_the_field():
    with pytest.raises(MissionFileError, match=r"controller\.gains\.itsmc3: gains\.roll: Itsmc3Gains\.k2"):
        from_mapping({**DOC, "controller": {"gains": {"itsmc3": {"roll": {"k2": -1.0}}}}})
