"""Central composite designs as Design-Expert builds them, and coded ↔ actual conversion.

Pure functions returning DataFrames. Coded factor columns are the letters ``a, b, c, …`` (the statistics'
names); :func:`design_for_case` turns them into the ``design.csv`` table of ``docs/data-formats.md``
(``<factor>_coded`` and ``<factor>`` actual columns).

Standard order is Design-Expert's (and the paper's Table 3): the 2^k factorial points in Yates order (``a``
changes fastest), then the axial points ``-a, +a, -b, +b, …`` at ±α, then the centre points.

Examples
--------
>>> ccd_coded(3, "rotatable", 6).shape
(20, 5)
>>> round(resolve_alpha("rotatable", 3, 6), 3)
1.682
"""

from __future__ import annotations

import math
import string
from typing import Sequence

import numpy as np
import pandas as pd

from ..errors import DesignError, InputError, plain

LETTERS = string.ascii_lowercase


def coded_names(k: int) -> list[str]:
    """The coded factor names ``a, b, c, …`` for ``k`` factors."""
    if not 1 <= k <= len(LETTERS):
        raise DesignError(f"number of factors = {k}; allowed: 1..{len(LETTERS)}")
    return list(LETTERS[:k])


def _orthogonal_alpha(k: int, center_points: int) -> float:
    """α that makes the centred pure-quadratic columns orthogonal to each other (orthogonal CCD): the closed
    form ``α⁴ = F·(√N − √F)² / 4`` with F = 2^k factorial and N = F + 2k + n₀ runs."""
    if k < 2:
        return 1.0
    f, n = 2.0 ** k, 2.0 ** k + 2 * k + center_points
    return float((f * (math.sqrt(n) - math.sqrt(f)) ** 2 / 4) ** 0.25)


def resolve_alpha(alpha: str | float, k: int, center_points: int) -> float:
    """The axial distance for ``alpha`` = ``rotatable`` ((2^k)^¼), ``face`` (1), ``orthogonal`` or a number."""
    if isinstance(alpha, str):
        key = alpha.strip().lower()
        if key == "rotatable":
            return float((2**k) ** 0.25)
        if key == "face":
            return 1.0
        if key == "orthogonal":
            return _orthogonal_alpha(k, center_points)
        try:
            alpha = float(key)
        except ValueError:
            raise DesignError(f"alpha = {plain(alpha)}; allowed: rotatable, face, orthogonal or a number > 0") from None
    value = float(alpha)
    if not math.isfinite(value) or value <= 0:
        raise DesignError(f"alpha = {plain(alpha)}; allowed: rotatable, face, orthogonal or a number > 0")
    return value


def ccd_coded(k: int, alpha: str | float = "rotatable", center_points: int = 6) -> pd.DataFrame:
    """Coded central composite design in Design-Expert standard order.

    Returns columns ``std_order`` (1…), ``point_type`` (factorial | axial | center) and the coded factors
    ``a, b, …``; 2^k + 2k + ``center_points`` rows.
    """
    names = coded_names(k)
    if isinstance(center_points, bool) or int(center_points) != center_points or center_points < 0:
        raise DesignError(f"center_points = {plain(center_points)}; allowed: integer >= 0")
    a = resolve_alpha(alpha, k, int(center_points)) if isinstance(alpha, str) else float(alpha)
    if not a > 0:
        raise DesignError(f"alpha = {plain(alpha)}; allowed: a number > 0")
    rows, kinds = [], []
    for i in range(2**k):  # Yates order: bit j of i gives factor j, a fastest
        rows.append([1.0 if (i >> j) & 1 else -1.0 for j in range(k)])
        kinds.append("factorial")
    for j in range(k):
        for sign in (-1.0, 1.0):
            r = [0.0] * k
            r[j] = sign * a
            rows.append(r)
            kinds.append("axial")
    for _ in range(int(center_points)):
        rows.append([0.0] * k)
        kinds.append("center")
    df = pd.DataFrame(rows, columns=names)
    df.insert(0, "point_type", kinds)
    df.insert(0, "std_order", np.arange(1, len(df) + 1))
    return df


def coded_to_actual(coded: pd.DataFrame, factors: Sequence) -> pd.DataFrame:
    """Actual values ``center + coded × half_range`` per factor; columns named by ``factor.name``.

    ``coded`` holds the coded columns in factor order, named ``a, b, …`` or ``<name>_coded``.
    """
    out = {}
    for letter, f in zip(coded_names(len(factors)), factors):
        col = _coded_column(coded, letter, f.name)
        out[f.name] = f.center + coded[col].astype(float) * f.half_range
    return pd.DataFrame(out, index=coded.index)


