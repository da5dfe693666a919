"""The README's example: a companion command flown against the plant loses its link mid-flight."""

import sys

import pytest

from mavtest import assert_failsafe, assert_landed_and_disarmed

HOP = 'name = "hop"\n[timing]\nduration_s = 20\n[reference]\nz = [{ kind = "step", at_s = 0, value = 2 }]\n'


@pytest.mark.sitl_plant(tap=True, lockstep_timeout=0.2)
def test_companion_lands_when_its_link_drops_for_2_s(sitl_plant, tmp_path):
    (tmp_path / "hop.toml").write_text(HOP)
    sitl_plant.spawn([sys.executable, "-m", "companion", "--connect", sitl_plant.tap.program_endpoint,
                      "--mission", str(tmp_path / "hop.toml"), "--no-telemetry"])
    gcs = sitl_plant.gcs  # the plant's GCS link, as a ground station watches
    gcs.until(lambda m: m.get_type() == "LOCAL_POSITION_NED" and -m.z > 1.5, within_s=30)
    sitl_plant.tap.outage(2.0)  # the companion's link: nothing either way for 2 s
    assert_failsafe(gcs, within_s=2.0)
    assert_landed_and_disarmed(gcs, within_s=20.0)
