"""Quadratic response surface on coded factors with statsmodels OLS; Design-Expert style ANOVA.

The model is ``y = b0 + Σ bi·xi + Σ bij·xi·xj + Σ bii·xi²`` on coded factors ``a, b, c, …`` (−1/+1 at a
factor's low/high). Term sums of squares are Type III (partial: the rise in residual SS when the term alone is
dropped), as Design-Expert prints them; on the paper's Table 3 this reproduces Table 4 (Type I does not: its
a² and b² SS differ). Pure error comes from repeated coded settings (centre points and replicates); lack of fit
is the rest of the residual.

Fit statistics follow Design-Expert's definitions:

- Std. dev. = √MS_residual, C.V.% = 100·Std. dev./mean,
- Predicted R² = 1 − PRESS/SS_total with PRESS = Σ (eᵢ/(1−hᵢᵢ))²,
- Adeq precision = (max ŷ − min ŷ)/√(p·σ²/n) over the design points (mean prediction variance p·σ²/n).

Main entry points: :func:`load_fit_data` (read results.csv or the paper's table), :func:`fit_surface`,
:class:`SurfaceModel` (``predict``, ``prediction_interval``, ``refit``, ``to_json``/``from_json``).
"""

from __future__ import annotations

import json
import math
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import numpy as np
import pandas as pd
import statsmodels.api as sm
import statsmodels.formula.api as smf
from scipy import stats
from statsmodels.stats.anova import anova_lm

from ..case import Factor
from .design import LETTERS, check_coded_actual, coded_columns, coded_names
from ..errors import FitError, InputError, plain
from ..files import ensure_dir, read_csv, write_csv_atomic, write_text_atomic

SCHEMA_VERSION = 1
SIGNIFICANCE = 0.05


# ---------------------------------------------------------------------------------------------------- terms
def quadratic_terms(k: int) -> list[str]:
    """Full quadratic model terms in Design-Expert order: ``a, b, c, ab, ac, bc, a2, b2, c2``."""
    names = coded_names(k)
    inter = [names[i] + names[j] for i in range(k) for j in range(i + 1, k)]
    return names + inter + [n + "2" for n in names]


def term_factors(term: str) -> tuple[int, ...]:
    """Factor indices multiplied in ``term``: ``'ab'`` → (0, 1), ``'a2'`` → (0, 0), ``'c'`` → (2,)."""
    if term.endswith("2") and len(term) == 2:
        i = LETTERS.index(term[0])
        return (i, i)
    return tuple(LETTERS.index(ch) for ch in term)


def term_label(term: str) -> str:
    """Display name: ``a2`` → ``a²``."""
    return term[0] + "²" if term.endswith("2") else term


def model_matrix(x: np.ndarray, terms: Sequence[str]) -> np.ndarray:
    """Design matrix ``[1, term columns…]`` for coded points ``x`` (n × k)."""
    x = np.atleast_2d(np.asarray(x, dtype=float))
    cols = [np.ones(len(x))]
    for t in terms:
        col = np.ones(len(x))
        for i in term_factors(t):
            col = col * x[:, i]
        cols.append(col)
    return np.column_stack(cols)


def _contains(higher: str, lower: str) -> bool:
    """Whether hierarchy requires ``lower`` while ``higher`` is in the model."""
    if higher == lower:
        return False
    fh, fl = term_factors(higher), term_factors(lower)
    return set(fl) <= set(fh) and len(fl) < len(fh)


# ---------------------------------------------------------------------------------------------------- input
def _infer_factors(df: pd.DataFrame, names: list[str]) -> tuple[Factor, ...]:
    """Factors from ``<name>_coded`` and ``<name>`` columns (low/high from the linear map), no case needed."""
    out = []
    for n in names:
        low, high = -1.0, 1.0
        if n in df.columns:
            c = pd.to_numeric(df[f"{n}_coded"], errors="coerce").to_numpy(float)
            v = pd.to_numeric(df[n], errors="coerce").to_numpy(float)
            ok = np.isfinite(c) & np.isfinite(v)
            if ok.sum() >= 2 and np.ptp(c[ok]) > 0:
                # a robust line (median pairwise slope): a row whose columns disagree cannot tilt the coding
                # of the others, so check_coded_actual names that row
                slope = float(stats.theilslopes(v[ok], c[ok])[0])
                icpt = float(np.median(v[ok] - slope * c[ok]))
                low, high = float(icpt - slope), float(icpt + slope)
        out.append(Factor(n, n, "-", low, high, (-math.inf, math.inf)))
    return tuple(out)


