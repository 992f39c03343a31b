"""Load and validate a case file (TOML) into frozen dataclasses.

A case describes one calibration: the factors and their ranges, the design, the fixed materials, the stems,
the apparatus, the simulation and measurement settings, and the physical targets. Every bad field is
reported in one line naming the file, the field, its value and the allowed range (``CaseError``).

The schema is documented field by field in ``cases/README.md``; ``cases/quick/case.toml`` is a full example.
"""

from __future__ import annotations

import hashlib
import json
import math
import tomllib
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path
from typing import Any

import pandas as pd

from .errors import CaseError, plain
from .files import read_csv

SCHEMA_VERSION = 1
#: LIGGGHTS refuses coefficientRestitution <= 0.05 (the paper's axial low value 0.048 cannot be run)
MIN_RESTITUTION = 0.05
#: factor name → short key used in the materials partial
FACTOR_KEYS = {"restitution": "e", "friction": "mu", "rolling_friction": "mur"}


# ---------------------------------------------------------------------------------------------- dataclasses
@dataclass(frozen=True)
class Factor:
    """One calibrated factor: ``low``/``high`` are its actual values at coded −1/+1."""

    name: str  # by meaning: restitution, friction, rolling_friction
    symbol: str  # e, mu, gamma (for tables)
    unit: str
    low: float
    high: float
    bounds: tuple[float, float]  # hard physical bounds [min, max] for any design point
    min_exclusive: bool = False  # e.g. restitution in (0, 1]

    @property
    def center(self) -> float:
        return 0.5 * (self.low + self.high)

    @property
    def half_range(self) -> float:
        return 0.5 * (self.high - self.low)


@dataclass(frozen=True)
class DesignSettings:
    kind: str = "ccd"
    alpha: str | float = "rotatable"  # rotatable | face | orthogonal | number
    center_points: int = 6
    replicates: int = 1  # simulations per design point
    randomize: bool = False
    seed: int = 1


@dataclass(frozen=True)
class Material:
    """Fixed stem material (Table 1). Young's modulus E = 2 G (1 + ν) × ``youngs_modulus_scale``."""

    density: float = 110.0  # kg/m3
    shear_modulus: float = 10e6  # Pa
    poisson: float = 0.35
    youngs_modulus_scale: float = 1.0  # softening for speed (recorded; see simulation docs)
    correct_density: bool = True  # scale density per template so the body mass equals the cylinder's

    @property
    def youngs_modulus(self) -> float:
        return 2.0 * self.shear_modulus * (1.0 + self.poisson) * self.youngs_modulus_scale


@dataclass(frozen=True)
class ContactSet:
    """Contact coefficients of stems against one other material (wall or plate)."""

    restitution: float = 0.3
    friction: float = 0.5
    rolling_friction: float = 0.05


@dataclass(frozen=True)
class Stems:
    """Chopped-stem model in several size classes.

    ``model = "superquadric"``: each stem is one superquadric body with semi-axes d/2, d/2, L/2 and
    ``blockiness`` (n1, n2): n2 = 2 gives a round cross-section, n1 large flat ends (a cylinder with slightly
    rounded edges). ``model = "multisphere"``: a cylinder of skin spheres around core spheres.
    """

    model: str = "multisphere"  # multisphere | superquadric
    blockiness: tuple[float, float] = (8.0, 2.0)  # superquadric n1 (ends), n2 (cross-section)
    diameter: float = 0.010  # m, basic stem
    length: float = 0.020  # m, basic stem
    skin_radius: float = 0.0025  # m, radius of epidermis spheres
    core_radius: float = 0.0035  # m, radius of xylem/pith spheres
    diameter_scale: tuple[float, float] = (0.5, 1.5)
    length_scale: tuple[float, float] = (0.5, 1.0)
    size_classes: int = 4
    count: int = 300
    curvature: float = 0.0  # 1/m, bend of the stem axis (0 = straight)


