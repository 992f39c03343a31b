"""Central composite design: the paper's Table 2 levels and Table 3 coded runs, alphas, bounds errors."""

import dataclasses

import numpy as np
import pandas as pd
import pytest
from numpy.testing import assert_allclose

from cotton_calib.case import load_case
from cotton_calib.doe.design import (
    actual_to_coded, ccd_coded, coded_to_actual, design_for_case, max_alpha, resolve_alpha,
)
from cotton_calib.errors import DesignError


@pytest.fixture(scope="module")
def case(paper_case_dir):
    return load_case(paper_case_dir)


def test_table3_coded_runs_in_standard_order(case, paper_case_dir):
    table3 = pd.read_csv(paper_case_dir / "table3_ccd.csv")
    d = design_for_case(case)
    assert len(d) == len(table3) == 20
    assert list(d["std_order"]) == list(table3["run"])
    coded = d[[f"{f.name}_coded" for f in case.factors]].to_numpy().round(3)
    assert_allclose(coded, table3[["a", "b", "c"]].to_numpy())
    assert list(d["point_type"]) == ["factorial"] * 8 + ["axial"] * 6 + ["center"] * 6
    assert list(d["run_id"][:3]) == ["R01", "R02", "R03"]


def test_table2_actual_levels(case, paper_case_dir):
    table2 = pd.read_csv(paper_case_dir / "table2_levels.csv")
    d = design_for_case(case)
    cols = {"restitution": "restitution_e", "friction": "static_friction_mu",
            "rolling_friction": "rolling_friction_gamma"}
    for name, col in cols.items():
        for level, expected in zip(table2["level"], table2[col]):
            rows = d[np.isclose(d[f"{name}_coded"].round(3), level)]
            assert len(rows), (name, level)
            assert set(rows[name].round(3)) == {expected}, (name, level)


def test_alpha_choices_and_orthogonality():
    assert resolve_alpha("rotatable", 3, 6) == pytest.approx(8 ** 0.25)
    assert resolve_alpha("face", 3, 6) == 1.0
    assert resolve_alpha(1.3, 3, 6) == 1.3
    # orthogonal alpha: the centred square columns of the design are orthogonal (and match the textbook formula)
    a = resolve_alpha("orthogonal", 3, 6)
    x = ccd_coded(3, a, 6)[["a", "b", "c"]].to_numpy() ** 2
    x -= x.mean(axis=0)
    assert abs(x[:, 0] @ x[:, 1]) < 1e-9
    f, t = 8, 6 + 6
    assert a == pytest.approx(((np.sqrt(f + t) - np.sqrt(f)) ** 2 * f / 4) ** 0.25)
    with pytest.raises(DesignError, match="alpha"):
        resolve_alpha("steep", 3, 6)


def test_center_points_and_k():
    d = ccd_coded(2, "rotatable", 3)
    assert len(d) == 4 + 4 + 3
    assert d.iloc[4][["a", "b"]].tolist() == pytest.approx([-np.sqrt(2), 0])


def test_coded_actual_round_trip(case):
    d = ccd_coded(3, "rotatable", 1)
    back = actual_to_coded(coded_to_actual(d, case.factors), case.factors)
    assert_allclose(back.to_numpy(), d[["a", "b", "c"]].to_numpy(), atol=1e-12)


def test_randomized_run_order_is_a_seeded_permutation(case):
    d1 = design_for_case(case, randomize=True, seed=7)
    d2 = design_for_case(case, randomize=True, seed=7)
    d3 = design_for_case(case, randomize=True, seed=8)
    assert list(d1["run_order"]) == list(range(1, 21))
    assert list(d1["std_order"]) == list(d2["std_order"])
    assert list(d1["std_order"]) != list(d3["std_order"])
    assert sorted(d1["std_order"]) == list(range(1, 21))
    # a run id stays with its design point whatever the run order
    row = d1[d1["run_id"] == "R09"].iloc[0]
    assert row["restitution_coded"] == pytest.approx(-8 ** 0.25)


def test_axial_point_outside_bounds_names_point_bound_and_alpha(case):
    f0 = case.factors[0]
    narrow = dataclasses.replace(f0, low=0.05, high=0.45)  # centre 0.25, half 0.2: -1.682 → -0.086
    c = case.with_changes(factors=(narrow, *case.factors[1:]))
    assert max_alpha(c.factors) == pytest.approx(1.25)
    with pytest.raises(DesignError) as err:
        design_for_case(c)
    msg = str(err.value)
    assert "axial point std_order 9" in msg and "restitution" in msg and "1.25" in msg and "bound 0" in msg
    assert "\n" not in msg
    assert len(design_for_case(c, alpha=1.2)) == 20  # a smaller alpha fits
    with pytest.raises(DesignError):  # restitution = 0 is excluded: alpha exactly 1.25 must fail too
        design_for_case(c, alpha=1.25)


def test_point_actual_clips_to_the_bounds_and_never_reaches_an_exclusive_one(case):
    """Restitution's lower bound 0.05 is exclusive in LIGGGHTS: a coded point far below maps just above it."""
    from cotton_calib.doe.design import point_actual

    e = next(f for f in case.factors if f.name == "restitution")
    assert e.min_exclusive
    far = point_actual(case.factors, [-100.0, 0.0, 1e4])
    assert e.bounds[0] < far["restitution"] < e.bounds[0] + 1e-5
    assert far["rolling_friction"] == case.factors[2].bounds[1]
    centre = point_actual(case.factors, [0.0, 0.0, 0.0])
    assert centre == {f.name: pytest.approx(f.center) for f in case.factors}



def test_point_coded_inverts_point_actual_inside_the_bounds(case):
    from cotton_calib.doe.design import point_actual, point_coded

    x = np.array([0.7, -1.2, 1.5])
    assert point_coded(case.factors, point_actual(case.factors, x)) == pytest.approx(x)
