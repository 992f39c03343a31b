"""The benchmarks' scoring rule of one diagnosed draw against its truth (bench_diagnose.py, score_heldout.py).

A hit: the withheld effect named first (identified, or first of a not-identifiable pair); for the null, "no
significant structural gap"; for an effect outside the catalogue, no catalogue effect blamed. The issue's
target (``goal``): a hit, and for a catalogue effect at least half of the held-out structural gap removed by
its re-verification, at a magnitude of the right sign.
"""

from __future__ import annotations

import numpy as np


def score_case(truth: dict, att: dict) -> dict:
    """``{"verdict_kind", "named", "hit", "fitted_k", "sign_ok", "structural_shrinkage", "goal"}`` of one
    draw: ``truth`` (effect, magnitude, in_catalogue) and the diagnosis' ``attribution``."""
    kind = att.get("kind")
    named = att.get("effect") or (att.get("candidates") or [None])[0]
    if truth["effect"] == "none":
        hit = kind == "none_significant"
    elif not truth["in_catalogue"]:
        hit = kind in ("none_significant", "unexplained")
    else:
        hit = kind in ("identified", "not_identifiable") and named == truth["effect"]
    shr = att.get("shrinkage", {}) if isinstance(att.get("shrinkage"), dict) else {}
    # the re-verified magnitude of the named effect: a hit with the wrong sign (lighter stems for heavier
    # ones) names the right switch but the wrong physics, so it does not meet the target
    k_fit = shr.get("magnitude") if shr.get("effect") == named else None
    catalogue_effect = truth["in_catalogue"] and truth["effect"] != "none"
    sign_ok = (k_fit is not None and np.sign(k_fit) == np.sign(truth["magnitude"])) if catalogue_effect else None
    goal = hit and (not catalogue_effect or ((shr.get("structural_shrinkage") or 0.0) >= 0.5 and bool(sign_ok)))
    return {"verdict_kind": kind, "named": named, "hit": bool(hit), "fitted_k": k_fit, "sign_ok": sign_ok,
            "structural_shrinkage": shr.get("structural_shrinkage"), "goal": bool(goal)}