@dataclass(frozen=True)
class Apparatus:
    """Discharge-method repose test: a conical funnel above a circular plate."""

    funnel_top_diameter: float = 0.20  # m
    funnel_outlet_diameter: float = 0.06  # m
    funnel_height: float = 0.15  # m, of the cone
    outlet_height: float = 0.10  # m, outlet above the plate
    plate_diameter: float = 0.40  # m
    release: str = "lift"  # lift (funnel rises) | gate (outlet gate removed) | pour (fed into a fixed funnel)
    lift_speed: float = 0.05  # m/s
    pour_rate: float = 400.0  # stems/s poured into the funnel (release = "pour")


@dataclass(frozen=True)
class Simulation:
    rolling_model: str = "cdt"  # cdt | epsd2 | epsd3 | body_cdt (superquadric stems: EDEM's, on each body) | off
    timestep_fraction: float = 0.2  # of the Rayleigh time of the smallest sphere
    fill_time: float = 0.6  # s, settle in the closed funnel
    ke_threshold: float = 1e-5  # J, total kinetic energy under which the heap counts as settled
    hold_time: float = 0.1  # s, settled for this long
    max_time: float = 4.0  # s, of simulated discharge
    check_interval: float = 0.05  # s, between settle checks
    neighbor_skin: float = 0.004  # m
    procs: int = 1  # MPI ranks per run
    timeout: float = 1800.0  # s, wall-clock limit per run
    dump_vtk: bool = True
    cohesion_energy_density: float = 0.0  # J/m3, SJKR stem-stem cohesion (0 = off)
    rolling_damping: float = 0.3  # coefficientRollingViscousDamping (epsd2/epsd3 only)
    rolling_stiffness: float = 100.0  # rollingStiffness (epsd3 only; LIGGGHTS needs >= 1 in SI)
    rolling_friction_scale: float = 1.0  # multiplies every rolling friction coefficient (lever-arm mapping)
    insert_velocity: float = 0.0  # m/s, downward speed of the stems when inserted above the funnel


@dataclass(frozen=True)
class Measurement:
    azimuths: int = 8  # vertical slices through the heap axis
    slab_thickness: float = 0.02  # m, of each slice (as a fraction of nothing: metres)
    pixel_size: float = 0.001  # m per pixel when rendering slices
    apex_fraction: float = 0.15  # of heap height left out at the top of the flank fit
    toe_fraction: float = 0.15  # of heap height left out at the bottom
    view: str = "silhouette"  # angle_deg from: silhouette (a camera's view, like the photos) | slab


@dataclass(frozen=True)
class Target:
    """One physical test condition: its repose angle (mean, sd, n) and optional properties."""

    condition: str
    angle_mean: float
    angle_sd: float
    n: int
    moisture: float | None = None


@dataclass(frozen=True)
class Reference:
    """Published results a case wants its verification compared with (``[reference]``): a table beside the
    case with an ``error_percent`` column and either a ``condition`` column or the targets' moisture
    (``moisture`` or ``moisture_percent``); shown as ``<label>_error_percent`` beside the verification."""

    path: Path
    label: str = "reference"

    def errors(self) -> pd.DataFrame:
        """``key, error_percent`` with ``key`` the ``condition`` or ``moisture`` the rows are matched on."""
        df = read_csv(self.path, CaseError)
        key = next((c for c in ("condition", "moisture", "moisture_percent") if c in df.columns), None)
        if key is None or "error_percent" not in df.columns:
            raise CaseError(f"{self.path}: columns = {plain(list(df.columns))}; allowed: error_percent and one "
                            f"of condition, moisture, moisture_percent")
        out = df[[key, "error_percent"]].rename(columns={key: "moisture" if key.startswith("moisture") else key})
        return out


