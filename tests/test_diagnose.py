"""Diagnosis: the gap budget on the paper's numbers, its pattern tests, and the attribution math."""

import dataclasses
import json
import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from click.testing import CliRunner

from cotton_calib.diagnosis import attribution as att
from cotton_calib.diagnosis import campaign as runs_mod
from cotton_calib.diagnosis import shrinkage as shr
from cotton_calib.diagnosis import reverify as rev
from cotton_calib.diagnosis import gap as d
from cotton_calib.diagnosis.diagnose import diagnose
from cotton_calib.diagnosis import observations as ov
from cotton_calib.measure.heap import profile_features
from cotton_calib.diagnosis.text import attribution_sentences, second_pass_sentences
from cotton_calib.sim.analytic import AnalyticSimulator
from cotton_calib.case import load_case
from cotton_calib.doe.design import search_box
from cotton_calib.cli import main
from cotton_calib.errors import InputError


# ------------------------------------------------------------------------------------- step 1 on the paper
def test_surface_refit_reproduces_equation3(paper, paper_case_dir):
    case, _, _, surf = paper
    eq = pd.read_csv(paper_case_dir / "equation3_coded_model.csv").set_index("term")["coefficient"]
    coef = surf.model.coef
    terms = ["intercept", *surf.model.terms]
    want = {"A": "a", "B": "b", "C": "c", "AB": "ab", "AC": "ac", "BC": "bc", "A^2": "a2", "B^2": "b2", "C^2": "c2"}
    got = {want.get(t, want.get(t.upper(), t)): v for t, v in zip(terms, coef)}
    for term, v in eq.items():
        assert got[term] == pytest.approx(v, abs=0.006), term
    # the SE of the surface mean at the centre: sqrt(sigma2 / 6-ish) < 0.5°
    assert 0 < surf.predict(np.zeros((1, 3)))[1][0] < 0.5


def test_paper_gap_is_constant_surrogate_offset(paper):
    case, phys, ver, surf = paper
    rep = d.where_gap_lies(case, phys, ver, surf)
    b = rep["budget"]
    assert len(b) == 4
    # the budget adds up: total = target offset + calibration residual + surrogate error
    np.testing.assert_allclose(b["total"], b["target_offset"] + b["calibration_residual"] + b["surrogate_error"])
    np.testing.assert_allclose(b["total"], [-3.10, -3.04, -3.05, -2.90], atol=1e-9)
    assert (b["calibration_residual"].abs() < 0.1).all()
    f = rep["conclusion"]["facts"]
    assert f["surface_predicts_targets"]
    assert 2.5 < f["sim_minus_surface_mean_deg"] < 3.5
    assert f["sim_minus_surface_ci_deg"][0] > 0  # above the surface, significantly
    assert f["surrogate_pattern"] == "constant offset"
    assert f["location"].startswith("surrogate")
    assert f["offset_over_replicate_sd"] > 1.0  # larger than the replicate noise
    assert f["significant_gap"]


def _with(ver, **sim_means):
    sims = ver.sims.copy()
    for i, v in sim_means.items():
        sims.loc[int(i), "mean"] = v
    return ov.Verification(ver.points, sims)


def test_verdict_follows_the_numbers_trend(paper):
    """Change the verification means into a moisture trend: the verdict must change to a trend."""
    case, phys, ver, surf = paper
    preds = d.chosen_point_predictions(surf, ver.points, case)["pred"].to_numpy()
    moist = np.array([10, 30, 50, 66.16])
    trend = preds + 0.15 * (moist - 10)  # 0 → +8.4° above the surface
    rep = d.where_gap_lies(case, phys, _with(ver, **{str(i): v for i, v in enumerate(trend)}), surf)
    assert rep["patterns"]["angle_deg"]["surrogate_error"]["verdict"] == "trend with moisture"
    assert "constant" not in rep["conclusion"]["facts"]["location"]


def test_verdict_follows_the_numbers_null(paper):
    """Verification sims that land on the surface: no significant gap, location none."""
    case, phys, ver, surf = paper
    preds = d.chosen_point_predictions(surf, ver.points, case)["pred"].to_numpy()
    rep = d.where_gap_lies(case, phys, _with(ver, **{str(i): v + 0.1 for i, v in enumerate(preds)}), surf)
    f = rep["conclusion"]["facts"]
    assert rep["patterns"]["angle_deg"]["total"]["verdict"] == "no significant gap"
    assert f["location"].startswith("none")
    assert not f["significant_gap"]


def test_verdict_follows_the_numbers_calibration(paper):
    """Targets far from what the surface predicts at the chosen points: the gap is in the calibration."""
    case, phys, ver, surf = paper
    preds = d.chosen_point_predictions(surf, ver.points, case)["pred"].to_numpy()
    pts = ver.points.copy()
    pts["target_angle_deg"] = preds - 4.0
    phys2 = phys.copy()
    phys2["mean"] = preds - 4.0
    rep = d.where_gap_lies(case, phys2, ov.Verification(pts, _with(ver, **{str(i): v for i, v in
                                                                            enumerate(preds)}).sims), surf)
    f = rep["conclusion"]["facts"]
    assert not f["surface_predicts_targets"]
    assert f["location"].startswith("calibration")


def test_gap_pattern_random_and_welch():
    # scattered per-condition gaps with small SEs → condition-specific
    p = d.gap_pattern([3.0, -3.0, 2.5, -2.0], [0.3] * 4, [10, 30, 50, 70])
    assert p["verdict"] == "random (condition-specific)"
    w = d.welch(10.0, 2.0, 10, 8.0, 1.0, 5)
    assert w["diff"] == 2.0
    assert w["ci_low"] < 2.0 < w["ci_high"]
    # Welch-Satterthwaite df between min(n)-1 and n1+n2-2
    assert 4 <= w["df"] <= 13


def test_along_heap_zones_and_sides():
    rows = []
    for c in ("A", "B"):
        for obs, gap in (("apex_angle_deg", 0.2), ("flank_angle_deg", 0.1), ("toe_angle_deg", 6.0),
                         ("angle_left_deg", 3.0), ("angle_right_deg", 3.1)):
            rows.append({"condition": c, "observable": obs, "total": gap, "total_se": 0.5})
    h = d.along_heap(pd.DataFrame(rows))
    assert h["zones_differ_p"] < 0.01
    assert "toe" in h["zones_verdict"]
    assert h["sides"]["verdict"] == "symmetric"


def test_profile_features_of_a_cone():
    r = np.linspace(0, 0.1, 101)
    h = 0.1 * np.tan(np.radians(30)) - r * np.tan(np.radians(30))
    prof = pd.DataFrame({"side": ["left"] * 101 + ["right"] * 101, "r_m": np.r_[-r, r], "h_m": np.r_[h, h]})
    f = profile_features(prof)
    for v in f.values():
        assert v == pytest.approx(30.0, abs=1e-6)


def test_long_physical_format_and_errors(tmp_path):
    p = tmp_path / "physical.csv"
    p.write_text("condition,observable,mean,sd,n\nA,angle_deg,30,2,10\nA,height_m,0.05,0.004,10\n")
    df = ov.read_physical(p)
    assert set(df["observable"]) == {"angle_deg", "height_m"}
    p.write_text("condition,observable,mean,sd,n\nA,slope,30,2,10\n")
    with pytest.raises(InputError, match="observable"):
        ov.read_physical(p)
    p.write_text("condition,observable,mean,sd,n\nA,angle_deg,30,-2,10\n")
    with pytest.raises(InputError, match="sd"):
        ov.read_physical(p)


def test_cli_diagnose_paper(paper_case_dir, tmp_path):
    res = CliRunner().invoke(main, ["diagnose", str(paper_case_dir), "--out-dir", str(tmp_path)])
    assert res.exit_code == 0, res.output
    assert "surrogate→simulation" in res.output
    rep = json.loads((tmp_path / "gap_report.json").read_text())
    assert rep["schema_version"] == 1
    assert len(rep["budget"]) == 4
    assert (tmp_path / "gap_budget.png").stat().st_size > 5000


def test_a_verification_of_one_run_per_condition_borrows_an_sd_and_is_tested(paper_case_dir, tmp_path):
    """One verification run per condition (what a diagnosis run with ``--verify-replicates 1`` writes) has no SD
    of its own; it takes the surface's residual SD (one run's scatter about the fitted heap), or the SD pooled
    over conditions that have replicates, so the gap is still tested — and the report says where it came from."""
    pts = pd.read_csv(paper_case_dir / "table5_verification.csv")
    conds = pd.read_csv(paper_case_dir / "physical.csv")["condition"]
    rows = pd.DataFrame({"condition": conds, "restitution": pts["restitution_e"],
                         "friction": pts["static_friction_mu"], "rolling_friction": pts["rolling_friction_gamma"],
                         "angle_deg": pts["sim_angle_mean"], "status": "ok"})
    rows.to_csv(tmp_path / "v1.csv", index=False)
    res = CliRunner().invoke(main, ["diagnose", str(paper_case_dir), "--verification", str(tmp_path / "v1.csv"),
                                    "--out-dir", str(tmp_path / "o1")])
    assert res.exit_code == 0, res.output
    rep = json.loads((tmp_path / "o1" / "gap_report.json").read_text())
    assert len(rep["budget"]) == 4 and "residual" in rep["inputs"]["single_run_sd"]["angle_deg"]
    # a second run at one condition: the others borrow its SD, not the surface's
    pd.concat([rows, rows.iloc[[0]].assign(angle_deg=rows["angle_deg"].iloc[0] + 2.0)]).to_csv(
        tmp_path / "v2.csv", index=False)
    v = ov.read_verification(tmp_path / "v2.csv", ["restitution", "friction", "rolling_friction"])
    sims, src = ov.borrow_single_run_sd(v.sims, {"angle_deg": 9.0})
    assert "pooled" in src["angle_deg"] and np.allclose(sims.loc[sims["n"] == 1, "sd"], 2 ** 0.5)
    assert ov.borrow_single_run_sd(sims, {})[1] == {}  # nothing single left: unchanged


def test_cli_diagnose_bad_physical(paper_case_dir, tmp_path):
    bad = tmp_path / "p.csv"
    bad.write_text("x,y\n1,2\n")
    res = CliRunner().invoke(main, ["diagnose", str(paper_case_dir), "--physical", str(bad),
                                    "--out-dir", str(tmp_path)])
    assert res.exit_code != 0
    assert res.output.startswith("error:") and "Traceback" not in res.output


def test_cli_diagnose_budget_too_small_is_refused_before_any_run(tiny_case_dir, tmp_path):
    """A --budget that cannot pay for the signatures and the verification is a one-line error with the sizes,
    before a simulation runs (spent in plan order it would drop the last candidates)."""
    res = CliRunner().invoke(main, ["diagnose", str(tiny_case_dir), "--budget", "5", "--out-dir", str(tmp_path)])
    assert res.exit_code != 0 and "Traceback" not in res.output
    line = res.output.strip()
    assert "\n" not in line and line.startswith("error: diagnose: --budget = 5; allowed: ≥ ") and "signatures" in line
    assert not (tmp_path / "signature_runs").exists()

# ------------------------------------------------------------------ attribution on synthetic signature numbers
OBS = ["angle_deg", "height_m", "base_diameter_m", "toe_angle_deg", "apex_angle_deg"]
FAC = ["restitution_coded", "friction_coded", "rolling_friction_coded"]
# true local model: observables per coded factor unit and per unit effect magnitude
J_TRUE = pd.DataFrame([[1.0, 0.6, 2.2], [0.002, 0.001, 0.004], [-0.01, -0.006, -0.02], [1.0, 0.5, 2.0],
                       [1.2, 0.6, 2.5]], index=OBS, columns=FAC)
S_TRUE = pd.DataFrame({
    "cohesion": [2.0, 0.010, -0.010, 0.5, 6.0],      # steep apex, tall heap
    "plate_friction": [1.0, 0.001, -0.030, 4.0, 1.0],  # wide-base change at the toe
    "density": [0.1, -0.004, 0.010, -1.0, 0.0],
}, index=OBS)
NOISE = pd.Series([0.5, 0.0005, 0.001, 0.5, 0.5], index=OBS)
MOIST = {"w10": 10.0, "w30": 30.0, "w50": 50.0, "w66": 66.0}


def _runs(rng, S=S_TRUE, reps=3):
    rows = []

    def add(x, eff, m):
        y = J_TRUE.to_numpy() @ x + (S[eff].to_numpy() * m if eff != "base" else 0)
        y = y + rng.normal(0, NOISE.to_numpy())
        rows.append({**dict(zip(FAC, x)), "effect": eff, "magnitude": m, **dict(zip(OBS, y))})

    for _ in range(reps):
        add(np.zeros(3), "base", 0.0)
        for i in range(3):
            for s in (-0.5, 0.5):
                x = np.zeros(3)
                x[i] = s
                add(x, "base", 0.0)
        for e in S.columns:
            for m in (0.5, 1.0):
                add(np.zeros(3), e, m)
    return pd.DataFrame(rows)


def _gaps(rng, effect=None, k=1.0, vec=None, se_scale=1.0, observables=OBS):
    """Physical − base-sim gaps of a model calibrated on the angle, with the effect in reality."""
    jt = J_TRUE.loc["angle_deg"].to_numpy()
    P = J_TRUE.to_numpy() @ jt / (jt @ jt)
    rows = []
    for c, w in MOIST.items():
        true = np.zeros(len(OBS))
        if effect is not None:
            s = S_TRUE[effect].to_numpy() * k * w / 50.0
            true = s - P * s[0]  # re-calibrated base meets the angle
        if vec is not None:
            true = true + vec
        se = NOISE.to_numpy() * se_scale
        obs = true + rng.normal(0, se)
        for o, g, s_ in zip(OBS, obs, se):
            if o in observables:
                rows.append({"condition": c, "observable": o, "gap": g, "se": s_})
    return pd.DataFrame(rows)


SCALES = {e: {c: w / 50.0 for c, w in MOIST.items()} for e in S_TRUE.columns}
#: the calibrated null from 1000 draws, not 4000: its p-value near 0.05 is then within ±0.007, which the tests
#: that count rejections over dozens of campaigns cannot tell from exact
NULL_1000 = att.Scoring(n_null=1000)
#: a diagnosis' bootstrap and power draws for tests that check what it reports, not how precisely
QUICK = dict(n_boot=20, n_draw=500)


def test_surrogate_recovers_signatures():
    sur = att.local_linear_surrogate(_runs(np.random.default_rng(1)), FAC, OBS)
    np.testing.assert_allclose(sur.S.loc[OBS, S_TRUE.columns], S_TRUE, atol=5 * NOISE.max())
    R, P = sur.recalibrated()
    assert abs(R.loc["angle_deg"]).max() < 1e-9  # constant target by construction


@pytest.mark.parametrize("effect", ["cohesion", "plate_friction", "density"])
def test_attribution_names_the_true_effect(effect):
    rng = np.random.default_rng(2)
    runs = _runs(rng)
    sur = att.local_linear_surrogate(runs, FAC, OBS)
    gaps = _gaps(rng, effect, k=2.0)
    res = att.attribute(gaps, sur, att.Prior(SCALES))
    assert res.ranking[0] == effect
    assert res.effects[effect].explained > 0.8
    assert res.effects[effect].k == pytest.approx(2.0, rel=0.25)
    boot = att.bootstrap_attribution(gaps, runs, FAC, OBS, n_boot=30, seed=3, prior=att.Prior(SCALES))
    v = att.verdict(res, boot, sur, OBS)
    assert v["kind"] == "identified" and v["effect"] == effect
    assert v["effects"][effect]["explained_ci"][0] > 0.0
    assert v["effects"][effect]["p_first"] > 0.5
    assert v["effects"][effect]["shrinkage"] > 0.5


def test_cells_held_out_one_at_a_time_rank_an_effect_acting_at_one_condition_and_cross_fitting_fits_its_k():
    """Cohesion acting at w66 only: w10's and w30's gaps (noise) cannot pin its magnitude there, so plain
    leave-one-condition-out fits and scores it on noise. Scoring each held-out cell given the rest of its
    condition, with k fitted on those and the other conditions, ranks cohesion first; the cross-fitted
    re-verification magnitude (the others and half of w66's cells) comes out near the truth, and those cells
    are named in ``fitted_on``. (Plain LOCO ranks it first in 5 of these 8 draws, with its k near the truth in
    none.)"""
    sur = att.LocalSurrogate(J=J_TRUE, S=S_TRUE, S_se=S_TRUE * 0, noise=NOISE, base=pd.Series(0.0, index=OBS))
    wet = {e: {"w10": 0.002, "w30": 0.004, "w66": 1.32} for e in S_TRUE.columns}
    jt = J_TRUE.loc["angle_deg"].to_numpy()
    resp = S_TRUE["cohesion"] - J_TRUE.to_numpy() @ jt / (jt @ jt) * S_TRUE.loc["angle_deg", "cohesion"]
    first = {"plain": 0, "cells": 0}
    near = {"plain": 0, "cross": 0}
    for seed in range(8):
        gaps = _gaps(np.random.default_rng(seed), None, se_scale=0.5)
        gaps = gaps[gaps["condition"] != "w50"].copy()
        gaps["gap"] += [1.5 * wet["cohesion"][c] * resp[o] for c, o in zip(gaps["condition"], gaps["observable"])]
        plain = att.attribute(gaps, sur, att.Prior(wet), att.Scoring(calibrate=False, cells_out=False))
        cells = att.attribute(gaps, sur, att.Prior(wet), att.Scoring(calibrate=False))
        cross = att.attribute(gaps, sur, att.Prior(wet), att.Scoring(calibrate=False, cross_fit=True))
        first["plain"] += plain.ranking[0] == "cohesion"
        first["cells"] += cells.ranking[0] == "cohesion"
        assert cross.ranking == cells.ranking  # cross-fitting moves the magnitude only
        near["plain"] += abs(plain.effects["cohesion"].fold_k["w66"] - 1.5) < 0.25
        coh = cross.effects["cohesion"]
        near["cross"] += abs(coh.fold_k["w66"] - 1.5) < 0.25
        fitted = coh.fitted_on["w66"]
        assert set(coh.fitted_on) == {"w10", "w30", "w66"} and 0 < len(fitted) < len(OBS) - 1
        assert not cells.effects["cohesion"].fitted_on
        assert coh.n_heldout == len(gaps)  # every cell scored, each once
        c66 = cells.cells[(cells.cells["effect"] == "cohesion") & (cells.cells["condition"] == "w66")]
        assert len(c66) == len(OBS) and c66["k_fold"].nunique() > 1  # a k per held-out cell
    assert first["cells"] == 8 and first["plain"] < 8
    assert near["cross"] == 8 and near["plain"] <= 1


