"""Read LIGGGHTS ``dump custom`` text files into numpy arrays.

Only the last snapshot of a file is parsed (a settled heap is the last one written). Columns are found by
name in the ``ITEM: ATOMS`` header, so their order and any extra columns do not matter. Positions may be
plain (``x y z``), unwrapped (``xu yu zu``) or scaled (``xs ys zs``, rescaled with the box bounds); the
radius comes from ``radius`` (or ``diameter`` / 2); the multisphere body id from ``mol`` or
``id_multisphere`` when present. The atom block is parsed by pandas' C reader, never by a Python loop.

Examples
--------
>>> snap = read_dump("runs/R01-1/final.dump")      # doctest: +SKIP
>>> snap.positions.shape, snap.radii.mean()        # doctest: +SKIP
"""

from __future__ import annotations

import gzip
import io
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from ..errors import InputError

_POS = (("x", "y", "z"), ("xu", "yu", "zu"), ("xs", "ys", "zs"), ("xsu", "ysu", "zsu"))
_BODY = ("mol", "id_multisphere")


@dataclass(frozen=True)
class Snapshot:
    """One dump snapshot: per-sphere arrays (SI units) and the header information.

    Attributes
    ----------
    timestep : int
    box : (3, 2) array of the box bounds [lo, hi] per axis (m)
    positions : (n, 3) float array (m)
    radii : (n,) float array (m)
    ids : (n,) int array of atom ids
    bodies : (n,) int array of multisphere body ids, or None when the dump has none
    types : (n,) int array of atom types, or None
    columns : dict of every other column by its header name (float arrays)
    """

    path: Path
    timestep: int
    box: np.ndarray
    positions: np.ndarray
    radii: np.ndarray
    ids: np.ndarray
    bodies: np.ndarray | None = None
    types: np.ndarray | None = None
    columns: dict[str, np.ndarray] = field(default_factory=dict, repr=False)

    @property
    def n(self) -> int:
        return len(self.radii)

    @property
    def n_bodies(self) -> int:
        """Number of distinct bodies (multisphere clumps; single spheres count one each)."""
        if self.bodies is None:
            return self.n
        return int(len(np.unique(self.bodies)))


def _last_snapshot_text(path: Path) -> str:
    try:
        data = path.read_bytes()
        if path.suffix == ".gz":
            data = gzip.decompress(data)
    except FileNotFoundError:
        raise InputError(f"{path}: dump file not found") from None
    except (OSError, EOFError) as exc:
        raise InputError(f"{path}: dump file not readable ({getattr(exc, 'strerror', None) or exc})") from None
    if not data.strip():
        raise InputError(f"{path}: dump file is empty")
    start = data.rfind(b"ITEM: TIMESTEP")
    if start < 0:
        raise InputError(f"{path}: not a LIGGGHTS dump (no 'ITEM: TIMESTEP' line)")
    try:
        return data[start:].decode("ascii", errors="replace")
    except Exception:  # pragma: no cover - decode with replace does not raise
        raise InputError(f"{path}: not a text dump") from None


def read_dump(path: str | Path) -> Snapshot:
    """Read the last snapshot of a LIGGGHTS ``dump custom`` text file (``.gz`` is decompressed).

    Raises
    ------
    InputError
        File missing/empty, header malformed, a required column (position, radius) absent, too few or
        non-numeric atom lines.
    """
    path = Path(path)
    text = _last_snapshot_text(path)
    lines = text.split("\n", 32)  # header is short; the atom block stays in the last element

    def expect(i: int, prefix: str) -> str:
        if i >= len(lines) or not lines[i].startswith(prefix):
            raise InputError(f"{path}: malformed dump header; expected '{prefix}' on line {i + 1} of the "
                             f"last snapshot")
        return lines[i]

    expect(0, "ITEM: TIMESTEP")
    try:
        timestep = int(lines[1].split()[0])
        expect(2, "ITEM: NUMBER OF ATOMS")
        natoms = int(lines[3].split()[0])
    except (ValueError, IndexError):
        raise InputError(f"{path}: malformed dump header (timestep or number of atoms not an integer)") from None
    expect(4, "ITEM: BOX BOUNDS")
    try:
        box = np.array([[float(v) for v in lines[5 + k].split()[:2]] for k in range(3)])
    except (ValueError, IndexError):
        raise InputError(f"{path}: malformed dump header (box bounds)") from None
    header = expect(8, "ITEM: ATOMS")
    names = header.split()[2:]
    if not names:
        raise InputError(f"{path}: 'ITEM: ATOMS' line names no columns")
    if natoms <= 0:
        raise InputError(f"{path}: dump holds 0 atoms; expected a settled heap")
    pos_names = next((p for p in _POS if all(c in names for c in p)), None)
    if pos_names is None:
        raise InputError(f"{path}: columns = {names}; allowed: must include x y z (or xu yu zu / xs ys zs)")
    if "radius" not in names and "diameter" not in names:
        raise InputError(f"{path}: columns = {names}; allowed: must include radius (or diameter)")

    body = "\n".join(lines[9:]) if len(lines) > 9 else ""
    try:
        df = pd.read_csv(io.StringIO(body), sep=r"\s+", header=None, names=names, nrows=natoms,
                         engine="c", dtype=np.float64)
    except (ValueError, pd.errors.ParserError) as exc:
        msg = str(exc).splitlines()[0][:80]
        raise InputError(f"{path}: atom lines are not numeric ({msg})") from None
    if len(df) != natoms:
        raise InputError(f"{path}: NUMBER OF ATOMS = {natoms} but {len(df)} atom lines found (truncated dump?)")
    if df.isna().any().any():
        bad = [c for c in names if df[c].isna().any()]
        raise InputError(f"{path}: atom lines have missing values in columns {bad} (truncated dump?)")

    pos = df[list(pos_names)].to_numpy(dtype=np.float64)
    if pos_names[0].startswith("xs"):
        pos = box[:, 0] + pos * (box[:, 1] - box[:, 0])
    radii = df["radius"].to_numpy() if "radius" in names else 0.5 * df["diameter"].to_numpy()
    if not np.all(np.isfinite(pos)) or not np.all(np.isfinite(radii)) or np.any(radii <= 0):
        raise InputError(f"{path}: positions/radii must be finite and radii > 0")
    ids = df["id"].to_numpy(np.int64) if "id" in names else np.arange(1, natoms + 1)
    bname = next((b for b in _BODY if b in names), None)
    bodies = df[bname].to_numpy(np.int64) if bname else None
    types = df["type"].to_numpy(np.int64) if "type" in names else None
    used = set(pos_names) | {"radius", "diameter", "id", "type", *_BODY}
    extra = {c: df[c].to_numpy() for c in names if c not in used}
    return Snapshot(path=path, timestep=timestep, box=box, positions=pos, radii=radii, ids=ids,
                    bodies=bodies, types=types, columns=extra)


