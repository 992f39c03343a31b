"""Calibration efficiency: the true error of the calibrated points per method and simulation budget.

The simulator is the analytic stand-in behind the seam (``AnalyticSimulator`` + ``CodedQuadratic`` of the
paper's Eq. 3, ``cases/liang2022/equation3_coded_model.csv``) on the default case ``cases/quick`` (the
paper's four physical angles as targets; its factor ranges keep the CCD inside what LIGGGHTS runs). Each
draw has its own heap noise SD, uniform in 1.2–1.8° (the quick case's replicate SD), and its own noise
stream. The true angle at any point is known, so the true error of a calibrated point is
|Eq. 3(point) − target|, free of heap noise. One draw calibrates all four targets in one campaign, as a user
does, so "sims" is the number of simulations for the four targets together.

Methods (every simulation through ``run_specs`` and the stand-in):

* ``ccd``: the paper's — one CCD, quadratic fit, solved for each target (nearest the design centre);
  budget 20 (the paper's CCD), 32 (the CCD with 18 centre points), 60 (three replicates of the CCD);
* ``classic``: ``calibrate --classic`` (CCD + verification loop, 3 replicates per point): 1 round at 32,
  up to 3 rounds at 60 (its spend is what the loop used);
* ``sequential``: ``calibrate``'s default (``cotton_calib.doe.sequential``) with ``--budget`` 32, 60 (its first
  design is 24 runs);
* ``optuna``: Optuna's TPE sampler (a Bayesian-optimisation peer from PyPI), one study per target
  minimising |heap angle − target|, the best trial's point as the answer; the four targets share the
  budget (5, 8, 15 trials each at 20, 32, 60) and, at 128, get 32 trials each.

GrainLearning (its iterative Bayesian filter) is not driven here: see docs/calibration.md.

    python3 bench/bench_efficiency.py --seeds report [--draws 50] [--methods ccd,classic,sequential,optuna]

``--seeds dev`` draws the development set the method's variants were chosen on; ``--seeds report`` a set
fixed after they were (the figures in docs/). Writes the per-draw rows to ``--csv`` if given.
``--variant`` runs the sequential method with other settings than the defaults (:data:`VARIANTS`);
``--jobs N`` runs the draws in N processes (the same figures: every draw has its own seeds).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import shutil
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np
import pandas as pd

from cotton_calib import CASES
from cotton_calib.calibrate import calibrate
from cotton_calib.case import load_case
from cotton_calib.doe.design import design_for_case
from cotton_calib.doe.optimize import solve_reachable
from cotton_calib.doe.sequential import SequentialSettings
from cotton_calib.doe.surface import fit_surface, load_fit_data
from cotton_calib.sim.analytic import AnalyticSimulator, CodedQuadratic
from cotton_calib.sim.runner import SimSpec, run_design, run_specs

#: the development draws (variants chosen on them) and the report draws (fixed after the method was)
SEED_SETS = {"dev": 1000, "report": 9000}
EQ3 = CodedQuadratic.from_csv(CASES / "liang2022" / "equation3_coded_model.csv")


@dataclasses.dataclass(frozen=True)
class DrawSimulator(AnalyticSimulator):
    """The stand-in with one draw's noise stream: the run's seed mixed with ``draw`` (campaign seeds repeat
    every 40 design seeds, so a draw cannot be told apart by the case's seed alone)."""

    draw: int = 0

    def attempt(self, case, spec, run_dir, seed):
        mixed = int(np.random.SeedSequence([self.draw, int(seed)]).generate_state(1)[0])
        return super().attempt(case, spec, run_dir, mixed)


def draw_setup(base, seeds: str, k: int):
    """Case (its own design seed) and simulator of draw ``k`` of seed set ``seeds``."""
    draw = SEED_SETS[seeds] + k
    sd = float(np.random.default_rng(draw).uniform(1.2, 1.8))
    case = base.with_changes(design=dataclasses.replace(base.design, seed=draw))
    return case, DrawSimulator(EQ3, noise_sd=sd, draw=draw), sd


def true_errors(case, sim, points: list[dict]) -> list[float]:
    return [abs(sim.truth(case, p)["angle_deg"] - t.angle_mean) for p, t in zip(points, case.targets)]


def run_ccd(case, sim, out: Path, budget: int):
    """The paper's method: one CCD (18 centre points at 32, three replicates at 60), fit, solve."""
    centre, reps = {20: (6, 1), 32: (18, 1), 60: (6, 3)}[budget]
    design = design_for_case(case, center_points=centre)
    res = run_design(case, design, out, replicates=reps, progress=False, simulator=sim)
    model = fit_surface(*load_fit_data(out / "results.csv", case=case))
    points = []
    for t in case.targets:
        s, _ = solve_reachable(model, t.angle_mean, t.angle_sd, condition=t.condition, ranges=False)
        points.append(dict(zip(s.factor_names, map(float, s.actual))))
    return points, len(res)


def _final_points(case, out: Path) -> list[dict]:
    sol = pd.read_csv(out / "solutions_final.csv")
    return [{n: float(r[n]) for n in case.factor_names} for _, r in sol.iterrows()]


def run_classic(case, sim, out: Path, budget: int):
    """``calibrate --classic``: the CCD and 1 (at 32) or up to 3 (at 60) verification rounds."""
    rounds = {32: 1, 60: 3}[budget]
    calibrate(case, out, strategy="classic", max_iterations=rounds, simulator=sim, progress=False, report=False,
              diagnose=False)
    return _final_points(case, out), json.loads((out / "calibration.json").read_text())["simulations"]


#: ``--variant``: sequential settings other than the defaults (each a lead tried on the development draws)
VARIANTS = {"default": {}, "own-run": {"own_run_first": True}, "reduce-p": {"reduce": "p"},
            "reduce-aic": {"reduce": "aic"}}
VARIANT = {"name": "default"}


def run_sequential(case, sim, out: Path, budget: int):
    """``calibrate``'s default strategy (or ``--variant``'s settings) within ``budget`` simulations; per
    target also its own runs, the local bias it was solved with, the surface's SE at its point (what its
    tail is made of) and the terms the final surface dropped."""
    settings = SequentialSettings(budget=budget, **VARIANTS[VARIANT["name"]])
    calibrate(case, out, sequential=settings, simulator=sim, progress=False, report=False, diagnose=False)
    verify = pd.read_csv(out / "verify.csv")
    refit = out / "model_refit.json"
    removed = ";".join(json.loads(refit.read_text()).get("removed_terms", [])) if refit.is_file() else ""
    notes = [{"verify_n": int(r.verify_n), "bias_deg": float(r.target_deg - r.solved_for_deg),
              "surface_se_deg": float(r.surface_se_deg), "removed_terms": removed} for r in verify.itertuples()]
    return _final_points(case, out), json.loads((out / "calibration.json").read_text())["simulations"], notes


def run_optuna(case, sim, out: Path, budget: int):
    """One Optuna TPE study per target over the coded box [−1, 1] (the bounds the others solve in), each
    trial one simulation through the seam; the best trial's point is the answer."""
    import optuna

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    per = budget // len(case.targets) if budget <= 60 else 32
    points, spent = [], 0
    for i, t in enumerate(case.targets):
        sampler = optuna.samplers.TPESampler(seed=case.design.seed * 10 + i, n_startup_trials=min(5, per))
        study = optuna.create_study(direction="minimize", sampler=sampler)

        def objective(trial, i=i, t=t):
            fac = {f.name: f.center + trial.suggest_float(f.name, -1.0, 1.0) * f.half_range for f in case.factors}
            spec = SimSpec(f"O{i + 1}-{trial.number + 1}", fac, seed=case.design.seed * 1000 + 100 * i + trial.number)
            row = run_specs(case, [spec], out / f"t{i + 1}" / f"n{trial.number + 1}", progress=False,
                            simulator=sim).iloc[0]
            return abs(float(row["angle_deg"]) - t.angle_mean)

        study.optimize(objective, n_trials=per)
        spent += per
        best = study.best_trial.params
        points.append({f.name: f.center + best[f.name] * f.half_range for f in case.factors})
    return points, spent


def one_draw(name: str, budget: int, k: int, seeds: str, case_path: str, variant: str) -> list[dict]:
    """The rows (one per target) of draw ``k`` of method ``name`` at ``budget``: what every process runs."""
    VARIANT["name"] = variant
    case, sim, sd = draw_setup(load_case(case_path), seeds, k)
    tmp = Path(tempfile.mkdtemp(prefix="bench_eff_"))
    try:
        points, spent, *notes = METHODS[name][0](case, sim, tmp, budget)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    notes = notes[0] if notes else [{}] * len(points)
    return [{"method": name, "budget": budget, "draw": k, "noise_sd": sd, "sims": spent, "condition": t.condition,
             "target_deg": t.angle_mean, "true_error_deg": e, **p, **extra}
            for t, p, e, extra in zip(case.targets, points, true_errors(case, sim, points), notes)]


METHODS = {"ccd": (run_ccd, (20, 32, 60)), "classic": (run_classic, (32, 60)),
           "sequential": (run_sequential, (32, 60)), "optuna": (run_optuna, (20, 32, 60, 128))}


def summarise(rows: pd.DataFrame) -> pd.DataFrame:
    """Per method and budget: draws, mean simulations, median and 90th percentile of the true error, and
    sims × median² (deg²·runs: the noise-limited cost of accuracy, machine-independent; lower is better)."""
    out = []
    for (m, b), g in rows.groupby(["method", "budget"], sort=False):
        e = g["true_error_deg"].to_numpy(float)
        sims = float(g.drop_duplicates("draw")["sims"].mean())
        med = float(np.median(e))
        out.append({"method": m, "budget": b, "draws": g["draw"].nunique(), "sims": sims, "median_deg": med,
                    "p90_deg": float(np.quantile(e, 0.9)), "max_deg": float(e.max()), "sims_x_median2": sims * med**2})
    return pd.DataFrame(out)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", choices=sorted(SEED_SETS), default="report")
    ap.add_argument("--draws", type=int, default=50)
    ap.add_argument("--methods", default="ccd,classic,sequential,optuna")
    ap.add_argument("--budgets", default="20,32,60,128")
    ap.add_argument("--case", default=str(CASES / "quick"))
    ap.add_argument("--csv", default=None, help="write the per-draw rows here")
    ap.add_argument("--variant", choices=sorted(VARIANTS), default="default",
                    help="the sequential method's settings besides the budget (default: the package's defaults)")
    ap.add_argument("--jobs", type=int, default=1, help="draws run in this many processes (same figures)")
    a = ap.parse_args()
    base = load_case(a.case)
    budgets = {int(b) for b in a.budgets.split(",")}
    rows = []
    t0 = time.perf_counter()
    tasks = [(name, budget) for name in a.methods.split(",")
             for budget in [b for b in METHODS[name][1] if b in budgets]]
    pool = ProcessPoolExecutor(a.jobs) if a.jobs > 1 else None
    try:
        for name, budget in tasks:
            args = [(name, budget, k, a.seeds, a.case, a.variant) for k in range(a.draws)]
            done = pool.map(one_draw, *zip(*args)) if pool else (one_draw(*x) for x in args)
            for part in done:
                rows += part
            print(f"  {name} @ {budget}: done ({time.perf_counter() - t0:.0f} s)", file=sys.stderr, flush=True)
    finally:
        if pool:
            pool.shutdown()
    df = pd.DataFrame(rows)
    if a.csv:
        df.to_csv(a.csv, index=False)
    table = summarise(df)
    ref = table[(table["method"] == "ccd") & (table["budget"] == 20)]
    if len(ref):
        table["cost_vs_ccd20"] = table["sims_x_median2"] / float(ref["sims_x_median2"].iloc[0])
    print(f"\ncalibration efficiency: {a.draws} draws × {len(base.targets)} targets, seed set '{a.seeds}' "
          f"(draws {SEED_SETS[a.seeds]}–{SEED_SETS[a.seeds] + a.draws - 1}; "
          + ("the variants were chosen on 'dev', this set was fixed afterwards" if a.seeds != "dev"
             else "development draws: the variants are chosen on these") + ")")
    if a.variant != "default":
        print(f"sequential variant '{a.variant}': {VARIANTS[a.variant]}")
    print("true error |Eq. 3(point) − target| in degrees; sims: simulations for the four targets together")
    print(table.to_string(index=False, float_format=lambda v: f"{v:.3f}"))
    per = df.groupby(["method", "budget", "condition"], sort=False)["true_error_deg"].median().unstack()
    print("\nmedian true error per target (deg)")
    print(per.to_string(float_format=lambda v: f"{v:.3f}"))
    if "bias_deg" in df:
        seq = df[df["method"] == "sequential"]
        fired = seq.assign(fired=seq["bias_deg"].abs() > 0).groupby("budget")["fired"].agg(["sum", "size"])
        print("\nsequential: targets solved for a bias-corrected angle (of all targets)")
        print(fired.to_string())


if __name__ == "__main__":
    main()
