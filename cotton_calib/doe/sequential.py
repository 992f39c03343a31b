"""Sequential calibration: a first design, then runs where the answers are decided, a batch at a time.

The paper spends its whole budget on one central composite design and solves the fitted surface once; the
answer's error is then the surface's prediction error at the chosen point, which for a 20-run CCD and heap
noise of 1.5° is about 0.6° (SE). A calibration needs the surface precise only where the targets' solution
sets are, so this module spends part of the budget there:

1. a first design: the case's CCD with more centre points (:attr:`SequentialSettings.center_points`): the
   targets' solution sets pass near the centre of a box set up around plausible values, so replicates there
   pin every target's prediction at once (and give the fit pure-error degrees of freedom);
2. each round: fit the quadratic on every run so far, solve every target for the point of its solution set
   whose predicted mean is most precise (``solve_target(rule="precise")``), and give the round's ``batch``
   runs (2: both cores of a laptop busy) to the targets' points whose extra run lowers the summed variance of
   the targets' predicted means most (:func:`allocate`, a greedy L-optimal augmentation);
3. a target stops when its verification runs (the runs at its points) miss it by no more than their standard
   error and the surface's standard error at its point is within ``precision_deg`` (:func:`settled`); the
   campaign stops when every target has stopped or the budget is spent.

The verification runs are also a check of the surface where it is used: a target whose runs disagree with
the refitted surface significantly (:func:`local_bias`: a t-test of their mean residual against the fit's
pooled σ̂ and the residual's own variance, at ``bias_alpha`` family-wise over the targets) is solved for
the target minus that bias, as the classic loop does — the quadratic is smooth, the solver need not be.
Nothing here knows the simulator; the settings are chosen on development draws of
``bench/bench_efficiency.py``.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np
from scipy import stats

from ..errors import InputError, plain
from .optimize import mean_variance
from .surface import SurfaceModel, fit_surface, model_matrix


#: the ``reduce`` settings: which terms of the quadratic the sequential loop keeps (see :func:`reduced`)
REDUCTIONS = ("none", "p", "aic")


@dataclass(frozen=True)
class SequentialSettings:
    """How the sequential calibration spends simulations.

    ``budget``: simulations in all (first design + rounds); None = the first design + ``per_target`` per
    target (24 + 2·4 = 32 for the paper's four targets). ``batch``: runs per round. ``center_points`` of the
    first design. ``precision_deg``: the standard error of the surface at a target's point below which it may
    stop (0 = never before the budget). ``bias_alpha``: the false-alarm rate, family-wise over the targets, of
    the test that lets a target be solved for a bias-corrected angle (a convention, not tuned).
    ``own_run_first``: every pending target gets one run at its current point (one each, in the allocation's
    order) before the allocation rule decides alone. ``reduce``: the quadratic the targets are solved, allocated
    and tested on — ``none`` (every term), ``p`` (backward elimination with hierarchy at p > 0.05, as
    ``fit --reduce``) or ``aic`` (backward elimination with hierarchy while Akaike's criterion falls),
    refitted from the full quadratic on every run after each round. Both are off by default
    (docs/benchmark-log.md has what they did on the benchmark's development draws).
    """

    budget: int | None = None
    batch: int = 2
    center_points: int = 10
    per_target: int = 2
    precision_deg: float = 0.25
    bias_alpha: float = 0.05
    own_run_first: bool = False
    reduce: str = "none"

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
                  ("bias_alpha", self.bias_alpha, math.isfinite(self.bias_alpha) and 0 < self.bias_alpha < 1,
                   "a number in (0, 1)"),
                  ("own_run_first", self.own_run_first, isinstance(self.own_run_first, bool), "true or false"),
                  ("reduce", self.reduce, self.reduce in REDUCTIONS, ", ".join(REDUCTIONS)))
        for name, value, ok, allowed in checks:
            if not ok:
                raise InputError(f"sequential {name} = {plain(value)}; allowed: {allowed}")

    def total(self, initial_runs: int, targets: int) -> int:
        """The budget in simulations for a first design of ``initial_runs`` and ``targets`` targets."""
        return int(self.budget) if self.budget is not None else initial_runs + self.per_target * targets

    def to_dict(self) -> dict:
        return asdict(self)


def allocate(model: SurfaceModel, points, n: int, first=()) -> list[int]:
    """Indices into ``points`` (coded, m × k) of the next ``n`` runs, repeats allowed.

    Greedy L-optimal augmentation: each pick is the point whose one more run most lowers Σᵢ var(ŷ(pointᵢ)),
    the summed variance of the surface's predicted means at all the points (rank-one update of (X'X)⁻¹), so a
    point already pinned by runs nearby cedes the next run to one the surface knows less well. The indices
    ``first`` are picked first, once each, in the same order of gain (a run of its own for every target).
    """
    xs = np.atleast_2d(np.asarray(points, dtype=float))
    m = model_matrix(xs, model.terms)
    v = np.array(model.xtx_inv, dtype=float)
    need = [int(j) for j in dict.fromkeys(first)]
    picks: list[int] = []
    for _ in range(int(n)):
        a = m @ v @ m.T  # cov of the predicted means / σ² (m × m)
        gain = (a**2).sum(axis=0) / (1.0 + np.diag(a))
        j = max(need, key=lambda q: gain[q]) if need else int(np.argmax(gain))
        if need:
            need.remove(j)
        picks.append(j)
        u = v @ m[j]
        v = v - np.outer(u, u) / (1.0 + m[j] @ u)
    return picks


def reduced(model: SurfaceModel, how: str) -> SurfaceModel:
    """``model`` (a full quadratic) with the terms ``how`` keeps (:data:`REDUCTIONS`), refitted on its data."""
    if how not in REDUCTIONS:
        raise InputError(f"sequential reduce = {plain(how)}; allowed: {', '.join(REDUCTIONS)}")
    if how == "none":
        return model
    return fit_surface(model.data, model.factors, model.response, terms=model.terms, reduce=True,
                       criterion=how, source=model.source)


def prediction_se(model: SurfaceModel, point) -> float:
    """Standard error (deg) of the surface's predicted mean at one coded point."""
    return float(math.sqrt(max(model.sigma2, 0.0) * float(mean_variance(model, point)[0])))


@dataclass(frozen=True)
class BiasTest:
    """A target's verification runs against the refitted surface: their mean residual, its standard error
    under the fit, the t statistic and the two-sided critical value it is held to."""

    mean: float
    se: float
    t: float
    critical: float

    @property
    def significant(self) -> bool:
        return bool(math.isfinite(self.t) and abs(self.t) > self.critical)

    @property
    def bias(self) -> float:
        """The bias to solve for: the mean residual when significant, else 0 (noise is no evidence)."""
        return self.mean if self.significant else 0.0


def residual_mean_variance(model: SurfaceModel, points) -> float:
    """Var(mean residual) / σ² of runs at ``points`` (coded, n × k) that are in ``model``'s fit:
    1/n − m̄ᵀ(X'X)⁻¹m̄, m̄ the mean model row — the fit pulls itself towards its own runs, so their residuals
    scatter less than σ/√n, and the more runs sit there the less."""
    m = model_matrix(np.atleast_2d(np.asarray(points, dtype=float)), model.terms).mean(axis=0)
    return max(1.0 / len(np.atleast_2d(points)) - float(m @ np.asarray(model.xtx_inv, dtype=float) @ m), 0.0)


def local_bias(model: SurfaceModel, points, residuals, alpha: float, tests: int = 1) -> BiasTest:
    """Whether a target's runs at ``points`` (coded; in the fit) disagree with ``model`` beyond its noise.

    A t-test of the runs' mean residual with the fit's pooled σ̂ (``model.df_resid`` degrees of freedom)
    and the residual mean's own variance (:func:`residual_mean_variance`), two-sided at ``alpha / tests``
    (Bonferroni over the ``tests`` targets): the runs' own scatter, with 2–6 runs, is too poor an estimate
    of σ to test on. σ̂ includes the tested runs, which makes the test conservative. At least 3 runs."""
    r = np.asarray(residuals, dtype=float)
    ok = np.isfinite(r)
    r, pts = r[ok], np.atleast_2d(np.asarray(points, dtype=float))[ok]
    critical = float(stats.t.ppf(1 - alpha / (2 * max(tests, 1)), max(model.df_resid, 1)))
    if len(r) < 3 or model.sigma2 <= 0:
        return BiasTest(float(r.mean()) if len(r) else math.nan, math.nan, math.nan, critical)
    se = math.sqrt(model.sigma2 * residual_mean_variance(model, pts))
    mean = float(r.mean())
    return BiasTest(mean, se, mean / se if se > 0 else math.nan, critical)


def settled(miss: float, se: float, n: int, surface_se: float, precision: float, tolerance: float = 0.0) -> bool:
    """Whether a target may stop: at least two verification runs, their mean within its standard error of the
    target (or ``tolerance``), and the surface's standard error at its point within ``precision`` (deg)."""
    return bool(n > 1 and math.isfinite(miss) and abs(miss) <= max(se, tolerance)
                and precision > 0 and surface_se <= precision)
