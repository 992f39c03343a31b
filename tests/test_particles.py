"""A heap from particles: exact answers on synthetic cones, robustness, weighing, files written."""

import json
import math

import numpy as np
import pandas as pd
import pytest

from cotton_calib.measure import particles
from cotton_calib.case import Measurement
from cotton_calib.measure.dumps import write_dump
from cotton_calib.errors import MeasureError


def cone_heap(alpha_deg, n=6000, r=0.0025, seed=0, surface_frac=0.35, rough=0.0):
    """Spheres filling a cone of angle ``alpha_deg`` on z = 0, a share of them centred on its surface."""
    rng = np.random.default_rng(seed)
    t = math.tan(math.radians(alpha_deg))
    R = (3 * n * (4 / 3 * math.pi * r**3) / 0.6 / (math.pi * t)) ** (1 / 3)
    H = R * t
    ns = int(n * surface_frac)
    rho = R * np.sqrt(rng.random(ns))
    ph = rng.random(ns) * 2 * math.pi
    zs = np.maximum(H - t * rho + rough * r * rng.standard_normal(ns), r)
    q = rng.random((8 * n, 3)) * [2 * R, 2 * R, H] - [R, R, 0]
    rr = np.hypot(q[:, 0], q[:, 1])
    q = q[(q[:, 2] <= H - t * rr - r) & (q[:, 2] >= r)][: n - ns]
    pos = np.r_[np.c_[rho * np.cos(ph), rho * np.sin(ph), zs], q]
    return pos, np.full(len(pos), r), H, R


@pytest.mark.parametrize("alpha", [20.0, 33.0, 50.0])
def test_cone_angle_within_one_degree(alpha):
    pos, rad, H, R = cone_heap(alpha, rough=0.3, seed=int(alpha))
    m, slabs, sils = particles.measure_particles(pos, rad, Measurement(azimuths=4))
    assert abs(m.angle_deg - alpha) < 1.0
    assert abs(m.angle_silhouette_deg - alpha) < 1.0
    assert abs(m.angle_left_deg - m.angle_right_deg) < 1.5
    # the boundary is the top of the spheres: apex ~ H + r, within a particle
    assert abs(m.height_m - H) < 3 * rad[0]
    assert m.fit_r2 > 0.95


def test_strays_and_offset_axis_do_not_move_angle_or_base():
    pos, rad, H, R = cone_heap(30.0, seed=3)
    pos = pos + [0.05, -0.03, 0.0]
    s = Measurement(azimuths=4)
    ref, _, _ = particles.measure_particles(pos, rad, s)
    rng = np.random.default_rng(1)
    ang = rng.random(15) * 2 * math.pi
    strays = np.c_[0.05 + 2.5 * R * np.cos(ang), -0.03 + 2.5 * R * np.sin(ang), np.full(15, rad[0])]
    m, _, _ = particles.measure_particles(np.r_[pos, strays], np.r_[rad, rad[:15]], s)
    assert abs(m.axis_x_m - 0.05) < 0.01 and abs(m.axis_y_m + 0.03) < 0.01
    assert abs(m.angle_deg - ref.angle_deg) < 0.3
    assert abs(m.base_diameter_m - ref.base_diameter_m) < 0.02 * ref.base_diameter_m


def test_measure_run_writes_files(tmp_path):
    pos, rad, H, R = cone_heap(40.0, n=3000, seed=5)
    write_dump(tmp_path / "final.dump", pos, rad)
    m = particles.measure_run(tmp_path, Measurement(azimuths=3))
    row = m.to_row()
    for key in ("angle_deg", "angle_left_deg", "angle_right_deg", "angle_azimuth_sd_deg", "height_m",
                "base_diameter_m", "fit_r2", "n_particles"):
        assert key in row and np.isfinite(row[key])
    assert abs(row["angle_deg"] - 40.0) < 1.0
    data = json.loads((tmp_path / "heap.json").read_text())
    assert data["schema_version"] == 1 and len(data["per_azimuth"]) == 2 * 3  # both views
    prof = pd.read_csv(tmp_path / "profile.csv")
    assert {"side", "r_m", "h_m", "azimuth_deg"} <= set(prof.columns)
    assert set(prof.side) == {"left", "right"} and (prof.r_m.max() > 0.5 * R)
    assert (tmp_path / "heap.png").stat().st_size > 1000


def test_flat_layer_has_no_heap():
    rng = np.random.default_rng(0)
    pos = np.c_[rng.uniform(-0.1, 0.1, (500, 2)), np.full(500, 0.0025)]
    with pytest.raises(MeasureError):
        particles.measure_particles(pos, np.full(500, 0.0025), Measurement(azimuths=2))


def test_spheres_in_the_funnel_are_not_a_heap():
    pos, rad, H, R = cone_heap(30.0, n=2000, seed=9)
    # most of the heap lifted 10 cm (still in the funnel), a few spheres left on the plate
    lifted = pos.copy()
    lifted[300:, 2] += 0.10
    with pytest.raises(MeasureError, match="rest on it"):
        particles.measure_particles(lifted, rad, Measurement(azimuths=2))
    # a cluster floating above an otherwise good heap is left out, not measured as a tower
    cluster = np.c_[np.random.default_rng(0).normal(0, 0.01, (100, 2)), np.full(100, H + 0.08)]
    m, _, _ = particles.measure_particles(np.r_[pos, cluster], np.r_[rad, rad[:100]], Measurement(azimuths=2))
    assert m.resting_fraction < 1.0 and m.height_m < H + 3 * rad[0]
    assert abs(m.angle_deg - 30.0) < 1.0


