"""From particles (or a binary side image) to a heap: boundary profile, flank line fits, repose angle.

The paper measures a heap from a side picture: the two-sided boundary is extracted, each side is fitted with
a line, and the angles are averaged. This module does exactly that, and ``photos.py`` feeds photos of
physical heaps through the *same* two functions, so sim-vs-test differences are never measuring artefacts::

    HeapImage (binary side image + its metric frame)
        └─ extract_profile()  →  HeapProfile (OpenCV outer contour + top boundary h(x), x from the axis)
              └─ fit_flanks()  →  FlankFit (per side: orthogonal line fit, angle, r², base intercept; height)

For a simulation (``measure_particles`` / ``measure_run``) the side images are rendered from the spheres
that rest on the plate (through contacts; stems left in the funnel are no part of the heap), at
``azimuths`` directions over 180°: the projected silhouette a camera would see (cleaned and smoothed by
the very rules photos are, ``view_kernel`` / ``view_smooth``), and a vertical slab of ``slab_thickness``
through the heap axis (each sphere drawn as the largest disc the slab cuts from it). ``measurement.view``
(default silhouette, so simulated and photographed heaps are measured alike) gives the headline angle:
the mean over both sides of all azimuths; the other view is reported beside it.

Robustness: the heap axis is the volume-weighted centre of mass of the particles near the median position
(strays do not drag it); the kept blob is the largest connected component (particles that rolled away are
separate blobs and are dropped); the flank of each side runs along the contour outward from the apex until
it first falls below the toe level (at least 3 sphere radii above the plate for dumps), and only ``toe_fraction`` … ``1 - apex_fraction`` of the height is fitted
(the rounded apex and the toe/strays never enter the fit). The base diameter is the distance between the
two fitted lines' intercepts with the plate, not the extent of the outermost particle.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Iterable, Sequence

import cv2
import numpy as np
import pandas as pd
from scipy.integrate import trapezoid
from scipy.ndimage import median_filter

from .errors import InputError, MeasureError

SCHEMA_VERSION = 1


# ------------------------------------------------------------------------------------------------- types
@dataclass(frozen=True)
class HeapImage:
    """A binary side image of a heap and its metric frame.

    ``mask`` is a 2-D bool/uint8 array, row 0 at the top. Pixel ``(i, j)`` covers
    x ∈ [x0 + j·p, x0 + (j+1)·p] and z ∈ [z_top − (i+1)·p, z_top − i·p] with p = ``pixel_size`` (m);
    z is height above the plate, x is horizontal position relative to the heap axis (if the axis is
    known, else any origin).
    """

    mask: np.ndarray
    pixel_size: float
    x0: float
    z_top: float
    source: str = "slab"  # slab | silhouette | photo
    azimuth_deg: float = 0.0
    axis_known: bool = True


@dataclass(frozen=True)
class HeapProfile:
    """Top boundary of a heap seen from the side: height ``h_m`` above the plate at positions ``x_m``.

    ``x_m`` is sorted and measured from the heap axis when ``axis_known``; the left side is x < 0.
    ``image`` and ``cols``/``rows`` (pixel coordinates of each boundary point) are kept for annotation;
    ``contour_x``/``contour_h`` is the ordered outer contour the flank lines are fitted to (when absent,
    e.g. a profile built from arrays, the top boundary is used).
    """

    x_m: np.ndarray
    h_m: np.ndarray
    pixel_size: float
    source: str = "slab"
    azimuth_deg: float = 0.0
    axis_known: bool = True
    image: HeapImage | None = field(default=None, repr=False, compare=False)
    cols: np.ndarray | None = field(default=None, repr=False, compare=False)
    rows: np.ndarray | None = field(default=None, repr=False, compare=False)
    contour_x: np.ndarray | None = field(default=None, repr=False, compare=False)  # ordered outer contour (m)
    contour_h: np.ndarray | None = field(default=None, repr=False, compare=False)


@dataclass(frozen=True)
class SideFit:
    """Line h = intercept + slope · r fitted to one flank (r = distance from the heap axis, m)."""

    side: str  # left | right
    angle_deg: float
    slope: float
    intercept: float
    r2: float
    n_points: int
    r_fit: tuple[float, float]  # r range of the fitted points
    base_r_m: float  # r where the line meets the plate (h = 0)
    r_m: np.ndarray = field(repr=False, compare=False, default=None)  # whole side profile (for output)
    h_m: np.ndarray = field(repr=False, compare=False, default=None)
    fit_mask: np.ndarray = field(repr=False, compare=False, default=None)  # r_m/h_m points in the fit band
    fit_r: np.ndarray = field(repr=False, compare=False, default=None)  # contour points used in the fit
    fit_h: np.ndarray = field(repr=False, compare=False, default=None)
    toe_r_m: float = math.nan  # r where the side's (smoothed) profile first drops below the toe level


@dataclass(frozen=True)
class FlankFit:
    """Both flank fits of one side view, the apex height and the split position."""

    left: SideFit
    right: SideFit
    height_m: float
    apex_x_m: float
    profile: HeapProfile = field(repr=False, compare=False)
    apex_fraction: float = 0.15
    toe_fraction: float = 0.15

    @property
    def angle_deg(self) -> float:
        return 0.5 * (self.left.angle_deg + self.right.angle_deg)

    @property
    def base_diameter_m(self) -> float:
        return self.left.base_r_m + self.right.base_r_m


@dataclass(frozen=True)
class HeapMeasurement:
    """What ``measure`` reports for one heap (angles in degrees, lengths in metres).

    The headline columns come from ``view`` (silhouette by default: the projected side view a camera
    sees, measured exactly like a photo; or slab: thin vertical sections through the axis): angle_deg is
    the mean over both sides of all azimuths, angle_azimuth_sd_deg the standard deviation of those
    2 × azimuths side angles (each side is one direction around the heap), fit_r2 the mean r² of the
    side fits, height_m and base_diameter_m medians over azimuths (the base from the fitted lines'
    intercepts with the plate). angle_silhouette_deg and angle_slab_deg give both views' means;
    resting_fraction is the share of spheres resting on the plate (the rest is left out).
    """

    angle_deg: float
    angle_left_deg: float
    angle_right_deg: float
    angle_azimuth_sd_deg: float
    height_m: float
    base_diameter_m: float
    fit_r2: float
    n_particles: int
    n_bodies: int = 0
    angle_silhouette_deg: float = math.nan
    angle_slab_deg: float = math.nan
    resting_fraction: float = 1.0
    view: str = "silhouette"
    axis_x_m: float = 0.0
    axis_y_m: float = 0.0
    n_azimuths: int = 0
    pixel_size_m: float = math.nan  # of the rendered views (pixel_size, refined for small heaps)
    per_azimuth: tuple = field(default=(), compare=False)  # dicts: view, azimuth_deg, left_deg, right_deg, r2
    source: str = "dump"
    heap_volume_m3: float = math.nan  # median over the headline views of heap_volume
    bulk_density_kg_m3: float = math.nan  # heap_mass / heap_volume_m3 when the run's deck.json gives the masses

    def to_row(self) -> dict:
        """Flat dict of the scalar results (the measurement columns of results.csv)."""
        keys = ("angle_deg", "angle_left_deg", "angle_right_deg", "angle_azimuth_sd_deg", "height_m",
                "base_diameter_m", "fit_r2", "n_particles", "n_bodies", "angle_silhouette_deg",
                "angle_slab_deg", "resting_fraction", "bulk_density_kg_m3")
        return {k: getattr(self, k) for k in keys}

    def to_json(self) -> dict:
        d = asdict(self)
        d["per_azimuth"] = [{k: (float(v) if k != "view" else v) for k, v in t.items()} for t in self.per_azimuth]
        return {"schema_version": SCHEMA_VERSION, **d}


# ------------------------------------------------------------------------------------- image → profile
def largest_blob(mask: np.ndarray, close_px: int = 0, open_px: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Clean a binary mask and keep its largest 8-connected component.

    ``close_px`` fills gaps/pits narrower than that many pixels (morphological closing with an ellipse),
    ``open_px`` removes specks smaller than that (opening). Returns (blob mask uint8 0/1, areas of all
    components sorted descending) so callers can reject images with several blobs of similar size.
    """
    m = (np.asarray(mask) > 0).astype(np.uint8)
    if open_px and open_px > 1:
        k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (open_px, open_px))
        m = cv2.morphologyEx(m, cv2.MORPH_OPEN, k)
    if close_px and close_px > 1:
        k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (close_px, close_px))
        pad = close_px
        mp = cv2.copyMakeBorder(m, pad, pad, pad, pad, cv2.BORDER_CONSTANT, value=0)
        m = cv2.morphologyEx(mp, cv2.MORPH_CLOSE, k)[pad:-pad, pad:-pad]
    n, labels, stats, _ = cv2.connectedComponentsWithStats(m, connectivity=8)
    if n <= 1:
        return np.zeros_like(m), np.zeros(0, dtype=int)
    areas = stats[1:, cv2.CC_STAT_AREA]
    keep = 1 + int(np.argmax(areas))
    return (labels == keep).astype(np.uint8), np.sort(areas)[::-1]


