"""The paper's 20 CCD points (Table 3) simulated in our case, compared run by run and term by term.

Builds the points from ``cases/liang2022/table3_ccd.csv`` (coded a, b, c → actual values with the paper's
factor ranges, Table 2), runs them with replicates, prints our mean angle next to Table 3's, then fits the quadratic
surface to our replicate rows and prints its coded terms next to Table 4's (coefficient sign, p-value).

    python3 bench/bench_paper_ccd.py [--case cases/quick] [--replicates 2] [--workers 2] [--out DIR]
    python3 bench/bench_paper_ccd.py --from-campaign OUT   # compare a finished `calibrate`/`run` campaign

Long: 20 × replicates runs (about 20–40 min on 2 cores for the quick case). Resumable (same --out).
``--from-campaign`` runs nothing: it reads ``OUT/results.csv`` of a campaign on the case's own CCD (same
coded points as Table 3, matched by coded coordinates; the case's actual ranges may differ slightly from the
paper's, e.g. restitution 0.16–0.44 instead of 0.15–0.45) and prints the same comparison.
"""

import argparse
from pathlib import Path

import numpy as np
import pandas as pd

from cotton_calib import CASES
from cotton_calib.case import load_case
from cotton_calib.sim.executors import LocalExecutor
from cotton_calib.sim.render import MIN_RESTITUTION
from cotton_calib.sim.runner import SimSpec, campaign_seed, run_specs

TERMS = {"a": ("a",), "b": ("b",), "c": ("c",), "ab": ("a", "b"), "ac": ("a", "c"), "bc": ("b", "c"),
         "a2": ("a", "a"), "b2": ("b", "b"), "c2": ("c", "c")}


def paper_levels():
    """The paper's factor ranges (Table 2, coded -1 / +1), in the order restitution, friction, rolling."""
    t2 = pd.read_csv(CASES / "liang2022" / "table2_levels.csv").set_index("level")
    return [(float(t2.loc[-1.0, c]), float(t2.loc[1.0, c])) for c in t2.columns]


def paper_design(case):
    """Table 3's coded points in the paper's actual units (not the case's ranges, which may be adapted)."""
    t3 = pd.read_csv(CASES / "liang2022" / "table3_ccd.csv")
    levels = paper_levels()
    rows = []
    for r in t3.itertuples():
        row = {"run_id": f"R{r.run:02d}", "std_order": r.run, "run_order": r.run,
               "point_type": "center" if (r.a, r.b, r.c) == (0, 0, 0) else
               ("axial" if sorted(map(abs, (r.a, r.b, r.c)))[1] == 0 else "factorial")}
        for f, code, (lo, hi) in zip(case.factors, (r.a, r.b, r.c), levels):
            row[f"{f.name}_coded"] = code
            row[f.name] = 0.5 * (lo + hi) + code * (0.5 * (hi - lo))
            if f.name == "restitution" and row[f.name] <= MIN_RESTITUTION:
                # the paper's axial low e = 0.048 is below LIGGGHTS' limit: run just above it
                print(f"note: run {r.run}: restitution {row[f.name]:.4f} -> {MIN_RESTITUTION + 0.001:g} "
                      f"(LIGGGHTS needs > {MIN_RESTITUTION:g})")
                row[f.name] = MIN_RESTITUTION + 0.001
        rows.append(row)
    return t3, pd.DataFrame(rows)


def paper_specs(case, design, replicates):
    """One SimSpec per paper point × replicate, seeded as ``runner.specs_from_design`` seeds a design. The
    points are not a design of the case (actual values in the paper's ranges, coded values Table 3's, the
    axial restitution moved above LIGGGHTS' limit), so they are run as a list of points, not checked as one."""
    specs = []
    for i, r in enumerate(design.to_dict("records")):
        for rep in range(1, replicates + 1):
            k = i * 128 + (rep - 1)
            specs.append(SimSpec(sim_id=f"{r['run_id']}-{rep}", run_id=r["run_id"], replicate=rep,
                                 factors={n: float(r[n]) for n in case.factor_names},
                                 coded={n: float(r[f"{n}_coded"]) for n in case.factor_names},
                                 seed=campaign_seed(case.design.seed, k, 0),
                                 retry_seed=campaign_seed(case.design.seed, k, 1)))
    return specs


