"""Run a design (or any list of parameter points) as LIGGGHTS simulations.

The unit of work is a :class:`SimSpec` — one simulation: an id, the stem–stem factor values, a seed and
optional overrides of whole case sections (e.g. ``{"plate": {"friction": 0.8}}`` to switch an effect on).
:func:`run_design` turns a design table into specs (one per design run × replicate) and calls
:func:`run_specs`, which

* skips a simulation whose ``status.json`` says ``ok`` for the same factors, seed and case, and whose
  ``final.dump`` is there, or whose both attempts failed in a way they would repeat (resume; ``force=True``
  re-runs);
* checks first what would fail every run alike: a design table whole (``design.check_design``), each
  spec's overrides against the case schema and the solver's limits, and that ``liggghts`` is there (once,
  where the runs execute) — any of these is one error before any solver starts;
* runs the rest on an :class:`~cotton_calib.executors.Executor`; a failure (solver error, timeout, lost
  stems, heap never settled, unmeasurable heap) is recorded with its reason and retried once with a new
  seed — except a solver ``ERROR`` about its input (printed before the first time step, or naming an
  illegal, unknown, invalid or required input), which every seed repeats; the campaign goes on;
* measures each heap right after its run (``cotton_calib.particles.measure_run``);
* rewrites ``results.csv`` atomically (temporary file + ``os.replace``) after every finished simulation,
  so a killed campaign loses no completed run.
"""

from __future__ import annotations

import functools
import json
import math
import re
import shutil
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Iterable

import numpy as np
import pandas as pd

from . import __version__
from .case import _RANGES, Case, _Checker, check_solver_limits
from .design import check_design
from .errors import CaseError, InputError, plain
from .executors import Executor, LocalExecutor
from .files import ensure_dir, write_text_atomic
from .liggghts import discharge_time, liggghts_binary, parse_markers, parse_thermo, run_solver
from .particles import measure_run
from .progress import CampaignProgress
from .render import next_prime, render_run

STATUS_SCHEMA = 1
MEASURE_COLUMNS = ["angle_deg", "angle_left_deg", "angle_right_deg", "angle_azimuth_sd_deg", "height_m",
                   "base_diameter_m", "fit_r2", "bulk_density_kg_m3"]
SOLVER_COLUMNS = ["solver_wall_s", "solver_cpu_s", "sim_time_s", "steps", "particles", "bodies", "discharge_time_s"]
#: fraction of the stems that may leave the domain (roll off the plate) before a run counts as failed; a
#: stem or two of 400 rolling off is what a lab heap does too, and the heap is measured without them
LOST_TOLERANCE = 0.01


@dataclass(frozen=True)
class SimSpec:
    """One simulation: ``factors`` are actual values by name; ``overrides`` replace case fields by section."""

    sim_id: str
    factors: dict
    seed: int
    run_id: str = ""
    replicate: int = 1
    coded: dict = field(default_factory=dict)
    overrides: dict = field(default_factory=dict)  # section -> {field: value}
    retry_seed: int | None = None

    def __post_init__(self):
        if not self.sim_id or "/" in self.sim_id or self.sim_id.startswith("."):
            raise InputError(f"sim_id = {plain(self.sim_id)}; allowed: a non-empty name without '/'")


def campaign_seed(design_seed: int, index: int, attempt: int = 0) -> int:
    """A prime > 10000 unique to (campaign seed, simulation index, attempt); windows never overlap."""
    base = 20011 + 1009 * (2 * index + attempt) + 50_000_017 * (int(design_seed) % 40)
    return next_prime(base)


def specs_from_design(case: Case, design: pd.DataFrame, replicates: int | None = None,
                      source="design table") -> list[SimSpec]:
    """One :class:`SimSpec` per design row × replicate (``sim_id = <run_id>-<replicate>``); the table is
    checked whole first (:func:`cotton_calib.design.check_design`, naming ``source``)."""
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


def _read_dump_summary(path: Path, above: float = math.inf) -> tuple[int, int, int, int]:
    """(timestep, particles, bodies, bodies with a particle above ``above``) of a custom dump (bodies by ``mol``,
    or one per particle)."""
    with open(path) as fh:
        lines = fh.read().splitlines()
    step = int(lines[1])
    start = next(i for i, ln in enumerate(lines) if ln.startswith("ITEM: ATOMS"))
    cols = lines[start].split()[2:]
    data = [ln.split() for ln in lines[start + 1:] if ln.strip()]
    mol, z = cols.index("mol") if "mol" in cols else cols.index("id"), cols.index("z")  # a superquadric: one body
    bodies = len({d[mol] for d in data})
    high = len({d[mol] for d in data if float(d[z]) > above})
    return step, len(data), bodies, high


def _measure(run_dir: Path, case: Case) -> tuple[dict, str]:
    """Measure the run's heap (:func:`cotton_calib.particles.measure_run`); ({}, reason) if it cannot be."""
    try:
        return dict(measure_run(run_dir, case.measurement).to_row()), ""
    except Exception as exc:  # a heap that cannot be measured is a failed result, not a crash
        return {}, f"measurement failed: {exc}".splitlines()[0]


