"""The whole chain on the tiny case: design → run → fit → optimise → verify → report.

The chain's logic is what is tested here, so its simulations are the analytic stand-in's (the paper's Eq. 3
with heap noise, :mod:`cotton_calib.sim.analytic`): the runner, the files, the fit, the solution sets, the
verification loop and the report are the real ones. The solver itself is tested in test_runner.py, the
command on a non-editable install in test_install.py."""

import io
import json
import shutil

import numpy as np
import pandas as pd
import pytest
from rich.console import Console

from cotton_calib.calibrate import calibrate
from cotton_calib.case import load_case
from cotton_calib.errors import InputError
from cotton_calib.progress import CampaignProgress
from cotton_calib.sim.analytic import equation3

STAND_IN = equation3()
#: every test on tiny_chain runs in one xdist worker, so the chain is calibrated once
chain = pytest.mark.xdist_group("tiny_chain")


@pytest.fixture(scope="module")
def tiny_chain(tmp_path_factory, tiny_case_dir):
    """A copy of the tiny case with 2 centre points (16 runs) and three targets; calibrated once with the
    classic strategy (its loop is what these tests are about; test_sequential.py tests the default).

    'dry' (22°) and 'low' (26°) are both below what the surface reaches inside the bounds (about 30°), so
    both are verified at the same closest reachable point: one set of simulations for the two. The campaign
    progress is captured from a non-terminal console.
    """
    d = tmp_path_factory.mktemp("chain")
    case_dir = d / "case"
    shutil.copytree(tiny_case_dir, case_dir)
    toml = (case_dir / "case.toml").read_text()
    assert "[design]" in toml
    toml = toml.replace("[design]", "[design]\ncenter_points = 2", 1).replace("center_points = 6\n", "")
    (case_dir / "case.toml").write_text(toml)
    pd.DataFrame({"condition": ["low", "high", "dry"], "moisture": [10.0, 50.0, 5.0],
                  "angle_mean": [26.0, 35.0, 22.0], "angle_sd": [2.0, 2.0, 2.0],
                  "n": [20, 20, 20]}).to_csv(case_dir / "physical.csv", index=False)
    case = load_case(case_dir)
    out = d / "out"
    buf = io.StringIO()
    console = Console(file=buf, width=200, force_terminal=False)
    bar = CampaignProgress(console=console, label="campaign")
    res = calibrate(case, out, replicates=1, verify_replicates=2, max_iterations=2, progress=bar, console=console,
                    simulator=STAND_IN, strategy="classic")
    return case, out, res, bar, buf.getvalue()


@chain
def test_chain_writes_every_stage(tiny_chain):
    case, out, res, _, _ = tiny_chain
    for name in ("design.csv", "results.csv", "model.json", "anova.csv", "solutions.csv", "verify.csv",
                 "iterations.csv", "calibration.json", "report.html"):
        assert (out / name).is_file(), name
    design = pd.read_csv(out / "design.csv")
    assert len(design) == 16
    results = pd.read_csv(out / "results.csv")
    assert len(results) == 16 and (results["status"] == "ok").sum() >= 11
    verify = pd.read_csv(out / "verify.csv")
    assert list(verify["condition"]) == ["low", "high", "dry"]
    assert (verify["verify_n"] >= 1).all()
    it = pd.read_csv(out / "iterations.csv")
    assert 3 <= len(it) <= 6 and set(it["iteration"]) <= {1, 2}
    meta = json.loads((out / "calibration.json").read_text())
    assert meta["case_hash"] == case.hash and len(meta["summary"]) == 3
    html = (out / "report.html").read_text()
    assert 'id="verification"' in html and 'id="anova"' in html
    # the remaining gap is diagnosed from the final verification replicates
    gap = json.loads((out / "diagnosis" / "gap_report.json").read_text())
    assert {b["condition"] for b in gap["budget"]} == {"low", "high", "dry"}
    assert 'id="diagnosis"' in html


@chain
def test_chosen_points_hit_what_they_were_solved_for(tiny_chain):
    _, out, res, _, _ = tiny_chain
    it = pd.read_csv(out / "iterations.csv")
    for row in it.itertuples():
        if row.target_reachable:
            # the surface of that round predicts the (bias-corrected) angle it was solved for
            assert abs(row.predicted_deg - row.solved_for_deg) < 0.01
        else:
            assert any("closest reachable" in w for w in res.warnings)
    # a target still outside its noise after round 1 got a second round at a new point
    first = it[it["iteration"] == 1].set_index("condition")
    for cond, row in first.iterrows():
        later = it[(it["iteration"] == 2) & (it["condition"] == cond)]
        if row.within_noise or not row.target_reachable:
            assert later.empty
        else:
            assert len(later) == 1


@chain
def test_chain_resumes_without_new_simulations(tiny_chain):
    case, out, _, first, _ = tiny_chain
    stamps = {p: p.stat().st_mtime_ns for p in out.glob("**/status.json")}
    bar = CampaignProgress(enabled=False)
    calibrate(case, out, replicates=1, verify_replicates=2, max_iterations=2, progress=bar, report=False,
              simulator=STAND_IN, strategy="classic")
    assert {p: p.stat().st_mtime_ns for p in out.glob("**/status.json")} == stamps
    # the same campaign, every simulation kept
    assert bar.total == first.total and bar.kept == bar.total and bar.executed == 0


