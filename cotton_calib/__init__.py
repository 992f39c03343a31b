"""cotton-calib: calibrate DEM contact parameters of chopped cotton stems with LIGGGHTS.

The stages are subpackages (``doe``, ``sim``, ``measure``, ``diagnosis``, ``report``, ``synth``; the chain is
``calibrate``); ``docs/architecture.md`` draws them and the files between them.
"""

from importlib import resources
from pathlib import Path

__version__ = "0.1.0"

#: The repository root of a checkout (templates/, cases/ and solver/ beside the package)
ROOT = Path(__file__).resolve().parent.parent


def resource(name: str) -> Path:
    """The folder ``name`` the package ships (``templates``, ``cases``, ``solver``): inside the installed
    package (a wheel carries them there, see pyproject.toml), else beside it in a checkout."""
    inside = resources.files(__name__) / name
    return Path(str(inside)) if inside.is_dir() else ROOT / name


TEMPLATES = resource("templates")
CASES = resource("cases")
SOLVER = resource("solver")  # contact models compiled into the superquadric LIGGGHTS build
