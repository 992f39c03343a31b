"""Solve a response surface for a target repose angle inside bounds: the solution set and a chosen point.

One target angle against k parameters is a (k−1)-dimensional *level set* ``{x : ŷ(x) = target}``, not a point.
:func:`solve_target` therefore reports

1. **one chosen point**, by this rule (:data:`RULE`): Design-Expert-style desirability for a *target* goal
   (d = 1 where the prediction equals the target, falling linearly to 0 at target ± sd, or ± 1° when sd = 0),
   maximised inside the bounds (default: coded [−1, 1] for every factor, i.e. Equation (8) of the paper). Every
   point of the level set has d = 1, so ties are broken by the smallest coded distance to the design centre
   (minimise ‖x‖² subject to ŷ(x) = target, solved with SLSQP from the nearest sampled level-set point);
2. **the range of each factor over the solution set** inside the bounds: the level set is sampled by solving
   the quadratic along one factor on a grid of the others (for every factor in turn), and each extreme is
   refined by SLSQP (min/max xᵢ subject to ŷ = target);
3. **the range of each factor consistent with target ± sd**: the same over the band
   ``target − sd ≤ ŷ ≤ target + sd``.

A target outside the surface's range inside the bounds raises :class:`OptimizeError` with the closest
reachable angle. :func:`on_solution_set` checks whether a printed (rounded) parameter set lies on a level set.

Units: coded inside; :class:`Solution` converts to actual values; angles in degrees.
"""

from __future__ import annotations

import math
import sys
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np
import pandas as pd
from scipy.optimize import minimize

from ..errors import OptimizeError, plain
from .surface import SurfaceModel

RULE = ("desirability 1 (prediction = target) inside the bounds; ties broken by the smallest coded distance "
        "to the design centre")
#: the sequential calibration's rule: the point of the solution set the surface predicts most precisely
PRECISE_RULE = ("desirability 1 (prediction = target) inside the bounds; ties broken by the smallest standard "
                "error of the predicted mean")
RULES = {"centre": RULE, "precise": PRECISE_RULE}
_TOL = 1e-7


@dataclass
class Solution:
    """The answer for one target: the chosen point, the solution set's sample and per-factor ranges (coded)."""

    condition: str
    target: float
    sd: float
    factor_names: list[str]
    coded: np.ndarray  # chosen point (k,)
    actual: np.ndarray
    predicted: float
    pi_low: float
    pi_high: float
    desirability: float
    bounds: np.ndarray  # coded (k, 2)
    set_points: np.ndarray  # coded sample of the level set (m, k)
    set_range: np.ndarray  # coded (k, 2): min/max of each factor over the level set inside the bounds
    sd_range: np.ndarray  # coded (k, 2): the same over target ± sd
    reachable: tuple[float, float]  # min/max prediction inside the bounds
    set_range_actual: np.ndarray = field(default=None)
    sd_range_actual: np.ndarray = field(default=None)
    rule: str = RULE

    def row(self) -> dict:
        """One ``solutions.csv`` row."""
        r = {"condition": self.condition, "target_deg": self.target, "target_sd_deg": self.sd, "rule": self.rule}
        for n, v in zip(self.factor_names, self.actual):
            r[n] = v
        for n, v in zip(self.factor_names, self.coded):
            r[f"{n}_coded"] = v
        r.update(predicted_deg=self.predicted, pi95_low_deg=self.pi_low, pi95_high_deg=self.pi_high,
                 desirability=self.desirability)
        for i, n in enumerate(self.factor_names):
            r[f"{n}_set_min"], r[f"{n}_set_max"] = self.set_range_actual[i]
            r[f"{n}_sd_min"], r[f"{n}_sd_max"] = self.sd_range_actual[i]
        r.update(reachable_min_deg=self.reachable[0], reachable_max_deg=self.reachable[1],
                 set_points=len(self.set_points))
        return r


def _grid_size(k_free: int, total: int = 60_000) -> int:
    return max(5, int(round(total ** (1.0 / max(k_free, 1)))))