def _numeric(df: pd.DataFrame, col: str, path) -> np.ndarray:
    vals = pd.to_numeric(df[col], errors="coerce")
    bad = vals.isna() | ~np.isfinite(vals.astype(float))
    if bad.any():
        i = int(np.flatnonzero(bad.to_numpy())[0])
        raise InputError(f"{path}: column {plain(col)} row {i + 2} = {plain(df[col].iloc[i])}; "
                         f"allowed: a finite number")
    return vals.to_numpy(float)


def load_fit_data(path: str | Path, case=None, response: str | None = None):
    """Read a results table for fitting; returns ``(data, factors, response)``.

    ``data`` has the coded columns ``a, b, …`` and the response column. Accepted layouts:

    - ``results.csv`` (one row per replicate; rows with ``status`` != ok dropped) or any per-run table with
      ``<factor>_coded`` columns, or only actual ``<factor>`` columns when ``case`` is given;
    - the paper's table (coded ``a, b, c`` and ``angle_mean``): ``a, b, …`` map to the case's factors in order.

    ``response`` defaults to ``angle_deg``, else ``angle_mean``.
    """
    path = Path(path)
    df = read_csv(path)
    if df.empty:
        raise InputError(f"{path}: no rows")
    if "status" in df.columns:
        df = df[df["status"].astype(str).str.strip() == "ok"].reset_index(drop=True)
        if df.empty:
            raise InputError(f"{path}: no rows with status = ok")
    want = repr(response)
    if response is None:
        want = "'angle_deg' (or 'angle_mean')"
        response = next((c for c in ("angle_deg", "angle_mean") if c in df.columns), "angle_deg")
    if response not in df.columns:
        raise InputError(f"{path}: response column {want} missing; columns: {', '.join(df.columns)}")

    factors = tuple(case.factors) if case is not None else None
    coded_cols = [c[: -len("_coded")] for c in df.columns if c.endswith("_coded")]
    if factors is not None:
        k = len(factors)
        names = [f.name for f in factors]
        if all(f"{n}_coded" in df.columns for n in names):
            src = {letter: f"{n}_coded" for letter, n in zip(coded_names(k), names)}
        elif all(n in df.columns for n in names):
            src = {letter: n for letter, n in zip(coded_names(k), names)}
        elif all(letter in df.columns for letter in coded_names(k)):
            src = {letter: letter for letter in coded_names(k)}
        else:
            raise InputError(f"{path}: factor columns missing; need <factor>_coded, <factor> or coded a, b, … for "
                             f"{', '.join(names)}")
    elif coded_cols:
        factors = _infer_factors(df, coded_cols)
        k = len(factors)
        src = {letter: f"{n}_coded" for letter, n in zip(coded_names(k), coded_cols)}
    else:
        k = 0
        while k < len(LETTERS) and LETTERS[k] in df.columns:
            k += 1
        if k == 0:
            raise InputError(f"{path}: no factor columns (<factor>_coded or coded a, b, c); columns: "
                             f"{', '.join(df.columns)}")
        factors = tuple(Factor(n, n, "-", -1.0, 1.0, (-math.inf, math.inf)) for n in coded_names(k))
        src = {n: n for n in coded_names(k)}

    check_coded_actual(df, factors, path)  # where a table holds both, they must describe the same points
    data = pd.DataFrame({letter: _numeric(df, col, path) for letter, col in src.items()})
    if case is not None and all(src[letter] == f.name for letter, f in zip(coded_names(k), factors)):
        for letter, f in zip(coded_names(k), factors):  # actual columns → coded
            data[letter] = (data[letter] - f.center) / f.half_range
    data[response] = _numeric(df, response, path)
    return data, factors, response


