"""Superquadric stems: geometry against closed forms and the real solver, the measurement on heaps whose true
cone is known, ParaView output."""

from pathlib import Path

import numpy as np
import pytest
from scipy.special import beta

from cotton_calib.measure import superquadric as sq
from cotton_calib.measure.bodies import BodyHeap
from cotton_calib.case import Measurement
from cotton_calib.synth.cones import as_spheres, as_superquadrics, cone_heap
from cotton_calib.measure.dumps import read_dump
from cotton_calib.sim.liggghts import superquadric_binary
from cotton_calib.measure.particles import measure_heap, measure_particles
from cotton_calib.sim.stems import SuperquadricClass, stem_spheres

DATA = Path(__file__).parent / "data"


def _closed_form(a, b, c, n1, n2):
    """Volume and inertia of a superquadric (Jaklič et al., the formulas LIGGGHTS uses)."""
    e1, e2 = 2 / n1, 2 / n2
    v = 2 * a * b * c * e1 * e2 * beta(e1 / 2, e1 + 1) * beta(e2 / 2, e2 / 2 + 1)
    k = 0.5 * a * b * c * e1 * e2
    ixx = k * (b * b * beta(1.5 * e2, 0.5 * e2) * beta(0.5 * e1, 2 * e1 + 1)
               + 4 * c * c * beta(0.5 * e2, 0.5 * e2 + 1) * beta(1.5 * e1, e1 + 1))
    iyy = k * (a * a * beta(1.5 * e2, 0.5 * e2) * beta(0.5 * e1, 2 * e1 + 1)
               + 4 * c * c * beta(0.5 * e2, 0.5 * e2 + 1) * beta(1.5 * e1, e1 + 1))
    izz = k * (a * a + b * b) * beta(1.5 * e2, 0.5 * e2) * beta(0.5 * e1, 2 * e1 + 1)
    return v, np.array([ixx, iyy, izz])


@pytest.mark.parametrize("shape,blk", [((0.005, 0.005, 0.01), (2, 2)), ((0.004, 0.004, 0.009), (8, 2)),
                                       ((0.003, 0.006, 0.008), (4, 3)), ((0.0075, 0.0075, 0.0075), (16, 2))])
def test_volume_and_inertia_match_the_closed_forms(shape, blk):
    v, inertia = _closed_form(*shape, *blk)
    assert sq.volume(*shape, *blk) == pytest.approx(v, rel=1e-9)
    np.testing.assert_allclose(sq.inertia(*shape, *blk), inertia, rtol=1e-4)


def test_flat_ended_stem_approaches_the_cylinder():
    c = SuperquadricClass(0.010, 0.020, (50.0, 2.0))
    assert c.union_volume / c.cylinder_volume == pytest.approx(1.0, abs=0.03)
    m = 110 * c.cylinder_volume
    r, L = 0.005, 0.020
    np.testing.assert_allclose(c.inertia(c.density_for(110)), [m * (3 * r * r + L * L) / 12] * 2 + [m * r * r / 2],
                               rtol=0.05)
    assert c.density_for(110) * c.union_volume == pytest.approx(m)


def test_surface_points_lie_on_the_surface_and_rotate_with_the_body():
    axes = np.array([[1.0, 0, 0], [0, 1, 1], [0, 0, -1]])
    q = sq.quaternion_from_axis(axes)
    rot = sq.rotation_matrices(q)
    np.testing.assert_allclose(np.einsum("nij,j->ni", rot, [0, 0, 1]), axes / np.linalg.norm(axes, axis=1)[:, None],
                               atol=1e-12)
    np.testing.assert_allclose(rot @ rot.transpose(0, 2, 1), np.broadcast_to(np.eye(3), (3, 3, 3)), atol=1e-12)
    shapes = np.array([[0.003, 0.003, 0.008]] * 3)
    pts = sq.surface_points(np.zeros((3, 3)), q, shapes, np.array([[8.0, 2.0]] * 3))
    for i in range(3):
        local = pts[i] @ rot[i]
        f = (np.abs(local[:, 0] / 0.003) ** 2 + np.abs(local[:, 1] / 0.003) ** 2) ** 4 + np.abs(local[:, 2] / 0.008) ** 8
        np.testing.assert_allclose(f, 1.0, atol=1e-9)
        assert sq.inside(pts[i] * 0.99, np.zeros(3), q[i], shapes[i], (8, 2)).all()
        assert not sq.inside(pts[i] * 1.01, np.zeros(3), q[i], shapes[i], (8, 2)).any()


def test_a_settled_solver_heap_is_rebuilt_without_overlaps():
    """The quaternion convention is LIGGGHTS': the bodies of a settled heap, rebuilt from the dump, touch but
    barely overlap; read the other way round (the conjugate rotation) they would cut through each other."""
    heap = BodyHeap.from_snapshot(read_dump(DATA / "stems_superquadric.dump.gz"))
    from scipy.spatial import cKDTree

    def overlap(quats):
        pts = sq.surface_points(heap.centres, quats, heap.shapes, heap.blockiness)
        return sum(int(sq.inside(pts[i], heap.centres[j], quats[j], heap.shapes[j], heap.blockiness[j]).sum())
                   for i, j in cKDTree(heap.centres).query_pairs(0.03))

    as_read, conj = overlap(heap.quats), overlap(heap.quats * [1, -1, -1, -1])
    assert as_read < 0.02 * conj
    assert heap.resting().mean() > 0.95
    assert heap.mass() == pytest.approx(float(heap.masses.sum()), rel=0.05)


