"""The HTML report of a calibration folder: what the paper shows as Tables 3–5 and Figures 4–6, generated.

The report is built from the plain files the stages wrote (design.csv, results.csv, model.json, anova.csv,
solutions.csv, verify.csv, iterations.csv, runs/*/heap.png, diagnosis/gap_report.json), so it can be
re-made at any time with ``cotton-calib report FOLDER``. Figures are written as PNG into ``FOLDER/figures``
and embedded (base64) into one self-contained ``report.html``.
"""

from __future__ import annotations

import base64
import datetime as _dt
import json
from dataclasses import dataclass, field
from pathlib import Path

import jinja2
import numpy as np
import pandas as pd

from .. import TEMPLATES, __version__
from ..errors import InputError, OptimizeError
from ..files import ensure_dir, read_csv, write_text_atomic

#: the files a report is made of (at least one must be in the folder)
STAGE_FILES = ("design.csv", "results.csv", "anova.csv", "model.json", "solutions.csv", "verify.csv",
               "diagnosis/gap_report.json")


@dataclass
class Section:
    id: str
    title: str
    paragraphs: list[str] = field(default_factory=list)
    tables: list[dict] = field(default_factory=list)
    figures: list[dict] = field(default_factory=list)
    pre: str = ""

    def table(self, df: pd.DataFrame, caption: str = "", floatfmt: str = "{:.4g}") -> None:
        html = df.to_html(index=False, border=0, na_rep="", float_format=lambda v: floatfmt.format(v))
        self.tables.append({"caption": caption, "html": html})

    def figure(self, path: Path | None, caption: str) -> None:
        if path is not None and Path(path).is_file() and Path(path).stat().st_size > 0:
            data = base64.b64encode(Path(path).read_bytes()).decode("ascii")
            self.figures.append({"caption": caption, "data": data})


def _read_csv(path: Path) -> pd.DataFrame | None:
    return read_csv(path, allow_empty=True) if path.is_file() else None


def _read_json(path: Path) -> dict:
    """A JSON object a stage wrote; ``InputError`` naming the file if it is not one."""
    try:
        doc = json.loads(path.read_text())
    except (ValueError, UnicodeDecodeError) as exc:
        raise InputError(f"{path}: not valid JSON ({str(exc).splitlines()[0]})") from None
    if not isinstance(doc, dict):
        raise InputError(f"{path}: a JSON {type(doc).__name__}; allowed: the JSON object a stage writes")
    return doc


def _stats_figures(model_path: Path, fig_dir: Path, section: Section, solutions: pd.DataFrame | None) -> None:
    """Response-surface figures (paper Figs. 4–6 and diagnostics) via ``report_stats``."""
    from . import figures as report_stats
    from ..doe.surface import SurfaceModel

    model = SurfaceModel.from_json(model_path)
    fig_dir.mkdir(parents=True, exist_ok=True)
    plots = [
        ("plot_single_factor", "effects.png", "Single-factor effects, the other factors at centre (cf. Fig. 4)"),
        ("plot_interactions", "interactions.png", "Interaction contours ab, ac, bc (cf. Figs. 5–6)"),
        ("plot_predicted_vs_actual", "predicted_vs_actual.png", "Predicted vs actual"),
        ("plot_residuals_vs_predicted", "residuals.png", "Residuals vs predicted"),
        ("plot_normal_residuals", "normal_residuals.png", "Normal plot of residuals"),
    ]
    for fname, png, caption in plots:
        fn = getattr(report_stats, fname, None)
        if fn is not None:
            section.figure(fn(model, fig_dir / png), caption)
    if solutions is not None and hasattr(report_stats, "plot_solution_set"):
        for i, row in solutions.iterrows():
            target = float(row.get("target_deg", row.get("target", np.nan)))
            if not np.isfinite(target):
                continue
            png = fig_dir / f"solution_set_{i + 1}.png"
            sd = float(row.get("target_sd_deg", 0.0) or 0.0)
            caption = f"Solution set for {row.get('condition', '')}: {target:.2f}°"
            try:
                fig = report_stats.plot_solution_set(model, png, target=target, sd=sd)
            except OptimizeError:  # unreachable target: show where the closest reachable angle was solved
                solved = float(row.get("predicted_deg", np.nan))
                if not np.isfinite(solved):
                    continue
                fig = report_stats.plot_solution_set(model, png, target=solved, sd=0.0)
                caption += (f" — NOT reachable inside the bounds; level set of the closest reachable angle "
                            f"{solved:.2f}°, the point that was verified")
            section.figure(fig, caption)


