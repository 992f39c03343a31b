"""Step 1 of the diagnosis, where the gap lies: the gap budget, its pattern across conditions and along the heap.

Per condition and observable (:func:`gap_budget`): the total gap physical − verification simulation (Welch CI),
split by *step* into the calibration residual (target − surface prediction at the chosen point) and the
surrogate error (surface prediction − verification-simulation mean), and by *cause* into the noise floor
(standard errors of the physical mean, the simulation mean and the surface prediction) and the structural
remainder (what the noise cannot explain). Its pattern across conditions (:func:`gap_pattern`: constant
offset, trend with moisture, random) and along the heap (:func:`along_heap`: apex / flank / toe, left /
right); :func:`where_gap_lies` puts it together with the conclusion's facts and sentences. The angle's
surrogate is the fitted response surface (:class:`Surrogate`). Summary numbers only, no simulation. All angles
in degrees, lengths in metres.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any, Sequence

import numpy as np
import pandas as pd
import statsmodels.api as sm
from scipy import stats

from ..doe.design import actual_to_coded
from ..errors import InputError
from ..measure.heap import ZONES
from .observations import ALPHA, TARGET_OBSERVABLE, Verification, conditions_moisture


# ================================================================================ surface (the surrogate)
class Surrogate:
    """The angle surrogate as the diagnosis needs it: ``predict(coded) -> (mean, se of the mean)`` and
    ``gradient(coded)``, over a ``surface.SurfaceModel`` (the statistics stage)."""

    def __init__(self, model):
        self.model = model
        self.k = model.k

    def predict(self, coded: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        sf = self.model.prediction(np.atleast_2d(np.asarray(coded, float))).summary_frame()
        return sf["mean"].to_numpy(), sf["mean_se"].to_numpy()

    def gradient(self, coded: np.ndarray) -> np.ndarray:
        return np.asarray(self.model.gradient(np.atleast_2d(coded)), float)[0]

    @property
    def coefficients(self) -> dict[str, float]:
        return self.model.coded_coefficients()


def fit_surface_from_table(path: str | Path, case) -> Surrogate:
    """Quadratic angle surface (``surface.fit_file``) from a CCD table: the paper's per-run table (coded
    ``a, b, c`` and ``angle_mean``) or a results.csv."""
    from ..doe.surface import fit_file

    return Surrogate(fit_file(path, case))


def load_surface(case, model_path: str | Path | None = None) -> Surrogate:
    """The angle surrogate: ``model.json`` (``surface.SurfaceModel.from_json``) when given, else fitted from
    the case's CCD results (``[data] ccd_results``)."""
    from ..doe.surface import SurfaceModel

    if model_path is not None:
        if not Path(model_path).is_file():
            raise InputError(f"{model_path}: file not found")
        model = SurfaceModel.from_json(Path(model_path))
        model.require_factors(case.factor_names, model_path)
        return Surrogate(model)
    if "ccd_results" not in case.data:
        raise InputError(f"{case.path}: data.ccd_results = missing; allowed: a CCD results table, or pass --model")
    return fit_surface_from_table(case.data["ccd_results"], case)


# ============================================================================================= gap budget
def welch(m1: float, s1: float, n1: int, m2: float, s2: float, n2: int, alpha: float = ALPHA) -> dict:
    """Welch two-sample comparison from summaries: difference m1 − m2, its SE, df, CI and p-value."""
    v1 = s1 ** 2 / n1
    v2 = s2 ** 2 / n2
    se = math.sqrt(v1 + v2)
    den = (v1 ** 2 / (n1 - 1) if n1 > 1 else 0.0) + (v2 ** 2 / (n2 - 1) if n2 > 1 else 0.0)
    df = (v1 + v2) ** 2 / den if den > 0 else math.inf  # Welch–Satterthwaite
    d = m1 - m2
    tcrit = stats.t.ppf(1 - alpha / 2, df) if math.isfinite(df) else stats.norm.ppf(1 - alpha / 2)
    if se > 0 and n1 > 1 and n2 > 1 and math.isfinite(df):
        p = stats.ttest_ind_from_stats(m1, s1, n1, m2, s2, n2, equal_var=False).pvalue
    elif se > 0:  # a side with one value and a known SD (pooled): its variance is taken as known
        p = 2 * (stats.t.sf(abs(d) / se, df) if math.isfinite(df) else stats.norm.sf(abs(d) / se))
    else:
        p = 0.0 if d != 0 else 1.0
    return {"diff": d, "se": se, "df": df, "ci_low": d - tcrit * se, "ci_high": d + tcrit * se, "p": float(p),
            "t_crit": float(tcrit)}


