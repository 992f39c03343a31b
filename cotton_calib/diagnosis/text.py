"""The diagnosis conclusion's sentences on steps 2–3 (attribution, what its test could detect, the
verification's size, the re-verifications), from the ``attribution`` dict of
:func:`cotton_calib.diagnosis.campaign.attribute_case` — plain text for ``gap_report.json`` and the CLI."""

from __future__ import annotations


def attribution_sentences(attribution: dict) -> list[str]:
    """Every sentence the conclusion says about the attribution, in reading order."""
    out = (_unreached(attribution.get("unreached_targets")) + _verification_size(attribution.get("verification_size"))
           + _step_rounds(attribution.get("step_rounds")))
    out.append(f"Attribution: {attribution['verdict']}.")
    if attribution.get("kind") == "none_significant":
        out += _within_recalibration(attribution.get("within_recalibration"))
        out += _detectable(attribution.get("detectable"))
    shr = attribution.get("shrinkage")
    if isinstance(shr, dict) and "shrinkage" in shr:
        out.append(_shrinkage(shr))
        out += _inconclusive(shr)
    for r in attribution.get("not_reverified") or ([shr] if isinstance(shr, dict) and shr.get("status") else []):
        out.append(f"Re-verification of {r['effect']}: {r['status']}.")
    others = [r for r in attribution.get("reverified", []) if r["effect"] != (shr or {}).get("effect")]
    if others:
        out.append("Also re-verified: " + "; ".join(
            f"{r['effect']} ({100 * r['structural_shrinkage']:+.0f} % of the structural gap, "
            f"{'confirmed' if r['confirmed'] else 'not confirmed'})" for r in others) + ".")
    for r in [shr, *others] if isinstance(shr, dict) else others:
        out += second_pass_sentences(r)
    return out


def _unreached(short: dict | None) -> list[str]:
    """The conditions whose target the blind calibration could not reach inside the searched region."""
    if not short:
        return []
    per = "; ".join(f"{c} {v['predicted_deg']:.1f}° against {v['target_deg']:.1f}°"
                    + (f", {' and '.join(v['at_bound'])} at the bound" if v.get("at_bound") else "")
                    for c, v in short.items())
    return [f"Blind calibration: the base model cannot reach the target angle inside the searched region at "
            f"{len(short)} condition(s), by {next(iter(short.values())).get('by', 'the local-linear')} "
            f"prediction: {per}. The angle gap there is the "
            "model's reach, which an added effect may supply (or widen the factor ranges)."]


def _verification_size(vs: dict | None) -> list[str]:
    if not vs or vs.get("from") is None:
        return []
    pw = {int(k): v for k, v in vs["power"].items()}
    if vs["sims"] > vs["from"]:
        why = (f"topped up from {vs['from']}: the test's mean power against the candidates at their signature "
               f"steps {pw[vs['from']]:.2f} → {pw[vs['sims']]:.2f}, {pw[vs['most']]:.2f} with {vs['most']}; "
               "decided on the SEs alone, before the gaps were tested; the re-verifications run as many)")
    elif pw:
        why = (f"not topped up: {vs['most']} would raise the test's mean power only "
               f"{pw.get(vs['from'], float('nan')):.2f} → {pw.get(vs['most'], float('nan')):.2f}")
    else:
        why = f"not topped up towards {vs.get('asked', vs['most'])}: no budget left beside step 3's reserve"
    return [f"Verification: {vs['sims']} simulations per condition ({why})."]


def _within_recalibration(observables: list[str] | None) -> list[str]:
    """Beside a "no gap" verdict: the held-out gaps step 1 found are not an unmodelled effect's."""
    if not observables:
        return []
    return [f"The held-out gaps step 1 finds ({', '.join(observables)}) are within what the noise and a "
            "re-calibration of the factors at the same target angle can make: the angle alone does not pin "
            "the calibrated parameters, and a parameter set that meets it can differ from the truth in these "
            "observables. They are no evidence of an unmodelled effect."]


def _step_rounds(sr: dict | None) -> list[str]:
    if not sr or not sr.get("power"):
        return []
    pw = {int(k): v for k, v in sr["power"].items()}
    n, m, most = sr["rounds"], sr["more"], sr["most"]
    if m:
        return [f"Signature factor steps: {m} more round(s) run after the first {n} (the test's mean power "
                f"against the candidates at their signature steps {pw[0]:.2f} → {pw[m]:.2f}, {pw[most]:.2f} "
                f"with {most}: the Jacobian's uncertainty limited it; decided on the SEs alone)."]
    return [f"Signature factor steps: no more rounds ({most} more would raise the test's mean power only "
            f"{pw[0]:.2f} → {pw[most]:.2f})."]


def _detectable(det: dict | None) -> list[str]:
    """Beside a "no gap" verdict: what the test would have found, with these replicates and the most."""
    if not det:
        return []
    from .power import describe
    from .effects import CATALOGUE

    units = {e: CATALOGUE[e].unit for e in det["plans"][0]["effects"] if e in CATALOGUE}
    more = (f" (with {describe(det, units, len(det['plans']) - 1).removeprefix('with ')})"
            if len(det["plans"]) > 1 else "")
    return [f"No gap is not no effect: {describe(det, units)}; smaller effects can hide in the noise{more}."]