@dataclass(frozen=True)
class Case:
    path: Path
    name: str
    description: str
    factors: tuple[Factor, ...]
    design: DesignSettings
    material: Material
    walls: ContactSet
    plate: ContactSet
    stems: Stems
    apparatus: Apparatus
    simulation: Simulation
    measurement: Measurement
    targets: tuple[Target, ...]
    data: dict[str, Path] = field(default_factory=dict)  # named data files beside the case
    reference: Reference | None = None  # published results shown beside the verification ([reference])
    raw: dict[str, Any] = field(default_factory=dict, compare=False, repr=False)
    file_hash: str = ""  # of the case file's bytes as loaded

    @property
    def directory(self) -> Path:
        return self.path.parent

    @property
    def factor_names(self) -> list[str]:
        return [f.name for f in self.factors]

    def factor(self, name: str) -> Factor:
        for f in self.factors:
            if f.name == name:
                return f
        raise KeyError(name)

    @property
    def hash(self) -> str:
        """Short content hash of the case file as it was loaded (recorded in run metadata)."""
        return self.file_hash or hashlib.sha256(self.path.read_bytes()).hexdigest()[:12]

    @property
    def simulation_hash(self) -> str:
        """Hash of what a simulation depends on: factors and the material, contact, stem, apparatus and
        simulation sections. Editing targets, measurement or design settings (or comments) leaves it as it
        is, so resume keeps the simulations those edits cannot have changed (after a measurement edit it
        measures their heaps again, :attr:`measurement_hash`)."""
        doc = {"factors": [f.name for f in self.factors],
               **{s: asdict(getattr(self, s)) for s in ("material", "walls", "plate", "stems", "apparatus",
                                                         "simulation")}}
        for (section, name), unused in _NOT_SIMULATED.items():  # fields this case's runs do not depend on
            if unused(self):
                doc[section].pop(name, None)
        return _digest(doc)

    @property
    def measurement_hash(self) -> str:
        """Hash of the ``[measurement]`` settings a heap is measured with (status.json ``measured_with``)."""
        return _digest(asdict(self.measurement))

    def with_changes(self, **sections: Any) -> "Case":
        """Return a copy with whole sections replaced, e.g. ``case.with_changes(stems=new_stems)``."""
        return replace(self, **sections)


def _digest(doc: dict) -> str:
    """Short hash of a settings document (its JSON with sorted keys), as the run metadata records it."""
    return hashlib.sha256(json.dumps(doc, sort_keys=True, default=str).encode()).hexdigest()[:12]


#: Fields a simulation does not depend on in some cases (left out of ``Case.simulation_hash`` there), so
#: editing them — or a new version adding one with a default — keeps the finished runs.
_NOT_SIMULATED = {
    ("apparatus", "lift_speed"): lambda c: c.apparatus.release != "lift",
    ("apparatus", "pour_rate"): lambda c: c.apparatus.release != "pour",
    ("simulation", "fill_time"): lambda c: c.apparatus.release == "pour",  # the pour is the fill
    ("simulation", "rolling_stiffness"): lambda c: c.simulation.rolling_model != "epsd3",
    ("simulation", "timeout"): lambda c: True,  # a wall-clock limit; a run that finished is the same run
    ("stems", "model"): lambda c: c.stems.model == "multisphere",  # the model of cases written before it
    ("stems", "blockiness"): lambda c: c.stems.model != "superquadric",
    ("stems", "skin_radius"): lambda c: c.stems.model == "superquadric",
    ("stems", "core_radius"): lambda c: c.stems.model == "superquadric",
    ("stems", "curvature"): lambda c: c.stems.model == "superquadric",
}


# ------------------------------------------------------------------------------------------------ validation
class _Checker:
    """Collects type/range checks for one file; raises on the first bad field with a one-line message."""

    def __init__(self, path: Path):
        self.path = path

    def fail(self, fld: str, value: Any, allowed: str) -> None:
        raise CaseError(f"{self.path}: {fld} = {plain(value)}; allowed: {allowed}")

    def number(self, fld, value, lo=-math.inf, hi=math.inf, lo_open=False, hi_open=False, integer=False):
        allowed = _range_text(lo, hi, lo_open, hi_open, integer)
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            self.fail(fld, value, allowed)
        if integer and not float(value).is_integer():
            self.fail(fld, value, allowed)
        v = float(value)
        if not math.isfinite(v):
            self.fail(fld, value, allowed)
        if (v < lo or (lo_open and v == lo)) or (v > hi or (hi_open and v == hi)):
            self.fail(fld, value, allowed)
        return int(v) if integer else v

    def choice(self, fld, value, options):
        if value not in options:
            self.fail(fld, value, "one of " + ", ".join(map(str, options)))
        return value

    def text(self, fld, value):
        if not isinstance(value, str) or not value.strip():
            self.fail(fld, value, "a non-empty string")
        return value

    def boolean(self, fld, value):
        if not isinstance(value, bool):
            self.fail(fld, value, "true or false")
        return value

    def pair(self, fld, value, lo=-math.inf, hi=math.inf, lo_open=False):
        if not isinstance(value, (list, tuple)) or len(value) != 2:
            self.fail(fld, value, "a list [min, max]")
        a = self.number(f"{fld}[0]", value[0], lo, hi, lo_open=lo_open)
        b = self.number(f"{fld}[1]", value[1], lo, hi, lo_open=lo_open)
        if b < a:
            self.fail(fld, value, "min <= max")
        return (a, b)