def _soft(x: float, band: float) -> float:
    """The part of ``x`` outside ±band (0 inside): what the noise cannot explain."""
    return math.copysign(max(abs(x) - band, 0.0), x)


def gap_budget(physical: pd.DataFrame, sims: pd.DataFrame, predictions: pd.DataFrame | None = None,
               targets: pd.DataFrame | None = None, alpha: float = ALPHA) -> pd.DataFrame:
    """Gap budget per condition and observable.

    Parameters
    ----------
    physical, sims
        Long tables ``condition, observable, mean, sd, n`` (physical tests; verification simulations).
    predictions
        Optional ``condition, observable, pred, pred_se``: the surrogate's prediction (and the SE of that
        mean) at the chosen point, for calibrated observables.
    targets
        Optional ``condition, observable, target``: what the calibration aimed at (default: physical mean).

    Returns
    -------
    DataFrame, one row per (condition, observable) present in both tables, with
    ``total`` = physical − simulation and its Welch ``total_se, total_df, total_ci_low/high, total_p``;
    by step: ``target_offset`` (physical − target), ``calibration_residual`` (target − prediction),
    ``surrogate_error`` (prediction − simulation) — they add up to ``total``;
    by cause: ``se_physical, se_sim, se_pred``, ``noise_band`` (t × the combined SE of the
    physical/simulation/prediction means) and ``structural_remainder`` = the part of (total − calibration
    residual) outside the noise band (0 inside); ``structural_p`` its p-value; ``location`` the step that
    carries a significant gap (calibration | surrogate | structural | none).
    """
    keys = ["condition", "observable"]
    m = physical.merge(sims, on=keys, suffixes=("_phys", "_sim"))
    # a side with one value and sd 0 has an unknown SE: such a cell cannot be tested
    m = m[((m["n_phys"] >= 2) | (m["sd_phys"] > 0)) & ((m["n_sim"] >= 2) | (m["sd_sim"] > 0))]
    m = m[np.isfinite(m["mean_phys"]) & np.isfinite(m["mean_sim"])].reset_index(drop=True)
    if predictions is not None and not predictions.empty:
        m = m.merge(predictions[keys + ["pred", "pred_se"]], on=keys, how="left")
    else:
        m["pred"], m["pred_se"] = np.nan, np.nan
    if targets is not None and not targets.empty:
        m = m.merge(targets[keys + ["target"]], on=keys, how="left")
    else:
        m["target"] = np.nan
    rows = []
    for _, r in m.iterrows():
        w = welch(r["mean_phys"], r["sd_phys"], int(r["n_phys"]), r["mean_sim"], r["sd_sim"], int(r["n_sim"]),
                  alpha)
        se_p = r["sd_phys"] / math.sqrt(r["n_phys"])
        se_s = r["sd_sim"] / math.sqrt(r["n_sim"])
        has_pred = np.isfinite(r["pred"])
        target = r["target"] if np.isfinite(r["target"]) else r["mean_phys"]
        calib = (target - r["pred"]) if has_pred else 0.0
        surr = (r["pred"] - r["mean_sim"]) if has_pred else np.nan
        offset = r["mean_phys"] - target if has_pred else 0.0
        se_pred = float(r["pred_se"]) if has_pred and np.isfinite(r["pred_se"]) else 0.0
        # what remains once the calibration residual is taken out: simulation at the calibrated point vs reality
        rem = w["diff"] - calib
        se_rem = math.sqrt(w["se"] ** 2 + se_pred ** 2) if has_pred else w["se"]
        band = w["t_crit"] * se_rem
        rem_p = float(2 * stats.t.sf(abs(rem) / se_rem, w["df"])) if se_rem > 0 else float(rem == 0)
        surr_se = math.sqrt(se_pred ** 2 + se_s ** 2)
        surr_p = (float(2 * stats.t.sf(abs(surr) / surr_se, max(int(r["n_sim"]) - 1, 1)))
                  if has_pred and surr_se > 0 else np.nan)
        if not (w["p"] < alpha or rem_p < alpha):
            location = "none"
        elif not has_pred:
            location = "structural"  # nothing calibrated this observable: the model's own gap
        else:
            location = "calibration" if abs(calib) >= abs(surr) else "surrogate"
        rows.append({
            "condition": r["condition"], "observable": r["observable"],
            "physical_mean": r["mean_phys"], "physical_sd": r["sd_phys"], "physical_n": int(r["n_phys"]),
            "sim_mean": r["mean_sim"], "sim_sd": r["sd_sim"], "sim_n": int(r["n_sim"]),
            "target": target if has_pred else np.nan, "pred": r["pred"], "pred_se": se_pred if has_pred else np.nan,
            "total": w["diff"], "total_se": w["se"], "total_df": w["df"], "total_ci_low": w["ci_low"],
            "total_ci_high": w["ci_high"], "total_p": w["p"],
            "target_offset": offset, "calibration_residual": calib, "surrogate_error": surr,
            "surrogate_se": surr_se if has_pred else np.nan, "surrogate_p": surr_p,
            "se_physical": se_p, "se_sim": se_s, "se_pred": se_pred if has_pred else np.nan,
            "noise_band": band, "structural_remainder": _soft(rem, band), "structural_p": rem_p,
            "location": location,
        })
    return pd.DataFrame(rows)


