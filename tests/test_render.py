"""Deck rendering: numbers from the case go where LIGGGHTS expects them; switches change the model line."""

import re

import jinja2
import pytest
from numpy.testing import assert_allclose

from cotton_calib.case import load_case
from cotton_calib.sim.render import build_context, deck_seeds, environment, is_prime, rayleigh_time, render_run
from cotton_calib.sim.runner import apply_overrides

FACTORS = {"restitution": 0.25, "friction": 0.55, "rolling_friction": 0.033}


@pytest.fixture(scope="module")
def tiny(tiny_case_dir):
    return load_case(tiny_case_dir)


@pytest.fixture(scope="module")
def deck(tiny, tmp_path_factory):
    d = tmp_path_factory.mktemp("deck")
    info = render_run(tiny, FACTORS, 10007, d, "T-1")
    return d, d.joinpath("in.deck").read_text(), info


def _matrix(text, key):
    m = re.search(rf"property/global {key} peratomtypepair 3 &\s*(.*?)\n\s*(.*?)\n\s*(.*?)\n", text)
    rows = [r.replace("&", "").split() for r in m.groups()]
    return [[float(v) for v in r] for r in rows]


def test_deck_has_model_materials_and_files(deck, tiny):
    d, text, info = deck
    assert "pair_style gran model hertz tangential history rolling_friction cdt" in text
    assert "cohesion" not in text
    E = 2 * tiny.material.shear_modulus * (1 + tiny.material.poisson) * tiny.material.youngs_modulus_scale
    m = re.search(r"youngsModulus peratomtype (\S+) (\S+) (\S+)", text)
    assert_allclose([float(x) for x in m.groups()], [E] * 3)
    e = _matrix(text, "coefficientRestitution")
    mu = _matrix(text, "coefficientFriction")
    mur = _matrix(text, "coefficientRollingFriction")
    k = tiny.simulation.rolling_friction_scale
    assert_allclose([e[0][0], mu[0][0], mur[0][0]], [0.25, 0.55, 0.033 * k])  # stem-stem from the design row
    assert_allclose([mu[0][1], mu[0][2]], [tiny.walls.friction, tiny.plate.friction])  # stem-wall, stem-plate
    assert_allclose([mur[0][1], mur[0][2]], [tiny.walls.rolling_friction * k, tiny.plate.rolling_friction * k])
    assert_allclose(mu, [[row[j] for row in mu] for j in range(3)])  # symmetric
    for f in ("funnel.stl", "plate.stl", "stem_1.multisphere", "stem_2.multisphere"):
        assert (d / f).is_file()
    assert "check/timestep/gran" in text and "write_dump all custom final.dump id mol type x y z radius" in text
    assert "jump SELF settle_loop" in text  # settle loop, not a fixed duration


def test_timestep_is_a_fraction_of_the_rayleigh_time(deck, tiny):
    d, text, info = deck
    dens = [float(x) for x in re.findall(r"density constant (\S+)", text)]
    radii = [float(line.split()[3]) for f in d.glob("stem_*.multisphere")
             for line in f.read_text().splitlines() if not line.startswith("#")]
    G = tiny.material.youngs_modulus / (2 * (1 + tiny.material.poisson))
    tr = rayleigh_time(min(radii), min(dens), G, tiny.material.poisson)
    assert_allclose(info.dt, tiny.simulation.timestep_fraction * tr, rtol=1e-6)
    assert_allclose(float(re.search(r"^timestep\s+(\S+)", text, re.M).group(1)), info.dt, rtol=1e-6)


def test_seeds_are_distinct_primes_above_10000(deck):
    _, text, _ = deck
    body = "\n".join(ln for ln in text.splitlines() if not ln.startswith("#"))
    seeds = [int(s) for s in re.findall(r"(?:multisphere|numberbased|seed) (\d{5,})", body)]
    assert len(seeds) == 4 and len(set(seeds)) == 4  # 2 templates, distribution, insertion
    assert all(is_prime(s) and s > 10000 for s in seeds)
    assert deck_seeds(10, 3) == deck_seeds(10, 3) and len(set(deck_seeds(10, 3))) == 3
    # close run seeds share no deck seed (consecutive primes did, giving identical heaps)
    near = [set(deck_seeds(s, 4)) for s in (20035, 20041, 20047)]
    assert not (near[0] & near[1]) and not (near[1] & near[2]) and not (near[0] & near[2])


