"""Is an effect the same at every calibrated point? The diagnosis takes each signature at one base point
(the centre of the chosen points) and adds it at every condition; an effect that interacts with the stem
factors would be mis-predicted where the conditions' points lie. This runs base and effect heaps side by
side at a few coded points along one factor and prints, per observable, the effect at each point with its
SE (the pooled replicate SD of all groups), the common effect and the χ² of their heterogeneity.

Simulations through ``SimulationBudget`` (photo observables, resumable in ``--out``); ``--from`` analyses a
kept table instead (``bench/data/effect_by_point.csv``; its centre-point rows come from the
4-run signature table).

    python3 bench/bench_effect_by_point.py --out /tmp/ebp [--effect plate_rolling_friction --magnitude 0.15]
        [--factor rolling_friction --points=-0.5,0.5 --runs 3 --stems 200 --workers 2]
    python3 bench/bench_effect_by_point.py --from bench/data/effect_by_point.csv

The kept run (plate rolling friction +0.15, stem rolling friction at −0.5/+0.5 coded, 200 stems, seed 21:
3 + 3 runs per point, then 2 more base runs at each and 4 at the centre, ≈ 25 min on 2 cores; the kept
table adds the 4-run signature table's centre runs, seed 11: 4 base and 2 at 0.15): docs/benchmark-log.md
("plate rolling friction at three points").
"""

import argparse
from pathlib import Path

import numpy as np
import pandas as pd
from scipy import stats

from cotton_calib import CASES
from cotton_calib.diagnosis.campaign import SimulationBudget
from cotton_calib.case import load_case
from cotton_calib.doe.design import point_actual
from cotton_calib.diagnosis.effects import get_effect, section_overrides
from cotton_calib.sim.executors import LocalExecutor

from _common import with_stems

OBSERVABLES = (("angle_deg", 1.0, "°"), ("base_diameter_m", 1000.0, "mm"), ("height_m", 1000.0, "mm"),
               ("discharge_time_s", 1.0, "s"))


def jobs(case, effect, magnitude: float, factor: str, points, runs: int) -> list[dict]:
    fi = case.factor_names.index(factor)
    out = []
    for p in points:
        x = np.zeros(len(case.factors))
        x[fi] = p
        for rep in range(runs):
            common = {"factors": point_actual(case.factors, x), "condition": f"{p:+.2f}"}
            out.append({"name": f"p{p:+.2f}-base-{rep + 1}", **common})
            out.append({"name": f"p{p:+.2f}-{effect.name}-{rep + 1}", **common, "effect": effect.name,
                        "magnitude": effect.value(magnitude),
                        "overrides": section_overrides(case, effect.apply(case, magnitude))})
    return out


def by_point(runs: pd.DataFrame, effect: str) -> None:
    r = runs.assign(effect=runs["effect"].fillna("base").astype(str), point=runs["condition"].astype(float))
    r = r[r["effect"].isin(["base", effect])]
    for o, unit, label in OBSERVABLES:
        if o not in r.columns or r[o].isna().all():
            continue
        g = r.groupby(["point", "effect"])[o]
        n, m, v = g.count(), g.mean(), g.var()
        dof = float((n - 1).clip(lower=0).sum())
        pooled = float(((n - 1).clip(lower=0) * v.fillna(0.0)).sum() / dof)
        rows = []
        for p in sorted(r["point"].unique()):
            if (p, "base") not in n or (p, effect) not in n:
                continue
            nb, ne = int(n[(p, "base")]), int(n[(p, effect)])
            rows.append((p, nb, ne, (m[(p, effect)] - m[(p, "base")]) * unit,
                         np.sqrt(pooled * (1 / nb + 1 / ne)) * unit))
        t = pd.DataFrame(rows, columns=["point", "n_base", "n_effect", "effect", "se"])
        w = 1.0 / t["se"] ** 2
        mean = float((w * t["effect"]).sum() / w.sum())
        chi2 = float((w * (t["effect"] - mean) ** 2).sum())
        print(f"\n{o} [{label}]: replicate SD {np.sqrt(pooled) * unit:.3g} on {dof:.0f} df")
        print(t.round(3).to_string(index=False))
        print(f"common effect {mean:.3g} ± {1 / np.sqrt(w.sum()):.2g}; heterogeneity χ² {chi2:.2f} on "
              f"{len(t) - 1} df, p {stats.chi2.sf(chi2, len(t) - 1):.2f}")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--case", default=str(CASES / "quick"))
    ap.add_argument("--stems", type=int, default=200)
    ap.add_argument("--effect", default="plate_rolling_friction")
    ap.add_argument("--magnitude", type=float, default=0.15)
    ap.add_argument("--factor", default="rolling_friction")
    ap.add_argument("--points", default="-0.5,0.5", help="coded values of --factor, comma-separated")
    ap.add_argument("--runs", type=int, default=3, help="base and effect runs per point")
    ap.add_argument("--seed", type=int, default=21)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", default=None)
    ap.add_argument("--from", dest="table", default=None, help="analyse this kept table; no simulation")
    a = ap.parse_args()
    if a.table:
        runs = pd.read_csv(a.table)
    else:
        if not a.out:
            ap.error("--out is needed to run simulations")
        case = load_case(a.case)
        case = with_stems(case, a.stems)
        points = [float(p) for p in a.points.split(",")]
        with LocalExecutor(a.workers) as ex:
            sim = SimulationBudget(case, Path(a.out), 10_000, ex, a.seed, print)
            runs = sim.run(jobs(case, get_effect(a.effect), a.magnitude, a.factor, points, a.runs), "by_point")
        runs.to_csv(Path(a.out) / "by_point.csv", index=False)
    by_point(runs, a.effect)


if __name__ == "__main__":
    main()
