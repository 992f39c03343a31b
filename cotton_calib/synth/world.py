"""A linear stand-in world for benchmarks of the diagnosis' logic: heaps from a response fitted to real runs.

:class:`LinearWorld` is a response for :class:`~cotton_calib.sim.analytic.AnalyticSimulator`: the heap's
observables at a point are ``base + J·x + Σ_e S_e·v_e`` — ``x`` the coded calibration factors, ``v_e`` the
value in force of each effect the case has switched on (read off the case's fields against the world's base
case, so an effect switched on by ``synth`` or by the diagnosis' re-verification moves the heap exactly as
its override says). :func:`world_from_signatures` takes ``base``, ``J`` and the catalogue's ``S`` from a kept
signature table of real LIGGGHTS runs (the local linear surrogate of
:mod:`cotton_calib.diagnosis.attribution`), and the heap noise from its base replicates; an effect the
catalogue does not hold (``wall_friction``) gets a made-up signature, chosen as unlike every catalogue
signature at constant angle as random directions allow. The world is linear and its slopes are the
estimates of that table taken as true: it checks the diagnosis' logic (calibration, attribution,
re-verification, scoring) on a world like the real one in size and noise, not the solver's signatures.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Mapping

import numpy as np
import pandas as pd

from ..diagnosis.effects import CATALOGUE, WITHHELD_ONLY, Effect
from ..errors import InputError

#: the withheld effects a world knows besides the catalogue (each with a made-up signature)
OUTSIDE = ("wall_friction",)


def _fields(case) -> dict[str, float]:
    """The case's numeric section fields, flattened (``section.field[i]`` for tuples)."""
    out = {}
    for f in dataclasses.fields(case):
        sec = getattr(case, f.name)
        if not dataclasses.is_dataclass(sec) or f.name in ("factors", "targets"):
            continue
        for g in dataclasses.fields(sec):
            v = getattr(sec, g.name)
            if isinstance(v, bool):
                continue
            if isinstance(v, (int, float)):
                out[f"{f.name}.{g.name}"] = float(v)
            elif isinstance(v, tuple) and all(isinstance(x, (int, float)) for x in v):
                out.update({f"{f.name}.{g.name}[{i}]": float(x) for i, x in enumerate(v)})
    return out


def _probe(effect: Effect) -> float:
    """A value to switch ``effect`` on at, to read which fields it moves and by how much per unit."""
    return float(max(effect.magnitudes, key=abs))


@dataclass(frozen=True)
class LinearWorld:
    """``response(case, factors)`` of a linear world (module docstring). ``J``: observable × coded factor;
    ``S``: observable × effect, per unit value in force; ``base``: the observables at the coded centre of
    ``base_case`` with no effect on."""

    base_case: object
    base: pd.Series
    J: pd.DataFrame
    S: pd.DataFrame

    def effect_values(self, case) -> dict[str, float]:
        """The value in force of each effect of the world in ``case`` (least squares over the fields each
        effect's switch moves; every switch is linear in its value)."""
        f0 = _fields(self.base_case)
        keys = list(f0)
        cols, names = [], []
        for name in self.S.columns:
            e = CATALOGUE.get(name) or WITHHELD_ONLY[name]
            d = _probe(e)
            f1 = _fields(e.change(self.base_case, d))
            cols.append([(f1.get(k, f0[k]) - f0[k]) / d for k in keys])
            names.append(name)
        A = np.array(cols, float).T
        fc = _fields(case)
        diff = np.array([fc.get(k, f0[k]) - f0[k] for k in keys], float)
        if not np.any(diff):
            return {n: 0.0 for n in names}
        scale = np.maximum(np.abs(np.array([f0[k] for k in keys])), 1e-9)  # relative changes: units alike
        v, *_ = np.linalg.lstsq(A / scale[:, None], diff / scale, rcond=None)
        return {n: float(x) if abs(x) > 1e-12 else 0.0 for n, x in zip(names, v)}

    def __call__(self, case, factors: Mapping[str, float]) -> dict[str, float]:
        x = np.array([(float(factors[f.name]) - f.center) / f.half_range for f in case.factors])
        v = self.effect_values(case)
        y = self.base.to_numpy(float) + self.J.to_numpy(float) @ x
        y = y + self.S.to_numpy(float) @ np.array([v[e] for e in self.S.columns])
        return dict(zip(self.base.index, map(float, y)))


def world_from_signatures(case, table: str | Path, seed: int = 0, outside_sd: float = 4.0
                          ) -> tuple[LinearWorld, pd.Series]:
    """The :class:`LinearWorld` of a kept signature table (real runs of ``case``) and the heap noise SD per
    observable (the pooled SD of its base replicates). The outside effects (:data:`OUTSIDE`) get a signature
    per unit value that, at their largest withheld magnitude and once the base is re-calibrated to the same
    angle, is ``outside_sd`` noise SDs long and as far from parallel to every catalogue signature as the best
    of 2000 random directions (drawn with ``seed``)."""
    from ..diagnosis.attribution import local_linear_surrogate, replicate_noise
    from ..diagnosis.observations import OBSERVABLES, TARGET_OBSERVABLE
    from ..doe.design import coded_columns

    runs = pd.read_csv(table)
    fcols = coded_columns(case.factors)
    obs = [o for o in OBSERVABLES if o in runs.columns]
    sur = local_linear_surrogate(runs, fcols, obs)
    noise = replicate_noise(runs, obs).get("sim_noise")
    if noise is None:
        raise InputError(f"{table}: base replicates = fewer than 2; allowed: a signature table with replicates")
    noise = noise.reindex(sur.base.index).fillna(sur.noise)
    S = sur.S[[e for e in sur.S.columns if e in CATALOGUE]].copy()
    R, P = sur.recalibrated()
    Rw = (R[S.columns].div(noise, axis=0)).drop(TARGET_OBSERVABLE)
    rng = np.random.default_rng(seed)
    for name in OUTSIDE:
        best, score = None, math.inf
        for _ in range(2000):
            u = rng.standard_normal(len(Rw))
            u /= np.linalg.norm(u)
            cos = np.abs(Rw.to_numpy().T @ u) / np.maximum(np.linalg.norm(Rw.to_numpy(), axis=0), 1e-12)
            if cos.max() < score:
                best, score = u, float(cos.max())
        mag = _probe(WITHHELD_ONLY[name])
        held = pd.Series(best * outside_sd, index=Rw.index) * noise.drop(TARGET_OBSERVABLE) / mag
        S[name] = pd.concat([pd.Series({TARGET_OBSERVABLE: 0.0}), held]).reindex(S.index).fillna(0.0)
    J = sur.J.loc[S.index, fcols]
    return LinearWorld(case, sur.base.loc[S.index], J, S), noise.loc[S.index]