def test_each_held_out_cell_is_scored_on_its_conditional_distribution():
    """Gaps drawn from the attribution's own no-effect model (a re-calibration offset per condition plus the
    noise): every held-out cell, scored given the rest of its condition, is a unit normal, so the held-out
    SSE without an effect averages one per cell, as plain leave-one-condition-out's does. (Scored with its
    marginal variance instead, the conditioned residuals would average well below one.)"""
    sur = att.LocalSurrogate(J=J_TRUE, S=S_TRUE, S_se=S_TRUE * 0, noise=NOISE, base=pd.Series(0.0, index=OBS))
    rng = np.random.default_rng(21)
    per_cell = {True: [], False: []}
    for _ in range(100):
        rows = []
        for c in MOIST:
            g = J_TRUE.to_numpy() @ rng.normal(0.0, 1.0, J_TRUE.shape[1]) + rng.normal(0.0, NOISE.to_numpy())
            rows += [{"condition": c, "observable": o, "gap": v, "se": s_} for o, v, s_ in zip(OBS, g, NOISE)]
        gaps = pd.DataFrame(rows)
        for cells_out in per_cell:
            eff = att.attribute(gaps, sur, att.Prior(SCALES), att.Scoring(calibrate=False, cells_out=cells_out)).effects["cohesion"]
            per_cell[cells_out].append(eff.sse0_heldout / eff.n_heldout)
    for cells_out, v in per_cell.items():
        assert np.mean(v) == pytest.approx(1.0, abs=0.1), cells_out


def test_attribution_null_case():
    rng = np.random.default_rng(4)
    runs = _runs(rng)
    sur = att.local_linear_surrogate(runs, FAC, OBS)
    res = att.attribute(_gaps(rng, None), sur, att.Prior(SCALES))
    v = att.verdict(res, None, sur, OBS)
    assert v["kind"] == "none_significant"
    assert v["verdict"].startswith("no significant structural gap")


def test_attribution_outside_catalogue():
    """A gap pattern no candidate can make (orthogonal to all signatures): nobody is blamed."""
    rng = np.random.default_rng(5)
    runs = _runs(rng)
    sur = att.local_linear_surrogate(runs, FAC, OBS)
    R, _ = sur.recalibrated()
    A = (R.drop("angle_deg") / NOISE.drop("angle_deg").to_numpy()[:, None]).to_numpy()
    # a vector orthogonal (in noise units) to every re-calibrated signature
    q, _ = np.linalg.qr(np.column_stack([A, np.eye(4)]))
    v_white = q[:, A.shape[1]] * 8.0
    vec = np.r_[0.0, v_white * NOISE.drop("angle_deg").to_numpy()]
    res = att.attribute(_gaps(rng, None, vec=vec), sur, att.Prior(SCALES))
    v = att.verdict(res, None, sur, OBS)
    assert v["kind"] == "unexplained", v["verdict"]


def test_attribution_not_identifiable():
    """Two effects collinear on the measured observables, different on an unmeasured one."""
    S2 = S_TRUE.copy()
    S2["twin"] = S2["cohesion"] * 0.5
    S2.loc["apex_angle_deg", "twin"] = -3.0  # only the apex tells them apart
    rng = np.random.default_rng(6)
    runs = _runs(rng, S=S2)
    sur = att.local_linear_surrogate(runs, FAC, OBS)
    measured = ["angle_deg", "height_m", "base_diameter_m", "toe_angle_deg"]
    gaps = _gaps(rng, "cohesion", k=2.0, observables=measured)
    scales = {**SCALES, "twin": SCALES["cohesion"]}
    res = att.attribute(gaps, sur, att.Prior(scales))
    # the signatures' own noise tells them apart by chance (fitted toe 0.8 against 0.08): the bootstrap,
    # as diagnose runs it, redraws them
    boot = att.bootstrap_attribution(gaps, runs, FAC, OBS, n_boot=30, seed=3, prior=att.Prior(scales))
    v = att.verdict(res, boot, sur, measured)
    assert v["kind"] == "not_identifiable", v["verdict"]
    assert set(v["candidates"]) == {"cohesion", "twin"}
    assert v["measure"] == "apex_angle_deg"
    # once the apex is measured, it is identified
    gaps_all = _gaps(np.random.default_rng(7), "cohesion", k=2.0)
    v2 = att.verdict(att.attribute(gaps_all, sur, att.Prior(scales)), None, sur, OBS)
    assert v2["kind"] == "identified" and v2["effect"] == "cohesion"


# ------------------------------------------------------- the driver end to end on tables (no simulation)
def _table_inputs(tiny_case_dir, tmp_path, effect="cohesion", seed=11):
    """Signature, verification and physical tables of the tiny case with ``effect`` (k = 2) in reality."""
    rng = np.random.default_rng(seed)
    runs = _runs(rng)
    case = load_case(tiny_case_dir)
    for f in case.factors:  # actual columns beside the coded ones, as SimulationBudget writes them
        runs[f.name] = f.center + runs[f"{f.name}_coded"] * f.half_range
    runs.to_csv(tmp_path / "signature_runs.csv", index=False)
    conds = {t.condition: t.moisture for t in case.targets}
    gaps = _gaps(rng, effect, k=2.0)
    gaps["condition"] = gaps["condition"].map(dict(zip(MOIST, conds)))
    base = {"angle_deg": 30.0, "height_m": 0.05, "base_diameter_m": 0.2, "toe_angle_deg": 25.0,
            "apex_angle_deg": 30.0}
    ver, phys = [], []
    for _, g in gaps.iterrows():
        sd = float(NOISE[g["observable"]]) * np.sqrt(4)
        ver.append({"condition": g["condition"], "observable": g["observable"], "mean": base[g["observable"]],
                    "sd": sd, "n": 8, "restitution": 0.3, "friction": 0.45, "rolling_friction": 0.04})
        phys.append({"condition": g["condition"], "observable": g["observable"],
                     "mean": base[g["observable"]] + g["gap"], "sd": sd, "n": 8,
                     "moisture": conds[g["condition"]]})
    pd.DataFrame(ver).to_csv(tmp_path / "verify.csv", index=False)
    pd.DataFrame(phys).to_csv(tmp_path / "physical.csv", index=False)


def test_diagnose_with_signature_table(tiny_case_dir, tmp_path):
    """diagnose CASE --physical --verification --signatures: attribution from tables, report + plots."""
    _table_inputs(tiny_case_dir, tmp_path)
    out = tmp_path / "diag"
    res = CliRunner().invoke(main, ["diagnose", str(tiny_case_dir), "--physical", str(tmp_path / "physical.csv"),
                                    "--verification", str(tmp_path / "verify.csv"),
                                    "--signatures", str(tmp_path / "signature_runs.csv"), "--out-dir", str(out)])
    assert res.exit_code == 0, res.output
    assert "Cause:   cohesion (predicted, not re-verified)" in res.output
    rep = json.loads((out / "gap_report.json").read_text())
    assert rep["conclusion"]["text"][-1].startswith("Attribution: cohesion explains")
    att = rep["attribution"]
    assert att["kind"] == "identified" and att["effect"] == "cohesion"
    assert att["effects"]["cohesion"]["explained_ci"][0] > 0.5
    assert rep["plots"]["signature_plot"] == "signatures.png" and (out / "signatures.png").is_file()
    assert (out / "profile_residuals.png").is_file()  # zone angles were given
    assert rep["along_heap"]["zones"]
    shrink = pd.DataFrame(att["predicted_shrinkage"])
    assert (shrink["after"].abs().mean() < 0.5 * shrink["before"].abs().mean())
    # what the test could detect, per candidate, at 8 heaps and more
    plans = att["detectable"]["plans"]
    assert (plans[0]["heaps"], plans[0]["sims"]) == (8, 8) and plans[0]["current"]
    assert plans[0]["effects"]["cohesion"]["positive"] > 0
    assert rep["plots"]["detectability_plot"] == "detectability.png" and (out / "detectability.png").is_file()
    assert att["cross_fit"] is False and att["held_out"] == "cells"
    # cross-fitted: still cohesion, every cell scored (only the re-verification's magnitudes move); the
    # command line is checked above, so this runs the library with fewer bootstrap and power draws
    diagnose(load_case(tiny_case_dir), out / "x", physical=tmp_path / "physical.csv",
             verification=tmp_path / "verify.csv", signatures=tmp_path / "signature_runs.csv",
             settings=runs_mod.DiagnosisSettings(cross_fit=True, **QUICK))
    att_x = json.loads((out / "x" / "gap_report.json").read_text())["attribution"]
    assert att_x["cross_fit"] is True and att_x["kind"] == "identified" and att_x["effect"] == "cohesion"
    assert len(att_x["predicted_shrinkage"]) == len(shrink)
    assert att_x["effects"]["cohesion"]["explained"] == pytest.approx(att["effects"]["cohesion"]["explained"])


def test_diagnose_without_a_gap_says_what_it_could_have_detected(tiny_case_dir, tmp_path):
    """A null campaign: "no significant structural gap", and beside it the magnitude of each candidate the
    test would have found — the smaller with more replicates."""
    _table_inputs(tiny_case_dir, tmp_path, effect=None, seed=13)
    res = diagnose(load_case(tiny_case_dir), tmp_path / "o", physical=tmp_path / "physical.csv",
                   verification=tmp_path / "verify.csv", signatures=tmp_path / "signature_runs.csv",
                   settings=runs_mod.DiagnosisSettings(**QUICK))
    rep = res.report
    assert rep["attribution"]["kind"] == "none_significant"
    text = " ".join(rep["conclusion"]["text"])
    assert "No gap is not no effect: with 8 heaps and 8 simulations per condition" in text
    assert "with 32 heaps and 32 simulations per condition, and 4× the signature's factor-step runs" in text
    assert "cohesion ≥" in text
    plans = rep["attribution"]["detectable"]["plans"]
    assert plans[-1]["effects"]["cohesion"]["positive"] < plans[0]["effects"]["cohesion"]["positive"]
    # step 1's held-out gaps, if it found any, are named as within the re-calibration's reach
    held = [o for o, pat in rep["patterns"].items()
            if o != "angle_deg" and pat["total"]["verdict"] != "no significant gap"]
    assert rep["attribution"]["within_recalibration"] == held
    assert ("are within what the noise and a re-calibration" in text) == bool(held)


def test_a_no_gap_verdict_names_the_held_out_gaps_a_recalibration_can_make():
    said = attribution_sentences({"kind": "none_significant", "verdict": "no significant structural gap",
                                  "within_recalibration": ["apex_angle_deg", "discharge_time_s"]})
    assert said[0] == "Attribution: no significant structural gap."
    assert said[1].startswith("The held-out gaps step 1 finds (apex_angle_deg, discharge_time_s) are within")
    assert "no evidence of an unmodelled effect" in said[1]
    assert len(attribution_sentences({"kind": "none_significant", "verdict": "x", "within_recalibration": []})) == 1


def test_an_inconclusive_reverification_says_whether_more_runs_or_more_heaps_would_narrow_it():
    """The noise of a re-verification's held-out gaps is split into the re-run simulations' and the physical
    heaps' part; beside a result neither confirmed nor refuted the conclusion names the bigger lever, with
    the SE cut that doubling each would buy."""
    phys = pd.DataFrame([{"condition": c, "observable": o, "mean": 1.0, "sd": sd, "n": 4}
                         for c in ("a", "b") for o, sd in (("angle_deg", 1.0), ("height_m", 1.0))])
    sims = pd.DataFrame([{"condition": c, "observable": o, "mean": 0.0, "sd": 2.0, "n": 2}
                         for c in ("a", "b") for o in ("angle_deg", "height_m")])
    cmp = rev._compare(phys, sims, sims.assign(mean=0.5), {"pool": False})
    assert set(zip(cmp["cells"]["condition"], cmp["cells"]["observable"])) == {("a", "height_m"), ("b", "height_m")}
    # a cross-fitted condition's fitting cells are not judged there (the other condition's still are)
    part = rev._compare(phys, sims, sims.assign(mean=0.5), {"pool": False}, fitted={"a": ["height_m"]})
    assert list(zip(part["cells"]["condition"], part["cells"]["observable"])) == [("b", "height_m")]
    ns = cmp["noise_split"]
    # per cell var_p = 1/4, var_s = 4/2 = 2: the simulations carry 2/2.25 of it
    assert ns["sim_share"] == pytest.approx(2 / 2.25)
    assert (ns["sims_per_condition"], ns["heaps_per_condition"]) == (2, 4)
    assert ns["se_cut_double_sims"] == pytest.approx(1 - math.sqrt(1.25 / 2.25))
    assert ns["se_cut_double_heaps"] == pytest.approx(1 - math.sqrt(2.125 / 2.25))
    shr = {"effect": "cohesion", "shrinkage": 0.2, "rms_before_se_units": 2.0, "rms_after_se_units": 1.6,
           "structural_rms_before": 1.7, "structural_rms_after": 1.2, "structural_shrinkage": 0.3,
           "structural_shrinkage_ci": [-0.2, 0.8], "simulations": 4, "confirmed": False, "noise_split": ns}
    said = attribution_sentences({"verdict": "none of the candidates explains it", "shrinkage": shr})
    inc = [t for t in said if t.startswith("That re-verification is inconclusive")]
    assert len(inc) == 1 and "CI (-20…80 %)" in inc[0] and "89 % of the noise in its held-out gaps comes from its simulations (2 per" in inc[0]
    assert "more re-verification runs per condition narrow it most" in inc[0] and "4 would cut" in inc[0]
    heaps = {**ns, "se_cut_double_sims": 0.05, "se_cut_double_heaps": 0.2}
    said = attribution_sentences({"verdict": "x", "shrinkage": {**shr, "noise_split": heaps}})
    assert any("more physical heaps per condition narrow it most (8 would cut the gaps' SE by 20 %" in t
               for t in said)
    for done in ({"confirmed": True}, {"structural_shrinkage_ci": [-0.9, 0.3]}):  # confirmed / refuted: silent
        said = attribution_sentences({"verdict": "x", "shrinkage": {**shr, **done}})
        assert not any(t.startswith("That re-verification is inconclusive") for t in said)


def test_diagnose_angle_only_is_not_identifiable(tiny_case_dir, tmp_path):
    """With only the angle measured, the honest answer names what else to measure."""
    rng = np.random.default_rng(12)
    case = load_case(tiny_case_dir)
    runs = _runs(rng)
    runs.to_csv(tmp_path / "sig.csv", index=False)
    rows = [{"condition": t.condition, "observable": "angle_deg", "mean": 30.0, "sd": 1.0, "n": 4,
             "restitution": 0.3, "friction": 0.45, "rolling_friction": 0.04} for t in case.targets]
    pd.DataFrame(rows).to_csv(tmp_path / "verify.csv", index=False)
    phys = pd.DataFrame(rows)[["condition", "observable", "mean", "sd", "n"]]
    phys["mean"] = 33.0
    phys.to_csv(tmp_path / "physical.csv", index=False)
    res = diagnose(case, tmp_path / "o", physical=tmp_path / "physical.csv", verification=tmp_path / "verify.csv",
                   signatures=tmp_path / "sig.csv", settings=runs_mod.DiagnosisSettings(**QUICK))
    att = res.report["attribution"]
    assert att["kind"] == "not_identifiable"
    assert att["measure"] in OBS and att["measure"] != "angle_deg"


def test_per_photo_rows_are_summarised(tmp_path):
    p = tmp_path / "photos.csv"
    p.write_text("photo,condition,angle_deg,angle_left_deg,height_m\na.png,A,30,29,0.05\nb.png,A,32,33,0.06\n")
    df = ov.read_physical(p).set_index("observable")
    assert df.loc["angle_deg", "mean"] == pytest.approx(31.0) and df.loc["angle_deg", "n"] == 2
    assert df.loc["height_m", "sd"] == pytest.approx(np.std([0.05, 0.06], ddof=1))


def test_gap_ses_pool_the_replicate_sd_over_conditions():
    phys = pd.DataFrame({"condition": ["a", "b"], "observable": ["angle_deg"] * 2, "mean": [30.0, 32.0],
                         "sd": [0.1, 2.0], "n": [3, 3]})
    sims = pd.DataFrame({"condition": ["a", "b"], "observable": ["angle_deg"] * 2, "mean": [29.0, 29.0],
                         "sd": [1.0, 1.0], "n": [2, 2]})
    raw = att.gaps_table(phys, sims, pool=False).set_index("condition")
    pooled = att.gaps_table(phys, sims).set_index("condition")
    assert list(pooled["gap"]) == [1.0, 3.0]
    # a lucky sd 0.1 from 3 heaps no longer gives condition a a 20× weight: both share sqrt((0.01 + 4) / 2)
    sd_p = np.sqrt((2 * 0.01 + 2 * 4.0) / 4)
    assert pooled.loc["a", "se"] == pytest.approx(np.sqrt(sd_p**2 / 3 + 1.0 / 2))
    assert pooled.loc["a", "se"] == pytest.approx(pooled.loc["b", "se"])
    assert raw.loc["a", "se"] < pooled.loc["a", "se"]
    # the simulation side also pools the signature runs' residual SD (here 3.0 with 10 df)
    wide = att.gaps_table(phys, sims, sim_noise=pd.Series({"angle_deg": 3.0}), sim_noise_df=10)
    sd_s = np.sqrt((1 + 1 + 10 * 9.0) / 12)
    assert wide.set_index("condition").loc["a", "se"] == pytest.approx(np.sqrt(sd_p**2 / 3 + sd_s**2 / 2))


def test_replicate_noise_is_the_pure_error_of_every_replicated_run():
    """Runs that differ only in their seed are replicates, whatever the effect: the base runs 20, 22, 24 and
    the two cohesion runs 35, 39 at one magnitude (pooled: SS 8 + 8 over 2 + 1 df). The factor steps, and
    the cohesion run at another magnitude, are not."""
    runs = pd.DataFrame({"effect": ["base"] * 5 + ["cohesion"] * 3, "magnitude": [0.0] * 5 + [1.0, 1.0, 2.0],
                         "a_coded": [0, 0, 0, 0.8, 0, 0, 0, 0], "b_coded": [0, 0, 0, 0, 0.8, 0, 0, 0],
                         "angle_deg": [20.0, 22.0, 24.0, 40.0, 10.0, 35.0, 39.0, 50.0]})
    pool = att.replicate_noise(runs, ["angle_deg", "height_m"])
    assert pool["sim_noise"]["angle_deg"] == pytest.approx(np.sqrt(16 / 3)) and pool["sim_noise_df"] == 3.0
    base = att.replicate_noise(runs.iloc[:5], ["angle_deg"])  # the base replicates alone: sd 2 on 2 df
    assert base["sim_noise"]["angle_deg"] == pytest.approx(2.0) and base["sim_noise_df"] == 2.0
    assert att.replicate_noise(runs.iloc[3:6], ["angle_deg"]) == {}


def test_recalibration_prior_keeps_no_freedom_beyond_the_searched_region():
    m, v = att.recalibration_prior(None, None, 1.0, 3)
    assert list(m) == [0, 0, 0] and list(v) == [1, 1, 1]
    m, v = att.recalibration_prior([0.0, 1.682, -1.682], 1.682, 1.0, 3)
    assert abs(m[0]) < 1e-9 and 0.6 < v[0] < 1.0  # the centre: nearly the untruncated prior
    assert m[1] < -0.6 and m[2] > 0.6  # on a bound the truth can only lie inside
    assert v[1] < 0.5 and v[2] == pytest.approx(v[1])