# ---------------------------------------------------------------------------------------------------- model
@dataclass
class SurfaceModel:
    """A fitted quadratic response surface on coded factors, with its ANOVA and what prediction needs.

    ``coef`` is ``[intercept, *terms]`` in coded units; ``xtx_inv`` is (X'X)⁻¹ of the fitted design matrix, so
    the prediction variance at coded ``x`` is ``sigma2 · (1 + x' (X'X)⁻¹ x)``.
    """

    factors: tuple[Factor, ...]
    terms: list[str]
    coef: np.ndarray
    sigma2: float
    df_resid: int
    xtx_inv: np.ndarray
    anova: pd.DataFrame
    stats: dict[str, float]
    data: pd.DataFrame
    response: str = "angle_deg"
    removed_terms: list[str] = field(default_factory=list)
    source: str = ""
    _ols: Any = field(default=None, repr=False, compare=False)  # statsmodels' fit of ``data`` (made when needed)

    def ols(self):
        """statsmodels' OLS results of these terms on this model's data (fitted once; a model read from
        model.json is refitted on the data it carries): what prediction and influence come from."""
        if self._ols is None:
            X = model_matrix(self.data[self.letters].to_numpy(float), self.terms)
            self._ols = sm.OLS(self.data[self.response].to_numpy(float), X).fit()
        return self._ols

    def prediction(self, x, coded: bool = True):
        """statsmodels' prediction at ``x`` (coded by default): ``.summary_frame(alpha)`` gives the mean, its
        SE and CI, and the interval of a new observation."""
        xc = self._as_array(x, by_name=False) if coded else self.to_coded(x)
        return self.ols().get_prediction(model_matrix(xc, self.terms))

    # --------------------------------------------------------------------------- coding
    def require_factors(self, factor_names: Sequence[str], source) -> None:
        """Refuse (one line naming ``source``) a surface whose factors are not ``factor_names``: another
        model's surface cannot place or predict this case's runs."""
        names = [f.name for f in self.factors]
        if sorted(names) != sorted(factor_names):
            raise InputError(f"{source}: factors = {', '.join(names)}; allowed: the case's factors "
                             f"({', '.join(factor_names)})")

    @property
    def k(self) -> int:
        return len(self.factors)

    @property
    def letters(self) -> list[str]:
        return coded_names(self.k)

    def to_coded(self, actual) -> np.ndarray:
        """Coded points (n × k) from actual values (array n × k, or a mapping/DataFrame by factor name)."""
        x = self._as_array(actual, by_name=True)
        c = np.array([f.center for f in self.factors])
        h = np.array([f.half_range for f in self.factors])
        return (x - c) / h

    def to_actual(self, coded) -> np.ndarray:
        """Actual values (n × k) from coded points."""
        x = self._as_array(coded, by_name=False)
        c = np.array([f.center for f in self.factors])
        h = np.array([f.half_range for f in self.factors])
        return c + x * h

    def _as_array(self, x, by_name: bool) -> np.ndarray:
        keys = [f.name for f in self.factors] if by_name else self.letters
        if isinstance(x, pd.DataFrame):
            alt = self.letters if by_name else coded_columns(self.factors)
            cols = keys if all(c in x.columns for c in keys) else alt
            return x[cols].to_numpy(float)
        if isinstance(x, dict):
            return np.atleast_2d(np.array([x[kk] for kk in keys], dtype=float))
        arr = np.atleast_2d(np.asarray(x, dtype=float))
        if arr.shape[1] != self.k:
            raise InputError(f"point has {arr.shape[1]} values; the model has {self.k} factors")
        return arr

    # --------------------------------------------------------------------------- prediction
    def predict(self, x, coded: bool = True):
        """Predicted response at ``x`` (coded by default; ``coded=False`` for actual values)."""
        xc = self._as_array(x, by_name=False) if coded else self.to_coded(x)
        y = model_matrix(xc, self.terms) @ self.coef
        return float(y[0]) if np.ndim(x) <= 1 and not isinstance(x, pd.DataFrame) else y

    def gradient(self, x_coded) -> np.ndarray:
        """∂ŷ/∂x at coded points (n × k)."""
        x = np.atleast_2d(np.asarray(x_coded, dtype=float))
        g = np.zeros_like(x)
        for t, b in zip(self.terms, self.coef[1:]):
            idx = term_factors(t)
            for pos, i in enumerate(idx):
                other = np.ones(len(x))
                for q, j in enumerate(idx):
                    if q != pos:
                        other = other * x[:, j]
                g[:, i] += b * other
        return g

    def prediction_interval(self, x, level: float = 0.95, coded: bool = True):
        """``(prediction, low, high)`` of a new single observation at ``x`` (Student t, ``df_resid``):
        statsmodels' ``obs_ci`` of :meth:`prediction`."""
        sf = self.prediction(x, coded).summary_frame(alpha=1 - level)
        return sf["mean"].to_numpy(), sf["obs_ci_lower"].to_numpy(), sf["obs_ci_upper"].to_numpy()

    def refit(self, extra: pd.DataFrame | None = None) -> "SurfaceModel":
        """Refit the same terms on this model's data plus ``extra`` rows (coded ``a, b, …`` or
        ``<factor>_coded`` columns, or actual ``<factor>`` columns, and the response column)."""
        data = self.data
        if extra is not None and len(extra):
            coded = coded_columns(self.factors)
            if all(c in extra.columns for c in self.letters):
                xc = extra[self.letters].to_numpy(float)
            elif all(c in extra.columns for c in coded):
                xc = extra[coded].to_numpy(float)
            else:
                xc = self.to_coded(extra)
            add = pd.DataFrame(xc, columns=self.letters)
            add[self.response] = extra[self.response].to_numpy(float)
            data = pd.concat([data, add], ignore_index=True)
        return fit_surface(data, self.factors, self.response, terms=self.terms, source=self.source)

    # --------------------------------------------------------------------------- equations
    def coded_coefficients(self) -> dict[str, float]:
        return {"intercept": float(self.coef[0]), **{t: float(b) for t, b in zip(self.terms, self.coef[1:])}}

    def actual_coefficients(self) -> dict[str, float]:
        """The same polynomial in actual units; keys ``intercept``, ``restitution``, ``restitution*friction``,
        ``restitution^2`` …"""
        poly: dict[tuple[int, ...], float] = {(): float(self.coef[0])}
        for t, b in zip(self.terms, self.coef[1:]):
            prod: dict[tuple[int, ...], float] = {(): float(b)}
            for i in term_factors(t):
                f = self.factors[i]
                lin = {(): -f.center / f.half_range, (i,): 1.0 / f.half_range}
                new: dict[tuple[int, ...], float] = {}
                for m1, c1 in prod.items():
                    for m2, c2 in lin.items():
                        m = tuple(sorted(m1 + m2))
                        new[m] = new.get(m, 0.0) + c1 * c2
                prod = new
            for m, c in prod.items():
                poly[m] = poly.get(m, 0.0) + c
        order = sorted(poly, key=lambda m: (len(m), len(set(m)) == 1 and len(m) == 2, m))
        out = {}
        for m in order:
            names = [self.factors[i].name for i in m]
            if not m:
                key = "intercept"
            elif len(m) == 2 and m[0] == m[1]:
                key = f"{names[0]}^2"
            else:
                key = "*".join(names)
            out[key] = poly[m]
        return out

    def coded_equation(self, digits: int = 4) -> str:
        parts = [f"{self.coef[0]:.{digits}g}"]
        for t, b in zip(self.terms, self.coef[1:]):
            sign = "-" if b < 0 else "+"
            name = t[0] + "²" if t.endswith("2") else "·".join(t)
            parts.append(f"{sign} {abs(b):.{digits}g}·{name}")
        return f"{self.response} = " + " ".join(parts)

    def actual_equation(self, digits: int = 4) -> str:
        items = list(self.actual_coefficients().items())
        parts = [f"{items[0][1]:.{digits}g}"]
        for key, b in items[1:]:
            sign = "-" if b < 0 else "+"
            parts.append(f"{sign} {abs(b):.{digits}g}·{key.replace('*', '·').replace('^2', '²')}")
        return f"{self.response} = " + " ".join(parts)

    # --------------------------------------------------------------------------- JSON
    def to_json(self, path: str | Path | None = None) -> dict[str, Any]:
        """The ``model.json`` document (written to ``path`` if given)."""
        se = np.sqrt(np.diag(self.xtx_inv) * self.sigma2)
        doc = {
            "schema_version": SCHEMA_VERSION,
            "kind": "quadratic response surface on coded factors",
            "source": self.source,
            "response": self.response,
            "factors": [
                {"symbol_coded": letter, "name": f.name, "symbol": f.symbol, "unit": f.unit, "low": f.low,
                 "high": f.high, "bounds": [_finite(b) for b in f.bounds], "min_exclusive": f.min_exclusive}
                for letter, f in zip(self.letters, self.factors)
            ],
            "terms": list(self.terms),
            "removed_terms": list(self.removed_terms),
            "coefficients_coded": self.coded_coefficients(),
            "coefficients_coded_se": dict(zip(["intercept", *self.terms], map(float, se))),
            "coefficients_actual": self.actual_coefficients(),
            "equation_coded": self.coded_equation(),
            "equation_actual": self.actual_equation(),
            "anova": [{k: _finite(v) for k, v in row.items()} for row in self.anova.to_dict("records")],
            "fit_statistics": {k: _finite(v) for k, v in self.stats.items()},
            "sigma2": self.sigma2,
            "df_resid": self.df_resid,
            "xtx_inv": self.xtx_inv.tolist(),
            "data": self.data.to_dict("list"),
        }
        if path is not None:
            write_text_atomic(path, json.dumps(doc, indent=1))
        return doc

    @classmethod
    def from_json(cls, src: str | Path | dict) -> "SurfaceModel":
        """Load a model written by :meth:`to_json` (a path or the parsed document)."""
        if not isinstance(src, dict):
            path = Path(src)
            try:
                doc = json.loads(path.read_text())
            except FileNotFoundError:
                raise InputError(f"{path}: model file not found") from None
            except (json.JSONDecodeError, UnicodeDecodeError) as exc:
                raise InputError(f"{path}: not valid JSON ({exc})") from None
        else:
            path, doc = "model", src
        if not isinstance(doc, dict):
            raise InputError(f"{path}: not a cotton-calib model.json (a JSON {type(doc).__name__}, not an object); "
                             f"allowed: the model.json 'fit' writes")
        try:
            if doc.get("schema_version") != SCHEMA_VERSION:
                raise InputError(f"{path}: schema_version = {plain(doc.get('schema_version'))}; "
                                 f"allowed: {SCHEMA_VERSION}")
            factors = tuple(
                Factor(f["name"], f["symbol"], f["unit"], float(f["low"]), float(f["high"]),
                       tuple(-math.inf if b is None and i == 0 else math.inf if b is None else float(b)
                             for i, b in enumerate(f["bounds"])),
                       bool(f.get("min_exclusive", False)))
                for f in doc["factors"]
            )
            terms = list(doc["terms"])
            cc = doc["coefficients_coded"]
            coef = np.array([cc["intercept"], *[cc[t] for t in terms]], dtype=float)
            anova = pd.DataFrame(doc["anova"]).astype({"sum_of_squares": float, "df": float}, errors="ignore")
            stats_ = {k: (math.nan if v is None else v) for k, v in doc["fit_statistics"].items()}
            return cls(factors=factors, terms=terms, coef=coef, sigma2=float(doc["sigma2"]),
                       df_resid=int(doc["df_resid"]), xtx_inv=np.array(doc["xtx_inv"], dtype=float),
                       anova=anova, stats=stats_, data=pd.DataFrame(doc["data"]), response=doc["response"],
                       removed_terms=list(doc.get("removed_terms", [])), source=doc.get("source", ""))
        except (KeyError, TypeError, ValueError, AttributeError, IndexError) as exc:
            raise InputError(f"{path}: not a cotton-calib model.json ({exc.__class__.__name__}: {exc})") from None


