"""Where should the signature budget's phase 2 go? ``attribute_case`` gives the runs left after phase 1 (one
run per effect at its largest magnitude) to replicates of the three best-ranked effects. This compares that
with spreading them over every effect, on a synthetic world whose truth is known.

No LIGGGHTS. The world is the kept 4-run signature table's fit (``bench/data/quick200_e4_signature_runs.csv``:
J, S per effect, the base replicates' pure error per observable with the residuals' correlation); its
"true" signatures are those estimates, so the weakly measured ones are weak here too. Per draw: phase-1
runs as ``diagnose --budget`` plans them (2 base, ± one step per factor, each effect once), drawn from the
world; gaps of a campaign with the truth at the catalogue's largest magnitude (3 conditions at 10/66/30 %
moisture, re-calibrated on the angle as the world's J gives it, SEs of 4 heaps at 1.3× and 2 verification
runs at 1× the runs' scatter); then ``--extra`` more effect runs by each policy, alternating magnitudes as
``_more_replicates`` does (policies: the top 3, every effect, as many factor-step rounds as the runs
buy and the rest to the top 3, or as ``attribute_case`` does: the rounds ``step_rounds`` finds worth it
for the test's power, the rest to the top 3). Printed per true effect: how often it is ranked first after phase 1, after
each policy, with the phase-1 runs' Jacobian or effect signatures replaced by the world's (which part's
noise costs the ranking), and with both known (what no number of signature runs can beat: the campaign's
heaps limit it).

    python3 bench/bench_phase2.py [--draws 20] [--extra 9]

With the calibration's CCD pooled (``diagnose --design-runs``): ``bench/data/phase2_with_ccd.txt``.

What it measured: docs/benchmark-log.md ("where the signature runs should go").
"""

import argparse
import dataclasses
import sys
from pathlib import Path

import numpy as np
import pandas as pd

sys.path.insert(0, str(Path(__file__).parent))
from bench_noise_share import MOISTURE, proxy_gaps  # noqa: E402

from cotton_calib.diagnosis import attribution as att  # noqa: E402
from cotton_calib.diagnosis.campaign import effect_bounds  # noqa: E402
from cotton_calib.doe.design import ccd_coded, coded_names  # noqa: E402
from cotton_calib.diagnosis.power import sided_signatures, step_rounds  # noqa: E402
from cotton_calib.diagnosis.effects import CATALOGUE  # noqa: E402
from cotton_calib.synth.withheld import TEST_OBSERVABLES  # noqa: E402

TABLE = Path(__file__).parent / "data" / "quick200_e4_signature_runs.csv"
STEP = 0.8


