"""Step 2's scoring, plain leave-one-condition-out against held-out cells (``attribution.attribute``'s default,
``cells_out``: each cell of the held-out condition scored given the condition's other cells, with k fitted on
the other conditions and those cells), on a synthetic world whose truth is known.

No LIGGGHTS. The world is ``bench_phase2.py``'s (the kept 4-run signature table's fit: J, S, the runs'
scatter and its correlation; 3 conditions at 10/66/30 % moisture, 4 heaps at 1.3× and 2 verification runs
at 1× the runs' scatter), the truth at ``--fraction`` of the catalogue's largest magnitude (``--convex``:
a moisture-scaled truth weaker at the drier conditions than the linear scaling fitted). Per draw the same
gaps are attributed both ways, with the world's signatures (known) and with phase-1 signature runs drawn
from it (fitted; ``--effect-runs 4``: 4 per effect and the CCD pooled, as the LIGGGHTS benchmark's
table). Printed per true effect and setting: how often the truth is ranked first, its median held-out
structural share, how often a *wrong* effect would be named (ranked first with a significant gap and ≥ 50 %
explained; a proxy: no bootstrap CI, no step 3) and how often the truth's re-verification magnitude at the
wettest condition (plain: fitted on the other conditions; held-out cells: cross-fitted, on the others and
half its cells) lies within 25 % of the truth; then the
same with the truth left out of the catalogue (an effect outside it: every named effect is wrong) and
without any effect (null).

    python3 bench/bench_first_pass.py [--draws 40] [--fraction 1.0] [--convex 2] [--effect-runs 4]

What it measured: docs/benchmark-log.md ("cross-fitted folds", "held-out cells for the ranking").
"""

import argparse
import dataclasses
import sys
from pathlib import Path

import numpy as np
import pandas as pd

sys.path.insert(0, str(Path(__file__).parent))
from bench_phase2 import TABLE, World, more  # noqa: E402

from cotton_calib.diagnosis import attribution as att  # noqa: E402


def attribute(world, sur, gaps, cells_out, drop=None):
    """The attribution of ``gaps`` (``drop``: an effect left out of the catalogue): plain
    leave-one-condition-out throughout (``cells_out`` False), or held-out cells with cross-fitted magnitudes."""
    if drop:
        keep = [e for e in sur.S.columns if e != drop]
        sur = dataclasses.replace(sur, S=sur.S[keep], S_se=sur.S_se[keep])
    return att.attribute(gaps, sur, att.Prior(world.scales, world.bounds),
                         att.Scoring(calibrate=False, cross_fit=cells_out, cells_out=cells_out))


def score(res, truth, k_true, wet):
    """(truth first, truth's structural share, a wrong effect named, truth's k at ``wet`` within 25 %)."""
    top = res.ranking[0]
    eff = res.effects
    share = lambda e: eff[e].explained_structural if np.isfinite(eff[e].explained_structural) else eff[e].explained  # noqa: E731
    named = res.structural.p < 0.05 and share(top) >= 0.5
    k_wet = eff[truth].fold_k.get(wet, np.nan) if truth in eff else np.nan
    return (top == truth, share(truth) if truth in eff else np.nan, named and top != truth,
            abs(k_wet / k_true - 1) < 0.25 if truth in eff else np.nan)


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
    settings = [False, True]  # held-out cells (and cross-fitted magnitudes)
    world = World(pd.read_csv(TABLE))
    cases = [(t.name, t, None) for t in world.effects]
    cases += [(f"outside: {t.name}", t, t.name) for t in world.effects] + [("null", None, None)]
    rows = []
    for i, (label, truth, drop) in enumerate(cases):
        acc = {}
        name = truth.name if truth and not drop else ""  # the truth inside the catalogue, else none
        k_true = truth.value(max(truth.magnitudes, key=abs)) * a.fraction if name else np.nan
        wet = max(world.scales[name], key=lambda c: abs(world.scales[name][c])) if name else None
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
                    acc.setdefault((sig, m), []).append(score(res, name, k_true, wet))
        for (sig, m), v in acc.items():
            v = np.array(v, dtype=float)
            rows.append({"case": label, "signatures": sig, "cells": m, "truth_first": v[:, 0].mean(),
                         "truth_share": np.nanmedian(v[:, 1]) if np.isfinite(v[:, 1]).any() else np.nan,
                         "wrong_named": v[:, 2].mean(),
                         "k_wet_near": np.nanmean(v[:, 3]) if np.isfinite(v[:, 3]).any() else np.nan})
        print(pd.DataFrame(rows[-len(acc):]).round(3).to_string(index=False), flush=True)
    table = pd.DataFrame(rows)
    print()
    for sig in ("known", "fitted"):
        t = table[table["signatures"] == sig]
        print(f"{sig} signatures: truth first / wrong named / k at the wettest near, plain / held-out cells")
        print(t.pivot(index="case", columns="cells", values=["truth_first", "wrong_named", "k_wet_near"]).round(2).to_string())
        inside = t[~t["case"].str.startswith(("outside", "null"))]
        print("mean over true effects:", inside.groupby("cells")[["truth_first", "truth_share", "wrong_named", "k_wet_near"]].mean().round(3).to_dict())
        out = t[t["case"].str.startswith(("outside", "null"))]
        print("mean wrong named (outside, null):", out.groupby("cells")["wrong_named"].mean().round(3).to_dict())


if __name__ == "__main__":
    main()
