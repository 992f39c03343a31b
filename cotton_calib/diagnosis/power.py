"""What the structural test can see: its power against an effect of a given magnitude, and the smallest
magnitude of each candidate it would detect — with this campaign's heaps, verification runs and signature
step runs, or with more of them — and how many verification runs are worth making.

A verdict "no significant structural gap" is only worth what the test could have found: with two heaps per
condition a doubled stem density may leave no trace a test could see, while a tenth of the catalogue's
cohesion already would. So the diagnosis reports, beside the verdict, per candidate the magnitude the test
detects with 80 % power (``detectable_magnitudes``), and how that falls with more replicates. The power is
computed on the draws the calibrated test refers its p-values to (:func:`cotton_calib.diagnosis.attribution.null_draws`:
the SEs and the Jacobian re-estimated in every draw), with the structural gap ``k × scale × signature`` added; a structural
gap along the re-calibration directions is partly absorbed by the prior, as in the test itself. It rests on
the linear signatures: a magnitude far beyond the signature steps is an extrapolation (flagged), and on
their estimates: a signature that is half or more its runs' noise makes the power optimistic (flagged,
``noise_share``; more heaps do not lift that limit, more runs of that effect can).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Sequence

import numpy as np
import pandas as pd

from .attribution import (NO_EFFECT, LocalSurrogate, Prior, StructuralFrame, largest_drop, local_linear_surrogate,
                          max_drop, null_draws, sds_pooled, structural_frame)
from .observations import ALPHA

#: a signature whose whitened length is this share or more its runs' noise makes an optimistic power
NOISY_SIGNATURE = 0.5


def with_replicates(gaps: pd.DataFrame, heaps: int | None = None, sims: int | None = None) -> pd.DataFrame:
    """The gaps table as ``heaps`` physical heaps and ``sims`` verification simulations per condition would
    give it, the scatter unchanged: each variance part scaled by ``n / new n`` and its degrees of freedom
    re-counted (pooled over the table's conditions when the SDs were pooled). ``None`` keeps a side as it
    is. Needs ``n_p``/``n_s`` (:func:`~cotton_calib.diagnosis.attribution.gaps_table`)."""
    g = gaps.copy()
    pooled = sds_pooled(g)
    for side, new in (("p", heaps), ("s", sims)):
        if new is None:
            continue
        if f"n_{side}" not in g.columns:
            raise ValueError(f"gaps table without n_{side}: re-run gaps_table")
        n = g[f"n_{side}"].astype(float)
        g[f"var_{side}"] = g[f"var_{side}"] * n / new
        if pooled:  # Σ_c (n_c − 1) per observable, each condition now with `new`
            by = g.groupby("observable")[f"n_{side}"]
            g[f"df_{side}"] = g[f"df_{side}"] + new * by.transform("count") - by.transform("sum")
        else:
            g[f"df_{side}"] = new - 1
        g[f"n_{side}"] = new
    g["se"] = np.sqrt(g["var_p"] + g["var_s"])
    return g


class PowerCurve:
    """Power of the calibrated structural test (combined p < α) against each candidate, at any magnitude.

    ``test`` is the frame the test is computed on; ``present``, the same cells with the structural gap each
    effect leaves per unit magnitude (default: ``test``'s own columns; the diagnosis passes the signatures
    re-calibrated on the target, as a calibration that meets the target angle leaves them). Null draws fix
    the rejection thresholds (each part of the combined test at α/2); independent draws give the datasets
    the power is counted on. A structural gap ``k·a_e`` adds ``k·W̃_e`` to a draw's whitened gaps, so its
    χ² is quadratic and each candidate's Δχ² numerator linear in k: one set of draws serves every k.

    ``present_var``: the same cells holding each present entry's sampling variance (the signatures are
    estimates from a few noisy runs). A signature's whitened length ``|W̃_e|²`` then carries, beside the true
    effect's, ``tr(W·Var(â_e)·Wᵀ)`` of noise: ``noise_share`` is that trace over the length (means over the
    draws, at most 1). Where it is large the plug-in power is optimistic at small magnitudes. ``debias``
    shrinks each present column to its expected true length, ``√(1 − noise_share)``, direction kept — nearer
    the truth at small magnitudes, but a column shrunk to 0 keeps the power at α at any magnitude, and over a
    range of magnitudes it errs more than the plug-in (docs/benchmark-log.md): the
    diagnosis reports the plug-in power and flags the noisy signatures with their share.
    """

    def __init__(self, test: StructuralFrame, present: StructuralFrame | None = None, alpha: float = ALPHA,
                 n_draw: int = 2000, seed: int = 0, present_var: StructuralFrame | None = None,
                 debias: bool = False):
        n = len(test.effects)
        present = present or test
        cond = test.gaps["condition"].to_numpy()
        cells = len(cond)
        # unit columns per cell: their whitened squares sum to diag(Cov⁻¹), what the noise trace needs
        units = {c: np.eye(cells)[cond == c] for c in test.conditions} if present_var is not None else None
        both = dataclasses.replace(test, effects=[*test.effects, *(f"~{e}" for e in present.effects),
                                                  *([f"#{i}" for i in range(cells)] if units else [])],
                                   designs={c: np.hstack([test.designs[c], present.designs[c],
                                                          *([units[c]] if units else [])])
                                            for c in test.conditions})
        null, alt = null_draws(both, n_draw, seed), null_draws(both, n_draw, seed + 1)
        if null is None or alt is None:
            raise ValueError("gaps table without variance parts: re-run gaps_table")
        z0, W0 = null
        self.q_omnibus = float(np.quantile((z0 ** 2).sum(axis=1), 1 - alpha / 2))
        self.q_targeted = float(np.quantile(max_drop(z0, W0[..., :n]), 1 - alpha / 2)) if n else math.inf
        self.candidates = list(test.effects)
        self.effects = list(present.effects)
        m = len(self.effects)
        self.z, self.W, self.V = alt[0], alt[1][..., :n], alt[1][..., n:n + m].copy()
        self.noise_share: dict[str, float] = {}
        if units:
            inv_diag = (alt[1][..., n + m:] ** 2).sum(axis=1)  # draws × cells
            var = np.zeros((cells, m))
            for c in test.conditions:
                var[np.flatnonzero(cond == c)] = present_var.designs[c]
            noise = (inv_diag @ var).mean(axis=0)
            signal = (self.V ** 2).sum(axis=1).mean(axis=0)
            share = np.where(signal > 0, np.clip(noise / np.where(signal > 0, signal, 1.0), 0.0, 1.0), 1.0)
            self.noise_share = dict(zip(self.effects, share.tolist()))
            if debias:
                self.V *= np.sqrt(1.0 - share)
        self._num0 = np.einsum("dke,dk->de", self.W, self.z)
        self._den = np.einsum("dke,dke->de", self.W, self.W)
        self._A = (self.z ** 2).sum(axis=1)
        self._terms: dict[int, tuple] = {}

    def share_of_noise(self, effect: str, sign: float = 1.0) -> float | None:
        """``noise_share`` of ``effect``'s present column (of ``sign``); None without ``present_var``."""
        return self.noise_share.get(self.effects[self.column(effect, sign)])

    def column(self, effect: str, sign: float = 1.0) -> int:
        """The present column of ``effect`` at magnitudes of ``sign``: its own side (``effect+``/``effect-``,
        :func:`two_sided`) where the signatures were split by sign, else ``effect``."""
        side = _side(effect, sign)
        return self.effects.index(side if side in self.effects else effect)

    def _terms_of(self, j: int) -> tuple:
        if j not in self._terms:
            w = self.V[..., j]
            self._terms[j] = (np.einsum("dk,dk->d", self.z, w), np.einsum("dk,dk->d", w, w),
                              np.einsum("dkf,dk->df", self.W, w))  # z·W̃, |W̃|², W_f·W̃ per draw
        return self._terms[j]

    def power(self, effect: str, ks: Sequence[float] | float) -> np.ndarray:
        """Share of datasets whose structural test rejects when ``effect`` is present at each magnitude."""
        ks = np.atleast_1d(np.asarray(ks, float))
        out = np.empty(len(ks))
        for i, k in enumerate(ks):
            B, C, G = self._terms_of(self.column(effect, k))
            chi2 = self._A + 2 * k * B + k * k * C
            drop = largest_drop(self._num0 + k * G, self._den)
            out[i] = np.mean((chi2 > self.q_omnibus) | (drop > self.q_targeted))
        return out

    def unit_signal(self, effect: str, sign: float = 1.0) -> float:
        """The magnitude whose structural gap is 1 in whitened units (RMS over draws): the curve's scale."""
        c = float(np.sqrt(np.mean(self._terms_of(self.column(effect, sign))[1])))
        return 1.0 / c if c > 0 else math.inf

    def detectable(self, effect: str, power: float = 0.8, sign: float = 1.0, limit: float = math.inf,
                   tol: float = 0.01) -> float:
        """Smallest magnitude (of ``sign``) up to ``limit`` detected with ``power``; inf if none."""
        k1 = self.unit_signal(effect, sign)
        if not math.isfinite(k1):
            return math.inf
        grid = sign * np.minimum(k1 * np.geomspace(0.05, 200, 48), limit)
        pw = self.power(effect, grid)
        hit = np.flatnonzero(pw >= power)
        if not len(hit):
            return math.inf
        i = int(hit[0])
        if i == 0:
            return float(abs(grid[0]))
        lo, hi = abs(grid[i - 1]), abs(grid[i])
        while hi - lo > tol * hi:
            mid = 0.5 * (lo + hi)
            if self.power(effect, sign * mid)[0] >= power:
                hi = mid
            else:
                lo = mid
        return float(hi)