def _box_grid(bounds: np.ndarray, n: int) -> np.ndarray:
    axes = [np.linspace(lo, hi, n) for lo, hi in bounds]
    return np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, len(bounds))


def reachable_range(model: SurfaceModel, bounds: np.ndarray):
    """``((ymin, xmin), (ymax, xmax))``: extreme predictions inside the coded box (grid, then L-BFGS-B)."""
    pts = _box_grid(bounds, _grid_size(model.k))
    y = model.predict(pts)
    out = []
    for sign in (1.0, -1.0):
        x0 = pts[np.argmin(sign * y)]
        res = minimize(lambda x: sign * model.predict(x), x0, jac=lambda x: sign * model.gradient(x)[0],
                       method="L-BFGS-B", bounds=bounds)
        x = res.x if sign * model.predict(res.x) <= sign * model.predict(x0) else x0
        out.append((float(model.predict(x)), np.asarray(x)))
    return out[0], out[1]


def level_set_points(model: SurfaceModel, target: float, bounds: np.ndarray, n: int | None = None) -> np.ndarray:
    """Coded points of ``{ŷ = target}`` inside the box: for each factor, solve the quadratic in it exactly on a
    grid of the other factors (the model is at most quadratic in each single factor)."""
    k = model.k
    n = n or _grid_size(k - 1, 4000)
    found = []
    for i in range(k):
        others = [j for j in range(k) if j != i]
        if others:
            g = _box_grid(bounds[others], n)
        else:
            g = np.zeros((1, 0))
        base = np.zeros((len(g), k))
        base[:, others] = g
        ys = []
        for v in (0.0, 1.0, -1.0):
            p = base.copy()
            p[:, i] = v
            ys.append(model.predict(p))
        c0, yp, ym = ys
        A = (yp + ym) / 2 - c0
        B = (yp - ym) / 2
        C = c0 - target
        roots = []
        lin = np.abs(A) < 1e-12
        with np.errstate(divide="ignore", invalid="ignore"):
            roots.append(np.where(lin & (np.abs(B) > 1e-12), -C / B, np.nan))
            disc = B * B - 4 * A * C
            sq = np.sqrt(np.where(disc >= 0, disc, np.nan))
            roots.append(np.where(~lin, (-B + sq) / (2 * A), np.nan))
            roots.append(np.where(~lin, (-B - sq) / (2 * A), np.nan))
        lo, hi = bounds[i]
        for r in roots:
            ok = np.isfinite(r) & (r >= lo - 1e-12) & (r <= hi + 1e-12)
            p = base[ok].copy()
            p[:, i] = np.clip(r[ok], lo, hi)
            found.append(p)
    pts = np.vstack(found) if found else np.zeros((0, k))
    return pts


def _constrained(model, objective, grad, x0, bounds, lo, hi):
    """SLSQP: minimise objective subject to lo <= ŷ <= hi (equality when lo == hi) inside the box."""
    if lo == hi:
        cons = [{"type": "eq", "fun": lambda x: model.predict(x) - lo, "jac": lambda x: model.gradient(x)[0]}]
    else:
        cons = [{"type": "ineq", "fun": lambda x: model.predict(x) - lo, "jac": lambda x: model.gradient(x)[0]},
                {"type": "ineq", "fun": lambda x: hi - model.predict(x), "jac": lambda x: -model.gradient(x)[0]}]
    res = minimize(objective, x0, jac=grad, method="SLSQP", bounds=bounds, constraints=cons,
                   options={"ftol": 1e-12, "maxiter": 200})
    x = np.clip(res.x, bounds[:, 0], bounds[:, 1])
    y = model.predict(x)
    ok = (lo - 1e-6 <= y <= hi + 1e-6)
    return x, ok


