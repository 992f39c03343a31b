"""Solving the paper's model (Eq. 3) for the four targets of Eq. (8); Table 5's points on the solution sets."""

import numpy as np
import pandas as pd
import pytest

from cotton_calib.case import load_case
from cotton_calib.errors import OptimizeError
from cotton_calib.doe.optimize import on_solution_set, solutions_table, solve_target, solve_targets
from cotton_calib.doe.surface import fit_file

T5_COLS = ["restitution_e", "static_friction_mu", "rolling_friction_gamma"]


@pytest.fixture(scope="module")
def model(paper_case_dir):
    return fit_file(paper_case_dir / "table3_ccd.csv", paper_case_dir)


@pytest.fixture(scope="module")
def solutions(model, paper_case_dir):
    return solve_targets(model, load_case(paper_case_dir).targets)


def test_chosen_points_hit_their_targets_inside_bounds(solutions, paper_case_dir):
    physical = pd.read_csv(paper_case_dir / "physical.csv")
    assert [s.target for s in solutions] == list(physical["angle_mean"])
    for s in solutions:
        assert abs(s.predicted - s.target) < 0.01
        assert np.all(np.abs(s.coded) <= 1 + 1e-9)  # Eq. (8) bounds
        assert s.desirability > 0.99
        assert s.pi_low < s.predicted < s.pi_high


def test_chosen_point_is_the_level_set_point_nearest_the_centre(model, solutions):
    for s in solutions:
        # no sampled point of the level set is closer to the design centre than the chosen one
        assert np.linalg.norm(s.coded) <= np.linalg.norm(s.set_points, axis=1).min() + 1e-6
        assert np.allclose(model.predict(s.set_points), s.target, atol=1e-6)


def test_ranges_bracket_the_solution_set_and_widen_with_sd(solutions):
    for s in solutions:
        lo, hi = s.set_range[:, 0], s.set_range[:, 1]
        assert np.all(s.set_points >= lo - 1e-9) and np.all(s.set_points <= hi + 1e-9)
        assert np.all(lo <= s.coded + 1e-9) and np.all(s.coded <= hi + 1e-9)
        assert np.all(s.sd_range[:, 0] <= lo + 1e-9) and np.all(s.sd_range[:, 1] >= hi - 1e-9)
        assert np.all(s.set_range_actual[:, 0] < s.set_range_actual[:, 1])
    # 31.38° is below most of the surface: rolling friction is pinned near its low end there
    low = [s for s in solutions if s.target == pytest.approx(31.38)][0]
    assert low.set_range_actual[2, 1] < 0.035


def test_table5_points_lie_on_their_solution_sets(model, paper_case_dir):
    t5 = pd.read_csv(paper_case_dir / "table5_verification.csv", dtype={c: str for c in T5_COLS})
    for _, row in t5.iterrows():
        values = [float(row[c]) for c in T5_COLS]
        half = [0.5 * 10.0 ** -len(row[c].split(".")[1]) for c in T5_COLS]  # printed to 3 decimals → 0.0005
        check = on_solution_set(model, float(row["target_angle"]), values, half)
        assert abs(check.predicted - check.target) < 0.05
        assert check.on_set, check  # some point that rounds to the printed values predicts the target exactly
        sol = solve_target(model, float(row["target_angle"]), 0.0)
        coded = model.to_coded(np.array([values]))[0]
        assert np.all(coded >= sol.set_range[:, 0] - 0.03) and np.all(coded <= sol.set_range[:, 1] + 0.03)


def test_a_point_off_the_set_is_reported_off(model):
    check = on_solution_set(model, 33.49, [0.30, 0.45, 0.04], 0.0005)  # the design centre: 32.37°
    assert not check.on_set and check.distance_coded > 0.2


def test_unreachable_target_names_closest_angle(model):
    with pytest.raises(OptimizeError) as err:
        solve_target(model, 60.0)
    msg = str(err.value)
    assert "60.00" in msg and "closest reachable angle 40.6" in msg and "\n" not in msg
    with pytest.raises(OptimizeError, match="closest reachable angle 30"):
        solve_target(model, 20.0)


def test_solutions_table_columns(solutions):
    df = solutions_table(solutions)
    for col in ("condition", "target_deg", "target_sd_deg", "restitution", "restitution_coded", "predicted_deg",
                "pi95_low_deg", "pi95_high_deg", "restitution_set_min", "rolling_friction_sd_max", "rule"):
        assert col in df.columns
    assert len(df) == 4
