"""The discharge apparatus as triangle meshes: a conical funnel, an optional gate disc and the base plate.

Coordinates: the plate is the plane z = 0 and the funnel axis is x = y = 0. Meshes are written as ASCII STL
(read by LIGGGHTS' ``fix mesh/surface`` and by ParaView). Normals point out of the cone (away from the
axis), up for the plate and down for the gate; LIGGGHTS treats the walls as two-sided either way.

Release modes (``Apparatus.release``):

* ``gate``: the funnel is fixed with its outlet ``outlet_height`` above the plate; a gate disc closes the
  outlet while the stems settle and is removed to open it.
* ``lift``: the funnel starts with its outlet ``lift_gap`` above the plate, so the plate closes it; it is
  lifted at ``lift_speed`` to ``outlet_height`` while the stems run out and form the heap.
* ``pour``: the funnel is fixed with its outlet ``outlet_height`` above the plate and open; the stems are
  poured into its top at ``pour_rate`` stems per second and run through it onto the growing heap (the
  fixed-funnel method: a slow, steady discharge that builds the heap from its apex).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..case import Apparatus

#: Gap between outlet and plate at the start of a lift release (m): small, but no contact with the plate.
LIFT_GAP = 0.002


@dataclass(frozen=True)
class Mesh:
    """Triangles ``(n, 3, 3)`` (vertices in metres) with a name used as the STL solid name and file stem."""

    name: str
    triangles: np.ndarray

    @property
    def normals(self) -> np.ndarray:
        a, b, c = self.triangles[:, 0], self.triangles[:, 1], self.triangles[:, 2]
        n = np.cross(b - a, c - a)
        return n / np.linalg.norm(n, axis=1, keepdims=True)

    @property
    def area(self) -> float:
        a, b, c = self.triangles[:, 0], self.triangles[:, 1], self.triangles[:, 2]
        return float(0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1).sum())

    @property
    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        pts = self.triangles.reshape(-1, 3)
        return pts.min(axis=0), pts.max(axis=0)

    def write_stl(self, path: Path) -> Path:
        """Write ASCII STL; returns the path."""
        path = Path(path)
        lines = [f"solid {self.name}"]
        for tri, n in zip(self.triangles, self.normals):
            lines.append(f"  facet normal {n[0]:.6e} {n[1]:.6e} {n[2]:.6e}")
            lines.append("    outer loop")
            for v in tri:
                lines.append(f"      vertex {v[0]:.8e} {v[1]:.8e} {v[2]:.8e}")
            lines.append("    endloop")
            lines.append("  endfacet")
        lines.append(f"endsolid {self.name}")
        path.write_text("\n".join(lines) + "\n")
        return path


def _ring(radius: float, z: float, n: int) -> np.ndarray:
    a = np.linspace(0.0, 2 * math.pi, n, endpoint=False)
    return np.column_stack([radius * np.cos(a), radius * np.sin(a), np.full(n, z)])


def frustum(name: str, r_bottom: float, r_top: float, z_bottom: float, z_top: float, segments: int = 48) -> Mesh:
    """Open cone frustum (mantle only), normals pointing away from the axis."""
    lo, hi = _ring(r_bottom, z_bottom, segments), _ring(r_top, z_top, segments)
    tris = []
    for i in range(segments):
        j = (i + 1) % segments
        tris.append([lo[i], lo[j], hi[j]])
        tris.append([lo[i], hi[j], hi[i]])
    return Mesh(name, np.array(tris))


def disc(name: str, radius: float, z: float, segments: int = 48, up: bool = True) -> Mesh:
    """Flat disc (triangle fan around the centre); normal +z if ``up`` else −z."""
    rim = _ring(radius, z, segments)
    c = np.array([0.0, 0.0, z])
    tris = []
    for i in range(segments):
        j = (i + 1) % segments
        tris.append([c, rim[i], rim[j]] if up else [c, rim[j], rim[i]])
    return Mesh(name, np.array(tris))


def funnel_start_height(app: Apparatus) -> float:
    """Height of the funnel outlet above the plate while the stems are filled in."""
    return LIFT_GAP if app.release == "lift" else app.outlet_height  # gate, pour: fixed funnel


def apparatus_meshes(app: Apparatus, segments: int = 48) -> dict[str, Mesh]:
    """Meshes of the apparatus at the start of a run: ``funnel``, ``plate`` and (gate release) ``gate``."""
    z0 = funnel_start_height(app)
    meshes = {
        "funnel": frustum("funnel", app.funnel_outlet_diameter / 2, app.funnel_top_diameter / 2,
                          z0, z0 + app.funnel_height, segments),
        "plate": disc("plate", app.plate_diameter / 2, 0.0, segments, up=True),
    }
    if app.release == "gate":
        # slightly wider than the outlet so no stem slips through the seam
        meshes["gate"] = disc("gate", app.funnel_outlet_diameter / 2 * 1.1, z0, segments, up=False)
    return meshes


def write_apparatus(app: Apparatus, directory: Path, segments: int = 48) -> dict[str, Path]:
    """Write every apparatus mesh as ``<name>.stl`` in ``directory``; returns name → path."""
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    return {name: m.write_stl(directory / f"{name}.stl") for name, m in apparatus_meshes(app, segments).items()}


def read_stl(path: Path) -> Mesh:
    """Read an ASCII STL written by :meth:`Mesh.write_stl` (or any ASCII STL)."""
    verts = [list(map(float, ln.split()[1:4])) for ln in Path(path).read_text().splitlines()
             if ln.strip().startswith("vertex")]
    return Mesh(Path(path).stem, np.array(verts).reshape(-1, 3, 3))
