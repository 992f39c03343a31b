"""Step 3 of the diagnosis with simulations: re-verify the candidates and measure how far the gap shrinks.

:class:`Reverification` holds what every re-verification plans from and is compared with (the case, the
budget, the local surrogate, the attribution, the verification and the physical data); :func:`reverify`
runs the whole step for a verdict: the base model stepped by the verification's measured angle miss (the
fair "before"), each contender re-calibrated with its effect and re-run, a second pass for an unconfirmed
best candidate, and the verdict settled by the measurements (:mod:`cotton_calib.diagnosis.shrinkage`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property

import numpy as np
import pandas as pd

from .attribution import Attribution, LocalSurrogate, gaps_table, recalibrated_point, separating_observable
from ..doe.design import point_actual, point_coded, search_box
from .observations import (TARGET_OBSERVABLE, Verification, conditions_moisture, pool_summaries,
                           summarize_replicates)
from .shrinkage import (_confirmed, _shrinkage_ci, angle_miss, contenders, inconclusive, second_pass_plan,
                        settle_by_reverification, shrinkage_stats)


def _compare(physical, before_sims: pd.DataFrame, after_sims: pd.DataFrame, pool: dict | None,
             fitted: dict | None = None, angle: bool = False) -> dict:
    """Held-out gap (the target angle left out) of two sets of simulations against the physical data:
    ``cells`` per condition and observable and :func:`shrinkage_stats` of before → after. ``fitted``: per
    condition the observables its magnitude was fitted on (a cross-fitted condition), not judged there.
    ``angle``: the target angle judged too — where it is the only observable and the base model could not
    reach it, whether the re-calibrated model with the effect now does is the test."""
    before = gaps_table(physical, before_sims, **(pool or {}))
    a = gaps_table(physical, after_sims, **(pool or {}))
    m = before.merge(a, on=["condition", "observable"], suffixes=("_before", "_after"))
    if not angle:
        m = m[m["observable"] != TARGET_OBSERVABLE]
    if fitted:
        used = {(c, o) for c, obs in fitted.items() for o in obs}
        m = m[[k not in used for k in zip(m["condition"], m["observable"])]]
    return {"cells": m, **shrinkage_stats(m["gap_before"].to_numpy(float), m["gap_after"].to_numpy(float),
                                          m["se_before"].to_numpy(float), seed=len(m)),
            "noise_split": noise_split(m)}


def noise_split(cells: pd.DataFrame) -> dict:
    """Where the noise of a re-verification's held-out gaps comes from (``cells``: :func:`_compare`'s, with
    the after side's ``var_p_after``/``var_s_after``): ``sim_share``, the mean share of each cell's gap
    variance that is the re-run simulations' (the rest is the physical heaps'); the runs and heaps per
    condition (medians); and by how much the gaps' SE would fall with twice the runs
    (``se_cut_double_sims``) or twice the heaps (``se_cut_double_heaps``) — which of the two would narrow
    an inconclusive result, and by how much. Empty without cells."""
    if cells.empty or not {"var_p_after", "var_s_after"} <= set(cells.columns):
        return {}
    vp, vs = cells["var_p_after"].to_numpy(float), cells["var_s_after"].to_numpy(float)
    tot = vp + vs
    ok = tot > 0
    if not ok.any():
        return {}
    vp, vs, tot = vp[ok], vs[ok], tot[ok]
    return {"sim_share": float(np.mean(vs / tot)),
            "sims_per_condition": int(cells["n_s_after"].median()),
            "heaps_per_condition": int(cells["n_p_after"].median()),
            "se_cut_double_sims": float(1 - np.mean(np.sqrt((vp + vs / 2) / tot))),
            "se_cut_double_heaps": float(1 - np.mean(np.sqrt((vp / 2 + vs) / tot)))}


def verified_points(case, verification: Verification, conds) -> dict:
    """Each condition's verified point, coded (``{condition: array}``), for the conditions in ``conds``."""
    vp = verification.points.set_index(verification.points["condition"].astype(str))
    return {c: point_coded(case.factors, vp.loc[c]) for c in conds
            if c in vp.index and all(f.name in vp.columns for f in case.factors)}


def _magnitude(effect, value: float, moisture: float | None) -> float:
    """The effect's magnitude (inside its bounds) that puts ``value`` in force at this moisture."""
    unit = effect.value(1.0, moisture)
    return float(np.clip(value / unit if unit else 0.0, *effect.bounds))


