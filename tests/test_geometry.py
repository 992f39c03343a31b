"""Apparatus meshes: exact areas, outward normals, bounds, STL round trip."""

import math

import numpy as np
from numpy.testing import assert_allclose

from cotton_calib.case import Apparatus
from cotton_calib.sim.geometry import LIFT_GAP, apparatus_meshes, disc, frustum, read_stl, write_apparatus


def test_frustum_area_is_the_polygonal_frustum_area():
    n, r1, r2, h = 64, 0.03, 0.1, 0.15
    m = frustum("f", r1, r2, 0.1, 0.1 + h, n)
    # each side face is a planar trapezoid between the two regular n-gons
    s1, s2 = 2 * r1 * math.sin(math.pi / n), 2 * r2 * math.sin(math.pi / n)
    a1, a2 = r1 * math.cos(math.pi / n), r2 * math.cos(math.pi / n)
    slant = math.hypot(h, a2 - a1)
    assert_allclose(m.area, n * 0.5 * (s1 + s2) * slant, rtol=1e-9)
    lo, hi = m.bounds
    assert_allclose([lo[2], hi[2]], [0.1, 0.25])
    assert_allclose(hi[0], r2)


def test_frustum_normals_point_away_from_the_axis_and_down():
    m = frustum("f", 0.03, 0.1, 0.0, 0.15, 32)
    centres = m.triangles.mean(axis=1)
    radial = centres[:, :2] / np.linalg.norm(centres[:, :2], axis=1, keepdims=True)
    assert (np.einsum("ij,ij->i", m.normals[:, :2], radial) > 0).all()
    assert (m.normals[:, 2] < 0).all()  # a funnel wider at the top faces outward-down


def test_disc_area_and_normal():
    n, r = 48, 0.2
    up, down = disc("p", r, 0.0, n, up=True), disc("g", r, 0.1, n, up=False)
    assert_allclose(up.area, 0.5 * n * r**2 * math.sin(2 * math.pi / n), rtol=1e-12)
    assert_allclose(up.normals, np.tile([0, 0, 1.0], (n, 1)), atol=1e-12)
    assert_allclose(down.normals[:, 2], -1.0)


def test_release_modes_place_the_funnel_and_gate():
    gate = apparatus_meshes(Apparatus(release="gate", outlet_height=0.1, funnel_height=0.15))
    assert set(gate) == {"funnel", "gate", "plate"}
    assert_allclose(gate["funnel"].bounds[0][2], 0.1)
    assert_allclose(gate["gate"].bounds[0][2], 0.1)
    lift = apparatus_meshes(Apparatus(release="lift", outlet_height=0.1))
    assert set(lift) == {"funnel", "plate"}
    assert_allclose(lift["funnel"].bounds[0][2], LIFT_GAP)


def test_stl_round_trip(tmp_path):
    app = Apparatus(release="gate")
    paths = write_apparatus(app, tmp_path, segments=24)
    for name, path in paths.items():
        text = path.read_text()
        assert text.startswith(f"solid {name}") and text.rstrip().endswith(f"endsolid {name}")
        back = read_stl(path)
        assert_allclose(back.triangles, apparatus_meshes(app, 24)[name].triangles, rtol=1e-7, atol=1e-12)
