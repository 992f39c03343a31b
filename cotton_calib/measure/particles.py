"""From a LIGGGHTS dump to a measured heap: which spheres are the heap, its side views, its mass.

Only the spheres that rest on the plate through contacts are the heap (``resting_on_plate``; stems left
in the funnel or in the air are no part of what a camera sees). Its axis is the volume-weighted centre of
mass of the particles near the median position (strays do not drag it). Side images are rendered at
``azimuths`` directions over 180° (``render_view``): the projected silhouette a camera would see (cleaned
and smoothed by the very rules photos are, ``heap.view_kernel`` / ``heap.view_smooth``), and a vertical
slab of ``slab_thickness`` through the heap axis (each sphere drawn as the largest disc the slab cuts from
it). Both go through ``heap.extract_profile`` / ``heap.fit_flanks`` with the toe at least 3 sphere radii
above the plate. ``measurement.view`` (default silhouette, so simulated and photographed heaps are measured
alike) gives the headline angle: the mean over both sides of all azimuths; the other view is reported
beside it. The heap's mass (``heap_mass``) is what a balance under the plate would read; over the volume
its views imply it gives the bulk density.

``measure_run`` / ``measure_runs`` do this for run folders and write heap.json, profile.csv and heap.png.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Iterable, Sequence

import cv2
import numpy as np
import pandas as pd

from ..errors import InputError, MeasureError
from ..files import write_text_atomic
from .heap import (FlankFit, HeapImage, HeapMeasurement, cull_hidden, draw_annotated, extract_profile,
                   fit_flanks, heap_volume, odd_window, profile_table, view_kernel, view_smooth)

MIN_HEAP_PX = 200  # rendered views are at least this many pixels tall (pixel_size is refined if needed)


def body_fingerprints(centres: np.ndarray, radii: np.ndarray, body: np.ndarray) -> np.ndarray:
    """Per body ``(Σ sphere radii, RMS distance of its sphere centres from their centroid)``, m, shape
    (bodies, 2); ``body``: each sphere's body index 0…n−1. One definition for a class's template
    (:attr:`StemTemplate.fingerprint`) and the bodies of a dump (:func:`cotton_calib.measure.particles.heap_mass`)."""
    n = np.bincount(body)
    rsum = np.bincount(body, weights=radii, minlength=len(n))
    centre = np.stack([np.bincount(body, weights=centres[:, i], minlength=len(n)) for i in range(3)], axis=1)
    centre /= n[:, None]
    d2 = np.sum((centres - centre[body]) ** 2, axis=1)
    return np.stack([rsum, np.sqrt(np.bincount(body, weights=d2, minlength=len(n)) / n)], axis=1)


# --------------------------------------------------------------------------------- particles → images
def heap_axis(positions: np.ndarray, radii: np.ndarray) -> tuple[float, float]:
    """Heap axis (x, y): volume-weighted centre of mass of the particles within the 90 % radius of the median.

    The median first guess and the cut keep a few particles that rolled far away from dragging the axis.
    """
    xy = positions[:, :2]
    med = np.median(xy, axis=0)
    d = np.hypot(*(xy - med).T)
    near = d <= np.quantile(d, 0.9) if len(d) > 10 else np.ones(len(d), bool)
    w = radii[near] ** 3
    c = (xy[near] * w[:, None]).sum(axis=0) / w.sum()
    return float(c[0]), float(c[1])


def rasterize_discs(cx: np.ndarray, cy: np.ndarray, rp: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """Binary image (uint8) of filled discs, centres/radii in pixel units (pixel (i, j) centre = (j+.5, i+.5)).

    OpenCV ``circle`` with 1/16-pixel precision (8× faster than a numpy stencil); its fill reaches about
    0.35 px beyond the radius, which is taken off. Each disc lights at least its centre pixel.
    """
    hgt, wid = shape
    img = np.zeros((hgt, wid), dtype=np.uint8)
    if len(cx) == 0:
        return img
    f = 16
    xs = np.round((np.asarray(cx) - 0.5) * f).astype(np.int64).tolist()
    ys = np.round((np.asarray(cy) - 0.5) * f).astype(np.int64).tolist()
    rs = np.maximum(np.round((np.asarray(rp) - 0.35) * f), 0).astype(np.int64).tolist()
    for x, y, r in zip(xs, ys, rs):
        cv2.circle(img, (x, y), r, 1, -1, cv2.LINE_8, 4)
    j0 = np.clip(np.floor(cx).astype(np.int64), 0, wid - 1)
    i0 = np.clip(np.floor(cy).astype(np.int64), 0, hgt - 1)
    img[i0, j0] = 1
    return img


def render_view(positions: np.ndarray, radii: np.ndarray, axis_xy: tuple[float, float], azimuth_deg: float,
                pixel_size: float, slab_thickness: float | None = None, cull: bool = True) -> HeapImage:
    """Side image of the particles in the vertical plane through the axis at ``azimuth_deg``.

    With ``slab_thickness`` only the slab |d| ≤ t/2 around the plane is drawn, each sphere as the largest
    disc the slab cuts from it (radius r if its centre is inside the slab, √(r² − (|d| − t/2)²) otherwise);
    without it the whole heap is projected (silhouette). x in the image is the in-plane coordinate
    u = (x − cx)·cos θ + (y − cy)·sin θ, so the right side looks along azimuth θ.
    """
    th = math.radians(azimuth_deg)
    dx, dy = positions[:, 0] - axis_xy[0], positions[:, 1] - axis_xy[1]
    u = dx * math.cos(th) + dy * math.sin(th)
    z = positions[:, 2]
    if slab_thickness is not None:
        d = np.abs(-dx * math.sin(th) + dy * math.cos(th)) - 0.5 * slab_thickness
        re2 = radii**2 - np.clip(d, 0, None) ** 2
        keep = re2 > 0
        u, z, re = u[keep], z[keep], np.sqrt(re2[keep])
        source = "slab"
    else:
        re = radii
        source = "silhouette"
    if len(u) == 0:
        raise MeasureError(f"{source} at azimuth {azimuth_deg:g} deg: no particles in the view")
    if cull and len(u) > 200:
        keep = cull_hidden(u, z + re, float(re.max()), max(float(np.median(re)), pixel_size))
        u, z, re = u[keep], z[keep], re[keep]
    p = pixel_size
    pad = 2 * p
    x0 = math.floor((u - re).min() / p) * p - pad
    x1 = (u + re).max() + pad
    z_top = math.ceil((z + re).max() / p) * p + pad
    z_bot = min(0.0, float((z - re).min())) - pad
    shape = (int(math.ceil((z_top - z_bot) / p)), int(math.ceil((x1 - x0) / p)))
    mask = rasterize_discs((u - x0) / p, (z_top - z) / p, re / p, shape)
    return HeapImage(mask, p, x0, z_top, source, float(azimuth_deg), True)


# ---------------------------------------------------------------------------------------- measure heaps
def _settings(settings):
    """Pull the measurement settings (a case.Measurement or anything with the same attributes)."""
    return (int(settings.azimuths), float(settings.slab_thickness), float(settings.pixel_size),
            float(settings.apex_fraction), float(settings.toe_fraction))


#: Contact tolerance, as a fraction of the smallest sphere radius: closer than this counts as touching
#: (sphere–sphere, sphere–plate), and a sphere this far wholly below the plate has fallen past its edge.
CONTACT_TOL = 0.25


def resting_on_plate(positions: np.ndarray, radii: np.ndarray, tol_fraction: float = CONTACT_TOL) -> np.ndarray:
    """Mask of the spheres that rest on the plate z = 0 through a chain of contacts.

    Two spheres touch when their centres are closer than r_i + r_j + tol, a sphere touches the plate when
    z − r < tol (tol = ``tol_fraction`` × the smallest radius). Spheres still in the funnel, or in the air,
    are not part of the heap a camera would measure.
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components
    from scipy.spatial import cKDTree

    n = len(positions)
    tol = tol_fraction * float(radii.min())
    pairs = cKDTree(positions).query_pairs(2 * float(radii.max()) + tol, output_type="ndarray")
    if len(pairs):
        d = np.linalg.norm(positions[pairs[:, 0]] - positions[pairs[:, 1]], axis=1)
        pairs = pairs[d <= radii[pairs[:, 0]] + radii[pairs[:, 1]] + tol]
    g = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(n, n))
    _, label = connected_components(g, directed=False)
    on = positions[:, 2] - radii < tol
    return np.isin(label, np.unique(label[on]))


