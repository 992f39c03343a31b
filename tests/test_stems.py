"""Stem multisphere geometry: the sphere union's volume, the mass correction and the inertia."""

import math

import numpy as np
import pytest
from numpy.testing import assert_allclose

from cotton_calib.case import Stems
from cotton_calib.sim.stems import (cylinder_inertia, size_classes, stem_spheres, stem_template, union_properties,
                                write_sphere_file)


def test_union_volume_of_two_overlapping_spheres_matches_the_lens_formula():
    r, d = 1.0, 1.0  # two unit spheres, centres 1 apart
    s = np.array([[0, 0, 0, r], [d, 0, 0, r]], float)
    lens = math.pi * (4 * r + d) * (2 * r - d) ** 2 / 12
    exact = 2 * 4 / 3 * math.pi * r**3 - lens
    vol, com, inertia = union_properties(s, n_samples=400_000)
    assert_allclose(vol, exact, rtol=0.01)
    assert_allclose(com, [0.5, 0, 0], atol=0.01)
    assert inertia[0, 0] < inertia[1, 1]  # elongated along x


def test_paper_like_stem_has_skin_and_core_spheres_inside_the_cylinder():
    d, L = 0.010, 0.020
    s = stem_spheres(d, L, skin_radius=0.001, core_radius=0.002)
    skin, core = s[s[:, 3] == 0.001], s[s[:, 3] == 0.002]
    assert len(skin) > 200 and len(core) > 5  # unequal spheres like the paper's 494 + 108
    radial = np.hypot(s[:, 1], s[:, 2]) + s[:, 3]
    assert radial.max() <= d / 2 + 1e-12
    assert (np.abs(s[:, 0]) + s[:, 3]).max() <= L / 2 + 1e-12
    assert_allclose(radial[s[:, 3] == 0.001].max(), d / 2)  # the skin touches the mantle


@pytest.mark.parametrize("rs, rc, i_tol", [(0.001, 0.002, 0.10), (0.0025, 0.0035, 0.25)])
def test_corrected_density_gives_cylinder_mass_and_close_inertia(rs, rc, i_tol):
    d, L, rho = 0.010, 0.020, 110.0
    t = stem_template(d, L, rs, rc, n_samples=300_000)
    mass_cyl = rho * math.pi * d**2 / 4 * L
    rho_t = t.density_for(rho)
    assert rho_t > rho  # the union is smaller than the cylinder
    assert_allclose(rho_t * t.union_volume, mass_cyl, rtol=1e-12)
    assert 0.5 < t.union_volume / t.cylinder_volume < 1.0
    i_body = np.diag(rho_t * t.union_inertia)
    assert_allclose(i_body, np.diag(cylinder_inertia(d, L, mass_cyl)), rtol=i_tol)
    assert_allclose(t.spheres[:, :3].mean(axis=0)[1:], 0, atol=1e-4)  # centred on the axis


def test_size_classes_span_the_scale_ranges():
    st = Stems(diameter=0.01, length=0.02, skin_radius=0.0025, core_radius=0.0035, size_classes=4)
    cls = size_classes(st, n_samples=50_000)
    ds = sorted(c.diameter for c in cls)
    ls = sorted(c.length for c in cls)
    assert_allclose([ds[0], ds[-1]], [0.005, 0.015])
    assert_allclose([ls[0], ls[-1]], [0.010, 0.020])
    assert_allclose(sum(c.fraction for c in cls), 1.0)


def test_curvature_bends_the_axis():
    straight = stem_spheres(0.01, 0.04, 0.0025, 0.0035)
    bent = stem_spheres(0.01, 0.04, 0.0025, 0.0035, curvature=30.0)
    assert len(bent) == len(straight)
    on_axis = np.hypot(straight[:, 1], straight[:, 2]) < 1e-12
    assert on_axis.sum() >= 3
    # axis spheres land on the arc of radius 1/curvature around (0, 1/curvature)
    rho = 1 / 30.0
    assert_allclose(np.hypot(bent[on_axis, 0], bent[on_axis, 1] - rho), rho, rtol=1e-9)
    assert np.ptp(bent[on_axis, 1]) > 1e-3  # and no longer on a straight line


def test_sphere_file_has_one_line_per_sphere(tmp_path):
    t = stem_template(0.01, 0.02, 0.0025, 0.0035, n_samples=20_000)
    write_sphere_file(t, tmp_path / "s.txt")
    rows = np.loadtxt(tmp_path / "s.txt")
    assert rows.shape == (t.n_spheres, 4)
    assert_allclose(rows, t.spheres, rtol=1e-6)
