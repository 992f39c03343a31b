"""Blind benchmark of the diagnosis: withheld effects, a null case and an effect outside the catalogue.

For each case: ``synth`` makes a "physical" dataset with the effect switched on (LIGGGHTS runs rendered as
camera-like photos and measured through the photo path; truth kept in truth.json), then ``diagnose``
calibrates the base model (local linear surrogate from the shared signature runs), runs its verification,
attributes the gap, and — when an effect is named — re-calibrates with it and re-runs the verification.
Only afterwards the bench opens truth.json and scores: hit (withheld effect named first; null → "no
significant structural gap"; outside effect → no catalogue effect blamed) and the held-out shrinkage, raw
and structural (the 1-SE noise floor removed; the target is ≥ 50 % of the structural gap).

Everything is resumable (runner re-uses finished runs). Cost: shared signatures (≈ 17 + 10 per extra
effect replicate + 3 × (2·step-replicates − 1) for the ± steps) + per case conditions × (replicates +
verify-replicates × (1 + 1 for the re-calibrated base + contenders re-verified + 2 for a second pass
+ 2 for an inconclusive best run once more))
simulations, and verify-replicates per pass for a condition re-run backtracked. The signature table is
written with its provenance (``signature_runs.json``: case hashes, plan, commit); ``--signatures-from`` takes
one kept from an earlier run instead of running it again, and refuses one made for another case or plan
(``bench/data/`` keeps the quick case's, 200 stems). ``--rescore`` runs nothing: it scores the cases
already diagnosed in ``--out`` again with this code, the truth's power and oracle share optionally with
another signature table (``--oracle-signatures``: one with more runs per effect). The tiny case (5 s per
run) is too noisy to show any effect; the runs in docs/benchmark-log.md (≈ 45 min on 2 cores, ≈ 85 s per run) is

    python3 bench/bench_diagnose.py --case cases/quick --stems 200 --conditions 3 --replicates 2 \
        --workers 2 --shrink-runs --effect-replicates 2 --base-replicates 4 --out /tmp/bench_diag
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import pandas as pd

from cotton_calib import CASES
from cotton_calib.case import load_case
from cotton_calib.diagnosis.attribution import Prior, attribute, local_linear_surrogate
from cotton_calib.diagnosis.campaign import DiagnosisSettings, SimulationBudget, _plan_signatures, prediction_inputs
from cotton_calib.doe.design import coded_columns, search_box
from cotton_calib.diagnosis.power import power_curve, sided_signatures
from cotton_calib.diagnosis.diagnose import diagnose
from cotton_calib.diagnosis.observations import _read_csv, read_physical, read_verification
from cotton_calib.diagnosis.effects import CATALOGUE
from cotton_calib.errors import CottonCalibError
from cotton_calib.sim.executors import LocalExecutor
from cotton_calib.files import write_json_atomic
from cotton_calib.synth.withheld import PHOTOS_PER_HEAP, synthesize

from _common import with_stems
from _scoring import score_case
from _standin import commit as code_commit

#: the signature runs' factor step (coded units)
SIGNATURE_STEP = 0.8
DEFAULT_CASES = "cohesion:40000,none:0,wall_friction:0.3,plate_friction:0.4,outlet_height:0.06"


def _one_case(case, effect, mag, cdir, args, k, ex, out, log):
    """synth (truth withheld) then a blind diagnose of one case."""
    syn = synthesize(case, effect, mag, cdir / "synth", replicates=args.replicates,
                     seed=args.seed + 100 * (k + 1), executor=ex, progress=log,
                     photos_per_heap=args.photos_per_heap)
    # the first pass's re-calibrated base model, then the contenders; the second pass re-runs the effect
    # and the re-calibrated base model: two verifications' worth, and an inconclusive best is run once more
    # at its points (effect and base model): two more; each pass may re-run one condition backtracked where
    # the solver failed
    reverify = ((0 if args.no_miss_step else 1) + args.contenders + (0 if args.no_second_pass else 2) + 2
                if args.shrink_runs else 0)
    vr = max(args.verify_replicates, args.verify_max)
    backtrack = (1 + (0 if args.no_second_pass else 1)) * vr if args.shrink_runs else 0
    # with --verify-max the verification may grow to that many runs per condition, and the re-verifications
    # with it
    budget = (1 + reverify) * args.conditions * vr + backtrack
    settings = DiagnosisSettings(budget=budget, seed=args.seed + 100 * (k + 1) + 7, reps_verify=args.verify_replicates,
                                 second_pass=not args.no_second_pass, miss_step=not args.no_miss_step,
                                 max_cost=args.max_cost, verify_max=args.verify_max, cross_fit=args.cross_fit)
    res = diagnose(case, cdir / "diagnosis", physical=syn["physical"], model=args.model,
                   signatures=out / "signature_runs.csv", design_runs=args.design_runs, settings=settings,
                   executor=ex, progress=log)
    return syn, res


def _diagnosed(cdir: Path) -> tuple[dict, dict]:
    """A case's synth and diagnosis as ``_one_case`` returns them, read from its folder (``--rescore``)."""
    syn = {"physical": cdir / "synth" / "physical.csv", "truth": cdir / "synth" / "truth.json"}
    report = cdir / "diagnosis" / "gap_report.json"
    if not (report.is_file() and Path(syn["truth"]).is_file()):
        raise CottonCalibError(f"{cdir}: not diagnosed yet (no diagnosis/gap_report.json or synth/truth.json)")
    return syn, {"report": json.loads(report.read_text())}