#: relative difference of two fingerprints below which their classes cannot be told apart in a dump (the dump
#: writes 6 significant digits; classes of one sphere count differ by far more when their sizes differ)
FINGERPRINT_TOL = 1e-3


def heap_mass(positions: np.ndarray, radii: np.ndarray, bodies: np.ndarray | None,
              mass_per_class: Sequence[float], spheres_per_class: Sequence[int],
              fractions: Sequence[float] | None = None,
              fingerprints: Sequence[Sequence[float]] | None = None) -> float:
    """Mass (kg) of the stems resting on the plate — what a balance under the plate would read.

    A body rests on the plate when one of its spheres does (:func:`resting_on_plate`) and none lies wholly
    below the plate's plane (a stem falling past the edge). A body's class is known by its sphere count and,
    among classes sharing a count, by the nearest ``fingerprints`` (per class: Σ sphere radii, RMS centre
    distance from the centroid; :attr:`~cotton_calib.sim.stems.StemTemplate.fingerprint`). Classes that share a
    count and whose fingerprints differ by less than ``FINGERPRINT_TOL`` (or without fingerprints) get their
    mean mass, weighted by ``fractions``.
    """
    masses = np.asarray(mass_per_class, float)
    counts = np.asarray(spheres_per_class, int)
    if len(masses) == 0 or len(masses) != len(counts):
        raise MeasureError(f"heap mass needs one mass per size class; got {len(masses)} masses for "
                           f"{len(counts)} classes")
    w = np.ones(len(masses)) if fractions is None else np.asarray(fractions, float)
    prints = None
    if fingerprints is not None and len(fingerprints):
        prints = np.asarray(fingerprints, float)
        if prints.shape != (len(masses), 2):
            raise MeasureError(f"heap mass needs one (radius sum, RMS size) fingerprint per size class; got "
                               f"shape {prints.shape} for {len(masses)} classes")
    rest = resting_on_plate(positions, radii)
    below = positions[:, 2] + radii < -CONTACT_TOL * float(radii.min())
    if bodies is None:  # single spheres: each is a body of the only (or mean) class
        bodies = np.arange(len(radii))
    ids, inv, n_sph = np.unique(bodies, return_inverse=True, return_counts=True)
    on = np.zeros(len(ids), bool)
    np.logical_or.at(on, inv, rest)
    off = np.zeros(len(ids), bool)
    np.logical_or.at(off, inv, below)
    weighed = on & ~off
    body_prints = None if prints is None else body_fingerprints(positions, radii, inv)
    total = 0.0
    for n in np.unique(n_sph[weighed]):
        sel = weighed & (n_sph == n)
        same = np.flatnonzero(counts == n)
        if not len(same):  # no class has this count: the mean body
            total += float(np.average(masses, weights=w)) * int(sel.sum())
        elif body_prints is None or len(same) == 1:
            total += float(np.average(masses[same], weights=w[same])) * int(sel.sum())
        else:  # the classes of this count nearest each body's fingerprint (several if they look the same)
            bp = body_prints[sel]
            d = (np.abs(prints[same][None] - bp[:, None]) / np.maximum(np.abs(bp[:, None]), 1e-12)).max(axis=2)
            near = d <= d.min(axis=1, keepdims=True) + FINGERPRINT_TOL  # bodies × candidate classes
            total += float(np.sum(near @ (masses[same] * w[same]) / (near @ w[same])))
    return total


