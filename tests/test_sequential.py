"""The sequential calibration (calibrate's default): its pieces on known answers, and the whole chain on the
analytic stand-in (the paper's Eq. 3 with heap noise) — its files, its resume, its spend, and its true error
on a fixed set of draws within the bound docs/calibration.md states."""

import dataclasses
import json

import numpy as np
import pandas as pd
import pytest
from click.testing import CliRunner

from cotton_calib import CASES
from cotton_calib.calibrate import calibrate
from cotton_calib.case import load_case
from cotton_calib.cli import main
from cotton_calib.doe.design import ccd_coded
from cotton_calib.doe.optimize import mean_variance, solve_target
from cotton_calib.doe.sequential import (SequentialSettings, allocate, local_bias, prediction_se, reduced,
                                         residual_mean_variance, settled)
from cotton_calib.doe.surface import fit_surface
from cotton_calib.errors import InputError
from cotton_calib.progress import CampaignProgress
from cotton_calib.sim.analytic import AnalyticSimulator, CodedQuadratic

EQ3 = CodedQuadratic.from_csv(CASES / "liang2022" / "equation3_coded_model.csv")
#: the fixed draws of the accuracy test (design seed, heap noise SD)
DRAWS = ((11, 1.2), (12, 1.5), (13, 1.8))
#: the bound it checks, from docs/calibration.md's figures at 32 runs (report draws: median 0.24°, 90th
#: percentile 0.59°, 99th 0.94°): the median of these 12 errors within 0.35° (a margin for 12 errors instead
#: of 200) and none beyond 1.0°
MEDIAN_BOUND, MAX_BOUND = 0.35, 1.0


@pytest.fixture(scope="module")
def quick():
    return load_case(CASES / "quick")


def _model(extra=None):
    """Eq. 3 fitted exactly on a 16-run CCD (noise-free: a known surface with a CCD's (X'X)⁻¹)."""
    quick = load_case(CASES / "quick")
    x = ccd_coded(3, "rotatable", 2)[["a", "b", "c"]]
    if extra is not None:
        x = pd.concat([x, pd.DataFrame(extra, columns=["a", "b", "c"])], ignore_index=True)
    rng = np.random.default_rng(0)
    y = [EQ3(quick, {f.name: f.center + v * f.half_range for f, v in zip(quick.factors, row)})["angle_deg"]
         for row in x.to_numpy()]
    return fit_surface(x.assign(angle_deg=np.array(y) + rng.normal(0, 0.1, len(y))), quick.factors)


def test_allocation_gives_the_next_run_to_the_point_the_surface_knows_least():
    a, b = [0.0, 0.0, 0.0], [0.8, -0.8, 0.8]
    model = _model()
    # premise: with 2 centre points the centre is known less well than b
    assert mean_variance(model, [a])[0] > mean_variance(model, [b])[0]
    assert allocate(model, [a, b], 1) == [0]
    # many runs at the centre already: now b gets it
    model = _model(extra=[a] * 12)
    assert allocate(model, [a, b], 1) == [1]
    # a batch spreads: the second pick sees the first one's run
    picks = allocate(_model(), [a, b, [-0.8, 0.8, -0.8]], 3)
    assert len(picks) == 3 and len(set(picks)) >= 2


def test_allocation_can_give_every_listed_point_a_run_first():
    a, b, c = [0.0, 0.0, 0.0], [0.8, -0.8, 0.8], [-0.8, 0.8, -0.8]
    model = _model(extra=[a] * 12)  # the centre is pinned: the rule alone would not go there
    assert 0 not in allocate(model, [a, b, c], 1)
    assert allocate(model, [a, b, c], 1, first=[0]) == [0]
    picks = allocate(model, [a, b, c], 4, first=[0, 1, 2])
    assert sorted(picks[:3]) == [0, 1, 2]  # once each, then the rule decides


def test_a_reduced_surface_drops_only_what_its_criterion_and_hierarchy_allow():
    quick = load_case(CASES / "quick")
    x = ccd_coded(3, "rotatable", 6)[["a", "b", "c"]]
    rng = np.random.default_rng(1)
    y = 30 + 2 * x["a"] + 1.5 * x["a"] * x["b"] + rng.normal(0, 0.2, len(x))  # no c, no squares
    full = fit_surface(x.assign(angle_deg=y), quick.factors)
    assert reduced(full, "none") is full
    for how in ("p", "aic"):
        r = reduced(full, how)
        # c gone means every term containing it went before (hierarchy); what is real stays
        assert {"a", "b", "ab"} <= set(r.terms) and "c" not in r.terms
        assert {"c", "ac", "bc", "c2"} <= set(r.removed_terms) and not set(r.removed_terms) & set(r.terms)
        assert r.df_resid > full.df_resid and abs(r.predict([0.2, 0.1, 0.0]) - full.predict([0.2, 0.1, 0.0])) < 0.3
    with pytest.raises(InputError, match="criterion = 'bic'; allowed: p, aic"):
        fit_surface(x.assign(angle_deg=y), quick.factors, reduce=True, criterion="bic")


