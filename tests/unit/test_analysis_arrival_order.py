"""The analysis pairs steps with the truth the same way however far one publisher lags the other."""

from __future__ import annotations

import pytest

from mission.analyze import Analysis
from tests.unit.test_telemetry_analysis import feed, flight


def final_runs(msgs) -> list[dict]:
    a = Analysis(1)
    feed(a, msgs)
    assert a.end.done()
    return a.document(final=True)["runs"]


@pytest.mark.parametrize("order", ["truth_last", "truth_first"])
def test_the_document_does_not_depend_on_which_publisher_lags(order):
    msgs, _, _ = flight(n=400)  # 4 s of plant time at 100 Hz: either stream can be 4 s behind
    truth = [m for m in msgs if m[0].endswith("truth")]
    companion = [m for m in msgs if not m[0].endswith("truth")]
    as_sent = final_runs(msgs)
    # The plant publishes from its boot on: its first sample comes before the companion's in either case.
    lagged = final_runs(truth[:1] + companion + truth[1:] if order == "truth_last" else truth + companion)
    assert lagged == as_sent
    (run,) = as_sent
    assert run["window"]["truth_matched"] == run["window"]["samples"] == 200
    assert run["metrics_truth"]["z"]["rotor_energy_j"] is not None
