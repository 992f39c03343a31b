"""Shared fixtures: the repository's cases, the paper's published tables, a real Dask cluster on loopback.

A test marked ``liggghts`` runs the real solver; it is skipped, saying so, where the solver of the stem model
it needs is not installed (``superquadric`` in its keywords: the superquadric build)."""

import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from cotton_calib import CASES
from cotton_calib.errors import SolverError
from cotton_calib.sim.liggghts import liggghts_binary


def _missing(model: str) -> str | None:
    try:
        liggghts_binary(model)
    except SolverError as exc:
        return str(exc)
    return None


def pytest_collection_modifyitems(config, items):
    missing = {}
    for item in items:
        if "liggghts" not in item.keywords:
            continue
        model = "superquadric" if "superquadric" in item.keywords else "multisphere"
        if model not in missing:
            missing[model] = _missing(model)
        if missing[model]:
            item.add_marker(pytest.mark.skip(reason=f"needs the real solver: {missing[model]}"))


@pytest.fixture(scope="session")
def paper_case_dir() -> Path:
    return CASES / "liang2022"


@pytest.fixture(scope="module")
def paper(paper_case_dir):
    """The paper case's inputs to the diagnosis: case, physical angles, Table 5's verification, Eq. 3."""
    from cotton_calib.case import load_case
    from cotton_calib.diagnosis import gap as d
    from cotton_calib.diagnosis import observations as ov

    case = load_case(paper_case_dir)
    phys = ov.read_physical(paper_case_dir / "physical.csv")
    conds = [t.condition for t in case.targets]
    ver = ov.read_verification(case.data["verification"], case.factor_names, conds,
                               [t.moisture for t in case.targets])
    return case, phys, ver, d.load_surface(case)


@pytest.fixture(scope="session")
def tiny_case_dir() -> Path:
    return CASES / "tiny"


def _free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def dask_cluster(tmp_path):
    """A real ``dask scheduler`` and two ``dask worker`` processes on loopback (cleaned up by pid)."""
    port = _free_port()
    addr = f"tcp://127.0.0.1:{port}"
    bindir = os.path.dirname(sys.executable)
    dask = shutil.which("dask", path=bindir + os.pathsep + os.environ.get("PATH", ""))
    if dask is None:
        pytest.skip("dask command not installed")
    procs = [subprocess.Popen([dask, "scheduler", "--host", "127.0.0.1", "--port", str(port),
                               "--dashboard-address", ":0", "--no-show"],
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)]
    time.sleep(2)
    for i in range(2):
        procs.append(subprocess.Popen([dask, "worker", addr, "--nthreads", "1", "--nworkers", "1",
                                       "--no-dashboard", "--local-directory", str(tmp_path / f"w{i}")],
                                      stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                                      start_new_session=True))
    try:
        from distributed import Client
        with Client(addr, timeout="30s") as c:
            c.wait_for_workers(2, timeout=60)
        yield addr
    finally:
        for p in reversed(procs):
            try:
                os.killpg(p.pid, signal.SIGTERM)
            except ProcessLookupError:
                pass
        for p in procs:
            try:
                p.wait(timeout=15)
            except subprocess.TimeoutExpired:
                os.killpg(p.pid, signal.SIGKILL)
                p.wait()
