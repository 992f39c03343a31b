"""The one-screen verdict of ``diagnose``: its content on the paper's numbers and on a synthetic case, its
one sign convention, and where its details go (gap_report.json, diagnosis.html)."""

import json
import math
import re

import numpy as np
import pandas as pd
import pytest
from click.testing import CliRunner

from cotton_calib.case import load_case
from cotton_calib.cli import main
from cotton_calib.diagnosis.campaign import DiagnosisSettings, SimulationBudget, _plan_signatures
from cotton_calib.diagnosis.diagnose import diagnose
from cotton_calib.diagnosis.effects import CATALOGUE
from cotton_calib.diagnosis.verdict import SIGN, GapSize, verdict_of
from cotton_calib.sim.analytic import AnalyticSimulator
from cotton_calib.synth.withheld import synthesize

NUM = r"[+−-]\d+(?:\.\d+)?"


def _signed(text: str) -> list[float]:
    return [float(x.replace("−", "-")) for x in re.findall(NUM, text)]


def _agrees(g: GapSize) -> None:
    """A gap's value, its CI (when it excludes 0) and its z share one sign, and its text prints them so."""
    assert math.copysign(1, g.value) == math.copysign(1, g.z)
    lo, hi = g.ci
    if lo * hi > 0:
        assert math.copysign(1, lo) == math.copysign(1, g.value)
    printed = _signed(g.text())
    assert len(printed) >= 4  # value, CI low, CI high, z
    if lo * hi > 0:
        assert len({math.copysign(1, v) for v in printed}) == 1, g.text()


def test_the_paper_case_verdict_is_four_lines_in_one_sign(paper_case_dir, tmp_path):
    """The paper's Table 5 against its Eq. 3 surface: the verdict puts the gap between the surface and the
    verification runs (−3.02°, its CI and its z all negative: surface − simulation), says no candidate
    effect can make such a gap, tests no shrinkage, and names the one run that would settle it."""
    res = CliRunner().invoke(main, ["diagnose", str(paper_case_dir), "--out-dir", str(tmp_path)])
    assert res.exit_code == 0, res.output
    out = res.output.splitlines()
    assert out[0] == f"Verdict ({SIGN})"
    assert [l.split(":")[0].strip() for l in out[1:6]] == ["Where", "Gap", "Cause", "Shrinks", "Next"]
    assert out[6].startswith("details: ") and len(out) == 7
    rep = json.loads((tmp_path / "gap_report.json").read_text())
    v = rep["verdict"]
    assert v["lines"] == out[:6]
    assert v["location"] == "surrogate→simulation" and v["pattern"] == "constant offset"
    gap = v["gap"]
    surrogate = rep["patterns"]["angle_deg"]["surrogate_error"]
    assert gap["label"] == "surface − simulation"
    assert gap["value"] == pytest.approx(surrogate["offset"]) and gap["value"] == pytest.approx(-3.02, abs=0.01)
    assert gap["z"] == pytest.approx(surrogate["offset_z"]) and gap["z"] < -6
    _agrees(GapSize(**{**gap, "ci": tuple(gap["ci"])}))
    assert out[1].endswith("surrogate→simulation (constant offset)")
    assert out[2] == "  Gap:     surface − simulation −3.02° (95 % CI −3.99° to −2.06°, z = −6.2)"
    assert v["cause"] is None and "none of the candidates" in out[3]
    assert v["shrinkage"] is None and "not tested" in out[4]
    assert not v["settled"] and "verification's set-up" in out[5] and "3.02°" in out[5]
    # the long conclusion follows the same sign: the offset and its z are both negative
    text = " ".join(rep["conclusion"]["text"])
    assert "Surface − verification simulations: -3.02°" in text and "z = -6.2" in text
    # the details: the HTML page with the verdict first and the gap-budget plot beside it
    html = (tmp_path / "diagnosis.html").read_text()
    assert html.index("Where:") < html.index("Sim-to-real gap: details")
    assert html.count("data:image/png;base64") >= 1 and "Gap budget per condition" in html
    # --details prints the whole conclusion after the verdict
    more = CliRunner().invoke(main, ["diagnose", str(paper_case_dir), "--out-dir", str(tmp_path / "d"),
                                     "--details"])
    assert more.output.splitlines()[:6] == out[:6] and "Surface − verification simulations" in more.output