def test_signature_plan_takes_central_differences_without_reseeding_the_earlier_runs(tiny_case_dir):
    """The Jacobian comes from ± steps: a one-sided step is biased by the curvature (b·step), central
    differences are not; the ± jobs are appended, so the earlier jobs keep their place (= their seed)."""
    from cotton_calib.diagnosis.effects import CATALOGUE

    case = load_case(tiny_case_dir)
    effects = list(CATALOGUE.values())[:2]
    one = runs_mod._plan_signatures(case, np.zeros(3), effects, 0.8, 2, "S", reps_step=1)
    two = runs_mod._plan_signatures(case, np.zeros(3), effects, 0.8, 2, "S", reps_step=2)
    assert two[: len(one)] == one and len(two) == len(one) + 2 * 3
    names = [j["name"] for j in two]
    assert len(set(names)) == len(names)
    first_minus = next(i for i, n in enumerate(names) if n.startswith("Sstepm-"))
    assert all(not n.startswith("Sstepm-") for n in names[:first_minus])
    assert all(j.get("effect") in (None, "base") for j in two[first_minus:])

    a = np.array([2.0, 1.0, 4.0])  # true slope per coded unit at the centre
    b = np.array([1.5, -1.0, 3.0])  # curvature
    rows = []
    for j in two:
        x = np.array(list(runs_mod._coded(case, j["factors"]).values()))
        rows.append({**dict(zip(FAC, x)), "effect": j.get("effect", "base"),
                     "magnitude": float(j.get("magnitude", 0.0)), "angle_deg": float(a @ x + b @ x ** 2)})
    runs = pd.DataFrame(rows)
    central = att.local_linear_surrogate(runs, FAC, ["angle_deg"]).J.loc["angle_deg"].to_numpy()
    plus_only = ~pd.Series(names).str.startswith("Sstepm-").to_numpy()
    one_sided = att.local_linear_surrogate(runs[plus_only], FAC, ["angle_deg"]).J.loc["angle_deg"].to_numpy()
    np.testing.assert_allclose(central, a, atol=1e-9)
    np.testing.assert_allclose(one_sided, a + b * 0.8, atol=1e-9)


# ------------------------------------------------- the noise floor: how much of the *structural* gap is gone
def test_structural_fraction_removes_the_noise_floor_the_raw_share_cannot_beat():
    """z = s + ε in SE units (s = 1.5, ε ~ N(0, 1)): the true effect removes s and leaves the noise."""
    rng = np.random.default_rng(11)
    n = 400
    s = np.full(n, 1.5)
    before, after = s + rng.normal(size=n), rng.normal(size=n)
    sse0, sse = float(before @ before), float(after @ after)
    raw = 1 - sse / sse0
    assert raw < 0.75  # capped near 1 − 1/(1 + 1.5²) ≈ 0.69 whatever the effect
    assert att.structural_fraction(sse, sse0, n) > 0.9
    assert np.isnan(att.structural_fraction(sse, float(n) * 0.9, n))  # nothing above the floor
    st = shr.shrinkage_stats(before, after, np.ones(n), n_boot=300)
    assert st["shrinkage"] < 0.5 < 0.8 < st["structural_shrinkage"]
    assert 0 < st["structural_shrinkage_ci"][0] <= st["structural_shrinkage"] <= st["structural_shrinkage_ci"][1]
    # a useless effect: the structural gap stays
    st0 = shr.shrinkage_stats(before, before + rng.normal(scale=0.1, size=n), np.ones(n), n_boot=300)
    assert abs(st0["structural_shrinkage"]) < 0.1


def test_reverification_confirms_an_unexplained_best_candidate_only_when_it_removes_half_the_structural_gap():
    base = {"kind": "unexplained", "verdict": "none of the candidates explains it (best: cohesion, 39 %)",
            "effects": {"cohesion": {"explained": 0.39}}}
    strong = {"effect": "cohesion", "structural_shrinkage": 0.6, "structural_shrinkage_ci": [0.3, 0.8],
              "rms_before_se_units": 2.9, "rms_after_se_units": 1.6}
    up = shr.settle_by_reverification(dict(base), [strong])
    assert up["kind"] == "identified" and up["effect"] == "cohesion" and strong["confirmed"] is True
    assert up["confirmed_by"] == "re-verification" and "60 %" in up["verdict"] and up["shrinkage"] is strong
    for weak in ({**strong, "structural_shrinkage": 0.4},
                 {**strong, "structural_shrinkage_ci": [-0.1, 0.8]},
                 {**strong, "structural_shrinkage": float("nan")}):
        got = shr.settle_by_reverification(dict(base), [weak])
        assert "kind" not in got and got["shrinkage"] is weak and weak["confirmed"] is False
    # an identified verdict is kept when borne out, and when nothing is confirmed (the flag says so)
    ident = {**base, "kind": "identified", "effect": "cohesion"}
    assert "kind" not in shr.settle_by_reverification(ident, [dict(strong)])
    flag = {**strong, "structural_shrinkage": 0.2}
    assert "kind" not in shr.settle_by_reverification(ident, [flag]) and flag["confirmed"] is False


def test_a_prediction_its_reverification_clearly_refutes_becomes_unexplained():
    """Identified by the prediction, but added and re-run the effect removes clearly less than half the
    structural gap (the CI's upper bound below 50 %): the measurement refutes it, and the verdict says so
    — an effect outside the catalogue must not be blamed on the nearest candidate. A CI that reaches 50 %
    is inconclusive and leaves the prediction; "not identifiable" between two is refuted only when both
    were re-verified and both fall short."""
    rb = {"rms_before_se_units": 2.5, "rms_after_se_units": 2.3}
    v = {"kind": "identified", "effect": "lift_speed", "verdict": "lift_speed explains 80 %",
         "effects": {"lift_speed": {"explained": 0.8}, "density": {"explained": 0.4}}}
    low = {"effect": "lift_speed", "structural_shrinkage": 0.1, "structural_shrinkage_ci": [-0.3, 0.4], **rb}
    up = shr.settle_by_reverification(dict(v), [low])
    assert up["kind"] == "unexplained" and up["effect"] is None and up["refuted_by"] == "re-verification"
    assert "lift_speed, predicted to explain 80 %, removed 10 % (CI -30…40 %)" in up["verdict"]
    assert up["predicted_verdict"] == v["verdict"] and up["shrinkage"] is low and low["confirmed"] is False
    unsure = {**low, "structural_shrinkage_ci": [-0.3, 0.6]}
    assert "kind" not in shr.settle_by_reverification(dict(v), [unsure])
    two = {**v, "kind": "not_identifiable", "effect": None, "candidates": ["lift_speed", "density"]}
    dens = {**low, "effect": "density", "structural_shrinkage": 0.2, "structural_shrinkage_ci": [-0.1, 0.45]}
    assert "kind" not in shr.settle_by_reverification(dict(two), [low])  # density not re-verified
    got = shr.settle_by_reverification(dict(two), [low, dens])
    assert got["kind"] == "unexplained" and "density, predicted to explain 40 %" in got["verdict"]


def test_reverified_contenders_the_measurement_decides_between_close_candidates():
    """Prediction: density first by a hair over cohesion. Re-verified, only cohesion removes half the gap:
    cohesion is named. If both did, the honest answer is "not identifiable" between them."""
    v = {"kind": "identified", "effect": "density", "verdict": "density explains 52 %",
         "ranking": ["density", "cohesion", "curvature"],
         "effects": {"density": {"explained": 0.52, "p_first": 0.45}, "cohesion": {"explained": 0.50, "p_first": 0.4},
                     "curvature": {"explained": 0.1, "p_first": 0.0}}}
    assert shr.contenders(v) == ["density", "cohesion"]
    assert shr.contenders(v, max_n=3) == ["density", "cohesion"]  # curvature is not close
    decisive = {**v, "effects": {**v["effects"], "density": {"explained": 0.9, "p_first": 0.95},
                                 "cohesion": {"explained": 0.3, "p_first": 0.05}}}
    assert shr.contenders(decisive) == ["density"]
    rb = {"rms_before_se_units": 2.5, "rms_after_se_units": 1.3}
    dens = {"effect": "density", "structural_shrinkage": 0.2, "structural_shrinkage_ci": [-0.2, 0.5], **rb}
    coh = {"effect": "cohesion", "structural_shrinkage": 0.7, "structural_shrinkage_ci": [0.4, 0.9], **rb}
    up = shr.settle_by_reverification(v, [dens, coh])
    assert up["kind"] == "identified" and up["effect"] == "cohesion" and up["shrinkage"] is coh
    assert "density, re-verified too, removes 20 %" in up["verdict"]
    assert [r["confirmed"] for r in up["reverified"]] == [False, True]
    both = shr.settle_by_reverification(v, [{**dens, "structural_shrinkage": 0.55, "structural_shrinkage_ci":
                                             [0.1, 0.8]}, coh], measure=lambda a, b: "discharge_time_s")
    assert both["kind"] == "not_identifiable" and both["candidates"] == ["cohesion", "density"]
    assert both["measure"] == "discharge_time_s" and both["shrinkage"] is coh


def test_targeted_test_finds_a_gap_along_one_candidate_that_the_omnibus_test_misses_and_holds_the_null():
    """Power and level over 20 draws each: a weak cohesion gap (k = 0.2) and no gap."""
    rng = np.random.default_rng(2)
    sur = att.local_linear_surrogate(_runs(rng), FAC, OBS)
    weak = [att.attribute(_gaps(np.random.default_rng(100 + s), "cohesion", k=0.2), sur, att.Prior(SCALES)).structural
            for s in range(20)]
    null = [att.attribute(_gaps(np.random.default_rng(200 + s), None), sur, att.Prior(SCALES)).structural
            for s in range(20)]
    omnibus = np.mean([w.p_omnibus < 0.05 for w in weak])
    combined = np.mean([w.p < 0.05 for w in weak])
    assert combined >= 0.9 and combined > omnibus, (omnibus, combined)
    assert np.mean([w.targeted_effect == "cohesion" for w in weak]) >= 0.5
    assert np.mean([n.p < 0.05 for n in null]) <= 0.1
    for w in weak:  # the decision is Bonferroni over the two tests
        assert w.p == pytest.approx(min(1.0, 2 * min(w.p_omnibus, w.targeted_p)))


def test_a_recalibration_in_the_box_lets_the_other_factors_take_over_and_says_what_it_cannot_reach():
    """The base point re-calibrated inside the searched box: where the minimum-norm step would leave it,
    the other factors give what the clipped one cannot (clipping misses a reachable target); a target
    beyond reach is met as nearly as the box allows, without pushing a factor it barely depends on."""
    J = pd.DataFrame([[-0.5, 0.01, 1.2]], index=["angle_deg"], columns=FAC)
    sur = att.LocalSurrogate(J=J, S=pd.DataFrame(index=["angle_deg"]), S_se=pd.DataFrame(index=["angle_deg"]),
                             noise=pd.Series([0.5], index=["angle_deg"]), base=pd.Series([20.0], index=["angle_deg"]))
    jt, box, x0 = J.to_numpy()[0], 1.682, np.zeros(3)
    free = att.recalibrated_point(sur, x0, 1.0, FAC)
    assert jt @ free == pytest.approx(1.0)
    assert np.allclose(att.recalibrated_point(sur, x0, 1.0, FAC, box=box), free)  # inside: the same step
    # +2.7°: the minimum-norm step puts rolling friction at 1.92 coded; clipped it gives 2.42°
    assert jt @ np.clip(att.recalibrated_point(sur, x0, 2.7, FAC), -box, box) < 2.45
    x = att.recalibrated_point(sur, x0, 2.7, FAC, box=box)
    assert jt @ x == pytest.approx(2.7, abs=1e-6) and np.all(np.abs(x) <= box + 1e-12)
    assert x[2] == pytest.approx(box) and x[0] < -1.2  # restitution took over
    # +10°: out of reach (max 2.86°): as near as the box allows, friction (0.01°/unit) left near 0
    x = att.recalibrated_point(sur, x0, 10.0, FAC, box=box)
    reach = float(np.abs(jt).sum() * box)
    assert reach - 0.05 < jt @ x <= reach and x[0] == pytest.approx(-box, abs=0.1) and abs(x[1]) < 0.5
    far = runs_mod.unreached_target(sur, x0, x, 30.0, FAC, box)  # the blind calibration says so
    assert far["target_deg"] == 30.0 and far["predicted_deg"] == pytest.approx(20 + jt @ x)
    assert far["at_bound"] == ["restitution", "rolling_friction"]
    near = att.recalibrated_point(sur, x0, 2.7, FAC, box=box)
    assert runs_mod.unreached_target(sur, x0, near, 22.7, FAC, box) is None
    said = attribution_sentences({"verdict": "no significant structural gap", "unreached_targets": {"wet": far}})
    assert said[0].startswith("Blind calibration: the base model cannot reach the target angle") and (
        f"wet {far['predicted_deg']:.1f}° against 30.0°, restitution and rolling_friction at the bound." in said[0])
    x = att.recalibrated_point(sur, x0, -10.0, FAC, box=box)
    assert jt @ x == pytest.approx(-reach, abs=0.1) and x[2] == pytest.approx(-box, abs=0.1)
    corner = np.array([-box, box, box])  # already at the reachable end: stays, never steps back
    np.testing.assert_allclose(att.recalibrated_point(sur, corner, 3.0, FAC, box=box), corner)


def test_second_pass_refits_the_magnitude_on_the_measured_response_leaving_the_condition_out():
    """Truth: k = 1 and a convex response d = R·v(1 + 0.8 v); the linear signature made the first pass run
    k = 0.6 everywhere, leaving most of the wet condition's gap. Refitted on the response the first pass
    measured (simulation only), each condition gets the k that explains the *other* conditions' gaps: 1.
    Changing a condition's own physical gap does not change its k; the measured angle miss is stepped out
    along J; a response against the gaps gives no step."""
    sur = att.LocalSurrogate(J=J_TRUE, S=S_TRUE, S_se=S_TRUE * 0, noise=NOISE, base=pd.Series(0.0, index=OBS))
    R, _ = sur.recalibrated()
    conds = {"w10": 0.2, "w30": 0.6, "w66": 1.32}
    h = lambda v: v * (1 + 0.8 * v)  # noqa: E731

    def first_pass(extra=None):
        rows, after = [], []
        for c, s_ in conds.items():
            for o in OBS[1:]:
                r = R.loc[o, "cohesion"]
                before = h(s_) * r + ((extra or {}).get(c, 0.0) if o == "height_m" else 0.0)
                rows.append({"condition": c, "observable": o, "gap_before": before, "se_before": NOISE[o],
                             "gap_after": before - h(0.6 * s_) * r, "se_after": NOISE[o]})
            after.append({"condition": c, "observable": "angle_deg", "sd": 1.0, "n": 2,
                          "mean": 30.0 - (1.0 if c == "w66" else 0.0)})
        return {"effect": "cohesion", "cells": pd.DataFrame(rows), "after": pd.DataFrame(after),
                "plan": {c: {"coded": [0.0, 0.0, 0.0], "value": 0.6 * s_, "k": 0.6} for c, s_ in conds.items()}}

    phys = pd.DataFrame([{"condition": c, "observable": "angle_deg", "mean": 30.0, "sd": 1.0, "n": 2}
                         for c in conds])
    scales = {"cohesion": dict(conds)}
    first = first_pass()
    plan = shr.second_pass_plan(sur, first, phys, scales, FAC, bounds=(0.0, 100.0))
    for c, s_ in conds.items():
        assert plan[c]["k"] == pytest.approx(1.0, abs=2e-3) and plan[c]["value"] == pytest.approx(s_, abs=3e-3)
    # leave-one-condition-out: w66's own gap does not move its k, but moves the others'
    moved = shr.second_pass_plan(sur, first_pass({"w66": 5 * NOISE["height_m"]}), phys, scales, FAC, bounds=(0, 100))
    assert moved["w66"]["k"] == pytest.approx(plan["w66"]["k"], abs=1e-3)
    assert moved["w10"]["k"] != pytest.approx(plan["w10"]["k"], abs=1e-3)
    jt = J_TRUE.loc["angle_deg"].to_numpy()
    assert float(jt @ np.asarray(plan["w66"]["coded"])) == pytest.approx(
        1.0 - S_TRUE.loc["angle_deg", "cohesion"] * (plan["w66"]["value"] - 0.6 * 1.32))
    assert float(jt @ np.asarray(plan["w30"]["coded"])) == pytest.approx(
        -S_TRUE.loc["angle_deg", "cohesion"] * (plan["w30"]["value"] - 0.6 * 0.6))
    assert shr.second_pass_plan(sur, first, phys, scales, FAC, bounds=(0.0, 0.9))["w66"]["k"] == pytest.approx(0.9, abs=1e-4)
    against = {**first, "cells": first["cells"].assign(gap_after=lambda t: 2 * t["gap_before"] - t["gap_after"])}
    assert shr.second_pass_plan(sur, against, phys, scales, FAC) == {}
    # w66's gaps against the response (and outweighing w30's): w10 and w30, judged on the others, take the
    # smallest step (k0 / 3) but stay in the plan, so the second pass keeps every condition of the first
    sign = np.where(first["cells"]["condition"] == "w66", -1.0, 1.0)  # the gap flips, the response does not
    m = first["cells"]
    flip = {**first, "cells": m.assign(gap_before=sign * m["gap_before"],
                                       gap_after=sign * m["gap_before"] - (m["gap_before"] - m["gap_after"]))}
    part = shr.second_pass_plan(sur, flip, phys, scales, FAC, bounds=(0.0, 100.0))
    assert set(part) == set(conds) and not part["w66"].get("against"), part
    assert part["w10"]["against"] and part["w10"]["k"] == pytest.approx(0.2) and part["w30"]["k"] == pytest.approx(0.2)
    # w10 and w30 measured 100× less precisely (their SE ×10): their gaps no longer pin w66's k (the fall from
    # 0.6 to their best k is below one χ² unit). w66 is cross-fitted instead: on the others' cells and half
    # of its own (the 2nd, 4th, … by the response's strength), which are left out of its judgement — and
    # those, exact here, give the truth's k = 1. w10's and w30's own k, pinned by w66's gaps, move to 1
    m = first["cells"]
    vague = {**first, "cells": m.assign(se_before=np.where(m["condition"] == "w66", 1.0, 10.0) * m["se_before"])}
    held = shr.second_pass_plan(sur, vague, phys, scales, FAC, bounds=(0.0, 100.0))
    own = sorted(set(m.loc[m["condition"] == "w66", "observable"]))
    assert "unpinned" not in held["w66"] and held["w66"]["k"] == pytest.approx(1.0, abs=2e-2)
    assert set(held["w66"]["fitted_on"]) < set(own) and len(held["w66"]["fitted_on"]) == len(own) // 2
    strongest = max(own, key=lambda o: abs(R.loc[o, "cohesion"]) / NOISE[o])  # the response in SE units
    assert strongest not in held["w66"]["fitted_on"]  # judged, not fitted on
    for c in ("w10", "w30"):
        assert "fitted_on" not in held[c] and held[c]["k"] == pytest.approx(1.0, abs=2e-2), held[c]
    # its own half as vague too: nothing pins w66's k, and it keeps the first pass's 0.6
    vaguer = {**first, "cells": m.assign(se_before=1e3 * m["se_before"])}
    kept = shr.second_pass_plan(sur, vaguer, phys, scales, FAC, bounds=(0.0, 100.0))
    assert kept["w66"]["unpinned"] and kept["w66"]["k"] == pytest.approx(0.6) and "fitted_on" not in kept["w66"]
    assert kept["w66"]["value"] == pytest.approx(0.6 * 1.32)
    # a kept k that a cross-fitted first pass fitted on some of w66's cells keeps those out of the judgement
    cross1 = {**vaguer, "plan": {**first["plan"], "w66": {**first["plan"]["w66"], "fitted_on": ["height_m"]}}}
    assert shr.second_pass_plan(sur, cross1, phys, scales, FAC, bounds=(0.0, 100.0))["w66"]["fitted_on"] == ["height_m"]
    # w10's and w30's gaps run against the response but vaguely (SE ×100): that is noise, not evidence for
    # the smallest step — w66 is cross-fitted on its own half instead, and gets the truth's k
    weak = {**first, "cells": m.assign(
        gap_before=np.where(m["condition"] == "w66", 1.0, -1.0) * m["gap_before"],
        se_before=np.where(m["condition"] == "w66", 1.0, 100.0) * m["se_before"])}
    weak["cells"]["gap_after"] = weak["cells"]["gap_before"] - (m["gap_before"] - m["gap_after"])
    noisy = shr.second_pass_plan(sur, weak, phys, scales, FAC, bounds=(0.0, 100.0))
    assert not noisy["w66"].get("against") and noisy["w66"]["fitted_on"], noisy["w66"]
    assert noisy["w66"]["k"] == pytest.approx(1.0, abs=2e-2)
    # the rule switched off: w66 takes the others' best k (exact here, so 1 too), pinned or not, on no own cell
    free = shr.second_pass_plan(sur, vaguer, phys, scales, FAC, bounds=(0.0, 100.0), min_evidence=0.0)
    assert "unpinned" not in free["w66"] and "fitted_on" not in free["w66"]
    assert free["w66"]["k"] == pytest.approx(1.0, abs=2e-2)


