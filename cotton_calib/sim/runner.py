"""Run a design (or any list of parameter points) as a campaign of simulations.

The unit of work is a :class:`~cotton_calib.sim.simulator.SimSpec` — one simulation: an id, the stem–stem
factor values, a seed and optional overrides of whole case sections (e.g. ``{"plate": {"friction": 0.8}}`` to
switch an effect on). :func:`run_design` turns a design table into specs (one per design run × replicate) and
calls :func:`run_specs`, which makes every simulation through a :class:`~cotton_calib.sim.simulator.Simulator`
(LIGGGHTS unless told otherwise) and

* skips a simulation whose ``status.json`` says ``ok`` for the same factors, seed, case and simulator, and
  whose heap is still there, or whose both attempts failed in a way they would repeat (resume;
  ``force=True`` re-runs);
* checks first what would fail every run alike: a design table whole (``design.check_design``), each
  spec's overrides against the case schema and the solver's limits, and the simulator's own check (is
  ``liggghts`` there; once, where the runs execute) — any of these is one error before any solver starts;
* runs the rest on an :class:`~cotton_calib.sim.executors.Executor`; a failure (solver error, timeout, lost
  stems, heap never settled, unmeasurable heap) is recorded with its reason and retried once with a new
  seed — except an error about the input (for LIGGGHTS: an ``ERROR`` printed before the first time step, or
  naming an illegal, unknown, invalid or required input), which every seed repeats; the campaign goes on;
* measures each heap right after its run (the simulator's ``measure``);
* rewrites ``results.csv`` atomically (temporary file + ``os.replace``) after every finished simulation,
  so a killed campaign loses no completed run.
"""

from __future__ import annotations

import functools
import json
import math
import shutil
from dataclasses import dataclass, fields, replace
from pathlib import Path
from typing import Iterable

import numpy as np
import pandas as pd

from .. import __version__
from ..case import _RANGES, Case, _Checker, check_solver_limits
from ..doe.design import check_design
from ..errors import CaseError, InputError, plain
from ..files import ensure_dir, write_text_atomic
from ..progress import CampaignProgress
from .executors import Executor, LocalExecutor, SerialExecutor
from .render import next_prime
from .simulator import SOLVER_FIELDS, Attempt, LiggghtsSimulator, SimSpec, Simulator

STATUS_SCHEMA = 1
MEASURE_COLUMNS = ["angle_deg", "angle_left_deg", "angle_right_deg", "angle_azimuth_sd_deg", "height_m",
                   "base_diameter_m", "fit_r2", "bulk_density_kg_m3"]
SOLVER_COLUMNS = ["solver_wall_s", "solver_cpu_s", "sim_time_s", "steps", "particles", "bodies", "discharge_time_s"]


def campaign_seed(design_seed: int, index: int, attempt: int = 0) -> int:
    """A prime > 10000 unique to (campaign seed, simulation index, attempt); windows never overlap."""
    base = 20011 + 1009 * (2 * index + attempt) + 50_000_017 * (int(design_seed) % 40)
    return next_prime(base)


def specs_from_design(case: Case, design: pd.DataFrame, replicates: int | None = None,
                      source="design table") -> list[SimSpec]:
    """One :class:`SimSpec` per design row × replicate (``sim_id = <run_id>-<replicate>``); the table is
    checked whole first (:func:`cotton_calib.doe.design.check_design`, naming ``source``)."""
    reps = int(replicates if replicates is not None else case.design.replicates)
    if reps < 1:
        raise InputError(f"replicates = {reps}; allowed: integer >= 1")
    design = check_design(design, case, source)
    specs = []
    for i, row in enumerate(design.itertuples(index=False)):
        r = row._asdict()
        for rep in range(1, reps + 1):
            k = i * 128 + (rep - 1)
            specs.append(SimSpec(
                sim_id=f"{r['run_id']}-{rep}", run_id=str(r["run_id"]), replicate=rep,
                factors={n: float(r[n]) for n in case.factor_names},
                coded={n: float(r[f"{n}_coded"]) for n in case.factor_names if f"{n}_coded" in r},
                seed=campaign_seed(case.design.seed, k, 0), retry_seed=campaign_seed(case.design.seed, k, 1)))
    return specs


