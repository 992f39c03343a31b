"""Executors: results as they complete, crashes as results; a real Dask scheduler + two workers."""

import time

import pandas as pd
import pytest

from cotton_calib.case import load_case
from cotton_calib.sim.executors import DaskExecutor, LocalExecutor, make_executor
from cotton_calib.errors import SolverError


def _square_or_fail(x):
    if x == 3:
        raise ValueError("three")
    time.sleep(0.05 * (5 - x))
    return x * x


def test_local_executor_yields_every_job_and_exceptions_as_results():
    with LocalExecutor(2) as ex:
        out = dict(ex.as_completed(_square_or_fail, range(5)))
    assert set(out) == {0, 1, 2, 3, 4}
    assert isinstance(out[3], ValueError)
    assert out[4] == 16 and out[0] == 0


def test_serial_executor_runs_in_this_process_and_keeps_exceptions_as_results():
    with make_executor("serial") as ex:
        assert ex.workers == 1 and ex.name == "serial"
        out = list(ex.as_completed(_square_or_fail, range(5)))
    assert [j for j, _ in out] == [0, 1, 2, 3, 4]  # in order: one after another
    assert isinstance(out[3][1], ValueError) and out[4][1] == 16


def test_unknown_executor_is_a_one_line_error():
    with pytest.raises(SolverError, match="allowed: local, dask"):
        make_executor("slurm")


def test_dask_scheduler_and_two_workers_run_a_design(dask_cluster, tiny_case_dir, tmp_path):
    """A running scheduler and its two workers (separate processes) run a design: the simulator is sent to
    them (the analytic stand-in, so that the executor is what is tested: LIGGGHTS on Dask is the synth
    command's test) and the rows come back."""
    from cotton_calib.sim.analytic import equation3
    from cotton_calib.sim.runner import run_design

    case = load_case(tiny_case_dir)
    design = pd.DataFrame([{"run_id": f"R0{i}", "restitution": 0.3, "friction": 0.45, "rolling_friction": r,
                            "restitution_coded": 0.0, "friction_coded": 0.0, "rolling_friction_coded": c}
                           for i, (r, c) in enumerate([(0.04, 0.0), (0.06, 1.0)], start=1)])
    with DaskExecutor(dask_cluster) as ex:
        assert ex.workers == 2
        df = run_design(case, design, tmp_path, replicates=1, executor=ex, progress=False, simulator=equation3())
    assert list(df.sim_id) == ["R01-1", "R02-1"]
    assert (df.status == "ok").all(), df.reason.tolist()
    assert (tmp_path / "runs/R02-1/analytic_heap.json").is_file()
    assert pd.read_csv(tmp_path / "results.csv").shape[0] == 2
