"""Sequential calibration: a small first design, then runs where the answers are decided, a batch at a time.

The paper spends its whole budget on one central composite design and solves the fitted surface once; the
answer's error is then the surface's prediction error at the chosen point, which for a 20-run CCD and heap
noise of 1.5° is about 0.6° (SE). A calibration needs the surface precise only where the targets' solution
sets are, so this module spends part of the budget there:

1. a first design: the case's CCD with fewer centre points (:attr:`SequentialSettings.center_points`);
2. each round: fit the quadratic on every run so far, solve every target for the point of its solution set
   whose predicted mean is most precise (``solve_target(rule="precise")``), and give the round's ``batch``
   runs (2: both cores of a laptop busy) to the targets' points whose extra run lowers the summed variance of
   the targets' predicted means most (:func:`allocate`, a greedy L-optimal augmentation);
3. a target stops when its verification runs (the runs at its points) miss it by no more than their standard
   error and the surface's standard error at its point is within ``precision_deg`` (:func:`settled`); the
   campaign stops when every target has stopped or the budget is spent.

The verification runs are also a check of the surface where it is used: a target whose runs disagree with
the refitted surface by more than two standard errors (:func:`local_bias`) is solved for the target minus
that bias, as the classic loop does — the quadratic is smooth, the solver need not be. Nothing here knows the
simulator; the settings are chosen on development draws of ``bench/bench_efficiency.py``.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from ..errors import InputError, plain
from .optimize import mean_variance
from .surface import SurfaceModel, model_matrix


@dataclass(frozen=True)
class SequentialSettings:
    """How the sequential calibration spends simulations.

    ``budget``: simulations in all (first design + rounds); None = the first design + ``per_target`` per
    target (16 + 4·4 = 32 for the paper's four targets). ``batch``: runs per round. ``center_points`` of the
    first design. ``precision_deg``: the standard error of the surface at a target's point below which it may
    stop (0 = never before the budget). ``bias_z``: how many standard errors the verification runs must
    disagree with the surface by before the target is solved for a bias-corrected angle.
    """

    budget: int | None = None
    batch: int = 2
    center_points: int = 2
    per_target: int = 4
    precision_deg: float = 0.25
    bias_z: float = 2.0

    def __post_init__(self):
        checks = (("budget", self.budget, self.budget is None or (isinstance(self.budget, int) and self.budget >= 1),
                   "an integer >= 1 or none"),
                  ("batch", self.batch, isinstance(self.batch, int) and self.batch >= 1, "an integer >= 1"),
                  ("center_points", self.center_points, isinstance(self.center_points, int) and self.center_points >= 0,
                   "an integer >= 0"),
                  ("per_target", self.per_target, isinstance(self.per_target, int) and self.per_target >= 1,
                   "an integer >= 1"),
                  ("precision_deg", self.precision_deg, math.isfinite(self.precision_deg) and self.precision_deg >= 0,
                   "a number >= 0"),
                  ("bias_z", self.bias_z, math.isfinite(self.bias_z) and self.bias_z > 0, "a number > 0"))
        for name, value, ok, allowed in checks:
            if not ok:
                raise InputError(f"sequential {name} = {plain(value)}; allowed: {allowed}")

    def total(self, initial_runs: int, targets: int) -> int:
        """The budget in simulations for a first design of ``initial_runs`` and ``targets`` targets."""
        return int(self.budget) if self.budget is not None else initial_runs + self.per_target * targets

    def to_dict(self) -> dict:
        return asdict(self)


def allocate(model: SurfaceModel, points, n: int) -> list[int]:
    """Indices into ``points`` (coded, m × k) of the next ``n`` runs, repeats allowed.

    Greedy L-optimal augmentation: each pick is the point whose one more run most lowers Σᵢ var(ŷ(pointᵢ)),
    the summed variance of the surface's predicted means at all the points (rank-one update of (X'X)⁻¹), so a
    point already pinned by runs nearby cedes the next run to one the surface knows less well.
    """
    xs = np.atleast_2d(np.asarray(points, dtype=float))
    m = model_matrix(xs, model.terms)
    v = np.array(model.xtx_inv, dtype=float)
    picks: list[int] = []
    for _ in range(int(n)):
        a = m @ v @ m.T  # cov of the predicted means / σ² (m × m)
        gain = (a**2).sum(axis=0) / (1.0 + np.diag(a))
        j = int(np.argmax(gain))
        picks.append(j)
        u = v @ m[j]
        v = v - np.outer(u, u) / (1.0 + m[j] @ u)
    return picks


def prediction_se(model: SurfaceModel, point) -> float:
    """Standard error (deg) of the surface's predicted mean at one coded point."""
    return float(math.sqrt(max(model.sigma2, 0.0) * float(mean_variance(model, point)[0])))


def local_bias(residuals, z: float) -> float:
    """The bias to solve for: the mean of ``residuals`` (verification runs minus the refitted surface) when it
    exceeds ``z`` standard errors with at least 3 runs, else 0 (a noisy mean is no evidence of a bias)."""
    r = np.asarray(residuals, dtype=float)
    r = r[np.isfinite(r)]
    if len(r) < 3:
        return 0.0
    se = float(r.std(ddof=1)) / math.sqrt(len(r))
    mean = float(r.mean())
    return mean if se > 0 and abs(mean) > z * se else 0.0


def settled(miss: float, se: float, n: int, surface_se: float, precision: float, tolerance: float = 0.0) -> bool:
    """Whether a target may stop: at least two verification runs, their mean within its standard error of the
    target (or ``tolerance``), and the surface's standard error at its point within ``precision`` (deg)."""
    return bool(n > 1 and math.isfinite(miss) and abs(miss) <= max(se, tolerance)
                and precision > 0 and surface_se <= precision)