def two_sided(runs: pd.DataFrame) -> pd.DataFrame:
    """The signature runs with each effect run at both signs split into ``effect+`` and ``effect-``, so that
    a surrogate fitted on them has a slope per side: a one-sided response (stem–plate friction below the
    case's value lets stems slide, above it changes nothing) is not averaged into one line."""
    r = runs.copy()
    eff, mag = r["effect"].astype(str), pd.to_numeric(r["magnitude"], errors="coerce")
    on = ~eff.isin(NO_EFFECT)
    both = {e for e, m in mag[on].groupby(eff[on]) if (m > 0).any() and (m < 0).any()}
    split = eff.isin(both)
    r.loc[split, "effect"] = eff[split] + np.where(mag[split] >= 0, "+", "-")
    return r


def _side(effect: str, sign: float) -> str:
    """The name :func:`two_sided` gives ``effect``'s runs of ``sign``."""
    return f"{effect}{'+' if sign >= 0 else '-'}"


def sided_signatures(runs: pd.DataFrame, factor_cols, observables) -> tuple[LocalSurrogate, dict[str, float]]:
    """The surrogate fitted on :func:`two_sided` runs and its per-side step ranges (:func:`step_ranges`): what
    the power is computed with."""
    r = two_sided(runs)
    return local_linear_surrogate(r, factor_cols, observables), step_ranges(r)


