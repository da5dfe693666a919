"""The README's example: a companion command flown against the plant loses its link mid-flight."""

import sys

import pytest

from mavtest import assert_failsafe, assert_landed_and_disarmed, assert_setpoints_fresh

HOP = 'name = "hop"\n[timing]\nduration_s = 20\n[reference]\nz = [{ kind = "step", at_s = 0, value = 2 }]\n'


@pytest.mark.sitl_plant(tap=True, lockstep_timeout=0.2)  # the API link via a relay the test can cut
def test_companion_lands_when_its_link_drops_for_2_s(sitl_plant, tmp_path):
    (mission := tmp_path / "hop.toml").write_text(HOP)
    sitl_plant.spawn([sys.executable, "-m", "companion", "--connect", sitl_plant.tap.program_endpoint,
                      "--mission", str(mission), "--no-telemetry"])
    up = sitl_plant.gcs.until(lambda m: m.get_type() == "LOCAL_POSITION_NED" and -m.z > 1.5, within_s=30)
    assert_setpoints_fresh(sitl_plant.tap, max_age_s=0.05, since_s=up.time_boot_ms / 1e3 - 1)
    sitl_plant.tap.outage(2.0)  # the companion's link: nothing either way for 2 s
    assert_failsafe(sitl_plant.gcs, within_s=3.0)
    assert_landed_and_disarmed(sitl_plant.gcs, within_s=20.0)