def test_the_verdict_follows_where_step_one_puts_the_gap(paper):
    """Verification runs on the surface: no gap, nothing to settle; targets beyond the surface: the gap is
    the calibration's (target − surface, same sign as its z)."""
    from cotton_calib.diagnosis import gap as d
    from cotton_calib.diagnosis import observations as ov

    case, phys, ver, surf = paper
    preds = d.chosen_point_predictions(surf, ver.points, case)["pred"].to_numpy()
    on = ov.Verification(ver.points, ver.sims.assign(mean=preds + 0.1))
    v = verdict_of(d.where_gap_lies(case, phys, on, surf))
    assert v.location == "none" and v.settled and v.next_step is None and "none needed" in v.cause_text
    pts = ver.points.assign(target_angle_deg=preds - 4.0)
    rep = d.where_gap_lies(case, phys.assign(mean=preds - 4.0), ov.Verification(pts, ver.sims.assign(mean=preds)),
                           surf)
    v = verdict_of(rep)
    assert v.location == "calibration" and v.gap.label == "target − surface"
    assert v.gap.value == pytest.approx(-4.0, abs=0.1)
    _agrees(v.gap)
    assert "re-optimise" in v.next_step


# ------------------------------------------------------------------------- a synthetic case on the stand-in
OBS = ["angle_deg", "height_m", "base_diameter_m", "toe_angle_deg", "apex_angle_deg"]
BASE = np.array([30.0, 0.05, 0.2, 25.0, 30.0])
J = np.array([[1.0, 0.6, 2.2], [0.002, 0.001, 0.004], [-0.01, -0.006, -0.02], [1.0, 0.5, 2.0], [1.2, 0.6, 2.5]])
#: per 10⁴ J/m³ of cohesion and per unit of added plate friction
S = {"cohesion": np.array([2.0, 0.010, -0.010, 0.5, 6.0]), "plate_friction": np.array([1.0, 0.001, -0.03, 4.0, 1.0])}
NOISE = {"angle_deg": 0.5, "height_m": 0.0005, "base_diameter_m": 0.001, "toe_angle_deg": 0.5, "apex_angle_deg": 0.5}


class _Heaps:
    """The stand-in's response: ``BASE + J·x + S·v`` (v: cohesion per 10⁴ J/m³, plate friction added)."""

    def __init__(self, base_case):
        self.base = base_case

    def __call__(self, case, factors):
        x = np.array([(float(factors[f.name]) - f.center) / f.half_range for f in case.factors])
        v = {"cohesion": (case.simulation.cohesion_energy_density
                          - self.base.simulation.cohesion_energy_density) / 1e4,
             "plate_friction": case.plate.friction - self.base.plate.friction}
        return dict(zip(OBS, BASE + J @ x + sum(S[e] * v[e] for e in S)))