def run_heap_mass(run_dir: str | Path, snap) -> float | None:
    """:func:`heap_mass` of a run's dump ``snap``, the masses per size class from its deck.json; None for a
    run rendered before the deck recorded them."""
    try:
        info = json.loads((Path(run_dir) / "deck.json").read_text())
    except (OSError, ValueError):
        return None
    masses = info.get("mass_per_class") or ()
    if not masses:
        return None
    return heap_mass(np.asarray(snap.positions, float), np.asarray(snap.radii, float), snap.bodies, masses,
                     info.get("spheres_per_class", ()), info.get("fraction_per_class") or None,
                     info.get("fingerprint_per_class") or None)


def _summary(fits: list[FlankFit]) -> dict:
    left = np.array([f.left.angle_deg for f in fits])
    right = np.array([f.right.angle_deg for f in fits])
    sides = np.r_[left, right]
    return dict(angle_deg=float(sides.mean()), angle_left_deg=float(left.mean()),
                angle_right_deg=float(right.mean()),
                angle_azimuth_sd_deg=float(sides.std(ddof=1)) if len(sides) > 1 else 0.0,
                height_m=float(np.median([f.height_m for f in fits])),
                base_diameter_m=float(np.median([f.base_diameter_m for f in fits])),
                fit_r2=float(np.mean([[f.left.r2, f.right.r2] for f in fits])))


