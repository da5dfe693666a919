"""Sweeps in a local process pool and on Dask distributed (loopback): the same sweep.json as in process."""

from __future__ import annotations

import pytest

from mission import sweep, sweep_run
from mission.scenario import from_mapping

distributed = pytest.importorskip("distributed")

DOC = {
    "name": "short-z",
    "primary_channel": "z",
    "timing": {"warmup_s": 0.0, "duration_s": 1.5},
    "wind": {"z": {"kind": "turbulence", "sigma": 0.2, "tau_s": 0.3},
             "roll": {"kind": "sine", "amplitude": 0.5, "frequency_hz": 0.5}},
    "reference": {"z": [{"kind": "step", "at_s": 0.0, "value": 1.0}]},
    "sweep": {"vary": {"mass_kg": "uniform(-0.3, 0.3)", "wind.roll.amplitude": "uniform(0, 1)",
                       "wind.sigma": "uniform(0.05, 0.3)"},
              "criteria": {"ss_abs_max": 5e-3}},
}


@pytest.mark.sitl
def test_pool_local_cluster_and_scheduler_give_the_in_process_sweep_json(tmp_path) -> None:
    scenario = from_mapping(DOC, "short-z.toml")
    spec = sweep.spec_from(scenario, draws=sweep_run.IDEAL_BATCH + 3, seed=11, controllers=["itsmc3", "pid"])
    local = sweep_run.dumps(sweep_run.run_sweep(scenario, spec, out_dir=tmp_path, jobs=1))
    assert sweep_run.dumps(sweep_run.run_sweep(scenario, spec, out_dir=tmp_path, jobs=2)) == local
    workers = sweep_run.dumps(sweep_run.run_sweep(scenario, spec, out_dir=tmp_path, workers=2))
    assert workers == local
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                                  dashboard_address=None, protocol="tcp") as cluster:
        assert cluster.scheduler_address.startswith("tcp://127.0.0.1:")
        remote = sweep_run.dumps(sweep_run.run_sweep(scenario, spec, out_dir=tmp_path,
                                                     scheduler=cluster.scheduler_address))
    assert remote == local
