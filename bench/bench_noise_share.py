"""Each signature's share of noise (``PowerCurve.noise_share``) with the slopes' SEs from one pooled residual
variance and from each effect's own scatter (``attribution.group_scatter_se``, what the diagnosis uses).

No LIGGGHTS: the kept signature tables of ``bench/data/`` and a proxy campaign in their units — 3 conditions
(10, 66.16 and 30 % moisture), 4 heaps and 2 verification runs per condition, the heaps' SD 1.3× the base
runs' (the photos' scatter beside the solver's), zero gaps (the share does not depend on them). Printed per
effect: the share of the noisier reported side, as the diagnosis' ``detectable`` reports it.

    python3 bench/bench_noise_share.py [TABLE.csv ...]

Seconds; what it measured: docs/benchmark-log.md ("the heaps' scatter").
"""

import argparse
from pathlib import Path

import numpy as np
import pandas as pd

from cotton_calib.diagnosis import attribution as att
from cotton_calib.diagnosis.power import detectable_magnitudes, sided_signatures
from cotton_calib.diagnosis.effects import CATALOGUE
from cotton_calib.synth.withheld import TEST_OBSERVABLES

DATA = Path(__file__).parent / "data"
MOISTURE = {"moisture 10%": 10.0, "moisture 66.16%": 66.16, "moisture 30%": 30.0}


def proxy_gaps(runs: pd.DataFrame, obs: list[str], heaps: int = 4, sims: int = 2, phys_scale: float = 1.3):
    base = runs[runs["effect"].astype(str) == "base"]
    sd, mean = base[obs].std(), base[obs].mean()
    side = lambda f, n: pd.DataFrame([{"condition": c, "observable": o, "mean": mean[o], "sd": f * sd[o], "n": n}  # noqa: E731
                                      for c in MOISTURE for o in obs])
    return att.gaps_table(side(phys_scale, heaps), side(1.0, sims), **att.replicate_noise(runs, obs))


def shares(runs: pd.DataFrame) -> pd.Series:
    runs = runs[runs["status"].astype(str) == "ok"] if "status" in runs.columns else runs
    fac = [c for c in runs.columns if c.endswith("_coded")]
    obs = [o for o in TEST_OBSERVABLES if o in runs.columns]
    gaps = proxy_gaps(runs, obs)
    effects = [e for e in CATALOGUE.values() if e.name in set(runs["effect"].astype(str))]
    scales = att.scales_for(effects, list(MOISTURE), MOISTURE)
    sur = att.local_linear_surrogate(runs, fac, obs)
    sided, steps = sided_signatures(runs, fac, obs)
    det = detectable_magnitudes(gaps, sur, att.Prior(scales), step_range=steps, sided=sided, plans=[(4, 2)])
    return pd.Series({e: d.get("noise_share") for e, d in det["plans"][0]["effects"].items()})


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("tables", nargs="*", default=[str(DATA / "quick200_signature_runs.csv"),
                                                   str(DATA / "quick200_e4_signature_runs.csv")])
    args = ap.parse_args()
    group = att.group_scatter_se
    # before: every run with the pooled residual variance (one group, no reference runs)
    pooled = lambda X, r, g, **kw: group(X, r, np.full(len(r), "all"), reference="none")  # noqa: E731
    cols = {}
    for t in args.tables:
        runs = pd.read_csv(t)
        name = Path(t).stem.replace("_signature_runs", "")
        att.group_scatter_se = pooled
        try:
            cols[(name, "pooled")] = shares(runs)
        finally:
            att.group_scatter_se = group
        cols[(name, "own scatter")] = shares(runs)
    print(pd.DataFrame(cols).round(2).to_string())


if __name__ == "__main__":
    main()
