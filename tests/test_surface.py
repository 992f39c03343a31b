"""Response surface on the paper's Table 3: Table 4 (ANOVA, fit statistics) and Equations (3)/(4).

The printed numbers are read from the CSVs as strings and compared at the digits printed. Fitting Table 3
exactly as printed reproduces every number except nine F values, the model SS (124.98 vs 124.97) and the
adequate precision (20.42 vs 20.41): all are consistent with a residual mean square ~0.05 % larger than the
printed angles give, i.e. with Table 3's angles having been rounded to 0.01° for print. The witness test
shows this: it finds angles within the rounding (±0.005°) of every printed Table 3 value for which *every*
printed number of Table 4 and Eq. (3) comes out to its digits.
"""

import json

import numpy as np
import pandas as pd
import pytest
from scipy.optimize import linprog

from cotton_calib.case import load_case
from cotton_calib.errors import FitError, InputError
from cotton_calib.doe.surface import SurfaceModel, fit_surface, load_fit_data, quadratic_terms

STAT_KEYS = {"R2": "r2", "R2_adj": "r2_adj", "R2_pred": "r2_pred", "CV_percent": "cv_percent",
             "adeq_precision": "adeq_precision"}
ROUNDING_SENSITIVE = {("model", "sum_of_squares"), ("stat", "adeq_precision")}  # plus every F value


@pytest.fixture(scope="module")
def case(paper_case_dir):
    return load_case(paper_case_dir)


@pytest.fixture(scope="module")
def table3(case, paper_case_dir):
    return load_fit_data(paper_case_dir / "table3_ccd.csv", case)


@pytest.fixture(scope="module")
def printed(paper_case_dir):
    """Every printed number: (source, column, printed string)."""
    out = []
    a = pd.read_csv(paper_case_dir / "table4_anova.csv", dtype=str, keep_default_na=False)
    for _, row in a.iterrows():
        for col in ("sum_of_squares", "df", "mean_square", "f_value", "p_value"):
            if row[col].strip():
                out.append((row["source"], col, row[col].strip()))
    s = pd.read_csv(paper_case_dir / "table4_fit_statistics.csv", dtype=str)
    out += [("stat", r["statistic"], r["value"]) for _, r in s.iterrows()]
    e = pd.read_csv(paper_case_dir / "equation3_coded_model.csv", dtype=str)
    out += [("coef", r["term"], r["coefficient"]) for _, r in e.iterrows()]
    assert len(out) > 60
    return out


def value(model, src, col):
    if src == "stat":
        return model.stats[STAT_KEYS[col]]
    if src == "coef":
        return model.coded_coefficients()[col]
    return float(model.anova.set_index("source").loc[src, col])


def values(model, items) -> np.ndarray:
    table = model.anova.set_index("source").to_dict("index")
    coef = model.coded_coefficients()
    return np.array([model.stats[STAT_KEYS[c]] if s == "stat" else coef[c] if s == "coef" else table[s][c]
                     for s, c, _ in items])


def matches(x, text) -> bool:
    if text.startswith("<"):
        return x < float(text[1:])
    digits = len(text.split(".")[1]) if "." in text else 0
    return round(x, digits) == float(text)


def test_table4_and_equation3_as_printed(table3, printed):
    data, factors, response = table3
    m = fit_surface(data, factors, response)
    assert m.terms == ["a", "b", "c", "ab", "ac", "bc", "a2", "b2", "c2"]
    exact = [(s, c, t) for s, c, t in printed if c != "f_value" and (s, c) not in ROUNDING_SENSITIVE]
    wrong = [(s, c, t, value(m, s, c)) for s, c, t in exact if not matches(value(m, s, c), t)]
    assert not wrong
    assert len(exact) > 45
    # the rest differ from the printed digits only by what Table 3's rounding allows (< 0.15 %)
    for s, c, t in printed:
        if (s, c, t) not in exact and not matches(value(m, s, c), t):
            assert value(m, s, c) == pytest.approx(float(t), rel=1.5e-3), (s, c, t)


