"""The simulator seam: the analytic stand-in behind the real runner, and both simulators' contract."""

import json

import numpy as np
import pandas as pd
import pytest

from cotton_calib import CASES
from cotton_calib.calibrate import calibrate
from cotton_calib.case import load_case
from cotton_calib.doe.design import design_for_case
from cotton_calib.errors import MeasureError
from cotton_calib.progress import CampaignProgress
from cotton_calib.sim.analytic import AnalyticSimulator, CodedQuadratic, equation3
from cotton_calib.sim.runner import SimSpec, run_design, run_specs
from cotton_calib.sim.simulator import Attempt, LiggghtsSimulator, Simulator

EQ3 = CASES / "liang2022" / "equation3_coded_model.csv"


@pytest.fixture(scope="module")
def quick():
    return load_case(CASES / "quick")


def _centre(case):
    return {f.name: f.center for f in case.factors}


def test_both_simulators_follow_the_protocol():
    for sim in (LiggghtsSimulator(), equation3()):
        assert isinstance(sim, Simulator)
        assert sim.name and isinstance(sim.parallel, bool)
    assert LiggghtsSimulator().parallel and not equation3().parallel
    assert Attempt(False, "jammed").status == "failed" and Attempt(True).status == "ok"


def test_the_stand_in_is_the_papers_equation3_at_every_point(quick):
    """The true angle is Eq. 3 in the case's coded factors (a corner is the sum of its coefficients)."""
    eq3 = CodedQuadratic.from_csv(EQ3)
    coef = pd.read_csv(EQ3).set_index("term")["coefficient"]
    assert eq3(quick, _centre(quick))["angle_deg"] == pytest.approx(coef["intercept"])
    corner = {f.name: f.high for f in quick.factors}
    assert eq3(quick, corner)["angle_deg"] == pytest.approx(coef.sum())
    low_a = {**_centre(quick), "restitution": quick.factor("restitution").low}
    assert eq3(quick, low_a)["angle_deg"] == pytest.approx(coef["intercept"] - coef["a"] + coef["a2"])


def test_the_same_seed_gives_the_same_heap_and_seeds_scatter_as_the_noise_says(quick, tmp_path):
    sim = equation3()
    specs = [SimSpec(f"C-{i}", _centre(quick), seed=100003 + 2 * i) for i in range(200)]
    a = run_specs(quick, specs, tmp_path / "a", simulator=sim, progress=False)
    b = run_specs(quick, specs[:5], tmp_path / "b", simulator=sim, progress=False)
    np.testing.assert_array_equal(a["angle_deg"].to_numpy()[:5], b["angle_deg"].to_numpy())
    assert (a["status"] == "ok").all() and a["angle_deg"].nunique() == 200
    assert a["angle_deg"].mean() == pytest.approx(32.37, abs=3 * 1.5 / np.sqrt(200))
    assert a["angle_deg"].std() == pytest.approx(1.5, rel=0.15)
    st = json.loads((tmp_path / "a" / "runs" / "C-0" / "status.json").read_text())
    assert st["simulator"] == "analytic" and st["measurement"]["angle_deg"] == a.loc[0, "angle_deg"]


def test_a_design_campaign_resumes_and_another_simulator_runs_again(quick, tmp_path):
    """The runner's resume works through the seam: a finished stand-in run is kept, its heap file is what
    tells it is complete, and a run made by another simulator is not taken for one of this one's."""
    design = design_for_case(quick)
    first = run_design(quick, design, tmp_path, simulator=equation3(), progress=False)
    assert len(first) == 20 and (first["status"] == "ok").all()
    bar = CampaignProgress(enabled=False)
    again = run_design(quick, design, tmp_path, simulator=equation3(), progress=bar)
    assert (bar.kept, bar.executed) == (20, 0) and again["angle_deg"].equals(first["angle_deg"])
    (tmp_path / "runs" / "R01-1" / "analytic_heap.json").unlink()  # its heap is gone: simulated again
    bar = CampaignProgress(enabled=False)
    run_design(quick, design, tmp_path, simulator=equation3(), progress=bar)
    assert (bar.kept, bar.executed) == (19, 1)
    other = AnalyticSimulator(CodedQuadratic.from_csv(EQ3), name="other")
    bar = CampaignProgress(enabled=False)
    run_design(quick, design, tmp_path, simulator=other, progress=bar)
    assert bar.executed == 20


