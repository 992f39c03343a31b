"""Render the LIGGGHTS deck of one simulation from a validated case.

Python computes the numbers (sphere files, template densities, seeds, timestep, step counts, box, insertion
region); ``templates/deck.in.j2`` and its partials say what LIGGGHTS does with them. The Jinja2
environment uses ``StrictUndefined`` so a missing value is an error, never an empty string in a deck.

Stem–stem contact values come from the design factors (``restitution``, ``friction``,
``rolling_friction``); any factor not given falls back to its centre value. Stem–wall and stem–plate values
come from ``[walls]`` and ``[plate]``.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
from dataclasses import asdict, dataclass
from pathlib import Path

import jinja2
import numpy as np

from .. import TEMPLATES, __version__
from ..case import FACTOR_KEYS, MIN_RESTITUTION, Case
from ..errors import CaseError
from ..files import write_json_atomic
from .geometry import LIFT_GAP, funnel_start_height, write_apparatus
from .stems import StemTemplate, SuperquadricClass, size_classes, superquadric_classes, write_sphere_file


def environment() -> jinja2.Environment:
    """Jinja2 environment over ``templates/`` with StrictUndefined."""
    return jinja2.Environment(
        loader=jinja2.FileSystemLoader(str(TEMPLATES)),
        undefined=jinja2.StrictUndefined,
        trim_blocks=True,
        lstrip_blocks=True,
        keep_trailing_newline=True,
    )


def is_prime(n: int) -> bool:
    if n < 2:
        return False
    if n % 2 == 0:
        return n == 2
    f = 3
    while f * f <= n:
        if n % f == 0:
            return False
        f += 2
    return True


def next_prime(n: int) -> int:
    """Smallest prime ≥ n."""
    while not is_prime(n):
        n += 1
    return n


def deck_seeds(seed: int, n: int) -> list[int]:
    """``n`` distinct primes > 10000 derived from ``seed`` (LIGGGHTS needs every seed in a deck different).

    Each is hashed from (seed, k), so that runs whose seeds are close (e.g. 20035 and 20041) share none
    of them (consecutive primes from the seed did: their insertions, hence heaps, were identical).
    """
    out: list[int] = []
    k = 0
    while len(out) < n:
        k += 1
        h = int.from_bytes(hashlib.sha256(f"{int(seed)}:{k}".encode()).digest()[:8], "big")
        p = next_prime(10007 + h % 2_000_000_000)
        if p not in out:
            out.append(p)
    return out


def rayleigh_time(radius: float, density: float, shear_modulus: float, poisson: float) -> float:
    """Rayleigh wave time of a sphere: π r sqrt(ρ/G) / (0.1631 ν + 0.8766)."""
    return math.pi * radius * math.sqrt(density / shear_modulus) / (0.1631 * poisson + 0.8766)


@dataclass(frozen=True)
class DeckInfo:
    """What was rendered: numbers the runner records and checks."""

    deck: Path
    dt: float
    rayleigh_time: float
    bodies: int
    spheres_per_class: tuple[int, ...]
    fill_steps: int
    release_steps: int
    check_steps: int
    max_checks: int
    #: kg per body of each class (template density × union volume, as LIGGGHTS gives it); the heap's mass
    #: for its bulk density (:func:`cotton_calib.measure.particles.heap_mass`)
    mass_per_class: tuple[float, ...] = ()
    fraction_per_class: tuple[float, ...] = ()  # number fractions (weigh classes that share a sphere count)
    #: per class (Σ sphere radii, RMS centre distance from the centroid), m: tells classes with one sphere
    #: count apart in a dump (:attr:`cotton_calib.sim.stems.StemTemplate.fingerprint`)
    fingerprint_per_class: tuple[tuple[float, float], ...] = ()

    @property
    def release_step(self) -> int:
        """The step at which the outlet opens (gate removed / lift starts): after the fill and its settling
        (``run 1`` comes first in the deck)."""
        return release_step(self.fill_steps)

    def to_dict(self) -> dict:
        d = asdict(self)
        d["deck"] = str(self.deck)
        return d


def release_step(fill_steps: int) -> int:
    """Step of the release in a deck whose fill phase lasts ``fill_steps`` (one home for the deck and the
    runner's discharge time)."""
    return 1 + int(fill_steps)


_TEMPLATE_CACHE: dict = {}


def _cache_dir() -> Path:
    return Path(os.environ.get("COTTON_CALIB_CACHE", Path.home() / ".cache" / "cotton-calib"))


def _classes(case: Case) -> list[StemTemplate] | list[SuperquadricClass]:
    """Size classes of the case's stems; Monte Carlo volumes (~1 s per class) are cached in memory and on disk."""
    if case.stems.model == "superquadric":
        return superquadric_classes(case.stems)
    key = (case.stems,)
    if key in _TEMPLATE_CACHE:
        return _TEMPLATE_CACHE[key]
    digest = hashlib.sha256(repr(case.stems).encode()).hexdigest()[:16]
    path = _cache_dir() / f"stems-{digest}.json"
    classes = None
    try:
        data = json.loads(path.read_text())
        classes = [StemTemplate(c["diameter"], c["length"], np.array(c["spheres"]), c["union_volume"],
                                np.array(c["union_inertia"]), c["fraction"]) for c in data["classes"]]
    except (OSError, ValueError, KeyError):
        classes = size_classes(case.stems)
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            blob = {"stems": repr(case.stems), "classes": [
                {"diameter": c.diameter, "length": c.length, "spheres": c.spheres.tolist(),
                 "union_volume": c.union_volume, "union_inertia": c.union_inertia.tolist(),
                 "fraction": c.fraction} for c in classes]}
            tmp = path.with_suffix(f".{os.getpid()}.tmp")
            tmp.write_text(json.dumps(blob))
            os.replace(tmp, path)
        except OSError:
            pass  # no cache directory: compute again next time
    _TEMPLATE_CACHE[key] = classes
    return classes


def stem_factors(case: Case, factors: dict[str, float]) -> dict[str, float]:
    """Stem–stem e, μ, μr: design values where given, else the factor's centre, else the wall value."""
    out = {"e": case.walls.restitution, "mu": case.walls.friction, "mur": case.walls.rolling_friction}
    for f in case.factors:
        if f.name in FACTOR_KEYS:
            out[FACTOR_KEYS[f.name]] = f.center
    for name, value in factors.items():
        if name in FACTOR_KEYS:
            out[FACTOR_KEYS[name]] = float(value)
    for name, e in (("restitution", out["e"]), ("walls.restitution", case.walls.restitution),
                    ("plate.restitution", case.plate.restitution)):
        if not MIN_RESTITUTION < e <= 1:  # LIGGGHTS: "0.05 < coefficientRestitution <= 1 required"
            raise CaseError(f"{case.path}: {name} = {e!r}; allowed: number in ({MIN_RESTITUTION:g}, 1] (LIGGGHTS)")
    for k in ("mu", "mur"):
        if out[k] < 0:
            raise CaseError(f"{case.path}: {k} = {out[k]!r}; allowed: number >= 0")
    return out


def contact_model(rolling_model: str, cohesion: bool, superquadric: bool = False) -> str:
    """The ``model ...`` words shared by pair_style gran and wall/gran (cohesion must precede rolling; the
    superquadric surface model comes last)."""
    words = ["model hertz tangential history"]
    if cohesion:
        words.append("cohesion sjkr")
    if rolling_model != "off":
        words.append(f"rolling_friction {rolling_model}")
    if superquadric:
        words.append("surface superquadric")
    return " ".join(words)


#: dump columns of the final heap, per stem model (mol = multisphere body; a superquadric is one body)
DUMP_COLUMNS = {
    "multisphere": "id mol type x y z radius",
    "superquadric": "id type x y z radius shapex shapey shapez quat1 quat2 quat3 quat4 blockiness1 blockiness2 mass",
}


@dataclass(frozen=True)
class _Insertion:
    """Where and how the stems enter the funnel: the insertion cylinder (radius, z range), the pour's batches
    (None for a fill), the funnel's bottom and top and the largest body's bounding radius."""

    radius: float
    z_low: float
    z_high: float
    pour: dict | None
    z0: float
    slope: float
    b: float


def _insertion(case: Case, classes, dt: float) -> _Insertion:
    """The insertion region: a cylinder inside the funnel's top, from where the cone is wide enough for it
    plus one stem, tall enough for the stems at a packing the random insertion keeps feasible; for a pour,
    a slab at the funnel top refilled in batches."""
    app, st, sim = case.apparatus, case.stems, case.simulation
    g = 9.81
    r_top, r_out = app.funnel_top_diameter / 2, app.funnel_outlet_diameter / 2
    z0 = funnel_start_height(app)
    z_top = z0 + app.funnel_height
    b = max(c.bounding_radius for c in classes)
    ins_r = 0.85 * r_top - b
    if ins_r <= b:
        raise CaseError(f"{case.path}: apparatus.funnel_top_diameter = {app.funnel_top_diameter!r}; "
                        f"allowed: number > {4 * b / 0.85:.3g} (room for the stems)")
    # lowest insertion level: where the cone is wide enough for the region plus one stem
    slope = (r_top - r_out) / app.funnel_height
    z_low = z0 + max(0.0, (ins_r + b - r_out) / slope) + b
    z_low = min(z_low, z_top)
    v_bound = sum(c.fraction * 4 / 3 * math.pi * c.bounding_radius**3 for c in classes)
    packing = 0.25  # of bounding-sphere volume; random insertion without overlap stays feasible
    height = st.count * v_bound / (packing * math.pi * ins_r**2)
    z_high = z_low + max(height, 2.5 * b)
    pour = None
    if app.release == "pour":
        # batches of stems every t_batch into a slab at the funnel top; a batch must have fallen out of the
        # slab before the next arrives: slab height h = n_batch*v/(packing*area) <= g*t_batch^2/2
        # (a slab thinner than 2.5 bounding radii cannot hold a stem, and its fall time bounds t_batch below)
        area = packing * math.pi * ins_r**2
        h_min = 2.5 * b
        t_batch = max(sim.check_interval, 1.2 * 2 * app.pour_rate * v_bound / (area * g),
                      1.05 * math.sqrt(2 * h_min / g))
        h = max(app.pour_rate * t_batch * v_bound / area, h_min)
        z_low = z_top - 0.5 * h
        z_high = z_low + h
        pour_time = st.count / app.pour_rate
        pour = {"every": max(1, int(round(t_batch / dt))), "rate": _num(app.pour_rate),
                "steps": int(math.ceil(pour_time / dt))}
    return _Insertion(ins_r, z_low, z_high, pour, z0, slope, b)


@dataclass(frozen=True)
class _Phases:
    """Step counts of a run: the fill (or pour) with its fall, the lift, the settle checks."""

    fill_steps: int
    release_steps: int
    check_steps: int
    thermo_steps: int
    hold_checks: int
    max_checks: int
    travel: float


def _phases(case: Case, ins: _Insertion, dt: float) -> _Phases:
    app, sim = case.apparatus, case.simulation
    fall = math.sqrt(2 * max(ins.z_high - ins.z0, 0.0) / 9.81)
    fill_steps = int(math.ceil((sim.fill_time + fall) / dt))
    if ins.pour is not None:  # the fill phase is the pour itself, plus the fall of the last batch
        fill_steps = ins.pour["steps"] + int(math.ceil(fall / dt))
    travel = (app.outlet_height - LIFT_GAP) if app.release == "lift" else 0.0
    release_steps = int(math.ceil(travel / app.lift_speed / dt)) if app.release == "lift" else 0
    check_steps = max(1, int(round(sim.check_interval / dt)))
    thermo_steps = max(1, check_steps // 5)  # thermo (and check/timestep/gran) 5× per check: discharge time
    hold_checks = max(1, int(math.ceil(sim.hold_time / sim.check_interval - 1e-9)))
    max_checks = max(hold_checks, int(math.ceil(sim.max_time / sim.check_interval)))
    return _Phases(fill_steps, release_steps, check_steps, thermo_steps, hold_checks, max_checks, travel)


def _funnel_region(case: Case, ins: _Insertion, ph: _Phases, dt: float) -> dict:
    """The funnel's interior as a cone region (moving with a lifted funnel): spheres in it have not
    discharged."""
    app = case.apparatus
    z_hi = ins.z_high + ins.b + 0.01
    start = release_step(ph.fill_steps)
    r_out = app.funnel_outlet_diameter / 2
    return {"r_lo": _num(r_out), "r_hi": _num(r_out + ins.slope * (z_hi - ins.z0)), "z_lo": _num(ins.z0),
            "z_hi": _num(z_hi),
            "lift": None if app.release != "lift" else
            {"start": start, "stop": start + ph.release_steps, "per_step": _num(app.lift_speed * dt),
             "travel": _num(ph.release_steps * app.lift_speed * dt)}}


def _pairs(case: Case, factors: dict[str, float]) -> dict:
    """Contact coefficients of the stem–stem, stem–wall and stem–plate pairs, the rolling friction scaled
    by ``rolling_friction_scale`` (EDEM-style lever arm: see docs/simulation-notes.md)."""
    sim = case.simulation
    wall = {"e": case.walls.restitution, "mu": case.walls.friction, "mur": case.walls.rolling_friction,
            "damp": sim.rolling_damping}
    plate = {"e": case.plate.restitution, "mu": case.plate.friction, "mur": case.plate.rolling_friction,
             "damp": sim.rolling_damping}
    stem = {**stem_factors(case, factors), "damp": sim.rolling_damping}
    for d in (wall, plate, stem):
        d["mur"] = d["mur"] * sim.rolling_friction_scale
    return {name: {k: _num(v) for k, v in d.items()} for name, d in (("stem", stem), ("wall", wall),
                                                                     ("plate", plate))}


def build_context(case: Case, factors: dict[str, float], seed: int, sim_id: str = "sim") -> tuple[dict, DeckInfo]:
    """All numbers of one deck (the template context) and the summary the runner records."""
    mat, st, app, sim = case.material, case.stems, case.apparatus, case.simulation
    classes = _classes(case)
    sq = st.model == "superquadric"
    seeds = deck_seeds(seed, len(classes) + 2)
    densities = [c.density_for(mat.density) if mat.correct_density else mat.density for c in classes]
    shear = mat.youngs_modulus / (2 * (1 + mat.poisson))
    t_r = rayleigh_time(min(c.min_radius for c in classes), min(densities), shear, mat.poisson)
    dt = sim.timestep_fraction * t_r
    ins = _insertion(case, classes, dt)
    ph = _phases(case, ins, dt)
    half = max(app.plate_diameter / 2, app.funnel_top_diameter / 2) * 1.25
    box = [-half, half, -half, half, -0.02, ins.z_high + ins.b + ph.travel + 0.02]
    ctx = {
        "run": {"sim_id": sim_id, "seed": int(seed), "case_name": case.name, "case_hash": case.hash,
                "tool_version": __version__, "factors": {k: _num(v) for k, v in factors.items()}},
        "setup": {"processors": f"{sim.procs} 1 1" if sim.procs > 1 else "1 1 1",
                  "atom_style": "superquadric" if sq else "sphere", "soft_particles": mat.youngs_modulus < 5e6,
                  "box": [_num(x) for x in box], "neighbor_skin": _num(sim.neighbor_skin), "dt": _num(dt),
                  "check_every": ph.thermo_steps,
                  "warn_fraction": _num(min(1.0, sim.timestep_fraction * 1.25)), "thermo_every": ph.thermo_steps},
        "mat": {"E": _num(mat.youngs_modulus), "poisson": _num(mat.poisson),
                "youngs_modulus_scale": _num(mat.youngs_modulus_scale)},
        "pairs": _pairs(case, factors),
        "contact": {"model": contact_model(sim.rolling_model, sim.cohesion_energy_density > 0, sq),
                    "rolling_model": sim.rolling_model, "rolling_stiffness": _num(sim.rolling_stiffness),
                    "cohesion": sim.cohesion_energy_density > 0,
                    "cohesion_energy_density": _num(sim.cohesion_energy_density)},
        "geometry": {"meshes": ["funnel", "gate"] if app.release == "gate" else ["funnel"]},
        "stems": {"ntry": 100000, "dist_seed": seeds[-2], "model": st.model,
                  "blockiness": [_num(float(n)) for n in st.blockiness],
                  "classes": [{"diameter": _num(c.diameter), "length": _num(c.length), "n_spheres": c.n_spheres,
                               "volume_ratio": _num(c.union_volume / c.cylinder_volume), "seed": seeds[i],
                               "density": _num(densities[i]), "file": f"stem_{i + 1}.multisphere",
                               "shape": [_num(x) for x in getattr(c, "shape", ())],
                               "fraction": _num(c.fraction)} for i, c in enumerate(classes)]},
        "insert": {"seed": seeds[-1], "radius": _num(ins.radius), "z_low": _num(ins.z_low),
                   "z_high": _num(ins.z_high), "count": st.count, "velocity": _num(-sim.insert_velocity),
                   "fill_steps": ph.fill_steps, "pour": ins.pour, "funnel": _funnel_region(case, ins, ph, dt)},
        "release": {"mode": app.release, "lift_speed": _num(app.lift_speed), "lift_steps": ph.release_steps},
        "settle": {"ke_threshold": _num(sim.ke_threshold), "hold_checks": ph.hold_checks,
                   "check_steps": ph.check_steps, "max_checks": ph.max_checks},
        # LIGGGHTS' VTK dump of a superquadric build without VTK is absent: those files are written by
        # cotton-calib from the final dump (measure/vtk.py)
        "output": {"vtk": sim.dump_vtk and not sq, "columns": DUMP_COLUMNS[st.model]},
    }
    info = DeckInfo(deck=Path("in.deck"), dt=dt, rayleigh_time=t_r, bodies=st.count,
                    spheres_per_class=tuple(c.n_spheres for c in classes), fill_steps=ph.fill_steps,
                    release_steps=ph.release_steps, check_steps=ph.check_steps, max_checks=ph.max_checks,
                    mass_per_class=tuple(float(d * c.union_volume) for d, c in zip(densities, classes)),
                    fraction_per_class=tuple(float(c.fraction) for c in classes),
                    fingerprint_per_class=tuple(c.fingerprint for c in classes))
    return ctx, info


#: spheres of a clump that one superquadric body costs as much as (its contact detection is iterative):
#: bench/bench_stem_models.py times both stem models at the same stem count (docs/benchmark-log.md)
SUPERQUADRIC_SPHERES = 34.0


def run_cost(case: Case, factors: dict[str, float]) -> float:
    """Relative solver cost of one run: spheres in the sample × steps up to the end of the release (the part
    of a run that does not depend on how the heap settles), a superquadric body counted as
    :data:`SUPERQUADRIC_SPHERES` spheres. Finer spheres cost twice over — more spheres and a shorter Rayleigh
    timestep — so a run's cost can grow by far more than its sphere count."""
    _, info = build_context(case, factors, seed=1)
    fractions = [c.fraction for c in _classes(case)]
    per_body = info.spheres_per_class if case.stems.model == "multisphere" else \
        [SUPERQUADRIC_SPHERES] * len(info.spheres_per_class)
    spheres = info.bodies * sum(f * n for f, n in zip(fractions, per_body)) / sum(fractions)
    return float(spheres * (info.fill_steps + info.release_steps))


def _num(x: float) -> str | int:
    """Format a number for a deck: integers stay integers, floats get 8 significant digits."""
    if isinstance(x, bool):
        return int(x)
    if isinstance(x, int):
        return x
    return f"{float(x):.8g}"


def render_run(case: Case, factors: dict[str, float], seed: int, run_dir: Path, sim_id: str = "sim",
               template: str = "deck.in.j2") -> DeckInfo:
    """Write ``in.deck``, the STL meshes and the sphere files of one simulation into ``run_dir``."""
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    ctx, info = build_context(case, factors, seed, sim_id)
    if case.stems.model == "multisphere":
        for i, c in enumerate(_classes(case)):
            write_sphere_file(c, run_dir / f"stem_{i + 1}.multisphere")
    write_apparatus(case.apparatus, run_dir)
    text = environment().get_template(template).render(**ctx)
    deck = run_dir / "in.deck"
    deck.write_text(text)
    write_json_atomic({"schema_version": 1, **info.to_dict()}, run_dir / "deck.json")
    return DeckInfo(**{**info.__dict__, "deck": deck})
