"""The whole chain in one call: design → run → measure → fit → optimize → verify (closing the loop) → report.

Every stage reads and writes plain files in the calibration folder, and every simulation stage is resumable
through the runner, so re-running the same command skips what is done and valid.

Closing the loop (what the paper did not do). The paper fitted its surface on noisy single values and never
checked it: its verification simulations came out 8.7–9.7 % above the targets (Table 5). Here, after each
verification round, a target whose verification mean misses it by more than the verification standard
error (and by more than ``tolerance_deg``) — or, with ``goal_percent``, by more than that percentage of
the target — gets a new point:

1. the verification runs of every round are added to the fitted data and the surface is refitted
   (replicate-level rows, so pure error keeps coming from replicates);
2. a local bias is taken: the mean residual of that target's verification runs under the refitted surface
   (the surface is smooth, the simulator is not: this is what refitting alone cannot absorb);
3. the refitted surface is solved for ``target − bias`` by the same rule as the first point.

It stops when every target is inside its noise, or after ``max_iterations`` rounds (the budget), and every
round is written to ``iterations.csv``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from . import CASES, __version__
from .case import Case
from .doe.design import design_for_case
from .errors import InputError, OptimizeError
from .sim.executors import Executor
from .files import write_csv_atomic, write_json_atomic
from .doe.optimize import Solution, solutions_table, solve_reachable, solve_target
from .progress import CampaignProgress
from .sim.runner import SimSpec, campaign_seed, run_design, run_specs
from .doe.surface import SurfaceModel, anova_table, fit_surface, load_fit_data

SCHEMA_VERSION = 1
#: the paper's verification errors (Table 5), by moisture content, printed beside ours
PAPER_TABLE5 = CASES / "liang2022" / "table5_verification.csv"


@dataclass
class CalibrationResult:
    folder: Path
    model: SurfaceModel
    solutions: list[Solution]
    verify: pd.DataFrame
    iterations: pd.DataFrame
    warnings: list[str] = field(default_factory=list)
    report: Path | None = None


def _stage(console, bar: CampaignProgress, text: str, key: str | None = None) -> None:
    """A rule on the console and the stage name on the campaign bar (``key``: the plan it runs under)."""
    if console is not None:
        console.rule(f"[bold green]{text}")
    bar.stage(text, key=key)


def paper_errors() -> pd.DataFrame:
    """The paper's Table 5 verification errors (moisture_percent, error_percent)."""
    if not PAPER_TABLE5.is_file():
        return pd.DataFrame(columns=["moisture_percent", "error_percent"])
    return pd.read_csv(PAPER_TABLE5)[["moisture_percent", "error_percent"]]


def with_paper_errors(verify: pd.DataFrame) -> pd.DataFrame:
    """``verify`` with the paper's error at the same moisture (``paper_error_percent``; NaN where none)."""
    pe = paper_errors()
    if not len(pe) or "moisture" not in verify:
        return verify
    verify = verify.assign(moisture=pd.to_numeric(verify["moisture"], errors="coerce"))  # targets may have none
    return verify.merge(pe.rename(columns={"moisture_percent": "moisture", "error_percent": "paper_error_percent"}),
                        on="moisture", how="left")


#: verification rounds, targets and replicates the seed windows keep distinct
MAX_VERIFY = {"rounds": 20, "targets": 50, "replicates": 49}


def verification_seed_index(iteration: int, target_index: int, replicate: int) -> int:
    """Seed index (``runner.campaign_seed``) of one verification run, distinct from the design's (< 10 000).

    Where the first scheme (10 000 + 100·round + 10·target + replicate) is unique — ≤ 10 replicates, within
    the round's 100 — it is kept, so earlier campaigns resume; beyond it (it would give target 1's
    replicate 11 the seed of target 2's replicate 1) a second window (40 000 + 2 500·round + 50·target +
    replicate) is used. Both stay below the 2³¹ seed limit of LIGGGHTS.
    """
    if not (1 <= iteration <= MAX_VERIFY["rounds"] and 0 <= target_index < MAX_VERIFY["targets"]
            and 1 <= replicate <= MAX_VERIFY["replicates"]):
        raise InputError(f"verification: round {iteration}, target {target_index + 1}, replicate {replicate}; "
                         f"allowed: ≤ {MAX_VERIFY['rounds']} rounds, ≤ {MAX_VERIFY['targets']} targets, "
                         f"≤ {MAX_VERIFY['replicates']} replicates")
    if replicate <= 10 and 10 * target_index + replicate <= 99:
        return 10_000 + 100 * iteration + 10 * target_index + replicate
    return 40_000 + 2_500 * iteration + 50 * target_index + replicate


