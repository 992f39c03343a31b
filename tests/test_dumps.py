"""LIGGGHTS dump reader: column order, extra columns, last snapshot, scaled coordinates, errors."""

import gzip

import numpy as np
import pytest

from cotton_calib.measure.dumps import read_dump, write_dump
from cotton_calib.errors import InputError

DATA = __import__("pathlib").Path(__file__).parent / "data"


def test_real_liggghts_dump_last_snapshot_any_column_order():
    # written by LIGGGHTS 3.8 (tests/data/in.pour_spheres): 3 snapshots, the first with 0 atoms,
    # columns "vx id type z y x radius vz" (no mol: plain spheres)
    snap = read_dump(DATA / "pour_spheres.dump.gz")
    assert snap.timestep == 150000 and snap.n == 3000
    assert snap.bodies is None and snap.n_bodies == 3000
    assert set(snap.columns) == {"vx", "vz"}
    assert np.all(snap.positions[:, 2] > 0) and set(np.round(snap.radii, 4)) == {0.0022, 0.0028}
    assert snap.positions[:, 2].max() < 0.06  # settled, not the mid-pour snapshot


def test_roundtrip_with_bodies_and_several_snapshots(tmp_path):
    rng = np.random.default_rng(0)
    pos = rng.random((50, 3))
    path = tmp_path / "d.dump"
    write_dump(path, pos * 2, 0.01, timestep=1)
    write_dump(path, pos, np.full(50, 0.02), bodies=np.repeat(np.arange(10), 5), timestep=7, append=True)
    snap = read_dump(path)
    assert snap.timestep == 7
    np.testing.assert_allclose(snap.positions, pos, rtol=1e-6)
    assert snap.n_bodies == 10 and np.all(snap.radii == 0.02)


def test_scaled_coordinates_diameter_and_id_multisphere(tmp_path):
    text = ("ITEM: TIMESTEP\n5\nITEM: NUMBER OF ATOMS\n2\nITEM: BOX BOUNDS ff ff ff\n-1 1\n0 2\n0 4\n"
            "ITEM: ATOMS id id_multisphere xs ys zs diameter fx\n1 3 0.5 0.5 0.25 0.01 0\n2 3 0 1 1 0.02 1\n")
    p = tmp_path / "s.dump.gz"
    p.write_bytes(gzip.compress(text.encode()))
    snap = read_dump(p)
    np.testing.assert_allclose(snap.positions, [[0, 1, 1], [-1, 2, 4]])
    np.testing.assert_allclose(snap.radii, [0.005, 0.01])
    assert list(snap.bodies) == [3, 3] and "fx" in snap.columns


@pytest.mark.parametrize("text,match", [
    ("", "empty"),
    ("hello\n", "not a LIGGGHTS dump"),
    ("ITEM: TIMESTEP\n1\nITEM: NUMBER OF ATOMS\n0\nITEM: BOX BOUNDS ff ff ff\n0 1\n0 1\n0 1\n"
     "ITEM: ATOMS id x y z radius\n", "0 atoms"),
    ("ITEM: TIMESTEP\n1\nITEM: NUMBER OF ATOMS\n2\nITEM: BOX BOUNDS ff ff ff\n0 1\n0 1\n0 1\n"
     "ITEM: ATOMS id x y z\n1 0 0 0\n2 0 0 0\n", "radius"),
    ("ITEM: TIMESTEP\n1\nITEM: NUMBER OF ATOMS\n2\nITEM: BOX BOUNDS ff ff ff\n0 1\n0 1\n0 1\n"
     "ITEM: ATOMS id x y radius\n1 0 0 1\n2 0 0 1\n", "x y z"),
    ("ITEM: TIMESTEP\n1\nITEM: NUMBER OF ATOMS\n3\nITEM: BOX BOUNDS ff ff ff\n0 1\n0 1\n0 1\n"
     "ITEM: ATOMS id x y z radius\n1 0 0 0 1\n2 0 0 0 1\n", "truncated"),
    ("ITEM: TIMESTEP\n1\nITEM: NUMBER OF ATOMS\n1\nITEM: BOX BOUNDS ff ff ff\n0 1\n0 1\n0 1\n"
     "ITEM: ATOMS id x y z radius\n1 0 a 0 1\n", "not numeric"),
])
def test_bad_dumps_raise_one_line_input_errors(tmp_path, text, match):
    p = tmp_path / "bad.dump"
    p.write_text(text)
    with pytest.raises(InputError, match=match) as exc:
        read_dump(p)
    assert "\n" not in str(exc.value) and str(p) in str(exc.value)


def test_missing_file():
    with pytest.raises(InputError, match="not found"):
        read_dump("/nonexistent/final.dump")
