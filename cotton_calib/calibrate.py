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

That loop is the ``classic`` strategy (the paper's CCD, then verification rounds). The default strategy is
``sequential`` (:mod:`cotton_calib.doe.sequential`): a CCD with more centre points, then rounds of a
small batch of runs at the targets' most precisely predicted solution points, allocated where they lower
the targets' prediction variance most, the surface refitted after each round, until every target's
verification is inside its standard error and the surface is precise there, or the simulation budget is
spent. Both write the same files; ``docs/calibration.md`` compares their cost and accuracy.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from . import __version__
from .case import Case, Reference
from .doe.design import design_for_case
from .errors import InputError, OptimizeError
from .doe.optimize import Solution, solutions_table, solve_reachable, solve_target
from .doe.sequential import SequentialSettings, allocate, local_bias, prediction_se, reduced, settled
from .doe.surface import SurfaceModel, anova_table, fit_surface, load_fit_data
from .files import write_csv_atomic, write_json_atomic
from .progress import CampaignProgress
from .sim.executors import Executor
from .sim.runner import SimSpec, campaign_seed, run_design, run_specs
from .sim.simulator import Simulator

SCHEMA_VERSION = 1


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


def with_reference(verify: pd.DataFrame, reference: Reference | None) -> pd.DataFrame:
    """``verify`` with the case's reference error beside each target (``<label>_error_percent``; NaN where the
    reference has none), matched on the condition or, where the reference gives moistures, on the target's
    moisture. Unchanged without a reference."""
    if reference is None:
        return verify
    ref = reference.errors()
    key = ref.columns[0]
    if key not in verify:
        return verify
    if key == "moisture":  # targets may have none
        verify = verify.assign(moisture=pd.to_numeric(verify["moisture"], errors="coerce"))
        ref = ref.assign(moisture=pd.to_numeric(ref["moisture"], errors="coerce"))
    else:
        ref = ref.assign(condition=ref["condition"].astype(str))
    return verify.merge(ref.rename(columns={"error_percent": f"{reference.label}_error_percent"}), on=key,
                        how="left")


#: verification rounds, targets and replicates the seed windows keep distinct
MAX_VERIFY = {"rounds": 200, "targets": 50, "replicates": 49}


def verification_seed_index(iteration: int, target_index: int, replicate: int) -> int:
    """Seed index (``runner.campaign_seed``) of one verification run, distinct from the design's (< 10 000).

    Where the first scheme (10 000 + 100·round + 10·target + replicate) is unique — ≤ 10 replicates, within
    the round's 100 — it is kept, so earlier campaigns resume; beyond it (it would give target 1's
    replicate 11 the seed of target 2's replicate 1) a second window (40 000 + 2 500·round + 50·target +
    replicate) is used. Both stay below the 2³¹ seed limit of LIGGGHTS, and the first window's largest index
    (10 000 + 100·200 + 99) stays below the second's smallest (42 501).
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
              executor: Executor | None = None, simulator: Simulator | None = None, force: bool = False,
              progress: bool | CampaignProgress = True, report: bool = True, diagnose: bool = True,
              console=None, strategy: str = "sequential", sequential: SequentialSettings | None = None,
              ) -> CalibrationResult:
    """Run the whole calibration of ``case`` into ``out_dir`` and return what it found.

    ``strategy``: ``sequential`` (default: a small first design, then batches of runs where the targets'
    solution sets lie, within ``sequential``'s budget; :mod:`cotton_calib.doe.sequential`) or ``classic``
    (the paper's CCD of ``case.design``, then the verification loop).
    ``replicates`` per design point (default ``case.design.replicates``); classic only: ``verify_replicates``
    per verification point (default max(3, replicates)) and ``max_iterations`` verification rounds at most.
    ``goal_percent``: a target also needs |miss| ≤ this % of it to stop (e.g. 3); None = the noise alone.
    ``simulator``: who makes the heaps (default LIGGGHTS; :mod:`cotton_calib.sim.simulator`), ``executor``
    where. ``progress``: one campaign bar (on ``console``) for every stage, False for none, or a
    :class:`~cotton_calib.progress.CampaignProgress` to report to.
    """
    if not case.targets:
        raise InputError(f"{case.path}: targets: no physical targets; give targets = \"physical.csv\"")
    if strategy not in ("sequential", "classic"):
        raise InputError(f"strategy = {strategy!r}; allowed: sequential, classic")
    bar = progress if isinstance(progress, CampaignProgress) else \
        CampaignProgress(enabled=bool(progress), console=console, label="campaign")
    reps = int(replicates or case.design.replicates)
    seq = (sequential or SequentialSettings()) if strategy == "sequential" else None
    run = _Campaign(case, Path(out_dir), reps, int(verify_replicates or max(3, reps)), max_iterations,
                    tolerance_deg, goal_percent, {"executor": executor, "simulator": simulator, "force": force},
                    bar, console, seq=seq)
    with bar:
        model = run.fit(run.simulate_design())
        solutions = run.solve(model if seq is None else reduced(model, seq.reduce))
        final, refit = run.verify(model, solutions) if seq is None else run.sequential(model, solutions)
        verify = run.finish(model, solutions, final, refit, diagnose)
    result = CalibrationResult(run.out, refit, [solutions[i] for i in sorted(solutions)], verify,
                               pd.DataFrame(run.iterations), run.warnings)
    if report:
        from .report.html import build_report

        result.report = build_report(run.out)
    return result


@dataclass
class _Campaign:
    """One calibration's state between its stages: the settings, where its simulations run, the campaign bar,
    and what the stages found (warnings, every verification round's rows)."""

    case: Case
    out: Path
    reps: int
    vreps: int
    max_iterations: int
    tolerance_deg: float
    goal_percent: float | None
    where: dict  # executor, simulator, force: keywords of every run_specs call
    bar: CampaignProgress
    console: object = None
    seq: SequentialSettings | None = None  # the sequential strategy's settings; None = classic
    warnings: list = field(default_factory=list)
    rounds: list = field(default_factory=list)  # every verification replicate, all rounds (DataFrames)
    iterations: list = field(default_factory=list)  # iterations.csv rows

    def stage(self, text: str, key: str | None = None) -> None:
        _stage(self.console, self.bar, text, key)

    def _run_round(self, specs, it: int, label: str, rest: str):
        """Run one round's ``specs`` into ``verify/round<it>``; failed simulations become one warning
        (``label``: which round; ``rest``: what the remaining runs are used for)."""
        res = run_specs(self.case, specs, self.out / "verify" / f"round{it}", progress=self.bar, **self.where)
        bad = res[res["status"] != "ok"]
        if len(bad):
            self.warnings.append(f"{label}: {len(bad)} of {len(res)} simulations failed ("
                                 + "; ".join(f"{r.sim_id}: {r.reason}" for r in bad.itertuples())
                                 + f"); {rest}")
        return res

    def simulate_design(self) -> pd.DataFrame:
        """Stages 1–2: the design (design.csv) and its simulations (results.csv)."""
        case, out = self.case, self.out
        out.mkdir(parents=True, exist_ok=True)
        self.stage("1/5 design")
        design = design_for_case(case, center_points=None if self.seq is None else self.seq.center_points)
        write_csv_atomic(design, out / "design.csv")
        self.bar.plan("design", len(design) * self.reps)
        if self.seq is None:  # round 1: at most one point per target (fewer when targets share a point)
            self.bar.plan("verify round 1", len(case.targets) * self.vreps)
        else:
            first = len(design) * self.reps
            self.budget = self.seq.total(first, len(case.targets))
            if self.budget <= first:
                raise InputError(f"budget = {self.budget} simulations; allowed: more than the first design's "
                                 f"{first} runs (at least {first + self.seq.batch})")
            self.bar.plan("sequential", self.budget - first)
        self.stage(f"2/5 simulate {len(design)} design runs × {self.reps} replicates", key="design")
        results = run_design(case, design, out, replicates=self.reps, progress=self.bar, **self.where)
        failed = int((results["status"] != "ok").sum())
        if failed:
            self.warnings.append(f"{failed} of {len(results)} design simulations failed (see results.csv "
                                 "reasons); the surface is fitted on the rest")
        return results

    def fit(self, results: pd.DataFrame) -> SurfaceModel:
        """Stage 3: the response surface of results.csv (model.json, anova.csv)."""
        self.stage("3/5 fit the response surface")
        path = self.out / "results.csv"
        data, factors, response = load_fit_data(path, case=self.case)
        model = fit_surface(data, factors, response, source=str(path))
        model.to_json(self.out / "model.json")
        write_csv_atomic(anova_table(model), self.out / "anova.csv")
        return model

    def solve(self, model: SurfaceModel) -> dict[int, Solution]:
        """Stage 4: a point per target (solutions.csv); an unreachable target gets the closest reachable
        point, and a warning."""
        self.stage("4/5 optimise for every physical target")
        solutions: dict[int, Solution] = {}
        self.unreachable: set[int] = set()
        rule = "centre" if self.seq is None else "precise"
        for i, t in enumerate(self.case.targets):
            solutions[i], why = solve_reachable(model, t.angle_mean, t.angle_sd, condition=t.condition, rule=rule)
            if why:  # honest fallback: verify the closest reachable point, and say so everywhere
                self.warnings.append(f"{why}; verifying the closest reachable point instead")
                self.unreachable.add(i)
        write_csv_atomic(solutions_table(list(solutions.values())), self.out / "solutions.csv")
        return solutions

    def verify(self, model: SurfaceModel, solutions: dict[int, Solution]) -> tuple[dict[int, dict], SurfaceModel]:
        """Stage 5: verification rounds until every target is inside its noise (or the goal), or the
        budget of rounds is spent; between rounds the surface is refitted and each pending target solved
        again for its locally bias-corrected angle. Returns each target's last row and the last surface."""
        self.stage("5/5 verify and close the loop")
        bias = {i: 0.0 for i in solutions}
        pending = set(solutions)
        final: dict[int, dict] = {}
        current = model
        for it in range(1, self.max_iterations + 1):
            res, run_of = self.verification_round(solutions, pending, it)
            for i in sorted(pending):
                row = self.judge(it, i, solutions[i], res, bias[i], run_of[i])
                self.iterations.append(row)
                final[i] = row
                if row["meets_goal"] or not row["target_reachable"]:
                    pending.discard(i)
            write_csv_atomic(pd.DataFrame(self.iterations), self.out / "iterations.csv")
            if not pending or it == self.max_iterations:
                break
            current = self.refit(model)
            self.resolve(current, solutions, pending, bias, it)
        return final, current

    def sequential(self, model: SurfaceModel, solutions: dict[int, Solution]
                   ) -> tuple[dict[int, dict], SurfaceModel]:
        """Stage 5 of the sequential strategy: rounds of ``batch`` runs at the pending targets' points, each
        run where it lowers the summed prediction variance at those points most; after each round the
        surface is refitted on every run, each pending target solved again (for its angle minus a local bias
        where its runs show one) and judged. An unreachable target's closest point is verified once. Returns
        each target's last row and the last surface."""
        self.stage("5/5 sequential runs at the solution points, verify and close the loop")
        seq = self.seq
        left = self.budget - len(pd.read_csv(self.out / "results.csv"))
        pending = set(solutions) - self.unreachable
        final: dict[int, dict] = {}
        current, it = reduced(model, seq.reduce), 0
        first = {i: 2 for i in self.unreachable}  # the closest reachable point: verified once, not refined
        while left > 0 and (pending or first):
            it += 1
            if first:
                counts, first = self.unreachable_counts(solutions, first, left), {}
            else:
                counts = self.allocate(current, solutions, pending, min(seq.batch, left))
            left -= sum(counts.values())
            self.bar.plan("sequential", left)  # the round's runs are planned under their own key
            res, users = self.sequential_round(solutions, counts, it)
            current = reduced(self.refit(model), seq.reduce)
            judged = set().union(*users.values()) | pending
            for i in sorted(judged):
                row = self.judge_sequential(it, i, solutions, current)
                self.iterations.append(row)
                final[i] = row
                if row["meets_goal"] or not row["target_reachable"]:
                    pending.discard(i)
            write_csv_atomic(pd.DataFrame(self.iterations), self.out / "iterations.csv")
        self.bar.plan("sequential", 0)  # stopped before the budget: nothing more is coming
        for i in sorted(set(solutions) - set(final)):  # a budget spent before a target's first run
            final[i] = self.judge_sequential(max(it, 1), i, solutions, current)
            self.iterations.append(final[i])
        write_csv_atomic(pd.DataFrame(self.iterations), self.out / "iterations.csv")
        for i in sorted(set(solutions) - self.unreachable):  # the final points with their solution-set ranges
            t = self.case.targets[i]
            solutions[i], why = solve_reachable(current, final[i]["solved_for_deg"], t.angle_sd,
                                                condition=t.condition, rule="precise")
            if why:
                self.warnings.append(f"final surface: {why}; the closest reachable point is given")
        return final, current

    def unreachable_counts(self, solutions: dict[int, Solution], first: dict[int, int], left: int
                           ) -> dict[tuple[int, ...], int]:
        """Runs of the first round for the unreachable targets (one set per shared point), within ``left``."""
        counts: dict[tuple[int, ...], int] = {}
        for members in _shared_points(solutions, first):
            n = min(first[members[0]], left - sum(counts.values()))
            if n > 0:
                counts[tuple(members)] = n
        return counts

    def allocate(self, model: SurfaceModel, solutions: dict[int, Solution], pending: set[int], n: int
                 ) -> dict[tuple[int, ...], int]:
        """Runs of the next round per point, keyed by the pending targets at that point (with
        ``own_run_first``, the points of targets without a run of their own yet first, one run each)."""
        groups = [tuple(g) for g in _shared_points(solutions, pending)]
        first = []
        if self.seq.own_run_first:
            done = _ok(pd.concat(self.rounds, ignore_index=True)) if self.rounds else pd.DataFrame()
            have = set(done["target_index"].astype(int)) if len(done) else set()
            first = [j for j, g in enumerate(groups) if not set(g) <= have]
        counts: dict[tuple[int, ...], int] = {}
        for j in allocate(model, [solutions[g[0]].coded for g in groups], n, first=first):
            counts[groups[j]] = counts.get(groups[j], 0) + 1
        return counts

    def sequential_round(self, solutions: dict[int, Solution], counts: dict[tuple[int, ...], int], it: int
                         ) -> tuple[pd.DataFrame, dict[str, list[int]]]:
        """Round ``it``'s runs: ``counts[members]`` at the point of the targets ``members`` (under the run_id
        and seeds of the lowest of them), and run_id → the targets using it."""
        specs: list[SimSpec] = []
        users: dict[str, list[int]] = {}
        for members, n in sorted(counts.items()):
            group = _verification_specs(self.case, solutions[members[0]], members[0], it, n)
            specs += group
            users[group[0].run_id] = list(members)
        self.stage(f"round {it}: {len(specs)} run(s) at {len(users)} point(s)", key=f"round {it}")
        res = self._run_round(specs, it, f"round {it}", "the fit uses the rest")
        self.rounds.append(_per_target_rows(res, users, it))
        return res, users

    def judge_sequential(self, it: int, i: int, solutions: dict[int, Solution], current: SurfaceModel) -> dict:
        """Target ``i`` after round ``it``: solved again on the refitted surface (for its angle minus a
        significant local bias), and its row — the new point, and the verification columns over every run
        made at its points so far."""
        t = self.case.targets[i]
        names = self.case.factor_names
        mine = _ok(pd.concat(self.rounds, ignore_index=True)) if self.rounds else pd.DataFrame()
        mine = mine[mine["target_index"] == i] if len(mine) else mine
        y = mine["angle_deg"].to_numpy(float) if len(mine) else np.zeros(0)
        bias, bias_t = 0.0, math.nan
        if i not in self.unreachable:  # (a target without runs yet is solved on the refitted surface too)
            if len(mine):
                test = local_bias(current, current.to_coded(mine[names]),
                                  y - current.predict(mine[names], coded=False), self.seq.bias_alpha,
                                  tests=len(self.case.targets))
                bias, bias_t = test.bias, test.t
            try:
                solutions[i], _ = solve_reachable(current, t.angle_mean - bias, t.angle_sd, condition=t.condition,
                                                  rule="precise", ranges=False)
            except OptimizeError as exc:
                self.warnings.append(f"round {it}, {t.condition}: {exc}; kept the previous point")
        s = solutions[i]
        n = len(y)
        mean = float(y.mean()) if n else math.nan
        sd = float(y.std(ddof=1)) if n > 1 else math.nan
        se = sd / math.sqrt(n) if n > 1 else math.nan
        miss = mean - t.angle_mean
        surface_se = prediction_se(current, s.coded)
        inside = bool(n > 1 and abs(miss) <= max(se, self.tolerance_deg))
        err = 100 * abs(miss) / t.angle_mean
        done = settled(miss, se, n, surface_se, self.seq.precision_deg, self.tolerance_deg)
        return {"iteration": it, "condition": t.condition, "target_deg": t.angle_mean, "target_sd_deg": t.angle_sd,
                **{n_: float(v) for n_, v in zip(s.factor_names, s.actual)},
                "solved_for_deg": t.angle_mean - bias, "bias_t": bias_t, "predicted_deg": s.predicted,
                "pi95_low_deg": s.pi_low, "pi95_high_deg": s.pi_high, "surface_se_deg": surface_se,
                "verify_mean_deg": mean, "verify_sd_deg": sd, "verify_n": n, "verify_se_deg": se,
                "miss_deg": miss, "error_percent": err, "within_noise": inside,
                "meets_goal": bool(done and (self.goal_percent is None or err <= self.goal_percent)),
                "target_reachable": i not in self.unreachable, "moisture": t.moisture,
                "verify_run_id": ";".join(sorted(set(mine["run_id"].astype(str)))) if n else ""}

    def verification_round(self, solutions: dict[int, Solution], pending: set[int], it: int
                           ) -> tuple[pd.DataFrame, dict[int, str]]:
        """Round ``it``'s simulations (targets whose points coincide — often several unreachable targets at
        one corner — share one set), its rows once per target, and each target's verify run_id."""
        specs, users = _verification_round(self.case, solutions, pending, it, self.vreps)
        self.stage(f"verify round {it}: {len(users)} point(s) × {self.vreps} replicates for "
                   f"{len(pending)} target(s)", key=f"verify round {it}")
        res = self._run_round(specs, it, f"verify round {it}", "the verification means use the rest")
        res = _per_target_rows(res, users, it)
        self.rounds.append(res)
        return res, {i: run_id for run_id, members in users.items() for i in members}

    def judge(self, it: int, i: int, s: Solution, res: pd.DataFrame, bias: float, run_id: str) -> dict:
        """Target ``i``'s iterations.csv row of round ``it``: its verification mean, SE and miss, whether it is
        inside the noise (and meets the goal)."""
        t = self.case.targets[i]
        r = _ok(res[res["target_index"] == i])
        n = len(r)
        mean = float(r["angle_deg"].mean()) if n else math.nan
        sd = float(r["angle_deg"].std(ddof=1)) if n > 1 else math.nan
        se = sd / math.sqrt(n) if n > 1 else math.nan
        miss = mean - t.angle_mean
        inside = bool(n > 1 and abs(miss) <= max(se, self.tolerance_deg))
        err = 100 * abs(miss) / t.angle_mean
        return {"iteration": it, "condition": t.condition, "target_deg": t.angle_mean, "target_sd_deg": t.angle_sd,
                **{n_: float(v) for n_, v in zip(s.factor_names, s.actual)},
                "solved_for_deg": t.angle_mean - bias, "predicted_deg": s.predicted,
                "pi95_low_deg": s.pi_low, "pi95_high_deg": s.pi_high,
                "verify_mean_deg": mean, "verify_sd_deg": sd, "verify_n": n, "verify_se_deg": se,
                "miss_deg": miss, "error_percent": err, "within_noise": inside,
                "meets_goal": bool(inside and (self.goal_percent is None or err <= self.goal_percent)),
                "target_reachable": i not in self.unreachable, "moisture": t.moisture, "verify_run_id": run_id}

    def refit(self, model: SurfaceModel) -> SurfaceModel:
        """The design's surface refitted with every verification replicate so far (a shared replicate once)."""
        allv = _ok(pd.concat(self.rounds, ignore_index=True))
        once = allv.drop_duplicates(["iteration", "sim_id"])  # a shared replicate is one observation
        extra = once[[*self.case.factor_names, "angle_deg"]].rename(columns={"angle_deg": model.response})
        return model.refit(extra)

    def resolve(self, current: SurfaceModel, solutions: dict[int, Solution], pending: set[int],
                bias: dict[int, float], it: int) -> None:
        """Each pending target solved again on the refitted surface for ``target − bias``, the bias being the
        mean residual of its verification runs under that surface (what refitting alone cannot absorb)."""
        allv = _ok(pd.concat(self.rounds, ignore_index=True))
        names = self.case.factor_names
        for i in sorted(pending):
            mine = allv[allv["target_index"] == i]
            resid = mine["angle_deg"].to_numpy(float) - current.predict(mine[names], coded=False)
            bias[i] = float(np.mean(resid)) if len(resid) else 0.0
            t = self.case.targets[i]
            try:
                solutions[i] = solve_target(current, t.angle_mean - bias[i], t.angle_sd, condition=t.condition)
            except OptimizeError as exc:
                self.warnings.append(f"round {it + 1}, {t.condition}: {exc}; kept the previous point")
                pending.discard(i)

    def finish(self, model: SurfaceModel, solutions: dict[int, Solution], final: dict[int, dict],
               refit: SurfaceModel, diagnose: bool) -> pd.DataFrame:
        """The final files: model_refit.json, solutions_final.csv, verify.csv (with the case's reference),
        verify_runs.csv, the gap diagnosis and calibration.json. Returns the verify table."""
        out, targets = self.out, self.case.targets
        if refit is not model:
            refit.to_json(out / "model_refit.json")
        write_csv_atomic(solutions_table([solutions[i] for i in sorted(solutions)]), out / "solutions_final.csv")
        verify = with_reference(pd.DataFrame([final[i] for i in sorted(final)]), self.case.reference)
        write_csv_atomic(verify, out / "verify.csv")
        # the replicate rows of each target's final round, for the gap diagnosis (physical vs verification)
        allv = pd.concat(self.rounds, ignore_index=True)
        # (sequential: every run at the target's points; its last round may have none)
        last = [allv[(allv["target_index"] == i)
                     & ((allv["iteration"] == int(final[i]["iteration"])) | (self.seq is not None))]
                .assign(condition=targets[i].condition, target_angle_deg=targets[i].angle_mean)
                for i in sorted(final)]
        write_csv_atomic(pd.concat(last, ignore_index=True), out / "verify_runs.csv")
        if diagnose:
            self.diagnose()
        meta = {"schema_version": SCHEMA_VERSION, "tool_version": __version__, "case": str(self.case.path),
                "case_name": self.case.name, "case_hash": self.case.hash, "replicates": self.reps,
                "verify_replicates": self.vreps, "max_iterations": self.max_iterations,
                "strategy": "classic" if self.seq is None else "sequential",
                "sequential": None if self.seq is None else {**self.seq.to_dict(), "budget_runs": self.budget},
                "simulations": self.simulations(),
                "goal_percent": self.goal_percent, "summary": self.summary(verify), "warnings": self.warnings}
        write_json_atomic(meta, out / "calibration.json")
        return verify

    def simulations(self) -> int:
        """Simulations this calibration is made of: the design's and every verification run (shared once)."""
        design = len(pd.read_csv(self.out / "results.csv"))
        if not self.rounds:
            return design
        allv = pd.concat(self.rounds, ignore_index=True)
        return design + len(allv.drop_duplicates(["iteration", "sim_id"]))

    def diagnose(self) -> None:
        """The remaining gap's budget (no simulations) into ``diagnosis/``; a failure is a warning."""
        self.stage("diagnose the remaining gap")
        try:
            from .diagnosis.diagnose import diagnose as run_diagnosis

            run_diagnosis(self.case, self.out / "diagnosis", model=self.out / "model.json",
                          verification=self.out / "verify_runs.csv")
        except Exception as exc:  # the diagnosis must never lose a finished calibration
            self.warnings.append(f"gap diagnosis not written: {exc}")

    def summary(self, verify: pd.DataFrame) -> list[str]:
        """One line per target: its verification against the target (and the reference's error)."""
        ref = self.case.reference
        lines = []
        for r in verify.itertuples():
            other = getattr(r, f"{ref.label}_error_percent", math.nan) if ref is not None else math.nan
            rtxt = f" ({ref.label}: {other:.2f} %)" if isinstance(other, float) and math.isfinite(other) else ""
            lines.append(f"{r.condition}: target {r.target_deg:.2f}°, verification {r.verify_mean_deg:.2f} ± "
                         f"{r.verify_sd_deg:.2f}° (n={r.verify_n}), error {r.error_percent:.2f} %{rtxt}, "
                         f"{'inside' if r.within_noise else 'outside'} the replicate standard error after "
                         f"{int(r.iteration)} round(s)"
                         + ("" if self.goal_percent is None else
                            f", {'meets' if r.meets_goal else 'misses'} the {self.goal_percent:g} % goal")
                         + ("" if r.target_reachable else " — TARGET NOT REACHABLE by the surface inside the bounds; "
                            "this is the closest reachable point"))
        return lines
