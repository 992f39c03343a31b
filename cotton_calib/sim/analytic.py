"""A stand-in simulator: a known response with seeded heap noise.

:class:`AnalyticSimulator` answers a simulation of a case at a parameter point with what its ``response``
says the heap is there — the true observables, given the case with the spec's overrides applied (so an
effect switched on through an override moves them) and the actual factor values — plus Gaussian heap noise
of ``noise_sd`` per observable, drawn from the run's seed: the same seed gives the same heap, as the solver
does, another seed another replicate. Nothing is rendered or solved, so a whole calibration or diagnosis
runs in a second or two, through the very runner, fit, optimisation and diagnosis code a LIGGGHTS campaign
goes through. Its "heap" is one file, ``analytic_heap.json`` (the observables drawn), which ``measure`` and
``photograph`` read back; ``fails`` names points where a run fails (as a jammed or unsettled solver run
does), for the failure paths.

The true angle at any point is known, so the true error of a calibrated point is ``response − target``,
free of heap noise: what a calibration benchmark needs. :class:`CodedQuadratic` is the response of a
quadratic surface in coded factors, e.g. the paper's Eq. 3 (``cases/liang2022/equation3_coded_model.csv``,
what EDEM gave):

>>> from cotton_calib import CASES
>>> from cotton_calib.case import load_case
>>> case = load_case(CASES / "liang2022")
>>> eq3 = CodedQuadratic.from_csv(CASES / "liang2022" / "equation3_coded_model.csv")
>>> round(eq3(case, {f.name: f.center for f in case.factors})["angle_deg"], 2)
32.37
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Mapping

import numpy as np

from ..case import Case
from ..errors import InputError, MeasureError
from ..files import read_csv, write_json_atomic
from .simulator import Attempt, SimSpec, Simulator

HEAP_FILE = "analytic_heap.json"
#: the side angles a response need not give (they are then the heap's angle)
_SIDES = ("angle_left_deg", "angle_right_deg")


@dataclass(frozen=True)
class CodedQuadratic:
    """``observable = intercept + Σ b_i x_i + Σ b_ij x_i x_j + Σ b_ii x_i²`` in the case's coded factors
    (``a, b, c, …`` in factor order, as the statistics name them; terms ``a``, ``ab``, ``a2``)."""

    coefficients: Mapping[str, float]
    observable: str = "angle_deg"

    @classmethod
    def from_csv(cls, path: str | Path, observable: str = "angle_deg") -> "CodedQuadratic":
        """From a ``term,coefficient`` table (``intercept``, ``a`` …, ``ab`` …, ``a2`` …)."""
        df = read_csv(path)
        if not {"term", "coefficient"} <= set(df.columns):
            raise InputError(f"{path}: columns = {list(df.columns)}; allowed: term, coefficient")
        return cls({str(t): float(c) for t, c in zip(df["term"], df["coefficient"])}, observable)

    def __call__(self, case: Case, factors: Mapping[str, float]) -> dict[str, float]:
        from ..doe.surface import term_factors

        x = [(float(factors.get(f.name, f.center)) - f.center) / f.half_range for f in case.factors]
        y = 0.0
        for term, b in self.coefficients.items():
            if term == "intercept":
                y += b
                continue
            idx = term_factors(term)
            if max(idx) >= len(x):
                raise InputError(f"response term {term!r}: the case has {len(x)} factors")
            y += b * math.prod(x[i] for i in idx)
        return {self.observable: y}


@dataclass(frozen=True)
class AnalyticSimulator(Simulator):
    """Simulations answered by ``response(case, factors) -> {observable: value}`` plus seeded noise.

    ``noise_sd``: the heap-to-heap SD per observable (a number: the angle's, deg); ``fails``: ``(case,
    factors) -> reason or None``, a point where the run fails (repeatably, as a solver run that jams);
    ``costs``: ``(case, factors) -> relative cost`` of a run (default: every run alike), e.g. LIGGGHTS'
    :func:`~cotton_calib.sim.render.run_cost` to plan as a LIGGGHTS campaign would."""

    response: Callable[[Case, Mapping[str, float]], Mapping[str, float]]
    noise_sd: float | Mapping[str, float] = 1.5
    fails: Callable[[Case, Mapping[str, float]], str | None] | None = None
    costs: Callable[[Case, Mapping[str, float]], float] | None = None
    name: str = "analytic"
    parallel: bool = False

    def _sd(self) -> dict[str, float]:
        return {"angle_deg": float(self.noise_sd)} if isinstance(self.noise_sd, (int, float)) else dict(self.noise_sd)

    def truth(self, case: Case, factors: Mapping[str, float]) -> dict[str, float]:
        """The noise-free observables at ``factors`` (what the heaps scatter around)."""
        return {k: float(v) for k, v in self.response(case, factors).items()}

    def attempt(self, case: Case, spec: SimSpec, run_dir: Path, seed: int) -> Attempt:
        why = self.fails(case, spec.factors) if self.fails is not None else None
        if why:
            return Attempt(False, why, repeatable=True)
        true = self.truth(case, spec.factors)
        rng = np.random.default_rng(int(seed))
        sd = self._sd()
        heap = {k: v + float(rng.normal(0.0, sd[k])) if sd.get(k, 0) > 0 else v for k, v in sorted(true.items())}
        write_json_atomic({"schema_version": 1, "simulator": self.name, "seed": int(seed), "observables": heap},
                          Path(run_dir) / HEAP_FILE)
        solver = {"discharge_time_s": heap["discharge_time_s"]} if "discharge_time_s" in heap else {}
        return Attempt(True, solver={**solver, "settled": True})

    def _heap(self, run_dir: Path) -> dict[str, float]:
        try:
            return json.loads((Path(run_dir) / HEAP_FILE).read_text())["observables"]
        except (OSError, ValueError, KeyError):
            raise MeasureError(f"{run_dir}: no {HEAP_FILE} (no analytic heap there)") from None

    def measure(self, case: Case, run_dir: Path) -> dict:
        from .runner import MEASURE_COLUMNS

        heap = self._heap(run_dir)
        angle = heap.get("angle_deg", math.nan)
        row = {c: heap.get(c, math.nan) for c in MEASURE_COLUMNS}
        row.update({s: heap.get(s, angle) for s in _SIDES}, angle_azimuth_sd_deg=0.0, fit_r2=1.0)
        return row

    def kept(self, run_dir: Path) -> bool:
        return (Path(run_dir) / HEAP_FILE).is_file()

    def photograph(self, run_dir: Path, camera: Mapping | None = None, azimuths=(0.0,), seed: int = 0,
                   keep: bool = False) -> dict[str, float]:
        """The heap's observables as its photos show them: every observable but the discharge time (a
        stopwatch's, not a camera's), each side angle the heap's angle where the response gives none."""
        heap = {k: v for k, v in self._heap(run_dir).items() if k != "discharge_time_s"}
        if "angle_deg" in heap:
            heap.update({s: heap.get(s, heap["angle_deg"]) for s in _SIDES})
        return heap


    def cost(self, case: Case, factors: Mapping[str, float]) -> float:
        return 1.0 if self.costs is None else float(self.costs(case, factors))


def equation3() -> AnalyticSimulator:
    """The paper's Eq. 3 (its EDEM response surface) with 1.5° of heap noise: the stand-in of the bundled cases."""
    from .. import CASES

    return AnalyticSimulator(CodedQuadratic.from_csv(CASES / "liang2022" / "equation3_coded_model.csv"))