def test_a_synthetic_case_verdict_names_the_withheld_effect_and_its_shrinkage(tiny_case_dir, tmp_path):
    """The analytic stand-in (the solver is not what this tests: the verdict's content is) as the solver of
    the tiny case, cohesion withheld from the model and switched on in the "physical" heaps: signature runs,
    the blind verification, the attribution and the re-verification all run on it, and the verdict's lines
    say what the gap report found — where (structural, with the largest held-out gap in the same sign as
    its z), the named effect, the shrinkage with its CI as measured, and a next step exactly when open."""
    case = load_case(tiny_case_dir)
    sim = AnalyticSimulator(_Heaps(case), noise_sd=NOISE)
    synth = synthesize(case, "cohesion", 2e4, tmp_path / "synth", replicates=6, seed=3,
                       simulator=AnalyticSimulator(_Heaps(case), noise_sd={o: 2 * s for o, s in NOISE.items()}))
    effects = (CATALOGUE["cohesion"], CATALOGUE["plate_friction"])
    plan = _plan_signatures(case, np.zeros(3), effects, 0.8, 3, "S", reps_effect=3, reps_step=2)
    runs = SimulationBudget(case, tmp_path / "sig", len(plan), seed=5, simulator=sim).run(plan, "signatures")
    runs.to_csv(tmp_path / "signature_runs.csv", index=False)
    settings = DiagnosisSettings(budget=40, seed=7, effects=effects, n_boot=20, n_draw=300)
    res = diagnose(case, tmp_path / "diag", physical=synth["physical"], signatures=tmp_path / "signature_runs.csv",
                   settings=settings, simulator=sim)
    v, att = res.verdict, res.report["attribution"]
    lines = v.lines()
    assert len(lines) == 6 and lines[0] == f"Verdict ({SIGN})"
    print(*lines, sep="\n")
    assert v.location == "structural" and v.test["p"] == pytest.approx(att["structural_test"]["p"])
    assert v.test["p"] < 0.05
    assert f"p = {'< 0.001' if v.test['p'] < 0.001 else format(v.test['p'], '.3f')}" in lines[1]
    assert lines[2].startswith("  Gap:     physical − simulation ") and "largest held-out: " in lines[2]
    _agrees(v.held_out)
    b = pd.DataFrame(res.report["budget"])
    held = b[b["observable"] != "angle_deg"]
    worst = held.loc[(held["total"] / held["total_se"]).abs().idxmax()]
    assert (v.held_out.observable, v.held_out.condition) == (worst["observable"], worst["condition"])
    assert v.cause == att.get("effect") == "cohesion" and lines[3].startswith("  Cause:   cohesion (")
    shr = att["shrinkage"]
    assert v.shrinkage.effect == shr["effect"] == "cohesion"
    assert v.shrinkage.share == pytest.approx(shr["structural_shrinkage"])
    assert list(v.shrinkage.ci) == pytest.approx(shr["structural_shrinkage_ci"])
    assert f"shrank by {100 * shr['structural_shrinkage']:.0f} %".replace("-", "−") in lines[4]
    assert v.shrinkage.confirmed == shr["confirmed"]
    assert ("confirmed by re-verification" in lines[3]) == shr["confirmed"]
    assert v.settled == (shr["confirmed"] and att["kind"] == "identified") == (v.next_step is None)
    assert json.loads((tmp_path / "diag" / "gap_report.json").read_text())["verdict"]["lines"] == lines


def _report(att: dict) -> dict:
    """A gap report without a surface (step 1's angle gap only) around the attribution ``att``."""
    budget = pd.DataFrame([{"condition": "a", "observable": o, "total": t, "total_se": 0.5, "total_ci_low": t - 1,
                            "total_ci_high": t + 1} for o, t in (("angle_deg", 0.2), ("toe_angle_deg", -2.4),
                                                                 ("height_m", 0.001))])
    pattern = {"offset": 0.2, "offset_ci": [-0.8, 1.2], "offset_z": 0.4, "verdict": "no significant gap"}
    return {"budget": budget, "patterns": {"angle_deg": {"total": pattern}},
            "conclusion": {"facts": {"significant_gap": True}}, "attribution": att}


