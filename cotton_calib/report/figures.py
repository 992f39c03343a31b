"""PNG figures of a response surface (matplotlib, Agg canvas; no global pyplot state).

Each function takes a :class:`~cotton_calib.doe.surface.SurfaceModel` and an output path and returns the path:

- :func:`plot_single_factor` — each factor from −α to +α with the others at the centre (the paper's Fig. 4);
- :func:`plot_interaction` / :func:`plot_interactions` — contour and 3-D surface of a factor pair with the third
  at the centre (Figs. 5–6);
- :func:`plot_predicted_vs_actual`, :func:`plot_residuals_vs_predicted`, :func:`plot_normal_residuals` —
  the diagnostics Design-Expert shows;
- :func:`plot_solution_set` — the level set of one target inside the bounds (3-D and the three projections),
  its target ± sd band and the chosen point.

:func:`plot_all` writes the whole set into a folder (used by the HTML report).
"""

from __future__ import annotations

from itertools import combinations
from pathlib import Path
from typing import Sequence

import numpy as np
from matplotlib.figure import Figure
from scipy import stats

from ..doe.surface import SurfaceModel, fitted_residuals

DPI = 110


def _save(fig: Figure, out_path) -> Path:
    out = Path(out_path)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=DPI, bbox_inches="tight")
    return out


def _alpha(model: SurfaceModel) -> float:
    """The largest |coded| level in the fitted data (the design's axial distance), at least 1."""
    x = model.data[model.letters].to_numpy(float)
    return max(1.0, float(np.abs(x).max()))


def _label(model: SurfaceModel, i: int) -> str:
    f = model.factors[i]
    unit = "" if f.unit in ("-", "") else f" [{f.unit}]"
    return f"{model.letters[i].upper()}: {f.name} ({f.symbol}){unit}"


def _ylabel(model: SurfaceModel) -> str:
    return "repose angle [°]" if "angle" in model.response else model.response


