"""Which unmodelled effect causes the sim-to-real gap, and how far it shrinks once the effect is added.

Step 2 and 3 of the diagnosis (step 1, where the gap lies, is :mod:`cotton_calib.diagnose`):

- pure functions over signature tables — :func:`local_linear_surrogate`, :func:`attribute`,
  :func:`bootstrap_attribution`, :func:`verdict`, :func:`collinearity`, :func:`separating_observable`,
  and over re-verification results — :func:`contenders`, :func:`settle_by_reverification`;
- the simulations that measure signatures and shrinkage — :class:`SimulationBudget`, :func:`attribute_case`
  (through :mod:`cotton_calib.runner`, so resumable and on any executor).

The model is written up in ``docs/diagnose.md``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Iterable, Sequence

import numpy as np
import pandas as pd
from scipy import stats

from .diagnose import (ALPHA, OBSERVABLES, TARGET_OBSERVABLE, Verification, _read_csv, conditions_moisture,
                       summarize_replicates)
from .design import resolve_alpha
from .errors import InputError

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


def recalibration_prior(point: Sequence[float] | None, box: float | None, tau: float, n: int
                        ) -> tuple[np.ndarray, np.ndarray]:
    """Mean and variance per factor of the re-calibration offset δ (truth − calibrated point, coded):
    N(0, τ²), truncated to the searched region ``[−box, box]`` around ``point`` when both are given."""
    if point is None or box is None or tau <= 0:
        return np.zeros(n), np.full(n, tau * tau)
    x = np.asarray(point, float)
    lo, hi = (-box - x) / tau, (box - x) / tau
    lo, hi = np.minimum(lo, -1e-6), np.maximum(hi, 1e-6)  # a point on the bound keeps a sliver of freedom
    t = stats.truncnorm(lo, hi)
    return tau * np.asarray(t.mean(), float), tau * tau * np.asarray(t.var(), float)


def structural_fraction(sse: float, sse0: float, noise: float) -> float:
    """Share of the *structural* held-out gap an effect removes: ``1 − (SSE − n)/(SSE₀ − n)``.

    In whitened (Mahalanobis) units the noise alone contributes ``n`` (its expectation: one per cell) to
    both the SSE without the effect (SSE₀) and with it (SSE), so the raw ``1 − SSE/SSE₀`` can never reach
    1 even for the true effect: with a gap of 2 SE RMS it stops at 75 %. Removing the noise floor from both
    measures what the issue's gap budget calls the structural remainder. NaN when SSE₀ ≤ n (no gap above
    the noise floor to explain); the after-part is clipped at 0 (an effect cannot remove noise).
    """
    s0 = sse0 - noise
    if not s0 > 0:
        return float("nan")
    return 1.0 - max(sse - noise, 0.0) / s0


def structural_rms(rms: float) -> float:
    """RMS gap in SE units with the noise floor (1 SE) removed in quadrature: ``√max(rms² − 1, 0)``."""
    return math.sqrt(max(rms * rms - 1.0, 0.0))


def structural_shrinkage(rms_before: float, rms_after: float) -> float:
    """``1 − structural_rms(after)/structural_rms(before)``; NaN when nothing is above the floor before."""
    sb = structural_rms(rms_before)
    return 1 - structural_rms(rms_after) / sb if sb > 0 else float("nan")


def targeted_test(chi2: float, chi2_after: dict[str, float], p_omnibus: float) -> dict:
    """A second test of "is there a structural gap?", aimed at the candidates' directions.

    The omnibus χ² spreads its power over every cell; a gap that lies along one candidate's signature
    shows up much more strongly as the drop Δχ² = χ² − χ²(with that effect), ~ χ²₁ under no gap (less with
    a bounded magnitude: conservative). The largest drop over the m candidates is tested with Bonferroni
    (p·m), and the decision ``p`` combines both tests with Bonferroni (2·min) so the familywise level stays α.
    """
    if not chi2_after:
        return {"p_omnibus": p_omnibus}
    drops = {e: max(chi2 - c, 0.0) for e, c in chi2_after.items()}
    best = max(drops, key=drops.get)
    p_t = min(1.0, float(stats.chi2.sf(drops[best], 1)) * len(drops))
    return {"p_omnibus": p_omnibus, "targeted_effect": best, "targeted_delta_chi2": drops[best],
            "targeted_p": p_t, "p": min(1.0, 2.0 * min(p_omnibus, p_t))}


def attribute(gaps: pd.DataFrame, surrogate: LocalSurrogate, scales: dict[str, dict[str, float]] | None = None,
              bounds: dict[str, tuple[float, float]] | None = None, target: str = TARGET_OBSERVABLE,
              fit_observables: Sequence[str] | None = None, heldout_observables: Sequence[str] | None = None,
              recal_scale: float = 1.0, points: dict[str, Sequence[float]] | None = None,
              box: float | None = None, noise_floor: float = 1.0) -> dict:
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
    points, box
        Each condition's calibrated point (coded, factor order of ``surrogate.J``) and the half-width of the
        coded region the calibration searched (e.g. the design's α). The truth lies inside it too, so the
        offset δ_c is the N(0, recal_scale²) prior truncated to ``[−box − x_c, box − x_c]`` per factor: a
        point calibrated against a bound (a target the base model cannot reach) keeps no freedom beyond it,
        and the gap is modelled with the truncated mean ``J·m_c`` and covariance ``J·diag(v_c)·Jᵀ``.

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
    SSE_heldout(effect)/SSE_heldout(no effect), ``explained_structural`` the same with the noise floor
    (``noise_floor`` per held-out cell; 2 for bootstrap draws, which add a second noise) removed from both
    (:func:`structural_fraction`), ``rms_before/after_se_units`` of the held-out gap,
    ``chi2_after``), ``ranking`` (best first), ``structural`` (χ² test of the gaps against Σ: is there any
    gap the re-calibration and the noise cannot make? — ``p_omnibus``; plus :func:`targeted_test`; ``p`` is
    the combined decision), ``cells`` (held-out before/after per effect).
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
    tau = float(recal_scale)
    nf = J.shape[1]
    prior = {c: recalibration_prior(None if points is None else points.get(c), box, tau, nf) for c in conds}

    def block(c, obs_set):
        """Whitening of the cells of condition c restricted to obs_set: (cells, L⁻¹, g − J·m_c)."""
        cell = g[(g["condition"] == c) & g["observable"].isin(obs_set)]
        if cell.empty:
            return cell, None, None
        Jc = J.loc[cell["observable"]].to_numpy(float)
        mean, var = prior[c]
        cov = np.diag(cell["se"].to_numpy(float) ** 2) + Jc @ np.diag(var) @ Jc.T
        Linv = np.linalg.inv(np.linalg.cholesky(cov + 1e-18 * np.eye(len(cell))))
        return cell, Linv, cell["gap"].to_numpy(float) - Jc @ mean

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
            "explained_structural": structural_fraction(sse, sse0, n_held * noise_floor),
            "sse_heldout": sse, "sse0_heldout": sse0, "n_heldout": n_held,
            "rms_before_se_units": math.sqrt(sse0 / max(n_held, 1)),
            "rms_after_se_units": math.sqrt(sse / max(n_held, 1)),
            "chi2_after": chi_after, "chi2_after_p": float(stats.chi2.sf(chi_after, max(len(g) - 1, 1))),
            "design": whitened,
        }
    ranking = sorted(out_effects, key=lambda e: -out_effects[e]["explained"])
    structural.update(targeted_test(chi2, {e: v["chi2_after"] for e, v in out_effects.items()}, structural["p"]))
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
            res = attribute(gg, local_linear_surrogate(r, factor_cols, list(fitted)), noise_floor=2.0, **kwargs)
        except (InputError, np.linalg.LinAlgError):
            continue
        first = res["ranking"][0]
        for e, v in res["effects"].items():
            rows.append({"draw": bi, "effect": e, "explained": v["explained"],
                         "explained_structural": v["explained_structural"], "k": v["k"], "first": e == first})
    return pd.DataFrame(rows)


def verdict(result: dict, boot: pd.DataFrame | None, surrogate: LocalSurrogate, measured: Iterable[str],
            alpha: float = ALPHA, min_explained: float = 0.5, collinear: float = 0.9,
            significant_gap: bool | None = None) -> dict:
    """Honest answer from an attribution: one of

    - ``no significant structural gap`` — the constant-target gaps are within their SEs: neither the
      omnibus χ² test nor the targeted test of the best candidate direction (:func:`targeted_test`) rejects,
      combined with Bonferroni;
    - ``none of the candidates explains it`` — the best effect explains < ``min_explained`` of the held-out
      structural gap (the noise floor removed, :func:`structural_fraction`; the raw share when the held-out
      gap is not above the floor), or its lower bootstrap bound is ≤ 0;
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
        es = v.get("explained_structural", float("nan"))
        s = {"explained_raw": v["explained"], "explained_structural": es,
             # the verdict's figure: the structural share when there is a gap above the noise floor
             "explained": es if np.isfinite(es) else v["explained"],
             "k": v["k"], "k_se": v["k_se"], "rms_before_se_units": rb,
             "rms_after_se_units": ra, "shrinkage": 1 - ra / rb if rb > 0 else 0.0,
             "structural_shrinkage": structural_shrinkage(rb, ra)}
        if boot is not None and not boot.empty:
            b = boot[boot["effect"] == e]
            col = b["explained_structural"] if "explained_structural" in b and np.isfinite(es) else b["explained"]
            col = col.where(np.isfinite(col), b["explained"])
            s.update({"explained_ci": [float(col.quantile(0.025)), float(col.quantile(0.975))],
                      "explained_median": float(col.median()), "p_first": float(b["first"].mean()),
                      "k_ci": [float(b["k"].quantile(0.025)), float(b["k"].quantile(0.975))]})
        summ[e] = s
    ranking = result["ranking"]
    out = {"ranking": ranking, "effects": summ, "structural_test": result["structural"]}
    struct_sig = result["structural"]["p"] < alpha
    if significant_gap is False or not struct_sig:
        st_ = result["structural"]
        tgt = (f"; best single candidate {st_['targeted_effect']}: Δχ² = {st_['targeted_delta_chi2']:.1f}, "
               f"p = {st_['targeted_p']:.2f} over {len(result['effects'])}") if "targeted_p" in st_ else ""
        out.update(kind="none_significant", verdict="no significant structural gap "
                   f"(χ² = {st_['chi2']:.1f}, df = {st_['df']}, p = {st_.get('p_omnibus', st_['p']):.2f}{tgt}; "
                   f"combined p = {st_['p']:.2f})")
        return out
    top = ranking[0]
    st = summ[top]
    lo = st.get("explained_ci", [st["explained"]])[0]
    if st["explained"] < min_explained or lo <= 0:
        out.update(kind="unexplained", verdict="none of the candidates explains it (best: "
                   f"{top}, {100 * st['explained']:.0f} % of the held-out structural gap)")
        return out
    if len(ranking) > 1:
        second = ranking[1]
        s2 = summ[second]
        if "p_first" in st:  # bootstrap: the top effect does not come first in ≥ 80 % of the draws
            close = st["p_first"] < 0.8
        else:  # no bootstrap: the runner-up's held-out SSE is within a factor 2 of the top one's
            close = (1 - s2["explained_raw"]) <= 2 * max(1 - st["explained_raw"], 1e-12)
        cos = collinearity(result, top, second)
        out["runner_up"] = {"effect": second, "cosine": cos}
        if close and cos >= collinear:
            x = separating_observable(surrogate, result, top, second, measured)
            out.update(kind="not_identifiable", candidates=[top, second], measure=x,
                       verdict=f"not identifiable with these observables — also measure {x} to separate "
                               f"{top} from {second}")
            return out
    out.update(kind="identified", effect=top,
               verdict=f"{top} explains {100 * st['explained']:.0f} % of the held-out structural gap "
                       f"(magnitude {st['k']:.3g} ± {st['k_se']:.2g}; held-out RMS gap {st['rms_before_se_units']:.2f}"
                       f" → {st['rms_after_se_units']:.2f} SE)")
    return out