def test_views_and_cli_measure(tmp_path):
    from click.testing import CliRunner

    from cotton_calib.cli import main

    pos, rad, H, R = cone_heap(35.0, n=3000, seed=11)
    for name in ("R01-1", "R01-2"):
        (tmp_path / "runs" / name).mkdir(parents=True)
        write_dump(tmp_path / "runs" / name / "final.dump", pos, rad)
    (tmp_path / "runs" / "R02-1").mkdir()
    (tmp_path / "runs" / "R02-1" / "final.dump").write_text("garbage\n")
    res = CliRunner().invoke(main, ["measure", str(tmp_path), "--out", str(tmp_path / "r.csv")])
    assert res.exit_code == 0, res.output
    tab = pd.read_csv(tmp_path / "r.csv").set_index("sim_id")
    assert tab.loc["R02-1", "status"] == "failed" and "not a LIGGGHTS dump" in tab.loc["R02-1", "reason"]
    assert tab.loc["R01-1", "status"] == "ok" and abs(tab.loc["R01-1", "angle_deg"] - 35.0) < 1.0
    # the slab view gives the same cone angle
    m, _, _ = particles.measure_particles(pos, rad, Measurement(azimuths=2, view="slab"))
    assert m.view == "slab" and m.angle_deg == pytest.approx(m.angle_slab_deg) and abs(m.angle_deg - 35.0) < 1.0
    res = CliRunner().invoke(main, ["measure", str(tmp_path / "nothing")])
    assert res.exit_code != 0 and res.output.startswith("error:")


def test_heap_mass_weighs_the_bodies_resting_on_the_plate():
    """The balance reads the bodies in contact with the plate through other bodies; a body still in the air,
    or one falling past the plate's edge, is not weighed. Bodies are told apart by their sphere count."""
    r = 0.002

    def rod(x0, z, n):  # n touching spheres along x
        return [(x0 + 2 * r * k, 0.0, z) for k in range(n)]

    parts = [rod(0.0, r, 3), rod(0.0, 3 * r, 2),  # on the plate, and on top of it (2 classes)
             rod(0.05, 0.05, 3),  # in the air
             rod(0.1, -0.01, 2)]  # below the plate's plane
    pos = np.array([p for body in parts for p in body])
    bodies = np.concatenate([[i + 1] * len(b) for i, b in enumerate(parts)])
    rad = np.full(len(pos), r)
    assert particles.heap_mass(pos, rad, bodies, [1.0, 5.0], [2, 3]) == pytest.approx(6.0)
    # classes that share a sphere count are weighed at their mean mass (by number fraction)
    assert particles.heap_mass(pos, rad, bodies, [1.0, 3.0], [3, 3], [0.5, 0.5]) == pytest.approx(2.0 + 2.0)
    with pytest.raises(MeasureError, match="one mass per size class"):
        particles.heap_mass(pos, rad, bodies, [1.0], [2, 3])


def test_heap_mass_tells_classes_of_one_sphere_count_apart_by_their_fingerprints():
    """Three classes of 3 spheres each: thin, thick (larger spheres) and long (wider spacing), lying on the
    plate in random orientations about z. By sphere count alone each body weighs the classes' mean; with the
    deck's fingerprints (Σ radii, RMS centre spread) each is weighed as its own class."""
    from cotton_calib.sim.stems import StemTemplate

    rng = np.random.default_rng(5)
    shapes = {"thin": (0.002, 0.004), "thick": (0.003, 0.006), "long": (0.002, 0.006)}  # radius, spacing
    masses = {"thin": 1.0, "thick": 2.25, "long": 1.5}
    prints = [StemTemplate(0.0, 0.0, np.array([[s * k, 0.0, 0.0, r] for k in (-1, 0, 1)]), 1.0,
                           np.eye(3)).fingerprint for r, s in shapes.values()]
    pos, rad, bodies, want = [], [], [], 0.0
    for i, name in enumerate(rng.choice(list(shapes), 12)):
        r, sp = shapes[name]
        a = rng.uniform(0, 2 * np.pi)
        x0, y0 = rng.uniform(-0.1, 0.1, 2)
        for k in (-1, 0, 1):
            pos.append((x0 + k * sp * np.cos(a), y0 + k * sp * np.sin(a), r))
            rad.append(r)
            bodies.append(i + 1)
        want += masses[name]
    pos, rad, bodies = np.array(pos), np.array(rad), np.array(bodies)
    m = list(masses.values())
    assert particles.heap_mass(pos, rad, bodies, m, [3, 3, 3], fingerprints=prints) == pytest.approx(want)
    assert particles.heap_mass(pos, rad, bodies, m, [3, 3, 3]) == pytest.approx(12 * np.mean(m))
    # two classes whose templates are the same shape cannot be told apart: their mean, by number fraction
    same = [prints[0], prints[0], prints[1]]
    n_thick = sum(1 for b in range(1, 13) if rad[bodies == b][0] == 0.003)
    assert particles.heap_mass(pos, rad, bodies, [1.0, 3.0, 2.25], [3, 3, 3], [0.25, 0.75, 1.0], same) == \
        pytest.approx((12 - n_thick) * 2.5 + n_thick * 2.25)
    with pytest.raises(MeasureError, match="fingerprint per size class"):
        particles.heap_mass(pos, rad, bodies, m, [3, 3, 3], fingerprints=prints[:2])
