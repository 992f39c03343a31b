"""Geometry of a chopped cotton stem: a multisphere clump, or one superquadric body.

A stem is a cylinder (diameter ``d``, length ``L``) built from unequal spheres, like the paper's basic stem
(10 mm × 20 mm, 494 skin spheres of 1 mm and 108 core spheres of 2 mm): rings of small *skin* spheres
tangent to the cylinder's mantle and end faces, around larger *core* spheres along the axis (xylem/pith).

LIGGGHTS gives a body the mass ``density × volume of the sphere union``; the union is smaller than the
cylinder, so :func:`stem_template` measures the union by Monte Carlo and returns the template density that
makes the body's mass equal to the cylinder's (``Material.correct_density``).

Examples
--------
>>> t = stem_template(0.010, 0.020, skin_radius=0.0025, core_radius=0.0035)
>>> t.spheres.shape[1]
4
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..measure import superquadric
from ..case import Stems
from ..measure.particles import body_fingerprints


@dataclass(frozen=True)
class StemTemplate:
    """One size class: spheres ``(n, 4)`` = x y z r in metres, axis along x, centred at the origin."""

    diameter: float
    length: float
    spheres: np.ndarray
    union_volume: float  # m3, Monte Carlo volume of the sphere union
    union_inertia: np.ndarray  # (3, 3) kg m2 per unit density, of the union about its centre of mass
    fraction: float = 1.0  # number fraction of this class in the distribution

    @property
    def n_spheres(self) -> int:
        return int(self.spheres.shape[0])

    @property
    def cylinder_volume(self) -> float:
        return math.pi * self.diameter**2 / 4.0 * self.length

    def density_for(self, density: float) -> float:
        """Template density giving the body the cylinder's mass (``density × cylinder volume``)."""
        return density * self.cylinder_volume / self.union_volume

    @property
    def fingerprint(self) -> tuple[float, float]:
        """(sum of the sphere radii, RMS distance of the sphere centres from their centroid), m: what tells a
        body of this class from one of another class with the same sphere count (thicker, or longer), and can
        be read off a dump whatever the body's orientation (:func:`cotton_calib.measure.particles.heap_mass`)."""
        rsum, spread = body_fingerprints(self.spheres[:, :3], self.spheres[:, 3], np.zeros(self.n_spheres, int))[0]
        return float(rsum), float(spread)

    @property
    def min_radius(self) -> float:
        return float(self.spheres[:, 3].min())

    @property
    def bounding_radius(self) -> float:
        """Radius of the sphere around the origin enclosing every sphere (for insertion spacing)."""
        return float(np.max(np.linalg.norm(self.spheres[:, :3], axis=1) + self.spheres[:, 3]))


@dataclass(frozen=True)
class SuperquadricClass:
    """One size class of superquadric stems: semi-axes d/2, d/2, L/2 (axis along the body's z) and
    blockiness (n1 ends, n2 cross-section). Attribute names follow :class:`StemTemplate` where they mean
    the same (the body's volume is ``union_volume``; one body is one particle)."""

    diameter: float
    length: float
    blockiness: tuple[float, float]
    fraction: float = 1.0
    n_spheres: int = 1

    @property
    def shape(self) -> tuple[float, float, float]:
        return (self.diameter / 2.0, self.diameter / 2.0, self.length / 2.0)

    @property
    def union_volume(self) -> float:
        return superquadric.volume(*self.shape, *self.blockiness)

    @property
    def cylinder_volume(self) -> float:
        return math.pi * self.diameter**2 / 4.0 * self.length

    def density_for(self, density: float) -> float:
        """Template density giving the body the cylinder's mass (``density × cylinder volume``)."""
        return density * self.cylinder_volume / self.union_volume

    def inertia(self, density: float) -> np.ndarray:
        """Principal moments (kg m²) of the body at ``density``, body frame (z = stem axis)."""
        return superquadric.inertia(*self.shape, *self.blockiness, density)

    @property
    def min_radius(self) -> float:
        """Smallest semi-axis: the length scale of the Rayleigh timestep."""
        return float(min(self.shape))

    @property
    def bounding_radius(self) -> float:
        a, _, c = self.shape
        return float(math.hypot(a, c))

    @property
    def fingerprint(self) -> tuple[float, float]:
        return self.shape[0], self.shape[2]