MAX_FLANK_DEG = 85.0  # a fitted flank steeper than this (or not falling outward) is no heap's
MIN_HEAP_PX = 200  # rendered views are at least this many pixels tall (pixel_size is refined if needed)
VIEW_KERNEL = 0.006  # clean-up kernel of a side view (silhouette or photo), as a fraction of the heap's width
VIEW_SMOOTH = 0.01  # running-median window of a side view's boundary, as a fraction of the heap's width


def view_kernel(mask: np.ndarray) -> int:
    """Clean-up kernel (px, odd, >= 3) of a side view: ``VIEW_KERNEL`` × the width of its largest blob.

    Photos and rendered silhouettes are cleaned with this same rule, so the kernel scales with the heap and
    not with the framing or the resolution.
    """
    m = (np.asarray(mask) > 0).astype(np.uint8)
    n, _, stats, _ = cv2.connectedComponentsWithStats(m, connectivity=8)
    if n <= 1:
        return 3
    w = int(stats[1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA])), cv2.CC_STAT_WIDTH])
    return max(3, _odd(VIEW_KERNEL * w))


def view_smooth(profile: "HeapProfile") -> float:
    """Boundary smoothing window (m) of a side view: ``VIEW_SMOOTH`` × the profile's width."""
    return VIEW_SMOOTH * float(np.ptp(profile.x_m))