@dataclass(frozen=True)
class SphereHeap:
    """Spheres (positions (n, 3), radii (n,) m, optional multisphere body ids) as the measurement sees them;
    :class:`cotton_calib.measure.bodies.BodyHeap` is the same for superquadric bodies."""

    positions: np.ndarray
    radii: np.ndarray
    bodies: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.positions)

    def subset(self, mask: np.ndarray) -> "SphereHeap":
        return SphereHeap(self.positions[mask], self.radii[mask],
                          None if self.bodies is None else self.bodies[mask])

    @property
    def scale(self) -> float:
        """Median sphere radius (m)."""
        return float(np.median(self.radii))

    @property
    def top(self) -> float:
        return float(np.max(self.positions[:, 2] + self.radii))

    @property
    def n_bodies(self) -> int:
        return int(len(np.unique(self.bodies))) if self.bodies is not None else len(self)

    def axis(self) -> tuple[float, float]:
        return heap_axis(self.positions, self.radii)

    def resting(self) -> np.ndarray:
        return resting_on_plate(self.positions, self.radii)

    def render(self, axis_xy, azimuth_deg, pixel_size, slab_thickness=None, cull=True) -> HeapImage:
        return render_view(self.positions, self.radii, axis_xy, azimuth_deg, pixel_size, slab_thickness, cull)


def measure_particles(positions: np.ndarray, radii: np.ndarray, settings, *, bodies: np.ndarray | None = None,
                      min_resting: float = 0.5) -> tuple[HeapMeasurement, list[FlankFit], list[FlankFit]]:
    """Measure a heap of spheres on the plate z = 0 (positions (n, 3) m, radii (n,) m): :func:`measure_heap`."""
    pos = np.asarray(positions, float).reshape(-1, 3)
    rad = np.broadcast_to(np.asarray(radii, float), (len(pos),)).copy()
    if len(pos) < 10:
        raise MeasureError(f"heap has {len(pos)} spheres; need >= 10")
    ids = None if bodies is None or len(bodies) != len(pos) else np.asarray(bodies)
    return measure_heap(SphereHeap(pos, rad, ids), settings, min_resting=min_resting)