def next_candidate(ranking: list[str], tried: list[str]) -> str | None:
    """The best-ranked effect not yet tried (or queued), or None."""
    return next((e for e in ranking if e not in tried), None)


def lost_conditions(first: dict, second: dict) -> list[str]:
    """Conditions the ``first`` re-verification has and the ``second`` does not (no room to step there, or none
    of its runs succeeded)."""
    have = set(second["after"]["condition"]) if "after" in second else set()
    return sorted(set(first["after"]["condition"]) - have)


@dataclass
class Reverification:
    """The shared inputs of step 3's runs. ``sim``: the :class:`~cotton_calib.diagnosis.campaign.SimulationBudget`
    to spend; ``res``: :func:`~cotton_calib.diagnosis.attribution.attribute`'s result (per-effect k, LOCO cells);
    ``scales``: per effect and condition the magnitude's scale; ``reps``: runs per condition and pass;
    ``pool``: the pooled simulation noise of the gap SEs; ``points``: each condition's verified point, coded
    (default: from the verification's points); ``max_cost``: a candidate whose runs would each cost more than
    this many base runs (the simulator's ``cost``; LIGGGHTS: :func:`~cotton_calib.sim.render.run_cost`) is
    not re-verified — the budget counts simulations, not what each costs, and finer spheres can make one
    run cost many base runs."""

    case: object
    sim: object
    sur: LocalSurrogate
    res: Attribution
    verification: Verification
    physical: pd.DataFrame
    conds: list
    scales: dict
    factor_cols: list
    effects: list
    reps: int
    pool: dict | None = None
    points: dict = field(default_factory=dict)
    max_cost: float = 4.0
    spans: dict | None = None  # per effect (lo, hi): the magnitudes its signature runs ran at
    judge_angle: bool = False  # the angle is the only observable and some targets lie beyond the base's reach

    def __post_init__(self):
        if not self.points and self.verification is not None and len(self.verification.points):
            self.points = verified_points(self.case, self.verification, self.conds)

    def loco_plan(self, effect: str, misses: dict | None = None) -> dict:
        """First re-verification of ``effect``: per condition its magnitude fitted without the condition
        (leave-one-condition-out) and the base point stepped back so the target is still met (``misses``:
        also stepped by the verification's measured angle miss, physical − simulated, so a target the
        verification missed is aimed at). ``{condition: {"coded", "value" (in force), "k", "anchor",
        "anchor_value"}}``: where a failed condition backtracks to — the point without the miss step, with the
        value inside the magnitudes the signatures ran at (:meth:`measured_value`), the base stepped back for
        that value. A condition whose magnitude step 2 cross-fitted (``attribute(cross_fit=True)``) carries the
        observables it was fitted on (``fitted_on``), which are not judged there."""
        fit = self.res.effects[effect]
        k, fitted_on = fit.k, fit.fitted_on
        box = search_box(self.case)
        kf = fit.fold_k
        s_angle = float(self.sur.S.loc[TARGET_OBSERVABLE, effect])
        plan = {}
        for c in self.conds:
            if c not in self.points:
                continue
            val = kf.get(c, k) * self.scales[effect].get(c, 1.0)
            val_a = self.measured_value(effect, val, c)
            # the effect moves the angle by S[angle]·val: step the base back so the target is still met
            # (and, with a measured miss, on by it)
            x, x_anchor = (recalibrated_point(self.sur, self.points[c], dt, self.factor_cols, box=box)
                           for dt in ((misses or {}).get(c, 0.0) - s_angle * val, -s_angle * val_a))
            plan[c] = {"coded": x.tolist(), "value": float(val), "k": float(kf.get(c, k)),
                       "anchor": x_anchor.tolist(), "anchor_value": float(val_a),
                       **({"fitted_on": list(fitted_on[c])} if c in fitted_on else {})}
        return plan

    def measured_value(self, effect: str, value: float, condition) -> float:
        """``value`` (in force at ``condition``) with its magnitude brought inside the span of the effect's
        signature magnitudes and 0 (``spans``, :func:`~cotton_calib.diagnosis.power.signature_spans`; without
        it the catalogue's signature magnitudes): a fit beyond them extrapolates the linear signature, and can
        reach where the test cannot run at all — stem–plate friction fitted at its bound, a frictionless plate,
        lets the stems slide off it. Unchanged for an effect not among ``effects`` or a value already inside."""
        e = next((x for x in self.effects if x.name == effect), None)
        if e is None:
            return float(value)
        span = (self.spans or {}).get(effect) or (e.magnitudes and (min(e.magnitudes), max(e.magnitudes)))
        if not span:
            return float(value)
        unit = e.value(1.0, conditions_moisture(self.case, self.physical).get(condition))
        if not unit:
            return float(value)
        return float(np.clip(value / unit, min(0.0, span[0]), max(0.0, span[1])) * unit)

    @cached_property
    def _base_cost(self) -> float:
        """The simulator's cost of a base run at the factors' centre (for LIGGGHTS ≈ 1 s to work out: once per
        diagnosis, not once per candidate)."""
        return self.sim.simulator.cost(self.case, {f.name: f.center for f in self.case.factors})

    def cost_ratio(self, effect, plan: dict) -> float:
        """The largest cost of one of the plan's runs relative to a base run (taken at the factors' centre:
        the calibrated contact coefficients do not change the timestep or the sphere count)."""
        moist = conditions_moisture(self.case, self.physical)
        x = {f.name: f.center for f in self.case.factors}
        worst = 1.0
        for c, p in plan.items():
            mag = _magnitude(effect, p["value"], moist.get(c))
            changed = effect.apply(self.case, mag, moisture=moist.get(c))
            worst = max(worst, self.sim.simulator.cost(changed, x) / self._base_cost)
        return worst

    def run_effect(self, effect: str, plan: dict | None = None, tag: str = "", misses: dict | None = None,
                   before: pd.DataFrame | None = None, anchor: dict | None = None) -> dict:
        """Re-calibrate with ``effect`` and run the verification again (``plan``: per condition the coded
        point and value; default :meth:`loco_plan` with ``misses``), then compare the gap before → after per
        condition and observable (held-out data: the target angle is left out). ``before``: the
        simulations to compare with (default the verification's; with ``misses``, the base model stepped by
        them).

        A stepped plan can lie where the solver fails (cohesive stems jam in the funnel at high friction,
        rolling friction and cohesion, then leave with it). A condition none of whose runs succeeded is
        re-run once halfway back towards ``anchor`` — per condition a plan entry (``coded``, optionally
        ``value``) nearer the verified point: by default the plan's own ``anchor``, the point without the miss
        step at a value the signatures measured (a fitted magnitude beyond them is halved back towards them);
        for a second pass the first pass's plan, so the magnitude is halved back too — a
        backtracking step, marked ``backtracked`` in the plan."""
        e = {x.name: x for x in self.effects}[effect]
        if plan is None:
            plan = self.loco_plan(effect, misses)
        if anchor is None:
            anchor = {c: {"coded": p["anchor"], "value": p.get("anchor_value", p["value"])}
                      for c, p in plan.items() if "anchor" in p}
        cost = self.cost_ratio(e, plan)
        if cost > self.max_cost:
            return {"effect": effect, "cost_ratio": cost,
                    "status": f"not re-verified: a run would cost ≈ {cost:.1f}× a base run (limit {self.max_cost:g}×, "
                              f"diagnose --max-cost)"}

        def jobs_at(ci, c, x, suffix):
            return self._effect_jobs(e, ci, c, x, plan[c]["value"], suffix)

        jobs = [j for ci, c in enumerate(self.conds) if c in plan for j in jobs_at(ci, c, plan[c]["coded"], tag)]
        rows = self.sim.run(jobs, f"shrinkage_{effect}{tag}")
        ran = set(rows["condition"]) if not rows.empty else set()
        redo = []
        for ci, c in enumerate(self.conds):
            if c not in plan or c in ran or c not in anchor:
                continue
            p, a = plan[c], anchor[c]
            x = (np.asarray(p["coded"], float) + np.asarray(a["coded"], float)) / 2
            val = (p["value"] + a.get("value", p["value"])) / 2
            if np.allclose(x, p["coded"]) and np.isclose(val, p["value"]):
                continue  # nowhere to go back to
            k = p["k"] * val / p["value"] if p["value"] else p["k"]
            plan[c] = {**p, "coded": x.tolist(), "value": float(val), "k": float(k), "backtracked": True}
            redo += jobs_at(ci, c, x, f"{tag}-bt")
        if redo:
            more = self.sim.run(redo, f"shrinkage_{effect}{tag}-backtrack")
            rows = pd.concat([rows, more], ignore_index=True)
        if rows.empty:
            return {"effect": effect, "status": "no shrinkage simulation succeeded"}
        after = summarize_replicates(rows, ("condition",))
        ks = [p["k"] for p in plan.values()]
        out = {"effect": effect, "magnitude": float(np.mean(ks)) if ks else self.res.effects[effect].k,
               "simulations": int(len(rows)), "plan": plan, "after": after, "tag": tag}
        out.update(self.judge(plan, self.verification.sims if before is None else before, after))
        if before is not None:
            out["before"] = "base re-calibrated"
        return out

    def judge(self, plan: dict, before: pd.DataFrame, after: pd.DataFrame) -> dict:
        """:func:`_compare` of ``before`` → ``after`` without the cells ``plan`` fitted its magnitudes on
        (``fitted_on`` of a cross-fitted condition), which it names in ``fitted_cells``."""
        fitted = {c: p["fitted_on"] for c, p in plan.items() if p.get("fitted_on")}
        return {**({"fitted_cells": fitted} if fitted else {}),
                **_compare(self.physical, before, after, self.pool, fitted, self.judge_angle)}

    def _effect_jobs(self, e, ci: int, c, x, val: float, suffix: str, first: int = 0) -> list[dict]:
        """``self.reps`` runs of effect ``e`` at value ``val`` (in force at condition ``c``, the ``ci``-th)
        and coded point ``x``, numbered from ``first``."""
        from .effects import section_overrides

        moist = conditions_moisture(self.case, self.physical).get(c)
        ov = section_overrides(self.case, e.apply(self.case, _magnitude(e, val, moist), moisture=moist))
        return [{"name": f"X{ci + 1:02d}-{e.name}{suffix}-{r + 1}", "factors": point_actual(self.case.factors, x),
                 "condition": c, "effect": e.name, "magnitude": val, "overrides": ov}
                for r in range(first, first + self.reps)]

    def _base_jobs(self, ci: int, c, x, suffix: str, first: int = 0) -> list[dict]:
        """``self.reps`` runs of the base model at condition ``c`` (the ``ci``-th) and coded point ``x``,
        numbered from ``first``."""
        return [{"name": f"B{ci + 1:02d}-base{suffix}-{r + 1}", "factors": point_actual(self.case.factors, x),
                 "condition": c} for r in range(first, first + self.reps)]

    def top_up(self, r: dict, before_points: dict, before_sims: pd.DataFrame) -> dict | None:
        """An inconclusive re-verification ``r`` run once more at the same size: ``self.reps`` more runs per
        condition of the effect at its plan and of the base model at ``before_points`` (coded, per
        condition: the points its "before" ``before_sims`` ran at), pooled with the first runs
        (:func:`~cotton_calib.diagnosis.observations.pool_summaries`) and judged again. The plan does not change, only
        how precisely it is measured: where the runs' scatter has tails (near jamming) a small re-verification
        can leave a true effect unconfirmed that twice its runs confirm. Returns the
        re-judged re-verification (``topped_up``: the runs per condition now and the judgement before), or
        None when no run succeeded."""
        e = {x.name: x for x in self.effects}[r["effect"]]
        tag = f"{r.get('tag', '')}-more"
        jobs, base = [], []
        for ci, c in enumerate(self.conds):
            if c not in r["plan"] or c not in before_points:
                continue
            p = r["plan"][c]
            jobs += self._effect_jobs(e, ci, c, p["coded"], p["value"], tag, first=self.reps)
            base += self._base_jobs(ci, c, before_points[c], tag, first=self.reps)
        if not jobs:
            return None
        rows = self.sim.run(jobs, f"shrinkage_{e.name}{tag}")
        brows = self.sim.run(base, f"recalibrated_base{tag}")
        if rows.empty or brows.empty:
            return None
        after = pool_summaries(r["after"], summarize_replicates(rows, ("condition",)))
        before = pool_summaries(before_sims, summarize_replicates(brows, ("condition",)))
        was = {k: r.get(k) for k in ("structural_shrinkage", "structural_shrinkage_ci", "simulations")}
        out = {**r, "after": after, "simulations": int(r.get("simulations", 0) + len(rows) + len(brows)),
               **_compare(self.physical, before, after, self.pool, r.get("fitted_cells"), self.judge_angle)}
        out["topped_up"] = {"runs_per_condition": 2 * self.reps, "before": was}
        return out

    def base_pass(self, points: dict, sims: pd.DataFrame, tag: str = "pass2"
                  ) -> tuple[pd.DataFrame, int, dict] | None:
        """The base model re-calibrated on its measured angle miss (one Newton step along J from
        ``points``, each condition's coded point whose simulations are ``sims``, kept inside the searched
        region): the fair "before" of a re-verification whose base point is stepped by a measured miss.
        Without it, a better-met target would be credited to whichever effect is re-verified. Returns
        (summary per condition, simulations run, the stepped coded points) or None."""
        box = search_box(self.case)
        misses = angle_miss(self.physical, sims)
        jobs, stepped = [], {}
        for ci, c in enumerate(self.conds):
            if c not in points:
                continue
            stepped[c] = recalibrated_point(self.sur, points[c], misses.get(c, 0.0), self.factor_cols, box=box)
            jobs += self._base_jobs(ci, c, stepped[c], f"-{tag}")
        rows = self.sim.run(jobs, f"recalibrated_base_{tag}")
        return None if rows.empty else (summarize_replicates(rows, ("condition",)), len(rows), stepped)