def test_an_overshoot_judged_on_the_angle_alone_sheds_its_excess_magnitude_and_keeps_its_points():
    """Angle-only physical data beyond the base's reach (the real gap of multisphere stems): the first pass ran
    the effect at k = 6 everywhere and the heaps overshot, the angle gap +9.5° → −10° (a measured response of
    +19.5° at k = 6). One value everywhere shows no curvature, so the second pass takes the secant: the k that
    makes the other conditions' +9.5° gap vanish, 6 · 9.5 / 19.5; and because the angle is what was judged,
    the angle change of that smaller k is the measured response's (−10°), not the signature's slope (which put
    the first pass at k = 6): it cancels the measured miss, and the calibrated points stay where they were."""
    sur = att.LocalSurrogate(J=J_TRUE, S=S_TRUE, S_se=S_TRUE * 0, noise=NOISE, base=pd.Series(0.0, index=OBS))
    conds = ["w10", "w30", "w50", "w66"]
    x0 = [0.3, -0.2, 0.1]
    cells = pd.DataFrame([{"condition": c, "observable": "angle_deg", "gap_before": 9.5, "se_before": 1.0,
                           "gap_after": -10.0, "se_after": 1.0} for c in conds])
    phys = pd.DataFrame([{"condition": c, "observable": "angle_deg", "mean": 33.0, "sd": 1.0, "n": 20} for c in conds])
    after = phys.assign(mean=43.0, n=1)
    first = {"effect": "plate_friction", "cells": cells, "after": after,
             "plan": {c: {"coded": x0, "value": 6.0, "k": 6.0} for c in conds}}
    plan = shr.second_pass_plan(sur, first, phys, {"plate_friction": {}}, FAC, bounds=(0.0, 6.0))
    assert set(plan) == set(conds)
    for c in conds:
        assert plan[c]["curvature"] == 0.0
        assert plan[c]["k"] == pytest.approx(6.0 * 9.5 / 19.5, abs=2e-3)
        np.testing.assert_allclose(plan[c]["coded"], x0, atol=1e-3)
    # judged on the held-out observables instead (no angle cell), the signature's slope steps the points
    held = {**first, "cells": cells.assign(observable="height_m", se_before=NOISE["height_m"])}
    moved = shr.second_pass_plan(sur, held, phys, {"plate_friction": {}}, FAC, bounds=(0.0, 6.0))
    dt = -10.0 - S_TRUE.loc["angle_deg", "plate_friction"] * (moved["w10"]["value"] - 6.0)
    jt = J_TRUE.loc["angle_deg"].to_numpy()
    assert float(jt @ (np.asarray(moved["w10"]["coded"]) - x0)) == pytest.approx(dt, abs=1e-6)


def _centre_points(case, conds) -> pd.DataFrame:
    """Each condition's verified point at the factors' centre."""
    return pd.DataFrame([{"condition": c, **{f.name: f.center for f in case.factors}} for c in conds])


#: the base model's heap at the factors' centre, as the stand-in simulator of these tests makes it
BASE_HEAP = {"angle_deg": 30.0, "height_m": 0.05, "base_diameter_m": 0.2, "toe_angle_deg": 25.0,
             "apex_angle_deg": 30.0}


@dataclasses.dataclass(frozen=True)
class _LinearHeaps:
    """The stand-in's response for the diagnosis' campaign tests: ``BASE_HEAP + J_TRUE·x + S_TRUE·v`` (x the
    coded factors; v each effect's value in force, read off the case the run is made of against the case
    without effects: cohesion per 10⁴ J/m³, the stem–plate friction added, the density's fraction added)."""

    base: object

    def __call__(self, case, factors):
        x = np.array([(float(factors[f.name]) - f.center) / f.half_range for f in case.factors])
        v = {"cohesion": (case.simulation.cohesion_energy_density - self.base.simulation.cohesion_energy_density) / 1e4,
             "plate_friction": case.plate.friction - self.base.plate.friction,
             "density": case.material.density / self.base.material.density - 1.0}
        y = (pd.Series(BASE_HEAP)[OBS].to_numpy() + J_TRUE.to_numpy() @ x
             + S_TRUE[list(v)].to_numpy() @ np.array(list(v.values())))
        return dict(zip(OBS, y))


def _stand_in(case, noise: float = 1.0, **kw) -> AnalyticSimulator:
    """The analytic stand-in simulator of ``case`` with ``noise`` × the heap noise of the synthetic signatures."""
    return AnalyticSimulator(_LinearHeaps(case), noise_sd=dict(zip(OBS, noise * NOISE)), **kw)


def _reverify_tables(case, conds):
    """A verification (two runs per condition of the angle and the heap height), "physical" data 10 % above
    it, and the verified points at the centre: the inputs of a re-verification on the tiny case."""
    sims = pd.DataFrame([{"condition": c, "observable": o, "mean": m, "sd": s, "n": 2} for c in conds
                         for o, m, s in (("angle_deg", 20.0, 1.0), ("height_m", 0.03, 0.005))])
    return sims, sims.assign(mean=sims["mean"] * 1.1), _centre_points(case, conds)


def test_base_pass_recalibrates_the_base_on_its_measured_angle_miss(tiny_case_dir, tmp_path):
    """The fair "before" of a second pass, on the tiny case (the stand-in simulator): each condition's base
    point is stepped along J by the verification's measured angle miss (inside the searched region), run,
    and compared with the physical data on the held-out observables only."""
    case = load_case(tiny_case_dir)
    conds = ["low", "high"]
    miss = {"low": 2.0, "high": -40.0}  # the second lands outside the searched region: clipped
    J = J_TRUE.copy()
    J.columns = [f"{f.name}_coded" for f in case.factors]
    sur = att.LocalSurrogate(J=J, S=S_TRUE, S_se=S_TRUE * 0, noise=NOISE, base=pd.Series(0.0, index=OBS))
    sims = pd.DataFrame([{"condition": c, "observable": "angle_deg", "mean": 20.0, "sd": 1.0, "n": 2} for c in conds])
    phys = pd.DataFrame([{"condition": c, "observable": o, "mean": 20.0 + miss[c] if o == "angle_deg" else 0.03,
                          "sd": 1.0 if o == "angle_deg" else 0.005, "n": 2} for c in conds
                         for o in ("angle_deg", "height_m")])
    sim = runs_mod.SimulationBudget(case, tmp_path, 10, seed=5, simulator=_stand_in(case))
    coded = {c: np.zeros(3) for c in conds}  # the verified points, coded: the centre
    rv = rev.Reverification(case, sim, sur, {}, None, phys, conds, {}, list(J.columns), [], 1)
    before, n, stepped = rv.base_pass(coded, sims)
    assert n == 2 and sim.used == 2 and set(before["condition"]) == set(conds)
    assert json.loads((tmp_path / sim.SEEDS).read_text()) == {"5": {"B01-base-pass2-1": 0, "B02-base-pass2-1": 1}}
    done = pd.read_csv(tmp_path / "results_recalibrated_base_pass2.csv").set_index("sim_id")
    jt = J.loc["angle_deg"].to_numpy()
    box = search_box(case)
    for i, c in enumerate(conds):
        x = done.loc[f"B{i + 1:02d}-base-pass2-1", list(J.columns)].to_numpy(float)
        np.testing.assert_allclose(x, att.recalibrated_point(sur, np.zeros(3), miss[c], list(J.columns), box=box),
                                   atol=1e-9)
        np.testing.assert_allclose(stepped[c], x, atol=1e-9)
        assert np.all(np.abs(x) <= box + 1e-12)
    reach = float(np.abs(jt).sum() * box)  # "low" met; "high" as near as the box allows (within 0.5 % of reach)
    assert jt @ stepped["low"] == pytest.approx(2.0) and jt @ stepped["high"] == pytest.approx(-reach, abs=0.01 * reach)
    after = before.assign(mean=lambda t: t["mean"] + 0.01)
    pool = {"sim_noise": pd.Series({"angle_deg": 1.0, "height_m": 0.005}), "sim_noise_df": 4.0}  # one run each
    cmp = rev._compare(phys, before, after, pool)
    assert set(cmp["cells"]["observable"]) == {"height_m"} and "structural_shrinkage" in cmp


def test_pooled_summaries_are_those_of_all_the_runs_at_once():
    rng = np.random.default_rng(3)
    rows = pd.DataFrame({"condition": ["a"] * 5 + ["b"] * 3 + ["c"], "angle_deg": rng.normal(20, 2, 9),
                         "height_m": rng.normal(0.05, 0.01, 9)})
    first, more = [0, 1, 5, 8], [2, 3, 4, 6, 7]  # c only in the first
    pooled = ov.pool_summaries(ov.summarize_replicates(rows.iloc[first]), ov.summarize_replicates(rows.iloc[more]))
    key = ["condition", "observable"]
    pd.testing.assert_frame_equal(pooled.sort_values(key).reset_index(drop=True),
                                  ov.summarize_replicates(rows).sort_values(key).reset_index(drop=True),
                                  check_dtype=False)


def test_an_inconclusive_reverification_is_topped_up_at_its_own_points(tiny_case_dir, tmp_path):
    """On the tiny case (the stand-in simulator): an inconclusive re-verification runs as many runs again of
    the effect at its plan and of the base model at the points its "before" ran at, pools them with the
    first runs and is judged again on all of them."""
    from cotton_calib.diagnosis.effects import CATALOGUE

    case = load_case(tiny_case_dir)
    conds = ["low", "high"]
    phys = pd.DataFrame([{"condition": c, "observable": o, "mean": m, "sd": sd, "n": 4} for c in conds
                         for o, m, sd in (("angle_deg", 20.0, 1.0), ("height_m", 0.03, 0.005))])
    first = pd.DataFrame([{"condition": c, "observable": o, "mean": m, "sd": 0.0, "n": 1} for c in conds
                          for o, m in (("angle_deg", 19.0), ("height_m", 0.025))])
    plan = {c: {"coded": [0.0, 0.0, 0.0], "value": 0.2, "k": 0.2} for c in conds}
    r = {"effect": "density", "plan": plan, "after": first, "simulations": 2, "tag": "",
         "structural_shrinkage": 0.3, "structural_shrinkage_ci": [-0.2, 0.8]}
    assert shr.inconclusive(r) and not shr.inconclusive({**r, "structural_shrinkage_ci": [-0.9, 0.4]})
    pool = {"sim_noise": pd.Series({"angle_deg": 1.0, "height_m": 0.005}), "sim_noise_df": 4.0}
    sim = runs_mod.SimulationBudget(case, tmp_path, 4, seed=5, simulator=_stand_in(case))
    rv = rev.Reverification(case, sim, None, {}, None, phys, conds, {}, FAC, [CATALOGUE["density"]], 1, pool=pool)
    out = rv.top_up(r, {c: np.zeros(3) for c in conds}, first)
    assert sim.used == 4
    seeds = json.loads((tmp_path / sim.SEEDS).read_text())["5"]
    assert set(seeds) == {"X01-density-more-2", "X02-density-more-2", "B01-base-more-2", "B02-base-more-2"}
    ran = {r["sim_id"]: r for r in sim.rows}
    assert ran["X01-density-more-2"]["magnitude"] == pytest.approx(0.2)  # the effect at its plan's value
    assert ran["B01-base-more-2"].get("effect", "base") == "base"
    both = out["after"][out["after"]["observable"].isin(["angle_deg", "height_m"])]
    assert len(both) == 4 and set(both["n"]) == {2}  # the first run and the new one, per condition and observable
    assert out["topped_up"] == {"runs_per_condition": 2, "before": {"structural_shrinkage": 0.3,
                                                                    "structural_shrinkage_ci": [-0.2, 0.8],
                                                                    "simulations": 2}}
    assert out["simulations"] == 6 and "structural_shrinkage" in out and out["plan"] == plan
    assert set(out["cells"]["observable"]) == {"height_m"} and set(out["cells"]["n_s_before"]) == {2}
    said = attribution_sentences({"verdict": "x", "shrinkage": out})
    assert any("inconclusive at first (+30 %), so run once more at the same points: 2 runs per condition" in t
               for t in said)


def test_first_pass_aims_at_the_target_the_verification_missed(tiny_case_dir):
    """With the verification's measured angle misses the first re-verification's base point is stepped so
    that (locally) base + effect lands on the physical angle: J·(x − x_v) + S·v = miss; without them, only
    the effect's own angle change is compensated, and a condition without a miss is unchanged."""
    case = load_case(tiny_case_dir)
    conds = ["low", "high"]
    J = J_TRUE.copy()
    J.columns = [f"{f.name}_coded" for f in case.factors]
    sur = att.LocalSurrogate(J=J, S=S_TRUE, S_se=S_TRUE * 0, noise=NOISE, base=pd.Series(0.0, index=OBS))
    pts = _centre_points(case, conds)
    res = att.Attribution({"cohesion": att.EffectFit(k=0.5, fold_k=dict(zip(conds, [0.1, 0.2])))})
    scales = {"cohesion": {"low": 1.0, "high": 2.0}}
    ver = ov.Verification(pts, pd.DataFrame())
    rv = rev.Reverification(case, None, sur, res, ver, pd.DataFrame(), conds, scales, list(J.columns), [], 1)
    plain = rv.loco_plan("cohesion")
    aimed = rv.loco_plan("cohesion", misses={"low": 0.8, "high": 0.0})
    jt, s_ang = J.loc["angle_deg"].to_numpy(), S_TRUE.loc["angle_deg", "cohesion"]
    for c, miss in (("low", 0.8), ("high", 0.0)):
        assert aimed[c]["value"] == pytest.approx(plain[c]["value"])
        assert jt @ np.asarray(plain[c]["coded"]) + s_ang * plain[c]["value"] == pytest.approx(0.0, abs=1e-9)
        assert jt @ np.asarray(aimed[c]["coded"]) + s_ang * aimed[c]["value"] == pytest.approx(miss, abs=1e-9)
    assert aimed["high"]["coded"] == pytest.approx(plain["high"]["coded"])
    assert plain["low"]["value"] == pytest.approx(0.1) and plain["high"]["value"] == pytest.approx(0.4)
    # a failed condition backtracks towards the point without the miss step
    for c in conds:
        assert aimed[c]["anchor"] == pytest.approx(plain[c]["coded"])


def test_a_first_pass_fitted_beyond_the_signatures_backtracks_towards_them_in_magnitude(tiny_case_dir):
    """A magnitude fitted beyond the signature magnitudes (stem–plate friction at its bound −0.5, a
    frictionless plate that the stems slide off; the signatures ran −0.3 and +0.4) is the likelier cause of
    a failed condition than the miss step: its anchor holds the nearest signature magnitude, with the base
    stepped back for that value, so the backtrack halves the magnitude back too. A magnitude inside the
    signatures keeps its value, and its anchor is the point without the miss step, as before."""
    import dataclasses

    from cotton_calib.diagnosis.power import signature_spans
    from cotton_calib.diagnosis.effects import CATALOGUE

    case = load_case(tiny_case_dir)
    conds = ["low", "high"]
    J = J_TRUE.copy()
    J.columns = [f"{f.name}_coded" for f in case.factors]
    sur = att.LocalSurrogate(J=J, S=S_TRUE, S_se=S_TRUE * 0, noise=NOISE, base=pd.Series(0.0, index=OBS))
    res = att.Attribution({"plate_friction": att.EffectFit(k=-0.4, fold_k=dict(zip(conds, [-0.5, -0.2])))})
    phys = pd.DataFrame([{"condition": c, "observable": "angle_deg", "mean": 20.0, "sd": 1.0, "n": 2,
                          "moisture": m} for c, m in zip(conds, (10.0, 50.0))])
    pf = CATALOGUE["plate_friction"]
    assert min(pf.magnitudes) == pytest.approx(-0.3) and pf.bounds[0] == pytest.approx(-0.5)
    rv = rev.Reverification(case, None, sur, res, ov.Verification(_centre_points(case, conds), pd.DataFrame()),
                            phys, conds, {"plate_friction": {c: 1.0 for c in conds}}, list(J.columns), [pf], 1)
    plan = rv.loco_plan("plate_friction", misses={"low": 1.0, "high": 1.0})
    jt, s_ang = J.loc["angle_deg"].to_numpy(), S_TRUE.loc["angle_deg", "plate_friction"]
    low, high = plan["low"], plan["high"]
    assert low["value"] == pytest.approx(-0.5) and low["anchor_value"] == pytest.approx(-0.3)
    assert jt @ np.asarray(low["anchor"]) + s_ang * -0.3 == pytest.approx(0.0, abs=1e-9)
    assert high["value"] == pytest.approx(-0.2) and high["anchor_value"] == pytest.approx(-0.2)
    assert jt @ np.asarray(high["anchor"]) + s_ang * -0.2 == pytest.approx(0.0, abs=1e-9)
    # the magnitude is in force per condition: a moisture-scaled effect is brought inside in magnitude units
    coh = dataclasses.replace(CATALOGUE["cohesion"], magnitudes=(1.0,))
    rv.effects = [pf, coh]
    assert rv.measured_value("cohesion", 0.5, "low") == pytest.approx(0.2)  # 1.0 at 10 % moisture is 0.2
    assert rv.measured_value("cohesion", 0.1, "low") == pytest.approx(0.1)
    assert rv.measured_value("not_a_candidate", 9.0, "low") == 9.0
    # the span is that of the signature runs that completed (cohesion's jammed 6·10⁴ run is not among them)
    runs = pd.DataFrame({"effect": ["base", "cohesion", "plate_friction", "plate_friction"],
                         "magnitude": [0.0, 2e4, -0.3, 0.4]})
    assert signature_spans(runs) == {"cohesion": (2e4, 2e4), "plate_friction": (-0.3, 0.4)}
    rv.effects, rv.spans = [CATALOGUE["cohesion"]], signature_spans(runs)
    assert rv.measured_value("cohesion", 1e4, "high") == pytest.approx(1e4)  # 50 % moisture: scale 1
    assert rv.measured_value("cohesion", 5e4, "high") == pytest.approx(2e4)
    assert rv.measured_value("cohesion", -1e3, "high") == pytest.approx(0.0)


