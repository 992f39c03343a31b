"""How far the gap shrinks once an effect is added: step 3 of the diagnosis, as pure functions.

Over re-verification results (the verification re-run with a candidate effect added and the base
re-calibrated): which candidates to re-verify (:func:`contenders`), what the measurement says
(:func:`shrinkage_stats`: held-out gap before → after, raw and structural), who is named
(:func:`settle_by_reverification`), and the magnitudes of a second re-verification fitted on the response
the first one measured (:func:`second_pass_plan`). The simulations are :mod:`cotton_calib.diagnosis.campaign`.
"""

from __future__ import annotations

import math
from typing import Any, Callable

import numpy as np
import pandas as pd

from .attribution import (LocalSurrogate, cross_fit_cells, recalibrated_point, structural_rms,
                          structural_shrinkage)
from .observations import ALPHA, TARGET_OBSERVABLE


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


def _shrinkage_ci(shr: dict) -> tuple[float, float]:
    """A re-verification's bootstrap CI of the structural shrinkage (NaN where it has none)."""
    ci = [float(x) for x in (shr.get("structural_shrinkage_ci") or [])] + [float("nan")] * 2
    return ci[0], ci[1]


def _confirmed(shr: dict, min_explained: float) -> bool:
    lo, _ = _shrinkage_ci(shr)
    s = shr.get("structural_shrinkage", float("nan"))
    return bool(np.isfinite(s) and s >= min_explained and np.isfinite(lo) and lo > 0)


def inconclusive(shr: dict, min_explained: float = 0.5) -> bool:
    """A re-verification neither confirmed nor refuted: its CI's upper bound reaches ``min_explained``."""
    _, hi = _shrinkage_ci(shr)
    return bool(not _confirmed(shr, min_explained) and np.isfinite(hi) and hi >= min_explained)


