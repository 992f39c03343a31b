"""Step 2's folds plain (leave-one-condition-out) against cross-fitted (``attribution.attribute(cross_fit=True)``:
each held-out condition's magnitude fitted on the others and half its own cells), on a synthetic world
whose truth is known.

No LIGGGHTS. The world is ``bench_phase2.py``'s (the kept 4-run signature table's fit: J, S, the runs'
scatter and its correlation; 3 conditions at 10/66/30 % moisture, 4 heaps at 1.3× and 2 verification runs
at 1× the runs' scatter), the truth at ``--fraction`` of the catalogue's largest magnitude (``--convex``:
a moisture-scaled truth weaker at the drier conditions than the linear scaling fitted). Per draw the same
gaps are attributed both ways, with the world's signatures (known) and with phase-1 signature runs drawn
from it (fitted; ``--effect-runs 4``: 4 per effect and the CCD pooled, as the LIGGGHTS benchmark's
table). Printed per true effect and setting: how often the truth is ranked first, its median held-out
structural share, how often a *wrong* effect would be named (ranked first with a significant gap and ≥ 50 %
explained; a proxy: no bootstrap CI, no step 3) and how often the truth was cross-fitted somewhere; then the
same with the truth left out of the catalogue (an effect outside it: every named effect is wrong) and
without any effect (null).

    python3 bench/bench_first_pass.py [--draws 40] [--fraction 1.0] [--convex 2] [--effect-runs 4]

Session 27: docs/benchmark-log.md, section "Session 27".
"""

import argparse
import dataclasses
import sys
from pathlib import Path

import numpy as np
import pandas as pd

sys.path.insert(0, str(Path(__file__).parent))
from bench_phase2 import TABLE, World, more  # noqa: E402

from cotton_calib import attribution as att  # noqa: E402


def attribute(world, sur, gaps, cross_fit, drop=None):
    """The attribution of ``gaps`` (``drop``: an effect left out of the catalogue)."""
    if drop:
        keep = [e for e in sur.S.columns if e != drop]
        sur = dataclasses.replace(sur, S=sur.S[keep], S_se=sur.S_se[keep])
    return att.attribute(gaps, sur, world.scales, world.bounds, calibrate=False, cross_fit=cross_fit)


def score(res, truth):
    """(truth first, truth's structural share, a wrong effect named, truth cross-fitted somewhere)."""
    top = res["ranking"][0]
    eff = res["effects"]
    share = lambda e: eff[e]["explained_structural"] if np.isfinite(eff[e]["explained_structural"]) else eff[e]["explained"]  # noqa: E731
    named = res["structural"]["p"] < 0.05 and share(top) >= 0.5
    return (top == truth, share(truth) if truth in eff else np.nan, named and top != truth,
            bool(eff.get(truth, {}).get("fitted_on")))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--draws", type=int, default=40)
    ap.add_argument("--fraction", type=float, default=1.0, help="the truth's magnitude / its largest")
    ap.add_argument("--convex", type=float, default=0.0,
                    help="a moisture-scaled truth acts as scale·(scale/max)^CONVEX (0: linear, as fitted)")
    ap.add_argument("--effect-runs", type=int, default=1,
                    help="signature runs per effect (> 1: also the calibration's CCD pooled, as bench_diagnose "
                         "--effect-replicates 4 --design-runs)")
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args()
    settings = [False, True]
    world = World(pd.read_csv(TABLE))
    cases = [(t.name, t, None) for t in world.effects]
    cases += [(f"outside: {t.name}", t, t.name) for t in world.effects] + [("null", None, None)]
    rows = []
    for i, (label, truth, drop) in enumerate(cases):
        acc = {}
        for d in range(a.draws):
            rng = np.random.default_rng([a.seed, i, d])
            sig_runs = world.phase1(rng)
            if a.effect_runs > 1:  # as the benchmark's signature table: more runs per effect, the CCD pooled
                names = [e.name for e in world.effects]
                sig_runs = more(world, rng, sig_runs, names, (a.effect_runs - 1) * len(names)) + world.ccd(rng)
            runs = pd.DataFrame(sig_runs)
            if truth is None:
                gaps = world.template.copy()
                gaps["gap"] = rng.normal(0.0, gaps["se"].to_numpy(float))
            else:
                gaps = world.gaps(rng, dataclasses.replace(
                    truth, magnitudes=[m * a.fraction for m in truth.magnitudes]), a.convex)
            fitted = att.local_linear_surrogate(runs, world.fac, world.obs)
            for sig, sur in (("known", world.true_surrogate), ("fitted", fitted)):
                for m in settings:
                    res = attribute(world, sur, gaps, m, drop)
                    acc.setdefault((sig, m), []).append(score(res, truth.name if truth and not drop else ""))
        for (sig, m), v in acc.items():
            v = np.array(v, dtype=float)
            rows.append({"case": label, "signatures": sig, "cross_fit": m, "truth_first": v[:, 0].mean(),
                         "truth_share": np.nanmedian(v[:, 1]) if np.isfinite(v[:, 1]).any() else np.nan,
                         "wrong_named": v[:, 2].mean(), "cross_fitted": v[:, 3].mean()})
        print(pd.DataFrame(rows[-len(acc):]).round(3).to_string(index=False), flush=True)
    table = pd.DataFrame(rows)
    print()
    for sig in ("known", "fitted"):
        t = table[table["signatures"] == sig]
        print(f"{sig} signatures: truth first / wrong named, plain / cross-fitted")
        print(t.pivot(index="case", columns="cross_fit", values=["truth_first", "wrong_named"]).round(2).to_string())
        inside = t[~t["case"].str.startswith(("outside", "null"))]
        print("mean over true effects:", inside.groupby("cross_fit")[["truth_first", "truth_share", "wrong_named"]].mean().round(3).to_dict())
        out = t[t["case"].str.startswith(("outside", "null"))]
        print("mean wrong named (outside, null):", out.groupby("cross_fit")["wrong_named"].mean().round(3).to_dict())


if __name__ == "__main__":
    main()