def outer_contour(blob: np.ndarray) -> np.ndarray:
    """Ordered (col, row) pixels of the outer contour of the largest blob (OpenCV ``findContours``)."""
    contours, _ = cv2.findContours(blob.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    if not contours:
        return np.zeros((0, 2), int)
    return max(contours, key=len).reshape(-1, 2).astype(np.int64)


def top_boundary(contour: np.ndarray, width: int) -> tuple[np.ndarray, np.ndarray]:
    """Columns and topmost contour rows per column: the boundary profile h(x)."""
    if len(contour) == 0:
        return np.zeros(0, int), np.zeros(0, int)
    cols, rows = contour[:, 0], contour[:, 1]
    top = np.full(width, np.iinfo(np.int32).max, dtype=np.int64)
    np.minimum.at(top, cols, rows)
    have = top < np.iinfo(np.int32).max
    return np.nonzero(have)[0], top[have]


def extract_profile(img: HeapImage, *, close_px: int = 0, open_px: int = 0, fill_below: bool = False) -> HeapProfile:
    """Binary side image → boundary of its largest blob (the shared path for all sources).

    The profile holds the top boundary h(x) (topmost contour pixel per column, at the pixel's top edge)
    and the ordered outer contour, which ``fit_flanks`` fits. ``fill_below`` first fills every column
    under its topmost pixel (rendered views: the top boundary is unchanged, hidden particles may have been
    culled and gaps between particles never split the heap), so the contour and the stored image show
    the heap as a camera would.
    """
    m = np.asarray(img.mask) > 0
    if fill_below:
        has = m.any(axis=0)
        top = np.where(has, np.argmax(m, axis=0), m.shape[0])
        m = np.arange(m.shape[0])[:, None] >= top[None, :]
    blob, _areas = largest_blob(m, close_px=close_px, open_px=open_px)
    contour = outer_contour(blob)
    if len(contour):  # interior voids are no boundary: fill them (for the stored image)
        cv2.drawContours(blob, [contour.reshape(-1, 1, 2).astype(np.int32)], -1, 1, thickness=cv2.FILLED)
    cols, rows = top_boundary(contour, blob.shape[1])
    if len(cols) < 5:
        raise MeasureError(f"{img.source} view at azimuth {img.azimuth_deg:g} deg: no heap found in the image")
    p = img.pixel_size
    x = img.x0 + (cols + 0.5) * p
    h = img.z_top - rows * p  # top edge of the topmost pixel: the unbiased boundary estimate
    image = HeapImage(blob, p, img.x0, img.z_top, img.source, img.azimuth_deg, img.axis_known)
    cx = img.x0 + (contour[:, 0] + 0.5) * p
    ch = img.z_top - (contour[:, 1] + 0.5) * p
    return HeapProfile(x, h, p, img.source, img.azimuth_deg, img.axis_known, image, cols, rows, cx, ch)


# ------------------------------------------------------------------------------------ profile → fits
def _odd(n: float) -> int:
    n = max(1, int(round(n)))
    return n if n % 2 else n + 1


def _line_fit(r: np.ndarray, h: np.ndarray) -> tuple[float, float, float, np.ndarray]:
    """Orthogonal (total least squares) line h = a + b r, with 3.5·MAD rejection of outliers.

    Orthogonal regression treats both coordinates of a boundary pixel alike, so a steep flank is not
    flattened by the scatter in r. Returns slope b, intercept a, r² (of the vertical residuals), used mask.
    """
    used = np.ones(len(r), bool)
    for _ in range(4):
        rm, hm = r[used].mean(), h[used].mean()
        cov = np.cov(np.vstack([r[used] - rm, h[used] - hm]))
        evals, evecs = np.linalg.eigh(cov)
        dr, dh = evecs[:, int(np.argmax(evals))]
        res = (h - hm) * dr - (r - rm) * dh
        mad = 1.4826 * np.median(np.abs(res[used] - np.median(res[used])))
        new = np.abs(res - np.median(res[used])) <= max(3.5 * mad, 1e-12)
        if new.sum() < max(5, 0.5 * len(r)) or np.array_equal(new, used):
            break
        used = new
    rm, hm = r[used].mean(), h[used].mean()
    evals, evecs = np.linalg.eigh(np.cov(np.vstack([r[used] - rm, h[used] - hm])))
    dr, dh = evecs[:, int(np.argmax(evals))]
    dr = dr if abs(dr) > 1e-9 else math.copysign(1e-9, dr or 1.0)  # a vertical "flank": slope ±1e9
    b = dh / dr
    a = hm - b * rm
    ss_tot = float(np.sum((h[used] - hm) ** 2))
    r2 = 1.0 - float(np.sum((h[used] - (a + b * r[used])) ** 2)) / ss_tot if ss_tot > 0 else 0.0
    return float(b), float(a), r2, used


def _chains(cx: np.ndarray, chs: np.ndarray, closed: bool, i_apex: int, lo: float) -> list[np.ndarray]:
    """Index chains walking both ways from the apex along the boundary until it first falls below ``lo``."""
    n = len(cx)
    out = []
    for step in (1, -1):
        if closed:
            order = (i_apex + step * np.arange(n)) % n
        else:
            order = np.arange(i_apex, n) if step > 0 else np.arange(i_apex, -1, -1)
        below = np.nonzero(chs[order] < lo)[0]
        out.append(order[: below[0]] if len(below) else order)
    return out


def fit_flanks(profile: HeapProfile, apex_fraction: float = 0.15, toe_fraction: float = 0.15,
               smooth_m: float | None = None, min_toe_m: float = 0.0) -> FlankFit:
    """Fit a line to each flank of a side profile.

    The apex height H is the maximum of the top boundary after a running median over ``smooth_m``
    (default 3 pixels; about one particle diameter for particle heaps), so a single perched particle does
    not set it. The cap is the part within ``apex_fraction`` · H of the top; the apex is its centre.
    Walking both ways along the outer contour from the apex, each flank ends where the (equally smoothed)
    contour first drops below the toe level ``toe_fraction`` · H — at least ``min_toe_m``: for particle heaps
    3 radii, so a one-particle carpet of spheres that bounced away (boundary at ≈ 2 r) never counts as
    flank. The contour points between the toe level and (1 − apex_fraction) · H are fitted by orthogonal
    regression (contour pixels sample a steep flank as densely as a gentle one). Angles are atan(−slope) of
    h against r, the distance from the heap axis (x = 0 when the axis is known, else the apex).
    """
    x, h = np.asarray(profile.x_m, float), np.asarray(profile.h_m, float)
    p = profile.pixel_size
    w = _odd((smooth_m if smooth_m else 3 * p) / p)
    hs = median_filter(h, size=min(w, _odd(len(h) // 3 or 1)), mode="nearest") if w > 1 else h
    height = float(hs.max())
    where = f"{profile.source} view at azimuth {profile.azimuth_deg:g} deg"
    if not height > 0:
        raise MeasureError(f"{where}: heap has no height")
    lo, hi = max(toe_fraction * height, min_toe_m), (1.0 - apex_fraction) * height
    if lo >= hi:
        raise MeasureError(f"{where}: heap of height {height:.4g} m is too low: the toe level {lo:.4g} m is "
                           f"above the apex level {hi:.4g} m")
    cap = hs >= hi
    apex_x = float(np.mean(x[cap]))
    axis = 0.0 if profile.axis_known else apex_x

    closed = profile.contour_x is not None and len(profile.contour_x) > 0
    cx = np.asarray(profile.contour_x if closed else x, float)
    ch = np.asarray(profile.contour_h if closed else h, float)
    chs = median_filter(ch, size=min(w, _odd(len(ch) // 3 or 1)), mode="wrap" if closed else "nearest") \
        if w > 1 else ch
    top = np.nonzero(chs >= hi)[0]
    if len(top) == 0:
        top = np.arange(len(ch))
    i_apex = int(top[np.argmin(np.abs(cx[top] - apex_x) - 1e-9 * ch[top])])
    chains = {}
    for chain in _chains(cx, chs, closed, i_apex, lo):
        sel = chain[(ch[chain] >= lo) & (ch[chain] <= hi)]
        if len(sel) == 0:
            continue
        side = "left" if np.median(cx[sel]) < apex_x else "right"
        if side not in chains or len(sel) > len(chains[side]):
            chains[side] = sel
    fits = {}
    for side, sign in (("left", -1), ("right", 1)):
        sel = chains.get(side, np.zeros(0, int))
        if len(sel) < 5:
            raise MeasureError(f"{where}: {side} flank has {len(sel)} boundary points between the toe and apex "
                               f"levels; need >= 5")
        r_sel = sign * (cx[sel] - axis)
        slope, intercept, r2, used = _line_fit(r_sel, ch[sel])
        angle = math.degrees(math.atan(-slope))
        if not 0.0 < angle < MAX_FLANK_DEG:
            raise MeasureError(f"{where}: {side} flank angle {angle:.1f} deg is not a heap's; allowed: "
                               f"0-{MAX_FLANK_DEG:g} deg (is the image a side view of one heap?)")
        base_r = -intercept / slope if slope != 0 else math.inf
        # the side's top-boundary profile (for profile.csv) and which of its points lie in the fit band
        idx = np.nonzero(x < apex_x)[0][::-1] if sign < 0 else np.nonzero(x >= apex_x)[0]
        r_side = sign * (x[idx] - axis)
        below = np.nonzero(hs[idx] < lo)[0]
        in_band = (h[idx] >= lo) & (h[idx] <= hi)
        if len(below):
            in_band[below[0]:] = False
        toe_r = float(r_side[below[0]] if len(below) else r_side[-1]) if len(idx) else math.nan
        fits[side] = SideFit(side, angle, slope, intercept, r2, int(used.sum()),
                             (float(r_sel[used].min()), float(r_sel[used].max())), float(base_r),
                             r_side, h[idx], in_band, r_sel[used], ch[sel][used], toe_r)
    return FlankFit(fits["left"], fits["right"], height, apex_x, profile, apex_fraction, toe_fraction)


def heap_volume(fit: FlankFit) -> float:
    """Heap volume (m³) a side view implies: each side's top boundary h(r), out to its toe (``toe_r_m``), turned
    about the axis through the apex (2π ∫ r h dr), the mean of the two sides. A photo shows the silhouette,
    the highest point along each line of sight, so a heap that is not round comes out larger than it is;
    physical and simulated heaps go through the same views, so the bias is shared. Cutting at the toe leaves
    out the thin skirt of stems that rolled away (≈ 6 % of a cone's volume)."""
    vols = []
    for s in (fit.left, fit.right):
        r, h = np.asarray(s.r_m, float), np.clip(np.asarray(s.h_m, float), 0.0, None)
        keep = r <= s.toe_r_m if math.isfinite(s.toe_r_m) else np.ones(len(r), bool)
        r, h = r[keep], h[keep]
        o = np.argsort(r)
        vols.append(2.0 * math.pi * float(trapezoid(r[o] * h[o], r[o])) if len(r) > 1 else 0.0)
    return float(np.mean(vols))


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


def _cull_hidden(u: np.ndarray, top: np.ndarray, rmax: float, bin_w: float) -> np.ndarray:
    """Keep particles whose top lies within 4 rmax of the highest top in their column bin.

    Deeper particles cannot reach the top boundary at the slopes of a heap (< ~70°); dropping them keeps
    rendering a 50 000-sphere silhouette cheap. The kept surface layer stays one connected blob.
    """
    b = np.floor((u - u.min()) / bin_w).astype(np.int64)
    colmax = np.full(b.max() + 1, -np.inf)
    np.maximum.at(colmax, b, top)
    # a neighbour column may be higher on a steep flank: compare with the max over adjacent bins
    cm = np.maximum(colmax, np.maximum(np.r_[colmax[1:], -np.inf], np.r_[-np.inf, colmax[:-1]]))
    return top >= cm[b] - 4.0 * rmax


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
        keep = _cull_hidden(u, z + re, float(re.max()), max(float(np.median(re)), pixel_size))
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


def resting_on_plate(positions: np.ndarray, radii: np.ndarray, tol_fraction: float = 0.25) -> np.ndarray:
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


def heap_mass(positions: np.ndarray, radii: np.ndarray, bodies: np.ndarray | None,
              mass_per_class: Sequence[float], spheres_per_class: Sequence[int],
              fractions: Sequence[float] | None = None) -> float:
    """Mass (kg) of the stems resting on the plate — what a balance under the plate would read.

    A body rests on the plate when one of its spheres does (:func:`resting_on_plate`) and none lies wholly
    below the plate's plane (a stem falling past the edge). A body's class is known by its sphere count;
    classes sharing a count get their mean mass (weighted by ``fractions``).
    """
    masses = np.asarray(mass_per_class, float)
    counts = np.asarray(spheres_per_class, int)
    if len(masses) == 0 or len(masses) != len(counts):
        raise MeasureError(f"heap mass needs one mass per size class; got {len(masses)} masses for "
                           f"{len(counts)} classes")
    w = np.ones(len(masses)) if fractions is None else np.asarray(fractions, float)
    rest = resting_on_plate(positions, radii)
    below = positions[:, 2] + radii < -0.25 * float(radii.min())
    if bodies is None:  # single spheres: each is a body of the only (or mean) class
        bodies = np.arange(len(radii))
    ids, inv, n_sph = np.unique(bodies, return_inverse=True, return_counts=True)
    on = np.zeros(len(ids), bool)
    np.logical_or.at(on, inv, rest)
    off = np.zeros(len(ids), bool)
    np.logical_or.at(off, inv, below)
    total = 0.0
    for n in np.unique(n_sph[on & ~off]):
        same = counts == n
        m = float(np.average(masses[same], weights=w[same])) if same.any() else float(np.average(masses, weights=w))
        total += m * int(np.sum(on & ~off & (n_sph == n)))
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
                     info.get("spheres_per_class", ()), info.get("fraction_per_class") or None)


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


def measure_particles(positions: np.ndarray, radii: np.ndarray, settings, *, bodies: np.ndarray | None = None,
                      min_resting: float = 0.5) -> tuple[HeapMeasurement, list[FlankFit], list[FlankFit]]:
    """Measure a particle heap on the plate z = 0 (positions (n, 3) m, radii (n,) m).

    Views are rendered at ``settings.pixel_size``, refined to make the heap at least ``MIN_HEAP_PX`` pixels
    tall. Only spheres resting on the plate through contacts are the heap (``resting_on_plate``); fewer than
    ``min_resting`` of them is a ``MeasureError`` (stems still in the funnel). Both views are rendered at
    every azimuth; ``settings.view`` (default silhouette, what a camera sees) gives angle_deg and the other
    headline columns, the other view is reported as angle_slab_deg / angle_silhouette_deg.
    A view that cannot be measured (e.g. no flank) is skipped (None in the returned lists); fewer than
    half of the headline views measured is a ``MeasureError``.
    Returns the measurement and the slab and silhouette fits per azimuth (for profiles and the annotated
    image).
    """
    n_az, slab, px, apex_f, toe_f = _settings(settings)
    view = getattr(settings, "view", "silhouette")
    pos = np.asarray(positions, float).reshape(-1, 3)
    rad = np.broadcast_to(np.asarray(radii, float), (len(pos),)).copy()
    if len(pos) < 10:
        raise MeasureError(f"heap has {len(pos)} spheres; need >= 10")
    rest = resting_on_plate(pos, rad)
    frac = float(rest.mean())
    if frac < min_resting:
        zmed = float(np.median(pos[:, 2]))
        raise MeasureError(f"no heap on the plate: only {100 * frac:.0f} % of the spheres rest on it through "
                           f"contacts (median height {zmed:.3g} m; stems still in the funnel?); allowed: "
                           f">= {100 * min_resting:.0f} %")
    pos, rad = pos[rest], rad[rest]
    # resolution: pixel_size, refined so the heap is at least MIN_HEAP_PX tall (a coarse image of a small
    # heap flips which boundary points fall in the fit band)
    rmed = float(np.median(rad))
    top = float(np.max(pos[:, 2] + rad))
    if top < 8 * rmed:
        raise MeasureError(f"no heap on the plate: its top is {top:.3g} m high, less than 4 sphere diameters "
                           f"({8 * rmed:.3g} m)")
    px = min(px, max(top / MIN_HEAP_PX, rmed / 8))  # but never finer than 1/8 of a sphere radius
    axis = heap_axis(pos, rad)
    close = _odd(2 * rmed / px)  # slabs: fill the gaps between neighbouring particles' discs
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
        img = render_view(pos, rad, axis, az, px, slab_thickness=slab, cull=False)
        return fit_flanks(extract_profile(img, close_px=close), apex_f, toe_f, smooth, 3 * rmed)

    def silhouette_fit(az):
        # a projection, solid under its top boundary, cleaned and smoothed by the photo rules
        img = render_view(pos, rad, axis, az, px)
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
    nb = int(len(np.unique(bodies[rest]))) if bodies is not None and len(bodies) == len(rest) else int(len(pos))
    per = tuple({"view": f.profile.source, "azimuth_deg": az, "left_deg": f.left.angle_deg,
                 "right_deg": f.right.angle_deg, "r2": 0.5 * (f.left.r2 + f.right.r2), "height_m": f.height_m}
                for fits in (sils, slabs) for az, f in zip(azimuths, fits) if f is not None)
    m = HeapMeasurement(
        **_summary(chosen),
        n_particles=int(len(pos)),
        n_bodies=nb,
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


def profile_table(fits: Iterable[FlankFit]) -> pd.DataFrame:
    """Boundary profiles h(r) per side as a table: side, r_m, h_m, azimuth_deg, view, in_fit."""
    parts = []
    for f in fits:
        for s in (f.left, f.right):
            parts.append(pd.DataFrame({"side": s.side, "r_m": s.r_m, "h_m": s.h_m,
                                       "azimuth_deg": f.profile.azimuth_deg, "view": f.profile.source,
                                       "in_fit": s.fit_mask}))
    if not parts:
        return pd.DataFrame(columns=["side", "r_m", "h_m", "azimuth_deg", "view", "in_fit"])
    return pd.concat(parts, ignore_index=True)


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
        m, slabs, sils = measure_particles(snap.positions, snap.radii, settings, bodies=snap.bodies)
    except MeasureError as exc:
        raise MeasureError(f"{run_dir / dump_name}: {exc}") from None
    mass = run_heap_mass(run_dir, snap)
    if mass is not None and m.heap_volume_m3 > 0:
        m = replace(m, bulk_density_kg_m3=mass / m.heap_volume_m3)
    if write:
        (run_dir / "heap.json").write_text(json.dumps(m.to_json(), indent=1, allow_nan=True))
        tab = profile_table([f for f in slabs + sils if f is not None])
        tab.to_csv(run_dir / "profile.csv", index=False, float_format="%.6g")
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
        for k in ("solver_wall_s", "sim_time_s", "steps", "particles", "bodies"):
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


# ------------------------------------------------------------------------------------------ replicates
def aggregate(rows: pd.DataFrame | Sequence[dict], by: str | Sequence[str] = "run_id",
              value: str = "angle_deg") -> pd.DataFrame:
    """Replicates → one row per group: ``<value>_mean``, ``<value>_sd`` (ddof=1; NaN for n = 1) and ``n``.

    Other numeric measurement columns (``*_deg``, ``*_m``, ``fit_r2``) get their mean too. Rows whose
    ``value`` is missing (failed runs) are left out of the statistics.
    """
    df = pd.DataFrame(rows)
    by = [by] if isinstance(by, str) else list(by)
    if df.empty:
        return pd.DataFrame(columns=[*by, f"{value}_mean", f"{value}_sd", "n"])
    df = df[pd.to_numeric(df[value], errors="coerce").notna()].copy()
    df[value] = df[value].astype(float)
    g = df.groupby(by, sort=False)
    out = g[value].agg(["mean", "std", "count"]).rename(
        columns={"mean": f"{value}_mean", "std": f"{value}_sd", "count": "n"})
    others = [c for c in df.columns if c not in by and c != value and pd.api.types.is_numeric_dtype(df[c])
              and (c.endswith("_deg") or c.endswith("_m") or c == "fit_r2")]
    if others:
        out = out.join(g[others].mean().add_suffix("_mean"))
    return out.reset_index()


# -------------------------------------------------------------------------------------- annotated image
def draw_annotated(fit: FlankFit, out_path: str | Path, *, background: np.ndarray | None = None,
                   title: str = "", summary: str = "") -> Path:
    """Write a PNG like the paper's Fig. 1c: the side image, the extracted boundary, both fitted lines and
    their angles. ``background`` (BGR, same size as the profile's image) replaces the grey mask (photos)."""
    prof = fit.profile
    img = prof.image
    if background is not None:
        canvas = background.copy()
        if canvas.ndim == 2:
            canvas = cv2.cvtColor(canvas, cv2.COLOR_GRAY2BGR)
    else:
        canvas = np.full(img.mask.shape + (3,), 255, np.uint8)
        canvas[img.mask > 0] = (200, 200, 200)
    hgt, wid = canvas.shape[:2]
    scale = max(1, int(math.ceil(900 / max(wid, 1))))
    if scale > 1:
        interp = cv2.INTER_NEAREST if background is None else cv2.INTER_LINEAR
        canvas = cv2.resize(canvas, (wid * scale, hgt * scale), interpolation=interp)
    fs = float(np.clip((wid * scale + 20) / 1500.0, 0.6, 2.0))  # text scale follows the image width
    pad_top = int(75 * fs)
    canvas = cv2.copyMakeBorder(canvas, pad_top, 10, 10, 10, cv2.BORDER_CONSTANT, value=(255, 255, 255))
    p = img.pixel_size
    axis = 0.0 if prof.axis_known else fit.apex_x_m

    def to_px(x, z):
        j = ((np.asarray(x) - img.x0) / p) * scale + 10
        i = ((img.z_top - np.asarray(z)) / p) * scale + pad_top
        return np.stack([j, i], axis=-1).round().astype(np.int32)

    lw = max(1, int(round(max(hgt, wid) * scale / 500)))
    # plate
    pl = to_px([img.x0, img.x0 + wid * p], [0.0, 0.0])
    cv2.line(canvas, tuple(pl[0]), tuple(pl[1]), (90, 90, 90), lw)
    # boundary
    bpts = to_px(prof.x_m, prof.h_m)
    cv2.polylines(canvas, [bpts.reshape(-1, 1, 2)], False, (0, 0, 0), lw)
    colors = {"left": (0, 0, 230), "right": (230, 60, 0)}
    sign = {"left": -1, "right": 1}
    for s in (fit.left, fit.right):
        fx = axis + sign[s.side] * s.fit_r
        fz = s.fit_h
        for q in to_px(fx, fz):
            cv2.circle(canvas, tuple(q), max(1, lw // 2 + 1), colors[s.side], -1)
        r_a = (fit.height_m - s.intercept) / s.slope if s.slope != 0 else 0.0
        r_b = s.base_r_m if math.isfinite(s.base_r_m) else s.r_fit[1]
        ends = to_px([axis + sign[s.side] * r_a, axis + sign[s.side] * r_b], [fit.height_m, 0.0])
        cv2.line(canvas, tuple(ends[0]), tuple(ends[1]), colors[s.side], lw + 1, cv2.LINE_AA)
    txt = (f"left {fit.left.angle_deg:.1f} deg (r2 {fit.left.r2:.2f})   right {fit.right.angle_deg:.1f} deg "
           f"(r2 {fit.right.r2:.2f})   mean {fit.angle_deg:.1f} deg   H {fit.height_m * 1000:.0f} mm")
    cv2.putText(canvas, title or f"{prof.source} az {prof.azimuth_deg:g}", (10, int(28 * fs)), cv2.FONT_HERSHEY_SIMPLEX,
                fs * 0.8, (0, 0, 0), max(1, int(fs + 0.5)), cv2.LINE_AA)
    cv2.putText(canvas, txt + ("   " + summary if summary else ""), (10, int(62 * fs)), cv2.FONT_HERSHEY_SIMPLEX,
                fs * 0.6, (0, 0, 0), max(1, int(fs * 0.8 + 0.5)), cv2.LINE_AA)
    out_path = Path(out_path)
    if not cv2.imwrite(str(out_path), canvas):
        raise MeasureError(f"{out_path}: could not write the annotated image")
    return out_path