def actual_to_coded(actual: pd.DataFrame, factors: Sequence) -> pd.DataFrame:
    """Coded values ``(actual − center) / half_range``; columns ``a, b, …`` in factor order."""
    out = {}
    for letter, f in zip(coded_names(len(factors)), factors):
        if f.name not in actual.columns:
            raise DesignError(f"column {plain(f.name)} missing; columns: {', '.join(map(str, actual.columns))}")
        out[letter] = (actual[f.name].astype(float) - f.center) / f.half_range
    return pd.DataFrame(out, index=actual.index)


def point_actual(factors: Sequence, coded) -> dict:
    """Actual values of one coded point, ``{name: value}``, kept inside each factor's bounds (an exclusive
    lower bound is not reached: LIGGGHTS rejects restitution = 0.05)."""
    out = {}
    for f, c in zip(factors, coded):
        lo, hi = f.bounds
        if f.min_exclusive:
            lo = lo + 1e-6 * (hi - lo)
        out[f.name] = float(np.clip(f.center + c * f.half_range, lo, hi))
    return out


def coded_columns(factors: Sequence) -> list[str]:
    """The columns a run table holds each factor's coded value in (``<name>_coded``, as the runner writes)."""
    return [f"{f.name}_coded" for f in factors]


def point_coded(factors: Sequence, actual) -> np.ndarray:
    """Coded values of one actual point (a mapping or row with a value per factor name)."""
    return np.array([(float(actual[f.name]) - f.center) / f.half_range for f in factors])


def search_box(case) -> float:
    """Half-width of the coded region a calibration searches: the design's axial distance."""
    return float(resolve_alpha(case.design.alpha, len(case.factors), case.design.center_points))


def _coded_column(df: pd.DataFrame, letter: str, name: str) -> str:
    for col in (letter, f"{name}_coded"):
        if col in df.columns:
            return col
    raise DesignError(f"coded column {plain(letter)} or {plain(name + '_coded')} missing")


def max_alpha(factors: Sequence) -> float:
    """Largest axial distance whose points stay inside every factor's hard physical bounds."""
    limit = math.inf
    for f in factors:
        lo, hi = f.bounds
        limit = min(limit, (f.center - lo) / f.half_range, (hi - f.center) / f.half_range)
    return limit


def check_bounds(design: pd.DataFrame, factors: Sequence, source="") -> None:
    """Raise ``DesignError`` naming the first design point outside a factor's hard physical bounds (and
    ``source``, the case file, when given)."""
    actual = coded_to_actual(design, factors)
    fit = max_alpha(factors)
    for f in factors:
        lo, hi = f.bounds
        v = actual[f.name].to_numpy()
        below = (v <= lo) if f.min_exclusive else (v < lo - 1e-12)
        above = v > hi + 1e-12
        for mask, side, bound in ((below, "below", lo), (above, "above", hi)):
            if mask.any():
                i = int(np.flatnonzero(mask)[0])
                row = design.iloc[i]
                excl = " (exclusive)" if (side == "below" and f.min_exclusive) else ""
                rel = "<" if (side == "below" and f.min_exclusive) else "<="
                where = f"{source}: " if source else ""
                raise DesignError(
                    f"{where}{row['point_type']} point std_order {int(row['std_order'])}: {f.name} = {v[i]:.4g} is "
                    f"{side} its physical bound {bound:g}{excl}; bounds {list(f.bounds)}; "
                    f"largest alpha that fits: {rel} {fit:.4f}"
                )


