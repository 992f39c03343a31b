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
    assert len(ov) == 1, ov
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