# ============================================================================================ gap pattern
#: the verdict of a significant gap measured at one condition only: its pattern (constant, trend, random)
#: cannot be judged
ONE_CONDITION = "gap at the only condition, pattern not judged"


def _pattern_tests(p: dict) -> str:
    """The pattern's test p-values as a clause, saying which ones these conditions cannot give."""
    if p.get("n_conditions", 0) < 2:
        return "a pattern needs 2 or more conditions, a trend 3 with different moistures"
    trend = f"trend p = {p['lr_p']:.2f}" if "lr_p" in p else \
        "trend not testable: needs 3 or more conditions with different moistures"
    return f"{trend}, heterogeneity p = {p['q_p']:.2f}"


def gap_pattern(values: Sequence[float], ses: Sequence[float], moisture: Sequence[float] | None = None,
                alpha: float = ALPHA) -> dict:
    """Pattern of one observable's per-condition gap across conditions.

    Inverse-variance weighted fits with the standard errors taken as known: the constant model (weighted mean
    offset, z test against zero), the linear trend in moisture (slope z test and the likelihood-ratio /
    extra-sum-of-squares test of linear vs constant), and Cochran's Q (are the conditions more scattered
    around the constant than their SEs allow?). A trend is reported only when the line also fits (its residual
    Q is within the SEs); scatter beyond the SEs otherwise is "random". Verdict: ``no significant gap`` | ``constant offset`` |
    ``trend with moisture`` | ``random (condition-specific)`` — or, from a single condition, whose gap says
    nothing about a pattern across conditions, :data:`ONE_CONDITION` (or no significant gap).
    """
    y = np.asarray(values, float)
    se = np.asarray(ses, float)
    ok = np.isfinite(y) & np.isfinite(se) & (se > 0)
    y, se = y[ok], se[ok]
    x = None if moisture is None else np.asarray(moisture, float)[ok]
    out: dict[str, Any] = {"n_conditions": int(y.size)}
    if y.size == 0:
        out["verdict"] = "no data"
        return out
    w = 1.0 / se ** 2
    mean = float(np.sum(w * y) / np.sum(w))
    mean_se = float(1.0 / math.sqrt(np.sum(w)))
    z = mean / mean_se
    q_const = float(np.sum(w * (y - mean) ** 2))
    df_const = y.size - 1
    p_q = float(stats.chi2.sf(q_const, df_const)) if df_const > 0 else 1.0
    out.update({
        "offset": mean, "offset_se": mean_se, "offset_ci": [mean - 1.96 * mean_se, mean + 1.96 * mean_se],
        "offset_z": z, "offset_p": float(2 * stats.norm.sf(abs(z))),
        "cochran_q": q_const, "q_df": df_const, "q_p": p_q,
        "aic_constant": q_const + 2 * 1,
    })
    trend_p = 1.0
    if x is not None and np.isfinite(x).all() and y.size >= 3 and np.ptp(x) > 0:
        X = np.column_stack([np.ones_like(x), x])
        fit = sm.WLS(y, X, weights=w).fit(cov_type="fixed scale")  # the SEs known: scale 1
        beta = fit.params
        q_lin = float(np.sum(w * (y - X @ beta) ** 2))
        slope_se = float(fit.bse[1])
        lr = q_const - q_lin  # chi2(1) under the constant model (known variances)
        trend_p = float(stats.chi2.sf(lr, 1))
        out.update({
            "slope_per_percent": float(beta[1]), "slope_se": slope_se, "slope_p": float(
                2 * stats.norm.sf(abs(beta[1]) / slope_se)),
            "intercept": float(beta[0]), "q_linear": q_lin, "lr_linear_vs_constant": lr,
            "lr_p": trend_p, "aic_linear": q_lin + 2 * 2,
            "preferred_model": "linear" if q_lin + 4 < q_const + 2 else "constant",
        })
    else:
        out["preferred_model"] = "constant"
    lin_fits = "q_linear" in out and (y.size <= 2 or stats.chi2.sf(out["q_linear"], y.size - 2) >= alpha)
    if "q_linear" in out:
        out["q_linear_p"] = float(stats.chi2.sf(out["q_linear"], y.size - 2)) if y.size > 2 else 1.0
    if y.size == 1:  # one condition: its offset can be tested, a pattern across conditions cannot
        verdict = ONE_CONDITION if out["offset_p"] < alpha else "no significant gap"
    elif trend_p < alpha and lin_fits:
        verdict = "trend with moisture"
    elif p_q < alpha:
        verdict = "random (condition-specific)"
    elif out["offset_p"] < alpha:
        verdict = "constant offset"
    else:
        verdict = "no significant gap"
    out["verdict"] = verdict
    return out


