"""Shared pieces of the simulation benchmarks: the case/runs arguments and a timed campaign at the centre."""

import argparse
import dataclasses
import tempfile
import time
from pathlib import Path

from cotton_calib import CASES
from cotton_calib.case import load_case
from cotton_calib.sim.executors import LocalExecutor
from cotton_calib.sim.runner import SimSpec, campaign_seed, run_specs


def case_and_runs(default_runs: int):
    """Parse ``--case`` (default tiny) and ``--runs``; return the loaded case and the run count."""
    ap = argparse.ArgumentParser()
    ap.add_argument("--case", default=str(CASES / "tiny"))
    ap.add_argument("--runs", type=int, default=default_runs)
    a = ap.parse_args()
    return load_case(a.case), a.runs


def with_stems(case, count: int | None):
    """``case`` with its stem count overridden (``--stems``: bigger heaps than the test cases'), or as is."""
    return case.with_changes(stems=dataclasses.replace(case.stems, count=count)) if count else case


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