def _range_text(lo, hi, lo_open, hi_open, integer) -> str:
    kind = "integer" if integer else "number"
    if lo == -math.inf and hi == math.inf:
        return f"any {kind}"
    left = "(" if lo_open else "["
    right = ")" if hi_open else "]"
    lo_s = "-inf" if lo == -math.inf else f"{lo:g}"
    hi_s = "inf" if hi == math.inf else f"{hi:g}"
    return f"{kind} in {left}{lo_s}, {hi_s}{right}"


# Allowed ranges of every scalar field: section -> field -> (lo, hi, lo_open, hi_open, integer)
_RANGES: dict[str, dict[str, tuple]] = {
    "design": {
        "center_points": (0, 100, False, False, True),
        "replicates": (1, 100, False, False, True),
        "seed": (0, 2**31 - 1, False, False, True),
    },
    "material": {
        "density": (0, 1e5, True, False, False),
        "shear_modulus": (0, 1e12, True, False, False),
        "poisson": (0, 0.5, False, True, False),
        "youngs_modulus_scale": (0, 1, True, False, False),
    },
    "walls": {
        "restitution": (0, 1, True, False, False),
        "friction": (0, 10, False, False, False),
        "rolling_friction": (0, 10, False, False, False),
    },
    "stems": {
        "diameter": (0, 1, True, False, False),
        "length": (0, 1, True, False, False),
        "skin_radius": (0, 0.1, True, False, False),
        "core_radius": (0, 0.1, True, False, False),
        "size_classes": (1, 50, False, False, True),
        "count": (1, 1_000_000, False, False, True),
        "curvature": (0, 1000, False, False, False),
    },
    "apparatus": {
        "funnel_top_diameter": (0, 10, True, False, False),
        "funnel_outlet_diameter": (0, 10, True, False, False),
        "funnel_height": (0, 10, True, False, False),
        "outlet_height": (0, 10, True, False, False),
        "plate_diameter": (0, 100, True, False, False),
        "lift_speed": (0, 100, True, False, False),
        "pour_rate": (0, 1e6, True, False, False),
    },
    "simulation": {
        "timestep_fraction": (0, 1, True, False, False),
        "fill_time": (0, 100, True, False, False),
        "ke_threshold": (0, 1e6, True, False, False),
        "hold_time": (0, 100, False, False, False),
        "max_time": (0, 1000, True, False, False),
        "check_interval": (0, 100, True, False, False),
        "neighbor_skin": (0, 1, True, False, False),
        "procs": (1, 1024, False, False, True),
        "timeout": (1, 1e7, False, False, False),
        "cohesion_energy_density": (0, 1e9, False, False, False),
        "rolling_damping": (0, 10, False, False, False),
        "rolling_stiffness": (0, 1e12, False, False, False),
        "rolling_friction_scale": (0, 100, False, False, False),
        "insert_velocity": (0, 100, False, False, False),
    },
    "measurement": {
        "azimuths": (1, 360, False, False, True),
        "slab_thickness": (0, 10, True, False, False),
        "pixel_size": (0, 1, True, False, False),
        "apex_fraction": (0, 0.9, False, True, False),
        "toe_fraction": (0, 0.9, False, True, False),
    },
}
_RANGES["plate"] = _RANGES["walls"]