@chain
def test_targets_at_one_point_share_one_set_of_verification_runs(tiny_chain):
    case, out, _, _, _ = tiny_chain
    names = list(case.factor_names)
    it = pd.read_csv(out / "iterations.csv")
    r1 = it[it["iteration"] == 1].set_index("condition")
    # premise: both low targets are unreachable, so both were given the surface's lowest point
    assert not r1.loc["dry", "target_reachable"] and not r1.loc["low", "target_reachable"]
    np.testing.assert_allclose(r1.loc["dry", names].to_numpy(float), r1.loc["low", names].to_numpy(float),
                               atol=1e-9)
    assert r1.loc["dry", "verify_run_id"] == r1.loc["low", "verify_run_id"]
    points = r1[names].round(9).drop_duplicates()
    assert len(points) < len(r1)
    runs = pd.read_csv(out / "verify" / "round1" / "results.csv")
    assert len(runs) == 2 * len(points)  # verify_replicates per distinct point, not per target
    assert runs["sim_id"].is_unique and runs["seed"].is_unique
    # every target still has its own verify.csv row and its own replicate rows for the diagnosis
    verify = pd.read_csv(out / "verify.csv").set_index("condition")
    assert sorted(verify.index) == ["dry", "high", "low"]
    assert verify.loc["dry", "verify_n"] == verify.loc["low", "verify_n"] >= 1
    assert verify.loc["dry", "verify_mean_deg"] == verify.loc["low", "verify_mean_deg"]
    assert verify.loc["dry", "error_percent"] != verify.loc["low", "error_percent"]
    vr = pd.read_csv(out / "verify_runs.csv")
    dry, low = vr[vr["condition"] == "dry"], vr[vr["condition"] == "low"]
    assert len(dry) == 2 and list(dry["sim_id"]) == list(low["sim_id"])
    assert (dry["target_angle_deg"] == 22.0).all() and (low["target_angle_deg"] == 26.0).all()


@chain
def test_one_campaign_progress_counts_every_simulation_run(tiny_chain):
    _, out, _, bar, text = tiny_chain
    ran = len(pd.read_csv(out / "results.csv")) + sum(len(pd.read_csv(p))
                                                       for p in (out / "verify").glob("round*/results.csv"))
    assert bar.total == ran and bar.executed == ran and bar.kept == 0 and bar.completed == bar.total
    assert bar.eta_s() == 0.0
    # one display for the campaign: its final line once, the stages and one line per simulation
    bars = [ln for ln in text.splitlines() if ln.startswith("campaign")]
    assert len(bars) == 1 and f"{ran}/{ran}" in bars[0]
    assert "2/5 simulate" in text and "verify round 1" in text
    sims = [ln for ln in text.splitlines() if ln.split(":")[0] in set(pd.read_csv(out / "results.csv")["sim_id"])]
    assert len(sims) == len(pd.read_csv(out / "results.csv"))


def test_a_declared_reference_joins_on_moisture_and_targets_without_moisture_still_work(paper_case_dir, tmp_path):
    from cotton_calib.calibrate import with_reference
    from cotton_calib.case import Reference

    ref = load_case(paper_case_dir).reference  # the paper's Table 5, declared by its case
    assert ref.label == "paper" and ref.path.name == "table5_verification.csv"
    v = with_reference(pd.DataFrame({"condition": ["wet", "demo"], "moisture": [30.0, None]}), ref)
    assert v.loc[0, "paper_error_percent"] == pytest.approx(8.69)
    assert np.isnan(v.loc[1, "paper_error_percent"])
    none = with_reference(pd.DataFrame({"condition": ["a"], "moisture": [None]}), ref)  # object column
    assert np.isnan(none.loc[0, "paper_error_percent"])
    # matched by condition where the reference names them; nothing is added without a reference
    (tmp_path / "ref.csv").write_text("condition,error_percent\nwet,3.5\n")
    byname = with_reference(pd.DataFrame({"condition": ["wet", "dry"]}), Reference(tmp_path / "ref.csv", "lab"))
    assert byname["lab_error_percent"].tolist()[0] == 3.5 and np.isnan(byname["lab_error_percent"].tolist()[1])
    assert list(with_reference(pd.DataFrame({"condition": ["wet"]}), None).columns) == ["condition"]


@chain
def test_goal_percent_is_a_stop_rule_on_top_of_the_noise(tiny_chain, tmp_path):
    case, out, _, _, _ = tiny_chain
    copy = tmp_path / "goal"
    shutil.copytree(out, copy)
    calibrate(case, copy, replicates=1, verify_replicates=2, max_iterations=1, goal_percent=0.5,
              progress=False, report=False, diagnose=False, simulator=STAND_IN, strategy="classic")
    it = pd.read_csv(copy / "iterations.csv")
    assert set(it.iteration) == {1}  # one round allowed
    expect = it.within_noise & (it.error_percent <= 0.5)
    assert (it.meets_goal == expect).all()
    meta = json.loads((copy / "calibration.json").read_text())
    assert meta["goal_percent"] == 0.5 and all("0.5 % goal" in line for line in meta["summary"])


def test_verification_seeds_stay_distinct_for_many_targets_and_replicates():
    from cotton_calib.calibrate import verification_seed_index
    from cotton_calib.sim.runner import campaign_seed

    # the first scheme is kept where it was unique (resume of earlier campaigns)
    assert verification_seed_index(1, 0, 1) == 10_101 and verification_seed_index(2, 3, 10) == 10_240
    idx = {(it, t, r): verification_seed_index(it, t, r)
           for it in (1, 2, 3, 20) for t in range(12) for r in range(1, 13)}
    assert len(set(idx.values())) == len(idx)
    assert min(idx.values()) >= 10_000  # design runs use indices below
    seeds = [campaign_seed(s, i) for s in (1, 39) for i in (max(idx.values()), 9_999)]
    assert max(seeds) < 2**31 - 1
    with pytest.raises(InputError, match="allowed"):
        verification_seed_index(1, 0, 50)
