"""From a side photo of a physical heap to the same ``HeapProfile`` that ``particles.py`` renders for simulations.

Pipeline (``measure_photo``)::

    image ─segment (otsu | adaptive | color)─▶ binary mask ─clean, largest blob─▶ HeapImage
          ─heap.extract_profile─▶ HeapProfile ─heap.fit_flanks─▶ angles (the very functions used for dumps)

Segmentation methods, each a global Otsu threshold on one feature image:

* ``otsu``     – the grey level (lightly blurred);
* ``adaptive`` – the grey level divided by a smooth illumination field (a quadratic surface fitted to the
                 background's log-brightness, re-estimated three times), for uneven lighting;
* ``color``    – the chroma distance (CIELAB a*, b*) from the background colour, for a heap that differs
                 from the background in hue more than in brightness.

``auto`` picks the method whose feature image is best split into two classes, measured by Otsu's
separability η = between-class variance / total variance (1 = two clean levels; ≈ 0.64 for a single
Gaussian level, i.e. no contrast); a method whose two classes differ by less than ``MIN_CONTRAST``
(8 grey levels, 8 CIELAB a*b* units, or 5 % in brightness after flattening) is not eligible (η = 0); ties within 0.01 go to the order otsu,
adaptive, color; if the best method yields no valid heap the next is tried. The background is what touches the top of the image
(the top band and the upper part of both side bands).

Kept is the largest 8-connected blob after an opening (noise specks) and a closing (gaps between stems), both
with ``heap.view_kernel`` (0.6 % of the heap's width — the rule used for rendered silhouettes too);
errors are raised when no blob is large enough (< 0.2 % of the image), when a second blob is at least 30 %
of the largest (ambiguous), or when the heap touches the top border or a side border above the toe level.

The plate: when the outer 1–8 % of the boundary on *both* sides is a straight level edge (row sd ≤ 1 px,
range and left-right difference ≤ 3 px or 1 % of the blob height) raised above the blob bottom, the blob
includes a plate/table strip; the base is its top — if the strip also differs in colour from the heap
(``_same_material``): a carpet of equal stems lying flat around the heap can be as straight, and is part of
the heap. Otherwise the base is the lowest row of the heap. (So a plate of the stems' own colour is measured
as heap: photograph the heap on a contrasting plate.)

The heap's shape beyond its angle (``photo_shape``, from one fit of the profile smoothed over 1 % of its
width, ``zone_fit``): the volume (``heap_volume_m3``, the profile turned about the apex out to the toe,
``heap.heap_volume``), which with the heap's mass (``add_bulk_density``, ``measure-photo --masses``) gives its
bulk density; and the apex / flank / toe angles (``observations.profile_features``).

Scale: ``mm_per_px`` directly, or ``reference_mm`` = the true width of the plate (or of a bar of known length
laid under the heap): the widest run of non-background colour through the heap's centre column in the rows
from the heap's base to a quarter of its height below (``reference_scale``). Without a plate or bar wider
than the heap that run is the heap's own base, so give ``mm_per_px`` then.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Iterable, Sequence

import cv2
import numpy as np
import pandas as pd

from ..errors import InputError, MeasureError, plain
from ..files import ensure_dir
from .heap import (ZONES, HeapImage, aggregate, draw_annotated, extract_profile, fit_flanks, heap_volume,
                   profile_features, profile_table, view_kernel, view_smooth)

METHODS = ("otsu", "adaptive", "color")
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".tif", ".tiff", ".bmp", ".webp")


# -------------------------------------------------------------------------------------------- results
@dataclass(frozen=True)
class PhotoMeasurement:
    """One photo's result (angles in degrees, lengths in metres); ``to_row()`` is its CSV row."""

    photo: str
    condition: str
    method: str
    separability: float
    mm_per_px: float
    angle_deg: float
    angle_left_deg: float
    angle_right_deg: float
    height_m: float
    base_diameter_m: float
    fit_r2: float
    n_points: int
    annotated: str = ""
    heap_volume_m3: float = math.nan  # the volume the profile implies (heap.heap_volume), for the bulk density
    apex_angle_deg: float = math.nan  # zone angles of the boundary profile (observations.profile_features)
    flank_angle_deg: float = math.nan
    toe_angle_deg: float = math.nan

    def to_row(self) -> dict:
        return asdict(self)


# ------------------------------------------------------------------------------------------- reading
#: the largest photo measured, in pixels: the measuring path needs about 80 bytes and 0.6 µs per pixel
#: (a 28-megapixel photo: 17 s and 2.5 GB), so a bigger one is refused with how to downscale it
MAX_PIXELS = 40_000_000
#: formats whose complete decoding Pillow checks (JPEG/MPO and WebP data to the end, PNG chunk CRCs, TIFF
#: strips, BMP rows): a photo in any other format is refused, as its truncation could not be told
VERIFIED_FORMATS = {"JPEG": ".jpg", "MPO": ".jpg", "PNG": ".png", "TIFF": ".tif", "BMP": ".bmp", "WEBP": ".webp"}