#: Physical range of each calibrated parameter, (lo, hi, lo_open): a factor's ``bounds`` are cut to it, so no
#: design point leaves it whatever the case's own bounds say (a restitution above 1, a negative friction).
PHYSICAL_RANGES: dict[str, tuple[float, float, bool]] = {
    "restitution": (0.0, 1.0, False),
    "friction": (0.0, math.inf, False),
    "rolling_friction": (0.0, math.inf, False),
}
#: LIGGGHTS refuses a Young's modulus above this in SI units unless the deck says ``hard_particles yes``,
#: which the templates do not (below 5e6 Pa they say ``soft_particles yes``)
MAX_YOUNGS_MODULUS = 1e9


def factor_names() -> tuple[str, ...]:
    """The factor names a case may calibrate: those the deck renderer maps to a deck parameter
    (:data:`FACTOR_KEYS`). Any other name would change nothing the solver reads."""
    return tuple(FACTOR_KEYS)


def solver_ranges() -> dict[str, tuple[float, float, bool, str]]:
    """Where LIGGGHTS accepts less than physics: parameter → (lo, hi, lo_open, what the solver says)."""
    return {"restitution": (MIN_RESTITUTION, 1.0, True,
                            f"LIGGGHTS requires {MIN_RESTITUTION:g} < coefficientRestitution <= 1")}


def in_range(v: float, lo: float, hi: float, lo_open: bool) -> bool:
    return (v > lo if lo_open else v >= lo) and v <= hi


def _inert_factor(case: "Case", name: str) -> str:
    """Why factor ``name`` would reach no contact law the solver evaluates in ``case`` ('' if it does)."""
    sim = case.simulation
    if name == "rolling_friction":
        if sim.rolling_model == "off":
            return "simulation.rolling_model = 'off' (no rolling friction in the contact model)"
        if sim.rolling_friction_scale == 0:
            return "simulation.rolling_friction_scale = 0 (every rolling friction coefficient becomes 0)"
    return ""


def check_solver_limits(case: "Case") -> None:
    """Refuse (``CaseError``, one line) a case whose every run LIGGGHTS would refuse, before any run starts:
    its restitutions, Young's modulus, the epsd3 rolling stiffness, and factors whose deck parameter the
    chosen contact model does not use (their effect would be pure noise)."""
    chk = _Checker(case.path)
    lo, hi, lo_open, says = solver_ranges()["restitution"]
    for section in ("walls", "plate"):
        e = getattr(case, section).restitution
        if not in_range(e, lo, hi, lo_open):
            chk.fail(f"{section}.restitution", e, f"number in ({lo:g}, {hi:g}] ({says})")
    sim, mat = case.simulation, case.material
    if sim.rolling_model == "epsd3" and sim.rolling_stiffness < 1:
        chk.fail("simulation.rolling_stiffness", sim.rolling_stiffness,
                 "number >= 1 with rolling_model = 'epsd3' (LIGGGHTS: rollingStiffness >= 1 required for SI units)")
    if mat.youngs_modulus > MAX_YOUNGS_MODULUS:
        g_max = MAX_YOUNGS_MODULUS / (2 * (1 + mat.poisson) * mat.youngs_modulus_scale)
        chk.fail("material.shear_modulus", mat.shear_modulus,
                 f"number <= {g_max:.4g}: Young's modulus 2 G (1 + poisson) x youngs_modulus_scale = "
                 f"{mat.youngs_modulus:.4g} Pa, LIGGGHTS requires <= {MAX_YOUNGS_MODULUS:g} Pa (SI units)")
    for i, f in enumerate(case.factors):
        why = _inert_factor(case, f.name)
        if why:
            chk.fail(f"factors[{i}].name", f.name, f"a factor the solver uses; with {why} it changes nothing "
                     f"(drop the factor or change that setting)")


_CHOICES = {
    ("apparatus", "release"): ("lift", "gate", "pour"),
    ("simulation", "rolling_model"): ("cdt", "epsd2", "epsd3", "body_cdt", "off"),
    ("stems", "model"): ("multisphere", "superquadric"),
    ("measurement", "view"): ("silhouette", "slab"),
    ("design", "kind"): ("ccd",),
}
_BOOLS = {("design", "randomize"), ("material", "correct_density"), ("simulation", "dump_vtk")}
_PAIRS = {("stems", "diameter_scale"): 0.0, ("stems", "length_scale"): 0.0}

