"""Does the softened Young's modulus move the angle? The case's softened E against a stiffer one, same seeds.

Issue #3 allows a softened modulus for speed only if the angle does not move beyond noise. This runs
``--runs`` centre-point simulations at the case's ``youngs_modulus_scale`` and the same seeds at
``--stiff-scale`` (default 1.0: Table 1's 27 MPa), and prints per seed both angles, the mean paired
difference with its 95 % CI and paired-t p-value, the replicate SD, and the wall-time ratio.

    python3 bench/bench_softening.py --case cases/quick --runs 3 [--workers 2] [--out DIR]
"""

import argparse
import dataclasses
import time
from pathlib import Path

import numpy as np
import pandas as pd
from scipy import stats

from cotton_calib import CASES
from cotton_calib.case import load_case
from cotton_calib.sim.executors import LocalExecutor
from cotton_calib.sim.runner import SimSpec, campaign_seed, run_specs


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--case", default=str(CASES / "tiny"))
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--stiff-scale", type=float, default=1.0)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--seed", type=int, default=29)
    ap.add_argument("--out", default="/tmp/bench_softening")
    a = ap.parse_args()
    case = load_case(a.case)
    soft = case.material.youngs_modulus_scale
    fac = {f.name: f.center for f in case.factors}
    soft_specs, stiff_specs = [], []
    for i in range(a.runs):
        seed = campaign_seed(a.seed, i)
        soft_specs.append(SimSpec(f"soft{i + 1:02d}", fac, seed=seed, run_id="soft", replicate=i + 1))
        stiff_specs.append(SimSpec(f"stiff{i + 1:02d}", fac, seed=seed, run_id="stiff", replicate=i + 1,
                                   overrides={"material": {"youngs_modulus_scale": a.stiff_scale}}))
    t0 = time.perf_counter()
    with LocalExecutor(a.workers) as ex:  # two campaigns: a campaign refuses a seed twice
        df = pd.concat([run_specs(case, sp, Path(a.out) / name, executor=ex, progress=True)
                        for name, sp in (("soft", soft_specs), ("stiff", stiff_specs))]).set_index("sim_id")
    e_soft = case.material.youngs_modulus
    e_stiff = dataclasses.replace(case.material, youngs_modulus_scale=a.stiff_scale).youngs_modulus
    print(f"case {case.name}: E {e_soft / 1e6:.2f} MPa (scale {soft:g}) vs {e_stiff / 1e6:.2f} MPa "
          f"(scale {a.stiff_scale:g}), {a.runs} seeds, wall {time.perf_counter() - t0:.0f} s")
    d, s_ang, h_ang, ws, wh = [], [], [], [], []
    for i in range(a.runs):
        s, h = df.loc[f"soft{i + 1:02d}"], df.loc[f"stiff{i + 1:02d}"]
        ok = s["status"] == "ok" and h["status"] == "ok"
        print(f"  seed {s['seed']}: soft {s['angle_deg']:.2f}°  stiff {h['angle_deg']:.2f}°"
              + ("" if ok else f"  (failed: {s['reason'] or h['reason']})"))
        if ok:
            d.append(h["angle_deg"] - s["angle_deg"])
            s_ang.append(s["angle_deg"])
            h_ang.append(h["angle_deg"])
            ws.append(s["solver_wall_s"])
            wh.append(h["solver_wall_s"])
    if len(d) < 2:
        print("fewer than 2 seeds ran in both: no comparison")
        return
    d = np.array(d)
    se = d.std(ddof=1) / np.sqrt(len(d))
    t = stats.t.ppf(0.975, len(d) - 1)
    p = stats.ttest_rel(h_ang, s_ang).pvalue
    print(f"stiff − soft: {d.mean():+.2f}° (95 % CI {d.mean() - t * se:+.2f} to {d.mean() + t * se:+.2f}°, "
          f"paired t p = {p:.2f}, n = {len(d)})")
    print(f"replicate SD: soft {np.std(s_ang, ddof=1):.2f}°, stiff {np.std(h_ang, ddof=1):.2f}°")
    print(f"wall time stiff / soft: {np.sum(wh) / np.sum(ws):.2f}")


if __name__ == "__main__":
    main()
