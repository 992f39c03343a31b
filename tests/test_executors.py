"""Executors: results as they complete, crashes as results; a real Dask scheduler + two workers."""

import shutil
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


def test_unknown_executor_is_a_one_line_error():
    with pytest.raises(SolverError, match="allowed: local, dask"):
        make_executor("slurm")


@pytest.mark.liggghts
@pytest.mark.skipif(shutil.which("liggghts") is None, reason="liggghts not installed")
def test_dask_scheduler_and_two_workers_run_a_design(dask_cluster, tiny_case_dir, tmp_path):
    from cotton_calib.sim.runner import run_design

    case = load_case(tiny_case_dir)
    design = pd.DataFrame([{"run_id": f"R0{i}", "restitution": 0.3, "friction": 0.45, "rolling_friction": r,
                            "restitution_coded": 0.0, "friction_coded": 0.0, "rolling_friction_coded": c}
                           for i, (r, c) in enumerate([(0.04, 0.0), (0.06, 1.0)], start=1)])
    with DaskExecutor(dask_cluster) as ex:
        assert ex.workers == 2
        df = run_design(case, design, tmp_path, replicates=1, executor=ex, progress=False)
    assert list(df.sim_id) == ["R01-1", "R02-1"]
    assert (df.status == "ok").all(), df.reason.tolist()
    assert (tmp_path / "runs/R02-1/final.dump").is_file()
    assert pd.read_csv(tmp_path / "results.csv").shape[0] == 2