_SECTION_TYPES = {
    "design": DesignSettings,
    "material": Material,
    "walls": ContactSet,
    "plate": ContactSet,
    "stems": Stems,
    "apparatus": Apparatus,
    "simulation": Simulation,
    "measurement": Measurement,
}


def _section(chk: _Checker, raw: dict, name: str):
    cls = _SECTION_TYPES[name]
    data = raw.get(name, {})
    if not isinstance(data, dict):
        chk.fail(name, data, "a table [" + name + "]")
    known = {f.name for f in fields(cls)}
    for key in data:
        if key not in known:
            chk.fail(f"{name}.{key}", data[key], "a known field: " + ", ".join(sorted(known)))
    values = {}
    for key, value in data.items():
        fld = f"{name}.{key}"
        if (name, key) in _CHOICES:
            values[key] = chk.choice(fld, value, _CHOICES[(name, key)])
        elif (name, key) in _BOOLS:
            values[key] = chk.boolean(fld, value)
        elif (name, key) == ("stems", "blockiness"):
            if not isinstance(value, (list, tuple)) or len(value) != 2:
                chk.fail(fld, value, "a list [n1, n2]")
            values[key] = tuple(chk.number(f"{fld}[{i}]", v, 2.0, 50.0) for i, v in enumerate(value))  # convex
        elif (name, key) in _PAIRS:
            values[key] = chk.pair(fld, value, _PAIRS[(name, key)], lo_open=True)
        elif name == "design" and key == "alpha":
            if isinstance(value, str):
                values[key] = chk.choice(fld, value, ("rotatable", "face", "orthogonal"))
            else:
                values[key] = chk.number(fld, value, 0, 10, lo_open=True)
        elif key in _RANGES.get(name, {}):
            lo, hi, lo_open, hi_open, integer = _RANGES[name][key]
            values[key] = chk.number(fld, value, lo, hi, lo_open, hi_open, integer)
        else:  # pragma: no cover - every field is listed above
            values[key] = value
    return cls(**values)


def _factors(chk: _Checker, raw: dict) -> tuple[Factor, ...]:
    items = raw.get("factors")
    if not isinstance(items, list) or not items:
        chk.fail("factors", items, "a non-empty array of [[factors]] tables")
    out = []
    for i, item in enumerate(items):
        p = f"factors[{i}]"
        if not isinstance(item, dict):
            chk.fail(p, item, "a table")
        allowed = {"name", "symbol", "unit", "low", "high", "bounds", "min_exclusive"}
        for key in item:
            if key not in allowed:
                chk.fail(f"{p}.{key}", item[key], "a known field: " + ", ".join(sorted(allowed)))
        name = chk.text(f"{p}.name", item.get("name"))
        if name not in factor_names():
            chk.fail(f"{p}.name", name, "one of " + ", ".join(factor_names()) +
                     " (a parameter the deck sets; any other name would change nothing the solver reads)")
        bounds = chk.pair(f"{p}.bounds", item.get("bounds", [0.0, 1e9]))
        min_excl = chk.boolean(f"{p}.min_exclusive", item.get("min_exclusive", False))
        lo = chk.number(f"{p}.low", item.get("low"), bounds[0], bounds[1], lo_open=min_excl)
        hi = chk.number(f"{p}.high", item.get("high"), bounds[0], bounds[1], lo_open=min_excl)
        if hi <= lo:
            chk.fail(f"{p}.high", hi, f"number > low ({lo:g})")
        if name in PHYSICAL_RANGES:  # the bounds never reach beyond physics
            plo, phi, popen = PHYSICAL_RANGES[name]
            phys = _range_text(plo, phi, popen, False, False) + f" (the physical range of {name})"
            for key, v in (("low", lo), ("high", hi)):
                if not in_range(v, plo, phi, popen):
                    chk.fail(f"{p}.{key}", item.get(key), phys)
            if bounds[0] <= plo:
                bounds, min_excl = (plo, bounds[1]), min_excl or popen
            bounds = (bounds[0], min(bounds[1], phi))
        out.append(
            Factor(
                name=name,
                symbol=str(item.get("symbol", name)),
                unit=str(item.get("unit", "-")),
                low=lo,
                high=hi,
                bounds=bounds,
                min_exclusive=min_excl,
            )
        )
    names = [f.name for f in out]
    if len(set(names)) != len(names):
        chk.fail("factors.name", names, "distinct names")
    return tuple(out)


