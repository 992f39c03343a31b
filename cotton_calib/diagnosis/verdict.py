"""The one-screen verdict of a diagnosis: where the gap lies, what causes it, how far it shrinks, what next.

:func:`verdict_of` reads the gap report :func:`~cotton_calib.diagnosis.diagnose.diagnose` assembled (step 1's
budget, patterns and facts; steps 2–3's attribution when they ran) and answers in a few lines
(:meth:`Verdict.lines`), every signed number in one convention, :data:`SIGN`: a gap is the reference minus
the model — physical − simulation; surface − simulation for the step between the response surface and the
verification runs; target − surface for the calibration — so a negative gap means the model stands higher or
steeper than its reference, and a z-score has the sign of its gap. The details stay in ``gap_report.json``
and the HTML report.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np
import pandas as pd

from .observations import ALPHA, OBSERVABLES, TARGET_OBSERVABLE

#: the sign convention of every gap the verdict prints
SIGN = ("signs: gap = reference − model, i.e. physical − simulation, surface − simulation, target − surface; "
        "negative: the model is above")


@dataclass(frozen=True)
class GapSize:
    """One gap with its 95 % CI: ``value`` = ``label`` (e.g. ``physical − simulation``) of ``observable`` (in
    ``unit``), ``z`` its value over its SE where known."""

    observable: str
    label: str
    value: float
    ci: tuple[float, float]
    unit: str
    z: float | None = None
    condition: str | None = None

    def text(self) -> str:
        what = self.label + (f", {self.observable}" if self.observable != TARGET_OBSERVABLE else "")
        at = f" at {self.condition}" if self.condition else ""
        z = f", z = {_signed(self.z, 1)}" if self.z is not None and math.isfinite(self.z) else ""
        return (f"{what}{at} {_num(self.value, self.unit)} (95 % CI {_num(self.ci[0], self.unit)} to "
                f"{_num(self.ci[1], self.unit)}{z})")


@dataclass(frozen=True)
class Shrinkage:
    """How far the held-out structural gap shrank once ``effect`` was added, re-calibrated and re-run:
    ``share`` (1 = all of it) with its bootstrap CI, the held-out RMS gap before → after in SE units."""

    effect: str
    share: float
    ci: tuple[float, float]
    rms_before: float
    rms_after: float
    confirmed: bool
    simulations: int
    judged: str = "held-out structural gap"  # "angle gap" where the angle is the only observable

    def text(self) -> str:
        lo, hi = self.ci
        state = ("confirmed" if self.confirmed else
                 "refuted" if math.isfinite(hi) and hi < 0.5 else "inconclusive")
        return (f"with {self.effect} added, the {self.judged} shrank by {_pct(self.share)} "
                f"(95 % CI {_pct(lo)} to {_pct(hi)}; RMS {self.rms_before:.2f} → {self.rms_after:.2f} SE, "
                f"{self.simulations} simulations) — {state}")


@dataclass(frozen=True)
class Verdict:
    """The answer to the diagnosis' three questions and the one run or measurement that would settle it.

    ``location``: the step that carries the gap (``surrogate→simulation``, ``calibration``, ``structural`` or
    ``none``) with its ``pattern``; ``gap``: its size (:class:`GapSize`), ``held_out``: the largest held-out
    gap where the location is structural; ``test``: the structural test (χ², df, p) of step 2 when it ran;
    ``cause``: the named effect, ``None`` for "none of the candidates"; ``cause_text``: the line that says so;
    ``shrinkage``: step 3's re-verification (:class:`Shrinkage`) or ``None``; ``next_step``: the one thing to
    run or measure next (``None`` when the answer is settled); ``settled``: whether it is."""

    location: str
    pattern: str
    gap: GapSize | None
    cause: str | None
    cause_text: str
    shrinkage: Shrinkage | None
    shrinkage_text: str
    next_step: str | None
    settled: bool
    held_out: GapSize | None = None
    test: dict | None = None
    sign: str = SIGN

    def lines(self) -> list[str]:
        """The verdict as a user reads it first: a heading with the sign convention, then where, gap, cause,
        shrinks and next."""
        where = self.location + (f" ({self.pattern})" if self.pattern else "")
        if self.test is not None:
            where += (f"; structural test χ² = {self.test['chi2']:.1f} on {self.test['df']} df, "
                      f"p = {_p(self.test['p'])}")
        size = self.gap.text() if self.gap is not None else "no angle gap measured"
        if self.held_out is not None:
            size += f"; largest held-out: {self.held_out.text()}"
        return [f"Verdict ({self.sign})",
                f"  Where:   {where}",
                f"  Gap:     {size}",
                f"  Cause:   {self.cause_text}",
                f"  Shrinks: {self.shrinkage_text}",
                f"  Next:    {self.next_step or 'nothing: the answer is settled'}"]

    def to_dict(self) -> dict:
        d = asdict(self)
        d["lines"] = self.lines()
        return d


# ============================================================================================ building it
def verdict_of(report: dict, minimum_budget: int | None = None) -> Verdict:
    """The :class:`Verdict` of a gap report (``budget``, ``patterns``, ``conclusion``; ``attribution`` when
    steps 2–3 ran). ``minimum_budget``: the smallest ``--budget`` that would attribute the gap, named as the
    next run where the effects were not tested."""
    facts = (report.get("conclusion") or {}).get("facts", {})
    patterns = report.get("patterns") or {}
    budget = report.get("budget")
    budget = pd.DataFrame(budget) if not isinstance(budget, pd.DataFrame) else budget
    att = report.get("attribution")
    location, pattern, gap = _where(facts, patterns)
    test = held = None
    kind = (att or {}).get("kind")
    if att and att.get("structural_test"):
        st = att["structural_test"]
        test = {"chi2": float(st["chi2"]), "df": int(st["df"]), "p": float(st["p"])}
        if location in ("none", "structural"):  # no surface to split by step: step 2's test decides
            sig = kind not in ("none_significant", "insufficient")
            location = "structural" if sig else "none"
            pattern = "held-out observables beyond the noise" if sig else "within the noise"
            held = _largest_held_out(budget) if sig else None
    shr = _shrinkage(att)
    cause, cause_text = _cause(location, att)
    if shr is not None:
        shr_text = shr.text()
    elif cause is None and (location in ("none", "surrogate→simulation") or kind == "none_significant"):
        shr_text = "not tested: no effect to add"
    elif att:
        shr_text = "not re-verified (no budget left for step 3: raise --budget)"
    else:
        shr_text = "not tested (steps 2–3 need --budget or --signatures)"
    nxt = _next_step(location, gap, att, shr, facts, minimum_budget)
    return Verdict(location=location, pattern=pattern, gap=gap, cause=cause, cause_text=cause_text,
                   shrinkage=shr, shrinkage_text=shr_text, next_step=nxt, settled=nxt is None, held_out=held,
                   test=test)


def _where(facts: dict, patterns: dict) -> tuple[str, str, GapSize | None]:
    """Step 1's location and the angle gap of the step that carries it."""
    ang = patterns.get(TARGET_OBSERVABLE, {})
    loc = facts.get("location")
    if loc is None:  # no surface: no split by step
        tot = ang.get("total")
        sig = bool(facts.get("significant_gap"))
        return ("structural" if sig else "none"), (tot or {}).get("verdict", ""), _pattern_gap(tot, "physical")
    step, _, rest = loc.partition(" (")
    pattern = rest.rstrip(")")
    if step.startswith("surrogate"):
        return "surrogate→simulation", pattern, _pattern_gap(ang.get("surrogate_error"), "surface")
    if step.startswith("calibration"):
        return "calibration", pattern, _pattern_gap(ang.get("calibration_residual"), "target",
                                                    minus="surface")
    if step.startswith("none"):
        return "none", pattern, _pattern_gap(ang.get("total"), "physical")
    return "structural", pattern, _pattern_gap(ang.get("total"), "physical")


