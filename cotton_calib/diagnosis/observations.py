"""The diagnosis' observations: which heap observables it knows, the long tables of physical tests and
verification simulations (``condition, observable, mean, sd, n``) and their readers, and each condition's
moisture. Shared by every step of the diagnosis (:mod:`.gap`, :mod:`.attribution`, :mod:`.reverify`) and by
:mod:`cotton_calib.synth`, below all of them; the observables themselves are measured in
:mod:`cotton_calib.measure` (zone angles: :func:`cotton_calib.measure.heap.profile_features`).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Iterable, Sequence

import numpy as np
import pandas as pd

from ..errors import InputError, plain
from ..files import read_csv
from ..measure.photos import per_test

ALPHA = 0.05

#: Observables the diagnosis knows, with their unit. Profile zone angles come from ``profile.csv``.
OBSERVABLES: dict[str, str] = {
    "angle_deg": "deg",
    "angle_left_deg": "deg",
    "angle_right_deg": "deg",
    "height_m": "m",
    "base_diameter_m": "m",
    "apex_angle_deg": "deg",
    "flank_angle_deg": "deg",
    "toe_angle_deg": "deg",
    "discharge_time_s": "s",
    "bulk_density_kg_m3": "kg/m3",
}
TARGET_OBSERVABLE = "angle_deg"
LONG_COLUMNS = ("condition", "observable", "mean", "sd", "n")


# =========================================================================================== input tables
def read_physical(path: str | Path) -> pd.DataFrame:
    """Read physical data as a long table ``condition, observable, mean, sd, n[, moisture]``.

    Accepts the documented long format, the wide per-condition angle file
    (``condition, angle_mean, angle_sd, n[, moisture]``, as ``cases/*/physical.csv``), or per-photo rows as
    ``measure-photo`` writes them (``condition, angle_deg, angle_left_deg, …``; summarised per condition).
    """
    path = Path(path)
    df = _read_csv(path)
    if {"observable", "mean"} <= set(df.columns):
        return _check_long(df, path)
    if {"condition", "angle_mean", "angle_sd", "n"} <= set(df.columns):
        out = pd.DataFrame({
            "condition": df["condition"].astype(str),
            "observable": TARGET_OBSERVABLE,
            "mean": df["angle_mean"],
            "sd": df["angle_sd"],
            "n": df["n"],
        })
        if "moisture" in df.columns:
            out["moisture"] = df["moisture"]
        return _check_long(out, path)
    if "condition" in df.columns and TARGET_OBSERVABLE in df.columns:  # per-photo rows (measure-photo)
        df["condition"] = df["condition"].astype(str)
        out = summarize_replicates(per_test(df, OBSERVABLES), ("condition",))
        if "moisture" in df.columns:
            out["moisture"] = out["condition"].map(df.groupby("condition")["moisture"].first())
        return _check_long(out, path)
    raise InputError(f"{path}: columns = {list(df.columns)}; allowed: long format "
                     f"({', '.join(LONG_COLUMNS)}) or wide (condition, angle_mean, angle_sd, n)")


def _read_csv(path: Path) -> pd.DataFrame:
    return read_csv(path)


def _check_long(df: pd.DataFrame, path: Path | str) -> pd.DataFrame:
    for col in LONG_COLUMNS:
        if col not in df.columns:
            raise InputError(f"{path}: columns = {list(df.columns)}; allowed: must include '{col}'")
    df = df.copy()
    df["condition"] = df["condition"].astype(str)
    df["observable"] = df["observable"].astype(str)
    for i, row in df.iterrows():
        obs = row["observable"]
        if obs not in OBSERVABLES:
            raise InputError(f"{path}: row {i + 2}.observable = {plain(obs)}; allowed: one of {', '.join(OBSERVABLES)}")
        for col, lo in (("mean", -np.inf), ("sd", 0.0), ("n", 1.0)):
            v = pd.to_numeric(row[col], errors="coerce")
            if not np.isfinite(v) or v < lo:
                raise InputError(f"{path}: row {i + 2}.{col} = {plain(row[col])}; allowed: number >= {lo:g}")
    for col in ("mean", "sd", "n"):
        df[col] = pd.to_numeric(df[col])
    if "moisture" in df.columns:
        df["moisture"] = pd.to_numeric(df["moisture"], errors="coerce")
    if df.duplicated(["condition", "observable"]).any():
        dup = df[df.duplicated(["condition", "observable"])].iloc[0]
        raise InputError(f"{path}: (condition, observable) = ({plain(dup['condition'])}, {plain(dup['observable'])}); "
                         "allowed: one row per pair")
    return df.reset_index(drop=True)


def summarize_replicates(rows: pd.DataFrame, by: Sequence[str] = ("condition",),
                         observables: Iterable[str] | None = None) -> pd.DataFrame:
    """Per-replicate rows (a results.csv-like table) → long summary ``by…, observable, mean, sd, n``.

    Rows with ``status`` other than ``ok`` are dropped; an observable missing in a row is ignored there.
    """
    if "status" in rows.columns:
        rows = rows[rows["status"].astype(str) == "ok"]
    obs = [o for o in (observables or OBSERVABLES) if o in rows.columns]
    out = []
    for key, grp in rows.groupby(list(by), sort=False):
        key = key if isinstance(key, tuple) else (key,)
        for o in obs:
            v = pd.to_numeric(grp[o], errors="coerce").dropna().to_numpy(float)
            if v.size == 0:
                continue
            out.append({**dict(zip(by, key)), "observable": o, "mean": float(v.mean()),
                        "sd": float(v.std(ddof=1)) if v.size > 1 else 0.0, "n": int(v.size)})
    return pd.DataFrame(out, columns=[*by, "observable", "mean", "sd", "n"])


def pool_summaries(a: pd.DataFrame, b: pd.DataFrame, by: Sequence[str] = ("condition",)) -> pd.DataFrame:
    """Two :func:`summarize_replicates` tables of the same points as one: per key and observable the mean,
    SD (ddof 1) and n of all the runs together, exactly as if summarised at once. A key in one table only
    is kept as it is."""
    keys = [*by, "observable"]
    m = a.merge(b, on=keys, how="outer", suffixes=("_a", "_b"))
    out = []
    for r in m.itertuples(index=False):
        d = r._asdict()
        na, nb = (0 if pd.isna(d["n_a"]) else int(d["n_a"])), (0 if pd.isna(d["n_b"]) else int(d["n_b"]))
        if not nb or not na:
            side = "a" if na else "b"
            out.append({**{k: d[k] for k in keys}, "mean": d[f"mean_{side}"], "sd": d[f"sd_{side}"],
                        "n": na or nb})
            continue
        n = na + nb
        mean = (na * d["mean_a"] + nb * d["mean_b"]) / n
        ss = ((na - 1) * d["sd_a"] ** 2 + (nb - 1) * d["sd_b"] ** 2
              + na * (d["mean_a"] - mean) ** 2 + nb * (d["mean_b"] - mean) ** 2)
        out.append({**{k: d[k] for k in keys}, "mean": float(mean), "sd": float((ss / (n - 1)) ** 0.5), "n": n})
    return pd.DataFrame(out, columns=[*keys, "mean", "sd", "n"])


@dataclass(frozen=True)
class Verification:
    """Verification simulations: per condition the chosen factor point and the simulated observables."""

    points: pd.DataFrame  # condition, target_angle_deg (optional), <factor> actual values
    sims: pd.DataFrame  # long: condition, observable, mean, sd, n


def pooled_sd(table: pd.DataFrame, extra: pd.Series | None = None, extra_df: float = 0.0,
               with_df: bool = False):
    """Per observable: the SD pooled over conditions, ``sqrt(Σ (n−1) sd² / Σ (n−1))`` (plus an ``extra``
    per-observable SD with ``extra_df`` degrees of freedom, e.g. the pure error of :func:`replicate_noise`).
    ``with_df``: also its degrees of freedom, ``(sd, df)``."""
    sd_ = table["sd"].to_numpy(float)
    ok = np.isfinite(sd_)
    w = np.clip(table["n"].to_numpy(float)[ok] - 1, 0, None)
    codes, names = pd.factorize(table["observable"].to_numpy()[ok], sort=True)
    num = pd.Series(np.bincount(codes, w * sd_[ok] ** 2, len(names)), index=pd.Index(names, name="observable"))
    den = pd.Series(np.bincount(codes, w, len(names)), index=pd.Index(names, name="observable"))
    if extra is not None and extra_df > 0:
        ex = extra.reindex(num.index.union(extra.index))
        num = num.reindex(ex.index, fill_value=0.0) + extra_df * ex.fillna(0.0) ** 2
        den = den.reindex(ex.index, fill_value=0.0) + extra_df * ex.notna()
    sd = np.sqrt(num / den.where(den > 0))
    return (sd, den) if with_df else sd


def borrow_single_run_sd(sims: pd.DataFrame, fallback: dict[str, float] | None = None
                         ) -> tuple[pd.DataFrame, dict[str, str]]:
    """Give verification cells of a single run (``n`` 1, ``sd`` 0: no SD of their own) a replicate SD, so a
    verification of one run per condition can still be tested: per observable the SD pooled over its
    conditions with two or more runs, else ``fallback[observable]`` (e.g. the surface's residual SD for the
    target angle: the scatter of one run about the fitted heap). Returns the table and, per observable
    whose SD was borrowed, where from; cells with nothing to borrow stay as they are (left out of the tests)."""
    single = (sims["n"] < 2) & ~(sims["sd"] > 0)
    if not single.any():
        return sims, {}
    sims, sources = sims.copy(), {}
    for obs in sorted(set(sims.loc[single, "observable"])):
        sd_o, dof = pooled_sd(sims[(sims["observable"] == obs) & (sims["n"] >= 2)], with_df=True)
        if dof.get(obs, 0) > 0:
            sd, src = float(sd_o[obs]), f"pooled over the conditions with replicates ({int(dof[obs])} df)"
        elif fallback and np.isfinite(fallback.get(obs, np.nan)) and fallback[obs] > 0:
            sd, src = float(fallback[obs]), "the surface's residual SD"
        else:
            continue
        sims.loc[single & (sims["observable"] == obs), "sd"] = sd
        sources[obs] = f"{src}: {sd:.3g}"
    return sims, sources


def read_verification(path: str | Path, factor_names: Sequence[str],
                      conditions: Sequence[str] | None = None, moisture: Sequence[float] | None = None
                      ) -> Verification:
    """Read verification simulations in one of three shapes.

    - the paper's Table 5 (``moisture_percent, target_angle, restitution_e, static_friction_mu,
      rolling_friction_gamma, sim_angle_mean, sim_angle_sd, sim_replicates``), matched to ``conditions`` by
      moisture;
    - per-replicate rows like results.csv with a ``condition`` column and the factor columns;
    - a long summary (``condition, observable, mean, sd, n`` plus the factor columns).
    """
    path = Path(path)
    df = _read_csv(path)
    cols = set(df.columns)
    if {"sim_angle_mean", "sim_angle_sd", "sim_replicates"} <= cols:
        return _verification_from_table5(df, path, factor_names, conditions, moisture)
    if "condition" not in cols:
        raise InputError(f"{path}: columns = {list(df.columns)}; allowed: must include 'condition' "
                         "(or be the paper's Table 5)")
    missing = [f for f in factor_names if f not in cols]
    if missing:
        raise InputError(f"{path}: columns = {list(df.columns)}; allowed: must include factor '{missing[0]}'")
    df["condition"] = df["condition"].astype(str)
    points = df.groupby("condition", sort=False)[list(factor_names)].mean().reset_index()
    if "target_angle_deg" in cols:
        points = points.merge(df.groupby("condition", sort=False)["target_angle_deg"].first().reset_index())
    if {"observable", "mean"} <= cols:
        sims = _check_long(df[list(LONG_COLUMNS)], path)
    else:
        sims = summarize_replicates(df, ("condition",))
        if sims.empty:
            raise InputError(f"{path}: no ok rows with any of {', '.join(OBSERVABLES)}")
    return Verification(points, sims)


_T5_FACTORS = {"restitution": "restitution_e", "friction": "static_friction_mu",
               "rolling_friction": "rolling_friction_gamma"}


def _verification_from_table5(df, path, factor_names, conditions, moisture) -> Verification:
    if conditions is None or moisture is None:
        conditions = [f"moisture {m:g}%" for m in df["moisture_percent"]]
        moisture = list(df["moisture_percent"])
    cond_of = {}
    for c, m in zip(conditions, moisture):
        if m is not None and not pd.isna(m):
            cond_of[round(float(m), 2)] = c
    rows, sims = [], []
    for i, r in df.iterrows():
        key = round(float(r["moisture_percent"]), 2)
        if key not in cond_of:
            raise InputError(f"{path}: row {i + 2}.moisture_percent = {plain(r['moisture_percent'])}; "
                             f"allowed: one of the case's moistures {sorted(cond_of)}")
        c = cond_of[key]
        pt = {"condition": c, "target_angle_deg": float(r["target_angle"])}
        for f in factor_names:
            col = _T5_FACTORS.get(f, f)
            if col not in df.columns:
                raise InputError(f"{path}: columns = {list(df.columns)}; allowed: must include '{col}'")
            pt[f] = float(r[col])
        rows.append(pt)
        sims.append({"condition": c, "observable": TARGET_OBSERVABLE, "mean": float(r["sim_angle_mean"]),
                     "sd": float(r["sim_angle_sd"]), "n": int(r["sim_replicates"])})
    return Verification(pd.DataFrame(rows), pd.DataFrame(sims))


def conditions_moisture(case, physical: pd.DataFrame) -> dict[str, float]:
    """Moisture per condition from the physical table (column ``moisture``) or the case targets."""
    out = {t.condition: t.moisture for t in case.targets if t.moisture is not None}
    if "moisture" in physical.columns:
        for c, m in physical.groupby("condition")["moisture"].first().items():
            if pd.notna(m):
                out[c] = float(m)
    return out


def timed_row(row) -> dict:
    """``{"discharge_time_s": t}`` from a results row when its solver log gave one, else ``{}``."""
    t = pd.to_numeric(pd.Series([row.get("discharge_time_s")]), errors="coerce").iloc[0]
    return {} if pd.isna(t) else {"discharge_time_s": float(t)}