def test_effect_switches_change_the_deck(tiny):
    coh = apply_overrides(tiny, {"simulation": {"cohesion_energy_density": 500.0, "rolling_model": "epsd2"}})
    ctx, _ = build_context(coh, FACTORS, 10007)
    text = environment().get_template("deck.in.j2").render(**ctx)
    assert "model hertz tangential history cohesion sjkr rolling_friction epsd2" in text
    assert "cohesionEnergyDensity peratomtypepair 3" in text
    assert "coefficientRollingViscousDamping" in text
    scaled = apply_overrides(tiny, {"simulation": {"rolling_friction_scale": 4.0}})
    ctx, _ = build_context(scaled, FACTORS, 10007)
    assert_allclose(float(ctx["pairs"]["stem"]["mur"]), 4 * 0.033)
    assert_allclose(float(ctx["pairs"]["plate"]["mur"]), 4 * tiny.plate.rolling_friction)


def test_gate_release_removes_the_gate(tiny):
    gate = apply_overrides(tiny, {"apparatus": {"release": "gate"}})
    ctx, info = build_context(gate, FACTORS, 10007)
    text = environment().get_template("deck.in.j2").render(**ctx)
    assert "meshes funnel gate" in text and "unfix gate" in text and "move/mesh" not in text
    assert info.release_steps == 0


def test_pour_release_feeds_a_fixed_open_funnel_at_the_pour_rate(tiny):
    pour = apply_overrides(tiny, {"apparatus": {"release": "pour", "pour_rate": 200.0}})
    ctx, info = build_context(pour, FACTORS, 10007)
    text = environment().get_template("deck.in.j2").render(**ctx)
    assert "insert/rate/region" in text and "insert/pack" not in text
    assert "meshes funnel\n" in text and "unfix gate" not in text and "move/mesh" not in text
    m = re.search(r"nparticles (\d+) particlerate (\S+) insert_every (\d+)", text)
    assert int(m.group(1)) == tiny.stems.count and float(m.group(2)) == 200.0
    dt = info.dt
    every = int(m.group(3)) * dt
    # a batch has left the insertion slab (free fall from rest) before the next one arrives
    z = re.search(r"region ins cylinder z 0.0 0.0 \S+ (\S+) (\S+)", text)
    slab = float(z.group(2)) - float(z.group(1))
    assert (2 * slab / 9.81) ** 0.5 <= every
    # the fill phase lasts at least the whole pour (count / rate)
    assert info.fill_steps * dt >= tiny.stems.count / 200.0


def test_strict_undefined_refuses_missing_values(tiny):
    ctx, _ = build_context(tiny, FACTORS, 10007)
    del ctx["settle"]
    with pytest.raises(jinja2.UndefinedError):
        environment().get_template("deck.in.j2").render(**ctx)


def test_restitution_at_or_below_the_liggghts_limit_is_refused_before_a_run(tiny):
    from cotton_calib.errors import CaseError

    with pytest.raises(CaseError, match=r"restitution = 0.048; allowed: number in \(0.05, 1\]"):
        build_context(tiny, {**FACTORS, "restitution": 0.048}, 10007)


def test_the_funnel_region_starts_to_rise_at_the_release_step_the_runner_times_from(deck):
    """One home for the release step: the moving 'above' region and the runner's discharge clock agree."""
    _, text, info = deck
    m = re.search(r"variable lift_dz equal \S+\*\(step-(\d+)\)\*\(step>(\d+)\)\*\(step<=(\d+)\)", text)
    assert m and int(m.group(1)) == int(m.group(2)) == info.release_step == 1 + info.fill_steps
    assert int(m.group(3)) == info.release_step + info.release_steps