def apply_overrides(case: Case, overrides: dict) -> Case:
    """Case with fields replaced per section, each checked against the case schema's ranges."""
    if not overrides:
        return case
    chk = _Checker(case.path)
    changes = {}
    for section, values in overrides.items():
        if not hasattr(case, section) or section in ("factors", "targets", "path", "name"):
            raise CaseError(f"{case.path}: override section {plain(section)}; allowed: a case section")
        obj = getattr(case, section)
        known = {f.name for f in fields(obj)}
        for key, value in values.items():
            if key not in known:
                chk.fail(f"{section}.{key}", value, "a known field: " + ", ".join(sorted(known)))
            if key in _RANGES.get(section, {}):
                lo, hi, lo_open, hi_open, integer = _RANGES[section][key]
                chk.number(f"{section}.{key}", value, lo, hi, lo_open, hi_open, integer)
        values = {k: tuple(v) if isinstance(v, list) else v for k, v in values.items()}  # hashable
        changes[section] = replace(obj, **values)
    out = case.with_changes(**changes)
    check_solver_limits(out)
    return out


# ----------------------------------------------------------------------------------------------- one run
@dataclass(frozen=True)
class _Job:
    case: Case
    spec: SimSpec
    out_dir: Path
    remeasure: bool = False  # the run's simulation is complete; only its heap is measured again
    simulator: Simulator = LiggghtsSimulator()


def _measure(simulator: Simulator, run_dir: Path, case: Case) -> tuple[dict, str]:
    """Measure the run's heap (the simulator's ``measure``); ({}, reason) if it cannot be."""
    try:
        return dict(simulator.measure(case, run_dir)), ""
    except Exception as exc:  # a heap that cannot be measured is a failed result, not a crash
        return {}, f"measurement failed: {exc}".splitlines()[0]


def _attempt(simulator: Simulator, case: Case, spec: SimSpec, run_dir: Path, seed: int) -> Attempt:
    """One attempt in a fresh ``run_dir``; anything it raises (a deck that cannot be rendered) is a failed
    attempt, not a crash of the campaign."""
    try:
        if run_dir.exists():
            shutil.rmtree(run_dir)
        run_dir.mkdir(parents=True)
        return simulator.attempt(case, spec, run_dir, seed)
    except Exception as exc:  # rendering problems etc.: a recorded failure
        return Attempt(False, f"{type(exc).__name__}: {exc}".splitlines()[0], repeatable=False)


def _seeds(spec: SimSpec) -> list[int]:
    """The seeds of the first attempt and of the retry."""
    return [spec.seed, spec.retry_seed or next_prime(spec.seed + 500_009)]


def run_one(job: _Job) -> dict:
    """Run one simulation with one retry (new seed) on failure; write status.json; return its results row."""
    case, spec, sim = job.case, job.spec, job.simulator
    run_dir = Path(job.out_dir) / "runs" / spec.sim_id
    case_x = apply_overrides(case, spec.overrides)
    if job.remeasure:
        return _remeasure(sim, case, case_x, spec, run_dir)
    seeds = _seeds(spec)
    reasons = []
    repeatable = True
    measured: dict = {}
    for attempt, seed in enumerate(seeds, start=1):
        at = _attempt(sim, case_x, spec, run_dir, seed)
        reason = at.reason
        if at.ok:
            measured, reason = _measure(sim, run_dir, case_x)
        if at.ok and not reason:
            break
        repeatable = repeatable and at.repeatable
        reasons.append(_attempt_reason(attempt, seed, reason))
        if at.input_error:  # the input is wrong: every seed fails the same way
            break
    ok = at.ok and not reason
    status = {
        "schema_version": STATUS_SCHEMA, "sim_id": spec.sim_id, "run_id": spec.run_id, "replicate": spec.replicate,
        "seed": seed, "status": "ok" if ok else "failed", "reason": "; ".join(reasons), "attempts": attempt,
        "final_failure": not ok and repeatable and (attempt == len(seeds) or at.input_error),
        **{k: at.solver.get(k) for k in SOLVER_FIELDS},
        "case_hash": case.hash, "simulation_hash": case.simulation_hash, "tool_version": __version__,
        "factors": spec.factors, "coded": spec.coded,
        "overrides": spec.overrides, "measurement": measured,
        "simulated": at.ok, "measured_with": case_x.measurement_hash, "simulator": sim.name,
    }
    if run_dir.is_dir():
        write_text_atomic(run_dir / "status.json", json.dumps(status, indent=1, default=_json_default))
    return _row(case, spec, status)