# ============================================================ step 2-3: simulations (signatures, shrinkage)
def _pooled_sd(table: pd.DataFrame, extra: pd.Series | None = None, extra_df: float = 0.0) -> pd.Series:
    """Per observable: the SD pooled over conditions, ``sqrt(Σ (n−1) sd² / Σ (n−1))`` (plus an ``extra``
    per-observable SD with ``extra_df`` degrees of freedom, e.g. the pure error of :func:`replicate_noise`)."""
    t = table.assign(w=(table["n"] - 1).clip(lower=0))
    t = t[np.isfinite(t["sd"])]
    num = (t["w"] * t["sd"] ** 2).groupby(t["observable"]).sum()
    den = t.groupby("observable")["w"].sum()
    if extra is not None and extra_df > 0:
        ex = extra.reindex(num.index.union(extra.index))
        num = num.reindex(ex.index, fill_value=0.0) + extra_df * ex.fillna(0.0) ** 2
        den = den.reindex(ex.index, fill_value=0.0) + extra_df * ex.notna()
    return np.sqrt(num / den.where(den > 0))


def replicate_noise(runs: pd.DataFrame, observables: Iterable[str]) -> dict:
    """Pure replicate scatter of the simulations: the SD of the base replicates (same point, other seeds)
    per observable, as ``gaps_table`` keywords. Not the signature fit's residual SD, which also holds the
    effects' non-linearity (a 2× slower lift is not 2× the discharge time)."""
    if runs is None or runs.empty or "effect" not in runs.columns:
        return {}
    base = runs[runs["effect"].astype(str) == "base"]
    cols = [o for o in observables if o in base.columns]
    fcols = [c for c in base.columns if c.endswith("_coded")]
    if len(base) < 2 or not cols:
        return {}
    # pooled within groups of runs at the same factor point (the base replicates; single steps add nothing)
    key = base[fcols].round(9).astype(str).agg("|".join, axis=1) if fcols else pd.Series(0, index=base.index)
    vals = base[cols].apply(pd.to_numeric, errors="coerce")
    ss = ((vals - vals.groupby(key).transform("mean")) ** 2).sum()
    df = (vals.notna().groupby(key).sum() - 1).clip(lower=0).sum()  # Σ (n_group − 1) per observable
    if float(df.max()) <= 0:
        return {}
    return {"sim_noise": np.sqrt(ss / df.where(df > 0)), "sim_noise_df": float(df[df > 0].min())}


