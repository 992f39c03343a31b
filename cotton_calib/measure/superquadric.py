"""Superquadric stems: geometry of one body (volume, inertia, surface) in LIGGGHTS' convention.

LIGGGHTS' superquadric (``atom_style superquadric``) is the convex body

    f(x, y, z) = (|x/a|^n2 + |y/b|^n2)^(n1/n2) + |z/c|^n1 − 1 ≤ 0

in its own frame, rotated into the world by the quaternion (quat1 … quat4) = (w, x, y, z). A stem of
diameter d and length L is a = b = d/2, c = L/2 with n2 = 2 (round cross-section) and n1 large (flat ends).
Volume and inertia are computed here by quadrature over the body's cross-sections, independently of
LIGGGHTS' closed forms, so a test can hold one against the other.

Examples
--------
>>> v = volume(0.005, 0.005, 0.01, 2.0, 2.0)   # a sphere-like ellipsoid: 4/3 π a b c
>>> round(v / (4 / 3 * 3.141592653589793 * 0.005 * 0.005 * 0.01), 6)
1.0
"""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np
from scipy.integrate import quad


@lru_cache(maxsize=256)
def _section_moments(n2: float) -> tuple[float, float]:
    """Area and ∫u² dA of the unit superellipse |u|^n2 + |v|^n2 ≤ 1."""
    half = lambda u: (1.0 - abs(u) ** n2) ** (1.0 / n2)  # noqa: E731
    area = quad(lambda u: 2 * half(u), -1, 1)[0]
    m2 = quad(lambda u: 2 * u * u * half(u), -1, 1)[0]
    return area, m2


def _profile_integral(n1: float, c: float, power: float, z_power: float = 0.0) -> float:
    """∫ s(z)^power z^z_power dz over −c…c, s(z) = (1 − |z/c|^n1)^(1/n1) the cross-section scale."""
    return quad(lambda z: (1.0 - abs(z / c) ** n1) ** (power / n1) * z ** z_power, -c, c, limit=200)[0]


@lru_cache(maxsize=1024)
def volume(a: float, b: float, c: float, n1: float, n2: float) -> float:
    """Volume (m³) of the superquadric with semi-axes a, b, c and blockiness n1, n2."""
    area, _ = _section_moments(n2)
    return a * b * area * _profile_integral(n1, c, 2.0)


@lru_cache(maxsize=1024)
def inertia(a: float, b: float, c: float, n1: float, n2: float, density: float = 1.0) -> np.ndarray:
    """Principal moments (Ixx, Iyy, Izz) in kg m² about the centre, in the body frame (z = stem axis)."""
    area, m2 = _section_moments(n2)
    s4 = _profile_integral(n1, c, 4.0)
    xx = a**3 * b * m2 * s4  # ∫ x² dV
    yy = a * b**3 * m2 * s4
    zz = a * b * area * _profile_integral(n1, c, 2.0, 2.0)
    return density * np.array([yy + zz, xx + zz, xx + yy])


def rotation_matrices(quats: np.ndarray) -> np.ndarray:
    """(n, 3, 3) rotation matrices (body → world) of unit quaternions (n, 4) given as (w, x, y, z)."""
    q = np.asarray(quats, float).reshape(-1, 4)
    q = q / np.linalg.norm(q, axis=1, keepdims=True)
    w, x, y, z = q.T
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], axis=1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], axis=1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], axis=1),
    ], axis=1)


def _signed_pow(v: np.ndarray, e: float) -> np.ndarray:
    return np.sign(v) * np.abs(v) ** e


@lru_cache(maxsize=64)
def unit_surface(n1: float, n2: float, n_eta: int = 17, n_omega: int = 24) -> np.ndarray:
    """Points (k, 3) on the surface of the unit-semi-axis superquadric (parametric form, poles included).

    Scaled by (a, b, c) they lie on the body's surface; the grid is denser towards the rims of flat ends,
    where the outline turns.
    """
    e1, e2 = 2.0 / n1, 2.0 / n2
    eta = np.linspace(-math.pi / 2, math.pi / 2, n_eta)
    omega = np.linspace(-math.pi, math.pi, n_omega, endpoint=False)
    et, om = np.meshgrid(eta, omega, indexing="ij")
    ce = _signed_pow(np.cos(et), e1)
    x = ce * _signed_pow(np.cos(om), e2)
    y = ce * _signed_pow(np.sin(om), e2)
    z = _signed_pow(np.sin(et), e1)
    pts = np.stack([x.ravel(), y.ravel(), z.ravel()], axis=1)
    return np.unique(np.round(pts, 12), axis=0)


def surface_points(centres: np.ndarray, quats: np.ndarray, shapes: np.ndarray, blockiness: np.ndarray,
                   n_eta: int = 17, n_omega: int = 24) -> np.ndarray:
    """World coordinates (n, k, 3) of surface points of n bodies (shapes (n, 3) = a b c, blockiness (n, 2))."""
    centres = np.asarray(centres, float).reshape(-1, 3)
    shapes = np.asarray(shapes, float).reshape(-1, 3)
    blk = np.asarray(blockiness, float).reshape(-1, 2)
    rot = rotation_matrices(quats)
    out = None
    for key in {(float(n1), float(n2)) for n1, n2 in blk}:
        sel = np.flatnonzero((blk[:, 0] == key[0]) & (blk[:, 1] == key[1]))
        unit = unit_surface(*key, n_eta, n_omega)
        if out is None:
            out = np.empty((len(centres), len(unit), 3))
        local = unit[None, :, :] * shapes[sel, None, :]
        out[sel] = np.einsum("nij,nkj->nki", rot[sel], local) + centres[sel, None, :]
    return out if out is not None else np.zeros((0, 0, 3))


def inside(points: np.ndarray, centre: np.ndarray, quat: np.ndarray, shape: np.ndarray, blockiness,
           tol: float = 0.0) -> np.ndarray:
    """Mask of ``points`` (m, 3) inside one body grown by ``tol`` metres (its shape function ≤ 0)."""
    rot = rotation_matrices(quat)[0]
    local = (np.asarray(points, float) - centre) @ rot
    a, b, c = np.asarray(shape, float) + tol
    n1, n2 = blockiness
    f = (np.abs(local[:, 0] / a) ** n2 + np.abs(local[:, 1] / b) ** n2) ** (n1 / n2) + np.abs(local[:, 2] / c) ** n1
    return f <= 1.0


def quaternion_from_axis(axes: np.ndarray) -> np.ndarray:
    """Quaternions (n, 4) rotating the body z axis onto each unit vector of ``axes`` (n, 3)."""
    v = np.asarray(axes, float).reshape(-1, 3)
    v = v / np.linalg.norm(v, axis=1, keepdims=True)
    z = np.array([0.0, 0.0, 1.0])
    cross = np.cross(np.broadcast_to(z, v.shape), v)
    dot = v @ z
    q = np.column_stack([1.0 + dot, cross])
    flip = dot < -1 + 1e-12  # antiparallel: a half turn about x
    q[flip] = [0.0, 1.0, 0.0, 0.0]
    return q / np.linalg.norm(q, axis=1, keepdims=True)
