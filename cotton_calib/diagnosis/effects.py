"""Catalogue of candidate unmodelled effects: each a template switch with a magnitude.

An :class:`Effect` turns a case into a case with the effect switched on at a magnitude (a frozen-dataclass
section replaced through ``case.with_changes``), lists the magnitudes worth simulating and the observables it
should move. Moisture-dependent effects scale their magnitude with the condition's moisture
(``magnitude × moisture / 50 %``), so one magnitude describes all conditions.

``CATALOGUE`` is what the diagnosis may blame. ``WITHHELD_ONLY`` holds effects that ``synth`` can switch on but
the diagnosis does not know — the test that it does not blame a catalogue effect for them.

Example
-------
>>> from cotton_calib.diagnosis.effects import get_effect
>>> wet = get_effect("cohesion").apply(case, 2e4, moisture=30.0)   # doctest: +SKIP
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, replace
from typing import Callable

from ..errors import InputError, plain

REF_MOISTURE = 50.0  # %: a moisture-scaled effect has its nominal magnitude at this moisture


@dataclass(frozen=True)
class Effect:
    """One candidate effect.

    Attributes
    ----------
    name, description, unit
        Identifier, one line of physics, unit of the magnitude.
    change
        ``(case, value) -> case`` with the effect at the (moisture-scaled) value; ``value = 0`` is "off".
    magnitudes
        Magnitudes worth simulating for a signature (non-zero; ``0`` is the base model).
    moves
        Observables it is expected to move (documentation and a check of the signature runs).
    scaling
        ``constant`` (same magnitude at every condition) or ``moisture`` (∝ moisture / 50 %).
    bounds
        Physically allowed magnitudes (attribution fits stay inside).
    applies
        ``case -> bool``: whether the effect means anything for the case (a sphere-template effect does not for
        superquadric stems); the diagnosis offers only those that do.
    """

    name: str
    description: str
    unit: str
    change: Callable
    magnitudes: tuple[float, ...]
    moves: tuple[str, ...]
    scaling: str = "constant"
    bounds: tuple[float, float] = (-float("inf"), float("inf"))
    applies: Callable = lambda case: True

    def value(self, magnitude: float, moisture: float | None = None) -> float:
        """The magnitude in force at a condition of this moisture (%)."""
        if self.scaling == "moisture" and moisture is not None:
            return float(magnitude) * float(moisture) / REF_MOISTURE
        return float(magnitude)

    def apply(self, case, magnitude: float, moisture: float | None = None):
        """Return ``case`` with this effect switched on at ``magnitude`` (scaled to ``moisture``)."""
        lo, hi = self.bounds
        if not lo <= magnitude <= hi:
            raise InputError(f"effect {self.name}: magnitude = {plain(magnitude)}; allowed: number in [{lo:g}, {hi:g}]")
        v = self.value(magnitude, moisture)
        if v == 0:
            return case
        return self.change(case, v)


def _check(section: str, fld: str, value: float, lo: float, hi: float, lo_open: bool = False) -> float:
    if value < lo or value > hi or (lo_open and value == lo):
        raise InputError(f"effect: {section}.{fld} = {plain(value)}; allowed: number in "
                         f"{'(' if lo_open else '['}{lo:g}, {hi:g}]")
    return value


def _sec(case, section: str, **changes):
    return case.with_changes(**{section: replace(getattr(case, section), **changes)})


# ------------------------------------------------------------------------------------------ the switches
def _cohesion(case, v):
    ced = case.simulation.cohesion_energy_density + v
    return _sec(case, "simulation", cohesion_energy_density=_check("simulation", "cohesion_energy_density",
                                                                   ced, 0, 1e9))


def _density(case, v):  # v: fractional change of the stem density (wet stems are heavier)
    rho = case.material.density * (1 + v)
    return _sec(case, "material", density=_check("material", "density", rho, 0, 1e5, lo_open=True))


def _aspect(case, v):  # v: fractional change of stem length at the same diameter
    lo, hi = case.stems.length_scale
    return _sec(case, "stems", length_scale=(_check("stems", "length_scale[0]", lo * (1 + v), 0, 100, True),
                                             hi * (1 + v)))


def _curvature(case, v):  # v: added curvature of the stem axis, 1/m
    return _sec(case, "stems", curvature=_check("stems", "curvature", case.stems.curvature + v, 0, 1000))


def _resolution(case, v):  # v: fractional change of the sphere radii (coarser = bumpier surface)
    st = case.stems
    skin = st.skin_radius * (1 + v)
    _check("stems", "skin_radius", skin, 0, st.diameter / 2, lo_open=True)
    return _sec(case, "stems", skin_radius=skin, core_radius=st.core_radius * (1 + v))


def _multisphere(case) -> bool:
    return case.stems.model == "multisphere"


def _flat_ends(case, v):  # v: body rolling friction of the flat-ended stems, × the case's (EDEM's) coefficients
    """Multisphere clumps → flat-ended superquadric stems (n1 = 8, round section) with EDEM's body rolling
    friction (``body_cdt``). A multisphere case's rolling coefficients are EDEM's (its
    ``rolling_friction_scale`` maps them onto the contact radius ``cdt`` uses); ``body_cdt`` takes them with
    EDEM's lever as they are, so ``v = 1`` keeps them and ``v > 1`` stands for the resistance of a real
    stem's bumps and irregular section that a smooth superquadric lacks. Needs the superquadric LIGGGHTS
    (``scripts/install.sh``)."""
    if case.stems.model != "multisphere":
        raise InputError(f"effect flat_ends: stems.model = {plain(case.stems.model)}; allowed: multisphere "
                         "(the stems are superquadrics already)")
    scale = _check("simulation", "rolling_friction_scale", float(v), 0, 100, lo_open=True)
    return case.with_changes(stems=replace(case.stems, model="superquadric", blockiness=(8.0, 2.0)),
                             simulation=replace(case.simulation, rolling_model="body_cdt",
                                                rolling_friction_scale=scale))


def _plate_friction(case, v):
    return _sec(case, "plate", friction=_check("plate", "friction", case.plate.friction + v, 0, 10))


def _plate_rolling(case, v):
    return _sec(case, "plate", rolling_friction=_check("plate", "rolling_friction",
                                                       case.plate.rolling_friction + v, 0, 10))


def _width(case, v):  # v: fractional widening of both scale ranges about their centres
    st = case.stems

    def widen(pair, name):
        c, h = 0.5 * (pair[0] + pair[1]), 0.5 * (pair[1] - pair[0]) * (1 + v)
        return (_check("stems", f"{name}[0]", c - h, 0, 100, lo_open=True), c + h)

    return _sec(case, "stems", diameter_scale=widen(st.diameter_scale, "diameter_scale"),
                length_scale=widen(st.length_scale, "length_scale"))


def _outlet_height(case, v):  # v: added outlet height, m
    return _sec(case, "apparatus", outlet_height=_check("apparatus", "outlet_height",
                                                        case.apparatus.outlet_height + v, 0, 10, True))


def _lift_speed(case, v):  # v: fractional change of the lift speed (discharge rate)
    return _sec(case, "apparatus", lift_speed=_check("apparatus", "lift_speed",
                                                     case.apparatus.lift_speed * (1 + v), 0, 100, True))


def _outlet_diameter(case, v):  # v: fractional change of the funnel outlet diameter
    ap = case.apparatus
    d = ap.funnel_outlet_diameter * (1 + v)
    return _sec(case, "apparatus", funnel_outlet_diameter=_check("apparatus", "funnel_outlet_diameter", d, 0,
                                                                 ap.funnel_top_diameter * 0.999, True))


def _wall_friction(case, v):
    return _sec(case, "walls", friction=_check("walls", "friction", case.walls.friction + v, 0, 10))


def _plate_restitution(case, v):
    return _sec(case, "plate", restitution=_check("plate", "restitution", case.plate.restitution + v, 0, 1,
                                                  True))


def _youngs(case, v):  # v: fractional change of the stem's Young's modulus scale
    s = case.material.youngs_modulus_scale * (1 + v)
    return _sec(case, "material", youngs_modulus_scale=_check("material", "youngs_modulus_scale", s, 0, 1, True))


_ANGLES = ("angle_deg", "angle_left_deg", "angle_right_deg")
_SHAPE = ("height_m", "base_diameter_m", "apex_angle_deg", "flank_angle_deg", "toe_angle_deg")

CATALOGUE: dict[str, Effect] = {e.name: e for e in (
    Effect("cohesion", "moisture-dependent stem–stem cohesion (SJKR cohesion energy density)", "J/m3",
           _cohesion, (2e4, 6e4), _ANGLES + ("height_m", "apex_angle_deg", "toe_angle_deg"),
           scaling="moisture", bounds=(0.0, 1e6)),
    Effect("density", "moisture-dependent stem density (fraction added at 50 % moisture)", "-",
           _density, (0.5, 1.0), ("bulk_density_kg_m3", "height_m", "base_diameter_m", "toe_angle_deg"),
           scaling="moisture", bounds=(-0.9, 5.0)),
    Effect("aspect_ratio", "stem length at the same diameter (fraction)", "-",
           _aspect, (-0.3, 0.4), _ANGLES + _SHAPE + ("bulk_density_kg_m3",), bounds=(-0.6, 2.0)),
    Effect("curvature", "bent stems: curvature of the stem axis", "1/m",
           _curvature, (25.0, 50.0), _ANGLES + _SHAPE, bounds=(0.0, 200.0)),
    Effect("sphere_resolution", "coarser spheres of the multisphere template (fraction of radii)", "-",
           _resolution, (-0.2, 0.3), _ANGLES + ("apex_angle_deg",), bounds=(-0.6, 1.0), applies=_multisphere),
    Effect("flat_ends", "flat-ended superquadric stems with EDEM's body rolling friction, at this multiple of "
           "the case's rolling coefficients (the stem model: multisphere clump → flat-ended cylinder)", "×",
           _flat_ends, (1.0, 3.0), _ANGLES + _SHAPE + ("bulk_density_kg_m3", "discharge_time_s"),
           bounds=(0.0, 6.0), applies=_multisphere),
    Effect("plate_friction", "stem–plate sliding friction (added)", "-",
           _plate_friction, (-0.3, 0.4), ("base_diameter_m", "toe_angle_deg", "angle_deg"), bounds=(-0.5, 2.0)),
    Effect("plate_rolling_friction", "stem–plate rolling friction (added)", "-",
           _plate_rolling, (0.05, 0.15), ("base_diameter_m", "toe_angle_deg"), bounds=(-0.05, 1.0)),
    Effect("size_width", "width of the stem size distribution (fractional widening)", "-",
           _width, (-0.5, 0.5), ("toe_angle_deg", "base_diameter_m", "angle_deg", "bulk_density_kg_m3"),
           bounds=(-0.9, 0.9)),
    Effect("outlet_height", "funnel outlet height above the plate (added)", "m",
           _outlet_height, (0.03, 0.06), ("height_m", "apex_angle_deg", "angle_deg"), bounds=(-0.05, 0.3)),
    Effect("lift_speed", "discharge rate: funnel lift speed (fraction)", "-",
           _lift_speed, (-0.5, 1.0), ("angle_deg", "base_diameter_m", "toe_angle_deg"), bounds=(-0.9, 5.0)),
)}

#: Effects synth can switch on but the diagnosis does not know (tests that it does not blame a candidate).
WITHHELD_ONLY: dict[str, Effect] = {e.name: e for e in (
    Effect("wall_friction", "stem–funnel wall friction (added)", "-", _wall_friction, (0.3,),
           _ANGLES + _SHAPE, bounds=(-0.5, 5.0)),
    Effect("outlet_diameter", "funnel outlet diameter (fraction)", "-", _outlet_diameter, (0.2,),
           ("base_diameter_m", "height_m"), bounds=(-0.5, 0.5)),
    Effect("plate_restitution", "stem–plate restitution (added)", "-", _plate_restitution, (0.4,),
           ("base_diameter_m",), bounds=(-0.29, 0.69)),
    Effect("stiffness", "stem Young's modulus scale (fraction)", "-", _youngs, (-0.5,), _ANGLES,
           bounds=(-0.9, 0.0)),
)}


def get_effect(name: str, include_withheld: bool = False) -> Effect:
    """Look an effect up by name (``include_withheld`` also finds ``WITHHELD_ONLY`` ones)."""
    pool = {**CATALOGUE, **(WITHHELD_ONLY if include_withheld else {})}
    if name not in pool:
        raise InputError(f"effect = {plain(name)}; allowed: one of {', '.join(pool)}")
    return pool[name]


def section_overrides(base, changed) -> dict:
    """``{section: {field: value}}`` of the fields that differ between ``base`` and ``changed`` — the form of
    ``runner.SimSpec.overrides``. Tuple fields stay tuples (the renderer hashes them); the runner's resume
    check compares them with their JSON lists, so such runs are re-run rather than re-used."""
    out = {}
    for f in dataclasses.fields(base):
        if f.name in ("path", "name", "description", "factors", "targets", "data", "raw"):
            continue
        a, b = getattr(base, f.name), getattr(changed, f.name)
        if a == b:
            continue
        diff = {}
        for g in dataclasses.fields(a):
            va, vb = getattr(a, g.name), getattr(b, g.name)
            if va != vb:
                diff[g.name] = vb
        out[f.name] = diff
    return out