def _finite(v):
    if isinstance(v, (float, np.floating)):
        return float(v) if math.isfinite(v) else None
    if isinstance(v, np.integer):
        return int(v)
    return v


# ---------------------------------------------------------------------------------------------------- fitting
def fit_surface(
    data: pd.DataFrame,
    factors: Sequence[Factor],
    response: str = "angle_deg",
    terms: Sequence[str] | None = None,
    reduce: bool = False,
    alpha: float = SIGNIFICANCE,
    source: str = "",
    criterion: str = "p",
) -> SurfaceModel:
    """Fit the quadratic surface (or ``terms``) to ``data`` (coded ``a, b, …`` and ``response``).

    ``reduce=True`` removes, one at a time, a term that hierarchy allows (a main effect stays while an
    interaction or square containing it stays), refitting after each removal: by ``criterion`` ``p`` the least
    significant with p > ``alpha``, by ``aic`` the one whose removal lowers Akaike's criterion
    n·ln(SSE/n) + 2p most, while one does.
    """
    if criterion not in ("p", "aic"):
        raise InputError(f"criterion = {plain(criterion)}; allowed: p, aic")
    factors = tuple(factors)
    k = len(factors)
    letters = coded_names(k)
    missing = [c for c in [*letters, response] if c not in data.columns]
    if missing:
        raise InputError(f"data: columns missing: {', '.join(missing)}")
    terms = list(quadratic_terms(k) if terms is None else terms)
    model = _fit(data[letters].to_numpy(float), data[response].to_numpy(float), factors, terms, response, source)
    removed: list[str] = []
    x, y = data[letters].to_numpy(float), data[response].to_numpy(float)
    while reduce and len(model.terms) > 1:
        removable = [t for t in model.terms if not any(_contains(o, t) for o in model.terms)]
        if criterion == "aic":
            drops = {t: _aic(x, y, [o for o in model.terms if o != t]) for t in removable}
            worst = min(drops, key=drops.get) if drops else None
            if worst is None or drops[worst] >= _aic(x, y, model.terms):
                break
        else:
            pv = model.anova.set_index("source")["p_value"]
            cand = [(pv[t], t) for t in removable if pv[t] > alpha]
            if not cand:
                break
            worst = max(cand)[1]
        removed.append(worst)
        model = _fit(x, y, factors, [t for t in model.terms if t != worst], response, source)
    model.removed_terms = removed
    return model


