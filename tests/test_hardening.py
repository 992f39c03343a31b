"""Bad inputs, by class: each is refused with exit code != 0 and one line naming the file and the field or row,
no traceback, and nothing left behind (the folder holds what it held before). Nothing here runs the solver."""

import json
import math
import os
import struct
import tempfile
import zlib
from pathlib import Path

import cv2
import numpy as np
import pandas as pd
import pytest
from click.testing import CliRunner

from cotton_calib import CASES
from cotton_calib.case import factor_names, load_case
from cotton_calib.cli import main
from cotton_calib.doe.design import design_for_case
from cotton_calib.errors import InputError
from cotton_calib.measure.photos import MAX_PIXELS, read_image

from test_photos import heap_photo

TINY = CASES / "tiny"
PAPER = CASES / "liang2022"


# ------------------------------------------------------------------------------------------------ helpers
def tree(root: Path) -> set[str]:
    """Every path under ``root`` (relative), to see that a failed command left nothing behind."""
    return {str(p.relative_to(root)) for p in Path(root).rglob("*")}


def invoke(args, cwd=None):
    runner = CliRunner()
    if cwd is None:
        return runner.invoke(main, [str(a) for a in args])
    old = os.getcwd()
    os.chdir(cwd)
    try:
        return runner.invoke(main, [str(a) for a in args])
    finally:
        os.chdir(old)


def refused(res, *words):
    """Exit code != 0, no traceback, exactly one line on stderr ('error: …') holding every word; plain numbers."""
    assert res.exit_code not in (0, None), res.output
    assert isinstance(res.exception, SystemExit), f"traceback: {res.exception!r}\n{res.output}"
    assert "Traceback" not in res.output
    lines = [ln for ln in res.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: "), res.stderr
    for w in words:
        assert str(w) in lines[0], (w, lines[0])
    assert "np.float" not in lines[0] and "np.int" not in lines[0], lines[0]
    return lines[0]


def case_copy(tmp_path, edit=lambda s: s, base=TINY, name="case"):
    """A copy of a shipped case folder with its case.toml edited by ``edit(text)``."""
    d = tmp_path / name
    d.mkdir()
    for f in base.iterdir():
        if f.is_file():
            (d / f.name).write_bytes(f.read_bytes())
    (d / "case.toml").write_text(edit((base / "case.toml").read_text()))
    return d


@pytest.fixture(scope="module")
def photo_dir(tmp_path_factory):
    """A small good heap photo as JPEG and PNG."""
    d = tmp_path_factory.mktemp("photos")
    heap_photo(d / "good.png", 35.0, height_px=90, noise=0.01, seed=3, ss=2)
    cv2.imwrite(str(d / "good.jpg"), cv2.imread(str(d / "good.png")), [cv2.IMWRITE_JPEG_QUALITY, 92])
    return d


@pytest.fixture
def unwritable(tmp_path):
    """A folder this process cannot create files in: a read-only folder, or (for root, whom permission bits
    do not stop) /sys, where the kernel refuses new files."""
    if os.geteuid() != 0:
        d = tmp_path / "read-only"
        d.mkdir()
        d.chmod(0o500)
        yield d
        d.chmod(0o700)
        return
    try:
        fd, p = tempfile.mkstemp(dir="/sys")
    except OSError:
        yield Path("/sys")
        return
    os.close(fd)
    os.unlink(p)
    pytest.skip("no unwritable folder on this machine")


def _chunk(kind: bytes, data: bytes) -> bytes:
    return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))


def _png_header_only(w: int, h: int) -> bytes:
    """A well-formed PNG declaring w × h pixels whose data is a few bytes (a 'decompression bomb' header)."""
    ihdr = struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0)
    return b"\x89PNG\r\n\x1a\n" + _chunk(b"IHDR", ihdr) + _chunk(b"IDAT", zlib.compress(b"\0" * 64)) + \
        _chunk(b"IEND", b"")