def _oracle(case, syn: dict, cdir: Path, sig_path: Path, truth: dict, att: dict) -> dict:
    """Scored only after the verdict, with the truth: where the prediction ranked the withheld effect, its
    predicted share, and the share of the held-out structural gap its own signature explains at the *true*
    magnitude (oracle). Beside the fitted share it tells a signature of the wrong size (fitted high, oracle
    low) from one of the wrong shape (both low: no ranking could name the effect from it; only a
    re-verification at the conditions can). ``sig_path``: the signature table the oracle uses (the
    diagnosis' own, or one with more runs: ``--oracle-signatures``)."""
    e = truth["effect"]
    eff = att.get("effects") or {}
    if e not in eff or not (cdir / "diagnosis" / "verify.csv").exists():
        return {}
    runs = _read_csv(sig_path)
    obs = att["observables"]
    ver = read_verification(cdir / "diagnosis" / "verify.csv", case.factor_names)
    factor_cols = coded_columns(case.factors)
    physical = read_physical(syn["physical"])
    inp = prediction_inputs(case, physical, ver, runs, [e for e in CATALOGUE.values() if e.applies(case)], obs)
    val = CATALOGUE[e].value(truth["magnitude"])
    sur = local_linear_surrogate(runs, factor_cols, obs)
    res = attribute(inp["gaps"], sur, Prior(inp["scales"], {**inp["bounds"], e: (val, val)}, inp["points"],
                                        search_box(case)))
    rank = att.get("ranking") or []
    # could this campaign's test see the truth at all? (its power at the true magnitude, from the gaps' SEs
    # and the truth's own signature: below ½ a "no gap" verdict is the likely outcome), also debiased for
    # the signature runs' noise, and the share of that noise in the signature (high: the power optimistic)
    sided = sided_signatures(runs, factor_cols, obs)[0]
    prior = Prior(inp["scales"], points=inp["points"], box=search_box(case))
    curves = {tag: power_curve(inp["gaps"], sur, prior, sided=sided, noise=True, debiased=tag == "_debiased")
              for tag in ("", "_debiased")}
    power = {f"truth_power{tag}": float(c.power(e, val)[0]) for tag, c in curves.items()}
    return {"truth_rank": rank.index(e) + 1 if e in rank else None, "truth_explained": eff[e].get("explained"),
            "oracle_explained": res.effects[e].explained_structural,  # nan: no gap above the noise floor
            "oracle_explained_raw": res.effects[e].explained, **power,
            "truth_noise_share": curves[""].share_of_noise(e, np.sign(val) or 1.0)}


def _signature_provenance(case, args) -> dict:
    """What a shared signature table depends on: the case's simulation and measurement, and the plan (its
    replicates, seed, factor step and the catalogue's signature magnitudes)."""
    return {"simulation_hash": case.simulation_hash, "measurement_hash": case.measurement_hash,
            "seed": args.seed, "base_replicates": args.base_replicates,
            "effect_replicates": args.effect_replicates, "step_replicates": args.step_replicates,
            "factor_step": SIGNATURE_STEP, "magnitudes": {e.name: list(e.magnitudes) for e in CATALOGUE.values()}}


def _kept_signatures(path: Path, made: dict) -> tuple[pd.DataFrame, str]:
    """A signature table this bench wrote in an earlier run (``signature_runs.csv`` and its ``.json``) and the
    commit that made it, so that a new machine need not re-run its ≈ 36 simulations; refused when the case or
    the plan differ."""
    side = path.with_suffix(".json")
    if not path.is_file() or not side.is_file():
        raise SystemExit(f"--signatures-from: {path} and {side.name} beside it are both needed")
    kept = json.loads(side.read_text())
    diff = [k for k in made if kept.get(k) != made[k]]
    if diff:
        raise SystemExit(f"--signatures-from: {side}: {', '.join(diff)} differ from this run's "
                         f"({', '.join(f'{k} {kept.get(k)!r} ≠ {made[k]!r}' for k in diff)})")
    return _read_csv(path), kept.get("commit", "unknown")


