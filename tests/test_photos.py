"""Photos of heaps: exact angles on synthetic images, dump-vs-photo agreement, scale, errors."""

import math
from pathlib import Path

import cv2
import numpy as np
import pytest

from cotton_calib.measure import camera, particles, photos
from cotton_calib.case import Measurement
from cotton_calib.measure.dumps import read_dump
from cotton_calib.errors import InputError, MeasureError

from test_particles import cone_heap

DATA = Path(__file__).parent / "data"

# ------------------------------------------------------------------ synthetic photos with exact angles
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
    # quadratic Bezier between the two cap ends with its control point at the apex corner
    tt = np.linspace(0, 1, 2001)
    xb = (1 - tt) ** 2 * (-a_l) + tt**2 * a_r
    zb = (1 - tt) ** 2 * (H - hc) + 2 * tt * (1 - tt) * H + tt**2 * (H - hc)
    prof = np.where(in_cap, np.interp(dx, xb, zb), prof)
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


# (angle, conditions): every angle 20..50 meets noise, blur, rough edges, uneven lighting and other
# backgrounds / colours / scales somewhere in this table
CASES = [
    (20.0, dict(noise=0.05, blur=2.0, rough_px=3)),
    (24.0, dict(lighting=0.8, noise=0.03, blur=1.5, rough_px=3)),
    (29.0, dict(heap_bgr=(205, 205, 200), bg_bgr=(35, 35, 40), noise=0.04, rough_px=3, lighting=0.4)),
    (33.0, dict(heap_bgr=(60, 140, 60), bg_bgr=(150, 120, 160), noise=0.03, blur=1.5, rough_px=3)),
    (38.0, dict(plate_bgr=(50, 50, 50), noise=0.03, blur=1.0, rough_px=3, lighting=0.5)),
    (44.0, dict(height_px=140, noise=0.05, blur=1.2, rough_px=2, lighting=0.6)),
    (50.0, dict(noise=0.04, blur=1.5, rough_px=3, lighting=0.3, heap_bgr=(40, 40, 40))),
]


@pytest.mark.parametrize("alpha,cond", CASES)
def test_synthetic_photo_angle_within_half_degree(tmp_path, alpha, cond):
    path = tmp_path / "heap.png"
    heap_photo(path, alpha, seed=int(alpha), **cond)
    r = photos.measure_photo(path, mm_per_px=0.25)
    assert abs(r.angle_deg - alpha) < 0.5, r
    assert abs(r.angle_left_deg - alpha) < 1.0 and abs(r.angle_right_deg - alpha) < 1.0
    assert r.fit_r2 > 0.95


def test_asymmetric_heap_sides_and_height(tmp_path):
    path = tmp_path / "asym.png"
    heap_photo(path, 26.0, 41.0, height_px=200, noise=0.03, blur=1.0, rough_px=2, seed=4)
    r = photos.measure_photo(path, mm_per_px=0.5, annotate=tmp_path / "asym_annotated.png")
    assert abs(r.angle_left_deg - 26.0) < 0.5 and abs(r.angle_right_deg - 41.0) < 0.5
    assert r.height_m == pytest.approx((1 - 0.08 / 2) * 200 * 0.5e-3, rel=0.02)  # rounded cap: H - cap/2
    assert (tmp_path / "asym_annotated.png").stat().st_size > 1000


def test_forced_methods_and_auto_criterion(tmp_path):
    # brightness identical, hue different: only the colour feature separates the heap
    path = tmp_path / "hue.png"
    heap_photo(path, 35.0, heap_bgr=(80, 150, 200), bg_bgr=(190, 150, 110), noise=0.02, texture=0.05, seed=1)
    ranked = photos.rank_methods(cv2.imread(str(path)))
    assert ranked[0][0] == "color" and ranked[0][1] > ranked[-1][1]
    assert abs(photos.measure_photo(path, mm_per_px=1.0).angle_deg - 35.0) < 0.5
    # a plain dark heap on a light ground is measured alike by every method
    path = tmp_path / "plain.png"
    heap_photo(path, 30.0, noise=0.02, seed=2)
    angles = [photos.measure_photo(path, mm_per_px=1.0, method=m).angle_deg for m in ("otsu", "adaptive")]
    assert max(abs(a - 30.0) for a in angles) < 0.5


