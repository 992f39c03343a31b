"""The sim-to-real gap: where it lies, which unmodelled effect causes it, how far it shrinks.

Three layers, each usable alone:

1. **Gap budget** (:func:`gap_budget`, :func:`gap_pattern`, :func:`where_gap_lies`): per condition and
   observable, the total gap physical − verification simulation (Welch CI), split by *step* into the
   calibration residual (target − surface prediction at the chosen point) and the surrogate error (surface
   prediction − verification-simulation mean), and by *cause* into the noise floor (standard errors of the
   physical mean, the simulation mean and the surface prediction) and the structural remainder (what the
   noise cannot explain). Its pattern across conditions (constant offset / trend with moisture / random) and
   along the heap (apex / flank / toe, left / right).
2. **Attribution** (:func:`local_linear_surrogate`, :func:`attribute`): pure functions over signature tables.
   Each candidate effect's magnitude is fitted to the observed gaps with the base parameters re-calibrated so
   the target angle is still met; effects are ranked by the held-out gap they explain (leave-one-condition-
   out), with bootstrap uncertainties over replicates, and honest verdicts.
3. **Simulation driver** (:func:`run_signatures`, :func:`diagnose_case`): spends a simulation budget through
   :mod:`cotton_calib.runner` to measure the signatures and the verification runs.

All angles in degrees, lengths in metres. See ``docs/diagnose.md``.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable, Sequence

import numpy as np
import pandas as pd
from scipy import stats

from . import __version__
from .errors import InputError

SCHEMA_VERSION = 1
ALPHA = 0.05

#: Observables the diagnosis knows, with their unit. Profile zone angles come from ``profile.csv``.
OBSERVABLES: dict[str, str] = {
    "angle_deg": "deg",
    "angle_left_deg": "deg",
    "angle_right_deg": "deg",
    "height_m": "m",
    "base_diameter_m": "m",
    "apex_angle_deg": "deg",
    "flank_angle_deg": "deg",
    "toe_angle_deg": "deg",
    "discharge_time_s": "s",
    "bulk_density_kg_m3": "kg/m3",
}
TARGET_OBSERVABLE = "angle_deg"
LONG_COLUMNS = ("condition", "observable", "mean", "sd", "n")


# =========================================================================================== input tables
def read_physical(path: str | Path) -> pd.DataFrame:
    """Read physical data as a long table ``condition, observable, mean, sd, n[, moisture]``.

    Accepts the documented long format, the wide per-condition angle file
    (``condition, angle_mean, angle_sd, n[, moisture]``, as ``cases/*/physical.csv``), or per-photo rows as
    ``measure-photo`` writes them (``condition, angle_deg, angle_left_deg, …``; summarised per condition).
    """
    path = Path(path)
    df = _read_csv(path)
    if {"observable", "mean"} <= set(df.columns):
        return _check_long(df, path)
    if {"condition", "angle_mean", "angle_sd", "n"} <= set(df.columns):
        out = pd.DataFrame({
            "condition": df["condition"].astype(str),
            "observable": TARGET_OBSERVABLE,
            "mean": df["angle_mean"],
            "sd": df["angle_sd"],
            "n": df["n"],
        })
        if "moisture" in df.columns:
            out["moisture"] = df["moisture"]
        return _check_long(out, path)
    if "condition" in df.columns and TARGET_OBSERVABLE in df.columns:  # per-photo rows (measure-photo)
        df["condition"] = df["condition"].astype(str)
        out = summarize_replicates(df, ("condition",))
        if "moisture" in df.columns:
            out["moisture"] = out["condition"].map(df.groupby("condition")["moisture"].first())
        return _check_long(out, path)
    raise InputError(f"{path}: columns = {list(df.columns)}; allowed: long format "
                     f"({', '.join(LONG_COLUMNS)}) or wide (condition, angle_mean, angle_sd, n)")


def _read_csv(path: Path) -> pd.DataFrame:
    try:
        return pd.read_csv(path)
    except FileNotFoundError:
        raise InputError(f"{path}: file not found") from None
    except Exception as exc:  # pandas raises many types for malformed CSV
        raise InputError(f"{path}: not a readable CSV ({exc.__class__.__name__})") from None


def _check_long(df: pd.DataFrame, path: Path | str) -> pd.DataFrame:
    for col in LONG_COLUMNS:
        if col not in df.columns:
            raise InputError(f"{path}: columns = {list(df.columns)}; allowed: must include '{col}'")
    df = df.copy()
    df["condition"] = df["condition"].astype(str)
    df["observable"] = df["observable"].astype(str)
    for i, row in df.iterrows():
        obs = row["observable"]
        if obs not in OBSERVABLES:
            raise InputError(f"{path}: row {i + 2}.observable = {obs!r}; allowed: one of {', '.join(OBSERVABLES)}")
        for col, lo in (("mean", -np.inf), ("sd", 0.0), ("n", 1.0)):
            v = pd.to_numeric(row[col], errors="coerce")
            if not np.isfinite(v) or v < lo:
                raise InputError(f"{path}: row {i + 2}.{col} = {row[col]!r}; allowed: number >= {lo:g}")
    for col in ("mean", "sd", "n"):
        df[col] = pd.to_numeric(df[col])
    if "moisture" in df.columns:
        df["moisture"] = pd.to_numeric(df["moisture"], errors="coerce")
    if df.duplicated(["condition", "observable"]).any():
        dup = df[df.duplicated(["condition", "observable"])].iloc[0]
        raise InputError(f"{path}: (condition, observable) = ({dup['condition']!r}, {dup['observable']!r}); "
                         "allowed: one row per pair")
    return df.reset_index(drop=True)


def summarize_replicates(rows: pd.DataFrame, by: Sequence[str] = ("condition",),
                         observables: Iterable[str] | None = None) -> pd.DataFrame:
    """Per-replicate rows (a results.csv-like table) → long summary ``by…, observable, mean, sd, n``.

    Rows with ``status`` other than ``ok`` are dropped; an observable missing in a row is ignored there.
    """
    if "status" in rows.columns:
        rows = rows[rows["status"].astype(str) == "ok"]
    obs = [o for o in (observables or OBSERVABLES) if o in rows.columns]
    out = []
    for key, grp in rows.groupby(list(by), sort=False):
        key = key if isinstance(key, tuple) else (key,)
        for o in obs:
            v = pd.to_numeric(grp[o], errors="coerce").dropna().to_numpy(float)
            if v.size == 0:
                continue
            out.append({**dict(zip(by, key)), "observable": o, "mean": float(v.mean()),
                        "sd": float(v.std(ddof=1)) if v.size > 1 else 0.0, "n": int(v.size)})
    return pd.DataFrame(out, columns=[*by, "observable", "mean", "sd", "n"])


@dataclass(frozen=True)
class Verification:
    """Verification simulations: per condition the chosen factor point and the simulated observables."""

    points: pd.DataFrame  # condition, target_angle_deg (optional), <factor> actual values
    sims: pd.DataFrame  # long: condition, observable, mean, sd, n


def read_verification(path: str | Path, factor_names: Sequence[str],
                      conditions: Sequence[str] | None = None, moisture: Sequence[float] | None = None
                      ) -> Verification:
    """Read verification simulations in one of three shapes.

    - the paper's Table 5 (``moisture_percent, target_angle, restitution_e, static_friction_mu,
      rolling_friction_gamma, sim_angle_mean, sim_angle_sd, sim_replicates``), matched to ``conditions`` by
      moisture;
    - per-replicate rows like results.csv with a ``condition`` column and the factor columns;
    - a long summary (``condition, observable, mean, sd, n`` plus the factor columns).
    """
    path = Path(path)
    df = _read_csv(path)
    cols = set(df.columns)
    if {"sim_angle_mean", "sim_angle_sd", "sim_replicates"} <= cols:
        return _verification_from_table5(df, path, factor_names, conditions, moisture)
    if "condition" not in cols:
        raise InputError(f"{path}: columns = {list(df.columns)}; allowed: must include 'condition' "
                         "(or be the paper's Table 5)")
    missing = [f for f in factor_names if f not in cols]
    if missing:
        raise InputError(f"{path}: columns = {list(df.columns)}; allowed: must include factor '{missing[0]}'")
    df["condition"] = df["condition"].astype(str)
    points = df.groupby("condition", sort=False)[list(factor_names)].mean().reset_index()
    if "target_angle_deg" in cols:
        points = points.merge(df.groupby("condition", sort=False)["target_angle_deg"].first().reset_index())
    if {"observable", "mean"} <= cols:
        sims = _check_long(df[list(LONG_COLUMNS)], path)
    else:
        sims = summarize_replicates(df, ("condition",))
        if sims.empty:
            raise InputError(f"{path}: no ok rows with any of {', '.join(OBSERVABLES)}")
    return Verification(points, sims)


_T5_FACTORS = {"restitution": "restitution_e", "friction": "static_friction_mu",
               "rolling_friction": "rolling_friction_gamma"}


def _verification_from_table5(df, path, factor_names, conditions, moisture) -> Verification:
    if conditions is None or moisture is None:
        conditions = [f"moisture {m:g}%" for m in df["moisture_percent"]]
        moisture = list(df["moisture_percent"])
    cond_of = {}
    for c, m in zip(conditions, moisture):
        if m is not None and not pd.isna(m):
            cond_of[round(float(m), 2)] = c
    rows, sims = [], []
    for i, r in df.iterrows():
        key = round(float(r["moisture_percent"]), 2)
        if key not in cond_of:
            raise InputError(f"{path}: row {i + 2}.moisture_percent = {r['moisture_percent']!r}; "
                             f"allowed: one of the case's moistures {sorted(cond_of)}")
        c = cond_of[key]
        pt = {"condition": c, "target_angle_deg": float(r["target_angle"])}
        for f in factor_names:
            col = _T5_FACTORS.get(f, f)
            if col not in df.columns:
                raise InputError(f"{path}: columns = {list(df.columns)}; allowed: must include '{col}'")
            pt[f] = float(r[col])
        rows.append(pt)
        sims.append({"condition": c, "observable": TARGET_OBSERVABLE, "mean": float(r["sim_angle_mean"]),
                     "sd": float(r["sim_angle_sd"]), "n": int(r["sim_replicates"])})
    return Verification(pd.DataFrame(rows), pd.DataFrame(sims))


# ================================================================================ surface (the surrogate)
class Surrogate:
    """The angle surrogate as the diagnosis needs it: ``predict(coded) -> (mean, se of the mean)`` and
    ``gradient(coded)``, over a ``surface.SurfaceModel`` (the statistics stage)."""

    def __init__(self, model):
        self.model = model
        self.k = model.k

    def predict(self, coded: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        from .surface import model_matrix

        X = model_matrix(np.atleast_2d(np.asarray(coded, float)), self.model.terms)
        mean = X @ self.model.coef
        lev = np.einsum("ij,jk,ik->i", X, self.model.xtx_inv, X)
        return mean, np.sqrt(self.model.sigma2 * lev)

    def gradient(self, coded: np.ndarray) -> np.ndarray:
        return np.asarray(self.model.gradient(np.atleast_2d(coded)), float)[0]

    @property
    def coefficients(self) -> dict[str, float]:
        return self.model.coded_coefficients()


def fit_surface_from_table(path: str | Path, case) -> Surrogate:
    """Quadratic angle surface (``surface.fit_file``) from a CCD table: the paper's per-run table (coded
    ``a, b, c`` and ``angle_mean``) or a results.csv."""
    from .surface import fit_file

    return Surrogate(fit_file(path, case))


def load_surface(case, model_path: str | Path | None = None) -> Surrogate:
    """The angle surrogate: ``model.json`` (``surface.SurfaceModel.from_json``) when given, else fitted from
    the case's CCD results (``[data] ccd_results``)."""
    from .surface import SurfaceModel

    if model_path is not None:
        if not Path(model_path).is_file():
            raise InputError(f"{model_path}: file not found")
        return Surrogate(SurfaceModel.from_json(Path(model_path)))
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
    df = (v1 + v2) ** 2 / den if den > 0 else math.inf
    d = m1 - m2
    tcrit = stats.t.ppf(1 - alpha / 2, df) if math.isfinite(df) else stats.norm.ppf(1 - alpha / 2)
    if se > 0:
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
def gap_pattern(values: Sequence[float], ses: Sequence[float], moisture: Sequence[float] | None = None,
                alpha: float = ALPHA) -> dict:
    """Pattern of one observable's per-condition gap across conditions.

    Inverse-variance weighted fits with the standard errors taken as known: the constant model (weighted mean
    offset, z test against zero), the linear trend in moisture (slope z test and the likelihood-ratio /
    extra-sum-of-squares test of linear vs constant), and Cochran's Q (are the conditions more scattered
    around the constant than their SEs allow?). A trend is reported only when the line also fits (its residual
    Q is within the SEs); scatter beyond the SEs otherwise is "random". Verdict: ``no significant gap`` | ``constant offset`` |
    ``trend with moisture`` | ``random (condition-specific)``.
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
        W = np.diag(w)
        cov = np.linalg.inv(X.T @ W @ X)
        beta = cov @ X.T @ W @ y
        q_lin = float(np.sum(w * (y - X @ beta) ** 2))
        slope_se = float(math.sqrt(cov[1, 1]))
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
    if trend_p < alpha and lin_fits:
        verdict = "trend with moisture"
    elif p_q < alpha:
        verdict = "random (condition-specific)"
    elif out["offset_p"] < alpha:
        verdict = "constant offset"
    else:
        verdict = "no significant gap"
    out["verdict"] = verdict
    return out


#: Zones of the heap profile (fractions of heap height) and the observables that describe them.
ZONES = {"apex": "apex_angle_deg", "flank": "flank_angle_deg", "toe": "toe_angle_deg"}


def profile_features(profile: pd.DataFrame, zones: Sequence[tuple[float, float]] = ((2 / 3, 1.0),
                     (1 / 3, 2 / 3), (0.0, 1 / 3))) -> dict[str, float]:
    """Zone angles of a heap boundary profile (``side, r_m, h_m``): apex / flank / toe.

    The heap height H is the largest h; each zone is the band of heights ``[lo·H, hi·H]``; per side (and
    per view/azimuth when the table has them) the zone angle is the arctangent of the robust (Theil–Sen)
    slope −dh/dr of that side's points in the band (r = distance from the axis); the zone angle is the
    mean over sides and views. Zones with too few points give NaN.
    """
    for col in ("r_m", "h_m"):
        if col not in profile.columns:
            raise InputError(f"profile: columns = {list(profile.columns)}; allowed: must include '{col}'")
    keys = [c for c in ("view", "azimuth_deg", "side") if c in profile.columns]
    groups = [g for _, g in profile.groupby(keys)] if keys else [profile]
    H = float(np.nanmax(profile["h_m"].to_numpy(float))) if len(profile) else np.nan
    out = {}
    for (lo, hi), name in zip(zones, ZONES.values()):
        angles = []
        for g in groups:
            r = np.abs(g["r_m"].to_numpy(float))
            h = g["h_m"].to_numpy(float)
            sel = (h >= lo * H) & (h <= hi * H) & np.isfinite(r) & np.isfinite(h)
            if sel.sum() < 3 or np.ptp(r[sel]) <= 0:
                continue
            slope = stats.theilslopes(h[sel], r[sel])[0]
            angles.append(float(np.degrees(np.arctan(-slope))))
        out[name] = float(np.mean(angles)) if angles else np.nan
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
    """Surface prediction (and its SE) of the target observable at each condition's chosen point."""
    coded = np.column_stack([(points[f.name].to_numpy(float) - f.center) / f.half_range for f in case.factors])
    mean, se = surface.predict(coded)
    return pd.DataFrame({"condition": points["condition"].to_numpy(), "observable": TARGET_OBSERVABLE,
                         "pred": mean, "pred_se": se})


def conditions_moisture(case, physical: pd.DataFrame) -> dict[str, float]:
    """Moisture per condition from the physical table (column ``moisture``) or the case targets."""
    out = {t.condition: t.moisture for t in case.targets if t.moisture is not None}
    if "moisture" in physical.columns:
        for c, m in physical.groupby("condition")["moisture"].first().items():
            if pd.notna(m):
                out[c] = float(m)
    return out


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
        lines.append(
            f"The verification simulations sit {-se_['offset']:+.2f}° (95% CI {facts['sim_minus_surface_ci_deg'][0]:+.2f}"
            f" to {facts['sim_minus_surface_ci_deg'][1]:+.2f}°) from the surface; per condition "
            + ", ".join(f"{c}: {v:+.2f}°" for c, v in facts["sim_minus_surface_deg"].items())
            + f"; pattern: {se_['verdict']} (trend p = {se_.get('lr_p', float('nan')):.2f}, "
              f"heterogeneity p = {se_['q_p']:.2f}).")
        lines.append(
            f"The offset is {facts['offset_over_replicate_sd']:.1f}× the simulation replicate SD "
            f"(mean {b['sim_sd'].mean():.2f}°) and z = {se_['offset_z']:.1f} against zero with the combined SEs.")
        tot = p["total"]
        facts["total_gap_pattern"] = tot["verdict"]
        facts["total_gap_mean_deg"] = float(tot["offset"])
        if facts["surface_predicts_targets"] and se_["verdict"] == "constant offset":
            facts["location"] = "surrogate→simulation (constant offset)"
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
    doc = {"schema_version": SCHEMA_VERSION, "tool_version": __version__,
           "case": None if case is None else case.name,
           "case_hash": None if case is None else case.hash,
           **{k: v for k, v in report.items()}, "plots": {k: p.name for k, p in paths.items()}}
    tmp = out / "gap_report.json.tmp"
    tmp.write_text(json.dumps(_jsonable(doc), indent=2, allow_nan=False))
    tmp.replace(out / "gap_report.json")
    paths["report"] = out / "gap_report.json"
    return paths


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_gap_budget(budget: pd.DataFrame, path: Path) -> Path:
    """Bars per condition and observable: total gap (95% CI), calibration residual, surrogate error,
    structural remainder, with the noise band shaded."""
    plt = _plt()
    obs = list(dict.fromkeys(budget["observable"]))
    fig, axes = plt.subplots(len(obs), 1, figsize=(11, 3.2 * len(obs)), squeeze=False)
    for ax, o in zip(axes[:, 0], obs):
        b = budget[budget["observable"] == o].reset_index(drop=True)
        x = np.arange(len(b))
        wd = 0.2
        err = np.vstack([b["total"] - b["total_ci_low"], b["total_ci_high"] - b["total"]])
        ax.bar(x - 1.5 * wd, b["total"], wd, yerr=err, capsize=3, label="total (phys − sim), 95% CI")
        ax.bar(x - 0.5 * wd, b["calibration_residual"], wd, label="calibration residual (target − surface)")
        ax.bar(x + 0.5 * wd, b["surrogate_error"].fillna(0), wd, label="surrogate error (surface − sim)")
        ax.bar(x + 1.5 * wd, b["structural_remainder"], wd, label="structural remainder (beyond noise)")
        for i, band in enumerate(b["noise_band"]):
            ax.fill_between([i - 2 * wd, i + 2 * wd], -band, band, color="grey", alpha=0.2, lw=0)
        # pooled over conditions (inverse-variance): what the noise of one condition hides
        w = 1 / np.maximum(b["total_se"].to_numpy(float), 1e-12) ** 2
        pm, pse = float(np.sum(w * b["total"]) / np.sum(w)), float(1 / np.sqrt(np.sum(w)))
        xp = len(b) + 0.3
        ax.bar(xp, pm, 2 * wd, yerr=1.96 * pse, capsize=3, color="navy", label="pooled total, 95% CI")
        ax.axhline(0, color="k", lw=0.8)
        ax.set_xticks([*x, xp], [*b["condition"], "pooled"], fontsize=8)
        ax.set_ylabel(f"{o} gap [{OBSERVABLES.get(o, '')}]")
        ax.set_title(f"gap budget: {o} (grey: noise band ±t·SE)")
    axes[0, 0].legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_profile_residuals(budget: pd.DataFrame, path: Path) -> Path | None:
    """Gap of the zone angles along the heap (toe → flank → apex) per condition; None without profiles."""
    zones = [z for z in ("toe", "flank", "apex") if ZONES[z] in set(budget["observable"])]
    if not zones:
        return None
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6, 3.5))
    for c, b in budget.groupby("condition", sort=False):
        b = b.set_index("observable")
        y = [b.loc[ZONES[z], "total"] if ZONES[z] in b.index else np.nan for z in zones]
        e = [b.loc[ZONES[z], "total_se"] * 1.96 if ZONES[z] in b.index else np.nan for z in zones]
        ax.errorbar(range(len(zones)), y, yerr=e, marker="o", capsize=3, label=str(c))
    ax.axhline(0, color="k", lw=0.8)
    ax.set_xticks(range(len(zones)), zones)
    ax.set_ylabel("zone angle gap phys − sim [deg]")
    ax.set_title("profile residuals along the heap")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_signatures(signatures: dict, path: Path) -> Path:
    """Heat map of the (re-calibrated) signatures: observable change per unit magnitude, in SE units."""
    plt = _plt()
    effects = list(signatures)
    obs = sorted({o for s in signatures.values() for o in s.get("recalibrated", {})})
    Z = np.array([[signatures[e]["recalibrated"].get(o, np.nan) / max(signatures[e].get("scale", {}).get(o, 1.0),
                                                                      1e-12) for o in obs] for e in effects])
    fig, ax = plt.subplots(figsize=(1.2 + 0.9 * len(obs), 0.8 + 0.45 * len(effects)))
    lim = np.nanmax(np.abs(Z)) if np.isfinite(Z).any() else 1.0
    im = ax.imshow(Z, cmap="coolwarm", vmin=-lim, vmax=lim, aspect="auto")
    ax.set_xticks(range(len(obs)), obs, rotation=40, ha="right", fontsize=7)
    ax.set_yticks(range(len(effects)), effects, fontsize=7)
    fig.colorbar(im, ax=ax, label="change at the typical magnitude / noise SE")
    ax.set_title("effect signatures at constant target angle")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


# ============================================================================================ entry point
def diagnose(case, physical_path: str | Path | None = None, model_path: str | Path | None = None,
             verification_path: str | Path | None = None, out_dir: str | Path = "diagnosis",
             budget: int = 0, signatures_path: str | Path | None = None, executor: Any = None,
             seed: int = 1, progress=None) -> dict:
    """Run the diagnosis of ``case`` and write the gap report; return ``{"report": …, "paths": …}``.

    Step 1 (the gap budget) needs only summary numbers: physical data (default: the case's targets file),
    the surrogate (``model_path`` or the case's CCD table) and the verification simulations (default: the
    case's ``[data] verification``). Step 2 (attribution) runs when ``budget`` > 0 simulations may be spent
    on signatures (through :mod:`cotton_calib.runner`, resumable in ``out_dir/signature_runs``) or when a
    signature table from an earlier run is given (``signatures_path``).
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
        attribution = attribute_case(case, physical, verification, surface, out_dir=out_dir, budget=budget,
                                     signatures_path=signatures_path, executor=executor, seed=seed,
                                     progress=progress)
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
                        "budget": budget}
    if attribution is not None:
        if report["conclusion"]["facts"]["significant_gap"] is False and attribution.get("kind") not in (
                "none_significant", "insufficient"):
            attribution["note"] = "step 1 found no significant gap on the budget's own tests"
        report["attribution"] = attribution
        report["conclusion"]["text"].append(f"Attribution: {attribution['verdict']}.")
    paths = write_gap_report(report, out_dir, case)
    return {"report": report, "paths": paths}


def _case_targets_path(case) -> Path:
    t = case.raw.get("targets")
    if isinstance(t, str):
        return case.directory / t
    raise InputError(f"{case.path}: targets = {t!r}; allowed: a CSV file name, or pass --physical")



# =================================================================== step 2: attribution (pure functions)
@dataclass(frozen=True)
class LocalSurrogate:
    """Local linear model of the observables in (calibration factors, effect magnitudes).

    ``J`` (observable × factor, per coded unit) and ``S`` (observable × effect, per unit magnitude) come from
    one OLS per observable over the signature runs; ``noise`` is the residual SD per observable.
    """

    J: pd.DataFrame
    S: pd.DataFrame
    S_se: pd.DataFrame
    noise: pd.Series
    base: pd.Series  # intercept: observables at the base point

    def recalibrated(self, target: str = TARGET_OBSERVABLE) -> tuple[pd.DataFrame, pd.Series]:
        """Signatures at constant target: ``R[o, e] = S[o, e] − P[o]·S[target, e]`` and the projection
        ``P[o] = J[o]·J[target] / |J[target]|²`` (how observable o follows a minimum-norm re-calibration that
        moves the target by one unit)."""
        jt = self.J.loc[target].to_numpy(float)
        nt = float(jt @ jt)
        if nt <= 0:
            raise InputError(f"signatures: d {target} / d factors = 0; allowed: factor steps that move the target")
        P = pd.Series(self.J.to_numpy(float) @ jt / nt, index=self.J.index)
        R = pd.DataFrame(self.S.to_numpy() - np.outer(P.to_numpy(), self.S.loc[target].to_numpy()),
                         index=self.S.index, columns=self.S.columns)
        return R, P


def local_linear_surrogate(runs: pd.DataFrame, factor_cols: Sequence[str], observables: Sequence[str]
                           ) -> LocalSurrogate:
    """Fit :class:`LocalSurrogate` on signature runs.

    ``runs``: one row per simulation with the coded factor columns ``factor_cols``, ``effect`` (``base`` for
    runs without an effect), ``magnitude`` (the value in force) and the observables. Effects not run are
    left out; an observable missing in some rows is fitted on the others.
    """
    import statsmodels.api as sm

    if "status" in runs.columns:
        runs = runs[runs["status"].astype(str) == "ok"]
    effects = [e for e in dict.fromkeys(runs["effect"].astype(str)) if e != "base"]
    X = pd.DataFrame({f: runs[f].astype(float) for f in factor_cols}, index=runs.index)
    for e in effects:
        X[e] = np.where(runs["effect"].astype(str) == e, runs["magnitude"].astype(float), 0.0)
    X = sm.add_constant(X, has_constant="add")
    J, S, S_se, noise, base = {}, {}, {}, {}, {}
    for o in observables:
        if o not in runs.columns:
            continue
        y = pd.to_numeric(runs[o], errors="coerce")
        ok = y.notna()
        if ok.sum() <= X.shape[1]:
            continue
        fit = sm.OLS(y[ok].to_numpy(float), X[ok].to_numpy(float)).fit()
        params = pd.Series(fit.params, index=X.columns)
        bse = pd.Series(fit.bse, index=X.columns)
        J[o] = params[list(factor_cols)]
        S[o] = params[effects]
        S_se[o] = bse[effects]
        noise[o] = math.sqrt(fit.scale)
        base[o] = params["const"]
    if not J:
        raise InputError(f"signatures: runs = {len(runs)}; allowed: more runs than "
                         f"{X.shape[1]} terms for at least one observable")
    return LocalSurrogate(pd.DataFrame(J).T, pd.DataFrame(S).T, pd.DataFrame(S_se).T, pd.Series(noise),
                          pd.Series(base))


def _fit_k(z, a, w, bounds):
    """Weighted least squares of z ≈ k·a with k clipped into bounds (exact for one parameter)."""
    den = float(np.sum(w * a * a))
    if den <= 0:
        return 0.0, math.inf
    k = float(np.sum(w * a * z) / den)
    return float(np.clip(k, bounds[0], bounds[1])), 1.0 / math.sqrt(den)


def attribute(gaps: pd.DataFrame, surrogate: LocalSurrogate, scales: dict[str, dict[str, float]] | None = None,
              bounds: dict[str, tuple[float, float]] | None = None, target: str = TARGET_OBSERVABLE,
              fit_observables: Sequence[str] | None = None, heldout_observables: Sequence[str] | None = None,
              recal_scale: float = 1.0) -> dict:
    """Fit every effect to the observed gaps with a re-calibrated base; score it on held-out data.

    Parameters
    ----------
    gaps
        Long ``condition, observable, gap, se``: physical − base simulation at each condition's calibrated
        point (``se`` combines physical and simulation SEs).
    surrogate
        From :func:`local_linear_surrogate`.
    scales
        ``{effect: {condition: factor}}``: the effect's value at a condition is ``k × factor`` (moisture
        scaling); default 1.
    bounds
        ``{effect: (lo, hi)}`` for the fitted magnitude ``k``.
    fit_observables, heldout_observables
        Observables the magnitude is fitted on / scored on (default: all measured, the target included).
    recal_scale
        SD (coded units) of the re-calibration freedom: how far the calibrated base point may sit from the
        truth in each factor.

    Model, per condition c: ``gap[c] = k·scale[c]·S[:, e] + J·δ_c + ε`` with ε ~ N(0, diag(se²)) and the
    re-calibration offset δ_c ~ N(0, recal_scale² I) integrated out, so
    ``gap[c] ~ N(k·scale[c]·S[:, e], Σ_c)``, ``Σ_c = diag(se²) + recal_scale²·J Jᵀ``. A gap that a shift of
    the calibrated factors can make (e.g. the target angle when it was met) costs little; what no factor
    shift makes — a changed profile at the same angle, or a target the base model cannot reach inside its
    bounds — must come from the effect. k is fitted by generalised least squares inside the bounds on all
    conditions but one and scored on the held-out condition (leave-one-condition-out, ≥ 3 conditions; with
    two conditions, leave-one-observable-out across both; with one, fit and held-out observables must be
    given) by the Mahalanobis SSE.

    Returns
    -------
    dict with ``effects`` (per effect: ``k``, ``k_se`` from all conditions, ``explained`` = 1 −
    SSE_heldout(effect)/SSE_heldout(no effect), ``rms_before/after_se_units`` of the held-out gap,
    ``chi2_after``), ``ranking`` (best first), ``structural`` (χ² test of the gaps against Σ: is there any
    gap the re-calibration and the noise cannot make?), ``cells`` (held-out before/after per effect).
    """
    scales = scales or {}
    bounds = bounds or {}
    S = surrogate.S
    J = surrogate.J
    obs_ok = [o for o in S.index if o in J.index]
    g = gaps[gaps["observable"].isin(obs_ok)].copy().reset_index(drop=True)
    if g.empty or g["observable"].nunique() < 1:
        raise InputError("attribution: no measured observable is in the signatures")
    fit_obs = set(fit_observables or g["observable"])
    held_obs = set(heldout_observables or g["observable"])
    conds = list(dict.fromkeys(g["condition"]))
    tau2 = float(recal_scale) ** 2

    def block(c, obs_set):
        """Whitening of the cells of condition c restricted to obs_set: (cells, L⁻¹, g)."""
        cell = g[(g["condition"] == c) & g["observable"].isin(obs_set)]
        if cell.empty:
            return cell, None, None
        Jc = J.loc[cell["observable"]].to_numpy(float)
        cov = np.diag(cell["se"].to_numpy(float) ** 2) + tau2 * Jc @ Jc.T
        Linv = np.linalg.inv(np.linalg.cholesky(cov + 1e-18 * np.eye(len(cell))))
        return cell, Linv, cell["gap"].to_numpy(float)

    all_obs = sorted(set(g["observable"]))
    if len(conds) >= 3 or (len(conds) == 2 and len(all_obs) < 3):
        folds = [([x for x in conds if x != c], fit_obs, [c], held_obs) for c in conds]
    elif len(conds) == 2 and fit_observables is None and heldout_observables is None:
        # two conditions: one condition is a poor base for the other (a moisture-scaled effect is ~0 at the
        # dry one), so hold out one observable at a time across both conditions instead
        folds = [(conds, set(all_obs) - {o}, conds, {o}) for o in all_obs]
    elif len(conds) == 2:
        folds = [([x for x in conds if x != c], fit_obs, [c], held_obs) for c in conds]
    else:
        if fit_obs == held_obs:
            raise InputError("attribution: one condition only; allowed: fit_observables distinct from "
                             "heldout_observables")
        folds = [(conds, fit_obs - held_obs, conds, held_obs - fit_obs)]
    blocks_all = {c: block(c, set(g["observable"])) for c in conds}
    chi2 = float(sum(np.sum((Li @ gv) ** 2) for _, Li, gv in blocks_all.values() if Li is not None))
    structural = {"chi2": chi2, "df": int(len(g)), "p": float(stats.chi2.sf(chi2, len(g)))}

    def design(e, c, cell):
        return scales.get(e, {}).get(c, 1.0) * S.loc[cell["observable"], e].to_numpy(float)

    out_effects, cells = {}, []
    fold_blocks = [([block(c, fo) for c in train], [block(c, ho) + (c,) for c in test]) for train, fo, test, ho in folds]
    for e in S.columns:
        bnd = bounds.get(e, (-np.inf, np.inf))
        sse, sse0, n_held = 0.0, 0.0, 0
        for (train, test), (tr_c, _, _, _) in zip(fold_blocks, folds):
            num = den = 0.0
            for (cell, Li, gv), c in zip(train, tr_c):
                if Li is None:
                    continue
                wa, wg = Li @ design(e, c, cell), Li @ gv
                num += float(wa @ wg)
                den += float(wa @ wa)
            k = float(np.clip(num / den, *bnd)) if den > 0 else 0.0
            for cell, Li, gv, c in test:
                if Li is None:
                    continue
                a = design(e, c, cell)
                r = gv - k * a
                sse += float(np.sum((Li @ r) ** 2))
                sse0 += float(np.sum((Li @ gv) ** 2))
                n_held += len(gv)
                # report what a re-calibration cannot remove: v − E[Jδ | v] = (Σ − τ²JJᵀ) Σ⁻¹ v
                noise_cov = np.diag(cell["se"].to_numpy(float) ** 2)
                keep = noise_cov @ (Li.T @ Li)
                before, after = keep @ gv, keep @ r
                for (_, row), b0, a0 in zip(cell.iterrows(), before, after):
                    cells.append({"effect": e, "condition": c, "observable": row["observable"],
                                  "gap": float(row["gap"]), "before": float(b0), "after": float(a0),
                                  "se": float(row["se"]), "k_fold": k})
        num = den = 0.0
        chi_after = 0.0
        whitened = {}
        for c, (cell, Li, gv) in blocks_all.items():
            if Li is None:
                continue
            wa = Li @ design(e, c, cell)
            num += float(wa @ (Li @ gv))
            den += float(wa @ wa)
            for i, v in enumerate(wa):
                whitened[(c, i)] = float(v)
        k_all = float(np.clip(num / den, *bnd)) if den > 0 else 0.0
        for c, (cell, Li, gv) in blocks_all.items():
            if Li is not None:
                chi_after += float(np.sum((Li @ (gv - k_all * design(e, c, cell))) ** 2))
        out_effects[e] = {
            "k": k_all, "k_se": 1.0 / math.sqrt(den) if den > 0 else math.inf,
            "explained": 1.0 - sse / sse0 if sse0 > 0 else 0.0,
            "rms_before_se_units": math.sqrt(sse0 / max(n_held, 1)),
            "rms_after_se_units": math.sqrt(sse / max(n_held, 1)),
            "chi2_after": chi_after, "chi2_after_p": float(stats.chi2.sf(chi_after, max(len(g) - 1, 1))),
            "design": whitened,
        }
    ranking = sorted(out_effects, key=lambda e: -out_effects[e]["explained"])
    return {"effects": out_effects, "ranking": ranking, "structural": structural, "cells": pd.DataFrame(cells),
            "recal_scale": recal_scale}


def collinearity(result: dict, a: str, b: str) -> float:
    """Cosine between two effects' whitened design vectors on the measured cells (1 = indistinguishable)."""
    da, db = result["effects"][a]["design"], result["effects"][b]["design"]
    keys = sorted(set(da) & set(db))
    va, vb = np.array([da[k] for k in keys]), np.array([db[k] for k in keys])
    na, nb = np.linalg.norm(va), np.linalg.norm(vb)
    return float(abs(va @ vb) / (na * nb)) if na > 0 and nb > 0 else 1.0


def separating_observable(surrogate: LocalSurrogate, result: dict, a: str, b: str, measured: Iterable[str],
                          target: str = TARGET_OBSERVABLE) -> str | None:
    """The observable (preferably one not yet measured) where effects a and b, each at its fitted magnitude,
    differ most in noise units — what to measure to tell them apart."""
    R, _ = surrogate.recalibrated(target)
    ka, kb = result["effects"][a]["k"], result["effects"][b]["k"]
    diff = ((R[a] * ka - R[b] * kb).abs() / surrogate.noise.reindex(R.index).clip(lower=1e-12)).drop(
        target, errors="ignore")
    if diff.empty:
        return None
    unmeasured = diff.drop([o for o in measured if o in diff.index])
    pick = unmeasured if not unmeasured.empty and unmeasured.max() > 1.0 else diff
    return str(pick.idxmax())


def bootstrap_attribution(gaps: pd.DataFrame, runs: pd.DataFrame, factor_cols: Sequence[str],
                          observables: Sequence[str], n_boot: int = 200, seed: int = 0, **kwargs) -> pd.DataFrame:
    """Bootstrap over replicates: the signature runs are rebuilt as fitted value + a residual drawn from
    the same observable's replicate residuals (a residual bootstrap, so effects run once still carry the
    replicate noise), and the physical/base gaps are drawn from N(gap, se); then refitted and re-scored.
    One row per draw and effect."""
    rng = np.random.default_rng(seed)
    if "status" in runs.columns:
        runs = runs[runs["status"].astype(str) == "ok"]
    runs = runs.reset_index(drop=True)
    effects = [e for e in dict.fromkeys(runs["effect"].astype(str)) if e != "base"]
    X = np.column_stack([np.ones(len(runs))] + [runs[f].astype(float).to_numpy() for f in factor_cols] +
                        [np.where(runs["effect"].astype(str) == e, runs["magnitude"].astype(float), 0.0)
                         for e in effects])
    fitted, resid = {}, {}
    for o in observables:
        if o not in runs.columns:
            continue
        y = pd.to_numeric(runs[o], errors="coerce").to_numpy(float)
        ok = np.isfinite(y)
        if ok.sum() <= X.shape[1]:
            continue
        beta = np.linalg.lstsq(X[ok], y[ok], rcond=None)[0]
        f = X @ beta
        e = (y - f)[ok] * math.sqrt(ok.sum() / (ok.sum() - X.shape[1]))
        fitted[o], resid[o] = np.where(ok, f, np.nan), e
    rows = []
    for bi in range(n_boot):
        r = runs.copy()
        for o in fitted:
            r[o] = fitted[o] + rng.choice(resid[o], size=len(r), replace=True)
        gg = gaps.copy()
        gg["gap"] = gg["gap"] + rng.normal(0.0, gg["se"].to_numpy(float))
        try:
            res = attribute(gg, local_linear_surrogate(r, factor_cols, list(fitted)), **kwargs)
        except (InputError, np.linalg.LinAlgError):
            continue
        first = res["ranking"][0]
        for e, v in res["effects"].items():
            rows.append({"draw": bi, "effect": e, "explained": v["explained"], "k": v["k"], "first": e == first})
    return pd.DataFrame(rows)


def verdict(result: dict, boot: pd.DataFrame | None, surrogate: LocalSurrogate, measured: Iterable[str],
            alpha: float = ALPHA, min_explained: float = 0.5, collinear: float = 0.9,
            significant_gap: bool | None = None) -> dict:
    """Honest answer from an attribution: one of

    - ``no significant structural gap`` — the constant-target gaps are within their SEs (χ² test);
    - ``none of the candidates explains it`` — the best effect explains < ``min_explained`` of the held-out
      gap, or its lower bootstrap bound is ≤ 0;
    - ``not identifiable with these observables — also measure X to separate A from B`` — the runner-up is
      as good (the top effect comes first in < 80 % of the bootstrap draws; without a bootstrap: the
      runner-up's held-out SSE is within a factor 2) and the two whitened designs are collinear
      (|cos| ≥ ``collinear``) on the measured cells;
    - ``A explains p % of the held-out gap`` otherwise.
    """
    measured = list(measured)
    summ = {}
    for e, v in result["effects"].items():
        rb, ra = v["rms_before_se_units"], v["rms_after_se_units"]
        s = {"explained": v["explained"], "k": v["k"], "k_se": v["k_se"], "rms_before_se_units": rb,
             "rms_after_se_units": ra, "shrinkage": 1 - ra / rb if rb > 0 else 0.0}
        if boot is not None and not boot.empty:
            b = boot[boot["effect"] == e]
            s.update({"explained_ci": [float(b["explained"].quantile(0.025)), float(b["explained"].quantile(0.975))],
                      "explained_median": float(b["explained"].median()), "p_first": float(b["first"].mean()),
                      "k_ci": [float(b["k"].quantile(0.025)), float(b["k"].quantile(0.975))]})
        summ[e] = s
    ranking = result["ranking"]
    out = {"ranking": ranking, "effects": summ, "structural_test": result["structural"]}
    struct_sig = result["structural"]["p"] < alpha
    if significant_gap is False or not struct_sig:
        out.update(kind="none_significant", verdict="no significant structural gap "
                   f"(χ² = {result['structural']['chi2']:.1f}, df = {result['structural']['df']}, "
                   f"p = {result['structural']['p']:.2f})")
        return out
    top = ranking[0]
    st = summ[top]
    lo = st.get("explained_ci", [st["explained"]])[0]
    if st["explained"] < min_explained or lo <= 0:
        out.update(kind="unexplained", verdict="none of the candidates explains it (best: "
                   f"{top}, {100 * st['explained']:.0f} % of the held-out gap)")
        return out
    if len(ranking) > 1:
        second = ranking[1]
        s2 = summ[second]
        if "p_first" in st:  # bootstrap: the top effect does not come first in ≥ 80 % of the draws
            close = st["p_first"] < 0.8
        else:  # no bootstrap: the runner-up's held-out SSE is within a factor 2 of the top one's
            close = (1 - s2["explained"]) <= 2 * max(1 - st["explained"], 1e-12)
        cos = collinearity(result, top, second)
        out["runner_up"] = {"effect": second, "cosine": cos}
        if close and cos >= collinear:
            x = separating_observable(surrogate, result, top, second, measured)
            out.update(kind="not_identifiable", candidates=[top, second], measure=x,
                       verdict=f"not identifiable with these observables — also measure {x} to separate "
                               f"{top} from {second}")
            return out
    out.update(kind="identified", effect=top,
               verdict=f"{top} explains {100 * st['explained']:.0f} % of the held-out gap "
                       f"(magnitude {st['k']:.3g} ± {st['k_se']:.2g}; held-out RMS gap {st['rms_before_se_units']:.2f}"
                       f" → {st['rms_after_se_units']:.2f} SE)")
    return out


# ============================================================ step 2-3: simulations (signatures, shrinkage)
def gaps_table(physical: pd.DataFrame, sims: pd.DataFrame) -> pd.DataFrame:
    """``condition, observable, gap, se``: physical − simulation means, SE of the difference.

    Cells whose SE is unknown (a side with a single value and sd 0) are left out: they would carry an
    infinite weight."""
    m = physical.merge(sims, on=["condition", "observable"], suffixes=("_p", "_s"))
    known = ((m["n_p"] >= 2) | (m["sd_p"] > 0)) & ((m["n_s"] >= 2) | (m["sd_s"] > 0))
    m = m[known & np.isfinite(m["mean_p"]) & np.isfinite(m["mean_s"])].reset_index(drop=True)
    se = np.sqrt(m["sd_p"] ** 2 / m["n_p"] + m["sd_s"] ** 2 / m["n_s"])
    m = m[se > 0].reset_index(drop=True)
    se = se[se > 0].reset_index(drop=True)
    return pd.DataFrame({"condition": m["condition"], "observable": m["observable"],
                         "gap": m["mean_p"] - m["mean_s"], "se": se})


def _coded(case, factors: dict) -> dict:
    return {f"{f.name}_coded": (float(factors[f.name]) - f.center) / f.half_range for f in case.factors}


def _actual(case, coded: np.ndarray) -> dict:
    return {f.name: float(np.clip(f.center + c * f.half_range, *f.bounds)) for f, c in zip(case.factors, coded)}


class SimulationBudget:
    """Counts simulations against ``--budget``; every spend goes through :meth:`run` (runner.run_specs,
    so finished runs are re-used on a re-run: resumable), measured through the photo path."""

    def __init__(self, case, out_dir: Path, budget: int, executor=None, seed: int = 1, progress=None,
                 camera: dict | None = None, azimuths: tuple[float, ...] = (0.0, 90.0)):
        self.case, self.out_dir, self.budget = case, Path(out_dir), int(budget)
        self.used = 0
        self.executor, self.seed, self.progress = executor, seed, progress
        self.camera, self.azimuths = camera, azimuths
        self._index = 0
        self.rows: list[dict] = []

    @property
    def left(self) -> int:
        return self.budget - self.used

    def run(self, jobs: list[dict], stage: str) -> pd.DataFrame:
        """``jobs``: dicts with ``name, factors (actual), overrides, effect, magnitude, condition``.
        Runs as many as the budget allows; returns one row per ok simulation with the photo observables."""
        from .runner import SimSpec, campaign_seed, run_specs
        from .synth import measure_run_photo

        jobs = jobs[: max(self.left, 0)]
        if not jobs:
            return pd.DataFrame()
        specs = []
        for j in jobs:
            k = self._index
            self._index += 1
            specs.append(SimSpec(sim_id=j["name"], run_id=j["name"].rsplit("-", 1)[0], factors=j["factors"],
                                 coded={n[: -len("_coded")]: v for n, v in _coded(self.case, j["factors"]).items()},
                                 seed=campaign_seed(self.seed, k), retry_seed=campaign_seed(self.seed, k, 1),
                                 overrides=j.get("overrides", {})))
        if self.progress:
            self.progress(f"diagnose: {stage}: {len(specs)} simulations ({self.used + len(specs)}/{self.budget})")
        res = run_specs(self.case, specs, self.out_dir, executor=self.executor, progress=False,
                        results_name=f"results_{stage}.csv")
        self.used += len(specs)
        rows = []
        for j, (_, r) in zip(jobs, res.set_index("sim_id").loc[[s.sim_id for s in specs]].reset_index().iterrows()):
            if r["status"] != "ok":
                continue
            try:
                obs = measure_run_photo(self.out_dir / "runs" / r["sim_id"], self.camera, self.azimuths)
            except Exception as exc:  # unmeasurable heap: a recorded miss, not a crash
                if self.progress:
                    self.progress(f"diagnose: {r['sim_id']}: photo not measurable ({exc})".splitlines()[0])
                continue
            row = {"sim_id": r["sim_id"], "stage": stage, "effect": j.get("effect", "base"),
                   "magnitude": float(j.get("magnitude", 0.0)), "condition": j.get("condition", ""),
                   **j["factors"], **_coded(self.case, j["factors"]), **obs}
            rows.append(row)
        self.rows.extend(rows)
        return pd.DataFrame(rows)


def _plan_signatures(case, x0: np.ndarray, effects, step: float, reps_base: int, tag: str,
                     reps_effect: int = 1) -> list[dict]:
    """Phase-1 jobs: base replicates, one + step per factor, each effect at its largest magnitude (and,
    with ``reps_effect`` > 1, further runs cycling through its other magnitudes)."""
    from .effects import section_overrides

    jobs = [{"name": f"{tag}base-{i + 1}", "factors": _actual(case, x0)} for i in range(reps_base)]
    for i, f in enumerate(case.factors):
        x = x0.copy()
        x[i] += step
        jobs.append({"name": f"{tag}step-{f.name}-1", "factors": _actual(case, x)})
    for rep in range(reps_effect):
        for e in effects:
            order = sorted(range(len(e.magnitudes)), key=lambda i: -abs(e.magnitudes[i]))
            mi = order[rep % len(order)]
            m = e.magnitudes[mi]
            jobs.append({"name": f"{tag}{e.name}-m{mi}-{rep + 1}", "factors": _actual(case, x0),
                         "effect": e.name, "magnitude": e.value(m),
                         "overrides": section_overrides(case, e.apply(case, m))})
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
        jobs.append({"name": f"{tag}{name}-m{mi}-{done[name]}", "factors": _actual(case, x0), "effect": name,
                     "magnitude": e.value(m), "overrides": section_overrides(case, e.apply(case, m))})
        i += 1
    return jobs


def scales_for(effects, conditions: Sequence[str], moisture: dict[str, float]) -> dict:
    """``{effect: {condition: factor}}``: how each effect's magnitude scales at each condition."""
    return {e.name: {c: e.value(1.0, moisture.get(c)) for c in conditions} for e in effects}


def recalibrated_point(sur: LocalSurrogate, x: np.ndarray, delta_target: float, factor_cols,
                       target: str = TARGET_OBSERVABLE) -> np.ndarray:
    """Minimum-norm coded step that moves the target observable by ``delta_target`` (local linear)."""
    jt = sur.J.loc[target, list(factor_cols)].to_numpy(float)
    return x + jt * delta_target / float(jt @ jt)


def attribute_case(case, physical: pd.DataFrame, verification: Verification | None, surface, out_dir: Path,
                   budget: int = 0, signatures_path=None, executor=None, seed: int = 1, progress=None,
                   significant_gap: bool | None = None, effects=None, step: float = 0.8, reps_base: int = 2,
                   reps_verify: int = 2, n_boot: int = 100) -> dict:
    """Steps 2–3 with simulations: signatures → attribution → verdict → (budget left) shrinkage runs.

    Without verification simulations (e.g. synthetic data on the tiny case) the base model is calibrated
    here with the local linear surrogate (minimum-norm step from the signature centre to each physical
    angle) and verified with ``reps_verify`` runs per condition.
    """
    from .effects import CATALOGUE

    effects = list(effects or CATALOGUE.values())
    factor_cols = [f"{f.name}_coded" for f in case.factors]
    sim = SimulationBudget(case, out_dir / "signature_runs", budget, executor, seed, progress)
    moist = conditions_moisture(case, physical)
    conds = list(dict.fromkeys(physical["condition"]))
    if verification is not None and len(verification.points):
        x0 = np.array([((verification.points[f.name] - f.center) / f.half_range).mean() for f in case.factors])
    else:
        x0 = np.zeros(len(case.factors))
    if signatures_path is not None:
        runs = _read_csv(Path(signatures_path))
    else:
        runs = sim.run(_plan_signatures(case, x0, effects, step, reps_base, "S"), "signatures")
    if runs.empty or (runs["effect"] == "base").sum() < 2:
        return {"verdict": "not enough signature simulations (raise --budget)", "kind": "insufficient",
                "simulations": sim.used}
    observables = [o for o in OBSERVABLES if o in runs.columns and runs[o].notna().sum() > len(factor_cols) + 1]

    # the base model's simulations at each condition's calibrated point
    if verification is None or verification.sims.empty:
        sur0 = local_linear_surrogate(runs, factor_cols, observables)
        ang = physical[physical["observable"] == TARGET_OBSERVABLE].set_index("condition")["mean"]
        jobs, points = [], {}
        for ci, c in enumerate(conds):
            x = recalibrated_point(sur0, x0, float(ang.get(c, sur0.base[TARGET_OBSERVABLE]) -
                                                   sur0.base[TARGET_OBSERVABLE]), factor_cols)
            x = np.clip(x, -1.682, 1.682)
            points[c] = x
            jobs += [{"name": f"V{ci + 1:02d}-{r + 1}", "factors": _actual(case, x), "condition": c}
                     for r in range(reps_verify)]
        vrows = sim.run(jobs, "verification")
        if vrows.empty:
            return {"verdict": "no verification simulation succeeded (raise --budget)", "kind": "insufficient",
                    "simulations": sim.used}
        vsims = summarize_replicates(vrows, ("condition",), observables)
        vpoints = pd.DataFrame([{"condition": c, **_actual(case, x)} for c, x in points.items()])
        verification = Verification(vpoints, vsims)
        vrows.to_csv(out_dir / "verify.csv", index=False)
    gaps = gaps_table(physical, verification.sims)
    measured = sorted(set(gaps["observable"]))
    vref = verification
    scales = scales_for(effects, conds, moist)
    bounds = {e.name: (min(e.value(e.bounds[0]), 0.0) if np.isfinite(e.bounds[0]) else -np.inf,
                       e.value(e.bounds[1]) if np.isfinite(e.bounds[1]) else np.inf) for e in effects}
    out: dict[str, Any] = {"observables": observables, "measured": measured, "gaps": gaps,
                           "signature_centre_coded": x0.tolist(), "verification": vref}

    def analyse(runs_now):
        sur = local_linear_surrogate(runs_now, factor_cols, observables)
        res = attribute(gaps, sur, scales, bounds)
        return sur, res

    if not [o for o in measured if o != TARGET_OBSERVABLE]:
        sur = local_linear_surrogate(runs, factor_cols, observables)
        R, _ = sur.recalibrated()
        spread = (R.std(axis=1) / sur.noise.reindex(R.index).clip(lower=1e-12)).drop(TARGET_OBSERVABLE,
                                                                                       errors="ignore")
        x = str(spread.idxmax()) if not spread.empty else "height_m"
        out.update(kind="not_identifiable", measure=x, verdict=(
            "not identifiable with these observables — the angle alone cannot tell the candidates apart "
            f"once the base is re-calibrated; also measure {x} (and the heap profile) to separate them"))
        out["signatures"] = _signature_summary(sur, [e.name for e in effects if e.name in sur.S.columns])
        return out
    try:
        sur, res = analyse(runs)
    except InputError as exc:
        return {**out, "verdict": f"attribution impossible: {exc}", "kind": "insufficient", "simulations": sim.used}
    # phase 2: spend what is left (minus the shrinkage reserve) on the effects that matter for the ranking
    reserve = len(conds) * reps_verify
    extra = sim.left - reserve
    if signatures_path is None and extra > 0:
        top = res["ranking"][:3]
        more = sim.run(_more_replicates(case, x0, effects, top, extra, "S", {}), "signatures2")
        if not more.empty:
            runs = pd.concat([runs, more], ignore_index=True)
            sur, res = analyse(runs)
    runs.to_csv(out_dir / "signature_runs.csv", index=False)
    boot = bootstrap_attribution(gaps, runs, factor_cols, observables, n_boot=n_boot, seed=seed, scales=scales,
                                 bounds=bounds)
    v = verdict(res, boot, sur, measured, significant_gap=significant_gap)
    out.update(v)
    out["cells"] = res["cells"]
    out["signatures"] = _signature_summary(sur, list(res["effects"]))
    out["predicted_shrinkage"] = _shrinkage_table(res, v)
    # step 3: re-calibrate with the top effect and re-run the verification (if the budget allows)
    if v.get("kind") in ("identified", "not_identifiable") and sim.left >= len(conds):
        out["shrinkage"] = _shrink_runs(case, sim, sur, res, v, verification, physical, conds, scales,
                                        factor_cols, effects, reps_verify)
    out["simulations"] = sim.used
    return out


def _signature_summary(sur: LocalSurrogate, names: list[str]) -> dict:
    R, P = sur.recalibrated()
    return {e: {"raw": sur.S[e].to_dict(), "raw_se": sur.S_se[e].to_dict(), "recalibrated": R[e].to_dict(),
                "scale": sur.noise.to_dict()} for e in names}


def _shrinkage_table(res: dict, v: dict) -> list[dict]:
    """Held-out (leave-one-condition-out) gap before → after adding the top effect, per cell."""
    top = v.get("effect") or (v.get("candidates") or res["ranking"])[0]
    c = res["cells"]
    c = c[c["effect"] == top]
    return [{"effect": top, "condition": r.condition, "observable": r.observable, "before": r.before,
             "after": r.after, "se": r.se} for r in c.itertuples()]


def _shrink_runs(case, sim, sur, res, v, verification, physical, conds, scales, factor_cols, effects,
                 reps) -> dict:
    """Re-calibrate with the top effect at its magnitude fitted without the condition (LOCO), run the
    verification again, compare the gap before → after per condition and observable (held-out data)."""
    from .effects import section_overrides

    top = v.get("effect") or v["candidates"][0]
    e = {x.name: x for x in effects}[top]
    k = res["effects"][top]["k"]
    moist = conditions_moisture(case, physical)
    jobs = []
    pts = verification.points.set_index("condition")
    cells = res["cells"]
    kf = cells[cells["effect"] == top].groupby("condition")["k_fold"].first().to_dict()
    for ci, c in enumerate(conds):
        if c not in pts.index:
            continue
        x = np.array([(pts.loc[c, f.name] - f.center) / f.half_range for f in case.factors])
        # held out: the magnitude fitted without this condition (leave-one-condition-out)
        val = kf.get(c, k) * scales[top].get(c, 1.0)
        # the effect moves the angle by S[angle]·val: step the base back so the target is still met
        x = np.clip(recalibrated_point(sur, x, -float(sur.S.loc[TARGET_OBSERVABLE, top]) * val, factor_cols),
                    -1.682, 1.682)
        mag = val / e.value(1.0, moist.get(c)) if e.value(1.0, moist.get(c)) else 0.0
        mag = float(np.clip(mag, *e.bounds))
        ov = section_overrides(case, e.apply(case, mag, moisture=moist.get(c)))
        jobs += [{"name": f"X{ci + 1:02d}-{r + 1}", "factors": _actual(case, x), "condition": c, "effect": top,
                  "magnitude": val, "overrides": ov} for r in range(reps)]
    rows = sim.run(jobs, "shrinkage")
    if rows.empty:
        return {"effect": top, "status": "no shrinkage simulation succeeded"}
    after = gaps_table(physical, summarize_replicates(rows, ("condition",)))
    before = gaps_table(physical, verification.sims)
    m = before.merge(after, on=["condition", "observable"], suffixes=("_before", "_after"))
    m = m[m["observable"] != TARGET_OBSERVABLE]
    w = 1 / np.maximum(m["se_before"], 1e-12) ** 2
    rb = float(np.sqrt(np.mean(w * m["gap_before"] ** 2))) if len(m) else float("nan")
    ra = float(np.sqrt(np.mean(w * m["gap_after"] ** 2))) if len(m) else float("nan")
    return {"effect": top, "magnitude": k, "cells": m, "rms_before_se_units": rb, "rms_after_se_units": ra,
            "shrinkage": 1 - ra / rb if rb > 0 else float("nan"), "simulations": int(len(rows))}