class World:
    """The runs and gaps of a world whose J, S and scatter are a signature table's fit."""

    def __init__(self, runs: pd.DataFrame):
        self.fac = [c for c in runs.columns if c.endswith("_coded")]
        self.obs = [o for o in TEST_OBSERVABLES if o in runs.columns]
        sur = att.local_linear_surrogate(runs, self.fac, self.obs)
        self.true_surrogate = sur
        self.J, self.S, self.base = sur.J.loc[self.obs], sur.S.loc[self.obs], sur.base[self.obs]
        sd = att.replicate_noise(runs, self.obs)["sim_noise"][self.obs].to_numpy(float)
        corr = sur.resid_corr.reindex(index=self.obs, columns=self.obs).fillna(0.0).to_numpy(float).copy()
        np.fill_diagonal(corr, 1.0)
        w, v = np.linalg.eigh(corr)  # nearest PSD: the correlations come from few runs
        self.L = (v * np.sqrt(np.clip(w, 1e-9, None))) @ v.T * sd[:, None]
        self.sd = sd
        self.effects = [e for e in CATALOGUE.values() if e.name in self.S.columns]
        self.template = proxy_gaps(runs, self.obs)
        self.scales = att.scales_for(self.effects, list(MOISTURE), MOISTURE)
        self.bounds = effect_bounds(self.effects)

    def run(self, rng, x, effect=None, value=0.0) -> dict:
        y = self.base.to_numpy() + self.J.to_numpy() @ x + (self.S[effect].to_numpy() * value if effect else 0.0)
        y = y + self.L @ rng.standard_normal(len(self.obs))
        return {**dict(zip(self.fac, x)), "effect": effect or "base", "magnitude": value, **dict(zip(self.obs, y))}

    def effect_run(self, rng, e, i: int) -> dict:
        """The ``i``-th run of effect ``e`` (0: its largest magnitude, then cycling as _more_replicates)."""
        order = sorted(range(len(e.magnitudes)), key=lambda j: -abs(e.magnitudes[j]))
        return self.run(rng, np.zeros(len(self.fac)), e.name, e.value(e.magnitudes[order[i % len(order)]]))

    def steps(self, rng, rounds: int = 1) -> list[dict]:
        """``rounds`` of factor steps: a − and a + step per factor each."""
        rows = []
        for _ in range(rounds):
            for i in range(len(self.fac)):
                for s in (STEP, -STEP):
                    x = np.zeros(len(self.fac))
                    x[i] = s
                    rows.append(self.run(rng, x))
        return rows

    def ccd(self, rng) -> list[dict]:
        """The calibration's rotatable CCD (20 runs, α 1.682, 6 centre points) in the world, as
        ``diagnose --design-runs`` pools them: base-model runs marked :data:`~cotton_calib.diagnosis.attribution.DESIGN_RUN`
        (the world is linear: their quadratic terms are fitted and come out near 0)."""
        pts = ccd_coded(len(self.fac))[coded_names(len(self.fac))].to_numpy(float)
        return [{**self.run(rng, x), "effect": att.DESIGN_RUN} for x in pts]

    def phase1(self, rng) -> list[dict]:
        rows = [self.run(rng, np.zeros(len(self.fac))) for _ in range(2)] + self.steps(rng)
        return rows + [self.effect_run(rng, e, 0) for e in self.effects]

    def gaps(self, rng, truth, convex: float = 0.0) -> pd.DataFrame:
        """The campaign's gaps with ``truth`` at its largest magnitude (``convex`` > 0: a moisture-scaled
        truth acts as scale·(scale / its largest)^convex, weaker at the drier conditions than the
        attribution's linear scaling says, as LIGGGHTS' cohesion does)."""
        jt = self.J.loc["angle_deg"].to_numpy()
        P = self.J.to_numpy() @ jt / (jt @ jt)
        s = self.S[truth.name].to_numpy()
        R = s - P * s[self.obs.index("angle_deg")]
        g = self.template.copy()
        k = truth.value(max(truth.magnitudes, key=abs))
        sc = self.scales[truth.name]
        top = max(sc.values(), key=abs)
        true = [k * sc[c] * (sc[c] / top) ** convex * R[self.obs.index(o)]
                for c, o in zip(g["condition"], g["observable"])]
        g["gap"] = np.asarray(true) + rng.normal(0.0, g["se"].to_numpy(float))
        return g

    def rank(self, rows, gaps, known: str = "") -> list[str]:
        """The attribution's ranking with the signatures fitted on ``rows`` (None: the world's own, known);
        ``known`` "J" or "S": that part the world's, the rest fitted."""
        sur = self.true_surrogate if rows is None else att.local_linear_surrogate(pd.DataFrame(rows), self.fac, self.obs)
        t = self.true_surrogate
        if known == "J":
            sur = dataclasses.replace(sur, J=t.J, J_se=t.J_se * 0, base=t.base)
        elif known == "S":
            sur = dataclasses.replace(sur, S=t.S, S_se=t.S_se * 0)
        return att.attribute(gaps, sur, att.Prior(self.scales, self.bounds)).ranking


