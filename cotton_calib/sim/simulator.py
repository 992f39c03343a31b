"""The simulator seam: points in, measured heaps out.

Every stage that simulates — the runner's campaigns (``run``), ``calibrate``, ``diagnose --budget`` and
``synth`` — gets its heaps from a :class:`Simulator`, never from the solver itself. The runner
(:mod:`cotton_calib.sim.runner`) owns the campaign: resume, one retry with a new seed, ``results.csv``
after every simulation, the progress display and the executor. A simulator owns one simulation:

* ``attempt(case, spec, run_dir, seed)`` makes one simulation of ``spec`` (its overrides already applied
  to ``case``) in the empty folder ``run_dir`` and says how it went (:class:`Attempt`); a failed run is an
  Attempt, never an exception;
* ``measure(case, run_dir)`` measures the heap a finished attempt left in ``run_dir`` with
  ``case.measurement`` (also later, after a measurement edit, without simulating again): one row of the
  runner's ``MEASURE_COLUMNS``; ``MeasureError`` when the heap cannot be measured;
* ``kept(run_dir)``: whether that heap is still there (a resume keeps such runs);
* ``photograph(run_dir, camera, azimuths, seed, keep)``: the observables of the heap's side photos — the
  photo path the diagnosis and ``synth`` measure every heap through, physical or simulated;
* ``check(case)`` refuses what would fail every run alike (the solver is missing); the runner calls it once
  where the runs execute;
* ``cost(case, factors)``: a run's cost relative to the others of the same simulator.

:class:`LiggghtsSimulator` is the production simulator: it renders the deck
(:mod:`~cotton_calib.sim.render`), runs LIGGGHTS (:mod:`~cotton_calib.sim.liggghts`) and measures the settled
heap (:mod:`cotton_calib.measure`). :class:`~cotton_calib.sim.analytic.AnalyticSimulator` is a known response
surface with seeded heap noise: the same campaigns in milliseconds, for tests and for benchmarking the
calibration logic.

Adding a simulator: subclass :class:`Simulator`, implement ``attempt``, ``measure``, ``kept`` and
``photograph`` (``check`` and ``cost`` have defaults), keep it picklable (process pools and Dask send it to
their workers; set ``parallel = False`` if its runs are too cheap for a process pool) and pass it as
``simulator=`` to :func:`~cotton_calib.sim.runner.run_specs`, :func:`~cotton_calib.calibrate.calibrate`,
:func:`~cotton_calib.diagnosis.diagnose` or :func:`~cotton_calib.synth.synthesize`.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping, Protocol, runtime_checkable

from ..case import Case
from ..errors import InputError, plain


@dataclass(frozen=True)
class SimSpec:
    """One simulation: ``factors`` are actual values by name; ``overrides`` replace case fields by section."""

    sim_id: str
    factors: dict
    seed: int
    run_id: str = ""
    replicate: int = 1
    coded: dict = field(default_factory=dict)
    overrides: dict = field(default_factory=dict)  # section -> {field: value}
    retry_seed: int | None = None

    def __post_init__(self):
        if not self.sim_id or "/" in self.sim_id or self.sim_id.startswith("."):
            raise InputError(f"sim_id = {plain(self.sim_id)}; allowed: a non-empty name without '/'")


#: the solver columns of status.json an attempt may fill (None where a simulator has no such number)
SOLVER_FIELDS = ("solver_wall_s", "solver_cpu_s", "sim_time_s", "steps", "particles", "bodies", "settled", "solver_error",
                 "dt_s", "rayleigh_time_s", "discharge_time_s")


@dataclass(frozen=True)
class Attempt:
    """How one simulation went: ``ok`` (a heap to measure in its folder) or failed with its one-line
    ``reason``. ``repeatable``: the same inputs and seed would fail the same way (the solver is
    deterministic), unlike a timeout or a killed solver, which depend on the machine; ``input_error``: the
    inputs themselves are wrong, so no seed can succeed (not retried). ``solver``: numbers of the run
    (:data:`SOLVER_FIELDS`), written to status.json and results.csv."""

    ok: bool
    reason: str = ""
    repeatable: bool = True
    input_error: bool = False
    solver: Mapping[str, Any] = field(default_factory=dict)

    @property
    def status(self) -> str:
        return "ok" if self.ok else "failed"


@runtime_checkable
class Simulator(Protocol):
    """Points in, measured heaps out (see the module docstring for each method's contract)."""

    name: str
    #: whether runs are worth a process pool (False: the runner runs them in this process by default)
    parallel: bool

    def check(self, case: Case) -> None:
        """Refuse (``SolverError``) what would fail every run of ``case`` alike; nothing by default."""

    def attempt(self, case: Case, spec: SimSpec, run_dir: Path, seed: int) -> Attempt:
        """One simulation of ``spec`` (overrides applied to ``case``) with ``seed``, in the empty ``run_dir``."""
        ...

    def measure(self, case: Case, run_dir: Path) -> dict:
        """The results row's measurement columns of the heap in ``run_dir`` (``MeasureError`` if none)."""
        ...

    def kept(self, run_dir: Path) -> bool:
        """Whether ``run_dir`` still holds the heap of its finished simulation."""
        ...

    def photograph(self, run_dir: Path, camera: Mapping | None = None, azimuths=(0.0,), seed: int = 0,
                   keep: bool = False) -> dict[str, float]:
        """The photo path's observables of the heap in ``run_dir`` seen from ``azimuths`` (degrees), averaged;
        with ``keep`` the photos stay in ``run_dir`` as ``photo_<azimuth>.png`` where the simulator makes any."""
        ...

    def cost(self, case: Case, factors: Mapping[str, float]) -> float:
        """Relative cost of one run of ``case`` at ``factors`` (1 by default: every run alike)."""
        return 1.0


# ------------------------------------------------------------------------------------------- LIGGGHTS
#: fraction of the stems that may leave the domain (roll off the plate) before a run counts as failed; a
#: stem or two of 400 rolling off is what a lab heap does too, and the heap is measured without them
LOST_TOLERANCE = 0.01
#: words of a LIGGGHTS ERROR about its input (a command, a file, a property value), not about the dynamics
_INPUT_WORDS = re.compile(r"\b(illegal|unknown|invalid|cannot open|required|expected)\b", re.I)


def input_error(output: Path, error: str) -> bool:
    """Whether a solver ``ERROR`` line is about the deck's input, which any seed repeats: it names an
    illegal, unknown, invalid or required input, or it came before the first time step (no thermo
    ``Step`` header yet: LIGGGHTS was still reading and setting up the deck)."""
    if _INPUT_WORDS.search(error):
        return True
    try:
        text = Path(output).read_text(errors="replace")
    except OSError:
        return False
    at = text.find(error)
    step = re.search(r"^\s*Step\s", text, re.M)
    return at >= 0 and (step is None or step.start() > at)


def read_dump_summary(path: Path, above: float = math.inf) -> tuple[int, int, int, int]:
    """(timestep, particles, bodies, bodies with a particle above ``above``) of a custom dump (bodies by ``mol``,
    or one per particle)."""
    with open(path) as fh:
        lines = fh.read().splitlines()
    step = int(lines[1])
    start = next(i for i, ln in enumerate(lines) if ln.startswith("ITEM: ATOMS"))
    cols = lines[start].split()[2:]
    data = [ln.split() for ln in lines[start + 1:] if ln.strip()]
    mol, z = cols.index("mol") if "mol" in cols else cols.index("id"), cols.index("z")  # a superquadric: one body
    bodies = len({d[mol] for d in data})
    high = len({d[mol] for d in data if float(d[z]) > above})
    return step, len(data), bodies, high


@dataclass(frozen=True)
class LiggghtsSimulator(Simulator):
    """The production simulator: the deck rendered from the case, LIGGGHTS run on it (the binary of the
    case's stem model), the run checked (lost, stuck or unsettled stems fail it) and the settled heap in
    ``final.dump`` measured (:func:`cotton_calib.measure.particles.measure_run`)."""

    name: str = "liggghts"
    parallel: bool = True
    dump_name: str = "final.dump"

    def check(self, case: Case) -> None:
        from .liggghts import liggghts_binary

        liggghts_binary(case.stems.model)

    def attempt(self, case: Case, spec: SimSpec, run_dir: Path, seed: int) -> Attempt:
        from .liggghts import parse_markers, run_solver
        from .render import render_run

        info = render_run(case, spec.factors, seed, run_dir, spec.sim_id)
        res = run_solver(run_dir, procs=case.simulation.procs, timeout=case.simulation.timeout,
                         model=case.stems.model)
        mk = parse_markers(res.markers)
        solver = {"solver_wall_s": round(res.wall_s, 3), "solver_cpu_s": round(res.cpu_s, 3), "sim_time_s": None, "steps": None,
                  "particles": mk["final_atoms"], "bodies": None, "settled": mk["settled"], "dt_s": info.dt,
                  "rayleigh_time_s": info.rayleigh_time, "solver_error": res.error}
        dump = run_dir / self.dump_name
        repeatable = not (res.timed_out or (res.returncode != 0 and not res.error))
        bad_input = bool(res.error) and input_error(res.output, res.error)

        def failed(reason):
            return Attempt(False, reason, repeatable, bad_input, solver)

        if res.timed_out:
            return failed(f"timeout after {case.simulation.timeout:g} s wall clock")
        if res.error:
            return failed(f"solver error: {res.error}")
        if res.returncode != 0:
            return failed(f"solver exited with code {res.returncode}")
        if not mk["done"] or not dump.is_file():
            return failed("deck did not finish (no final.dump)")
        step, spheres, bodies, stuck = read_dump_summary(dump, above=case.apparatus.outlet_height)
        solver.update(steps=step, sim_time_s=step * info.dt, particles=spheres, bodies=bodies,
                      discharge_time_s=_discharge_time(run_dir, case, info, spheres))
        inserted = mk["inserted_atoms"] or 0
        if bodies < case.stems.count and inserted == spheres:
            return failed(f"inserted only {bodies} of {case.stems.count} stems (insertion region too small)")
        if bodies < case.stems.count * (1 - LOST_TOLERANCE) or (spheres < inserted and bodies == case.stems.count):
            return failed(f"lost particles: {case.stems.count - bodies} of {case.stems.count} stems "
                          f"({inserted - spheres} spheres) left the domain; allowed: "
                          f"<= {100 * LOST_TOLERANCE:g} % of the stems")
        if stuck:
            return failed(f"{stuck} stems stuck in the funnel (jammed above the outlet)")
        if not mk["settled"]:
            return failed(f"heap never settled: energy {mk['last_energy']:.3g} J > "
                          f"{case.simulation.ke_threshold:g} J after max_time {case.simulation.max_time:g} s")
        if case.stems.model == "superquadric" and case.simulation.dump_vtk:
            _write_superquadric_vtk(dump, run_dir / "final_particles.vtk")
        return Attempt(True, "", repeatable, bad_input, solver)

    def measure(self, case: Case, run_dir: Path) -> dict:
        from ..measure.particles import measure_run

        return dict(measure_run(run_dir, case.measurement, dump_name=self.dump_name).to_row())

    def kept(self, run_dir: Path) -> bool:
        dump = Path(run_dir) / self.dump_name
        return dump.is_file() and dump.stat().st_size > 0

    def photograph(self, run_dir: Path, camera: Mapping | None = None, azimuths=(0.0,), seed: int = 0,
                   keep: bool = False) -> dict[str, float]:
        from ..measure.camera import measure_run_photo

        return measure_run_photo(run_dir, camera, tuple(azimuths), seed=seed, keep=keep, dump_name=self.dump_name)

    def cost(self, case: Case, factors: Mapping[str, float]) -> float:
        from .render import run_cost

        return run_cost(case, dict(factors))


def _discharge_time(run_dir: Path, case: Case, info, spheres: int) -> float | None:
    """Seconds from the outlet opening (the first insertion for a pour) until 90 % of the spheres have
    left the funnel (its interior cone), from the deck's ``above`` thermo column; None if it cannot be read."""
    from .liggghts import discharge_time, parse_thermo

    rows = parse_thermo(run_dir / "log.liggghts", "above")
    released = info.release_step
    start = 0 if case.apparatus.release == "pour" else released
    t = discharge_time(rows, info.dt, start, released, float(spheres))
    return None if t is None else round(t, 4)


def _write_superquadric_vtk(dump: Path, out: Path) -> None:
    """ParaView file of a superquadric heap (the solver's own VTK dump is not built; see ``measure/vtk.py``)."""
    from ..measure.bodies import BodyHeap
    from ..measure.dumps import read_dump
    from ..measure.vtk import write_superquadric_vtk

    write_superquadric_vtk(BodyHeap.from_snapshot(read_dump(dump)), out)
