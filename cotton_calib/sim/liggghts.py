"""The one place that starts LIGGGHTS.

An argv list (no shell), a working directory, a wall-clock timeout, the solver's output in a file, a checked
exit code and the ``ERROR ...`` line parsed out of it. Output is unbuffered (``stdbuf -o0``) because with
redirected output an MPI abort can otherwise drop the error text. ``procs > 1`` runs under
``mpirun --allow-run-as-root -np N`` (the deck then says ``processors N 1 1``).
"""

from __future__ import annotations

import os
import re
import shutil
import signal
import subprocess
import time
from dataclasses import dataclass, field
from pathlib import Path

from ..errors import SolverError

INSTALL_HINT = "install it with: apt-get update && apt-get install -y liggghts"
SQ_HINT = ("build it once with: bash scripts/build-superquadric.sh (scripts/install.sh runs it), or point "
           "$COTTON_CALIB_LIGGGHTS_SQ at a LIGGGHTS built with superquadrics")
_ERROR = re.compile(r"^(ERROR[^\n]*)", re.M)
_COTTON = re.compile(r"^COTTON (.*)$", re.M)


def _cache_root() -> Path:
    return Path(os.environ.get("COTTON_CALIB_CACHE", Path.home() / ".cache" / "cotton-calib"))


def models_hash() -> str:
    """SHA-1 of the files in ``solver/`` (contact models, model whitelist) that the superquadric build compiles
    in, as the build script records it in BUILD_INFO: a build of other models is not this tool's solver."""
    import hashlib

    from .. import SOLVER

    data = b"".join(p.read_bytes() for p in sorted(SOLVER.iterdir()) if p.is_file())
    return hashlib.sha1(data).hexdigest()


def superquadric_binary() -> str | None:
    """Path of the superquadric build (``$COTTON_CALIB_LIGGGHTS_SQ``, else the newest build in the cache that
    ``scripts/build-superquadric.sh`` fills with this tool's contact models); None when there is none."""
    env = os.environ.get("COTTON_CALIB_LIGGGHTS_SQ")
    if env:
        return shutil.which(env) or (env if os.access(env, os.X_OK) else None)
    want = f"models={models_hash()}"
    builds = []
    for b in (_cache_root() / "liggghts-superquadric").glob("*/liggghts"):
        try:
            info = (b.parent / "BUILD_INFO").read_text().split()
        except OSError:
            continue
        if want in info and os.access(b, os.X_OK):
            builds.append(b)
    return str(max(builds, key=lambda p: p.stat().st_mtime)) if builds else None


def liggghts_binary(model: str = "multisphere") -> str:
    """Path of the solver for a stem model: Debian's ``liggghts`` (or ``$COTTON_CALIB_LIGGGHTS``) for
    multisphere stems, the superquadric build for superquadric stems; SolverError naming the install step
    that gives it when it is missing."""
    if model == "superquadric":
        path = superquadric_binary()
        if path is None:
            raise SolverError(f"superquadric stems need a LIGGGHTS built with superquadrics and this tool's contact "
                              f"models, and none was found; {SQ_HINT}")
        return path
    name = os.environ.get("COTTON_CALIB_LIGGGHTS", "liggghts")
    path = shutil.which(name)
    if path is None:
        raise SolverError(f"LIGGGHTS binary '{name}' not found on PATH; {INSTALL_HINT}")
    return path


@dataclass
class SolverResult:
    """What one solver process did."""

    returncode: int | None  # None after a timeout
    wall_s: float
    timed_out: bool
    error: str  # first 'ERROR ...' line of the output, '' when none
    output: Path  # file holding stdout + stderr
    markers: list[str] = field(default_factory=list)  # 'COTTON ...' lines the deck printed
    cpu_s: float = 0.0  # user + system CPU of the solver's process tree (all MPI ranks)

    @property
    def ok(self) -> bool:
        return self.returncode == 0 and not self.timed_out and not self.error


def command(deck: str = "in.deck", procs: int = 1, log: str = "log.liggghts", model: str = "multisphere") -> list[str]:
    """The argv that runs ``deck`` (relative to the run directory) with the solver for the stem ``model``."""
    argv = []
    if shutil.which("stdbuf"):
        argv += ["stdbuf", "-o0", "-e0"]
    if procs > 1:
        mpirun = shutil.which("mpirun")
        if mpirun is None:
            raise SolverError(f"procs = {procs} needs mpirun on PATH; install it with: apt-get install -y openmpi-bin")
        argv += [mpirun, "--allow-run-as-root", "-np", str(procs)]
    argv += [liggghts_binary(model), "-in", deck, "-log", log]
    return argv