def _remeasure(sim: Simulator, case: Case, case_x: Case, spec: SimSpec, run_dir: Path) -> dict:
    """Measure a complete simulation's heap again (its measurement settings changed); the solver is not run."""
    status = json.loads((run_dir / "status.json").read_text())
    measured, why = _measure(sim, run_dir, case_x)
    status.update(status="failed" if why else "ok",
                  reason=_attempt_reason(status.get("attempts"), status.get("seed"), why) if why else "",
                  final_failure=bool(why), measurement=measured, measured_with=case_x.measurement_hash,
                  tool_version=__version__)
    write_text_atomic(run_dir / "status.json", json.dumps(status, indent=1, default=_json_default))
    return _row(case, spec, status)


def _attempt_reason(attempt, seed, reason: str) -> str:
    """One attempt's part of status.json ``reason``."""
    return f"attempt {attempt} (seed {seed}): {reason}"


def _json_default(o):
    if isinstance(o, (np.integer,)):
        return int(o)
    if isinstance(o, (np.floating,)):
        return float(o)
    return str(o)


def _row(case: Case, spec: SimSpec, status: dict) -> dict:
    row = {k: status.get(k) for k in ("sim_id", "run_id", "replicate", "seed", "status", "reason", "attempts")}
    for n in case.factor_names:
        row[n] = spec.factors.get(n, case.factor(n).center)
        row[f"{n}_coded"] = spec.coded.get(n, (row[n] - case.factor(n).center) / case.factor(n).half_range)
    meas = status.get("measurement") or {}
    for c in MEASURE_COLUMNS:
        row[c] = meas.get(c, math.nan)
    for c in SOLVER_COLUMNS:
        row[c] = status.get(c)
    return row


def _valid_previous(case: Case, spec: SimSpec, out_dir: Path, sim: Simulator) -> dict | str | None:
    """The earlier results row of ``spec`` if its run is complete, valid and made from the same inputs;
    ``"remeasure"`` if its simulation is, but its heap was measured with other ``[measurement]`` settings
    (or could not be measured with them); None if it must run.

    A failure is complete too when both attempts failed in a way the same deck and seeds would repeat
    (``final_failure``: jammed, lost stems, never settled, a solver ERROR, an unmeasurable heap): re-running
    it would only fail again. A timeout, a killed solver or a missing binary is re-run, and so is a run of
    another simulator."""
    run_dir = Path(out_dir) / "runs" / spec.sim_id
    try:
        status = json.loads((run_dir / "status.json").read_text())
    except (OSError, ValueError):
        return None
    failed = status.get("status") != "ok"
    if failed and not status.get("final_failure"):
        return None
    if status.get("simulation_hash", status.get("case_hash")) not in (case.simulation_hash, case.hash):
        return None
    same = json.loads(json.dumps({"f": spec.factors, "o": spec.overrides}, default=_json_default))
    if status.get("factors") != same["f"] or (status.get("overrides") or {}) != same["o"]:
        return None
    if status.get("seed") not in _seeds(spec) or status.get("simulator", "liggghts") != sim.name:
        return None
    has_dump = sim.kept(run_dir)
    if not failed and not has_dump:
        return None
    key = status.get("measured_with")  # absent in runs from before it was recorded: kept as they are
    if status.get("simulated") and key is not None and key != apply_overrides(case, spec.overrides).measurement_hash:
        return "remeasure" if has_dump else None
    return _row(case, spec, status)


def result_columns(case: Case) -> list[str]:
    """Column order of results.csv (docs/data-formats.md)."""
    cols = ["sim_id", "run_id", "replicate", "seed", "status", "reason", "attempts"]
    for n in case.factor_names:
        cols += [n, f"{n}_coded"]
    return cols + MEASURE_COLUMNS + SOLVER_COLUMNS


def write_results(rows: Iterable[dict], path: Path, order: list[str], columns: list[str] | None = None) -> pd.DataFrame:
    """Write results rows (ordered like ``order`` of sim_ids) atomically; returns the table."""
    df = pd.DataFrame(list(rows), columns=columns)
    if len(df):
        df["_o"] = df["sim_id"].map({s: i for i, s in enumerate(order)})
        df = df.sort_values("_o").drop(columns="_o").reset_index(drop=True)
    write_text_atomic(Path(path), df.to_csv(index=False))
    return df