def _write_atoms(path: Path, cols: dict, pad: float, timestep: int = 0, append: bool = False) -> Path:
    """One ``dump custom`` snapshot of the atom columns ``cols`` (``x y z`` among them), its box the atoms'
    extent grown by ``pad``."""
    pos = np.column_stack([cols["x"], cols["y"], cols["z"]]) if len(cols["x"]) else np.zeros((0, 3))
    n = len(pos)
    lo = pos.min(axis=0) - pad if n else np.zeros(3)
    hi = pos.max(axis=0) + pad if n else np.ones(3)
    head = (f"ITEM: TIMESTEP\n{timestep}\nITEM: NUMBER OF ATOMS\n{n}\nITEM: BOX BOUNDS ff ff ff\n"
            + "".join(f"{lo[k]:.6e} {hi[k]:.6e}\n" for k in range(3))
            + "ITEM: ATOMS " + " ".join(cols) + "\n")
    with open(path, "a" if append else "w") as fh:
        fh.write(head)
        pd.DataFrame(cols).to_csv(fh, sep=" ", header=False, index=False, float_format="%.7g")
    return path


def write_dump(path: str | Path, positions: np.ndarray, radii: np.ndarray, *, bodies: np.ndarray | None = None,
               types: np.ndarray | None = None, timestep: int = 0, append: bool = False) -> Path:
    """Write particles as a LIGGGHTS ``dump custom`` snapshot (``id mol type x y z radius``).

    Used to make test inputs and synthetic heaps in the same format the solver writes.
    """
    pos = np.asarray(positions, dtype=float).reshape(-1, 3)
    r = np.broadcast_to(np.asarray(radii, dtype=float), (len(pos),))
    n = len(pos)
    mol = np.arange(1, n + 1) if bodies is None else np.asarray(bodies)
    typ = np.ones(n, dtype=int) if types is None else np.asarray(types)
    cols = {"id": np.arange(1, n + 1), "mol": mol, "type": typ, "x": pos[:, 0], "y": pos[:, 1], "z": pos[:, 2],
            "radius": r}
    return _write_atoms(Path(path), cols, float(r.max()) if n else 0.0, timestep, append)


def write_superquadric_dump(path: str | Path, heap, *, timestep: int = 0) -> Path:
    """Write superquadric bodies (:class:`~cotton_calib.measure.bodies.BodyHeap`) as the solver dumps them:
    ``id type x y z radius shapex shapey shapez quat1..4 blockiness1 blockiness2``, and ``mass`` where known;
    the radius is the bounding sphere's, as LIGGGHTS writes it. Used to make test inputs and synthetic heaps."""
    n = len(heap)
    pos = np.asarray(heap.centres, float)
    rad = np.linalg.norm(heap.shapes, axis=1)
    cols = {"id": np.arange(1, n + 1), "type": np.ones(n, dtype=int), "x": pos[:, 0], "y": pos[:, 1],
            "z": pos[:, 2], "radius": rad, "shapex": heap.shapes[:, 0], "shapey": heap.shapes[:, 1],
            "shapez": heap.shapes[:, 2], **{f"quat{k + 1}": heap.quats[:, k] for k in range(4)},
            "blockiness1": heap.blockiness[:, 0], "blockiness2": heap.blockiness[:, 1]}
    if heap.masses is not None:
        cols["mass"] = np.asarray(heap.masses, float)
    return _write_atoms(Path(path), cols, float(rad.max()) if n else 0.0, timestep)
