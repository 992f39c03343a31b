"""ParaView files of superquadric heaps, written from the final dump.

LIGGGHTS' own VTK dump needs the VTK libraries, which the superquadric build leaves out; this writes the same
information in the legacy VTK format ParaView (and VisIt) read without plug-ins: every body as its true,
triangulated surface (an ``UNSTRUCTURED_GRID`` of triangles), with the body id, size class volume and semi-axes as cell data so the
stems can be coloured by size.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from . import superquadric as sq


def _grid(n1: float, n2: float, n_eta: int, n_omega: int) -> np.ndarray:
    """Unit-superquadric surface on an (eta, omega) grid, shape (n_eta, n_omega, 3), poles as rows."""
    e1, e2 = 2.0 / n1, 2.0 / n2
    eta = np.linspace(-math.pi / 2, math.pi / 2, n_eta)
    omega = np.linspace(-math.pi, math.pi, n_omega, endpoint=False)
    et, om = np.meshgrid(eta, omega, indexing="ij")
    sp = lambda v, e: np.sign(v) * np.abs(v) ** e  # noqa: E731
    ce = sp(np.cos(et), e1)
    return np.stack([ce * sp(np.cos(om), e2), ce * sp(np.sin(om), e2), sp(np.sin(et), e1)], axis=-1)


def write_superquadric_vtk(heap, path: str | Path, n_eta: int = 11, n_omega: int = 12) -> Path:
    """Write the bodies of ``heap`` (:class:`cotton_calib.measure.bodies.BodyHeap`) as one triangulated surface."""
    n = len(heap)
    rot = sq.rotation_matrices(heap.quats) if n else np.zeros((0, 3, 3))
    pts_all, tris = [], []
    k = n_eta * n_omega
    for i in range(n):
        g = _grid(float(heap.blockiness[i, 0]), float(heap.blockiness[i, 1]), n_eta, n_omega) * heap.shapes[i]
        pts_all.append(g.reshape(-1, 3) @ rot[i].T + heap.centres[i])
    ii, jj = np.meshgrid(np.arange(n_eta - 1), np.arange(n_omega), indexing="ij")
    a = ii * n_omega + jj
    b = ii * n_omega + (jj + 1) % n_omega
    c = (ii + 1) * n_omega + jj
    d = (ii + 1) * n_omega + (jj + 1) % n_omega
    base = np.concatenate([np.stack([a, b, d], -1).reshape(-1, 3), np.stack([a, d, c], -1).reshape(-1, 3)])
    for i in range(n):
        tris.append(base + i * k)
    pts = np.concatenate(pts_all) if pts_all else np.zeros((0, 3))
    cells = np.concatenate(tris) if tris else np.zeros((0, 3), int)
    per_body = len(base)
    body_id = np.repeat(np.arange(1, n + 1), per_body)
    vols = np.repeat(heap.volumes, per_body) if n else np.zeros(0)
    head = ("# vtk DataFile Version 3.0\ncotton-calib superquadric heap (one closed surface per stem)\nBINARY\n"
            f"DATASET UNSTRUCTURED_GRID\nPOINTS {len(pts)} float\n").encode()
    polys = np.column_stack([np.full(len(cells), 3), cells]).astype(">i4")
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as fh:  # legacy binary VTK: big-endian
        fh.write(head)
        fh.write(pts.astype(">f4").tobytes())
        fh.write(f"\nCELLS {len(cells)} {4 * len(cells)}\n".encode())
        fh.write(polys.tobytes())
        fh.write(f"\nCELL_TYPES {len(cells)}\n".encode())
        fh.write(np.full(len(cells), 5, ">i4").tobytes())  # VTK_TRIANGLE
        fh.write(f"\nCELL_DATA {len(cells)}\nSCALARS body int 1\nLOOKUP_TABLE default\n".encode())
        fh.write(body_id.astype(">i4").tobytes())
        fh.write(b"\nSCALARS volume_m3 float 1\nLOOKUP_TABLE default\n")
        fh.write(vols.astype(">f4").tobytes())
        fh.write(b"\n")
    tmp.replace(path)
    return path
