"""Generate a sealed set of withheld-effect draws for the diagnosis (run once per set; see score_heldout.py).

The design is fixed here, before any draw exists: a null draw (no effect), one effect outside the catalogue
(``wall_friction`` at its withheld magnitude, a signature unlike every candidate's) and ``--catalogue``
catalogue effects drawn at random without replacement, each at one of its catalogue magnitudes drawn at
random; the draw ids are shuffled, so a draw's id says nothing of its effect. Each draw is ``synth`` on the
stand-in world of ``_standin.py`` (3 moisture conditions × ``--replicates`` "physical" heaps, fresh seeds).

Written to ``--out``: ``draws/<id>/physical.csv`` (all the diagnosis may read), ``truth.sealed.json`` (the
effects, magnitudes and true points; read only by the scorer, after every verdict is written) and
``MANIFEST.json`` (the design, the seeds, the world's table and the SHA-256 of every file, so that a changed
draw or truth shows). A set already there is never overwritten.

    python3 bench/make_heldout.py --out bench/heldout --seed 20261221
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import shutil
import tempfile
from pathlib import Path

import numpy as np

from cotton_calib.diagnosis.effects import CATALOGUE, WITHHELD_ONLY
from cotton_calib.synth.withheld import synthesize

from _standin import (PHYSICAL_NOISE, WORLD_SEED, WORLD_TABLE, commit, sha256, simulators, world_case,
                      world_effects)


def design(seed: int, n_catalogue: int) -> list[dict]:
    """The draws' effects and magnitudes, from ``seed`` alone."""
    rng = np.random.default_rng([seed, 1])
    names = world_effects()  # the catalogue the world has a response for
    picked = [names[i] for i in rng.choice(len(names), size=n_catalogue, replace=False)]
    draws = [{"effect": "none", "magnitude": 0.0},
             {"effect": "wall_friction", "magnitude": float(WITHHELD_ONLY["wall_friction"].magnitudes[0])}]
    for e in picked:
        mags = CATALOGUE[e].magnitudes
        draws.append({"effect": e, "magnitude": float(mags[int(rng.integers(len(mags)))])})
    order = rng.permutation(len(draws))
    return [{**draws[i], "id": f"h{k + 1:02d}", "seed": int(seed * 10 + k + 1)} for k, i in enumerate(order)]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", required=True)
    ap.add_argument("--seed", type=int, required=True, help="fresh: not a seed the development draws used")
    ap.add_argument("--catalogue", type=int, default=6, help="catalogue effects among the draws")
    ap.add_argument("--replicates", type=int, default=4, help="'physical' heaps per condition")
    ap.add_argument("--role", choices=["held-out", "development"], default="held-out")
    args = ap.parse_args()

    out = Path(args.out)
    if (out / "MANIFEST.json").exists():
        raise SystemExit(f"{out}: a set is already there; a held-out set is generated once")
    case = world_case()
    _, lab = simulators(case)
    draws = design(args.seed, args.catalogue)
    truth, files = [], {}
    for d in draws:
        with tempfile.TemporaryDirectory() as tmp:
            res = synthesize(case, d["effect"], d["magnitude"], Path(tmp) / "synth", replicates=args.replicates,
                             seed=d["seed"], simulator=lab, photos_per_heap=1)
            t = json.loads(Path(res["truth"]).read_text())
            dest = out / "draws" / d["id"]
            dest.mkdir(parents=True)
            shutil.copy(res["physical"], dest / "physical.csv")
        files[f"draws/{d['id']}/physical.csv"] = sha256(dest / "physical.csv")
        truth.append({"id": d["id"], "effect": t["effect"], "magnitude": t["magnitude"],
                      "in_catalogue": t["in_catalogue"], "scaling": t["scaling"], "seed": d["seed"],
                      "points": t["points"]})
        print(f"{d['id']}: written", flush=True)
    (out / "truth.sealed.json").write_text(json.dumps({"schema_version": 1, "draws": truth}, indent=1))
    files["truth.sealed.json"] = sha256(out / "truth.sealed.json")
    manifest = {"schema_version": 1, "role": args.role, "made": dt.date.today().isoformat(), "commit": commit(),
                "seed": args.seed, "catalogue_draws": args.catalogue, "replicates": args.replicates,
                "conditions": [t.condition for t in case.targets], "world_table": str(WORLD_TABLE.name),
                "world_table_sha256": sha256(WORLD_TABLE), "world_seed": WORLD_SEED,
                "physical_noise": PHYSICAL_NOISE, "ids": [d["id"] for d in draws], "sha256": files,
                "rule": "scored only when a method change is final (score_heldout.py --final), never to choose "
                        "between variants; every scoring is appended to scores.jsonl"}
    (out / "MANIFEST.json").write_text(json.dumps(manifest, indent=1))
    print(f"wrote {len(draws)} draws to {out} (truth sealed in truth.sealed.json, hashes in MANIFEST.json)")


if __name__ == "__main__":
    main()
