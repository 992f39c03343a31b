"""From a binary side image to a heap: boundary profile, flank line fits, repose angle, volume.

The paper measures a heap from a side picture: the two-sided boundary is extracted, each side is fitted with
a line, and the angles are averaged. This module does exactly that, and both sources of side images feed
the *same* functions, so sim-vs-test differences are never measuring artefacts: ``particles.py`` renders
them from a LIGGGHTS dump, ``photos.py`` segments them from photos of physical heaps::

    HeapImage (binary side image + its metric frame)
        └─ extract_profile()  →  HeapProfile (OpenCV outer contour + top boundary h(x), x from the axis)
              └─ fit_flanks()  →  FlankFit (per side: orthogonal line fit, angle, r², base intercept; height)
                    └─ heap_volume(), profile_table(), draw_annotated()

Robustness: the kept blob is the largest connected component (particles or stems that rolled away are
separate blobs and are dropped); the flank of each side runs along the contour outward from the apex until
it first falls below the toe level, and only ``toe_fraction`` … ``1 - apex_fraction`` of the height is
fitted (the rounded apex and the toe/strays never enter the fit). The base diameter is the distance
between the two fitted lines' intercepts with the plate, not the extent of the outermost particle.
``aggregate`` pools replicate rows, whichever source measured them.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Iterable, Sequence

import cv2
import numpy as np
import pandas as pd
from scipy.integrate import trapezoid
from scipy import stats
from scipy.ndimage import median_filter

from ..errors import InputError, MeasureError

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
    return max(3, odd_window(VIEW_KERNEL * w))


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
def odd_window(n: float) -> int:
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
    w = odd_window((smooth_m if smooth_m else 3 * p) / p)
    hs = median_filter(h, size=min(w, odd_window(len(h) // 3 or 1)), mode="nearest") if w > 1 else h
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
    chs = median_filter(ch, size=min(w, odd_window(len(ch) // 3 or 1)), mode="wrap" if closed else "nearest") \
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


def cull_hidden(u: np.ndarray, top: np.ndarray, rmax: float, bin_w: float) -> np.ndarray:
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


#: Zones of the heap profile (fractions of heap height) and the observables that describe them.
ZONES = {"apex": "apex_angle_deg", "flank": "flank_angle_deg", "toe": "toe_angle_deg"}
#: boundary points lower than this fraction of the heap height lie on the plate (no zone uses them)
PLATE_LEVEL = 0.02


def profile_features(profile: pd.DataFrame, zones: Sequence[tuple[float, float]] = ((2 / 3, 1.0),
                     (1 / 3, 2 / 3), (0.0, 1 / 3))) -> dict[str, float]:
    """Zone angles of a heap boundary profile (``side, r_m, h_m``): apex / flank / toe.

    The heap height H is the largest h; each zone is the band of heights ``[lo·H, hi·H]``; per side (and
    per view/azimuth when the table has them) the zone angle is the arctangent of the robust (Theil–Sen)
    slope −dh/dr of that side's points in the band (r = distance from the axis); the zone angle is the
    mean over sides and views. Zones with too few points give NaN. Points within ``PLATE_LEVEL`` × H of the
    plate are the plate's, not the heap's (a photo's plate strip reaches past the heap, as far as the
    frame shows it): they would make the toe angle depend on the framing.
    """
    for col in ("r_m", "h_m"):
        if col not in profile.columns:
            raise InputError(f"profile: columns = {list(profile.columns)}; allowed: must include '{col}'")
    keys = [c for c in ("view", "azimuth_deg", "side") if c in profile.columns]
    groups = [g for _, g in profile.groupby(keys)] if keys else [profile]
    H = float(np.nanmax(profile["h_m"].to_numpy(float))) if len(profile) else np.nan
    out = {}
    for (lo, hi), name in zip(zones, ZONES.values()):
        angles = []
        for g in groups:
            r = np.abs(g["r_m"].to_numpy(float))
            h = g["h_m"].to_numpy(float)
            sel = (h >= max(lo, PLATE_LEVEL) * H) & (h <= hi * H) & np.isfinite(r) & np.isfinite(h)
            if sel.sum() < 3 or np.ptp(r[sel]) <= 0:
                continue
            slope = stats.theilslopes(h[sel], r[sel])[0]
            angles.append(float(np.degrees(np.arctan(-slope))))
        out[name] = float(np.mean(angles)) if angles else np.nan
    return out