def along_heap(budget: pd.DataFrame, alpha: float = ALPHA) -> dict:
    """Pattern of the gap along the heap: apex / flank / toe zones and left / right sides.

    Uses the rows of ``budget`` (see :func:`gap_budget`) for the zone angles and the side angles; for each
    pooled over conditions (inverse-variance) and, for left/right, the test of their difference.
    Returns an empty dict when no such observables exist.
    """
    out: dict[str, Any] = {}

    def pooled(obs):
        b = budget[budget["observable"] == obs]
        if b.empty:
            return None
        w = 1.0 / np.maximum(b["total_se"].to_numpy(float), 1e-12) ** 2
        m = float(np.sum(w * b["total"]) / np.sum(w))
        se = float(1 / math.sqrt(np.sum(w)))
        return {"gap": m, "se": se, "p": float(2 * stats.norm.sf(abs(m) / se)), "n_conditions": len(b)}

    zones = {z: pooled(o) for z, o in ZONES.items()}
    zones = {z: v for z, v in zones.items() if v is not None}
    if zones:
        out["zones"] = zones
        if len(zones) >= 2:
            g = np.array([v["gap"] for v in zones.values()])
            s = np.array([v["se"] for v in zones.values()])
            w = 1 / s ** 2
            mu = np.sum(w * g) / np.sum(w)
            q = float(np.sum(w * (g - mu) ** 2))
            out["zones_differ_p"] = float(stats.chi2.sf(q, len(g) - 1))
            out["zones_verdict"] = ("the gap differs along the heap (largest at "
                                    f"{max(zones, key=lambda z: abs(zones[z]['gap']))})"
                                    if out["zones_differ_p"] < alpha else "the gap is uniform along the heap")
    left, right = pooled("angle_left_deg"), pooled("angle_right_deg")
    if left and right:
        d = left["gap"] - right["gap"]
        se = math.hypot(left["se"], right["se"])
        p = float(2 * stats.norm.sf(abs(d) / se)) if se > 0 else 1.0
        out["sides"] = {"left": left, "right": right, "left_minus_right": d, "se": se, "p": p,
                        "verdict": "asymmetric (left ≠ right)" if p < alpha else "symmetric"}
    return out


