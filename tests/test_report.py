"""The HTML report, built from the files of the paper's statistics (fit + optimize on Table 3)."""

import re

import pandas as pd

from cotton_calib.case import load_case
from cotton_calib.doe.optimize import solutions_table, solve_targets
from cotton_calib.report.html import build_report
from cotton_calib.doe.surface import anova_table, fit_file


def test_report_from_paper_statistics(tmp_path, paper_case_dir):
    case = load_case(paper_case_dir)
    model = fit_file(paper_case_dir / "table3_ccd.csv", case=case)
    model.to_json(tmp_path / "model.json")
    anova_table(model).to_csv(tmp_path / "anova.csv", index=False)
    solutions_table(solve_targets(model, case.targets)).to_csv(tmp_path / "solutions.csv", index=False)
    # the paper's Table 5 as a verification table
    t5 = pd.read_csv(paper_case_dir / "table5_verification.csv")
    verify = pd.DataFrame({"condition": [t.condition for t in case.targets], "target_deg": t5.target_angle,
                           "verify_mean_deg": t5.sim_angle_mean, "verify_sd_deg": t5.sim_angle_sd,
                           "error_percent": t5.error_percent})
    verify.to_csv(tmp_path / "verify.csv", index=False)

    html_path = build_report(tmp_path, title="paper")
    html = html_path.read_text()
    for section in ("anova", "solutions", "verification"):
        assert f'id="{section}"' in html
    images = re.findall(r'src="data:image/png;base64,([A-Za-z0-9+/=]+)"', html)
    # effects, interactions, predicted-vs-actual, residuals, normal plot, 4 solution sets, verification
    assert len(images) >= 10
    assert all(len(b) > 2000 for b in images)
    assert "&lt; 0.0001" in html  # the model p-value printed as Design-Expert does
    assert (tmp_path / "figures" / "verification.png").stat().st_size > 0


def test_report_rejects_missing_folder(tmp_path):
    from click.testing import CliRunner

    from cotton_calib.cli import main

    res = CliRunner().invoke(main, ["report", str(tmp_path / "nope")])
    assert res.exit_code != 0
    assert "not a calibration folder" in res.output and "Traceback" not in res.output
