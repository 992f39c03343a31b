"""What the calibration's CCD runs, pooled into the signature fit (``diagnose --design-runs``), change in
the ranking of cases ``bench_diagnose`` already diagnosed — without simulating.

Per case folder (``synth/physical.csv``, ``synth/truth.json``, ``diagnosis/verify.csv`` and the
diagnosis' ``diagnosis/signature_runs.csv``): the gaps of its verification are attributed with the
signature runs alone and with the design runs pooled (``bench_design_runs.py``'s table); printed: the
Jacobian's SE on the angle per factor, the ranking's first three, the truth's rank and its bootstrap
share of draws ranked first (``p_first``), and the truth's fitted magnitude. The verification's points
were chosen with the runs-alone Jacobian, so this isolates the ranking; a blind re-run
(``bench_diagnose --design-runs``) also re-calibrates with the pooled one.

    python3 bench/bench_design_rank.py --case cases/quick --stems 200 \\
        --design bench/data/quick200_design_runs.csv DIR/cohesion_40000 DIR/aspect_ratio_0.4

What it measured: docs/benchmark-log.md ("the calibration's CCD for the Jacobian").
"""

import argparse
import json
from pathlib import Path

import pandas as pd

from cotton_calib.diagnosis import attribution as att
from cotton_calib.diagnosis.campaign import design_rows, prediction_inputs
from cotton_calib.case import load_case
from cotton_calib.doe.design import coded_columns, search_box
from cotton_calib.diagnosis.effects import CATALOGUE
from cotton_calib.diagnosis.observations import OBSERVABLES, _read_csv, read_physical, read_verification

from _common import with_stems


def rank_case(case, cdir: Path, design: pd.DataFrame, n_boot: int, seed: int) -> list[dict]:
    truth = json.loads((cdir / "synth" / "truth.json").read_text())
    runs = _read_csv(cdir / "diagnosis" / "signature_runs.csv")
    runs = runs[runs["effect"].astype(str) != att.DESIGN_RUN]
    fac = coded_columns(case.factors)
    obs = [o for o in OBSERVABLES if o in runs.columns and runs[o].notna().sum() > len(fac) + 1]
    physical = read_physical(cdir / "synth" / "physical.csv")
    ver = read_verification(cdir / "diagnosis" / "verify.csv", case.factor_names)
    effects = [e for e in CATALOGUE.values() if e.applies(case)]
    out = []
    for label, table in (("signature runs", runs), ("+ design runs", pd.concat([runs, design], ignore_index=True))):
        inp = prediction_inputs(case, physical, ver, table, effects, obs)
        prior = att.Prior(inp["scales"], inp["bounds"], inp["points"], search_box(case))
        sur = att.local_linear_surrogate(table, fac, obs)
        res = att.attribute(inp["gaps"], sur, prior)
        boot = att.bootstrap_attribution(inp["gaps"], table, fac, obs, n_boot=n_boot, seed=seed, prior=prior)
        e = truth["effect"]
        p_first = boot.loc[boot["effect"] == e, "first"].mean() if len(boot) else float("nan")
        rank = res.ranking
        out.append({"case": cdir.name, "fit": label, "truth": e,
                    **{f"J_se {f[:-len('_coded')]}": float(sur.J_se.loc["angle_deg", f]) for f in fac},
                    "first three": ", ".join(rank[:3]), "truth rank": rank.index(e) + 1 if e in rank else None,
                    "p_first": p_first, "k": res.effects[e].k if e in res.effects else None, "true k": truth["magnitude"],
                    "explained": res.effects[e].explained if e in res.effects else None})
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("folders", nargs="+", type=Path, help="case folders of bench_diagnose --out")
    ap.add_argument("--case", default=str(Path(__file__).parents[1] / "cases" / "quick"))
    ap.add_argument("--stems", type=int, default=None)
    ap.add_argument("--design", required=True, help="design_runs.csv (bench_design_runs.py)")
    ap.add_argument("--boot", type=int, default=100)
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args()
    case = load_case(a.case)
    case = with_stems(case, a.stems)
    design = design_rows(case, a.design)
    rows = [r for cdir in a.folders for r in rank_case(case, cdir, design, a.boot, a.seed)]
    pd.set_option("display.width", 200)
    print(pd.DataFrame(rows).to_string(index=False, float_format=lambda v: f"{v:.3g}"))


if __name__ == "__main__":
    main()
