"""A non-editable install: the wheel carries the templates, the bundled cases and the solver's models, and the
command works from any folder — design → run on the tiny case with the real LIGGGHTS."""

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pandas as pd
import pytest

from cotton_calib import ROOT


@pytest.mark.liggghts
@pytest.mark.slow
@pytest.mark.timeout(900)
def test_a_non_editable_install_designs_and_runs_the_tiny_case_from_another_folder(tmp_path):
    target, work, source = tmp_path / "site", tmp_path / "elsewhere", tmp_path / "source"
    work.mkdir()
    # a copy of the sources, so that the build leaves nothing in the checkout and takes nothing stale from it
    shutil.copytree(ROOT, source, ignore=shutil.ignore_patterns(".git", "build", "dist", "out", "*.egg-info",
                                                                "__pycache__", ".pytest_cache"))
    pip = subprocess.run([sys.executable, "-m", "pip", "install", "--quiet", "--no-deps", "--target", str(target),
                          str(source)], capture_output=True, text=True, timeout=600)
    assert pip.returncode == 0, pip.stderr
    for shipped in ("templates/deck.in.j2", "templates/partials/stems.j2", "cases/tiny/case.toml",
                    "cases/liang2022/table5_verification.csv", "solver/style_contact_model_user.whitelist"):
        assert (target / "cotton_calib" / shipped).is_file(), shipped
    env = {**os.environ, "PYTHONPATH": str(target)}
    where = subprocess.run([sys.executable, "-c", "import cotton_calib; print(cotton_calib.__file__, cotton_calib.TEMPLATES)"],
                           cwd=work, env=env, capture_output=True, text=True, check=True).stdout.split()
    assert all(Path(p).is_relative_to(target) for p in where), where  # the install, not the checkout
    cli = [str(target / "bin" / "cotton-calib")]

    def run(*args):
        return subprocess.run(cli + list(args), cwd=work, env=env, capture_output=True, text=True, timeout=600)

    design = run("design", "cases/tiny", "--out", "design.csv")  # a bundled case, by its name in cases/
    assert design.returncode == 0, design.stderr
    table = pd.read_csv(work / "design.csv")
    assert len(table) == 20
    table.head(1).to_csv(work / "one.csv", index=False)  # one simulation: the point is the install
    done = run("run", "one.csv", "--case", "cases/tiny", "--workers", "1", "--no-progress")
    assert done.returncode == 0, done.stdout + done.stderr
    assert "1 of 1 simulations ok" in done.stdout
    results = pd.read_csv(work / "results.csv")
    assert results.loc[0, "status"] == "ok" and 0 < results.loc[0, "angle_deg"] < 90
    assert (work / "runs" / "R01-1" / "in.deck").is_file()
