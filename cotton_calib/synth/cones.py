"""Stem heaps whose true cone is known, for checking the heap measurement.

A heap is built by hand, not by the solver: stems of the case's size range fill a right circular cone of a
chosen angle, the surface layer lies tangent to the cone (so the envelope of the stems is the cone, rough on
the scale of one stem), and an optional skirt of single stems lies on the plate beyond the toe, as stems that
rolled off a real heap do. Measuring such a heap through the same path as a simulated one (``particles`` for
sphere clumps, ``bodies`` for superquadrics) says how far the estimator is off on heaps of a given size and
angle, which no simulation can (its true angle is unknown).

Examples
--------
>>> heap = cone_heap(32.0, 300, seed=1)
>>> heap.angle_deg, len(heap.centres) > 300
(32.0, True)
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class StemBodies:
    """Rigid cylindrical stems: centres (n, 3) m, unit axes (n, 3), diameters and lengths (n,) m."""

    centres: np.ndarray
    axes: np.ndarray
    diameters: np.ndarray
    lengths: np.ndarray

    def __len__(self) -> int:
        return int(len(self.centres))


@dataclass(frozen=True)
class ConeHeap(StemBodies):
    """A hand-built heap: its stems, and the cone they were placed on (apex height, base radius)."""

    angle_deg: float = math.nan
    height_m: float = math.nan
    base_radius_m: float = math.nan
    n_skirt: int = 0


def _random_axes(rng, n: int) -> np.ndarray:
    v = rng.normal(size=(n, 3))
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def _tangent_axes(rng, normals: np.ndarray) -> np.ndarray:
    """Random unit vectors perpendicular to each normal (a stem lying flat on a surface)."""
    v = _random_axes(rng, len(normals))
    v -= np.sum(v * normals, axis=1, keepdims=True) * normals
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def cone_heap(angle_deg: float, n_stems: int, *, seed: int = 0, diameter: tuple[float, float] = (0.005, 0.015),
              length: tuple[float, float] = (0.010, 0.020), packing: float = 0.45, skirt_fraction: float = 0.04,
              skirt_width: float = 2.0, centre_xy: tuple[float, float] = (0.0, 0.0)) -> ConeHeap:
    """A cone of ``n_stems`` stems (diameters and lengths uniform in the ranges, m) at ``angle_deg``.

    The cone's volume holds the stems at ``packing`` (solid fraction); its interior stems are randomly
    oriented and kept half a stem below the surface, its surface layer lies tangent to the cone with its
    outer side on it, one stem per patch of the surface. ``skirt_fraction`` × n more stems lie flat on the
    plate within ``skirt_width`` mean stem lengths beyond the toe (density falling off linearly).
    """
    if not 0 < angle_deg < 90:
        raise ValueError(f"angle_deg = {angle_deg!r}; allowed: 0 < angle < 90")
    rng = np.random.default_rng(seed)
    tan = math.tan(math.radians(angle_deg))
    d_mean, l_mean = float(np.mean(diameter)), float(np.mean(length))
    e_d2 = (diameter[1] ** 3 - diameter[0] ** 3) / (3 * (diameter[1] - diameter[0])) if diameter[1] > diameter[0] \
        else diameter[0] ** 2
    v_stem = math.pi / 4 * e_d2 * l_mean
    vol = n_stems * v_stem / packing
    radius = (3 * vol / (math.pi * tan)) ** (1 / 3)
    height = radius * tan
    sin, cos = math.sin(math.radians(angle_deg)), math.cos(math.radians(angle_deg))

    def draw_sizes(n):
        return rng.uniform(*diameter, n), rng.uniform(*length, n)

    # surface layer: one stem per (l_mean x d_mean) patch of the lateral surface
    slant = math.hypot(radius, height)
    n_surf = int(round(math.pi * radius * slant / (l_mean * d_mean)))
    # uniform on the lateral surface: r ∝ sqrt(u)
    r_s = radius * np.sqrt(rng.random(n_surf))
    phi = rng.uniform(0, 2 * math.pi, n_surf)
    d_s, l_s = draw_sizes(n_surf)
    normal = np.column_stack([sin * np.cos(phi), sin * np.sin(phi), np.full(n_surf, cos)])
    on_cone = np.column_stack([r_s * np.cos(phi), r_s * np.sin(phi), height - r_s * tan])
    c_s = on_cone - 0.5 * d_s[:, None] * normal  # outer side of the stem on the cone
    a_s = _tangent_axes(rng, normal)
    keep = c_s[:, 2] >= 0.5 * d_s  # none below the plate
    c_s, a_s, d_s, l_s = c_s[keep], a_s[keep], d_s[keep], l_s[keep]

    # interior: the rest of the stems, uniform in the cone shrunk by half a stem
    n_in = max(0, n_stems - len(c_s))
    pts = []
    depth = 0.5 * l_mean
    while sum(len(p) for p in pts) < n_in:
        m = 4 * n_in + 100
        p = np.column_stack([rng.uniform(-radius, radius, m), rng.uniform(-radius, radius, m),
                             rng.uniform(0, height, m)])
        r = np.hypot(p[:, 0], p[:, 1])
        inside = (height - r * tan - p[:, 2]) * cos >= depth
        pts.append(p[inside])
    c_i = np.concatenate(pts)[:n_in] if n_in else np.zeros((0, 3))
    d_i, l_i = draw_sizes(len(c_i))
    c_i[:, 2] = np.maximum(c_i[:, 2], 0.5 * d_i)
    a_i = _random_axes(rng, len(c_i))

    # skirt: single stems flat on the plate beyond the toe
    n_sk = int(round(skirt_fraction * n_stems))
    w = skirt_width * l_mean
    r_k = radius + w * (1 - np.sqrt(1 - rng.random(n_sk)))  # density falling linearly to zero at w
    phi_k = rng.uniform(0, 2 * math.pi, n_sk)
    d_k, l_k = draw_sizes(n_sk)
    c_k = np.column_stack([r_k * np.cos(phi_k), r_k * np.sin(phi_k), 0.5 * d_k])
    a_k = _tangent_axes(rng, np.tile([0.0, 0.0, 1.0], (n_sk, 1)))

    centres = np.concatenate([c_s, c_i, c_k]) + np.array([*centre_xy, 0.0])
    return ConeHeap(centres, np.concatenate([a_s, a_i, a_k]), np.concatenate([d_s, d_i, d_k]),
                    np.concatenate([l_s, l_i, l_k]), float(angle_deg), float(height), float(radius), n_sk)


def _frame(axis: np.ndarray) -> np.ndarray:
    """Rotation matrix taking x to ``axis`` (columns: axis, two perpendicular unit vectors)."""
    a = axis / np.linalg.norm(axis)
    t = np.array([0.0, 0.0, 1.0]) if abs(a[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    b = np.cross(a, t)
    b /= np.linalg.norm(b)
    return np.column_stack([a, b, np.cross(a, b)])


def as_spheres(bodies: StemBodies, sphere_fn) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Sphere clumps of the stems: ``sphere_fn(d, L)`` gives one stem's (k, 4) spheres along x.

    Returns positions (m, 3), radii (m,), body index (m,) — what a multisphere dump holds.
    """
    pos, rad, body = [], [], []
    for i in range(len(bodies)):
        s = sphere_fn(float(bodies.diameters[i]), float(bodies.lengths[i]))
        rot = _frame(bodies.axes[i])
        pos.append(s[:, :3] @ rot.T + bodies.centres[i])
        rad.append(s[:, 3])
        body.append(np.full(len(s), i))
    return np.concatenate(pos), np.concatenate(rad), np.concatenate(body)


def as_superquadrics(bodies: StemBodies, blockiness: tuple[float, float] = (8.0, 2.0)):
    """The stems as superquadric bodies (:class:`cotton_calib.measure.bodies.BodyHeap`), axis along each stem."""
    from ..measure.bodies import BodyHeap
    from ..measure.superquadric import quaternion_from_axis

    n = len(bodies)
    shapes = np.column_stack([bodies.diameters / 2, bodies.diameters / 2, bodies.lengths / 2])
    return BodyHeap(np.asarray(bodies.centres, float), quaternion_from_axis(bodies.axes), shapes,
                    np.tile(np.asarray(blockiness, float), (n, 1)))