def test_the_precise_rule_picks_a_solution_point_with_a_smaller_prediction_se():
    model = _model()
    centre = solve_target(model, 33.49, ranges=False)
    precise = solve_target(model, 33.49, rule="precise", ranges=False)
    assert abs(model.predict(precise.coded) - 33.49) < 1e-6 and abs(model.predict(centre.coded) - 33.49) < 1e-6
    assert prediction_se(model, precise.coded) <= prediction_se(model, centre.coded) + 1e-9
    assert "standard error" in precise.rule and np.isnan(precise.set_range).all()
    with pytest.raises(Exception, match="rule = 'best'; allowed: centre, precise"):
        solve_target(model, 33.49, rule="best")


def _biased_fit(offset: float, n: int, rng):
    """Eq. 3 with heap noise (SD 1.5) on a 16-run CCD plus ``n`` runs at one point that read ``offset`` high
    (a local bias the quadratic cannot follow), fitted on all: the model, the runs' coded points and residuals."""
    quick = load_case(CASES / "quick")
    p = np.array([[0.5, -0.5, 0.3]] * n)
    x = np.vstack([ccd_coded(3, "rotatable", 2)[["a", "b", "c"]].to_numpy(float), p])
    y = np.array([EQ3(quick, {f.name: f.center + v * f.half_range for f, v in zip(quick.factors, row)})["angle_deg"]
                  for row in x]) + rng.normal(0, 1.5, len(x))
    y[-n:] += offset
    model = fit_surface(pd.DataFrame(x, columns=["a", "b", "c"]).assign(angle_deg=y), quick.factors)
    return model, p, y[-n:] - model.predict(p)


def test_a_bias_needs_three_runs_and_significance_under_the_fit():
    rng = np.random.default_rng(3)
    model, p, r = _biased_fit(4.0, 4, rng)
    test = local_bias(model, p, r, 0.05)
    assert test.significant and test.bias == pytest.approx(r.mean()) and test.bias > 1.0
    # the fit pulls itself towards its own runs: their mean residual scatters less than σ/√n
    assert 0 < residual_mean_variance(model, p) < 1 / len(p)
    model, p, r = _biased_fit(4.0, 2, rng)
    assert local_bias(model, p, r, 0.05).bias == 0.0  # too few runs
    # Bonferroni over the targets: a stricter critical value for four targets than for one
    assert local_bias(model, p, r, 0.05, tests=4).critical > local_bias(model, p, r, 0.05).critical


def test_the_bias_test_holds_its_false_alarm_rate_on_noise():
    """No bias, 4 runs at the point: the test fires on no more than about ``alpha`` of the draws (σ̂ includes
    the tested runs, so it errs on the side of no bias; a false alarm moves the answer by about a degree)."""
    rng = np.random.default_rng(4)
    fired = [local_bias(*_biased_fit(0.0, 4, rng), 0.05).significant for _ in range(80)]
    assert np.mean(fired) <= 0.1, np.mean(fired)


def test_a_target_stops_inside_its_se_and_the_surfaces_precision():
    assert settled(0.3, 0.5, 4, 0.2, 0.25)
    assert not settled(0.6, 0.5, 4, 0.2, 0.25)  # outside its SE
    assert not settled(0.3, 0.5, 4, 0.3, 0.25)  # the surface not yet precise there
    assert not settled(0.3, 0.5, 1, 0.2, 0.25)  # one run has no SE
    assert not settled(0.0, 0.5, 4, 0.0, 0.0)  # precision 0: only the budget stops it
    assert settled(0.6, 0.5, 4, 0.2, 0.25, tolerance=0.7)


def test_settings_refuse_bad_values_in_one_line():
    assert SequentialSettings().total(24, 4) == 32 and SequentialSettings(budget=40).total(24, 4) == 40
    for kw, text in (({"budget": 0}, "sequential budget = 0; allowed"), ({"batch": 0}, "batch = 0"),
                     ({"precision_deg": -1.0}, "precision_deg = -1.0"),
                     ({"reduce": "bic"}, "reduce = 'bic'; allowed: none, p, aic"),
                     ({"own_run_first": 1}, "own_run_first = 1; allowed: true or false")):
        with pytest.raises(InputError, match=text):
            SequentialSettings(**kw)