def run_solver(run_dir: Path, deck: str = "in.deck", procs: int = 1, timeout: float = 1800.0,
               output: str = "solver.out", log: str = "log.liggghts", model: str = "multisphere") -> SolverResult:
    """Run LIGGGHTS on ``run_dir/deck`` and wait; never raises for a failing run (see ``SolverResult``)."""
    run_dir = Path(run_dir)
    argv = command(deck, procs, log, model)
    out_path = run_dir / output
    t0 = time.perf_counter()
    cpu0 = _children_cpu()
    timed_out = False
    with open(out_path, "wb") as out:
        proc = subprocess.Popen(argv, cwd=run_dir, stdout=out, stderr=subprocess.STDOUT,
                                stdin=subprocess.DEVNULL, start_new_session=True,
                                preexec_fn=_die_with_parent)
        try:
            rc = proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            timed_out = True
            _kill_group(proc)
            rc = None
        except BaseException:  # interrupted: do not leave the solver running
            _kill_group(proc)
            raise
    wall = time.perf_counter() - t0
    cpu = _children_cpu() - cpu0  # this process runs one solver at a time (a pool or Dask worker)
    text = out_path.read_text(errors="replace")
    m = _ERROR.search(text)
    return SolverResult(returncode=rc, wall_s=wall, timed_out=timed_out, error=m.group(1).strip() if m else "",
                        output=out_path, markers=_COTTON.findall(text), cpu_s=max(cpu, 0.0))


def _children_cpu() -> float:
    import resource

    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def _die_with_parent() -> None:  # pragma: no cover - runs in the child before exec
    """Linux: deliver SIGKILL to the solver when the process that started it dies (e.g. kill -9 campaign)."""
    try:
        import ctypes

        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
    except Exception:
        pass


def _kill_group(proc: subprocess.Popen) -> None:
    try:
        os.killpg(proc.pid, signal.SIGKILL)
    except ProcessLookupError:
        pass
    proc.wait()


def parse_markers(markers: list[str]) -> dict:
    """Numbers from the deck's ``COTTON`` lines: inserted/final atoms, checks, settled flag."""
    out: dict = {"inserted_atoms": None, "final_atoms": None, "settled": False, "checks": 0, "done": False,
                 "last_energy": None}
    for m in markers:
        w = m.split()
        if w[:2] in (["inserted", "atoms"], ["filled", "atoms"]):  # a pour inserts until "filled"
            out["inserted_atoms"] = max(out["inserted_atoms"] or 0, int(float(w[2])))
        elif w[:2] == ["final", "atoms"]:
            out["final_atoms"] = int(float(w[2]))
        elif w[0] == "settled":
            out["settled"] = True
            out["checks"] = int(w[2])
        elif w[0] == "not_settled":
            out["checks"] = int(w[2])
        elif w[0] == "check":
            out["last_energy"] = float(w[3])
        elif w[0] == "done":
            out["done"] = True
    return out


def parse_thermo(log: Path, column: str) -> list[tuple[int, float]]:
    """(step, value) of one thermo ``column`` over every run of a LIGGGHTS log (header ``Step ...``)."""
    rows: list[tuple[int, float]] = []
    idx = None
    try:
        text = Path(log).read_text(errors="replace")
    except OSError:
        return rows
    for line in text.splitlines():
        w = line.split()
        if w[:1] == ["Step"]:
            idx = w.index(column) if column in w else None
            continue
        if w[:2] == ["Loop", "time"]:
            idx = None
        if idx is None or len(w) <= idx:
            continue
        try:
            rows.append((int(w[0]), float(w[idx])))
        except ValueError:  # an INFO/WARNING line inside a run
            continue
    return rows


def discharge_time(rows: list[tuple[int, float]], dt: float, start_step: int, end_after: int, total: float,
                   fraction: float = 0.9) -> float | None:
    """Time (s) from ``start_step`` until ``fraction`` of ``total`` spheres have left the funnel.

    ``rows`` are (step, spheres still inside the funnel) thermo rows; the crossing is looked for at steps
    ≥ ``end_after`` (the release, or the end of a pour) and interpolated linearly between rows. ``None``
    when it never happens (a jam) or there are no rows.
    """
    left = (1.0 - fraction) * total
    prev = None
    for step, above in rows:
        if step >= end_after and above <= left:
            if prev is not None and prev[0] >= end_after and prev[1] > above:
                t = prev[0] + (prev[1] - left) / (prev[1] - above) * (step - prev[0])
            else:
                t = step
            return max(0.0, (t - start_step) * dt)
        prev = (step, above)
    return None


def rotation_share(run_dir: Path) -> float:
    """The stems' rotational share of kinetic energy, er / (ke + er) summed over the thermo rows of the fill
    and the discharge (up to the end of a lift), from a run's log: what rolling friction damps at every
    contact, so a factor that stops reaching the contacts shows here for certain."""
    import json

    from .render import release_step

    run_dir = Path(run_dir)
    deck = json.loads((run_dir / "deck.json").read_text())
    end = release_step(deck["fill_steps"]) + deck["release_steps"]
    ke = dict(parse_thermo(run_dir / "log.liggghts", "ke"))
    er = dict(parse_thermo(run_dir / "log.liggghts", "er"))
    steps = [s for s in er if s <= end and s in ke]
    return sum(er[s] for s in steps) / sum(ke[s] + er[s] for s in steps)