def _side_base(name: str) -> str:
    return name[:-1] if name.endswith(("+", "-")) else name


def power_curve(gaps: pd.DataFrame, surrogate: LocalSurrogate, prior: Prior | None = None,
                alpha: float = ALPHA, heaps: int | None = None, sims: int | None = None,
                recalibrated: bool = True, sided: LocalSurrogate | None = None, step_runs: float = 1.0,
                noise: bool = False, debiased: bool = False, n_draw: int = 2000, seed: int = 0) -> PowerCurve:
    """The :class:`PowerCurve` of :func:`~cotton_calib.diagnosis.attribution.attribute`'s structural test on these
    gaps' SEs, under ``prior`` (the attribution's :class:`~cotton_calib.diagnosis.attribution.Prior`; its
    ``bounds`` are not used here) (``heaps``, ``sims``: as that many heaps and verification simulations per condition would give
    them, :func:`with_replicates`). With ``recalibrated`` the effect is present as a calibration meeting the
    target angle leaves it (the signatures at constant target); otherwise as its raw signature. ``sided``: a
    surrogate fitted on :func:`two_sided` runs, whose per-side signatures give the gap present (the test
    itself keeps ``surrogate``'s, as the attribution does). ``step_runs``: as that many times the signature's
    factor-step runs would give the Jacobian (its SEs / √step_runs). ``noise``: the curve also gives each
    signature's ``noise_share`` (from :meth:`LocalSurrogate.signature_var`); ``debiased``: and each present
    signature is shrunk by it (:class:`PowerCurve`); otherwise the plug-in power of the estimates."""
    g = gaps if heaps is None and sims is None else with_replicates(gaps, heaps, sims)
    if step_runs != 1.0 and surrogate.J_se is not None:
        surrogate = dataclasses.replace(surrogate, J_se=surrogate.J_se / math.sqrt(step_runs))
    prior = prior or Prior()
    test = structural_frame(g, surrogate, prior)
    src = sided or surrogate
    sc = {e: prior.scales.get(_side_base(e), {}) for e in src.S.columns}
    present = structural_frame(g, src, dataclasses.replace(prior, scales=sc),
                               signatures=src.recalibrated()[0] if recalibrated else None)
    var = None
    if noise or debiased:  # an entry scaled by s has variance s²·var
        sc2 = {e: {c: v * v for c, v in d.items()} for e, d in sc.items()}
        var = structural_frame(g, src, dataclasses.replace(prior, scales=sc2),
                               signatures=src.signature_var(recalibrated))
    return PowerCurve(test, present, alpha, n_draw, seed, present_var=var, debias=debiased)


