"""The design / fit / optimize commands end to end through Click (real files, real library)."""

import json

import pandas as pd
import pytest
from click.testing import CliRunner

from cotton_calib.cli import main


@pytest.fixture()
def runner():
    return CliRunner()


def test_design_command_writes_design_csv(runner, paper_case_dir, tmp_path):
    out = tmp_path / "design.csv"
    r = runner.invoke(main, ["design", str(paper_case_dir), "--out", str(out)])
    assert r.exit_code == 0, r.output
    df = pd.read_csv(out)
    assert list(df.columns) == ["run_id", "std_order", "run_order", "point_type", "restitution_coded",
                                "friction_coded", "rolling_friction_coded", "restitution", "friction",
                                "rolling_friction"]
    assert len(df) == 20
    r = runner.invoke(main, ["design", str(paper_case_dir), "--out", str(out), "--alpha", "face",
                             "--center-points", "3", "--randomize", "--seed", "5"])
    assert r.exit_code == 0, r.output
    df = pd.read_csv(out)
    assert len(df) == 17 and df["restitution_coded"].abs().max() == 1.0
    assert list(df["run_order"]) == list(range(1, 18)) and list(df["std_order"]) != list(range(1, 18))


def test_design_out_of_bounds_is_one_line_error(runner, paper_case_dir, tmp_path):
    r = runner.invoke(main, ["design", str(paper_case_dir), "--out", str(tmp_path / "d.csv"), "--alpha", "2.5"])
    assert r.exit_code != 0
    assert "error:" in r.output and "largest alpha that fits" in r.output
    assert "Traceback" not in r.output and r.output.strip().count("\n") == 0


def test_fit_and_optimize_on_the_paper(runner, paper_case_dir, tmp_path):
    r = runner.invoke(main, ["fit", str(paper_case_dir / "table3_ccd.csv"), "--case", str(paper_case_dir),
                             "--out-dir", str(tmp_path)])
    assert r.exit_code == 0, r.output
    for text in ("Lack of fit", "Pure error", "Cor total", "Adeq precision", "Predicted R²", "14.96", "0.8110",
                 "Equation in actual factors"):
        assert text in r.output
    anova = pd.read_csv(tmp_path / "anova.csv")
    assert list(anova["source"])[:2] == ["model", "a"] and "lack_of_fit" in set(anova["source"])
    doc = json.loads((tmp_path / "model.json").read_text())
    assert doc["factors"][0]["name"] == "restitution" and len(doc["terms"]) == 9

    r = runner.invoke(main, ["fit", str(paper_case_dir / "table3_ccd.csv"), "--reduce",
                             "--out-dir", str(tmp_path / "reduced")])
    assert r.exit_code == 0, r.output
    assert "bc" not in json.loads((tmp_path / "reduced" / "model.json").read_text())["terms"]

    out = tmp_path / "solutions.csv"
    r = runner.invoke(main, ["optimize", str(tmp_path / "model.json"), "--targets",
                             str(paper_case_dir / "physical.csv"), "--out", str(out)])
    assert r.exit_code == 0, r.output
    sol = pd.read_csv(out)
    assert len(sol) == 4 and (sol["predicted_deg"] - sol["target_deg"]).abs().max() < 0.01
    assert "Chosen point rule" in r.output and "design centre" in r.output

    r = runner.invoke(main, ["optimize", str(tmp_path / "model.json"), "--target", "34", "--target-sd", "1",
                             "--target", "35", "--target-sd", "0.5", "--out", str(out)])
    assert r.exit_code == 0, r.output
    assert list(pd.read_csv(out)["target_sd_deg"]) == [1.0, 0.5]

    r = runner.invoke(main, ["optimize", str(tmp_path / "model.json"), "--target", "60", "--out", str(out)])
    assert r.exit_code != 0 and "closest reachable angle" in r.output and "Traceback" not in r.output


@pytest.mark.parametrize("args, words", [
    (["fit", "missing.csv"], "not found"),
    (["optimize", "missing.json", "--target", "33"], "not found"),
    (["design", "nowhere"], "case file not found"),
])
def test_bad_paths_are_one_line_errors(runner, tmp_path, args, words):
    with runner.isolated_filesystem(temp_dir=tmp_path):
        r = runner.invoke(main, args)
    assert r.exit_code != 0 and words in r.output and "Traceback" not in r.output


def test_fit_constant_response_error(runner, paper_case_dir, tmp_path):
    df = pd.read_csv(paper_case_dir / "table3_ccd.csv").assign(angle_mean=33.0)
    p = tmp_path / "flat.csv"
    df.to_csv(p, index=False)
    r = runner.invoke(main, ["fit", str(p), "--out-dir", str(tmp_path)])
    assert r.exit_code != 0 and "constant" in r.output and "Traceback" not in r.output
