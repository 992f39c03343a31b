"""Speed-up of 2 local workers over 1 on the same simulations (target >= 1.8 on 2 free cores).

    python3 bench/bench_speedup.py [--case cases/tiny] [--runs 4]

The machine must be otherwise idle for the figure to mean anything; the load average is printed.
"""

import argparse
import os
import tempfile
import time
from pathlib import Path

from cotton_calib import CASES
from cotton_calib.case import load_case
from cotton_calib.executors import LocalExecutor
from cotton_calib.runner import SimSpec, campaign_seed, run_specs


def campaign(case, specs, workers):
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        with LocalExecutor(workers) as ex:
            df = run_specs(case, specs, Path(tmp), executor=ex, progress=False)
        return time.perf_counter() - t0, df


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--case", default=str(CASES / "tiny"))
    ap.add_argument("--runs", type=int, default=4)
    a = ap.parse_args()
    case = load_case(a.case)
    fac = {f.name: f.center for f in case.factors}
    specs = [SimSpec(f"S{i + 1:02d}", fac, seed=campaign_seed(11, i)) for i in range(a.runs)]
    print(f"load average before: {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores")
    w1, d1 = campaign(case, specs, 1)
    w2, d2 = campaign(case, specs, 2)
    print(f"1 worker : {w1:7.1f} s wall, solver sum {d1.solver_wall_s.sum():7.1f} s")
    print(f"2 workers: {w2:7.1f} s wall, solver sum {d2.solver_wall_s.sum():7.1f} s")
    print(f"speed-up 2 over 1: {w1 / w2:.2f}   (target >= 1.8)")
    print(f"load average after: {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