def test_simulated_heaps_are_photographed_from_every_case_azimuth(tiny_case_dir, tmp_path):
    """The simulation side of the diagnosis measures each heap from the case's azimuths over 180° (a view
    costs a second, a run a minute), unless told otherwise."""
    case = load_case(tiny_case_dir)
    n = case.measurement.azimuths
    sim = runs_mod.SimulationBudget(case, tmp_path, 1)
    assert sim.azimuths == pytest.approx([180.0 * k / n for k in range(n)]) and n >= 4
    assert runs_mod.SimulationBudget(case, tmp_path, 1, azimuths=(0.0,)).azimuths == (0.0,)



def test_a_job_keeps_its_seeds_in_its_folder_whatever_runs_before_it(tiny_case_dir, tmp_path):
    """Seeds numbered in the order the jobs run would shift every later job's seed when a larger
    verification (a larger --budget) or a pass moved in front, and re-run runs that had finished. A job keeps
    the seed index it first had in the folder, a new job takes the next unused one (no two share a seed),
    and the first run of a folder numbers in order."""
    case = load_case(tiny_case_dir)
    first = runs_mod.SimulationBudget(case, tmp_path, 10, seed=3)
    assert [first.seed_index(n) for n in ("V-1", "V-2", "X01-a-1")] == [0, 1, 2]  # in order, as before
    (tmp_path / first.SEEDS).write_text(json.dumps(first._seeds))  # what run() writes before its runs
    later = runs_mod.SimulationBudget(case, tmp_path, 10, seed=3)
    assert [later.seed_index(n) for n in ("V-3", "X01-pass2-1", "X01-a-1", "V-1")] == [3, 4, 2, 0]
    other = runs_mod.SimulationBudget(case, tmp_path, 10, seed=4)  # another campaign seed numbers on its own
    assert other.seed_index("X01-a-1") == 0

def _two_condition_step3(tiny_case_dir, tmp_path):
    """Step 3's inputs on the tiny case: a synthetic signature table (written to signature_runs.csv), the two
    wettest conditions, a verification at the base heap and "physical" data off it by cohesion's gaps (k 2)."""
    rng = np.random.default_rng(11)
    runs = _runs(rng)
    case = load_case(tiny_case_dir)
    for f in case.factors:
        runs[f.name] = f.center + runs[f"{f.name}_coded"] * f.half_range
    runs.to_csv(tmp_path / "signature_runs.csv", index=False)
    conds = {t.condition: t.moisture for t in case.targets[2:]}
    gaps = _gaps(rng, "cohesion", k=2.0)
    gaps = gaps[gaps["condition"].isin(["w50", "w66"])]
    gaps["condition"] = gaps["condition"].map(dict(zip(["w50", "w66"], conds)))
    base = {"angle_deg": 30.0, "height_m": 0.05, "base_diameter_m": 0.2, "toe_angle_deg": 25.0,
            "apex_angle_deg": 30.0}
    ver = pd.DataFrame([{"condition": g.condition, "observable": g.observable, "mean": base[g.observable],
                         "sd": float(NOISE[g.observable]) * 2, "n": 8} for g in gaps.itertuples()])
    phys = ver.assign(mean=ver["mean"] + gaps["gap"].to_numpy(), moisture=ver["condition"].map(conds))
    return case, runs, gaps, ver, phys, conds


def test_a_reverification_is_judged_against_the_base_stepped_by_the_same_miss(tiny_case_dir, tmp_path):
    """Step 3 end to end on the tiny case (the stand-in simulator; a synthetic signature table and
    verification, two conditions, one run per verification): the base model is re-run stepped by the
    verification's measured angle miss, each re-verified candidate is aimed at the same miss, and its
    held-out gap is compared with the stepped base model's runs, not with the verification's."""
    case, runs, gaps, ver, phys, conds = _two_condition_step3(tiny_case_dir, tmp_path)
    pts = _centre_points(case, conds)
    out = runs_mod.attribute_case(case, phys, ov.Verification(pts, ver), None, tmp_path / "o",
                                  runs_mod.DiagnosisSettings(budget=8, seed=3, reps_verify=1, n_boot=20),
                                  signatures=tmp_path / "signature_runs.csv", simulator=_stand_in(case))
    # the synthetic signatures name cohesion; the stand-in's heaps decide whether it is confirmed
    assert out["kind"] in ("identified", "unexplained") and out["shrinkage"]["effect"] == "cohesion"
    miss = phys[phys["observable"] == "angle_deg"].set_index("condition")["mean"] - 30.0
    assert out["base_pass"]["angle_miss"] == pytest.approx(miss.to_dict())
    done = pd.read_csv(tmp_path / "o" / "signature_runs" / "results_recalibrated_base_pass1.csv")
    assert sorted(done["sim_id"]) == ["B01-base-pass1-1", "B02-base-pass1-1"]
    sur = att.local_linear_surrogate(runs, FAC, OBS)
    jt = sur.J.loc["angle_deg", FAC].to_numpy(float)
    shr = out["shrinkage"]
    assert shr["before"] == "base re-calibrated" and out["simulations"] <= 8
    # the re-verification's gap before is the stepped base model's runs, not the verification's
    base_runs = runs_mod._read_csv(tmp_path / "o" / "signature_runs" / "results_recalibrated_base_pass1.csv")
    assert len(base_runs) == 2
    cells = shr["cells"]
    vgap = gaps.set_index(["condition", "observable"])["gap"]
    assert not np.allclose(cells["gap_before"].to_numpy(float),
                           [vgap[(c, o)] for c, o in zip(cells["condition"], cells["observable"])])
    if "first_pass" not in shr:  # the first pass is the verdict's: its points aimed at the miss
        s_ang = float(sur.S.loc["angle_deg", "cohesion"])
        for c, p in shr["plan"].items():
            assert jt @ np.asarray(p["coded"]) + s_ang * p["value"] == pytest.approx(miss[c], abs=1e-6)


def test_a_kept_signature_table_is_read_for_the_chosen_candidates_only(tiny_case_dir, tmp_path):
    """``diagnose --effects X --signatures kept.csv`` (what the verdict's "Next" line advises for a ranked
    candidate never re-verified): the kept table's runs of the other effects stay out of the fit, so X alone
    is ranked and re-verified — not a candidate the user left out."""
    from cotton_calib.diagnosis.effects import CATALOGUE

    case, runs, gaps, ver, phys, conds = _two_condition_step3(tiny_case_dir, tmp_path)
    settings = runs_mod.DiagnosisSettings(budget=8, seed=3, reps_verify=1, n_boot=20,
                                          effects=(CATALOGUE["plate_friction"],))
    out = runs_mod.attribute_case(case, phys, ov.Verification(_centre_points(case, conds), ver), None,
                                  tmp_path / "o", settings, signatures=tmp_path / "signature_runs.csv",
                                  simulator=_stand_in(case))
    assert out["ranking"] == ["plate_friction"], out.get("ranking")
    assert out["shrinkage"]["effect"] == "plate_friction"


def test_a_reverification_the_solver_cannot_run_backtracks_halfway_to_the_unstepped_point(tiny_case_dir, tmp_path):
    """A stepped point where every run fails (here: restitution 0, which this case's bounds allow and the
    stand-in, like LIGGGHTS, rejects — a recorded failure, like the jam of cohesive stems at the box corner)
    is re-run once halfway back towards its un-stepped point; a condition whose runs succeed is not re-run."""
    from cotton_calib.case import MIN_RESTITUTION
    from cotton_calib.diagnosis.effects import CATALOGUE

    def jams(case, factors):
        e = factors["restitution"]
        return f"solver error: restitution = {e:g}; allowed: > {MIN_RESTITUTION:g}" if e <= MIN_RESTITUTION else None

    case = load_case(tiny_case_dir)
    e = dataclasses.replace(case.factors[0], bounds=(0.0, 1.0), min_exclusive=False)
    case = case.with_changes(factors=(e, *case.factors[1:]))
    conds = ["low", "high"]
    sims, phys, pts = _reverify_tables(case, conds)
    plan = {"low": {"coded": [-7.0, 0.0, 0.0], "value": 0.2, "k": 0.2},
            "high": {"coded": [0.5, 0.0, 0.0], "value": 0.0, "k": 0.0}}
    # the anchor of a second pass: the first pass's plan, with its (smaller) magnitude
    anchor = {"low": {"coded": [6.0, 0.0, 0.0], "value": 0.1}, "high": {"coded": [0.0, 0.0, 0.0]}}
    sim = runs_mod.SimulationBudget(case, tmp_path, 10, seed=5, simulator=_stand_in(case, fails=jams))
    rv = rev.Reverification(case, sim, None, None, ov.Verification(pts, sims), phys, conds, {}, FAC,
                            list(CATALOGUE.values()), 1)
    out = rv.run_effect("plate_friction", plan=plan, anchor=anchor)
    first = pd.read_csv(tmp_path / "results_shrinkage_plate_friction.csv").set_index("sim_id")
    assert first.loc["X01-plate_friction-1", "status"] == "failed" and "restitution" in first.loc[
        "X01-plate_friction-1", "reason"]
    bt = pd.read_csv(tmp_path / "results_shrinkage_plate_friction-backtrack.csv")
    assert list(bt["sim_id"]) == ["X01-plate_friction-bt-1"] and bt.loc[0, "status"] == "ok"
    assert out["plan"]["low"]["backtracked"] and out["plan"]["low"]["coded"] == pytest.approx([-0.5, 0.0, 0.0])
    assert out["plan"]["low"]["value"] == pytest.approx(0.15) and out["plan"]["low"]["k"] == pytest.approx(0.15)
    bt_row = next(r for r in sim.rows if r["sim_id"] == "X01-plate_friction-bt-1")
    assert bt_row["magnitude"] == pytest.approx(0.15)  # it ran with the halved-back stem–plate friction
    assert "backtracked" not in out["plan"]["high"] and sim.used == 3
    assert set(out["after"]["condition"]) == set(conds) and "structural_shrinkage" in out


class _ScriptedReverification(rev.Reverification):
    """A Reverification whose runs are scripted (which outcome a real run gives cannot be chosen): each
    first pass returns its held-out cells, a second pass (``plan`` given) meets the physical heights. It
    records the order of the passes and spends the budget as the real runs would; the planning and the
    judging of the second pass (second_pass_plan, _compare) are the real code."""

    def __init__(self, *a, outcomes: dict, **kw):
        super().__init__(*a, **kw)
        self.outcomes, self.calls = outcomes, []

    def _after(self, height):
        return pd.DataFrame([{"condition": c, "observable": o, "mean": m, "sd": s, "n": self.reps} for c in self.conds
                             for o, m, s in (("angle_deg", 30.0, 1.0), ("height_m", height(c), 0.002))])

    def run_effect(self, effect, plan=None, tag="", misses=None, before=None, anchor=None):
        self.calls.append(effect + tag)
        self.sim.used += len(self.conds) * self.reps
        if plan is not None:  # the second pass: the physical heights
            after = self._after(lambda c: self.phys_h[c])
            return {"effect": effect, "plan": plan, "simulations": len(self.conds) * self.reps, "after": after,
                    "magnitude": 0.0, **rev._compare(self.physical, self.verification.sims, after, self.pool)}
        shrink, ci, response = self.outcomes[effect]
        b = {c: self.phys_h[c] - self.base_h for c in self.conds}  # the held-out gap before
        cells = pd.DataFrame([{"condition": c, "observable": "height_m", "gap_before": b[c], "se_before": 0.001,
                               "gap_after": b[c] - response * b[c], "se_after": 0.001} for c in self.conds])
        plan = {c: {"coded": [0.0, 0.0, 0.0], "value": 0.6 * self.scales[effect][c], "k": 0.6} for c in self.conds}
        return {"effect": effect, "magnitude": 0.6, "simulations": len(self.conds) * self.reps, "plan": plan,
                "cells": cells, "structural_shrinkage": shrink, "structural_shrinkage_ci": ci,
                "after": self._after(lambda c: self.phys_h[c] - (1 - response) * b[c])}

    def top_up(self, r, before_points, before_sims):
        self.calls.append(r["effect"] + "-more")
        self.sim.used += 2 * len(self.conds) * self.reps
        assert set(before_points) == set(self.conds) and before_sims is self.verification.sims
        return {**r, "structural_shrinkage": 0.7, "structural_shrinkage_ci": [0.2, 1.0],
                "topped_up": {"runs_per_condition": 2 * self.reps, "before": {}}}

    def base_pass(self, points, sims, tag="pass2"):
        self.calls.append("base-" + tag)
        self.sim.used += len(self.conds) * self.reps
        return self._after(lambda c: self.base_h), len(self.conds) * self.reps, points


@pytest.mark.parametrize("budget, top_up, order", [
    (3 + 6, True, ["cohesion", "cohesion-more"]),  # inconclusive, budget left: run again at its points
    (3 + 5, True, ["cohesion"]),  # not enough left for the effect and its "before" again
    (3 + 6, False, ["cohesion"]),
])
def test_an_inconclusive_best_is_topped_up_when_the_budget_allows(tiny_case_dir, budget, top_up, order):
    """The last use of the budget: a best re-verification still neither confirmed nor refuted is run once
    more at its own points (effect and base model), and the verdict rests on all its runs."""
    case = load_case(tiny_case_dir)
    conds = ["w10", "w30", "w66"]
    scales = {"cohesion": {c: MOIST[c] / 50.0 for c in conds}}
    sur = att.LocalSurrogate(J=J_TRUE, S=S_TRUE, S_se=S_TRUE * 0, noise=NOISE, base=pd.Series(0.0, index=OBS))
    base_h = 0.030
    phys_h = {c: base_h + 0.005 * scales["cohesion"][c] for c in conds}
    sims = pd.DataFrame([{"condition": c, "observable": o, "mean": m, "sd": sd, "n": 2} for c in conds
                         for o, m, sd in (("angle_deg", 30.0, 1.0), ("height_m", base_h, 0.002))])
    phys = pd.DataFrame([{"condition": c, "observable": o, "mean": m, "sd": sd, "n": 4} for c in conds
                         for o, m, sd in (("angle_deg", 30.0, 1.0), ("height_m", phys_h[c], 0.002))])
    v = {"kind": "identified", "effect": "cohesion", "verdict": "cohesion explains 60 %", "ranking": ["cohesion"],
         "effects": {"cohesion": {"explained": 0.6, "p_first": 0.9}}}
    rv = _ScriptedReverification(case, runs_mod.SimulationBudget(case, Path("."), budget), sur, {},
                                 ov.Verification(_centre_points(case, conds), sims), phys, conds, scales, FAC, [], 1,
                                 points={c: np.zeros(3) for c in conds},
                                 outcomes={"cohesion": (0.3, [-0.2, 0.7], 0.3)})
    rv.base_h, rv.phys_h = base_h, phys_h
    out = rev.reverify(rv, v, {"cohesion": (0.0, 100.0)}, ["height_m"], second_pass=False, miss_step=False,
                       top_up=top_up)
    assert rv.calls == order
    assert out["shrinkage"]["confirmed"] is (len(order) == 2)  # the scripted top-up confirms it


@pytest.mark.parametrize("response, shrink, ci, order", [
    (2.5, -1.5, [-2.5, -0.6], ["cohesion", "cohesion-pass2", "base-pass2"]),  # overshot: its second pass first
    # crossed the targets in most conditions, one too small to tell: a CI spanning 0 still reads as an overshoot
    (1.8, 0.2, [-0.4, 0.6], ["cohesion", "cohesion-pass2", "base-pass2"]),
    (-1.0, -1.0, [-1.5, -0.5], ["cohesion", "density"]),  # the wrong way everywhere: the contender goes
    (0.3, 0.3, [-0.2, 0.7], ["cohesion", "density"]),  # inconclusive: the contender goes, as before
])
def test_a_best_candidate_that_overshot_has_its_second_pass_before_the_contenders(tiny_case_dir, response,
                                                                                  shrink, ci, order):
    """Plate friction −0.3, as the blind benchmark found it: the best candidate, re-verified at a fitted
    magnitude beyond what the heaps can take, made the held-out gap measurably worse (CI wholly below 0) while its measured
    response ran along the gaps — right effect, too much of it. Or, as flat ends on the real gap, the gaps
    crossed 0 in most conditions though the few cells' CI spans 0. Its second pass (re-fitted on that
    response) runs before the contender, which would use up its budget. A first pass that moved the heaps the wrong
    way, or that is merely unconfirmed, leaves the order as it was: contenders first."""
    case = load_case(tiny_case_dir)
    conds = ["w10", "w30", "w66"]
    scales = {e: {c: MOIST[c] / 50.0 for c in conds} for e in ("cohesion", "density")}
    sur = att.LocalSurrogate(J=J_TRUE, S=S_TRUE, S_se=S_TRUE * 0, noise=NOISE, base=pd.Series(0.0, index=OBS))
    base_h = 0.030
    phys_h = {c: base_h + 0.005 * scales["cohesion"][c] for c in conds}  # the gap grows with moisture
    sims = pd.DataFrame([{"condition": c, "observable": o, "mean": m, "sd": sd, "n": 2} for c in conds
                         for o, m, sd in (("angle_deg", 30.0, 1.0), ("height_m", base_h, 0.002))])
    phys = pd.DataFrame([{"condition": c, "observable": o, "mean": m, "sd": sd, "n": 4} for c in conds
                         for o, m, sd in (("angle_deg", 30.0, 1.0), ("height_m", phys_h[c], 0.002))])
    v = {"kind": "identified", "effect": "cohesion", "verdict": "cohesion explains 60 %",
         "ranking": ["cohesion", "density"],
         "effects": {"cohesion": {"explained": 0.6, "p_first": 0.5}, "density": {"explained": 0.55, "p_first": 0.4}}}
    budget = runs_mod.SimulationBudget(case, Path("."), 3 + 6 + 1)  # room for one pass and a second, or two passes
    rv = _ScriptedReverification(case, budget, sur, {}, ov.Verification(_centre_points(case, conds), sims), phys,
                                 conds, scales, FAC, [], 1, points={c: np.zeros(3) for c in conds},
                                 outcomes={"cohesion": (shrink, ci, response), "density": (0.2, [-0.3, 0.6], 0.2)})
    rv.base_h, rv.phys_h = base_h, phys_h
    out = rev.reverify(rv, v, {"cohesion": (0.0, 100.0), "density": (-1.0, 1.0)}, ["height_m"], miss_step=False)
    assert rv.calls == order
    assert rev.overshot({"structural_shrinkage_ci": ci}) is (ci[1] < 0)  # the CI rule alone
    if "cohesion-pass2" in order:  # the second pass replaced the first and is judged on its own base
        sec = out["shrinkage"]
        assert sec["first_pass"]["structural_shrinkage"] == shrink and sec["before"] == "base re-calibrated"
        assert sec["structural_shrinkage"] > 0.5
        assert all(p["k"] == pytest.approx(0.6 / response, abs=0.01) for p in sec["plan"].values())  # 1/response of it
        assert sec["effect"] == "cohesion" and sec["confirmed"] and "reverified" not in out  # density never ran


