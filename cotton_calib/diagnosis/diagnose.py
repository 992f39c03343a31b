"""The ``diagnose`` command's entry point: read the inputs, run the diagnosis' steps, write the gap report.

Step 1, where the gap lies (the gap budget, :mod:`.gap`), needs only summary numbers; steps 2–3, which
effect causes it and how far it shrinks, spend simulations (:mod:`.campaign`). The report is
``gap_report.json`` with its plots (:mod:`.plots`) and the conclusion's text (:mod:`.text`).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from .. import __version__
from ..errors import InputError, plain
from .campaign import DiagnosisSettings
from .gap import load_surface, where_gap_lies
from .observations import (TARGET_OBSERVABLE, Verification, borrow_single_run_sd, conditions_moisture,
                           read_physical, read_verification)
from .plots import plot_detectability, plot_gap_budget, plot_profile_residuals, plot_signatures
from .text import attribution_sentences
from .verdict import Verdict, verdict_of

SCHEMA_VERSION = 1


# ============================================================================================== reporting
def _jsonable(obj):
    if hasattr(obj, "to_dict") and not isinstance(obj, pd.DataFrame):
        return _jsonable(obj.to_dict())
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


@dataclass(frozen=True)
class Diagnosis:
    """What :func:`diagnose` wrote: the gap report (the document of ``gap_report.json``, its ``verdict`` the
    one-screen answer, :class:`~cotton_calib.diagnosis.verdict.Verdict`) and the paths of its files
    (``report``, ``html``, the plots)."""

    report: dict
    paths: dict

    @property
    def verdict(self) -> Verdict:
        return self.report["verdict"]

    def to_dict(self) -> dict:
        return {"report": self.report, "paths": {k: str(v) for k, v in self.paths.items()}}


def write_diagnosis_html(out_dir: str | Path, case=None) -> Path:
    """``out_dir/diagnosis.html``: the diagnosis section of the HTML report on its own (verdict first, then
    the gap-budget and detectability plots, then the details)."""
    from ..report.html import build_diagnosis_report

    return build_diagnosis_report(out_dir, Path(out_dir) / "diagnosis.html",
                                  title=None if case is None else case.name)


def diagnose(case, out_dir: str | Path = "diagnosis", *, physical: str | Path | None = None,
             model: str | Path | None = None, verification: str | Path | None = None,
             signatures: str | Path | None = None, design_runs: str | Path | None = None,
             settings: DiagnosisSettings = DiagnosisSettings(), simulator=None, executor: Any = None,
             progress=None) -> Diagnosis:
    """Run the diagnosis of ``case`` and write the gap report into ``out_dir``.

    Step 1 (the gap budget) needs only summary numbers: ``physical`` data (default: the case's targets file),
    the surrogate (``model``, a model.json, or the case's CCD table) and the ``verification`` simulations
    (default: the case's ``[data] verification``). Steps 2–3 (attribution, re-verification) run when
    ``settings.budget`` > 0 simulations may be spent (:class:`~cotton_calib.diagnosis.campaign.DiagnosisSettings`,
    made by ``simulator`` on ``executor``, resumable in ``out_dir/signature_runs``) or when a signature table
    of an earlier run is given (``signatures``). ``design_runs``: the calibration campaign (`run`'s output
    folder, or the ``design_runs.csv`` a diagnosis wrote from it), pooled into the signature fits so that its
    runs pin the Jacobian (:func:`~cotton_calib.diagnosis.campaign.design_rows`).
    """
    physical_path = Path(physical) if physical else _case_targets_path(case)
    table = read_physical(physical_path)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    if verification is None and "verification" in case.data:
        verification = case.data["verification"]
    budget = settings.budget
    if verification is None and budget <= 0 and signatures is None:
        raise InputError(f"{case.path}: data.verification = missing; allowed: a verification table "
                         "(--verification), or --budget > 0 to calibrate and verify here")
    if design_runs is not None and budget <= 0 and signatures is None:
        raise InputError(f"{design_runs}: --design-runs = given without step 2; allowed: with --budget > 0 "
                         "or --signatures (the design runs join the signature fit, which only they run)")
    conds = [t.condition for t in case.targets] or list(dict.fromkeys(table["condition"]))
    moist_map = conditions_moisture(case, table)
    ver = None
    if verification is not None:
        ver = read_verification(verification, case.factor_names, conds, [moist_map.get(c) for c in conds])
    try:
        surface = load_surface(case, model)
    except InputError:
        if model is not None:
            raise
        surface = None  # no surrogate: the budget has no calibration/surrogate split
    attribution = None
    if budget > 0 or signatures is not None:
        from .campaign import attribute_case, design_rows

        design = None if design_runs is None else design_rows(
            case, design_runs, cache=out_dir / "design_runs.csv", progress=progress, simulator=simulator)
        attribution = attribute_case(case, table, ver, surface, out_dir, settings, signatures=signatures,
                                     design_runs=design, simulator=simulator, executor=executor, progress=progress)
        if ver is None:
            ver = attribution.pop("verification", None)
            if ver is None:
                raise InputError(f"diagnose: {attribution['verdict']}")
            verification = out_dir / "verify.csv"
        attribution.pop("verification", None)
    borrowed = {}
    if ver is not None:  # one verification run per condition has no SD of its own: borrow one
        sigma2 = getattr(getattr(surface, "model", None), "sigma2", None)
        resid = {} if sigma2 is None else {TARGET_OBSERVABLE: math.sqrt(float(sigma2))}
        sims, borrowed = borrow_single_run_sd(ver.sims, resid)
        ver = Verification(ver.points, sims)
    report = where_gap_lies(case, table, ver, surface)
    report["inputs"] = {"physical": str(physical_path), "verification": str(verification),
                        "model": None if model is None else str(model),
                        "surface": "model.json" if model else ("case ccd_results" if surface else None),
                        "budget": budget, "design_runs": None if design_runs is None else str(design_runs)}
    if borrowed:
        report["inputs"]["single_run_sd"] = borrowed
    if attribution is not None:
        report["attribution"] = _with_step1(attribution, report)
        report["conclusion"]["text"] += attribution_sentences(attribution)
    need = None
    if attribution is None:
        from .campaign import minimum_budget

        need = minimum_budget(case, settings, len(conds), make_verification=verification is None)
    report["verdict"] = verdict_of(report, minimum_budget=need)
    paths = write_gap_report(report, out_dir, case)
    paths["html"] = write_diagnosis_html(out_dir, case)
    return Diagnosis(report, paths)


def _with_step1(attribution: dict, report: dict) -> dict:
    """Steps 2–3's result with what step 1 adds to it: a note where step 1 found no significant gap, and
    beside a "no gap" verdict step 1's held-out gaps that are within the re-calibration's reach."""
    if report["conclusion"]["facts"]["significant_gap"] is False and attribution.get("kind") not in (
            "none_significant", "insufficient"):
        attribution["note"] = "step 1 found no significant gap on the budget's own tests"
    if attribution.get("kind") == "none_significant":
        attribution["within_recalibration"] = [
            o for o, pat in report["patterns"].items()
            if o != TARGET_OBSERVABLE and pat["total"]["verdict"] != "no significant gap"]
    return attribution


def _case_targets_path(case) -> Path:
    t = case.raw.get("targets")
    if isinstance(t, str):
        return case.directory / t
    raise InputError(f"{case.path}: targets = {plain(t)}; allowed: a CSV file name, or pass --physical")