def _shrinkage(shr: dict) -> str:
    ci = shr.get("structural_shrinkage_ci") or [float("nan")] * 2
    how = (f"; second pass, effect and base model both re-calibrated on their measured angles — "
           f"the first pass removed {100 * shr['first_pass']['structural_shrinkage']:+.0f} %"
           if (shr.get("first_pass") or {}).get("structural_shrinkage") is not None else
           "; effect and base model both stepped by the verification's measured angle miss"
           if shr.get("before") == "base re-calibrated" else "")
    tu = shr.get("topped_up")
    if tu:
        was = (tu.get("before") or {}).get("structural_shrinkage", float("nan"))
        how += (f"; inconclusive at first ({100 * was:+.0f} %), so run once more at the "
                f"same points: {tu['runs_per_condition']} runs per condition")
    return (f"Re-verified with {shr['effect']} added{'' if shr.get('confirmed', True) else ' (not confirmed)'}: "
            f"held-out RMS gap {shr['rms_before_se_units']:.2f} → {shr['rms_after_se_units']:.2f} SE "
            f"({100 * shr['shrinkage']:+.0f} %); structural part above the 1-SE noise floor "
            f"{shr.get('structural_rms_before', float('nan')):.2f} → "
            f"{shr.get('structural_rms_after', float('nan')):.2f} SE "
            f"({100 * shr.get('structural_shrinkage', float('nan')):+.0f} %, CI {100 * ci[0]:.0f}…"
            f"{100 * ci[1]:.0f} %; {shr['simulations']} simulations{how}).")


def _inconclusive(shr: dict, min_explained: float = 0.5) -> list[str]:
    """Beside a re-verification neither confirmed nor refuted (its CI holds both less and more than
    ``min_explained``): which more measurements would narrow it — the re-run simulations or the physical
    heaps, whichever carries more of its gaps' noise (``noise_split``)."""
    from .shrinkage import inconclusive

    ns = shr.get("noise_split") or {}
    if shr.get("confirmed", True) or not inconclusive(shr, min_explained) or not ns:
        return []
    ci = [float(x) for x in shr["structural_shrinkage_ci"]]
    sims, heaps = ns["se_cut_double_sims"], ns["se_cut_double_heaps"]
    more = (f"more re-verification runs per condition narrow it most (diagnose --verify-replicates; "
            f"{2 * ns['sims_per_condition']} would cut the gaps' SE by {100 * sims:.0f} %, "
            f"{2 * ns['heaps_per_condition']} physical heaps by {100 * heaps:.0f} %)" if sims >= heaps else
            f"more physical heaps per condition narrow it most ({2 * ns['heaps_per_condition']} would cut the "
            f"gaps' SE by {100 * heaps:.0f} %, {2 * ns['sims_per_condition']} re-verification runs by "
            f"{100 * sims:.0f} %)")
    return [f"That re-verification is inconclusive: its CI ({100 * ci[0]:.0f}…{100 * ci[1]:.0f} %) holds both "
            f"less and more than {100 * min_explained:.0f} % of the structural gap. "
            f"{100 * ns['sim_share']:.0f} % of the noise in its held-out gaps comes from its simulations "
            f"({ns['sims_per_condition']} per condition), the rest from the physical heaps "
            f"({ns['heaps_per_condition']} per condition); {more}."]


def second_pass_sentences(r: dict) -> list[str]:
    """The conclusion's sentences on a re-verified candidate's second pass: where its magnitude took the
    smallest step (the other conditions' gaps ran against the first pass's response) or kept the first pass's
    (they did not pin it), or why it was not used; and, for either pass, where its magnitude was cross-fitted."""
    out = []
    sp = r.get("second_pass") or {}
    against = r.get("against") or sp.get("against")  # r's own: a second pass that replaced the first
    if against:
        out.append(f"Second pass of {r['effect']}: at {', '.join(against)} the other conditions' gaps ran against "
                   f"the response the first pass measured, so the magnitude there took the smallest step allowed.")
    which = "Second pass" if "first_pass" in r else "Re-verification"
    unpinned = r.get("unpinned") or []
    fitted = r.get("fitted_cells") or {}
    for c, obs in fitted.items():
        if c not in unpinned:
            out.append(f"{which} of {r['effect']}: at {c} the other conditions' gaps do not pin the magnitude, "
                       f"so it was fitted on half of that condition's own held-out observables "
                       f"({', '.join(obs)}), which are left out of its judgement there.")
    if unpinned:
        kept = [c for c in unpinned if c in fitted]
        out.append(f"Second pass of {r['effect']}: at {', '.join(unpinned)} the other conditions' gaps do not pin "
                   f"the magnitude, nor does half of its own held-out observables (less than one χ² unit between the "
                   f"first pass's and the best fit), so it kept the first pass's magnitude there"
                   + (f"; at {', '.join(kept)} that magnitude was fitted on half of the condition's own observables "
                      f"(the first pass was cross-fitted), which are left out of its judgement there." if kept else "."))
    if sp.get("lost_conditions"):
        out.append(f"A second pass of {r['effect']} was run but not used: it has no runs at "
                   f"{', '.join(sp['lost_conditions'])} (no room to step there within the effect's bounds, or "
                   f"none succeeded, also backtracked); judged on the other conditions alone it would not "
                   f"compare with the first pass, which stands.")
    elif sp.get("status"):
        out.append(f"Second pass of {r['effect']}: {sp['status']}.")
    return out
