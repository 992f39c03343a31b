"""Synthetic physical data: the photo path on a heap of known angle, the long physical table, the truth file."""

import json
import math

import numpy as np
import pandas as pd
import pytest

from cotton_calib.diagnosis import observations as ov
from cotton_calib.case import load_case
from cotton_calib.errors import InputError
from cotton_calib.measure.camera import measure_run_photo
from cotton_calib.synth.withheld import physical_from_rows, synthesize, true_points


def _write_cone_dump(path, angle_deg=30.0, radius=0.1, r_sphere=0.002, seed=0):
    """A solid cone of spheres (apex on the axis, base on z = 0) as a LIGGGHTS dump custom file."""
    rng = np.random.default_rng(seed)
    H = radius * math.tan(math.radians(angle_deg))
    pts = []
    step = 2 * r_sphere
    for z in np.arange(r_sphere, H, step):
        rr = (H - z) / math.tan(math.radians(angle_deg))
        for x in np.arange(-rr, rr + 1e-12, step):
            for y in np.arange(-rr, rr + 1e-12, step):
                if x * x + y * y <= rr * rr:
                    pts.append((x, y, z))
    pts = np.array(pts) + rng.normal(0, 1e-5, (len(pts), 3))
    lines = ["ITEM: TIMESTEP", "1", "ITEM: NUMBER OF ATOMS", str(len(pts)), "ITEM: BOX BOUNDS ff ff ff",
             "-0.3 0.3", "-0.3 0.3", "-0.02 0.3", "ITEM: ATOMS id mol type x y z radius"]
    lines += [f"{i + 1} {i // 10 + 1} 1 {x:.6f} {y:.6f} {z:.6f} {r_sphere}" for i, (x, y, z) in enumerate(pts)]
    path.write_text("\n".join(lines) + "\n")
    return H


def test_photo_path_measures_a_known_cone(tmp_path):
    H = _write_cone_dump(tmp_path / "final.dump", angle_deg=30.0)
    clean = measure_run_photo(tmp_path, azimuths=(0.0,))
    assert clean["angle_deg"] == pytest.approx(30.0, abs=2.5)
    assert clean["height_m"] == pytest.approx(H, rel=0.1)
    assert clean["base_diameter_m"] == pytest.approx(0.2, rel=0.1)
    assert clean["flank_angle_deg"] == pytest.approx(30.0, abs=4.0)
    noisy = measure_run_photo(tmp_path, {"noise": 0.05, "blur": 1.0, "lighting": 0.2}, azimuths=(30.0,), seed=5,
                              keep=True)
    assert noisy["angle_deg"] == pytest.approx(30.0, abs=3.0)
    assert (tmp_path / "photo_030.png").is_file()
    assert "bulk_density_kg_m3" not in clean  # a run whose deck.json does not give the stems' masses


def test_photo_path_bulk_density_of_a_known_cone(tmp_path):
    """Bulk density = the weighed stems over the volume the photo implies: for a cone of 10-sphere bodies of
    known mass, the bodies' mass over the cone's volume out to the toe (94 % of the whole cone's)."""
    H = _write_cone_dump(tmp_path / "final.dump", angle_deg=30.0)
    n_bodies = len(np.unique(np.loadtxt(tmp_path / "final.dump", skiprows=9)[:, 1]))
    (tmp_path / "deck.json").write_text(json.dumps({"spheres_per_class": [10], "mass_per_class": [2e-4]}))
    cone = math.pi * 0.1**2 * H / 3
    bd = measure_run_photo(tmp_path, azimuths=(0.0, 90.0))["bulk_density_kg_m3"]
    assert bd == pytest.approx(n_bodies * 2e-4 / (0.94 * cone), rel=0.1)
    # twice the mass per body, twice the bulk density; the photo's volume does not depend on the masses
    (tmp_path / "deck.json").write_text(json.dumps({"spheres_per_class": [10], "mass_per_class": [4e-4]}))
    assert measure_run_photo(tmp_path, azimuths=(0.0, 90.0))["bulk_density_kg_m3"] == pytest.approx(2 * bd)


def test_physical_from_rows_is_the_documented_long_format(tmp_path):
    rows = pd.DataFrame({"condition": ["A", "A", "B", "B"], "angle_deg": [30.0, 32.0, 35.0, 36.0],
                         "height_m": [0.05, 0.052, 0.06, 0.061]})
    phys = physical_from_rows(rows, {"A": 10.0, "B": 50.0})
    phys.to_csv(tmp_path / "p.csv", index=False)
    back = ov.read_physical(tmp_path / "p.csv")
    a = back[(back["condition"] == "A") & (back["observable"] == "angle_deg")].iloc[0]
    assert a["mean"] == pytest.approx(31.0) and a["sd"] == pytest.approx(math.sqrt(2)) and a["n"] == 2
    assert set(back["moisture"]) == {10.0, 50.0}
    # several photos of one test heap are averaged first: n counts tests
    rows2 = rows.assign(test=["t1", "t1", "t2", "t3"])
    two = physical_from_rows(rows2).set_index(["condition", "observable"])
    assert two.loc[("A", "angle_deg"), "mean"] == pytest.approx(31.0) and two.loc[("A", "angle_deg"), "n"] == 1
    assert two.loc[("B", "angle_deg"), "n"] == 2
    rows2.to_csv(tmp_path / "photos.csv", index=False)  # measure-photo rows with a test column, via diagnose
    back2 = ov.read_physical(tmp_path / "photos.csv").set_index(["condition", "observable"])
    assert back2.loc[("A", "angle_deg"), "n"] == 1 and back2.loc[("B", "height_m"), "n"] == 2