# ============================================================================== step 1: where the gap lies
def chosen_point_predictions(surface, points: pd.DataFrame, case) -> pd.DataFrame:
    """Surface prediction (and its SE) of the target observable at each condition's chosen point, coded as
    the surface codes its factors (a model.json fitted on other levels than the case's codes them its way)."""
    model = getattr(surface, "model", None)
    names = [f.name for f in getattr(model, "factors", ())]
    if names and all(n in points.columns for n in names):
        coded = model.to_coded(points[names].astype(float))
    else:
        coded = actual_to_coded(points, case.factors).to_numpy(float)
    mean, se = surface.predict(coded)
    return pd.DataFrame({"condition": points["condition"].to_numpy(), "observable": TARGET_OBSERVABLE,
                         "pred": mean, "pred_se": se})


def where_gap_lies(case, physical: pd.DataFrame, verification: Verification, surface=None,
                   alpha: float = ALPHA) -> dict:
    """Step 1 on summary numbers: the gap budget, its pattern across conditions and along the heap, and
    a plain-language conclusion computed from them."""
    preds = targets = None
    if surface is not None:
        preds = chosen_point_predictions(surface, verification.points, case)
        if "target_angle_deg" in verification.points.columns:
            targets = pd.DataFrame({"condition": verification.points["condition"],
                                    "observable": TARGET_OBSERVABLE,
                                    "target": verification.points["target_angle_deg"]})
    budget = gap_budget(physical, verification.sims, preds, targets, alpha)
    if budget.empty:
        raise InputError("diagnose: no (condition, observable) pair is present in both the physical data "
                         "and the verification simulations")
    moist = conditions_moisture(case, physical)
    patterns = {}
    for obs, b in budget.groupby("observable", sort=False):
        x = [moist.get(c, np.nan) for c in b["condition"]]
        x = x if np.isfinite(x).all() else None
        patterns[obs] = {"total": gap_pattern(b["total"], b["total_se"], x, alpha)}
        if b["pred"].notna().all():
            patterns[obs]["surrogate_error"] = gap_pattern(b["surrogate_error"], b["surrogate_se"], x, alpha)
            patterns[obs]["calibration_residual"] = gap_pattern(b["calibration_residual"],
                                                                b["pred_se"].clip(lower=1e-9), x, alpha)
    heap = along_heap(budget, alpha)
    return {"budget": budget, "patterns": patterns, "along_heap": heap,
            "conclusion": conclude(budget, patterns, heap, alpha), "moisture": moist}


