"""A virtual camera: side photos of simulated heaps, measured through the photo path of physical heaps.

:func:`render_photo` draws a particle heap as an orthographic camera sees it (scale, noise, blur, uneven
lighting); :func:`measure_run_photo` photographs a run's settled heap that way and measures the photos with
:func:`cotton_calib.measure.photos.measure_photo`, the very function that measures photos of physical heaps,
so physical and simulated heaps are measured alike (the diagnosis measures every simulated heap this way;
``synth`` makes its "physical" photos with it, with a noisier camera).
"""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np
import pandas as pd

from ..errors import InputError, MeasureError, plain
from .heap import cull_hidden
from .particles import heap_axis
from .photos import IMAGE_SUFFIXES

#: camera for simulated heaps in the diagnosis (same scale, clean)
CLEAN_CAMERA = {"mm_per_px": 0.5, "noise": 0.0, "blur": 0.0, "lighting": 0.0}
PHOTO_OBSERVABLES = ("angle_deg", "angle_left_deg", "angle_right_deg", "height_m", "base_diameter_m",
                     "apex_angle_deg", "flank_angle_deg", "toe_angle_deg")


def measure_run_photo(run_dir: str | Path, camera: dict | None = None, azimuths: tuple[float, ...] = (0.0,),
                      seed: int = 0, keep: bool = False, dump_name: str = "final.dump") -> dict[str, float]:
    """Render the settled heap of ``run_dir`` as side photos and measure them like physical photos.

    Returns the photo observables averaged over the ``azimuths`` that could be measured (angles in degrees,
    lengths in m) and, when the run's deck.json gives its stems' masses, the heap's bulk density: the mass
    of the stems on the plate (:func:`~cotton_calib.measure.particles.heap_mass`, what a balance reads) over the volume
    the photo's profile implies (``heap_volume_m3`` of :func:`~cotton_calib.measure.photos.measure_photo`). Like a
    person framing a heap, stray stems far out on the plate are left out of the frame
    when the whole view has several blobs (the outermost 3 / 8 / 15 % of spheres by distance from the
    axis, tried in turn). Photos are kept as ``run_dir/photo_<az>.png`` when ``keep``.
    """
    from .bodies import BodyHeap
    from .dumps import read_dump
    from .particles import is_superquadric, run_heap_mass
    from .photos import measure_photo

    cam = {**CLEAN_CAMERA, **(camera or {})}
    run_dir = Path(run_dir)
    snap = read_dump(run_dir / dump_name)
    pos, rad = np.asarray(snap.positions, float), np.asarray(snap.radii, float)
    r_axis = np.hypot(pos[:, 0] - np.median(pos[:, 0]), pos[:, 1] - np.median(pos[:, 1]))
    outlines = None
    if is_superquadric(snap):  # drawn with their true outlines: the dump's radius is the bounding sphere's
        bodies = BodyHeap.from_snapshot(snap)
        outlines = bodies.points
        mass = bodies.mass()
        mass = mass if np.isfinite(mass) else None
    else:
        mass = run_heap_mass(run_dir, snap)
    vals: list[dict] = []
    errors = []
    for i, az in enumerate(azimuths):
        out = run_dir / f"photo_{int(round(az)):03d}.png"
        # like a person framing the heap: stray stems far out on the plate are left outside the crop
        for q in (1.0, 0.97, 0.92, 0.85):
            sel = r_axis <= np.quantile(r_axis, q) + 1e-12
            render_photo(pos[sel], rad[sel], out, mm_per_px=cam["mm_per_px"], azimuth=az, noise=cam["noise"],
                         blur=cam["blur"], lighting=cam["lighting"], seed=seed + 7919 * i,
                         outlines=None if outlines is None else outlines[sel])
            try:
                m = measure_photo(out, mm_per_px=cam["mm_per_px"])
                break
            except MeasureError as exc:
                m = None
                err = exc
        if m is None:
            errors.append(str(err))
            if not keep:
                out.unlink(missing_ok=True)
            continue
        row = {k: getattr(m, k) for k in PHOTO_OBSERVABLES}  # zone angles from the photo's own profile
        volume = m.heap_volume_m3  # the same volume measure-photo reports for a physical photo
        if mass is not None and volume > 0:
            row["bulk_density_kg_m3"] = mass / volume
        vals.append(row)
        if not keep:
            out.unlink(missing_ok=True)
    if not vals:
        raise MeasureError(f"{run_dir}: no photo measurable ({errors[0] if errors else 'no azimuth'})")
    df = pd.DataFrame(vals)
    return {k: float(df[k].mean()) for k in df.columns}


