"""A heap of superquadric stems as the measurement sees it: which bodies rest on the plate, their outlines.

The same measuring path as for sphere clumps (``particles.measure_heap``) needs four things of a heap: which
bodies rest on the plate through contacts, its axis, a length scale, and side images. Here each body is drawn
with its true outline: a superquadric is convex, so its projection onto the image plane is the convex hull of
its projected surface points, filled as one polygon (a silhouette); a slab view draws the hull of the body's
points that lie inside the slab (surface points and inner shells of them, so a thin cut through a thick stem
is drawn too). Contacts are found with the bodies' own shape function: two bodies touch when a surface point of
one lies inside the other grown by the contact tolerance.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import cv2
import numpy as np

from . import superquadric as sq
from ..errors import MeasureError
from .heap import HeapImage

#: contact tolerance as a fraction of the smallest semi-axis of the heap's bodies (cf. particles.CONTACT_TOL)
CONTACT_TOL = 0.1
#: inner shells (fractions of the body's size) sampled for slab views, besides the surface itself
SHELLS = (1.0, 0.75, 0.5, 0.25)


@dataclass(frozen=True)
class BodyHeap:
    """Superquadric bodies: centres (n, 3) m, quaternions (n, 4) (w, x, y, z), shapes (n, 3) = semi-axes
    a b c (m), blockiness (n, 2), masses (n,) kg (NaN where unknown)."""

    centres: np.ndarray
    quats: np.ndarray
    shapes: np.ndarray
    blockiness: np.ndarray
    masses: np.ndarray | None = None
    _points: np.ndarray | None = field(default=None, repr=False, compare=False)

    @classmethod
    def from_snapshot(cls, snap) -> "BodyHeap":
        """From a dump snapshot (``cotton_calib.measure.dumps.Snapshot``) holding the superquadric columns."""
        c = snap.columns
        need = ("shapex", "shapey", "shapez", "quat1", "quat2", "quat3", "quat4", "blockiness1", "blockiness2")
        missing = [k for k in need if k not in c]
        if missing:
            raise MeasureError(f"{snap.path}: superquadric dump lacks columns {missing}")
        shapes = np.column_stack([c["shapex"], c["shapey"], c["shapez"]])
        quats = np.column_stack([c["quat1"], c["quat2"], c["quat3"], c["quat4"]])
        blk = np.column_stack([c["blockiness1"], c["blockiness2"]])
        if not (np.all(np.isfinite(shapes)) and np.all(shapes > 0) and np.all(blk >= 2)
                and np.all(np.linalg.norm(quats, axis=1) > 0)):
            raise MeasureError(f"{snap.path}: superquadric shapes must be > 0, blockiness >= 2 and quaternions "
                               f"non-zero")
        masses = c.get("mass")
        return cls(np.asarray(snap.positions, float), quats, shapes, blk,
                   None if masses is None else np.asarray(masses, float))

    def __len__(self) -> int:
        return len(self.centres)

    @property
    def points(self) -> np.ndarray:
        """Surface points (n, k, 3) of every body (computed once)."""
        if self._points is None:
            object.__setattr__(self, "_points", sq.surface_points(self.centres, self.quats, self.shapes,
                                                                  self.blockiness))
        return self._points

    def subset(self, mask: np.ndarray) -> "BodyHeap":
        m = np.asarray(mask, bool)
        return BodyHeap(self.centres[m], self.quats[m], self.shapes[m], self.blockiness[m],
                        None if self.masses is None else self.masses[m],
                        None if self._points is None else self._points[m])

    # ----------------------------------------------------------------------------- what the path needs
    @property
    def scale(self) -> float:
        """Median smallest semi-axis (m): half the thickness of a stem lying on the plate."""
        return float(np.median(self.shapes.min(axis=1)))

    @property
    def top(self) -> float:
        return float(self.points[:, :, 2].max())

    @property
    def volumes(self) -> np.ndarray:
        return np.array([sq.volume(*s, *b) for s, b in zip(map(tuple, self.shapes), map(tuple, self.blockiness))])

    def axis(self) -> tuple[float, float]:
        """Volume-weighted centre of the bodies within the 90 % radius of their median position."""
        xy = self.centres[:, :2]
        med = np.median(xy, axis=0)
        d = np.hypot(*(xy - med).T)
        near = d <= np.quantile(d, 0.9) if len(d) > 10 else np.ones(len(d), bool)
        w = self.volumes[near]
        c = (xy[near] * w[:, None]).sum(axis=0) / w.sum()
        return float(c[0]), float(c[1])

    def resting(self, tol_fraction: float = CONTACT_TOL) -> np.ndarray:
        """Mask of the bodies resting on the plate z = 0 through a chain of contacts."""
        from scipy.sparse import coo_matrix
        from scipy.sparse.csgraph import connected_components
        from scipy.spatial import cKDTree

        n = len(self)
        tol = tol_fraction * float(self.shapes.min())
        pts = self.points
        bound = np.linalg.norm(self.shapes, axis=1)  # encloses a body of any blockiness
        pairs = cKDTree(self.centres).query_pairs(2 * float(bound.max()) + tol, output_type="ndarray")
        touching = []
        for i, j in pairs:
            if np.linalg.norm(self.centres[i] - self.centres[j]) > bound[i] + bound[j] + tol:
                continue
            if (sq.inside(pts[i], self.centres[j], self.quats[j], self.shapes[j], self.blockiness[j], tol).any()
                    or sq.inside(pts[j], self.centres[i], self.quats[i], self.shapes[i], self.blockiness[i],
                                 tol).any()):
                touching.append((i, j))
        t = np.array(touching, dtype=np.int64).reshape(-1, 2)
        g = coo_matrix((np.ones(len(t)), (t[:, 0], t[:, 1])), shape=(n, n))
        _, label = connected_components(g, directed=False)
        on = pts[:, :, 2].min(axis=1) < tol
        return np.isin(label, np.unique(label[on]))

    def below_plate(self) -> np.ndarray:
        """Bodies wholly below the plate's plane (fallen past its edge)."""
        return self.points[:, :, 2].max(axis=1) < -CONTACT_TOL * float(self.shapes.min())

    def mass(self) -> float:
        """Mass (kg) of the bodies resting on the plate, not below it (what a balance under the plate reads)."""
        if self.masses is None or not np.all(np.isfinite(self.masses)):
            return math.nan
        keep = self.resting() & ~self.below_plate()
        return float(self.masses[keep].sum())

    def render(self, axis_xy: tuple[float, float], azimuth_deg: float, pixel_size: float,
               slab_thickness: float | None = None, cull: bool = True) -> HeapImage:
        """Side image in the vertical plane through the axis at ``azimuth_deg`` (see ``particles.render_view``):
        every body's outline filled (silhouette), or the part of it inside the slab |d| ≤ t/2."""
        th = math.radians(azimuth_deg)
        cos, sin = math.cos(th), math.sin(th)
        pts = self.points
        if slab_thickness is not None:
            rel = pts - self.centres[:, None, :]
            pts = np.concatenate([self.centres[:, None, :] + s * rel for s in SHELLS]
                                 + [self.centres[:, None, :]], axis=1)
        dx, dy = pts[..., 0] - axis_xy[0], pts[..., 1] - axis_xy[1]
        u = dx * cos + dy * sin
        z = pts[..., 2]
        keep = None
        source = "silhouette"
        if slab_thickness is not None:
            keep = np.abs(-dx * sin + dy * cos) <= 0.5 * slab_thickness
            source = "slab"
            if not keep.any():
                raise MeasureError(f"slab at azimuth {azimuth_deg:g} deg: no bodies in the view")
        p = pixel_size
        pad = 2 * p
        uu = u if keep is None else u[keep]
        zz = z if keep is None else z[keep]
        x0 = math.floor(float(uu.min()) / p) * p - pad
        x1 = float(uu.max()) + pad
        z_top = math.ceil(float(zz.max()) / p) * p + pad
        z_bot = min(0.0, float(zz.min())) - pad
        shape = (int(math.ceil((z_top - z_bot) / p)), int(math.ceil((x1 - x0) / p)))
        img = np.zeros(shape, np.uint8)
        f = 16
        cols = np.round(((u - x0) / p - 0.5) * f).astype(np.int32)
        rows = np.round(((z_top - z) / p - 0.5) * f).astype(np.int32)
        order = range(len(u))
        if cull and keep is None and len(u) > 200:  # bodies hidden deep inside cannot reach the outline
            from .heap import cull_hidden
            top = z.max(axis=1)
            half = 0.5 * (z.max(axis=1) - z.min(axis=1))
            order = np.flatnonzero(cull_hidden(u.mean(axis=1), top, float(half.max()),
                                               max(float(np.median(half)), p)))
        for i in order:
            sel = slice(None) if keep is None else keep[i]
            c, r = cols[i][sel], rows[i][sel]
            if len(c) == 0:
                continue
            if len(c) < 3:
                img[np.clip(r // f, 0, shape[0] - 1), np.clip(c // f, 0, shape[1] - 1)] = 1
                continue
            hull = cv2.convexHull(np.column_stack([c, r]).astype(np.int32))
            cv2.fillConvexPoly(img, hull, 1, cv2.LINE_8, 4)
        return HeapImage(img, p, x0, z_top, source, float(azimuth_deg), True)