def _verification_specs(case: Case, solution: Solution, target_index: int, iteration: int, replicates: int,
                        ) -> list[SimSpec]:
    factors = {n: float(v) for n, v in zip(solution.factor_names, solution.actual)}
    coded = {n: float(v) for n, v in zip(solution.factor_names, solution.coded)}
    run_id = f"V{iteration}T{target_index + 1}"
    specs = []
    for r in range(1, replicates + 1):
        idx = verification_seed_index(iteration, target_index, r)
        specs.append(SimSpec(sim_id=f"{run_id}-{r}", run_id=run_id, replicate=r, factors=factors, coded=coded,
                             seed=campaign_seed(case.design.seed, idx)))
    return specs


#: verification points closer than this (actual units, every factor) are one simulated point
SAME_POINT = 1e-9


def _shared_points(solutions: dict[int, Solution], indices) -> list[list[int]]:
    """Group the targets ``indices`` whose points are equal to ``SAME_POINT`` (sorted target indices).

    A group is simulated once, under the run_id (and seeds) of its lowest target index, so a target that
    shares nothing keeps exactly the specs it always had (resume of earlier campaigns still works).
    """
    groups: dict[tuple, list[int]] = {}
    for i in sorted(indices):
        key = tuple(int(round(float(v) / SAME_POINT)) for v in solutions[i].actual)
        groups.setdefault(key, []).append(i)
    return list(groups.values())


def _verification_round(case: Case, solutions: dict[int, Solution], indices, iteration: int, replicates: int,
                        ) -> tuple[list[SimSpec], dict[str, list[int]]]:
    """Specs of one verification round (one set per distinct point) and run_id → target indices using it."""
    specs: list[SimSpec] = []
    users: dict[str, list[int]] = {}
    for members in _shared_points(solutions, indices):
        group = _verification_specs(case, solutions[members[0]], members[0], iteration, replicates)
        specs += group
        users[group[0].run_id] = members
    return specs, users


def _per_target_rows(res: pd.DataFrame, users: dict[str, list[int]], iteration: int) -> pd.DataFrame:
    """The round's replicate rows once per target using them (a shared point's rows appear per target)."""
    parts = [res[res["run_id"] == run_id].assign(target_index=i, iteration=iteration)
             for run_id, members in users.items() for i in members]
    return pd.concat(parts, ignore_index=True) if parts else res.assign(target_index=[], iteration=[])


def _ok(df: pd.DataFrame) -> pd.DataFrame:
    out = df[df["status"] == "ok"] if "status" in df else df
    return out[np.isfinite(pd.to_numeric(out.get("angle_deg"), errors="coerce"))]


def calibrate(case: Case, out_dir: str | Path, *, replicates: int | None = None, verify_replicates: int | None = None,
              max_iterations: int = 3, tolerance_deg: float = 0.0, goal_percent: float | None = None,
              executor: Executor | None = None, force: bool = False, progress: bool | CampaignProgress = True,
              report: bool = True, diagnose: bool = True, console=None) -> CalibrationResult:
    """Run the whole calibration of ``case`` into ``out_dir`` and return what it found.

    ``replicates`` per design point (default ``case.design.replicates``); ``verify_replicates`` per
    verification point (default max(3, replicates)); ``max_iterations`` verification rounds at most.
    ``goal_percent``: a target also needs |miss| ≤ this % of it to stop (e.g. 3); None = the noise alone.
    ``progress``: one campaign bar (on ``console``) for every stage, False for none, or a
    :class:`~cotton_calib.progress.CampaignProgress` to report to.
    """
    bar = progress if isinstance(progress, CampaignProgress) else \
        CampaignProgress(enabled=bool(progress), console=console, label="campaign")
    with bar:
        return _campaign(case, Path(out_dir), replicates, verify_replicates, max_iterations, tolerance_deg,
                         goal_percent, executor, force, bar, report, diagnose, console)