# ------------------------------------------------------------------------------------------ rendering
def _visible(u: np.ndarray, z: np.ndarray, depth: np.ndarray, rad: np.ndarray) -> np.ndarray:
    """Indices of the spheres that can be seen from the camera (the others are skipped when drawing).

    On a grid of cells of the largest radius in the image plane, f(c) is the nearest sphere front in
    cell c; a sphere is hidden when in every cell of its 3 × 3 neighbourhood something lies in front of
    it by more than two largest diameters — unless it is near the top of its column (it may draw the
    outline, see ``particles.cull_hidden``).
    """
    from scipy.ndimage import maximum_filter

    rmax = float(rad.max())
    front = depth - rad
    iu = np.floor((u - u.min()) / rmax).astype(np.int64)
    iz = np.floor((z - z.min()) / rmax).astype(np.int64)
    grid = np.full((iu.max() + 1, iz.max() + 1), np.inf)
    np.minimum.at(grid, (iu, iz), front)
    reach = maximum_filter(grid, size=3, mode="constant", cval=np.inf)
    near_front = front <= reach[iu, iz] + 4 * rmax
    # the outline is drawn by the spheres at the top of their column, whatever their depth
    near_top = cull_hidden(u, z + rad, rmax, max(float(np.median(rad)), 1e-9))
    return np.nonzero(near_front | near_top)[0]


