"""The second re-verification (``shrinkage.second_pass_plan``) on synthetic gaps: does its magnitude refit
mend the magnitude? (Only the magnitude: the synthetic model has no angle miss to re-calibrate on.)

No LIGGGHTS: a synthetic model in SE units (6 held-out observables, SE 1 per cell, conditions at 10/66/30
[/50] % moisture, an effect scaled with moisture, truth k = 1). The response is ``a·h(v)`` with
``h(v) = v(1 + c·v)`` (c = 0: linear; > 0: convex like cohesion). As in ``attribute_case``:

1. the linear signature is one noisy run at v = 1 (slope h(1)·a + N(0, √2)), and the first pass runs each
   condition at the k fitted on the *other* conditions' gaps (LOCO) with that slope;
2. its measured response (after − before, two runs on each side: noise √(1/2 + 1/2)) feeds ``second_pass_plan``,
   and the second pass runs at its k.

Printed per scenario (median over draws): the wettest condition's k in each pass, and the structural share
of the held-out gap removed (``shrinkage_stats``, noise floor removed; confirmed as settle_by_reverification does) for the true effect and for a
wrong candidate (a random other direction, run through the same two passes). A wrong candidate's share must
stay low in both passes: the second pass may not turn a wrong candidate into a confirmed one.

    python3 bench/bench_second_pass.py [--draws 300] [--conditions 3]

300 draws, ≈ 1 min (docs/benchmark-log.md): the first pass's k is biased low even for a linear response (0.56–0.84),
because a one-run signature's noise attenuates the least-squares slope; the second pass lifts it where
the other conditions carry signal (wet gap 4 SE: linear 0.80 → 0.94, convex 0.63 → 0.85 with 3
conditions, 0.75 → 0.93 with 4) and not where they do not (2 SE). True effects confirmed: convex 4 SE
17 → 30 % of draws (3 conditions), 45 → 59 % (4); a wrong candidate was confirmed in no draw, in either pass.
Tried and not adopted: removing the signature noise's expected share from the least-squares denominator
(errors-in-variables correction) in the first pass. Isotropic noise: unbiased k. The test model's noise,
proportional to each observable's signature: k overshoots (2.3 for 2) and lands within ±50 % of the truth
less often than plain least squares (62 against 88 % of draws).
"""

import argparse

import numpy as np
import pandas as pd

from cotton_calib.diagnosis import attribution as att
from cotton_calib.diagnosis import shrinkage as shr

OBS = ["angle_deg", "h1", "h2", "h3", "h4", "h5", "h6"]
FAC = ["f1", "f2", "f3"]