def superquadric_classes(stems: Stems) -> list[SuperquadricClass]:
    """The case's superquadric size classes: the same diameters, lengths and fractions as
    :func:`size_classes` gives multisphere stems, each one superquadric body."""
    ds, ls = _class_scales(stems)
    n = len(ds)
    return [SuperquadricClass(stems.diameter * a, stems.length * b, tuple(map(float, stems.blockiness)), 1.0 / n)
            for a, b in zip(ds, ls)]


def cylinder_inertia(diameter: float, length: float, mass: float) -> np.ndarray:
    """Principal inertia tensor of a solid cylinder with its axis along x."""
    r = diameter / 2.0
    ia = 0.5 * mass * r**2
    it = mass * (3 * r**2 + length**2) / 12.0
    return np.diag([ia, it, it])


def _ring_count(ring_radius: float, spacing: float) -> int:
    if ring_radius <= 1e-12:
        return 1
    return max(3, int(math.ceil(2 * math.pi * ring_radius / spacing)))


def _axial_positions(half_length: float, inset: float, spacing: float) -> np.ndarray:
    """Evenly spaced positions in [-half_length + inset, half_length - inset] at most ``spacing`` apart."""
    span = 2 * (half_length - inset)
    if span <= 1e-12:
        return np.array([0.0])
    n = int(math.ceil(span / spacing)) + 1
    return np.linspace(-span / 2, span / 2, n)


def stem_spheres(diameter: float, length: float, skin_radius: float, core_radius: float,
                 curvature: float = 0.0, overlap: float = 0.5) -> np.ndarray:
    """Sphere centres and radii ``(n, 4)`` of one stem; axis along x, centre at the origin.

    Skin spheres (radius ``skin_radius``, capped at the stem radius) sit tangent to the mantle in rings and
    on the end faces; core spheres (``core_radius``, capped so they stay inside) fill the axis. Neighbours
    overlap by ``overlap`` × radius (0 = touching), which sets the surface roughness. ``curvature`` (1/m)
    bends the axis into an arc in the x–y plane.
    """
    R, half = diameter / 2.0, length / 2.0
    rs = min(skin_radius, R, half)
    step_s = 2 * rs * (1 - overlap / 2)
    pts: list[tuple[float, float, float, float]] = []
    ring_r = R - rs
    if ring_r < 0.25 * rs:  # too thin for a ring: a chain of skin spheres on the axis
        for x in _axial_positions(half, rs, step_s):
            pts.append((x, 0.0, 0.0, rs))
    else:
        n_phi = _ring_count(ring_r, step_s)
        for k, x in enumerate(_axial_positions(half, rs, step_s)):
            phase = (k % 2) * math.pi / n_phi  # staggered rings: denser, smoother mantle
            for j in range(n_phi):
                a = phase + 2 * math.pi * j / n_phi
                pts.append((x, ring_r * math.cos(a), ring_r * math.sin(a), rs))
        # end faces: concentric rings of skin spheres inside the mantle ring
        for x in (-(half - rs), half - rs):
            rr = ring_r - step_s
            while rr > 0.5 * step_s:
                n_e = _ring_count(rr, step_s)
                for j in range(n_e):
                    a = 2 * math.pi * j / n_e
                    pts.append((x, rr * math.cos(a), rr * math.sin(a), rs))
                rr -= step_s
            pts.append((x, 0.0, 0.0, rs))
        # core: spheres along the axis, as large as fits inside the skin
        rc = min(core_radius, R - rs * 0.5, half)
        if rc > rs * 0.5:
            step_c = 2 * rc * (1 - overlap / 2)
            core_ring = max(0.0, R - rs - rc)
            for x in _axial_positions(half, rc, step_c):
                if core_ring < 0.5 * rc:
                    pts.append((x, 0.0, 0.0, rc))
                else:
                    n_c = _ring_count(core_ring, step_c)
                    for j in range(n_c):
                        a = 2 * math.pi * j / n_c
                        pts.append((x, core_ring * math.cos(a), core_ring * math.sin(a), rc))
    out = np.array(pts, dtype=float)
    if curvature > 0:
        out = _bend(out, curvature)
    return out