def _calibrate(case, out, seed: int, sd: float, **kw):
    case = case.with_changes(design=dataclasses.replace(case.design, seed=seed))
    sim = AnalyticSimulator(EQ3, noise_sd=sd)
    res = calibrate(case, out, simulator=sim, progress=kw.pop("progress", False), report=False, diagnose=False, **kw)
    return case, sim, res


def _true_errors(case, sim, out) -> list[float]:
    sol = pd.read_csv(out / "solutions_final.csv")
    return [abs(sim.truth(case, {n: r[n] for n in case.factor_names})["angle_deg"] - t.angle_mean)
            for (_, r), t in zip(sol.iterrows(), case.targets)]


@pytest.fixture(scope="module")
def chains(quick, tmp_path_factory):
    """The default calibration of the quick case's four targets on each fixed draw (32 runs each)."""
    root = tmp_path_factory.mktemp("sequential")
    return [(root / f"d{seed}", *_calibrate(quick, root / f"d{seed}", seed, sd)) for seed, sd in DRAWS]


def test_the_default_spends_its_budget_and_writes_every_stage(chains):
    out, case, _, res = chains[0]
    meta = json.loads((out / "calibration.json").read_text())
    assert meta["strategy"] == "sequential" and meta["simulations"] <= 32
    assert meta["sequential"]["budget_runs"] == 32
    assert len(pd.read_csv(out / "design.csv")) == 24  # the first design: the CCD with 10 centre points
    for name in ("results.csv", "model.json", "solutions.csv", "solutions_final.csv", "verify.csv",
                 "verify_runs.csv", "iterations.csv", "model_refit.json"):
        assert (out / name).is_file(), name
    runs = sum(len(pd.read_csv(p)) for p in (out / "verify").glob("round*/results.csv"))
    assert 24 + runs == meta["simulations"]
    assert all(len(pd.read_csv(p)) <= 2 for p in (out / "verify").glob("round*/results.csv"))  # batches of 2
    verify = pd.read_csv(out / "verify.csv")
    assert list(verify["condition"]) == [t.condition for t in case.targets]
    assert verify["surface_se_deg"].notna().all()
    # every run belongs to the target it was made for (a target whose point the others' runs pin may get none)
    assert verify["verify_n"].sum() == runs
    assert "standard error" in pd.read_csv(out / "solutions.csv")["rule"].iloc[0]


def test_the_default_calibration_is_within_its_stated_bound_on_fixed_draws(chains):
    errors = np.array([e for out, case, sim, _ in chains for e in _true_errors(case, sim, out)])
    assert len(errors) == 4 * len(DRAWS)
    assert np.median(errors) <= MEDIAN_BOUND, errors
    assert errors.max() <= MAX_BOUND, errors


def test_no_bias_is_taken_from_noise_on_the_quadratic_stand_in(chains):
    """The stand-in is exactly quadratic: every local bias on it is a false alarm (the tail of the rule that
    tested on the runs' own scatter)."""
    for out, *_ in chains:
        it = pd.read_csv(out / "iterations.csv")
        assert "bias_t" in it and (it["solved_for_deg"] == it["target_deg"]).all(), it["bias_t"].abs().max()


def test_the_default_resumes_without_new_simulations(chains, quick):
    out, _, _, _ = chains[0]
    stamps = {p: p.stat().st_mtime_ns for p in out.glob("**/status.json")}
    bar = CampaignProgress(enabled=False)
    _calibrate(quick, out, DRAWS[0][0], DRAWS[0][1], progress=bar)
    assert {p: p.stat().st_mtime_ns for p in out.glob("**/status.json")} == stamps
    spent = json.loads((out / "calibration.json").read_text())["simulations"]
    assert bar.executed == 0 and bar.kept == bar.total == spent


def test_bad_budgets_are_one_line_errors(tmp_path):
    quick = str(CASES / "quick")
    r = CliRunner().invoke(main, ["calibrate", quick, "--classic", "--budget", "40", "--out", str(tmp_path / "a")])
    assert r.exit_code != 0 and "--budget 40 with --classic; allowed" in r.output and "Traceback" not in r.output
    r = CliRunner().invoke(main, ["calibrate", quick, "--budget", "10", "--out", str(tmp_path / "b")])
    assert r.exit_code != 0 and "budget = 10 simulations; allowed: more than the first design's 24 runs" in r.output
    assert "Traceback" not in r.output