def _campaign(case: Case, out: Path, replicates, verify_replicates, max_iterations: int, tolerance_deg: float,
              goal_percent: float | None, executor: Executor | None, force: bool, bar: CampaignProgress,
              report: bool, diagnose: bool, console) -> CalibrationResult:
    """The body of :func:`calibrate`, reporting every simulation to one open campaign bar."""
    if not case.targets:
        raise InputError(f"{case.path}: targets: no physical targets; give targets = \"physical.csv\"")
    out.mkdir(parents=True, exist_ok=True)
    reps = int(replicates or case.design.replicates)
    vreps = int(verify_replicates or max(3, reps))
    warnings: list[str] = []

    _stage(console, bar, "1/5 design")
    design = design_for_case(case)
    write_csv_atomic(design, out / "design.csv")
    # planned: the design, and round 1 at most one point per target (fewer when targets share a point)
    bar.plan("design", len(design) * reps)
    bar.plan("verify round 1", len(case.targets) * vreps)

    _stage(console, bar, f"2/5 simulate {len(design)} design runs × {reps} replicates", key="design")
    results = run_design(case, design, out, replicates=reps, executor=executor, force=force, progress=bar)
    failed = int((results["status"] != "ok").sum())
    if failed:
        warnings.append(f"{failed} of {len(results)} design simulations failed (see results.csv reasons); "
                        "the surface is fitted on the rest")

    _stage(console, bar, "3/5 fit the response surface")
    data, factors, response = load_fit_data(out / "results.csv", case=case)
    model = fit_surface(data, factors, response, source=str(out / "results.csv"))
    model.to_json(out / "model.json")
    write_csv_atomic(anova_table(model), out / "anova.csv")

    _stage(console, bar, "4/5 optimise for every physical target")
    targets = list(case.targets)
    solutions: dict[int, Solution] = {}
    unreachable: set[int] = set()
    for i, t in enumerate(targets):
        solutions[i], why = solve_reachable(model, t.angle_mean, t.angle_sd, condition=t.condition)
        if why:  # honest fallback: verify the closest reachable point, and say so everywhere
            warnings.append(f"{why}; verifying the closest reachable point instead")
            unreachable.add(i)
    write_csv_atomic(solutions_table(list(solutions.values())), out / "solutions.csv")

    _stage(console, bar, "5/5 verify and close the loop")
    vdir = out / "verify"
    rows_all: list[pd.DataFrame] = []  # every verification replicate, all rounds
    iter_rows: list[dict] = []
    bias: dict[int, float] = {i: 0.0 for i in solutions}
    pending = set(solutions)
    final: dict[int, dict] = {}
    current_model = model
    for it in range(1, max_iterations + 1):
        # targets whose points coincide (often: several unreachable targets at one corner) share one set
        specs, users = _verification_round(case, solutions, pending, it, vreps)
        run_of = {i: run_id for run_id, members in users.items() for i in members}
        _stage(console, bar, f"verify round {it}: {len(users)} point(s) × {vreps} replicates for "
                             f"{len(pending)} target(s)", key=f"verify round {it}")
        res = run_specs(case, specs, vdir / f"round{it}", executor=executor, force=force, progress=bar)
        bad = res[res["status"] != "ok"]
        if len(bad):
            warnings.append(f"verify round {it}: {len(bad)} of {len(res)} simulations failed ("
                            + "; ".join(f"{r.sim_id}: {r.reason}" for r in bad.itertuples())
                            + "); the verification means use the rest")
        res = _per_target_rows(res, users, it)
        rows_all.append(res)
        for i in sorted(pending):
            t = targets[i]
            s = solutions[i]
            r = _ok(res[res["target_index"] == i])
            n = len(r)
            mean = float(r["angle_deg"].mean()) if n else math.nan
            sd = float(r["angle_deg"].std(ddof=1)) if n > 1 else math.nan
            se = sd / math.sqrt(n) if n > 1 else math.nan
            miss = mean - t.angle_mean
            inside = bool(n > 1 and abs(miss) <= max(se, tolerance_deg))
            err = 100 * abs(miss) / t.angle_mean
            meets = bool(inside and (goal_percent is None or err <= goal_percent))
            reachable = i not in unreachable
            row = {"iteration": it, "condition": t.condition, "target_deg": t.angle_mean,
                   "target_sd_deg": t.angle_sd,
                   **{n_: float(v) for n_, v in zip(s.factor_names, s.actual)},
                   "solved_for_deg": t.angle_mean - bias[i], "predicted_deg": s.predicted,
                   "pi95_low_deg": s.pi_low, "pi95_high_deg": s.pi_high,
                   "verify_mean_deg": mean, "verify_sd_deg": sd, "verify_n": n, "verify_se_deg": se,
                   "miss_deg": miss, "error_percent": err, "within_noise": inside,
                   "meets_goal": meets,
                   "target_reachable": reachable, "moisture": t.moisture, "verify_run_id": run_of[i]}
            iter_rows.append(row)
            final[i] = row
            if meets or not reachable:
                pending.discard(i)
        write_csv_atomic(pd.DataFrame(iter_rows), out / "iterations.csv")
        if not pending or it == max_iterations:
            break
        # refit on design + every verification replicate so far, then correct locally per target
        allv = _ok(pd.concat(rows_all, ignore_index=True))
        once = allv.drop_duplicates(["iteration", "sim_id"])  # a shared replicate is one observation
        extra = once[[*case.factor_names, "angle_deg"]].rename(columns={"angle_deg": response})
        current_model = model.refit(extra)
        for i in sorted(pending):
            mine = allv[allv["target_index"] == i]
            resid = mine["angle_deg"].to_numpy(float) - current_model.predict(mine[case.factor_names], coded=False)
            bias[i] = float(np.mean(resid)) if len(resid) else 0.0
            t = targets[i]
            try:
                solutions[i] = solve_target(current_model, t.angle_mean - bias[i], t.angle_sd,
                                            condition=t.condition)
            except OptimizeError as exc:
                warnings.append(f"round {it + 1}, {t.condition}: {exc}; kept the previous point")
                pending.discard(i)

    if current_model is not model:
        current_model.to_json(out / "model_refit.json")
    write_csv_atomic(solutions_table([solutions[i] for i in sorted(solutions)]), out / "solutions_final.csv")
    verify = with_paper_errors(pd.DataFrame([final[i] for i in sorted(final)]))
    write_csv_atomic(verify, out / "verify.csv")

    # the replicate rows of each target's final round, for the gap diagnosis (physical vs verification)
    allv = pd.concat(rows_all, ignore_index=True)
    last = [allv[(allv["target_index"] == i) & (allv["iteration"] == int(final[i]["iteration"]))]
            .assign(condition=targets[i].condition, target_angle_deg=targets[i].angle_mean) for i in sorted(final)]
    write_csv_atomic(pd.concat(last, ignore_index=True), out / "verify_runs.csv")
    if diagnose:
        _stage(console, bar, "diagnose the remaining gap")
        try:
            from .diagnosis.diagnose import diagnose as run_diagnosis

            run_diagnosis(case, model_path=out / "model.json", verification_path=out / "verify_runs.csv",
                          out_dir=out / "diagnosis", budget=0)
        except Exception as exc:  # the diagnosis must never lose a finished calibration
            warnings.append(f"gap diagnosis not written: {exc}")

    summary = []
    for r in verify.itertuples():
        paper = getattr(r, "paper_error_percent", math.nan)
        ptxt = f" (paper: {paper:.2f} %)" if isinstance(paper, float) and math.isfinite(paper) else ""
        summary.append(f"{r.condition}: target {r.target_deg:.2f}°, verification {r.verify_mean_deg:.2f} ± "
                       f"{r.verify_sd_deg:.2f}° (n={r.verify_n}), error {r.error_percent:.2f} %{ptxt}, "
                       f"{'inside' if r.within_noise else 'outside'} the replicate standard error after "
                       f"{int(r.iteration)} round(s)"
                       + ("" if goal_percent is None else
                          f", {'meets' if r.meets_goal else 'misses'} the {goal_percent:g} % goal")
                       + ("" if r.target_reachable else " — TARGET NOT REACHABLE by the surface inside the bounds; "
                          "this is the closest reachable point"))
    meta = {"schema_version": SCHEMA_VERSION, "tool_version": __version__, "case": str(case.path),
            "case_name": case.name, "case_hash": case.hash, "replicates": reps, "verify_replicates": vreps,
            "max_iterations": max_iterations, "goal_percent": goal_percent, "summary": summary, "warnings": warnings}
    write_json_atomic(meta, out / "calibration.json")
    result = CalibrationResult(out, current_model, [solutions[i] for i in sorted(solutions)], verify,
                               pd.DataFrame(iter_rows), warnings)
    if report:
        from .report.html import build_report

        result.report = build_report(out)
    return result