def _pattern_gap(p: dict | None, reference: str, minus: str = "simulation") -> GapSize | None:
    """The pooled angle gap of one step's pattern (:func:`~cotton_calib.diagnosis.gap.gap_pattern`)."""
    if not p or "offset" not in p:
        return None
    return GapSize(TARGET_OBSERVABLE, f"{reference} − {minus}", float(p["offset"]),
                   (float(p["offset_ci"][0]), float(p["offset_ci"][1])), OBSERVABLES[TARGET_OBSERVABLE],
                   float(p["offset_z"]))


def _largest_held_out(budget: pd.DataFrame) -> GapSize | None:
    """The held-out cell (not the calibrated angle) whose gap is largest in SE units."""
    if budget is None or budget.empty:
        return None
    b = budget[(budget["observable"] != TARGET_OBSERVABLE) & (budget["total_se"] > 0)]
    if b.empty:
        return None
    r = b.loc[(b["total"] / b["total_se"]).abs().idxmax()]
    return GapSize(str(r["observable"]), "physical − simulation", float(r["total"]),
                   (float(r["total_ci_low"]), float(r["total_ci_high"])), OBSERVABLES.get(r["observable"], ""),
                   float(r["total"] / r["total_se"]), str(r["condition"]))


def _shrinkage(att: dict | None) -> Shrinkage | None:
    s = (att or {}).get("shrinkage")
    if not isinstance(s, dict) or "structural_shrinkage" not in s:
        return None
    ci = [float(x) for x in (s.get("structural_shrinkage_ci") or [math.nan, math.nan])]
    return Shrinkage(str(s["effect"]), float(s["structural_shrinkage"]), (ci[0], ci[1]),
                     float(s.get("rms_before_se_units", math.nan)), float(s.get("rms_after_se_units", math.nan)),
                     bool(s.get("confirmed", False)), int(s.get("simulations", 0)),
                     "angle gap" if att.get("held_by_bounds") else "held-out structural gap")


