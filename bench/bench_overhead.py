"""Tool overhead: campaign wall time / sum of the solver's own wall time on the same runs (target <= 1.02).

Runs N simulations of a case (default: tiny) with one worker through ``run_specs`` — rendering, Monte Carlo
stem volumes, solver, parsing, heap measurement and atomic result rows included — and compares the
campaign's wall time with the sum of ``solver_wall_s`` (the solver processes alone).

    python3 bench/bench_overhead.py [--case cases/tiny] [--runs 4]
"""

from _common import case_and_runs, centre_specs, timed_campaign


def main():
    case, runs = case_and_runs(4)
    wall, df = timed_campaign(case, centre_specs(case, "O", 7, runs), 1)
    solver = float(df["solver_wall_s"].sum())
    print(f"case {case.name}: {runs} runs, {int((df.status == 'ok').sum())} ok")
    print(f"campaign wall time   {wall:8.2f} s")
    print(f"sum of solver time   {solver:8.2f} s")
    print(f"overhead ratio       {wall / solver:8.3f}   (target <= 1.02)")


if __name__ == "__main__":
    main()