@pytest.mark.parametrize("angle", [25.0, 32.0, 40.0])
def test_known_cone_of_superquadrics_is_measured_within_1_5_degrees(angle):
    """A 400-stem cone (4–6 stems thick, rough surface, a skirt of stems on the plate) measured through the
    dump path returns its true angle: the measurement is not what makes a heap flat."""
    heap = as_superquadrics(cone_heap(angle, 400, seed=11, skirt_fraction=0.04))
    m, _, _ = measure_heap(heap, Measurement(azimuths=4))
    assert m.angle_deg == pytest.approx(angle, abs=1.5)


@pytest.mark.parametrize("angle", [25.0, 40.0])
def test_known_cone_of_sphere_clumps_is_measured_within_1_5_degrees(angle):
    cone = cone_heap(angle, 400, seed=12, skirt_fraction=0.04)
    pos, rad, body = as_spheres(cone, lambda d, L: stem_spheres(d, L, 0.0025, 0.0035))
    m, _, _ = measure_particles(pos, rad, Measurement(azimuths=4), bodies=body)
    assert m.angle_deg == pytest.approx(angle, abs=1.5)


@pytest.mark.parametrize("angle", [32.0, 40.0])
def test_the_photo_path_draws_superquadrics_as_their_outlines_not_their_bounding_spheres(tmp_path, angle):
    """The diagnosis photographs every simulated heap (``measure_run_photo``). A superquadric dump's radius is
    its body's bounding sphere, which drawn as a disc rounds a steep heap off (at 40° it read 34.5°). Drawn
    as outlines, the same known cone reads through the photo path as it does built of sphere clumps."""
    from cotton_calib.measure.camera import measure_run_photo
    from cotton_calib.measure.dumps import write_dump, write_superquadric_dump

    cone = cone_heap(angle, 400, seed=11, skirt_fraction=0.04)
    (tmp_path / "sq").mkdir()
    (tmp_path / "ms").mkdir()
    write_superquadric_dump(tmp_path / "sq" / "final.dump", as_superquadrics(cone))
    pos, rad, body = as_spheres(cone, lambda d, L: stem_spheres(d, L, 0.0025, 0.0035))
    write_dump(tmp_path / "ms" / "final.dump", pos, rad, bodies=body)
    az = (0.0, 45.0, 90.0, 135.0)
    sq_photo = measure_run_photo(tmp_path / "sq", azimuths=az)
    ms_photo = measure_run_photo(tmp_path / "ms", azimuths=az)
    assert sq_photo["angle_deg"] == pytest.approx(ms_photo["angle_deg"], abs=1.0)
    assert sq_photo["height_m"] == pytest.approx(ms_photo["height_m"], rel=0.05)


def test_vtk_file_holds_every_body_surface(tmp_path):
    meshio = pytest.importorskip("meshio")
    from cotton_calib.measure.vtk import write_superquadric_vtk

    heap = BodyHeap.from_snapshot(read_dump(DATA / "stems_superquadric.dump.gz"))
    out = write_superquadric_vtk(heap, tmp_path / "heap.vtk")
    mesh = meshio.read(out)
    body = mesh.cell_data["body"][0]
    assert set(np.unique(body)) == set(range(1, len(heap) + 1))
    assert mesh.points[:, 2].max() == pytest.approx(heap.top, abs=5e-4)


@pytest.mark.liggghts
@pytest.mark.superquadric
def test_solver_gives_the_analytic_mass_inertia_and_orientation(tmp_path):
    """One flat-ended stem set up in the superquadric build: LIGGGHTS' mass and inertia are the analytic ones,
    and the stem turned 90° about x comes to rest on its side (its height is its radius)."""
    import subprocess

    deck = """atom_style superquadric
atom_modify map array
boundary f f f
newton off
communicate single vel yes
units si
region reg block -0.05 0.05 -0.05 0.05 0.0 0.1 units box
create_box 1 reg
soft_particles yes
fix m1 all property/global youngsModulus peratomtype 2.7e6
fix m2 all property/global poissonsRatio peratomtype 0.35
fix m3 all property/global coefficientRestitution peratomtypepair 1 0.3
fix m4 all property/global coefficientFriction peratomtypepair 1 0.5
pair_style gran model hertz tangential history surface superquadric
pair_coeff * *
timestep 1e-5
create_atoms 1 single 0.0 0.0 0.02
set atom 1 shape 0.004 0.004 0.009 blockiness 8 2 density 110 quat 1 0 0 90
fix integr all nve/superquadric integration_scheme 1
fix gravi all gravity 9.81 vector 0 0 -1
fix zw all wall/gran model hertz tangential history surface superquadric primitive type 1 zplane 0.0
run 30000
write_dump all custom out.dump id x y z radius shapex shapey shapez quat1 quat2 quat3 quat4 blockiness1 blockiness2 mass inertiax inertiay inertiaz
"""
    (tmp_path / "in.deck").write_text(deck)
    subprocess.run([superquadric_binary(), "-in", "in.deck", "-log", "log"], cwd=tmp_path, check=True,
                   stdout=subprocess.DEVNULL, timeout=300)
    snap = read_dump(tmp_path / "out.dump")
    c = snap.columns
    assert c["mass"][0] == pytest.approx(110 * sq.volume(0.004, 0.004, 0.009, 8, 2), rel=1e-5)
    np.testing.assert_allclose([c["inertiax"][0], c["inertiay"][0], c["inertiaz"][0]],
                               sq.inertia(0.004, 0.004, 0.009, 8, 2, 110), rtol=1e-4)
    assert snap.positions[0, 2] == pytest.approx(0.004, rel=0.01)
    heap = BodyHeap.from_snapshot(snap)
    assert heap.top == pytest.approx(0.008, rel=0.01)  # on its side: twice the radius high
