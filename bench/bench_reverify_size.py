"""How many runs per condition a re-verification needs: the chance that step 3 confirms the true effect.

No LIGGGHTS: a synthetic re-verification of ``--cells`` held-out cells (condition × observable). Each cell
has a true structural gap (RMS ``--gap`` SE over the cells, in the SE of a 2-run verification); the
physical mean carries its heaps' noise (SD 1, ``--heaps`` heaps), shared by before and after as in
``reverify._compare``; the before and after simulation means each carry their own runs' noise (SD
``--sim-sd``, m runs). The true effect is re-verified exactly (after = noise only). Per m the draws give the
median structural shrinkage (``shrinkage.shrinkage_stats``, noise floor removed) and how often it is
confirmed as ``settle_by_reverification`` decides (≥ 50 % with the CI's lower bound > 0). ``--tails``: one
run in ten three times as far out (a response near jamming), which the pooled SD does not describe.

    python3 bench/bench_reverify_size.py [--draws 300] [--cells 24] [--runs 2,4,8] [--gap 1.5,2.5]

Session 25 (300 draws, ≈ 40 s): Gaussian noise, confirmed in 0.90 / 0.98 / 1.00 of draws at 2 / 4 / 8
runs for a gap of 1.5 SE (1.00 at 2.5 SE); with tails 0.58 / 0.84 / 0.98 (0.94 / 1.00 / 1.00).
"""

import argparse

import numpy as np

from cotton_calib.shrinkage import _confirmed, shrinkage_stats


def draw(rng, m: int, gap: float, cells: int, heaps: int, sim_sd: float, tails: bool) -> dict:
    """One synthetic re-verification of the true effect at m runs per condition."""
    unit = np.sqrt(1.0 / heaps + sim_sd ** 2 / 2)  # the 2-run verification's SE: the gap's unit
    g = rng.normal(0, 1, cells)
    g *= gap * unit * np.sqrt(cells) / np.linalg.norm(g)
    phys = rng.normal(0, 1 / np.sqrt(heaps), cells)

    def sim_mean():
        x = rng.normal(0, sim_sd, (cells, m))
        if tails:
            x[rng.random((cells, m)) < 0.1] *= 3
        return x.mean(axis=1)

    before, after = g + phys - sim_mean(), phys - sim_mean()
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
    args = ap.parse_args(argv)
    rng = np.random.default_rng(args.seed)
    print(f"{'noise':<9} {'gap SE':>6} {'runs':>4} {'median shrinkage':>16} {'IQR':>12} {'P(confirmed)':>12}")
    for tails in (False, True):
        for gap in (float(x) for x in args.gap.split(",")):
            for m in (int(x) for x in args.runs.split(",")):
                res = [draw(rng, m, gap, args.cells, args.heaps, args.sim_sd, tails) for _ in range(args.draws)]
                s = np.array([r["structural_shrinkage"] for r in res], float)
                conf = np.mean([_confirmed(r, 0.5) for r in res])
                q1, q3 = np.nanpercentile(s, [25, 75])
                print(f"{'tails' if tails else 'gaussian':<9} {gap:>6.1f} {m:>4d} {np.nanmedian(s):>16.2f} "
                      f"{q1:>5.2f}…{q3:<5.2f} {conf:>12.2f}")


if __name__ == "__main__":
    main()
