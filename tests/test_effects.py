"""The catalogue of candidate effects: each switch changes the right case field, and only that."""

import pytest

from cotton_calib.case import load_case
from cotton_calib.diagnosis.effects import CATALOGUE, WITHHELD_ONLY, get_effect, section_overrides
from cotton_calib.errors import InputError


@pytest.fixture(scope="module")
def tiny(tiny_case_dir):
    return load_case(tiny_case_dir)


REQUIRED = {"cohesion", "density", "aspect_ratio", "curvature", "sphere_resolution", "plate_friction",
            "plate_rolling_friction", "size_width", "outlet_height", "lift_speed"}


def test_catalogue_covers_the_issue():
    assert REQUIRED <= set(CATALOGUE)
    assert not set(WITHHELD_ONLY) & set(CATALOGUE)
    for e in CATALOGUE.values():
        assert e.magnitudes and 0 not in e.magnitudes
        assert all(e.bounds[0] <= m <= e.bounds[1] for m in e.magnitudes)
        assert e.moves


@pytest.mark.parametrize("name", sorted({**CATALOGUE, **WITHHELD_ONLY}))
def test_each_effect_changes_one_section(tiny, name):
    e = get_effect(name, include_withheld=True)
    changed = e.apply(tiny, e.magnitudes[-1], moisture=50.0)
    ov = section_overrides(tiny, changed)
    assert len(ov) == (2 if name == "flat_ends" else 1), ov  # the stem model brings its rolling law
    assert e.apply(tiny, 0.0, moisture=50.0) is tiny


def test_specific_switches(tiny):
    c = get_effect("cohesion").apply(tiny, 2e4, moisture=25.0)
    assert c.simulation.cohesion_energy_density == pytest.approx(1e4)  # ∝ moisture / 50 %
    d = get_effect("density").apply(tiny, 0.5, moisture=50.0)
    assert d.material.density == pytest.approx(165.0)
    p = get_effect("plate_friction").apply(tiny, -0.2)
    assert p.plate.friction == pytest.approx(0.3) and p.walls == tiny.walls
    w = get_effect("size_width").apply(tiny, 0.5)
    assert w.stems.diameter_scale == pytest.approx((0.25, 1.75))
    h = get_effect("outlet_height").apply(tiny, 0.05)
    assert h.apparatus.outlet_height == pytest.approx(0.15)


def test_bad_magnitudes(tiny):
    with pytest.raises(InputError, match="magnitude"):
        get_effect("cohesion").apply(tiny, -1.0)
    with pytest.raises(InputError, match="plate.friction"):
        low = get_effect("plate_friction").apply(tiny, -0.2)  # 0.3
        get_effect("plate_friction").apply(low, -0.45)
    with pytest.raises(InputError, match="allowed"):
        get_effect("no_such_effect")
    with pytest.raises(InputError):
        get_effect("wall_friction")  # withheld: the diagnosis may not use it


def test_the_stem_model_switch_brings_its_rolling_law_and_applies_to_clumps_only(tiny, tiny_case_dir):
    """flat_ends: multisphere clumps → flat-ended superquadrics with EDEM's body rolling friction at m × the
    case's coefficients (whose cdt lever mapping no longer applies); meaningless — and refused — for stems that
    are superquadrics already, so the diagnosis does not offer it (nor the sphere template's resolution) there."""
    from cotton_calib.case import check_solver_limits
    from cotton_calib.diagnosis.campaign import DiagnosisSettings

    e = get_effect("flat_ends")
    flat = e.apply(tiny, 3.0)
    assert flat.stems.model == "superquadric" and flat.stems.blockiness == (8.0, 2.0)
    assert flat.simulation.rolling_model == "body_cdt" and flat.simulation.rolling_friction_scale == 3.0
    assert flat.stems.count == tiny.stems.count and flat.stems.diameter_scale == tiny.stems.diameter_scale
    check_solver_limits(flat)
    sq = load_case(tiny_case_dir.parent / "tiny-superquadric")
    with pytest.raises(InputError, match="flat_ends: stems.model = 'superquadric'; allowed: multisphere"):
        e.apply(sq, 1.0)
    offered = {x.name for x in DiagnosisSettings().candidates(sq)}
    assert "flat_ends" not in offered and "sphere_resolution" not in offered and "cohesion" in offered
    assert {"flat_ends", "sphere_resolution"} <= {x.name for x in DiagnosisSettings().candidates(tiny)}


def test_diagnose_refuses_a_candidate_that_does_not_apply_to_the_case(tmp_path):
    """``diagnose --effects``: an unknown name or one the case's stems make meaningless is one line naming the
    allowed candidates, before anything is written."""
    from click.testing import CliRunner

    from cotton_calib import CASES
    from cotton_calib.cli import main

    for names, says in (("cohesion,nope", "effect = 'nope'; allowed: one of"),
                        ("flat_ends", "--effects = flat_ends; allowed: candidates that apply to tiny-superquadric")):
        res = CliRunner().invoke(main, ["diagnose", str(CASES / "tiny-superquadric"), "--effects", names,
                                        "--budget", "5", "--out-dir", str(tmp_path / "d")])
        assert res.exit_code != 0 and says in res.output and "Traceback" not in res.output, res.output
        assert not (tmp_path / "d").exists()


def test_a_flat_ended_stem_run_is_costed_as_the_solver_spends_it(tiny):
    """A superquadric body costs about as many clump spheres as bench_stem_models measures (so --max-cost does
    not take a flat-ended run for 1/20 of a clump run, as counting its one body per stem would)."""
    from cotton_calib.sim.render import SUPERQUADRIC_SPHERES, run_cost

    x = {f.name: f.center for f in tiny.factors}
    ratio = run_cost(get_effect("flat_ends").apply(tiny, 1.0), x) / run_cost(tiny, x)
    assert 0.5 < ratio < 5 and SUPERQUADRIC_SPHERES > 1