def test_true_points_spread_and_bad_inputs(tiny_case_dir, tmp_path):
    case = load_case(tiny_case_dir)
    pts = true_points(case, len(case.targets))
    assert len(pts) == len(case.targets)
    rf = case.factor("rolling_friction")
    assert pts["rolling_friction"].min() < rf.center < pts["rolling_friction"].max()
    with pytest.raises(InputError, match="effect"):
        synthesize(case, "no_such_effect", 1.0, tmp_path)
    with pytest.raises(InputError, match="magnitude"):
        synthesize(case, "none", 1.0, tmp_path)


@pytest.mark.liggghts
@pytest.mark.slow
def test_synth_one_condition_on_tiny(tiny_case_dir, tmp_path):
    """One real LIGGGHTS run with cohesion on, rendered and measured; truth kept apart (≈ 1 min)."""
    import dataclasses

    from cotton_calib.sim.executors import LocalExecutor

    case = load_case(tiny_case_dir)
    case = case.with_changes(targets=case.targets[:1])
    pts = tmp_path / "points.csv"
    pd.DataFrame([{"condition": case.targets[0].condition, "restitution": 0.3, "friction": 0.45,
                   "rolling_friction": 0.04}]).to_csv(pts, index=False)
    ex = LocalExecutor(1)
    try:
        res = synthesize(case, "cohesion", 5e4, tmp_path / "s", replicates=1, points_path=pts, seed=3, executor=ex)
    finally:
        ex.close()
    truth = json.loads(res["truth"].read_text())
    assert truth["effect"] == "cohesion" and truth["magnitude"] == 5e4 and truth["in_catalogue"]
    phys = ov.read_physical(res["physical"])
    assert "truth" not in res["physical"].read_text()
    ang = phys[phys["observable"] == "angle_deg"]["mean"].iloc[0]
    assert 0 < ang < 90
    # two photos of the one heap, 90° apart, averaged into one test (n counts tests, not photos)
    photos = sorted((tmp_path / "s" / "photos").rglob("*.png"))
    assert len(photos) == 2 and truth["photos_per_heap"] == 2
    rows = pd.read_csv(res["rows"])
    assert rows["test"].nunique() == 1 and len(rows) == 2
    assert abs((rows["azimuth_deg"].iloc[1] - rows["azimuth_deg"].iloc[0]) % 180 - 90) < 1e-6
    assert ang == pytest.approx(rows["angle_deg"].mean())
    assert int(phys[phys["observable"] == "angle_deg"]["n"].iloc[0]) == 1
    status = json.loads(next((tmp_path / "s" / "runs").glob("*/status.json")).read_text())
    assert status["overrides"]["simulation"]["cohesion_energy_density"] == pytest.approx(5e4 * 10 / 50)
    # the heap is weighed: each body has its cylinder's mass, and a stem heap is looser than its stems
    deck = json.loads(next((tmp_path / "s" / "runs").glob("*/deck.json")).read_text())
    from cotton_calib.sim.stems import size_classes
    cyl = [case.material.density * c.cylinder_volume for c in size_classes(case.stems)]
    assert deck["mass_per_class"] == pytest.approx(cyl, rel=1e-6)
    bulk = phys[phys["observable"] == "bulk_density_kg_m3"]["mean"].iloc[0]
    assert 0.1 * case.material.density < bulk < case.material.density
    assert bulk == pytest.approx(rows["bulk_density_kg_m3"].mean())
    assert dataclasses.is_dataclass(case)


@pytest.mark.liggghts
def test_cli_synth_runs_on_a_dask_scheduler(dask_cluster, tiny_case_dir, tmp_path):
    """`cotton-calib synth --executor dask --scheduler ADDR` sends its LIGGGHTS runs to a real scheduler and
    its two workers on loopback (a one-condition copy of the tiny case, one heap), like `run` does."""
    import shutil

    from click.testing import CliRunner

    from cotton_calib.cli import main

    case_dir = tmp_path / "case"
    shutil.copytree(tiny_case_dir, case_dir)
    phys = pd.read_csv(case_dir / "physical.csv")
    phys.head(1).to_csv(case_dir / "physical.csv", index=False)
    res = CliRunner().invoke(main, ["synth", str(case_dir), "--effect", "none", "--out", str(tmp_path / "s"),
                                    "--replicates", "1", "--photos-per-heap", "1", "--executor", "dask",
                                    "--scheduler", dask_cluster])
    assert res.exit_code == 0, res.output
    table = ov.read_physical(tmp_path / "s" / "physical.csv")
    assert set(table["condition"]) == {phys["condition"].iloc[0]}
    done = list((tmp_path / "s").rglob("status.json"))
    assert len(done) == 1 and json.loads(done[0].read_text())["status"] == "ok"
