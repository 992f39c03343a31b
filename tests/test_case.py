"""Case files: the shipped cases load; every kind of bad field is a one-line CaseError naming file/field/range."""

import pytest
from click.testing import CliRunner

from cotton_calib import CASES
from cotton_calib.case import load_case, load_targets
from cotton_calib.cli import main
from cotton_calib.errors import CaseError


@pytest.mark.parametrize("name", ["liang2022", "quick", "quick-multisphere", "tiny", "tiny-superquadric"])
def test_shipped_cases_load(name):
    case = load_case(CASES / name)
    assert case.name == name
    assert case.factor_names == ["restitution", "friction", "rolling_friction"]
    assert all(f.low < f.high for f in case.factors)
    assert len(case.targets) >= 1 and all(0 < t.angle_mean < 90 for t in case.targets)
    assert len(case.hash) == 12


def test_paper_case_values(paper_case_dir):
    case = load_case(paper_case_dir / "case.toml")
    r = case.factor("restitution")
    assert (r.low, r.high, r.bounds, r.min_exclusive) == (0.15, 0.45, (0.0, 1.0), True)
    assert case.material.youngs_modulus == pytest.approx(2 * 10e6 * 1.35)
    assert [t.angle_mean for t in case.targets] == [33.49, 34.98, 31.38, 33.08]
    assert set(case.data) >= {"ccd_results", "anova", "verification"}
    assert all(p.exists() for p in case.data.values())


def _write(tmp_path, text, base="tiny"):
    src = (CASES / base / "case.toml").read_text()
    d = tmp_path / "case"
    d.mkdir(exist_ok=True)
    (d / "physical.csv").write_text((CASES / base / "physical.csv").read_text())
    (d / "case.toml").write_text(text(src) if callable(text) else text)
    return d / "case.toml"


BAD = [
    # (edit of the tiny case, words the message must contain)
    (lambda s: s + "\n[broken\n", ["not valid TOML"]),
    (lambda s: s.replace("[stems]\n", "[stems]\ncolour = 3\n"), ["stems.colour", "known field"]),
    (lambda s: s.replace("[material]\n", "[material]\nposion = 0.3\n"), ["material.posion"]),
    (lambda s: s.replace("poisson = 0.35", "poisson = 0.7"), ["material.poisson", "0.7", "[0, 0.5)"]),
    (lambda s: s.replace("count = 40", "count = 0"), ["stems.count", "integer in [1"]),
    (lambda s: s.replace("count = 40", "count = 12.5"), ["stems.count", "integer"]),
    (lambda s: s.replace("count = 40", 'count = "many"'), ["stems.count", "'many'"]),
    (lambda s: s.replace('release = "lift"', 'release = "drop"'), ["apparatus.release", "lift, gate"]),
    (lambda s: s.replace("high = 0.44", "high = 1.2", 1), ["factors[0].high", "1.2", "(0.05, 1]"]),
    (lambda s: s.replace("low = 0.16", "low = 0.05", 1), ["factors[0].low", "(0.05, 1]"]),
    (lambda s: s.replace("low = 0.30", "low = 0.9", 1), ["factors[1].high", "> low"]),
    (lambda s: s.replace("alpha = \"rotatable\"", "alpha = \"steep\""), ["design.alpha", "rotatable"]),
    (lambda s: s.replace("schema_version = 1", "schema_version = 7"), ["schema_version", "7"]),
    (lambda s: s + "\n[extras]\nx = 1\n", ["extras", "known section"]),
    (lambda s: s.replace('targets = "physical.csv"', 'targets = "absent.csv"'), ["absent.csv", "not found"]),
    (lambda s: s.replace("dump_vtk", "dump_vtk_old") if "dump_vtk" in s else s.replace(
        "[simulation]\n", "[simulation]\ndump_vtk = \"yes\"\n"), ["simulation.dump_vtk"]),
]


@pytest.mark.parametrize("edit, words", BAD)
def test_bad_fields_one_line_errors(tmp_path, edit, words):
    path = _write(tmp_path, edit)
    with pytest.raises(CaseError) as err:
        load_case(path)
    msg = str(err.value)
    assert "\n" not in msg
    assert str(path.parent) in msg or "absent.csv" in msg
    for w in words:
        assert w in msg, (w, msg)


def test_bad_targets_csv(tmp_path):
    p = tmp_path / "physical.csv"
    p.write_text("condition,angle_mean,angle_sd,n\ndry,95,2,20\n")
    with pytest.raises(CaseError, match=r"row 2.angle_mean = 95.0; allowed: number in \(0, 90\)"):
        load_targets(p)
    p.write_text("condition,angle,angle_sd,n\ndry,35,2,20\n")
    with pytest.raises(CaseError, match="angle_mean"):
        load_targets(p)


def test_missing_case(tmp_path):
    with pytest.raises(CaseError, match="case file not found"):
        load_case(tmp_path / "nothing")


def test_cli_reports_case_errors_without_traceback(tmp_path):
    path = _write(tmp_path, lambda s: s.replace("poisson = 0.35", "poisson = 0.7"))
    r = CliRunner().invoke(main, ["design", str(path), "--out", str(tmp_path / "d.csv")])
    assert r.exit_code != 0
    assert r.output.startswith("error: ") and "material.poisson" in r.output
    assert "Traceback" not in r.output and r.output.strip().count("\n") == 0


def test_simulation_hash_ignores_what_cannot_change_a_simulation(tmp_path):
    base = load_case(_write(tmp_path, lambda s: s))
    same = load_case(_write(tmp_path, lambda s: "# a comment\n" + s.replace("azimuths = 4", "azimuths = 6")))
    assert same.hash != base.hash and same.simulation_hash == base.simulation_hash
    other = load_case(_write(tmp_path, lambda s: s.replace("count = 40", "count = 41")))
    assert other.simulation_hash != base.simulation_hash


def test_simulation_hash_leaves_out_fields_the_release_mode_does_not_use(tmp_path):
    from dataclasses import replace

    base = load_case(_write(tmp_path, lambda s: s))
    assert base.apparatus.release == "lift"
    pour_rate = base.with_changes(apparatus=replace(base.apparatus, pour_rate=77.0))
    timeout = base.with_changes(simulation=replace(base.simulation, timeout=99.0))
    assert pour_rate.simulation_hash == base.simulation_hash == timeout.simulation_hash
    lift = base.with_changes(apparatus=replace(base.apparatus, lift_speed=base.apparatus.lift_speed * 2))
    assert lift.simulation_hash != base.simulation_hash
    pour = base.with_changes(apparatus=replace(base.apparatus, release="pour"))
    faster = pour.with_changes(apparatus=replace(pour.apparatus, pour_rate=pour.apparatus.pour_rate * 2))
    slower_lift = pour.with_changes(apparatus=replace(pour.apparatus, lift_speed=0.01))
    assert faster.simulation_hash != pour.simulation_hash == slower_lift.simulation_hash != base.simulation_hash