def reverify(rv: Reverification, v: dict, bounds: dict, measured: list, max_contenders: int = 2,
             second_pass: bool = True, miss_step: bool = True, top_up: bool = True) -> dict:
    """Step 3 for verdict ``v``: re-calibrate with the top effect (also the best candidate of an
    "unexplained" verdict) and re-run the verification, as far as the budget goes; when the prediction does
    not settle the ranking, the close contenders too, and the measurement decides between them. None
    confirmed: a second pass for the best (:func:`_second_pass`) — at once, before the contenders, where the
    first candidate's own first pass :func:`overshot` along the gaps. ``bounds``: per effect its allowed
    values. Returns
    the verdict's update (``reverified``, ``shrinkage``, ``base_pass``, …). With ``top_up`` and budget left,
    a best re-verification still inconclusive at the end is run once more at the same size, effect and its
    "before" alike (:meth:`Reverification.top_up`), and judged on all its runs."""
    sim, n = rv.sim, len(rv.conds)
    out: dict = {}
    cands = contenders(v, max_n=max_contenders)
    # the fair "before" of a re-verification stepped by the measured angle miss: the base model stepped by
    # the same miss (without the step, the verification itself)
    before, misses, base_points = None, None, rv.points
    if miss_step and cands and sim.left >= 2 * n:
        b1 = rv.base_pass(rv.points, rv.verification.sims, "pass1")
        if b1 is not None:
            before, base_points = b1[0], b1[2]
            misses = angle_miss(rv.physical, rv.verification.sims)
            out["base_pass"] = {"simulations": b1[1], "angle_miss": misses,
                                "points_coded": {c: x.tolist() for c, x in base_points.items()}}
    done, queue, passed_twice = [], list(cands), False
    while queue and sim.left >= n:
        r = rv.run_effect(queue.pop(0), misses=misses, before=before)
        done.append(r)
        if "cost_ratio" in r:  # too costly to run: its place goes to the best-ranked effect not yet tried
            nxt = next_candidate(v.get("ranking", []), [x["effect"] for x in done] + queue)
            if nxt:
                queue.append(nxt)
        elif (second_pass and not passed_twice and "structural_shrinkage" in r and overshot(r)
              and sim.left >= 2 * n * rv.reps):
            # the best candidate went past the targets (:func:`overshot`). Where its measured response still
            # runs along the gaps (second_pass_plan not empty) it overshot: right effect, too much of it. Its
            # second pass, re-fitted on that response, goes before the contenders, which could otherwise use
            # up its budget; a response against the gaps everywhere gives no second pass, and the contenders go
            # first. After this second pass there is no later one: a candidate never gets a third pass
            r2 = _second_pass(rv, r, bounds, base_points, before)
            if r2 is not None or "second_pass" in r:
                passed_twice = True
            if r2 is not None:
                done[-1] = r2
    ok = [r for r in done if r.get("effect") and "structural_shrinkage" in r]
    skipped = [{"effect": r["effect"], "status": r["status"]} for r in done if "cost_ratio" in r]
    if skipped:
        out["not_reverified"] = skipped
    if (second_pass and not passed_twice and ok and not any(_confirmed(r, 0.5) for r in ok)
            and sim.left >= 2 * n * rv.reps):
        # none confirmed: one more re-verification of the best, re-calibrated on what the first one measured
        i = int(np.argmax([np.nan_to_num(r["structural_shrinkage"], nan=-np.inf) for r in ok]))
        r2 = _second_pass(rv, ok[i], bounds, base_points, before)
        if r2 is not None:
            ok[i] = r2
    if top_up and ok and not any(_confirmed(r, 0.5) for r in ok) and sim.left >= 2 * n * rv.reps:
        # the best is still inconclusive: its size, not its plan, is what is left to change
        # against the "before" it was judged on: a second pass's own re-calibrated base, else the first pass's
        i = int(np.argmax([np.nan_to_num(r["structural_shrinkage"], nan=-np.inf) for r in ok]))
        if inconclusive(ok[i]):
            pts, sims0 = ((ok[i]["before_points_coded"], ok[i]["before_sims"]) if "before_sims" in ok[i] else
                          (base_points, rv.verification.sims if before is None else before))
            r3 = rv.top_up(ok[i], {c: np.asarray(x, float) for c, x in pts.items()}, sims0)
            if r3 is not None:
                ok[i] = r3
    out.update(settle_by_reverification(
        {**v, **out}, ok, min_explained=0.5,
        measure=lambda a, b: separating_observable(rv.sur, rv.res, a, b, measured)))
    if done and "shrinkage" not in out:
        out["shrinkage"] = done[0]
    return out


