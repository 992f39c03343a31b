"""Which unmodelled effect causes the sim-to-real gap: step 2 of the diagnosis, as pure functions.

Over signature tables (simulations with the calibration factors stepped and the effects switched on) and
the gap table (physical − base simulation): :class:`LocalSurrogate` / :func:`local_linear_surrogate`, the
leave-one-condition-out fit :func:`attribute` with its structural tests (:func:`targeted_test`), the
bootstrap over signature runs (:func:`bootstrap_attribution`), the honest :func:`verdict`,
:func:`collinearity` and :func:`separating_observable`; and the gap table itself (:func:`gaps_table`,
:func:`replicate_noise`). Step 1 (where the gap lies) is :mod:`cotton_calib.diagnosis.gap`, step 3 (how far it
shrinks) :mod:`cotton_calib.diagnosis.shrinkage`, the simulations of both :mod:`cotton_calib.diagnosis.campaign`.

The model is written up in ``docs/diagnose.md``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields, replace
from typing import Iterable, Mapping, Sequence

import numpy as np
import pandas as pd
from scipy import stats
from scipy.linalg import lapack
from scipy.optimize import brentq

from ..errors import InputError
from .observations import ALPHA, TARGET_OBSERVABLE, pooled_sd


def _rows(frame: pd.DataFrame, labels) -> np.ndarray:
    """``frame.loc[labels].to_numpy(float)`` by position: the same array without pandas' per-call cost (the
    power and null computations build these once per condition, thousands of times per diagnosis)."""
    at = frame.index.get_indexer(labels)
    if (at < 0).any():
        raise KeyError(f"not in the index: {sorted(set(np.asarray(labels)[at < 0]))}")
    return frame.to_numpy(float)[at]


@dataclass(frozen=True)
class LocalSurrogate:
    """Local linear model of the observables in (calibration factors, effect magnitudes).

    ``J`` (observable × factor, per coded unit) and ``S`` (observable × effect, per unit magnitude) come from
    one OLS per observable over the signature runs; ``noise`` is the residual SD per observable; ``S_se`` and
    ``J_se`` the standard errors of the slopes (``J_se`` None: J taken as known; ``S_se`` with each effect's
    runs scattering as they do, :func:`group_scatter_se`); ``resid_corr`` the
    residuals' correlation between observables (one heap's angle and height err together; None: taken as 0).
    """

    J: pd.DataFrame
    S: pd.DataFrame
    S_se: pd.DataFrame
    noise: pd.Series
    base: pd.Series  # intercept: observables at the base point
    J_se: pd.DataFrame | None = None
    resid_corr: pd.DataFrame | None = None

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

    def signature_var(self, recalibrated: bool = True, target: str = TARGET_OBSERVABLE) -> pd.DataFrame:
        """The sampling variance of each signature entry (observable × effect): ``S_se²``, or for the
        re-calibrated ``R[o] = S[o] − P[o]·S[target]`` ``se_o² + P_o²·se_t² − 2·P_o·ρ_ot·se_o·se_t`` (the two
        slopes come from the same runs, their errors correlated as the residuals are: ρ, ``resid_corr``). It
        is what ``|R̂|²`` carries beyond ``|R|²`` from the effect runs' noise: the power computed with the
        estimates is optimistic by it. P is taken as known: the Jacobian's noise, which a large
        ``S[target]`` carries into R too, is what the structural test's null draws already re-draw; counted
        here as well (delta method on ``J_se``) it would be counted twice, and calls real signatures noise
        (docs/benchmark-log.md, "Evidence behind the diagnosis' rules"). An SE the fit could not give counts
        as 0."""
        se = self.S_se.reindex(index=self.S.index, columns=self.S.columns).astype(float).fillna(0.0)
        if not recalibrated:
            return se ** 2
        _, P = self.recalibrated(target)
        p = P.reindex(se.index).fillna(0.0).to_numpy()[:, None]
        st = se.loc[target].to_numpy()[None, :]
        rho = (self.resid_corr[target].reindex(se.index).fillna(0.0).to_numpy()[:, None]
               if self.resid_corr is not None and target in self.resid_corr.columns else 0.0)
        var = se.to_numpy() ** 2 + p ** 2 * st ** 2 - 2 * p * rho * se.to_numpy() * st
        return pd.DataFrame(np.maximum(var, 0.0), index=se.index, columns=se.columns)


#: the pooled residual variance counts as this many runs' worth of evidence about one effect's own scatter
#: (:func:`group_scatter_se`): an effect run twice keeps about two thirds of its weight, one run 8 times a fifth
OWN_SCATTER_PRIOR_DF = 2.0


def group_variance(X: np.ndarray, resid: np.ndarray, groups: np.ndarray, reference: str = "base",
                   prior_df: float = OWN_SCATTER_PRIOR_DF, XtXi: np.ndarray | None = None
                   ) -> tuple[np.ndarray, np.ndarray]:
    """Per run its group's residual variance (base, each effect) and its residual's degrees of freedom
    ``1 − h_ii`` (the OLS fit of ``X``).

    The pooled residual holds every effect's lack of fit (two magnitudes off one line: size width, curvature)
    beside the heaps' scatter, so it overstates the heaps' own scatter, and it gives an effect whose runs
    scatter more than the base's (a response that jams now and then) the variance of the others. Each group's variance is its residuals' ``SS_g / df_g`` (``df_g = Σ_g (1 − h_ii)``,
    its share of the residual degrees of freedom: unbiased when the scatter is the same everywhere); an
    effect's is shrunk towards the ``reference`` group's (the base runs') with ``prior_df`` degrees of
    freedom, ``(prior_df·s²_ref + SS_g) / (prior_df + df_g)``, so an effect run once, with no scatter of its
    own to show, keeps the base's. Without reference runs the prior is the pooled variance. ``XtXi``:
    ``(XᵀX)⁻¹`` when the caller has it."""
    XtXi = np.linalg.pinv(X.T @ X) if XtXi is None else XtXi
    h = np.clip(1.0 - np.einsum("ij,jk,ik->i", X, XtXi, X), 0.0, None)

    def own(m):
        return float(resid[m] @ resid[m]), float(h[m].sum())

    ss_r, df_r = own(groups == reference)
    ss_all, df_all = own(np.ones(len(resid), bool))
    s2 = ss_r / df_r if df_r > 0.5 else ss_all / max(df_all, 1e-12)
    var = np.full(len(resid), s2)
    for g in np.unique(groups):
        if g != reference:
            m = groups == g
            ss_g, df_g = own(m)
            var[m] = (prior_df * s2 + ss_g) / (prior_df + df_g)
    return var, h


def group_scatter_se(X: np.ndarray, resid: np.ndarray, groups: np.ndarray, reference: str = "base",
                     prior_df: float = OWN_SCATTER_PRIOR_DF) -> np.ndarray:
    """OLS coefficient SEs with a residual variance per group of runs (:func:`group_variance`), not one
    pooled: the sandwich ``(XᵀX)⁻¹ Xᵀ diag(σ²_g) X (XᵀX)⁻¹`` (White's, the variance estimated per group, not
    per run)."""
    XtXi = np.linalg.pinv(X.T @ X)
    var, _ = group_variance(X, resid, groups, reference, prior_df, XtXi)
    cov = XtXi @ (X.T * var) @ X @ XtXi
    return np.sqrt(np.clip(np.diag(cov), 0.0, None))


#: ``effect`` of a base-model run from the calibration design (``run``'s CCD, measured through the photo path
#: like the signature runs): no effect on, factors far beyond the signature's steps
DESIGN_RUN = "design"
#: the ``effect`` labels of runs without an effect
NO_EFFECT = ("base", DESIGN_RUN)


def cross_fit_cells(a: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Half of one condition's held-out cells to fit its magnitude on beside the other conditions (a boolean
    mask over the cells; a cross-fitted fold): ranked by the effect's response in SE units, |a_o|·√w_o (simulation
    only, so the choice does not look at the physical gaps), the 2nd, 4th, 6th …: both halves carry signal,
    and the strongest cell stays among the judged ones (fitting on the strongest instead costs confirmations
    of the true effect: docs/benchmark-log.md). Empty with fewer than two usable cells."""
    strength = np.abs(a) * np.sqrt(w)
    usable = np.flatnonzero((w > 0) & (strength > 0))
    mask = np.zeros(len(a), bool)
    if len(usable) >= 2:
        mask[usable[np.argsort(-strength[usable], kind="stable")][1::2]] = True
    return mask


def quadratic_terms(factor_cols: Sequence[str]) -> list[tuple[str, str]]:
    """The factor pairs of a full quadratic's second-order terms (squares, then interactions)."""
    f = list(factor_cols)
    return [(a, a) for a in f] + [(a, b) for i, a in enumerate(f) for b in f[i + 1:]]


def signature_design(runs: pd.DataFrame, factor_cols: Sequence[str]
                     ) -> tuple[pd.DataFrame, pd.DataFrame, list[str]]:
    """The successful signature runs, their OLS design — ``const``, the coded factors, per effect its
    magnitude on that effect's runs (0 elsewhere) — and the effects in the order first run.

    With calibration-design runs among them (``effect`` :data:`DESIGN_RUN`, e.g. the 20 CCD runs at up to
    ±1.682 coded) the design adds the full quadratic's second-order terms, centred at the signature centre
    (the base runs' median point): the wide runs then pin the factor slopes there — the Jacobian, whose
    noise can limit the ranking most — without their curvature leaking into the slopes, and the
    effect columns keep meaning the change at the centre. A term the runs cannot identify is left out."""
    if "status" in runs.columns:
        runs = runs[runs["status"].astype(str) == "ok"]
    eff = runs["effect"].astype(str)
    effa = eff.to_numpy()
    effects = [e for e in dict.fromkeys(effa) if e not in NO_EFFECT]
    cols = {"const": np.ones(len(runs)), **{f: runs[f].to_numpy(float) for f in factor_cols}}
    if (eff == DESIGN_RUN).any():
        centre = runs.loc[eff == "base", list(factor_cols)].astype(float).median()
        d = runs[list(factor_cols)].astype(float) - centre.fillna(0.0)
        base = np.column_stack([np.ones(len(runs)), d.to_numpy(float)])
        rank = np.linalg.matrix_rank(base)
        for a, b in quadratic_terms(factor_cols):  # only the terms the runs identify (a 2-run campaign: none)
            col = (d[a] * d[b]).to_numpy(float)
            grown = np.column_stack([base, col])
            if np.linalg.matrix_rank(grown) > rank:
                base, cols[f"{a}*{b}"], rank = grown, col, rank + 1
    mag = runs["magnitude"].to_numpy(float) if effects else None
    cols.update({e: np.where(effa == e, mag, 0.0) for e in effects})
    return runs, pd.DataFrame(cols, index=runs.index), effects


def _ols(X: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """Ordinary least squares as statsmodels' ``OLS(y, X).fit()`` computes it (pseudo-inverse): the
    coefficients, their SEs, the residuals and the residual variance (SSR over n − rank)."""
    u, sv, vt = np.linalg.svd(X, full_matrices=False)  # one SVD for numpy's pinv and matrix_rank alike
    keep = sv > (sv.max() * max(X.shape) * np.finfo(float).eps if sv.size else 0.0)
    pinv = (vt[keep].T / sv[keep]) @ u[:, keep].T
    beta = pinv @ y
    resid = y - X @ beta
    df = X.shape[0] - int(keep.sum())
    scale = float(resid @ resid / df) if df > 0 else float("nan")
    bse = np.sqrt(np.clip(np.einsum("ij,ij->i", pinv, pinv), 0.0, None) * scale)
    return beta, bse, resid, scale


def local_linear_surrogate(runs: pd.DataFrame, factor_cols: Sequence[str], observables: Sequence[str]
                           ) -> LocalSurrogate:
    """Fit :class:`LocalSurrogate` on signature runs.

    ``runs``: one row per simulation with the coded factor columns ``factor_cols``, ``effect`` (``base`` for
    runs without an effect), ``magnitude`` (the value in force) and the observables. Effects not run are
    left out; an observable missing in some rows is fitted on the others. One OLS per observable (numpy,
    the numbers statsmodels gives: this fit runs in every bootstrap draw).
    """
    runs, X, effects = signature_design(runs, factor_cols)
    names = list(X.columns)
    Xa = X.to_numpy(float)
    fidx = [names.index(f) for f in factor_cols]
    eidx = [names.index(e) for e in effects]
    groups_all = runs["effect"].astype(str).to_numpy()
    base_all = np.isin(groups_all, NO_EFFECT)
    not_eff = [i for i, n in enumerate(names) if n not in effects]
    fitted, J, S, S_se, J_se, noise, base = [], [], [], [], [], [], []
    resid = np.full((len(runs), len(observables)), np.nan)
    for o in observables:
        if o not in runs.columns:
            continue
        y = pd.to_numeric(runs[o], errors="coerce").to_numpy(float)
        ok = np.isfinite(y)
        if ok.sum() <= Xa.shape[1]:
            continue
        beta, bse, res, scale = _ols(Xa[ok], y[ok])
        fitted.append(o)
        J.append(beta[fidx])
        S.append(beta[eidx])
        S_se.append(group_scatter_se(Xa[ok], res, groups_all[ok])[eidx])
        # J rests on the base runs (replicates and factor steps): its SEs come from their own fit, not from
        # the pooled residual, which also holds the effects' non-linearity (two magnitudes off one line)
        base_rows = ok & base_all
        Xb = Xa[base_rows][:, not_eff]
        J_se.append(_ols(Xb, y[base_rows])[1][1:1 + len(factor_cols)] if base_rows.sum() > Xb.shape[1]
                    else bse[fidx])
        noise.append(math.sqrt(scale))
        base.append(beta[names.index("const")])
        resid[ok, len(fitted) - 1] = res
    if not fitted:
        raise InputError(f"signatures: runs = {len(runs)}; allowed: more runs than "
                         f"{X.shape[1]} terms for at least one observable")
    fc = list(factor_cols)
    return LocalSurrogate(pd.DataFrame(J, index=fitted, columns=fc), pd.DataFrame(S, index=fitted, columns=effects),
                          pd.DataFrame(S_se, index=fitted, columns=effects), pd.Series(noise, index=fitted),
                          pd.Series(base, index=fitted), pd.DataFrame(J_se, index=fitted, columns=fc),
                          pd.DataFrame(resid[:, :len(fitted)], columns=fitted).corr(min_periods=3))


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


@dataclass(frozen=True)
class Prior:
    """What the attribution knows of the case besides the gaps.

    ``scales``: ``{effect: {condition: factor}}``, the effect's value at a condition is ``k × factor``
    (moisture scaling; default 1); ``bounds``: ``{effect: (lo, hi)}`` for the fitted magnitude ``k``;
    ``points``, ``box``: each condition's calibrated point (coded, factor order of the surrogate's ``J``) and
    the half-width of the coded region the calibration searched (e.g. the design's α) — the truth lies
    inside it too, so the re-calibration offset δ_c is the N(0, recal_scale²) prior truncated to
    ``[−box − x_c, box − x_c]`` per factor; ``recal_scale``: SD (coded units) of the re-calibration freedom,
    how far the calibrated base point may sit from the truth in each factor."""

    scales: Mapping[str, Mapping[str, float]] = field(default_factory=dict)
    bounds: Mapping[str, tuple[float, float]] = field(default_factory=dict)
    points: Mapping[str, Sequence[float]] | None = None
    box: float | None = None
    recal_scale: float = 1.0

    def scale(self, effect: str, condition) -> float:
        return self.scales.get(effect, {}).get(condition, 1.0)


@dataclass(frozen=True)
class Scoring:
    """How :func:`attribute` fits and scores: ``fit_observables`` / ``heldout_observables``, the observables a
    magnitude is fitted on / scored on (default: all measured, the target included); ``noise_floor`` per
    held-out cell (2 for bootstrap draws, which add a second noise); ``calibrate``: p-values from the
    calibrated null (:func:`_calibrated_null`) where the gaps carry their variance parts; ``cross_fit``: each
    held-out condition's re-verification magnitude fitted on the others and half of its own cells
    (:func:`cross_fit_cells`); ``cells_out``: each held-out condition's cells scored one at a time, given the
    rest; ``n_null``: draws of the calibrated null."""

    target: str = TARGET_OBSERVABLE
    fit_observables: Sequence[str] | None = None
    heldout_observables: Sequence[str] | None = None
    noise_floor: float = 1.0
    calibrate: bool = True
    cross_fit: bool = False
    cells_out: bool = True
    n_null: int = 4000


@dataclass(frozen=True)
class EffectFit:
    """One effect's attribution: its magnitude ``k`` (± ``k_se``) fitted on all conditions, the share of the
    held-out gap it explains (``explained``; ``explained_structural`` with the noise floor removed from both
    sides, :func:`structural_fraction`), the held-out SSEs and RMS gaps in SE units, the χ² left with it on
    all cells, its whitened design per (condition, cell), and per held-out condition the magnitude it was
    predicted with (``fold_k``) and, cross-fitted, the observables that magnitude was fitted on (``fitted_on``)."""

    k: float
    k_se: float = math.nan
    explained: float = math.nan
    explained_structural: float = math.nan
    sse_heldout: float = math.nan
    sse0_heldout: float = math.nan
    n_heldout: int = 0
    rms_before_se_units: float = math.nan
    rms_after_se_units: float = math.nan
    chi2_after: float = math.nan
    chi2_after_p: float = math.nan
    design: Mapping[tuple, float] = field(default_factory=dict)
    fold_k: Mapping[str, float] = field(default_factory=dict)
    fitted_on: Mapping[str, list] = field(default_factory=dict)

    def to_dict(self) -> dict:
        d = {f.name: getattr(self, f.name) for f in fields(self)}
        if not self.fitted_on:
            d.pop("fitted_on")
        return d


@dataclass(frozen=True)
class StructuralTest:
    """Is there any gap the re-calibration and the noise cannot make? The omnibus χ² of the gaps against their
    covariance (``p_omnibus``), the targeted test of the best candidate direction (:func:`targeted_test`) and
    the combined decision ``p``; calibrated on the SEs' roughness where possible (``calibrated``, the
    χ²-referred p-values then kept as ``*_plugin``)."""

    chi2: float
    df: int
    p: float
    p_omnibus: float
    targeted_effect: str | None = None
    targeted_delta_chi2: float | None = None
    targeted_p: float | None = None
    calibrated: bool = False
    p_plugin: float | None = None
    p_omnibus_plugin: float | None = None
    targeted_p_plugin: float | None = None

    def to_dict(self) -> dict:
        """The report's keys: those computed (a targeted test needs candidates, the ``*_plugin`` ones a
        calibrated null)."""
        return {f.name: v for f in fields(self) if (v := getattr(self, f.name)) is not None
                and not (f.name == "calibrated" and not v)}


@dataclass(frozen=True)
class Attribution:
    """What :func:`attribute` found: per effect its :class:`EffectFit`, the ranking (best first), the
    :class:`StructuralTest`, the held-out cells (before/after per effect and cell, ``k_fold`` the k each cell
    was predicted at) and the re-calibration SD it assumed."""

    effects: Mapping[str, EffectFit]
    ranking: list[str] = field(default_factory=list)
    structural: StructuralTest | None = None
    cells: pd.DataFrame = field(default_factory=pd.DataFrame)
    recal_scale: float = 1.0

    def to_dict(self) -> dict:
        return {"effects": {e: f.to_dict() for e, f in self.effects.items()}, "ranking": list(self.ranking),
                "structural": None if self.structural is None else self.structural.to_dict(), "cells": self.cells,
                "recal_scale": self.recal_scale}


def _folds(conds: list, all_obs: list, scoring: Scoring, fit_obs: set, held_obs: set) -> list[tuple]:
    """The cross-validation folds ``(train conditions, their observables, test conditions, theirs)``:
    leave-one-condition-out with ≥ 3 conditions (or 2 conditions and < 3 observables); with two conditions
    leave-one-observable-out across both; with one, the given fit and held-out observables."""
    if len(conds) >= 3 or (len(conds) == 2 and len(all_obs) < 3):
        return [([x for x in conds if x != c], fit_obs, [c], held_obs) for c in conds]
    given = scoring.fit_observables is not None or scoring.heldout_observables is not None
    if len(conds) == 2 and not given:
        # two conditions: one condition is a poor base for the other (a moisture-scaled effect is ~0 at the
        # dry one), so hold out one observable at a time across both conditions instead
        return [(conds, set(all_obs) - {o}, conds, {o}) for o in all_obs]
    if len(conds) == 2:
        return [([x for x in conds if x != c], fit_obs, [c], held_obs) for c in conds]
    if fit_obs == held_obs:
        raise InputError("attribution: one condition only; allowed: fit_observables distinct from "
                         "heldout_observables")
    return [(conds, fit_obs - held_obs, conds, held_obs - fit_obs)]


def _lower_inverse(L: np.ndarray) -> np.ndarray:
    """L⁻¹ of a lower-triangular Cholesky factor (LAPACK's triangular inverse, not a general one): the
    whitening of the cells whose covariance is L·Lᵀ."""
    inv, info = lapack.dtrtri(L, lower=1)
    if info != 0:
        raise np.linalg.LinAlgError(f"singular Cholesky factor (dtrtri info {info})")
    return inv


@dataclass(frozen=True)
class _Block:
    """Cells of one condition (a subset of its observables): their gaps, SEs and signature rows, the whitening
    ``Linv`` = L⁻¹ of their covariance's Cholesky factor L, and the whitened-to-be gaps ``gv`` = g − J·m_c."""

    obs: np.ndarray
    se: np.ndarray
    gap: np.ndarray
    S: np.ndarray  # cells × effects
    L: np.ndarray
    Linv: np.ndarray
    gv: np.ndarray

    def __len__(self) -> int:
        return len(self.obs)


class _Whitened:
    """The gap cells whitened condition by condition: ``Σ_c = diag(se²) + J·diag(v_c)·Jᵀ`` with the
    re-calibration prior's variance v_c, and per cell of a held-out condition its conditional regression on
    the condition's other cells (cached: it does not depend on the effect). The cells are arrays taken
    from the frame once per condition."""

    def __init__(self, fr: StructuralFrame, surrogate: LocalSurrogate, prior: Prior):
        self.prior, self.p = fr.prior, prior
        self.effects = list(surrogate.S.columns)
        g = fr.gaps
        self._cells = {}
        for c in fr.conditions:
            cell = g[g["condition"] == c]
            obs = cell["observable"].to_numpy()
            self._cells[c] = (obs, cell["se"].to_numpy(float), cell["gap"].to_numpy(float),
                              _rows(surrogate.J, obs), _rows(surrogate.S, obs))
        self._one_out: dict = {}

    def block(self, c, obs_set) -> _Block | None:
        """Whitening of the cells of condition c restricted to ``obs_set`` (None: no such cell)."""
        obs, se, gap, J, S = self._cells[c]
        keep = np.isin(obs, list(obs_set))
        if not keep.any():
            return None
        Jc = J[keep]
        mean, var = self.prior[c]
        cov = np.diag(se[keep] ** 2) + Jc @ np.diag(var) @ Jc.T
        L = np.linalg.cholesky(cov + 1e-18 * np.eye(int(keep.sum())))
        Linv = _lower_inverse(L)
        return _Block(obs[keep], se[keep], gap[keep], S[keep], L, Linv, gap[keep] - Jc @ mean)

    def design(self, e, c, blk: _Block) -> np.ndarray:
        return self.p.scale(e, c) * blk.S[:, self.effects.index(e)]

    def gls(self, e, blocks, conds_) -> tuple[float, float]:
        """Σ wa·wg and Σ wa·wa of effect e's whitened design against the whitened gaps over ``blocks``."""
        num = den = 0.0
        for blk, c in zip(blocks, conds_):
            if blk is not None:
                wa = blk.Linv @ self.design(e, c, blk)
                num += float(wa @ (blk.Linv @ blk.gv))
                den += float(wa @ wa)
        return num, den

    def one_out(self, c, blk: _Block) -> list[tuple]:
        """Per cell j of held-out condition c: the other cells, their whitening (to fit k on), and j's
        conditional regression on them and SD (to score j given them)."""
        key = (c, len(blk))
        if key not in self._one_out:
            cov = blk.L @ blk.L.T
            n = len(cov)
            rows = []
            for j in range(n):
                rest = np.arange(n) != j
                c_rr = cov[np.ix_(rest, rest)]
                A = np.linalg.solve(c_rr, cov[rest, j])
                Li_r = _lower_inverse(np.linalg.cholesky(c_rr + 1e-18 * np.eye(n - 1)))
                rows.append((rest, Li_r, A, math.sqrt(max(cov[j, j] - A @ cov[rest, j], 1e-300))))
            self._one_out[key] = rows
        return self._one_out[key]


def _k_of(num: float, den: float, bnd) -> float:
    """The GLS magnitude Σ wa·wg / Σ wa·wa inside the effect's bounds (0 without any design)."""
    return float(np.clip(num / den, *bnd)) if den > 0 else 0.0


def _fit_effect(e: str, w: _Whitened, folds, fold_blocks, blocks_all, n_cells: int, scoring: Scoring,
                bnd) -> tuple[EffectFit, list[dict]]:
    """One effect: its magnitude fitted fold by fold and scored on each fold's held-out cells, then fitted on
    all conditions (see :func:`attribute`). Returns its fit and its held-out cell rows."""
    sse, sse0, n_held = 0.0, 0.0, 0
    fitted_on, fold_k, cells = {}, {}, []
    for (train, test), (tr_c, _, _, _) in zip(fold_blocks, folds):
        num, den = w.gls(e, train, tr_c)
        k = _k_of(num, den, bnd)
        for blk, c in test:
            if blk is None:
                continue
            Li, gv = blk.Linv, blk.gv
            a = w.design(e, c, blk)
            obs_c = blk.obs
            held_c = c not in tr_c  # a whole condition held out (not an observable across conditions)
            if held_c:
                fold_k[c] = k
                if scoring.cross_fit:
                    own = cross_fit_cells(a, 1 / blk.se ** 2)
                    if own.any():  # the re-verification's k: the others and half of c's own cells
                        n_f, d_f = w.gls(e, [w.block(c, set(obs_c[own]))], [c])
                        fold_k[c], fitted_on[c] = _k_of(num + n_f, den + d_f, bnd), list(obs_c[own])
            if held_c and scoring.cells_out and len(blk) >= 2:
                # each cell scored given the rest of its condition, k fitted on those and the others
                k_j = np.empty(len(blk))
                for j, (rest, Li_r, A, sd) in enumerate(w.one_out(c, blk)):
                    wa, wg = Li_r @ a[rest], Li_r @ gv[rest]
                    k_j[j] = _k_of(num + float(wa @ wg), den + float(wa @ wa), bnd)
                    gh, ah = gv[j] - A @ gv[rest], a[j] - A @ a[rest]
                    sse += float((gh - k_j[j] * ah) / sd) ** 2
                    sse0 += float(gh / sd) ** 2
            else:
                k_j = np.full(len(blk), k)
                sse += float(np.sum((Li @ (gv - k * a)) ** 2))
                sse0 += float(np.sum((Li @ gv) ** 2))
            n_held += len(gv)
            # report what a re-calibration cannot remove: v − E[Jδ | v] = (Σ − τ²JJᵀ) Σ⁻¹ v
            keep = np.diag(blk.se ** 2) @ (Li.T @ Li)
            before = keep @ gv
            after = before - k_j * (keep @ a)  # each cell at the k it was predicted with
            for o, g0, s0, b0, a0, kj in zip(obs_c, blk.gap, blk.se, before, after, k_j):
                cells.append({"effect": e, "condition": c, "observable": o, "gap": float(g0), "before": float(b0),
                              "after": float(a0), "se": float(s0), "k_fold": float(kj)})
    # all conditions: the magnitude reported, its SE and the χ² left with it
    wd = [(c, blk.Linv @ w.design(e, c, blk), blk.Linv @ blk.gv) for c, blk in blocks_all.items() if blk is not None]
    num_all = den_all = 0.0
    for _, wa, wg in wd:
        num_all += float(wa @ wg)
        den_all += float(wa @ wa)
    k_all = _k_of(num_all, den_all, bnd)
    chi_after = sum(float(np.sum((wg - k_all * wa) ** 2)) for _, wa, wg in wd)
    fit = EffectFit(
        k=k_all, k_se=1.0 / math.sqrt(den_all) if den_all > 0 else math.inf,
        explained=1.0 - sse / sse0 if sse0 > 0 else 0.0,
        explained_structural=structural_fraction(sse, sse0, n_held * scoring.noise_floor),
        sse_heldout=sse, sse0_heldout=sse0, n_heldout=n_held,
        rms_before_se_units=math.sqrt(sse0 / max(n_held, 1)), rms_after_se_units=math.sqrt(sse / max(n_held, 1)),
        chi2_after=chi_after, chi2_after_p=float(stats.chi2.sf(chi_after, max(n_cells - 1, 1))),
        design={(c, i): float(v) for c, wa, _ in wd for i, v in enumerate(wa)}, fold_k=fold_k, fitted_on=fitted_on)
    return fit, cells


def attribute(gaps: pd.DataFrame, surrogate: LocalSurrogate, prior: Prior | None = None,
              scoring: Scoring | None = None) -> Attribution:
    """Fit every effect to the observed gaps with a re-calibrated base; score it on held-out data.

    ``gaps``: long ``condition, observable, gap, se``, physical − base simulation at each condition's
    calibrated point (``se`` combines physical and simulation SEs); ``surrogate``: from
    :func:`local_linear_surrogate`; ``prior``: what is known of the case (:class:`Prior`: moisture scales,
    bounds of the magnitudes, the calibrated points and the searched region); ``scoring``: how (:class:`Scoring`).

    Model, per condition c: ``gap[c] = k·scale[c]·S[:, e] + J·δ_c + ε`` with ε ~ N(0, diag(se²)) and the
    re-calibration offset δ_c ~ N(0, recal_scale² I) integrated out, so
    ``gap[c] ~ N(k·scale[c]·S[:, e], Σ_c)``, ``Σ_c = diag(se²) + recal_scale²·J Jᵀ``. A gap that a shift of
    the calibrated factors can make (e.g. the target angle when it was met) costs little; what no factor
    shift makes — a changed profile at the same angle, or a target the base model cannot reach inside its
    bounds — must come from the effect. A point calibrated against a bound keeps no freedom beyond it: the
    gap is modelled with the truncated prior's mean ``J·m_c`` and covariance ``J·diag(v_c)·Jᵀ``. k is fitted
    by generalised least squares inside the bounds on all conditions but one and scored on the held-out
    condition (leave-one-condition-out, ≥ 3 conditions; with two conditions, leave-one-observable-out across
    both; with one, fit and held-out observables must be given) by the Mahalanobis SSE. With a whole
    condition held out and ``cells_out`` (the default), each of its cells is scored on its own, *given* the
    condition's other cells (its conditional distribution: the cells share the condition's re-calibration
    offset δ_c), with k fitted on the other conditions and those cells. Plain leave-one-condition-out
    (``cells_out=False``) fits a moisture-scaled effect at the wettest condition on the drier ones, where it
    may hardly act, and scores it on that noise (docs/diagnose.md, section 2, "Held-out cells"). ``fold_k``
    per effect: each held-out condition's magnitude for the re-verification (none with observables held out
    instead: the re-verification then runs ``k``) — fitted without the condition, or with ``cross_fit`` on
    the others and half of its own cells (:func:`cross_fit_cells`), which are named in ``fitted_on`` and so
    left out of the re-verification's judgement there.

    Returns an :class:`Attribution`: per effect its :class:`EffectFit` (``explained`` = 1 −
    SSE_heldout(effect)/SSE_heldout(no effect)), the ranking by it, the :class:`StructuralTest` and the
    held-out cells.
    """
    prior = prior or Prior()
    scoring = scoring or Scoring()
    fr = structural_frame(gaps, surrogate, prior)
    g, conds = fr.gaps, fr.conditions
    w = _Whitened(fr, surrogate, prior)
    fit_obs = set(scoring.fit_observables or g["observable"])
    held_obs = set(scoring.heldout_observables or g["observable"])
    folds = _folds(conds, sorted(set(g["observable"])), scoring, fit_obs, held_obs)
    blocks_all = {c: w.block(c, set(g["observable"])) for c in conds}
    chi2 = float(sum(np.sum((b.Linv @ b.gv) ** 2) for b in blocks_all.values() if b is not None))
    p_omnibus = float(stats.chi2.sf(chi2, len(g)))
    fold_blocks = [([w.block(c, fo) for c in train], [(w.block(c, ho), c) for c in test])
                   for train, fo, test, ho in folds]
    effects, cells = {}, []
    for e in surrogate.S.columns:
        effects[e], rows = _fit_effect(e, w, folds, fold_blocks, blocks_all, len(g), scoring,
                                       prior.bounds.get(e, (-np.inf, np.inf)))
        cells += rows
    ranking = sorted(effects, key=lambda e: -effects[e].explained)
    structural = _structural_test(fr, chi2, len(g), p_omnibus, {e: f.chi2_after for e, f in effects.items()},
                                  scoring.calibrate, scoring.n_null)
    return Attribution(effects, ranking, structural, pd.DataFrame(cells), prior.recal_scale)


def _structural_test(fr: StructuralFrame, chi2: float, df: int, p_omnibus: float, chi2_after: dict[str, float],
                     calibrate: bool, n_null: int = 4000) -> StructuralTest:
    """The omnibus and targeted tests, calibrated on the SEs' roughness where the gaps allow it."""
    t = targeted_test(chi2, chi2_after, p_omnibus)
    base = StructuralTest(chi2=chi2, df=df, p=t.get("p", p_omnibus), p_omnibus=p_omnibus,
                          targeted_effect=t.get("targeted_effect"), targeted_delta_chi2=t.get("targeted_delta_chi2"),
                          targeted_p=t.get("targeted_p"))
    cal = _calibrated_null(fr, chi2, base.targeted_delta_chi2, n_null) if calibrate and chi2_after else None
    if cal is None:
        return base
    p_omni, p_t = cal  # the SEs are estimates: both references are calibrated on their roughness
    return replace(base, p_plugin=base.p, p_omnibus_plugin=base.p_omnibus, targeted_p_plugin=base.targeted_p,
                   p_omnibus=p_omni, targeted_p=p_t, p=min(1.0, 2.0 * min(p_omni, p_t)), calibrated=True)


@dataclass(frozen=True)
class StructuralFrame:
    """What the structural test is computed on: the gap cells the signatures cover (``gaps``, condition by
    condition), each condition's re-calibration prior ``(mean, var)`` (:func:`recalibration_prior`), per
    condition the candidates' signature columns (cells × ``effects``, moisture-scaled), and the Jacobian with
    its standard errors (``J_se`` None: known)."""

    gaps: pd.DataFrame
    J: pd.DataFrame
    conditions: list
    prior: dict
    effects: list
    designs: dict
    J_se: pd.DataFrame | None = None


def structural_frame(gaps: pd.DataFrame, surrogate: LocalSurrogate, prior: Prior | None = None,
                     signatures: pd.DataFrame | None = None) -> StructuralFrame:
    """The :class:`StructuralFrame` of :func:`attribute` (same arguments); ``signatures``: columns to use
    instead of the surrogate's ``S`` (e.g. the re-calibrated ones, :meth:`LocalSurrogate.recalibrated`)."""
    prior = prior or Prior()
    S, J = (surrogate.S if signatures is None else signatures), surrogate.J
    obs_ok = [o for o in S.index if o in J.index]
    g = gaps[gaps["observable"].isin(obs_ok)].copy().reset_index(drop=True)
    if g.empty:
        raise InputError("attribution: no measured observable is in the signatures")
    conds = list(dict.fromkeys(g["condition"]))
    recal = {c: recalibration_prior(None if prior.points is None else prior.points.get(c), prior.box,
                                    float(prior.recal_scale), J.shape[1]) for c in conds}
    effects = list(S.columns)
    designs = {}
    cond, cells = g["condition"].to_numpy(), g["observable"].to_numpy()
    S_cells = _rows(S, cells)  # one row per cell, in the frame's order
    for c in conds:
        at = cond == c
        scale = np.array([prior.scale(e, c) for e in effects], float)
        designs[c] = S_cells[at] * scale if effects else np.zeros((int(at.sum()), 0))
    return StructuralFrame(g, J, conds, recal, effects, designs, surrogate.J_se)


def null_draws(fr: StructuralFrame, n_draw: int = 4000, seed: int = 0) -> tuple[np.ndarray, np.ndarray] | None:
    """Draws of the structural test's whitened gaps under "no structural gap", with the SEs re-estimated
    in every draw as the data's were: ``(z, W)``, z (draws × cells) and the candidates' whitened signature
    columns W (draws × cells × effects), cells in the frame's order. With them the omnibus χ² of a draw is
    ``Σ z²`` and a structural gap ``k·a_e`` adds ``k·W[..., e]`` to z (the whitening is linear), so the
    null distribution and the power at any magnitude come from the same draws.

    The plug-in χ² treats every cell's SE as known. With 2–3 heaps per condition an SE is rough (a pooled
    SD from 3 degrees of freedom is off by a factor ~2 either way), and one pooled SD scales all conditions
    of its observable together, so the statistic's spread is far wider than χ²'s. Here gaps are drawn
    under the null (the re-calibration prior's mean plus noise of the estimated covariance), each variance
    part re-estimated as ``var·χ²_df/df`` (one draw per observable where the SDs are pooled, per cell
    otherwise; a part without degrees of freedom is taken as known) and the gaps whitened with the drawn
    SEs. The Jacobian is an estimate too, from a few noisy signature runs: where the frame has its SEs, each
    draw's gap comes from the estimate and is whitened with a Jacobian re-estimated around it (``J + E``,
    E ~ N(0, J_se²)), as the data's gap comes from the truth and is whitened with its estimate — with precise
    heaps a mis-estimated re-calibration direction would otherwise read as a structural gap. ``None`` when
    the table has no variance parts (an older gaps table)."""
    g = fr.gaps
    need = {"var_p", "var_s", "df_p", "df_s"}
    if not need <= set(g.columns) or g.empty:
        return None
    rng = np.random.default_rng(seed)
    keys = g["observable"] if sds_pooled(g) else g["condition"].astype(str) + "|" + g["observable"]
    uniq = list(dict.fromkeys(keys))
    kidx = keys.map({k: i for i, k in enumerate(uniq)}).to_numpy()

    def factors(df_col, order):
        col = g[df_col].to_numpy(float)
        # each key's first finite value (what groupby().first() gives), without pandas' per-call cost
        df = np.array([next((v for v in col[kidx == i] if np.isfinite(v)), np.nan) for i in range(len(uniq))])
        # by the inverse CDF, so that each draw takes the same random numbers whatever the degrees of
        # freedom: tables that differ only in their replicates (detectability's plans) get common draws
        u = rng.random((n_draw, len(uniq)))
        # these are the generator's first draws, so they depend on the seed and the shape alone: the same
        # seed, shape and degrees of freedom give the same factors, kept (the inverse CDF is the slow part)
        key = (seed, n_draw, len(uniq), order, df.tobytes())
        f = _CHI2_FACTORS.get(key)
        if f is None:
            f = np.ones((n_draw, len(uniq)))
            ok = np.isfinite(df) & (df > 0)
            f[:, ok] = stats.chi2.ppf(u[:, ok], df[ok]) / df[ok]
            if len(_CHI2_FACTORS) >= 512:
                _CHI2_FACTORS.clear()
            _CHI2_FACTORS[key] = f
        return f[:, kidx]

    fp, fs = factors("df_p", 0), factors("df_s", 1)
    vp, vs = g["var_p"].to_numpy(float), g["var_s"].to_numpy(float)
    z = np.zeros((n_draw, len(g)))
    W = np.zeros((n_draw, len(g), len(fr.effects)))
    cond, cells = g["condition"].to_numpy(), g["observable"]
    J_all = _rows(fr.J, cells)  # one row per cell, in the frame's order
    se_all = None if fr.J_se is None else fr.J_se.reindex(index=cells, columns=fr.J.columns).to_numpy(float)
    for c in fr.conditions:
        idx = np.flatnonzero(cond == c)
        Jc = J_all[idx]
        mean, var = fr.prior[c]
        jj = Jc @ np.diag(var) @ Jc.T
        L = np.linalg.cholesky(np.diag(vp[idx] + vs[idx]) + jj + 1e-18 * np.eye(len(idx)))
        r = rng.standard_normal((n_draw, len(idx))) @ L.T  # gap − J·m_c under the null
        if fr.J_se is None:
            jjd = jj
        else:  # the draw's estimate of J is the estimate's give or take its SEs (the bootstrap's world)
            se = se_all[idx]
            se = np.where(np.isfinite(se), se, 0.0)  # an SE the fit could not give: that slope taken as known
            Jd = Jc + rng.standard_normal((n_draw, *Jc.shape)) * se
            r = r - (Jd - Jc) @ mean
            jjd = np.einsum("dkf,f,dlf->dkl", Jd, var, Jd)
        cov = (fp[:, idx] * vp[idx] + fs[:, idx] * vs[idx])[..., None] * np.eye(len(idx)) + jjd  # per draw
        Ld = np.linalg.cholesky(cov + 1e-18 * np.eye(len(idx)))
        # one solve for the gaps and the candidates' columns together
        rhs = np.concatenate([r[..., None], np.broadcast_to(fr.designs[c], (n_draw, *fr.designs[c].shape))]
                             if fr.effects else [r[..., None]], axis=2)
        sol = np.linalg.solve(Ld, rhs)
        z[:, idx] = sol[..., 0]
        if fr.effects:
            W[:, idx, :] = sol[..., 1:]
    return z, W


#: the χ² scale factors of :func:`null_draws` by (seed, draws, keys, side, degrees of freedom)
_CHI2_FACTORS: dict[tuple, np.ndarray] = {}


def max_drop(z: np.ndarray, W: np.ndarray) -> np.ndarray:
    """Per draw the targeted test's statistic: the largest Δχ² over the candidates, ``max_e (W_e·z)²/|W_e|²``."""
    return largest_drop(np.einsum("dke,dk->de", W, z), np.einsum("dke,dke->de", W, W))


def largest_drop(num: np.ndarray, den: np.ndarray) -> np.ndarray:
    """``max_e num_e²/den_e`` per draw (a candidate with ``den`` 0 drops nothing)."""
    return np.where(den > 0, num ** 2 / np.where(den > 0, den, 1.0), 0.0).max(axis=1)


def _calibrated_null(fr: StructuralFrame, chi2: float, drop: float, n_draw: int = 4000,
                     seed: int = 0) -> tuple[float, float] | None:
    """P-values of the structural χ² and of the targeted test's largest drop ``drop`` when the gap SEs are
    estimates (parametric bootstrap, :func:`null_draws`). The targeted test's largest Δχ² over the
    candidates (a t² in each direction, heavier-tailed than χ²₁ with rough SEs) is referred to the largest
    drop of the same draws — which also replaces the Bonferroni factor over the candidates. Its magnitudes
    are unbounded in the draws, so that reference is conservative."""
    d = null_draws(fr, n_draw, seed)
    if d is None:
        return None
    z, W = d
    p_omni = float((1 + np.sum((z ** 2).sum(axis=1) >= chi2)) / (n_draw + 1))
    if not fr.effects:
        return p_omni, float("nan")
    return p_omni, float((1 + np.sum(max_drop(z, W) >= drop)) / (n_draw + 1))


def collinearity(result: Attribution, a: str, b: str) -> float:
    """Cosine between two effects' whitened design vectors on the measured cells (1 = indistinguishable)."""
    da, db = result.effects[a].design, result.effects[b].design
    keys = sorted(set(da) & set(db))
    va, vb = np.array([da[k] for k in keys]), np.array([db[k] for k in keys])
    na, nb = np.linalg.norm(va), np.linalg.norm(vb)
    return float(abs(va @ vb) / (na * nb)) if na > 0 and nb > 0 else 1.0


def separating_observable(surrogate: LocalSurrogate, result: Attribution, a: str, b: str, measured: Iterable[str],
                          target: str = TARGET_OBSERVABLE) -> str | None:
    """The observable (preferably one not yet measured) where effects a and b, each at its fitted magnitude,
    differ most in noise units — what to measure to tell them apart."""
    R, _ = surrogate.recalibrated(target)
    ka, kb = result.effects[a].k, result.effects[b].k
    diff = ((R[a] * ka - R[b] * kb).abs() / surrogate.noise.reindex(R.index).clip(lower=1e-12)).drop(
        target, errors="ignore")
    if diff.empty:
        return None
    unmeasured = diff.drop([o for o in measured if o in diff.index])
    pick = unmeasured if not unmeasured.empty and unmeasured.max() > 1.0 else diff
    return str(pick.idxmax())


def resampled_runs(runs: pd.DataFrame, factor_cols: Sequence[str], observables: Sequence[str], n: int,
                   rng: np.random.Generator, own_scatter: bool = True):
    """``n`` bootstrap copies of the signature runs: each run's fitted value + a residual drawn from the
    observable's studentised residuals ``e_i / (σ_g √(1 − h_ii))`` and scaled by the run's group scatter
    ``σ_g`` (:func:`group_variance`; a wild-type residual bootstrap). Effects run once still carry the base
    runs' noise, and an effect whose runs scatter more than the base's keeps its own scatter, as its
    ``S_se`` does — one pooled residual made such an effect's signature look surer than it is. Runs that
    fit exactly (an effect run once at one magnitude: leverage 1) give no residual to the pool. Without
    ``own_scatter`` every run has the pooled scatter (for comparison)."""
    runs, X, _ = signature_design(runs, factor_cols)
    runs, X = runs.reset_index(drop=True), X.to_numpy(float)
    eff = runs["effect"].astype(str).to_numpy()
    fitted, pool, scale = {}, {}, {}
    for o in observables:
        if o not in runs.columns:
            continue
        y = pd.to_numeric(runs[o], errors="coerce").to_numpy(float)
        ok = np.isfinite(y)
        if ok.sum() <= X.shape[1]:
            continue
        beta = np.linalg.lstsq(X[ok], y[ok], rcond=None)[0]
        f = X @ beta
        e = (y - f)[ok]
        var, h = group_variance(X[ok], e, eff[ok] if own_scatter else np.full(ok.sum(), "base"))
        keep = (h > 1e-6) & (var > 0)
        if not keep.any():
            continue
        fitted[o], pool[o] = np.where(ok, f, np.nan), e[keep] / np.sqrt(var[keep] * h[keep])
        scale[o] = np.full(len(runs), np.nan)
        scale[o][ok] = np.sqrt(var)
    for _ in range(n):
        r = runs.copy()
        for o in fitted:
            r[o] = fitted[o] + rng.choice(pool[o], size=len(r), replace=True) * scale[o]
        yield r, list(fitted)


def bootstrap_attribution(gaps: pd.DataFrame, runs: pd.DataFrame, factor_cols: Sequence[str],
                          observables: Sequence[str], n_boot: int = 200, seed: int = 0, own_scatter: bool = True,
                          prior: Prior | None = None, scoring: Scoring | None = None) -> pd.DataFrame:
    """Bootstrap over replicates: the signature runs are rebuilt by :func:`resampled_runs` (fitted value +
    a residual of the run's own group scatter), and the physical/base gaps are drawn from N(gap, se); then
    refitted and re-scored (:func:`attribute` with ``prior`` and ``scoring``; each draw's noise floor 2,
    its p-values not calibrated). One row per draw and effect."""
    draw_scoring = replace(scoring or Scoring(), noise_floor=2.0, calibrate=False)
    rng = np.random.default_rng(seed)
    rows = []
    for bi, (r, fitted) in enumerate(resampled_runs(runs, factor_cols, observables, n_boot, rng, own_scatter)):
        gg = gaps.copy()
        gg["gap"] = gg["gap"] + rng.normal(0.0, gg["se"].to_numpy(float))
        try:
            res = attribute(gg, local_linear_surrogate(r, factor_cols, fitted), prior, draw_scoring)
        except (InputError, np.linalg.LinAlgError):
            continue
        first = res.ranking[0]
        for e, v in res.effects.items():
            rows.append({"draw": bi, "effect": e, "explained": v.explained,
                         "explained_structural": v.explained_structural, "k": v.k, "first": e == first})
    return pd.DataFrame(rows)


def verdict(result: Attribution, boot: pd.DataFrame | None, surrogate: LocalSurrogate, measured: Iterable[str],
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
    for e, v in result.effects.items():
        rb, ra = v.rms_before_se_units, v.rms_after_se_units
        es = v.explained_structural
        s = {"explained_raw": v.explained, "explained_structural": es,
             # the verdict's figure: the structural share when there is a gap above the noise floor
             "explained": es if np.isfinite(es) else v.explained,
             "k": v.k, "k_se": v.k_se, "rms_before_se_units": rb,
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
    ranking = result.ranking
    st_ = result.structural.to_dict()
    out = {"ranking": ranking, "effects": summ, "structural_test": st_}
    struct_sig = st_["p"] < alpha
    if significant_gap is False or not struct_sig:
        tgt = (f"; best single candidate {st_['targeted_effect']}: Δχ² = {st_['targeted_delta_chi2']:.1f}, "
               f"p = {st_['targeted_p']:.2f} over {len(result.effects)}") if "targeted_p" in st_ else ""
        out.update(kind="none_significant", verdict="no significant structural gap "
                   f"(χ² = {st_['chi2']:.1f}, df = {st_['df']}, p = {st_.get('p_omnibus', st_['p']):.2f}{tgt}; "
                   f"combined p = {st_['p']:.2f}"
                   + (f"; calibrated on the SEs' degrees of freedom, χ²-referred p = {st_['p_plugin']:.2g}"
                      if st_.get("calibrated") else "") + ")")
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


def recalibrated_point(sur: LocalSurrogate, x: np.ndarray, delta_target: float, factor_cols,
                       target: str = TARGET_OBSERVABLE, box: float | None = None,
                       reach_tol: float = 0.005) -> np.ndarray:
    """Coded point nearest ``x`` that moves the target observable by ``delta_target`` (local linear).

    Without ``box``: the minimum-norm step. With ``box`` (the coded half-width searched): the nearest
    point inside it — where the minimum-norm step leaves the box, the other factors take over what the
    clipped one cannot give (clipping that step would miss a reachable target). A target beyond the box's
    reach is met as nearly as the box allows, short by ``reach_tol`` of the reachable range, so that a
    factor the target barely depends on is not pushed to its bound for the last hundredth of a degree."""
    jt = sur.J.loc[target, list(factor_cols)].to_numpy(float)
    x = np.asarray(x, float)
    if box is None or not np.isfinite(box):
        return x + jt * delta_target / float(jt @ jt)

    def at(lam):
        return np.clip(x + lam * jt, -box, box)

    # the target's change along the path x + λ·J, clipped to the box: non-decreasing in λ, and constant once
    # every factor it depends on sits at a bound (beyond λ_max)
    moving = np.abs(jt) > 0
    if not moving.any():
        return np.clip(x, -box, box)
    lam_max = float(np.max((box + np.abs(x[moving])) / np.abs(jt[moving]))) + 1.0
    lo, hi = (float(jt @ (at(s * lam_max) - x)) for s in (-1.0, 1.0))
    tol = reach_tol * (hi - lo)
    # (never against the step asked: a point already at the reachable end stays there)
    want = float(np.clip(delta_target, min(lo + tol, 0.0), max(hi - tol, 0.0))) if hi - lo > 2 * tol else 0.0
    lam = brentq(lambda v: float(jt @ (at(v) - x)) - want, -lam_max, lam_max, xtol=1e-10)
    return at(lam)


def scales_for(effects, conditions: Sequence[str], moisture: dict[str, float]) -> dict:
    """``{effect: {condition: factor}}``: how each effect's magnitude scales at each condition."""
    return {e.name: {c: e.value(1.0, moisture.get(c)) for c in conditions} for e in effects}


def replicate_noise(runs: pd.DataFrame, observables: Iterable[str]) -> dict:
    """Pure replicate scatter of the simulations per observable, as ``gaps_table`` keywords: the SD pooled
    within groups of runs that differ only in their seed — the same effect at the same magnitude and factor
    point (the base replicates, an effect's replicates, a design's centre points). Every such group adds its
    degrees of freedom: two base runs alone give one, and an SD on one degree of freedom can be 10× too small.
    Not the signature fit's residual SD, which also holds the effects' non-linearity (a 2× slower lift is
    not 2× the discharge time)."""
    if runs is None or runs.empty or "effect" not in runs.columns:
        return {}
    cols = [o for o in observables if o in runs.columns]
    fcols = [c for c in runs.columns if c.endswith("_coded")]
    if len(runs) < 2 or not cols:
        return {}
    parts = [runs["effect"].astype(str)]
    if "magnitude" in runs.columns:
        parts.append(pd.to_numeric(runs["magnitude"], errors="coerce").round(9).astype(str))
    parts += [runs[c].round(9).astype(str) for c in fcols]
    key = pd.concat(parts, axis=1).agg("|".join, axis=1)
    vals = runs[cols].apply(pd.to_numeric, errors="coerce")
    ss = ((vals - vals.groupby(key).transform("mean")) ** 2).sum()
    df = (vals.notna().groupby(key).sum() - 1).clip(lower=0).sum()  # Σ (n_group − 1) per observable
    if float(df.max()) <= 0:
        return {}
    return {"sim_noise": np.sqrt(ss / df.where(df > 0)), "sim_noise_df": float(df[df > 0].min())}


def sds_pooled(gaps: pd.DataFrame) -> bool:
    """Whether :func:`gaps_table` pooled this table's SDs per observable over the conditions (then its
    degrees of freedom, too, are per observable)."""
    return bool(gaps["pooled"].iloc[0]) if "pooled" in gaps.columns and len(gaps) else False


def gaps_table(physical: pd.DataFrame, sims: pd.DataFrame, pool: bool = True,
               sim_noise: pd.Series | None = None, sim_noise_df: float = 0.0) -> pd.DataFrame:
    """``condition, observable, gap, se``: physical − simulation means, SE of the difference.

    With ``pool`` the SD of each side is pooled per observable over the conditions (the replicate scatter
    of a heap does not depend much on the condition, and an SD from 2–3 replicates is too rough to weight
    by), the simulation side also with ``sim_noise`` (the signature base replicates' pure error from
    :func:`replicate_noise`, ``sim_noise_df`` degrees of freedom). Cells whose SE is unknown (a side with a single value and sd 0) are left out:
    they would carry an infinite weight."""
    m = physical.merge(sims, on=["condition", "observable"], suffixes=("_p", "_s"))
    m["df_p"], m["df_s"] = (m["n_p"] - 1).clip(lower=0), (m["n_s"] - 1).clip(lower=0)
    if pool and not m.empty:
        sd_p, df_p = pooled_sd(physical, with_df=True)
        sd_s, df_s = pooled_sd(sims, sim_noise, sim_noise_df, with_df=True)
        for side, sd, df in (("p", sd_p, df_p), ("s", sd_s, df_s)):
            pooled = m["observable"].map(sd)
            m[f"df_{side}"] = np.where(pooled.notna(), m["observable"].map(df), m[f"df_{side}"])
            m[f"sd_{side}"] = pooled.fillna(m[f"sd_{side}"])
    known = ((m["n_p"] >= 2) | (m["sd_p"] > 0)) & ((m["n_s"] >= 2) | (m["sd_s"] > 0))
    m = m[known & np.isfinite(m["mean_p"]) & np.isfinite(m["mean_s"])].reset_index(drop=True)
    var_p, var_s = m["sd_p"] ** 2 / m["n_p"], m["sd_s"] ** 2 / m["n_s"]
    se = np.sqrt(var_p + var_s)
    keep = (se > 0).to_numpy()
    m, se, var_p, var_s = (x[keep].reset_index(drop=True) for x in (m, se, var_p, var_s))
    # the two variance parts and their degrees of freedom: the SEs are estimates, and the structural test
    # calibrates its null distribution on how rough they are (attribute's ``p_omnibus``)
    return pd.DataFrame({"condition": m["condition"], "observable": m["observable"],
                         "gap": m["mean_p"] - m["mean_s"], "se": se, "var_p": var_p, "df_p": m["df_p"],
                         "var_s": var_s, "df_s": m["df_s"], "n_p": m["n_p"], "n_s": m["n_s"],
                         "pooled": bool(pool)})