def _ranges(model, pts, bounds, lo, hi) -> np.ndarray:
    """Per-factor (min, max) over ``pts`` (feasible samples), each refined by SLSQP."""
    k = model.k
    out = np.empty((k, 2))
    for i in range(k):
        e = np.zeros(k)
        e[i] = 1.0
        for col, sign in ((0, 1.0), (1, -1.0)):
            j = np.argmin(sign * pts[:, i])
            best = pts[j, i]
            x, ok = _constrained(model, lambda x: sign * x[i], lambda x: sign * e, pts[j], bounds, lo, hi)
            if ok and sign * x[i] < sign * best:
                best = x[i]
            out[i, col] = best
    return out


def coded_bounds(model: SurfaceModel, bounds=None) -> np.ndarray:
    """Coded (k, 2) box: default [−1, 1] per factor (the design's low/high, Equation (8))."""
    if bounds is None:
        return np.tile([-1.0, 1.0], (model.k, 1))
    b = np.asarray(bounds, dtype=float)
    if b.shape != (model.k, 2) or np.any(b[:, 1] < b[:, 0]):
        raise OptimizeError(f"bounds = {plain(bounds)}; allowed: {model.k} pairs [min, max] in coded units, min <= max")
    return b


def mean_variance(model: SurfaceModel, x) -> np.ndarray:
    """Variance of the predicted mean at coded points ``x`` (n × k), in units of σ²: x'(X'X)⁻¹x."""
    from .surface import model_matrix

    m = model_matrix(np.atleast_2d(np.asarray(x, dtype=float)), model.terms)
    return np.einsum("ij,jk,ik->i", m, model.xtx_inv, m)


def _row_jacobian(terms, x) -> np.ndarray:
    """∂(model row)/∂x at one coded point: (1 + len(terms)) × k, the intercept's row zero."""
    from .surface import term_factors

    jac = np.zeros((len(terms) + 1, len(x)))
    for r, t in enumerate(terms, start=1):
        idx = term_factors(t)
        for pos, i in enumerate(idx):
            jac[r, i] += math.prod(x[j] for q, j in enumerate(idx) if q != pos)
    return jac


def _chosen_point(model: SurfaceModel, target: float, pts: np.ndarray, b: np.ndarray, rule: str) -> np.ndarray:
    """The point of the level set sample ``pts`` the ``rule`` picks, refined on the level set by SLSQP."""
    if rule == "precise":  # smallest variance of the predicted mean
        def objective(x):
            return float(mean_variance(model, x)[0])

        def grad(x):  # 2 J' V m, J the model row's Jacobian
            from .surface import model_matrix

            m = model_matrix(x[None, :], model.terms)[0]
            return 2 * _row_jacobian(model.terms, x).T @ (model.xtx_inv @ m)

        score = mean_variance(model, pts)
    else:
        def objective(x):
            return float(x @ x)

        def grad(x):
            return 2 * x

        score = (pts**2).sum(axis=1)
    j = int(np.argmin(score))
    x, ok = _constrained(model, objective, grad, pts[j], b, target, target)
    if not ok or objective(x) > score[j] + 1e-12:
        x = pts[j]
    return x