def _cause(location: str, att: dict | None) -> tuple[str | None, str]:
    """The named effect (or None) and the line that says it."""
    if location == "surrogate→simulation" and not att:
        return None, ("none of the candidates: a missing physical effect would move the surface's own runs and "
                      "the verification runs alike, and these two disagree with each other")
    if location == "none" and (not att or att.get("kind") == "none_significant"):
        return None, "none needed: no gap beyond the noise"
    if not att:
        return None, "not attributed: the candidate effects were not tested (no --budget or --signatures)"
    kind = att.get("kind")
    if kind == "identified":
        e = att["effect"]
        shr = att.get("shrinkage") if isinstance(att.get("shrinkage"), dict) else {}
        how = ("confirmed by re-verification" if shr.get("confirmed") else
               "predicted, not confirmed by its re-verification" if "structural_shrinkage" in shr else
               "predicted, not re-verified")
        return e, f"{e} ({how})"
    if kind == "not_identifiable":
        cands = att.get("candidates") or []
        return None, (f"not identifiable between {' and '.join(cands)}: also measure {att.get('measure')}"
                      if cands else att.get("verdict", "not identifiable"))
    if kind == "unexplained":
        best = (att.get("ranking") or [None])[0]
        tail = "refuted by re-verification" if att.get("refuted_by") else "none explains half of it"
        return None, f"none of the candidates ({tail}; best: {best})"
    if kind == "none_significant":
        return None, "none needed: no significant structural gap"
    return None, str(att.get("verdict", "not attributed"))