def _aic(x, y, terms) -> float:
    """Akaike's criterion of the least-squares fit of ``terms`` (with intercept): n·ln(SSE/n) + 2p."""
    X = model_matrix(x, terms)
    beta, *_ = np.linalg.lstsq(X, y, rcond=None)
    sse = float(((y - X @ beta) ** 2).sum())
    return len(y) * math.log(max(sse, 1e-300) / len(y)) + 2 * X.shape[1]


def _fit(x, y, factors, terms, response, source) -> SurfaceModel:
    n, p = len(y), len(terms) + 1
    if n < p + 1:
        raise FitError(f"{n} runs for a model of {p} terms (with intercept); need at least {p + 1} runs")
    if np.ptp(y) == 0:
        raise FitError(f"response {plain(response)} is constant ({y[0]:g}); nothing to fit")
    X = model_matrix(x, terms)
    rank = np.linalg.matrix_rank(X)
    if rank < p:
        for j in range(1, p + 1):  # first term that adds nothing to the columns before it
            if np.linalg.matrix_rank(X[:, :j]) < j:
                raise FitError(f"singular design: term {term_label(terms[j - 2])} is aliased with earlier terms "
                               f"(rank {rank} < {p}); add runs or drop the term")
    frame = pd.DataFrame(x, columns=coded_names(len(factors))).assign(_y=y)
    res = smf.ols("_y ~ " + " + ".join(_formula_term(t) for t in terms), frame).fit()
    b = res.params.to_numpy()
    sse = float(res.ssr)
    dfe = int(round(res.df_resid))
    mse = sse / dfe
    sst = float(((y - y.mean()) ** 2).sum())
    xtx_inv = res.normalized_cov_params.to_numpy()
    type3 = anova_lm(res, typ=3)["sum_sq"]  # the partial SS of each term: the rise in SSE when it alone is dropped

    rows = []
    ssm, dfm = sst - sse, p - 1
    rows.append(_row("model", ssm, dfm, mse, dfe))
    for t in terms:
        rows.append(_row(t, float(type3[_formula_term(t)]), 1, mse, dfe))
    rows.append(_row("residual", sse, dfe))
    keys = pd.DataFrame(np.round(x, 9)).apply(tuple, axis=1)
    groups = pd.Series(y).groupby(keys.to_numpy())
    sspe = float(groups.apply(lambda g: ((g - g.mean()) ** 2).sum()).sum())
    dfpe = n - groups.ngroups
    dflof = dfe - dfpe
    if dfpe > 0 and dflof > 0:
        lof = _row("lack_of_fit", sse - sspe, dflof, sspe / dfpe, dfpe)
        rows += [lof, _row("pure_error", sspe, dfpe)]
    elif dfpe > 0:
        rows.append(_row("pure_error", sspe, dfpe))
    rows.append({"source": "cor_total", "sum_of_squares": sst, "df": n - 1, "mean_square": math.nan,
                 "f_value": math.nan, "p_value": math.nan})
    anova = pd.DataFrame(rows)

    influence = res.get_influence()
    h = influence.hat_matrix_diag  # leverages
    press = float((influence.resid_press ** 2).sum()) if np.all(h < 1 - 1e-12) else math.nan
    fitted = np.asarray(res.fittedvalues)
    sd = math.sqrt(mse)
    st = {
        "std_dev": sd,
        "mean": float(y.mean()),
        "cv_percent": 100 * sd / float(y.mean()) if y.mean() != 0 else math.nan,
        "r2": 1 - sse / sst,
        "r2_adj": 1 - (sse / dfe) / (sst / (n - 1)),
        "r2_pred": 1 - press / sst,
        "press": press,
        "adeq_precision": (fitted.max() - fitted.min()) / math.sqrt(p * mse / n) if mse > 0 else math.inf,
        "n": n,
        "p": p,
    }
    data = pd.DataFrame(x, columns=coded_names(len(factors)))
    data[response] = y
    return SurfaceModel(factors=tuple(factors), terms=list(terms), coef=b, sigma2=mse, df_resid=dfe,
                        xtx_inv=xtx_inv, anova=anova, stats=st, data=data, response=response, source=source)