def solve_target(model: SurfaceModel, target: float, sd: float = 0.0, bounds=None, condition: str = "",
                 level: float = 0.95, rule: str = "centre", ranges: bool = True) -> Solution:
    """Solve ``ŷ(x) = target`` inside ``bounds`` (coded (k, 2); default coded [−1, 1]); see the module doc.

    ``rule``: which point of the solution set is chosen — ``centre`` (the paper's: nearest the design centre)
    or ``precise`` (the smallest standard error of the predicted mean, what the sequential calibration
    uses). ``ranges=False`` skips the per-factor ranges over the set (NaN; a round of the sequential loop
    needs only the point).
    """
    if rule not in RULES:
        raise OptimizeError(f"rule = {plain(rule)}; allowed: {', '.join(RULES)}")
    if not math.isfinite(target):
        raise OptimizeError(f"target = {plain(target)}; allowed: a finite angle in degrees")
    if not (math.isfinite(sd) and sd >= 0):
        raise OptimizeError(f"target sd = {plain(sd)}; allowed: a number >= 0")
    b = coded_bounds(model, bounds)
    (ymin, xmin), (ymax, xmax) = reachable_range(model, b)
    names = [f.name for f in model.factors]
    if not (ymin - 1e-9 <= target <= ymax + 1e-9):
        closest, xc = (ymin, xmin) if target < ymin else (ymax, xmax)
        at = ", ".join(f"{n} = {v:.4g}" for n, v in zip(names, model.to_actual(xc)[0]))
        raise OptimizeError(
            f"target {target:.2f}° ({condition or 'no condition'}) cannot be reached inside the bounds: the "
            f"surface spans {ymin:.2f}°–{ymax:.2f}° there; closest reachable angle {closest:.2f}° at {at}")
    pts = level_set_points(model, target, b)
    if len(pts) == 0:  # a target at the very extreme: the extreme point is the solution
        pts = (xmin if abs(target - ymin) < abs(target - ymax) else xmax)[None, :]
    # (1) chosen point: on the level set, by the rule
    x = _chosen_point(model, target, pts, b, rule)
    # polish onto the level set along the gradient (keeps |ŷ − target| far below 0.01°)
    for _ in range(5):
        g = model.gradient(x)[0]
        r = model.predict(x) - target
        if abs(r) < 1e-12 or g @ g == 0:
            break
        x = np.clip(x - r * g / (g @ g), b[:, 0], b[:, 1])
    pred, lo, hi = model.prediction_interval(x[None, :], level)
    width = sd if sd > 0 else 1.0
    desir = max(0.0, 1.0 - abs(float(pred[0]) - target) / width)
    # (2) ranges over the level set, (3) over target ± sd
    if not ranges:
        set_range = sd_range = np.full((model.k, 2), np.nan)
    elif sd > 0:
        set_range = _ranges(model, pts, b, target, target)
        band = [pts, level_set_points(model, target - sd, b), level_set_points(model, target + sd, b)]
        grid = _box_grid(b, _grid_size(model.k, 30_000))
        yg = model.predict(grid)
        band.append(grid[(yg >= target - sd) & (yg <= target + sd)])
        bpts = np.vstack([p for p in band if len(p)])
        sd_range = _ranges(model, bpts, b, target - sd, target + sd)
    else:
        set_range = _ranges(model, pts, b, target, target)
        sd_range = set_range.copy()
    c = np.array([f.center for f in model.factors])
    h = np.array([f.half_range for f in model.factors])
    return Solution(
        condition=condition, target=float(target), sd=float(sd), factor_names=names, coded=x,
        actual=model.to_actual(x)[0], predicted=float(pred[0]), pi_low=float(lo[0]), pi_high=float(hi[0]),
        desirability=desir, bounds=b, set_points=pts, set_range=set_range, sd_range=sd_range,
        reachable=(ymin, ymax), set_range_actual=c[:, None] + set_range * h[:, None],
        sd_range_actual=c[:, None] + sd_range * h[:, None], rule=RULES[rule],
    )


def solve_reachable(model: SurfaceModel, target: float, sd: float = 0.0, condition: str = "",
                    rule: str = "centre", ranges: bool = True) -> tuple[Solution, str | None]:
    """:func:`solve_target`, or — for a target beyond the surface's range inside the bounds — the solution
    for the closest reachable angle (its ``target`` the real one, its ``rule`` saying so). The second item:
    why the target was not reached (None when it was)."""
    try:
        return solve_target(model, target, sd, condition=condition, rule=rule, ranges=ranges), None
    except OptimizeError as exc:
        (ymin, _), (ymax, _) = reachable_range(model, coded_bounds(model))
        closest = ymin if target < ymin else ymax
        inward = 1e-6 * (1 if target < ymin else -1)
        sol = solve_target(model, closest + inward, sd, condition=condition, rule=rule, ranges=ranges)
        sol.target = float(target)  # solutions.csv shows the real target next to the reachable prediction
        sol.rule = f"target unreachable inside the bounds: the closest reachable angle ({closest:.2f}°), then {sol.rule}"
        return sol, str(exc)