def _reverified(r: dict) -> str:
    """``effect [first pass →] structural % [✓]`` of one re-verified candidate."""
    fp = (r.get("first_pass") or {}).get("structural_shrinkage")
    step = f"{100 * fp:.0f} → " if fp is not None and np.isfinite(fp) else ""
    return f"{r['effect']} {step}{100 * r['structural_shrinkage']:.0f} %{' ✓' if r.get('confirmed') else ''}"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--case", default=str(CASES / "tiny"))
    ap.add_argument("--out", default="/tmp/bench_diagnose")
    ap.add_argument("--cases", default=DEFAULT_CASES, help="effect:magnitude,… (none:0 = null case)")
    ap.add_argument("--only", default=None,
                    help="run only these effects of --cases (comma list); each keeps the seeds of its place in --cases")
    ap.add_argument("--conditions", type=int, default=2, help="moisture conditions used (extremes first)")
    ap.add_argument("--replicates", type=int, default=2, help="'physical' tests per condition (synth)")
    ap.add_argument("--verify-replicates", type=int, default=2,
                    help="simulations per condition of each (re-)verification")
    ap.add_argument("--verify-max", type=int, default=0,
                    help="top the blind verification up to this many simulations per condition where they buy "
                         "the structural test power (the budget pays for them)")
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--seed", type=int, default=11)
    ap.add_argument("--base-replicates", type=int, default=4)
    ap.add_argument("--effect-replicates", type=int, default=1)
    ap.add_argument("--step-replicates", type=int, default=2,
                    help="runs per ± factor step of the Jacobian (central differences; 1 = one + step)")
    ap.add_argument("--stems", type=int, default=None, help="override the case's stem count (bigger heaps)")
    ap.add_argument("--photos-per-heap", type=int, default=PHOTOS_PER_HEAP,
                    help="synth's side photos per 'physical' heap (the first documented runs used 1)")
    ap.add_argument("--shrink-runs", action="store_true",
                    help="also re-run the verification with the named effect (measured shrinkage)")
    ap.add_argument("--contenders", type=int, default=2,
                    help="with --shrink-runs: budget for re-verifying this many close candidates")
    ap.add_argument("--no-second-pass", action="store_true",
                    help="with --shrink-runs: no second re-verification of an unconfirmed best candidate")
    ap.add_argument("--no-miss-step", action="store_true",
                    help="with --shrink-runs: first re-verification aimed at the target as if the verification met it")
    ap.add_argument("--signatures-from", default=None,
                    help="a signature_runs.csv this bench wrote before (with its .json): its runs are not re-run")
    ap.add_argument("--design-runs", default=None,
                    help="the calibration campaign's runs measured through the photo path (a design_runs.csv, "
                         "bench_design_runs.py): pooled into every signature fit (diagnose --design-runs)")
    ap.add_argument("--model", default=None,
                    help="model.json of the calibration's surface (cotton-calib fit): the blind verification "
                         "runs where calibrate would put it (diagnose --model), not where the local J would")
    ap.add_argument("--rescore", action="store_true",
                    help="no simulation: score the cases already diagnosed in --out again with this code")
    ap.add_argument("--oracle-signatures", default=None,
                    help="score the truth's power and oracle share with this signature_runs.csv (e.g. one with "
                         "more runs per effect) instead of the diagnosis' own")
    ap.add_argument("--cross-fit", action="store_true", help="diagnose --cross-fit")
    ap.add_argument("--max-cost", type=float, default=4.0,
                    help="with --shrink-runs: re-verify no candidate whose runs cost more than this many base runs")
    args = ap.parse_args()

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    case = load_case(args.case)
    tg = sorted(case.targets, key=lambda t: t.moisture or 0)
    keep = [tg[0], tg[-1], *tg[1:-1]][: args.conditions]
    case = case.with_changes(targets=tuple(keep))
    case = with_stems(case, args.stems)
    ex = LocalExecutor(args.workers)
    t0 = time.time()
    log = lambda m: print(f"[{time.time() - t0:7.0f} s] {m}", flush=True)  # noqa: E731

    # shared signature runs of the base model (independent of any physical data)
    made = _signature_provenance(case, args)
    if args.rescore and not args.signatures_from:
        runs, commit = _read_csv(out / "signature_runs.csv"), "as diagnosed"
        log(f"rescore: {len(runs)} signature runs of {out / 'signature_runs.csv'}")
    elif args.signatures_from:
        runs, commit = _kept_signatures(Path(args.signatures_from), made)
        log(f"signatures: {len(runs)} ok runs kept in {args.signatures_from} (made at {commit})")
    else:
        sig = SimulationBudget(case, out / "signatures", 10_000, ex, args.seed, log)
        plan = _plan_signatures(case, np.zeros(len(case.factors)), [e for e in CATALOGUE.values() if e.applies(case)], SIGNATURE_STEP,
                                args.base_replicates, "S", args.effect_replicates, args.step_replicates)
        runs, commit = sig.run(plan, "signatures"), code_commit()
        log(f"signatures: {len(runs)} ok runs")
    if not args.rescore:
        runs.to_csv(out / "signature_runs.csv", index=False)
        write_json_atomic({**made, "commit": commit}, out / "signature_runs.json")
    oracle_sigs = Path(args.oracle_signatures) if args.oracle_signatures else out / "signature_runs.csv"

    results = []
    for k, item in enumerate(args.cases.split(",")):
        effect, mag = item.split(":")
        if args.only and effect not in args.only.split(","):
            continue
        name = f"{effect}_{mag}"
        cdir = out / name
        try:
            syn, res = (_diagnosed(cdir) if args.rescore else
                        _one_case(case, effect, float(mag), cdir, args, k, ex, out, log))
        except CottonCalibError as exc:
            log(f"{name}: failed: {exc}")
            results.append({"case": name, "truth": effect, "true_mag": float(mag), "verdict_kind": "error",
                            "named": None, "hit": False,
                            "predicted_shrinkage": None, "measured_shrinkage": None,
                            "structural_shrinkage": None, "goal": False, "verdict": str(exc)})
            continue
        att = res.report.get("attribution", {})
        truth = json.loads(Path(syn["truth"]).read_text())  # opened only now, to score
        sc = score_case(truth, att)
        kind, named, hit, k_fit, sign_ok = sc["verdict_kind"], sc["named"], sc["hit"], sc["fitted_k"], sc["sign_ok"]
        shr = att.get("shrinkage", {}) if isinstance(att.get("shrinkage"), dict) else {}
        pred = att.get("effects", {}).get(named, {}) if named else {}
        top = (att.get("ranking") or [None])[0]
        tops = att.get("effects", {}).get(top, {}) if top else {}
        results.append({"case": name, "truth": truth["effect"], "true_mag": truth["magnitude"],
                        "verdict_kind": kind, "named": named, "hit": hit,
                        "ranked_first": top, "first_explained": tops.get("explained"), "first_k": tops.get("k"),
                        "chi2_p": (att.get("structural_test") or {}).get("p"),
                        "verify_sims": (att.get("verification_size") or {}).get("sims"),
                        "predicted_shrinkage": pred.get("shrinkage"), "measured_shrinkage": shr.get("shrinkage"),
                        "structural_shrinkage": shr.get("structural_shrinkage"),
                        "structural_ci": shr.get("structural_shrinkage_ci"), "fitted_k": k_fit, "sign_ok": sign_ok,
                        "reverified": "; ".join(_reverified(r) for r in att.get("reverified") or
                                                ([shr] if "structural_shrinkage" in shr else [])) or None,
                        # the target: named first and the held-out (structural) gap halved, by the
                        # effect with the right sign (_scoring.score_case)
                        "goal": sc["goal"],
                        **_oracle(case, syn, cdir, oracle_sigs, truth, att),
                        "verdict": att.get("verdict")})
        log(f"{name}: {att.get('verdict')} → hit = {hit}")
    ex.close()
    if not results:
        log(f"no case of --cases is among --only {args.only}")
        return
    table = pd.DataFrame(results)
    table.to_csv(out / "bench_results.csv", index=False)
    pd.set_option("display.width", 200)
    pd.set_option("display.max_colwidth", 80)
    print(table.drop(columns="verdict").to_string(index=False, float_format=lambda v: f"{v:.3g}"))
    print(f"hit rate: {table['hit'].mean():.2f} ({int(table['hit'].sum())}/{len(table)}); named first and the "
          f"measured structural gap halved with the right sign (the issue's target): "
          f"{int(table['goal'].sum())}/{len(table)}")
    if "truth_power" in table.columns:
        miss = table[~table["goal"].astype(bool) & table["truth_power"].notna()]
        noisy = int((miss.get("truth_noise_share", pd.Series(dtype=float)) >= 0.5).sum())
        print(f"misses the test could hardly see (power at the true magnitude < 0.5): "
              f"{int((miss['truth_power'] < 0.5).sum())}/{len(miss)}; whose truth's signature is half or more "
              f"its runs' noise (its power optimistic): {noisy}/{len(miss)}")
    for r in results:
        print(f"  {r['case']}: {r['verdict']}")
    print(f"wall time {time.time() - t0:.0f} s")


if __name__ == "__main__":
    main()
