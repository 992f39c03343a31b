"""Both stem models side by side: cost per run and the centre-point angle with its replicate SD.

Runs ``--runs`` centre-point simulations (distinct seeds, the same seeds for both) of each case given (default:
the flat-ended superquadric default case and its multisphere twin, same apparatus and stem count) and prints,
per case: solver wall time and CPU time per run (status.json's solver_cpu_s), the ratio of the two models' CPU times (one run, one core, so
the ratio holds on any machine), the mean centre angle, its replicate SD and each run's angle.

    python3 bench/bench_stem_models.py [--runs 3] [--workers 2] [--cases cases/quick cases/quick-multisphere]
"""

import argparse
import time
from pathlib import Path

import numpy as np

from cotton_calib import CASES
from cotton_calib.case import load_case
from cotton_calib.sim.executors import LocalExecutor
from cotton_calib.sim.runner import SimSpec, campaign_seed, run_specs


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", nargs="+", default=[str(CASES / "quick"), str(CASES / "quick-multisphere")])
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--seed", type=int, default=101)
    ap.add_argument("--out", default="/tmp/bench_stem_models")
    a = ap.parse_args()
    rows = []
    for path in a.cases:
        case = load_case(path)
        fac = {f.name: f.center for f in case.factors}
        specs = [SimSpec(f"c{i + 1:02d}", fac, seed=campaign_seed(a.seed, i), run_id="centre", replicate=i + 1)
                 for i in range(a.runs)]
        t0 = time.perf_counter()
        with LocalExecutor(a.workers) as ex:
            df = run_specs(case, specs, Path(a.out) / case.name, executor=ex, progress=True)
        wall = time.perf_counter() - t0
        ok = df[df.status == "ok"]
        cpu = float(ok["solver_cpu_s"].mean())
        ang = ok["angle_deg"].to_numpy(float)
        rows.append((case, len(ok), float(ok["solver_wall_s"].mean()), cpu, ang, wall))
    print(f"{'case':24s} {'model':13s} {'stems':>5s} {'ok':>3s} {'wall/run s':>10s} {'CPU/run min':>11s} "
          f"{'angle':>6s} {'SD':>5s}  runs")
    for case, n, wall, cpu, ang, _ in rows:
        sd = float(np.std(ang, ddof=1)) if len(ang) > 1 else float("nan")
        print(f"{case.name:24s} {case.stems.model:13s} {case.stems.count:5d} {n:3d} {wall:10.0f} {cpu / 60:11.2f} "
              f"{np.mean(ang) if len(ang) else float('nan'):6.2f} {sd:5.2f}  "
              + " ".join(f"{x:.1f}" for x in ang))
    if len(rows) == 2:
        print(f"CPU per run, {rows[0][0].name} / {rows[1][0].name}: {rows[0][3] / rows[1][3]:.2f}")


if __name__ == "__main__":
    main()