def plot_single_factor(model: SurfaceModel, out_path) -> Path:
    """Effect of each factor alone (others at coded 0), with the 95 % confidence band of the mean."""
    a = _alpha(model)
    t = np.linspace(-a, a, 201)
    fig = Figure(figsize=(6.4, 4.4))
    ax = fig.add_subplot()
    for i in range(model.k):
        x = np.zeros((len(t), model.k))
        x[:, i] = t
        band = model.prediction(x).summary_frame(alpha=0.05)
        y = band["mean"].to_numpy()
        f = model.factors[i]
        line, = ax.plot(t, y, label=f"{model.letters[i]}: {f.name} ({f.center - a * f.half_range:.3g}–"
                                    f"{f.center + a * f.half_range:.3g})")
        ax.fill_between(t, band["mean_ci_lower"], band["mean_ci_upper"], color=line.get_color(), alpha=0.12, lw=0)
        j = int(np.argmin(y))
        if 0 < j < len(t) - 1:
            ax.plot(t[j], y[j], "o", color=line.get_color(), ms=4)
            ax.annotate(f"min {y[j]:.2f}° at {t[j]:+.2f}", (t[j], y[j]), textcoords="offset points",
                        xytext=(4, -12), fontsize=8, color=line.get_color())
    ax.set_xlabel("coded level (others at 0)")
    ax.set_ylabel(_ylabel(model))
    ax.set_title("Single-factor effects (95 % CI of the mean)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    return _save(fig, out_path)


def _pair_grid(model: SurfaceModel, i: int, j: int, n: int = 41):
    a = _alpha(model)
    u = np.linspace(-a, a, n)
    U, V = np.meshgrid(u, u)
    x = np.zeros((U.size, model.k))
    x[:, i], x[:, j] = U.ravel(), V.ravel()
    Y = model.predict(x).reshape(U.shape)
    act = model.to_actual(x)
    return act[:, i].reshape(U.shape), act[:, j].reshape(U.shape), Y


def _draw_interaction(fig: Figure, model: SurfaceModel, i: int, j: int, pos_contour, pos_surface) -> None:
    A, B, Y = _pair_grid(model, i, j)
    ax = fig.add_subplot(*pos_contour)
    cs = ax.contourf(A, B, Y, levels=14, cmap="viridis")
    cl = ax.contour(A, B, Y, levels=cs.levels[::2], colors="k", linewidths=0.5)
    ax.clabel(cl, fontsize=7, fmt="%.1f")
    data = model.to_actual(model.data[model.letters].to_numpy(float))
    ax.plot(data[:, i], data[:, j], "o", color="w", ms=4, mec="k", mew=0.6, label="design points")
    lo = model.to_actual(-np.ones(model.k))[0]
    hi = model.to_actual(np.ones(model.k))[0]
    ax.plot([lo[i], hi[i], hi[i], lo[i], lo[i]], [lo[j], lo[j], hi[j], hi[j], lo[j]], "w--", lw=0.8)
    ax.set_xlabel(_label(model, i), fontsize=8)
    ax.set_ylabel(_label(model, j), fontsize=8)
    others = [model.letters[m] for m in range(model.k) if m not in (i, j)]
    ax.set_title(f"{model.letters[i]}{model.letters[j]} (" + ", ".join(o + " = 0" for o in others) + ")",
                 fontsize=9)
    fig.colorbar(cs, ax=ax, shrink=0.8, label=_ylabel(model))
    ax3 = fig.add_subplot(*pos_surface, projection="3d")
    ax3.plot_surface(A, B, Y, cmap="viridis", linewidth=0, antialiased=True, alpha=0.95)
    ax3.set_xlabel(model.factors[i].name, fontsize=8)
    ax3.set_ylabel(model.factors[j].name, fontsize=8)
    ax3.set_zlabel("°", fontsize=8)
    ax3.tick_params(labelsize=7)


def plot_interaction(model: SurfaceModel, out_path, pair: str | Sequence[int] = "ab") -> Path:
    """Contour (with design points and the ±1 box) and 3-D surface of one factor pair, others at 0."""
    i, j = ([model.letters.index(c) for c in pair] if isinstance(pair, str) else list(pair))
    fig = Figure(figsize=(11, 4.4))
    _draw_interaction(fig, model, i, j, (1, 2, 1), (1, 2, 2))
    return _save(fig, out_path)


def plot_interactions(model: SurfaceModel, out_path) -> Path:
    """Every factor pair (ab, ac, bc, …): one row of contour + surface per pair."""
    pairs = list(combinations(range(model.k), 2))
    fig = Figure(figsize=(11, 4.2 * len(pairs)))
    for r, (i, j) in enumerate(pairs):
        _draw_interaction(fig, model, i, j, (len(pairs), 2, 2 * r + 1), (len(pairs), 2, 2 * r + 2))
    return _save(fig, out_path)


def plot_predicted_vs_actual(model: SurfaceModel, out_path) -> Path:
    fr = fitted_residuals(model)
    fig = Figure(figsize=(4.8, 4.6))
    ax = fig.add_subplot()
    ax.scatter(fr["actual"], fr["predicted"], s=18, c=fr["studentized"].abs(), cmap="coolwarm", vmin=0, vmax=3)
    lim = [min(fr["actual"].min(), fr["predicted"].min()), max(fr["actual"].max(), fr["predicted"].max())]
    pad = 0.05 * (lim[1] - lim[0])
    lim = [lim[0] - pad, lim[1] + pad]
    ax.plot(lim, lim, "k-", lw=0.8)
    ax.set_xlim(lim)
    ax.set_ylim(lim)
    ax.set_xlabel(f"actual {_ylabel(model)}")
    ax.set_ylabel(f"predicted {_ylabel(model)}")
    ax.set_title(f"Predicted vs actual (R² = {model.stats['r2']:.3f})")
    ax.grid(alpha=0.3)
    return _save(fig, out_path)


def plot_residuals_vs_predicted(model: SurfaceModel, out_path) -> Path:
    fr = fitted_residuals(model)
    fig = Figure(figsize=(5.2, 4.2))
    ax = fig.add_subplot()
    ax.scatter(fr["predicted"], fr["studentized"], s=18)
    for v in (-3, 0, 3):
        ax.axhline(v, color="r" if v else "k", lw=0.8, ls="--" if v else "-")
    ax.set_xlabel(f"predicted {_ylabel(model)}")
    ax.set_ylabel("internally studentized residual")
    ax.set_title("Residuals vs predicted")
    ax.grid(alpha=0.3)
    return _save(fig, out_path)


def plot_normal_residuals(model: SurfaceModel, out_path) -> Path:
    fr = fitted_residuals(model)
    r = np.sort(fr["studentized"].to_numpy())
    n = len(r)
    q = stats.norm.ppf((np.arange(1, n + 1) - 0.375) / (n + 0.25))  # Blom plotting positions
    fig = Figure(figsize=(4.8, 4.4))
    ax = fig.add_subplot()
    ax.plot(r, q, "o", ms=4)
    slope, icpt = np.polyfit(r, q, 1) if np.ptp(r) > 0 else (1.0, 0.0)
    t = np.array([r.min(), r.max()])
    ax.plot(t, icpt + slope * t, "r-", lw=0.8)
    ax.set_xlabel("internally studentized residual")
    ax.set_ylabel("normal quantile")
    ax.set_title("Normal plot of residuals")
    ax.grid(alpha=0.3)
    return _save(fig, out_path)


def plot_solution_set(model: SurfaceModel, out_path, target: float | None = None, sd: float = 0.0,
                      solution=None) -> Path:
    """The level set ``ŷ = target`` inside the bounds: a 3-D view (for 3 factors) and every pair projection,
    with the target ± sd level sets and the chosen point. ``target`` defaults to the mean response."""
    from ..doe.optimize import level_set_points, solve_target

    if isinstance(out_path, (int, float)) and isinstance(target, (str, Path)):  # tolerate (model, target, path)
        out_path, target = target, out_path
    if solution is None:
        target = float(model.data[model.response].mean()) if target is None else float(target)
        solution = solve_target(model, target, sd)
    s = solution
    rng = np.random.default_rng(0)

    def sub(p, m=2500):
        return p[rng.choice(len(p), m, replace=False)] if len(p) > m else p

    pts = model.to_actual(sub(s.set_points)) if len(s.set_points) else np.zeros((0, model.k))
    bands = []
    if s.sd > 0:
        for t in (s.target - s.sd, s.target + s.sd):
            p = level_set_points(model, t, s.bounds)
            if len(p):
                bands.append((t, model.to_actual(sub(p, 1200))))
    chosen = s.actual
    pairs = list(combinations(range(model.k), 2))
    has3d = model.k == 3
    ncol = len(pairs) + (1 if has3d else 0)
    fig = Figure(figsize=(4.8 * ncol, 4.4))
    col = 1
    if has3d:
        ax = fig.add_subplot(1, ncol, col, projection="3d")
        col += 1
        sc = ax.scatter(pts[:, 0], pts[:, 1], pts[:, 2], s=2, c=pts[:, 2], cmap="viridis", alpha=0.6)
        ax.scatter(*chosen, s=60, c="r", marker="*", depthshade=False)
        ax.set_xlabel(model.factors[0].name, fontsize=8)
        ax.set_ylabel(model.factors[1].name, fontsize=8)
        ax.set_zlabel(model.factors[2].name, fontsize=8)
        ax.tick_params(labelsize=7)
        ax.set_title(f"level set {s.target:.2f}°", fontsize=9)
        del sc
    lo = model.to_actual(s.bounds[:, 0])[0]
    hi = model.to_actual(s.bounds[:, 1])[0]
    for n_pair, (i, j) in enumerate(pairs):
        ax = fig.add_subplot(1, ncol, col)
        col += 1
        for n_band, (t, p) in enumerate(bands):
            ax.scatter(p[:, i], p[:, j], s=1, c="0.75", alpha=0.5,
                       label="ŷ = target ± sd" if n_band == 0 else None)
        rest = [m for m in range(model.k) if m not in (i, j)]
        if rest:  # colour by the factor that is not on the axes: where on the surface the point sits
            sc = ax.scatter(pts[:, i], pts[:, j], s=2, c=pts[:, rest[0]], cmap="viridis", alpha=0.7,
                            label=f"ŷ = {s.target:.2f}°")
            cb = fig.colorbar(sc, ax=ax, shrink=0.8, pad=0.02)
            cb.set_label(model.factors[rest[0]].name, fontsize=8)
            cb.ax.tick_params(labelsize=7)
        else:
            ax.scatter(pts[:, i], pts[:, j], s=2, c="tab:blue", label=f"ŷ = {s.target:.2f}°")
        ax.plot(chosen[i], chosen[j], "r*", ms=12, mec="k", mew=0.5, label="chosen point")
        ax.set_xlim(lo[i], hi[i])
        ax.set_ylim(lo[j], hi[j])
        ax.set_xlabel(_label(model, i), fontsize=8)
        ax.set_ylabel(_label(model, j), fontsize=8)
        ax.tick_params(labelsize=7)
        ax.grid(alpha=0.3)
        if n_pair == 0:
            ax.legend(fontsize=7, loc="upper left", markerscale=1.0, framealpha=0.85)
    fig.subplots_adjust(wspace=0.45)
    fig.suptitle(f"{s.condition + ': ' if s.condition else ''}solutions of ŷ = {s.target:.2f}° ± {s.sd:.2f}° "
                 f"inside the bounds; chosen = " + ", ".join(f"{n} {v:.3f}" for n, v in zip(s.factor_names,
                                                                                           s.actual)),
                 fontsize=10)
    return _save(fig, out_path)


# names used by report.py
plot_single_factor_effects = plot_single_factor
plot_residuals = plot_residuals_vs_predicted


def plot_all(model: SurfaceModel, out_dir, solutions: Sequence = ()) -> list[Path]:
    """Write every statistics figure into ``out_dir`` (one solution-set figure per given Solution)."""
    out = Path(out_dir)
    paths = [
        plot_single_factor(model, out / "single_factor.png"),
        plot_interactions(model, out / "interactions.png"),
        plot_predicted_vs_actual(model, out / "predicted_vs_actual.png"),
        plot_residuals_vs_predicted(model, out / "residuals_vs_predicted.png"),
        plot_normal_residuals(model, out / "normal_residuals.png"),
    ]
    for n, s in enumerate(solutions, start=1):
        paths.append(plot_solution_set(model, out / f"solution_set_{n}.png", solution=s))
    return paths