def test_a_point_where_runs_fail_is_a_recorded_repeatable_failure(quick, tmp_path):
    """A failing point is retried once with a new seed, recorded with both attempts' reasons, and kept on
    resume as a final failure (the same inputs fail again); the campaign goes on."""
    sim = AnalyticSimulator(CodedQuadratic.from_csv(EQ3),
                            fails=lambda case, f: "stems stuck in the funnel" if f["friction"] > 0.5 else None)
    specs = [SimSpec("ok-1", _centre(quick), seed=100003),
             SimSpec("jam-1", {**_centre(quick), "friction": 0.55}, seed=100019)]
    df = run_specs(quick, specs, tmp_path, simulator=sim, progress=False).set_index("sim_id")
    assert df.loc["ok-1", "status"] == "ok" and df.loc["jam-1", "status"] == "failed"
    assert df.loc["jam-1", "attempts"] == 2 and df.loc["jam-1", "reason"].count("stems stuck") == 2
    assert json.loads((tmp_path / "runs" / "jam-1" / "status.json").read_text())["final_failure"] is True
    bar = CampaignProgress(enabled=False)
    run_specs(quick, specs, tmp_path, simulator=sim, progress=bar)
    assert bar.executed == 0


def test_a_measurement_edit_measures_the_kept_heaps_again(quick, tmp_path):
    import dataclasses

    spec = SimSpec("M-1", _centre(quick), seed=100043)
    run_specs(quick, [spec], tmp_path, simulator=equation3(), progress=False)
    edited = quick.with_changes(measurement=dataclasses.replace(quick.measurement, azimuths=4))
    bar = CampaignProgress(enabled=False)
    row = run_specs(edited, [spec], tmp_path, simulator=equation3(), progress=bar).iloc[0]
    assert bar.executed == 1 and row["status"] == "ok"  # measured again, not simulated again
    st = json.loads((tmp_path / "runs" / "M-1" / "status.json").read_text())
    assert st["measured_with"] == edited.measurement_hash


def test_the_stand_ins_photos_show_its_heap(quick, tmp_path):
    sim = AnalyticSimulator(lambda case, f: {"angle_deg": 30.0, "height_m": 0.05, "discharge_time_s": 1.2},
                            noise_sd=0.0)
    run_specs(quick, [SimSpec("P-1", _centre(quick), seed=100003)], tmp_path, simulator=sim, progress=False)
    obs = sim.photograph(tmp_path / "runs" / "P-1", azimuths=(0.0, 90.0))
    assert obs == {"angle_deg": 30.0, "angle_left_deg": 30.0, "angle_right_deg": 30.0, "height_m": 0.05}
    row = pd.read_csv(tmp_path / "results.csv").iloc[0]
    assert row["discharge_time_s"] == 1.2 and row["height_m"] == 0.05
    with pytest.raises(MeasureError, match="no analytic_heap.json"):
        sim.photograph(tmp_path)


def test_calibrate_closes_the_loop_on_the_stand_in_in_seconds(quick, tmp_path):
    """The whole chain on the stand-in: the quick case's four targets are met to within the verification's
    own noise, and the true angle at each calibrated point (Eq. 3, free of heap noise) is close to its
    target."""
    sim = equation3()
    res = calibrate(quick, tmp_path, verify_replicates=4, max_iterations=3, simulator=sim, progress=False,
                    report=False, diagnose=False, strategy="classic")
    verify = res.verify.set_index("condition")
    for s in res.solutions:
        true = sim.truth(quick, dict(zip(s.factor_names, s.actual)))["angle_deg"]
        assert abs(true - s.target) < 1.5, (s.condition, true, s.target)
    assert (verify["verify_n"] == 4).all()
    assert "paper_error_percent" in verify.columns  # the quick case declares the paper's Table 5