def load_targets(path: Path) -> tuple[Target, ...]:
    """Read physical targets from a CSV with columns condition, angle_mean, angle_sd, n[, moisture]."""
    chk = _Checker(path)
    df = read_csv(path, CaseError)  # a header without rows is refused: no targets is nothing to calibrate
    for col in ("condition", "angle_mean", "angle_sd", "n"):
        if col not in df.columns:
            chk.fail("columns", list(df.columns), f"must include '{col}'")
    out = []
    for i, row in df.iterrows():
        r = f"row {i + 2}"
        mean = chk.number(f"{r}.angle_mean", _num(row["angle_mean"]), 0, 90, True, True)
        sd = chk.number(f"{r}.angle_sd", _num(row["angle_sd"]), 0, 90)
        n = chk.number(f"{r}.n", _num(row["n"]), 1, 1e6, integer=True)
        moist = None
        if "moisture" in df.columns and not pd.isna(row["moisture"]):
            moist = chk.number(f"{r}.moisture", _num(row["moisture"]), 0, 100)
        out.append(Target(str(row["condition"]), mean, sd, n, moist))
    return tuple(out)


def _num(v):
    try:
        return float(v)
    except (TypeError, ValueError):
        return v


def _reference(chk: _Checker, raw: dict, path: Path) -> Reference | None:
    """The ``[reference]`` table (``file``, ``label``), its columns checked; None when the case has none."""
    ref = raw.get("reference")
    if ref is None:
        return None
    if not isinstance(ref, dict):
        chk.fail("reference", ref, "a table [reference] with file = \"table.csv\"")
    for key in ref:
        if key not in ("file", "label"):
            chk.fail(f"reference.{key}", ref[key], "a known field: file, label")
    rel = chk.text("reference.file", ref.get("file"))
    p = (path.parent / rel).resolve()
    if not p.is_file():
        chk.fail("reference.file", rel, "an existing CSV file (relative to the case)")
    label = chk.text("reference.label", ref.get("label", "reference"))
    if not label.isidentifier():
        chk.fail("reference.label", label, "a name of letters, digits and _ (it names a column)")
    out = Reference(p, label)
    out.errors()  # its columns: refused at load, not after a campaign
    return out


def find_case(path: str | Path) -> Path:
    """``path`` where it exists, else the bundled case it names (``cases/quick`` or ``quick``: the cases the
    package ships, :data:`cotton_calib.CASES`), so the bundled cases are found from any folder and from an
    installed package; else ``path`` as it is (refused by :func:`load_case`)."""
    from . import CASES

    path = Path(path)
    if path.exists() or path.is_absolute():
        return path
    parts = path.parts[1:] if path.parts[:1] == ("cases",) else path.parts
    bundled = CASES.joinpath(*parts) if parts else None
    return bundled if bundled is not None and bundled.exists() else path