def test_reference_scale_from_plate(tmp_path):
    path = tmp_path / "plate.png"
    plate_px = heap_photo(path, 32.0, plate_bgr=(45, 45, 45), noise=0.02, seed=3)
    r = photos.measure_photo(path, reference_mm=400.0)
    assert r.mm_per_px == pytest.approx(400.0 / plate_px, rel=0.01)
    r2 = photos.measure_photo(path, mm_per_px=400.0 / plate_px)
    assert r.height_m == pytest.approx(r2.height_m, rel=0.01)
    # the base is the plate's top, not the bottom of the plate strip
    assert r2.height_m == pytest.approx((1 - 0.08 / 2) * 260 * 0.4 / plate_px, rel=0.015)


def test_a_carpet_of_stems_is_not_taken_for_the_plate(tmp_path):
    """A flat strip under the heap in the heap's own colour (stems lying flat all round it) is part of the
    heap: the base stays at the strip's bottom. The same strip in a contrasting colour is the plate."""
    heights = {}
    for name, strip in (("carpet", (60, 95, 140)), ("plate", (45, 45, 45))):
        path = tmp_path / f"{name}.png"
        heap_photo(path, 32.0, plate_bgr=strip, noise=0.02, seed=3)
        img = photos.read_image(path)
        mask, _ = photos.segment(img, "otsu")
        prof, plate = photos.photo_profile(img, mask, 1e-3, name)
        heights[name] = (prof.h_m.max(), plate)
    assert heights["plate"][1] and not heights["carpet"][1]
    assert heights["carpet"][0] - heights["plate"][0] == pytest.approx(14e-3, abs=2e-3)  # the strip, 14 px


def _cut(path, shape, fill):
    img = np.full(shape + (3,), fill, np.uint8)
    cv2.imwrite(str(path), img)
    return img