def measure_heap(heap, settings, *, min_resting: float = 0.5
                 ) -> tuple[HeapMeasurement, list[FlankFit], list[FlankFit]]:
    """Measure a heap on the plate z = 0: a :class:`SphereHeap` or a :class:`~cotton_calib.measure.bodies.BodyHeap`.

    Views are rendered at ``settings.pixel_size``, refined to make the heap at least ``MIN_HEAP_PX`` pixels
    tall. Only what rests on the plate through contacts is the heap (``heap.resting``); fewer than
    ``min_resting`` of it is a ``MeasureError`` (stems still in the funnel). Both views are rendered at
    every azimuth; ``settings.view`` (default silhouette, what a camera sees) gives angle_deg and the other
    headline columns, the other view is reported as angle_slab_deg / angle_silhouette_deg. The heap's
    length scale (median sphere radius; a superquadric's smallest semi-axis) sets the toe floor (3 of it
    above the plate: a carpet of one layer of stems is no flank) and the smoothing of the profiles.
    A view that cannot be measured (e.g. no flank) is skipped (None in the returned lists); fewer than
    half of the headline views measured is a ``MeasureError``.
    Returns the measurement and the slab and silhouette fits per azimuth (for profiles and the annotated
    image).
    """
    n_az, slab, px, apex_f, toe_f = _settings(settings)
    view = getattr(settings, "view", "silhouette")
    rest = heap.resting()
    frac = float(rest.mean())
    if frac < min_resting:
        raise MeasureError(f"no heap on the plate: only {100 * frac:.0f} % of the stems rest on it through "
                           f"contacts (stems still in the funnel?); allowed: >= {100 * min_resting:.0f} %")
    heap = heap.subset(rest)
    # resolution: pixel_size, refined so the heap is at least MIN_HEAP_PX tall (a coarse image of a small
    # heap flips which boundary points fall in the fit band)
    rmed = heap.scale
    top = heap.top
    if top < 8 * rmed:
        raise MeasureError(f"no heap on the plate: its top is {top:.3g} m high, less than 8 times the stems' "
                           f"length scale ({8 * rmed:.3g} m)")
    px = min(px, max(top / MIN_HEAP_PX, rmed / 8))  # but never finer than 1/8 of the length scale
    axis = heap.axis()
    close = odd_window(2 * rmed / px)  # slabs: fill the gaps between neighbouring particles' outlines
    smooth = 2 * rmed
    azimuths = [180.0 * k / n_az for k in range(n_az)]
    slabs, sils = [], []
    errors: dict[str, list[str]] = {"slab": [], "silhouette": []}

    def attempt(kind, fn):
        try:
            return fn()
        except MeasureError as exc:  # one odd view does not sink the heap; too many do (below)
            errors[kind].append(str(exc))
            return None

    def slab_fit(az):
        # a slab is a section: its voids are real, so it is neither culled nor filled under its boundary
        # (a stem crossing the slab above a void would otherwise become a wall)
        img = heap.render(axis, az, px, slab_thickness=slab, cull=False)
        return fit_flanks(extract_profile(img, close_px=close), apex_f, toe_f, smooth, 3 * rmed)

    def silhouette_fit(az):
        # a projection, solid under its top boundary, cleaned and smoothed by the photo rules
        img = heap.render(axis, az, px)
        k = view_kernel(img.mask)
        prof = extract_profile(img, close_px=k, open_px=k, fill_below=True)
        return fit_flanks(prof, apex_f, toe_f, view_smooth(prof), 3 * rmed)

    for az in azimuths:
        slabs.append(attempt("slab", lambda: slab_fit(az)))
        sils.append(attempt("silhouette", lambda: silhouette_fit(az)))
    chosen = [f for f in (sils if view == "silhouette" else slabs) if f is not None]
    if len(chosen) < max(1, n_az / 2):
        raise MeasureError(f"{len(errors[view])} of {n_az} {view} views could not be measured: {errors[view][0]}")
    good_sils = [f for f in sils if f is not None]
    good_slabs = [f for f in slabs if f is not None]
    per = tuple({"view": f.profile.source, "azimuth_deg": az, "left_deg": f.left.angle_deg,
                 "right_deg": f.right.angle_deg, "r2": 0.5 * (f.left.r2 + f.right.r2), "height_m": f.height_m}
                for fits in (sils, slabs) for az, f in zip(azimuths, fits) if f is not None)
    m = HeapMeasurement(
        **_summary(chosen),
        n_particles=int(len(heap)),
        n_bodies=int(getattr(heap, "n_bodies", len(heap))),
        angle_silhouette_deg=float(np.mean([f.angle_deg for f in good_sils])) if good_sils else math.nan,
        angle_slab_deg=float(np.mean([f.angle_deg for f in good_slabs])) if good_slabs else math.nan,
        resting_fraction=frac,
        view=view,
        axis_x_m=axis[0],
        axis_y_m=axis[1],
        n_azimuths=n_az,
        pixel_size_m=px,
        per_azimuth=per,
        source="dump",
        heap_volume_m3=float(np.median([heap_volume(f) for f in chosen])),
    )
    return m, slabs, sils


def is_superquadric(snap) -> bool:
    """Whether a dump snapshot holds superquadric bodies (their shape columns)."""
    return "shapex" in snap.columns and "blockiness1" in snap.columns