def _formula_term(term: str) -> str:
    """A term as statsmodels' formulas name it: ``a``, ``a:b``, ``I(a ** 2)``."""
    if term.endswith("2") and len(term) == 2:
        return f"I({term[0]} ** 2)"
    return ":".join(term)


def _row(source, ss, df, mse=None, dfe=None) -> dict:
    ms = ss / df
    if mse is None:
        return {"source": source, "sum_of_squares": ss, "df": df, "mean_square": ms, "f_value": math.nan,
                "p_value": math.nan}
    f = ms / mse if mse > 0 else math.inf
    return {"source": source, "sum_of_squares": ss, "df": df, "mean_square": ms, "f_value": f,
            "p_value": float(stats.f.sf(f, df, dfe))}


# ---------------------------------------------------------------------------------------------------- output
def anova_table(model: SurfaceModel) -> pd.DataFrame:
    """The ANOVA as written to ``anova.csv`` (numbers unrounded; source names as in table4_anova.csv)."""
    return model.anova.copy()


def fitted_residuals(model: SurfaceModel) -> pd.DataFrame:
    """Actual, predicted, residual, leverage and internally studentized residual of each fitted row (for
    diagnostics plots; statsmodels' OLSInfluence)."""
    res = model.ols()
    with np.errstate(divide="ignore", invalid="ignore"):
        influence = res.get_influence()
        studentized = influence.resid_studentized_internal
    return pd.DataFrame({"actual": res.model.endog, "predicted": res.fittedvalues, "residual": res.resid,
                         "leverage": influence.hat_matrix_diag, "studentized": studentized})