def run_specs(case: Case, specs: list[SimSpec], out_dir: Path, executor: Executor | None = None,
              force: bool = False, progress: bool | CampaignProgress = True,
              results_name: str = "results.csv", simulator: Simulator | None = None) -> pd.DataFrame:
    """Run ``specs`` (skipping valid earlier runs unless ``force``) and return the results table.

    ``out_dir/results.csv`` is rewritten after every finished simulation; run folders are
    ``out_dir/runs/<sim_id>/``. ``progress``: True shows a bar for this call, False nothing, a
    :class:`~cotton_calib.progress.CampaignProgress` is reported to (its owner opens and closes it, so one
    display can span several calls). ``simulator``: who makes the heaps (default
    :class:`~cotton_calib.sim.simulator.LiggghtsSimulator`); ``executor``: where (default a process pool, or
    this process for a simulator whose runs are too cheap for one).
    """
    simulator = LiggghtsSimulator() if simulator is None else simulator
    out_dir = Path(out_dir)
    ids = [s.sim_id for s in specs]
    if len(set(ids)) != len(ids):
        raise InputError("sim_id values must be unique within a campaign")
    seeds = [s.seed for s in specs]
    if len(set(seeds)) != len(seeds):
        raise InputError("seeds must be distinct within a campaign")
    for s in {json.dumps(s.overrides, sort_keys=True, default=str): s for s in specs}.values():
        apply_overrides(case, s.overrides)  # a bad override fails every run it is in: refused before any runs
    rows: dict[str, dict] = {}
    todo, remeasure = [], set()
    for s in specs:
        prev = None if force else _valid_previous(case, s, out_dir, simulator)
        if isinstance(prev, dict):
            rows[s.sim_id] = prev
        else:
            todo.append(s)
            if prev == "remeasure":
                remeasure.add(s.sim_id)
    own = executor is None
    executor = executor or (LocalExecutor() if simulator.parallel else SerialExecutor())
    jobs = [_Job(case, s, out_dir, s.sim_id in remeasure, simulator) for s in todo]
    if any(not j.remeasure for j in jobs):
        # a missing solver is one error, not a failed row per run (for LIGGGHTS the stem model picks the binary)
        executor.check(functools.partial(simulator.check, case))
    ensure_dir(out_dir / "runs")
    results_path = out_dir / results_name
    cols = result_columns(case)
    write_results(rows.values(), results_path, ids, cols)
    bar = progress if isinstance(progress, CampaignProgress) else CampaignProgress(enabled=bool(progress))
    bar.begin(len(specs), kept=len(rows), workers=f"{executor.workers} {executor.name} worker(s)")
    try:
        with bar:
            for job, result in executor.as_completed(run_one, jobs):
                if isinstance(result, BaseException):
                    result = _row(case, job.spec, {"sim_id": job.spec.sim_id, "run_id": job.spec.run_id,
                                                   "replicate": job.spec.replicate, "seed": job.spec.seed,
                                                   "status": "failed", "attempts": 1,
                                                   "reason": f"worker crashed: {type(result).__name__}: {result}"})
                rows[job.spec.sim_id] = result
                write_results(rows.values(), results_path, ids, cols)
                bar.done(result)
    finally:
        if own:
            executor.close()
    return write_results(rows.values(), results_path, ids, cols)


def run_design(case: Case, design_df: pd.DataFrame, out_dir: Path, replicates: int | None = None,
               executor: Executor | None = None, force: bool = False,
               progress: bool | CampaignProgress = True, simulator: Simulator | None = None) -> pd.DataFrame:
    """Run every design row × replicate; returns the results table (also ``out_dir/results.csv``)."""
    specs = specs_from_design(case, design_df, replicates)
    return run_specs(case, specs, out_dir, executor=executor, force=force, progress=progress, simulator=simulator)


def summarize(results: pd.DataFrame) -> dict:
    """Counts for the CLI summary: total, ok, failed and the failure reasons."""
    failed = results[results["status"] != "ok"] if len(results) else results
    return {"total": int(len(results)), "ok": int(len(results) - len(failed)), "failed": int(len(failed)),
            "reasons": {r.sim_id: r.reason for r in failed.itertuples()} if len(failed) else {}}
