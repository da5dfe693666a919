"""The compiled inner loop's ``ctl`` array: one layout, its parts side by side, filling it exactly."""

from sitl_plant import kernel


def test_the_ctl_parts_tile_the_array():
    parts = {"CTL_INTEGRAL": 3, "CTL_RATE_PREV": 3, "CTL_HAS_RATE_PREV": 1, "CTL_YAW_LP": 1, "CTL_SAT_POS": 3,
             "CTL_SAT_NEG": 3, "CTL_THRUST_SHIFTED": 1, "CTL_RATE_SP": 3, "CTL_ACCEL": 3}
    assert {n for n in dir(kernel) if n.startswith("CTL_")} == set(parts) | {"CTL_SIZE"}
    covered = sorted(i for name, n in parts.items() for i in range(getattr(kernel, name), getattr(kernel, name) + n))
    assert covered == list(range(kernel.CTL_SIZE))