def design_for_case(
    case,
    alpha: str | float | None = None,
    center_points: int | None = None,
    randomize: bool | None = None,
    seed: int | None = None,
) -> pd.DataFrame:
    """The ``design.csv`` table for ``case``: defaults from ``case.design``, arguments override.

    Columns: ``run_id`` (R01… by standard order, so an id names one design point whatever the run order),
    ``std_order``, ``run_order``, ``point_type``, ``<factor>_coded`` and ``<factor>`` for each factor. Rows are
    in run order (standard order unless ``randomize``; the permutation comes from ``numpy`` ``seed``).
    """
    s = case.design
    alpha = s.alpha if alpha is None else alpha
    center_points = s.center_points if center_points is None else center_points
    randomize = s.randomize if randomize is None else randomize
    seed = s.seed if seed is None else seed
    factors = case.factors
    k = len(factors)
    a = resolve_alpha(alpha, k, center_points)
    coded = ccd_coded(k, a, center_points)
    check_bounds(coded, factors, str(case.path))
    actual = coded_to_actual(coded, factors)
    n = len(coded)
    width = max(2, len(str(n)))
    out = pd.DataFrame({
        "run_id": [f"R{i:0{width}d}" for i in coded["std_order"]],
        "std_order": coded["std_order"],
        "run_order": coded["std_order"],
        "point_type": coded["point_type"],
    })
    for letter, f in zip(coded_names(k), factors):
        out[f"{f.name}_coded"] = coded[letter]
    for f in factors:
        out[f.name] = actual[f.name]
    if randomize:
        perm = np.random.default_rng(seed).permutation(n)
        out["run_order"] = np.empty(n, dtype=int)
        out.loc[perm, "run_order"] = np.arange(1, n + 1)
        out = out.sort_values("run_order").reset_index(drop=True)
    return out


# ------------------------------------------------------------------------------------ reading a design table
#: coded and actual columns of one row agree when they differ by at most this, in coded units (0.5 % of the
#: span between the factorial levels: rounding, never a different design point)
CODED_TOLERANCE = 0.01


def _run_label(df: pd.DataFrame, i: int) -> str:
    return f" (run {df['run_id'].iloc[i]})" if "run_id" in df.columns else ""


def _finite_column(df: pd.DataFrame, col: str, source) -> np.ndarray:
    """A column as finite floats; ``InputError`` naming the first row (as a line of the file) that is not."""
    vals = pd.to_numeric(df[col], errors="coerce").to_numpy(float)
    bad = ~np.isfinite(vals)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise InputError(f"{source}: row {i + 2}.{col} = {plain(df[col].iloc[i])}{_run_label(df, i)}; "
                         f"allowed: a finite number")
    return vals


def check_coded_actual(df: pd.DataFrame, factors: Sequence, source) -> None:
    """Refuse a table whose ``<factor>_coded`` and ``<factor>`` columns disagree in any row (``InputError``
    naming the row, the column and the coded value its actual value has), where it holds both."""
    for f in factors:
        coded_col = f"{f.name}_coded"
        if coded_col not in df.columns or f.name not in df.columns or not f.half_range > 0:
            continue
        coded = _finite_column(df, coded_col, source)
        actual = _finite_column(df, f.name, source)
        implied = (actual - f.center) / f.half_range
        off = np.abs(coded - implied) > CODED_TOLERANCE
        if off.any():
            i = int(np.flatnonzero(off)[0])
            raise InputError(
                f"{source}: row {i + 2}.{coded_col} = {plain(float(coded[i]))}{_run_label(df, i)}, but "
                f"{f.name} = {plain(float(actual[i]))} is coded {implied[i]:.4g}; allowed: coded and actual "
                f"columns that agree (coded = (actual - {f.center:g}) / {f.half_range:g}, within "
                f"{CODED_TOLERANCE:g}) — or give only one of them")


def _bound_text(lo: float, hi: float, lo_open: bool) -> str:
    return f"number in {'(' if lo_open else '['}{lo:g}, {hi:g}]"