def solve_targets(model: SurfaceModel, targets: Sequence, bounds=None) -> list[Solution]:
    """Solve every ``Target`` (condition, angle_mean, angle_sd) of a case or physical.csv (at least one)."""
    if not targets:
        raise OptimizeError("no targets; allowed: at least one target angle (--target, or --targets with rows)")
    return [solve_target(model, t.angle_mean, t.angle_sd, bounds, condition=t.condition) for t in targets]


def solutions_table(solutions: Sequence[Solution]) -> pd.DataFrame:
    """The ``solutions.csv`` table (one row per target)."""
    return pd.DataFrame([s.row() for s in solutions])


@dataclass
class SetCheck:
    """Whether a (rounded) parameter set lies on the level set of ``target``."""

    target: float
    predicted: float  # at the printed point
    box_min: float  # prediction range over the rounding box around the printed point
    box_max: float
    on_set: bool  # box_min <= target <= box_max: some point that rounds to the printed one predicts the target
    distance_coded: float  # distance from the printed point to the level set, coded units


def on_solution_set(model: SurfaceModel, target: float, actual_point, half_unit) -> SetCheck:
    """Check a published point printed with rounding ``half_unit`` (actual units, scalar or per factor).

    The level set crosses the rounding box iff the target lies between the box's min and max prediction
    (ŷ is continuous and the box connected), so this is an exact test of "rounds to the printed values".
    """
    x0 = model.to_coded(np.atleast_2d(np.asarray(actual_point, dtype=float)))[0]
    h = np.array([f.half_range for f in model.factors])
    half = np.broadcast_to(np.asarray(half_unit, dtype=float), (model.k,)) / h
    box = np.column_stack([x0 - half, x0 + half])
    (bmin, _), (bmax, _) = reachable_range(model, box)
    # distance to the level set: min ‖x − x0‖² subject to ŷ = target (unbounded box)
    wide = np.column_stack([x0 - 10, x0 + 10])
    g = model.gradient(x0)[0]
    start = x0 - (model.predict(x0) - target) * g / (g @ g) if g @ g > 0 else x0
    x, ok = _constrained(model, lambda x: float((x - x0) @ (x - x0)), lambda x: 2 * (x - x0), start, wide,
                         target, target)
    dist = float(np.linalg.norm(x - x0)) if ok else math.nan
    return SetCheck(float(target), float(model.predict(x0)), bmin, bmax, bool(bmin <= target <= bmax), dist)


def print_solutions(solutions: Sequence[Solution], console=None) -> None:
    """Rich table: chosen point, prediction interval and the ranges of each factor."""
    from rich.console import Console
    from rich.table import Table

    console = console or Console(width=None if sys.stdout.isatty() else 120)
    console.print(f"Chosen point rule: {RULE}.")
    console.print("One target angle has a whole surface of solutions; the ranges below are over that surface "
                  "inside the bounds, and over target ± sd.")
    for s in solutions:
        t = Table(title=f"{s.condition or 'target'}: {s.target:.2f}° ± {s.sd:.2f}°  →  predicted "
                        f"{s.predicted:.3f}° (95% PI {s.pi_low:.2f}–{s.pi_high:.2f}°), desirability "
                        f"{s.desirability:.3f}")
        for col in ("factor", "chosen", "coded", "solution set min–max", "target ± sd min–max"):
            t.add_column(col, justify="left" if col == "factor" else "right")
        for i, n in enumerate(s.factor_names):
            t.add_row(n, f"{s.actual[i]:.4f}", f"{s.coded[i]:+.3f}",
                      f"{s.set_range_actual[i, 0]:.4f} – {s.set_range_actual[i, 1]:.4f}",
                      f"{s.sd_range_actual[i, 0]:.4f} – {s.sd_range_actual[i, 1]:.4f}")
        console.print(t)
