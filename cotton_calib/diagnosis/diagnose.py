"""The ``diagnose`` command's entry point: read the inputs, run the diagnosis' steps, write the gap report.

Step 1, where the gap lies (the gap budget, :mod:`.gap`), needs only summary numbers; steps 2–3, which
effect causes it and how far it shrinks, spend simulations (:mod:`.campaign`). The report is
``gap_report.json`` with its plots (:mod:`.plots`) and the conclusion's text (:mod:`.text`).
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from .. import __version__
from ..errors import InputError, plain
from .gap import load_surface, where_gap_lies
from .observations import TARGET_OBSERVABLE, conditions_moisture, read_physical, read_verification
from .plots import plot_detectability, plot_gap_budget, plot_profile_residuals, plot_signatures
from .text import attribution_sentences

SCHEMA_VERSION = 1


# ============================================================================================== reporting
def _jsonable(obj):
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, pd.DataFrame):
        return [_jsonable(r) for r in obj.to_dict(orient="records")]
    if isinstance(obj, (np.floating, float)):
        v = float(obj)
        return v if math.isfinite(v) else None
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, (np.bool_,)):
        return bool(obj)
    if isinstance(obj, Path):
        return str(obj)
    return obj


def write_gap_report(report: dict, out_dir: str | Path, case=None) -> dict[str, Path]:
    """Write ``gap_report.json`` (schema_version 1) and the plots into ``out_dir``; return the paths."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = {"gap_budget_plot": plot_gap_budget(report["budget"], out / "gap_budget.png")}
    prof = plot_profile_residuals(report["budget"], out / "profile_residuals.png")
    if prof:
        paths["profile_plot"] = prof
    if report.get("attribution") and report["attribution"].get("signatures"):
        paths["signature_plot"] = plot_signatures(report["attribution"]["signatures"], out / "signatures.png")
    if (report.get("attribution") or {}).get("detectable"):
        paths["detectability_plot"] = plot_detectability(report["attribution"]["detectable"],
                                                         out / "detectability.png")
    doc = {"schema_version": SCHEMA_VERSION, "tool_version": __version__,
           "case": None if case is None else case.name,
           "case_hash": None if case is None else case.hash,
           **{k: v for k, v in report.items()}, "plots": {k: p.name for k, p in paths.items()}}
    tmp = out / "gap_report.json.tmp"
    tmp.write_text(json.dumps(_jsonable(doc), indent=2, allow_nan=False))
    tmp.replace(out / "gap_report.json")
    paths["report"] = out / "gap_report.json"
    return paths