def test_rounding_witness_reproduces_every_printed_number(table3, printed):
    """Angles within ±0.005° of Table 3 exist that give every printed digit (linearised search, exact check)."""
    data, factors, response = table3
    y0 = data[response].to_numpy()
    fit = lambda y: fit_surface(data.assign(**{response: y}), factors, response)  # noqa: E731
    base = fit(y0)
    items = [(s, c, t) for s, c, t in printed if c != "df"]
    s0 = values(base, items)
    h = 1e-4
    J = np.column_stack([(values(fit(y0 + h * np.eye(len(y0))[i]), items) - s0) / h for i in range(len(y0))])
    # constraints lo <= s0 + J d <= hi (intervals: ±0.48 of the printed unit), |d_i| <= t, minimise t
    n = len(y0)
    A, b = [], []
    for j, (_, _, text) in enumerate(items):
        if text.startswith("<"):
            A.append(np.r_[J[j], 0]); b.append(float(text[1:]) * 0.5 - s0[j])
            continue
        digits = len(text.split(".")[1]) if "." in text else 0
        half = 0.48 * 10.0 ** -digits
        A.append(np.r_[J[j], 0]); b.append(float(text) + half - s0[j])
        A.append(np.r_[-J[j], 0]); b.append(-(float(text) - half - s0[j]))
    for i in range(n):
        e = np.zeros(n + 1); e[i] = 1; e[n] = -1
        A.append(e.copy()); b.append(0.0)
        e[i] = -1
        A.append(e); b.append(0.0)
    res = linprog(np.r_[np.zeros(n), 1.0], A_ub=np.array(A), b_ub=np.array(b),
                  bounds=[(-0.005, 0.005)] * n + [(0, 0.005)])
    assert res.status == 0, res.message
    delta = res.x[:n]
    print(f"witness max |delta| = {np.abs(delta).max():.5f} deg")
    assert np.abs(delta).max() <= 0.005  # consistent with Table 3's printed 0.01° rounding
    witness = fit(y0 + delta)
    wrong = [(s, c, t, value(witness, s, c)) for s, c, t in printed if not matches(value(witness, s, c), t)]
    assert not wrong


def test_reduce_drops_bc_and_gives_equation4(table3, paper_case_dir):
    data, factors, response = table3
    m = fit_surface(data, factors, response, reduce=True)
    assert m.removed_terms == ["bc"]
    eq3 = pd.read_csv(paper_case_dir / "equation3_coded_model.csv", dtype=str)
    eq4 = eq3[eq3["term"] != "bc"]  # the paper: Eq. (4) is Eq. (3) without bc
    coef = m.coded_coefficients()
    assert set(coef) == set(eq4["term"])
    for term, text in zip(eq4["term"], eq4["coefficient"]):
        assert matches(coef[term], text), term


def test_hierarchy_is_kept_when_reducing():
    rng = np.random.default_rng(3)
    x = rng.uniform(-1.5, 1.5, size=(30, 2))
    y = 10 + 0.0 * x[:, 0] + 3 * x[:, 1] + 2 * x[:, 0] * x[:, 1] + rng.normal(0, 0.05, 30)
    from cotton_calib.case import Factor
    fs = (Factor("u", "u", "-", 0, 1, (-9, 9)), Factor("v", "v", "-", 0, 1, (-9, 9)))
    data = pd.DataFrame({"a": x[:, 0], "b": x[:, 1], "y": y})
    m = fit_surface(data, fs, "y", reduce=True)
    assert "ab" in m.terms and "a" in m.terms  # a is insignificant alone but ab needs it
    assert "a2" not in m.terms and "b2" not in m.terms


def test_actual_equation_agrees_with_coded(table3):
    data, factors, response = table3
    m = fit_surface(data, factors, response)
    coded = np.array([[0.3, -0.7, 1.2], [-1.5, 0.2, 0.0]])
    actual = m.to_actual(coded)
    ac = m.actual_coefficients()
    names = [f.name for f in factors]
    for xa, xc in zip(actual, coded):
        v = dict(zip(names, xa))
        y = ac["intercept"] + sum(ac[n] * v[n] + ac[f"{n}^2"] * v[n] ** 2 for n in names)
        y += sum(ac[f"{p}*{q}"] * v[p] * v[q] for i, p in enumerate(names) for q in names[i + 1:])
        assert y == pytest.approx(m.predict(xc), abs=1e-9)
        assert m.predict(xa, coded=False) == pytest.approx(m.predict(xc), abs=1e-9)