class _ExactReverification(rev.Reverification):
    """Runs that return the model's exact response: the effect at its plan's value on top of the base."""

    def _sims(self, value):
        return pd.DataFrame([{"condition": c, "observable": o, "n": 2, "sd": float(NOISE[o]),
                              "mean": self.base_means[o] + self.resp[o] * value(c)} for c in self.conds for o in OBS])

    def run_effect(self, effect, plan=None, tag="", misses=None, before=None, anchor=None):
        after = self._sims(lambda c: plan[c]["value"] if c in plan else 0.0)
        return {"effect": effect, "plan": plan, "simulations": 2 * len(plan), "after": after, "magnitude": 1.0,
                **self.judge(plan, self.verification.sims, after)}

    def base_pass(self, points, sims, tag="pass2"):
        return self._sims(lambda c: 0.0), 2 * len(self.conds), points


def test_a_cross_fitted_second_pass_is_judged_without_the_cells_it_was_fitted_on(tiny_case_dir):
    """Cohesion acting at w66 only: w10's and w30's gaps cannot pin its magnitude there, so the second pass
    fits w66's k on half of w66's own held-out cells, and is judged at w66 on the other half alone — its
    re-calibrated base too — so no judged cell was fitted on."""
    case = load_case(tiny_case_dir)
    conds = ["w10", "w30", "w66"]
    scales = {"cohesion": {"w10": 0.002, "w30": 0.006, "w66": 1.32}}
    sur = att.LocalSurrogate(J=J_TRUE, S=S_TRUE, S_se=S_TRUE * 0, noise=NOISE, base=pd.Series(0.0, index=OBS))
    R, _ = sur.recalibrated()
    resp = R["cohesion"].reindex(OBS).fillna(0.0)
    base_means = pd.Series([30.0, 0.03, 0.25, 20.0, 25.0], index=OBS)
    phys = pd.DataFrame([{"condition": c, "observable": o, "n": 4, "sd": float(NOISE[o]),
                          "mean": base_means[o] + (resp[o] * scales["cohesion"][c] if o != "angle_deg" else 0.0)}
                         for c in conds for o in OBS])
    rv = _ExactReverification(case, runs_mod.SimulationBudget(case, Path("."), 100), sur, {},
                              ov.Verification(_centre_points(case, conds), pd.DataFrame()), phys, conds, scales, FAC,
                              [], 2, points={c: np.zeros(3) for c in conds})
    rv.base_means, rv.resp = base_means, resp.where(resp.index != "angle_deg", 0.0)
    rv.verification = ov.Verification(_centre_points(case, conds), rv._sims(lambda c: 0.0))
    first_plan = {c: {"coded": [0.0, 0.0, 0.0], "value": 0.4 * s_, "k": 0.4} for c, s_ in scales["cohesion"].items()}
    first = rv.run_effect("cohesion", plan=first_plan)  # the first pass: 0.4 of the truth everywhere
    r2 = rev._second_pass(rv, first, {"cohesion": (0.0, 100.0)}, rv.points, None)
    fitted = r2["fitted_cells"]["w66"]
    assert set(r2["fitted_cells"]) == {"w66"} and 0 < len(fitted) < len(OBS) - 1
    assert r2["plan"]["w66"]["k"] == pytest.approx(1.0, abs=0.05)  # fitted on w66's own half: the truth
    judged = set(zip(r2["cells"]["condition"], r2["cells"]["observable"]))
    w66 = {o for c, o in judged if c == "w66"}
    assert w66 and not w66 & set(fitted) and w66 | set(fitted) == set(OBS[1:])
    assert {o for c, o in judged if c == "w10"} == set(OBS[1:])  # the other conditions keep every cell
    assert r2["structural_shrinkage"] > 0.9  # judged on the unfitted half, the truth removes the gap


def test_a_second_pass_that_lost_a_condition_is_not_judged_on_the_rest():
    """The second pass replaces the first only where it covers every condition the first had: a condition
    lost (its runs all failed, even backtracked) is named, and a pass without any run loses them all."""
    first = {"after": pd.DataFrame({"condition": ["dry", "wet", "dry", "wet"], "observable": ["a", "a", "b", "b"]})}
    assert rev.lost_conditions(first, {"after": first["after"][first["after"]["condition"] == "dry"]}) == ["wet"]
    assert rev.lost_conditions(first, first) == []
    assert rev.lost_conditions(first, {"status": "no shrinkage simulation succeeded"}) == ["dry", "wet"]


def test_a_candidate_too_costly_to_run_is_not_reverified(tiny_case_dir, tmp_path):
    """Finer spheres cost twice over (more spheres, a shorter timestep): a re-verification whose runs would
    each cost more than ``max_cost`` base runs is reported as not re-verified and spends nothing; a contact
    effect costs what a base run costs."""
    from cotton_calib.diagnosis.effects import CATALOGUE
    from cotton_calib.sim.render import run_cost

    case = load_case(tiny_case_dir)
    conds = ["low", "high"]
    pts = _centre_points(case, conds)
    sim = runs_mod.SimulationBudget(case, tmp_path, 10)
    rv = rev.Reverification(case, sim, None, None, ov.Verification(pts, pd.DataFrame()), pd.DataFrame(), conds,
                            {}, FAC, list(CATALOGUE.values()), 1, max_cost=2.0)
    plan = {c: {"coded": [0.0, 0.0, 0.0], "value": -0.4, "k": -0.4} for c in conds}
    finer = rv.cost_ratio(CATALOGUE["sphere_resolution"], plan)
    x = {f.name: f.center for f in case.factors}
    assert finer == pytest.approx(run_cost(CATALOGUE["sphere_resolution"].apply(case, -0.4), x) / run_cost(case, x))
    assert finer > 2.0
    out = rv.run_effect("sphere_resolution", plan=plan)
    assert "not re-verified" in out["status"] and "structural_shrinkage" not in out and sim.used == 0
    plate = {c: {**p, "value": 0.3, "k": 0.3} for c, p in plan.items()}
    assert rv.cost_ratio(CATALOGUE["plate_friction"], plate) == pytest.approx(1.0)


def test_the_place_of_a_candidate_too_costly_to_run_goes_to_the_next_ranked():
    ranking = ["sphere_resolution", "curvature", "size_width", "aspect_ratio"]
    assert rev.next_candidate(ranking, ["sphere_resolution"]) == "curvature"
    assert rev.next_candidate(ranking, ["sphere_resolution", "curvature", "size_width"]) == "aspect_ratio"
    assert rev.next_candidate(ranking, ranking) is None


def test_the_conclusion_names_every_candidates_unused_or_stepped_down_second_pass():
    """Not only the candidate shown as the shrinkage: each re-verified one whose second pass was not used (and
    why) or took the smallest step at a condition is named in the conclusion's text."""
    unused = {"effect": "lift_speed", "second_pass": {"used": False, "lost_conditions": ["moisture 30%"],
                                                      "against": ["moisture 10%"]}}
    text = second_pass_sentences(unused)
    assert len(text) == 2 and "moisture 10%" in text[0] and "smallest step" in text[0]
    assert "lift_speed" in text[1] and "moisture 30%" in text[1] and "not used" in text[1]
    assert second_pass_sentences({"effect": "cohesion", "against": ["w66"], "first_pass": {}})[0].startswith(
        "Second pass of cohesion: at w66")
    assert "limit 4" in second_pass_sentences({"effect": "x", "second_pass": {"status": "not re-verified: limit 4×"}})[0]
    kept = second_pass_sentences({"effect": "cohesion", "unpinned": ["moisture 66%"], "first_pass": {}})
    assert len(kept) == 1 and "at moisture 66%" in kept[0] and "kept the first pass's magnitude" in kept[0]
    carried = second_pass_sentences({"effect": "cohesion", "unpinned": ["w66"], "first_pass": {},
                                     "fitted_cells": {"w66": ["height_m"], "w30": ["apex_angle_deg"]}})
    assert len(carried) == 2 and carried[0].startswith("Second pass of cohesion: at w30") and "w66" not in carried[0]
    assert "kept the first pass's magnitude" in carried[1] and "the first pass was cross-fitted" in carried[1]
    cross = second_pass_sentences({"effect": "cohesion", "fitted_cells": {"moisture 66%": ["height_m", "toe_angle_deg"]}})
    assert len(cross) == 1 and "at moisture 66%" in cross[0] and "(height_m, toe_angle_deg)" in cross[0]
    assert "left out of its judgement" in cross[0] and cross[0].startswith("Re-verification of cohesion")
    assert second_pass_sentences({"effect": "cohesion", "fitted_cells": {"w66": ["height_m", "toe_angle_deg"]},
                                  "first_pass": {}})[0].startswith("Second pass of cohesion: at w66")
    assert second_pass_sentences({"effect": "aspect_ratio", "structural_shrinkage": 0.6}) == []


def test_a_candidate_too_costly_to_reverify_gives_its_place_to_the_next_ranked(tiny_case_dir, tmp_path):
    """reverify() end to end on the tiny case (the stand-in simulator, costing its runs as LIGGGHTS would):
    the prediction's only contender (finer spheres at −0.6, ≈ 30× a base run) is skipped for cost without a
    run and named in ``not_reverified``; its place goes to the best-ranked effect not yet tried (density),
    which is re-run and compared."""
    from cotton_calib.diagnosis.effects import CATALOGUE
    from cotton_calib.sim.render import run_cost

    case = load_case(tiny_case_dir)
    conds = ["dry", "wet"]
    sims, phys, pts = _reverify_tables(case, conds)
    obs, effs = ["angle_deg", "height_m"], ["sphere_resolution", "density", "cohesion"]
    sur = att.LocalSurrogate(J=pd.DataFrame([[1.0, 0.5, 2.0], [0.002, 0.001, 0.004]], index=obs, columns=FAC),
                             S=pd.DataFrame([[-2.0, 0.5, 1e-4], [0.01, 0.001, 1e-7]], index=obs, columns=effs),
                             S_se=pd.DataFrame(0.0, index=obs, columns=effs), noise=pd.Series([1.0, 0.005], index=obs),
                             base=pd.Series([20.0, 0.03], index=obs))
    res = att.Attribution({e: att.EffectFit(k=k) for e, k in (("sphere_resolution", -0.6), ("density", 0.5),
                                                              ("cohesion", 2e4))})
    v = {"kind": "unexplained", "ranking": ["sphere_resolution", "density", "cohesion"],
         "effects": {"sphere_resolution": {"explained": 0.4, "p_first": 0.9},
                     "density": {"explained": 0.1, "p_first": 0.05}, "cohesion": {"explained": 0.0, "p_first": 0.05}}}
    sim = runs_mod.SimulationBudget(case, tmp_path, 6, seed=7, simulator=_stand_in(case, costs=run_cost))
    rv = rev.Reverification(case, sim, sur, res, ov.Verification(pts, sims), phys, conds,
                            {e: {} for e in effs}, FAC, list(CATALOGUE.values()), 1)
    out = rev.reverify(rv, v, {e: (-1.0, 1e6) for e in effs}, obs, max_contenders=1, second_pass=False,
                       miss_step=False)
    assert [r["effect"] for r in out["not_reverified"]] == ["sphere_resolution"]
    assert "not re-verified" in out["not_reverified"][0]["status"] and "×" in out["not_reverified"][0]["status"]
    assert not (tmp_path / "results_shrinkage_sphere_resolution.csv").exists()
    ran = pd.read_csv(tmp_path / "results_shrinkage_density.csv")
    assert sorted(ran["sim_id"]) == ["X01-density-1", "X02-density-1"] and sim.used == 2
    assert out["shrinkage"]["effect"] == "density" and "structural_shrinkage" in out["shrinkage"]
    assert not (tmp_path / "results_shrinkage_cohesion.csv").exists()  # one replacement, not the whole ranking


ROUGH_CONDS = {"w10": 10.0, "w50": 50.0, "w66": 66.0}
ROUGH_SCALES = {e: {c: w / 50.0 for c, w in ROUGH_CONDS.items()} for e in S_TRUE.columns}


def _rough_gaps(seed, k=0.0, effect="cohesion", heaps=2, sims=2, exact=False, phys_scale=3.0):
    """Gaps of three conditions, ``heaps`` "physical" heaps and ``sims`` simulations each, the physical
    scatter ``phys_scale``× the simulation's, the base re-calibrated on the angle; ``exact``: the true means and SDs
    (the campaign's expected table) instead of a draw."""
    rng = np.random.default_rng(seed)
    jt = J_TRUE.loc["angle_deg"].to_numpy()
    P = J_TRUE.to_numpy() @ jt / (jt @ jt)
    rows = {"p": [], "s": []}
    for c, w in ROUGH_CONDS.items():
        v = S_TRUE[effect].to_numpy() * k * w / 50.0
        v = v - P * v[0]  # re-calibrated on the angle
        for i, o in enumerate(OBS):
            for side, f, shift, n in (("p", phys_scale, v[i], heaps), ("s", 1.0, 0.0, sims)):
                sd = float(NOISE[o]) * np.sqrt(2) * f
                x = rng.normal(shift, sd, n)
                mean, sd_ = (shift, sd) if exact else (x.mean(), x.std(ddof=1))
                rows[side].append({"condition": c, "observable": o, "mean": mean, "sd": sd_, "n": n})
    sim_noise = pd.Series(NOISE.to_numpy() * np.sqrt(2), index=OBS)
    return att.gaps_table(pd.DataFrame(rows["p"]), pd.DataFrame(rows["s"]), sim_noise=sim_noise, sim_noise_df=12)


def _rough_surrogate():
    return att.local_linear_surrogate(_runs(np.random.default_rng(1)), FAC, OBS)


def test_the_structural_test_holds_its_level_when_the_gap_ses_are_rough_estimates():
    """Three conditions of two "physical" heaps each, the physical scatter 3× the simulation's: the pooled
    physical SD has 3 degrees of freedom. Referred to χ², the plug-in test then finds a structural gap in
    far more than 5 % of null datasets; the calibrated one (variance estimates re-drawn in its null)
    holds the level, and still finds a real gap."""
    sur = _rough_surrogate()

    def structural(seed, k=0.0):
        g = _rough_gaps(seed, k)
        assert {"var_p", "df_p", "var_s", "df_s"} <= set(g.columns) and (g["df_p"] == 3).all()
        return att.attribute(g, sur, att.Prior(ROUGH_SCALES), NULL_1000).structural

    null = [structural(3000 + s) for s in range(160)]
    plug_in = np.mean([st.p_plugin < 0.05 for st in null])
    calibrated = np.mean([st.p < 0.05 for st in null])
    print(f"null rejection: plug-in {plug_in:.3f}, calibrated {calibrated:.3f}")
    assert plug_in > 0.12 and calibrated <= 0.08, (plug_in, calibrated)
    assert all(st.calibrated for st in null)
    gap = [structural(4000 + s, k=1.0).p < 0.05 for s in range(20)]
    print(f"power at k = 1: {np.mean(gap):.2f}")
    assert np.mean(gap) >= 0.8


# ------------------------------------------------------------------- what the structural test can detect
def test_detection_power_predicts_how_often_the_structural_test_finds_the_gap():
    """The power computed from the campaign's expected gaps table (no data, only its SEs and degrees of
    freedom) is the share of simulated campaigns whose calibrated structural test rejects — at no effect
    (the level), at a magnitude it mostly misses and at one it mostly finds."""
    from cotton_calib.diagnosis.power import power_curve

    sur = _rough_surrogate()
    curve = power_curve(_rough_gaps(0, exact=True), sur, att.Prior(ROUGH_SCALES))
    ks = [0.0, 0.25, 0.5]
    predicted = curve.power("cohesion", ks)
    assert predicted[0] < 0.09 and predicted[1] < 0.5 < predicted[2], predicted
    for k, pred in zip(ks, predicted):
        found = np.mean([att.attribute(_rough_gaps(6000 + s, k), sur, att.Prior(ROUGH_SCALES), NULL_1000).structural.p < 0.05
                         for s in range(50)])
        print(f"k = {k}: predicted power {pred:.2f}, found in {found:.2f} of the campaigns")
        assert abs(found - pred) < 0.2, (k, pred, found)


def _small_step_runs(rng, step):
    """Base runs (three replicates of the centre and the ± factor steps) and cohesion's signature from one
    run at each of ``step/2`` and ``step``: the smaller the step, the more of its fitted slope is noise."""
    runs = _runs(rng, S=S_TRUE[[]])
    rows = [{**dict(zip(FAC, np.zeros(3))), "effect": "cohesion", "magnitude": m,
             **dict(zip(OBS, S_TRUE["cohesion"].to_numpy() * m + rng.normal(0, NOISE.to_numpy())))}
            for m in (step / 2, step)]
    return pd.concat([runs, pd.DataFrame(rows)], ignore_index=True)


def test_a_noisy_signature_makes_the_power_optimistic_at_small_magnitudes_and_debiasing_errs_where_it_saturates():
    """A signature from two small-step runs is partly noise, and its estimated length |Ŝ|² is the true one
    plus that noise. Over ten such signatures (each its own runs; the true effect in the simulated campaigns'
    gaps): at a small magnitude the plug-in power overstates how often the test finds the effect and the
    power debiased for the signature's variance is nearer; where the test finds the effect every time the
    plug-in power is right and the debiased one errs low (a signature shrunk to nothing keeps its power at α)
    — why the diagnosis reports the plug-in power and flags noisy signatures by their share of noise."""
    from cotton_calib.diagnosis.power import power_curve

    sc = {"cohesion": ROUGH_SCALES["cohesion"]}
    table = _rough_gaps(0, exact=True, heaps=4, phys_scale=1.0)
    rows = {0.15: [], 0.6: []}
    shares = []
    for m in range(10):
        sur = att.local_linear_surrogate(_small_step_runs(np.random.default_rng(100 + m), 0.3), FAC, OBS)
        plug, deb = power_curve(table, sur, att.Prior(sc), noise=True), power_curve(table, sur, att.Prior(sc), debiased=True)
        shares.append(plug.share_of_noise("cohesion"))
        for k, n_camp in ((0.15, 32), (0.6, 12)):
            found = np.mean([att.attribute(_rough_gaps(5000 + 100 * m + s, k, heaps=4, phys_scale=1.0), sur,
                                           att.Prior(sc), NULL_1000).structural.p < 0.05 for s in range(n_camp)])
            rows[k].append((plug.power("cohesion", k)[0], deb.power("cohesion", k)[0], found))
    (p1, d1, f1), (p2, d2, f2) = (np.array(rows[k]).T for k in (0.15, 0.6))
    print(f"noise shares {np.round(shares, 2)}")
    print(f"k 0.15: power plug-in {p1.mean():.2f}, debiased {d1.mean():.2f}, found {f1.mean():.2f}; "
          f"k 0.6: {p2.mean():.2f}, {d2.mean():.2f}, {f2.mean():.2f}")
    assert 0.2 < np.mean(shares) < 0.8 and all(0 < x <= 1 for x in shares)
    assert p1.mean() - f1.mean() > 0.08  # optimistic at a small magnitude
    assert np.abs(d1 - f1).mean() < np.abs(p1 - f1).mean()
    assert np.abs(p2 - f2).mean() < 0.05 and d2.mean() < f2.mean() - 0.05