def conclude(budget: pd.DataFrame, patterns: dict, heap: dict, alpha: float = ALPHA) -> dict:
    """Plain-language findings computed from the budget and the patterns (nothing hard-coded)."""
    lines: list[str] = []
    facts: dict[str, Any] = {}
    b = budget[budget["observable"] == TARGET_OBSERVABLE]
    p = patterns.get(TARGET_OBSERVABLE, {})
    if not b.empty and b["pred"].notna().all():
        cr = p["calibration_residual"]
        se_max = float(b["pred_se"].max())
        facts["surface_predicts_targets"] = bool(abs(cr["offset"]) <= 2 * cr["offset_se"] + 1e-9 and
                                                 (b["calibration_residual"].abs() <= 2 * b["pred_se"] + 0.05).all())
        facts["max_abs_calibration_residual_deg"] = float(b["calibration_residual"].abs().max())
        lines.append(
            ("The surface predicts the targets: " if facts["surface_predicts_targets"] else
             "The surface does NOT reproduce the targets: ") +
            f"|target − prediction| ≤ {facts['max_abs_calibration_residual_deg']:.2f}° "
            f"(prediction SE ≤ {se_max:.2f}°).")
        se_ = p["surrogate_error"]
        above = -b["surrogate_error"]  # simulation − prediction
        facts["sim_minus_surface_deg"] = {c: float(v) for c, v in zip(b["condition"], above)}
        facts["sim_minus_surface_mean_deg"] = float(-se_["offset"])
        facts["sim_minus_surface_ci_deg"] = sorted([-se_["offset_ci"][0], -se_["offset_ci"][1]])
        facts["surrogate_pattern"] = se_["verdict"]
        facts["sim_replicate_sd_deg"] = {c: float(v) for c, v in zip(b["condition"], b["sim_sd"])}
        facts["sim_replicate_se_deg"] = {c: float(v) for c, v in zip(b["condition"], b["se_sim"])}
        facts["offset_over_replicate_sd"] = float(abs(se_["offset"]) / b["sim_sd"].mean())
        facts["offset_z"] = float(se_["offset_z"])
        facts["all_conditions_same_sign"] = bool((np.sign(above) == np.sign(above.mean())).all())
        # one sign for every number of a sentence: surface − simulation (negative: the simulations sit above)
        facts["surface_minus_sim_mean_deg"] = float(se_["offset"])
        facts["surface_minus_sim_ci_deg"] = [float(se_["offset_ci"][0]), float(se_["offset_ci"][1])]
        lines.append(
            f"Surface − verification simulations: {se_['offset']:+.2f}° (95% CI {se_['offset_ci'][0]:+.2f}"
            f" to {se_['offset_ci'][1]:+.2f}°; negative: the simulations sit above the surface); per condition "
            + ", ".join(f"{c}: {-v:+.2f}°" for c, v in facts["sim_minus_surface_deg"].items())
            + f"; pattern: {se_['verdict']} ({_pattern_tests(se_)}).")
        lines.append(
            f"The offset is {facts['offset_over_replicate_sd']:.1f}× the simulation replicate SD "
            f"(mean {b['sim_sd'].mean():.2f}°) and z = {se_['offset_z']:+.1f} against zero with the combined SEs.")
        tot = p["total"]
        facts["total_gap_pattern"] = tot["verdict"]
        facts["total_gap_mean_deg"] = float(tot["offset"])
        if facts["surface_predicts_targets"] and se_["verdict"] in ("constant offset", ONE_CONDITION):
            facts["location"] = f"surrogate→simulation ({se_['verdict']})"
        elif not facts["surface_predicts_targets"] and cr["verdict"] != "no significant gap":
            facts["location"] = "calibration (targets not reached)"
        elif se_["verdict"] in ("trend with moisture", "random (condition-specific)"):
            facts["location"] = f"surrogate→simulation ({se_['verdict']})"
        elif tot["verdict"] == "no significant gap":
            facts["location"] = "none (within noise)"
        else:
            facts["location"] = f"structural ({tot['verdict']})"
        lines.append(f"So the gap lies in: {facts['location']}.")
    for obs, pat in patterns.items():
        if obs == TARGET_OBSERVABLE and "surrogate_error" in pat:
            continue  # told above, step by step
        t = pat["total"]
        lines.append(f"{obs}: gap {t['offset']:+.4g} ± {t['offset_se']:.2g} ({t['verdict']}).")
    if heap.get("zones_verdict"):
        lines.append(heap["zones_verdict"] + ".")
    if heap.get("sides"):
        lines.append(f"Left vs right: {heap['sides']['verdict']} (p = {heap['sides']['p']:.2f}).")
    if set(budget["observable"]) == {TARGET_OBSERVABLE}:
        lines.append("Only the angle is measured: after re-calibration every candidate effect meets the target "
                     "angle, so none can be told apart from these data; measure heap height, base diameter or the "
                     "boundary profile (and both sides) to attribute the gap (diagnose --budget).")
    any_sig = bool((budget["total_p"] < alpha).any() or (budget["structural_p"] < alpha).any())
    pooled_sig = any(pat["total"].get("offset_p", 1) < alpha or pat["total"].get("q_p", 1) < alpha
                     for pat in patterns.values())
    facts["significant_gap"] = bool(any_sig or pooled_sig)
    return {"facts": facts, "text": lines}