def _bend(spheres: np.ndarray, curvature: float) -> np.ndarray:
    """Map the straight axis (x) onto an arc of radius 1/curvature in the x–y plane, then re-centre."""
    rho = 1.0 / curvature
    x, y, z, r = spheres.T
    theta = x / rho
    nx = (rho - y) * np.sin(theta)
    ny = rho - (rho - y) * np.cos(theta)
    out = np.column_stack([nx, ny, z, r])
    return out


def union_properties(spheres: np.ndarray, n_samples: int = 400_000, seed: int = 12345):
    """Monte Carlo volume, centre of mass and inertia (per unit density) of a union of spheres.

    Returns ``(volume, com (3,), inertia (3, 3))``; the relative error of the volume is about
    ``1/sqrt(n_samples × fill)``.
    """
    rng = np.random.default_rng(seed)
    lo = (spheres[:, :3] - spheres[:, 3:4]).min(axis=0)
    hi = (spheres[:, :3] + spheres[:, 3:4]).max(axis=0)
    box = float(np.prod(hi - lo))
    inside_pts = []
    count = 0
    chunk = 50_000
    for start in range(0, n_samples, chunk):
        m = min(chunk, n_samples - start)
        p = lo + (hi - lo) * rng.random((m, 3))
        d2 = ((p[:, None, :] - spheres[None, :, :3]) ** 2).sum(axis=2)
        inside = (d2 <= spheres[None, :, 3] ** 2).any(axis=1)
        inside_pts.append(p[inside])
        count += m
    pts = np.concatenate(inside_pts)
    vol = box * len(pts) / count
    com = pts.mean(axis=0)
    q = pts - com
    w = vol / len(pts)  # volume per sample (unit density)
    r2 = (q**2).sum(axis=1)
    inertia = w * (np.eye(3) * r2.sum() - q.T @ q)
    return vol, com, inertia


def stem_template(diameter: float, length: float, skin_radius: float, core_radius: float,
                  curvature: float = 0.0, fraction: float = 1.0, n_samples: int = 400_000) -> StemTemplate:
    """Build one size class with its union volume and inertia measured."""
    s = stem_spheres(diameter, length, skin_radius, core_radius, curvature)
    vol, com, inertia = union_properties(s, n_samples=n_samples)
    s = s.copy()
    s[:, :3] -= com  # LIGGGHTS recomputes the centre of mass; keep the file centred anyway
    return StemTemplate(diameter, length, s, vol, inertia, fraction)


def _class_scales(stems: Stems) -> tuple[np.ndarray, np.ndarray]:
    """Diameter and length scales of the size classes (see :func:`size_classes`)."""
    n = stems.size_classes
    if n == 1:
        return np.array([np.mean(stems.diameter_scale)]), np.array([np.mean(stems.length_scale)])
    ds = np.linspace(*stems.diameter_scale, n)
    ls = np.linspace(*stems.length_scale, n)
    return ds, ls[np.random.default_rng(7).permutation(n)]


def size_classes(stems: Stems, n_samples: int = 200_000) -> list[StemTemplate]:
    """The case's size classes: diameters and lengths spread over the scale ranges, equal number fractions.

    Class ``i`` of ``n`` takes the diameter scale at the ``i``-th of ``n`` evenly spaced points of
    ``diameter_scale`` and the length scale at a reversed-and-shuffled (fixed) point of ``length_scale``,
    so both ranges are covered from end to end and thin stems are not always short.
    """
    ds, ls = _class_scales(stems)
    n = len(ds)
    return [
        stem_template(stems.diameter * a, stems.length * b, stems.skin_radius, stems.core_radius,
                      stems.curvature, fraction=1.0 / n, n_samples=n_samples)
        for a, b in zip(ds, ls)
    ]


def write_sphere_file(template: StemTemplate, path) -> None:
    """Write ``x y z r`` lines (metres) for ``fix particletemplate/multisphere ... spheres file``."""
    with open(path, "w") as fh:
        fh.write(f"# stem d={template.diameter:.6g} m L={template.length:.6g} m, {template.n_spheres} spheres\n")
        for x, y, z, r in template.spheres:
            fh.write(f"{x:.8e} {y:.8e} {z:.8e} {r:.8e}\n")