def settle_by_reverification(v: dict, reverified: list[dict], min_explained: float = 0.5,
                             measure: Callable[[str, str], str | None] | None = None) -> dict:
    """The re-verification is the direct test of a candidate: added at its held-out magnitude, re-calibrated
    and re-run, does it remove ≥ ``min_explained`` of the held-out structural gap (bootstrap lower bound
    > 0)? Sets ``confirmed`` on every entry of ``reverified`` and returns the verdict's update:

    - none confirmed: the predicted verdict stands (``shrinkage`` = the first candidate's, not confirmed),
      unless every effect it named was re-verified and clearly removed less (:func:`_refuted`): then
      "none of the candidates explains it";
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
                                                     "first_pass", "second_pass", "against", "topped_up")}
                             for r in reverified]
    if not ok:
        return {**upd, **_refuted(v, reverified, min_explained)}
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
    step = (f" in a second pass re-calibrated on what the first measured, against the base model re-calibrated "
            f"the same way (first pass {100 * fp['structural_shrinkage']:.0f} %)"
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


def _refuted(v: dict, reverified: list[dict], min_explained: float) -> dict:
    """The verdict's update when no re-verification confirmed a candidate: a prediction that named effects
    (identified, or not identifiable between two) whose every named effect was re-verified and removed
    clearly less than ``min_explained`` of the structural gap (the CI's upper bound below it) is refuted by the
    measurement — "none of the candidates explains it". A re-verification whose CI reaches ``min_explained``
    is inconclusive and leaves the prediction standing (``shrinkage.confirmed`` false)."""
    named = [v["effect"]] if v.get("kind") == "identified" and v.get("effect") else (
        list(v.get("candidates") or []) if v.get("kind") == "not_identifiable" else [])
    by = {r.get("effect"): r for r in reverified}
    if not named or any(e not in by for e in named):
        return {}

    ci = {e: _shrinkage_ci(by[e]) for e in named}
    if not all(ci[e][1] < min_explained for e in named):  # NaN: no CI, not refuted
        return {}
    pred = v.get("effects", {})
    said = "; ".join(
        f"{e}, predicted to explain {100 * pred.get(e, {}).get('explained', float('nan')):.0f} %, removed "
        f"{100 * by[e]['structural_shrinkage']:.0f} % (CI {100 * ci[e][0]:.0f}…{100 * ci[e][1]:.0f} %)"
        for e in named)
    return {"kind": "unexplained", "effect": None, "candidates": [], "refuted_by": "re-verification",
            "predicted_verdict": v.get("verdict"),
            "verdict": (f"none of the candidates explains it — refuted by re-verification: {said} of the held-out "
                        f"structural gap when added and re-run (less than {100 * min_explained:.0f} % at the "
                        f"CI's upper bound)")}


def angle_miss(physical: pd.DataFrame, sims: pd.DataFrame) -> dict[str, float]:
    """Per condition the measured miss of the target angle, physical − simulated mean (0 where either is
    missing): what one more calibration step along J has to add."""
    ang = physical[physical["observable"] == TARGET_OBSERVABLE].set_index("condition")["mean"]
    sim_ang = sims[sims["observable"] == TARGET_OBSERVABLE].set_index("condition")["mean"]
    out = {}
    for c in ang.index:
        m = float(ang[c] - sim_ang.get(c, np.nan))
        out[c] = m if np.isfinite(m) else 0.0
    return out


def _response_shape(v: np.ndarray, d: np.ndarray, w: np.ndarray, beta_range=(-0.5, 4.0)) -> tuple[np.ndarray, float]:
    """Fit ``d[c, o] ≈ a_o · h(v_c)``, ``h(v) = v·(1 + β·v/v_max)``: one response direction ``a`` and one
    shared curvature β (bounded so h stays monotone) over the conditions' values ``v`` (weights ``w``).
    Returns ``(a, β / v_max)``. One value run everywhere (an effect without a moisture scaling) does not
    show a curvature: β = 0 there, the secant through the origin, rather than whatever β a flat fit ends on."""
    from scipy.optimize import minimize_scalar

    vmax = float(np.max(np.abs(v)))
    one_value = np.ptp(np.asarray(v, float)) <= 1e-9 * max(vmax, 1e-300)

    def fit(beta):
        h = v * (1 + beta * v / vmax)
        den = (w * h[:, None] ** 2).sum(axis=0)
        a = np.where(den > 0, (w * h[:, None] * d).sum(axis=0) / np.where(den > 0, den, 1), 0.0)
        return a, float((w * (d - h[:, None] * a) ** 2).sum())

    if one_value:
        return fit(0.0)[0], 0.0
    best = minimize_scalar(lambda b: fit(b)[1], bounds=beta_range, method="bounded")
    return fit(best.x)[0], float(best.x) / vmax


def second_pass_plan(sur: LocalSurrogate, first: dict, physical: pd.DataFrame, scales: dict, factor_cols,
                     bounds: tuple[float, float] = (-np.inf, np.inf), box: float = np.inf,
                     max_factor: float = 3.0, min_evidence: float = 1.0) -> dict:
    """A second re-verification of ``first["effect"]``, re-calibrated on what the first one measured: the
    magnitudes re-fitted on its measured response, the base point on its measured angle.

    The first re-verification ran the effect at value v_c at every condition and measured its response on
    the held-out observables, ``d_c = gap_before − gap_after`` (= simulation after − before: the physical
    data cancel, so d_c is simulation only). Fitted over all conditions as one direction with a shared
    curvature, ``d ≈ a·v(1 + β·v)`` (:func:`_response_shape`), it describes the effect between and beyond
    the magnitudes run — unlike the linear signature from one or two runs at the base point, which
    misjudges a convex response such as cohesion's. Condition c is then re-run at the k that best explains
    the physical gaps of the *other* conditions with this response (leave-one-condition-out: c's held-out
    physical cells stay unused), limited to a factor ``max_factor`` per step and to ``bounds``; its base
    point is stepped by the measured angle miss at c (the angle is calibration data, not held out) and by
    the angle change the new value brings: the signature's, or — where the angle itself was judged (angle-only
    physical data beyond the base's reach) — the measured response's, so a first pass that overshot keeps its
    points and only sheds the excess magnitude. The other conditions must pin that k: their weighted
    squared gaps (χ² units) must fall by ``min_evidence`` or more from the first pass's k to the best k. An
    effect that acts at one condition only (cohesion at the wettest) leaves its magnitude there flat in the
    others' gaps, and the best k on a flat profile is their noise, which can step the true effect far off
    and so refute it (docs/benchmark-log.md). Such a condition is cross-fitted: k fitted on the others' cells and half of c's own
    (:func:`~cotton_calib.diagnosis.attribution.cross_fit_cells`), which (``"fitted_on"``) are then left out of c's
    judgement, so every judged cell is still held out. Where even they do not pin it (the same rule), c
    keeps the first pass's k (``"unpinned": True``), and with it the cells a cross-fitted first pass fitted
    that k on (``"fitted_on"``). Returns ``{condition: {"coded", "value", "k", "curvature"}}``, with
    ``"against": True`` where the response runs against the other conditions' gaps (that condition then
    takes the smallest step allowed, ``k0 / max_factor``) — if their χ² at that step is lower by
    ``min_evidence`` or more; by less, their running against it is noise (stepping down on a flat profile
    refutes a true effect too), and c is cross-fitted as above; empty when fewer than two conditions ran the
    effect or the response runs against the gaps at every condition.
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
    misses = angle_miss(physical, first["after"])
    t_obs = obs.index(TARGET_OBSERVABLE) if TARGET_OBSERVABLE in obs else None

    def response(vals):
        """The fitted response ``a·h(v)`` at the value(s) ``vals``: per observable (per condition, per observable)."""
        vals = np.asarray(vals, float)
        return np.multiply.outer(vals * (1 + beta * vals), a)

    plan = {}
    for i, c in enumerate(conds):
        k0 = plan0[c]["k"]
        others = [j for j in range(len(conds)) if j != i]
        if k0 == 0 or not others:
            continue

        def sse(k):
            return float((w[others] * (b[others] - response(k * s_c[others])) ** 2).sum())

        pred0 = response(v[others])
        lo, hi = sorted((k0 / max_factor, k0 * max_factor))
        lo, hi = max(lo, bounds[0]), min(hi, bounds[1])
        if not lo < hi:
            continue
        against = not float((w[others] * b[others] * pred0).sum()) > 0
        # the other conditions' gaps run against the measured response: their evidence is "less of the
        # effect", so c takes the smallest step allowed rather than dropping out of the second pass (which
        # would then be judged on fewer conditions than the first and could not replace it)
        k_new = (min((lo, hi), key=abs) if against
                 else float(minimize_scalar(sse, bounds=(lo, hi), method="bounded").x))
        k_first = float(np.clip(k0, lo, hi))
        # "against" or not, the others' gaps must pin the step: flat in k (the effect hardly acts there),
        # their best k — or their running against the response — is noise
        unpinned = sse(k_first) - sse(k_new) < min_evidence
        against = against and not unpinned
        fitted_on: list[str] = []
        if unpinned:
            k_new = k_first
            fitted_on = list(plan0[c].get("fitted_on", []))  # a kept first-pass k fitted on these of c's cells
            own = cross_fit_cells(a, w[i])
            if own.any():
                def sse_x(k, own=own):  # the others' cells and half of c's own, ranked by the response
                    return sse(k) + float((w[i, own] * (b[i, own] - response(k * s_c[i])[own]) ** 2).sum())

                k_x = float(minimize_scalar(sse_x, bounds=(lo, hi), method="bounded").x)
                if sse_x(k_first) - sse_x(k_x) >= min_evidence:
                    k_new, unpinned, fitted_on = k_x, False, [obs[j] for j in np.flatnonzero(own)]
        val = k_new * s_c[i]
        # the angle change the new value brings: the measured response where the angle was judged (angle-only
        # data, targets beyond the base's reach), else the signature's slope at the base point
        d_angle = (float(response(val)[t_obs] - response(plan0[c]["value"])[t_obs]) if t_obs is not None
                   else float(sur.S.loc[TARGET_OBSERVABLE, e]) * (val - plan0[c]["value"]))
        dt = misses.get(c, 0.0) - d_angle
        x = recalibrated_point(sur, np.asarray(plan0[c]["coded"], float), dt, factor_cols, box=box)
        plan[c] = {"coded": x.tolist(), "value": float(val), "k": float(k_new), "curvature": beta,
                   **({"against": True} if against else {}), **({"unpinned": True} if unpinned else {}),
                   **({"fitted_on": fitted_on} if fitted_on else {})}
    if plan and all(p.get("against") for p in plan.values()):
        return {}  # the measured response runs against the gaps everywhere: no second pass
    return plan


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
