"""The solver wrapper: missing binary, parsed error line, timeout — with the real binary."""

import shutil
import time

import pytest

from cotton_calib.errors import SolverError
from cotton_calib.liggghts import command, parse_markers, run_solver

needs_liggghts = pytest.mark.skipif(shutil.which("liggghts") is None, reason="liggghts not installed")


def test_missing_binary_names_the_install_command(monkeypatch):
    monkeypatch.setenv("COTTON_CALIB_LIGGGHTS", "liggghts-does-not-exist")
    with pytest.raises(SolverError, match="apt-get install -y liggghts"):
        command()


@needs_liggghts
def test_mpirun_argv_for_several_procs():
    argv = command("in.deck", procs=2)
    i = argv.index("-np")
    assert argv[i + 1] == "2" and "--allow-run-as-root" in argv and argv[-4:-2] == ["-in", "in.deck"]


@needs_liggghts
@pytest.mark.liggghts
def test_error_line_is_parsed(tmp_path):
    (tmp_path / "in.deck").write_text("units si\natom_style sphere\nfix 1 all no/such/fix\n")
    res = run_solver(tmp_path, timeout=60)
    assert not res.ok and res.returncode != 0
    assert res.error.startswith("ERROR") and "fix" in res.error.lower()


@needs_liggghts
@pytest.mark.liggghts
def test_timeout_kills_the_solver(tmp_path):
    (tmp_path / "in.deck").write_text(
        "units si\natom_style sphere\nregion b block 0 1 0 1 0 1\ncreate_box 1 b\n"
        "label a\nprint \"COTTON check 1 energy 1.0 calm 0\"\nshell sleep 0.2\njump SELF a\n")
    t0 = time.perf_counter()
    res = run_solver(tmp_path, timeout=2)
    assert res.timed_out and res.returncode is None and not res.ok
    assert time.perf_counter() - t0 < 10
    assert parse_markers(res.markers)["last_energy"] == 1.0