def _count(gaps: pd.DataFrame, col: str) -> int | None:
    return int(round(float(gaps[col].median()))) if col in gaps.columns and len(gaps) else None


def detectable_magnitudes(gaps: pd.DataFrame, surrogate: LocalSurrogate, prior: Prior | None = None,
                          power: float = 0.8, alpha: float = ALPHA,
                          plans: Sequence[tuple] | None = None, step_range: dict | None = None,
                          sided: LocalSurrogate | None = None, n_draw: int = 2000, seed: int = 0) -> dict:
    """Per candidate the smallest magnitude the structural test detects with ``power``, in each direction
    the candidate's ``bounds`` allow (``None``: not within them), for each plan ``(heaps, sims[, steps])``
    per condition (``steps``: times the signature's factor-step runs; default: the campaign's own, 2× and 4×
    the heaps, 4× heaps and simulations, and those with 4× the step runs — where the verification's noise
    limits, more heaps alone buy little; where the Jacobian's does, only more step runs help).
    ``step_range``: per effect the largest |magnitude| its signature was measured at (per side as ``effect+``/``effect-`` with ``sided``); a
    detectable magnitude beyond 1.5× that is flagged ``extrapolated``. ``sided``: see :func:`power_curve`.

    Returns ``{"power", "alpha", "step_range", "plans": [{"heaps", "sims", "steps", "current", "effects":
    {e: {"positive", "negative", "extrapolated"[, "noise_share"]}}}, …]}`` (the campaign's own plan first;
    ``noise_share``: the signature's share of noise in the campaign's own plan, :class:`PowerCurve`)."""
    prior = prior or Prior()
    bounds = prior.bounds
    n, m = _count(gaps, "n_p"), _count(gaps, "n_s")
    if plans is None:
        plans = ([(n, m), (2 * n, m), (4 * n, m), (4 * n, 4 * m), (4 * n, 4 * m, 4)] if n and m else [(n, m)])
        if surrogate.J_se is None:
            plans = plans[:-1]
    out: dict = {"power": power, "alpha": alpha, "step_range": dict(step_range or {}), "plans": []}
    for plan in plans:
        heaps, sims, steps = (*plan, 1)[:3]
        current = (heaps, sims, steps) == (n, m, 1)
        curve = power_curve(gaps, surrogate, prior, alpha,
                            None if current else heaps, None if current else sims, sided=sided,
                            step_runs=steps, noise=current, n_draw=n_draw, seed=seed)
        effects = {}
        for e in curve.candidates:
            lo, hi = bounds.get(e, (-math.inf, math.inf))
            pos = curve.detectable(e, power, 1.0, hi) if hi > 0 else math.inf
            neg = curve.detectable(e, power, -1.0, -lo) if lo < 0 else math.inf
            ext = any(math.isfinite(v) and (r := _step(step_range, e, sg)) is not None and v > 1.5 * r
                      for v, sg in ((pos, 1.0), (neg, -1.0)))
            effects[e] = {"positive": pos if math.isfinite(pos) else None,
                          "negative": -neg if math.isfinite(neg) else None, "extrapolated": bool(ext)}
            if current:  # the noisier of the sides reported (of both where neither is): the flag is for the optimism
                sides = [sg for sg, v in ((1.0, pos), (-1.0, neg)) if math.isfinite(v)] or [1.0, -1.0]
                effects[e]["noise_share"] = max(curve.share_of_noise(e, sg) or 0.0 for sg in sides)
        out["plans"].append({"heaps": heaps, "sims": sims, "steps": steps, "current": current, "effects": effects})
    # more heaps, simulations or factor steps leave the effects' own runs as they are: their share of noise
    own = next((pl["effects"] for pl in out["plans"] if pl["current"]), None)
    for pl in out["plans"]:
        for e, d in pl["effects"].items():
            if own and "noise_share" in own.get(e, {}):
                d.setdefault("noise_share", own[e]["noise_share"])
    return out


