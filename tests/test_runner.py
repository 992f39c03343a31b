"""The runner with the real LIGGGHTS on the tiny case: end to end, reproducibility, failures, resume."""

import dataclasses
import io
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from cotton_calib.case import load_case
from cotton_calib.errors import InputError
from cotton_calib.sim.executors import LocalExecutor
from cotton_calib.sim.liggghts import rotation_share
from cotton_calib.progress import CampaignProgress
from cotton_calib.sim.render import is_prime
from cotton_calib.sim.runner import SimSpec, run_specs, specs_from_design

CENTER = {"restitution": 0.3, "friction": 0.45, "rolling_friction": 0.04}


def design_table(case, n):
    rows = []
    for i in range(n):
        row = {"run_id": f"R{i + 1:02d}", "std_order": i + 1, "run_order": i + 1, "point_type": "center"}
        for f in case.factors:
            row[f"{f.name}_coded"] = 0.0
            row[f.name] = f.center
        rows.append(row)
    return pd.DataFrame(rows)


@pytest.fixture(scope="module")
def tiny(tiny_case_dir):
    return load_case(tiny_case_dir)


@pytest.fixture(scope="module")
def twin_runs(tiny, tmp_path_factory):
    """The same spec (same seed) run in two folders."""
    a, b = tmp_path_factory.mktemp("a"), tmp_path_factory.mktemp("b")
    spec = SimSpec("C-1", CENTER, seed=100003, run_id="C", replicate=1)
    from cotton_calib.sim.runner import _Job, run_one

    with LocalExecutor(1) as ex:
        rows = dict((str(job.out_dir), r) for job, r in ex.as_completed(run_one, [_Job(tiny, spec, a),
                                                                                 _Job(tiny, spec, b)]))
    return a, b, rows


def _dump(path):
    lines = Path(path).read_text().splitlines()
    start = next(i for i, ln in enumerate(lines) if ln.startswith("ITEM: ATOMS"))
    return np.loadtxt(lines[start + 1:])


@pytest.mark.liggghts
@pytest.mark.xdist_group("twin_runs")
def test_tiny_case_runs_end_to_end_and_the_heap_settles(twin_runs, tiny):
    a, _, rows = twin_runs
    run = a / "runs" / "C-1"
    st = json.loads((run / "status.json").read_text())
    assert st["status"] == "ok", st["reason"]
    assert st["settled"] is True and st["bodies"] == tiny.stems.count
    assert 0 < st["sim_time_s"] < tiny.simulation.fill_time + 1.0 + tiny.simulation.max_time
    # the funnel empties during the lift: 90 % out after the release, well before the run ends
    lift_s = (tiny.apparatus.outlet_height - 0.002) / tiny.apparatus.lift_speed
    assert 0 < st["discharge_time_s"] <= lift_s + tiny.simulation.max_time
    assert st["discharge_time_s"] < st["sim_time_s"] - tiny.simulation.fill_time
    assert rows[str(a)]["discharge_time_s"] == st["discharge_time_s"]
    for f in ("in.deck", "funnel.stl", "plate.stl", "log.liggghts", "final.dump", "final_particles.vtk"):
        assert (run / f).is_file(), f
    d = _dump(run / "final.dump")  # id mol type x y z radius
    z, r = d[:, 5], d[:, 6]
    assert (z - r).min() > -1e-3  # resting on the plate z = 0
    assert z.max() > 3 * r.max()  # a heap, not a single layer
    assert np.hypot(d[:, 3], d[:, 4]).mean() < 0.1  # around the funnel axis x = y = 0
    # every stem came to rest on the plate: the heap weighs all of them, and it is looser than a stem
    from cotton_calib.measure.dumps import read_dump
    from cotton_calib.measure.particles import run_heap_mass
    deck = json.loads((run / "deck.json").read_text())
    weighed = run_heap_mass(run, read_dump(run / "final.dump"))
    _, per_body = np.unique(d[:, 1], return_counts=True)  # spheres per body tell the size class
    by_count = dict(zip(deck["spheres_per_class"], deck["mass_per_class"]))
    assert len(per_body) == tiny.stems.count
    assert weighed == pytest.approx(sum(by_count[n] for n in per_body), rel=1e-9)
    # the dump keeps each body's template geometry: its fingerprint is its class's, to the dump's precision
    from cotton_calib.measure.particles import FINGERPRINT_TOL
    from cotton_calib.measure.particles import body_fingerprints
    _, inv, n_sph = np.unique(d[:, 1], return_inverse=True, return_counts=True)
    got = body_fingerprints(d[:, 3:6], r, inv)
    prints = dict(zip(deck["spheres_per_class"], deck["fingerprint_per_class"]))
    want = np.array([prints[n] for n in n_sph])
    assert (np.abs(got - want) / want).max() < FINGERPRINT_TOL
    assert 0.05 * tiny.material.density < rows[str(a)]["bulk_density_kg_m3"] < tiny.material.density