def load_case(path: str | Path) -> Case:
    """Load ``path`` (a case.toml, or a folder holding one; or a bundled case by name, :func:`find_case`) and
    validate every field."""
    path = find_case(path)
    if path.is_dir():
        path = path / "case.toml"
    if not path.is_file():
        raise CaseError(f"{path}: case file not found")
    data_bytes = path.read_bytes()
    try:
        raw = tomllib.loads(data_bytes.decode("utf-8", errors="replace"))
    except tomllib.TOMLDecodeError as exc:
        raise CaseError(f"{path}: not valid TOML ({exc})") from None
    chk = _Checker(path)
    version = raw.get("schema_version", SCHEMA_VERSION)
    if version != SCHEMA_VERSION:
        chk.fail("schema_version", version, str(SCHEMA_VERSION))
    known_top = {"schema_version", "name", "description", "factors", "targets", "data", "reference",
                 *_SECTION_TYPES}
    for key in raw:
        if key not in known_top:
            chk.fail(key, raw[key], "a known section: " + ", ".join(sorted(known_top)))
    name = chk.text("name", raw.get("name", path.parent.name))
    sections = {s: _section(chk, raw, s) for s in _SECTION_TYPES}

    st: Stems = sections["stems"]
    if st.model == "superquadric" and st.curvature > 0:
        chk.fail("stems.curvature", st.curvature, "0 for superquadric stems (a superquadric body is straight)")
    if st.core_radius < st.skin_radius * 0.2:
        chk.fail("stems.core_radius", st.core_radius, f"number >= 0.2 × skin_radius ({0.2 * st.skin_radius:g})")
    if 2 * st.skin_radius * st.diameter_scale[0] > st.diameter * st.diameter_scale[0] + 1e-12:
        chk.fail("stems.skin_radius", st.skin_radius, f"number <= smallest stem radius ({st.diameter / 2:g} × scale)")
    ap: Apparatus = sections["apparatus"]
    if ap.funnel_outlet_diameter >= ap.funnel_top_diameter:
        chk.fail("apparatus.funnel_outlet_diameter", ap.funnel_outlet_diameter,
                 f"number < funnel_top_diameter ({ap.funnel_top_diameter:g})")
    if ap.plate_diameter <= ap.funnel_top_diameter:
        chk.fail("apparatus.plate_diameter", ap.plate_diameter,
                 f"number > funnel_top_diameter ({ap.funnel_top_diameter:g})")
    sim: Simulation = sections["simulation"]
    if sim.rolling_model == "body_cdt" and st.model != "superquadric":
        chk.fail("simulation.rolling_model", sim.rolling_model,
                 "cdt, epsd2, epsd3 or off for multisphere stems (body_cdt needs stems.model = \"superquadric\": "
                 "its lever is the distance from a body's centre to the contact)")
    if sim.check_interval > sim.max_time:
        chk.fail("simulation.check_interval", sim.check_interval, f"number <= max_time ({sim.max_time:g})")

    data = {}
    raw_data = raw.get("data", {})
    if not isinstance(raw_data, dict):
        chk.fail("data", raw_data, "a table of name = \"file.csv\"")
    for key, rel in raw_data.items():
        p = (path.parent / chk.text(f"data.{key}", rel)).resolve()
        if not p.exists():
            chk.fail(f"data.{key}", rel, "an existing file beside the case")
        data[key] = p

    targets: tuple[Target, ...] = ()
    raw_targets = raw.get("targets")
    if isinstance(raw_targets, str):
        targets = load_targets(path.parent / raw_targets)
    elif isinstance(raw_targets, list):
        items = []
        for i, t in enumerate(raw_targets):
            p = f"targets[{i}]"
            if not isinstance(t, dict):
                chk.fail(p, t, "a table")
            items.append(
                Target(
                    condition=chk.text(f"{p}.condition", str(t.get("condition", ""))),
                    angle_mean=chk.number(f"{p}.angle_mean", t.get("angle_mean"), 0, 90, True, True),
                    angle_sd=chk.number(f"{p}.angle_sd", t.get("angle_sd", 0.0), 0, 90),
                    n=chk.number(f"{p}.n", t.get("n", 1), 1, 1e6, integer=True),
                    moisture=(chk.number(f"{p}.moisture", t["moisture"], 0, 100) if "moisture" in t else None),
                )
            )
        targets = tuple(items)
    elif raw_targets is not None:
        chk.fail("targets", raw_targets, "a CSV file name or an array of [[targets]] tables")

    case = Case(
        path=path.resolve(),
        name=name,
        description=str(raw.get("description", "")),
        factors=_factors(chk, raw),
        targets=targets,
        data=data,
        reference=_reference(chk, raw, path),
        raw=raw,
        file_hash=hashlib.sha256(data_bytes).hexdigest()[:12],
        **sections,
    )
    check_solver_limits(case)
    return case