def test_json_round_trip_prediction_interval_and_refit(table3, tmp_path):
    data, factors, response = table3
    m = fit_surface(data, factors, response)
    m.to_json(tmp_path / "model.json")
    doc = json.loads((tmp_path / "model.json").read_text())
    for key in ("schema_version", "factors", "terms", "coefficients_coded", "coefficients_actual", "anova",
                "fit_statistics", "sigma2", "xtx_inv", "data"):
        assert key in doc
    assert doc["factors"][0]["bounds"] == [0.0, 1.0]
    m2 = SurfaceModel.from_json(tmp_path / "model.json")
    x = np.array([[0.1, 0.2, -0.4], [1, 1, 1]])
    assert np.allclose(m2.predict(x), m.predict(x))
    pred, lo, hi = m2.prediction_interval(x, 0.95)
    # at the centre the PI half width is t(10)·σ·sqrt(1 + h); widen with level
    assert np.all(lo < pred) and np.all(pred < hi)
    _, lo99, hi99 = m2.prediction_interval(x, 0.99)
    assert np.all(hi99 - lo99 > hi - lo)
    # refit with extra rows: more data, same terms; pure error gains a degree of freedom from a centre repeat
    extra = pd.DataFrame({"restitution": [0.30], "friction": [0.45], "rolling_friction": [0.04], response: [32.4]})
    m3 = m2.refit(extra)
    assert m3.stats["n"] == 21 and m3.terms == m.terms
    pe = m3.anova.set_index("source").loc["pure_error", "df"]
    assert pe == 6


def test_replicate_rows_give_pure_error_from_replicates(case, tmp_path):
    rng = np.random.default_rng(0)
    from cotton_calib.doe.design import design_for_case
    d = design_for_case(case, center_points=1)
    rows = []
    for rep in (1, 2):
        for _, r in d.iterrows():
            x = r[["restitution_coded", "friction_coded", "rolling_friction_coded"]].to_numpy(float)
            angle = 32 + 2 * x[2] + 1 * x[0] + 0.5 * x[0] ** 2 + rng.normal(0, 0.3)
            rows.append({"sim_id": f"{r['run_id']}-{rep}", "run_id": r["run_id"], "replicate": rep,
                         "status": "ok", **r.to_dict(), "angle_deg": angle})
    rows.append({**rows[0], "sim_id": "R01-3", "status": "failed", "angle_deg": 99.0})
    pd.DataFrame(rows).to_csv(tmp_path / "results.csv", index=False)
    data, factors, response = load_fit_data(tmp_path / "results.csv")  # factors inferred without a case
    assert response == "angle_deg" and len(data) == 30
    assert factors[0].low == pytest.approx(0.15) and factors[2].high == pytest.approx(0.06)
    m = fit_surface(data, factors, response)
    assert m.anova.set_index("source").loc["pure_error", "df"] == 15
    assert m.coded_coefficients()["c"] == pytest.approx(2, abs=0.3)


@pytest.mark.parametrize("mutate, cls, words", [
    (lambda df: df.drop(columns=["b"]), InputError, "factor columns"),
    (lambda df: df.drop(columns=["angle_mean"]), InputError, "angle_mean"),
    (lambda df: df.assign(angle_mean=df["angle_mean"].astype(str).where(df.index != 3, "n/a")), InputError,
     "row 5"),
    (lambda df: df.head(9), FitError, "9 runs"),
    (lambda df: df.assign(angle_mean=33.0), FitError, "constant"),
    (lambda df: df.assign(c=df["a"]), FitError, "singular"),
])
def test_bad_input_one_line_errors(case, paper_case_dir, tmp_path, mutate, cls, words):
    df = mutate(pd.read_csv(paper_case_dir / "table3_ccd.csv"))
    p = tmp_path / "bad.csv"
    df.to_csv(p, index=False)
    with pytest.raises(cls) as err:
        data, factors, response = load_fit_data(p, case)
        fit_surface(data, factors, response)
    assert words in str(err.value) and "\n" not in str(err.value)


def test_quadratic_terms_order():
    assert quadratic_terms(2) == ["a", "b", "ab", "a2", "b2"]


def test_actual_columns_are_coded_with_the_case(case, paper_case_dir, tmp_path):
    t3 = pd.read_csv(paper_case_dir / "table3_ccd.csv")
    df = pd.DataFrame({f.name: f.center + t3[letter] * f.half_range for letter, f in zip("abc", case.factors)})
    df["angle_deg"] = t3["angle_mean"]
    df.to_csv(tmp_path / "actual.csv", index=False)
    data, factors, response = load_fit_data(tmp_path / "actual.csv", case)
    assert np.allclose(data[["a", "b", "c"]].to_numpy(), t3[["a", "b", "c"]].to_numpy())
    m = fit_surface(data, factors, response)
    assert m.coded_coefficients()["c"] == pytest.approx(2.1745, abs=1e-3)