def _fmt_p(p) -> str:
    if p is None or (isinstance(p, float) and math.isnan(p)):
        return ""
    return "< 0.0001" if p < 1e-4 else f"{p:.4f}"


def print_report(model: SurfaceModel, console=None) -> None:
    """Print the ANOVA, fit statistics and both equations as Design-Expert lays them out (rich tables)."""
    from rich.console import Console
    from rich.table import Table

    console = console or Console(width=None if sys.stdout.isatty() else 120)
    t = Table(title=f"ANOVA for the quadratic model of {model.response} (Type III partial sums of squares)")
    for col in ("Source", "Sum of squares", "df", "Mean square", "F value", "p-value", ""):
        t.add_column(col, justify="left" if col == "Source" else "right")
    names = {"model": "Model", "residual": "Residual", "lack_of_fit": "Lack of fit", "pure_error": "Pure error",
             "cor_total": "Cor total"}
    for row in model.anova.to_dict("records"):
        src = row["source"]
        label = names.get(src) or f"{term_label(src)}-{_term_names(model, src)}"
        p = row["p_value"]
        flag = ""
        if p is not None and not (isinstance(p, float) and math.isnan(p)) and src not in ("lack_of_fit",):
            flag = "significant" if p <= SIGNIFICANCE else "not significant"
        elif src == "lack_of_fit":
            flag = "not significant" if p > SIGNIFICANCE else "significant"
        t.add_row(label, f"{row['sum_of_squares']:.2f}", f"{int(row['df'])}",
                  "" if _nan(row["mean_square"]) else f"{row['mean_square']:.4g}",
                  "" if _nan(row["f_value"]) else f"{row['f_value']:.2f}", _fmt_p(p), flag)
    console.print(t)
    s = model.stats
    f = Table(title="Fit statistics", show_header=False)
    f.add_column("")
    f.add_column("", justify="right")
    for label, key, fmt in (("Std. dev.", "std_dev", ".3f"), ("Mean", "mean", ".2f"), ("C.V. %", "cv_percent", ".2f"),
                            ("R²", "r2", ".4f"), ("Adjusted R²", "r2_adj", ".4f"),
                            ("Predicted R²", "r2_pred", ".4f"), ("PRESS", "press", ".3f"),
                            ("Adeq precision", "adeq_precision", ".2f")):
        f.add_row(label, "" if _nan(s[key]) else format(s[key], fmt))
    console.print(f)
    if model.removed_terms:
        console.print("Removed (p > %.2f, hierarchy kept): %s" % (SIGNIFICANCE,
                      ", ".join(term_label(t) for t in model.removed_terms)))
    console.print("Coded factors: " + ", ".join(f"{l} = {fc.name}" for l, fc in zip(model.letters, model.factors)))
    console.print("Equation in coded factors:\n  " + model.coded_equation())
    console.print("Equation in actual factors:\n  " + model.actual_equation())


