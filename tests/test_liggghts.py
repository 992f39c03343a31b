"""The solver wrapper: missing binary, parsed error line, timeout — with the real binary."""

import time

import pytest

from cotton_calib.errors import SolverError
from cotton_calib.sim.liggghts import command, discharge_time, parse_markers, parse_thermo, run_solver


def test_missing_binary_names_the_install_command(monkeypatch):
    monkeypatch.setenv("COTTON_CALIB_LIGGGHTS", "liggghts-does-not-exist")
    with pytest.raises(SolverError, match="apt-get install -y liggghts"):
        command()


@pytest.mark.liggghts  # the argv names the installed binary
def test_mpirun_argv_for_several_procs():
    argv = command("in.deck", procs=2)
    i = argv.index("-np")
    assert argv[i + 1] == "2" and "--allow-run-as-root" in argv and argv[-4:-2] == ["-in", "in.deck"]


@pytest.mark.liggghts
def test_error_line_is_parsed(tmp_path):
    (tmp_path / "in.deck").write_text("units si\natom_style sphere\nfix 1 all no/such/fix\n")
    res = run_solver(tmp_path, timeout=60)
    assert not res.ok and res.returncode != 0
    assert res.error.startswith("ERROR") and "fix" in res.error.lower()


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


LOG = """\
    Step    Atoms             ke          above
       0        0              0              0
       1     1000          1e-11           1000
Loop time of 0.1 on 1 procs for 1 steps with 1000 atoms
WARNING: something (./src/x.cpp:1)
    Step    Atoms             ke          above
     100     1000          1e-05           1000
     200     1000          1e-05            500
     300     1000          1e-05             50
     400     1000          1e-07              0
Loop time of 0.1 on 1 procs for 300 steps with 1000 atoms
"""


def test_discharge_time_is_interpolated_from_the_thermo_rows(tmp_path):
    (tmp_path / "log.liggghts").write_text(LOG)
    rows = parse_thermo(tmp_path / "log.liggghts", "above")
    assert rows[0] == (0, 0.0) and rows[-1] == (400, 0.0) and len(rows) == 6
    # 90 % of 1000 out = 100 left: between step 200 (500) and 300 (50) at 200 + 400/450 * 100
    t = discharge_time(rows, dt=1e-3, start_step=100, end_after=100, total=1000)
    assert t == pytest.approx((200 + 400 / 450 * 100 - 100) * 1e-3)
    # the empty box before the insertion (step 0) does not count; a jam never crosses
    assert discharge_time([(0, 0.0), (1, 1000.0), (100, 800.0)], 1e-3, 1, 1, 1000) is None
    assert parse_thermo(tmp_path / "missing.log", "above") == []
