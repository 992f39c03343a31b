"""Shared pieces of the simulation benchmarks: the case/runs arguments and a timed campaign at the centre."""

import argparse
import tempfile
import time
from pathlib import Path

from cotton_calib import CASES
from cotton_calib.case import load_case
from cotton_calib.executors import LocalExecutor
from cotton_calib.runner import SimSpec, campaign_seed, run_specs


def case_and_runs(default_runs: int):
    """Parse ``--case`` (default tiny) and ``--runs``; return the loaded case and the run count."""
    ap = argparse.ArgumentParser()
    ap.add_argument("--case", default=str(CASES / "tiny"))
    ap.add_argument("--runs", type=int, default=default_runs)
    a = ap.parse_args()
    return load_case(a.case), a.runs


def centre_specs(case, prefix: str, seed: int, n: int) -> list[SimSpec]:
    """``n`` simulations at the design centre with distinct seeds."""
    fac = {f.name: f.center for f in case.factors}
    return [SimSpec(f"{prefix}{i + 1:02d}", fac, seed=campaign_seed(seed, i)) for i in range(n)]


def timed_campaign(case, specs, workers: int):
    """Run ``specs`` on ``workers`` local processes in a temporary folder; return (wall seconds, results)."""
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        with LocalExecutor(workers) as ex:
            df = run_specs(case, specs, Path(tmp), executor=ex, progress=False)
        return time.perf_counter() - t0, df
