"""The whole chain on the tiny case with the real LIGGGHTS: design → run → fit → optimise → verify → report."""

import json
import shutil

import pandas as pd
import pytest

from cotton_calib.calibrate import calibrate
from cotton_calib.case import load_case

pytestmark = pytest.mark.liggghts


@pytest.fixture(scope="module")
def tiny_chain(tmp_path_factory, tiny_case_dir):
    """A copy of the tiny case with 2 centre points (16 runs) and two targets; calibrated once."""
    d = tmp_path_factory.mktemp("chain")
    case_dir = d / "case"
    shutil.copytree(tiny_case_dir, case_dir)
    toml = (case_dir / "case.toml").read_text()
    assert "[design]" in toml
    toml = toml.replace("[design]", "[design]\ncenter_points = 2", 1).replace("center_points = 6\n", "")
    (case_dir / "case.toml").write_text(toml)
    pd.DataFrame({"condition": ["low", "high"], "moisture": [10.0, 50.0], "angle_mean": [12.0, 20.0],
                  "angle_sd": [2.0, 2.0], "n": [20, 20]}).to_csv(case_dir / "physical.csv", index=False)
    case = load_case(case_dir)
    out = d / "out"
    res = calibrate(case, out, replicates=1, verify_replicates=2, max_iterations=2, progress=False)
    return case, out, res


def test_chain_writes_every_stage(tiny_chain):
    case, out, res = tiny_chain
    for name in ("design.csv", "results.csv", "model.json", "anova.csv", "solutions.csv", "verify.csv",
                 "iterations.csv", "calibration.json", "report.html"):
        assert (out / name).is_file(), name
    design = pd.read_csv(out / "design.csv")
    assert len(design) == 16
    results = pd.read_csv(out / "results.csv")
    assert len(results) == 16 and (results["status"] == "ok").sum() >= 11
    verify = pd.read_csv(out / "verify.csv")
    assert list(verify["condition"]) == ["low", "high"]
    assert (verify["verify_n"] >= 1).all()
    it = pd.read_csv(out / "iterations.csv")
    assert 2 <= len(it) <= 4 and set(it["iteration"]) <= {1, 2}
    meta = json.loads((out / "calibration.json").read_text())
    assert meta["case_hash"] == case.hash and len(meta["summary"]) == 2
    html = (out / "report.html").read_text()
    assert 'id="verification"' in html and 'id="anova"' in html
    # the remaining gap is diagnosed from the final verification replicates
    gap = json.loads((out / "diagnosis" / "gap_report.json").read_text())
    assert {b["condition"] for b in gap["budget"]} == {"low", "high"}
    assert 'id="diagnosis"' in html


def test_chosen_points_hit_what_they_were_solved_for(tiny_chain):
    _, out, res = tiny_chain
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


def test_chain_resumes_without_new_simulations(tiny_chain):
    case, out, _ = tiny_chain
    stamps = {p: p.stat().st_mtime_ns for p in out.glob("**/status.json")}
    calibrate(case, out, replicates=1, verify_replicates=2, max_iterations=2, progress=False, report=False)
    assert {p: p.stat().st_mtime_ns for p in out.glob("**/status.json")} == stamps