def _next_step(location: str, gap: GapSize | None, att: dict | None, shr: Shrinkage | None, facts: dict,
               minimum_budget: int | None) -> str | None:
    """The one run or measurement that would settle an open answer (None: settled)."""
    kind = (att or {}).get("kind")
    if location == "surrogate→simulation" and not att:
        return ("re-run the surface's centre point with the verification's set-up (its particles and seeds): "
                "on the surface, the verification set-up differs from the CCD's; off it by the same "
                f"{abs(gap.value) if gap else float('nan'):.2f}°, the surface needs refitting")
    if location == "calibration" and not att:
        return ("re-optimise on the surface, or widen the factor ranges where the chosen points sit at a "
                "bound: the surface does not reach the targets")
    if not att:
        if location == "none":
            return None
        need = f" ≥ {minimum_budget}" if minimum_budget else ""
        return f"attribute the gap: diagnose --budget{need} (signatures, verification and one re-verification)"
    if kind == "insufficient":
        return f"raise --budget{f' to ≥ {minimum_budget}' if minimum_budget else ''}: {att.get('verdict')}"
    if kind == "none_significant":
        return _bigger_plan(att.get("detectable"))
    if kind == "not_identifiable" and not (shr and shr.confirmed):
        return f"measure {att.get('measure')} on the physical heaps to tell {' from '.join(att.get('candidates') or [])}"
    if shr is None:
        return ("re-verify the named effect: raise --budget by one re-verification "
                "(verification runs per condition × conditions × 2)")
    if shr.confirmed and kind == "identified":
        return None
    if kind == "unexplained" and math.isfinite(shr.ci[1]) and shr.ci[1] < 0.5:
        tried = {r.get("effect") for r in att.get("reverified") or []} | {(att.get("shrinkage") or {}).get("effect")}
        untried = [e for e in att.get("ranking") or [] if e not in tried]
        if untried:  # a ranked candidate never re-verified comes before a new one
            rank = list(att["ranking"]).index(untried[0]) + 1
            return (f"re-verify {untried[0]} (ranked {rank}, never re-verified) before adding a candidate: "
                    f"diagnose --effects {untried[0]} with this run's --signatures and --verification, and "
                    "one re-verification's --budget")
        return ("add a candidate the solver can switch (e.g. the stem model) to the effect catalogue and "
                "diagnose again: every candidate tested falls short")
    ns = ((att.get("shrinkage") or {}).get("noise_split")) or {}
    if ns:
        if ns["se_cut_double_sims"] >= ns["se_cut_double_heaps"]:
            return (f"{2 * ns['sims_per_condition']} re-verification runs per condition (diagnose "
                    f"--verify-replicates {2 * ns['sims_per_condition']}): they carry "
                    f"{100 * ns['sim_share']:.0f} % of the noise of the held-out gaps")
        return (f"{2 * ns['heaps_per_condition']} physical heaps per condition: they carry "
                f"{100 * (1 - ns['sim_share']):.0f} % of the noise of the held-out gaps")
    return "more re-verification runs per condition (diagnose --verify-replicates)"


def _bigger_plan(det: dict | None) -> str | None:
    """Beside "no gap": the plan that sees effects of half the size or less (median over the candidates),
    the cheapest such; else the largest the report priced."""
    if not det or len(det.get("plans", [])) < 2:
        return None
    plans = det["plans"]
    now = plans[0]["effects"]

    def ratio(pl):
        r = []
        for e, d in pl["effects"].items():
            for side in ("positive", "negative"):
                a, b = now.get(e, {}).get(side), d.get(side)
                if a and b:
                    r.append(abs(b) / abs(a))
        return float(np.median(r)) if r else math.inf

    ok = [pl for pl in plans[1:] if ratio(pl) <= 0.5]
    pick = ok[0] if ok else min(plans[1:], key=ratio)
    steps = f" and {pick['steps']:g}× the factor-step runs" if pick.get("steps", 1) != 1 else ""
    return (f"{pick['heaps']} physical heaps and {pick['sims']} simulations per condition{steps}: the test then "
            f"detects effects {ratio(pick):.2f}× the size it detects now (median over the candidates)")


# ============================================================================================== formatting
def _signed(v: float, digits: int) -> str:
    """``v`` with its sign, a true minus sign for negatives."""
    return f"{v:+.{digits}f}".replace("-", "−")


def _num(v: float, unit: str) -> str:
    if unit == "deg":
        return _signed(v, 2) + "°"
    if unit == "m":
        return _signed(1000 * v, 1) + " mm"
    return f"{v:+.3g}".replace("-", "−") + (f" {unit}" if unit else "")


def _pct(v: float) -> str:
    return "n/a" if not math.isfinite(v) else f"{100 * v:.0f} %".replace("-", "−")


def _p(p: float) -> str:
    return "< 0.001" if p < 0.001 else f"{p:.3f}" if p < ALPHA else f"{p:.2f}"
