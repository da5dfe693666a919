"""What the runner says about the vehicle when the companion failed: taken from the plant's log."""

from __future__ import annotations

import subprocess
import sys
from types import SimpleNamespace

import pytest

from mission import sitl


@pytest.mark.parametrize("log, note", [
    ("STATUSTEXT 6: Ready for takeoff\n", "the vehicle was never armed"),
    ("STATUSTEXT 6: Armed by external command\nSTATUSTEXT 4: Failsafe activated\n"
     "STATUSTEXT 6: Disarmed by landing\n", "the plant's failsafe landed and disarmed the vehicle"),
    ("STATUSTEXT 6: Armed by external command\nSTATUSTEXT 6: Disarmed by landing\n",
     "the vehicle landed and disarmed"),
])
def test_the_note_says_how_the_flight_ended(tmp_path, log, note):
    path = tmp_path / "plant.log"
    path.write_text(log, encoding="utf-8")
    done = subprocess.Popen([sys.executable, "-c", "pass"])
    done.wait()
    group = SimpleNamespace(children={"plant": SimpleNamespace(log_path=path, popen=done)})
    assert sitl._await_failsafe_landing(group, None) == note