def _step(step_range: dict | None, effect: str, sign: float) -> float | None:
    """The signature's largest |magnitude| on ``sign``'s side (its own where split by sign)."""
    sr = step_range or {}
    return sr.get(_side(effect, sign), sr.get(effect))


def signature_spans(runs: pd.DataFrame) -> dict[str, tuple[float, float]]:
    """Per effect the smallest and largest magnitude of its signature runs (the completed ones: a jammed
    run is not in the table) — where its linear signature interpolates."""
    if runs is None or runs.empty or not {"effect", "magnitude"} <= set(runs.columns):
        return {}
    r = runs.assign(effect=runs["effect"].astype(str), m=pd.to_numeric(runs["magnitude"], errors="coerce"))
    r = r[~r["effect"].isin(NO_EFFECT) & r["m"].notna()]
    return {e: (float(m.min()), float(m.max())) for e, m in r.groupby("effect")["m"]}


def step_ranges(runs: pd.DataFrame) -> dict[str, float]:
    """Per effect the largest |magnitude| its signature runs were made at (the linear signatures' range)."""
    out = {e: max(abs(lo), abs(hi)) for e, (lo, hi) in signature_spans(runs).items()}
    return {e: v for e, v in out.items() if np.isfinite(v)}


def _plan_name(plan: dict) -> str:
    steps = plan.get("steps", 1)
    return (f"{plan['heaps']} heaps and {plan['sims']} simulations per condition"
            + (f", and {steps:g}× the signature's factor-step runs" if steps != 1 else ""))


def describe(det: dict, units: dict[str, str] | None = None, plan: int = 0) -> str:
    """One sentence: what magnitude of each candidate the test detects under ``det["plans"][plan]``; a
    candidate whose signature is ``NOISY_SIGNATURE`` or more its runs' noise is flagged (its magnitude is
    optimistic: the signature's length is partly noise)."""
    units = units or {}
    pl = det["plans"][plan]
    parts = []
    for e, d in pl["effects"].items():
        p, m = d["positive"], d["negative"]
        u = f" {units[e]}" if units.get(e) not in (None, "-") else ""
        star = ("*" if d["extrapolated"] else "") + ("†" if _noisy(d) else "")
        if p is not None and m is not None:
            parts.append(f"{e} ≥ {p:.3g} or ≤ {m:.3g}{u}{star}")
        elif p is not None:
            parts.append(f"{e} ≥ {p:.3g}{u}{star}")
        elif m is not None:
            parts.append(f"{e} ≤ {m:.3g}{u}{star}")
        else:
            parts.append(f"{e} not within its bounds")
    ext = any(d["extrapolated"] for d in pl["effects"].values())
    noisy = any(_noisy(d) for d in pl["effects"].values())
    return (f"with {_plan_name(pl)}, the structural test detects with {100 * det['power']:.0f} % power: "
            + "; ".join(parts) + (" (* beyond 1.5× the signature's largest step: linear extrapolation)"
                                  if ext else "")
            + (f" († its signature is {100 * NOISY_SIGNATURE:.0f} % or more its runs' noise: the magnitude is "
               "optimistic)" if noisy else ""))


def _noisy(d: dict) -> bool:
    return (d.get("noise_share") or 0.0) >= NOISY_SIGNATURE and (d["positive"] is not None
                                                                 or d["negative"] is not None)


