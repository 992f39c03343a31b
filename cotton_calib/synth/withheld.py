"""Synthetic "physical" data with a withheld effect: the ground truth the diagnosis is checked on.

:func:`synthesize` simulates the case (through the runner and the simulator seam: resumable, on the same
executor as ``run``, LIGGGHTS unless told otherwise) with an effect switched on that the calibration model
lacks, photographs every settled heap with a camera's imperfections (scale, noise, blur, uneven lighting;
:mod:`cotton_calib.measure.camera`), measures the photos through the photo path of physical heaps (which
gives the zone angles of the photo's boundary profile too) and writes

- ``physical.csv`` — the documented long format (condition, observable, mean, sd, n, moisture);
- ``photos/<condition>/*.png`` and ``photo_rows.csv`` — the photos and their per-photo measurements;
- ``truth.json`` — the effect, its magnitude, the true base parameters per condition. The diagnosis never
  reads it; only benchmarks compare against it.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Callable

import numpy as np
import pandas as pd

from .. import __version__
from ..doe.design import check_actual_values
from ..diagnosis.effects import CATALOGUE, get_effect, section_overrides
from ..diagnosis.observations import timed_row
from ..errors import InputError, MeasureError, plain
from ..files import ensure_dir, read_csv, write_csv_atomic, write_json_atomic
from ..measure.camera import PHOTO_OBSERVABLES

SCHEMA_VERSION = 1
#: camera of the synthetic "physical" photos (per-photo values drawn around these)
CAMERA = {"mm_per_px": 0.5, "noise": 0.03, "blur": 0.8, "lighting": 0.15}
#: SD (s) of a hand-timed discharge (stopwatch from the outlet opening until the funnel has emptied)
STOPWATCH_SD = 0.05
#: relative SD of weighing a test heap (the stems on the plate: balance, stems lost or added in handling)
BALANCE_SD = 0.005
#: side photos per synthetic test heap (a lab's front and side view; simulated heaps take every case azimuth)
PHOTOS_PER_HEAP = 2
#: what a synthetic physical test records: the photo observables, the heap's bulk density (weighed, over
#: the photo's volume) and the stopwatch discharge time
TEST_OBSERVABLES = (*PHOTO_OBSERVABLES, "bulk_density_kg_m3", "discharge_time_s")


def true_points(case, n: int, spread: float = 0.5) -> pd.DataFrame:
    """Default true base parameters per condition: the design centre, rolling friction spread over
    ``±spread`` coded units across the conditions (so conditions differ as moisture levels do)."""
    conds = [t.condition for t in case.targets] or [f"condition {i + 1}" for i in range(n)]
    cs = np.linspace(-spread, spread, len(conds)) if len(conds) > 1 else np.zeros(1)
    rows = []
    for c, cc in zip(conds, cs):
        row = {"condition": c}
        for f in case.factors:
            coded = cc if f.name == case.factors[-1].name else 0.0
            row[f.name] = f.center + coded * f.half_range
        rows.append(row)
    return pd.DataFrame(rows)


def synthesize(case, effect: str, magnitude: float, out: str | Path, replicates: int = 3,
               points_path: str | Path | None = None, seed: int = 1, executor: Any = None,
               camera: dict | None = None, progress: Callable[[str], None] | None = None,
               photos_per_heap: int = PHOTOS_PER_HEAP, simulator=None) -> dict:
    """Make a synthetic physical dataset of ``case`` with ``effect`` at ``magnitude`` (``none`` = null).

    Each heap (one test) is photographed ``photos_per_heap`` times, from directions 180°/n apart starting at
    a random azimuth, each photo with its own camera draw (scale, noise, blur, light); the test's value is
    the mean of its photos (``test`` column of photo_rows.csv), as a simulated heap's value is the mean of
    its views (:func:`cotton_calib.diagnosis.campaign.sim_azimuths`). ``simulator``: who makes the heaps
    (default LIGGGHTS; a simulator without heaps to photograph gives no photo files). Returns the paths
    ``{"physical", "truth", "photos", "rows"}``.
    """
    n_photos = int(photos_per_heap)
    if n_photos < 1:
        raise InputError(f"synth: photos_per_heap = {plain(photos_per_heap)}; allowed: an integer >= 1")
    from ..sim.runner import SimSpec, campaign_seed, run_specs
    from ..sim.simulator import LiggghtsSimulator

    simulator = LiggghtsSimulator() if simulator is None else simulator

    out = Path(out)
    eff = None if effect in ("none", "", None) else get_effect(effect, include_withheld=True)
    if eff is None and magnitude != 0:
        raise InputError(f"synth: magnitude = {plain(magnitude)} with effect none; allowed: 0")
    if points_path is not None:
        pts = read_csv(points_path)
        missing = [c for c in ["condition", *case.factor_names] if c not in pts.columns]
        if missing:
            raise InputError(f"{points_path}: columns = {list(pts.columns)}; allowed: must include {missing[0]}")
        check_actual_values(pts, case, points_path)  # finite, in bounds, runnable: before any solver starts
        pts["condition"] = pts["condition"].astype(str)
    else:
        pts = true_points(case, len(case.targets))
    ensure_dir(out)
    moist = {t.condition: t.moisture for t in case.targets}
    specs = []
    for ci, r in pts.iterrows():
        m = moist.get(r["condition"])
        ov = {}
        if eff is not None:
            ov = _override_dicts(section_overrides(case, eff.apply(case, magnitude, moisture=m)))
        for rep in range(1, replicates + 1):
            k = 1000 + ci * 64 + rep
            specs.append(SimSpec(sim_id=f"P{ci + 1:02d}-{rep}", run_id=f"P{ci + 1:02d}", replicate=rep,
                                 factors={f: float(r[f]) for f in case.factor_names},
                                 seed=campaign_seed(seed, k), retry_seed=campaign_seed(seed, k, 1), overrides=ov))
    if progress:
        progress(f"synth: {len(specs)} simulations with {effect} = {magnitude:g}")
    res = run_specs(case, specs, out, executor=executor, progress=progress is not None, simulator=simulator)
    cond_of = {f"P{ci + 1:02d}": r["condition"] for ci, r in pts.iterrows()}
    rng = np.random.default_rng(seed)
    balance = np.random.default_rng([seed, 7])  # its own stream: the camera and stopwatch draws stay as before
    base_cam = {**CAMERA, **(camera or {})}
    rows = []
    (out / "photos").mkdir(exist_ok=True)
    for _, r in res.iterrows():
        if r["status"] != "ok":
            continue
        cond = cond_of[r["run_id"]]
        run_dir = out / "runs" / r["sim_id"]
        # draw order (camera, azimuth, photo seed per photo; then the stopwatch) keeps one-photo datasets
        # identical to those made before several photos per heap existed
        shots = []
        az0 = 0.0
        for i in range(n_photos):
            cam = {"mm_per_px": base_cam["mm_per_px"] * float(rng.uniform(0.9, 1.1)),
                   "noise": base_cam["noise"] * float(rng.uniform(0.5, 1.5)),
                   "blur": base_cam["blur"] * float(rng.uniform(0.5, 1.5)),
                   "lighting": base_cam["lighting"] * float(rng.uniform(0.5, 1.5))}
            if i == 0:
                az0 = float(rng.uniform(0, 180))
            az = (az0 + i * 180.0 / n_photos) % 180.0
            try:
                meas = simulator.photograph(run_dir, cam, azimuths=(az,), seed=int(rng.integers(1 << 30)), keep=True)
            except MeasureError as exc:
                if progress:
                    progress(f"synth: photo of {r['sim_id']} at {az:.0f}° not measurable ({exc})")
                continue
            dest = out / "photos" / _safe(cond)
            dest.mkdir(parents=True, exist_ok=True)
            photo = dest / (f"{r['sim_id']}.png" if n_photos == 1 else f"{r['sim_id']}_{i + 1}.png")
            shot = run_dir / f"photo_{int(round(az)):03d}.png"
            if shot.is_file():
                shot.replace(photo)
            shots.append({"condition": cond, "test": r["sim_id"],
                          "photo": str(photo.relative_to(out)) if photo.is_file() else "", **cam,
                          "azimuth_deg": az, **meas})
        timed = timed_row(r)
        if timed and shots:  # hand-timed once per test: the stopwatch adds its own scatter
            timed["discharge_time_s"] = max(timed["discharge_time_s"] + float(rng.normal(0.0, STOPWATCH_SD)), 0.0)
        weighed = 1.0 + float(balance.normal(0.0, BALANCE_SD)) if shots else 1.0  # one weighing per test
        for shot in shots:
            if "bulk_density_kg_m3" in shot:
                shot["bulk_density_kg_m3"] *= weighed
        rows += [{**shot, **timed} for shot in shots]
    if not rows:
        raise InputError(f"synth: no simulation of {out} gave a measurable heap")
    photo_rows = pd.DataFrame(rows)
    write_csv_atomic(photo_rows, out / "photo_rows.csv")
    phys = physical_from_rows(photo_rows, moist)
    write_csv_atomic(phys, out / "physical.csv")
    truth = {"schema_version": SCHEMA_VERSION, "tool_version": __version__, "case": case.name,
             "effect": effect if eff is not None else "none", "magnitude": float(magnitude),
             "in_catalogue": bool(eff is not None and effect in CATALOGUE),
             "scaling": None if eff is None else eff.scaling, "replicates": replicates, "seed": seed,
             "camera": base_cam, "photos_per_heap": n_photos, "points": pts.to_dict(orient="records"),
             "simulations": int(len(res)), "ok": int((res["status"] == "ok").sum())}
    write_json_atomic(truth, out / "truth.json")
    return {"physical": out / "physical.csv", "truth": out / "truth.json", "photos": out / "photos",
            "rows": out / "photo_rows.csv"}


def physical_from_rows(rows: pd.DataFrame, moisture: dict | None = None) -> pd.DataFrame:
    """Per-photo rows → the long physical.csv (condition, observable, mean, sd, n[, moisture]); photos of
    one test (``test`` column) are averaged first, so n counts tests."""
    from ..diagnosis.observations import summarize_replicates
    from ..measure.photos import per_test

    obs = [o for o in TEST_OBSERVABLES if o in rows.columns]
    phys = summarize_replicates(per_test(rows, obs), ("condition",), obs)
    if moisture:
        phys["moisture"] = phys["condition"].map(moisture)
    return phys


def _override_dicts(sections: dict) -> dict:
    """Section dataclasses → ``{section: {field: value}}`` of the changed fields (runner overrides)."""
    return sections


def _safe(name: str) -> str:
    return "".join(ch if ch.isalnum() or ch in "-_." else "_" for ch in str(name)).strip("_") or "condition"