def test_signature_variance_matches_the_spread_of_refitted_signatures_with_correlated_noise():
    """One heap's angle and apex angle err together (correlation 0.8 here): the re-calibrated signature
    ``S[o] − P[o]·S[angle]`` then varies less than its two slopes' variances add to. Over 300 refits on
    fresh runs, signature_var's variance (residual correlation included) is the signature's spread within
    30 % (the spread itself is known to ±8 %) where the effect hardly moves the angle (density); without
    the correlation it is 1.5× or more too large on the apex. P's own noise is left out (the Jacobian's
    noise is the test's null draws' part): the more an effect moves the angle, the more of its spread that
    misses — plate friction's (1 per unit) by a fifth to a third, cohesion's (2 per unit) by half."""
    rng = np.random.default_rng(5)
    L = np.linalg.cholesky(np.array([[1, 0, 0, 0, 0.8], [0, 1, 0, 0, 0], [0, 0, 1, 0, 0], [0, 0, 0, 1, 0],
                                     [0.8, 0, 0, 0, 1]], float))

    def runs():
        r = _runs(rng)
        e = rng.standard_normal((len(r), len(OBS))) @ L.T * NOISE.to_numpy()
        x = r[FAC].to_numpy(float)
        eff = np.stack([np.where(r["effect"] == c, r["magnitude"], 0.0) for c in S_TRUE.columns], axis=1)
        r[OBS] = x @ J_TRUE.to_numpy().T + eff @ S_TRUE.to_numpy().T + e
        return r

    fits = [att.local_linear_surrogate(runs(), FAC, OBS) for _ in range(300)]
    R = np.stack([f.recalibrated()[0].loc[OBS, S_TRUE.columns].to_numpy() for f in fits])
    predicted = np.mean([f.signature_var().loc[OBS, S_TRUE.columns].to_numpy() for f in fits], axis=0)
    assert fits[0].resid_corr.loc["apex_angle_deg", "angle_deg"] > 0.5
    found = R.var(axis=0, ddof=1)
    ratio = pd.DataFrame(predicted[1:] / found[1:], index=OBS[1:], columns=S_TRUE.columns)  # angle's row: 0
    print(ratio.round(2))
    assert (abs(ratio["density"] - 1) < 0.3).all(), ratio
    assert (ratio["cohesion"] < ratio["plate_friction"]).all() and (ratio["plate_friction"] < 0.9).all()
    assert (ratio["cohesion"] < 0.6).all()
    no_corr = np.mean([dataclasses.replace(f, resid_corr=None).signature_var().loc[OBS, S_TRUE.columns].to_numpy()
                       for f in fits[:50]], axis=0)
    apex = OBS.index("apex_angle_deg")
    assert np.all(no_corr[apex] / found[apex] > 1.5)


def test_a_signature_far_above_its_noise_is_not_flagged_and_one_within_it_is():
    import dataclasses

    from cotton_calib.diagnosis.power import describe, detectable_magnitudes, power_curve

    sur = _rough_surrogate()
    var = sur.signature_var()
    assert np.allclose(var.loc["angle_deg"], 0.0)  # the target's re-calibrated entry is 0 exactly
    assert (var.drop(index="angle_deg") > 0).all().all()
    g = _rough_gaps(0, exact=True)
    assert power_curve(g, sur, att.Prior(ROUGH_SCALES), noise=True).share_of_noise("cohesion") < 0.1
    assert "†" not in describe(detectable_magnitudes(g, sur, att.Prior(ROUGH_SCALES, {"cohesion": (0.0, 50.0)}),
                                                     plans=[(2, 2)]))
    noisy = dataclasses.replace(sur, S_se=sur.S_se * 30)
    det = detectable_magnitudes(g, noisy, att.Prior(ROUGH_SCALES, {"cohesion": (0.0, 50.0)}), plans=[(2, 2)])
    d = det["plans"][0]["effects"]["cohesion"]
    assert d["noise_share"] == 1.0 and d["positive"] is not None  # the plug-in magnitude, flagged
    assert f"cohesion ≥ {d['positive']:.3g}†" in describe(det) and "its runs' noise" in describe(det)


def test_more_replicates_give_the_table_a_campaign_of_that_size_would():
    from cotton_calib.diagnosis.power import with_replicates

    big = _rough_gaps(0, heaps=6, sims=5, exact=True)
    projected = with_replicates(_rough_gaps(0, exact=True), heaps=6, sims=5)
    for col in ("var_p", "df_p", "var_s", "df_s", "se", "n_p", "n_s"):
        np.testing.assert_allclose(projected[col].to_numpy(float), big[col].to_numpy(float), err_msg=col)


def test_detectable_magnitude_is_where_the_power_reaches_the_target_and_falls_with_replicates():
    from cotton_calib.diagnosis.power import describe, detectable_magnitudes, power_curve

    sur = _rough_surrogate()
    g = _rough_gaps(0, exact=True)
    bounds = {"cohesion": (0.0, 50.0), "density": (-0.9, 5.0)}
    det = detectable_magnitudes(g, sur, att.Prior(ROUGH_SCALES, bounds), step_range={"cohesion": 1.0, "density": 1.0})
    plans = det["plans"]
    assert [(p["heaps"], p["sims"], p["steps"]) for p in plans] == [(2, 2, 1), (4, 2, 1), (8, 2, 1), (8, 8, 1),
                                                                    (8, 8, 4)] and plans[0]["current"]
    k = plans[0]["effects"]["cohesion"]["positive"]
    curve = power_curve(g, sur, att.Prior(ROUGH_SCALES))
    assert curve.power("cohesion", k)[0] >= 0.8 > curve.power("cohesion", 0.9 * k)[0]
    assert plans[0]["effects"]["cohesion"]["negative"] is None  # cohesion cannot be negative
    ks = [p["effects"]["cohesion"]["positive"] for p in plans]
    assert ks[0] > ks[1] > ks[2] > ks[3] > ks[4]
    dens = plans[0]["effects"]["density"]
    assert dens["negative"] is None or dens["negative"] >= -0.9
    assert "cohesion ≥" in describe(det) and "2 heaps and 2 simulations" in describe(det)


def test_the_verification_is_topped_up_only_where_its_own_noise_limits_the_test():
    """Two heaps with 3× the simulation's scatter: more verification runs buy the test almost nothing.
    Eight heaps with the same scatter as the simulation: the verification's two runs are what limits, and
    the size found gains most of what 16 would."""
    from cotton_calib.diagnosis.power import verification_size

    sur = _rough_surrogate()
    steps = {"cohesion": 0.2, "plate_friction": 0.2, "density": 0.4}
    few = verification_size(_rough_gaps(0, exact=True), sur, 16, att.Prior(ROUGH_SCALES), step_range=steps)
    assert few["sims"] == 2 and few["power"][16] - few["power"][2] < 0.05, few
    many = verification_size(_rough_gaps(0, heaps=8, exact=True, phys_scale=1.0), sur, 16, att.Prior(ROUGH_SCALES),
                             step_range=steps)
    gain = many["power"][16] - many["power"][2]
    assert gain > 0.05 and 2 < many["sims"] < 16, many
    assert many["power"][many["sims"]] - many["power"][2] >= 0.75 * gain


def test_a_verification_made_here_is_topped_up_before_the_gaps_are_tested(tiny_case_dir, tmp_path):
    """attribute_case on the tiny case (the stand-in simulator, its heaps scattering ten times as much as the
    synthetic signature runs — a few degrees, as the tiny case's real heaps do), no verification given: it calibrates and verifies with two runs
    per condition; against eight tightly scattered "physical" heaps those two runs
    are what limits the test, so the verification grows (as far as the budget leaves beside step 3) and
    the gaps are tested on all of its runs."""
    runs = _runs(np.random.default_rng(11))
    case = load_case(tiny_case_dir)
    for f in case.factors:
        runs[f.name] = f.center + runs[f"{f.name}_coded"] * f.half_range
    runs.to_csv(tmp_path / "signature_runs.csv", index=False)
    base = {"angle_deg": 22.0, "height_m": 0.03, "base_diameter_m": 0.15, "toe_angle_deg": 20.0,
            "apex_angle_deg": 25.0}
    phys = pd.DataFrame([{"condition": t.condition, "observable": o, "mean": m + 0.3 * i,
                          "sd": 0.05 * float(NOISE[o]), "n": 8, "moisture": t.moisture}
                         for i, t in enumerate(case.targets) for o, m in base.items()])
    n = len(case.targets)
    settings = runs_mod.DiagnosisSettings(budget=8 * n + 4, seed=3, reps_verify=2, n_boot=10, second_pass=False,
                                          miss_step=False, verify_max=8)
    out = runs_mod.attribute_case(case, phys, None, None, tmp_path / "o", settings,
                                  signatures=tmp_path / "signature_runs.csv", simulator=_stand_in(case, noise=10.0),
                                  significant_gap=False)
    size = out["verification_size"]
    # the budget holds 4 runs per condition and step 3's reserve at 4 (one re-verification of 4 per condition,
    # one condition re-run backtracked)
    assert (size["from"], size["most"], size["asked"]) == (2, 4, 8)
    assert size["sims"] > 2 and size["power"][size["sims"]] > size["power"][2]
    ver = pd.read_csv(tmp_path / "o" / "verify.csv")
    assert ver.groupby("condition").size().min() > 2
    assert (tmp_path / "o" / "signature_runs" / "results_verification2.csv").is_file()
    assert int(out["gaps"]["n_s"].max()) == size["sims"]


def test_a_one_sided_response_gets_the_power_of_its_own_side():
    """An effect that moves the heap only below the case's value (stems slide on a smoother plate, a rougher
    one changes nothing): fitted with one slope, its signature claims power on both sides; split by sign
    (two_sided), the test is as blind above as it really is, and as sharp below."""
    from cotton_calib.diagnosis.power import power_curve, two_sided

    rng = np.random.default_rng(21)
    kink = np.array([7.5, 0.015, -0.075, 10.0, 5.0])
    runs = _runs(rng)
    rows = []
    for _ in range(3):
        for m in (-1.0, -0.5, 0.5, 1.0):
            y = kink * min(m, 0.0) + rng.normal(0, NOISE.to_numpy())
            rows.append({**dict(zip(FAC, np.zeros(3))), "effect": "kink", "magnitude": m, **dict(zip(OBS, y))})
    runs = pd.concat([runs, pd.DataFrame(rows)], ignore_index=True)
    assert set(two_sided(runs)["effect"]) == {"base", "cohesion", "plate_friction", "density", "kink+", "kink-"}
    sur = att.local_linear_surrogate(runs, FAC, OBS)
    sided = att.local_linear_surrogate(two_sided(runs), FAC, OBS)
    scales = {**ROUGH_SCALES, "kink": {c: 1.0 for c in ROUGH_CONDS}}
    g = _rough_gaps(0, exact=True)
    one, both = power_curve(g, sur, att.Prior(scales)), power_curve(g, sur, att.Prior(scales), sided=sided)
    print("one slope ±1:", one.power("kink", [1.0, -1.0]), "per side ±1:", both.power("kink", [1.0, -1.0]))
    up, down = one.power("kink", [1.0, -1.0])
    assert up > 0.25 and abs(up - down) < 0.05  # one slope: half the real one, on both sides
    assert both.power("kink", 1.0)[0] < 0.1 and both.power("kink", -1.0)[0] > 0.8


def test_a_verification_topped_up_on_its_ses_keeps_the_tests_level():
    """The internal pilot: null campaigns (8 tight heaps per condition; each condition's calibrated point off
    the truth by a draw of the re-calibration prior, so that the test's null holds exactly), the
    verification's size chosen from its first two runs' SEs, then the test run on all its runs — it calls
    no more than its 5 % significant."""
    from cotton_calib.diagnosis.power import verification_size

    sur = _rough_surrogate()
    sim_noise = pd.Series(NOISE.to_numpy() * np.sqrt(2), index=OBS)
    steps = {"cohesion": 0.2, "plate_friction": 0.2, "density": 0.4}

    def summary(draws, n):
        return pd.DataFrame([{"condition": c, "observable": o, "mean": x[:n].mean(), "sd": x[:n].std(ddof=1), "n": n}
                             for (c, o), x in draws.items()])

    rejected, sizes = [], []
    for seed in range(200):
        rng = np.random.default_rng(20000 + seed)
        sd = {o: float(NOISE[o]) * np.sqrt(2) for o in OBS}
        off = {c: J_TRUE.to_numpy() @ rng.normal(0.0, 1.0, 3) for c in ROUGH_CONDS}
        phys = {(c, o): rng.normal(off[c][i], sd[o], 8) for c in ROUGH_CONDS for i, o in enumerate(OBS)}
        sims = {(c, o): rng.normal(0.0, sd[o], 16) for c in ROUGH_CONDS for o in OBS}
        first = att.gaps_table(summary(phys, 8), summary(sims, 2), sim_noise=sim_noise, sim_noise_df=12)
        m = verification_size(first, sur, 16, att.Prior(ROUGH_SCALES), step_range=steps, n_draw=200)["sims"]
        g = att.gaps_table(summary(phys, 8), summary(sims, m), sim_noise=sim_noise, sim_noise_df=12)
        rejected.append(att.attribute(g, sur, att.Prior(ROUGH_SCALES), NULL_1000).structural.p < 0.05)
        sizes.append(m)
    print(f"verification sizes {np.bincount(sizes)}; null rejection {np.mean(rejected):.3f}")
    assert max(sizes) > 2  # the runs were topped up
    assert np.mean(rejected) <= 0.09  # 200 campaigns: 5 % + 2.5 binomial SEs


def test_factor_step_rounds_are_added_only_where_the_jacobians_uncertainty_limits_the_test():
    """More rounds of the signature's factor steps raise the test's power only as far as an uncertain J held
    it down: with J's SEs 5× the fitted ones they are worth running (the power rises with each round), with
    a tenth of them or J known they are not."""
    import dataclasses

    from cotton_calib.diagnosis.power import step_rounds

    sur = _rough_surrogate()
    g = _rough_gaps(0, heaps=8, sims=8, exact=True, phys_scale=1.0)
    steps = {e: 1.0 for e in S_TRUE.columns}
    loose = step_rounds(g, dataclasses.replace(sur, J_se=sur.J_se * 5), 1, 3, att.Prior(ROUGH_SCALES), step_range=steps)
    pw = [loose["power"][m] for m in range(4)]
    assert loose["more"] >= 1 and all(b >= a for a, b in zip(pw, pw[1:])) and pw[3] - pw[0] > 0.1, loose
    tight = step_rounds(g, dataclasses.replace(sur, J_se=sur.J_se * 0.1), 1, 3, att.Prior(ROUGH_SCALES), step_range=steps)
    assert tight["more"] == 0 and tight["power"][3] - tight["power"][0] < 0.02
    assert step_rounds(g, dataclasses.replace(sur, J_se=None), 1, 3, att.Prior(ROUGH_SCALES), step_range=steps)["more"] == 0


def test_the_budget_left_goes_to_factor_steps_before_effect_replicates(tiny_case_dir, tmp_path):
    """attribute_case making its own signatures on the tiny case (the stand-in simulator; two candidates, one
    round of factor steps, two conditions), against tightly scattered "physical" heaps: the budget left
    beside step 3's reserve is offered to more factor-step rounds first (here room for one). Whatever step_rounds decides is what ran: that many
    − and + steps per factor, named as further rounds, in the signature table the attribution used; the
    rest went to effect replicates."""
    from cotton_calib.diagnosis.effects import CATALOGUE

    case = load_case(tiny_case_dir)
    base = {"angle_deg": 22.0, "height_m": 0.03, "base_diameter_m": 0.15, "toe_angle_deg": 20.0,
            "apex_angle_deg": 25.0}
    phys = pd.DataFrame([{"condition": t.condition, "observable": o, "mean": m + 0.3 * i,
                          "sd": 0.05 * float(NOISE[o]), "n": 8, "moisture": t.moisture}
                         for i, t in enumerate(case.targets[:2]) for o, m in base.items()])
    n, k = 2, len(case.factors)
    effects = [CATALOGUE["cohesion"], CATALOGUE["density"]]
    # signatures (2 base, 3 one-sided steps, 2 effects, 3 − steps), the verification, a round more, one more
    # effect run and step 3's reserve (one re-verification of 2 per condition, one condition backtracked)
    budget = 10 + 2 * n + 2 * k + 1 + (2 * n + 2)
    settings = runs_mod.DiagnosisSettings(budget=budget, seed=3, effects=tuple(effects), reps_verify=2, n_boot=10,
                                          second_pass=False, miss_step=False)
    out = runs_mod.attribute_case(case, phys, None, None, tmp_path / "o", settings, simulator=_stand_in(case),
                                  significant_gap=False)
    sr = out["step_rounds"]
    assert (sr["rounds"], sr["most"]) == (1, 1) and set(sr["power"]) == {0, 1}, sr
    print("step rounds:", sr)
    done = tmp_path / "o" / "signature_runs"
    table = pd.read_csv(tmp_path / "o" / "signature_runs.csv")
    if sr["more"]:
        ran = pd.read_csv(done / "results_signatures_steps.csv")
        want = {f"S{lab}-{f.name}-{r}" for f in case.factors for lab in ("step", "stepm")
                for r in range(2, 2 + sr["more"])}
        assert set(ran["sim_id"]) == want
        assert want & set(table["sim_id"])  # the ok ones are in the table the attribution used
    else:
        assert not (done / "results_signatures_steps.csv").exists()
    more = pd.read_csv(done / "results_signatures2.csv")
    assert len(more) == budget - (2 * n + 2) - 10 - 2 * n - 6 * sr["more"]
    said = [t for t in attribution_sentences(out) if t.startswith("Signature factor steps:")]
    assert len(said) == 1 and (("more round" in said[0]) == bool(sr["more"])), said
    for c, miss in out["unreached_targets"].items():  # named only where the box could not reach the target
        assert abs(miss["predicted_deg"] - miss["target_deg"]) > 0.25 and miss["at_bound"], (c, miss)


def _loud_runs(rng, loud):
    """:func:`_runs` with the effect ``loud``'s runs scattering 3× the SD (variance 9×)."""
    r = _runs(rng)
    louder = (r["effect"] == loud).to_numpy()[:, None]
    r[OBS] += rng.normal(0, NOISE.to_numpy() * np.sqrt(8), (len(r), len(OBS))) * louder
    return r


def _over_spread(found, *estimates):
    """Each estimate of the slopes' variance (its mean over the fits) over the slopes' spread in fresh fits
    ``found``, per observable × effect; printed."""
    out = [pd.DataFrame(np.mean(e, axis=0) / found, index=OBS, columns=S_TRUE.columns) for e in estimates]
    print(*(o.round(2) for o in out), sep="\n")
    return out