def gaps_table(physical: pd.DataFrame, sims: pd.DataFrame, pool: bool = True,
               sim_noise: pd.Series | None = None, sim_noise_df: float = 0.0) -> pd.DataFrame:
    """``condition, observable, gap, se``: physical − simulation means, SE of the difference.

    With ``pool`` the SD of each side is pooled per observable over the conditions (the replicate scatter
    of a heap does not depend much on the condition, and an SD from 2–3 replicates is too rough to weight
    by), the simulation side also with ``sim_noise`` (the signature base replicates' pure error from
    :func:`replicate_noise`, ``sim_noise_df`` degrees of freedom). Cells whose SE is unknown (a side with a single value and sd 0) are left out:
    they would carry an infinite weight."""
    m = physical.merge(sims, on=["condition", "observable"], suffixes=("_p", "_s"))
    if pool and not m.empty:
        sd_p = _pooled_sd(physical)
        sd_s = _pooled_sd(sims, sim_noise, sim_noise_df)
        m["sd_p"] = m["observable"].map(sd_p).fillna(m["sd_p"])
        m["sd_s"] = m["observable"].map(sd_s).fillna(m["sd_s"])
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
        from .synth import measure_run_photo, timed_row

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
                   **j["factors"], **_coded(self.case, j["factors"]), **obs,
                   **timed_row(r)}
            rows.append(row)
        self.rows.extend(rows)
        return pd.DataFrame(rows)


