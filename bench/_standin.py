"""The stand-in world of the held-out benchmark, shared by its generator and its scorer.

The quick case at 200 stems, three moisture conditions (10, 30, 66 %) as in the blind benchmark, and a
:class:`~cotton_calib.synth.world.LinearWorld` fitted to the kept real signature table of that case
(``bench/data/quick200_e4_signature_runs.csv``): simulations answer with its response plus the base
replicates' heap noise, "physical" heaps with 1.5× that noise (a photo of a lab heap scatters more than a
simulated heap seen from 8 views, docs/benchmark-log.md). It scores the diagnosis' logic, not the solver's
signatures.
"""

from __future__ import annotations

import hashlib
import subprocess
from pathlib import Path

import pandas as pd

from cotton_calib import CASES
from cotton_calib.case import load_case
from cotton_calib.diagnosis.effects import CATALOGUE
from cotton_calib.sim.analytic import AnalyticSimulator
from cotton_calib.synth.world import world_from_signatures

from _common import with_stems

HERE = Path(__file__).parent
WORLD_TABLE = HERE / "data" / "quick200_e4_signature_runs.csv"
#: the physical heaps' noise over the simulated heaps'
PHYSICAL_NOISE = 1.5
#: the seed of the outside effect's made-up signature
WORLD_SEED = 5


def world_case():
    """The quick case's multisphere twin — the stems of the world table's runs, so every effect of the world
    applies to it — at 200 stems, with the moisture conditions 10, 30 and 66 % (extremes first, as
    ``bench_diagnose.py --conditions 3`` keeps them). The world is linear in the coded factors and in the
    effects' values, so its heaps are the same on the flat-ended default case (checked to 1e-14)."""
    case = load_case(CASES / "quick-multisphere")
    tg = sorted(case.targets, key=lambda t: t.moisture or 0)
    keep = [tg[0], tg[-1], *tg[1:-1]][:3]
    return with_stems(case.with_changes(targets=tuple(keep)), 200)


def world_effects() -> list[str]:
    """The catalogue effects the world has a response for, in catalogue order: the held-out set's candidates
    (a catalogue effect added later, such as ``flat_ends``, has no response in the world table)."""
    cols = set(pd.read_csv(WORLD_TABLE, usecols=["effect"])["effect"].astype(str))
    return [n for n in CATALOGUE if n in cols]


def simulators(case):
    """``(simulation, physical)``: the stand-in simulators of the world's simulations and of its lab heaps."""
    world, noise = world_from_signatures(case, WORLD_TABLE, seed=WORLD_SEED)
    sim = AnalyticSimulator(world, noise_sd=noise.to_dict(), name="linear-world")
    lab = AnalyticSimulator(world, noise_sd=(PHYSICAL_NOISE * noise).to_dict(), name="linear-world-lab")
    return sim, lab


def sha256(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def commit() -> str:
    """The code's git commit (``-dirty`` with uncommitted tracked changes)."""
    try:
        sha = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=HERE, capture_output=True, text=True,
                             check=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=HERE,
                               capture_output=True, text=True).stdout.strip()
        return sha + ("-dirty" if dirty else "")
    except (OSError, subprocess.CalledProcessError):
        return "unknown"