def test_error_cases(tmp_path):
    bad = tmp_path / "bad.png"
    bad.write_text("not an image")
    with pytest.raises(InputError, match="not a readable image"):
        photos.measure_photo(bad, mm_per_px=1)
    with pytest.raises(InputError, match="not found"):
        photos.measure_photo(tmp_path / "missing.png", mm_per_px=1)
    blank = tmp_path / "blank.png"
    _cut(blank, (200, 300), 128)
    with pytest.raises(MeasureError, match="blank"):
        photos.measure_photo(blank, mm_per_px=1)
    noise = tmp_path / "noise.png"
    cv2.imwrite(str(noise), np.random.default_rng(0).integers(100, 140, (200, 300, 3)).astype(np.uint8))
    with pytest.raises(MeasureError):
        photos.measure_photo(noise, mm_per_px=1)
    # two heaps of similar size side by side
    one = tmp_path / "one.png"
    heap_photo(one, 35.0, height_px=100, seed=5)
    img = cv2.imread(str(one))
    two = tmp_path / "two.png"
    cv2.imwrite(str(two), np.hstack([img, img]))
    with pytest.raises(MeasureError, match="several blobs"):
        photos.measure_photo(two, mm_per_px=1)
    # cropped: the heap runs out of the left border / the top border
    cv2.imwrite(str(tmp_path / "left.png"), img[:, img.shape[1] // 3:])
    with pytest.raises(MeasureError, match="left border"):
        photos.measure_photo(tmp_path / "left.png", mm_per_px=1)
    cv2.imwrite(str(tmp_path / "right.png"), img[:, : 2 * img.shape[1] // 3])
    with pytest.raises(MeasureError, match="right border"):
        photos.measure_photo(tmp_path / "right.png", mm_per_px=1)
    top = img.shape[0] - int(1.35 * 100) - 10 + 20  # rows above the apex cut away
    cv2.imwrite(str(tmp_path / "top.png"), img[top:])
    with pytest.raises(MeasureError, match="top border"):
        photos.measure_photo(tmp_path / "top.png", mm_per_px=1)
    with pytest.raises(InputError, match="exactly one"):
        photos.measure_photo(one)
    with pytest.raises(InputError, match="method"):
        photos.measure_photo(one, mm_per_px=1, method="magic")


def test_folder_per_condition_summary(tmp_path):
    for cond, alpha in (("wet", 30.0), ("dry", 36.0)):
        d = tmp_path / cond
        d.mkdir()
        for i in range(3):
            heap_photo(d / f"p{i}.png", alpha + i - 1, height_px=120, noise=0.02, seed=i)
    rows = photos.measure_photos([tmp_path / "wet", tmp_path / "dry"], mm_per_px=1.0,
                                 annotate_dir=tmp_path / "ann")
    assert len(rows) == 6 and len(list((tmp_path / "ann").glob("*.png"))) == 6
    summ = photos.summarize(rows).set_index("condition")
    assert summ.loc["wet", "n"] == 3 and summ.loc["wet", "angle_mean"] == pytest.approx(30.0, abs=0.3)
    assert summ.loc["dry", "angle_sd"] == pytest.approx(1.0, abs=0.2)


def test_dump_and_rendered_photo_agree_on_a_cone(tmp_path):
    pos, rad, H, R = cone_heap(38.0, n=5000, rough=0.3, seed=7)
    m, _, sils = particles.measure_particles(pos, rad, Measurement(azimuths=4))
    out = camera.render_photo(pos, rad, tmp_path / "cone.png", mm_per_px=0.4, noise=0.03, blur=1.0,
                              lighting=0.4, seed=1)
    r = photos.measure_photo(out, mm_per_px=0.4)
    assert abs(r.angle_deg - m.angle_deg) < 1.0
    assert abs(r.angle_deg - sils[0].angle_deg) < 0.5  # the very same view
    assert r.height_m == pytest.approx(m.height_m, abs=2 * 0.4e-3 + rad[0])


def test_liggghts_heap_dump_and_photos_agree(tmp_path):
    """A real settled LIGGGHTS heap (tests/data/in.pour_spheres): dump vs rendered photos, within 1°."""
    snap = read_dump(DATA / "pour_spheres.dump.gz")
    m, slabs, sils = particles.measure_particles(snap.positions, snap.radii, Measurement(azimuths=4))
    assert 10 < m.angle_deg < 45 and m.fit_r2 > 0.9
    assert abs(m.angle_silhouette_deg - m.angle_deg) < 1.0
    got = []
    for az, sil in zip((0.0, 45.0, 90.0, 135.0), sils):
        out = camera.render_photo(snap.positions, snap.radii, tmp_path / f"az{az:g}.png", mm_per_px=0.25,
                                  azimuth=az, noise=0.02, blur=0.8, plate_color=(70, 70, 75), seed=int(az))
        r = photos.measure_photo(out, mm_per_px=0.25)
        assert abs(r.angle_deg - sil.angle_deg) < 1.0  # the same view of the same heap
        got.append(r.angle_deg)
    assert abs(np.mean(got) - m.angle_deg) < 1.0


def test_liggghts_stem_heap_silhouettes_match_rendered_photos(tmp_path):
    """400 multisphere stems from the quick case (LIGGGHTS 3.8): every camera view, measured from the dump
    and from a rendered photo of it, agrees within 1° (small rough heaps vary far more between azimuths)."""
    snap = read_dump(DATA / "stems_quick.dump.gz")
    assert snap.n_bodies == 400
    m, slabs, sils = particles.measure_particles(snap.positions, snap.radii, Measurement(azimuths=2),
                                            bodies=snap.bodies)
    assert m.n_bodies == 400 and m.resting_fraction > 0.95 and 5 < m.angle_deg < 45
    for az, sil in zip((0.0, 90.0), sils):
        out = camera.render_photo(snap.positions, snap.radii, tmp_path / f"s{az:g}.png", mm_per_px=0.3,
                                  azimuth=az, noise=0.02, blur=1.0, seed=3)
        r = photos.measure_photo(out, mm_per_px=0.3)
        assert abs(r.angle_deg - sil.angle_deg) < 1.0
        assert r.height_m == pytest.approx(sil.height_m, abs=1e-3)


def test_cli_measure_photo_bulk_density_from_weighed_heaps(tmp_path):
    """`measure-photo --masses` divides each weighed heap by the volume its photo implies: for a 30° cone
    photo (260 px high at 1 mm/px) that is ≈ 94 % of π R² H / 3 (the skirt below the toe level is left out),
    twice the mass gives twice the bulk density, and a bad mass is one line naming the file, row and field."""
    from click.testing import CliRunner

    from cotton_calib.cli import main

    folder = tmp_path / "wet"
    folder.mkdir()
    for name in ("a.png", "b.png"):
        heap_photo(folder / name, 30.0, noise=0.01, seed=len(name))
    (tmp_path / "m.csv").write_text("photo,mass_g\na.png,100\nwet/b.png,200\n")
    out = tmp_path / "p.csv"
    res = CliRunner().invoke(main, ["measure-photo", str(folder), "--mm-per-px", "1", "--out", str(out),
                                    "--masses", str(tmp_path / "m.csv")])
    assert res.exit_code == 0, res.output
    rows = __import__("pandas").read_csv(out).set_index("photo")
    a, b = rows.loc[str(folder / "a.png")], rows.loc[str(folder / "b.png")]
    H, R = 0.260, 0.260 / math.tan(math.radians(30.0))
    assert a["heap_volume_m3"] == pytest.approx(0.94 * math.pi * R**2 * H / 3, rel=0.08)
    assert a["bulk_density_kg_m3"] == pytest.approx(0.1 / a["heap_volume_m3"])
    assert b["bulk_density_kg_m3"] / a["bulk_density_kg_m3"] == pytest.approx(2.0, rel=0.02)
    (tmp_path / "bad.csv").write_text("photo,mass_g\na.png,-3\n")
    bad = CliRunner().invoke(main, ["measure-photo", str(folder), "--mm-per-px", "1", "--out", str(out),
                                    "--masses", str(tmp_path / "bad.csv")])
    assert bad.exit_code != 0 and "bad.csv: row 2.mass_g = -3" in bad.output and "Traceback" not in bad.output


def test_measure_photo_zone_angles_of_a_two_slope_heap(tmp_path):
    """A heap whose upper half is a 24° cone and lower half 38° (a steep toe, as wet stems build): the photo
    row gives the apex and toe zone angles of those slopes, whether the photo shows a short or a long stretch
    of the plate beside the heap, and diagnose reads them from photos.csv like the angle, so a user's photos
    carry the same observables as the benchmark's."""
    from click.testing import CliRunner

    from cotton_calib.cli import main
    from cotton_calib.diagnosis.observations import read_physical

    H, top, toe = 240.0, math.tan(math.radians(24.0)), math.tan(math.radians(38.0))
    r_mid = 0.5 * H / top  # the slope changes at half the height
    r_end = r_mid + 0.5 * H / toe
    folder = tmp_path / "wet"
    folder.mkdir()
    for name, plate in (("a.png", 1.2), ("b.png", 2.5)):  # the plate shown to 1.2 and 2.5 × the heap's radius
        w, h, base = int(2 * plate * r_end + 100), int(H + 120), int(H + 60)
        xc = w / 2
        img = np.full((h, w, 3), (225, 228, 230), np.uint8)
        img[base:base + 14, int(xc - plate * r_end):int(xc + plate * r_end)] = (70, 70, 70)
        r = np.linspace(0, r_end, 400)
        z = np.where(r < r_mid, H - top * r, 0.5 * H - toe * (r - r_mid))
        pts = np.r_[np.c_[xc - r[::-1], base - z[::-1]], np.c_[xc + r, base - z]].round().astype(np.int32)
        cv2.fillPoly(img, [pts], (60, 95, 140), cv2.LINE_AA)
        cv2.imwrite(str(folder / name), img)
    out = tmp_path / "p.csv"
    res = CliRunner().invoke(main, ["measure-photo", str(folder), "--mm-per-px", "1", "--out", str(out)])
    assert res.exit_code == 0, res.output
    rows = __import__("pandas").read_csv(out)
    for _, row in rows.iterrows():
        assert row["apex_angle_deg"] == pytest.approx(24.0, abs=1.5)
        assert row["toe_angle_deg"] == pytest.approx(38.0, abs=1.5)
        assert 24.0 < row["flank_angle_deg"] < 38.0
    phys = read_physical(out).set_index("observable")
    assert phys.loc["toe_angle_deg", "mean"] == pytest.approx(rows["toe_angle_deg"].mean())
    assert phys.loc["toe_angle_deg", "n"] == 2


def test_measure_photo_test_subfolders_average_the_views_of_one_heap(tmp_path):
    """A condition folder's subfolders are one heap each, photographed from two sides: photos.csv names the
    test, and --targets and diagnose's physical read average each heap's views first (n = heaps, not
    photos); a loose photo beside them is a test of its own, and a folder without photos is a one-line error."""
    import pandas as pd
    from click.testing import CliRunner

    from cotton_calib.cli import main
    from cotton_calib.diagnosis.observations import read_physical

    dry = tmp_path / "dry"
    for test, views in (("heap1", ((30.0, 34.0), (34.0, 30.0))), ("heap2", ((38.0, 38.0), (38.0, 38.0)))):
        (dry / test).mkdir(parents=True)
        for i, (left, right) in enumerate(views):
            heap_photo(dry / test / f"side{i}.png", left, right, noise=0.01, seed=7 + i)
    heap_photo(dry / "loose.png", 26.0, noise=0.01, seed=3)
    out, targets = tmp_path / "p.csv", tmp_path / "t.csv"
    res = CliRunner().invoke(main, ["measure-photo", str(dry), "--mm-per-px", "1", "--out", str(out),
                                    "--targets", str(targets)])
    assert res.exit_code == 0, res.output
    rows = pd.read_csv(out, keep_default_na=False)
    assert sorted(rows["test"]) == ["", "heap1", "heap1", "heap2", "heap2"]
    assert len({Path(a).name for a in rows["annotated"]}) == 5  # one annotated image per photo, none overwritten
    per_heap = rows.groupby("test")["angle_deg"].mean()
    assert per_heap["heap1"] == pytest.approx(32.0, abs=1.0) and per_heap["heap2"] == pytest.approx(38.0, abs=1.0)
    t = pd.read_csv(targets).iloc[0]
    assert t["n"] == 3 and t["angle_mean"] == pytest.approx(per_heap.mean())
    assert t["angle_sd"] == pytest.approx(per_heap.std())
    phys = read_physical(out).set_index("observable")
    assert phys.loc["angle_deg", "n"] == 3 and phys.loc["angle_deg", "mean"] == pytest.approx(t["angle_mean"])
    (tmp_path / "empty" / "heap1").mkdir(parents=True)
    bad = CliRunner().invoke(main, ["measure-photo", str(tmp_path / "empty"), "--mm-per-px", "1"])
    assert bad.exit_code != 0 and "Traceback" not in bad.output
    assert "empty: folder holds no photos" in bad.output and len(bad.output.strip().splitlines()) == 1


def test_masses_name_heaps_across_conditions_that_share_test_and_file_names(tmp_path):
    """Two moisture folders, each with a heap1 subfolder of views named side0.png: a mass keyed by test alone
    could be either heap (one line asking for a condition column), with a condition column each heap gets its
    own mass; keyed by photo, ``wet/heap1/side0.png`` names one photo and ``side0.png`` is one line asking for
    more of the path; a heap weighed in two rows is one line too."""
    import pandas as pd
    from click.testing import CliRunner

    from cotton_calib.cli import main

    for cond in ("dry", "wet"):
        (tmp_path / cond / "heap1").mkdir(parents=True)
        for i in range(2):
            heap_photo(tmp_path / cond / "heap1" / f"side{i}.png", 32.0, noise=0.01, seed=i)
    out = tmp_path / "p.csv"

    def measure(masses: str):
        (tmp_path / "m.csv").write_text(masses)
        return CliRunner().invoke(main, ["measure-photo", str(tmp_path / "dry"), str(tmp_path / "wet"),
                                         "--mm-per-px", "1", "--out", str(out), "--masses", str(tmp_path / "m.csv")])

    res = measure("condition,test,mass_g\ndry,heap1,100\nwet,heap1,300\n")
    assert res.exit_code == 0, res.output
    rows = pd.read_csv(out)
    rho = rows.groupby("condition")["bulk_density_kg_m3"].mean()
    assert rho["wet"] / rho["dry"] == pytest.approx(3.0, rel=0.05)
    assert rows["bulk_density_kg_m3"].notna().all()
    res = measure("photo,mass_g\nwet/heap1/side0.png,300\n")
    assert res.exit_code == 0, res.output
    rows = pd.read_csv(out).set_index("photo")
    assert rows["bulk_density_kg_m3"].notna().sum() == 1
    assert rows["bulk_density_kg_m3"].notna()[str(tmp_path / "wet" / "heap1" / "side0.png")]
    for masses, said in (("test,mass_g\nheap1,100\n", "row 2.test = 'heap1' could be any of 2 heaps"),
                         ("photo,mass_g\nside0.png,100\n", "row 2.photo = 'side0.png' could be any of 2 heaps"),
                         ("condition,test,mass_g\nmoist,heap1,100\n", "row 2.condition = 'moist'"),
                         ("condition,test,mass_g\ndry,heap1,100\ndry,heap1,120\n",
                          "row 3.test = 'heap1' weighs the heap of row 2 again")):
        bad = measure(masses)
        assert bad.exit_code != 0 and said in bad.output and "Traceback" not in bad.output, bad.output
        assert len(bad.output.strip().splitlines()) == 1