def overshot(r: dict) -> bool:
    """A re-verification that went past the targets: its structural shrinkage's CI lies wholly below 0, or,
    not confirmed, most of its held-out cells crossed — the gap after on the other side of 0 from the gap
    before, by more than its SE. The second rule is for a few cells (the angle judged alone, one per
    condition): there a bootstrap CI spans 0 as soon as one condition shrank, though crossing the target in
    most conditions says the effect moved the heaps the right way, too far."""
    _, hi = _shrinkage_ci(r)
    if np.isfinite(hi) and hi < 0:
        return True
    cells = r.get("cells")
    if cells is None or len(cells) == 0 or _confirmed(r, 0.5) or "se_after" not in cells:
        return False
    b, a = cells["gap_before"].to_numpy(float), cells["gap_after"].to_numpy(float)
    crossed = (np.sign(a) == -np.sign(b)) & (b != 0) & (np.abs(a) > cells["se_after"].to_numpy(float))
    return bool(crossed.sum() > len(cells) / 2)


def _second_pass(rv: Reverification, first: dict, bounds: dict, base_points: dict,
                 before: pd.DataFrame | None) -> dict | None:
    """One more re-verification of ``first["effect"]``, re-calibrated on what ``first`` measured (magnitude:
    leave-one-condition-out, :func:`~cotton_calib.diagnosis.shrinkage.second_pass_plan`), judged against the base
    model re-calibrated on its own measured angle (``base_points``: the first pass's base points, ``before``
    their simulations). Returns the second pass, which replaces ``first``, or None — with why in
    ``first["second_pass"]`` where it ran but cannot replace it."""
    plan2 = second_pass_plan(rv.sur, first, rv.physical, rv.scales, rv.factor_cols, bounds[first["effect"]],
                             search_box(rv.case))
    if not plan2:
        return None
    r2 = rv.run_effect(first["effect"], plan=plan2, tag="-pass2", anchor=first["plan"])
    # a second pass that lost a condition of the first (no room to step there, or no run succeeded, even
    # backtracked) would be judged on fewer cells — where the effect is strongest it is also likeliest
    # to fail — so it does not replace the first pass
    lost = lost_conditions(first, r2)
    against = [c for c, p in plan2.items() if p.get("against")]
    if against:  # where the other conditions' gaps ran against the measured response (smallest step)
        r2["against"] = against
    unpinned = [c for c, p in plan2.items() if p.get("unpinned")]
    if unpinned:  # where no gaps pinned the magnitude, not even the condition's own half: the first pass's kept
        r2["unpinned"] = unpinned
    if "cost_ratio" in r2:
        first["second_pass"] = {"used": False, "status": r2["status"]}
    elif lost:
        first["second_pass"] = {"used": False, "lost_conditions": lost, "plan": r2.get("plan"),
                                "simulations": r2.get("simulations", 0), "against": against}
    base2 = (rv.base_pass(base_points, rv.verification.sims if before is None else before, "pass2")
             if "structural_shrinkage" in r2 and not lost else None)
    if base2 is None:
        first.setdefault("second_pass", {"used": False, "status": "no run of the re-calibrated base succeeded"})
        return None
    r2.update(rv.judge(r2["plan"], base2[0], r2["after"]), before="base re-calibrated",
              simulations=r2["simulations"] + base2[1], before_sims=base2[0],
              before_points_coded={c: np.asarray(x, float).tolist() for c, x in base2[2].items()})
    r2["first_pass"] = {k: first.get(k) for k in ("magnitude", "shrinkage", "structural_shrinkage",
                                                  "structural_shrinkage_ci")}
    return r2