def mean_power(gaps: pd.DataFrame, surrogate: LocalSurrogate, prior: Prior | None = None,
               step_range: dict | None = None, alpha: float = ALPHA, sided: LocalSurrogate | None = None,
               sims: int | None = None,
               step_runs: float = 1.0, n_draw: int = 1000, seed: int = 0) -> float:
    """Mean power of the structural test against the candidates, each at its signature's largest step on
    every side its bounds allow: one figure for "how much can this campaign see", as ``sims`` verification
    runs per condition and ``step_runs`` × the factor-step runs would give it (:func:`power_curve`)."""
    prior, step_range = prior or Prior(), step_range or {}
    bounds = prior.bounds
    curve = power_curve(gaps, surrogate, prior, alpha=alpha, sims=sims, sided=sided,
                        step_runs=step_runs, n_draw=n_draw, seed=seed)
    pw = []
    for e in curve.candidates:
        lo, hi = bounds.get(e, (-math.inf, math.inf))
        for sg in (1.0, -1.0):
            k = _step(step_range, e, sg)
            if k and lo <= sg * k <= hi:
                pw.append(float(curve.power(e, sg * k)[0]))
    return float(np.mean(pw)) if pw else 0.0


def _smallest_worth(power: dict, share: float, min_gain: float):
    """The smallest key of the ladder ``power`` ({size: mean power}, ascending, the first the current size)
    that gains ``share`` of what the largest gains; the current one if that gain is below ``min_gain``."""
    sizes = sorted(power)
    now, most = sizes[0], sizes[-1]
    gain = power[most] - power[now]
    if gain < min_gain:
        return now
    return next(m for m in sizes if power[m] - power[now] >= share * gain)


def verification_size(gaps: pd.DataFrame, surrogate: LocalSurrogate, most: int, prior: Prior | None = None,
                      step_range: dict | None = None, share: float = 0.75, min_gain: float = 0.02,
                      alpha: float = ALPHA, sided: LocalSurrogate | None = None, n_draw: int = 1000,
                      seed: int = 0) -> dict:
    """How many verification simulations per condition are worth running: the smallest ``m`` between the
    table's own ``n_s`` and ``most`` whose mean power against the candidates (each at its signature's
    largest step, both signs its bounds allow; :func:`mean_power`) gains ``share`` of what ``most`` would
    gain (nothing when that gain is below ``min_gain``).

    Where the physical heaps are few the simulation side rarely limits and ``m`` stays put; where the
    verification's own noise is as large as the heaps', more simulations buy the power heaps cannot. The
    choice rests on the SEs only, never on the gaps themselves, so the test run on the larger table keeps
    its level (an internal pilot: sample size re-estimated from the nuisance variances alone).

    Returns ``{"sims", "from", "most", "power": {m: mean power}}``."""
    now = _count(gaps, "n_s")
    out = {"sims": now, "from": now, "most": most, "power": {}}
    if not now or most <= now:
        return out
    ladder = sorted({now, most, *np.unique(np.round(np.geomspace(now, most, 6)).astype(int))})
    out["power"] = {int(m): mean_power(gaps, surrogate, prior, step_range, alpha, sided,
                                       sims=None if m == now else int(m), n_draw=n_draw, seed=seed)
                    for m in ladder}
    out["sims"] = int(_smallest_worth(out["power"], share, min_gain))
    return out


def step_rounds(gaps: pd.DataFrame, surrogate: LocalSurrogate, rounds: int, most: int,
                prior: Prior | None = None, step_range: dict | None = None, share: float = 0.75,
                min_gain: float = 0.02, alpha: float = ALPHA, sided: LocalSurrogate | None = None,
                n_draw: int = 1000, seed: int = 0) -> dict:
    """How many more rounds of the signature's factor steps (a round: one − and one + step per factor) are
    worth running, from ``rounds`` done, at most ``most`` more: the smallest number whose mean power
    (:func:`mean_power`, the Jacobian's SEs scaled by √(rounds / (rounds + more))) gains ``share`` of what
    ``most`` would (none below ``min_gain``).

    The structural test's null re-estimates J, so an uncertain J widens it: with precise heaps the factor
    steps, not the heaps, are what limits the power (docs/benchmark-log.md). Like
    :func:`verification_size` the choice rests on the SEs alone (J's and the gaps'), not on the gaps.

    Returns ``{"more", "rounds", "most", "power": {more: mean power}}``."""
    out = {"more": 0, "rounds": rounds, "most": most, "power": {}}
    if surrogate.J_se is None or rounds < 1 or most < 1:
        return out
    out["power"] = {m: mean_power(gaps, surrogate, prior, step_range, alpha, sided,
                                  step_runs=(rounds + m) / rounds, n_draw=n_draw, seed=seed)
                    for m in range(most + 1)}
    out["more"] = int(_smallest_worth(out["power"], share, min_gain))
    return out