def one_draw(rng, moist, curv, amp, wrong: bool, min_evidence: float = 1.0, wet_only: bool = False):
    s = np.array(moist) / 50.0
    if wet_only:  # the effect acts at the wettest condition only (a tenth as strongly elsewhere)
        s = np.where(s == s.max(), s, 0.1 * s)
    conds = [f"w{m:g}" for m in moist]
    a_true = rng.normal(size=6)
    a_true *= amp / (np.sqrt((a_true ** 2).mean()) * s.max() * (1 + curv * s.max()))
    h = lambda v, c=curv: v * (1 + c * v)  # noqa: E731
    b = np.array([a_true * h(x) for x in s]) + rng.normal(size=(len(s), 6))  # physical − base sim
    a_cand = rng.normal(size=6) * np.sqrt((a_true ** 2).mean()) if wrong else a_true
    sig = a_cand * h(1.0) + rng.normal(scale=np.sqrt(2), size=6)  # linear signature from one run at v = 1
    k1 = {}
    for i, c in enumerate(conds):
        o = [j for j in range(len(s)) if j != i]
        k1[c] = float(np.clip(sum(s[j] * sig @ b[j] for j in o) / sum(s[j] ** 2 * sig @ sig for j in o), 0.05, 20))
    resp = (lambda v: a_cand * h(v)) if wrong else (lambda v: a_true * h(v))  # what a simulation with it does
    J = pd.DataFrame(np.vstack([[1.0, 0.5, 2.0], np.zeros((6, 3))]), index=OBS, columns=FAC)
    S = pd.DataFrame({"x": np.r_[0.0, sig]}, index=OBS)
    sur = att.LocalSurrogate(J=J, S=S, S_se=S * 0, noise=pd.Series(1.0, index=OBS), base=pd.Series(0.0, index=OBS))
    rows, after = [], []
    for i, c in enumerate(conds):
        v = k1[c] * s[i]
        ga = b[i] - resp(v) + rng.normal(scale=1.0, size=6)
        rows += [{"condition": c, "observable": o, "gap_before": b[i, j], "se_before": 1.0, "gap_after": ga[j]}
                 for j, o in enumerate(OBS[1:])]
        after.append({"condition": c, "observable": "angle_deg", "mean": 0.0})
    first = {"effect": "x", "cells": pd.DataFrame(rows), "after": pd.DataFrame(after),
             "plan": {c: {"coded": [0.0] * 3, "value": k1[c] * s[i], "k": k1[c]} for i, c in enumerate(conds)}}
    phys = pd.DataFrame([{"condition": c, "observable": "angle_deg", "mean": 0.0} for c in conds])
    plan = shr.second_pass_plan(sur, first, phys, {"x": dict(zip(conds, s))}, FAC, bounds=(0.0, 20.0),
                                min_evidence=min_evidence)
    k2 = {c: plan.get(c, {}).get("k", k1[c]) for c in conds}
    # a cross-fitted condition's fitting cells are not judged there (reverify._compare's ``fitted``)
    judged = np.array([[o not in plan.get(c, {}).get("fitted_on", []) for o in OBS[1:]] for c in conds])

    def share(ks, keep):
        """Measured as diagnose does (shrinkage_stats): structural share and whether it is confirmed."""
        r = np.array([b[i] - resp(ks[c] * s[i]) + rng.normal(scale=1.0, size=6) for i, c in enumerate(conds)])
        st = shr.shrinkage_stats(b[keep], r[keep], np.ones(int(keep.sum())), n_boot=200, seed=1)
        return st["structural_shrinkage"], float(shr._confirmed(st, 0.5))

    wet = conds[int(np.argmax(s))]
    return (k1[wet], k2[wet], *share(k1, np.ones_like(judged)), *share(k2, judged),
            float(bool(plan.get(wet, {}).get("fitted_on"))))


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--draws", type=int, default=300)
    ap.add_argument("--conditions", type=int, default=3)
    ap.add_argument("--wet-only", action="store_true",
                    help="the effect acts at the wettest condition only (a tenth as strongly at the others)")
    ap.add_argument("--min-evidence", type=float, default=1.0,
                    help="second_pass_plan's pinning rule (0: off, the k the other conditions fit, pinned or not)")
    a = ap.parse_args()
    moist = [10, 66, 30, 50][: a.conditions]
    rng = np.random.default_rng(6)
    print(f"conditions {moist}; median over {a.draws} draws; truth k = 1; share = structural share removed; "
          f"min evidence {a.min_evidence:g} χ²{'; the effect at the wettest only' if a.wet_only else ''}; x-fit: share of draws whose wettest condition is cross-fitted")
    print(f"{'response':>8} {'wet gap':>8} | {'k pass 1':>8} {'k pass 2':>8} | {'true: share 1':>13} "
          f"{'share 2':>8} {'confirmed 1/2':>13} {'x-fit':>5} | {'wrong: share 1':>14} {'share 2':>8} "
          f"{'confirmed 1/2':>13}")
    for curv in (0.0, 0.8):
        for amp in (2.0, 4.0):
            t = np.array([one_draw(rng, moist, curv, amp, False, a.min_evidence, a.wet_only) for _ in range(a.draws)])
            w = np.array([one_draw(rng, moist, curv, amp, True, a.min_evidence, a.wet_only) for _ in range(a.draws)])
            med = lambda x: float(np.nanmedian(x))  # noqa: E731
            print(f"{'convex' if curv else 'linear':>8} {amp:>6.0f}SE | {med(t[:, 0]):8.2f} {med(t[:, 1]):8.2f} | "
                  f"{med(t[:, 2]):13.2f} {med(t[:, 4]):8.2f} {t[:, 3].mean():6.2f}/{t[:, 5].mean():4.2f} "
                  f"{t[:, 6].mean():7.2f} | "
                  f"{med(w[:, 2]):14.2f} {med(w[:, 4]):8.2f} {w[:, 3].mean():6.2f}/{w[:, 5].mean():4.2f}")
    print("confirmed: structural share ≥ 50 % with a bootstrap CI lower bound > 0 (settle_by_reverification)")


if __name__ == "__main__":
    main()