def _verification_figure(verify: pd.DataFrame, path: Path) -> Path:
    """Verification means ± sd against the physical targets, one pair of bars per condition."""
    from ..plots import pyplot

    plt = pyplot()

    fig, ax = plt.subplots(figsize=(7, 4))
    x = np.arange(len(verify))
    ax.bar(x - 0.2, verify["target_deg"], 0.4, yerr=verify.get("target_sd_deg"), capsize=4,
           label="physical test", color="#8fb996")
    ax.bar(x + 0.2, verify["verify_mean_deg"], 0.4, yerr=verify.get("verify_sd_deg"), capsize=4,
           label="verification simulation", color="#3d6fa8")
    ax.set_xticks(x, verify["condition"], rotation=15)
    ax.set_ylabel("repose angle (°)")
    lo = float(np.nanmin([verify["target_deg"].min(), verify["verify_mean_deg"].min()]))
    ax.set_ylim(max(0.0, lo - 8), None)
    ax.legend()
    ax.set_title("Verification at the calibrated parameters")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def build_report(folder: str | Path, out: str | Path | None = None, title: str | None = None) -> Path:
    """Write ``report.html`` (and PNG figures) for a calibration folder; return the HTML path."""
    folder = Path(folder)
    if not folder.is_dir():
        raise InputError(f"{folder}: not a calibration folder (run 'cotton-calib calibrate' first)")
    if not any((folder / name).is_file() for name in STAGE_FILES):
        raise InputError(f"{folder}: nothing to report (none of {', '.join(STAGE_FILES)}); allowed: a folder "
                         f"that 'calibrate', 'run', 'fit' or 'optimize' wrote to")
    fig_dir = ensure_dir(folder / "figures")
    meta = _read_json(folder / "calibration.json") if (folder / "calibration.json").is_file() else {}
    warnings: list[str] = list(meta.get("warnings", []))
    design = _read_csv(folder / "design.csv")
    solutions = _read_csv(folder / "solutions.csv")
    sections = [s for s in (_design_section(design), _results_section(folder, design),
                            _surface_section(folder, fig_dir, solutions, warnings), _solutions_section(solutions),
                            _verification_section(folder, fig_dir)) if s is not None] + _diagnosis_section(folder)
    env = jinja2.Environment(loader=jinja2.FileSystemLoader(str(TEMPLATES)), undefined=jinja2.StrictUndefined,
                             autoescape=jinja2.select_autoescape(["html", "j2"]))
    html = env.get_template("report.html.j2").render(
        title=title or meta.get("case_name", folder.name),
        generated=_dt.datetime.now().strftime("%Y-%m-%d %H:%M"),
        version=__version__,
        case_hash=meta.get("case_hash", ""),
        folder=str(folder),
        summary=list(meta.get("summary", [])),
        warnings=warnings,
        sections=sections,
    )
    out = Path(out) if out else folder / "report.html"
    return write_text_atomic(out, html)


def _design_section(design: pd.DataFrame | None) -> Section | None:
    if design is None:
        return None
    s = Section("design", "Design (central composite)")
    s.paragraphs.append(f"{len(design)} design points; the coded and actual factor values of each run.")
    s.table(design)
    return s


def _results_section(folder: Path, design: pd.DataFrame | None) -> Section | None:
    """The simulated angles per design run (mean ± sd over replicates), the failures and a few heaps."""
    results = _read_csv(folder / "results.csv")
    if results is None:
        return None
    s = Section("results", "Simulated repose angles (cf. Table 3)")
    ok = results[results["status"] == "ok"] if "status" in results else results
    failed = len(results) - len(ok)
    s.paragraphs.append(f"{len(results)} simulations, {len(ok)} ok, {failed} failed.")
    if "angle_deg" in ok and "run_id" in ok:
        agg = ok.groupby("run_id").agg(angle_mean_deg=("angle_deg", "mean"), angle_sd_deg=("angle_deg", "std"),
                                       n=("angle_deg", "size")).reset_index()
        if design is not None:
            agg = design.merge(agg, on="run_id", how="left")
        s.table(agg, "Per design run: mean ± sd over replicates")
    if failed:
        cols = [c for c in ("sim_id", "status", "reason") if c in results]
        s.table(results[results["status"] != "ok"][cols], "Failed simulations and their reasons")
    for h in sorted(folder.glob("runs/*/heap.png"))[:4]:
        s.figure(h, f"Heap {h.parent.name}: boundary and fitted flanks")
    return s


def _surface_section(folder: Path, fig_dir: Path, solutions: pd.DataFrame | None, warnings: list[str]
                     ) -> Section | None:
    """The ANOVA, fit statistics, both equations and the response-surface figures (a figure that cannot be
    drawn is a warning, never a lost report)."""
    anova = _read_csv(folder / "anova.csv")
    model_path = folder / "model.json"
    if anova is None and not model_path.is_file():
        return None
    s = Section("anova", "Response surface and ANOVA (cf. Table 4, Eq. 3)")
    if anova is not None:
        shown = anova.copy()
        if "p_value" in shown:
            shown["p_value"] = [("< 0.0001" if v < 1e-4 else f"{v:.4f}") if pd.notna(v) else ""
                                for v in pd.to_numeric(shown["p_value"], errors="coerce")]
        s.table(shown, "ANOVA of the quadratic model (Type III sums of squares)")
    if model_path.is_file():
        m = _read_json(model_path)
        stats = m.get("fit_statistics") or m.get("statistics") or {}
        if stats:
            s.table(pd.DataFrame([{"statistic": k, "value": v} for k, v in stats.items()]), "Fit statistics")
        s.pre = "\n".join(f"{label}: {m[k]}" for label, k in (("coded", "equation_coded"),
                                                             ("actual units", "equation_actual")) if m.get(k))
        try:
            _stats_figures(model_path, fig_dir, s, solutions)
        except Exception as exc:  # a figure must never lose the report
            warnings.append(f"statistics figures not drawn: {exc}")
    return s