def _term_names(model: SurfaceModel, term: str) -> str:
    idx = term_factors(term)
    if len(idx) == 2 and idx[0] == idx[1]:
        return model.factors[idx[0]].name + "²"
    return "×".join(model.factors[i].name for i in idx)


def _nan(v) -> bool:
    return v is None or (isinstance(v, float) and math.isnan(v))


def fit_file(path: str | Path, case=None, response: str | None = None, reduce: bool = False) -> SurfaceModel:
    """Load ``path`` (see :func:`load_fit_data`) and fit; ``case`` may be a Case, a path, or None (then a
    ``case.toml`` beside ``path`` is used if there is one, else factors come from the table)."""
    from ..case import load_case

    path = Path(path)
    if case is None and (path.parent / "case.toml").is_file():
        case = path.parent / "case.toml"
    if case is not None and not hasattr(case, "factors"):
        case = load_case(case)
    data, factors, response = load_fit_data(path, case, response)
    return fit_surface(data, factors, response, reduce=reduce, source=str(path))


def write_fit(model: SurfaceModel, out_dir: str | Path) -> tuple[Path, Path]:
    """Write ``anova.csv`` (ANOVA rows, then fit statistics rows) and ``model.json`` into ``out_dir``."""
    out_dir = ensure_dir(out_dir)
    anova_path, model_path = out_dir / "anova.csv", out_dir / "model.json"
    write_csv_atomic(model.anova, anova_path)
    model.to_json(model_path)
    return anova_path, model_path