@pytest.mark.liggghts
@pytest.mark.xdist_group("twin_runs")
def test_same_seed_gives_the_same_heap(twin_runs):
    a, b, _ = twin_runs
    da, db = _dump(a / "runs/C-1/final.dump"), _dump(b / "runs/C-1/final.dump")
    np.testing.assert_array_equal(da, db)


@pytest.mark.liggghts
def test_broken_parameter_is_a_recorded_failure_with_the_solver_error(tiny, tmp_path):
    """A deck LIGGGHTS refuses (a case built in code, past the validation that refuses it in a case file or
    an override) is a failed row with the solver's ERROR line; an error about the input is not retried with
    a new seed (every seed fails alike)."""
    from cotton_calib.errors import CaseError

    broken = {"simulation": {"rolling_model": "epsd3", "rolling_stiffness": 0.5}}
    with pytest.raises(CaseError, match="rolling_stiffness = 0.5"):
        run_specs(tiny, [SimSpec("BAD-1", CENTER, seed=100019, overrides=broken)], tmp_path / "refused",
                  executor=LocalExecutor(1), progress=False)
    assert not (tmp_path / "refused").exists()
    tiny = tiny.with_changes(simulation=dataclasses.replace(tiny.simulation, **broken["simulation"]))
    spec = SimSpec("BAD-1", CENTER, seed=100019)
    bar = CampaignProgress(enabled=False)
    df = run_specs(tiny, [spec], tmp_path, executor=LocalExecutor(1), progress=bar)
    assert (bar.total, bar.executed, bar.failed, bar.kept) == (1, 1, 1, 0)
    row = df.iloc[0]
    assert row["status"] == "failed" and row["attempts"] == 1
    assert "rollingStiffness" in row["reason"] and "attempt 2" not in row["reason"]
    st = json.loads((tmp_path / "runs/BAD-1/status.json").read_text())
    assert st["solver_error"].startswith("ERROR") and "rollingStiffness" in st["solver_error"]
    assert pd.read_csv(tmp_path / "results.csv").loc[0, "status"] == "failed"
    assert st["final_failure"] is True
    # a resume keeps the repeatable failure (the same deck and seeds fail the same way); --force re-runs it
    again = CampaignProgress(enabled=False)
    df2 = run_specs(tiny, [spec], tmp_path, executor=LocalExecutor(1), progress=again)
    assert (again.executed, again.kept) == (0, 1) and df2.iloc[0]["status"] == "failed"
    assert "rollingStiffness" in df2.iloc[0]["reason"]
    forced = CampaignProgress(enabled=False)
    run_specs(tiny, [spec], tmp_path, executor=LocalExecutor(1), progress=forced, force=True)
    assert (forced.executed, forced.kept) == (1, 0)
    # a failure that depends on the machine (here: marked so by hand, like a timeout) is run again
    st["final_failure"] = False
    (tmp_path / "runs/BAD-1/status.json").write_text(json.dumps(st))
    retry = CampaignProgress(enabled=False)
    run_specs(tiny, [spec], tmp_path, executor=LocalExecutor(1), progress=retry)
    assert (retry.executed, retry.kept) == (1, 0)


def test_design_specs_have_distinct_prime_seeds(tiny):
    specs = specs_from_design(tiny, design_table(tiny, 20), replicates=3)
    seeds = [s.seed for s in specs] + [s.retry_seed for s in specs]
    assert len(specs) == 60 and len(set(seeds)) == 120
    assert all(is_prime(s) and s > 10000 for s in seeds)
    with pytest.raises(InputError, match="must include 'restitution' \\(actual\\) or 'restitution_coded'"):
        specs_from_design(tiny, pd.DataFrame({"run_id": ["R01"]}))