def test_the_next_step_is_the_one_that_would_settle_an_open_answer():
    """Each open answer names its own next step, computed from the report: an inconclusive re-verification
    the bigger of its two noise sources, two candidates the observable between them, no gap the plan that
    sees effects half the size, every candidate refuted a new one for the catalogue; a confirmed one none."""
    test = {"chi2": 40.0, "df": 9, "p": 0.001}
    split = {"sim_share": 0.8, "sims_per_condition": 2, "heaps_per_condition": 4, "se_cut_double_sims": 0.25,
             "se_cut_double_heaps": 0.05}
    shr = {"effect": "cohesion", "structural_shrinkage": 0.4, "structural_shrinkage_ci": [-0.1, 0.9],
           "rms_before_se_units": 2.0, "rms_after_se_units": 1.5, "confirmed": False, "simulations": 8,
           "noise_split": split}
    open_ = verdict_of(_report({"kind": "identified", "effect": "cohesion", "structural_test": test,
                                "shrinkage": shr}))
    assert open_.location == "structural" and not open_.settled
    assert open_.held_out.observable == "toe_angle_deg" and open_.held_out.value < 0 and open_.held_out.z < 0
    assert open_.next_step.startswith("4 re-verification runs per condition (diagnose --verify-replicates 4)")
    assert "inconclusive" in open_.shrinkage_text and "not confirmed by its re-verification" in open_.cause_text
    heaps = verdict_of(_report({"kind": "identified", "effect": "cohesion", "structural_test": test,
                                "shrinkage": {**shr, "noise_split": {**split, "se_cut_double_sims": 0.01}}}))
    assert heaps.next_step.startswith("8 physical heaps per condition") and "20 % of the noise" in heaps.next_step
    done = verdict_of(_report({"kind": "identified", "effect": "cohesion", "structural_test": test,
                               "shrinkage": {**shr, "structural_shrinkage": 0.8, "structural_shrinkage_ci": [0.5, 1.0],
                                             "confirmed": True}}))
    assert done.settled and done.next_step is None and done.lines()[-1].endswith("the answer is settled")
    twins = verdict_of(_report({"kind": "not_identifiable", "candidates": ["cohesion", "density"],
                                "measure": "bulk_density_kg_m3", "structural_test": test}))
    assert twins.cause is None and twins.next_step.startswith("measure bulk_density_kg_m3")
    refuted_att = {"kind": "unexplained", "refuted_by": "re-verification", "ranking": ["density"],
                   "structural_test": test, "shrinkage": {**shr, "effect": "density", "structural_shrinkage": -0.1,
                                                          "structural_shrinkage_ci": [-0.5, 0.2]}}
    refuted = verdict_of(_report(refuted_att))
    assert refuted.cause is None and "none of the candidates" in refuted.cause_text and "refuted" in refuted.shrinkage_text
    assert "effect catalogue" in refuted.next_step
    # a ranked candidate left untested comes before a new one for the catalogue
    short = verdict_of(_report({**refuted_att, "ranking": ["density", "plate_friction", "cohesion"],
                                "reverified": [{"effect": "density"}, {"effect": "cohesion"}]}))
    assert short.next_step.startswith("re-verify plate_friction (ranked 2, never re-verified)"), short.next_step
    plan = lambda k: {"effects": {"cohesion": {"positive": k, "negative": None}}}  # noqa: E731
    det = {"plans": [{"heaps": 4, "sims": 2, **plan(2.0)}, {"heaps": 8, "sims": 2, **plan(1.5)},
                     {"heaps": 16, "sims": 2, **plan(0.9)}, {"heaps": 16, "sims": 8, **plan(0.5)}]}
    null = verdict_of(_report({"kind": "none_significant", "structural_test": {**test, "p": 0.4}, "detectable": det}))
    assert null.location == "none" and null.held_out is None and "none needed" in null.cause_text
    assert null.next_step.startswith("16 physical heaps and 2 simulations per condition") and "0.45×" in null.next_step
    untested = verdict_of(_report(None), minimum_budget=37)
    assert untested.location == "structural" and untested.cause is None and "not attributed" in untested.cause_text
    assert untested.next_step.startswith("attribute the gap: diagnose --budget ≥ 37")
    assert "steps 2–3 need --budget" in untested.shrinkage_text


def test_the_budget_a_diagnosis_needs_is_what_it_refuses_below(tiny_case_dir, tmp_path):
    """The "Next" line's ``--budget`` (campaign.minimum_budget) is the size check_budget asks for, with one
    re-verification: one simulation fewer for the signatures and the verification is refused."""
    from cotton_calib.diagnosis.campaign import minimum_budget

    case = load_case(tiny_case_dir)
    need = minimum_budget(case, DiagnosisSettings(), len(case.targets))
    res = CliRunner().invoke(main, ["diagnose", str(tiny_case_dir), "--budget", "5", "--out-dir", str(tmp_path)])
    asked = re.search(r"allowed: ≥ (\d+) simulations .*, ≥ (\d+) to re-verify", res.output)
    assert res.exit_code != 0 and asked and int(asked.group(2)) == need