def render_photo(positions: np.ndarray, radii: np.ndarray, out_path: str | Path, *, mm_per_px: float,
                 azimuth: float = 0.0, noise: float = 0.0, blur: float = 0.0, lighting: float = 0.0,
                 seed: int = 0, background: tuple[int, int, int] = (232, 230, 222),
                 heap_color: tuple[int, int, int] = (150, 116, 78), plate_color: tuple[int, int, int] | None = None,
                 plate_thickness: float = 0.006, margin: float = 0.25, color_jitter: float = 0.15,
                 supersample: int = 2, outlines: np.ndarray | None = None) -> Path:
    """Render a side photo of a particle heap as an orthographic camera would see it.

    The camera looks horizontally along the normal of the vertical plane at ``azimuth`` (degrees) through
    the heap axis; the image's x axis is u = (x − cx)·cos θ + (y − cy)·sin θ, as in ``particles.render_view``.
    Spheres are drawn far-to-near (painter's order) as shaded discs with a per-particle colour jitter
    (rough, textured edges), supersampled and area-averaged; bodies with ``outlines`` (n, k, 3: surface
    points of each, e.g. superquadrics) are drawn as their projected outlines instead, ``radii`` then only
    bounding the visibility test. Camera effects, in this order: uneven
    ``lighting`` (a multiplicative linear gradient of ± lighting across the frame, direction from ``seed``,
    times a vignette of depth lighting/2), Gaussian ``blur`` (σ in output pixels), Gaussian ``noise``
    (σ as a fraction of 255). ``plate_color`` draws the plate as a strip of ``plate_thickness`` m under
    z = 0, 1.3 × the heap's width. Colours are RGB. The file type follows ``out_path``'s suffix.
    """
    rng = np.random.default_rng(seed)
    pos = np.asarray(positions, float).reshape(-1, 3)
    rad = np.broadcast_to(np.asarray(radii, float), (len(pos),))
    if len(pos) == 0:
        raise InputError("render_photo: no particles")
    if not mm_per_px > 0:
        raise InputError(f"render_photo: mm_per_px = {plain(mm_per_px)}; allowed: number > 0")
    cx, cy = heap_axis(pos, np.asarray(rad, float))
    th = math.radians(azimuth)
    dx, dy = pos[:, 0] - cx, pos[:, 1] - cy
    u = dx * math.cos(th) + dy * math.sin(th)
    depth = -dx * math.sin(th) + dy * math.cos(th)  # camera at depth -inf
    z = pos[:, 2]
    px = mm_per_px / 1000.0 / supersample
    if outlines is not None:  # bodies drawn as their outlines: the frame from their surface points
        ol = np.asarray(outlines, float)
        if ol.shape[:1] != pos.shape[:1] or ol.ndim != 3 or ol.shape[2] != 3:
            raise InputError(f"render_photo: outlines of shape {ol.shape}; allowed: ({len(pos)}, k, 3)")
        ou = (ol[..., 0] - cx) * math.cos(th) + (ol[..., 1] - cy) * math.sin(th)
        half, zmax = max(abs(float(ou.min())), abs(float(ou.max()))), float(ol[..., 2].max())
    else:
        half = max(abs((u - rad).min()), abs((u + rad).max()))
        zmax = float((z + rad).max())
    x_lo = -half * (1 + 2 * margin)
    z_hi = zmax * (1 + 2 * margin)
    z_lo = -max(0.25 * zmax, 1.5 * plate_thickness)
    w = int(math.ceil((2 * half * (1 + 2 * margin)) / px))
    h = int(math.ceil((z_hi - z_lo) / px))
    canvas = np.empty((h, w, 3), np.uint8)
    canvas[:] = background[::-1]
    shift = 4
    f = 1 << shift
    if plate_color is not None:
        p0 = (int((-1.3 * half - x_lo) / px), int((z_hi - 0.0) / px))
        p1 = (int((1.3 * half - x_lo) / px), int((z_hi + plate_thickness) / px))
        cv2.rectangle(canvas, p0, p1, tuple(int(c) for c in plate_color[::-1]), -1)
    vis = _visible(u, z, depth, np.asarray(rad, float))
    order = vis[np.argsort(-depth[vis])]  # far first
    base = np.array(heap_color[::-1], float)
    jit = 1.0 + color_jitter * rng.uniform(-1, 1, len(pos))
    shade = np.clip(base[None, :] * jit[order, None] * 0.8, 0, 255).astype(int).tolist()
    light = np.clip(base[None, :] * jit[order, None] * 1.05, 0, 255).astype(int).tolist()
    if outlines is not None:
        # each body's outline: the convex hull of its projected surface points (a superquadric is convex),
        # shaded like a disc, with a highlight of 0.55 its size towards the upper left
        hc = ((ou - x_lo) / px * f).round().astype(np.int64)
        hr = ((z_hi - ol[..., 2]) / px * f).round().astype(np.int64)
        for i, c, hi in zip(order.tolist(), shade, light):
            pts = np.column_stack([hc[i], hr[i]])
            hull = cv2.convexHull(pts.astype(np.int32))
            cv2.fillConvexPoly(canvas, hull, c, cv2.LINE_8, shift)
            mid = hull.reshape(-1, 2).mean(axis=0)
            o = 0.25 * 0.5 * float(np.ptp(hull.reshape(-1, 2), axis=0).min())
            small = (mid + 0.55 * (hull.reshape(-1, 2) - mid) - o).round().astype(np.int32)
            cv2.fillConvexPoly(canvas, small, hi, cv2.LINE_8, shift)
    else:
        ccol = ((u - x_lo) / px * f).round().astype(np.int64)
        crow = ((z_hi - z) / px * f).round().astype(np.int64)
        crad = (rad / px * f).round().astype(np.int64)
        off = (crad[order] * 0.25).astype(np.int64)
        for cc, rr, ra, o, c, hi in zip(ccol[order].tolist(), crow[order].tolist(), crad[order].tolist(),
                                        off.tolist(), shade, light):
            cv2.circle(canvas, (cc, rr), ra, c, -1, cv2.LINE_8, shift)
            cv2.circle(canvas, (cc - o, rr - o), int(ra * 0.55), hi, -1, cv2.LINE_8, shift)
    if supersample > 1:
        canvas = cv2.resize(canvas, (w // supersample, h // supersample), interpolation=cv2.INTER_AREA)
    out = canvas.astype(np.float32)
    hh, ww = out.shape[:2]
    if lighting:
        ang = rng.uniform(0, 2 * math.pi)
        xn = (2 * np.arange(ww, dtype=np.float32) / ww - 1)[None, :]
        yn = (2 * np.arange(hh, dtype=np.float32) / hh - 1)[:, None]
        field = (1 + lighting * (math.cos(ang) * xn + math.sin(ang) * yn) / 2) \
            * (1 - 0.5 * lighting * (xn**2 + yn**2) / 2)
        out *= field[..., None].astype(np.float32)
    if blur:
        out = cv2.GaussianBlur(out, (0, 0), blur)
    if noise:
        out += rng.normal(0, noise * 255, out.shape).astype(np.float32)
    out_path = Path(out_path)
    if not cv2.imwrite(str(out_path), np.clip(out, 0, 255).astype(np.uint8)):
        raise InputError(f"{out_path}: could not write the image (allowed suffixes: {', '.join(IMAGE_SUFFIXES)})")
    return out_path
