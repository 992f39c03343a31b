"""Score the diagnosis on a sealed set of withheld-effect draws (made by make_heldout.py).

Only once a method change is final: a held-out set is never used to choose between variants (that is what
the development draws are for). The scorer checks every draw and the sealed truth against the SHA-256 of the
set's MANIFEST.json, refuses a held-out set without ``--final`` and a committed tree (the score names the
commit it scored), runs the shared signature runs and one blind ``diagnose`` per draw on the stand-in world
(``_standin.py``), and opens ``truth.sealed.json`` only after every verdict is written. The score is
appended to ``scores.jsonl`` in the set's folder, so every use of the set is on record.

    python3 bench/score_heldout.py --set bench/heldout --work /tmp/heldout_work --final
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import time
from pathlib import Path

import numpy as np
import pandas as pd

from cotton_calib.diagnosis.campaign import DiagnosisSettings, SimulationBudget, _plan_signatures
from cotton_calib.diagnosis.diagnose import diagnose
from cotton_calib.diagnosis.effects import CATALOGUE

from _scoring import score_case
from _standin import commit, sha256, simulators, world_case, world_effects

#: the blind benchmark's plan (docs/benchmark-log.md, "Where the blind benchmark stands"): shared signatures
#: of 4 base runs, 4 runs per effect, 2 per ± factor step; 2 runs per (re-)verification
BASE_REPLICATES, EFFECT_REPLICATES, STEP_REPLICATES, VERIFY_REPLICATES = 4, 4, 2, 2


def budget(n_conditions: int, reps: int = VERIFY_REPLICATES) -> int:
    """bench_diagnose.py's budget with --shrink-runs and its defaults: the verification, the re-calibrated
    base, 2 contenders, a second pass, a top-up, and a backtracked condition per pass."""
    return (1 + 1 + 2 + 2 + 2) * n_conditions * reps + 2 * reps


def check(set_dir: Path, manifest: dict) -> None:
    bad = [f for f, h in manifest["sha256"].items() if sha256(set_dir / f) != h]
    if bad:
        raise SystemExit(f"{set_dir}: {', '.join(bad)} changed since the set was made (SHA-256 differs)")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--set", required=True, help="the set's folder (MANIFEST.json, draws/, truth.sealed.json)")
    ap.add_argument("--work", required=True, help="where the diagnoses run (resumable)")
    ap.add_argument("--final", action="store_true", help="the method is final: score a held-out set")
    ap.add_argument("--seed", type=int, default=11, help="campaign seed of the shared signature runs")
    args = ap.parse_args()

    set_dir, work = Path(args.set), Path(args.work)
    manifest = json.loads((set_dir / "MANIFEST.json").read_text())
    check(set_dir, manifest)
    code = commit()
    if manifest["role"] == "held-out" and not args.final:
        raise SystemExit(f"{set_dir}: a held-out set; score it with --final once the method is final")
    if manifest["role"] == "held-out" and (code.endswith("-dirty") or code == "unknown"):
        raise SystemExit(f"commit = {code}; allowed: a committed tree (the score names the method it scored)")
    case = world_case()
    sim, _ = simulators(case)
    t0 = time.time()
    log = lambda m: print(f"[{time.time() - t0:6.0f} s] {m}", flush=True)  # noqa: E731
    sig = SimulationBudget(case, work / "signatures", 10_000, seed=args.seed, simulator=sim)
    effects = tuple(CATALOGUE[e] for e in world_effects())  # the set's candidates
    plan = _plan_signatures(case, np.zeros(len(case.factors)), list(effects), 0.8, BASE_REPLICATES,
                            "S", EFFECT_REPLICATES, STEP_REPLICATES)
    runs = sig.run(plan, "signatures")
    runs.to_csv(work / "signature_runs.csv", index=False)
    log(f"signatures: {len(runs)} runs")
    n = len(case.targets)
    atts = {}
    for k, did in enumerate(manifest["ids"]):
        settings = DiagnosisSettings(budget=budget(n), seed=args.seed + 100 * (k + 1) + 7,
                                     reps_verify=VERIFY_REPLICATES, effects=effects)
        res = diagnose(case, work / did, physical=set_dir / "draws" / did / "physical.csv",
                       signatures=work / "signature_runs.csv", settings=settings, simulator=sim)
        atts[did] = res.report.get("attribution") or {}
        log(f"{did}: {res.verdict.cause_text}")
    check(set_dir, manifest)  # nothing changed while it ran
    truth = {t["id"]: t for t in json.loads((set_dir / "truth.sealed.json").read_text())["draws"]}  # only now
    rows = []
    for did, att in atts.items():
        t = truth[did]
        sc = score_case(t, att)
        shr = att.get("shrinkage") if isinstance(att.get("shrinkage"), dict) else {}
        rows.append({"id": did, "truth": t["effect"], "magnitude": t["magnitude"], **sc,
                     "ranked_first": (att.get("ranking") or [None])[0], "p": (att.get("structural_test") or {}).get("p"),
                     "structural_ci": shr.get("structural_shrinkage_ci"), "verdict": att.get("verdict")})
    table = pd.DataFrame(rows)
    pd.set_option("display.width", 220)
    pd.set_option("display.max_colwidth", 60)
    print(table.drop(columns="verdict").to_string(index=False, float_format=lambda v: f"{v:.3g}"))
    score = {"set": str(set_dir), "role": manifest["role"], "scored": dt.datetime.now().isoformat(timespec="minutes"),
             "commit": code, "hits": int(table["hit"].sum()), "goal": int(table["goal"].sum()), "draws": len(table),
             "wrong_effect_named": int(((table["named"].notna()) & (table["named"] != table["truth"])
                                        & table["verdict_kind"].isin(["identified", "not_identifiable"])).sum()),
             "wall_s": round(time.time() - t0), "cases": rows}
    with open(set_dir / "scores.jsonl", "a") as fh:
        fh.write(json.dumps(score, default=float) + "\n")
    print(f"{manifest['role']} score: {score['goal']}/{score['draws']} meet the target "
          f"({score['hits']} hits, {score['wrong_effect_named']} named a wrong effect); appended to "
          f"{set_dir / 'scores.jsonl'}")


if __name__ == "__main__":
    main()