def _solutions_section(solutions: pd.DataFrame | None) -> Section | None:
    if solutions is None:
        return None
    s = Section("solutions", "Calibrated parameters per target (cf. Eq. 8)")
    s.paragraphs.append(
        "One target angle against three parameters has a whole surface of solutions: the table gives the "
        "chosen point by the stated rule, and each parameter's range over the solution set inside the bounds "
        "and over target ± sd.")
    s.table(solutions)
    return s


def _verification_section(folder: Path, fig_dir: Path) -> Section | None:
    verify = _read_csv(folder / "verify.csv")
    if verify is None:
        return None
    iterations = _read_csv(folder / "iterations.csv")
    s = Section("verification", "Verification (cf. Table 5)")
    s.table(verify, "Verification simulations at the chosen parameters (final iteration)")
    if {"target_deg", "verify_mean_deg", "condition"} <= set(verify.columns):
        s.figure(_verification_figure(verify, fig_dir / "verification.png"), "Verification vs physical test")
    if iterations is not None:
        s.table(iterations, "Every iteration of the verify → refit → re-optimise loop")
    return s


def _diagnosis_section(folder: Path) -> list[Section]:
    """The gap diagnosis of a calibration folder (``folder/diagnosis``), as :func:`diagnosis_sections`."""
    return diagnosis_sections(folder / "diagnosis")


#: the diagnosis' plots shown beside its verdict; the others go with the details
_VERDICT_PLOTS = (("gap_budget.png", "Gap budget per condition and observable (physical − simulation; grey: "
                   "the noise band)"),
                  ("detectability.png", "What the structural test detects: per candidate the magnitude found "
                   "with 80 % power, per plan of heaps and simulations"))


def diagnosis_sections(diag_dir: Path) -> list[Section]:
    """The diagnosis written to ``diag_dir`` (``gap_report.json`` and its plots): the verdict with the
    gap-budget and detectability plots, then the details (the conclusion, the budget table, the other
    plots). Empty when there is no diagnosis."""
    gap = Path(diag_dir) / "gap_report.json"
    if not gap.is_file():
        return []
    rep = _read_json(gap)
    head = Section("diagnosis", "Sim-to-real gap: verdict")
    head.pre = "\n".join((rep.get("verdict") or {}).get("lines", [])) if isinstance(rep.get("verdict"), dict) else ""
    shown = set()
    for png, caption in _VERDICT_PLOTS:
        head.figure(Path(diag_dir) / png, caption)
        shown.add(png)
    s = Section("diagnosis-details", "Sim-to-real gap: details")
    conclusion = rep.get("conclusion", {})
    for line in conclusion.get("text", []) if isinstance(conclusion, dict) else []:
        s.paragraphs.append(str(line))
    if rep.get("budget"):
        cols = ["condition", "observable", "physical_mean", "sim_mean", "pred", "total", "total_ci_low",
                "total_ci_high", "calibration_residual", "surrogate_error", "noise_band",
                "structural_remainder", "location"]
        budget = pd.DataFrame(rep["budget"])
        s.table(budget[[c for c in cols if c in budget]], "Gap budget per condition and observable "
                "(physical − simulation, degrees)")
    for png in sorted(Path(diag_dir).glob("*.png")):
        if png.name not in shown:
            s.figure(png, png.stem.replace("_", " "))
    return [head, s]


def build_diagnosis_report(diag_dir: str | Path, out: str | Path, title: str | None = None) -> Path:
    """A self-contained HTML page of one diagnosis (:func:`diagnosis_sections`); return its path."""
    diag_dir = Path(diag_dir)
    sections = diagnosis_sections(diag_dir)
    if not sections:
        raise InputError(f"{diag_dir}: gap_report.json missing; allowed: a folder diagnose wrote to")
    rep = _read_json(diag_dir / "gap_report.json")
    env = jinja2.Environment(loader=jinja2.FileSystemLoader(str(TEMPLATES)), undefined=jinja2.StrictUndefined,
                             autoescape=jinja2.select_autoescape(["html", "j2"]))
    html = env.get_template("report.html.j2").render(
        title=f"diagnosis — {title or rep.get('case') or diag_dir.name}",
        generated=_dt.datetime.now().strftime("%Y-%m-%d %H:%M"), version=__version__,
        case_hash=rep.get("case_hash") or "", folder=str(diag_dir), summary=[], warnings=[], sections=sections)
    return write_text_atomic(Path(out), html)
