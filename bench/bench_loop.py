"""The closed verification loop on targets the model can reach: verification error per target and round.

The default case's physical targets are out of the model's reach (docs/simulation-notes.md), so its main
job can only report how far off the closest reachable point is. This benchmark measures what the loop
itself achieves — the issue's "< 3 % and within the replicate standard error" — on targets placed inside
the reachable range of a finished campaign's surface (by default at 25 / 50 / 75 % of it). The campaign's
design simulations are reused (copied, resumed: the targets are not part of a run's identity); only the
verification rounds are simulated.

    python3 bench/bench_loop.py --campaign out/quick [--case cases/quick] [--fractions 0.25,0.5,0.75]
                                [--out bench_loop_out] [--verify-replicates 3] [--max-iterations 3]

Prints per target: the angle, every round's verification mean ± sd (n), error %, inside the SE or not;
then the final errors next to the paper's 8.69–9.72 %.
"""

import argparse
import shutil
from pathlib import Path

import numpy as np
import pandas as pd

from cotton_calib import CASES
from cotton_calib.calibrate import calibrate
from cotton_calib.doe.design import design_for_case
from cotton_calib.case import Target, load_case
from cotton_calib.sim.executors import LocalExecutor
from cotton_calib.doe.optimize import coded_bounds, reachable_range
from cotton_calib.sim.runner import run_design
from cotton_calib.doe.surface import fit_surface, load_fit_data


def reachable_targets(model, fractions, sd: float) -> tuple[Target, ...]:
    """Targets at the given fractions of the surface's reachable range inside the coded bounds."""
    (ymin, _), (ymax, _) = reachable_range(model, coded_bounds(model))
    return tuple(Target(condition=f"reachable {100 * f:.0f}%", angle_mean=float(ymin + f * (ymax - ymin)),
                        angle_sd=sd, n=20) for f in fractions)


def seed_from_campaign(src: Path, out: Path) -> None:
    """Copy the campaign's design results and run folders into ``out`` so calibrate resumes them."""
    out.mkdir(parents=True, exist_ok=True)
    for name in ("design.csv", "results.csv"):
        if not (out / name).exists():
            shutil.copy2(src / name, out / name)
    if not (out / "runs").exists():
        shutil.copytree(src / "runs", out / "runs")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--campaign", required=True, help="finished calibrate folder of the same case")
    ap.add_argument("--case", default=str(CASES / "quick"))
    ap.add_argument("--fractions", default="0.25,0.5,0.75")
    ap.add_argument("--out", default="bench_loop_out")
    ap.add_argument("--verify-replicates", type=int, default=3)
    ap.add_argument("--max-iterations", type=int, default=3)
    ap.add_argument("--goal-percent", type=float, default=3.0, help="loop until the error is under this %%")
    ap.add_argument("--workers", type=int, default=2)
    a = ap.parse_args()

    case = load_case(a.case)
    src, out = Path(a.campaign), Path(a.out)
    seed_from_campaign(src, out)
    sd = float(np.mean([t.angle_sd for t in case.targets])) if case.targets else 3.0
    with LocalExecutor(a.workers) as ex:
        # resume the design (re-runs only what is not valid for this case), then the fit calibrate will make
        run_design(case, design_for_case(case), out, replicates=case.design.replicates, executor=ex)
        model = fit_surface(*load_fit_data(out / "results.csv", case=case))
        targets = reachable_targets(model, [float(x) for x in a.fractions.split(",")], sd)
        res = calibrate(case.with_changes(targets=targets), out, verify_replicates=a.verify_replicates,
                        max_iterations=a.max_iterations, goal_percent=a.goal_percent, executor=ex,
                        report=False, diagnose=False)

    it = pd.read_csv(out / "iterations.csv")
    print(f"\nclosed loop on {len(targets)} reachable targets (case {case.name}, campaign {src})")
    print(f"{'target':>16} {'angle':>6} {'round':>5} | {'verify':>6} {'sd':>5} {'n':>2} | {'error %':>7} {'in SE':>5} "
          f"{'goal':>5}")
    for r in it.itertuples():
        print(f"{r.condition:>16} {r.target_deg:6.2f} {r.iteration:5d} | {r.verify_mean_deg:6.2f} "
              f"{r.verify_sd_deg:5.2f} {r.verify_n:2d} | {r.error_percent:7.2f} {str(bool(r.within_noise)):>5} "
              f"{str(bool(r.meets_goal)):>5}")
    v = res.verify
    pe = case.reference.errors() if case.reference is not None else pd.DataFrame(columns=["error_percent"])
    print(f"\nfinal error: {', '.join(f'{e:.2f} %' for e in v.error_percent)} "
          f"(mean {v.error_percent.mean():.2f} %; under {a.goal_percent:g} % and inside the SE: "
          f"{int(v.meets_goal.sum())} of {len(v)} targets)")
    if len(pe):
        print(f"{case.reference.label}: {', '.join(f'{e:.2f} %' for e in pe.error_percent)}")


if __name__ == "__main__":
    main()
