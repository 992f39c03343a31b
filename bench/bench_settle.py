"""Settle detection versus a fixed duration: simulated time saved and the angle difference.

The same simulations (same seeds) run twice: once stopping when the heap has settled (the case's
ke_threshold / hold_time), once for the full max_time (threshold 0: never "settled"). Prints the simulated
and wall time of both and the measured angle of both.

    python3 bench/bench_settle.py [--case cases/tiny] [--runs 2]
"""

import tempfile
from dataclasses import replace
from pathlib import Path

import numpy as np

from _common import case_and_runs
from cotton_calib.sim.liggghts import parse_markers, run_solver
from cotton_calib.sim.render import render_run
from cotton_calib.sim.runner import campaign_seed
from cotton_calib.sim.simulator import read_dump_summary


def measure(run_dir, case):
    try:
        from cotton_calib.measure.particles import measure_run
        return measure_run(run_dir, case.measurement).to_row()["angle_deg"]
    except Exception as exc:  # pragma: no cover - report, do not stop
        print(f"  (measurement failed: {exc})")
        return float("nan")


def one(case, seed, d):
    info = render_run(case, {f.name: f.center for f in case.factors}, seed, d)
    res = run_solver(d, procs=case.simulation.procs, timeout=case.simulation.timeout)
    mk = parse_markers(res.markers)
    step, _, _, _ = read_dump_summary(d / "final.dump")
    return step * info.dt, res.wall_s, mk["settled"], measure(d, case)


def main():
    case, runs = case_and_runs(2)
    fixed = case.with_changes(simulation=replace(case.simulation, ke_threshold=1e-300))
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(runs):
            seed = campaign_seed(13, i)
            s = one(case, seed, Path(tmp) / f"settle{i}")
            f = one(fixed, seed, Path(tmp) / f"fixed{i}")
            rows.append((s, f))
            print(f"seed {seed}: settle-detect {s[0]:.2f} s sim / {s[1]:.0f} s wall, angle {s[3]:.2f}° "
                  f"(settled={s[2]}) | fixed {f[0]:.2f} s sim / {f[1]:.0f} s wall, angle {f[3]:.2f}°")
    s_sim = np.array([r[0][0] for r in rows]); f_sim = np.array([r[1][0] for r in rows])
    s_w = np.array([r[0][1] for r in rows]); f_w = np.array([r[1][1] for r in rows])
    da = np.array([r[0][3] - r[1][3] for r in rows])
    print(f"simulated time saved: {100 * (1 - s_sim.sum() / f_sim.sum()):.0f} % "
          f"({s_sim.mean():.2f} s vs {f_sim.mean():.2f} s per run); wall time saved "
          f"{100 * (1 - s_w.sum() / f_w.sum()):.0f} %")
    print(f"angle difference settle - fixed: mean {np.nanmean(da):+.2f}°, max |d| {np.nanmax(np.abs(da)):.2f}°")


if __name__ == "__main__":
    main()
