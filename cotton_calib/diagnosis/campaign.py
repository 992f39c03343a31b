"""The simulations of the diagnosis' steps 2–3: signatures, the blind base calibration, re-verifications.

:class:`SimulationBudget` spends ``--budget`` through :mod:`cotton_calib.sim.runner` (resumable, on any
executor) and measures every heap through the photo path; :func:`attribute_case` plans the signature runs
(:func:`_plan_signatures`), calibrates and verifies the base model when no verification is given,
attributes the gap (:mod:`cotton_calib.diagnosis.attribution`), reports what its test could detect
(:mod:`cotton_calib.diagnosis.power`) and re-verifies the candidates
(:mod:`cotton_calib.diagnosis.reverify`).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from ..doe.design import actual_to_coded, coded_columns, point_actual, point_coded, search_box
from ..errors import InputError
from ..files import write_csv_atomic, write_json_atomic
from .attribution import (DESIGN_RUN, Attribution, LocalSurrogate, Prior, Scoring, attribute, bootstrap_attribution,
                          gaps_table, local_linear_surrogate, recalibrated_point, replicate_noise, scales_for,
                          verdict)
from .observations import (OBSERVABLES, TARGET_OBSERVABLE, Verification, _read_csv, conditions_moisture,
                           summarize_replicates, timed_row)
from .power import (detectable_magnitudes, sided_signatures, signature_spans, step_rounds,
                            verification_size)
from .reverify import Reverification, reverify, verified_points


def _coded(case, factors: dict) -> dict:
    return dict(zip(coded_columns(case.factors), map(float, point_coded(case.factors, factors))))


def sim_azimuths(case) -> tuple[float, ...]:
    """The side views every simulated heap is photographed from: ``[measurement] azimuths`` spread over
    180° (a view and its opposite show the same silhouette, mirrored). A simulated heap costs a minute or
    more, a view about a second, so the simulation side takes all of them: more views cut the between-run
    scatter of the angles, most of the side and toe angles (docs/benchmark-log.md). The physical side keeps
    the photos it has."""
    n = int(case.measurement.azimuths)
    return tuple(180.0 * k / n for k in range(n))


class SimulationBudget:
    """Counts simulations against ``--budget``; every spend goes through :meth:`run` (runner.run_specs,
    so finished runs are re-used on a re-run: resumable), measured through the photo path from
    ``azimuths`` (default :func:`sim_azimuths`). With a ``progress`` callback each stage also shows the
    runner's progress bar with ETA.

    Each job keeps the seeds it was first given in this folder (``seeds.json``, :meth:`seed_index`): a
    re-run keeps the finished runs whose inputs did not change, whatever now runs before them — a larger
    ``--budget`` (a larger verification), or a pass moved in front."""

    SEEDS = "seeds.json"

    def __init__(self, case, out_dir: Path, budget: int, executor=None, seed: int = 1, progress=None,
                 camera: dict | None = None, azimuths: tuple[float, ...] | None = None, simulator=None):
        from ..sim.simulator import LiggghtsSimulator

        self.case, self.out_dir, self.budget = case, Path(out_dir), int(budget)
        self.used = 0
        self.executor, self.seed, self.progress = executor, seed, progress
        self.simulator = LiggghtsSimulator() if simulator is None else simulator
        self.camera, self.azimuths = camera, sim_azimuths(case) if azimuths is None else tuple(azimuths)
        self._seeds: dict | None = None
        self.rows: list[dict] = []

    def seed_index(self, name: str) -> int:
        """The seed index (:func:`~cotton_calib.sim.runner.campaign_seed`) of job ``name``: the one it was given
        when first run in this folder, else the next one unused there, so no two jobs share a seed. The
        first run of a folder numbers its jobs in order, as the seeds were before they were recorded
        (folders from then keep their runs while the order is the same)."""
        if self._seeds is None:
            try:
                self._seeds = json.loads((self.out_dir / self.SEEDS).read_text())
            except (OSError, ValueError):
                self._seeds = {}
        mine = self._seeds.setdefault(str(self.seed), {})
        if name not in mine:
            mine[name] = max(mine.values(), default=-1) + 1
        return int(mine[name])

    @property
    def left(self) -> int:
        return self.budget - self.used

    def run(self, jobs: list[dict], stage: str) -> pd.DataFrame:
        """``jobs``: dicts with ``name, factors (actual), overrides, effect, magnitude, condition``.
        Runs as many as the budget allows; returns one row per ok simulation with the photo observables."""
        from ..sim.runner import SimSpec, campaign_seed, run_specs

        jobs = jobs[: max(self.left, 0)]
        if not jobs:
            return pd.DataFrame()
        specs = []
        for j in jobs:
            k = self.seed_index(j["name"])
            specs.append(SimSpec(sim_id=j["name"], run_id=j["name"].rsplit("-", 1)[0], factors=j["factors"],
                                 coded={n[: -len("_coded")]: v for n, v in _coded(self.case, j["factors"]).items()},
                                 seed=campaign_seed(self.seed, k), retry_seed=campaign_seed(self.seed, k, 1),
                                 overrides=j.get("overrides", {})))
        if self.progress:
            self.progress(f"diagnose: {stage}: {len(specs)} simulations ({self.used + len(specs)}/{self.budget})")
        self.out_dir.mkdir(parents=True, exist_ok=True)
        write_json_atomic(self._seeds, self.out_dir / self.SEEDS)  # before the runs: a crash keeps them
        # a bar with ETA per stage where the caller follows progress (the CLI): a stage can take an hour
        res = run_specs(self.case, specs, self.out_dir, executor=self.executor, progress=self.progress is not None,
                        results_name=f"results_{stage}.csv", simulator=self.simulator)
        self.used += len(specs)
        rows = []
        for j, (_, r) in zip(jobs, res.set_index("sim_id").loc[[s.sim_id for s in specs]].reset_index().iterrows()):
            if r["status"] != "ok":
                continue
            try:
                obs = self.simulator.photograph(self.out_dir / "runs" / r["sim_id"], self.camera, self.azimuths)
            except Exception as exc:  # unmeasurable heap: a recorded miss, not a crash
                if self.progress:
                    self.progress(f"diagnose: {r['sim_id']}: photo not measurable ({exc})".splitlines()[0])
                continue
            row = {"sim_id": r["sim_id"], "stage": stage, "effect": j.get("effect", "base"),
                   "magnitude": float(j.get("magnitude", 0.0)), "condition": j.get("condition", ""),
                   **j["factors"], **_coded(self.case, j["factors"]), **obs,
                   **timed_row(r)}
            rows.append(row)
        self.rows.extend(rows)
        return pd.DataFrame(rows)


def design_measurement(case, azimuths: tuple[float, ...] | None = None, camera: dict | None = None) -> str:
    """What a design run's photo observables depend on besides its simulation (``measured_with`` of
    :func:`design_rows`' table): the case's ``[measurement]``, the views and the camera."""
    az = sim_azimuths(case) if azimuths is None else tuple(azimuths)
    return f"{case.measurement_hash}|{','.join(f'{a:g}' for a in az)}|{json.dumps(camera, sort_keys=True)}"


def design_rows(case, campaign: str | Path, cache: Path | None = None, camera: dict | None = None,
                azimuths: tuple[float, ...] | None = None, progress=None, simulator=None) -> pd.DataFrame:
    """The calibration campaign's runs (``cotton-calib run``'s output folder: ``results.csv`` and ``runs/``)
    as signature rows of the base model (``effect`` :data:`~cotton_calib.diagnosis.attribution.DESIGN_RUN`): each
    completed run's heap measured again through the photo path the signature runs use, so that
    :func:`~cotton_calib.diagnosis.attribution.local_linear_surrogate` can pool them (its Jacobian then rests on the
    CCD's 20 runs as well as on the few factor steps). Refused when a run was made with another model
    than ``case`` (another simulation hash). Measured rows are kept in ``cache`` (a CSV) and re-used while
    the measurement is the same: a view costs about a second, 8 views × 20 runs a few minutes. ``campaign``
    may also be such a kept table (it carries the model and measurement it was made with, and is refused
    for another). ``simulator``: the one that made the campaign's heaps (default LIGGGHTS)."""
    from ..sim.simulator import LiggghtsSimulator

    simulator = LiggghtsSimulator() if simulator is None else simulator

    campaign = Path(campaign)
    results = campaign / "results.csv" if campaign.is_dir() else campaign
    campaign = results.parent
    if not results.is_file():
        raise InputError(f"{results}: missing; allowed: the output folder of `cotton-calib run` "
                         "(results.csv, runs/) or a design_runs.csv of an earlier diagnosis")
    table = _read_csv(results)
    az = sim_azimuths(case) if azimuths is None else tuple(azimuths)
    made_with = design_measurement(case, az, camera)
    if "measured_with" in table.columns:  # a table this function wrote: re-used as it is when still valid
        for col, want in (("simulation_hash", case.simulation_hash), ("measured_with", made_with)):
            bad = sorted(set(table.get(col, pd.Series(["missing"])).astype(str)) - {want})
            if bad:
                raise InputError(f"{results}: {col} = {bad[0]}; allowed: {want} (measured for this case's "
                                 "model and [measurement]: give the campaign folder to measure it again)")
        return table.drop(columns=["measured_with", "simulation_hash"]).assign(condition="")
    for col in ("sim_id", "status", *case.factor_names):
        if col not in table.columns:
            raise InputError(f"{results}: column {col} missing; allowed: a results.csv of `cotton-calib run`")
    kept, old = {}, None
    if cache is not None and Path(cache).is_file():
        old = _read_csv(Path(cache))
        if "measured_with" in old.columns:
            kept = {r["sim_id"]: r for r in old.to_dict("records") if r["measured_with"] == made_with}
    rows, written = [], None  # written: how many rows the cache holds from this call
    ok = table[table["status"].astype(str) == "ok"]
    for i, r in enumerate(ok.to_dict("records")):
        sid = str(r["sim_id"])
        run_dir = campaign / "runs" / sid
        status_path = run_dir / "status.json"
        try:
            made = json.loads(status_path.read_text()).get("simulation_hash")
        except (OSError, ValueError):
            raise InputError(f"{status_path}: missing or unreadable; allowed: the run folders of {results}")
        if made != case.simulation_hash:
            raise InputError(f"{status_path}: simulation_hash = {made}; allowed: {case.simulation_hash} (the "
                             f"runs of {case.path}'s model: another model's runs cannot give its Jacobian)")
        if sid in kept:
            rows.append(kept[sid])
            continue
        if progress:
            progress(f"diagnose: design run {sid}: measured through the photo path ({i + 1}/{len(ok)})")
        try:
            obs = simulator.photograph(run_dir, camera, az)
        except Exception as exc:  # an unmeasurable heap is left out, as in SimulationBudget.run
            if progress:
                progress(f"diagnose: design run {sid}: photo not measurable ({exc})".splitlines()[0])
            continue
        factors = {n: float(r[n]) for n in case.factor_names}
        rows.append({"sim_id": sid, "stage": "design", "effect": DESIGN_RUN, "magnitude": 0.0, "condition": "",
                     **factors, **_coded(case, factors), **obs, **timed_row(r), "measured_with": made_with,
                     "simulation_hash": case.simulation_hash})
        if cache is not None:  # after every run: an interrupted measurement keeps what it measured
            write_csv_atomic(pd.DataFrame(rows), Path(cache))
            written = len(rows)
    if not rows:
        raise InputError(f"{results}: status = no completed run measurable; allowed: at least one ok run")
    out = pd.DataFrame(rows).assign(condition="")  # a design run belongs to no condition ("" read back: NaN)
    unchanged = written == len(rows) or (written is None and old is not None and len(old) == len(rows))
    if cache is not None and not unchanged:  # kept rows after the last write, or stale rows to drop
        write_csv_atomic(out, Path(cache))
    return out.drop(columns=["measured_with", "simulation_hash"])


def _plan_signatures(case, x0: np.ndarray, effects, step: float, reps_base: int, tag: str,
                     reps_effect: int = 1, reps_step: int = 1) -> list[dict]:
    """Phase-1 jobs: base replicates, one + step per factor, each effect at its largest magnitude (and,
    with ``reps_effect`` > 1, further runs cycling through its other magnitudes), then central differences:
    ``reps_step`` − steps per factor and ``reps_step`` − 1 further + steps.

    The Jacobian J sets the blind calibration, the re-calibration term of Σ and the signatures at constant
    target, so it must not be noise: ± steps (``reps_step`` each) have 1/(2·reps_step) of the variance of one
    + step against the base mean, and the intercept absorbs the curvature. The central-difference jobs come
    last so that the seeds of the earlier jobs (their position in the list) do not change.
    """
    from .effects import section_overrides

    jobs = [{"name": f"{tag}base-{i + 1}", "factors": point_actual(case.factors, x0)} for i in range(reps_base)]
    for i, f in enumerate(case.factors):
        x = x0.copy()
        x[i] += step
        jobs.append({"name": f"{tag}step-{f.name}-1", "factors": point_actual(case.factors, x)})
    for rep in range(reps_effect):
        for e in effects:
            order = sorted(range(len(e.magnitudes)), key=lambda i: -abs(e.magnitudes[i]))
            mi = order[rep % len(order)]
            m = e.magnitudes[mi]
            jobs.append({"name": f"{tag}{e.name}-m{mi}-{rep + 1}", "factors": point_actual(case.factors, x0),
                         "effect": e.name, "magnitude": e.value(m),
                         "overrides": section_overrides(case, e.apply(case, m))})
    return jobs + _step_jobs(case, x0, step, tag, range(reps_step))


def _step_jobs(case, x0: np.ndarray, step: float, tag: str, rounds) -> list[dict]:
    """Central-difference jobs of the given ``rounds`` (0-based): per round and factor a − and a + step (the
    first round's + step is :func:`_plan_signatures`' one-sided step, planned before the effects)."""
    jobs = []
    for rep in rounds:
        for i, f in enumerate(case.factors):
            for sign, label in ((-1.0, "stepm"), (1.0, "step")):
                if sign > 0 and rep == 0:
                    continue
                x = x0.copy()
                x[i] += sign * step
                jobs.append({"name": f"{tag}{label}-{f.name}-{rep + 1}", "factors": point_actual(case.factors, x)})
    return jobs


def _more_replicates(case, x0, effects, names: list[str], count: int, tag: str, done: dict) -> list[dict]:
    """Phase-2 jobs: extra replicates (alternating magnitudes) of the discriminating effects ``names``."""
    from .effects import section_overrides

    jobs = []
    by = {e.name: e for e in effects}
    i = 0
    while len(jobs) < count and names:
        name = names[i % len(names)]
        e = by[name]
        done[name] = done.get(name, 1) + 1
        mi = (done[name] - 1) % len(e.magnitudes)
        m = e.magnitudes[mi]
        jobs.append({"name": f"{tag}{name}-m{mi}-{done[name]}", "factors": point_actual(case.factors, x0),
                     "effect": name, "magnitude": e.value(m),
                     "overrides": section_overrides(case, e.apply(case, m))})
        i += 1
    return jobs


def unreached_target(sur: LocalSurrogate, x0: np.ndarray, x: np.ndarray, target: float, factor_cols,
                     box: float, tol: float = 0.25) -> dict | None:
    """Where the blind calibration's point ``x`` (coded, inside ``box``) leaves the target angle more than
    ``tol`` (or a tenth of the step asked) from the local-linear prediction: ``{"target_deg",
    "predicted_deg", "coded", "at_bound"}`` (the factors at — within 5 % of — a bound of the searched
    region), else None."""
    jt = sur.J.loc[TARGET_OBSERVABLE, list(factor_cols)].to_numpy(float)
    base = float(sur.base[TARGET_OBSERVABLE])
    pred = base + float(jt @ (np.asarray(x, float) - x0))
    if abs(pred - target) <= max(tol, 0.1 * abs(target - base)):
        return None
    names = [c[:-len("_coded")] if c.endswith("_coded") else c for c in factor_cols]
    return {"target_deg": target, "predicted_deg": pred, "coded": [float(v) for v in x], "by": "the local-linear",
            "at_bound": _at_bound(names, x, -box, box)}


def _at_bound(names, x, lo, hi) -> list[str]:
    """The factors of coded point ``x`` at, or within 5 % of the half-range of, a bound ``lo``/``hi``."""
    return [n for n, v, a, b in zip(names, x, np.broadcast_to(lo, len(names)), np.broadcast_to(hi, len(names)))
            if min(v - a, b - v) <= 0.05 * (b - a) / 2]


def surface_points(case, surface, physical: pd.DataFrame, conds) -> tuple[dict, dict]:
    """Each condition's verification point, coded as the case codes its factors, where ``calibrate`` would
    choose it on ``surface`` (a :class:`~cotton_calib.doe.surface.SurfaceModel`, or the diagnosis' wrapper of
    one): :func:`~cotton_calib.doe.optimize.solve_reachable` for the physical angle — on the level set nearest
    the design centre, inside the design's low/high, the closest reachable angle where the target is beyond
    the surface's range. Second item: those unreached (as :func:`unreached_target`, by the surface)."""
    from ..doe.optimize import solve_reachable

    model = getattr(surface, "model", surface)
    model.require_factors(case.factor_names, "surface")
    names = [f.name for f in model.factors]
    ang = physical[physical["observable"] == TARGET_OBSERVABLE].set_index("condition")
    points, short = {}, {}
    for c in conds:
        if c not in ang.index:
            continue
        sd = float(ang.loc[c, "sd"]) if "sd" in ang.columns and np.isfinite(ang.loc[c, "sd"]) else 0.0
        sol, why = solve_reachable(model, float(ang.loc[c, "mean"]), sd, condition=str(c))
        actual = dict(zip(names, (float(v) for v in sol.actual)))
        points[c] = point_coded(case.factors, actual)
        if why:
            lo, hi = sol.bounds[:, 0], sol.bounds[:, 1]
            short[c] = {"target_deg": float(sol.target), "predicted_deg": float(sol.predicted),
                        "coded": points[c].tolist(), "by": "the response surface's",
                        "at_bound": _at_bound(names, sol.coded, lo, hi)}
    return points, short


@dataclass(frozen=True)
class DiagnosisSettings:
    """How the diagnosis' steps 2–3 spend simulations.

    ``budget``: simulations at most; ``seed``: the campaign seed of their runs; ``effects``: the candidates
    (default the catalogue, :data:`~cotton_calib.diagnosis.effects.CATALOGUE`); ``step``: the factor step of
    the signatures (coded); ``reps_base``: base replicates of the signatures; ``reps_verify``: simulations per
    condition of each verification and re-verification; ``n_boot``: bootstrap draws of the attribution;
    ``reps_step``: rounds of ± factor steps planned at first; ``max_contenders``: candidates re-verified at
    most; ``second_pass``: an unconfirmed best candidate re-verified once more, re-calibrated on what the first
    re-verification measured; ``miss_step``: every re-verification's base point also stepped by the
    verification's measured angle miss, and judged against the base model stepped the same way;
    ``max_cost``: no candidate re-verified whose runs would each cost more than this many base runs;
    ``verify_max``: a verification made here topped up to as many runs per condition as buy the structural
    test power (decided on the SEs alone); ``cross_fit``: the first re-verification's magnitudes cross-fitted
    (:class:`~cotton_calib.diagnosis.attribution.Scoring`); ``n_draw``: draws of the power computations and
    of the structural test's calibrated null (None: their own defaults, 1000–4000; fewer for quick checks,
    at the cost of rougher p-values and powers)."""

    budget: int = 0
    seed: int = 1
    effects: tuple = ()
    step: float = 0.8
    reps_base: int = 2
    reps_verify: int = 2
    n_boot: int = 100
    reps_step: int = 1
    max_contenders: int = 2
    second_pass: bool = True
    miss_step: bool = True
    max_cost: float = 4.0
    verify_max: int = 0
    cross_fit: bool = False
    n_draw: int | None = None

    def draws(self, default: int) -> dict:
        """``n_draw`` as the keyword of a power computation whose own default is ``default``."""
        return {"n_draw": default if self.n_draw is None else int(self.n_draw)}

    def candidates(self, case=None) -> list:
        """The candidate effects (those that apply to ``case`` where one is given)."""
        from .effects import CATALOGUE

        pool = list(self.effects or CATALOGUE.values())
        return [e for e in pool if case is None or e.applies(case)]

    def reserve(self, n_conds: int, reps_verify: int | None = None) -> int:
        """Simulations kept for step 3 (:func:`_reserve`) at ``reps_verify`` runs per condition."""
        return _reserve(n_conds, self.reps_verify if reps_verify is None else reps_verify, self.second_pass,
                        self.miss_step)


def attribute_case(case, physical: pd.DataFrame, verification: Verification | None, surface, out_dir: Path,
                   settings: DiagnosisSettings = DiagnosisSettings(), *, signatures=None,
                   design_runs: pd.DataFrame | None = None, significant_gap: bool | None = None,
                   simulator=None, executor=None, progress=None) -> dict:
    """Steps 2–3 with simulations: signatures → attribution → verdict → (budget left) shrinkage runs.

    ``settings`` (:class:`DiagnosisSettings`) say how many simulations and how they are spent; they are made
    by ``simulator`` (default LIGGGHTS) on ``executor``, resumably in ``out_dir/signature_runs``
    (:class:`SimulationBudget`). ``signatures``: a signature table of an earlier diagnosis, used instead of
    simulating signatures (and nothing else is then spent on them); ``design_runs`` (:func:`design_rows`: the
    calibration campaign's runs through the photo path) are pooled into every signature fit, in place of any
    design rows that table holds.

    Without verification simulations (e.g. synthetic data on the tiny case) the base model is calibrated
    here and verified with ``reps_verify`` runs per condition: on ``surface`` (the angle's response surface,
    e.g. ``model.json``) where one is given, as ``calibrate`` chooses its points (:func:`surface_points`), else
    with the local linear surrogate (the nearest point inside the search box that the signature centre's J
    takes to each physical angle); with ``verify_max`` > ``reps_verify`` that verification is topped up to the
    size :func:`~cotton_calib.diagnosis.power.verification_size` finds worth running (at most ``verify_max``
    per condition, budget allowing): decided on the SEs alone, before the gaps are tested; the
    re-verifications then run as many per condition. Budget left after step 3's reserve goes first to more
    rounds of the factor steps, as many as :func:`~cotton_calib.diagnosis.power.step_rounds` finds worth
    running (at most 3 × ``reps_step`` more; the Jacobian's SEs, not the gaps, decide), then to replicates of
    the top-ranked effects. Step 3 is :func:`~cotton_calib.diagnosis.reverify.reverify`: with ``miss_step``
    every re-verification's base point is also stepped by the verification's measured angle miss and judged
    against the base model stepped the same way (a target the verification did not meet is then aimed at);
    with ``second_pass`` and budget left a best candidate its re-verification did not confirm is re-verified
    once more at the magnitude :func:`~cotton_calib.diagnosis.shrinkage.second_pass_plan` derives from that
    measurement; a candidate whose runs would each cost more than ``max_cost`` base runs is not re-verified;
    with ``cross_fit`` the first re-verification's magnitude at each condition is fitted on the other
    conditions and half of its own cells, and each condition is judged without those cells (the ranking is
    the same either way).
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    sim = SimulationBudget(case, out_dir / "signature_runs", settings.budget, executor, settings.seed, progress,
                           simulator=simulator)
    st = _Step2(case, physical, settings, sim, out_dir, signatures is not None)
    if verification is not None and len(verification.points):
        st.x0 = actual_to_coded(verification.points, case.factors).to_numpy(float).mean(axis=0)
    make_verification = verification is None or verification.sims.empty
    runs = st.signature_runs(signatures, design_runs, make_verification)
    if runs.empty or (runs["effect"] == "base").sum() < 2:
        return {"verdict": "not enough signature simulations (raise --budget)", "kind": "insufficient",
                "simulations": sim.used}
    observables = [o for o in OBSERVABLES if o in runs.columns and runs[o].notna().sum() > len(st.factor_cols) + 1]
    out: dict[str, Any] = {}
    if make_verification:
        verification = st.blind_verification(surface, runs, observables, out)
        if verification is None:
            return {"verdict": "no verification simulation succeeded (raise --budget)", "kind": "insufficient",
                    "simulations": sim.used}
    inp = prediction_inputs(case, physical, verification, runs, st.effects, observables)
    gaps, prior = inp["gaps"], st.prior(inp)
    measured = sorted(set(gaps["observable"]))
    out = {"observables": observables, "measured": measured, "gaps": gaps,
           "signature_centre_coded": st.x0.tolist(), "verification": verification, "cross_fit": settings.cross_fit,
           "held_out": "cells", **out}  # each held-out condition's cells scored one at a time
    if not [o for o in measured if o != TARGET_OBSERVABLE]:
        held = unreachable_targets(case, surface, physical, st.conds, out)
        if not held:
            return {**out, **_angle_only(runs, st.factor_cols, observables, st.effects)}
        out["held_by_bounds"] = held  # the angle alone, where no re-calibration can reach the target
    try:
        runs, sur, res = st.spend_rest(runs, observables, gaps, prior, out)
    except InputError as exc:
        return {**out, "verdict": f"attribution impossible: {exc}", "kind": "insufficient", "simulations": sim.used}
    write_csv_atomic(runs, out_dir / "signature_runs.csv")
    boot = bootstrap_attribution(gaps, runs, st.factor_cols, observables, n_boot=settings.n_boot, seed=settings.seed,
                                 prior=prior, scoring=st.scoring)
    v = verdict(res, boot, sur, measured, significant_gap=significant_gap)
    out.update(v)
    # what the test could have found at all: beside a "no gap" verdict it tells "nothing there" from "too
    # few heaps to see it"
    sided, steps = sided_signatures(runs, st.factor_cols, observables)
    out["detectable"] = detectable_magnitudes(gaps, sur, prior, step_range=steps, sided=sided,
                                              **settings.draws(2000))
    out["cells"] = res.cells
    out["signatures"] = _signature_summary(sur, list(res.effects))
    out["predicted_shrinkage"] = _shrinkage_table(res, v)
    # step 3: re-calibrate with the top effect (and the close contenders), re-run the verification, and let
    # the measurement settle the verdict (cotton_calib.diagnosis.reverify)
    if v.get("kind") in ("identified", "not_identifiable", "unexplained"):
        rv = Reverification(case, sim, sur, res, verification, physical, st.conds, dict(prior.scales),
                            st.factor_cols, st.effects, st.reps_verify,
                            # the replicate noise of every signature run, phase 2's replicates included
                            replicate_noise(runs, observables), dict(prior.points or {}),
                            settings.max_cost, signature_spans(runs), judge_angle=bool(out.get("held_by_bounds")))
        out.update(reverify(rv, v, dict(prior.bounds), measured, settings.max_contenders, settings.second_pass,
                            settings.miss_step))
    out["simulations"] = sim.used
    return out


class _Step2:
    """Step 2's campaign for one case: the signature runs, a verification made here, the rest of the budget
    spent where it buys the test power, and the attribution on the runs so far."""

    def __init__(self, case, physical: pd.DataFrame, settings: DiagnosisSettings, sim: SimulationBudget,
                 out_dir: Path, given_signatures: bool):
        self.case, self.physical, self.settings, self.sim, self.out_dir = case, physical, settings, sim, out_dir
        self.given = given_signatures
        self.effects = settings.candidates(case)
        self.factor_cols = coded_columns(case.factors)
        self.conds = list(dict.fromkeys(physical["condition"]))
        self.x0 = np.zeros(len(case.factors))
        self.box = search_box(case)
        self.reps_verify = settings.reps_verify
        self.scoring = Scoring(cross_fit=settings.cross_fit, n_null=settings.draws(4000)["n_draw"])

    def prior(self, inp: dict) -> Prior:
        return Prior(inp["scales"], inp["bounds"], inp["points"], self.box)

    def signature_runs(self, signatures, design_runs: pd.DataFrame | None, make_verification: bool) -> pd.DataFrame:
        """The signature runs: a given table, or those simulated here (the budget checked first); the
        calibration campaign's design runs in place of any design rows among them."""
        s = self.settings
        if signatures is not None:
            runs = _read_csv(Path(signatures))
            # a kept table's runs of effects that are not candidates here (--effects) stay out of the fit
            keep = {"base", DESIGN_RUN, *(e.name for e in self.effects)}
            runs = runs[runs["effect"].astype(str).isin(keep)].reset_index(drop=True)
        else:
            plan = _plan_signatures(self.case, self.x0, self.effects, s.step, s.reps_base, "S", reps_step=s.reps_step)
            check_budget(s.budget, len(plan), len(self.conds) * s.reps_verify if make_verification else 0,
                         s.reserve(len(self.conds)))
            runs = self.sim.run(plan, "signatures")
        if design_runs is not None and not design_runs.empty and not runs.empty:
            runs = pd.concat([runs[runs["effect"].astype(str) != DESIGN_RUN], design_runs], ignore_index=True)
        return runs

    def blind_points(self, surface, sur0: LocalSurrogate) -> tuple[dict, dict]:
        """Each condition's point of the blind base calibration, and the conditions whose target it cannot
        reach: on ``surface`` as ``calibrate`` would choose them, else the local linear surrogate's."""
        if surface is not None:  # the points calibrate would verify
            points, short = surface_points(self.case, surface, self.physical, self.conds)
            return {c: points.get(c, self.x0) for c in self.conds}, short  # a condition without an angle: not stepped
        ang = self.physical[self.physical["observable"] == TARGET_OBSERVABLE].set_index("condition")["mean"]
        points, short = {}, {}
        for c in self.conds:
            target = float(ang.get(c, sur0.base[TARGET_OBSERVABLE]))
            points[c] = recalibrated_point(sur0, self.x0, target - float(sur0.base[TARGET_OBSERVABLE]),
                                           self.factor_cols, box=self.box)
            miss = unreached_target(sur0, self.x0, points[c], target, self.factor_cols, self.box)
            if miss:
                short[c] = miss
        return points, short

    def blind_verification(self, surface, runs: pd.DataFrame, observables: list[str], out: dict
                           ) -> Verification | None:
        """The base model calibrated and verified here (verify.csv), topped up where more runs buy the test
        power; what it did goes to ``out``. None when no verification run succeeded."""
        case, sim, s, n = self.case, self.sim, self.settings, len(self.conds)
        sur0 = local_linear_surrogate(runs, self.factor_cols, observables)
        points, short = self.blind_points(surface, sur0)
        # how the blind calibration chose its points, and where it could not reach the target
        out.update(blind_calibration="surface" if surface is not None else "local_linear", unreached_targets=short)

        def jobs(reps):
            return [{"name": f"V{ci + 1:02d}-{r + 1}", "factors": point_actual(case.factors, points[c]), "condition": c}
                    for ci, c in enumerate(self.conds) for r in reps]

        vrows = sim.run(jobs(range(s.reps_verify)), "verification")
        if vrows.empty:
            return None
        vpoints = pd.DataFrame([{"condition": c, **point_actual(case.factors, x)} for c, x in points.items()])
        verification = Verification(vpoints, summarize_replicates(vrows, ("condition",), observables))
        if s.verify_max > s.reps_verify:  # more verification runs where they buy the test power heaps cannot
            # the re-verifications then run as many per condition, so step 3 compares at the same precision:
            # the budget must hold m − reps_verify more verification runs and step 3's reserve at m
            afford = (sim.left + n * s.reps_verify) // (n + s.reserve(n, 1))
            size = _verification_size(case, self.physical, verification, runs, self.effects, observables, sur0,
                                      min(s.verify_max, max(afford, s.reps_verify)), s.verify_max, s.draws(1000))
            more = jobs(range(s.reps_verify, size["sims"]))
            if more:
                vrows = pd.concat([vrows, sim.run(more, "verification2")], ignore_index=True)
                verification = Verification(vpoints, summarize_replicates(vrows, ("condition",), observables))
                self.reps_verify = size["sims"]
            out["verification_size"] = size
        write_csv_atomic(vrows, self.out_dir / "verify.csv")
        return verification

    def attribute(self, runs: pd.DataFrame, observables, gaps, prior: Prior):
        sur = local_linear_surrogate(runs, self.factor_cols, observables)
        return sur, attribute(gaps, sur, prior, self.scoring)

    def spend_rest(self, runs: pd.DataFrame, observables, gaps, prior: Prior, out: dict):
        """The attribution, after the budget left beside step 3's reserve (one re-verification, one for the
        base model stepped by the measured miss, two more verifications' worth for a second pass — the
        measurement decides more than further signature replicates do — and per pass one condition re-run
        backtracked, where the solver failed) is spent on factor steps where J limits the test, then on the
        effects that matter for the ranking. Returns the runs, the surrogate and the attribution."""
        case, sim, s = self.case, self.sim, self.settings
        sur, res = self.attribute(runs, observables, gaps, prior)
        extra = sim.left - s.reserve(len(self.conds), self.reps_verify)
        per_round, r0 = 2 * len(case.factors), max(s.reps_step, 1)  # a round: a − and a + step per factor
        if not self.given and extra >= per_round:  # decided on the SEs alone
            sided, steps = sided_signatures(runs, self.factor_cols, observables)
            size = step_rounds(gaps, sur, r0, min(extra // per_round, 3 * s.reps_step), prior, steps, sided=sided,
                               **s.draws(1000))
            out["step_rounds"] = size
            if size["more"]:
                more = sim.run(_step_jobs(case, self.x0, s.step, "S", range(r0, r0 + size["more"])),
                               "signatures_steps")
                if not more.empty:
                    runs = pd.concat([runs, more], ignore_index=True)
                    sur, res = self.attribute(runs, observables, gaps, prior)
            extra = sim.left - s.reserve(len(self.conds), self.reps_verify)
        if not self.given and extra > 0:
            more = sim.run(_more_replicates(case, self.x0, self.effects, res.ranking[:3], extra, "S", {}),
                           "signatures2")
            if not more.empty:
                runs = pd.concat([runs, more], ignore_index=True)
                sur, res = self.attribute(runs, observables, gaps, prior)
        return runs, sur, res


def unreachable_targets(case, surface, physical: pd.DataFrame, conds, out: dict) -> list[str]:
    """Conditions whose target angle the calibration could not reach inside its bounds: those the blind
    calibration named, else those beyond the response surface's range. There the angle alone tells candidates
    apart (a re-calibration cannot go past the bounds, so only an effect that moves the angle beyond them
    closes the gap); elsewhere any effect's angle change is re-calibrated away."""
    if out.get("unreached_targets"):
        return sorted(out["unreached_targets"])
    if surface is None:
        return []
    return sorted(surface_points(case, surface, physical, conds)[1])


def _angle_only(runs: pd.DataFrame, factor_cols, observables, effects) -> dict:
    """The verdict when the angle is the only measured observable: it cannot tell the candidates apart once
    the base is re-calibrated; what else to measure."""
    sur = local_linear_surrogate(runs, factor_cols, observables)
    R, _ = sur.recalibrated()
    spread = (R.std(axis=1) / sur.noise.reindex(R.index).clip(lower=1e-12)).drop(TARGET_OBSERVABLE, errors="ignore")
    x = str(spread.idxmax()) if not spread.empty else "height_m"
    return {"kind": "not_identifiable", "measure": x,
            "verdict": ("not identifiable with these observables — the angle alone cannot tell the candidates apart "
                        f"once the base is re-calibrated; also measure {x} (and the heap profile) to separate them"),
            "signatures": _signature_summary(sur, [e.name for e in effects if e.name in sur.S.columns])}


def check_budget(budget: int, signatures: int, verification: int, reserve: int) -> None:
    """A ``--budget`` too small for the signature runs (every candidate once, the factor steps) and the
    verification is refused up front, with the sizes: spent in plan order it would drop the last candidates
    and leave no verification. Step 3's reserve is named as what would also re-verify."""
    need = signatures + verification
    if budget < need:
        raise InputError(
            f"diagnose: --budget = {budget}; allowed: ≥ {need} simulations (signatures {signatures}"
            + (f", verification {verification}" if verification else "")
            + f"), ≥ {need + reserve} to re-verify the top candidate too")


def minimum_budget(case, settings: DiagnosisSettings, n_conds: int, make_verification: bool = True) -> int:
    """The smallest ``--budget`` that signatures, a verification made here and step 3's reserve need
    (what :func:`check_budget` asks for, with the re-verification)."""
    s = settings
    plan = _plan_signatures(case, np.zeros(len(case.factors)), s.candidates(case), s.step, s.reps_base, "S",
                            reps_step=s.reps_step)
    return len(plan) + (n_conds * s.reps_verify if make_verification else 0) + s.reserve(n_conds)


def _reserve(n_conds: int, reps_verify: int, second_pass: bool, miss_step: bool) -> int:
    """Simulations kept for step 3: one re-verification, one for the base model stepped by the measured miss,
    two more verifications' worth for a second pass, and per pass one condition re-run backtracked."""
    passes = 1 + (1 if second_pass else 0)
    return n_conds * reps_verify * (1 + (1 if miss_step else 0) + (2 if second_pass else 0)) + reps_verify * passes


def _verification_size(case, physical, verification, runs, effects, observables, sur, most: int,
                       asked: int, draws: dict | None = None) -> dict:
    """:func:`~cotton_calib.diagnosis.power.verification_size` of the first verification, at most ``most`` runs
    per condition (what the budget affords of the ``asked``)."""
    inp = prediction_inputs(case, physical, verification, runs, effects, observables)
    sided, steps = sided_signatures(runs, coded_columns(case.factors), observables)
    prior = Prior(inp["scales"], inp["bounds"], inp["points"], search_box(case))
    size = verification_size(inp["gaps"], sur, most, prior, steps, sided=sided, **(draws or {}))
    return {**size, "asked": asked}


def effect_bounds(effects) -> dict[str, tuple[float, float]]:
    """Per effect the values its fitted magnitude may take (in force, as ``Effect.value``), 0 always inside."""
    return {e.name: (min(e.value(e.bounds[0]), 0.0) if np.isfinite(e.bounds[0]) else -np.inf,
                     e.value(e.bounds[1]) if np.isfinite(e.bounds[1]) else np.inf) for e in effects}


def prediction_inputs(case, physical: pd.DataFrame, verification: Verification, runs: pd.DataFrame, effects,
                      observables: list[str]) -> dict:
    """What step 2's prediction rests on besides the surrogate: the gaps (physical − verification, SEs pooled
    with the signature runs' replicate noise), each effect's moisture scale and bounds, and each condition's
    verified point, coded — the calibration searched a bounded region and the truth lies inside it, so a
    point calibrated against a bound has no re-calibration freedom beyond it."""
    conds = list(dict.fromkeys(physical["condition"]))
    pool = replicate_noise(runs, observables)
    return {"pool": pool, "gaps": gaps_table(physical, verification.sims, **pool),
            "scales": scales_for(effects, conds, conditions_moisture(case, physical)),
            "bounds": effect_bounds(effects), "points": verified_points(case, verification, conds)}


def _signature_summary(sur: LocalSurrogate, names: list[str]) -> dict:
    R, P = sur.recalibrated()
    return {e: {"raw": sur.S[e].to_dict(), "raw_se": sur.S_se[e].to_dict(), "recalibrated": R[e].to_dict(),
                "scale": sur.noise.to_dict()} for e in names}


def _shrinkage_table(res: Attribution, v: dict) -> list[dict]:
    """Held-out (leave-one-condition-out) gap before → after adding the top effect, per cell."""
    top = v.get("effect") or (v.get("candidates") or res.ranking)[0]
    c = res.cells
    c = c[c["effect"] == top]
    return [{"effect": top, "condition": r.condition, "observable": r.observable, "before": r.before,
             "after": r.after, "se": r.se} for r in c.itertuples()]