def check_image_file(path: str | Path) -> tuple[int, int]:
    """Refuse a photo that would not be measured whole: missing, empty, not an image, in a format whose
    completeness cannot be checked, larger than ``MAX_PIXELS``, or that does not decode completely
    (truncated, bad checksum: a partial decode fills the rest with grey that would be taken for the plate).

    The header is read first (the size is checked before any pixel is decoded), then Pillow's ``verify``
    and a full ``load``. Returns (width, height); ``InputError`` naming the file otherwise."""
    import warnings

    from PIL import Image, UnidentifiedImageError

    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: photo not found")
    if path.stat().st_size == 0:
        raise InputError(f"{path}: empty file (0 bytes); allowed: a photo ({', '.join(IMAGE_SUFFIXES)})")
    allowed = ", ".join(sorted(set(VERIFIED_FORMATS)))
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # Pillow's warnings (size, EXIF): the checks below decide
            with Image.open(path) as im:
                fmt, (w, h) = im.format, im.size
                if fmt not in VERIFIED_FORMATS:
                    raise InputError(f"{path}: image format {fmt}; allowed: {allowed} (formats whose complete "
                                     f"decoding can be checked)")
                if w * h > MAX_PIXELS:
                    raise InputError(_too_large(path, w * h, f"{w}x{h} px, "))
                im.verify()
            with Image.open(path) as im:
                im.load()
    except InputError:
        raise
    except Image.DecompressionBombError as exc:  # Pillow refuses to open it at all: its size is in the words
        import re

        m = re.search(r"\((\d+) pixels\)", str(exc))
        raise InputError(_too_large(path, int(m.group(1)) if m else 0)) from None
    except UnidentifiedImageError:
        raise InputError(f"{path}: not a readable image (not an image, or cut off before its header ends; "
                         f"allowed: {', '.join(IMAGE_SUFFIXES)})") from None
    except (OSError, SyntaxError, ValueError, EOFError) as exc:  # Pillow's words for a broken file
        why = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise InputError(f"{path}: image does not decode completely ({why}): truncated or corrupt; "
                         f"allowed: a complete photo (copy it again from the camera)") from None
    return w, h


def _too_large(path: Path, pixels: int, dims: str = "") -> str:
    """The message for a photo above ``MAX_PIXELS``: its size, the limit and how to downscale it."""
    pct = max(1, math.floor(100 * math.sqrt(MAX_PIXELS / pixels))) if pixels > 0 else 50
    size = f" ({dims}{pixels / 1e6:.1f} megapixels)" if pixels > 0 else ""
    return (f"{path}: image too large{size}; allowed: at most {MAX_PIXELS / 1e6:g} megapixels — downscale it "
            f"to {pct}% or less (e.g. ImageMagick: convert {path.name} -resize {pct}% small{path.suffix}) "
            f"and divide --mm-per-px by {pct / 100:g} (--reference-mm needs no change)")


def read_image(path: str | Path) -> np.ndarray:
    """Read a photo as BGR uint8 (OpenCV's decoding, EXIF orientation applied) once
    :func:`check_image_file` has found it complete; ``InputError`` if it is missing, unreadable, partial,
    too large or smaller than 16 px."""
    path = Path(path)
    check_image_file(path)
    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if img is None:
        raise InputError(f"{path}: not a readable image (allowed: {', '.join(IMAGE_SUFFIXES)})")
    if img.size == 0 or min(img.shape[:2]) < 16:
        raise InputError(f"{path}: image is empty or smaller than 16 px ({img.shape[1]}x{img.shape[0]})")
    return img


def expand_photos(items: Iterable[str | Path]) -> list[tuple[Path, str, str]]:
    """Files and folders → (photo, condition, test) triples.

    A folder is one condition (its name): the photos in it are one test each, and each subfolder holding
    photos is one test (its name) — one heap photographed from several sides, so those views are averaged
    into one test and n counts heaps, not photos. A file's condition is its folder's name, its test ''."""
    out = []
    for item in items:
        p = Path(item)
        if p.is_dir():
            found = [(f, p.name, "") for f in _photos_in(p)]
            for sub in sorted(d for d in p.iterdir() if d.is_dir()):
                found += [(f, p.name, sub.name) for f in _photos_in(sub)]
            out += found
            if not found:
                raise InputError(f"{p}: folder holds no photos, directly or in test subfolders "
                                 f"(allowed: {', '.join(IMAGE_SUFFIXES)})")
        else:
            out.append((p, p.parent.name or "photo", ""))
    return out


def _photos_in(folder: Path) -> list[Path]:
    return sorted(f for f in folder.iterdir() if f.is_file() and f.suffix.lower() in IMAGE_SUFFIXES)