def _discharge_time(run_dir: Path, case: Case, info, spheres: int) -> float | None:
    """Seconds from the outlet opening (the first insertion for a pour) until 90 % of the spheres have
    left the funnel (its interior cone), from the deck's ``above`` thermo column; None if it cannot be read."""
    rows = parse_thermo(run_dir / "log.liggghts", "above")
    released = info.release_step
    start = 0 if case.apparatus.release == "pour" else released
    t = discharge_time(rows, info.dt, start, released, float(spheres))
    return None if t is None else round(t, 4)


def _attempt(case: Case, spec: SimSpec, run_dir: Path, seed: int) -> dict:
    """Render and run one attempt; returns the status dict (status ok|failed with reason)."""
    if run_dir.exists():
        shutil.rmtree(run_dir)
    run_dir.mkdir(parents=True)
    info = render_run(case, spec.factors, seed, run_dir, spec.sim_id)
    res = run_solver(run_dir, procs=case.simulation.procs, timeout=case.simulation.timeout, model=case.stems.model)
    mk = parse_markers(res.markers)
    st = {"status": "failed", "reason": "", "solver_wall_s": round(res.wall_s, 3),
          "solver_cpu_s": round(res.cpu_s, 3), "sim_time_s": None,
          "steps": None, "particles": mk["final_atoms"], "bodies": None, "settled": mk["settled"],
          "dt_s": info.dt, "rayleigh_time_s": info.rayleigh_time, "solver_error": res.error}
    dump = run_dir / "final.dump"
    # a failure the same deck and seed would repeat (the solver is deterministic) — unlike a timeout or a
    # killed solver, which depend on the machine: only the former is kept on resume (see _valid_previous)
    st["repeatable"] = not (res.timed_out or (res.returncode != 0 and not res.error))
    st["input_error"] = bool(res.error) and input_error(res.output, res.error)
    if res.timed_out:
        st["reason"] = f"timeout after {case.simulation.timeout:g} s wall clock"
    elif res.error:
        st["reason"] = f"solver error: {res.error}"
    elif res.returncode != 0:
        st["reason"] = f"solver exited with code {res.returncode}"
    elif not mk["done"] or not dump.is_file():
        st["reason"] = "deck did not finish (no final.dump)"
    else:
        step, spheres, bodies, stuck = _read_dump_summary(dump, above=case.apparatus.outlet_height)
        st.update(steps=step, sim_time_s=step * info.dt, particles=spheres, bodies=bodies,
                  discharge_time_s=_discharge_time(run_dir, case, info, spheres))
        inserted = mk["inserted_atoms"] or 0
        if bodies < case.stems.count and inserted == spheres:
            st["reason"] = f"inserted only {bodies} of {case.stems.count} stems (insertion region too small)"
        elif bodies < case.stems.count * (1 - LOST_TOLERANCE) or (spheres < inserted and bodies == case.stems.count):
            st["reason"] = (f"lost particles: {case.stems.count - bodies} of {case.stems.count} stems "
                            f"({inserted - spheres} spheres) left the domain; allowed: "
                            f"<= {100 * LOST_TOLERANCE:g} % of the stems")
        elif stuck:
            st["reason"] = f"{stuck} stems stuck in the funnel (jammed above the outlet)"
        elif not mk["settled"]:
            st["reason"] = (f"heap never settled: energy {mk['last_energy']:.3g} J > {case.simulation.ke_threshold:g} J "
                            f"after max_time {case.simulation.max_time:g} s")
        else:
            st["status"] = "ok"
            if case.stems.model == "superquadric" and case.simulation.dump_vtk:
                _write_superquadric_vtk(dump, run_dir / "final_particles.vtk")
    return st


def _write_superquadric_vtk(dump: Path, out: Path) -> None:
    """ParaView file of a superquadric heap (the solver's own VTK dump is not built; see ``vtk.py``)."""
    from .bodies import BodyHeap
    from .dumps import read_dump
    from .vtk import write_superquadric_vtk

    write_superquadric_vtk(BodyHeap.from_snapshot(read_dump(dump)), out)


#: words of a LIGGGHTS ERROR about its input (a command, a file, a property value), not about the dynamics
_INPUT_WORDS = re.compile(r"\b(illegal|unknown|invalid|cannot open|required|expected)\b", re.I)


def input_error(output: Path, error: str) -> bool:
    """Whether a solver ``ERROR`` line is about the deck's input, which any seed repeats: it names an
    illegal, unknown, invalid or required input, or it came before the first time step (no thermo
    ``Step`` header yet: LIGGGHTS was still reading and setting up the deck)."""
    if _INPUT_WORDS.search(error):
        return True
    try:
        text = Path(output).read_text(errors="replace")
    except OSError:
        return False
    at = text.find(error)
    step = re.search(r"^\s*Step\s", text, re.M)
    return at >= 0 and (step is None or step.start() > at)


def _seeds(spec: SimSpec) -> list[int]:
    """The seeds of the first attempt and of the retry."""
    return [spec.seed, spec.retry_seed or next_prime(spec.seed + 500_009)]


