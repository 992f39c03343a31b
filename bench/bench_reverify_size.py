"""How many runs per condition a re-verification needs: the chance that step 3 confirms the true effect.

No LIGGGHTS: a synthetic re-verification of ``--cells`` held-out cells (condition × observable). Each cell
has a true structural gap (RMS ``--gap`` SE over the cells, in the SE of a 2-run verification); the
physical mean carries its heaps' noise (SD 1, ``--heaps`` heaps), shared by before and after as in
``reverify._compare``; the before and after simulation means each carry their own runs' noise (SD
``--sim-sd``, m runs). The true effect is re-verified exactly (after = noise only). Per m the draws give the
median structural shrinkage (``shrinkage.shrinkage_stats``, noise floor removed) and how often it is
confirmed as ``settle_by_reverification`` decides (≥ 50 % with the CI's lower bound > 0). ``--tails``: one
run in ten three times as far out (a response near jamming), which the pooled SD does not describe.

``--correlated``: the cells are conditions × the 9 held-out observables, and a run's (and a heap's) errors on
them are correlated as the signature table's replicate runs are (its within-point residuals; 9 observables
carry ≈ 4.5 independent ones). ``--removed``: the share of the structural gap the re-verified effect truly
removes (1: the true effect; 0: a wrong one). Besides P(confirmed) the table gives P(refuted), the CI's
upper bound below 50 %, and how often the 95 % bootstrap CI over the cells covers the true share.

    python3 bench/bench_reverify_size.py [--draws 300] [--cells 24] [--runs 2,4,8] [--gap 1.5,2.5]
    python3 bench/bench_reverify_size.py --correlated --removed 1,0.5,0 --runs 2,4

300 draws, ≈ 40 s (docs/benchmark-log.md): Gaussian noise, confirmed in 0.90 / 0.98 / 1.00 of draws at 2 / 4 / 8
runs for a gap of 1.5 SE (1.00 at 2.5 SE); with tails 0.58 / 0.84 / 0.98 (0.94 / 1.00 / 1.00).
"""

import argparse
from pathlib import Path

import numpy as np
import pandas as pd

from cotton_calib.diagnosis.observations import OBSERVABLES, TARGET_OBSERVABLE
from cotton_calib.diagnosis.shrinkage import _confirmed, shrinkage_stats


HELD_OUT = [o for o in OBSERVABLES if o != TARGET_OBSERVABLE]
SIGNATURES = Path(__file__).parent / "data" / "quick200_e4_signature_runs.csv"


def replicate_correlation(path: Path = SIGNATURES) -> np.ndarray:
    """The held-out observables' correlation between replicate runs at one point (the signature table's
    within-point residuals)."""
    d = pd.read_csv(path)
    keys = ["effect", "magnitude"] + [c for c in d.columns if c.endswith("_coded")]
    g = d.groupby(keys, dropna=False)
    resid = (d[HELD_OUT] - g[HELD_OUT].transform("mean"))[g[HELD_OUT[0]].transform("size") > 1]
    return np.corrcoef(resid.to_numpy(float).T)


def draw(rng, m: int, gap: float, cells: int, heaps: int, sim_sd: float, tails: bool,
         chol: np.ndarray | None = None, removed: float = 1.0) -> dict:
    """One synthetic re-verification at m runs per condition of an effect that removes ``removed`` of the
    structural gap; ``chol``: the Cholesky factor of the observables' error correlation (None: independent)."""
    unit = np.sqrt(1.0 / heaps + sim_sd ** 2 / 2)  # the 2-run verification's SE: the gap's unit
    g = rng.normal(0, 1, cells)
    g *= gap * unit * np.sqrt(cells) / np.linalg.norm(g)

    def errors(k):  # k errors per cell, correlated within a condition as one run's observables are
        z = rng.normal(0, 1, (cells, k))
        if chol is not None:
            p = len(chol)
            z = np.einsum("ij,cjk->cik", chol, z.reshape(cells // p, p, k)).reshape(cells, k)
        return z

    phys = errors(heaps).mean(axis=1)

    def sim_mean():
        x = sim_sd * errors(m)
        if tails:
            x[rng.random((cells, m)) < 0.1] *= 3
        return x.mean(axis=1)

    before, after = g + phys - sim_mean(), (1 - removed) * g + phys - sim_mean()
    se = np.full(cells, np.sqrt(1.0 / heaps + sim_sd ** 2 / m))
    return shrinkage_stats(before, after, se, n_boot=300, seed=int(rng.integers(2 ** 31)))


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--draws", type=int, default=300)
    ap.add_argument("--cells", type=int, default=24, help="held-out cells (3 conditions × 8 observables)")
    ap.add_argument("--heaps", type=int, default=4, help="physical heaps per condition")
    ap.add_argument("--sim-sd", type=float, default=1.0, help="a run's SD relative to a physical heap's")
    ap.add_argument("--runs", default="2,4,8", help="runs per condition to compare")
    ap.add_argument("--gap", default="1.5,2.5", help="structural RMS gaps before, in SE units")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--correlated", action="store_true",
                    help="errors correlated between observables as the signature table's replicates are")
    ap.add_argument("--removed", default="1", help="shares of the structural gap the effect truly removes")
    args = ap.parse_args(argv)
    rng = np.random.default_rng(args.seed)
    chol = None
    if args.correlated:
        corr = replicate_correlation()
        chol = np.linalg.cholesky(corr)
        ev = np.linalg.eigvalsh(corr)
        args.cells = len(HELD_OUT) * max(1, round(args.cells / len(HELD_OUT)))
        print(f"correlated errors: {len(HELD_OUT)} observables carry {ev.sum() ** 2 / (ev ** 2).sum():.1f} "
              f"independent ones; {args.cells} cells")
    print(f"{'noise':<9} {'removed':>7} {'gap SE':>6} {'runs':>4} {'median shrinkage':>16} {'IQR':>12} "
          f"{'P(confirmed)':>12} {'P(refuted)':>10} {'CI covers':>9}")
    for tails in (False, True):
        for removed in (float(x) for x in args.removed.split(",")):
            for gap in (float(x) for x in args.gap.split(",")):
                for m in (int(x) for x in args.runs.split(",")):
                    res = [draw(rng, m, gap, args.cells, args.heaps, args.sim_sd, tails, chol, removed)
                           for _ in range(args.draws)]
                    s = np.array([r["structural_shrinkage"] for r in res], float)
                    ci = np.array([r["structural_shrinkage_ci"] for r in res], float)
                    conf = np.mean([_confirmed(r, 0.5) for r in res])
                    refuted = np.mean(ci[:, 1] < 0.5)
                    covers = np.mean((ci[:, 0] <= removed + 1e-9) & (ci[:, 1] >= removed - 1e-9))
                    q1, q3 = np.nanpercentile(s, [25, 75])
                    print(f"{'tails' if tails else 'gaussian':<9} {removed:>7.2f} {gap:>6.1f} {m:>4d} "
                          f"{np.nanmedian(s):>16.2f} {q1:>5.2f}…{q3:<5.2f} {conf:>12.2f} {refuted:>10.2f} "
                          f"{covers:>9.2f}")


if __name__ == "__main__":
    main()
