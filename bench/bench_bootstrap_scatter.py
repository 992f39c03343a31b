"""What drawing each run's bootstrap residual with its own group's scatter (``attribution.resampled_runs``)
changes in the verdicts, against one pooled draw (``own_scatter=False``).

No LIGGGHTS. The signature runs are a kept table of ``bench/data/`` as it is (``--table``); the gaps are
drawn from the synthetic world of ``bench_phase2.py`` (``--world``: a table's fit, by default the same
table's, so the signatures are then the world's own; the 2-run table in the 4-run table's world has them
noisy; 3 conditions, 4 heaps at 1.3× and 2 verification runs at 1× the runs' scatter) with each catalogue effect in turn at its largest magnitude as the truth.
Per draw both bootstraps use the same seed (common random numbers); the attribution and the test are the
same, only the bootstrap differs. Printed per true effect and draw kind: how often the verdict names the
truth, names another effect, says "unexplained", "not identifiable" or "no gap", and the truth's mean
bootstrap P(first) and explained-share CI width.

    python3 bench/bench_bootstrap_scatter.py [--draws 10] [--boot 100] [--table FILE] [--world FILE]

What it measured: docs/benchmark-log.md ("the bootstrap with each effect's own scatter"); the printed tables are kept as
``bench/data/bootstrap_scatter_e4.txt`` (defaults) and ``…_e2_in_e4.txt`` (``--draws 6 --boot 60
--table bench/data/quick200_signature_runs.csv --world bench/data/quick200_e4_signature_runs.csv``).
"""

import argparse
import sys
from pathlib import Path

import numpy as np
import pandas as pd

sys.path.insert(0, str(Path(__file__).parent))
from bench_phase2 import TABLE, World  # noqa: E402

from cotton_calib.diagnosis import attribution as att  # noqa: E402


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--draws", type=int, default=10)
    ap.add_argument("--boot", type=int, default=100)
    ap.add_argument("--table", type=Path, default=TABLE)
    ap.add_argument("--world", type=Path, default=None, help="the table the world is fitted on (default: --table)")
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args()
    runs = pd.read_csv(a.table)
    runs = runs[runs["status"].astype(str) == "ok"] if "status" in runs.columns else runs
    world = World(pd.read_csv(a.world) if a.world else runs)
    sur = att.local_linear_surrogate(runs, world.fac, world.obs)
    out = []
    for t, truth in enumerate(world.effects):
        tally = {k: {"named truth": 0, "named other": 0, "unexplained": 0, "not identifiable": 0, "no gap": 0,
                     "p_first": [], "ci width": []} for k in ("own", "pooled")}
        for d in range(a.draws):
            rng = np.random.default_rng([a.seed, t, d])
            gaps = world.gaps(rng, truth)
            prior = att.Prior(world.scales, world.bounds)
            res = att.attribute(gaps, sur, prior)
            for kind, own in (("own", True), ("pooled", False)):
                boot = att.bootstrap_attribution(gaps, runs, world.fac, world.obs, n_boot=a.boot, seed=d,
                                                 own_scatter=own, prior=prior)
                v = att.verdict(res, boot, sur, world.obs)
                k = v["kind"]
                tt = tally[kind]
                if k == "identified":
                    tt["named truth" if v["effect"] == truth.name else "named other"] += 1
                else:
                    tt[{"unexplained": "unexplained", "not_identifiable": "not identifiable"}.get(k, "no gap")] += 1
                s = v["effects"].get(truth.name, {})
                if "p_first" in s:
                    tt["p_first"].append(s["p_first"])
                    tt["ci width"].append(s["explained_ci"][1] - s["explained_ci"][0])
        for kind, tt in tally.items():
            out.append({"truth": truth.name, "bootstrap": kind,
                        **{k: v / a.draws for k, v in tt.items() if not isinstance(v, list)},
                        "truth p_first": float(np.mean(tt["p_first"])) if tt["p_first"] else np.nan,
                        "truth CI width": float(np.mean(tt["ci width"])) if tt["ci width"] else np.nan})
            print(out[-1], flush=True)
    table = pd.DataFrame(out).set_index(["truth", "bootstrap"])
    print(table.round(2).to_string())
    print(table.groupby(level="bootstrap").mean().round(3).to_string())


if __name__ == "__main__":
    main()