def fit_terms(df, case):
    """Coded quadratic fit with statsmodels: coefficient and p-value per term."""
    import statsmodels.api as sm

    names = case.factor_names
    x = df[[f"{n}_coded" for n in names]].to_numpy(float)
    cols = {"intercept": np.ones(len(df))}
    sym = dict(zip("abc", range(3)))
    for t, fs in TERMS.items():
        cols[t] = np.prod([x[:, sym[f]] for f in fs], axis=0)
    X = pd.DataFrame(cols)
    res = sm.OLS(df["angle_deg"].to_numpy(float), X).fit()
    return res.params, res.pvalues


def campaign_rows(folder: Path, t3: pd.DataFrame, case) -> pd.DataFrame:
    """A finished campaign's results, with run_id renamed to Table 3's R<run> by matching coded points."""
    res = pd.read_csv(folder / "results.csv")
    coded = [f"{n}_coded" for n in case.factor_names]
    key = {tuple(np.round(v, 2)): f"R{r.run:02d}" for r, v in zip(t3.itertuples(), t3[["a", "b", "c"]].to_numpy())
           if (r.a, r.b, r.c) != (0, 0, 0)}
    def name(row):
        k = tuple(np.round(row[coded].to_numpy(float), 2))
        return "centre" if k == (0.0, 0.0, 0.0) else key.get(k, "unmatched")
    res["run_id"] = res.apply(name, axis=1)
    # the centre replicates stand for runs 15-20 in turn (Table 3 lists six centre runs)
    centre = res.index[res.run_id == "centre"]
    res.loc[centre, "run_id"] = [f"R{15 + i % 6}" for i in range(len(centre))]
    return res


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--case", default=str(CASES / "quick"))
    ap.add_argument("--replicates", type=int, default=2)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", default="bench_paper_ccd_out")
    ap.add_argument("--from-campaign", default=None, help="folder of a finished campaign to compare instead")
    a = ap.parse_args()
    case = load_case(a.case)
    t3, design = paper_design(case)
    if a.from_campaign:
        res = campaign_rows(Path(a.from_campaign), t3, case)
        print(f"campaign {a.from_campaign}: the case's own CCD levels, matched to Table 3 by coded point")
    else:
        out = Path(a.out)
        out.mkdir(parents=True, exist_ok=True)
        design.to_csv(out / "design.csv", index=False)
        with LocalExecutor(a.workers) as ex:
            res = run_specs(case, paper_specs(case, design, a.replicates), out, executor=ex, progress=True)
    ok = res[(res.status == "ok") & res.angle_deg.notna()]
    print(f"\n{len(ok)} of {len(res)} simulations ok and measured (case {case.name})")
    print(f"{'run':>4} {'a':>6} {'b':>6} {'c':>6} | {'paper':>6} {'sd':>5} | {'ours':>6} {'sd':>5} {'n':>2}")
    g = ok.groupby("run_id").angle_deg
    for r in t3.itertuples():
        rid = f"R{r.run:02d}"
        m = g.mean().get(rid, np.nan)
        s = g.std().get(rid, np.nan)
        n = int(g.count().get(rid, 0))
        print(f"{r.run:4d} {r.a:6.3f} {r.b:6.3f} {r.c:6.3f} | {r.angle_mean:6.2f} {r.angle_sd:5.2f} | "
              f"{m:6.2f} {s:5.2f} {n:2d}")
    centre = ok[ok.run_id.isin([f"R{i}" for i in range(15, 21)])].angle_deg
    print(f"centre point: paper {t3[t3.run >= 15].angle_mean.mean():.2f}° (sd of runs "
          f"{t3[t3.run >= 15].angle_mean.std():.2f}); ours {centre.mean():.2f}° (sd {centre.std():.2f}, n {len(centre)})")
    if len(ok) >= 12:
        ours, p = fit_terms(ok, case)
        eq3 = pd.read_csv(CASES / "liang2022" / "equation3_coded_model.csv").set_index("term").coefficient
        t4 = pd.read_csv(CASES / "liang2022" / "table4_anova.csv").set_index("source").p_value
        print("\ncoded quadratic terms: Table 4 / Eq. 3 (paper) vs ours (OLS on replicate rows)")
        print(f"{'term':>9} | {'paper':>7} {'p':>8} | {'ours':>7} {'p':>8} | sign")
        for t in ours.index:
            pc = eq3.get(t, np.nan)
            pp = t4.get(t, "")
            same = "same" if np.sign(pc) == np.sign(ours[t]) else "DIFFERENT"
            print(f"{t:>9} | {pc:7.3f} {pp:>8} | {ours[t]:7.3f} {p[t]:8.4f} | {same}")

if __name__ == "__main__":
    main()