# ---------------------------------------------------------------------------------------- segmentation
def _separability(feat: np.ndarray) -> tuple[float, float]:
    """Otsu threshold of a uint8 image and its separability η = σ_between² / σ_total² at that threshold."""
    hist = np.bincount(feat.ravel(), minlength=256).astype(float)
    p = hist / hist.sum()
    levels = np.arange(256)
    w0 = np.cumsum(p)
    mu = np.cumsum(p * levels)
    mu_t = mu[-1]
    var_t = float(np.sum(p * (levels - mu_t) ** 2))
    if var_t <= 0:
        return 0.0, 0.0
    with np.errstate(divide="ignore", invalid="ignore"):
        sb = (mu_t * w0 - mu) ** 2 / (w0 * (1 - w0))
    sb[~np.isfinite(sb)] = 0
    k = int(np.argmax(sb))
    return float(k), float(sb[k] / var_t)


def _border_samples(shape: tuple[int, int]) -> np.ndarray:
    """Boolean mask of the background sample: top band and the upper halves of both side bands."""
    h, w = shape
    m = np.zeros(shape, bool)
    bt, bs = max(2, h // 25), max(2, w // 30)
    m[:bt] = True
    m[: h // 2, :bs] = True
    m[: h // 2, -bs:] = True
    return m


def _to_u8(f: np.ndarray) -> np.ndarray:
    """Stretch a feature image to uint8 between its 0.2 and 99.8 percentiles (estimated on a subsample)."""
    step = max(1, int(math.sqrt(f.size / 200_000)))
    lo, hi = np.percentile(f[::step, ::step], [0.2, 99.8])
    if hi <= lo:
        hi = lo + 1.0
    return cv2.convertScaleAbs(np.clip(f, lo, hi) - lo, alpha=255.0 / (hi - lo))


def _foreground(feat: np.ndarray, thr: float, border: np.ndarray) -> np.ndarray:
    high = feat > thr
    # the background is what the border sample mostly is
    return ~high if high[border].mean() > 0.5 else high


def _smooth_sigma(shape) -> float:
    return max(0.8, min(shape) / 400.0)


MIN_CONTRAST = 8.0  # grey levels (otsu) or CIELAB a*b* units (color) between the two classes' means
MIN_CONTRAST_LOG = 0.05  # adaptive: log-brightness (≈ 5 %) between the classes' means


def _feature(img: np.ndarray, method: str, border: np.ndarray):
    """The uint8 feature image a method thresholds, its polarity rule ('auto' or 'high') and the feature
    in natural units (grey levels, a*b* distance; log brightness scaled so that MIN_CONTRAST_LOG reads as
    MIN_CONTRAST) for the contrast check."""
    sig = _smooth_sigma(img.shape[:2])
    if method == "otsu":
        gray = cv2.GaussianBlur(cv2.cvtColor(img, cv2.COLOR_BGR2GRAY), (0, 0), sig)
        return gray, "auto", gray
    if method == "adaptive":
        gray = cv2.GaussianBlur(cv2.cvtColor(img, cv2.COLOR_BGR2GRAY), (0, 0), sig).astype(np.float32)
        logg = np.log(gray + 1.0)
        h, w = gray.shape
        k = max(1.0, max(h, w) / 200.0)  # the illumination field is smooth: fit it on a small copy
        sw, sh = max(8, int(round(w / k))), max(8, int(round(h / k)))
        small = cv2.resize(logg, (sw, sh), interpolation=cv2.INTER_AREA)
        sborder = cv2.resize(border.astype(np.uint8), (sw, sh), interpolation=cv2.INTER_NEAREST) > 0
        yy, xx = np.mgrid[0:sh, 0:sw]
        xn, yn = (xx.ravel() + 0.5) / sw - 0.5, (yy.ravel() + 0.5) / sh - 0.5
        A = np.c_[np.ones_like(xn), xn, yn, xn * xn, xn * yn, yn * yn]
        # start from the known background (the border sample) with a plane, which extrapolates safely to
        # the bottom of the frame; then refine with a quadratic on everything classified as background
        coef, *_ = np.linalg.lstsq(A[sborder.ravel(), :3], small.ravel()[sborder.ravel()], rcond=None)
        illum = (A[:, :3] @ coef).reshape(sh, sw).astype(np.float32)
        u8 = _to_u8(small - illum)
        bg = ~_foreground(u8, _separability(u8)[0], sborder)
        for _ in range(3):
            sel = bg.ravel()
            if sel.sum() < 12:
                break
            coef, *_ = np.linalg.lstsq(A[sel], small.ravel()[sel], rcond=None)
            illum = (A @ coef).reshape(sh, sw).astype(np.float32)
            u8 = _to_u8(small - illum)
            bg = ~_foreground(u8, _separability(u8)[0], sborder)
        flat = logg - cv2.resize(illum, (w, h), interpolation=cv2.INTER_LINEAR)
        return _to_u8(flat), "auto", flat / MIN_CONTRAST_LOG * MIN_CONTRAST  # contrast in the same units
    if method == "color":
        lab = cv2.cvtColor(cv2.GaussianBlur(img, (0, 0), sig), cv2.COLOR_BGR2LAB).astype(float)
        a, b = lab[..., 1], lab[..., 2]
        a0, b0 = np.median(a[border]), np.median(b[border])
        dist = np.hypot(a - a0, b - b0)
        return _to_u8(dist), "high", dist
    raise InputError(f"method = {plain(method)}; allowed: auto, {', '.join(METHODS)}")


def _strips(mask: np.ndarray) -> tuple[np.ndarray, bool]:
    """Pixels of the flat strips (plate-like blobs) of a mask, and whether any non-strip blob is large."""
    h, w = mask.shape
    m = cv2.morphologyEx(mask.astype(np.uint8), cv2.MORPH_OPEN, np.ones((3, 3), np.uint8))
    n, labels, stats, _ = cv2.connectedComponentsWithStats(m, connectivity=8)
    big = stats[1:, cv2.CC_STAT_AREA] >= 0.002 * h * w
    strip = stats[1:, cv2.CC_STAT_HEIGHT] < 0.12 * stats[1:, cv2.CC_STAT_WIDTH]
    ids = 1 + np.nonzero(big & strip)[0]
    return np.isin(labels, ids), bool(np.any(big & ~strip))


def segment(img: np.ndarray, method: str = "otsu") -> tuple[np.ndarray, float]:
    """Binary heap mask (uint8 0/1, before clean-up) by one method, and that method's separability η.

    When the threshold finds only a flat strip (a plate far more distinct than the heap: three colour
    classes), the strip is set aside and the rest of the image is thresholded again; the strip stays in
    the mask (the base is found on it).
    """
    border = _border_samples(img.shape[:2])
    feat, polarity, _raw = _feature(img, method, border)
    thr, eta = _separability(feat)
    mask = feat > thr if polarity == "high" else _foreground(feat, thr, border)
    strip, heap_found = _strips(mask)
    if strip.any() and not heap_found:
        rest = feat[~strip]
        thr2, _ = _separability(rest.reshape(1, -1))
        mask2 = feat > thr2 if polarity == "high" else _foreground(feat, thr2, border)
        mask = (mask2 & ~strip) | strip
    return mask.astype(np.uint8), eta


def rank_methods(img: np.ndarray) -> list[tuple[str, float]]:
    """Methods sorted by separability η (best first; within 0.01 the order otsu, adaptive, color wins).

    η is computed on a copy of at most 800 px on its longer side (it is a histogram statistic).
    """
    k = max(img.shape[:2]) / 800.0
    if k > 1:
        img = cv2.resize(img, (int(img.shape[1] / k), int(img.shape[0] / k)), interpolation=cv2.INTER_AREA)
    border = _border_samples(img.shape[:2])
    scores = []
    for i, m in enumerate(METHODS):
        feat, _, raw = _feature(img, m, border)
        thr, eta = _separability(feat)
        if raw is not None:
            hi = feat > thr
            if hi.all() or not hi.any() or abs(float(raw[hi].mean()) - float(raw[~hi].mean())) < MIN_CONTRAST:
                eta = 0.0  # the classes differ by less than MIN_CONTRAST: noise, not a heap
        scores.append((m, eta, i))
    best = max(s for _, s, _ in scores)
    top = [(m, s) for m, s, _ in scores if s >= best - 0.01]  # near-ties in the fixed order
    rest = sorted(((m, s) for m, s, _ in scores if s < best - 0.01), key=lambda t: -t[1])
    return top + rest


def fisher_separation(img: np.ndarray, blob: np.ndarray) -> float:
    """How well a heap mask splits the photo's colours: J = Δμᵀ (Σ_heap + Σ_background)⁻¹ Δμ in CIELAB.

    Method-agnostic, so segmentations by different features can be compared: a mask that leaves part of
    the heap in the background (or takes background in) mixes the two colour populations and scores lower.
    """
    step = max(1, int(math.sqrt(blob.size / 100_000)))
    lab = cv2.cvtColor(img[::step, ::step], cv2.COLOR_BGR2LAB).reshape(-1, 3).astype(float)
    m = blob[::step, ::step].ravel() > 0
    if m.sum() < 10 or (~m).sum() < 10:
        return 0.0
    d = lab[m].mean(axis=0) - lab[~m].mean(axis=0)
    cov = np.cov(lab[m].T) + np.cov(lab[~m].T) + 1e-6 * np.eye(3)
    return float(d @ np.linalg.solve(cov, d))


# ------------------------------------------------------------------------------------ blob → profile
def _clean(mask: np.ndarray, name: str) -> np.ndarray:
    """Opening + closing + hole filling; keep the heap blob; errors for no / ambiguous heaps.

    The heap is the largest blob that is not a flat strip (bounding box height < 12 % of its width: a
    plate, table edge or shadow line seen on its own); other blobs of at least 30 % of its area that are
    not strips make the photo ambiguous.
    """
    h, w = mask.shape
    k = view_kernel(cv2.morphologyEx(mask, cv2.MORPH_OPEN, np.ones((3, 3), np.uint8)))
    ker = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k, k))
    m = cv2.morphologyEx(mask, cv2.MORPH_OPEN, ker)
    m = cv2.morphologyEx(m, cv2.MORPH_CLOSE, ker)
    n, labels, stats, _ = cv2.connectedComponentsWithStats(m, connectivity=8)
    areas = stats[1:, cv2.CC_STAT_AREA] if n > 1 else np.zeros(0, int)
    if len(areas) == 0 or areas.max() < 0.002 * h * w:
        raise MeasureError(f"{name}: no heap found (largest foreground blob "
                           f"{int(areas.max()) if len(areas) else 0} px < 0.2 % of the image)")
    strip = stats[1:, cv2.CC_STAT_HEIGHT] < 0.12 * stats[1:, cv2.CC_STAT_WIDTH]
    cand = np.nonzero(~strip & (areas >= 0.002 * h * w))[0]
    if len(cand) == 0:
        raise MeasureError(f"{name}: no heap found (only flat strips, e.g. a plate, in the foreground)")
    order = cand[np.argsort(areas[cand])[::-1]]
    if len(order) > 1 and areas[order[1]] >= 0.3 * areas[order[0]]:
        raise MeasureError(f"{name}: several blobs of similar size ({int(areas[order[0]])} and "
                           f"{int(areas[order[1]])} px); crop the photo to one heap")
    blob = (labels == order[0] + 1).astype(np.uint8)
    contours, _ = cv2.findContours(blob, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    cv2.drawContours(blob, contours, -1, 1, thickness=cv2.FILLED)
    return blob


def _base_row(blob: np.ndarray, cols: np.ndarray, rows: np.ndarray,
              img: np.ndarray | None = None) -> tuple[float, bool]:
    """Row (as a pixel edge, from the top) of the plate surface, and whether a plate strip was found.

    A plate shows as straight, level ends of the blob raised above its bottom edge. A carpet of equal stems
    lying flat on the plate can look the same in outline, so with the photo (``img``) the strip must also
    differ in colour from the heap above it (:func:`_same_material`)."""
    bottom_edge = float(np.nonzero(blob.any(axis=1))[0].max() + 1)
    n = len(cols)
    k0, k1 = int(0.01 * n), max(int(0.01 * n) + 5, int(0.08 * n))  # skip the rounded outer corners
    ends = [rows[k0:k1], rows[n - k1: n - k0]]
    tol = max(3.0, 0.01 * (bottom_edge - rows.min()))
    straight = all(e.std() <= 1.0 and e.max() - e.min() <= tol for e in ends)  # a plate edge, not a carpet
    level = abs(float(np.median(ends[0])) - float(np.median(ends[1]))) <= tol
    raised = all(bottom_edge - np.median(e) >= 3 for e in ends)
    if straight and level and raised:
        top = float(np.mean([np.median(e) for e in ends]))
        strip_cols = np.concatenate([cols[k0:k1], cols[n - k1: n - k0]]).astype(int)
        if img is None or not _same_material(img, blob, strip_cols, top, bottom_edge, float(rows.min())):
            return top, True
    return bottom_edge, False


def _same_material(img: np.ndarray, blob: np.ndarray, strip_cols: np.ndarray, top: float, bottom: float,
                   apex: float) -> bool:
    """Whether the strip under the ends (``strip_cols``, rows ``top``…``bottom``) has the heap's colour: its
    median CIELAB colour is nearer the heap's (the blob's rows between the apex and the strip) than a third
    of the way from the heap's to the background's. A plate contrasts with the stems; a carpet of stems
    does not."""
    lab = cv2.cvtColor(img, cv2.COLOR_BGR2LAB).astype(np.float32)
    t, b = int(np.ceil(top)), int(bottom)
    strip = np.zeros(blob.shape, bool)
    strip[t:b, strip_cols] = True
    strip &= blob > 0
    heap = np.zeros(blob.shape, bool)
    heap[int(apex): int(apex + 0.8 * (top - apex)) + 1] = True
    heap &= blob > 0
    if strip.sum() < 10 or heap.sum() < 10:
        return False
    c_strip, c_heap = np.median(lab[strip], axis=0), np.median(lab[heap], axis=0)
    c_bg = np.median(lab[blob == 0], axis=0)
    return float(np.linalg.norm(c_strip - c_heap)) < float(np.linalg.norm(c_bg - c_heap)) / 3.0


def photo_profile(img: np.ndarray, mask: np.ndarray, pixel_size: float, name: str = "photo",
                  toe_fraction: float = 0.15):
    """Clean a heap mask and turn it into a ``HeapProfile`` (axis unknown: x from the image's left edge)."""
    blob = _clean(mask, name)
    h, w = blob.shape
    if blob[0].any():
        raise MeasureError(f"{name}: heap touches the top border of the image; allowed: a margin above the apex")
    probe = extract_profile(HeapImage(blob, 1.0, 0.0, 0.0, "photo", 0.0, False))
    cols, rows = probe.cols, probe.rows
    base, plate = _base_row(blob, cols, rows, img if img.ndim == 3 else None)
    apex_row = float(rows.min())
    toe_row = base - toe_fraction * (base - apex_row)
    for side, col in (("left", 0), ("right", w - 1)):
        touch = np.nonzero(blob[:, col])[0]
        if len(touch) and touch.min() < toe_row:
            raise MeasureError(f"{name}: heap touches the {side} border of the image above the toe; "
                               f"allowed: the whole heap in view")
    image = HeapImage(blob, pixel_size, 0.0, base * pixel_size, "photo", 0.0, False)
    return extract_profile(image), plate


def reference_scale(img: np.ndarray, blob: np.ndarray, reference_mm: float, name: str = "photo") -> float:
    """mm per px from the plate (or a bar of known length) under the heap.

    Everything that differs from the background colour (CIELAB distance from the median colour of the
    border sample, Otsu threshold) counts as foreground; in the rows from just above the heap's lowest
    row to a quarter of its height below, the contiguous foreground run through the heap's centre column
    is measured, and its widest extent (median over 3 rows) is the reference of ``reference_mm``.
    """
    border = _border_samples(img.shape[:2])
    lab = cv2.cvtColor(cv2.GaussianBlur(img, (0, 0), _smooth_sigma(img.shape[:2])), cv2.COLOR_BGR2LAB)
    lab = lab.astype(np.float32)
    dist = np.linalg.norm(lab - np.median(lab[border], axis=0), axis=2)
    feat = _to_u8(dist)
    fg = feat > _separability(feat)[0]
    fg = cv2.morphologyEx(fg.astype(np.uint8), cv2.MORPH_OPEN, np.ones((3, 3), np.uint8)) > 0
    rows = np.nonzero(blob.any(axis=1))[0]
    top, bot = int(rows.min()), int(rows.max())
    hb = bot - top + 1
    cols = np.nonzero(blob[bot])[0]
    c0 = int(np.median(cols))
    widths = []
    for r in range(max(0, bot - max(1, hb // 20)), min(img.shape[0], bot + hb // 4 + 1)):
        line = fg[r]
        if not line[c0]:
            widths.append(0)
            continue
        off = np.nonzero(~line)[0]
        left = off[off < c0].max() + 1 if np.any(off < c0) else 0
        right = off[off > c0].min() if np.any(off > c0) else len(line)
        widths.append(right - left)
    w = np.asarray(widths, float)
    if len(w) >= 3:
        w = np.array([np.median(w[max(0, i - 1): i + 2]) for i in range(len(w))])
    wpx = float(w.max()) if len(w) else 0.0
    if wpx < 10:
        raise MeasureError(f"{name}: reference_mm: no plate/reference found under the heap (widest run "
                           f"{wpx:.0f} px); give mm_per_px")
    if wpx >= img.shape[1] - 1:
        raise MeasureError(f"{name}: reference_mm: the plate/reference runs across the whole image; "
                           f"give mm_per_px")
    return float(reference_mm) / wpx


# ------------------------------------------------------------------------------------------- measure
def measure_photo(path: str | Path, *, mm_per_px: float | None = None, reference_mm: float | None = None,
                  method: str = "auto", apex_fraction: float = 0.15, toe_fraction: float = 0.15,
                  annotate: str | Path | None = None, condition: str = "") -> PhotoMeasurement:
    """Measure the repose angle of the heap in one side photo (see the module docstring for each step).

    Give exactly one of ``mm_per_px`` or ``reference_mm``. ``annotate`` is the PNG path for the annotated
    image (boundary and both fitted lines drawn over the photo), or None.
    """
    path = Path(path)
    if (mm_per_px is None) == (reference_mm is None):
        raise InputError(f"{path}: give exactly one of mm_per_px or reference_mm")
    for fld, v in (("mm_per_px", mm_per_px), ("reference_mm", reference_mm)):
        if v is not None and not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
            raise InputError(f"{path}: {fld} = {plain(v)}; allowed: number > 0")
    if method != "auto" and method not in METHODS:
        raise InputError(f"{path}: method = {plain(method)}; allowed: auto, {', '.join(METHODS)}")
    img = read_image(path)
    gray = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
    if float(gray.std()) < 1.0 and float(np.ptp(img.reshape(-1, 3), axis=0).max()) < 8:
        raise MeasureError(f"{path}: image is blank (no contrast); no heap found")
    if method == "auto":
        ranked = rank_methods(img)
        candidates = [c for c in ranked if c[1] > 0] or ranked[:1]  # ineligible (no contrast) never tried
    else:
        candidates = [(method, None)]
    # segment with every candidate; the cleaned heap blob that best separates the colours goes first
    scored, first_err = [], None
    for m, _eta in candidates:
        mask, eta_m = segment(img, m)
        try:
            j = fisher_separation(img, _clean(mask, str(path))) if len(candidates) > 1 else 0.0
        except MeasureError as exc:
            first_err = first_err or exc
            if "several blobs" in str(exc):  # judged like the others: all its blobs against the rest
                opened = cv2.morphologyEx(mask, cv2.MORPH_OPEN, np.ones((3, 3), np.uint8))
                scored.append((fisher_separation(img, opened), m, eta_m, exc))
            continue
        scored.append((j, m, eta_m, mask))
    scored.sort(key=lambda t: -t[0])
    if scored and isinstance(scored[0][3], MeasureError):
        raise scored[0][3]  # the best segmentation sees several heaps: no other may merge them
    for j, m, eta_m, mask in scored:
        if isinstance(mask, MeasureError):
            continue
        try:
            px_guess = (mm_per_px or 1.0) / 1000.0
            prof, _plate = photo_profile(img, mask, px_guess, str(path), toe_fraction)
            if reference_mm is not None:
                mm = reference_scale(img, prof.image.mask, reference_mm, str(path))
                prof, _plate = photo_profile(img, mask, mm / 1000.0, str(path), toe_fraction)
            else:
                mm = float(mm_per_px)
            try:
                fit = fit_flanks(prof, apex_fraction, toe_fraction, smooth_m=view_smooth(prof))
            except MeasureError as exc:  # name the photo, not the view
                raise MeasureError(f"{path}: " + str(exc).split(": ", 1)[-1]) from None
            break
        except MeasureError as exc:
            first_err = first_err or exc
            if method != "auto":
                raise
    else:
        raise first_err  # every method failed: report the best-ranked method's reason
    out = ""
    if annotate:
        ensure_dir(Path(annotate).parent)  # made with the first annotation: a failed photo leaves no folder
        out = str(draw_annotated(fit, annotate, background=img, title=f"{path.name} ({m}, eta {eta_m:.2f})"))
    volume, zones = photo_shape(prof, apex_fraction, toe_fraction)
    return PhotoMeasurement(
        photo=str(path), condition=condition or path.parent.name, method=m, separability=float(eta_m),
        mm_per_px=mm, angle_deg=fit.angle_deg, angle_left_deg=fit.left.angle_deg,
        angle_right_deg=fit.right.angle_deg, height_m=fit.height_m, base_diameter_m=fit.base_diameter_m,
        fit_r2=0.5 * (fit.left.r2 + fit.right.r2), n_points=fit.left.n_points + fit.right.n_points,
        annotated=out, heap_volume_m3=volume, **zones)


def zone_fit(prof, apex_fraction: float = 0.15, toe_fraction: float = 0.15):
    """The flank fit of a photo's profile smoothed over 1 % of its width: the fit the zone angles and the
    heap volume (:func:`photo_shape`) are read from."""
    return fit_flanks(prof, apex_fraction, toe_fraction, smooth_m=0.01 * float(prof.x_m.max() - prof.x_m.min()))


def photo_shape(prof, apex_fraction: float = 0.15, toe_fraction: float = 0.15) -> tuple[float, dict[str, float]]:
    """The heap's shape beyond its angle, from a photo's profile (both from one :func:`zone_fit`): its volume
    (m³, :func:`cotton_calib.measure.heap.heap_volume`) and its apex / flank / toe angles (degrees,
    :func:`cotton_calib.diagnosis.observations.profile_features`); nan where the flanks cannot be fitted that way."""
    try:
        fit = zone_fit(prof, apex_fraction, toe_fraction)
    except MeasureError:
        return math.nan, dict.fromkeys(ZONES.values(), math.nan)
    return heap_volume(fit), profile_features(profile_table([fit]))


def add_bulk_density(rows: pd.DataFrame, masses: pd.DataFrame, source: str = "masses") -> pd.DataFrame:
    """``bulk_density_kg_m3`` = the weighed heap (``mass_g`` of ``masses``) over the photo's
    ``heap_volume_m3``. A mass names its heap by ``test`` when both tables have one, else by ``photo``: the
    file name, or as much of its path as tells it apart (``10pct/heap1/side.png``); a ``condition`` column
    in ``masses`` picks among conditions whose folders share test or file names.

    Photos with no mass keep no bulk density. A mass that is not a positive number, names no photo, or
    could be more than one heap is an ``InputError`` naming ``source``, the row and the field."""
    key = "test" if "test" in masses.columns and "test" in rows.columns else "photo"
    for col in (key, "mass_g"):
        if col not in masses.columns:
            raise InputError(f"{source}: columns = {list(masses.columns)}; allowed: must include '{col}' "
                             f"(and mass_g, grams)")
    conds = (rows["condition"] if "condition" in rows.columns else pd.Series("", index=rows.index)).astype(str)
    by_cond = "condition" in masses.columns and "condition" in rows.columns
    ids = rows[key].astype(str)
    heap = pd.Series(list(zip(conds, ids)), index=rows.index)  # what one mass weighs: (condition, test or photo)
    parts = ids.map(lambda p: Path(p).parts) if key == "photo" else None
    what = "tests" if key == "test" else "file names"
    mass, row_of = {}, {}
    for i, r in masses.iterrows():
        v = pd.to_numeric(pd.Series([r["mass_g"]]), errors="coerce").iloc[0]
        if not (math.isfinite(v) and v > 0):
            raise InputError(f"{source}: row {i + 2}.mass_g = {plain(r['mass_g'])}; allowed: number > 0 (grams)")
        if key == "test":
            hit = ids == str(r[key])
        else:  # the photo's path ends with the given one
            tail = Path(str(r[key])).parts
            hit = parts.map(lambda p: p[-len(tail):] == tail)
        if not hit.any():
            raise InputError(f"{source}: row {i + 2}.{key} = {plain(r[key])}; allowed: one of the measured photos' "
                             f"{what}")
        if by_cond:
            hit &= conds == str(r["condition"])
            if not hit.any():
                raise InputError(f"{source}: row {i + 2}.condition = {plain(r['condition'])}; allowed: a condition "
                                 f"with {key} {plain(r[key])}")
        heaps = sorted(set(heap[hit]))
        if len(heaps) > 1:
            raise InputError(f"{source}: row {i + 2}.{key} = {plain(r[key])} could be any of {len(heaps)} heaps "
                             f"({', '.join(f'{c}: {h}' for c, h in heaps[:3])}); allowed: one heap — "
                             f"{'add a condition column' if key == 'test' else 'give more of its path'}")
        if heaps[0] in row_of:
            raise InputError(f"{source}: row {i + 2}.{key} = {plain(r[key])} weighs the heap of row "
                             f"{row_of[heaps[0]]} again; allowed: one mass per heap")
        mass[heaps[0]], row_of[heaps[0]] = float(v) / 1000.0, i + 2
    out = rows.copy()
    out["bulk_density_kg_m3"] = heap.map(mass) / out["heap_volume_m3"]
    return out


def measure_photos(items: Sequence[str | Path], *, annotate_dir: str | Path | None = None,
                   keep_going: bool = True, **kw) -> pd.DataFrame:
    """Measure many photos (files or folders; a folder = one condition) → one row per photo.

    With ``keep_going`` a photo that cannot be measured becomes a row with ``status`` failed and its one-line
    ``reason`` (the others are still measured); if every photo fails, the first error is raised.
    Options other than ``annotate_dir`` are passed to ``measure_photo``.
    """
    rows = []
    pairs = expand_photos(items)
    first = None
    for photo, cond, test in pairs:
        stem = "_".join(x for x in (cond, test, photo.stem) if x)
        ann = Path(annotate_dir) / f"{stem}_annotated.png" if annotate_dir is not None else None
        try:
            rows.append({**measure_photo(photo, condition=cond, annotate=ann, **kw).to_row(), "test": test,
                         "status": "ok", "reason": ""})
        except (InputError, MeasureError) as exc:
            if not keep_going:
                raise
            first = first or exc
            rows.append({"photo": str(photo), "condition": cond, "test": test, "status": "failed",
                         "reason": str(exc).splitlines()[0]})
    if first is not None and not any(r["status"] == "ok" for r in rows):
        raise first
    out = pd.DataFrame(rows)
    return out if out["test"].astype(bool).any() else out.drop(columns="test")  # no test subfolders: as before


def summarize(rows: pd.DataFrame) -> pd.DataFrame:
    """Per condition: angle_mean, angle_sd (ddof=1), n — the format of a case's physical targets CSV; the
    photos of one test (``test`` id) are averaged first, so n counts tests."""
    rows = pd.DataFrame(rows)
    if "status" in rows.columns:
        rows = rows[rows.status == "ok"]
    rows = per_test(rows, ["angle_deg"])
    agg = aggregate(rows, by="condition", value="angle_deg")
    return agg.rename(columns={"angle_deg_mean": "angle_mean", "angle_deg_sd": "angle_sd"})[
        ["condition", "angle_mean", "angle_sd", "n"]]


def per_test(rows: pd.DataFrame, observables: Sequence[str]) -> pd.DataFrame:
    """Per-photo rows → one row per test: photos sharing a non-empty ``test`` id (several views of one
    heap) are averaged, so the SD and n that follow count tests, not photos. Without a ``test`` column
    every photo is its own test."""
    if "test" not in rows.columns:
        return rows
    rows = rows.copy()
    if "status" in rows.columns:
        rows = rows[rows["status"].astype(str) == "ok"]
    tid = rows["test"].astype(str).where(rows["test"].notna() & (rows["test"].astype(str) != ""),
                                         "_photo_" + rows.index.astype(str))
    rows["_test"] = tid
    num = {o: pd.to_numeric(rows[o], errors="coerce") for o in observables if o in rows.columns}
    rows["condition"] = rows["condition"].astype(str)
    keys = ["condition", "_test"]
    keep = [c for c in rows.columns if c not in num and c not in (*keys, "test")]
    grouped = rows.assign(**num).groupby(keys, sort=False)
    out = grouped[keep].first().join(grouped[list(num)].mean()).reset_index()
    return out.rename(columns={"_test": "test"})
