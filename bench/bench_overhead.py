"""Tool overhead: campaign wall time / sum of the solver's own wall time on the same runs (target <= 1.02).

Runs N simulations of a case (default: tiny) with one worker through ``run_specs`` — rendering, Monte Carlo
stem volumes, solver, parsing, heap measurement and atomic result rows included — and compares the
campaign's wall time with the sum of ``solver_wall_s`` (the solver processes alone).

    python3 bench/bench_overhead.py [--case cases/tiny] [--runs 4]
"""

import argparse
import tempfile
import time
from pathlib import Path

from cotton_calib import CASES
from cotton_calib.case import load_case
from cotton_calib.executors import LocalExecutor
from cotton_calib.runner import SimSpec, campaign_seed, run_specs


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--case", default=str(CASES / "tiny"))
    ap.add_argument("--runs", type=int, default=4)
    a = ap.parse_args()
    case = load_case(a.case)
    fac = {f.name: f.center for f in case.factors}
    specs = [SimSpec(f"O{i + 1:02d}", fac, seed=campaign_seed(7, i)) for i in range(a.runs)]
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        with LocalExecutor(1) as ex:
            df = run_specs(case, specs, Path(tmp), executor=ex, progress=False)
        wall = time.perf_counter() - t0
    solver = float(df["solver_wall_s"].sum())
    print(f"case {case.name}: {a.runs} runs, {int((df.status == 'ok').sum())} ok")
    print(f"campaign wall time   {wall:8.2f} s")
    print(f"sum of solver time   {solver:8.2f} s")
    print(f"overhead ratio       {wall / solver:8.3f}   (target <= 1.02)")


if __name__ == "__main__":
    main()