# ============================================================================================ entry point
def diagnose(case, physical_path: str | Path | None = None, model_path: str | Path | None = None,
             verification_path: str | Path | None = None, out_dir: str | Path = "diagnosis",
             budget: int = 0, signatures_path: str | Path | None = None, executor: Any = None,
             seed: int = 1, progress=None, verify_replicates: int = 2, second_pass: bool = True,
             miss_step: bool = True, max_cost: float = 4.0, verify_max: int = 0,
             design_runs_path: str | Path | None = None, cross_fit: bool = False) -> dict:
    """Run the diagnosis of ``case`` and write the gap report; return ``{"report": …, "paths": …}``.

    Step 1 (the gap budget) needs only summary numbers: physical data (default: the case's targets file),
    the surrogate (``model_path`` or the case's CCD table) and the verification simulations (default: the
    case's ``[data] verification``). Step 2 (attribution) runs when ``budget`` > 0 simulations may be spent
    on signatures (through :mod:`cotton_calib.sim.runner`, resumable in ``out_dir/signature_runs``) or when a
    signature table from an earlier run is given (``signatures_path``). ``verify_replicates``: simulations
    per condition of each verification and re-verification the budget pays for; ``second_pass``: re-verify an
    unconfirmed best candidate once more, re-calibrated on what the first re-verification measured;
    ``miss_step``: step every re-verification's base point by the verification's measured angle miss too, and
    judge it against the base model stepped the same way; ``verify_max``: top a verification made here up to
    as many simulations per condition as buy the structural test power (decided on the SEs alone,
    :func:`~cotton_calib.diagnosis.power.verification_size`); ``design_runs_path``: the calibration campaign
    (`run`'s output folder, or the ``design_runs.csv`` a diagnosis wrote from it), pooled into the signature
    fits so that its 20 runs pin the Jacobian (:func:`~cotton_calib.diagnosis.campaign.design_rows`);
    ``cross_fit``: the first re-verification's magnitudes cross-fitted (:func:`~cotton_calib.diagnosis.attribution.attribute`).
    """
    physical_path = Path(physical_path) if physical_path else _case_targets_path(case)
    physical = read_physical(physical_path)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    if verification_path is None and "verification" in case.data:
        verification_path = case.data["verification"]
    if verification_path is None and budget <= 0 and signatures_path is None:
        raise InputError(f"{case.path}: data.verification = missing; allowed: a verification table "
                         "(--verification), or --budget > 0 to calibrate and verify here")
    if design_runs_path is not None and budget <= 0 and signatures_path is None:
        raise InputError(f"{design_runs_path}: --design-runs = given without step 2; allowed: with --budget > 0 "
                         "or --signatures (the design runs join the signature fit, which only they run)")
    conds = [t.condition for t in case.targets] or list(dict.fromkeys(physical["condition"]))
    moist_map = conditions_moisture(case, physical)
    verification = None
    if verification_path is not None:
        verification = read_verification(verification_path, case.factor_names, conds,
                                         [moist_map.get(c) for c in conds])
    try:
        surface = load_surface(case, model_path)
    except InputError:
        if model_path is not None:
            raise
        surface = None  # no surrogate: the budget has no calibration/surrogate split
    attribution = None
    if budget > 0 or signatures_path is not None:
        from .campaign import attribute_case, design_rows

        design = None if design_runs_path is None else design_rows(
            case, design_runs_path, cache=out_dir / "design_runs.csv", progress=progress)
        attribution = attribute_case(case, physical, verification, surface, out_dir=out_dir, budget=budget,
                                     signatures_path=signatures_path, executor=executor, seed=seed,
                                     progress=progress, reps_verify=verify_replicates, second_pass=second_pass,
                                     miss_step=miss_step, max_cost=max_cost, verify_max=verify_max,
                                     design_runs=design, cross_fit=cross_fit)
        if verification is None:
            verification = attribution.pop("verification", None)
            if verification is None:
                raise InputError(f"diagnose: {attribution['verdict']}")
            verification_path = out_dir / "verify.csv"
        attribution.pop("verification", None)
    report = where_gap_lies(case, physical, verification, surface)
    report["inputs"] = {"physical": str(physical_path), "verification": str(verification_path),
                        "model": None if model_path is None else str(model_path),
                        "surface": "model.json" if model_path else ("case ccd_results" if surface else None),
                        "budget": budget, "design_runs": None if design_runs_path is None else str(design_runs_path)}
    if attribution is not None:
        if report["conclusion"]["facts"]["significant_gap"] is False and attribution.get("kind") not in (
                "none_significant", "insufficient"):
            attribution["note"] = "step 1 found no significant gap on the budget's own tests"
        if attribution.get("kind") == "none_significant":
            # step 1's held-out gaps that step 2 finds within the re-calibration's reach, named for the text
            attribution["within_recalibration"] = [
                o for o, pat in report["patterns"].items()
                if o != TARGET_OBSERVABLE and pat["total"]["verdict"] != "no significant gap"]
        report["attribution"] = attribution
        report["conclusion"]["text"] += attribution_sentences(attribution)
    paths = write_gap_report(report, out_dir, case)
    return {"report": report, "paths": paths}


def _case_targets_path(case) -> Path:
    t = case.raw.get("targets")
    if isinstance(t, str):
        return case.directory / t
    raise InputError(f"{case.path}: targets = {plain(t)}; allowed: a CSV file name, or pass --physical")