def check_design(design: pd.DataFrame, case, source="design table", solver: bool = True) -> pd.DataFrame:
    """Check a design table whole (before any solver starts) and return it with both column kinds.

    Refused, in one line naming ``source``, the row (its line in the file) and the column: no rows; no
    ``run_id`` or an empty, repeated or path-like one; a factor with neither ``<factor>`` (actual) nor
    ``<factor>_coded``; a cell that is not a finite number; coded and actual columns that disagree
    (:func:`check_coded_actual`); a coded value beyond the case's α; an actual value outside the factor's
    bounds (the case's, cut to the physical range); and, with ``solver``, one LIGGGHTS cannot run
    (``case.solver_ranges``; :func:`check_actual_values`). A factor given by one column kind gets the other
    computed from it.
    """
    df = design.copy().reset_index(drop=True)
    if df.empty:
        raise InputError(f"{source}: no rows; allowed: at least one design run")
    if "run_id" not in df.columns:
        raise InputError(f"{source}: columns = {plain(list(df.columns))}; allowed: must include 'run_id'")
    ids = []
    for i, v in enumerate(df["run_id"]):
        text = "" if pd.isna(v) else str(v).strip()
        if not text or "/" in text or text.startswith("."):
            raise InputError(f"{source}: row {i + 2}.run_id = {plain(v)}; allowed: a non-empty name without '/'")
        ids.append(text)
    df["run_id"] = ids
    dup = df["run_id"].duplicated()
    if dup.any():
        i = int(np.flatnonzero(dup.to_numpy())[0])
        first = ids.index(ids[i])
        raise InputError(f"{source}: row {i + 2}.run_id = {plain(ids[i])}; allowed: a run id used once "
                         f"(row {first + 2} has it too)")
    for f in case.factors:
        coded_col = f"{f.name}_coded"
        if f.name not in df.columns and coded_col not in df.columns:
            raise InputError(f"{source}: columns = {plain(list(df.columns))}; allowed: must include "
                             f"'{f.name}' (actual) or '{coded_col}' for every factor of the case")
        for col in (f.name, coded_col):
            if col in df.columns:
                df[col] = _finite_column(df, col, source)
    check_coded_actual(df, case.factors, source)
    alpha = search_box(case)
    for f in case.factors:
        coded_col = f"{f.name}_coded"
        given_coded = coded_col in df.columns
        if f.name not in df.columns:
            df[f.name] = f.center + df[coded_col] * f.half_range
        if not given_coded:
            df[coded_col] = (df[f.name] - f.center) / f.half_range
        coded, actual = df[coded_col].to_numpy(float), df[f.name].to_numpy(float)
        for i in range(len(df)):
            if abs(coded[i]) > alpha + 1e-9:
                col, v = (coded_col, coded[i]) if given_coded else (f.name, actual[i])
                raise InputError(f"{source}: row {i + 2}.{col} = {plain(float(v))}{_run_label(df, i)} is coded "
                                 f"{coded[i]:.4g}; allowed: coded values within ±{alpha:.4g} (the case's "
                                 f"design.alpha = {case.design.alpha})")
    check_actual_values(df, case, source, solver)
    return df


def check_actual_values(df: pd.DataFrame, case, source, solver: bool = True) -> None:
    """Refuse a table of parameter points (a column per factor, actual values) with a value that is not a
    finite number, lies outside the factor's bounds (the case's, cut to the physical range) or, with
    ``solver``, outside what LIGGGHTS runs — one ``InputError`` naming ``source``, the row and the column."""
    from ..case import in_range, solver_ranges

    limits = solver_ranges() if solver else {}
    for f in case.factors:
        if f.name not in df.columns:
            raise InputError(f"{source}: columns = {plain(list(df.columns))}; allowed: must include '{f.name}'")
        actual = _finite_column(df, f.name, source)
        lo, hi = f.bounds
        for i, v in enumerate(actual):
            if not in_range(v, lo, hi, f.min_exclusive):
                raise InputError(f"{source}: row {i + 2}.{f.name} = {plain(float(v))}{_run_label(df, i)}; "
                                 f"allowed: {_bound_text(lo, hi, f.min_exclusive)} (the bounds of factor "
                                 f"{f.name}, within its physical range)")
            if f.name in limits:
                slo, shi, sopen, says = limits[f.name]
                if not in_range(v, slo, shi, sopen):
                    raise InputError(f"{source}: row {i + 2}.{f.name} = {plain(float(v))}{_run_label(df, i)}; "
                                     f"allowed: {_bound_text(slo, shi, sopen)} ({says})")


def read_design(path, case, solver: bool = True) -> pd.DataFrame:
    """Read ``design.csv`` and check it whole (:func:`check_design`)."""
    from ..files import read_csv

    return check_design(read_csv(path), case, path, solver=solver)


def solver_limit_violation(design: pd.DataFrame, case, source="design") -> str:
    """The first design point LIGGGHTS cannot run, as a one-line message ('' if it can run them all)."""
    from ..case import in_range, solver_ranges

    limits = solver_ranges()
    for f in case.factors:
        if f.name not in limits or f.name not in design.columns:
            continue
        slo, shi, sopen, says = limits[f.name]
        for i, v in enumerate(design[f.name].to_numpy(float)):
            if not in_range(v, slo, shi, sopen):
                return (f"{source}: row {i + 2}.{f.name} = {plain(float(v))}{_run_label(design, i)}; "
                        f"{says}")
    return ""