def more(world, rng, rows, names: list[str], count: int) -> list[dict]:
    done = {}
    by = {e.name: e for e in world.effects}
    out = []
    for i in range(count):
        n = names[i % len(names)]
        done[n] = done.get(n, 0) + 1
        out.append(world.effect_run(rng, by[n], done[n]))
    return rows + out


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--draws", type=int, default=20)
    ap.add_argument("--extra", type=int, default=9, help="phase-2 runs")
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args()
    world = World(pd.read_csv(TABLE))
    out = []
    for t, truth in enumerate(world.effects):
        hits = {"phase 1": 0, "top 3": 0, "all": 0, "steps, top 3": 0, "as diagnose": 0,
                "J known": 0, "S known": 0, "known": 0, "phase 1 + CCD": 0, "as diagnose + CCD": 0}
        chosen, chosen_ccd = [], []
        for d in range(a.draws):
            rng = np.random.default_rng([a.seed, t, d])
            rows, gaps = world.phase1(rng), world.gaps(rng, truth)
            ranking = world.rank(rows, gaps)
            hits["phase 1"] += ranking[0] == truth.name
            hits["known"] += world.rank(None, gaps)[0] == truth.name  # the ceiling: signatures without noise
            for part in ("J", "S"):  # which part's noise costs the ranking: the Jacobian's or the effects'
                hits[f"{part} known"] += world.rank(rows, gaps, part)[0] == truth.name
            # common random numbers: both policies draw their extra runs from the same stream
            for policy, names in (("top 3", ranking[:3]), ("all", ranking)):
                r2 = np.random.default_rng([a.seed, t, d, 1])
                hits[policy] += world.rank(more(world, r2, rows, names, a.extra), gaps)[0] == truth.name
            # factor-step rounds first (what the Jacobian's noise costs the ranking), the rest to the top 3
            r2 = np.random.default_rng([a.seed, t, d, 1])
            rounds = a.extra // (2 * len(world.fac))
            rows2 = rows + world.steps(r2, rounds)
            rows2 = more(world, r2, rows2, ranking[:3], a.extra - rounds * 2 * len(world.fac))
            hits["steps, top 3"] += world.rank(rows2, gaps)[0] == truth.name
            # what attribute_case does: step_rounds decides the rounds on the test's power, the rest the top 3
            r2 = np.random.default_rng([a.seed, t, d, 1])
            df = pd.DataFrame(rows)
            sur = att.local_linear_surrogate(df, world.fac, world.obs)
            sided, spans = sided_signatures(df, world.fac, world.obs)
            n = step_rounds(gaps, sur, 1, min(rounds, 3), att.Prior(world.scales, world.bounds), spans,
                            sided=sided)["more"]
            chosen.append(n)
            rows3 = more(world, r2, rows + world.steps(r2, n), ranking[:3], a.extra - n * 2 * len(world.fac))
            hits["as diagnose"] += world.rank(rows3, gaps)[0] == truth.name
            # the calibration's CCD pooled into the fit (free: the calibration ran it), then as attribute_case
            ccd = world.ccd(np.random.default_rng([a.seed, t, d, 2]))
            ranking_ccd = world.rank(rows + ccd, gaps)
            hits["phase 1 + CCD"] += ranking_ccd[0] == truth.name
            r2 = np.random.default_rng([a.seed, t, d, 1])
            df = pd.DataFrame(rows + ccd)
            sur = att.local_linear_surrogate(df, world.fac, world.obs)
            sided, spans = sided_signatures(df, world.fac, world.obs)
            n = step_rounds(gaps, sur, 1, min(rounds, 3), att.Prior(world.scales, world.bounds), spans,
                            sided=sided)["more"]
            chosen_ccd.append(n)
            rows4 = more(world, r2, rows + ccd + world.steps(r2, n), ranking_ccd[:3],
                         a.extra - n * 2 * len(world.fac))
            hits["as diagnose + CCD"] += world.rank(rows4, gaps)[0] == truth.name
        out.append({"truth": truth.name, **{k: v / a.draws for k, v in hits.items()},
                    "rounds chosen": float(np.mean(chosen)), "rounds chosen + CCD": float(np.mean(chosen_ccd))})
        print(out[-1], flush=True)
    table = pd.DataFrame(out).set_index("truth")
    print(table.round(2).to_string())
    print("mean", table.mean().round(3).to_dict())


if __name__ == "__main__":
    main()
