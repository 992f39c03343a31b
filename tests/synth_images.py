"""Synthetic side photos of heaps with exactly known flank angles (test helper, not part of the package)."""

from __future__ import annotations

import math

import cv2
import numpy as np


def heap_photo(path, left_deg, right_deg=None, *, height_px=260, noise=0.0, blur=0.0, lighting=0.0,
               rough_px=0.0, heap_bgr=(60, 95, 140), bg_bgr=(225, 228, 230), plate_bgr=None, plate_px=14,
               plate_width=1.4, cap=0.08, toe=0.06, texture=0.15, seed=0, ss=4):
    """Write a heap photo whose straight flanks have the given angles; returns the plate width in px.

    The profile is a triangle whose apex is rounded over ``cap`` of the height and whose toe is
    smoothed over ``toe`` of the height (so the straight part lies in the default fit band). Rough edges
    are discs of radius up to ``rough_px`` added and removed along the straight flanks (uniformly along
    the flank, so the angle is unchanged). ``lighting`` is a multiplicative gradient ± lighting/2 plus a
    vignette; ``blur`` a Gaussian σ (px); ``noise`` a Gaussian σ as a fraction of 255.
    """
    right_deg = left_deg if right_deg is None else right_deg
    rng = np.random.default_rng(seed)
    tl, tr = math.tan(math.radians(left_deg)), math.tan(math.radians(right_deg))
    H = float(height_px)
    wl, wr = H / tl, H / tr
    w = int((wl + wr) * 1.45 + 40)
    h = int(H * 1.7 + plate_px + 20)
    base = int(H * 1.35) + 10
    xc = 20 + 0.22 * (wl + wr) + wl
    W, Hh = w * ss, h * ss
    xs = (np.arange(W) + 0.5) / ss
    dx = xs - xc
    prof = np.where(dx < 0, H + dx * tl, H - dx * tr)
    # rounded apex: replace the top `cap` of the height by a parabola matching both slopes
    hc = cap * H
    a_l, a_r = hc / tl, hc / tr
    in_cap = (dx > -a_l) & (dx < a_r) & (prof > H - hc)
    # quadratic Bezier between the two cap ends through the apex corner
    t = np.clip((dx + a_l) / (a_l + a_r), 0, 1)
    x_b = (1 - t) ** 2 * (-a_l) + 2 * t * (1 - t) * 0 + t**2 * a_r
    # invert x_b(t) numerically by interpolation
    tt = np.linspace(0, 1, 2001)
    xb = (1 - tt) ** 2 * (-a_l) + tt**2 * a_r
    zb = (1 - tt) ** 2 * (H - hc) + 2 * tt * (1 - tt) * H + tt**2 * (H - hc)
    prof = np.where(in_cap, np.interp(dx, xb, zb), prof)
    del t, x_b
    # smoothed toe: blend into the plate over `toe` of the height
    ht = toe * H
    prof = np.where(prof < ht, ht * np.exp((prof - ht) / ht), prof)
    ys = (np.arange(Hh) + 0.5) / ss
    zpix = base - ys
    fine = (zpix[:, None] <= prof[None, :]) & (zpix[:, None] >= 0)
    fine = fine.astype(np.uint8)
    if rough_px > 0:
        for sign, tt_, ww in ((-1, tl, wl), (1, tr, wr)):
            n = int(ww * 1.2 / max(rough_px, 1) * 2)
            dd = rng.uniform(0.0, ww, n)  # all along the flank, so any fit band sees the same roughness
            cx = xc + sign * dd
            cz = H - dd * tt_
            rad = rng.uniform(0.3, 1.0, n) * rough_px
            add = rng.random(n) < 0.5
            for x_, z_, r_, a_ in zip(cx, cz, rad, add):
                cv2.circle(fine, (int(x_ * ss), int((base - z_) * ss)), int(r_ * ss), int(a_), -1)
    alpha = cv2.resize(fine.astype(np.float32), (w, h), interpolation=cv2.INTER_AREA)[..., None]
    heap = np.array(heap_bgr, float)[None, None, :] * np.ones((h, w, 1))
    if texture:
        tex = cv2.GaussianBlur(rng.standard_normal((h, w)), (0, 0), 2.0)
        heap *= (1 + texture * tex / (tex.std() + 1e-9))[..., None]
    img = alpha * heap + (1 - alpha) * np.array(bg_bgr, float)[None, None, :]
    plate_w = 0
    if plate_bgr is not None:
        plate_w = int(round(plate_width * (wl + wr)))
        x0 = int(round(xc - plate_width * 0.5 * (wl + wr) - 0.5 * (wr - wl) * 0))
        x0 = int(round(xc - 0.5 * plate_w))
        img[base: base + plate_px, max(0, x0): x0 + plate_w] = plate_bgr
    if lighting:
        ang = rng.uniform(0, 2 * math.pi)
        Y, X = np.mgrid[0:h, 0:w]
        xn, yn = 2 * X / w - 1, 2 * Y / h - 1
        field = (1 + lighting * (math.cos(ang) * xn + math.sin(ang) * yn) / 2) * (1 - 0.25 * lighting * (xn**2 + yn**2))
        img *= field[..., None]
    if blur:
        img = cv2.GaussianBlur(img, (0, 0), blur)
    if noise:
        img += rng.normal(0, noise * 255, img.shape)
    cv2.imwrite(str(path), np.clip(img, 0, 255).astype(np.uint8))
    return plate_w