def _kill_orphans(root: Path):
    """Kill solver processes whose working directory is under ``root`` (by pid)."""
    for pid in os.listdir("/proc"):
        if not pid.isdigit():
            continue
        try:
            if Path(os.readlink(f"/proc/{pid}/cwd")).is_relative_to(root):
                os.kill(int(pid), signal.SIGKILL)
        except (OSError, ValueError):
            pass


@pytest.mark.liggghts
def test_resume_after_kill_keeps_completed_runs(tiny, tmp_path):
    design = tmp_path / "design.csv"
    design_table(tiny, 3).to_csv(design, index=False)
    argv = [sys.executable, "-m", "cotton_calib.cli", "run", str(design), "--case", str(tiny.path),
            "--workers", "1", "--replicates", "1", "--no-progress"]
    proc = subprocess.Popen(argv, cwd=tmp_path, start_new_session=True,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    results = tmp_path / "results.csv"
    try:
        deadline = time.time() + 240
        while time.time() < deadline:
            if results.is_file() and (pd.read_csv(results).get("status") == "ok").sum() >= 1:
                break
            assert proc.poll() is None, "campaign ended before it could be killed"
            time.sleep(0.5)
        else:
            pytest.fail("no run finished in time")
    finally:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
        _kill_orphans(tmp_path)
    done = pd.read_csv(results)
    done = done[done.status == "ok"]
    assert 1 <= len(done) < 3
    kept = {s: (tmp_path / "runs" / s / "final.dump").stat().st_mtime_ns for s in done.sim_id}
    res = subprocess.run(argv, cwd=tmp_path, capture_output=True, text=True, timeout=400)
    assert res.returncode == 0, res.stderr
    assert "3 of 3 simulations ok" in res.stdout
    final = pd.read_csv(results)
    assert list(final.sim_id) == ["R01-1", "R02-1", "R03-1"] and (final.status == "ok").all()
    for s, mtime in kept.items():  # completed runs were kept, not re-run
        assert (tmp_path / "runs" / s / "final.dump").stat().st_mtime_ns == mtime


@pytest.mark.liggghts
@pytest.mark.timeout(1200)  # 16 runs; each is capped by the case's own 300 s solver timeout
def test_higher_rolling_friction_gives_a_steeper_heap(tiny, tmp_path):
    """Rolling friction 0 vs 0.06 over 8 paired replicates (same seeds): one-sided, a steeper heap on average;
    and in every pair the stems spin less while they fill the funnel and discharge.

    The tiny case's 40 stems lie in one layer and cannot show the angle (8 paired replicates gave equal
    heights), so this runs the tiny funnel with 150 stems of coarse spheres (skin 4 / core 5 mm: 3 and
    17 spheres per class, a third of the tiny case's 51 for its thick class, so ≈ 40 s per run on a slow
    shared machine instead of ≈ 100 s). On a heap this size the angle effect is real but small: these
    seeds give 15.7° → 17.0° (+1.35 ± 3.3°, 6 of 8 pairs higher; the finer stems gave +1.6 ± 4.1°, 5 of 8),
    so the angle check is the one-sided mean, not a significance test. The rotation check is what
    would catch rolling friction that stopped acting: the rotational share of kinetic energy
    (LIGGGHTS' erotate/multisphere over ke + erotate in the thermo) over fill and discharge falls to
    0.81–0.88 of its γ = 0 value in all 8 pairs; with rolling friction gone the same seeds give exactly 1."""
    stems = dataclasses.replace(tiny.stems, count=150, skin_radius=0.004, core_radius=0.005)
    case = tiny.with_changes(stems=stems)
    angles, spin = {}, {}
    with LocalExecutor(int(os.environ.get("COTTON_TEST_WORKERS", 2))) as ex:
        for name, g in (("none", 0.0), ("high", 0.06)):
            specs = [SimSpec(f"{name}{i}", {**CENTER, "rolling_friction": g}, seed=400009 + 2018 * i)
                     for i in range(8)]
            df = run_specs(case, specs, tmp_path / name, executor=ex, progress=False).sort_values("sim_id")
            assert (df["status"] == "ok").all(), df["reason"].tolist()
            angles[name] = df["angle_deg"].to_numpy(float)
            spin[name] = np.array([rotation_share(tmp_path / name / "runs" / s) for s in df["sim_id"]])
    diff = angles["high"] - angles["none"]
    ratio = spin["high"] / spin["none"]
    print(f"rolling friction 0 → 0.06: {angles['none'].mean():.2f}° → {angles['high'].mean():.2f}°, paired "
          f"differences {np.round(diff, 2).tolist()}; rotational share ratios {np.round(ratio, 3).tolist()}")
    assert (ratio < 1).all(), ratio
    assert diff.mean() > 0, (angles, diff)


class _Clock:
    def __init__(self):
        self.t = 100.0

    def __call__(self):
        return self.t


def test_campaign_progress_total_grows_by_stage_and_eta_ignores_kept_runs():
    from rich.console import Console

    buf = io.StringIO()
    clock = _Clock()
    bar = CampaignProgress(console=Console(file=buf, width=200, force_terminal=False), label="campaign",
                           clock=clock)
    bar.plan("design", 4)
    bar.plan("round 1", 6)  # an upper bound until the points are known
    with bar:
        bar.stage("design", key="design")
        bar.begin(4, kept=2)
        assert (bar.total, bar.completed) == (10, 2) and bar.eta_s() is None
        clock.t = 110.0
        bar.done({"sim_id": "R03-1", "status": "ok", "angle_deg": 21.25, "solver_wall_s": 9.6})
        clock.t = 120.0
        bar.done({"sim_id": "R04-1", "status": "failed", "reason": "lost particles", "angle_deg": float("nan")})
        # 10 s per simulation run now; the 2 kept ones cost nothing: 6 left -> 60 s, counting down
        assert bar.eta_s() == pytest.approx(60.0)
        clock.t = 125.0
        assert bar.eta_s() == pytest.approx(55.0)
        bar.stage("verify round 1", key="round 1")
        bar.begin(4, kept=0)  # two targets shared a point: 4, not 6
        assert bar.total == 8
        bar.stage("verify round 2", key="round 2")
        bar.begin(2)  # a later round grows the total
        assert (bar.total, bar.completed, bar.failed) == (10, 4, 1)
    text = buf.getvalue()
    assert "R03-1: ok angle 21.2° 10 s" in text
    assert "R04-1: failed — lost particles" in text
    assert sum(ln.startswith("campaign") for ln in text.splitlines()) == 1 and "4/10" in text
    silent = io.StringIO()
    quiet = CampaignProgress(enabled=False, console=Console(file=silent))
    with quiet:
        quiet.begin(1)
        quiet.done({"sim_id": "R01-1", "status": "ok"})
    assert silent.getvalue() == "" and quiet.completed == 1


@pytest.mark.liggghts
def test_a_measurement_edit_measures_kept_simulations_again_without_the_solver(tiny, tmp_path):
    """A heap that cannot be measured with the case's [measurement] settings is a failed run with its reason;
    once the settings are fixed, a resume measures the kept dump again (no solver run) and the row is ok —
    and an unchanged setting keeps the row as it is."""
    import dataclasses as dc

    spec = SimSpec("M-1", CENTER, seed=100043)
    bad = tiny.with_changes(measurement=dc.replace(tiny.measurement, apex_fraction=0.6, toe_fraction=0.6))
    df = run_specs(bad, [spec], tmp_path, executor=LocalExecutor(1), progress=False)
    row = df.iloc[0]
    assert row["status"] == "failed" and "measurement failed" in row["reason"] and row["attempts"] == 2
    log = tmp_path / "runs/M-1/log.liggghts"
    stamp = log.stat().st_mtime_ns
    bar = CampaignProgress(enabled=False)
    fixed = run_specs(tiny, [spec], tmp_path, executor=LocalExecutor(1), progress=bar).iloc[0]
    assert fixed["status"] == "ok" and fixed["reason"] == "" and 0 < fixed["angle_deg"] < 60, fixed.to_dict()
    assert log.stat().st_mtime_ns == stamp and bar.executed == 1  # measured again, not simulated again
    st = json.loads((tmp_path / "runs/M-1/status.json").read_text())
    assert st["status"] == "ok" and st["measurement"]["angle_deg"] == pytest.approx(fixed["angle_deg"])
    assert pd.read_csv(tmp_path / "results.csv").loc[0, "status"] == "ok"
    again = CampaignProgress(enabled=False)
    run_specs(tiny, [spec], tmp_path, executor=LocalExecutor(1), progress=again)
    assert (again.executed, again.kept) == (0, 1)