def _bad_photo(photo_dir, tmp_path, kind):
    jpg, png = (photo_dir / "good.jpg").read_bytes(), (photo_dir / "good.png").read_bytes()
    img = cv2.imread(str(photo_dir / "good.png"))
    if kind == "truncated JPEG":
        return "p.jpg", jpg[: len(jpg) // 3], "does not decode completely"
    if kind == "JPEG without its end marker":
        return "p.jpg", jpg[:-2], "does not decode completely"
    if kind == "truncated PNG":
        return "p.png", png[: len(png) // 2], "does not decode completely"
    if kind == "PNG with a bad checksum":
        at = png.index(b"IDAT") + 40
        return "p.png", png[:at] + bytes([png[at] ^ 0xFF]) + png[at + 1:], "does not decode completely"
    if kind in ("truncated BMP", "truncated TIFF", "truncated WebP"):
        ext = {"truncated BMP": ".bmp", "truncated TIFF": ".tif", "truncated WebP": ".webp"}[kind]
        data = cv2.imencode(ext, img)[1].tobytes()
        return "p" + ext, data[: len(data) // 2], "p" + ext
    if kind == "garbage bytes":
        return "p.jpg", bytes(np.random.default_rng(1).integers(0, 256, 5000, dtype=np.uint8)), "not a readable image"
    if kind == "zero bytes":
        return "p.png", b"", "empty file"
    if kind == "huge image header":
        return "p.png", _png_header_only(16000, 12000), f"at most {MAX_PIXELS / 1e6:g} megapixels"
    if kind == "format whose completeness cannot be checked":
        return "p.ppm", cv2.imencode(".ppm", img)[1].tobytes(), "image format PPM"
    raise AssertionError(kind)


# ====================================================================================== corrupt photos
PHOTO_KINDS = ["truncated JPEG", "JPEG without its end marker", "truncated PNG", "PNG with a bad checksum",
               "truncated BMP", "truncated TIFF", "truncated WebP", "garbage bytes", "zero bytes",
               "huge image header", "format whose completeness cannot be checked"]


@pytest.mark.parametrize("kind", PHOTO_KINDS)
def test_photos_that_do_not_decode_completely_are_refused(photo_dir, tmp_path, kind):
    """A photo is measured only when it decodes completely (a truncated JPEG's grey fill was measured as the
    plate); each kind is one line naming the file, and no table or annotated folder is left."""
    name, data, words = _bad_photo(photo_dir, tmp_path, kind)
    src = tmp_path / "in"
    src.mkdir()
    (src / name).write_bytes(data)
    before = tree(tmp_path)
    res = invoke(["measure-photo", src / name, "--mm-per-px", "1", "--out", tmp_path / "out" / "p.csv"])
    refused(res, src / name, words)
    assert tree(tmp_path) == before
    with pytest.raises(InputError, match=str(src / name)):  # the one loader every photo goes through
        read_image(src / name)


def test_huge_photo_message_says_how_to_downscale(tmp_path):
    (tmp_path / "big.png").write_bytes(_png_header_only(8000, 6000))
    with pytest.raises(InputError) as err:
        read_image(tmp_path / "big.png")
    msg = str(err.value)
    assert "8000x6000 px" in msg and "48.0 megapixels" in msg and "-resize 91%" in msg and "--mm-per-px" in msg


def test_a_partial_photo_among_good_ones_is_a_failed_row_naming_it(photo_dir, tmp_path):
    cond = tmp_path / "dry"
    cond.mkdir()
    (cond / "a.jpg").write_bytes((photo_dir / "good.jpg").read_bytes())
    jpg = (photo_dir / "good.jpg").read_bytes()
    (cond / "b.jpg").write_bytes(jpg[: len(jpg) // 3])
    res = invoke(["measure-photo", cond, "--mm-per-px", "1", "--out", tmp_path / "p.csv"])
    assert res.exit_code == 0, res.output
    rows = pd.read_csv(tmp_path / "p.csv").set_index("photo")
    assert rows.loc[str(cond / "a.jpg"), "status"] == "ok"
    assert abs(rows.loc[str(cond / "a.jpg"), "angle_deg"] - 35.0) < 1.5
    bad = rows.loc[str(cond / "b.jpg")]
    assert bad["status"] == "failed" and "does not decode completely" in bad["reason"]
    assert str(cond / "b.jpg") in res.stderr
    assert [p.name for p in (tmp_path / "p_annotated").iterdir()] == ["dry_a_annotated.png"]


# =================================================================================== inconsistent designs
def _design(case_dir=TINY):
    return design_for_case(load_case(case_dir))


def _edit_design(kind):
    """(design table, words of the message) for one kind of inconsistent design file (tiny case)."""
    d = _design()
    if kind == "coded and actual disagree":
        d.loc[2, "restitution_coded"] = 1.0  # actual stays at the -1 level
        return d, ["row 4.restitution_coded = 1.0", "(run R03)", "coded -1"]
    if kind == "non-numeric cell":
        d["friction"] = d["friction"].astype(object)
        d.loc[1, "friction"] = "abc"
        return d, ["row 3.friction = 'abc'", "finite number"]
    if kind == "infinity":
        d.loc[4, "rolling_friction"] = math.inf
        d.loc[4, "rolling_friction_coded"] = math.inf
        return d, ["row 6.rolling_friction", "inf", "finite number"]
    if kind == "coded beyond alpha":
        d.loc[8, "restitution_coded"] = 2.0
        d.loc[8, "restitution"] = 0.3 + 2.0 * 0.14
        return d, ["row 10.restitution_coded = 2.0", "±1.682"]
    if kind == "repeated run id":
        d.loc[2, "run_id"] = d.loc[0, "run_id"]
        return d, ["row 4.run_id = 'R01'", "row 2 has it too"]
    if kind == "factor column missing":
        return d.drop(columns=["friction", "friction_coded"]), ["'friction'", "friction_coded"]
    if kind == "no run_id":
        return d.drop(columns=["run_id"]), ["must include 'run_id'"]
    raise AssertionError(kind)


DESIGN_KINDS = ["coded and actual disagree", "non-numeric cell", "infinity", "coded beyond alpha",
                "repeated run id", "factor column missing", "no run_id"]


@pytest.mark.parametrize("kind", DESIGN_KINDS)
def test_inconsistent_design_files_are_refused_before_any_solver_starts(tmp_path, kind):
    table, words = _edit_design(kind)
    path = tmp_path / "design.csv"
    table.to_csv(path, index=False)
    before = tree(tmp_path)
    res = invoke(["run", path, "--case", TINY, "--out", tmp_path / "campaign", "--no-progress"])
    refused(res, path, *words)
    assert tree(tmp_path) == before  # no campaign folder, no runs/, no results.csv


def test_design_values_outside_the_bounds_or_what_liggghts_runs_are_refused(tmp_path):
    """An actual value outside the factor's bounds (inside alpha), and the paper's axial restitution 0.048 —
    which the paper's case designs, fits and states, but LIGGGHTS cannot run."""
    case = case_copy(tmp_path, lambda s: s.replace("low = 0.30\nhigh = 0.60\nbounds = [0.0, 10.0]",
                                                   "low = 0.30\nhigh = 0.60\nbounds = [0.25, 10.0]"))
    d = _design()  # the tiny case's own design, friction axial 0.198
    d = d[d["friction"] >= 0.25].reset_index(drop=True)
    d.loc[0, "friction"], d.loc[0, "friction_coded"] = 0.22, (0.22 - 0.45) / 0.15
    d.to_csv(tmp_path / "d.csv", index=False)
    res = invoke(["run", tmp_path / "d.csv", "--case", case, "--out", tmp_path / "o1"])
    refused(res, tmp_path / "d.csv", "row 2.friction = 0.22", "[0.25, 10]")
    assert not (tmp_path / "o1").exists()

    res = invoke(["design", PAPER, "--out", tmp_path / "paper.csv"])
    assert res.exit_code == 0 and "warning:" in res.stderr and "LIGGGHTS" in res.stderr
    res = invoke(["run", tmp_path / "paper.csv", "--case", PAPER, "--out", tmp_path / "o2"])
    refused(res, "row 10.restitution = 0.04773", "(run R09)", "0.05 < coefficientRestitution <= 1")
    assert not (tmp_path / "o2").exists()


def test_designs_by_one_column_kind_get_the_other_and_fit_checks_both(tmp_path):
    """A design with only actual columns is coded from the case (and the reverse); a results table whose
    coded and actual columns disagree is refused by fit as it is by run."""
    from cotton_calib.doe.design import read_design

    case = load_case(TINY)
    full = _design()
    full.drop(columns=[f"{n}_coded" for n in case.factor_names]).to_csv(tmp_path / "actual.csv", index=False)
    full.drop(columns=case.factor_names).to_csv(tmp_path / "coded.csv", index=False)
    for name in ("actual.csv", "coded.csv"):
        got = read_design(tmp_path / name, case)
        for n in case.factor_names:
            np.testing.assert_allclose(got[n], full[n], rtol=0, atol=1e-12)
            np.testing.assert_allclose(got[f"{n}_coded"], full[f"{n}_coded"], rtol=0, atol=1e-12)
    # a results table: the paper's responses on the tiny design, one coded cell off by 0.5
    res = full.copy()
    res["angle_deg"] = pd.read_csv(PAPER / "table3_ccd.csv")["angle_mean"].to_numpy()
    res.to_csv(tmp_path / "results.csv", index=False)
    ok = invoke(["fit", tmp_path / "results.csv", "--case", TINY, "--out-dir", tmp_path / "fit"])
    assert ok.exit_code == 0, ok.output
    res.loc[6, "friction_coded"] += 0.5
    res.to_csv(tmp_path / "bad.csv", index=False)
    for extra in (["--case", TINY], []):  # with the case, and with the coding read off the table itself
        before = tree(tmp_path)
        out = invoke(["fit", tmp_path / "bad.csv", *extra, "--out-dir", tmp_path / "fit2"])
        refused(out, tmp_path / "bad.csv", "row 8.friction_coded", "(run R07)")
        assert tree(tmp_path) == before


# ========================================================================================== unknown factors
def test_factors_that_reach_no_deck_parameter_are_refused(tmp_path):
    named = case_copy(tmp_path, lambda s: s.replace('name = "rolling_friction"', 'name = "cohesion"'), name="a")
    res = invoke(["design", named, "--out", tmp_path / "d.csv"])
    refused(res, named / "case.toml", "factors[2].name = 'cohesion'", "one of restitution, friction, rolling_friction")
    off = case_copy(tmp_path, lambda s: s.replace('rolling_model = "cdt"', 'rolling_model = "off"'), name="b")
    res = invoke(["design", off, "--out", tmp_path / "d.csv"])
    refused(res, off / "case.toml", "factors[2].name = 'rolling_friction'", "rolling_model = 'off'")
    zero = case_copy(tmp_path, lambda s: s.replace("rolling_friction_scale = 5.0", "rolling_friction_scale = 0"),
                     name="c")
    refused(invoke(["design", zero, "--out", tmp_path / "d.csv"]), "rolling_friction_scale = 0")
    assert not (tmp_path / "d.csv").exists()


def test_every_allowed_factor_changes_a_line_the_solver_reads(tmp_path):
    """The allowed names are the renderer's: each one, from its low to its high level, changes a deck line
    that is not a comment (what a factor named 'cohesion' never did)."""
    from cotton_calib.sim.render import render_run

    case = load_case(TINY)
    for f in case.factors:
        decks = []
        for level in (f.low, f.high):
            d = tmp_path / f"{f.name}-{level}"
            render_run(case, {f.name: level}, 100003, d)
            decks.append([ln for ln in (d / "in.deck").read_text().splitlines()
                          if ln.strip() and not ln.lstrip().startswith("#")])
        assert decks[0] != decks[1], f.name
    assert set(case.factor_names) <= set(factor_names())


# ==================================================================================== out-of-physics designs
PHYSICS = [
    ("restitution above 1 (alpha face)",
     lambda s: s.replace("low = 0.16\nhigh = 0.44\nbounds = [0.05, 1.0]", "low = 0.5\nhigh = 3.0\nbounds = [0.0, 5.0]")
     .replace('alpha = "rotatable"', 'alpha = "face"'),
     ["factors[0].high = 3.0", "[0, 1] (the physical range of restitution)"]),
    ("axial restitution above 1 under wide bounds",
     lambda s: s.replace("low = 0.16\nhigh = 0.44\nbounds = [0.05, 1.0]",
                         "low = 0.6\nhigh = 0.95\nbounds = [0.0, 5.0]"),
     ["case.toml: axial point", "restitution = 1.069", "physical bound 1", "largest alpha that fits"]),
    ("negative friction",
     lambda s: s.replace("low = 0.30\nhigh = 0.60\nbounds = [0.0, 10.0]",
                         "low = -0.2\nhigh = 0.60\nbounds = [-1.0, 10.0]"),
     ["factors[1].low = -0.2", "physical range of friction"]),
    ("wall restitution LIGGGHTS refuses",
     lambda s: s.replace("[walls]\nrestitution = 0.3", "[walls]\nrestitution = 0.03"),
     ["walls.restitution = 0.03", "(0.05, 1]", "LIGGGHTS"]),
    ("epsd3 rolling stiffness below 1",
     lambda s: s.replace('rolling_model = "cdt"', 'rolling_model = "epsd3"\nrolling_stiffness = 0.5'),
     ["simulation.rolling_stiffness = 0.5", "rollingStiffness >= 1"]),
    ("Young's modulus above what LIGGGHTS takes",
     lambda s: s.replace("shear_modulus = 10e6", "shear_modulus = 1e11")
     .replace("youngs_modulus_scale = 0.1", "youngs_modulus_scale = 1.0"),
     ["material.shear_modulus = 100000000000.0", "<= 1e+09 Pa"]),
]


@pytest.mark.parametrize("edit, words", [p[1:] for p in PHYSICS], ids=[p[0] for p in PHYSICS])
def test_out_of_physics_cases_and_designs_are_refused(tmp_path, edit, words):
    case = case_copy(tmp_path, edit)
    before = tree(tmp_path)
    res = invoke(["design", case, "--out", tmp_path / "out" / "design.csv"])
    refused(res, case / "case.toml", *words)
    assert tree(tmp_path) == before


# ======================================================================================== unwritable outputs
@pytest.fixture(scope="module")
def model_json(tmp_path_factory):
    d = tmp_path_factory.mktemp("model")
    assert invoke(["fit", PAPER / "table3_ccd.csv", "--case", PAPER, "--out-dir", d]).exit_code == 0
    return d / "model.json"


def _command(name, out, photo_dir, model_json, tmp_path):
    """argv of one command writing to ``out`` (a file, or a folder for fit/run/calibrate/diagnose)."""
    design = tmp_path / "design.csv"
    _design().to_csv(design, index=False)
    return {
        "design": ["design", TINY, "--out", out],
        "fit": ["fit", PAPER / "table3_ccd.csv", "--case", PAPER, "--out-dir", out],
        "optimize": ["optimize", model_json, "--target", "34", "--out", out],
        "measure-photo": ["measure-photo", photo_dir / "good.png", "--mm-per-px", "1", "--out", out],
        "run": ["run", design, "--case", TINY, "--out", out, "--no-progress"],
        "report": ["report", model_json.parent, "--out", out],
        "diagnose": ["diagnose", PAPER, "--out-dir", out],
    }[name]


DIR_OUTPUTS = {"fit", "run", "diagnose"}
WRITERS = ["design", "fit", "optimize", "measure-photo", "run", "report", "diagnose"]


@pytest.mark.parametrize("place", ["under a regular file", "in an unwritable folder", "where the other kind is"])
@pytest.mark.parametrize("name", WRITERS)
def test_outputs_that_cannot_be_written_are_one_line_errors(photo_dir, model_json, tmp_path, unwritable, name,
                                                             place):
    (tmp_path / "afile").write_text("x")
    (tmp_path / "afolder").mkdir()
    leaf = "out" if name in DIR_OUTPUTS else "out.csv"
    out = {"under a regular file": tmp_path / "afile" / leaf,
           "in an unwritable folder": unwritable / leaf,
           "where the other kind is": tmp_path / ("afile" if name in DIR_OUTPUTS else "afolder")}[place]
    argv = _command(name, out, photo_dir, model_json, tmp_path)
    before, before_model = tree(tmp_path), tree(model_json.parent)
    res = invoke(argv)
    refused(res, out)
    assert tree(tmp_path) == before and tree(model_json.parent) == before_model
    assert not (unwritable / leaf).exists()


def test_a_results_csv_that_is_a_folder_is_refused_and_no_tmp_file_is_left(tmp_path):
    from cotton_calib.files import write_text_atomic
    from cotton_calib.errors import OutputError

    design = tmp_path / "design.csv"
    _design().to_csv(design, index=False)
    (tmp_path / "c" / "results.csv").mkdir(parents=True)
    before = tree(tmp_path)
    refused(invoke(["run", design, "--case", TINY, "--out", tmp_path / "c"]), tmp_path / "c" / "results.csv",
            "is a folder")
    assert tree(tmp_path) == before
    with pytest.raises(OutputError, match="results.csv: cannot write"):  # the write itself, past the checks
        write_text_atomic(tmp_path / "c" / "results.csv", "x\n")
    assert tree(tmp_path) == before  # its temporary file is gone


# ============================================================================================= empty inputs
def _empty_input(kind, tmp_path, photo_dir, model_json):
    """(argv, words) for one 'nothing to do' input; the outputs named in argv must not appear."""
    design = _design()
    if kind == "run: design with a header only":
        design.iloc[:0].to_csv(tmp_path / "d.csv", index=False)
        return ["run", tmp_path / "d.csv", "--case", TINY, "--out", tmp_path / "o"], ["d.csv", "no rows"]
    if kind == "optimize: targets with a header only":
        (tmp_path / "t.csv").write_text("condition,angle_mean,angle_sd,n\n")
        return (["optimize", model_json, "--targets", tmp_path / "t.csv", "--out", tmp_path / "s.csv"],
                ["t.csv", "no rows"])
    if kind == "fit: results with a header only":
        design.iloc[:0].assign(angle_deg=[]).to_csv(tmp_path / "r.csv", index=False)
        return ["fit", tmp_path / "r.csv", "--case", TINY, "--out-dir", tmp_path / "f"], ["r.csv", "no rows"]
    if kind == "fit: an empty file":
        (tmp_path / "r.csv").write_bytes(b"")
        return ["fit", tmp_path / "r.csv", "--out-dir", tmp_path / "f"], ["r.csv", "empty file"]
    if kind == "report: an empty folder":
        (tmp_path / "empty").mkdir()
        return ["report", tmp_path / "empty"], ["empty", "nothing to report"]
    if kind == "measure: no heap measured":
        run = tmp_path / "camp" / "runs" / "R01-1"
        run.mkdir(parents=True)
        (run / "status.json").write_text(json.dumps({"sim_id": "R01-1", "status": "failed", "reason": "jammed"}))
        return ["measure", tmp_path / "camp", "--out", tmp_path / "m.csv"], ["measured 0 of 1 runs", "R01-1"]
    if kind == "measure-photo: masses with a header only":
        (tmp_path / "m.csv").write_text("photo,mass_g\n")
        return (["measure-photo", photo_dir / "good.png", "--mm-per-px", "1", "--masses", tmp_path / "m.csv",
                 "--out", tmp_path / "p.csv"], ["m.csv", "no rows"])
    if kind == "diagnose: physical data with a header only":
        (tmp_path / "phys.csv").write_text("condition,angle_mean,angle_sd,n\n")
        return (["diagnose", PAPER, "--physical", tmp_path / "phys.csv", "--out-dir", tmp_path / "dg"],
                ["phys.csv", "no rows"])
    raise AssertionError(kind)


EMPTY_KINDS = ["run: design with a header only", "optimize: targets with a header only",
               "fit: results with a header only", "fit: an empty file", "report: an empty folder",
               "measure: no heap measured", "measure-photo: masses with a header only",
               "diagnose: physical data with a header only"]


@pytest.mark.parametrize("kind", EMPTY_KINDS)
def test_nothing_to_do_is_an_error_not_success(tmp_path, photo_dir, model_json, kind):
    argv, words = _empty_input(kind, tmp_path, photo_dir, model_json)
    before = tree(tmp_path)
    refused(invoke(argv), *words)
    assert tree(tmp_path) == before


def test_diagnose_from_one_or_two_conditions_says_what_cannot_be_judged(tmp_path):
    rows = (PAPER / "physical.csv").read_text().splitlines()
    (tmp_path / "one.csv").write_text("\n".join(rows[:2]) + "\n")
    res = invoke(["diagnose", PAPER, "--physical", tmp_path / "one.csv", "--out-dir", tmp_path / "dg", "--details"])
    assert res.exit_code == 0, res.output
    assert "pattern not judged" in res.output and "a pattern needs 2 or more conditions" in res.output
    assert "constant offset" not in res.output and "nan" not in res.output
    (tmp_path / "two.csv").write_text("\n".join(rows[:3]) + "\n")
    res = invoke(["diagnose", PAPER, "--physical", tmp_path / "two.csv", "--out-dir", tmp_path / "dg2", "--details"])
    assert res.exit_code == 0, res.output
    assert "trend not testable" in res.output and "nan" not in res.output


# ================================================================================= other one-line errors
@pytest.mark.parametrize("doc", ["[1, 2]", "3", '"model"', "null"])
def test_optimize_on_json_that_is_not_an_object(tmp_path, doc):
    (tmp_path / "m.json").write_text(doc)
    before = tree(tmp_path)
    refused(invoke(["optimize", tmp_path / "m.json", "--target", "34", "--out", tmp_path / "s.csv"]),
            "m.json", "not a cotton-calib model.json")
    assert tree(tmp_path) == before


def test_scheduler_addresses_and_executor_options(tmp_path):
    design = tmp_path / "design.csv"
    _design().to_csv(design, index=False)
    before = tree(tmp_path)
    for address in ("not-an-address", "tcp://host-without-port", "http://x:1"):
        refused(invoke(["run", design, "--case", TINY, "--out", tmp_path / "o", "--executor", "dask",
                        "--scheduler", address]), address, "[tcp://]HOST:PORT")
        # --scheduler alone implies dask: the address is checked the same way, not ignored
        refused(invoke(["run", design, "--case", TINY, "--out", tmp_path / "o", "--scheduler", address]), address)
    refused(invoke(["run", design, "--case", TINY, "--out", tmp_path / "o", "--executor", "local",
                    "--scheduler", "tcp://127.0.0.1:8786"]), "--executor local", "--scheduler implies dask")
    assert tree(tmp_path) == before


def test_a_missing_solver_is_found_once_before_the_campaign(tmp_path, monkeypatch):
    monkeypatch.setenv("COTTON_CALIB_LIGGGHTS", "liggghts-that-is-not-installed")
    design = tmp_path / "design.csv"
    _design().to_csv(design, index=False)
    before = tree(tmp_path)
    refused(invoke(["run", design, "--case", TINY, "--out", tmp_path / "c", "--workers", "1", "--no-progress"]),
            "liggghts-that-is-not-installed", "not found", "apt-get install -y liggghts")
    assert tree(tmp_path) == before  # no runs/, no results.csv


def test_solver_errors_about_the_input_are_told_from_the_others(tmp_path):
    from cotton_calib.sim.simulator import input_error

    out = tmp_path / "solver.out"
    out.write_text("LIGGGHTS (Version ...)\nReading deck\nERROR: rollingStiffness >= 1 required for SI units\n")
    assert input_error(out, "ERROR: rollingStiffness >= 1 required for SI units")
    out.write_text("Setting up run ...\nStep Atoms KinEng\n0 10 0\nERROR: Out of range atoms - cannot compute\n")
    assert not input_error(out, "ERROR: Out of range atoms - cannot compute")  # the dynamics: a new seed may pass
    out.write_text("Step Atoms KinEng\n0 10 0\nERROR: Illegal fix insert/pack command\n")
    assert input_error(out, "ERROR: Illegal fix insert/pack command")


def test_fit_without_out_dir_writes_beside_its_input_not_into_the_working_folder(tmp_path):
    (tmp_path / "data").mkdir()
    (tmp_path / "cwd").mkdir()
    table = tmp_path / "data" / "table3_ccd.csv"
    table.write_bytes((PAPER / "table3_ccd.csv").read_bytes())
    res = invoke(["fit", table, "--case", PAPER, "--reduce"], cwd=tmp_path / "cwd")
    assert res.exit_code == 0, res.output
    assert tree(tmp_path / "cwd") == set()
    assert {"anova.csv", "model.json"} <= tree(tmp_path / "data")


@pytest.mark.parametrize("name, text", [("model.json", "{not json"), ("model.json", "[1, 2]"),
                                        ("calibration.json", '"text"'), ("results.csv", "")])
def test_report_on_a_corrupt_stage_file_names_it(tmp_path, name, text):
    (tmp_path / "design.csv").write_text("run_id,restitution\nR01,0.3\n")
    (tmp_path / name).write_text(text)
    before = tree(tmp_path)
    res = invoke(["report", tmp_path])
    if name == "results.csv":  # an empty stage file is an empty section, not a corrupt one
        assert res.exit_code == 0, res.output
        return
    refused(res, tmp_path / name)
    assert tree(tmp_path) == before


@pytest.mark.parametrize("option, text, words", [
    ("--model", "{not json", ["m.txt", "not valid JSON"]),
    ("--model", "[]", ["m.txt", "not a cotton-calib model.json"]),
    ("--verification", "condition,angle_mean\n", ["m.txt", "no rows"]),
])
def test_a_failed_diagnosis_leaves_no_folder(tmp_path, option, text, words):
    (tmp_path / "m.txt").write_text(text)
    before = tree(tmp_path)
    refused(invoke(["diagnose", PAPER, option, tmp_path / "m.txt", "--out-dir", tmp_path / "dg"]), *words)
    assert tree(tmp_path) == before