def run_one(job: _Job) -> dict:
    """Run one simulation with one retry (new seed) on failure; write status.json; return its results row."""
    case, spec = job.case, job.spec
    run_dir = Path(job.out_dir) / "runs" / spec.sim_id
    case_x = apply_overrides(case, spec.overrides)
    if job.remeasure:
        return _remeasure(case, case_x, spec, run_dir)
    seeds = _seeds(spec)
    reasons = []
    repeatable = True
    measured: dict = {}
    st: dict = {}
    simulated = False
    for attempt, seed in enumerate(seeds, start=1):
        try:
            st = _attempt(case_x, spec, run_dir, seed)
        except Exception as exc:  # rendering problems etc.: a recorded failure
            st = {"status": "failed", "reason": f"{type(exc).__name__}: {exc}".splitlines()[0],
                  "repeatable": False}
        simulated = st["status"] == "ok"
        if simulated:
            measured, why = _measure(run_dir, case_x)
            if why:
                st.update(status="failed", reason=why)
        if st["status"] == "ok":
            break
        repeatable = repeatable and bool(st.get("repeatable"))
        reasons.append(_attempt_reason(attempt, seed, st["reason"]))
        if st.get("input_error"):  # the deck's input is wrong: every seed fails the same way
            break
    status = {
        "schema_version": STATUS_SCHEMA, "sim_id": spec.sim_id, "run_id": spec.run_id, "replicate": spec.replicate,
        "seed": seed, "status": st["status"], "reason": "; ".join(reasons), "attempts": attempt,
        "final_failure": st["status"] != "ok" and repeatable and (attempt == len(seeds) or bool(st.get("input_error"))),
        **{k: st.get(k) for k in ("solver_wall_s", "solver_cpu_s", "sim_time_s", "steps", "particles", "bodies", "settled",
                                  "solver_error", "dt_s", "rayleigh_time_s", "discharge_time_s")},
        "case_hash": case.hash, "simulation_hash": case.simulation_hash, "tool_version": __version__,
        "factors": spec.factors, "coded": spec.coded,
        "overrides": spec.overrides, "measurement": measured,
        "simulated": simulated, "measured_with": case_x.measurement_hash,
    }
    if run_dir.is_dir():
        write_text_atomic(run_dir / "status.json", json.dumps(status, indent=1, default=_json_default))
    return _row(case, spec, status)


def _remeasure(case: Case, case_x: Case, spec: SimSpec, run_dir: Path) -> dict:
    """Measure a complete simulation's heap again (its measurement settings changed); the solver is not run."""
    status = json.loads((run_dir / "status.json").read_text())
    measured, why = _measure(run_dir, case_x)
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


def _valid_previous(case: Case, spec: SimSpec, out_dir: Path) -> dict | str | None:
    """The earlier results row of ``spec`` if its run is complete, valid and made from the same inputs;
    ``"remeasure"`` if its simulation is, but its heap was measured with other ``[measurement]`` settings
    (or could not be measured with them); None if it must run.

    A failure is complete too when both attempts failed in a way the same deck and seeds would repeat
    (``final_failure``: jammed, lost stems, never settled, a solver ERROR, an unmeasurable heap): re-running
    it would only fail again. A timeout, a killed solver or a missing binary is re-run."""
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
    if status.get("seed") not in _seeds(spec):
        return None
    dump = run_dir / "final.dump"
    has_dump = dump.is_file() and dump.stat().st_size > 0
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
              results_name: str = "results.csv") -> pd.DataFrame:
    """Run ``specs`` (skipping valid earlier runs unless ``force``) and return the results table.

    ``out_dir/results.csv`` is rewritten after every finished simulation; run folders are
    ``out_dir/runs/<sim_id>/``. ``progress``: True shows a bar for this call, False nothing, a
    :class:`~cotton_calib.progress.CampaignProgress` is reported to (its owner opens and closes it, so one
    display can span several calls).
    """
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
        prev = None if force else _valid_previous(case, s, out_dir)
        if isinstance(prev, dict):
            rows[s.sim_id] = prev
        else:
            todo.append(s)
            if prev == "remeasure":
                remeasure.add(s.sim_id)
    own = executor is None
    executor = executor or LocalExecutor()
    jobs = [_Job(case, s, out_dir, s.sim_id in remeasure) for s in todo]
    if any(not j.remeasure for j in jobs):
        # a missing solver is one error, not a failed row per run (the stem model picks the binary)
        executor.check(functools.partial(liggghts_binary, case.stems.model))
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
               progress: bool | CampaignProgress = True) -> pd.DataFrame:
    """Run every design row × replicate; returns the results table (also ``out_dir/results.csv``)."""
    specs = specs_from_design(case, design_df, replicates)
    return run_specs(case, specs, out_dir, executor=executor, force=force, progress=progress)


def summarize(results: pd.DataFrame) -> dict:
    """Counts for the CLI summary: total, ok, failed and the failure reasons."""
    failed = results[results["status"] != "ok"] if len(results) else results
    return {"total": int(len(results)), "ok": int(len(results) - len(failed)), "failed": int(len(failed)),
            "reasons": {r.sim_id: r.reason for r in failed.itertuples()} if len(failed) else {}}