def search_box(case) -> float:
    """Half-width of the coded region a calibration searches: the design's axial distance α."""
    return resolve_alpha(case.design.alpha, len(case.factors), case.design.center_points)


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
    for rep in range(reps_step):
        for i, f in enumerate(case.factors):
            for sign, label in ((-1.0, "stepm"), (1.0, "step")):
                if sign > 0 and rep == 0:
                    continue  # the first + step is planned above
                x = x0.copy()
                x[i] += sign * step
                jobs.append({"name": f"{tag}{label}-{f.name}-{rep + 1}", "factors": _actual(case, x)})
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
                   reps_verify: int = 2, n_boot: int = 100, reps_step: int = 1, max_contenders: int = 2,
                   secant: bool = True) -> dict:
    """Steps 2–3 with simulations: signatures → attribution → verdict → (budget left) shrinkage runs.

    Without verification simulations (e.g. synthetic data on the tiny case) the base model is calibrated
    here with the local linear surrogate (minimum-norm step from the signature centre to each physical
    angle) and verified with ``reps_verify`` runs per condition. With ``secant`` and budget left, a best
    candidate that its re-verification did not confirm is re-verified once more at the magnitude
    :func:`secant_plan` derives from that measurement.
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
        runs = sim.run(_plan_signatures(case, x0, effects, step, reps_base, "S", reps_step=reps_step),
                       "signatures")
    if runs.empty or (runs["effect"] == "base").sum() < 2:
        return {"verdict": "not enough signature simulations (raise --budget)", "kind": "insufficient",
                "simulations": sim.used}
    observables = [o for o in OBSERVABLES if o in runs.columns and runs[o].notna().sum() > len(factor_cols) + 1]

    # the base model's simulations at each condition's calibrated point
    box = search_box(case)
    if verification is None or verification.sims.empty:
        sur0 = local_linear_surrogate(runs, factor_cols, observables)
        ang = physical[physical["observable"] == TARGET_OBSERVABLE].set_index("condition")["mean"]
        jobs, points = [], {}
        for ci, c in enumerate(conds):
            x = recalibrated_point(sur0, x0, float(ang.get(c, sur0.base[TARGET_OBSERVABLE]) -
                                                   sur0.base[TARGET_OBSERVABLE]), factor_cols)
            x = np.clip(x, -box, box)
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
    pool = replicate_noise(runs, observables)
    gaps = gaps_table(physical, verification.sims, **pool)
    measured = sorted(set(gaps["observable"]))
    vref = verification
    scales = scales_for(effects, conds, moist)
    bounds = {e.name: (min(e.value(e.bounds[0]), 0.0) if np.isfinite(e.bounds[0]) else -np.inf,
                       e.value(e.bounds[1]) if np.isfinite(e.bounds[1]) else np.inf) for e in effects}
    out: dict[str, Any] = {"observables": observables, "measured": measured, "gaps": gaps,
                           "signature_centre_coded": x0.tolist(), "verification": vref}

    # each condition's calibrated point (coded) and the region the calibration searched: the truth lies
    # inside it, so a point calibrated against a bound has no re-calibration freedom beyond it
    vp = verification.points.set_index(verification.points["condition"].astype(str))
    points = {c: np.array([(float(vp.loc[c, f.name]) - f.center) / f.half_range for f in case.factors])
              for c in conds if c in vp.index and all(f.name in vp.columns for f in case.factors)}
    prior_kw = {"points": points, "box": box}

    def analyse(runs_now):
        sur = local_linear_surrogate(runs_now, factor_cols, observables)
        res = attribute(gaps, sur, scales, bounds, **prior_kw)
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
                                 bounds=bounds, **prior_kw)
    v = verdict(res, boot, sur, measured, significant_gap=significant_gap)
    out.update(v)
    out["cells"] = res["cells"]
    out["signatures"] = _signature_summary(sur, list(res["effects"]))
    out["predicted_shrinkage"] = _shrinkage_table(res, v)
    # step 3: re-calibrate with the top effect (also the best candidate of an "unexplained" verdict) and
    # re-run the verification, as far as the budget goes; when the prediction does not settle the ranking,
    # the close contenders too, and the measurement decides between them
    if v.get("kind") in ("identified", "not_identifiable", "unexplained"):
        done = []
        for e in contenders(v, max_n=max_contenders):
            if sim.left < len(conds):
                break
            done.append(_shrink_runs(case, sim, sur, res, e, verification, physical, conds, scales,
                                     factor_cols, effects, reps_verify, pool))
        ok = [r for r in done if r.get("effect") and "structural_shrinkage" in r]
        if secant and ok and not any(_confirmed(r, 0.5) for r in ok) and sim.left >= len(conds):
            # none confirmed: one more re-verification of the best, its magnitude corrected by the response
            # the first one measured (leave-one-condition-out); it replaces the first pass
            i = int(np.argmax([np.nan_to_num(r["structural_shrinkage"], nan=-np.inf) for r in ok]))
            first = ok[i]
            plan2 = secant_plan(sur, first, physical, scales, factor_cols, bounds[first["effect"]], box)
            if plan2:
                r2 = _shrink_runs(case, sim, sur, res, first["effect"], verification, physical, conds, scales,
                                  factor_cols, effects, reps_verify, pool, plan=plan2, tag="-secant")
                if "structural_shrinkage" in r2:
                    r2["first_pass"] = {k: first.get(k) for k in ("magnitude", "shrinkage", "structural_shrinkage",
                                                                  "structural_shrinkage_ci")}
                    ok[i] = r2
        out.update(settle_by_reverification(
            out, ok, min_explained=0.5, measure=lambda a, b: separating_observable(sur, res, a, b, measured)))
        if done and "shrinkage" not in out:
            out["shrinkage"] = done[0]
    out["simulations"] = sim.used
    return out


def contenders(v: dict, max_n: int = 2, p_close: float = 0.2, explained_close: float = 0.1) -> list[str]:
    """Candidates worth re-verifying, best first: the verdict's effect (or the ranking's first) and, when
    the prediction does not settle it, the runners-up that come first in ≥ ``p_close`` of the bootstrap
    draws or explain within ``explained_close`` of the first's share — at most ``max_n``. A prediction
    without such a runner-up spends the budget on its own effect only."""
    eff = v.get("effects", {})
    first = v.get("effect") or (v.get("candidates") or v.get("ranking") or [None])[0]
    if first is None:
        return []
    out = [first] + [c for c in v.get("candidates", []) if c != first]
    top = eff.get(first, {})
    for e in v.get("ranking", []):
        if len(out) >= max_n:
            break
        if e in out:
            continue
        s = eff.get(e, {})
        near = s.get("explained", -np.inf) >= top.get("explained", np.inf) - explained_close
        if s.get("p_first", 0.0) >= p_close or near:
            out.append(e)
    return out[:max_n]


def _confirmed(shr: dict, min_explained: float) -> bool:
    ci = shr.get("structural_shrinkage_ci") or [float("nan")]
    s = shr.get("structural_shrinkage", float("nan"))
    return bool(np.isfinite(s) and s >= min_explained and np.isfinite(ci[0]) and ci[0] > 0)


def settle_by_reverification(v: dict, reverified: list[dict], min_explained: float = 0.5,
                             measure: Callable[[str, str], str | None] | None = None) -> dict:
    """The re-verification is the direct test of a candidate: added at its held-out magnitude, re-calibrated
    and re-run, does it remove ≥ ``min_explained`` of the held-out structural gap (bootstrap lower bound
    > 0)? Sets ``confirmed`` on every entry of ``reverified`` and returns the verdict's update:

    - none confirmed: the predicted verdict stands (``shrinkage`` = the first candidate's, not confirmed);
    - one confirmed: it is named ("identified, confirmed by re-verification"), also over a prediction that
      ranked another candidate first — the measurement outranks the linear prediction;
    - several confirmed: "not identifiable" between them (best measured shrinkage first), with the
      observable ``measure(best, second)`` names as the one that would separate them.
    """
    if not reverified:
        return {}
    for r in reverified:
        r["confirmed"] = _confirmed(r, min_explained)
    ok = sorted((r for r in reverified if r["confirmed"]), key=lambda r: -r["structural_shrinkage"])
    upd: dict[str, Any] = {"shrinkage": ok[0] if ok else reverified[0]}
    if len(reverified) > 1:
        upd["reverified"] = [{k: r.get(k) for k in ("effect", "magnitude", "structural_shrinkage",
                                                     "structural_shrinkage_ci", "shrinkage", "confirmed",
                                                     "first_pass")}
                             for r in reverified]
    if not ok:
        return upd
    best = ok[0]
    top = best["effect"]
    ci = best["structural_shrinkage_ci"]
    if len(ok) > 1:
        others = [r["effect"] for r in ok[1:]]
        x = (measure(top, others[0]) if measure else None) or "the heap profile"
        return {**upd, "kind": "not_identifiable", "candidates": [top, *others], "measure": x,
                "confirmed_by": "re-verification", "predicted_verdict": v.get("verdict"), "effect": None,
                "verdict": (f"not identifiable with these observables — re-verified, {top} and "
                            f"{', '.join(others)} each remove ≥ {100 * min_explained:.0f} % of the structural gap "
                            f"({top}: {100 * best['structural_shrinkage']:.0f} %); also measure {x} to "
                            f"separate them")}
    if v.get("kind") == "identified" and v.get("effect") == top:
        return upd  # the prediction, borne out
    pred = v.get("effects", {}).get(top, {}).get("explained", float("nan"))
    fp = best.get("first_pass") or {}
    step = (f" after a secant step on its magnitude (first pass {100 * fp['structural_shrinkage']:.0f} %)"
            if np.isfinite(fp.get("structural_shrinkage", float("nan"))) else "")
    rest = [r for r in reverified if r is not best]
    tail = "".join(f"; {r['effect']}, re-verified too, removes {100 * r['structural_shrinkage']:.0f} %"
                   for r in rest if np.isfinite(r.get("structural_shrinkage", float("nan"))))
    return {**upd, "kind": "identified", "effect": top, "confirmed_by": "re-verification",
            "predicted_verdict": v.get("verdict"), "candidates": [],
            "verdict": (f"{top} explains it: added and re-verified on held-out data, it removes "
                        f"{100 * best['structural_shrinkage']:.0f} % of the structural gap{step} (CI {100 * ci[0]:.0f}…"
                        f"{100 * ci[1]:.0f} %; RMS {best['rms_before_se_units']:.2f} → "
                        f"{best['rms_after_se_units']:.2f} SE, noise floor 1 SE); the linear prediction alone "
                        f"gave {100 * pred:.0f} %{tail}")}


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


def _loco_plan(case, sur, res, top: str, verification, physical, conds, scales, factor_cols, effects) -> dict:
    """First re-verification of effect ``top``: per condition its magnitude fitted without the condition
    (leave-one-condition-out) and the base point stepped back so the target is still met.
    ``{condition: {"coded": x, "value": value in force}}``."""
    k = res["effects"][top]["k"]
    box = search_box(case)
    pts = verification.points.set_index("condition")
    cells = res["cells"]
    kf = cells[cells["effect"] == top].groupby("condition")["k_fold"].first().to_dict()
    plan = {}
    for c in conds:
        if c not in pts.index:
            continue
        x = np.array([(pts.loc[c, f.name] - f.center) / f.half_range for f in case.factors])
        val = kf.get(c, k) * scales[top].get(c, 1.0)
        # the effect moves the angle by S[angle]·val: step the base back so the target is still met
        x = np.clip(recalibrated_point(sur, x, -float(sur.S.loc[TARGET_OBSERVABLE, top]) * val, factor_cols),
                    -box, box)
        plan[c] = {"coded": x.tolist(), "value": float(val), "k": float(kf.get(c, k))}
    return plan


def _response_shape(v: np.ndarray, d: np.ndarray, w: np.ndarray, beta_range=(-0.5, 4.0)) -> tuple[np.ndarray, float]:
    """Fit ``d[c, o] ≈ a_o · h(v_c)``, ``h(v) = v·(1 + β·v/v_max)``: one response direction ``a`` and one
    shared curvature β (bounded so h stays monotone) over the conditions' values ``v`` (weights ``w``).
    Returns ``(a, β / v_max)``."""
    from scipy.optimize import minimize_scalar

    vmax = float(np.max(np.abs(v)))

    def fit(beta):
        h = v * (1 + beta * v / vmax)
        den = (w * h[:, None] ** 2).sum(axis=0)
        a = np.where(den > 0, (w * h[:, None] * d).sum(axis=0) / np.where(den > 0, den, 1), 0.0)
        return a, float((w * (d - h[:, None] * a) ** 2).sum())

    best = minimize_scalar(lambda b: fit(b)[1], bounds=beta_range, method="bounded")
    return fit(best.x)[0], float(best.x) / vmax


def secant_plan(sur: LocalSurrogate, first: dict, physical: pd.DataFrame, scales: dict, factor_cols,
                bounds: tuple[float, float] = (-np.inf, np.inf), box: float = np.inf, max_factor: float = 3.0
                ) -> dict:
    """A second re-verification of ``first["effect"]`` at magnitudes re-fitted on the response the first
    one measured.

    The first re-verification ran the effect at value v_c at every condition and measured its response on
    the held-out observables, ``d_c = gap_before − gap_after`` (= simulation after − before: the physical
    data cancel, so d_c is simulation only). Fitted over all conditions as one direction with a shared
    curvature, ``d ≈ a·v(1 + β·v)`` (:func:`_response_shape`), it describes the effect between and beyond
    the magnitudes run — unlike the linear signature from one or two runs at the base point, which
    misjudges a convex response such as cohesion's. Condition c is then re-run at the k that best explains
    the physical gaps of the *other* conditions with this response (leave-one-condition-out: c's held-out
    physical cells stay unused), limited to a factor ``max_factor`` per step and to ``bounds``; its base
    point is stepped by the measured angle miss at c (the angle is calibration data, not held out) and by
    the signature's angle change for the new value. Returns ``{condition: {"coded", "value", "k",
    "curvature"}}``; empty when fewer than two conditions ran the effect or the fitted response runs
    against the other conditions' gaps.
    """
    from scipy.optimize import minimize_scalar

    e = first["effect"]
    R, _ = sur.recalibrated()
    m = first["cells"]
    m = m[m["observable"].isin(R.index)]
    plan0 = first["plan"]
    conds = [c for c in plan0 if plan0[c].get("value") and c in set(m["condition"])]
    obs = sorted(set(m["observable"]))
    if len(conds) < 2 or not obs:
        return {}
    tab = m.set_index(["condition", "observable"])

    def grid(col):
        return np.array([[float(tab[col].get((c, o), np.nan)) for o in obs] for c in conds])

    b, a_, se = grid("gap_before"), grid("gap_after"), grid("se_before")
    w = np.where(np.isfinite(b + a_ + se), 1 / np.where(np.isfinite(se) & (se > 0), se, np.inf) ** 2, 0.0)
    b, d = np.nan_to_num(b), np.nan_to_num(b - a_)
    v = np.array([plan0[c]["value"] for c in conds])
    s_c = np.array([scales[e].get(c, 1.0) for c in conds])
    a, beta = _response_shape(v, d, w)
    after = first["after"]
    ang = physical[physical["observable"] == TARGET_OBSERVABLE].set_index("condition")["mean"]
    sim_ang = after[after["observable"] == TARGET_OBSERVABLE].set_index("condition")["mean"]
    plan = {}
    for i, c in enumerate(conds):
        k0 = plan0[c]["k"]
        others = [j for j in range(len(conds)) if j != i]
        if k0 == 0 or not others:
            continue

        def sse(k):
            vv = k * s_c[others]
            pred = (vv * (1 + beta * vv))[:, None] * a
            return float((w[others] * (b[others] - pred) ** 2).sum())

        pred0 = (v[others] * (1 + beta * v[others]))[:, None] * a
        if not float((w[others] * b[others] * pred0).sum()) > 0:
            continue  # the measured response runs against the other conditions' gaps
        lo, hi = sorted((k0 / max_factor, k0 * max_factor))
        lo, hi = max(lo, bounds[0]), min(hi, bounds[1])
        if not lo < hi:
            continue
        k_new = float(minimize_scalar(sse, bounds=(lo, hi), method="bounded").x)
        val = k_new * s_c[i]
        miss = float(ang.get(c, np.nan) - sim_ang.get(c, np.nan))
        miss = miss if np.isfinite(miss) else 0.0
        dt = miss - float(sur.S.loc[TARGET_OBSERVABLE, e]) * (val - plan0[c]["value"])
        x = np.clip(recalibrated_point(sur, np.asarray(plan0[c]["coded"], float), dt, factor_cols), -box, box)
        plan[c] = {"coded": x.tolist(), "value": float(val), "k": k_new, "curvature": beta}
    return plan


def _shrink_runs(case, sim, sur, res, effect: str, verification, physical, conds, scales, factor_cols, effects,
                 reps, pool: dict | None = None, plan: dict | None = None, tag: str = "") -> dict:
    """Re-calibrate with ``effect`` and run the verification again (``plan``: per condition the coded point
    and value; default :func:`_loco_plan`), then compare the gap before → after per condition and
    observable (held-out data: the target angle is left out)."""
    from .effects import section_overrides

    e = {x.name: x for x in effects}[effect]
    moist = conditions_moisture(case, physical)
    if plan is None:
        plan = _loco_plan(case, sur, res, effect, verification, physical, conds, scales, factor_cols, effects)
    jobs = []
    for ci, c in enumerate(conds):
        if c not in plan:
            continue
        x, val = plan[c]["coded"], plan[c]["value"]
        unit = e.value(1.0, moist.get(c))
        mag = float(np.clip(val / unit if unit else 0.0, *e.bounds))
        ov = section_overrides(case, e.apply(case, mag, moisture=moist.get(c)))
        jobs += [{"name": f"X{ci + 1:02d}-{effect}{tag}-{r + 1}", "factors": _actual(case, x), "condition": c,
                  "effect": effect, "magnitude": val, "overrides": ov} for r in range(reps)]
    rows = sim.run(jobs, f"shrinkage_{effect}{tag}")
    if rows.empty:
        return {"effect": effect, "status": "no shrinkage simulation succeeded"}
    after = summarize_replicates(rows, ("condition",))
    a = gaps_table(physical, after, **(pool or {}))
    before = gaps_table(physical, verification.sims, **(pool or {}))
    m = before.merge(a, on=["condition", "observable"], suffixes=("_before", "_after"))
    m = m[m["observable"] != TARGET_OBSERVABLE]
    ks = [p["k"] for p in plan.values()]
    out = {"effect": effect, "magnitude": float(np.mean(ks)) if ks else res["effects"][effect]["k"],
           "cells": m, "simulations": int(len(rows)), "plan": plan, "after": after}
    out.update(shrinkage_stats(m["gap_before"].to_numpy(float), m["gap_after"].to_numpy(float),
                               m["se_before"].to_numpy(float), seed=len(m)))
    return out


def shrinkage_stats(before: np.ndarray, after: np.ndarray, se: np.ndarray, n_boot: int = 2000,
                    seed: int = 0, alpha: float = ALPHA) -> dict:
    """Measured held-out gap before → after, in SE units: raw RMS shrinkage ``1 − rms_after/rms_before`` and
    the structural one with the 1-SE noise floor removed in quadrature from both (:func:`structural_rms`),
    with a bootstrap CI over the cells. The raw figure is capped by the noise: re-verified with the true
    effect, a gap of 2 SE RMS can only fall to ≈ 1 SE (50 %)."""
    w = 1 / np.maximum(np.asarray(se, float), 1e-12) ** 2
    zb, za = w * np.asarray(before, float) ** 2, w * np.asarray(after, float) ** 2
    if not len(zb):
        return {"rms_before_se_units": float("nan"), "rms_after_se_units": float("nan"),
                "shrinkage": float("nan"), "structural_shrinkage": float("nan")}

    def stat(ib):
        rb, ra = math.sqrt(zb[ib].mean()), math.sqrt(za[ib].mean())
        return rb, ra, (1 - ra / rb if rb > 0 else float("nan")), structural_shrinkage(rb, ra)

    rb, ra, raw, struct = stat(np.arange(len(zb)))
    rng = np.random.default_rng(seed)
    draws = np.array([stat(rng.integers(0, len(zb), len(zb)))[3] for _ in range(n_boot)])
    draws = draws[np.isfinite(draws)]
    ci = ([float(np.quantile(draws, alpha / 2)), float(np.quantile(draws, 1 - alpha / 2))] if len(draws)
          else [float("nan"), float("nan")])
    return {"rms_before_se_units": rb, "rms_after_se_units": ra, "shrinkage": raw,
            "structural_rms_before": structural_rms(rb), "structural_rms_after": structural_rms(ra),
            "structural_shrinkage": struct, "structural_shrinkage_ci": ci}
