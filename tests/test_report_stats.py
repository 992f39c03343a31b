"""Statistics figures: each function writes a non-empty PNG of a sensible size."""

import pytest
from matplotlib.image import imread

from cotton_calib.report import figures as rs
from cotton_calib.doe.optimize import solve_target
from cotton_calib.doe.surface import fit_file


@pytest.fixture(scope="module")
def model(paper_case_dir):
    return fit_file(paper_case_dir / "table3_ccd.csv", paper_case_dir)


def _check_png(path):
    assert path.exists() and path.stat().st_size > 5000
    img = imread(path)
    assert img.shape[0] > 200 and img.shape[1] > 200
    assert img[..., :3].std() > 0.05  # not a blank canvas


def test_each_figure_writes_a_png(model, tmp_path):
    for fn in (rs.plot_single_factor, rs.plot_predicted_vs_actual, rs.plot_residuals_vs_predicted,
               rs.plot_normal_residuals):
        _check_png(fn(model, tmp_path / f"{fn.__name__}.png"))
    _check_png(rs.plot_interaction(model, tmp_path / "ac.png", "ac"))


def test_plot_all_with_a_solution_set(model, tmp_path):
    sol = solve_target(model, 31.38, 2.02, condition="moisture 50%")
    paths = rs.plot_all(model, tmp_path / "figs", [sol])
    assert [p.name for p in paths][-1] == "solution_set_1.png" and len(paths) == 6
    for p in paths:
        _check_png(p)


def test_solution_set_for_a_bare_target(model, tmp_path):
    _check_png(rs.plot_solution_set(model, tmp_path / "s.png", target=34.0))
    _check_png(rs.plot_solution_set(model, 33.0, tmp_path / "t.png"))  # the order report.py uses
