"""Time the measurement: one LIGGGHTS-format dump of N spheres (read + 8 slabs + 8 silhouettes) and one photo.

Run: ``python bench/bench_measure.py [--n 50000] [--repeat 3]``. Prints seconds per dump (read, measure,
files) and per photo (render is separate from measure), and the ratio to the 1 s target. Single process;
the best of ``--repeat`` runs is shown (the machine is shared).
"""

from __future__ import annotations

import argparse
import math
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

from cotton_calib.measure import camera, particles, photos
from cotton_calib.case import Measurement
from cotton_calib.measure.dumps import read_dump, write_dump


def cone(alpha_deg: float, n: int, r: float = 0.0025, seed: int = 0):
    """n spheres filling a cone of the given angle, a third of them on its surface."""
    rng = np.random.default_rng(seed)
    t = math.tan(math.radians(alpha_deg))
    R = (3 * n * (4 / 3 * math.pi * r**3) / 0.6 / (math.pi * t)) ** (1 / 3)
    H = R * t
    ns = n // 3
    rho = R * np.sqrt(rng.random(ns))
    ph = rng.random(ns) * 2 * math.pi
    surf = np.c_[rho * np.cos(ph), rho * np.sin(ph), np.maximum(H - t * rho, r)]
    q = rng.random((8 * n, 3)) * [2 * R, 2 * R, H] - [R, R, 0]
    q = q[(q[:, 2] <= H - t * np.hypot(q[:, 0], q[:, 1]) - r) & (q[:, 2] >= r)][: n - ns]
    return np.r_[surf, q], rng.uniform(0.8 * r, 1.2 * r, n)


def best(fn, repeat):
    ts = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        ts.append(time.perf_counter() - t0)
    return min(ts), out


def main():
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--n", type=int, default=50_000)
    ap.add_argument("--repeat", type=int, default=3)
    a = ap.parse_args()
    pos, rad = cone(32.0, a.n)
    s = Measurement()
    with tempfile.TemporaryDirectory() as tmp:
        run = Path(tmp)
        write_dump(run / "final.dump", pos, rad, bodies=np.arange(a.n) // 20)
        t_read, snap = best(lambda: read_dump(run / "final.dump"), a.repeat)
        t_meas, _ = best(lambda: particles.measure_particles(snap.positions, snap.radii, s, bodies=snap.bodies), a.repeat)
        t_run, m = best(lambda: particles.measure_run(run, s), a.repeat)
        print(f"dump of {a.n} spheres ({(run / 'final.dump').stat().st_size / 1e6:.1f} MB), "
              f"{s.azimuths} slabs + {s.azimuths} silhouettes at {m.pixel_size_m * 1000:.2f} mm/px "
              f"(pixel_size {s.pixel_size * 1000:g} mm, refined for a {m.height_m * 1000:.0f} mm heap):")
        print(f"  read_dump          {t_read:7.3f} s")
        print(f"  measure_particles  {t_meas:7.3f} s")
        print(f"  measure_run total  {t_run:7.3f} s  (read + measure + heap.json/profile.csv/heap.png)"
              f"  = {t_run / 1.0:.2f} x the 1 s target; angle {m.angle_deg:.2f} deg (cone 32)")
        for mm in (0.25, 0.5):
            photo = run / f"photo_{mm}.png"
            t_render, _ = best(lambda: camera.render_photo(pos, rad, photo, mm_per_px=mm, noise=0.03, blur=1.0,
                                                           lighting=0.4), 1)
            t_photo, r = best(lambda: photos.measure_photo(photo, mm_per_px=mm), a.repeat)
            t_ann, _ = best(lambda: photos.measure_photo(photo, mm_per_px=mm, annotate=run / "ann.png"), 1)
            hgt, wid = cv2.imread(str(photo)).shape[:2]
            print(f"photo {wid}x{hgt} px ({mm} mm/px): render {t_render:.3f} s, measure {t_photo:.3f} s "
                  f"(+annotated PNG {t_ann:.3f} s), method {r.method}, angle {r.angle_deg:.2f} deg")


if __name__ == "__main__":
    main()