def measure_run(run_dir: str | Path, settings, *, dump_name: str = "final.dump", write: bool = True,
                image: bool = True) -> HeapMeasurement:
    """Measure ``run_dir/final.dump`` and write ``heap.json``, ``profile.csv`` and ``heap.png`` beside it.

    ``settings`` is a ``cotton_calib.case.Measurement``. Raises ``InputError`` for a bad dump and
    ``MeasureError`` when no heap can be measured.
    """
    from .dumps import read_dump

    run_dir = Path(run_dir)
    snap = read_dump(run_dir / dump_name)
    try:
        if is_superquadric(snap):
            from .bodies import BodyHeap

            heap = BodyHeap.from_snapshot(snap)
            m, slabs, sils = measure_heap(heap, settings)
            mass = heap.mass()
            mass = None if not math.isfinite(mass) else mass
        else:
            m, slabs, sils = measure_particles(snap.positions, snap.radii, settings, bodies=snap.bodies)
            mass = run_heap_mass(run_dir, snap)
    except MeasureError as exc:
        raise MeasureError(f"{run_dir / dump_name}: {exc}") from None
    if mass is not None and m.heap_volume_m3 > 0:
        m = replace(m, bulk_density_kg_m3=mass / m.heap_volume_m3)
    if write:
        write_text_atomic(run_dir / "heap.json", json.dumps(m.to_json(), indent=1, allow_nan=True))
        tab = profile_table([f for f in slabs + sils if f is not None])
        write_text_atomic(run_dir / "profile.csv", tab.to_csv(index=False, float_format="%.6g"))
        if image:
            first = next(f for f in (sils if m.view == "silhouette" else slabs) if f is not None)
            draw_annotated(first, run_dir / "heap.png", title=f"{run_dir.name}: {m.view} at azimuth 0",
                           summary=f"mean of {m.n_azimuths} azimuths: {m.angle_deg:.1f} +- "
                                   f"{m.angle_azimuth_sd_deg:.1f} deg")
    return m


def find_runs(items: Iterable[str | Path], dump_name: str = "final.dump") -> list[Path]:
    """Run folders among ``items``: a folder holding ``dump_name`` (or a status.json) is a run; any other
    folder is searched for runs one and two levels down (a campaign folder, or its ``runs/``)."""
    out: list[Path] = []
    for item in items:
        p = Path(item)
        if not p.is_dir():
            raise InputError(f"{p}: not a run or campaign folder")
        if (p / dump_name).is_file() or (p / "status.json").is_file():
            out.append(p)
            continue
        found = sorted({d.parent for pat in (f"*/{dump_name}", f"*/*/{dump_name}", "*/status.json",
                                             "*/*/status.json") for d in p.glob(pat)})
        if not found:
            raise InputError(f"{p}: no run folders (with {dump_name} or status.json) found in it")
        out += found
    return list(dict.fromkeys(out))


def measure_runs(items: Iterable[str | Path], settings, *, dump_name: str = "final.dump",
                 progress=None) -> pd.DataFrame:
    """Measure every run folder found in ``items`` (see ``find_runs``) → one results row per run.

    Each row carries sim_id, run_id, replicate, seed and the factor values from the run's status.json when
    present, the status (``failed`` with the one-line reason when status.json says the run failed — its
    heap is still measured for inspection — or when its heap cannot be measured) and the measurement
    columns of ``HeapMeasurement.to_row``.
    """
    rows = []
    for run in find_runs(items, dump_name):
        row: dict = {"sim_id": run.name, "run_id": run.name.rsplit("-", 1)[0], "replicate": None}
        st: dict = {}
        if (run / "status.json").is_file():
            try:
                st = json.loads((run / "status.json").read_text())
            except (OSError, ValueError):
                st = {}
            row.update({k: st.get(k, row.get(k)) for k in ("sim_id", "run_id", "replicate", "seed")})
            row.update({k: v for k, v in (st.get("factors") or {}).items()})
            row.update({f"{k}_coded": v for k, v in (st.get("coded") or {}).items()})
        if (run / dump_name).is_file():
            try:
                row.update(status="ok", reason="", **measure_run(run, settings, dump_name=dump_name).to_row())
            except (InputError, MeasureError) as exc:
                row.update(status="failed", reason=str(exc).splitlines()[0])
        else:
            row.update(status="failed", reason=f"no {dump_name}")
        if st.get("status", "ok") != "ok":  # the run's own verdict stands (its heap is still measured)
            row.update(status="failed", reason=st.get("reason") or "run failed")
        for k in ("solver_wall_s", "solver_cpu_s", "sim_time_s", "steps", "particles", "bodies"):
            if k in st:
                row[k] = st[k]
        rows.append(row)
        if progress:
            progress(row)
    df = pd.DataFrame(rows)
    for k in ("replicate", "seed", "n_particles", "n_bodies", "steps", "particles", "bodies"):
        if k in df.columns:
            df[k] = pd.to_numeric(df[k], errors="coerce").round().astype("Int64")
    return df
