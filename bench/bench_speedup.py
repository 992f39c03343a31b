"""Speed-up of 2 local workers over 1 on the same simulations (target >= 1.8 on 2 free cores).

    python3 bench/bench_speedup.py [--case cases/tiny] [--runs 4]

The machine must be otherwise idle for the figure to mean anything; the load average is printed.
"""

import os

from _common import case_and_runs, centre_specs, timed_campaign


def main():
    case, runs = case_and_runs(4)
    specs = centre_specs(case, "S", 11, runs)
    print(f"load average before: {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores")
    w1, d1 = timed_campaign(case, specs, 1)
    w2, d2 = timed_campaign(case, specs, 2)
    print(f"1 worker : {w1:7.1f} s wall, solver sum {d1.solver_wall_s.sum():7.1f} s")
    print(f"2 workers: {w2:7.1f} s wall, solver sum {d2.solver_wall_s.sum():7.1f} s")
    print(f"speed-up 2 over 1: {w1 / w2:.2f}   (target >= 1.8)")
    print(f"load average after: {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
