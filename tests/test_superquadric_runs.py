"""Flat-ended (superquadric) stems end to end with the real superquadric LIGGGHTS build: a campaign run of
the tiny superquadric case, and a one-sided check that higher body rolling friction steepens the heap."""

import dataclasses
import os

import numpy as np
import pytest

from cotton_calib import CASES
from cotton_calib.case import load_case
from cotton_calib.sim.executors import LocalExecutor
from cotton_calib.sim.liggghts import rotation_share, superquadric_binary
from cotton_calib.sim.runner import SimSpec, run_specs

pytestmark = [pytest.mark.liggghts,
              pytest.mark.skipif(superquadric_binary() is None,
                                 reason="no superquadric LIGGGHTS build (bash scripts/build-superquadric.sh)")]


@pytest.fixture(scope="module")
def tiny_sq():
    return load_case(CASES / "tiny-superquadric")


def _centre(case):
    return {f.name: f.center for f in case.factors}


@pytest.mark.xdist_group("tiny_sq")
def test_tiny_superquadric_run_end_to_end(tiny_sq, tmp_path):
    """One run: the superquadric deck runs in the superquadric build, settles, is measured through the body
    outlines, weighed from the dump's masses, and leaves a ParaView file of the stems' surfaces."""
    meshio = pytest.importorskip("meshio")
    df = run_specs(tiny_sq, [SimSpec("C1", _centre(tiny_sq), seed=20011)], tmp_path, progress=False)
    row = df.iloc[0]
    assert row["status"] == "ok", row["reason"]
    run = tmp_path / "runs" / "C1"
    deck = (run / "in.deck").read_text()
    assert "atom_style      superquadric" in deck and "rolling_friction body_cdt surface superquadric" in deck
    assert 5 < row["angle_deg"] < 60 and row["bodies"] == tiny_sq.stems.count
    assert row["solver_cpu_s"] > 0 and row["discharge_time_s"] > 0
    mesh = meshio.read(run / "final_particles.vtk")
    assert len(np.unique(mesh.cell_data["body"][0])) == tiny_sq.stems.count
    # the heap was weighed from the bodies' masses (LIGGGHTS' own, from the analytic volume)
    assert np.isfinite(row["bulk_density_kg_m3"]) and 10 < row["bulk_density_kg_m3"] < 110


@pytest.mark.xdist_group("tiny_sq")
@pytest.mark.timeout(1500)
def test_higher_body_rolling_friction_gives_a_steeper_superquadric_heap(tiny_sq, tmp_path):
    """Body rolling friction 0.18 (the tiny case's centre) vs 0.36 over 3 paired seeds on a 120-stem heap:
    one-sided, steeper in the mean of the paired differences; and in every pair the stems spin less during
    fill and discharge (the rotational share of their kinetic energy), which fails for certain if the factor
    stops reaching the contacts. Below about 0.15 a heap of 120 stems spreads lower than the measurement's
    minimum height (8 times the stems' smallest semi-axis), so the low level is the centre, not the bottom
    of the range."""
    case = tiny_sq.with_changes(stems=dataclasses.replace(tiny_sq.stems, count=120))
    angles, spin = {}, {}
    with LocalExecutor(int(os.environ.get("COTTON_TEST_WORKERS", 2))) as ex:
        for name, g in (("low", 0.18), ("high", 0.36)):
            specs = [SimSpec(f"{name}{i}", {**_centre(case), "rolling_friction": g}, seed=500009 + 2018 * i)
                     for i in range(3)]
            df = run_specs(case, specs, tmp_path / name, executor=ex, progress=False).sort_values("sim_id")
            assert (df["status"] == "ok").all(), df["reason"].tolist()
            angles[name] = df["angle_deg"].to_numpy(float)
            spin[name] = np.array([rotation_share(tmp_path / name / "runs" / s) for s in df["sim_id"]])
    diff = angles["high"] - angles["low"]
    print(f"body rolling friction 0.18 → 0.36: {angles['low'].mean():.2f}° → {angles['high'].mean():.2f}°, "
          f"paired differences {np.round(diff, 2).tolist()}; rotational share ratios "
          f"{np.round(spin['high'] / spin['low'], 3).tolist()}")
    assert (spin["high"] < spin["low"]).all()
    assert diff.mean() > 0
