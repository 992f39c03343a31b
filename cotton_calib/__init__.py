"""cotton-calib: calibrate DEM contact parameters of chopped cotton stems with LIGGGHTS."""

from pathlib import Path

__version__ = "0.1.0"

#: Repository root (templates/ and cases/ live beside the package; install with ``pip install -e .``).
ROOT = Path(__file__).resolve().parent.parent
TEMPLATES = ROOT / "templates"
CASES = ROOT / "cases"
SOLVER = ROOT / "solver"  # contact models compiled into the superquadric LIGGGHTS build
