"""The diagnosis' figures: the gap budget per condition and observable, the zone-angle residuals along the
heap, the effect signatures at constant target angle, and what the structural test detects (PNG, Agg)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from ..measure.heap import ZONES
from ..plots import pyplot
from .observations import OBSERVABLES
from .power import _plan_name, _step


def plot_gap_budget(budget: pd.DataFrame, path: Path) -> Path:
    """Bars per condition and observable: total gap (95% CI), calibration residual, surrogate error,
    structural remainder, with the noise band shaded."""
    plt = pyplot()
    obs = list(dict.fromkeys(budget["observable"]))
    fig, axes = plt.subplots(len(obs), 1, figsize=(11, 3.2 * len(obs)), squeeze=False)
    for ax, o in zip(axes[:, 0], obs):
        b = budget[budget["observable"] == o].reset_index(drop=True)
        x = np.arange(len(b))
        wd = 0.2
        err = np.vstack([b["total"] - b["total_ci_low"], b["total_ci_high"] - b["total"]])
        ax.bar(x - 1.5 * wd, b["total"], wd, yerr=err, capsize=3, label="total (phys − sim), 95% CI")
        ax.bar(x - 0.5 * wd, b["calibration_residual"], wd, label="calibration residual (target − surface)")
        ax.bar(x + 0.5 * wd, b["surrogate_error"].fillna(0), wd, label="surrogate error (surface − sim)")
        ax.bar(x + 1.5 * wd, b["structural_remainder"], wd, label="structural remainder (beyond noise)")
        for i, band in enumerate(b["noise_band"]):
            ax.fill_between([i - 2 * wd, i + 2 * wd], -band, band, color="grey", alpha=0.2, lw=0)
        # pooled over conditions (inverse-variance): what the noise of one condition hides
        w = 1 / np.maximum(b["total_se"].to_numpy(float), 1e-12) ** 2
        pm, pse = float(np.sum(w * b["total"]) / np.sum(w)), float(1 / np.sqrt(np.sum(w)))
        xp = len(b) + 0.3
        ax.bar(xp, pm, 2 * wd, yerr=1.96 * pse, capsize=3, color="navy", label="pooled total, 95% CI")
        ax.axhline(0, color="k", lw=0.8)
        ax.set_xticks([*x, xp], [*b["condition"], "pooled"], fontsize=8)
        ax.set_ylabel(f"{o} gap [{OBSERVABLES.get(o, '')}]")
        ax.set_title(f"gap budget: {o} (grey: noise band ±t·SE)")
    axes[0, 0].legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_profile_residuals(budget: pd.DataFrame, path: Path) -> Path | None:
    """Gap of the zone angles along the heap (toe → flank → apex) per condition; None without profiles."""
    zones = [z for z in ("toe", "flank", "apex") if ZONES[z] in set(budget["observable"])]
    if not zones:
        return None
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(6, 3.5))
    for c, b in budget.groupby("condition", sort=False):
        b = b.set_index("observable")
        y = [b.loc[ZONES[z], "total"] if ZONES[z] in b.index else np.nan for z in zones]
        e = [b.loc[ZONES[z], "total_se"] * 1.96 if ZONES[z] in b.index else np.nan for z in zones]
        ax.errorbar(range(len(zones)), y, yerr=e, marker="o", capsize=3, label=str(c))
    ax.axhline(0, color="k", lw=0.8)
    ax.set_xticks(range(len(zones)), zones)
    ax.set_ylabel("zone angle gap phys − sim [deg]")
    ax.set_title("profile residuals along the heap")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_signatures(signatures: dict, path: Path) -> Path:
    """Heat map of the (re-calibrated) signatures: observable change per unit magnitude, in SE units."""
    plt = pyplot()
    effects = list(signatures)
    obs = sorted({o for s in signatures.values() for o in s.get("recalibrated", {})})
    Z = np.array([[signatures[e]["recalibrated"].get(o, np.nan) / max(signatures[e].get("scale", {}).get(o, 1.0),
                                                                      1e-12) for o in obs] for e in effects])
    fig, ax = plt.subplots(figsize=(1.2 + 0.9 * len(obs), 0.8 + 0.45 * len(effects)))
    lim = np.nanmax(np.abs(Z)) if np.isfinite(Z).any() else 1.0
    im = ax.imshow(Z, cmap="coolwarm", vmin=-lim, vmax=lim, aspect="auto")
    ax.set_xticks(range(len(obs)), obs, rotation=40, ha="right", fontsize=7)
    ax.set_yticks(range(len(effects)), effects, fontsize=7)
    fig.colorbar(im, ax=ax, label="change at the typical magnitude / noise SE")
    ax.set_title("effect signatures at constant target angle")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_detectability(det: dict, path) -> object:
    """Per candidate the magnitude detected with the report's power, relative to its signature's largest
    step on that side (the nearer side), under each plan (log scale; hatched at the right edge: not within the effect's bounds)."""
    plt = pyplot()
    ranges = det.get("step_range") or {}
    plans = det["plans"]
    effects = [e for e in plans[0]["effects"] if _step(ranges, e, 1.0) or _step(ranges, e, -1.0)]
    vals = {}
    for j, pl in enumerate(plans):
        for i, e in enumerate(effects):
            d = pl["effects"][e]
            v = [abs(x) / r for x, sg in ((d["positive"], 1.0), (d["negative"], -1.0))
                 if x is not None and (r := _step(ranges, e, sg))]
            vals[(i, j)] = min(v) if v else None
    edge = 2 * max([1.0, *(v for v in vals.values() if v is not None)])
    fig, ax = plt.subplots(figsize=(11, 1.2 + 0.4 * len(effects)))
    h = 0.8 / max(len(plans), 1)
    for j, pl in enumerate(plans):
        ys = [i + (j - (len(plans) - 1) / 2) * h for i in range(len(effects))]
        xs = [vals[(i, j)] if vals[(i, j)] is not None else edge for i in range(len(effects))]
        bars = ax.barh(ys, xs, h, label=_plan_name(pl) + (" (this campaign)" if pl["current"] else ""))
        for i, b in enumerate(bars):
            if vals[(i, j)] is None:
                b.set_hatch("//")
    ax.axvline(1.0, color="k", lw=0.8)
    ax.set_xscale("log")
    from matplotlib.ticker import NullFormatter

    lo, hi = ax.get_xlim()
    ticks = [t for t in (0.01, 0.02, 0.05, 0.1, 0.2, 0.5, 1, 2, 5, 10, 20, 50, 100) if lo <= t <= hi]
    ax.set_xticks(ticks, [f"{t:g}" for t in ticks])
    ax.xaxis.set_minor_formatter(NullFormatter())
    ax.set_yticks(range(len(effects)), effects, fontsize=7)
    ax.invert_yaxis()
    ax.set_xlabel("magnitude detected / signature's largest step (hatched: not within the bounds)")
    ax.set_title(f"what the structural test detects with {100 * det['power']:.0f} % power")
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