def test_an_effect_that_scatters_the_heaps_gets_the_se_of_its_own_scatter():
    """An effect whose runs scatter 3× the base's SD: the pooled OLS residual then makes that effect's slope
    look surer than it is, and the other effects' less sure. With each group's own residual
    variance (an effect's shrunk towards the base runs' with 2 degrees of freedom) the SE² is the refitted
    slopes' spread within 40 % everywhere — the effect run 6 times at 3× the SD keeps ≈ 25 % of the prior's
    pull, (2·1 + 5·9)/(7·9) ≈ 0.75 — where the pooled SE² is under half of it for the scattering effect and
    over 1.5× for the others."""
    import statsmodels.api as sm

    rng = np.random.default_rng(8)
    loud = "density"

    slopes, se2, pooled2 = [], [], []
    for _ in range(300):
        r = _loud_runs(rng, loud)
        f = att.local_linear_surrogate(r, FAC, OBS)
        slopes.append(f.S.loc[OBS, S_TRUE.columns].to_numpy())
        se2.append(f.S_se.loc[OBS, S_TRUE.columns].to_numpy() ** 2)
        X = sm.add_constant(pd.DataFrame({**{c: r[c] for c in FAC},
                                          **{e: np.where(r["effect"] == e, r["magnitude"], 0.0) for e in S_TRUE.columns}}))
        pooled2.append(np.stack([sm.OLS(r[o].to_numpy(float), X.to_numpy(float)).fit().bse[-3:] for o in OBS]) ** 2)
    found = np.var(slopes, axis=0, ddof=1)
    ratio, pooled = _over_spread(found, se2, pooled2)
    assert (abs(ratio - 1) < 0.4).all().all(), ratio
    assert (pooled[loud] < 0.5).all(), pooled
    assert (pooled.drop(columns=loud) > 1.5).all().all(), pooled


def test_the_bootstrap_redraws_each_effect_with_its_own_scatter():
    """The bootstrap's refitted signatures spread as much as fresh runs' would, per effect (within 45 %).
    With one pooled residual scatter (``own_scatter=False``) an effect whose
    runs scatter 3× the base's SD spreads about a third as much in the bootstrap as in fresh draws, and the
    quiet ones twice as much."""
    rng = np.random.default_rng(9)
    loud = "density"

    def slopes(r):
        return att.local_linear_surrogate(r, FAC, OBS).S.loc[OBS, S_TRUE.columns].to_numpy()

    found = np.var([slopes(_loud_runs(rng, loud)) for _ in range(200)], axis=0, ddof=1)
    own, pooled = [], []
    for _ in range(12):
        r0 = _loud_runs(rng, loud)
        own.append(np.var([slopes(r) for r, _ in att.resampled_runs(r0, FAC, OBS, 60, rng)], axis=0, ddof=1))
        draws = [slopes(r) for r, _ in att.resampled_runs(r0, FAC, OBS, 60, rng, own_scatter=False)]
        pooled.append(np.var(draws, axis=0, ddof=1))
    ratio, old = _over_spread(found, own, pooled)
    assert (abs(ratio - 1) < 0.45).all().all(), ratio
    assert (old[loud] < 0.55).all(), old
    assert (old.drop(columns=loud) > 1.4).all().all(), old


def test_the_calibration_design_runs_pin_the_jacobian_without_their_curvature_biasing_it():
    """The CCD's 20 runs (up to ±1.682 coded) pooled into the signature fit as design runs: the factor
    slopes at the signature centre come out surer (J_se) and still right, though the response curves over
    the CCD's range — the quadratic terms, centred at the signature centre, take the curvature. The same runs
    counted as base runs of the linear fit tilt the slopes by the curvature × the centres' offset."""
    from cotton_calib.doe.design import ccd_coded, coded_names

    rng = np.random.default_rng(5)
    centre = np.array([0.4, -0.3, 0.5])  # the signature centre: the chosen points', off the CCD's
    curv = np.array([[1.5, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, -1.2]])  # angle curvature per coded unit²
    runs = _runs(rng, reps=1)  # made around 0: moved to the centre, and the responses with it
    runs[FAC] = runs[FAC] + centre
    runs[OBS] = runs[OBS] + J_TRUE.to_numpy() @ centre

    def angle_curve(X):
        d = X - centre
        return np.einsum("ij,jk,ik->i", d, curv, d)

    runs["angle_deg"] += angle_curve(runs[FAC].to_numpy(float))
    pts = ccd_coded(3)[coded_names(3)].to_numpy(float)
    y = pts @ J_TRUE.to_numpy().T + rng.normal(0, NOISE.to_numpy(), (len(pts), len(OBS)))
    y[:, 0] += angle_curve(pts)
    design = pd.DataFrame({**dict(zip(FAC, pts.T)), "effect": att.DESIGN_RUN, "magnitude": 0.0,
                           **dict(zip(OBS, y.T))})
    alone = att.local_linear_surrogate(runs, FAC, OBS)
    pooled = att.local_linear_surrogate(pd.concat([runs, design], ignore_index=True), FAC, OBS)
    # the factor steps alone: σ / √(Σ step²) = σ / √(2 · 0.5²) per slope, known σ; the CCD adds Σ x² ≈ 13.7
    steps_se = NOISE[OBS].to_numpy()[:, None] / math.sqrt(2 * 0.5 ** 2)
    assert (pooled.J_se.loc[OBS, FAC].to_numpy() < 0.6 * steps_se).all()
    err = (pooled.J.loc["angle_deg", FAC] - J_TRUE.loc["angle_deg"].to_numpy()).abs()
    assert (err < 3 * pooled.J_se.loc["angle_deg", FAC]).all(), err
    assert list(pooled.S.columns) == list(alone.S.columns)  # the design runs are no effect
    naive = att.local_linear_surrogate(pd.concat([runs, design.assign(effect="base")], ignore_index=True),
                                       FAC, OBS)
    tilt = (naive.J.loc["angle_deg", FAC] - J_TRUE.loc["angle_deg"].to_numpy()).abs()
    assert tilt["restitution_coded"] > max(0.8, 2 * err["restitution_coded"])  # 2·1.5·0.4 ≈ 1.2 expected
    from cotton_calib.diagnosis.power import signature_spans, two_sided

    both = pd.concat([runs, design], ignore_index=True)
    assert att.DESIGN_RUN not in signature_spans(both)
    assert (two_sided(both)["effect"] == att.DESIGN_RUN).sum() == len(design)  # not split by sign


@pytest.mark.liggghts
def test_the_calibration_campaign_is_measured_through_the_photo_path_once_and_refused_for_another_model(
        tiny_case_dir, tmp_path):
    """``diagnose --design-runs``: the `run` campaign's heaps measured as the signature runs are (photo path,
    every azimuth), kept in design_runs.csv and re-used from it; a campaign of another model is refused
    with the file and the field named."""
    from cotton_calib.sim.runner import SimSpec, run_specs

    case = load_case(tiny_case_dir)
    centre = {f.name: f.center for f in case.factors}
    step = {**centre, "rolling_friction": case.factor("rolling_friction").center
            + case.factor("rolling_friction").half_range}
    specs = [SimSpec("D01-1", centre, seed=100003, run_id="D01", replicate=1),
             SimSpec("D02-1", step, seed=100019, run_id="D02", replicate=1)]
    campaign = tmp_path / "ccd"
    res = run_specs(case, specs, campaign, progress=False)
    assert (res["status"] == "ok").all(), res[["sim_id", "reason"]]
    cache = tmp_path / "diag" / "design_runs.csv"
    cache.parent.mkdir()
    said = []
    rows = runs_mod.design_rows(case, campaign, cache=cache, azimuths=(0.0, 90.0), progress=said.append)
    assert list(rows["effect"]) == [att.DESIGN_RUN] * 2 and len(said) == 2
    assert rows.loc[1, "rolling_friction_coded"] == pytest.approx(1.0)
    assert rows["angle_deg"].between(5, 60).all() and rows["height_m"].gt(0).all()
    again = runs_mod.design_rows(case, campaign, cache=cache, azimuths=(0.0, 90.0), progress=said.append)
    assert len(said) == 2  # nothing measured again
    pd.testing.assert_frame_equal(again.reset_index(drop=True), rows.reset_index(drop=True), check_dtype=False)
    kept = runs_mod.design_rows(case, cache, azimuths=(0.0, 90.0))  # the kept table, given itself
    assert list(kept["sim_id"]) == ["D01-1", "D02-1"]
    with pytest.raises(InputError, match=r"measured_with = .*allowed"):
        runs_mod.design_rows(case, cache, azimuths=(0.0,))
    other = dataclasses.replace(case, simulation=dataclasses.replace(case.simulation, cohesion_energy_density=5e4))
    with pytest.raises(InputError, match=r"D01-1/status.json: simulation_hash = \w+; allowed"):
        runs_mod.design_rows(other, campaign, azimuths=(0.0,))
    res = CliRunner().invoke(main, ["diagnose", str(tiny_case_dir), "--budget", "50",
                                    "--design-runs", str(tmp_path / "nowhere"), "--out-dir", str(tmp_path / "d2")])
    assert res.exit_code != 0 and "nowhere: missing; allowed: the output folder" in res.output
    assert "Traceback" not in res.output


def test_diagnose_verifies_a_given_surface_where_calibrate_would(tiny_case_dir, tmp_path):
    """diagnose with a model.json and a budget, without a verification: the base model is verified (by the
    stand-in simulator) where calibrate would verify it — the surface's solution for each physical angle,
    the closest reachable point where a target lies beyond the surface's range, which the report names —
    not where the signature runs' local J would put it; step 1 then splits the gap at those points."""
    from cotton_calib.doe.design import ccd_coded, coded_names
    from cotton_calib.doe.optimize import solve_reachable
    from cotton_calib.doe.surface import fit_file

    _table_inputs(tiny_case_dir, tmp_path)
    case = load_case(tiny_case_dir)
    pts = ccd_coded(3)[coded_names(3)].to_numpy(float)
    rng = np.random.default_rng(5)
    table = pd.DataFrame({f.name: f.center + pts[:, i] * f.half_range for i, f in enumerate(case.factors)})
    table["angle_deg"] = (30 + 1.5 * pts[:, 0] + 1.0 * pts[:, 1] + 3.0 * pts[:, 2] - 0.8 * pts[:, 2] ** 2
                          + rng.normal(0, 0.3, len(pts)))
    table.assign(status="ok").to_csv(tmp_path / "results.csv", index=False)
    model = fit_file(tmp_path / "results.csv", case)
    model.to_json(tmp_path / "model.json")
    phys = pd.read_csv(tmp_path / "physical.csv")
    conds = list(dict.fromkeys(phys["condition"]))[::3]  # two conditions (two runs each: a gap needs an SE)
    phys = phys[phys["condition"].isin(conds)]
    wet = conds[-1]
    phys.loc[(phys["condition"] == wet) & (phys["observable"] == "angle_deg"), "mean"] = 60.0  # out of reach
    phys.to_csv(tmp_path / "physical.csv", index=False)
    out = tmp_path / "diag"
    diagnose(case, out, physical=tmp_path / "physical.csv", model=tmp_path / "model.json",
             signatures=tmp_path / "signature_runs.csv", simulator=_stand_in(case),
             settings=runs_mod.DiagnosisSettings(budget=2 * len(conds), reps_verify=2, verify_max=0, **QUICK))
    rep = json.loads((out / "gap_report.json").read_text())
    att_ = rep["attribution"]
    assert att_["blind_calibration"] == "surface" and list(att_["unreached_targets"]) == [wet]
    ran = pd.read_csv(out / "verify.csv").groupby("condition")[case.factor_names].first()
    angle = phys[phys["observable"] == "angle_deg"].set_index("condition")
    for c in conds:
        sol, why = solve_reachable(model, float(angle.loc[c, "mean"]), float(angle.loc[c, "sd"]), condition=c)
        assert (why is not None) == (c == wet)
        np.testing.assert_allclose(ran.loc[c].to_numpy(float), sol.actual, rtol=1e-6)
        if c != wet:  # on the level set of its target
            assert float(model.predict(sol.coded[None, :])[0]) == pytest.approx(angle.loc[c, "mean"], abs=0.01)
    miss = att_["unreached_targets"][wet]
    assert miss["target_deg"] == 60.0 and miss["predicted_deg"] < 36 and "rolling_friction" in miss["at_bound"]
    text = " ".join(rep["conclusion"]["text"])
    assert f"by the response surface's prediction: {wet} {miss['predicted_deg']:.1f}° against 60.0°" in text
    assert rep["conclusion"]["facts"]["surface_predicts_targets"] is False  # step 1 sees the unreached target
    doc = json.loads((tmp_path / "model.json").read_text())
    doc["factors"][0]["name"] = "stiffness"  # another model's surface: refused before any run, in one line
    (tmp_path / "other.json").write_text(json.dumps(doc))
    res = CliRunner().invoke(main, ["diagnose", str(tiny_case_dir), "--physical", str(tmp_path / "physical.csv"),
                                    "--model", str(tmp_path / "other.json"), "--budget", "4",
                                    "--out-dir", str(tmp_path / "d2")])
    assert res.exit_code != 0 and "other.json: factors = stiffness, friction, rolling_friction; allowed" in res.output
    assert "Traceback" not in res.output and not (tmp_path / "d2" / "signature_runs").exists()


def test_diagnose_pools_a_kept_design_table_into_the_signature_fit(tiny_case_dir, tmp_path):
    """diagnose --signatures --design-runs design_runs.csv: the design runs join every signature fit (they
    are in the signature table the diagnosis writes, as design runs) and the verdict stands."""
    _table_inputs(tiny_case_dir, tmp_path)
    case = load_case(tiny_case_dir)
    from cotton_calib.doe.design import ccd_coded, coded_names

    rng = np.random.default_rng(3)
    pts = ccd_coded(3)[coded_names(3)].to_numpy(float)
    y = pts @ J_TRUE.to_numpy().T + rng.normal(0, NOISE.to_numpy(), (len(pts), len(OBS)))
    design = pd.DataFrame({"sim_id": [f"C{i:02d}-1" for i in range(len(pts))], "stage": "design",
                           "effect": att.DESIGN_RUN, "magnitude": 0.0, "condition": "",
                           **dict(zip(FAC, pts.T)), **dict(zip(OBS, y.T)),
                           "measured_with": runs_mod.design_measurement(case),
                           "simulation_hash": case.simulation_hash})
    for f in case.factors:
        design[f.name] = f.center + design[f"{f.name}_coded"] * f.half_range
    design.to_csv(tmp_path / "design_runs.csv", index=False)
    out = tmp_path / "diag"
    args = ["diagnose", str(tiny_case_dir), "--physical", str(tmp_path / "physical.csv"),
            "--verification", str(tmp_path / "verify.csv"), "--signatures", str(tmp_path / "signature_runs.csv"),
            "--design-runs", str(tmp_path / "design_runs.csv"), "--out-dir", str(out)]
    res = CliRunner().invoke(main, args)
    assert res.exit_code == 0, res.output
    rep = json.loads((out / "gap_report.json").read_text())
    assert rep["attribution"]["effect"] == "cohesion" and rep["inputs"]["design_runs"].endswith("design_runs.csv")
    used = pd.read_csv(out / "signature_runs.csv")
    assert (used["effect"] == att.DESIGN_RUN).sum() == len(pts)
    assert (used["effect"] == "base").sum() == (pd.read_csv(tmp_path / "signature_runs.csv")["effect"] == "base").sum()
    design.assign(simulation_hash="0123abcd").to_csv(tmp_path / "other.csv", index=False)
    res = CliRunner().invoke(main, args[:-4] + ["--design-runs", str(tmp_path / "other.csv"), "--out-dir", str(out)])
    assert res.exit_code != 0 and "other.csv: simulation_hash = 0123abcd; allowed" in res.output
    # without step 2 the design runs would have nothing to join: refused, not silently ignored
    res = CliRunner().invoke(main, [a for a in args if a not in ("--signatures", str(tmp_path / "signature_runs.csv"))])
    assert res.exit_code != 0 and "--design-runs = given without step 2; allowed: with --budget > 0" in res.output
    assert "Traceback" not in res.output


def test_the_angle_alone_names_the_effect_where_the_targets_lie_beyond_the_calibrations_reach(tiny_case_dir,
                                                                                              tmp_path):
    """Physical heaps measured by their angle only (the cases' physical.csv), the wetter ones steeper than the
    base model gets inside its bounds: there a re-calibration cannot absorb an effect's angle change, so the
    angle alone is evidence. attribute_case (the stand-in simulator, cohesion 4·10⁴ J/m³ at 50 % moisture in
    "reality") then attributes instead of calling the candidates unidentifiable, names cohesion — the one
    candidate whose angle change grows with moisture as the gap does — and re-verifies it; with every target
    inside the reach the angle alone is still not enough."""
    from cotton_calib.diagnosis.effects import CATALOGUE
    from cotton_calib.doe.design import ccd_coded, coded_names
    from cotton_calib.doe.surface import fit_file

    case = load_case(tiny_case_dir)
    pts = ccd_coded(3)[coded_names(3)].to_numpy(float)
    table = pd.DataFrame({f.name: f.center + pts[:, i] * f.half_range for i, f in enumerate(case.factors)})
    table["angle_deg"] = 30.0 + pts @ J_TRUE.loc["angle_deg"].to_numpy() + np.random.default_rng(4).normal(0, 0.2, len(pts))
    table.assign(status="ok").to_csv(tmp_path / "results.csv", index=False)
    surface = fit_file(tmp_path / "results.csv", case)

    def physical(k):
        return pd.DataFrame([{"condition": t.condition, "observable": "angle_deg", "sd": 1.0, "n": 20,
                              "moisture": t.moisture, "mean": 30.0 + S_TRUE.loc["angle_deg", "cohesion"] * k
                              * t.moisture / 50.0} for t in case.targets])

    effects = tuple(CATALOGUE[e] for e in ("cohesion", "plate_friction", "density"))
    settings = runs_mod.DiagnosisSettings(budget=40, seed=3, effects=effects, reps_verify=2, second_pass=False,
                                          **QUICK)
    out = runs_mod.attribute_case(case, physical(4.0), None, surface, tmp_path / "o", settings,
                                  simulator=_stand_in(case))
    assert out["held_by_bounds"] and set(out["held_by_bounds"]) <= {t.condition for t in case.targets}
    assert out.get("kind") != "not_identifiable" and out["ranking"][0] == "cohesion", out.get("verdict")
    shr = out["shrinkage"]
    print(out["verdict"], "| re-verified:", shr["effect"], shr["rms_before_se_units"], "→", shr["rms_after_se_units"])
    assert shr["effect"] == "cohesion" and shr["simulations"] > 0
    assert shr["rms_after_se_units"] < 0.5 * shr["rms_before_se_units"]
    from cotton_calib.diagnosis.verdict import _shrinkage

    assert _shrinkage(out).text().startswith("with cohesion added, the angle gap shrank by")
    inside = runs_mod.attribute_case(case, physical(0.5), None, surface, tmp_path / "i", settings,
                                     simulator=_stand_in(case))
    assert inside["kind"] == "not_identifiable" and "held_by_bounds" not in inside
