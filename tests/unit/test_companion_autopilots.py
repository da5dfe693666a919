"""PX4 and ArduPilot conventions: modes, DO_SET_MODE params, parameter encodings, rate loops."""

import math

import pytest

from companion.autopilots import ARDUPILOT, PX4, detect


def test_px4_custom_modes_and_names():
    assert PX4.control_mode.custom_mode == 393216 and PX4.land_mode.custom_mode == 100925440
    assert PX4.mode_name(50593792) == "AUTO_LOITER" and PX4.mode_name(196608) == "POSCTL"
    assert PX4.is_mode(393216, PX4.control_mode) and not PX4.is_mode(50593792, PX4.land_mode)
    assert PX4.set_mode_params(PX4.control_mode, armed=False) == (1.0, 6.0, 0.0)
    assert PX4.set_mode_params(PX4.land_mode, armed=True) == (129.0, 4.0, 6.0)


def test_ardupilot_modes():
    assert ARDUPILOT.control_mode.custom_mode == 20 and ARDUPILOT.land_mode.custom_mode == 9
    assert ARDUPILOT.mode_name(20) == "GUIDED_NOGPS" and ARDUPILOT.mode_name(99) == "mode 99"
    assert ARDUPILOT.set_mode_params(ARDUPILOT.control_mode, armed=True) == (1.0, 20.0, 0.0)


def test_detect_from_the_heartbeat_autopilot_field():
    assert detect(12) is PX4 and detect(3) is ARDUPILOT and detect(0) is None


def test_px4_sends_integers_bytewise_ardupilot_as_casts():
    import struct
    raw = struct.unpack("<f", struct.pack("<i", 8))[0]
    assert PX4.decode_param(raw, 6) == 8.0 and PX4.encode_param(8, 6) == raw
    assert PX4.decode_param(0.5, 9) == 0.5
    assert ARDUPILOT.decode_param(8.0, 6) == 8.0 and ARDUPILOT.encode_param(9, 6) == 9.0


def test_rate_loop_models_from_parameters():
    params = dict(PX4.optional_params, MC_ROLLRATE_P=0.2, MC_YAWRATE_MAX=100.0)
    loop = PX4.rate_loop(params, (1.0, 1.0, 0.1))
    assert loop.p[0] == 0.2 and loop.rate_max_rad_s[2] == pytest.approx(math.radians(100.0))
    assert loop.torque_scale_n_m == (1.0, 1.0, 0.1)
    ap = ARDUPILOT.rate_loop(dict(ARDUPILOT.optional_params), (1.0, 1.0, 0.1))
    assert ap.p == (0.135, 0.135, 0.18) and ap.int_lim == (0.5, 0.5, 0.5) and ap.k == (1.0, 1.0, 1.0)
