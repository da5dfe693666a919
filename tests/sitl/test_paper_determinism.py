"""``mission paper``'s full-stack runs are a function of the seed: every paper scenario with every
controller, flown twice through plant, companion, analysis and recorder, gives the same bytes."""

from __future__ import annotations

import io
from pathlib import Path

import pytest

from companion.control.flight import CONTROLLER_NAMES
from mission import report
from mission.runner import Job, run_all
from mission.scenario import PAPER_SCENARIOS, Scenario, find, from_mapping

pytestmark = pytest.mark.sitl

SHORT_DURATION_S = 1.0
"""Flown of each scenario [s of simulated time]: past lift-off, the arming sequence and the
first second of the response, where a tick's shift shows in every metric."""


def shortened(name: str) -> Scenario:
    """The bundled paper scenario ``name`` with its flight cut to :data:`SHORT_DURATION_S`."""
    s = find(name)
    timing = {**s.doc.get("timing", {}), "warmup_s": 0.0, "duration_s": SHORT_DURATION_S}
    return from_mapping({**s.doc, "timing": timing}, s.source)


def fly_paper(out: Path) -> bytes:
    """results.json of the 20 shortened paper runs, full stack, default (px4) profile."""
    jobs = [Job(shortened(name), controller, "sitl") for name in PAPER_SCENARIOS for controller in CONTROLLER_NAMES]
    results = run_all(jobs, out, workers=2, out=io.StringIO())
    assert len(results) == len(jobs) == 20
    return report.write_results(results, out).read_bytes()


def test_every_paper_run_through_the_full_stack_repeats_byte_for_byte(tmp_path):
    first = fly_paper(tmp_path / "a")
    second = fly_paper(tmp_path / "b")
    assert b'"rotor_energy_j": null' not in first
    assert first == second
